"""The robot registry: TALOS built in, HRP-4C from its robot file, broken files rejected."""

from __future__ import annotations

import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import RobotError, UnknownRobotError
from engine.robots.params import TALOS
from engine.robots.registry import example_robot_data_dir, load_robot, robot_names

REPO_ROOT = Path(__file__).resolve().parents[1]
HRP4C_DIR = REPO_ROOT.parent / "shared" / "robots" / "hrp4c_description"


def _robot_or_skip(name: str):
    if name == "hrp4c" and not HRP4C_DIR.is_dir():
        pytest.skip(f"HRP-4C description not found at {HRP4C_DIR}")
    return load_robot(name)


ROBOTS = ["talos", "hrp4c"]


def test_names_list_builtin_and_robot_files():
    names = robot_names()
    assert names[0] == "talos"
    assert "hrp4c" in names


def test_unknown_name_is_an_unknown_robot_error():
    with pytest.raises(UnknownRobotError) as info:
        load_robot("asimo")
    assert isinstance(info.value, RobotError)
    assert "asimo" in info.value.message
    assert "talos" in info.value.known


def test_missing_robot_file_path():
    with pytest.raises(RobotError, match="does not exist"):
        load_robot("/nonexistent/robot.toml")


def test_talos_is_cached_and_has_a_free_flyer():
    robot = load_robot("talos")
    assert load_robot("talos") is robot
    model = robot.model
    assert model.joints[1].shortname() == "JointModelFreeFlyer"
    assert model.nq == model.nv + 1
    assert robot.joint_names == tuple(model.names[2:])
    assert robot.mass == pytest.approx(pin.computeTotalMass(model))
    assert robot.sole_frames == {"left": "left_sole_link", "right": "right_sole_link"}
    assert robot.params.sole == TALOS.sole
    assert robot.urdf_path.name == "talos_reduced.urdf"


@pytest.mark.parametrize("name", ROBOTS)
def test_package_dirs_resolve_the_meshes(name):
    robot = _robot_or_skip(name)
    uris = re.findall(r'filename="package://([^"]+)"', robot.urdf_path.read_text())
    assert uris
    for uri in sorted(set(uris))[:20]:
        assert any((d / uri).is_file() for d in robot.package_dirs), uri


@pytest.mark.parametrize("name", ROBOTS)
def test_q_init_half_sitting(name):
    robot = _robot_or_skip(name)
    model, q = robot.model, robot.q_init
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    soles = {s: data.oMf[model.getFrameId(f)] for s, f in robot.sole_frames.items()}
    for side, m in soles.items():
        # flat on the ground, facing forward
        assert np.allclose(m.rotation, np.eye(3), atol=1e-9), side
        assert abs(m.translation[2]) < 1e-9, side
    mid = 0.5 * (soles["left"].translation + soles["right"].translation)
    com = pin.centerOfMass(model, data, q)
    assert np.allclose(com[:2], mid[:2], atol=1e-9)
    assert com[2] == pytest.approx(robot.params.com_height, abs=1e-9)
    assert soles["left"].translation[1] - soles["right"].translation[1] == pytest.approx(
        robot.params.foot_spacing, abs=1e-9
    )
    # base upright, knees bent, everything inside its limits
    assert np.allclose(data.oMi[1].rotation, np.eye(3), atol=1e-9)
    assert np.all(q[7:] >= model.lowerPositionLimit[7:]) and np.all(q[7:] <= model.upperPositionLimit[7:])
    for side in ("left", "right"):
        knee = robot.leg_joints[side][3]  # hip yaw, roll, pitch, knee, ankle pitch, roll
        assert q[model.idx_qs[model.getJointId(knee)]] > 0.3, knee
    # the half-sitting CoM is below the straight-legged one
    neutral = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    neutral[:7] = [0, 0, 0, 0, 0, 0, 1]
    pin.framesForwardKinematics(model, data, neutral)
    z_sole = data.oMf[model.getFrameId(robot.sole_frames["left"])].translation[2]
    assert robot.params.com_height < pin.centerOfMass(model, data, neutral)[2] - z_sole
    assert 0.5 < robot.params.com_height < 1.1


