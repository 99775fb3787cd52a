"""Inverse-dynamics feed-forward of the joint servos, from pinocchio along the planned motion.

With the planned q(t) and its finite-difference v, a (:func:`engine.wholebody.zmp.finite_differences`),
the floating-base equation of motion with the sole wrenches lambda_s (ground on sole s, in the
sole frame, J_s the sole frame's LOCAL Jacobian) is

    M(q) a + h(q, v) = S^T tau + sum_s J_s^T lambda_s

and pin.rnea(q, v, a) = M a + h. Its first six rows (the base: no actuator) fix the contact
wrench, and the joint rows then give the torques:

    sum_s J_s,base^T lambda_s = rnea_base,      tau = rnea_joints - sum_s J_s,joints^T lambda_s

A foot carries load only while it is planned on the ground (sole frame within ``CONTACT_HEIGHT``
of z = 0). In double support the split is the weighted minimum-norm one,
lambda = W A^T (A W A^T)^-1 rnea_base with A = [J_l,base^T, J_r,base^T] and W = diag(w_l, w_r)
(6 x 6 blocks): w_l is the position of the planned ZMP (the CoP of rnea_base) along the segment
from the right sole to the left one, clipped to [0, 1], and w_r = 1 - w_l, so that the load moves
from one foot to the other with the ZMP and the torques have no jump at touch-down or lift-off.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from engine.wholebody.yaw_moment import support_shares

if TYPE_CHECKING:
    from engine.robots.registry import Robot

SIDES = ("left", "right")
CONTACT_HEIGHT = 1e-6  # [m] a sole planned this close to the ground is on it (the IK puts it at 1e-10)


def planned_soles(robot: "Robot", q: np.ndarray) -> dict:
    """Sole-frame poses along q, {"left": (N, 4), "right": (N, 4)}: x, y, z [m], yaw [rad]."""
    model = robot.model
    data = model.createData()
    ids = {s: model.getFrameId(robot.sole_frames[s]) for s in SIDES}
    out = {s: np.empty((q.shape[0], 4)) for s in SIDES}
    for i in range(q.shape[0]):
        pin.framesForwardKinematics(model, data, q[i])
        for s in SIDES:
            m = data.oMf[ids[s]]
            out[s][i, :3] = m.translation
            out[s][i, 3] = np.arctan2(m.rotation[1, 0], m.rotation[0, 0])
    return out


def feedforward_torques(robot: "Robot", q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """tau (N, nj) [N m] of the joints in ``robot.joint_names`` order (module docstring)."""
    model = robot.model
    data = model.createData()
    ids = {s: model.getFrameId(robot.sole_frames[s]) for s in SIDES}
    joint_v = np.array([model.idx_vs[model.getJointId(n)] for n in robot.joint_names])
    local = pin.ReferenceFrame.LOCAL
    out = np.empty((q.shape[0], joint_v.size))
    for i in range(q.shape[0]):
        tau = pin.rnea(model, data, q[i], v[i], a[i])
        pin.computeJointJacobians(model, data, q[i])
        pin.updateFramePlacements(model, data)
        jac = {s: pin.getFrameJacobian(model, data, ids[s], local) for s in SIDES}
        pos = {s: data.oMf[ids[s]].translation for s in SIDES}
        weight = _load_share(q[i], tau[:6], pos)
        blocks = [s for s in SIDES if weight[s] > 0.0]
        if not blocks:
            out[i] = tau[joint_v]
            continue
        a_mat = np.hstack([jac[s][:, :6].T for s in blocks])  # 6 x 6k
        w = np.concatenate([np.full(6, weight[s]) for s in blocks])
        lam = (w[:, None] * a_mat.T) @ np.linalg.solve((a_mat * w) @ a_mat.T, tau[:6])
        for k, s in enumerate(blocks):
            tau -= jac[s].T @ lam[6 * k : 6 * k + 6]
        out[i] = tau[joint_v]
    return out


def _load_share(q: np.ndarray, base_wrench: np.ndarray, pos: dict) -> dict:
    on = {s: np.array([abs(pos[s][2]) < CONTACT_HEIGHT]) for s in SIDES}
    world = pin.XYZQUATToSE3(q[:7]).act(pin.Force(base_wrench))
    f, n = world.linear, world.angular
    if on["left"][0] and on["right"][0] and not f[2] > 0.0:
        return {"left": 0.5, "right": 0.5}
    zmp = np.array([[-n[1] / f[2], n[0] / f[2]]]) if f[2] > 0.0 else np.zeros((1, 2))
    w = support_shares(zmp, {s: pos[s][None, :2] for s in SIDES}, on)
    return {s: float(w[s][0]) for s in SIDES}
