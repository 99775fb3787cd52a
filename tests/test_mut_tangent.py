"""online1's tangent linearisation (options linearisation="tangent") against its definition, computed here by hand
(docs/results.md "tests", session 11, tan11).

The tangent's other tests compare the stepper with the batch solve, which runs the tangent by the same stepper, so an
error in the tangent's affine part X2e is the same on both sides. Here, sample by sample along a short walk:

- eq. 9: the stepper's X1_k and ZMP p_k are the quadratic system's, simulated by hand from the inputs u_k it gave,
  X1_k = A1 X1_{k-1} + B1 u_k, X2_k = A2 X2_{k-1} + B2 (u~_k (x) X1~_k), p_k = C1 X1_k + R_k C2 X2_k
  (u~ = R_k^T u and X1~ = Rot_k (X1 - o_k) in the walk frame of sample k; the world: R = I, o = 0);
- eq. 19-22 with the tangent's affine part: u_k is the LQ preview law of the linearised system around
  (u*, X1*, theta*) (the stepper's own gains and linearisation point, read after the step that may have moved it),
  u_k = sum_i f_i (p_ref_{k+i} - c0 - R* C2 X2e_{k+i}) - K1 (X1_{k-1} - c0) - K2 (X2_{k-1} - X2e_{k-1}),
  where X2e_j = A2 X2e_{j-1} + e_j and e_j is the first-order expansion of u~ (x) X1~ around (u~*, X1~*),
  u~ (x) X1~* + u~* (x) X1~ - u~* (x) X1~*, at u = 0 and X1 = c0 (the stepper's state x = X1 - c0 at zero: its
  part that depends on neither), written out as Kronecker products in the frame of heading theta* (frozen with X1*)
  and the origin o_j of each sample j of the window.

Models without the feet input (E2 = None): the paper's world form and its stance-foot walk-frame form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.engines.online1 import Online1Options, Online1Stepper
from engine.engines.quadratic_base import frame_of
from engine.models.quadratic import N1
from engine.models.store import ModelStore
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS

SAMPLES = 160  # the first 0.8 s: u* moves off 0 and X2e with it


def _rotations(heading: float) -> tuple[np.ndarray, np.ndarray]:
    """(R^T (world -> frame, 2 x 2), Rot (both (x, y) pairs of X1 turned by -theta, 6 x 6))."""
    c, s = math.cos(heading), math.sin(heading)
    rt = np.array([[c, s], [-s, c]])
    rot = np.zeros((6, 6))
    for i in range(3):
        rot[np.ix_([i, 3 + i], [i, 3 + i])] = rt
    return rt, rot


def _state(o: np.ndarray) -> np.ndarray:
    """A point (x, y) [m] as a cart-table state: positions only."""
    return np.array([o[0], 0.0, 0.0, o[1], 0.0, 0.0])


def _states(o: np.ndarray) -> np.ndarray:
    """Points (N, 2) [m] as cart-table states (N, 6)."""
    out = np.zeros((o.shape[0], 6))
    out[:, 0], out[:, 3] = o[:, 0], o[:, 1]
    return out


def _kron_rows(a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """np.kron(a, x_j) for every row x_j of x: (2,) x (N, 6) -> (N, 12)."""
    return np.hstack([a[0] * x, a[1] * x])


@pytest.mark.parametrize("cls", ["paper", "paper_walk_frame"])
def test_the_tangent_stepper_is_the_lq_preview_of_its_linearisation_with_the_affine_part_and_eq_9(cls):
    """160 samples of a 2-step turning walk that starts away from the world's origin (c0 != 0, the frame turned),
    preview 0.3 s (the contract does not depend on N_L; 60 rows keep the hand-made window cheap): u_k to 1e-8,
    X1, X2 and p to 1e-12 (module docstring). Step mutants 66 (X2u + X2e fed back) and 76 (X2e_k taken from the
    window's second row) move u off from sample 133, the first after u* left 0, by up to 0.13 and 0.006 m/s^3."""
    plan = plan_walk(TALOS, 2, 0.15, turn=0.2, start=(0.4, -0.3, 0.5))  # c0 and the frame away from the world's
    model = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height, cls).model
    assert model.E2 is None  # the feet part d_k is zero: the preview's disturbance is the affine part's alone
    timeline = build_timeline(plan, TALOS)
    frame = frame_of(model, timeline, TALOS)
    assert (frame is None) == (cls == "paper")
    n = timeline.n_samples
    ref = timeline.zmp_reference
    st = Online1Stepper(model, plan.sampling_period, Online1Options(linearisation="tangent", preview_horizon=0.3))
    h = st.horizon
    c0 = ref[0].copy()
    st.reset(c0)
    ct = model.cart_table
    A1, B1, C1, A2, B2, C2 = ct.A1, ct.B1, ct.C1, model.A2, model.B2, model.C2
    origin = np.zeros((n, 2)) if frame is None else np.asarray(frame.origin, dtype=float)
    heading = np.zeros(n) if frame is None else np.asarray(frame.heading, dtype=float)

    x1, x2 = _state(c0), np.zeros(model.n2)  # eq. 9's state, by hand (world X1)
    x2e = np.zeros(model.n2)  # the tangent's affine part X2e_{k-1}, by hand
    got, want = [], []  # per sample (u, X1, X2, p) of the stepper and by hand
    u_part = np.zeros(SAMPLES)  # |K2 X2e_{k-1}|: what the affine part moves u_k by through the feedback
    for k in range(1, SAMPLES + 1):
        u, x1_out, p = st.step(ref[k : k + h], None if frame is None else frame[k : k + h])

        # eq. 19-22: the preview law of the linearisation the stepper used at this sample
        assert st._star is not None and st._ctl is not None
        x1_star, theta, u_star = st._star
        g = st._ctl.gains
        rt, rot = _rotations(theta)
        ul_star = rt @ u_star
        rows = np.minimum(np.arange(k, k + h), n - 1)  # the plan's last sample held past its end, as the preview
        x1_at_c0 = (_state(c0)[None, :] - _states(origin[rows])) @ rot.T  # X1~ at X1 = c0 of every sample j
        e = (_kron_rows(ul_star, x1_at_c0) - _kron_rows(ul_star, x1_star[None, :])) @ B2.T
        win = np.empty((h, model.n2))
        prev = x2e
        for i in range(h):
            prev = win[i] = A2 @ prev + e[i]
        disturbance = win @ (rt.T @ C2).T  # R* C2 X2e over the window [m]
        target = ref[rows] - c0 - disturbance
        want_u = np.einsum("imp,ip->m", g.f, target) - g.K @ np.concatenate([x1 - _state(c0), x2 - x2e])
        u_part[k - 1] = np.abs(g.K[:, N1:] @ x2e).max()
        x2e = win[0]

        # eq. 9 from the stepper's u_k
        x1 = A1 @ x1 + B1 @ u
        frt, frot = _rotations(heading[k])
        x2 = A2 @ x2 + B2 @ _kron_rows(frt @ u, (frot @ (x1 - _state(origin[k])))[None, :])[0]
        got.append(np.concatenate([u, x1_out, st._x2u, p]))
        want.append(np.concatenate([want_u, x1, x2, C1 @ x1 + frt.T @ C2 @ x2]))
    got_a, want_a = np.array(got), np.array(want)
    parts = {"u": slice(0, 2), "X1": slice(2, 8), "X2": slice(8, 8 + model.n2), "p": slice(8 + model.n2, None)}
    tolerances = {"u": 1e-8, "X1": 1e-12, "X2": 1e-12, "p": 1e-12}  # u: its gains reach 1e5 (K1 X1 ~ 1e4 m/s^3)
    for name, cols in parts.items():
        err = np.abs(got_a[:, cols] - want_a[:, cols]).max(axis=1)
        bad = err > tolerances[name]
        assert not bad.any(), f"{name} off from sample {1 + int(np.argmax(bad))}, by up to {err.max():.3g}"
    # the affine part took part: u* moved (the tangent linearised again), and X2e moves u far beyond the tolerance
    assert st.relinearisations >= 2
    assert u_part.max() > 1e3 * tolerances["u"]
