"""engine.wholebody.yaw_moment.yaw_moment_of_wrench judged whole (issue 18): the capacity on the moment's
side, the ratio |n_z| / capacity with its inf and 0 cases, and each sole's rectangle centre where the
robot's sole puts it (mirrored for the right foot). The figures are binary fractions, so the cone's
bounds come out exact: a CoP on a corner has a capacity of exactly 0. No walk: microseconds."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from engine.robots.params import RobotParameters, SoleRectangle
from engine.wholebody.yaw_moment import NO_MOMENT, yaw_capacity, yaw_moment_of_wrench

MU = 0.5
# X = 0.125, Y = 0.0625 [m]; the rectangle's centre off the sole frame in both axes
SOLE = SoleRectangle(length=0.25, width=0.125, center_x=0.03125, center_y=0.015625)
ROBOT = SimpleNamespace(params=RobotParameters(name="box", com_height=0.8, sole=SOLE, foot_spacing=0.25))
FZ = 8.0  # [N]
CONE = MU * (0.125 + 0.0625) * FZ  # mu (X + Y) f_z: the capacity with the CoP at the centre, no horizontal force


def _feet(n, lifted):
    """Left sole frame at (0, 0.125), right at (0, -0.125), yaw 0; ``lifted`` 5 cm up."""
    feet = {"left": np.tile([0.0, 0.125, 0.0, 0.0], (n, 1)), "right": np.tile([0.0, -0.125, 0.0, 0.0], (n, 1))}
    feet[lifted][:, 2] = 0.05
    return feet


def test_the_capacity_is_on_the_moment_s_side_and_the_ratio_its_share_with_its_limits():
    centre = np.array([0.03125, 0.125 + 0.015625])  # the left rectangle's centre in the world
    off = centre + [0.0, 0.03125]  # a CoP off the centre, with a forward force: tau_max != -tau_min
    corner = centre + [0.125, 0.0625]  # the rectangle's front left corner: no yaw capacity at all
    rows = [  # (CoP, force, moment)
        (centre, (0.0, 0.0, FZ), 0.375),
        (off, (1.0, 0.0, FZ), 0.5),
        (off, (1.0, 0.0, FZ), -0.5),
        (off, (1.0, 0.0, FZ), 0.0),  # no moment: the tau_max side
        (off, (1.0, 0.0, FZ), 0.25),
        (corner, (0.0, 0.0, FZ), 0.0),
        (corner, (0.0, 0.0, FZ), NO_MOMENT),
        (corner, (0.0, 0.0, FZ), 1.0),
        (centre, (0.0, 0.0, FZ), 1e-4),
    ]
    zmp = np.array([r[0] for r in rows])
    force = np.array([r[1] for r in rows])
    moment = np.array([r[2] for r in rows])
    feet = _feet(len(rows), "right")
    got = yaw_moment_of_wrench(ROBOT, moment, force, zmp, feet, friction=MU)
    assert got.friction == MU and np.array_equal(got.moment, moment)
    centres = {"left": SOLE.corners().mean(axis=0), "right": SOLE.corners().mean(axis=0) * [1.0, -1.0]}
    lo, hi = yaw_capacity(force, zmp, feet, centres, 0.125, 0.0625, MU)
    assert hi[1] != -lo[1]  # the case tells the sides apart
    want_capacity = np.where(moment >= 0.0, hi, -lo)
    assert np.array_equal(got.capacity, want_capacity)
    assert got.capacity[0] == CONE and got.capacity[8] == CONE and np.array_equal(got.capacity[5:8], [0.0] * 3)
    assert got.ratio[0] == 0.375 / CONE == 0.5
    assert np.array_equal(got.ratio[1:5], np.abs(moment[1:5]) / want_capacity[1:5])
    # a CoP on a corner: no demand is no slip (|n_z| <= NO_MOMENT, the bound included); any more cannot be carried
    assert got.ratio[5] == 0.0 and got.ratio[6] == 0.0 and got.ratio[7] == np.inf
    assert got.ratio[8] == pytest.approx(1e-4 / CONE, rel=1e-15)  # a small demand on a capacity is its share
    assert got.ratio_max == np.inf


@pytest.mark.parametrize("side", ["left", "right"])
def test_each_sole_s_rectangle_centre_is_the_robot_s_mirrored_for_the_right_foot(side):
    """The CoP at the standing sole's rectangle centre, a vertical force: the whole cone mu (X + Y) f_z,
    on the right foot at (center_x, -center_y) in its sole frame."""
    sign = 1.0 if side == "left" else -1.0
    zmp = np.array([[SOLE.center_x, sign * (0.125 + SOLE.center_y)]])
    lifted = "right" if side == "left" else "left"
    got = yaw_moment_of_wrench(ROBOT, np.array([0.375]), np.array([[0.0, 0.0, FZ]]), zmp, _feet(1, lifted), MU)
    assert got.capacity[0] == CONE and got.ratio[0] == 0.5


def test_two_soles_at_one_point_share_the_load_equally_without_a_floating_point_warning():
    """The share along a segment of length 0 is 0 / 0: taken as a half, silently (the service's logs carry
    no RuntimeWarning for a standing robot whose two sole points coincide)."""
    import warnings

    from engine.wholebody.yaw_moment import support_shares

    point = np.array([[0.1, 0.0], [0.1, 0.0]])
    on = np.array([True, True])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        w = support_shares(
            np.array([[0.1, 0.0], [0.3, 0.2]]), {"left": point, "right": point}, {"left": on, "right": on}
        )
    assert np.array_equal(w["left"], [0.5, 0.5]) and np.array_equal(w["right"], [0.5, 0.5])
