"""Robot files and derivations: the refusals name their key, and the derived bend does what its
docstring says (issue 18's mutation survivors of engine/robots and the robot-file readers)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
from test_robots import _talos_file_text  # tests/ is on sys.path under pytest

from engine.errors import RobotError
from engine.robots import check, derive
from engine.robots.registry import example_robot_data_dir, load_robot
from engine.simulation.servo import servo_parameters

TALOS_URDF = example_robot_data_dir() / "robots" / "talos_data" / "robots" / "talos_reduced.urdf"


def test_a_robot_file_whose_urdf_pinocchio_cannot_read_names_the_urdf_key(tmp_path):
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'></robot>")
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(bad)))
    with pytest.raises(RobotError) as e:
        load_robot(str(path))
    assert e.value.field == "urdf" and "cannot build a model from" in e.value.message


def test_a_simulation_entry_that_is_not_a_table_names_the_robot_file(tmp_path):
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(TALOS_URDF)) + "simulation = 3\n")
    robot = load_robot(str(path))
    with pytest.raises(RobotError) as e:
        servo_parameters(robot)
    assert e.value.field == "simulation"
    assert e.value.message == f"robot file {str(path)!r}: [simulation] must be a table"


def test_a_half_sitting_joint_near_its_limit_is_a_posture_bend_problem(monkeypatch, talos):
    monkeypatch.setattr(check, "FAMILY_WALKS", {})  # the posture only: no walk of any family
    assert check.family_problems(talos) == []
    model = talos.model
    name = talos.leg_joints["left"][3]  # the knee
    i = model.idx_qs[model.getJointId(name)]
    q = talos.q_init.copy()
    q[i] = model.upperPositionLimit[i] - check.MARGIN / 2
    (problem,) = check.family_problems(dataclasses.replace(talos, q_init=q))
    assert problem.key == "posture.bend" and name in problem.message


@pytest.fixture(scope="module")
def talos_derived():
    return derive.derive_robot(TALOS_URDF, check=False)


def test_the_derived_bend_lowers_the_hip_to_hip_drop_of_the_straight_leg(talos_derived):
    """_bend's pitch rule: the hip-to-ankle distance of the bent leg is HIP_DROP x the straight
    one (TALOS: no joint limit or ankle share shortens the bend)."""
    model = pin.buildModelFromUrdf(str(TALOS_URDF), pin.JointModelFreeFlyer())
    data = model.createData()
    q = pin.neutral(model)
    bent = q.copy()
    for name, v in talos_derived.bend.items():
        bent[model.idx_qs[model.getJointId(name)]] = v

    def hip_to_ankle(config, side):
        pin.forwardKinematics(model, data, config)
        hip, ankle = (data.oMi[model.getJointId(f"leg_{side}_{j}_joint")].translation for j in (3, 5))
        return float(np.linalg.norm(hip - ankle))

    for side in ("left", "right"):
        # the bend is written to 4 decimals: 1e-4 rad of knee moves the distance by ~3e-5 of it
        assert hip_to_ankle(bent, side) / hip_to_ankle(q, side) == pytest.approx(derive.HIP_DROP, abs=1e-4)


def test_the_derived_file_comments_each_guess_with_its_reason(talos_derived):
    text = talos_derived.to_toml()
    (line,) = [ln for ln in text.splitlines() if ln.startswith("step_height = ")]
    assert line.endswith(f"  # {talos_derived.why('step_height')}") and talos_derived.why("step_height")
    assert f"[simulation]  # {talos_derived.why('simulation')}" in text.splitlines() and talos_derived.why("simulation")


@pytest.mark.parametrize(
    "joints, words", [(5, "does not start with 6 one-DOF joints"), (0, "no joint on the left side")]
)
def test_legs_a_derivation_cannot_find_are_refused_naming_the_urdf(joints, words):
    from test_mut_ik import legged_model

    model = legged_model(joints)
    data = model.createData()
    pin.forwardKinematics(model, data, pin.neutral(model))
    with pytest.raises(RobotError) as e:
        derive._legs(model, data)
    assert e.value.field == "urdf" and words in e.value.message


def _biped_urdf(folder, left_foot: str, right_foot: str):
    """A 12-joint biped (hip yaw, roll, pitch, knee, ankle pitch, roll per leg; 0.2 m thigh and
    shank) whose feet have only visual geometry: ``left_foot`` / ``right_foot`` are the contents
    of their <geometry>."""

    def inertial(m, s=0.05):
        i = m * s * s / 6
        return (
            f'<inertial><mass value="{m}"/><inertia ixx="{i}" iyy="{i}" izz="{i}" ixy="0" ixz="0" iyz="0"/></inertial>'
        )

    axes = {"z": "0 0 1", "x": "1 0 0", "y": "0 1 0"}
    parts = ['<robot name="Synthetic Biped">', f'<link name="base_link">{inertial(10.0, 0.2)}</link>']
    for side, y, foot in (("left", 0.08, left_foot), ("right", -0.08, right_foot)):
        parent = "base_link"
        for jname, axis, xyz in (
            ("hip_yaw", "z", f"0 {y} -0.05"),
            ("hip_roll", "x", "0 0 0"),
            ("hip_pitch", "y", "0 0 0"),
            ("knee", "y", "0 0 -0.2"),
            ("ankle_pitch", "y", "0 0 -0.2"),
            ("ankle_roll", "x", "0 0 0"),
        ):
            link = f"{side}_{jname}_link"
            visual = f"<visual><geometry>{foot}</geometry></visual>" if jname == "ankle_roll" else ""
            parts.append(f'<link name="{link}">{inertial(1.0)}{visual}</link>')
            parts.append(
                f'<joint name="{side}_{jname}_joint" type="revolute"><parent link="{parent}"/><child link="{link}"/>'
                f'<origin xyz="{xyz}" rpy="0 0 0"/><axis xyz="{axes[axis]}"/>'
                '<limit lower="-2.0" upper="2.0" effort="100" velocity="10"/></joint>'
            )
            parent = link
    path = folder / "biped.urdf"
    path.write_text("\n".join(parts + ["</robot>"]))
    return path


def test_feet_with_only_visual_geometry_a_cylinder_and_a_mesh_beside_the_urdf_give_the_soles(tmp_path):
    """Without collision geometry the visual one is read: a cylinder (its bottom ring) and a mesh
    named relative to the URDF's folder; each sole frame sits straight below its ankle at the
    lowest point, and the sole rectangle lies inside both footprints (the cylinder's circle)."""
    import trimesh

    (tmp_path / "meshes").mkdir()
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.04))
    box.apply_translation((0.02, 0.0, -0.05))  # its bottom 0.07 m below the ankle roll link
    box.export(tmp_path / "meshes" / "foot.stl")
    r = 0.06
    urdf = _biped_urdf(tmp_path, f'<cylinder radius="{r}" length="0.02"/>', '<mesh filename="meshes/foot.stl"/>')
    d = derive.derive_robot(urdf, check=False)
    assert d.name == "synthetic_biped"
    for side, depth, kind in (("left", 0.01, "cylinder"), ("right", 0.07, "mesh")):
        frame = d.sole_frames[side]
        assert frame["parent"] == f"{side}_ankle_roll_link"
        assert frame["offset"] == pytest.approx([0.0, 0.0, -depth], abs=1e-9)
        assert f"lowest point of its visual geometry ({kind})" in d.why(f"sole_frames.{side}")
    # TALOS's step height scaled by the leg ratio (0.4 m legs against TALOS's 0.812 m), to the mm
    assert d.step_height == pytest.approx(derive.TALOS_STEP_HEIGHT * d.leg_length / derive.TALOS_LEG, abs=5e-4)
    s = d.sole
    corners = [(s.center_x + a * s.length / 2, s.center_y + b * s.width / 2) for a in (-1, 1) for b in (-1, 1)]
    assert all(np.hypot(x, y) <= r + 1e-9 for x, y in corners)
    # nearly the square inscribed in the circle (the ring is a 24-gon)
    assert s.length * s.width > 0.95 * 2 * r * r


