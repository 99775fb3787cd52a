"""Feasibility from the sole geometry and the walking envelope (engine.planning.feasibility)."""

import dataclasses
import math

import numpy as np
import pytest

from engine.errors import ParameterError, PlanError
from engine.planning import feasibility
from engine.planning.footsteps import Footstep, Timing, make_plan, plan_walk
from engine.planning.timeline import sole_polygon
from engine.robots.params import TALOS, Envelope, RobotParameters, StepLimits, min_lateral_of

W = TALOS.foot_spacing


def polygons_intersect(a: np.ndarray, b: np.ndarray) -> bool:
    """Brute force: two convex polygons intersect unless an edge normal of one separates them."""
    for poly in (a, b):
        for i in range(len(poly)):
            e = poly[(i + 1) % len(poly)] - poly[i]
            n = np.array([-e[1], e[0]])
            if (a @ n).max() < (b @ n).min() or (b @ n).max() < (a @ n).min():
                return False
    return True


def test_min_lateral_is_the_sole_width_plus_the_clearance():
    # TALOS's sole is centred across its frame: side by side the frames need the width + clearance
    assert TALOS.limits.min_lateral == pytest.approx(TALOS.sole.width + TALOS.limits.clearance)
    assert TALOS.limits.min_lateral > 0.12  # the old fixed bound let the soles overlap by 8 mm
    # two parallel soles exactly min_lateral apart are clearance apart: the checks agree with the bound
    f0 = Footstep("right", 0.0, -0.5 * TALOS.limits.min_lateral)
    f1 = Footstep("left", 0.0, 0.5 * TALOS.limits.min_lateral)
    gap = feasibility.separation(
        feasibility.sole_rectangles(feasibility._poses([f1.x], [f1.y], [0.0], [1.0]), TALOS),
        feasibility.sole_rectangles(feasibility._poses([f0.x], [f0.y], [0.0], [-1.0]), TALOS),
    )
    assert gap[0] == pytest.approx(TALOS.limits.clearance)


def test_a_stated_min_lateral_below_the_sole_geometry_is_refused():
    with pytest.raises(ParameterError, match="min_lateral"):
        RobotParameters("r", 0.8, TALOS.sole, 0.17, limits=StepLimits(min_lateral=0.12))
    ok = RobotParameters("r", 0.8, TALOS.sole, 0.17, limits=StepLimits(min_lateral=0.2))
    assert ok.limits.min_lateral == 0.2
    assert min_lateral_of(TALOS.sole, 0.0) == pytest.approx(TALOS.sole.width)


def test_separation_agrees_with_a_brute_force_intersection_test():
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = Footstep("left", *rng.uniform(-0.2, 0.2, 2), rng.uniform(-1, 1))
        b = Footstep("right", *rng.uniform(-0.2, 0.2, 2), rng.uniform(-1, 1))
        gap = feasibility.separation(
            feasibility.sole_rectangles(feasibility._poses([a.x], [a.y], [a.yaw], [1.0]), TALOS),
            feasibility.sole_rectangles(feasibility._poses([b.x], [b.y], [b.yaw], [-1.0]), TALOS),
        )[0]
        assert (gap <= 0) == polygons_intersect(sole_polygon(a, TALOS), sole_polygon(b, TALOS))


def test_overlapping_soles_at_the_start_are_refused():
    # sole frames 0.13 m apart: what a 0.04 m sideways command used to plan; the soles overlap by 8 mm
    with pytest.raises(PlanError, match="clearance") as e:
        make_plan(
            [Footstep("right", 0.0, -0.065), Footstep("left", 0.0, 0.065)],
            dataclasses.replace(TALOS, limits=StepLimits(min_lateral=0.148, clearance=0.01)),
        )
    assert e.value.footstep == 1 or "beside" in e.value.message


