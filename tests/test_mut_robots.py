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
