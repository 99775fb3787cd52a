"""engine.robots.registry's robot-file reader (_read_robot_file) judged whole: every field of what
it reads, every refusal with its key and its file (issue 18: _read_robot_file has 388 mutants, and
the older tests checked a word of each message, not the field)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import RobotError
from engine.robots.registry import example_robot_data_dir

TALOS_URDF = example_robot_data_dir() / "robots" / "talos_data" / "robots" / "talos_reduced.urdf"


def _spec_of(tmp_path, text: str, stem: str = "spec_bot"):
    from engine.robots import registry

    path = tmp_path / f"{stem}.toml"
    path.write_text(text)
    return registry._read_robot_file(path), path


def _full_file(tmp_path) -> str:
    (tmp_path / "pkg_a").mkdir(exist_ok=True)
    (tmp_path / "deep" / "pkg_b").mkdir(parents=True, exist_ok=True)
    return "\n".join(
        [
            f'urdf = "{TALOS_URDF}"',
            'package_dirs = ["pkg_a", "deep/pkg_b"]',
            "step_height = 0.04",
            "[sole_frames]",
            'left = "left_sole_link"',
            'right = { parent = "leg_right_6_link", offset = [0.01, -0.02, -0.1], rpy = [0.1, -0.2, 0.3] }',
            "[sole]",
            "length = 0.2",
            "width = 1",
            "center_x = 0.01",
            "center_y = -0.005",
            "[step_limits]",
            "max_forward = 0.25",
            "clearance = 0.02",
            "[envelope]",
            "min_single_support = 0.7",
            "[envelope.online1]",
            "min_single_support = 0.9",
            "[posture]",
            'torso_frame = "torso_2_link"',
            "bend = { leg_left_4_joint = 1, leg_right_4_joint = 0.5 }",
            "rest = { arm_left_2_joint = 0.2 }",
        ]
    )


def test_a_robot_file_s_every_key_is_read_into_its_spec(tmp_path):
    from engine.robots.params import Envelope, StepLimits

    spec, path = _spec_of(tmp_path, _full_file(tmp_path))
    assert spec.name == "spec_bot"  # no name key: the file's stem
    assert spec.urdf == TALOS_URDF.resolve()
    assert spec.package_dirs == ((tmp_path / "pkg_a").resolve(), (tmp_path / "deep" / "pkg_b").resolve())
    assert spec.source == str(path) and spec.srdf is None
    assert spec.step_height == 0.04
    assert spec.sole_frames["left"] == "left_sole_link"
    name, parent, placement = spec.sole_frames["right"]
    assert (name, parent) == ("right_sole", "leg_right_6_link")  # the name defaults to "<side>_sole"
    assert placement.isApprox(pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.3), np.array([0.01, -0.02, -0.1])))
    s = spec.sole
    assert (s.length, s.width, s.center_x, s.center_y) == (0.2, 1.0, 0.01, -0.005)
    assert type(s.width) is float
    assert spec.limits == StepLimits(max_forward=0.25, clearance=0.02)
    assert spec.envelope.min_single_support == 0.7
    assert spec.envelope.engine_bounds("online1").min_single_support == 0.9
    assert spec.envelope.max_turn_rate == Envelope().max_turn_rate
    assert spec.bend == {"leg_left_4_joint": 1.0, "leg_right_4_joint": 0.5}
    assert all(type(v) is float for v in spec.bend.values())
    assert spec.rest == {"arm_left_2_joint": 0.2}
    assert spec.torso_frame == "torso_2_link"


def test_a_minimal_robot_file_takes_every_default(tmp_path):
    from engine.robots.params import Envelope, StepLimits

    text = "\n".join(
        [
            'name = "spec_bot"',
            f'urdf = "{TALOS_URDF}"',
            '[sole_frames]\nleft = { name = "ls", parent = "leg_left_6_link", offset = [0, 0, -0.1] }',
            'right = "right_sole_link"',
            "[sole]\nlength = 0.2\nwidth = 0.1",
        ]
    )
    spec, _ = _spec_of(tmp_path, text)
    assert spec.name == "spec_bot" and spec.package_dirs == ()
    name, parent, placement = spec.sole_frames["left"]
    assert (name, parent) == ("ls", "leg_left_6_link")
    assert placement.isApprox(pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.1])))  # rpy defaults to 0 0 0
    assert (spec.sole.center_x, spec.sole.center_y) == (0.0, 0.0)
    assert spec.limits == StepLimits() and spec.envelope == Envelope()
    assert spec.step_height == 0.05
    assert (spec.bend, spec.rest, spec.torso_frame) == ({}, {}, None)


def _replace_line(text: str, start: str, new: str | None) -> str:
    lines = text.split("\n")
    (i,) = [k for k, ln in enumerate(lines) if ln.startswith(start)]
    lines[i : i + 1] = [] if new is None else [new]
    return "\n".join(lines)


@pytest.mark.parametrize(
    "edit, field, words",
    [
        (("urdf =", "urdf = 3"), "urdf", "'urdf' has the wrong type (int)"),
        (("urdf =", None), "urdf", "missing key 'urdf'"),
        (("urdf =", 'urdf = "nowhere/robot.urdf"'), "urdf", "nowhere/robot.urdf"),
        (("package_dirs", "package_dirs = [3]"), "package_dirs[0]", "'package_dirs[0]' must be a path"),
        (("package_dirs", 'package_dirs = ["pkg_a", "gone"]'), "package_dirs[1]", "/gone' does not exist"),
        (("left =", "left = 3"), "sole_frames.left", "'sole_frames.left' has the wrong type (int)"),
        (("left =", None), "sole_frames.left", "missing key 'sole_frames.left'"),
        (("right =", "right = { offset = [0, 0, 0] }"), "sole_frames.right.parent", "missing key"),
        (("right =", 'right = { parent = "a" }'), "sole_frames.right.offset", "missing key"),
        (("right =", 'right = { parent = "a", offset = 3 }'), "sole_frames.right.offset", "wrong type (int)"),
        (("right =", 'right = { parent = "a", offset = [0, 0] }'), "sole_frames.right", "must be 3 numbers"),
        (("right =", 'right = { parent = "a", offset = [0, 0, 0], rpy = [0] }'), "sole_frames.right", "3 numbers"),
        (("right =", 'right = { parent = "a", offset = [0, 0, "x"] }'), "sole_frames.right", "3 numbers"),
        (("right =", 'right = { parent = "a", offset = [0, 0, 0], rpy = [0, 0, "x"] }'), "sole_frames.right", "3"),
        (("length =", None), "sole.length", "missing key 'sole.length'"),
        (("length =", "length = true"), "sole.length", "wrong type (bool)"),
        (("width =", None), "sole.width", "missing key 'sole.width'"),
        (("width =", "width = -0.1"), "sole.width", "sole width must be a positive finite number"),
        (("length =", "length = 0"), "sole.length", "sole length must be"),
        (("max_forward =", "max_stride = 0.3"), "step_limits", "unknown step_limits keys ['max_stride']"),
        (("max_forward =", 'max_forward = "far"'), "step_limits.max_forward", "must be a number, got 'far'"),
        (("max_forward =", "max_forward = true"), "step_limits.max_forward", "must be a number, got True"),
        (("min_single_support = 0.7", "fastest = 1"), "envelope", "unknown envelope keys ['fastest']"),
        (("min_single_support = 0.7", "min_single_support = -1"), "envelope.min_single_support", "positive"),
        (
            ("[envelope.online1]", "[envelope.walker]"),
            "envelope.walker",
            "[envelope.walker] names no engine (known: cart_table, offline, online1, online2)",
        ),
        (("min_single_support = 0.7", 'min_single_support = "x"'), "envelope.min_single_support", "must be a number"),
        (("min_single_support = 0.9", "speed = 1"), "envelope.online1", "unknown envelope.online1 keys ['speed']"),
        (("min_single_support = 0.9", 'min_single_support = "x"'), "envelope.online1.min_single_support", "number"),
        (("min_single_support = 0.9", "min_single_support = 0.5"), "envelope.online1.min_single_support", "narrow"),
        (("torso_frame", "torso_frame = 3"), "posture.torso_frame", "posture.torso_frame must be a frame name"),
        (("bend =", "bend = 3"), "posture.bend", "posture.bend must map joint names to angles [rad]"),
        (("bend =", 'bend = { knee = "x" }'), "posture.bend", "posture.bend must map"),
        (("rest =", 'rest = { elbow = "x" }'), "posture.rest", "posture.rest must map"),
        (("rest =", "rest = [1]"), "posture.rest", "posture.rest must map"),
    ],
)
def test_each_refusal_of_a_robot_file_names_its_key_and_its_file(tmp_path, edit, field, words):
    text = _replace_line(_full_file(tmp_path), *edit)
    with pytest.raises(RobotError) as e:
        _spec_of(tmp_path, text)
    assert e.value.field == field
    path = tmp_path / "spec_bot.toml"
    assert e.value.message.startswith(f"robot file {str(path)!r}: ") and words in e.value.message


@pytest.mark.parametrize(
    "text, field, words",
    [
        ("[posture]\nbend = 1\n", "sole_frames", "missing table [sole_frames]"),
        ("sole_frames = 3\n", "sole_frames", "'sole_frames' has the wrong type (int)"),
        ('[sole_frames]\nleft = "a"\nright = "b"\n', "sole", "missing table [sole]"),
        ('sole = "big"\n[sole_frames]\nleft = "a"\nright = "b"\n', "sole", "'sole' has the wrong type (str)"),
        (
            'step_limits = 3\n[sole]\nlength = 0.2\nwidth = 0.1\n[sole_frames]\nleft = "a"\nright = "b"\n',
            "step_limits",
            "'step_limits' has the wrong type (int)",
        ),
    ],
)
def test_a_robot_file_s_tables_are_required_or_typed(tmp_path, text, field, words):
    with pytest.raises(RobotError) as e:
        _spec_of(tmp_path, f'urdf = "{TALOS_URDF}"\n' + text)
    assert e.value.field == field and words in e.value.message
    assert e.value.message.startswith(f"robot file {str(tmp_path / 'spec_bot.toml')!r}: ")


def test_a_robot_file_s_name_is_its_stem_or_a_refusal_naming_both(tmp_path):
    text = _full_file(tmp_path)
    spec, _ = _spec_of(tmp_path, 'name = "spec_bot"\n' + text)
    assert spec.name == "spec_bot"
    for value, words in (('"other"', "name 'other' differs from the file's name 'spec_bot'"), ("3", "wrong type")):
        with pytest.raises(RobotError) as e:
            _spec_of(tmp_path, f"name = {value}\n" + text)
        assert e.value.field == "name" and words in e.value.message
    assert "set name = 'spec_bot'" in _name_refusal(tmp_path, text)


def _name_refusal(tmp_path, text):
    with pytest.raises(RobotError) as e:
        _spec_of(tmp_path, 'name = "other"\n' + text)
    return e.value.message


def test_a_robot_file_that_cannot_be_read_or_parsed_names_the_robot(tmp_path):
    from engine.robots import registry

    missing = tmp_path / "nothing.toml"
    with pytest.raises(RobotError) as e:
        registry._read_robot_file(missing)
    assert e.value.field == "robot" and e.value.message.startswith(f"cannot read robot file {str(missing)!r}: ")
    with pytest.raises(RobotError) as e:
        _spec_of(tmp_path, "name = \n")
    assert e.value.field == "robot"
    assert e.value.message.startswith(f"robot file {str(tmp_path / 'spec_bot.toml')!r} is not valid TOML: ")


# ----------------------------------------------------------------------------------------
# building a robot from its spec (registry._build) on a synthetic biped: what it measures and solves,
# and each refusal's key


def _biped_spec(tmp_path, **change):
    import dataclasses

    from test_mut_derive import biped

    from engine.robots import registry
    from engine.robots.params import Envelope, SoleRectangle, StepLimits

    urdf = biped(tmp_path)
    below = pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.05]))  # the box feet's bottom
    spec = registry._Spec(
        name="synthetic",
        urdf=urdf,
        package_dirs=(tmp_path,),
        sole_frames={
            "left": ("left_sole", "left_ankle_roll_link", below),
            "right": ("right_sole", "right_ankle_roll_link", below),
        },
        sole=SoleRectangle(length=0.2, width=0.1),
        limits=StepLimits(max_lateral=0.3),
        envelope=Envelope(),
        step_height=0.03,
        bend={
            f"{s}_{j}_joint": v
            for s in ("left", "right")
            for j, v in (("hip_pitch", -0.3), ("knee", 0.6), ("ankle_pitch", -0.3))
        },
        rest={"left_hip_yaw_joint": 0.1, "right_hip_yaw_joint": -0.1},
        torso_frame="torso_link",
        source="synthetic.toml",
    )
    return dataclasses.replace(spec, **change)


def test_a_built_robot_measures_its_stance_and_stands_half_sitting_on_its_soles(tmp_path):
    from engine.robots import registry

    spec = _biped_spec(tmp_path)
    robot = registry._build(spec)
    model = robot.model
    assert robot.params.name == "synthetic" and robot.source == "synthetic.toml"
    assert robot.urdf_path == spec.urdf and robot.package_dirs == (tmp_path,)
    assert robot.sole_frames == {"left": "left_sole", "right": "right_sole"}
    assert robot.torso_frame == "torso_link"
    assert robot.joint_names == tuple(model.names[2:]) and len(robot.joint_names) == 12
    assert robot.leg_joints["left"][0] == "left_hip_yaw_joint" and len(robot.leg_joints["right"]) == 6
    assert robot.mass == pytest.approx(10.0 + 5.0 + 12 * 1.0)
    assert (robot.params.sole, robot.params.step_height, robot.params.envelope) == (spec.sole, 0.03, spec.envelope)
    assert robot.params.limits.max_lateral == 0.3  # the spec's; min_lateral from the sole and the clearance
    assert robot.params.limits.min_lateral == pytest.approx(0.1 + spec.limits.clearance)
    # the rest posture: neutral, the bend and rest angles set
    rest = robot.q_rest
    for name, v in {**spec.bend, **spec.rest}.items():
        assert rest[model.idx_qs[model.getJointId(name)]] == pytest.approx(v)
    assert not rest.flags.writeable and not robot.q_init.flags.writeable
    # measured on the rest posture: the CoM height over the soles, the soles' spacing across the base
    data = model.createData()
    pin.framesForwardKinematics(model, data, rest)
    soles = [data.oMf[model.getFrameId(f"{s}_sole")].translation.copy() for s in ("left", "right")]
    com = pin.centerOfMass(model, data, rest)
    assert robot.params.com_height == pytest.approx(com[2] - 0.5 * (soles[0][2] + soles[1][2]), abs=1e-12)
    assert robot.params.foot_spacing == pytest.approx(soles[0][1] - soles[1][1], abs=1e-12)
    # half sitting: the soles flat at (0, +-spacing / 2, 0), the CoM above their midpoint at that height
    pin.framesForwardKinematics(model, data, robot.q_init)
    half = 0.5 * robot.params.foot_spacing
    for side, y in (("left", half), ("right", -half)):
        frame = data.oMf[model.getFrameId(f"{side}_sole")]
        assert frame.translation == pytest.approx([0.0, y, 0.0], abs=1e-6)
        assert np.allclose(frame.rotation, np.eye(3), atol=1e-6)
    com = pin.centerOfMass(model, data, robot.q_init)
    assert com == pytest.approx([0.0, 0.0, robot.params.com_height], abs=1e-6)


def test_named_sole_frames_of_the_urdf_are_taken_as_they_are(tmp_path):
    from engine.robots import registry

    spec = _biped_spec(tmp_path, sole_frames={"left": "left_ankle_roll_link", "right": "right_ankle_roll_link"})
    robot = registry._build(spec)
    assert robot.sole_frames == {"left": "left_ankle_roll_link", "right": "right_ankle_roll_link"}


@pytest.mark.parametrize(
    "change, field, words",
    [
        (
            {"sole_frames": {"left": "nowhere", "right": "right_ankle_roll_link"}},
            "sole_frames.left",
            "sole frame 'nowhere' is not in the model",
        ),
        (
            {"sole_frames": {"left": "left_ankle_roll_link", "right": "nowhere"}},
            "sole_frames.right",
            "'nowhere' is not in",
        ),
        (
            {"sole_frames": {"left": ("s", "nolink", pin.SE3.Identity()), "right": "right_ankle_roll_link"}},
            "sole_frames.left.parent",
            "frame 'nolink' (parent of the left sole) is not in the model",
        ),
        (
            {
                "sole_frames": {
                    "left": ("torso_link", "left_ankle_roll_link", pin.SE3.Identity()),
                    "right": "right_ankle_roll_link",
                }
            },
            "sole_frames.left.name",
            "sole frame name 'torso_link' is already in the model",
        ),
        (
            {"sole_frames": {"left": "right_ankle_roll_link", "right": "left_ankle_roll_link"}},
            "sole_frames",
            "the left sole is not left of the right one (spacing -0.160 m)",
        ),
        ({"torso_frame": "chest"}, "posture.torso_frame", "torso frame 'chest' is not in the model"),
        ({"bend": {"elbow": 0.3}}, "posture.bend.elbow", "joint 'elbow' in posture.bend is not in the model"),
        (
            {"rest": {"root_joint": 0.3}},
            "posture.rest.root_joint",
            "joint 'root_joint' in posture.rest is not a 1-DOF joint",
        ),
        (
            {"bend": {"left_knee_joint": 2.5}},
            "posture.bend.left_knee_joint",
            "posture.bend.left_knee_joint = 2.5 rad is outside [-2.0000, 2.0000]",
        ),
        ({"bend": {"left_knee_joint": -2.01}}, "posture.bend.left_knee_joint", "= -2.01 rad is outside"),
    ],
)
def test_each_refusal_of_a_robot_s_build_names_its_key(tmp_path, change, field, words):
    from engine.robots import registry

    with pytest.raises(RobotError) as e:
        registry._build(_biped_spec(tmp_path, **change))
    assert e.value.field == field
    assert e.value.message.startswith("synthetic: ") and words in e.value.message


def test_a_joint_angle_on_its_limit_is_inside_it(tmp_path):
    from engine.robots import registry

    spec = _biped_spec(tmp_path, bend={"left_knee_joint": 2.0, "right_knee_joint": -2.0}, rest={}, torso_frame=None)
    q = registry._reference_posture(pin.buildModelFromUrdf(str(spec.urdf), pin.JointModelFreeFlyer()), spec)
    assert sorted(q[7:])[0] == -2.0 and sorted(q[7:])[-1] == 2.0


def test_a_urdf_pinocchio_cannot_build_names_the_urdf(tmp_path):
    from engine.robots import registry

    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint name='j' type='revolute'></robot>")
    with pytest.raises(RobotError) as e:
        registry._build(_biped_spec(tmp_path, urdf=bad))
    assert e.value.field == "urdf" and e.value.message.startswith(
        f"synthetic: cannot build a model from {str(bad)!r}: "
    )


def test_a_srdf_without_half_sitting_names_the_srdf(tmp_path):
    from engine.robots import registry

    srdf = tmp_path / "robot.srdf"
    srdf.write_text('<robot name="x"><group_state name="other" group="all"></group_state></robot>')
    with pytest.raises(RobotError) as e:
        registry._build(_biped_spec(tmp_path, srdf=srdf))
    assert e.value.field == "srdf"
    assert e.value.message.startswith(f"synthetic: no half_sitting posture in {str(srdf)!r}: ")


def test_a_srdf_s_half_sitting_is_the_reference_posture_at_the_origin(tmp_path):
    from engine.robots import registry

    srdf = tmp_path / "robot.srdf"
    joints = "".join(
        f'<joint name="{s}_{j}_joint" value="{v}"/>'
        for s in ("left", "right")
        for j, v in (("hip_pitch", -0.2), ("knee", 0.4), ("ankle_pitch", -0.2))
    )
    srdf.write_text(f'<robot name="x"><group_state name="half_sitting" group="all">{joints}</group_state></robot>')
    spec = _biped_spec(tmp_path, srdf=srdf, rest={})
    model = pin.buildModelFromUrdf(str(spec.urdf), pin.JointModelFreeFlyer())
    q = registry._reference_posture(model, spec)
    assert list(q[:7]) == [0, 0, 0, 0, 0, 0, 1]
    assert q[model.idx_qs[model.getJointId("left_knee_joint")]] == pytest.approx(0.4)  # the SRDF's, not the bend's


def test_a_sole_offset_of_whole_numbers_is_a_placement_in_metres(tmp_path):
    text = _replace_line(
        _full_file(tmp_path), "right =", 'right = { parent = "a", offset = [0, 1, -2], rpy = [0, 0, 1] }'
    )
    spec, _ = _spec_of(tmp_path, text)
    _, _, placement = spec.sole_frames["right"]
    assert placement.translation.dtype == float and list(placement.translation) == [0.0, 1.0, -2.0]
    assert placement.isApprox(pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, 1.0), np.array([0.0, 1.0, -2.0])))


def test_a_srdf_robot_s_rest_angles_are_checked_by_the_build(tmp_path):
    """With a SRDF the reference posture is its half_sitting (posture.rest is not read there): the
    build sets the rest angles itself, and refuses a bad one by its key."""
    from engine.robots import registry

    srdf = tmp_path / "robot.srdf"
    srdf.write_text('<robot name="x"><group_state name="half_sitting" group="all"></group_state></robot>')
    with pytest.raises(RobotError) as e:
        registry._build(_biped_spec(tmp_path, srdf=srdf, rest={"elbow": 0.1}))
    assert e.value.field == "posture.rest.elbow"
    assert e.value.message == "synthetic: joint 'elbow' in posture.rest is not in the model"


def test_both_soles_on_one_leg_is_the_leg_ik_s_refusal_named_for_the_robot(tmp_path):
    from engine.robots import registry

    with pytest.raises(RobotError) as e:
        registry._build(_biped_spec(tmp_path, sole_frames={"left": "left_ankle_roll_link", "right": "left_knee_link"}))
    assert e.value.message.startswith("synthetic: ") and len(e.value.message) > len("synthetic: ") + 10


def test_soles_that_stand_on_one_line_are_not_left_and_right(tmp_path):
    from test_mut_derive import HIP_Y, biped

    from engine.robots import registry

    spec = _biped_spec(tmp_path, rest={})  # no hip yaw: the soles stay where the legs put them
    urdf = biped(tmp_path, ankle_in=HIP_Y)  # both ankles under the base's centre line
    with pytest.raises(RobotError) as e:
        registry._build(type(spec)(**{**spec.__dict__, "urdf": urdf}))
    assert e.value.field == "sole_frames"
    assert e.value.message == "synthetic: the left sole is not left of the right one (spacing 0.000 m)"
