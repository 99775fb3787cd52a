"""engine.planning.footsteps.validate_plan judged whole (docs/results.md "tests", session 9, mut9a): each of its own
checks just inside (accepted) and just past (refused) its bound, the relative ones in a plan turned and moved
anywhere (a step's limits are in the frame of the foot it starts from), each refusal's field, footstep and the
value and bound its message states. The robot's envelope is made wide so that only validate_plan's checks answer."""

from __future__ import annotations

import dataclasses
import math

import pytest

from engine.errors import PlanError
from engine.planning.footsteps import Footstep, FootstepPlan, Timing, validate_plan
from engine.robots.params import TALOS, Envelope

WIDE = dataclasses.replace(
    TALOS,
    envelope=Envelope(0.1, 0.001, 100.0, 100.0, 100.0, 100.0),
)
LIM = WIDE.limits


def _place(fs, theta, dx, dy):
    c, s = math.cos(theta), math.sin(theta)
    return tuple(Footstep(f.side, c * f.x - s * f.y + dx, s * f.x + c * f.y + dy, f.yaw + theta) for f in fs)


def _steps(*rel):
    """Footsteps from the starting pair, each later one given (forward, lateral, dyaw) from the one before it in its
    frame (lateral towards the stepping side)."""
    fs = [Footstep("right", 0.0, -0.1), Footstep("left", 0.0, 0.1)]
    for fwd, lat, dyaw in rel:
        p = fs[-1]
        side = "right" if p.side == "left" else "left"
        sgn = 1.0 if side == "left" else -1.0
        c, s = math.cos(p.yaw), math.sin(p.yaw)
        fs.append(Footstep(side, p.x + c * fwd - s * sgn * lat, p.y + s * fwd + c * sgn * lat, p.yaw + dyaw))
    return fs


def refused(plan, robot=WIDE) -> PlanError:
    with pytest.raises(PlanError) as e:
        validate_plan(plan, robot)
    assert type(e.value) is PlanError  # validate_plan's own refusal, not the envelope's
    return e.value


@pytest.mark.parametrize("theta, dx, dy", [(0.0, 0.0, 0.0), (2.5, 3.0, -1.5), (-math.pi, -40.0, 7.0)])
def test_each_step_limit_holds_at_its_bound_in_the_frame_of_the_foot_it_starts_from(theta, dx, dy):
    lat0 = 0.2
    cases = [
        ((LIM.max_forward, lat0, 0.0), None),
        ((LIM.max_forward + 1e-6, lat0, 0.0), f"ahead of footsteps[1], more than the {LIM.max_forward} m limit"),
        ((-LIM.max_backward, lat0, 0.0), None),
        ((-LIM.max_backward - 1e-6, lat0, 0.0), f"behind footsteps[1], more than the {LIM.max_backward} m limit"),
        ((0.0, LIM.min_lateral, 0.0), None),
        ((0.0, LIM.min_lateral - 1e-6, 0.0), f"beside footsteps[1], less than the {LIM.min_lateral:.3f} m needed"),
        ((0.0, LIM.max_lateral, 0.0), None),
        ((0.0, LIM.max_lateral + 1e-6, 0.0), f"beside footsteps[1], more than the {LIM.max_lateral} m limit"),
        ((0.0, lat0, LIM.max_yaw), None),
        ((0.0, lat0, -LIM.max_yaw - 1e-6), f"rad from footsteps[1], more than the {LIM.max_yaw} rad limit"),
    ]
    for step, refusal in cases:
        fs = _place(_steps(step), theta, dx, dy)
        plan = FootstepPlan(fs, Timing(0.8, 0.2, 1.0, 1.0), 0.01)
        if refusal is None:
            try:
                assert validate_plan(plan, WIDE) is plan
            except PlanError as e:  # the soles may still meet on a turned step: never a step limit then
                assert "limit" not in e.message and "needed" not in e.message, (step, e.message)
            continue
        e = refused(plan)
        assert e.footstep == 2 and e.field == ("footsteps[2].yaw" if step[2] else "footsteps[2]"), (step, e.field)
        assert e.message.startswith("footsteps[2] ") and refusal in e.message, (step, e.message)
        value = f"{abs(step[2]):.3f} rad" if step[2] else f"{abs(step[0] or step[1]):.3f} m"
        assert value in e.message, (value, e.message)


def test_a_swing_further_than_two_longest_steps_is_refused_naming_its_length():
    """Each step within its limits from the footstep before it, the foot's own travel from its previous footstep
    (two steps' forward plus the lateral left over) past 2 max(max_forward, max_lateral): refused at that footstep."""
    far = 2.0 * max(LIM.max_forward, LIM.max_lateral)
    t = Timing(0.8, 0.2, 1.0, 1.0)
    level = _steps((LIM.max_forward, LIM.max_lateral, 0.0), (LIM.max_forward, LIM.max_lateral, 0.0))
    assert math.hypot(level[3].x - level[1].x, level[3].y - level[1].y) == pytest.approx(far)  # at the bound
    assert validate_plan(FootstepPlan(tuple(level), t, 0.01), WIDE)
    fs = _steps((LIM.max_forward, LIM.max_lateral, 0.0), (LIM.max_forward, LIM.min_lateral, 0.0))
    travel = math.hypot(fs[3].x - fs[1].x, fs[3].y - fs[1].y)
    assert travel > far + 1e-3
    e = refused(FootstepPlan(tuple(fs), t, 0.01))
    assert (e.field, e.footstep) == ("footsteps[3]", 3)
    assert e.message == f"footsteps[3] is {travel:.3f} m from the same foot's previous footstep"


