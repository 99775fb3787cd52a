"""engine.robots.derive.derive_robot judged whole on synthetic bipeds written to tmp_path: every field
of the derived robot against its documented rule, computed again here from the URDF's own numbers,
every refusal with its key, and the written file read back (issue 18: derive_robot has 554 mutants;
the G1 / TALOS tests checked a few of its fields).

The robot: a base, two legs of hip yaw, roll, pitch, knee, ankle pitch, roll (thigh and shank
``leg / 2`` each), a box foot of collision geometry on each ankle roll link, a torso link on a
fixed joint, and a visual mesh of a package no folder holds.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import RobotError
from engine.robots import derive
from engine.robots.params import StepLimits, min_lateral_of
from tests.test_mut_robots import bent_sole_spacing

HIP_Y = 0.08  # [m] hip yaw joints beside the base


def _inertial(m, s=0.05):
    i = m * s * s / 6
    return f'<inertial><mass value="{m}"/><inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>'


def biped(
    folder,
    *,
    leg=0.4,
    feet=(((0.2, 0.1, 0.04), (0.02, 0.01, -0.03)), ((0.2, 0.1, 0.04), (0.02, -0.01, -0.03))),
    name="Test Biped-2",
    torso=True,
    foot_geometry="collision",
    ankle_in=0.0,
    foot_xml=None,
    limits=None,
    axes_of=None,
    hip_yaw=0.0,
    torso_mesh=True,
    torso_yaw=0.0,
):
    """A biped URDF; ``feet``: per side (box size, box centre in the ankle roll link); ``ankle_in``:
    the shank's inward offset at the ankle [m] (feet closer than the hips); ``foot_xml``: the ankle roll
    link's geometry elements instead of the box; ``limits`` / ``axes_of``: a joint's (lower, upper) [rad] /
    axis ("x", "y", "z") instead of (-2, 2) / its own, by its name without the side ("knee"); ``hip_yaw``:
    the hip yaw joints' frames turned by that much about z [rad] (the leg hangs the same); ``torso_mesh``:
    the torso's visual mesh of a missing package; ``torso_yaw``: the torso link turned about z [rad]."""
    axes = {"z": "0 0 1", "x": "1 0 0", "y": "0 1 0"}
    parts = [f'<robot name="{name}">', f'<link name="base_link">{_inertial(10.0, 0.2)}</link>']
    if torso:
        mesh = (
            '<visual><geometry><mesh filename="package://nopkg/meshes/torso.stl"/></geometry></visual>'
            if torso_mesh
            else ""
        )
        parts += [
            f'<link name="torso_link">{mesh}{_inertial(5.0)}</link>',
            '<joint name="torso_fix" type="fixed"><parent link="base_link"/><child link="torso_link"/>'
            f'<origin xyz="0 0 0.2" rpy="0 0 {torso_yaw}"/></joint>',
        ]
    for (side, y), ((sx, sy, sz), (cx, cy, cz)) in zip((("left", HIP_Y), ("right", -HIP_Y)), feet):
        inward = -ankle_in if y > 0 else ankle_in
        parent = "base_link"
        for jname, axis, xyz in (
            ("hip_yaw", "z", f"0 {y} -0.05"),
            ("hip_roll", "x", "0 0 0"),
            ("hip_pitch", "y", "0 0 0"),
            ("knee", "y", f"0 0 {-leg / 2}"),
            ("ankle_pitch", "y", f"0 {inward} {-leg / 2}"),
            ("ankle_roll", "x", "0 0 0"),
        ):
            axis = (axes_of or {}).get(jname, axis)
            lo, hi = (limits or {}).get(jname, (-2.0, 2.0))
            link = f"{side}_{jname}_link"
            geom = (
                f'<{foot_geometry}><origin xyz="{cx} {cy} {cz}"/><geometry><box size="{sx} {sy} {sz}"/></geometry>'
                f"</{foot_geometry}>"
                if jname == "ankle_roll"
                else ""
            )
            if jname == "ankle_roll" and foot_xml is not None:
                geom = foot_xml
            parts.append(f'<link name="{link}">{_inertial(1.0)}{geom}</link>')
            parts.append(
                f'<joint name="{side}_{jname}_joint" type="revolute"><parent link="{parent}"/><child link="{link}"/>'
                f'<origin xyz="{xyz}" rpy="0 0 {hip_yaw if jname == "hip_yaw" else 0.0}"/><axis xyz="{axes[axis]}"/>'
                f'<limit lower="{lo}" upper="{hi}" effort="100" velocity="10"/></joint>'
            )
            parent = link
    path = folder / "biped.urdf"
    path.write_text("\n".join(parts + ["</robot>"]))
    return path


@pytest.fixture
def made(tmp_path):
    urdf = biped(tmp_path)
    return urdf, derive.derive_robot(urdf, check=False)


