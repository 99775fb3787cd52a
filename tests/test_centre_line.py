"""The walk command's geometry (engine.planning.footsteps.walk_centre_line, plan_walk): its defining recursion.

Each step advances the centre line by ``stride`` along the mid-step heading, plus the sideways
``lateral`` across it and the turn ``turn`` when the stepping foot is on their side; a footstep lies
``width / 2`` beside its centre-line point, its yaw the heading; the last step closes the feet.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.planning.footsteps import Footstep, centre_line_foot, plan_walk, walk_centre_line
from engine.robots.params import TALOS


def _centre(f: Footstep, width: float) -> np.ndarray:
    """The centre-line point a footstep stands beside (the inverse of centre_line_foot)."""
    sgn = 1.0 if f.side == "left" else -1.0
    return np.array([f.x + sgn * 0.5 * width * math.sin(f.yaw), f.y - sgn * 0.5 * width * math.cos(f.yaw)])


def test_centre_line_foot_is_half_the_width_across_the_heading():
    for side, sgn in (("left", 1.0), ("right", -1.0)):
        f = centre_line_foot(side, 1.0, 2.0, 0.3, 0.2)
        d = np.array([f.x - 1.0, f.y - 2.0])
        assert np.isclose(np.linalg.norm(d), 0.1) and f.yaw == 0.3 and f.side == side
        # to the left of the heading for the left foot: cross(heading, d) > 0
        assert np.isclose(math.cos(0.3) * d[1] - math.sin(0.3) * d[0], sgn * 0.1)


@pytest.mark.parametrize(
    "side, stride, turn, lateral",
    [
        ("left", 0.2, 0.0, 0.0),
        ("left", 0.15, 0.2, 0.0),
        ("right", 0.1, -0.3, 0.0),
        ("left", 0.0, 0.0, 0.05),
        ("right", -0.1, 0.0, -0.04),
        ("left", 0.12, 0.15, 0.03),
        ("right", 0.12, 0.15, 0.03),  # turn and lateral led by the other foot: only its steps carry them
        ("left", 0.0, 0.0, 1.0),  # any sideways step or turn is carried, whatever its size (limits: the validator's)
        ("left", 0.0, 1.0, 0.0),
    ],
)
@pytest.mark.parametrize("steps", [1, 2, 5])
def test_every_step_advances_the_centre_line_by_its_defining_increment(side, stride, turn, lateral, steps):
    width, h0, c0 = 0.17, 0.4, np.array([0.3, -0.2])
    fs = walk_centre_line(side, *c0, h0, steps, stride, width, turn, lateral)
    assert len(fs) == steps
    assert [f.side for f in fs] == [
        side if j % 2 == 0 else ("right" if side == "left" else "left") for j in range(steps)
    ]
    c, h = c0, h0
    for j, f in enumerate(fs):
        leads = f.side == "left"
        closing = j == steps - 1 and steps > 1
        rot = 0.0 if closing or turn == 0.0 or (turn > 0.0) != leads else turn
        lat = 0.0 if closing or lateral == 0.0 or (lateral > 0.0) != leads else lateral
        hm = h + 0.5 * rot
        if not closing:
            c = c + stride * np.array([math.cos(hm), math.sin(hm)]) + lat * np.array([-math.sin(hm), math.cos(hm)])
        h += rot
        assert f.yaw == pytest.approx(h, abs=1e-12)
        assert np.allclose(_centre(f, width), c, atol=1e-12), (j, f)
    if steps > 1:  # the closing step lands beside the previous one: same centre point, same heading
        assert np.allclose(_centre(fs[-1], width), _centre(fs[-2], width), atol=1e-12)
        assert fs[-1].yaw == pytest.approx(fs[-2].yaw, abs=1e-12)


def test_a_centre_line_is_widened_only_given_both_the_robot_and_the_feet():
    args = ("left", 0.0, 0.0, 0.0, 6, 0.0, TALOS.foot_spacing, 0.3, 0.0)  # turning in place: TALOS's heels meet
    plain = walk_centre_line(*args)
    assert walk_centre_line(*args, robot=TALOS) == plain == walk_centre_line(*args, feet={})
    feet = {"left": centre_line_foot("left", 0.0, 0.0, 0.0, TALOS.foot_spacing)}
    feet["right"] = centre_line_foot("right", 0.0, 0.0, 0.0, TALOS.foot_spacing)
    assert walk_centre_line(*args, robot=TALOS, feet=feet) != plain


@pytest.mark.parametrize(
    "turn, lateral, first",
    [
        (0.0, 0.0, "right"),
        (0.2, 0.0, "left"),
        (-0.2, 0.0, "right"),
        (0.0, 0.04, "left"),
        (0.0, -0.04, "right"),
        (-0.2, 0.04, "left"),
        (0.2, -0.04, "right"),
    ],
)
def test_the_first_foot_to_move_is_on_the_side_the_walk_goes_to(turn, lateral, first):
    plan = plan_walk(TALOS, 3, stride=0.1, turn=turn, lateral=lateral)
    assert plan.footsteps[2].side == first and plan.footsteps[0].side == first
    assert plan.footsteps[1].side != first
    # the starting feet stand beside the start, the robot's spacing apart, facing the start heading
    for f in plan.footsteps[:2]:
        assert np.allclose(_centre(f, TALOS.foot_spacing), [0.0, 0.0]) and f.yaw == 0.0


def test_a_walk_turns_by_turn_every_two_steps_and_moves_lateral_every_two():
    n = 4
    plan = plan_walk(TALOS, 2 * n + 1, stride=0.0, turn=0.1)
    assert plan.footsteps[-1].yaw == pytest.approx(n * 0.1, abs=1e-12)
    plan = plan_walk(TALOS, 2 * n + 1, stride=0.0, lateral=0.03)
    c = _centre(plan.footsteps[-1], TALOS.foot_spacing)
    assert np.allclose(c, [0.0, n * 0.03], atol=1e-9)


def test_a_plan_starts_where_it_is_told():
    plan = plan_walk(TALOS, 2, stride=0.1, start=(1.0, -0.5, math.pi / 2))
    for f in plan.footsteps[:2]:
        assert np.allclose(_centre(f, TALOS.foot_spacing), [1.0, -0.5]) and f.yaw == pytest.approx(math.pi / 2)
    assert np.allclose(_centre(plan.footsteps[2], TALOS.foot_spacing), [1.0, -0.4])  # along the heading (+y)


# ------------------------------------------------------------------------------ a plan as a value
def _pose(f: Footstep) -> np.ndarray:
    return np.array([f.x, f.y, f.yaw])


def test_a_moved_footstep_is_the_rigid_motion_turn_about_the_origin_then_shift():
    f = Footstep("left", 0.3, 0.1, 0.2)
    g = f.moved(1.0, -2.0, 0.5)
    c, s = math.cos(0.5), math.sin(0.5)
    assert g.side == "left"
    assert np.allclose(_pose(g), [c * 0.3 - s * 0.1 + 1.0, s * 0.3 + c * 0.1 - 2.0, 0.7])
    assert np.allclose(_pose(Footstep("right", 0.0, 0.0).moved(0.4, 0.5, 1.0)), [0.4, 0.5, 1.0])  # the origin


def test_a_moved_plan_keeps_every_distance_and_relative_yaw_and_stays_valid():
    from engine.planning.footsteps import validate_plan

    plan = plan_walk(TALOS, 5, stride=0.15, turn=0.2, lateral=0.02)
    moved = plan.moved(2.0, -1.0, 1.2)
    assert moved.timing == plan.timing and moved.sampling_period == plan.sampling_period
    assert [f.side for f in moved.footsteps] == [f.side for f in plan.footsteps]
    a, b = np.array([_pose(f) for f in plan.footsteps]), np.array([_pose(f) for f in moved.footsteps])
    da = np.linalg.norm(a[:, None, :2] - a[None, :, :2], axis=2)
    db = np.linalg.norm(b[:, None, :2] - b[None, :, :2], axis=2)
    assert np.allclose(da, db, atol=1e-12) and np.allclose(b[:, 2] - a[:, 2], 1.2)
    assert validate_plan(moved, TALOS) == moved


def test_a_plan_round_trips_through_its_dict():
    from engine.planning.footsteps import FootstepPlan, Timing, footsteps_from_json

    plan = plan_walk(TALOS, 3, stride=0.1, turn=0.1, timing=Timing(0.7, 0.15, 1.0, 0.9), sampling_period=0.01)
    d = plan.to_dict()
    assert set(d) == {"footsteps", "timing", "sampling_period"} and d["sampling_period"] == 0.01
    assert FootstepPlan(tuple(footsteps_from_json(d)), Timing(**d["timing"]), d["sampling_period"]) == plan
    assert footsteps_from_json(d["footsteps"]) == list(plan.footsteps)
    assert plan.footsteps[3].to_dict() == {
        "side": plan.footsteps[3].side,
        "x": plan.footsteps[3].x,
        "y": plan.footsteps[3].y,
        "yaw": plan.footsteps[3].yaw,
    }


@pytest.mark.parametrize(
    "data, field, footstep",
    [
        ([{"side": "left", "x": 0, "y": 0}, 3], "footsteps[1]", 1),
        ([{"side": "left", "x": 0, "y": 0}, {"side": "up", "x": 0, "y": 0}], "footsteps[1].side", 1),
        ([{"side": "left", "y": 0}], "footsteps[0].x", 0),
        ({"steps": []}, "footsteps", None),
        ("left", "footsteps", None),
    ],
)
def test_a_bad_footstep_list_names_the_field_and_the_footstep(data, field, footstep):
    from engine.errors import PlanError
    from engine.planning.footsteps import footsteps_from_json

    with pytest.raises(PlanError) as e:
        footsteps_from_json(data)
    assert e.value.field == field and e.value.footstep == footstep
    assert ("footsteps" in e.value.message) and ("list" in e.value.message or footstep is not None)