def test_hrp4c_facts_match_its_description():
    robot = _robot_or_skip("hrp4c")
    # PROVENANCE.md: total mass 42.77 kg
    assert robot.mass == pytest.approx(42.77, abs=0.005)
    assert robot.leg_joints["left"][0] == "L_HIP_Y" and robot.leg_joints["right"][-1] == "R_ANKLE_R"
    # the sole rectangles of the rsdf files, in the sole frames (0.093 m below the ankle)
    for side, fname, surface in (("left", "L_ANKLE_R_LINK", "LeftFoot"), ("right", "R_ANKLE_R_LINK", "RightFoot")):
        root = ET.parse(HRP4C_DIR / "rsdf" / f"{fname}.rsdf").getroot()
        surf = next(s for s in root.iter("planar_surface") if s.get("name") == surface)
        offset = np.array([float(v) for v in surf.find("origin").get("xyz").split()])
        points = np.array([[float(v) for v in p.get("xy").split()] for p in surf.iter("point")])
        model = robot.model
        frame = model.frames[model.getFrameId(robot.sole_frames[side])]
        parent = model.frames[model.getFrameId(fname)]
        assert frame.parentJoint == parent.parentJoint
        assert np.allclose((parent.placement.inverse() * frame.placement).translation, offset)
        corners = robot.params.sole_corners(side)
        assert np.allclose(np.sort(corners, axis=0), np.sort(points, axis=0), atol=1e-12)


# ---------------------------------------------------------------------------------------
# robot files


def _talos_file_text(urdf_path: str, **override) -> str:
    fields = {
        "name": '"talos_file"',
        "urdf": f'"{urdf_path}"',
        "sole_frames": '{ left = "left_sole_link", right = "right_sole_link" }',
        "sole": "{ length = 0.21, width = 0.138 }",
        "posture": '{ torso_frame = "torso_2_link", bend = { leg_left_3_joint = -0.4, leg_left_4_joint = 0.8, leg_left_5_joint = -0.4, leg_right_3_joint = -0.4, leg_right_4_joint = 0.8, leg_right_5_joint = -0.4 }, rest = { arm_left_2_joint = 0.2, arm_right_2_joint = -0.2 } }',
    }
    fields.update(override)
    return "\n".join(f"{k} = {v}" for k, v in fields.items() if v is not None) + "\n"


@pytest.fixture
def talos_urdf() -> Path:
    return example_robot_data_dir() / "robots" / "talos_data" / "robots" / "talos_reduced.urdf"


def test_robot_file_with_relative_urdf(tmp_path, talos_urdf):
    path = tmp_path / "sub" / "talos_file.toml"
    path.parent.mkdir()
    path.write_text(_talos_file_text(os.path.relpath(talos_urdf, path.parent)))
    robot = load_robot(str(path))
    assert robot.name == "talos_file"
    assert robot.urdf_path == talos_urdf.resolve()
    assert load_robot(str(path)) is robot
    # by name from a data dir, too
    assert "talos_file" in robot_names(data_dir=path.parent)
    assert load_robot("talos_file", data_dir=path.parent) is robot
    assert robot.params.com_height < load_robot("talos").params.com_height + 0.05


def test_robot_file_with_sole_offset(tmp_path, talos_urdf):
    # a sole frame made of a parent frame + offset lands on the existing sole frame
    soles = (
        '{ left = { name = "l_sole", parent = "leg_left_6_link", offset = [0.0, 0.0, -0.107] },'
        ' right = { name = "r_sole", parent = "leg_right_6_link", offset = [0.0, 0.0, -0.107] } }'
    )
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(talos_urdf), sole_frames=soles))
    robot = load_robot(str(path))
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_init)
    for side, ref in (("l_sole", "left_sole_link"), ("r_sole", "right_sole_link")):
        a = data.oMf[robot.model.getFrameId(side)].translation
        b = data.oMf[robot.model.getFrameId(ref)].translation
        assert np.linalg.norm(a - b) < 1e-3


