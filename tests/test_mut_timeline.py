"""engine.planning.timeline.build_timeline judged whole (docs/results.md "tests", session 9, mut9a): every field of
the timeline against a second computation written from the module docstring's layout, sample by sample (a loop over
the samples that asks "which phase is this?", not build_timeline's slices), on plans that start and end anywhere,
turn through +/- pi, with off-centre soles, other timings and periods, and with no step at all."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from engine.planning.footsteps import Footstep, FootstepPlan, Timing, plan_walk
from engine.planning.timeline import DOUBLE, LEFT_STANCE, RIGHT_STANCE, build_timeline, signed_distance
from engine.robots.params import TALOS, SoleRectangle


def _s5(t: float) -> float:
    t = min(max(t, 0.0), 1.0)
    return 10 * t**3 - 15 * t**4 + 6 * t**5


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _centre(f: Footstep, robot) -> np.ndarray:
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    cx, cy = robot.sole.center_x, robot.sole.center_y * (1 if f.side == "left" else -1)
    return np.array([f.x + c * cx - s * cy, f.y + s * cx + c * cy])


def _corners(f: Footstep, robot) -> np.ndarray:
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    hx, hy = robot.sole.length / 2, robot.sole.width / 2
    mid = _centre(f, robot)
    return np.array([mid + [c * x - s * y, s * x + c * y] for x in (-hx, hx) for y in (-hy, hy)])


def reference(plan: FootstepPlan, robot):
    """(phase, zmp, footstep index, feet, lift-off / touch-down sample of each footstep), sample by sample."""
    ts, tm, fs = plan.sampling_period, plan.timing, plan.footsteps
    n = plan.n_samples()
    k_init, ss, ds = (round(x / ts) for x in (tm.initial_double_support, tm.single_support, tm.double_support))
    last = len(fs) - 1
    lift = {j: k_init + (j - 2) * (ss + ds) for j in range(2, len(fs))}
    c = [_centre(f, robot) for f in fs]
    phase, zmp, fidx = np.zeros(n, int), np.zeros((n, 2)), np.zeros(n, int)
    for k in range(n):
        if last == 1:  # no step: the middle of the feet throughout
            phase[k], zmp[k], fidx[k] = DOUBLE, (c[0] + c[1]) / 2, 1
        elif k < k_init:  # the middle for the first half, then to the first stance foot
            hold = k_init // 2
            tau = 0.0 if k < hold else (k - hold) / max(k_init - hold, 1)
            phase[k], zmp[k], fidx[k] = DOUBLE, (c[0] + c[1]) / 2 + _s5(tau) * (c[1] - (c[0] + c[1]) / 2), 1
        else:
            j = min(2 + (k - k_init) // (ss + ds), last)
            down = lift[j] + ss
            fidx[k] = j
            if k < down:
                phase[k] = LEFT_STANCE if fs[j - 1].side == "left" else RIGHT_STANCE
                zmp[k] = c[j - 1]
            elif j < last:
                phase[k], zmp[k] = DOUBLE, c[j - 1] + _s5((k - down) / ds) * (c[j] - c[j - 1])
            else:
                move = max(round((n - down) * 0.25), 1)
                phase[k], zmp[k] = DOUBLE, c[j - 1] + _s5((k - down) / move) * ((c[j - 1] + c[j]) / 2 - c[j - 1])
    feet = {}
    for side in ("left", "right"):
        mine = [i for i, f in enumerate(fs) if f.side == side]
        out = np.zeros((n, 4))
        for k in range(n):
            i = mine[0]
            pose = None
            for j in mine[1:]:
                if k >= lift[j] + ss:
                    i = j  # landed on j
                elif k >= lift[j]:
                    a, b = fs[i], fs[j]
                    tau = (k - lift[j]) / ss
                    s = _s5(tau)
                    z = robot.step_height * 64 * tau**3 * (1 - tau) ** 3
                    pose = [a.x + s * (b.x - a.x), a.y + s * (b.y - a.y), z, a.yaw + s * _wrap(b.yaw - a.yaw)]
                    break
                else:
                    break
            out[k] = pose if pose is not None else [fs[i].x, fs[i].y, 0.0, fs[i].yaw]
        feet[side] = out
    return phase, zmp, fidx, feet, lift, ss


def _plans():
    hrp = dataclasses.replace(TALOS, sole=SoleRectangle(0.22, 0.13, 0.015, 0.01), step_height=0.08)
    turning = plan_walk(TALOS, 5, 0.12, turn=0.25, lateral=0.02, sampling_period=0.01)
    return [
        ("straight", plan_walk(TALOS, 3, 0.2, sampling_period=0.01), TALOS),
        ("turning through pi", turning.moved(0.7, -1.2, 2.9), TALOS),
        (
            "off-centre sole",
            dataclasses.replace(turning.moved(-0.3, 0.4, -0.8), timing=Timing(0.6, 0.1, 0.8, 1.0)),
            hrp,
        ),
        ("one step", plan_walk(TALOS, 1, 0.1, sampling_period=0.005, timing=Timing(0.7, 0.15, 0.5, 0.9)), hrp),
        ("no step", FootstepPlan(plan_walk(TALOS, 2).footsteps[:2], Timing(0.8, 0.2, 1.0, 1.3), 0.01), TALOS),
        # the coarsest grid: phases of a few samples (the final move over one sample of its five)
        ("coarse", plan_walk(TALOS, 2, 0.1, sampling_period=0.05, timing=Timing(0.6, 0.1, 0.2, 0.2)), TALOS),
    ]


@pytest.mark.parametrize("name, plan, robot", _plans(), ids=[p[0] for p in _plans()])
def test_the_timeline_is_the_plans_layout_sample_by_sample(name, plan, robot):
    tl = build_timeline(plan, robot)
    phase, zmp, fidx, feet, lift, ss = reference(plan, robot)
    n, ts = plan.n_samples(), plan.sampling_period
    assert tl.plan is plan and tl.n_samples == n
    np.testing.assert_allclose(tl.t, np.arange(n) * ts, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tl.phase, phase)
    np.testing.assert_allclose(tl.zmp_reference, zmp, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(tl.footstep_index, fidx)
    assert set(tl.feet) == {"left", "right"}
    for side in ("left", "right"):
        got, want = tl.feet[side], feet[side]
        assert got.shape == (n, 4)
        np.testing.assert_allclose(got[:, :3], want[:, :3], rtol=0, atol=1e-12, err_msg=side)
        assert np.abs([_wrap(a - b) for a, b in zip(got[:, 3], want[:, 3])]).max() < 1e-12, side
    # every footstep's lift-off and touch-down; the two starting ones stand from t = 0
    want_timing = [(0, 0.0, 0.0), (1, 0.0, 0.0)] + [(j, k * ts, (k + ss) * ts) for j, k in sorted(lift.items())]
    got_timing = [(f.index, f.lift_off, f.touch_down) for f in tl.footstep_timing]
    assert [g[0] for g in got_timing] == [w[0] for w in want_timing]
    np.testing.assert_allclose([g[1:] for g in got_timing], [w[1:] for w in want_timing], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name, plan, robot", _plans(), ids=[p[0] for p in _plans()])
def test_the_support_polygons_are_the_soles_down_one_per_phase_and_cover_the_walk(name, plan, robot):
    tl = build_timeline(plan, robot)
    fs, n, ts = plan.footsteps, plan.n_samples(), plan.sampling_period
    polys = tl.polygons
    assert len(polys) == (1 if plan.n_steps == 0 else 1 + 2 * plan.n_steps)  # initial, then (single, double) per step
    assert polys[0].t_start == 0.0 and polys[-1].t_end == pytest.approx(n * ts)
    for a, b in zip(polys[:-1], polys[1:]):
        assert a.t_end == pytest.approx(b.t_start) and a.t_start < a.t_end
    for k in range(n):
        p = polys[tl.polygon_index[k]]
        assert p.t_start - 1e-9 <= tl.t[k] < p.t_end - 1e-9
    for i, p in enumerate(polys):
        ks = np.flatnonzero(tl.polygon_index == i)
        assert ks.size and len({(tl.phase[k], tl.footstep_index[k]) for k in ks}) == 1  # one phase: one support
        k = ks[0]
        j = tl.footstep_index[k]
        down = [fs[j - 1]] if tl.phase[k] != DOUBLE else [fs[j - 1], fs[j]]
        corners = np.vstack([_corners(f, robot) for f in down])
        v = p.vertices
        # counter-clockwise, every corner of the soles down inside or on it, every vertex one of those corners
        area = 0.5 * np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1])
        assert area > 0
        assert signed_distance(corners, v).min() > -1e-12
        assert np.min(np.linalg.norm(v[:, None, :] - corners[None], axis=2), axis=1).max() < 1e-12
    # the reference is inside the support: at the stance sole's centre, or between the two soles
    assert tl.support_margin(tl.zmp_reference).min() > 0


def test_a_longer_sampling_period_lays_the_same_walk_out_on_fewer_samples():
    plan = plan_walk(TALOS, 2, 0.2, sampling_period=0.005)
    fine, coarse = build_timeline(plan, TALOS), build_timeline(dataclasses.replace(plan, sampling_period=0.01), TALOS)
    assert fine.n_samples == 2 * coarse.n_samples - 1
    np.testing.assert_array_equal(fine.phase[::2], coarse.phase)
    np.testing.assert_allclose(
        [f.touch_down for f in fine.footstep_timing], [f.touch_down for f in coarse.footstep_timing]
    )


def _segment_distance(p, a, b) -> float:
    ab, ap = b - a, p - a
    t = min(max(float(ap @ ab) / float(ab @ ab), 0.0), 1.0)
    return float(np.hypot(*(p - (a + t * ab))))


@pytest.mark.parametrize("theta, scale", [(0.0, 1.0), (0.7, 0.13), (-2.9, 3.0)])
def test_the_signed_distance_to_a_convex_polygon_is_the_nearest_edges_distance_positive_inside(theta, scale):
    """signed_distance judged whole against its definition, point by point: the distance to the nearest edge
    segment, positive inside (every edge's cross product >= 0), negative outside; on an irregular pentagon (edges of
    different lengths, none on an axis), turned and scaled, points inside, outside beside an edge and beyond a corner."""
    base = np.array([[0.0, 0.0], [1.3, 0.2], [1.8, 1.1], [0.9, 1.9], [-0.4, 1.0]])
    c, s = math.cos(theta), math.sin(theta)
    poly = scale * base @ np.array([[c, s], [-s, c]]) + np.array([0.4, -0.2])
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.uniform(-1.0, 2.5, (60, 2)) * scale @ np.array([[c, s], [-s, c]]) + [0.4, -0.2], poly])
    got = signed_distance(pts, poly)
    for p, d in zip(pts, got):
        dist = min(_segment_distance(p, poly[i], poly[(i + 1) % 5]) for i in range(5))
        e = np.roll(poly, -1, axis=0) - poly
        inside = all(e[i, 0] * (p[1] - poly[i, 1]) - e[i, 1] * (p[0] - poly[i, 0]) >= 0 for i in range(5))
        assert d == pytest.approx(dist if inside else -dist, abs=1e-12 * scale)
    assert (got > 0).any() and (got < 0).any()
