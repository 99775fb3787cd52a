"""What a footstep plan implies, sample by sample.

From a :class:`~engine.planning.footsteps.FootstepPlan` and the robot's sole, the timeline
gives for every sample t_k = k Ts: the phase (double support, or single support on one
foot), the ZMP reference, the support polygon and both sole poses (the swing foot on its
trajectory). The phases are laid out as

    initial double support | (single support | double support) x (n - 1) | single support | final double support

ZMP reference: at the stance sole's centre in single support; in double support it moves
between the two sole centres along a quintic blend s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5,
so that the reference has continuous first and second derivatives and a cart that starts
at rest can follow it from the first sample. In the initial double support it stays at the
middle of the feet for the first half and moves to the first stance foot in the second; in the final one it moves to the middle
of the feet during the first quarter and stays there while the CoM settles.

Swing foot: (x, y, yaw) follow the same blend from lift-off to touch-down and the height
is z(tau) = h 64 tau^3 (1 - tau)^3 (apex h at mid-swing), so position, velocity and
acceleration are continuous and zero at lift-off and touch-down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.geometry import wrap_angle
from engine.planning.footsteps import Footstep, FootstepPlan
from engine.robots.params import RobotParameters

DOUBLE, LEFT_STANCE, RIGHT_STANCE = 0, 1, 2
# share of the final double support over which the ZMP moves to the middle of the feet; the rest
# lets the CoM settle (it converges to the ZMP with the pendulum's time constant sqrt(zc/g))
FINAL_MOVE_FRACTION = 0.25


def blend(tau: np.ndarray) -> np.ndarray:
    """Quintic smooth step s(tau) on [0, 1]: s, s', s'' = (0, 0, 0) at 0 and (1, 0, 0) at 1."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def swing_height(tau: np.ndarray, height: float) -> np.ndarray:
    """Swing-foot height h 64 tau^3 (1 - tau)^3 [m]: apex ``height`` at tau = 1/2."""
    tau = np.clip(tau, 0.0, 1.0)
    return height * 64.0 * tau**3 * (1.0 - tau) ** 3


def sole_polygon(f: Footstep, robot: RobotParameters) -> np.ndarray:
    """World corners of the sole rectangle of footstep ``f`` [m], counter-clockwise, shape (4, 2)."""
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    rot = np.array([[c, -s], [s, c]])
    return robot.sole_corners(f.side) @ rot.T + f.position()


def sole_center(f: Footstep, robot: RobotParameters) -> np.ndarray:
    """World position of the centre of the sole rectangle of ``f`` [m]."""
    c, s = math.cos(f.yaw), math.sin(f.yaw)
    cx, cy = robot.sole.center_x, robot.sole.center_y * (1.0 if f.side == "left" else -1.0)
    return f.position() + np.array([c * cx - s * cy, s * cx + c * cy])


def convex_hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points [m]."""
    from scipy.spatial import ConvexHull  # here, not at import: scipy.spatial costs every process ~0.3 s of CPU

    hull = ConvexHull(points)
    return points[hull.vertices]  # scipy gives 2-D hull vertices counter-clockwise


def signed_distance(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Signed distance of points to a convex polygon's boundary [m], positive inside.

    Inside, it is the smallest distance to an edge line; outside, minus the Euclidean
    distance to the polygon.

    Args:
        points: (N, 2) points [m].
        polygon: (M, 2) counter-clockwise convex polygon [m].
    """
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    e = b - a
    length = np.linalg.norm(e, axis=1)
    n_in = np.stack([-e[:, 1], e[:, 0]], axis=1) / length[:, None]  # inward normals (CCW)
    rel = points[:, None, :] - a[None, :, :]
    d_line = np.einsum("nmk,mk->nm", rel, n_in)
    out = d_line.min(axis=1)
    out_idx = np.flatnonzero(out < 0.0)
    if out_idx.size:
        # outside: minus the distance to the nearest edge segment
        r = rel[out_idx]
        tt = np.clip(np.einsum("nmk,mk->nm", r, e) / length**2, 0.0, 1.0)
        closest = a[None] + tt[..., None] * e[None]
        out[out_idx] = -np.linalg.norm(points[out_idx, None, :] - closest, axis=2).min(axis=1)
    return out


