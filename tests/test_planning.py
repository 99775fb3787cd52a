"""Footstep plans, their validation and what they imply sample by sample."""

import math

import numpy as np
import pytest

from engine.errors import PlanError
from engine.planning.footsteps import (
    Footstep,
    FootstepPlan,
    Timing,
    footsteps_from_json,
    make_plan,
    plan_walk,
    validate_plan,
)
from engine.planning.timeline import DOUBLE, blend, build_timeline, signed_distance, swing_height
from engine.robots.params import TALOS

W = TALOS.foot_spacing


def start():
    return [Footstep("right", 0.0, -W / 2), Footstep("left", 0.0, W / 2)]


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(steps=10, stride=0.2),
        dict(steps=8, stride=0.0, turn=0.3),
        dict(steps=8, stride=0.15, turn=-0.2),
        dict(steps=6, stride=-0.1),
        dict(steps=6, stride=0.0, lateral=0.04),
        dict(steps=1, stride=0.1),
    ],
)
def test_walk_commands_give_valid_alternating_plans(kwargs):
    plan = plan_walk(TALOS, **kwargs)
    assert plan.n_steps == kwargs["steps"]
    sides = [f.side for f in plan.footsteps]
    assert all(a != b for a, b in zip(sides, sides[1:]))
    validate_plan(plan, TALOS)


def test_turning_in_place_turns_by_the_command():
    # the left foot leads a left turn, the right one closes in: the walk turns `turn` every two steps
    plan = plan_walk(TALOS, steps=8, stride=0.0, turn=0.25)
    last = plan.footsteps[-1]
    assert last.yaw == pytest.approx(4 * 0.25)
    # the feet end side by side, parallel, at least the foot spacing apart, around the start point
    a, b = plan.footsteps[-2], plan.footsteps[-1]
    assert a.yaw == pytest.approx(b.yaw)
    assert math.hypot(a.x - b.x, a.y - b.y) >= W - 1e-12
    assert math.hypot(0.5 * (a.x + b.x), 0.5 * (a.y + b.y)) < 0.02


@pytest.mark.parametrize(
    "steps, reason",
    [
        ([Footstep("left", 0, W / 2)], "at least the two"),
        (start() + [Footstep("left", 0.2, W / 2)], "alternate"),
        (start() + [Footstep("right", 0.6, -W / 2)], "ahead"),
        (start() + [Footstep("right", -0.5, -W / 2)], "behind"),
        (start() + [Footstep("right", 0.1, W / 2 - 0.05)], "keep the feet apart"),
        (start() + [Footstep("right", 0.1, -0.6)], "beside"),
        (start() + [Footstep("right", 0.1, -W / 2, 0.8)], "turns"),
        (start() + [Footstep("right", float("nan"), -W / 2)], "finite"),
        (start() + [Footstep("right", 0.1, -W / 2, float("inf"))], "finite"),
    ],
)
def test_invalid_plans_are_refused_with_their_reason(steps, reason):
    with pytest.raises(PlanError, match=reason) as e:
        make_plan(steps, TALOS)
    if len(steps) > 2:
        assert e.value.footstep == len(steps) - 1
        assert e.value.field.startswith(f"footsteps[{len(steps) - 1}]")


def test_bounded_number_of_samples():
    with pytest.raises(PlanError, match="samples"):
        plan_walk(TALOS, steps=200, stride=0.1, timing=Timing(single_support=4.0, double_support=2.0))


@pytest.mark.parametrize(
    "timing, ts, field",
    [
        (Timing(single_support=0.0), 0.005, "timing.single_support"),
        (Timing(single_support=0.8033), 0.005, "timing.single_support"),
        (Timing(double_support=-0.1), 0.005, "timing.double_support"),
        (Timing(), 0.0, "sampling_period"),
        (Timing(), float("nan"), "sampling_period"),
    ],
)
def test_bad_timing_is_refused(timing, ts, field):
    with pytest.raises(PlanError) as e:
        plan_walk(TALOS, steps=3, stride=0.1, timing=timing, sampling_period=ts)
    assert e.value.field == field


@pytest.mark.parametrize("bad", [0, -3, 2.5, "4", True, 1000])
def test_bad_step_counts_are_refused(bad):
    with pytest.raises(PlanError) as e:
        plan_walk(TALOS, steps=bad)
    assert e.value.field == "walk.steps"