def test_a_toe_in_touch_down_that_meets_the_other_sole_is_refused():
    # the right foot turns 0.3 rad toe-in beside the left one (what the old centre-line planner
    # did when turning in place): its toe comes 5.5 mm from the left sole; the lateral bound
    # (0.17 m) and the yaw bound pass, the geometry does not
    start = [Footstep("right", 0.0, -W / 2), Footstep("left", 0.0, W / 2)]
    with pytest.raises(PlanError, match="clearance") as e:
        make_plan([*start, Footstep("right", 0.0, -W / 2, 0.3)], TALOS)
    assert e.value.footstep == 2
    assert e.value.field == "footsteps[2]"
    assert "touch-down" in e.value.message and "5.5 mm" in e.value.message
    # toe-out swings the heel in: 2.6 mm
    with pytest.raises(PlanError, match="2.6 mm"):
        make_plan([*start, Footstep("right", 0.0, -W / 2, -0.3)], TALOS)
    # a bare 0.3 rad lead about the centre meets the other heel: the walk planner places it wider
    bare = Footstep("left", -0.5 * W * math.sin(0.3), 0.5 * W * math.cos(0.3), 0.3)
    with pytest.raises(PlanError, match="overlapping"):
        make_plan([start[1], start[0], bare], TALOS)
    make_plan(plan_walk(TALOS, steps=3, stride=0.0, turn=0.3).footsteps, TALOS)


def test_a_swing_through_the_stance_foot_is_refused():
    # both ends of the swing are clear of the stance sole, the straight path between them is not
    fs = [Footstep("right", -0.4, 0.0), Footstep("left", 0.0, W / 2), Footstep("right", 0.4, 0.0)]
    with pytest.raises(PlanError, match="during its swing from footsteps\\[0\\]") as e:
        feasibility.check_soles(fs, TALOS)
    assert e.value.footstep == 2
    assert feasibility.swing_gap((-0.4, 0.0, 0.0, -1.0), (0.4, 0.0, 0.0, -1.0), (0.0, W / 2, 0.0, 1.0), TALOS) < 0


def test_a_walk_command_too_narrow_for_the_soles_is_refused():
    with pytest.raises(PlanError, match="keep the feet apart|clearance") as e:
        plan_walk(TALOS, steps=4, stride=0.1, width=0.13)
    assert e.value.footstep is not None


@pytest.mark.parametrize(
    "kw",
    [
        dict(stride=0.0, lateral=0.1),
        dict(stride=0.0, lateral=-0.1),
        dict(stride=0.0, turn=0.3),
        dict(stride=0.0, turn=-0.3),
        dict(stride=0.1, lateral=0.05, turn=0.2),
        dict(stride=-0.1, turn=-0.2),
    ],
)
def test_walk_commands_lead_with_the_foot_on_the_side_of_motion_and_never_cross(kw):
    plan = plan_walk(TALOS, steps=8, timing=Timing(0.7, 0.15), **kw)
    fs = plan.footsteps
    lead = "left" if kw.get("lateral", 0) > 0 or (kw.get("lateral", 0) == 0 and kw.get("turn", 0) > 0) else "right"
    assert fs[2].side == lead
    for i in range(1, len(fs)):
        a, b = fs[i - 1], fs[i]
        # b in a's frame: the left foot stays left of the right one by at least min_lateral
        c, s = math.cos(a.yaw), math.sin(a.yaw)
        lat = -s * (b.x - a.x) + c * (b.y - a.y)
        assert (lat if b.side == "left" else -lat) >= TALOS.limits.min_lateral - 1e-9
        # never toe-in: the left foot's yaw is never behind the right one's in a left turn (and mirrored)
        dyaw = (b.yaw - a.yaw) * (1 if b.side == "left" else -1)
        assert dyaw >= -1e-9 or kw.get("turn", 0) == 0
    feasibility.check_soles(fs, TALOS)
    # the walk moves `lateral` and turns `turn` every two steps; the last step closes the feet
    a, b = fs[-2], fs[-1]
    assert a.yaw == pytest.approx(b.yaw)
    assert b.yaw == pytest.approx(kw.get("turn", 0.0) * 4)  # 8 steps: 4 leading ones, each closed by the next


def test_envelope_timing_is_a_bound_named_in_the_error():
    env = TALOS.envelope
    plan_walk(TALOS, steps=4, stride=0.1, timing=Timing(env.min_single_support, env.min_double_support))
    with pytest.raises(PlanError, match="envelope") as e:
        plan_walk(TALOS, steps=4, stride=0.1, timing=Timing(env.min_single_support - 0.05, 0.2))
    assert e.value.field == "timing.single_support"
    with pytest.raises(PlanError, match="envelope") as e:
        plan_walk(TALOS, steps=4, stride=0.1, timing=Timing(0.8, env.min_double_support - 0.05))
    assert e.value.field == "timing.double_support"