@dataclass(frozen=True)
class SupportPolygon:
    """The support polygon over a time interval.

    Attributes:
        t_start: start of the interval [s].
        t_end: end of the interval [s].
        vertices: (M, 2) counter-clockwise vertices [m].
    """

    t_start: float  # [s]
    t_end: float  # [s]
    vertices: np.ndarray  # [m]

    def to_dict(self) -> dict:
        return {"t_start": self.t_start, "t_end": self.t_end, "vertices": self.vertices.tolist()}


@dataclass(frozen=True)
class FootstepTiming:
    """When footstep ``index`` is walked: lift-off of its foot and touch-down on it [s].

    The two starting footsteps are on the ground from t = 0 (lift_off = touch_down = 0).
    """

    index: int
    lift_off: float  # [s]
    touch_down: float  # [s]


@dataclass(frozen=True)
class Timeline:
    """A plan laid out sample by sample.

    Attributes:
        plan: the plan.
        t: (N,) sample times k Ts [s].
        phase: (N,) DOUBLE, LEFT_STANCE or RIGHT_STANCE.
        zmp_reference: (N, 2) ZMP reference [m].
        feet: {"left": (N, 4), "right": (N, 4)} sole-frame poses x, y, z [m], yaw [rad].
        footstep_index: (N,) index of the footstep being stepped to (single support) or
            last landed (double support).
        polygons: the support polygons, one per phase.
        polygon_index: (N,) index into ``polygons`` of every sample.
        footstep_timing: lift-off and touch-down of every footstep.
    """

    plan: FootstepPlan
    t: np.ndarray
    phase: np.ndarray
    zmp_reference: np.ndarray
    feet: dict
    footstep_index: np.ndarray
    polygons: tuple[SupportPolygon, ...]
    polygon_index: np.ndarray
    footstep_timing: tuple[FootstepTiming, ...]

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    def support_margin(self, zmp: np.ndarray) -> np.ndarray:
        """Signed distance of ``zmp`` (N, 2) to the support polygon of each sample [m], positive inside."""
        out = np.empty(self.n_samples)
        for i, poly in enumerate(self.polygons):
            sel = self.polygon_index == i
            if sel.any():
                out[sel] = signed_distance(zmp[sel], poly.vertices)
        return out


