"""Kinematic feasibility of a footstep plan from the sole geometry, and the walking envelope.

Two soles must never touch: a footstep is refused when its sole rectangle, grown by the
robot's ``clearance`` (a disc swept around it), intersects the other foot's, i.e. when the two
rectangles are less than ``clearance`` apart

* at touch-down (footstep j against footstep j - 1, the foot it stands beside), and
* along the swing (the swing sole at ``SWEEP_SAMPLES`` poses of its path from the same
  foot's previous footstep, against the stance sole j - 1). The swing height is ignored
  on purpose: a swing foot a few centimetres up still meets the stance foot's ankle.

The path is the timeline's: (x, y, yaw) = a + s (b - a) with s the blend from 0 to 1, so
sampling s uniformly samples the path's poses.

Two rectangles are apart when one of their four edge normals separates them (separating
axis theorem); the gap used is the largest separation along those axes (negative: the
depth of the overlap), a lower bound of their distance that equals it whenever the closest
points are a corner and an edge (parallel soles, a toe towards a sole's side): the check errs
on the safe side only where two corners face each other.

The envelope (:class:`~engine.robots.params.Envelope`) bounds the timing and the speed of
each foot between two of its footsteps: forward and backward, sideways, turning, over the
two step periods 2 (T_ss + T_ds) that separate them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.errors import PlanError
from engine.geometry import wrap_angle
from engine.robots.params import RobotParameters

SWEEP_SAMPLES = 12  # poses of the swing path checked (s = 1/12 .. 1); the sole is longer than a 1/12 step


@dataclass(frozen=True)
class Poses:
    """Sole poses, one a row: x, y [m], yaw [rad], and the side (+1 left, -1 right)."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    sign: np.ndarray


