"""LegIK's refusals of a robot it cannot solve, and of a posture past a joint limit, on small
synthetic pinocchio models (no URDF, no walk): each refusal names its cause (issue 18's mutation
survivors of engine/wholebody/ik.py)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import IKError, RobotError
from engine.wholebody.ik import LegIK

AXES = ("z", "x", "y", "y", "y", "x")  # hip yaw, roll, pitch, knee, ankle pitch, roll


def _joint(axis: str):
    return {"x": pin.JointModelRX, "y": pin.JointModelRY, "z": pin.JointModelRZ}[axis]()


def legged_model(joints_per_leg: int = 6, torso: bool = False) -> pin.Model:
    """A free-flying base with two legs of ``joints_per_leg`` revolute joints (0.1 m links,
    limits +-1 rad), a sole frame at each foot and, if asked, a torso on a vertical yaw joint."""
    model = pin.Model()
    base = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    model.appendBodyToJoint(base, pin.Inertia.FromBox(10.0, 0.2, 0.3, 0.2), pin.SE3.Identity())
    for side, y in (("left", 0.1), ("right", -0.1)):
        parent, place = base, pin.SE3(np.eye(3), np.array([0.0, y, -0.05]))
        for i in range(joints_per_leg):
            axis = AXES[i % len(AXES)]
            parent = model.addJoint(
                parent,
                _joint(axis),
                place,
                f"{side}_{i}",
                np.full(1, 100.0),
                np.full(1, 10.0),
                np.full(1, -1.0),
                np.full(1, 1.0),
            )
            model.appendBodyToJoint(parent, pin.Inertia.FromBox(1.0, 0.05, 0.05, 0.1), pin.SE3.Identity())
            place = pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.1]))
        model.addFrame(pin.Frame(f"{side}_sole", parent, 0, place, pin.FrameType.OP_FRAME))
    if torso:
        j = model.addJoint(base, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.1])), "torso_yaw")
        model.appendBodyToJoint(j, pin.Inertia.FromBox(5.0, 0.2, 0.3, 0.3), pin.SE3.Identity())
        model.addFrame(pin.Frame("torso", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return model


SOLES = {"left": "left_sole", "right": "right_sole"}


def test_a_robot_whose_two_soles_sit_on_one_leg_is_refused_as_not_two_disjoint_chains():
    model = legged_model()
    with pytest.raises(RobotError, match="two disjoint chains of 1-DOF joints"):
        LegIK(model, {"left": "left_sole", "right": "left_sole"}, pin.neutral(model))


def test_a_robot_with_five_joints_per_leg_is_refused_naming_the_count():
    model = legged_model(5)
    with pytest.raises(RobotError, match=r"6 joints each \(2 x 6 = 12\), found 10"):
        LegIK(model, SOLES, pin.neutral(model))


def test_yaw_compensation_without_a_torso_frame_names_the_setting():
    model = legged_model()
    with pytest.raises(RobotError) as e:
        LegIK(model, SOLES, pin.neutral(model), torso_frame=None, yaw_compensation=True)
    assert e.value.field == "posture.torso_frame"
    solver = LegIK(
        legged_model(torso=True),
        SOLES,
        pin.neutral(legged_model(torso=True)),
        torso_frame="torso",
        yaw_compensation=True,
    )
    assert solver.yaw_joint == "torso_yaw"


def test_a_posture_past_a_joint_limit_is_an_ik_error_naming_the_joint_the_sample_and_the_limits():
    model = legged_model()
    solver = LegIK(model, SOLES, pin.neutral(model))
    q = np.zeros((3, solver.reduced.nq))
    q[:, 6] = 1.0  # identity quaternion of the base
    q[2, 7 + 3] = 1.25  # sample 2's fourth leg joint past its +1 rad limit
    with pytest.raises(IKError) as e:
        solver._check_limits(q, np.array([0.0, 0.0, 1e-12]), np.array([0, 0, 4]))
    err = e.value
    assert (err.sample, err.footstep, err.residual) == (2, 4, 1e-12)
    assert (
        err.message == f"whole-body IK at sample 2 (footstep 4) needs {solver.leg_names[3]} = 1.2500 rad, "
        "outside its limits [-1.0000, 1.0000] rad"
    )


def test_no_samples_is_an_empty_solution_of_the_model_s_size():
    model = legged_model()
    res = LegIK(model, SOLES, pin.neutral(model)).solve(
        np.zeros((0, 3)), {"left": np.zeros((0, 4)), "right": np.zeros((0, 4))}
    )
    assert res.q.shape == (0, model.nq)


def _tilted_torso(z: float) -> pin.Model:
    """A free-flying base and a torso on one revolute joint whose unit axis is (0, sqrt(1 - z^2), z)."""
    model = pin.Model()
    base = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    model.appendBodyToJoint(base, pin.Inertia.FromBox(10.0, 0.2, 0.3, 0.2), pin.SE3.Identity())
    j = model.addJoint(base, pin.JointModelRevoluteUnaligned(0.0, np.sqrt(1.0 - z * z), z), pin.SE3.Identity(), "yaw")
    model.appendBodyToJoint(j, pin.Inertia.FromBox(5.0, 0.2, 0.3, 0.3), pin.SE3.Identity())
    model.addFrame(pin.Frame("torso", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    return model


def test_the_upper_body_yaw_joint_is_one_whose_axis_is_more_vertical_than_0_99():
    from engine.wholebody.ik import _upper_yaw_joint

    model = _tilted_torso(0.995)
    assert _upper_yaw_joint(model, pin.neutral(model), "torso") == "yaw"
    model = _tilted_torso(0.99)  # its axis' z exactly 0.99 (the sqrt is exact here): not vertical enough
    with pytest.raises(RobotError) as e:
        _upper_yaw_joint(model, pin.neutral(model), "torso")
    assert e.value.field == "posture.torso_frame" and "no joint with a vertical axis" in e.value.message