def _sole_z(leg, feet=((0.04, -0.03),) * 2):
    """The height of each foot's lowest point (the box's bottom) with the base at the origin [m]."""
    return [-0.05 - leg + cz - sz / 2 for sz, cz in feet]


def test_the_derived_name_is_the_urdf_s_robot_name_made_a_file_stem(tmp_path, made):
    _, d = made
    assert d.name == "test_biped_2"  # lower case, every run of other characters one "_"
    assert d.why("name") == "the URDF's robot name"
    urdf = biped(tmp_path, name="__Odd  Name!!__")
    assert derive.derive_robot(urdf, check=False).name == "odd_name"  # no "_" left at either end
    given = derive.derive_robot(urdf, name="mine", check=False)
    assert given.name == "mine" and given.why("name").startswith("given (")
    urdf = biped(tmp_path, name="")
    assert derive.derive_robot(urdf, check=False).name == "biped"  # no robot name: the URDF's stem
    urdf = biped(tmp_path, name="%%")
    assert derive.derive_robot(urdf, check=False).name == "biped"  # nothing left of it: the stem


def test_the_package_folders_and_the_missing_ones_are_said(tmp_path, made):
    urdf, d = made
    assert d.package_dirs == ()
    assert d.why("package_dirs") == (
        "folders above the URDF holding its package:// packages; not found: nopkg (meshes from them are not read)"
    )
    (tmp_path / "nopkg").mkdir()
    found = derive.derive_robot(urdf, check=False)
    assert found.package_dirs == (tmp_path.resolve(),)
    assert found.why("package_dirs") == "folders above the URDF holding its package:// packages"
    assert d.urdf == urdf.resolve()


def test_sole_frames_sit_below_each_ankle_at_its_box_s_bottom(made):
    _, d = made
    for side, cy in (("left", 0.01), ("right", -0.01)):
        entry = d.sole_frames[side]
        assert entry["name"] == f"{side}_sole" and entry["parent"] == f"{side}_ankle_roll_link"
        # straight below the ankle joint (the link's origin), at the box's bottom: 0.03 + 0.02 m below it
        assert entry["offset"] == [0.0, 0.0, -0.05] and entry["rpy"] == [0.0, 0.0, 0.0]
        assert all(type(v) is float for v in entry["offset"] + entry["rpy"])
        assert d.why(f"sole_frames.{side}") == (
            f"straight below joint '{side}_ankle_roll_joint' at the lowest point of its collision geometry (box),"
            f" 0.0500 m below '{side}_ankle_roll_link'"
        )


def test_the_sole_is_the_left_footprint_and_the_mirrored_right_one_intersected(tmp_path):
    # in each sole frame: left x -0.08..0.12, y -0.04..0.06; right x -0.1..0.14, y -0.055..0.035, which
    # mirrored (y -> -y) is y -0.035..0.055
    feet = (((0.2, 0.1, 0.04), (0.02, 0.01, -0.03)), ((0.24, 0.09, 0.04), (0.02, -0.01, -0.03)))
    d = derive.derive_robot(biped(tmp_path, feet=feet), check=False)
    x0, x1 = max(-0.08, -0.1), min(0.12, 0.14)
    y0, y1 = max(-0.04, -0.035), min(0.06, 0.055)
    assert (y0 + y1) / 2 == pytest.approx(0.01)  # off the sole frame's centre line
    s = d.sole
    assert (s.length, s.width, s.center_x, s.center_y) == pytest.approx(
        (x1 - x0, y1 - y0, (x0 + x1) / 2, (y0 + y1) / 2), abs=1e-9
    )
    assert d.why("sole") == (
        "the largest rectangle inside the collision footprint (4 points within 5 mm of the lowest), left and"
        f" mirrored right feet intersected: x {x0:+.3f}..{x1:+.3f}, y {y0:+.3f}..{y1:+.3f} m"
    )


def test_feet_with_only_visual_geometry_are_read_from_it(tmp_path):
    d = derive.derive_robot(biped(tmp_path, foot_geometry="visual"), check=False)
    assert "of its visual geometry (box)" in d.why("sole_frames.left")
    assert "inside the visual footprint" in d.why("sole")
    assert d.sole.length == pytest.approx(0.2)