@pytest.mark.parametrize(
    "data, field",
    [
        ({"steps": []}, "footsteps"),
        ("x", "footsteps"),
        ([{"side": "up", "x": 0, "y": 0}], "footsteps[0].side"),
        ([{"side": "left", "y": 0}], "footsteps[0].x"),
        ([{"side": "left", "x": "a", "y": 0}], "footsteps[0].x"),
        ([{"side": "left", "x": 0}], "footsteps[0].y"),
        ([{"side": "left", "x": 0, "y": float("nan")}], "footsteps[0].y"),
        ([{"side": "left", "x": 0, "y": 0, "yaw": "a"}], "footsteps[0].yaw"),
        ([{"side": "left", "x": 0, "y": 0}, 3], "footsteps[1]"),
        ({"footsteps": "x"}, "footsteps"),
    ],
)
def test_footstep_json_errors_name_the_field(data, field):
    with pytest.raises(PlanError) as e:
        footsteps_from_json(data)
    assert e.value.field == field and field.split(".")[0].split("[")[0] in e.value.message
    if "[" in field:  # a number's own error (_finite) names the field only
        assert e.value.footstep in (None, int(field.split("[")[1].split("]")[0]))


def test_footstep_json_values_pass_through():
    assert footsteps_from_json(
        [{"side": "left", "x": 1.5, "y": -2, "yaw": 0.25}, {"side": "right", "x": 0, "y": 0}]
    ) == [Footstep("left", 1.5, -2.0, 0.25), Footstep("right", 0.0, 0.0, 0.0)]


@pytest.mark.parametrize(
    "command, field",
    [
        (dict(stride=float("nan")), "walk.stride"),
        (dict(turn=float("inf")), "walk.turn"),
        (dict(lateral="a"), "walk.lateral"),
        (dict(width=0.0), "walk.width"),
        (dict(width=-0.1), "walk.width"),
        (dict(width="w"), "walk.width"),
        (dict(start=(0.0, float("nan"), 0.0)), "walk.start"),
    ],
)
def test_walk_command_errors_name_the_field(command, field):
    with pytest.raises(PlanError) as e:
        plan_walk(TALOS, 2, **command)
    assert e.value.field == field and field in e.value.message


def test_walk_command_steps_bound_is_inclusive():
    from engine.planning.footsteps import check_walk_command

    assert check_walk_command(TALOS, 200, 0.2, None, 0.0, 0.0) == (0.2, TALOS.foot_spacing, 0.0, 0.0)
    with pytest.raises(PlanError, match="200") as e:
        check_walk_command(TALOS, 201, 0.2, None, 0.0, 0.0)
    assert e.value.field == "walk.steps"


def test_footstep_json_accepts_list_and_object():
    fs = [f.to_dict() for f in start()]
    assert footsteps_from_json(fs) == footsteps_from_json({"footsteps": fs}) == start()


@pytest.fixture(scope="module")
def timeline():
    return build_timeline(plan_walk(TALOS, steps=6, stride=0.2, turn=0.1), TALOS)


def test_reference_is_continuous_and_inside_the_support(timeline):
    jumps = np.linalg.norm(np.diff(timeline.zmp_reference, axis=0), axis=1)
    # the quintic blend peaks at 15/8 of the mean speed over the double support
    fs = timeline.plan.footsteps
    d = max(math.hypot(a.x - b.x, a.y - b.y) for a, b in zip(fs, fs[1:]))
    n_ds = round(timeline.plan.timing.double_support / timeline.plan.sampling_period)
    assert jumps.max() < 15 / 8 * d / n_ds + 1e-4
    assert timeline.support_margin(timeline.zmp_reference).min() > 0.03


def test_single_support_reference_is_the_stance_sole_centre(timeline):
    plan = timeline.plan
    for ft in timeline.footstep_timing[2:]:
        k = int(round(0.5 * (ft.lift_off + ft.touch_down) / plan.sampling_period))
        stance = plan.footsteps[ft.index - 1]
        c, s = math.cos(stance.yaw), math.sin(stance.yaw)
        centre = stance.position() + TALOS.sole.center_x * np.array([c, s])
        assert np.allclose(timeline.zmp_reference[k], centre, atol=1e-12)
        assert timeline.phase[k] != DOUBLE


