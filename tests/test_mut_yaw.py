"""The yaw moment's rules judged whole by mutation testing (issue 18): the needed moment against its
definition (the contact wrench's moment about the ZMP), the double support's shares and capacity
against the corner forces' LP of each sole, and the ratio's cases. No walk, no simulation."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from engine.wholebody.yaw_moment import (
    YawMoment,
    needed_yaw_moment,
    support_shares,
    yaw_capacity,
    yaw_moment_of_wrench,
)
from tests.test_yaw_moment import _corner_lp


def test_the_needed_moment_is_the_contact_wrench_s_vertical_moment_about_the_zmp():
    """n_O = c x f + L' about the origin (gravity acts at the CoM), moved to p on z = 0: n_O - p x f."""
    rng = np.random.default_rng(2)
    n = 5
    mb = SimpleNamespace(
        com=rng.normal(size=(n, 3)) + [0.0, 0.0, 0.8],
        zmp=rng.normal(size=(n, 2)) * 0.1,
        contact_force=rng.normal(size=(n, 3)) * 30.0 + [0.0, 0.0, 500.0],
        angular_momentum_rate=rng.normal(size=(n, 3)),
    )
    moment_o = np.cross(mb.com, mb.contact_force) + mb.angular_momentum_rate
    p = np.c_[mb.zmp, np.zeros(n)]
    assert np.allclose(needed_yaw_moment(mb), (moment_o - np.cross(p, mb.contact_force))[:, 2], atol=1e-12)


