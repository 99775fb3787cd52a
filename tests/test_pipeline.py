"""The whole pipeline on the real planner: pattern -> IK -> multi-body ZMP, per robot."""

from pathlib import Path

import numpy as np
import pytest

from engine.errors import ParameterError
from engine.generate import generate
from engine.planning.footsteps import Timing, plan_walk
from engine.robots.params import TALOS
from engine.robots.registry import load_robot
from engine.wholebody.pipeline import SUPPORT_BOUND, support_flags

HRP4C = Path(__file__).resolve().parents[1].parent / "shared" / "robots" / "hrp4c_description"
ROBOTS = [
    "talos",
    pytest.param(
        "hrp4c", marks=pytest.mark.skipif(not HRP4C.is_dir(), reason="HRP-4C description not beside the repo")
    ),
]


@pytest.mark.parametrize("name", ROBOTS)
def test_ten_step_walk_through_ik_and_multibody_zmp(name):
    robot = load_robot(name)
    plan = plan_walk(robot.params, steps=10, stride=0.2, timing=Timing(single_support=0.8, double_support=0.2))
    p = generate(plan, robot, include={"joints", "multibody"})
    m = p.metrics
    assert m["ik_residual_max"] < 1e-10
    assert p.joints.q.shape == (p.n_samples, robot.nq)
    assert list(p.joints.names) == list(robot.joint_names)
    # quaternions of the free flyer stay unit
    assert np.allclose(np.linalg.norm(p.joints.q[:, 3:7], axis=1), 1.0)
    # the multi-body ZMP differs from the cart-table's (what the quadratic model is for) but
    # the cart-table pattern still keeps it inside the support polygon
    assert m["multibody_zmp_error_max"] > m["zmp_error_max"]
    assert m["multibody_support_margin_min"] > 0.0
    j = p.to_json()
    assert len(j["zmp_multibody"]) == p.n_samples and len(j["joints"]["q"]) == p.n_samples
    assert j["flags"] == []  # inside the polygon: nothing flagged
    # computed on the IK's reduced model (the moving joints only): the full model's multi-body ZMP
    from engine.wholebody.zmp import multibody_zmp

    full = multibody_zmp(robot, p.joints.q, p.sampling_period)
    assert np.abs(p.zmp_multibody - full.zmp).max() < 1e-12
    assert np.abs(p.zmp_multibody - p.zmp_reference).max() > 1e-4  # not a copy of the reference


def test_a_multibody_zmp_outside_the_polygon_is_flagged_with_its_bound():
    t = np.arange(6) * 0.005
    assert support_flags(np.full(6, 0.01), t) == []
    (flag,) = support_flags(np.array([0.01, -0.002, -0.0097, -0.001, 0.0, 0.02]), t)
    # how far, when (the worst sample), for how long, and the bound
    assert "9.7 mm outside the support polygon at t = 0.010 s" in flag
    assert "3 samples, 0.015 s" in flag and SUPPORT_BOUND in flag


def test_whole_body_needs_a_robot_model():
    with pytest.raises(ParameterError):
        generate(plan_walk(TALOS, steps=2), TALOS, include={"joints"})
    with pytest.raises(ParameterError):
        generate(plan_walk(TALOS, steps=2), load_robot("talos"), include={"bones"})