def test_swing_foot_leaves_and_lands_with_zero_velocity_and_acceleration(timeline):
    ts = timeline.plan.sampling_period
    for ft in timeline.footstep_timing[2:]:
        side = timeline.plan.footsteps[ft.index].side
        k0, k1 = int(round(ft.lift_off / ts)), int(round(ft.touch_down / ts))
        traj = timeline.feet[side]
        for k in (k0, k1):
            v = (traj[k + 1] - traj[k - 1]) / (2 * ts)
            a = (traj[k + 1] - 2 * traj[k] + traj[k - 1]) / ts**2
            assert np.abs(v).max() < 1e-3 and np.abs(a).max() < 2.0
        target = timeline.plan.footsteps[ft.index]
        assert np.allclose(traj[k1], [target.x, target.y, 0.0, target.yaw], atol=1e-12)
        assert traj[(k0 + k1) // 2, 2] == pytest.approx(TALOS.step_height, rel=1e-3)


def test_each_foot_stands_on_its_footstep_between_its_swings(timeline):
    """Outside its swings a foot is exactly where it last landed (its start footstep before the first), to the
    plan's end: the timeline writes each standing interval once (not to the walk's end at every step)."""
    plan, ts = timeline.plan, timeline.plan.sampling_period
    for side in ("left", "right"):
        traj = timeline.feet[side]
        swings = [ft for ft in timeline.footstep_timing[2:] if plan.footsteps[ft.index].side == side]
        start = next(i for i in (0, 1) if plan.footsteps[i].side == side)
        standing = [(0, start)] + [(int(round(ft.touch_down / ts)), ft.index) for ft in swings]
        ends = [int(round(ft.lift_off / ts)) for ft in swings] + [timeline.n_samples]
        for (k0, i), k1 in zip(standing, ends):
            f = plan.footsteps[i]
            assert k1 > k0
            assert np.allclose(traj[k0:k1], [f.x, f.y, 0.0, f.yaw], atol=1e-12, rtol=0)


def test_blend_and_height_profiles():
    tau = np.linspace(0, 1, 1001)
    s = blend(tau)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) >= 0)
    h = swing_height(tau, 0.05)
    assert h.max() == pytest.approx(0.05)


def test_signed_distance_of_a_square():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=float)
    d = signed_distance(np.array([[0.5, 0.5], [0.9, 0.5], [2.0, 0.5], [2.0, 2.0]]), sq)
    assert np.allclose(d, [0.5, 0.1, -1.0, -math.sqrt(2)])


def test_plan_duration_and_samples():
    plan = plan_walk(TALOS, steps=10, stride=0.2, timing=Timing(0.8, 0.2, 1.6, 1.6))
    assert plan.duration() == pytest.approx(1.6 + 10 * 1.0 - 0.2 + 1.6)
    assert plan.n_samples() == round(plan.duration() / 0.005) + 1
    assert FootstepPlan(tuple(start())).n_samples() == round(3.2 / 0.005) + 1


# ----------------------------------------------------------------------------- step limits, at their edge
# Every probe is read from the robot's own limits (TALOS.limits), so that the tests follow limits
# derived otherwise (e.g. min_lateral from the sole); DELTA is far above the 1e-12 slack of the checks.
DELTA = 1e-6  # [m] or [rad]: a micrometre past a limit is past it


def _one_step(
    side: str, fwd: float, lat: float, dyaw: float, heading: float = 0.7, origin=(1.3, -0.4)
) -> list[Footstep]:
    """The starting feet, ``W`` apart, then one step of ``side`` at (fwd, lat, dyaw) in the stance foot's frame.

    ``lat`` is measured towards the stepping side, as the limits are; the whole plan is turned by
    ``heading`` and moved to ``origin``, so that the stance foot's frame is not the world's.
    """
    other = "right" if side == "left" else "left"
    sgn = 1.0 if side == "left" else -1.0
    local = [Footstep(side, 0.0, sgn * W), Footstep(other, 0.0, 0.0), Footstep(side, fwd, sgn * lat, dyaw)]
    c, s = math.cos(heading), math.sin(heading)
    return [
        Footstep(f.side, origin[0] + c * f.x - s * f.y, origin[1] + s * f.x + c * f.y, f.yaw + heading) for f in local
    ]


