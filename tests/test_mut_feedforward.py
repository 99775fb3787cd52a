"""engine.simulation.feedforward against its defining equations on TALOS (issue 18: 171 mutants, read
before only through the sag of a standing MuJoCo run): the planned sole frames are pinocchio's, and the
torques close the floating-base equation of motion M a + h = S^T tau + sum_s J_s^T lambda_s with the
weighted minimum-norm split of the docstring, the ZMP's position along the feet deciding the weights.
A handful of pinocchio evaluations, no simulation."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest

from engine.simulation.feedforward import CONTACT_HEIGHT, feedforward_torques, planned_soles

SIDES = ("left", "right")


def _yawed(q, yaw, dx=0.0, dy=0.0):
    q = q.copy()
    q[0] += dx
    q[1] += dy
    q[3:7] = [0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)]
    return q


def test_the_planned_soles_are_pinocchio_s_sole_frames_with_their_yaw(talos):
    qs = np.array([talos.q_init, _yawed(talos.q_init, 0.7, 0.3, -0.1), _yawed(talos.q_init, -2.9)])
    got = planned_soles(talos, qs)
    data = talos.model.createData()
    for i, q in enumerate(qs):
        pin.framesForwardKinematics(talos.model, data, q)
        for s in SIDES:
            m = data.oMf[talos.model.getFrameId(talos.sole_frames[s])]
            assert got[s].shape == (3, 4)
            assert np.allclose(got[s][i, :3], m.translation, atol=1e-12)
            assert got[s][i, 3] == pytest.approx(math.atan2(m.rotation[1, 0], m.rotation[0, 0]), abs=1e-12)
    assert got["left"][1, 3] == pytest.approx(0.7, abs=1e-6) and got["right"][2, 3] == pytest.approx(-2.9, abs=1e-6)


def _weights(talos, q, wrench_local, pos):
    """The docstring's weights: the CoP of rnea_base (in the world) along the segment right -> left, clipped."""
    on = {s: abs(pos[s][2]) < CONTACT_HEIGHT for s in SIDES}
    rot = pin.Quaternion(q[6], q[3], q[4], q[5]).toRotationMatrix()
    f = rot @ wrench_local[:3]
    n = rot @ wrench_local[3:] + np.cross(q[:3], f)
    if on["left"] and on["right"]:
        if not f[2] > 0.0:
            return {"left": 0.5, "right": 0.5}
        zmp = np.array([-n[1] / f[2], n[0] / f[2]])
        seg = pos["left"][:2] - pos["right"][:2]
        wl = float(np.clip((zmp - pos["right"][:2]) @ seg / (seg @ seg), 0.0, 1.0))
        return {"left": wl, "right": 1.0 - wl}
    return {s: float(on[s]) for s in SIDES}