@pytest.mark.parametrize("leg", [0.4, 1.2])
def test_the_step_height_and_limits_are_talos_s_scaled_by_the_leg_ratio(tmp_path, leg):
    d = derive.derive_robot(biped(tmp_path, leg=leg), check=False)
    # hip pitch joint (0.05 m below the base) to the sole (the box's bottom)
    length = -0.05 - _sole_z(leg)[0]
    assert d.leg_length == pytest.approx(length, abs=1e-9)
    scale = length / derive.TALOS_LEG
    assert d.step_height == round(derive.TALOS_STEP_HEIGHT * min(scale, 1.0), 3)
    assert d.why("step_height") == f"TALOS's {derive.TALOS_STEP_HEIGHT} m x the leg ratio {scale:.2f} (at most 1)"
    talos = StepLimits()
    lim = d.limits
    assert lim.max_forward == round(talos.max_forward * scale, 3)
    assert lim.max_backward == round(talos.max_backward * scale, 3)
    assert (lim.max_yaw, lim.clearance) == (talos.max_yaw, talos.clearance)
    spacing = _bent_spacing(d)
    room = max(spacing, min_lateral_of(d.sole, talos.clearance)) + derive.TALOS_LATERAL_ROOM * scale
    assert lim.max_lateral == round(room, 3)
    assert d.why("step_limits.max_forward") == (
        f"TALOS's {talos.max_forward} m x the leg ratio {scale:.2f} ({length:.3f} m / {derive.TALOS_LEG} m)"
    )
    assert d.why("step_limits.max_backward") == f"TALOS's {talos.max_backward} m x the leg ratio {scale:.2f}"
    assert d.why("step_limits.max_lateral") == (
        f"the standing spacing {spacing:.3f} m + TALOS's {derive.TALOS_LATERAL_ROOM:.2f} m sideways step x {scale:.2f}"
    )
    assert d.why("step_limits.max_yaw") == d.why("step_limits.clearance") == "TALOS's"


def _bent_spacing(d) -> float:
    """The sideways distance of the two sole frames in the derived bend, by pinocchio again."""
    model = pin.buildModelFromUrdf(str(d.urdf), pin.JointModelFreeFlyer())
    data = model.createData()
    q = pin.neutral(model)
    for name, v in d.bend.items():
        q[model.idx_qs[model.getJointId(name)]] = v
    pin.framesForwardKinematics(model, data, q)
    ys = []
    for side in ("left", "right"):
        e = d.sole_frames[side]
        sole = data.oMf[model.getFrameId(e["parent"])] * pin.SE3(np.eye(3), np.array(e["offset"]))
        ys.append(sole.translation[1])
    return ys[0] - ys[1]


def test_the_envelope_is_the_step_limits_walked_at_one_step_a_second(made):
    _, d = made
    env, lim = d.envelope, d.limits
    spacing = _bent_spacing(d)
    assert (env.min_single_support, env.min_double_support) == (0.8, 0.2)
    for got, rate in (
        (env.max_forward_speed, lim.max_forward / 1.0),
        (env.max_backward_speed, lim.max_backward / 1.0),
        (env.max_lateral_speed, max(lim.max_lateral - spacing, 0.002) / 2.0),  # a side step every two steps
        (env.max_turn_rate, lim.max_yaw / 2.0),  # a turn every two steps
    ):
        assert rate <= got < rate + 1e-4 + 1e-12  # rounded up to the 4 decimals it is written with
        assert got == round(got, 4)
    assert env.max_swing_speed is None
    assert d.why("envelope").startswith("the default timing 0.8 s / 0.2 s and the speeds the step limits give")
    # not measured: the reader is told which bench measures it
    assert d.why("envelope").endswith("; not measured (bench/bench_envelope.py measures a robot's envelope)")


def test_the_envelope_s_side_speed_has_a_floor_when_no_room_is_left():
    env = derive._envelope(StepLimits(max_lateral=0.2), spacing=0.25)
    assert env.max_lateral_speed == 0.001  # 0.002 m every two 1 s steps
    env = derive._envelope(StepLimits(max_forward=0.12345, max_lateral=0.3), spacing=0.2)
    assert env.max_forward_speed == 0.1235 and env.max_lateral_speed == 0.05


def test_the_bend_is_flat_footed_and_the_hip_drops_to_hip_drop(made):
    _, d = made
    leg = 0.4
    for side in ("left", "right"):
        hip, knee, ankle = (d.bend[f"{side}_{j}_joint"] for j in ("hip_pitch", "knee", "ankle_pitch"))
        assert hip + knee + ankle == pytest.approx(0.0, abs=2e-4)  # parallel pitch axes: the foot stays flat
        # thigh and shank leg / 2: the hip-to-ankle distance leg cos(knee / 2) is HIP_DROP x leg
        assert leg * math.cos(knee / 2) == pytest.approx(derive.HIP_DROP * leg, abs=1e-4)
        assert knee > 0 and hip == pytest.approx(-knee / 2, abs=1e-4)
    # the soles stood 0.16 m apart, the hip roll joints too (more than NARROW of them): rolled in
    for side, sign in (("left", 1.0), ("right", -1.0)):
        roll = d.bend[f"{side}_hip_roll_joint"]
        assert roll == -d.bend[f"{side}_ankle_roll_joint"] and sign * roll < 0
    assert _bent_spacing(d) < 2 * HIP_Y
    assert d.why("posture.bend").startswith("hip, knee and ankle pitch bent by ")
    assert d.why("posture.rest").startswith("every other joint at 0")
    assert d.rest == {}


