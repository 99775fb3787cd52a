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


def ground_wrench(sim: "SimModel", data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray, dict]:
    """Total ground reaction on the robot after ``mj_step`` / ``mj_forward``.

    Returns:
        (F (3,) [N], N (3,) about the world origin [N m], {"left": F_z, "right": F_z} [N]).
    """
    model = sim.model
    floor = sim.floor_geom
    sole_side = {g: s for s, g in sim.sole_geoms.items()}
    force = np.zeros(3)
    moment = np.zeros(3)
    normal = {s: 0.0 for s in sim.sole_geoms}
    local = np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        g1, g2 = int(c.geom1), int(c.geom2)
        if floor == g1 and g2 in sole_side:
            sign, side = 1.0, sole_side[g2]
        elif floor == g2 and g1 in sole_side:
            sign, side = -1.0, sole_side[g1]
        else:
            continue  # the feet touching each other: internal to the robot
        mujoco.mj_contactForce(model, data, i, local)
        f = sign * (c.frame.reshape(3, 3).T @ local[:3])
        force += f
        moment += np.cross(c.pos, f)
        normal[side] += f[2]
    return force, moment, normal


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