def test_the_torques_close_the_equation_of_motion_with_the_zmp_weighted_split(talos):
    model, nv = talos.model, talos.model.nv
    rng = np.random.default_rng(5)
    q0 = talos.q_init
    lifted = q0.copy()
    lifted[2] += 0.01  # both soles 10 mm up: no contact
    cases = [  # (q, v, a): what each sample reaches
        (q0, np.zeros(nv), np.zeros(nv)),  # standing: the ZMP between the feet
        (q0, 0.3 * rng.normal(size=nv), 0.5 * rng.normal(size=nv)),  # a general motion
        (q0, np.zeros(nv), np.eye(nv)[1] * 8.0),  # the base accelerating sideways: the ZMP past one foot
        (q0, np.zeros(nv), np.eye(nv)[1] * -8.0),  # ... past the other
        (q0, np.zeros(nv), np.eye(nv)[2] * -20.0),  # falling faster than gravity: no normal force
        (lifted, 0.1 * rng.normal(size=nv), 0.1 * rng.normal(size=nv)),  # in the air
        # turned: the feet apart in x too, so both coordinates of the ZMP decide the split
        (_yawed(q0, 0.9), 0.3 * rng.normal(size=nv), 0.5 * rng.normal(size=nv)),
        (_yawed(q0, -0.6), np.zeros(nv), np.eye(nv)[0] * 1.5),
    ]
    qs, vs, accs = (np.array([c[i] for c in cases]) for i in range(3))
    tau = feedforward_torques(talos, qs, vs, accs)
    joint_v = np.array([model.idx_vs[model.getJointId(n)] for n in talos.joint_names])
    assert tau.shape == (len(cases), joint_v.size)
    data = model.createData()
    seen = []
    for i, (q, v, a) in enumerate(cases):
        rnea = pin.rnea(model, data, q, v, a).copy()
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        ids = {s: model.getFrameId(talos.sole_frames[s]) for s in SIDES}
        jac = {s: pin.getFrameJacobian(model, data, ids[s], pin.ReferenceFrame.LOCAL) for s in SIDES}
        pos = {s: data.oMf[ids[s]].translation.copy() for s in SIDES}
        w = _weights(talos, q, rnea[:6], pos)
        seen.append(tuple(round(w[s], 6) for s in SIDES))
        on = [s for s in SIDES if w[s] > 0.0]
        want = rnea.copy()
        if on:
            a_mat = np.hstack([jac[s][:, :6].T for s in on])
            wd = np.concatenate([np.full(6, w[s]) for s in on])
            lam = wd * (a_mat.T @ np.linalg.solve(a_mat @ np.diag(wd) @ a_mat.T, rnea[:6]))
            for k, s in enumerate(on):
                want -= jac[s].T @ lam[6 * k : 6 * k + 6]
            # the base rows balanced by the contact wrenches alone (no actuator at the base)
            assert np.abs(want[:6]).max() < 1e-8 * np.abs(rnea[:6]).max()
        assert np.allclose(tau[i], want[joint_v], rtol=1e-9, atol=1e-9 * np.abs(rnea).max()), i
    # every branch of the split was reached: shared, one foot, the other, halves, none
    assert 0.0 < seen[0][0] < 1.0 and 0.0 < seen[1][0] < 1.0
    assert {seen[2], seen[3]} == {(1.0, 0.0), (0.0, 1.0)}
    assert seen[4] == (0.5, 0.5) and seen[5] == (0.0, 0.0)
    assert 0.0 < seen[6][0] < 1.0 and 0.0 < seen[7][0] < 1.0


def test_with_one_sole_planned_on_the_ground_it_carries_the_whole_base_wrench(talos):
    """The right knee bent: its sole comes off the ground, the left one alone is within CONTACT_HEIGHT
    of it and takes the base wrench whatever the ZMP (single support, no split)."""
    model = talos.model
    data = model.createData()
    q = talos.q_init.copy()
    q[model.idx_qs[model.getJointId("leg_right_4_joint")]] += 0.2  # TALOS's right knee
    pin.framesForwardKinematics(model, data, q)
    heights = {s: data.oMf[model.getFrameId(talos.sole_frames[s])].translation[2] for s in SIDES}
    assert abs(heights["left"]) < CONTACT_HEIGHT < heights["right"]
    v, a = np.zeros(model.nv), np.zeros(model.nv)
    tau = feedforward_torques(talos, q[None], v[None], a[None])[0]
    rnea = pin.rnea(model, data, q, v, a).copy()
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    jac = pin.getFrameJacobian(model, data, model.getFrameId(talos.sole_frames["left"]), pin.ReferenceFrame.LOCAL)
    lam = np.linalg.solve(jac[:, :6].T, rnea[:6])
    want = rnea - jac.T @ lam
    joint_v = np.array([model.idx_vs[model.getJointId(n)] for n in talos.joint_names])
    assert np.allclose(tau, want[joint_v], rtol=1e-9, atol=1e-9 * np.abs(rnea).max())