def test_feet_already_within_narrow_of_the_hips_are_not_rolled(tmp_path):
    d = derive.derive_robot(biped(tmp_path, ankle_in=0.03), check=False)  # soles 0.10 m apart, hips 0.16 m
    assert not any("roll" in name for name in d.bend)
    assert "the feet stand 0.100 m apart, within 0.75 x the hips' 0.160 m: not rolled" in d.why("posture.bend")
    assert _bent_spacing(d) == pytest.approx(0.10, abs=1e-9)


def test_the_torso_frame_is_found_and_said(tmp_path, made):
    _, d = made
    assert d.torso_frame == "torso_link"
    assert d.why("posture.torso_frame") == "a frame named torso/chest/trunk above the legs, kept upright"
    plain = derive.derive_robot(biped(tmp_path, torso=False), check=False)
    assert plain.torso_frame is None and plain.why("posture.torso_frame") == ""


def test_every_key_is_guessed_once_in_the_file_s_order(made):
    _, d = made
    keys = [g.key for g in d.guesses]
    assert keys == [
        "name",
        "package_dirs",
        "sole_frames.left",
        "sole_frames.right",
        "sole",
        "step_height",
        "posture.bend",
        "posture.torso_frame",
        "posture.rest",
        "step_limits.max_forward",
        "step_limits.max_backward",
        "step_limits.max_lateral",
        "step_limits.max_yaw",
        "step_limits.clearance",
        "simulation",
        "envelope",
    ]
    values = {g.key: g.value for g in d.guesses}
    assert values["name"] == d.name and values["sole"] == d.sole and values["envelope"] == d.envelope
    assert values["sole_frames.left"] == d.sole_frames["left"] and values["posture.bend"] == d.bend
    assert values["step_height"] == d.step_height and values["package_dirs"] == d.package_dirs
    assert values["posture.torso_frame"] == d.torso_frame and values["posture.rest"] == {}
    for f in ("max_forward", "max_backward", "max_lateral", "max_yaw", "clearance"):
        assert values[f"step_limits.{f}"] == getattr(d.limits, f)
    assert values["simulation"] == {"stance_bandwidth": derive.DERIVED_STANCE_BANDWIDTH}
    assert f"{derive.DERIVED_STANCE_BANDWIDTH:.0f} rad/s" in d.why("simulation")


def test_the_written_file_reads_back_as_the_derived_robot(tmp_path, made):
    from engine.robots import registry

    _, d = made
    out = tmp_path / "files" / f"{d.name}.toml"
    out.parent.mkdir()
    text = d.to_toml(out)
    assert f'urdf = "../{d.urdf.name}"' in text  # relative to the file's folder
    out.write_text(text)
    spec = registry._read_robot_file(out)
    assert spec.name == d.name and spec.urdf == d.urdf and spec.package_dirs == d.package_dirs
    assert spec.step_height == d.step_height and spec.torso_frame == d.torso_frame
    for side in ("left", "right"):
        name, parent, placement = spec.sole_frames[side]
        e = d.sole_frames[side]
        assert (name, parent) == (e["name"], e["parent"])
        assert placement.isApprox(pin.SE3(pin.rpy.rpyToMatrix(*e["rpy"]), np.array(e["offset"])))
    s, r = spec.sole, d.sole
    assert (s.length, s.width, s.center_x, s.center_y) == pytest.approx(
        (r.length, r.width, r.center_x, r.center_y), abs=5e-5
    )
    for f in ("max_forward", "max_backward", "max_lateral", "max_yaw", "clearance"):
        assert getattr(spec.limits, f) == pytest.approx(getattr(d.limits, f), abs=5e-5), f
    assert spec.envelope.bounds() == pytest.approx(d.envelope.bounds())
    assert spec.bend == pytest.approx(d.bend) and spec.rest == {}
    assert "[simulation]" in text and f"stance_bandwidth = {derive.DERIVED_STANCE_BANDWIDTH:.1f}" in text


def test_a_missing_urdf_is_refused_naming_the_urdf(tmp_path):
    with pytest.raises(RobotError) as e:
        derive.derive_robot(tmp_path / "none.urdf", check=False)
    assert e.value.field == "urdf"
    assert e.value.message == f"URDF {str((tmp_path / 'none.urdf').resolve())!r} does not exist"


def test_a_foot_without_geometry_or_sole_frame_is_refused_naming_its_side(tmp_path):
    urdf = biped(tmp_path)
    text = urdf.read_text()
    start = text.index("<collision>", text.index('link name="right_ankle_roll_link"'))
    urdf.write_text(text[:start] + text[text.index("</collision>", start) + len("</collision>") :])
    with pytest.raises(RobotError) as e:
        derive.derive_robot(urdf, check=False)
    assert e.value.field == "sole_frames.right"
    assert e.value.message == (
        "the right foot (below joint 'right_ankle_roll_joint') has no sole frame and no geometry read "
        "(collision or visual; meshes need their package folder)"
    )