def _rot(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize(
    "zmp, left_z, right_z",
    [
        ((0.05, 0.02), 0.0, 0.0),  # double support, off the segment's middle
        ((0.12, 0.15), 0.0, 0.0),  # double support, past the left point: all on the left
        ((-0.02, -0.13), 0.0, 0.0),  # past the right point: all on the right
        ((0.09, 0.1), 0.0, 0.04),  # single support on the left (the right foot in the air)
        ((0.0, -0.1), 0.03, 0.0),  # single support on the right
    ],
)
def test_the_capacity_is_the_shares_corner_force_bounds_moved_to_the_zmp(zmp, left_z, right_z):
    """Each sole on the ground carries w_s f with its CoP at its centre + (p - p_seg), w_left the
    ZMP's place along the segment from the right centre to the left one clipped to [0, 1]; each
    share's bounds (the LP over its corners' friction pyramids, sole frame) moved to p add up."""
    x, y, mu = 0.1, 0.06, 0.7
    yaw = {"left": 0.3, "right": -0.2}
    feet = {
        "left": np.array([[0.1, 0.12, left_z, yaw["left"]]]),
        "right": np.array([[0.0, -0.1, right_z, yaw["right"]]]),
    }
    offsets = {"left": np.array([0.02, 0.01]), "right": np.array([0.02, -0.01])}
    force = np.array([30.0, -20.0, 700.0])
    p = np.array(zmp)
    lo, hi = yaw_capacity(force[None], p[None], feet, offsets, x, y, mu)
    centre = {s: feet[s][0, :2] + _rot(yaw[s])[:2, :2] @ offsets[s] for s in ("left", "right")}
    on = {"left": left_z == 0.0, "right": right_z == 0.0}
    if on["left"] and on["right"]:
        seg = centre["left"] - centre["right"]
        w_left = float(np.clip((p - centre["right"]) @ seg / (seg @ seg), 0.0, 1.0))
    else:
        w_left = 1.0 if on["left"] else 0.0
    w = {"left": w_left, "right": 1.0 - w_left}
    shares = support_shares(p[None], {s: centre[s][None] for s in w}, {s: np.array([on[s]]) for s in w})
    assert {s: float(v[0]) for s, v in shares.items()} == pytest.approx(w, abs=1e-12)
    p_seg = w["left"] * centre["left"] + w["right"] * centre["right"]
    want_lo = want_hi = 0.0
    for s in ("left", "right"):
        if w[s] == 0.0:
            continue
        fs = w[s] * force
        d = np.r_[p - p_seg, 0.0]  # the share's CoP off its centre
        tau = np.cross(d, fs)
        to_sole = _rot(yaw[s]).T
        f_sole, t_sole = to_sole @ fs, to_sole @ tau
        lo_s, hi_s = _corner_lp(f_sole, t_sole, x, y, mu, 1.0), _corner_lp(f_sole, t_sole, x, y, mu, -1.0)
        # about p: the centre's yaw moment plus ((centre - p) x f_s)_z
        arm = np.r_[centre[s] - p, 0.0]
        want_lo += lo_s + np.cross(arm, fs)[2]
        want_hi += hi_s + np.cross(arm, fs)[2]
    assert lo[0] == pytest.approx(want_lo, abs=1e-6) and hi[0] == pytest.approx(want_hi, abs=1e-6)


def test_two_soles_at_one_point_share_the_load_equally():
    """A zero segment gives no position along it: the shares are a half each (not NaN)."""
    centres = {s: np.zeros((1, 2)) for s in ("left", "right")}
    on = {s: np.array([True]) for s in ("left", "right")}
    w = support_shares(np.array([[0.3, 0.1]]), centres, on)
    assert (w["left"][0], w["right"][0]) == (0.5, 0.5)


@pytest.fixture
def wrench_case(talos):
    """TALOS's left sole alone on the ground at the origin, the right one in the air."""
    n = 5
    feet = {"left": np.zeros((n, 4)), "right": np.tile([0.0, -0.2, 0.05, 0.0], (n, 1))}
    centre = talos.params.sole_corners("left").mean(axis=0)
    sole = talos.params.sole
    # the ZMP at the centre, then just past a corner (no capacity), then far outside the sole
    zmp = np.tile(centre, (n, 1))
    zmp[2:] += [0.5 * sole.length + 1e-4, 0.5 * sole.width + 1e-4]
    zmp[4] += [0.05, 0.0]
    force = np.tile([0.0, 0.0, 800.0], (n, 1))
    moment = np.array([12.0, -12.0, 1e-4, 5.0, -5.0])
    return talos, moment, force, zmp, feet


def test_the_capacity_is_on_the_moment_s_side_and_the_ratio_its_share(wrench_case):
    talos, moment, force, zmp, feet = wrench_case
    mu = 0.6
    res = yaw_moment_of_wrench(talos, moment, force, zmp, feet, friction=mu)
    sole = talos.params.sole
    centres = {s: talos.params.sole_corners(s).mean(axis=0) for s in ("left", "right")}
    lo, hi = yaw_capacity(force, zmp, feet, centres, 0.5 * sole.length, 0.5 * sole.width, mu)
    assert res.friction == mu and np.array_equal(res.moment, moment)
    assert res.capacity[0] == hi[0] and res.capacity[1] == -lo[1]  # the bound on the moment's side
    assert res.capacity[0] == pytest.approx(mu * 0.5 * (sole.length + sole.width) * 800.0)
    assert res.ratio[:2] == pytest.approx(12.0 / res.capacity[:2])
    # a CoP at a corner has no capacity: no demand (|n_z| <= NO_MOMENT) is no slip, a demand is inf
    assert np.all(res.capacity[2:] < 0.0) and res.capacity[2] > -0.1
    assert res.ratio[2] == 0.0 and res.ratio[3] == np.inf and res.ratio[4] == np.inf
    assert res.ratio_max == np.inf


def test_the_friction_defaults_to_the_simulation_s(wrench_case):
    from engine.simulation.servo import servo_parameters

    talos, moment, force, zmp, feet = wrench_case
    res = yaw_moment_of_wrench(talos, moment[:2], force[:2], zmp[:2], {s: f[:2] for s, f in feet.items()})
    assert res.friction == servo_parameters(talos).friction
    assert res.ratio_max == pytest.approx(float(res.ratio.max())) and np.isfinite(res.ratio_max)
    empty = YawMoment(np.zeros(0), np.zeros(0), np.zeros(0), 0.5)
    assert empty.ratio_max == 0.0


def test_a_sole_planned_at_the_ground_threshold_is_off_the_ground_as_for_the_feed_forward():
    """ON_GROUND is the feed-forward's CONTACT_HEIGHT and both count a sole on the ground strictly below
    it: a sole planned exactly at it carries nothing, as one lifted well clear."""
    from engine.simulation.feedforward import CONTACT_HEIGHT
    from engine.wholebody.yaw_moment import ON_GROUND

    assert ON_GROUND == CONTACT_HEIGHT

    def capacity(left_z):
        feet = {"left": np.array([[0.0, 0.1, left_z, 0.0]]), "right": np.array([[0.0, -0.1, 0.0, 0.0]])}
        offsets = {"left": np.zeros(2), "right": np.zeros(2)}
        return yaw_capacity(np.array([[0.0, 0.0, 700.0]]), np.array([[0.0, 0.0]]), feet, offsets, 0.1, 0.06, 0.7)

    at, clear, down = capacity(ON_GROUND), capacity(0.05), capacity(0.0)
    assert (at[0][0], at[1][0]) == (clear[0][0], clear[1][0])
    assert (down[0][0], down[1][0]) != (clear[0][0], clear[1][0])  # the case tells the two apart