def test_robot_file_faults_name_their_key(tmp_path):
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(TALOS_URDF), name="3"))
    with pytest.raises(RobotError) as e:
        load_robot(str(path))
    assert e.value.field == "name"
    path.write_text(_talos_file_text(str(TALOS_URDF), posture="{ bend = { leg_left_4_joint = 9.0 } }"))
    with pytest.raises(RobotError) as e:
        load_robot(str(path))
    assert e.value.field == "posture.bend.leg_left_4_joint"


def test_a_urdf_that_is_not_xml_is_a_robot_error_naming_the_urdf(tmp_path):
    bad = tmp_path / "broken.urdf"
    bad.write_text("not xml <")
    with pytest.raises(RobotError) as e:
        derive.derive_robot(bad, check=False)
    assert e.value.field == "urdf" and "cannot read URDF" in e.value.message


def test_mujoco_s_reading_of_a_urdf_it_cannot_parse_names_the_file(tmp_path, talos):
    from engine.simulation.model import _urdf_for_mujoco

    bad = tmp_path / "broken.urdf"
    bad.write_text("not xml <")
    with pytest.raises(RobotError) as e:
        _urdf_for_mujoco(dataclasses.replace(talos, urdf_path=bad), None)
    assert e.value.field == "urdf" and e.value.message.startswith(f"talos: cannot read {str(bad)!r}")