def test_the_step_limits_checked_by_the_ik_are_the_derived_robot_s(monkeypatch, tmp_path):
    seen = []

    def fit_limits(derived, why, spacing):
        seen.append((derived, dict(why), spacing))
        import dataclasses

        limits = dataclasses.replace(derived.limits, max_forward=0.05)
        return dataclasses.replace(derived, limits=limits), {**why, "max_forward": "shrunk (test)"}

    monkeypatch.setattr(derive, "_fit_limits", fit_limits)
    urdf = biped(tmp_path)
    plain = derive.derive_robot(urdf, check=False)
    assert seen == []
    d = derive.derive_robot(urdf)
    ((given, why, spacing),) = seen
    assert given.limits == plain.limits and given.sole == plain.sole and given.bend == plain.bend
    assert spacing == pytest.approx(_bent_spacing(plain), abs=1e-12)
    assert why["max_forward"] == plain.why("step_limits.max_forward")
    assert d.limits.max_forward == 0.05 and d.why("step_limits.max_forward") == "shrunk (test)"
    assert [g.value for g in d.guesses if g.key == "step_limits.max_forward"] == [0.05]


def test_the_limits_are_shrunk_until_the_ik_follows_them(monkeypatch, made):
    from types import SimpleNamespace

    _, d = made
    spacing = 0.15
    rounds = []

    def family_problems(robot):
        rounds.append(robot)
        lim = robot
        problems = []
        if lim.max_forward > 0.1:
            problems.append(SimpleNamespace(key="step_limits.max_forward", message="walk fwd: knee at its limit"))
        if lim.max_lateral > spacing + 0.02:
            problems.append(SimpleNamespace(key="step_limits.max_lateral", message="walk side: ankle roll"))
        problems.append(SimpleNamespace(key="posture.bend", message="not a step limit"))
        return problems

    import engine.robots.check as check

    monkeypatch.setattr(check, "family_problems", family_problems)
    monkeypatch.setattr(derive, "_load", lambda derived: derived.limits)
    why = {k: f"{k} first; more" for k in ("max_forward", "max_backward", "max_lateral", "max_yaw", "clearance")}
    out, why = derive._fit_limits(d, why, spacing)
    f = d.limits.max_forward
    expect = f
    while expect > 0.1:
        expect = round(expect * derive.SHRINK, 4)
    assert out.limits.max_forward == expect
    assert out.limits.max_lateral <= spacing + 0.02
    assert out.limits.max_backward == d.limits.max_backward
    assert out.envelope == derive._envelope(out.limits, spacing)
    assert why["max_forward"] == "max_forward first; shrunk to what the IK follows (knee at its limit)"
    assert why["max_lateral"] == "max_lateral first; shrunk to what the IK follows (ankle roll)"
    assert why["max_backward"] == "max_backward first; more"


def test_a_foot_element_without_geometry_is_skipped(tmp_path):
    """A collision element without its geometry says nothing of the foot: the box beside it is the foot."""
    box = '<collision><origin xyz="0.02 0.0 -0.03"/><geometry><box size="0.2 0.1 0.04"/></geometry></collision>'
    bare = '<collision><origin xyz="0.0 0.0 -0.5"/></collision>'
    d = derive.derive_robot(biped(tmp_path, foot_xml=bare + box), check=False)
    assert d.sole_frames["left"]["offset"] == [0.0, 0.0, -0.05]  # the box's bottom, 0.03 + 0.02 m down
    assert "collision geometry (box)" in d.why("sole_frames.left")


def test_sphere_feet_stand_on_their_lowest_points_at_their_centres(tmp_path):
    spheres = "".join(
        f'<collision><origin xyz="{x} {y} -0.03"/><geometry><sphere radius="0.02"/></geometry></collision>'
        for x in (-0.08, 0.1)
        for y in (-0.04, 0.05)
    )
    d = derive.derive_robot(biped(tmp_path, foot_xml=spheres), check=False)
    assert d.sole_frames["left"]["offset"] == [0.0, 0.0, -0.05]  # the centres 0.03 m down, less the radius
    assert "collision geometry (sphere)" in d.why("sole_frames.left")
    s = d.sole
    # the right foot mirrored: y -0.05..0.04; intersected with the left's -0.04..0.05
    assert (s.length, s.width, s.center_x, s.center_y) == pytest.approx((0.18, 0.08, 0.01, 0.0), abs=1e-9)