def _plan(fs=None, timing=Timing(0.8, 0.2, 1.0, 1.0), ts=0.01):
    return FootstepPlan(tuple(fs or _steps((0.1, 0.2, 0.0), (0.1, 0.2, 0.0))), timing, ts)


@pytest.mark.parametrize("ts", [0.001, 0.05])
def test_the_sampling_period_is_within_1_ms_and_50_ms(ts):
    assert validate_plan(_plan(timing=Timing(0.8, 0.2, 1.0, 1.0), ts=ts), WIDE)
    for bad in (ts * 0.999, ts * 1.001) if ts == 0.001 else (ts * 1.001,):
        if 0.001 <= bad <= 0.05:
            continue
        e = refused(_plan(ts=bad))
        assert e.field == "sampling_period" and "[0.001, 0.05] s" in e.message and str(bad) in e.message


@pytest.mark.parametrize(
    "name, lo, hi",
    [
        ("single_support", 0.1, 5.0),
        ("double_support", 0.0, 5.0),
        ("initial_double_support", 0.1, 10.0),
        ("final_double_support", 0.1, 10.0),
    ],
)
def test_each_phase_is_within_its_bounds_and_a_multiple_of_the_period(name, lo, hi):
    base = Timing(0.8, 0.2, 1.0, 1.0)
    for v in (lo, hi):
        t = dataclasses.replace(base, **{name: v})
        fs = None if (name != "double_support" or v > 0) else _steps((0.1, 0.2, 0.0))  # no double support: one step
        assert validate_plan(_plan(fs, t), WIDE)
    for v in (lo - 0.01, hi + 0.01):
        e = refused(_plan(timing=dataclasses.replace(base, **{name: v})))
        assert e.field == f"timing.{name}" and f"[{lo}, {hi}] s, got {v}" in e.message
    e = refused(_plan(timing=dataclasses.replace(base, **{name: 0.805})))
    assert (
        e.field == f"timing.{name}"
        and e.message == f"timing.{name} = 0.805 s is not a multiple of the sampling period 0.01 s"
    )
    e = refused(_plan(timing=dataclasses.replace(base, **{name: float("nan")})))
    assert e.field == f"timing.{name}" and "finite" in e.message


def test_a_walk_of_more_than_one_step_needs_a_double_support():
    t = Timing(0.8, 0.0, 1.0, 1.0)
    assert validate_plan(_plan(_steps((0.1, 0.2, 0.0)), t), WIDE)
    e = refused(_plan(timing=t))
    assert e.field == "timing.double_support" and "more than one step" in e.message


def test_each_footstep_is_of_a_side_finite_within_1e4_and_the_sides_alternate():
    fs = list(_steps((0.1, 0.2, 0.0)))
    assert validate_plan(_plan(_place(fs, 0.0, 1e4 - 0.2, -1e4 + 0.2)), WIDE)  # far away, within range
    back = _steps((-0.1, 0.2, 0.0))  # x = 0, 0, -0.1: moved by 1e4, the starting feet stand at exactly 1e4
    assert validate_plan(_plan(_place(back, 0.0, 1e4, 0.0)), WIDE)
    e = refused(_plan([*fs[:2], dataclasses.replace(fs[2], side="up")]))
    assert (e.field, e.footstep) == ("footsteps[2].side", 2) and "'up'" in e.message
    for k in ("x", "y", "yaw"):
        e = refused(_plan([*fs[:2], dataclasses.replace(fs[2], **{k: math.inf})]))
        assert (e.field, e.footstep) == (f"footsteps[2].{k}", 2) and "finite" in e.message
    e = refused(_plan([dataclasses.replace(fs[0], x=1e4 + 1), *fs[1:]]))
    assert (e.field, e.footstep) == ("footsteps[0].x", 0) and "(|value| <= 1e4)" in e.message
    e = refused(_plan([dataclasses.replace(fs[0], yaw=-1e4 - 1), *fs[1:]]))
    assert (e.field, e.footstep) == ("footsteps[0].yaw", 0)
    e = refused(_plan([fs[0], fs[1], dataclasses.replace(fs[2], side="left")]))
    assert (e.field, e.footstep) == ("footsteps[2].side", 2)
    assert e.message == "footsteps[2] is a left step after a left one: sides must alternate"
    e = refused(FootstepPlan((fs[0],), Timing(), 0.01))
    assert e.field == "footsteps" and "got 1" in e.message


def test_the_samples_are_bounded_by_the_robots_limit():
    plan = _plan()
    n = plan.n_samples()
    assert validate_plan(plan, dataclasses.replace(WIDE, max_samples=n))
    e = refused(plan, dataclasses.replace(WIDE, max_samples=n - 1))
    assert e.field == "footsteps" and e.message == f"the plan has {n} samples, more than the limit of {n - 1}"