def test_the_derived_envelope_turns_the_leading_foot_by_max_yaw_every_two_steps(talos_derived):
    import math

    # written with 4 decimals, never below the limit's rate; 1 s a step (0.8 s + 0.2 s)
    assert talos_derived.envelope.max_turn_rate == math.ceil(talos_derived.limits.max_yaw / 2 * 1e4 - 1e-6) / 1e4


def test_box_feet_placed_by_an_origin_without_xyz_give_their_footprint_as_the_sole(tmp_path):
    """A box's eight corners (its bottom four make the footprint), placed by an <origin> that
    gives only rpy (xyz defaults to 0 0 0): the sole rectangle is the box's footprint."""
    foot = '<box size="0.2 0.1 0.04"/>'
    urdf = _biped_urdf(tmp_path, foot, foot)
    urdf.write_text(urdf.read_text().replace("<visual><geometry>", '<visual><origin rpy="0 0 0"/><geometry>'))
    d = derive.derive_robot(urdf, check=False)
    assert d.sole_frames["left"]["offset"] == pytest.approx([0.0, 0.0, -0.02], abs=1e-9)
    s = d.sole
    assert (s.length, s.width, s.center_x, s.center_y) == pytest.approx((0.2, 0.1, 0.0, 0.0), abs=1e-6)


def bent_sole_spacing(urdf, bend: dict[str, float], sole_frames: dict[str, str]) -> float:
    """The sideways distance [m] of the left and right sole frames of ``urdf`` in the posture ``bend`` (pinocchio's
    forward kinematics, independent of the registry's own measurement)."""
    model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    data = model.createData()
    q = pin.neutral(model)
    for name, v in bend.items():
        q[model.idx_qs[model.getJointId(name)]] = v
    pin.framesForwardKinematics(model, data, q)
    left, right = (data.oMf[model.getFrameId(sole_frames[s])].translation for s in ("left", "right"))
    return float(left[1] - right[1])


def test_the_derived_sideways_limit_starts_from_the_bent_posture_s_sole_spacing(talos_derived):
    """max_lateral: the room beside the standing spacing, the sideways distance of the two sole
    frames in the derived bend (the spacing the registry measures)."""
    spacing = bent_sole_spacing(TALOS_URDF, talos_derived.bend, talos_derived.sole_frames)
    assert talos_derived.why("step_limits.max_lateral").startswith(f"the standing spacing {spacing:.3f} m +")


def test_sole_frames_without_any_foot_geometry_cannot_give_the_sole_rectangle(tmp_path):
    urdf = _biped_urdf(tmp_path, "", "")
    soles = "".join(
        f'<link name="{s}_sole_link"/><joint name="{s}_sole_joint" type="fixed"><parent link="{s}_ankle_roll_link"/>'
        f'<child link="{s}_sole_link"/><origin xyz="0 0 -0.05"/></joint>'
        for s in ("left", "right")
    )
    urdf.write_text(urdf.read_text().replace("</robot>", soles + "</robot>"))
    with pytest.raises(RobotError) as e:
        derive.derive_robot(urdf, check=False)
    assert e.value.field == "sole" and "a foot has no geometry" in e.value.message


def test_a_derived_file_that_does_not_load_keeps_the_key_at_fault(monkeypatch, talos_derived):
    from engine.robots import registry

    def load_robot_file(path, cache=True):
        raise RobotError("posture.bend.leg_left_4_joint = 9 rad is outside its limits", field="posture.bend")

    monkeypatch.setattr(registry, "load_robot_file", load_robot_file)
    with pytest.raises(RobotError) as e:
        derive._load(talos_derived)
    assert e.value.field == "posture.bend"
    assert (
        e.value.message
        == "the derived robot file does not load: posture.bend.leg_left_4_joint = 9 rad is outside its limits"
    )