def test_mesh_feet_are_read_by_package_file_uri_and_scale(tmp_path):
    import trimesh

    (tmp_path / "feetpkg" / "meshes").mkdir(parents=True)
    box = trimesh.creation.box(extents=(0.1, 0.05, 0.02))
    box.apply_translation((0.0, 0.0, -0.04))  # its bottom 0.05 m below the ankle link
    box.export(tmp_path / "feetpkg" / "meshes" / "foot.stl")
    left = (
        '<collision><geometry><mesh filename="package://feetpkg/meshes/foot.stl" scale="2 2 1"/></geometry></collision>'
    )
    right = f'<collision><geometry><mesh filename="file://{tmp_path}/feetpkg/meshes/foot.stl" scale="2 2 1"/></geometry></collision>'
    urdf = biped(tmp_path, foot_xml=left)
    text = urdf.read_text()
    i = text.index('link name="right_ankle_roll_link"')
    urdf.write_text(text[:i] + text[i:].replace(left, right, 1))
    d = derive.derive_robot(urdf, check=False)
    assert d.package_dirs[0] == tmp_path.resolve()
    for side in ("left", "right"):
        assert d.sole_frames[side]["offset"] == pytest.approx([0.0, 0.0, -0.05], abs=1e-6)
        assert "collision geometry (mesh)" in d.why(f"sole_frames.{side}")
    s = d.sole
    assert (s.length, s.width, s.center_x, s.center_y) == pytest.approx(
        (0.2, 0.1, 0.0, 0.0), abs=1e-6
    )  # scaled 2 x 2 (STL: float32)


@pytest.mark.parametrize(
    "shape, attribute",
    [
        ("<box/>", "size"),
        ("<sphere/>", "radius"),
        ('<cylinder length="0.1"/>', "radius"),
        ('<cylinder radius="0.1"/>', "length"),
    ],
)
def test_a_foot_geometry_without_its_size_is_refused_naming_the_attribute(tmp_path, shape, attribute):
    urdf = biped(tmp_path, foot_xml=f"<collision><geometry>{shape}</geometry></collision>")
    with pytest.raises(RobotError) as e:
        derive.derive_robot(urdf, check=False)
    tag = shape[1:].split(" ")[0].rstrip("/>")
    assert e.value.field == "urdf"
    assert e.value.message == f"URDF {str(urdf.resolve())!r}: a <{tag}> geometry has no {attribute!r} attribute"


def test_a_foot_mesh_that_is_not_there_is_not_read(tmp_path):
    missing = '<collision><geometry><mesh filename="package://nopkg/foot.stl"/></geometry></collision>'
    box = '<visual><origin xyz="0 0 -0.03"/><geometry><box size="0.2 0.1 0.04"/></geometry></visual>'
    d = derive.derive_robot(biped(tmp_path, foot_xml=missing + box), check=False)
    assert "of its visual geometry (box)" in d.why("sole_frames.left")  # no collision point read: the visual one


def test_named_sole_frames_are_taken_and_their_spacing_starts_the_sideways_limit(tmp_path):
    """Sole links the URDF names (on fixed joints below the ankles, TALOS's way): the derived file uses
    them, and max_lateral's standing spacing is their sideways distance in the bent posture."""
    urdf = biped(tmp_path)
    soles = "".join(
        f'<link name="{s}_sole_link"/><joint name="{s}_sole_fix" type="fixed"><parent link="{s}_ankle_roll_link"/>'
        f'<child link="{s}_sole_link"/><origin xyz="0 {y} -0.05"/></joint>'
        for s, y in (("left", 0.01), ("right", -0.01))
    )
    urdf.write_text(urdf.read_text().replace("</robot>", soles + "</robot>"))
    d = derive.derive_robot(urdf, check=False)
    assert d.sole_frames == {"left": "left_sole_link", "right": "right_sole_link"}
    assert d.why("sole_frames.left") == "a sole frame the URDF names, on the foot"
    spacing = bent_sole_spacing(urdf, d.bend, d.sole_frames)
    assert d.why("step_limits.max_lateral").startswith(f"the standing spacing {spacing:.3f} m +")
    # the sole rectangle is the box's footprint about those frames (0.01 m off the box's centre line)
    assert d.sole.center_y == pytest.approx(0.0, abs=1e-9) and d.sole.width == pytest.approx(0.1, abs=1e-9)


def test_a_robot_file_that_does_not_load_is_one_problem_of_its_key_or_of_the_robot(monkeypatch, tmp_path):
    from engine.errors import EngineError
    from engine.robots import check, registry

    errors = iter([RobotError("bad sole", field="sole.width"), EngineError("no field at all"), None])
    robot = object()

    def load_robot_file(path, cache=True):
        assert cache is False and path == tmp_path / "x.toml"
        error = next(errors)
        if error is None:
            return robot
        raise error

    monkeypatch.setattr(registry, "load_robot_file", load_robot_file)
    monkeypatch.setattr(check, "family_problems", lambda r: [check.Problem("walk", f"of {r is robot}")])
    assert [(p.key, p.message) for p in check.check_robot(tmp_path / "x.toml")] == [("sole.width", "bad sole")]
    assert [(p.key, p.message) for p in check.check_robot(str(tmp_path / "x.toml"))] == [("robot", "no field at all")]
    assert [(p.key, p.message) for p in check.check_robot(tmp_path / "x.toml")] == [("walk", "of True")]  # it loads


