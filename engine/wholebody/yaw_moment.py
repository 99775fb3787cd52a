"""The yaw moment: the vertical moment about the ZMP that a whole-body motion needs from the
ground, and the friction's capacity for it.

Needed moment. With f the total contact force, c the CoM and L' the rate of the angular
momentum about the CoM (:class:`engine.wholebody.zmp.MultibodyZMP`), the contact wrench's
moment about the origin is n_O = c x f + L' (gravity acts at the CoM), and about the ZMP p
(on z = 0, where the horizontal moment vanishes)

    n_z(p) = (c_x - p_x) f_y - (c_y - p_y) f_x + L'_z                          [N m]

Capacity of one sole. For a rectangular sole of half-length X, half-width Y and Coulomb
friction mu (the linearised pyramid, MuJoCo's default cone), a wrench (f, tau) about the
rectangle's centre, in the sole frame, is feasible only if (Caron, Pham, Nakamura, "Stability of
surface contacts for humanoid robots: closed-form formulae of the contact wrench cone for
rectangular support areas", ICRA 2015, the yaw condition of the closed-form cone)

    tau_min = -mu (X + Y) f_z + |Y f_x - mu tau_x| + |X f_y - mu tau_y|
    tau_max = +mu (X + Y) f_z - |Y f_x + mu tau_x| - |X f_y + mu tau_y|
    tau_min <= tau_z <= tau_max

Support (the stated rule for double support). The force is shared between the soles on the
ground with weights w_s (:func:`support_shares`, also the feed-forward's split of the load,
engine.simulation.feedforward): the ZMP's position along the segment between the two
rectangle centres s_l, s_r, clipped to [0, 1]
(w = 1 on the stance sole in single support). Sole s carries w_s f with its CoP at
s_s + (p - p_seg), p_seg = sum w_s s_s, so that the shares add up to the wrench at p with no
horizontal moment. The yaw moments of the soles are free to add within their bounds, so

    n_z(p) in [sum_s tau_min,s + e, sum_s tau_max,s + e],    e = ((p_seg - p) x f)_z

which in single support is the sole's own cone. A couple of opposite horizontal forces on the
two soles could add more in double support: the rule is conservative there (turning walks slip
in single support, where it is exact).

Reported per sample: ``moment`` n_z(p), ``capacity`` the bound on the side of n_z (tau_max-side
for n_z >= 0, minus the tau_min-side otherwise; <= 0 when even no moment is feasible), and
``ratio`` = |n_z| / capacity (inf where capacity <= 0, 0 where moreover |n_z| <= NO_MOMENT: a
CoP on a corner): the ground turns the sole when the ratio exceeds 1. The friction coefficient is the simulation's (:func:`engine.simulation.servo.servo_parameters`,
one figure per robot).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping

import numpy as np

from engine.wholebody.zmp import MultibodyZMP

if TYPE_CHECKING:
    from engine.robots.registry import Robot

SIDES = ("left", "right")
ON_GROUND = 1e-6  # [m] a sole planned this close to the ground carries load (as the feed-forward's)
NO_MOMENT = 1e-3  # [N m] a yaw moment this small is none (five orders below a sole's capacity)


@dataclass(frozen=True, eq=False)
class YawMoment:
    """Needed yaw moment about the ZMP and the friction's capacity for it, per sample.

    Attributes:
        moment: n_z(p), shape (N,) [N m].
        capacity: the bound on n_z's side, shape (N,) [N m].
        ratio: |moment| / capacity, inf where capacity <= 0, shape (N,) [-].
        friction: mu [-].
    """

    moment: np.ndarray  # (N,) [N m]
    capacity: np.ndarray  # (N,) [N m]
    ratio: np.ndarray  # (N,) [-]
    friction: float  # [-]

    @property
    def ratio_max(self) -> float:
        return float(self.ratio.max()) if self.ratio.size else 0.0


def needed_yaw_moment(mb: MultibodyZMP) -> np.ndarray:
    """n_z(p) = (c_x - p_x) f_y - (c_y - p_y) f_x + L'_z about the multi-body ZMP p [N m], (N,)."""
    c, p, f = mb.com, mb.zmp, mb.contact_force
    return (c[:, 0] - p[:, 0]) * f[:, 1] - (c[:, 1] - p[:, 1]) * f[:, 0] + mb.angular_momentum_rate[:, 2]


def sole_yaw_bounds(
    force: np.ndarray, torque: np.ndarray, half_length: float, half_width: float, friction: float
) -> tuple[np.ndarray, np.ndarray]:
    """(tau_min, tau_max) of Caron et al.'s cone for wrenches about the sole centre, sole frame.

    Args:
        force: (N, 3) [N]; torque: (N, 3) [N m] (only x, y are used).
        half_length: X [m]; half_width: Y [m]; friction: mu [-].
    """
    fx, fy, fz = force.T
    tx, ty = torque[:, 0], torque[:, 1]
    x, y, mu = half_length, half_width, friction
    lo = -mu * (x + y) * fz + np.abs(y * fx - mu * tx) + np.abs(x * fy - mu * ty)
    hi = mu * (x + y) * fz - np.abs(y * fx + mu * tx) - np.abs(x * fy + mu * ty)
    return lo, hi