def sole_rectangles(poses: Poses, robot: RobotParameters) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centres (P, 2), axes (P, 2, 2) rows = unit x and y of each sole, half sizes (2,)) [m]."""
    sole = robot.sole
    c, s = np.cos(poses.yaw), np.sin(poses.yaw)
    cy = sole.center_y * poses.sign
    centres = np.stack([poses.x + c * sole.center_x - s * cy, poses.y + s * sole.center_x + c * cy], axis=1)
    axes = np.stack([np.stack([c, s], axis=1), np.stack([-s, c], axis=1)], axis=1)
    half = np.array([0.5 * sole.length, 0.5 * sole.width])
    return centres, axes, half


def separation(a: tuple, b: tuple) -> np.ndarray:
    """Largest separation of rectangles a[i] and b[i] along their four edge normals [m], (P,).

    Positive: apart by at least that much; negative: overlapping (minus the smallest depth).
    """
    ca, axa, ha = a
    cb, axb, hb = b
    d = cb - ca
    axes = np.concatenate([axa, axb], axis=1)  # (P, 4, 2)
    # stacked 2x2 products by matmul: einsum costs ~10x more on these small shapes (the planner
    # runs this on the service's event loop for every walk command)
    proj_d = np.abs((axes @ d[:, :, None])[:, :, 0])
    # a rectangle's radius along unit n: sum_i h_i |n . e_i|
    ra = np.abs(axes @ axa.transpose(0, 2, 1)) @ ha
    rb = np.abs(axes @ axb.transpose(0, 2, 1)) @ hb
    return (proj_d - ra - rb).max(axis=1)


def _poses(x, y, yaw, sign) -> Poses:
    return Poses(np.asarray(x, float), np.asarray(y, float), np.asarray(yaw, float), np.asarray(sign, float))


def swing_separation(starts, ends, stances, robot: RobotParameters) -> np.ndarray:
    """The smallest separation of each swing sole from its stance sole, over the path and the touch-down [m], (P,).

    One evaluation for P swings at once (a plan's every step: numpy's cost is per call, not per row).

    Args:
        starts, ends: (P, 4) rows (x, y, yaw, sign) of each swing foot's previous and next footstep.
        stances: (P, 4) rows of the stance foot of each swing.
    """
    s = np.arange(1, SWEEP_SAMPLES + 1) / SWEEP_SAMPLES
    a, b = np.asarray(starts, float).reshape(-1, 4), np.asarray(ends, float).reshape(-1, 4)
    stance = np.asarray(stances, float).reshape(-1, 4)
    dyaw = wrap_angle(b[:, 2] - a[:, 2])
    x = a[:, None, 0] + s[None] * (b[:, None, 0] - a[:, None, 0])
    y = a[:, None, 1] + s[None] * (b[:, None, 1] - a[:, None, 1])
    yaw = a[:, None, 2] + s[None] * dyaw[:, None]
    sign = np.repeat(b[:, 3:4], s.size, axis=1)
    swing = sole_rectangles(_poses(x.ravel(), y.ravel(), yaw.ravel(), sign.ravel()), robot)
    still = sole_rectangles(_poses(*np.repeat(stance, s.size, axis=0).T), robot)
    return separation(swing, still).reshape(len(a), s.size).min(axis=1)


def swing_gap(start, end, stance, robot: RobotParameters) -> float:
    """How much more than the clearance a swing sole stays from the stance sole [m].

    Args:
        start, end: (x, y, yaw, sign) of the swing foot's previous and next footstep.
        stance: (x, y, yaw, sign) of the stance foot.
    Returns:
        The smallest separation over the swing path and the touch-down minus the clearance:
        positive means the clearance is kept (by that much).
    """
    return float(swing_separation(start, end, stance, robot)[0]) - robot.limits.clearance


def check_soles(footsteps, robot: RobotParameters) -> None:
    """Refuse a plan whose soles come closer than the clearance, at touch-down or in a swing.

    Args:
        footsteps: the plan's footsteps (sides alternating, already checked).
        robot: sole rectangle and ``limits.clearance``.

    Raises:
        PlanError: naming the footstep, the other one, the gap and the clearance.
    """
    n = len(footsteps)
    clearance = robot.limits.clearance
    arr = np.array([(f.x, f.y, f.yaw, 1.0 if f.side == "left" else -1.0) for f in footsteps])
    # touch-down (and the start): footstep j beside j - 1
    j = np.arange(1, n)
    fixed = sole_rectangles(_poses(*arr[j - 1].T), robot)
    landed = sole_rectangles(_poses(*arr[j].T), robot)
    gap_td = separation(landed, fixed)
    # swings: footstep j >= 2 from the same foot's previous footstep (j - 2), past stance j - 1
    js = np.arange(2, n)
    gap_sw = np.full(n, np.inf)
    if js.size:
        gap_sw[js] = swing_separation(arr[js - 2], arr[js], arr[js - 1], robot)
    bad_td = np.flatnonzero(gap_td < clearance)
    bad_sw = np.flatnonzero(gap_sw < clearance)
    first_td = int(j[bad_td[0]]) if bad_td.size else n
    first_sw = int(bad_sw[0]) if bad_sw.size else n
    if first_td == n and first_sw == n:
        return
    k = min(first_td, first_sw)
    if k == first_td:
        gap = float(gap_td[k - 1])
        where = "at touch-down" if k >= 2 else "where the feet start"
    else:
        gap = float(gap_sw[k])
        where = f"during its swing from footsteps[{k - 2}]"
    raise PlanError(
        f"footsteps[{k}] ({footsteps[k].side}): {where} its sole comes within {gap * 1e3:.1f} mm of footsteps[{k - 1}]'s"
        f" ({'overlapping' if gap < 0 else 'apart'}), less than the {clearance * 1e3:.0f} mm clearance",
        field=f"footsteps[{k}]",
        footstep=k,
    )


def check_envelope(footsteps, timing, robot: RobotParameters) -> None:
    """Refuse a plan outside the robot's walking envelope (timing and speeds).

    Raises:
        PlanError: naming the timing field or the footstep, and the bound.
    """
    env = robot.envelope
    n_steps = len(footsteps) - 2
    if n_steps >= 1 and timing.single_support < env.min_single_support - 1e-12:
        raise PlanError(
            f"timing.single_support = {timing.single_support} s is shorter than the {env.min_single_support} s of the robot's envelope",
            field="timing.single_support",
        )
    if n_steps >= 2 and timing.double_support < env.min_double_support - 1e-12:
        raise PlanError(
            f"timing.double_support = {timing.double_support} s is shorter than the {env.min_double_support} s of the robot's envelope",
            field="timing.double_support",
        )
    if n_steps < 1:
        return
    period = 2.0 * (timing.single_support + timing.double_support)  # between two footsteps of one foot
    arr = np.array([(f.x, f.y, f.yaw) for f in footsteps])
    a, b = arr[:-2], arr[2:]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    fwd, lat = (c * dx + s * dy) / period, (-s * dx + c * dy) / period
    turn = wrap_angle(b[:, 2] - a[:, 2]) / period
    for values, bound, what, unit in (
        (fwd, env.max_forward_speed, "forward", "m/s"),
        (-fwd, env.max_backward_speed, "backward", "m/s"),
        (np.abs(lat), env.max_lateral_speed, "sideways", "m/s"),
        (np.abs(turn), env.max_turn_rate, "turning", "rad/s"),
    ):
        over = np.flatnonzero(values > bound + 1e-9)
        if over.size:
            k = int(over[0]) + 2
            raise PlanError(
                f"footsteps[{k}] walks {what} at {values[over[0]]:.3f} {unit} (its foot's move from footsteps[{k - 2}] over"
                f" two step periods, {period:.2f} s), faster than the {bound} {unit} of the robot's envelope",
                field=f"footsteps[{k}]",
                footstep=k,
            )