def test_a_leg_without_three_pitch_joints_cannot_be_bent(tmp_path):
    urdf = biped(tmp_path, axes_of={"ankle_pitch": "x"})  # hip, knee pitch; the ankle rolls twice
    with pytest.raises(RobotError) as e:
        derive.derive_robot(urdf, check=False)
    assert e.value.field == "posture.bend"
    assert e.value.message.startswith("the left leg has 2 pitch joints (axis along y), not 3 (hip, knee, ankle)")


def test_a_knee_that_cannot_bend_clear_of_its_limits_is_refused(tmp_path):
    urdf = biped(tmp_path, limits={"knee": (-0.05, 0.08)})
    with pytest.raises(RobotError) as e:
        derive.derive_robot(urdf, check=False)
    assert e.value.field == "posture.bend"
    assert e.value.message == (
        f"no knee bend keeps the leg joints {derive.LIMIT_MARGIN} rad inside their limits: write posture.bend by hand"
    )


def test_the_bend_stops_at_its_share_of_the_ankle_s_range_and_its_margin(tmp_path):
    d = derive.derive_robot(biped(tmp_path, limits={"ankle_pitch": (-0.3, 2.0)}), check=False)
    for side in ("left", "right"):
        ankle = d.bend[f"{side}_ankle_pitch_joint"]
        assert -derive.ANKLE_PITCH_SHARE * 0.3 <= ankle < 0.0  # at most half of the ankle's range that side
        assert ankle < -0.8 * derive.ANKLE_PITCH_SHARE * 0.3  # shrunk by 0.8 steps: the last one kept
    assert "the ankle using" in d.why("posture.bend") and "rad inside its limits" in d.why("posture.bend")
    d = derive.derive_robot(biped(tmp_path, limits={"knee": (-2.0, 0.6)}), check=False)
    knee = d.bend["left_knee_joint"]
    # shrunk by 0.8 until the knee is LIMIT_MARGIN inside its 0.6 rad limit: the first bend at most 0.5 rad
    assert 0.8 * (0.6 - derive.LIMIT_MARGIN) < knee <= 0.6 - derive.LIMIT_MARGIN
    assert d.why("posture.bend").endswith(f"every bent joint at least {0.6 - knee:.2f} rad inside its limits")


def test_legs_without_roll_joints_stand_as_the_urdf_has_them(tmp_path):
    d = derive.derive_robot(biped(tmp_path, axes_of={"hip_roll": "z", "ankle_roll": "z"}), check=False)
    assert not any("roll" in n for n in d.bend)
    assert "no hip and ankle roll joints: the feet stand as the URDF has them" in d.why("posture.bend")


def test_sole_frames_have_the_base_s_axes_on_a_leg_whose_frames_are_turned(tmp_path):
    """Hip yaw frames turned by 0.3 rad about z: the ankle links are turned, the sole frames are not
    (their axes are the base's), so each sole frame is turned by -0.3 rad in its ankle link."""
    d = derive.derive_robot(biped(tmp_path, hip_yaw=0.3), check=False)
    for side in ("left", "right"):
        e = d.sole_frames[side]
        assert e["rpy"] == pytest.approx([0.0, 0.0, -0.3], abs=1e-12)
        assert e["offset"] == pytest.approx([0.0, 0.0, -0.05], abs=1e-12)
        # written without a negative zero
        assert all(math.copysign(1.0, v) > 0 for v in e["offset"] + e["rpy"] if v == 0.0)


def test_a_foot_of_two_kinds_of_geometry_names_both(tmp_path):
    box = '<collision><origin xyz="0 0 -0.03"/><geometry><box size="0.2 0.1 0.04"/></geometry></collision>'
    ball = '<collision><origin xyz="0.05 0 -0.03"/><geometry><sphere radius="0.02"/></geometry></collision>'
    d = derive.derive_robot(biped(tmp_path, foot_xml=box + ball), check=False)
    assert "the lowest point of its collision geometry (box, sphere), " in d.why("sole_frames.left")


def test_every_missing_package_is_named(tmp_path):
    urdf = biped(tmp_path)
    mesh = '<visual><geometry><mesh filename="package://otherpkg/m.stl"/></geometry></visual>'
    urdf.write_text(urdf.read_text().replace('<link name="base_link">', f'<link name="base_link">{mesh}'))
    d = derive.derive_robot(urdf, check=False)
    assert d.why("package_dirs").endswith("; not found: nopkg, otherpkg (meshes from them are not read)")


def _named_soles(tmp_path):
    urdf = biped(tmp_path)
    soles = "".join(
        f'<link name="{s}_sole_link"/><joint name="{s}_sole_fix" type="fixed"><parent link="{s}_ankle_roll_link"/>'
        f'<child link="{s}_sole_link"/><origin xyz="0 0 -0.05"/></joint>'
        for s in ("left", "right")
    )
    urdf.write_text(urdf.read_text().replace("</robot>", soles + "</robot>"))
    (tmp_path / "nopkg").mkdir()
    return derive.derive_robot(urdf, check=False)