@pytest.mark.parametrize(
    "override, needle",
    [
        ({"urdf": None}, "urdf"),
        ({"name": '"other"'}, "one name"),  # the name is the file's stem (CLI, service, model store)
        ({"sole": None}, "sole"),
        ({"sole": "{ length = 0.21 }"}, "sole.width"),
        ({"sole": "{ length = -0.21, width = 0.1 }"}, "length"),
        ({"urdf": '"missing/robot.urdf"'}, "missing/robot.urdf"),
        ({"sole_frames": '{ left = "left_sole_link", right = "no_such_frame" }'}, "no_such_frame"),
        ({"sole_frames": '{ left = "left_sole_link" }'}, "sole_frames.right"),
        (
            {"sole_frames": '{ left = { parent = "nowhere_link", offset = [0, 0, -0.1] }, right = "right_sole_link" }'},
            "nowhere_link",
        ),
        ({"posture": "{ bend = { no_joint = 0.3 } }"}, "no_joint"),
        ({"posture": "{ bend = { leg_left_4_joint = 9.0 } }"}, "leg_left_4_joint"),
        ({"posture": '{ torso_frame = "torso_2_link", rest = { torso_2_joint = 0.3 } }'}, "upright"),
        ({"step_limits": "{ max_stride = 0.3 }"}, "max_stride"),
        ({"step_limits": "{ min_lateral = 0.12 }"}, "min_lateral"),  # soles 0.138 m wide would overlap
        ({"step_limits": '{ clearance = "1 cm" }'}, "step_limits.clearance"),
        ({"envelope": "{ max_speed = 1.0 }"}, "max_speed"),
        ({"envelope": "{ min_single_support = -0.6 }"}, "envelope.min_single_support"),
    ],
)
def test_broken_robot_files_are_robot_errors(tmp_path, talos_urdf, override, needle):
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(talos_urdf), **override))
    with pytest.raises(RobotError) as info:
        load_robot(str(path))
    assert not isinstance(info.value, UnknownRobotError)
    assert needle in info.value.message


def test_invalid_toml_is_a_robot_error(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("name = \n")
    with pytest.raises(RobotError, match="TOML"):
        load_robot(str(path))


def test_shipped_hrp4c_file_points_outside_the_project():
    text = (REPO_ROOT / "robots" / "hrp4c.toml").read_text()
    assert "../../shared/robots/hrp4c_description" in text
    # the project never carries a copy of the description
    for folder in ("robots", "engine", "tests", "bench"):
        assert not any((REPO_ROOT / folder).glob("**/*.urdf")), folder


def test_a_robot_file_states_its_envelope_and_min_lateral_comes_from_its_sole(tmp_path, talos_urdf):
    path = tmp_path / "talos_file.toml"
    text = _talos_file_text(
        str(talos_urdf),
        step_limits="{ max_forward = 0.25, clearance = 0.02 }",
        envelope="{ min_single_support = 0.7, max_turn_rate = 0.1 }",
    )
    path.write_text(text)
    p = load_robot(str(path)).params
    assert p.limits.max_forward == 0.25 and p.limits.min_lateral == pytest.approx(0.138 + 0.02)
    assert p.envelope.min_single_support == 0.7 and p.envelope.max_turn_rate == 0.1
    assert p.envelope.min_double_support == load_robot("talos").params.envelope.min_double_support  # TALOS's defaults


def test_hrp4c_min_lateral_is_derived_from_its_sole():
    robot = _robot_or_skip("hrp4c")
    sole, lim = robot.params.sole, robot.params.limits
    # its rectangle reaches 0.028 m inside the sole frame: 2 x 0.028 + the clearance, well under the old 0.12 m
    assert lim.min_lateral == pytest.approx(2 * (0.5 * sole.width - sole.center_y) + lim.clearance)
    assert lim.min_lateral < 0.08 < robot.params.foot_spacing