def build_timeline(plan: FootstepPlan, robot: RobotParameters) -> Timeline:
    """Lay a (validated) plan out on the sample grid t_k = k Ts, k = 0 .. n - 1.

    Args:
        plan: a plan that passed :func:`~engine.planning.footsteps.validate_plan`.
        robot: robot parameters (sole rectangle, step height).
    """
    ts = plan.sampling_period
    tm = plan.timing
    fs = plan.footsteps
    n = plan.n_samples()
    t = np.arange(n) * ts
    k_of = lambda time: int(round(time / ts))  # noqa: E731  phase boundaries are multiples of Ts

    zmp = np.empty((n, 2))
    phase = np.full(n, DOUBLE, dtype=np.int8)
    fidx = np.zeros(n, dtype=np.int64)
    pidx = np.zeros(n, dtype=np.int64)
    polygons: list[SupportPolygon] = []
    timing = [FootstepTiming(0, 0.0, 0.0), FootstepTiming(1, 0.0, 0.0)]

    # current footstep of each side; feet arrays start constant and get their swings written in
    last = {fs[0].side: 0, fs[1].side: 1}
    feet = {}
    stand = {}  # side -> (first sample of its foot on the ground, its (x, y, z, yaw) there)
    for side in ("left", "right"):
        f = fs[last[side]]
        feet[side] = np.empty((n, 4))
        stand[side] = (0, np.array([f.x, f.y, 0.0, f.yaw]))

    def centre(i: int) -> np.ndarray:
        return sole_center(fs[i], robot)

    def double(k0: int, k1: int, i_a: int, i_b: int, za: np.ndarray, zb: np.ndarray, move: int, land: int) -> None:
        sl = slice(k0, k1)
        tau = (np.arange(k0, k1) - k0) / max(move, 1)
        zmp[sl] = za + blend(tau)[:, None] * (zb - za)
        phase[sl] = DOUBLE
        fidx[sl] = land
        hull = convex_hull(np.vstack([sole_polygon(fs[i_a], robot), sole_polygon(fs[i_b], robot)]))
        polygons.append(SupportPolygon(k0 * ts, k1 * ts, hull))
        pidx[sl] = len(polygons) - 1

    k = k_of(tm.initial_double_support)
    mid = 0.5 * (centre(0) + centre(1))
    if plan.n_steps == 0:
        double(0, n, 0, 1, mid, mid, 1, 1)
    else:
        # hold the middle for the first half: a cart at rest cannot follow a reference that starts
        # moving at once without a ZMP excursion; with the move previewed ahead it can (its
        # unstable mode moves the CoM while the ZMP stays put)
        hold = k // 2
        double(0, hold, 0, 1, mid, mid, 1, 1)
        polygons.pop()
        double(hold, k, 0, 1, mid, centre(1), k - hold, 1)
        polygons[-1] = SupportPolygon(0.0, k * ts, polygons[-1].vertices)
        pidx[:k] = len(polygons) - 1
    ss, ds = k_of(tm.single_support), k_of(tm.double_support)
    for j in range(2, len(fs)):
        side = fs[j].side
        stance = j - 1
        k0, k1 = k, k + ss
        sl = slice(k0, k1)
        zmp[sl] = centre(stance)
        phase[sl] = LEFT_STANCE if fs[stance].side == "left" else RIGHT_STANCE
        fidx[sl] = j
        polygons.append(SupportPolygon(k0 * ts, k1 * ts, sole_polygon(fs[stance], robot)))
        pidx[sl] = len(polygons) - 1
        a, b = fs[last[side]], fs[j]
        # the foot stood where it landed since its last touch-down: written up to this lift-off only
        # (a write to the end of the walk at every step made the timeline quadratic in its length)
        since, landed = stand[side]
        feet[side][since:k0] = landed
        # tau runs 0 -> 1 from lift-off (k0) to touch-down (k1); samples from k1 on are on the ground
        k_end = min(k1, n)
        tau = (np.arange(k0, k_end) - k0) / ss
        s = blend(tau)
        dyaw = wrap_angle(b.yaw - a.yaw)
        feet[side][k0:k_end, 0] = a.x + s * (b.x - a.x)
        feet[side][k0:k_end, 1] = a.y + s * (b.y - a.y)
        feet[side][k0:k_end, 2] = swing_height(tau, robot.step_height)
        feet[side][k0:k_end, 3] = a.yaw + s * dyaw
        # on the ground from touch-down on: the swing's formulas at tau = 1 (blend(1) = 1, height 0)
        one = blend(np.ones(1))
        stand[side] = (
            k_end,
            np.array([(a.x + one * (b.x - a.x))[0], (a.y + one * (b.y - a.y))[0], 0.0, (a.yaw + one * dyaw)[0]]),
        )
        timing.append(FootstepTiming(j, k0 * ts, k1 * ts))
        last[side] = j
        if j < len(fs) - 1:
            double(k1, k1 + ds, j - 1, j, centre(j - 1), centre(j), ds, j)
            k = k1 + ds
        else:
            end = 0.5 * (centre(j - 1) + centre(j))
            double(k1, n, j - 1, j, centre(j - 1), end, max(int(round((n - k1) * FINAL_MOVE_FRACTION)), 1), j)
    for side, (since, landed) in stand.items():
        feet[side][since:] = landed
    return Timeline(
        plan=plan,
        t=t,
        phase=phase,
        zmp_reference=zmp,
        feet=feet,
        footstep_index=fidx,
        polygons=tuple(polygons),
        polygon_index=pidx,
        footstep_timing=tuple(timing),
    )
