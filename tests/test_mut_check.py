"""``robot check``'s rules judged whole by mutation testing (issue 18): each family's walk at the
robot's own limit, the problems a walk's IK result gives (named by the family's key, with the
evidence), the walk handed to the IK as the pipeline moves it, and the one-line summary. The IK and
the planner are recorded or stubbed: no walk is solved here."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

import engine.planning.footsteps as footsteps
import engine.wholebody.ik as ik_module
from engine.errors import IKError
from engine.identification.dataset import SLOW_PHASES, WIDTH_RANGE
from engine.robots import check


@pytest.fixture
def planned(monkeypatch):
    calls = []

    def plan_walk(params, steps, stride=0.2, width=None, turn=0.0, lateral=0.0, timing=None, **kw):
        calls.append(
            dict(params=params, steps=steps, stride=stride, width=width, turn=turn, lateral=lateral, timing=timing)
        )
        return len(calls)

    monkeypatch.setattr(footsteps, "plan_walk", plan_walk)
    return calls


@pytest.mark.parametrize("family", ["forward", "backward", "sideways", "turn", "slow"])
def test_each_family_walks_at_the_robot_s_own_limit(talos, planned, family):
    params = talos.params
    lim, env = params.limits, params.envelope
    assert check.family_walk(params, family) == 1
    (call,) = planned
    assert call["params"] is params and call["steps"] == check.STEPS
    fastest = (env.min_single_support, env.min_double_support)
    want = {
        "forward": dict(stride=lim.max_forward, turn=0.0, lateral=0.0, width=None),
        "backward": dict(stride=-lim.max_backward, turn=0.0, lateral=0.0, width=None),
        "sideways": dict(stride=0.0, turn=0.0, lateral=lim.max_lateral - params.foot_spacing, width=None),
        "turn": dict(stride=0.0, turn=lim.max_yaw, lateral=0.0, width=None),
        "slow": dict(
            stride=0.5 * lim.max_forward,
            turn=0.0,
            lateral=0.0,
            width=max(params.foot_spacing * WIDTH_RANGE[1], lim.min_lateral),
        ),
    }[family]
    assert {k: call[k] for k in want} == pytest.approx(want)
    timing = (call["timing"].single_support, call["timing"].double_support)
    # the envelope's shortest phases, or the identification's slowest for the slow family
    assert timing == ((SLOW_PHASES[0][1], SLOW_PHASES[1][1]) if family == "slow" else fastest)


def test_a_sideways_walk_of_a_robot_whose_spacing_exceeds_its_lateral_limit_does_not_cross_its_feet(talos, planned):
    params = dataclasses.replace(talos.params, foot_spacing=talos.params.limits.max_lateral + 0.05)
    check.family_walk(params, "sideways")
    assert planned[0]["lateral"] == 0.0


def test_an_unknown_family_is_refused_with_the_known_ones(talos):
    with pytest.raises(ValueError) as e:
        check.family_walk(talos.params, "hop")
    assert str(e.value) == "unknown family 'hop'; known: forward, backward, sideways, turn, slow"


def test_a_walk_s_problem_names_its_family_s_key_and_the_evidence(talos, monkeypatch):
    """The IK's error becomes its family's problem; a limited walk names the joints at a limit, the
    first limited sample and their count."""
    model = talos.model
    knee = talos.leg_joints["right"][3]
    i_knee = model.idx_qs[model.getJointId(knee)]
    hip = talos.leg_joints["left"][0]
    i_hip = model.idx_qs[model.getJointId(hip)]
    q = np.tile(talos.q_init, (5, 1))
    q[2, i_knee] = model.upperPositionLimit[i_knee]  # at its stop in a limited sample
    q[3, i_hip] = model.lowerPositionLimit[i_hip]
    q[0, i_hip] = model.upperPositionLimit[i_hip]  # at a stop where no limit was active: not reported
    limited = np.array([False, False, True, True, False])
    results = {
        "forward": SimpleNamespace(limited=np.zeros(5, dtype=bool), q=q),
        "backward": IKError("whole-body IK at sample 9: out of reach", sample=9, residual=1.0),
        "sideways": SimpleNamespace(limited=limited, q=q),
    }
    monkeypatch.setattr(check, "FAMILY_WALKS", {f: check.FAMILY_WALKS[f] for f in results})
    handed = []
    monkeypatch.setattr(check, "family_walk", lambda params, family: handed.append(params) or family)

    def family_ik(robot, family):
        handed.append(robot)
        r = results[family]
        if isinstance(r, Exception):
            raise r
        return r

    monkeypatch.setattr(check, "family_ik", family_ik)
    problems = check.family_problems(talos)
    # each family's walk planned with the robot's parameters, and walked by the IK of the robot itself
    assert len(handed) == 2 * len(results) and all(x is y for x, y in zip(handed, [talos.params, talos] * 3))
    assert [(p.key, p.message) for p in problems] == [
        (
            "step_limits.max_backward",
            "backward walk at step_limits.max_backward: whole-body IK at sample 9: out of reach",
        ),
        (
            "step_limits.max_lateral",
            f"sideways walk at step_limits.max_lateral: whole-body IK at sample 2 needs {', '.join(sorted([hip, knee]))}"
            " at its limit (2 samples; the pelvis yields there): narrow step_limits.max_lateral",
        ),
    ]


@pytest.mark.parametrize("side", ["low", "high"])
def test_a_half_sitting_joint_near_either_limit_is_reported_with_its_value_and_limits(talos, monkeypatch, side):
    monkeypatch.setattr(check, "FAMILY_WALKS", {})
    model = talos.model
    name = talos.leg_joints["right"][1]
    i = model.idx_qs[model.getJointId(name)]
    lo, hi = model.lowerPositionLimit[i], model.upperPositionLimit[i]
    q = talos.q_init.copy()
    q[i] = lo + 0.5 * check.MARGIN if side == "low" else hi - 0.5 * check.MARGIN
    (problem,) = check.family_problems(dataclasses.replace(talos, q_init=q))
    assert problem == check.Problem(
        "posture.bend",
        f"half-sitting posture: {name} = {q[i]:.4f} rad is within {check.MARGIN} rad of its limits "
        f"[{lo:.4f}, {hi:.4f}]: bend the legs differently",
    )
    q[i] = lo + 2 * check.MARGIN if side == "low" else hi - 2 * check.MARGIN
    assert check.family_problems(dataclasses.replace(talos, q_init=q)) == []


def test_the_family_s_walk_reaches_the_ik_as_the_pipeline_moves_it(talos, monkeypatch):
    """The cart-table pattern's CoM at the robot's height, the timeline's feet and footsteps, the
    pipeline's yaw compensation and the plan's sampling period."""
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk
    from engine.planning.timeline import build_timeline
    from engine.wholebody.pipeline import YAW_COMPENSATION

    plan = plan_walk(talos.params, 2, 0.1)
    seen = {}

    def solve_ik(robot, com, feet, **kw):
        seen.update(robot=robot, com=com, feet=feet, **kw)
        return "ik"

    monkeypatch.setattr(ik_module, "solve_ik", solve_ik)
    assert check.family_ik(talos, plan) == "ik"
    pattern = generate(plan, talos, "cart_table")
    tl = build_timeline(plan, talos.params)
    assert seen["robot"] is talos
    assert np.allclose(seen["com"][:, :2], pattern.com[:, :2], atol=1e-12)
    assert np.all(seen["com"][:, 2] == talos.params.com_height)
    assert all(np.array_equal(seen["feet"][s], tl.feet[s]) for s in ("left", "right"))
    assert np.array_equal(seen["footstep_index"], tl.footstep_index)
    assert seen["yaw_compensation"] is YAW_COMPENSATION and seen["sampling_period"] == plan.sampling_period


def test_the_summary_line_states_the_robot_s_figures(talos):
    p, lim = talos.params, talos.params.limits
    line = check.summary(talos)
    for part in (
        f"{p.name}: {talos.mass:.1f} kg",
        f"CoM {p.com_height:.3f} m above the soles",
        f"soles {p.foot_spacing:.3f} m apart",
        f"sole {p.sole.length:.3f} x {p.sole.width:.3f} m",
        f"steps forward {lim.max_forward:.3f} m, backward {lim.max_backward:.3f} m",
        f"lateral {lim.min_lateral:.3f}..{lim.max_lateral:.3f} m, yaw {lim.max_yaw:.2f} rad",
        f"timing {p.envelope.min_single_support:g} s / {p.envelope.min_double_support:g} s",
        f"{talos.model.nq - 7} joints",
    ):
        assert part in line, part