def support_shares(zmp: np.ndarray, centres: Mapping[str, np.ndarray], on_ground: Mapping[str, np.ndarray]) -> dict:
    """Weights w_s (N,) of the soles: 1 / 0 in single support, in double the position of the ZMP
    along the segment from the right point to the left one, clipped to [0, 1] (w_right = 1 - w_left).

    Args:
        zmp: (N, 2) [m]; centres: {"left": (N, 2), "right": (N, 2)} the soles' points [m];
        on_ground: {"left": (N,), "right": (N,)} bool.
    """
    seg = centres["left"] - centres["right"]
    with np.errstate(divide="ignore", invalid="ignore"):
        along = np.einsum("ij,ij->i", zmp - centres["right"], seg) / np.einsum("ij,ij->i", seg, seg)
    both = on_ground["left"] & on_ground["right"]
    w_left = np.where(both, np.clip(np.nan_to_num(along, nan=0.5), 0.0, 1.0), on_ground["left"].astype(float))
    w_right = np.where(both, 1.0 - w_left, on_ground["right"].astype(float))
    return {"left": w_left, "right": w_right}


def yaw_capacity(
    force: np.ndarray,
    zmp: np.ndarray,
    feet: Mapping[str, np.ndarray],
    sole_centres: Mapping[str, np.ndarray],
    half_length: float,
    half_width: float,
    friction: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lo, hi) on the yaw moment about the ZMP that the soles on the ground can take.

    Args:
        force: total contact force f, (N, 3) [N]; zmp: p, (N, 2) [m].
        feet: {"left": (N, 4), "right": (N, 4)} sole frames x, y, z, yaw [m, rad].
        sole_centres: {"left": (2,), "right": (2,)} rectangle centres in each sole frame [m].
        half_length, half_width: X, Y of the rectangle [m]; friction: mu [-].

    Returns:
        (lo, hi), each (N,) [N m] (module docstring).
    """
    on = {s: np.abs(feet[s][:, 2]) < ON_GROUND for s in SIDES}
    yaw = {s: feet[s][:, 3] for s in SIDES}
    centre = {}
    for s in SIDES:
        c, sn = np.cos(yaw[s]), np.sin(yaw[s])
        ox, oy = sole_centres[s]
        centre[s] = feet[s][:, :2] + np.stack([c * ox - sn * oy, sn * ox + c * oy], axis=1)
    w = support_shares(zmp, centre, on)
    p_seg = w["left"][:, None] * centre["left"] + w["right"][:, None] * centre["right"]
    d = zmp - p_seg  # the CoP of every share, off its rectangle's centre
    lo = np.zeros(force.shape[0])
    hi = np.zeros(force.shape[0])
    for s in SIDES:
        fs = w[s][:, None] * force
        # moment of the share about the centre: d x f_s with d on the ground plane
        ts = np.stack([d[:, 1] * fs[:, 2], -d[:, 0] * fs[:, 2], np.zeros_like(d[:, 0])], axis=1)
        c, sn = np.cos(yaw[s]), np.sin(yaw[s])
        to_sole = lambda v: np.stack([c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1], v[:, 2]], axis=1)  # noqa: E731
        l_s, h_s = sole_yaw_bounds(to_sole(fs), to_sole(ts), half_length, half_width, friction)
        lo += np.where(w[s] > 0.0, l_s, 0.0)
        hi += np.where(w[s] > 0.0, h_s, 0.0)
    e = -d[:, 0] * force[:, 1] + d[:, 1] * force[:, 0]  # ((p_seg - p) x f)_z
    return lo + e, hi + e


def yaw_moment(robot: "Robot", mb: MultibodyZMP, feet: Mapping[str, np.ndarray]) -> YawMoment:
    """The needed yaw moment of a whole-body motion and its capacity on the planned soles.

    Args:
        robot: a robot from :func:`engine.robots.registry.load_robot`.
        mb: the multi-body ZMP of the motion (:func:`engine.wholebody.zmp.multibody_zmp`).
        feet: the planned sole frames, {"left": (N, 4), "right": (N, 4)} (the timeline's) [m, rad].
    """
    return yaw_moment_of_wrench(robot, needed_yaw_moment(mb), mb.contact_force, mb.zmp, feet)


def yaw_moment_of_wrench(
    robot: "Robot",
    moment: np.ndarray,
    force: np.ndarray,
    zmp: np.ndarray,
    feet: Mapping[str, np.ndarray],
    friction: float | None = None,
) -> YawMoment:
    """A yaw moment ``moment`` (N,) [N m] about ``zmp`` (N, 2) with the force ``force`` (N, 3) [N]
    against the capacity of the soles ``feet`` (as :func:`yaw_moment`; e.g. a measured ground wrench).

    Args:
        friction: mu [-]; None: the robot's simulation figure.
    """
    if friction is None:
        from engine.simulation.servo import servo_parameters  # the simulation's friction: one figure per robot

        friction = servo_parameters(robot).friction
    mu = float(friction)
    sole = robot.params.sole
    centres = {s: robot.params.sole_corners(s).mean(axis=0) for s in SIDES}
    lo, hi = yaw_capacity(force, zmp, feet, centres, 0.5 * sole.length, 0.5 * sole.width, mu)
    capacity = np.where(moment >= 0.0, hi, -lo)
    with np.errstate(divide="ignore"):
        ratio = np.where(capacity > 0.0, np.abs(moment) / np.where(capacity > 0.0, capacity, 1.0), np.inf)
    # a CoP on a sole's corner has no yaw capacity and needs none: 0 / 0 is no demand, not a slip
    ratio = np.where((capacity <= 0.0) & (np.abs(moment) <= NO_MOMENT), 0.0, ratio)
    return YawMoment(moment=moment, capacity=capacity, ratio=ratio, friction=mu)