def test_envelope_speed_is_a_bound_named_in_the_error():
    # the envelope's corner passes; with a slower envelope the same walk is refused at its first step
    env = TALOS.envelope
    fast = Timing(env.min_single_support, env.min_double_support)
    plan_walk(TALOS, steps=10, stride=TALOS.limits.max_forward, timing=fast)
    plan_walk(TALOS, steps=10, stride=-TALOS.limits.max_backward, timing=fast)
    plan_walk(TALOS, steps=10, stride=0.0, turn=TALOS.limits.max_yaw, timing=fast)
    plan_walk(TALOS, steps=10, stride=0.0, lateral=TALOS.limits.max_lateral - TALOS.foot_spacing - 0.01, timing=fast)
    first = 0.3 / (2 * (0.7 + 0.15))  # the first step moves its foot one stride over two step periods
    slow = dataclasses.replace(TALOS, envelope=Envelope(max_forward_speed=0.15))
    with pytest.raises(PlanError, match=f"forward at {first:.3f} m/s") as e:
        plan_walk(slow, steps=10, stride=0.3, timing=Timing(0.7, 0.15))
    assert e.value.footstep == 2
    turny = dataclasses.replace(TALOS, envelope=Envelope(max_turn_rate=0.1))
    with pytest.raises(PlanError, match="turning") as e:
        plan_walk(turny, steps=4, stride=0.0, turn=0.3, timing=Timing(0.7, 0.15))
    with pytest.raises(ParameterError):
        Envelope(max_turn_rate=-1.0)


def test_plans_just_past_each_step_limit_are_refused_and_just_inside_accepted():
    lim = TALOS.limits
    timing = Timing(1.0, 0.4)
    start = [Footstep("right", 0.0, -W / 2), Footstep("left", 0.0, W / 2)]
    # (x, y, yaw) of the right foot's step as a function of the factor on the bound
    cases = [
        lambda a: (a * lim.max_forward, -W / 2, 0.0),
        lambda a: (-a * lim.max_backward, -W / 2, 0.0),
        lambda a: (0.0, W / 2 - a * lim.max_lateral, 0.0),
        lambda a: (0.0, W / 2 - lim.min_lateral / a, 0.0),
        lambda a: (0.1, -W / 2 - 0.03, -a * lim.max_yaw),
    ]
    for case in cases:
        make_plan(start + [Footstep("right", *case(0.999))], TALOS, timing)
        with pytest.raises(PlanError) as e:
            make_plan(start + [Footstep("right", *case(1.001))], TALOS, timing)
        assert e.value.footstep == 2


def test_the_service_refuses_overlapping_soles_with_a_422_naming_the_footstep(client):
    fs = [
        {"side": "right", "x": 0.0, "y": -W / 2},
        {"side": "left", "x": 0.0, "y": W / 2},
        {"side": "right", "x": 0.0, "y": -W / 2, "yaw": 0.3},
    ]
    r = client.post("/api/v1/walks", json={"engine": "cart_table", "footsteps": fs})
    assert r.status_code == 422, r.text
    assert "clearance" in r.text and "footsteps[2]" in r.text
    r = client.post("/api/v1/walks", json={"engine": "cart_table", "walk": {"steps": 4, "stride": 0.1, "width": 0.13}})
    assert r.status_code == 422, r.text
    r = client.post(
        "/api/v1/walks",
        json={"engine": "cart_table", "walk": {"steps": 4, "stride": 0.1}, "timing": {"single_support": 0.4}},
    )
    assert r.status_code == 422 and "envelope" in r.text, r.text


@pytest.mark.slow
@pytest.mark.parametrize(
    "kw",
    [
        dict(stride=0.0, lateral=0.1),
        dict(stride=0.0, lateral=-0.1),
        dict(stride=0.0, turn=0.3),
        dict(stride=0.0, turn=-0.3),
    ],
)
def test_sideways_and_turning_in_place_commands_walk_in_mujoco(kw):
    """Short walks (4 steps: two leading, two closing) of TALOS's default engine, simulated."""
    from engine.generate import generate
    from engine.robots.registry import load_robot
    from engine.simulation.pipeline import add_simulation

    robot = load_robot("talos")
    plan = plan_walk(robot.params, steps=4, timing=Timing(0.8, 0.2), **kw)
    pattern = add_simulation(generate(plan, robot, "online1", include={"joints", "multibody"}), robot)
    sim = pattern.extras["simulation"]
    assert pattern.metrics["multibody_support_margin_min"] > 0.0
    assert sim["verdict"] == "walked", (sim["verdict"], sim.get("fall_reason"), sim.get("drift_reason"))
    assert sim["placement_error_max"] < 0.02 and sim["final_drift"]["position"] < 0.03