@pytest.mark.parametrize("named", [False, True])
def test_every_written_key_carries_its_reason_as_its_comment(tmp_path, named):
    d = _named_soles(tmp_path) if named else derive.derive_robot(biped(tmp_path), check=False)
    lines = d.to_toml().splitlines()
    section = ""
    commented = {}
    for line in lines:
        if line.startswith("["):
            section = line.split("]")[0][1:]
            key = section
        elif " = " in line and not line.startswith("#"):
            key = f"{section}.{line.split(' = ')[0]}" if section else line.split(" = ")[0]
        else:
            continue
        commented[key] = line
    keyed = {g.key for g in d.guesses if g.why and g.key != "name"}
    keyed |= {"sole_frames.left", "sole_frames.right"}
    for key in keyed:
        assert commented[key].endswith(f"  # {d.why(key)}"), key
    # a key without a reason has no comment; the loader's own keys are not written
    assert "  # " not in commented["name"] and "step_limits.min_lateral" not in commented
    assert "envelope.max_swing_speed" not in commented
    assert lines[0] == f"# {d.name}: robot file written by `quadgait robot init` from {d.urdf.name}."
    assert (
        commented["simulation.stance_bandwidth"]
        == f"stance_bandwidth = {derive.DERIVED_STANCE_BANDWIDTH:.1f}  # [rad/s]"
    )


def test_the_written_paths_are_absolute_or_relative_to_the_file(tmp_path):
    import os

    from engine.robots import registry

    d = _named_soles(tmp_path)
    text = d.to_toml()
    assert f'urdf = "{d.urdf}"' in text and f'package_dirs = ["{tmp_path.resolve()}"]' in text
    out = tmp_path / "deep" / "files" / f"{d.name}.toml"
    out.parent.mkdir(parents=True)
    text = d.to_toml(out)
    rel = os.path.relpath(tmp_path.resolve(), out.parent.resolve())
    assert f'package_dirs = ["{rel}"]' in text and rel == "../.."
    assert 'left = "left_sole_link"' in text
    out.write_text(text)
    spec = registry._read_robot_file(out)
    assert spec.package_dirs == (tmp_path.resolve(),) and spec.urdf == d.urdf
    assert spec.sole_frames == {"left": "left_sole_link", "right": "right_sole_link"}
    assert spec.torso_frame == "torso_link" and spec.bend == pytest.approx(d.bend)


def test_a_toml_string_escapes_its_quotes_and_backslashes():
    import tomllib

    s = 'a "quoted" C:\\path'
    assert tomllib.loads(f"k = {derive._toml_str(s)}")["k"] == s


# ----------------------------------------------------------------------------- the bend's reason


def test_the_bend_s_reason_states_the_bend_s_own_figures(made):
    """Every figure of posture.bend's comment is the derived bend's: the knee angle, the ankle's share of
    its range (limits +-2 rad), the roll angle, the spacings, the smallest margin to a limit."""
    _, d = made
    knee = d.bend["left_knee_joint"]
    ankle = d.bend["left_ankle_pitch_joint"]
    roll = abs(d.bend["left_hip_roll_joint"])
    worst = min(2.0 - abs(v) for v in d.bend.values())
    assert d.why("posture.bend") == (
        f"hip, knee and ankle pitch bent by {knee:.3f} rad at the knee (hip-to-ankle at most {derive.HIP_DROP:.2f} of"
        f" the straight leg, foot flat, the ankle using {abs(ankle) / 2.0:.0%} of its range on that side);"
        f" hip and ankle roll by {roll:.3f} rad, feet in from {2 * HIP_Y:.3f} m towards {derive.NARROW} x the hips'"
        f" {2 * HIP_Y:.3f} m (room in the ankle roll for the swing leg over a wide step);"
        f" every bent joint at least {worst:.2f} rad inside its limits"
    )


def test_the_bend_shrinks_the_knee_flexion_by_0_8_at_most_19_times_then_refuses(tmp_path):
    """The knee flexion starts at HIP_DROP's (leg cos(phi / 2) = HIP_DROP leg for equal thigh and shank)
    and is tried at phi0 0.8^k, k = 0..19, until every bent joint is LIMIT_MARGIN inside its limits."""
    phi0 = 2 * math.acos(derive.HIP_DROP)

    def knee_up_to(k):  # a knee upper limit that the k-th try meets and the one before does not
        return {"knee": (-2.0, derive.LIMIT_MARGIN + phi0 * 0.8 ** (k - 0.5))}

    d = derive.derive_robot(biped(tmp_path, limits=knee_up_to(19)), check=False)
    assert d.bend["left_knee_joint"] == pytest.approx(phi0 * 0.8**19, abs=1e-4)
    with pytest.raises(RobotError) as e:
        derive.derive_robot(biped(tmp_path, limits=knee_up_to(20)), check=False)
    assert e.value.field == "posture.bend" and "no knee bend keeps the leg joints 0.1 rad inside" in e.value.message
