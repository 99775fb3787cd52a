"""The ground reaction of the simulated robot: its wrench and its centre of pressure.

Every MuJoCo contact between the ground plane and a sole box carries a force f_c (normal,
then the two tangential components, in the contact frame: ``mujoco.mj_contactForce``) at the
point r_c; in world axes f = C^T f_c, C the contact frame (rows: normal, tangent, tangent).
MuJoCo's contact force is the one geom1 exerts on geom2, so it is negated when the robot's
sole is geom1. The total wrench on the robot about the world origin is

    F = sum f,    N = sum r x f                                        [N, N m]

and its centre of pressure on the ground plane z = 0 (the measured ZMP, both feet together) is

    p_x = -N_y / F_z,    p_y = N_x / F_z                               [m]

the same formula as the multi-body ZMP's root-wrench form (:func:`engine.wholebody.zmp.multibody_zmp_rnea`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

if TYPE_CHECKING:
    from engine.simulation.model import SimModel


def ground_wrench(
    sim: "SimModel", data: mujoco.MjData, touching: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Total ground reaction on the robot after ``mj_step`` / ``mj_forward``.

    Args:
        touching: a (2,) bool array set to which soles (left, right) touch the ground, or None.

    Returns:
        (F (3,) [N], N (3,) about the world origin [N m]).
    """
    n = data.ncon
    if touching is not None:
        touching[:] = False
    if n == 0:
        return np.zeros(3), np.zeros(3)
    contacts = data.contact  # the fields of all active contacts, as arrays
    geom = np.asarray(contacts.geom).reshape(n, 2)
    floor = sim.floor_geom
    soles = set(sim.sole_geoms.values())
    left = sim.sole_geoms["left"]
    rows, signs = [], []
    for i in range(n):
        g1, g2 = int(geom[i, 0]), int(geom[i, 1])
        if g1 == floor and g2 in soles:
            rows.append(i)
            signs.append(1.0)
        elif g2 == floor and g1 in soles:
            rows.append(i)
            signs.append(-1.0)
        else:
            continue
        if touching is not None:
            touching[0 if left in (g1, g2) else 1] = True
        # else: the feet touching each other, internal to the robot
    if not rows:
        return np.zeros(3), np.zeros(3)
    local = np.zeros(6)
    f_local = np.empty((len(rows), 3))
    for k, i in enumerate(rows):
        mujoco.mj_contactForce(sim.model, data, i, local)
        f_local[k] = local[:3] if signs[k] > 0.0 else -local[:3]
    frames = np.asarray(contacts.frame).reshape(n, 3, 3)[rows]
    forces = (f_local[:, None, :] @ frames)[:, 0]  # (C^T f_c)^T = f_c^T C, one batched product
    pos = np.asarray(contacts.pos).reshape(n, 3)[rows]
    # sum of r x f from P = sum r f^T, one product (np.cross, einsum and per-axis dots cost more here,
    # at every MuJoCo step): (r x f)_x = P_yz - P_zy, ...
    p = (pos.T @ forces).tolist()
    moment = np.array([p[1][2] - p[2][1], p[2][0] - p[0][2], p[0][1] - p[1][0]])
    return forces.sum(axis=0), moment


def centre_of_pressure(force: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """CoP on z = 0 of wrench(es) about the origin: (-N_y / F_z, N_x / F_z) [m], shape (..., 2).

    NaN where there is no normal force (the robot in the air).
    """
    force = np.asarray(force, dtype=float)
    moment = np.asarray(moment, dtype=float)
    fz = force[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.stack([-moment[..., 1] / fz, moment[..., 0] / fz], axis=-1)
    return np.where((fz > 0.0)[..., None], out, np.nan)
