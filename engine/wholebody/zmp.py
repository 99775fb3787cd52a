"""The multi-body ZMP of a joint trajectory q(t): the ground truth the cart-table ZMP approximates.

With m the total mass, c the CoM, c'' its acceleration, L' the rate of the angular momentum
about the CoM (world axes) and g = 9.81 m/s^2, the ZMP on the ground plane z = 0 is

    p_x = (m c_x (c''_z + g) - m c_z c''_x - L'_y) / (m (c''_z + g))
    p_y = (m c_y (c''_z + g) - m c_z c''_y + L'_x) / (m (c''_z + g))

(the point of z = 0 about which the contact wrench has no horizontal moment). Two computations
give it: :func:`multibody_zmp` from pinocchio's centroidal dynamics (m c'', L' =
pin.computeCentroidalMomentumTimeVariation), and :func:`multibody_zmp_rnea` from the root
wrench of the inverse dynamics (pin.rnea with the free flyer: the 6-D force the root joint
must supply is the total contact wrench f, n; p_x = -n_y / f_z, p_y = n_x / f_z for n about
the origin). They share nothing but the finite differences, so their agreement checks both.

Velocities and accelerations are finite differences in the tangent space (pin.difference):
with D_i = q_{i+1} (-) q_i (the tangent vector from q_i to q_{i+1}, which is also the one at
q_{i+1} since log(X^-1) = -log(X)),

    v_i = (D_i + D_{i-1}) / (2T),    a_i = (D_i - D_{i-1}) / T^2     (interior samples)

and at the ends: v_0 = D_0 / T and v_{N-1} = D_{N-2} / T (one-sided), a_0 = a_1 and
a_{N-1} = a_{N-2} (repeated). A single sample is a static pose: v = a = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from engine.robots.registry import Robot


@dataclass(frozen=True, eq=False)
class MultibodyZMP:
    """Multi-body ZMP and centroidal quantities along a trajectory.

    Attributes:
        zmp: ZMP on the ground plane z = 0, shape (N, 2) [m].
        com: CoM, shape (N, 3) [m].
        com_acceleration: c'', shape (N, 3) [m/s^2].
        angular_momentum_rate: L', rate of the angular momentum about the CoM, world axes,
            shape (N, 3) [N m].
        contact_force: total contact force f = m (c'' - g), shape (N, 3) [N].
        v: joint velocities (finite differences), shape (N, nv) [m/s, rad/s].
        a: joint accelerations (finite differences), shape (N, nv) [m/s^2, rad/s^2].
        mass: total mass m [kg].
        sampling_period: T [s].
    """

    zmp: np.ndarray  # (N, 2) [m]
    com: np.ndarray  # (N, 3) [m]
    com_acceleration: np.ndarray  # (N, 3) [m/s^2]
    angular_momentum_rate: np.ndarray  # (N, 3) [N m]
    contact_force: np.ndarray  # (N, 3) [N]
    v: np.ndarray  # (N, nv)
    a: np.ndarray  # (N, nv)
    mass: float  # [kg]
    sampling_period: float  # [s]


def finite_differences(model: pin.Model, q: np.ndarray, sampling_period: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and accelerations of q(t) by central differences in the tangent space.

    Args:
        model: the pinocchio model of q.
        q: configurations, shape (N, nq).
        sampling_period: T [s].

    Returns:
        (v, a), each (N, nv); the ends as described in the module docstring.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != model.nq:
        raise ValueError(f"q must have shape (N, {model.nq}), got {q.shape}")
    if not (np.isfinite(sampling_period) and sampling_period > 0.0):
        raise ValueError(f"sampling_period must be positive, got {sampling_period}")
    n = q.shape[0]
    v = np.zeros((n, model.nv))
    a = np.zeros((n, model.nv))
    if n < 2:
        return v, a
    if model.nq == model.nv + 1 and model.joints[1].shortname() == "JointModelFreeFlyer":
        # free flyer + 1-DOF joints: the joint part is a plain difference; only the root needs
        # the SE(3) log, one call per sample on a model reduced to it
        d = np.empty((n - 1, model.nv))
        d[:, 6:] = np.diff(q[:, 7:], axis=0)
        ff = pin.Model()
        ff.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
        diff = pin.difference
        for i in range(n - 1):
            d[i, :6] = diff(ff, q[i, :7], q[i + 1, :7])
    else:
        d = np.array([pin.difference(model, q[i], q[i + 1]) for i in range(n - 1)])
    t = sampling_period
    v[0] = d[0] / t
    v[-1] = d[-1] / t
    if n >= 3:
        v[1:-1] = (d[1:] + d[:-1]) / (2.0 * t)
        a[1:-1] = (d[1:] - d[:-1]) / (t * t)
        a[0] = a[1]
        a[-1] = a[-2]
    return v, a


def _motion(model: pin.Model, q: np.ndarray, sampling_period: float):
    """(q, v, a, data, total mass [kg], g [m/s^2]) that both ZMP computations start from."""
    v, a = finite_differences(model, q, sampling_period)
    return (
        np.asarray(q, dtype=float),
        v,
        a,
        model.createData(),
        float(pin.computeTotalMass(model)),
        float(-model.gravity.linear[2]),
    )


def _zmp_from_centroidal(mass: float, gravity: float, com: np.ndarray, ddc: np.ndarray, dl: np.ndarray) -> np.ndarray:
    fz = mass * (ddc[:, 2] + gravity)
    px = (mass * com[:, 0] * (ddc[:, 2] + gravity) - mass * com[:, 2] * ddc[:, 0] - dl[:, 1]) / fz
    py = (mass * com[:, 1] * (ddc[:, 2] + gravity) - mass * com[:, 2] * ddc[:, 1] + dl[:, 0]) / fz
    return np.stack([px, py], axis=1)


def multibody_zmp(robot: "Robot", q: np.ndarray, sampling_period: float) -> MultibodyZMP:
    """The ZMP of the whole multi-body model along q(t), from its centroidal dynamics.

    Args:
        robot: a robot from :func:`engine.robots.registry.load_robot`.
        q: configurations, shape (N, nq) (e.g. :func:`engine.wholebody.ik.solve_ik`'s q).
        sampling_period: T [s].

    Returns:
        MultibodyZMP with zmp (N, 2) [m], com, c'', L', contact force, v, a.
    """
    return multibody_zmp_of_model(robot.model, q, sampling_period)


def multibody_zmp_of_model(model: pin.Model, q: np.ndarray, sampling_period: float) -> MultibodyZMP:
    """:func:`multibody_zmp` of a pinocchio model (free-flyer root) and its configurations q (N, model.nq).

    The model may be the robot's reduced to its moving joints (pin.buildReducedModel, the locked joints at the
    posture q holds them at, their bodies merged into their parents'): the same mass distribution at every
    sample and no motion of the locked joints, so the same c, c'', L' and ZMP, with fewer bodies to sum.
    """
    q, v, a, data, mass, gravity = _motion(model, q, sampling_period)
    n = q.shape[0]
    com = np.empty((n, 3))
    dh = np.empty((n, 6))
    ccmtv = pin.computeCentroidalMomentumTimeVariation
    com0 = data.com
    for i in range(n):
        dh[i] = ccmtv(model, data, q[i], v[i], a[i]).vector
        com[i] = com0[0]
    ddc = dh[:, :3] / mass  # the linear part is m c''
    dl = dh[:, 3:]
    g = np.array([0.0, 0.0, -gravity])
    return MultibodyZMP(
        zmp=_zmp_from_centroidal(mass, gravity, com, ddc, dl),
        com=com,
        com_acceleration=ddc,
        angular_momentum_rate=dl,
        contact_force=mass * (ddc - g),
        v=v,
        a=a,
        mass=mass,
        sampling_period=float(sampling_period),
    )


def multibody_zmp_rnea(robot: "Robot", q: np.ndarray, sampling_period: float) -> MultibodyZMP:
    """The same ZMP from the inverse dynamics' root wrench (an independent check).

    pin.rnea(q, v, a) with the free flyer returns, in its first six entries, the wrench the root
    joint must apply to the base, in the base frame; with no actuator there it is the total
    contact wrench. Moved to the world origin (f, n): p_x = -n_y / f_z, p_y = n_x / f_z, and
    c'' = f / m + g, L' = n - c x f.
    """
    model = robot.model
    q, v, a, data, mass, gravity = _motion(model, q, sampling_period)
    n = q.shape[0]
    wrench = np.empty((n, 6))
    com = np.empty((n, 3))
    for i in range(n):
        tau = pin.rnea(model, data, q[i], v[i], a[i])
        # the base placement from q itself: rnea does not leave data.oMi up to date
        wrench[i] = pin.XYZQUATToSE3(q[i, :7]).act(pin.Force(tau[:6])).vector
        com[i] = pin.centerOfMass(model, data, q[i], False)
    f, moment = wrench[:, :3], wrench[:, 3:]
    zmp = np.stack([-moment[:, 1] / f[:, 2], moment[:, 0] / f[:, 2]], axis=1)
    g = np.array([0.0, 0.0, -gravity])
    return MultibodyZMP(
        zmp=zmp,
        com=com,
        com_acceleration=f / mass + g,
        angular_momentum_rate=moment - np.cross(com, f),
        contact_force=f,
        v=v,
        a=a,
        mass=mass,
        sampling_period=float(sampling_period),
    )