def _probes():
    lim = TALOS.limits
    wide = 0.5 * (lim.min_lateral + lim.max_lateral)  # a turning sole far from the other one
    # name: (fwd, lat, dyaw) of a step at the limit, given the offset d past it (d < 0: inside)
    return {
        "max_forward": lambda d: (lim.max_forward + d, W, 0.0),
        "max_backward": lambda d: (-(lim.max_backward + d), W, 0.0),
        "min_lateral": lambda d: (0.0, lim.min_lateral - d, 0.0),
        "max_lateral": lambda d: (0.0, lim.max_lateral + d, 0.0),
        "max_yaw_left": lambda d: (0.0, wide, lim.max_yaw + d),
        "max_yaw_right": lambda d: (0.0, wide, -(lim.max_yaw + d)),
    }


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("limit", list(_probes()))
def test_a_step_just_inside_each_limit_is_accepted_and_just_past_it_refused(limit, side):
    probe = _probes()[limit]
    for d in (-DELTA, 0.0):  # inside, and on the limit itself
        make_plan(_one_step(side, *probe(d)), TALOS)
    with pytest.raises(PlanError) as e:
        make_plan(_one_step(side, *probe(DELTA)), TALOS)
    assert e.value.footstep == 2 and e.value.field.startswith("footsteps[2]")
    if limit.startswith("max_yaw"):
        assert e.value.field == "footsteps[2].yaw"


@pytest.mark.parametrize(
    "limit, command",
    [
        ("max_forward", lambda lim, d: dict(stride=lim.max_forward + d)),
        ("max_backward", lambda lim, d: dict(stride=-(lim.max_backward + d))),
        ("min_lateral", lambda lim, d: dict(stride=0.1, width=lim.min_lateral - d)),
        ("max_lateral", lambda lim, d: dict(stride=0.1, width=lim.max_lateral + d)),
        ("max_yaw_left", lambda lim, d: dict(stride=0.0, turn=lim.max_yaw + d)),
        ("max_yaw_right", lambda lim, d: dict(stride=0.0, turn=-(lim.max_yaw + d))),
    ],
)
def test_a_walk_command_at_each_limit_is_accepted_and_just_past_it_refused(limit, command):
    lim = TALOS.limits
    plan = plan_walk(TALOS, 3, **command(lim, -DELTA))
    assert plan.n_steps == 3
    with pytest.raises(PlanError) as e:
        plan_walk(TALOS, 3, **command(lim, DELTA))
    assert e.value.footstep is not None and e.value.field.startswith(f"footsteps[{e.value.footstep}]")
    if limit.startswith("max_yaw"):
        assert e.value.field.endswith(".yaw")


def test_the_two_starting_feet_alone_are_a_plan_and_are_checked_as_steps():
    assert make_plan(start(), TALOS).n_steps == 0
    lim = TALOS.limits
    close = [
        Footstep("right", 0.0, -0.5 * (lim.min_lateral - DELTA)),
        Footstep("left", 0.0, 0.5 * (lim.min_lateral - DELTA)),
    ]
    with pytest.raises(PlanError) as e:
        make_plan(close, TALOS)
    assert e.value.field == "footsteps[1]" and e.value.footstep == 1
    with pytest.raises(PlanError) as e:
        make_plan([Footstep("right", 0.0, -W / 2), Footstep("right", 0.0, W / 2)], TALOS)
    assert e.value.field == "footsteps[1].side"


@pytest.mark.parametrize("ts, ok", [(0.001, True), (0.05, True), (0.0009, False), (0.1, False)])
def test_sampling_period_bounds(ts, ok):
    steps = start() + [Footstep("right", 0.1, -W / 2)]
    if ok:
        assert make_plan(steps, TALOS, sampling_period=ts).sampling_period == ts
    else:
        with pytest.raises(PlanError) as e:
            make_plan(steps, TALOS, sampling_period=ts)
        assert e.value.field == "sampling_period"


def test_the_sample_bound_is_inclusive():
    import dataclasses

    plan = plan_walk(TALOS, 2)
    n = plan.n_samples()
    validate_plan(plan, dataclasses.replace(TALOS, max_samples=n))
    with pytest.raises(PlanError) as e:
        validate_plan(plan, dataclasses.replace(TALOS, max_samples=n - 1))
    assert e.value.field == "footsteps" and str(n) in e.value.message
