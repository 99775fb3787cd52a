"""Preview control (eq. 22-24): the defining equations, not stored numbers."""

import numpy as np
import pytest

from engine.control import lti
from engine.control.preview import PreviewController, preview_gains, track
from engine.errors import ParameterError
from engine.models.cart_table import CartTable


@pytest.fixture(scope="module")
def gains():
    m = CartTable(0.8767, 0.005)
    return preview_gains(m.A1, m.B1, m.C1, 1.0, 1e-6, 320)


def test_riccati_residual_is_zero(gains):
    assert gains.riccati_residual() < 1e-10


def test_gains_follow_eq_23(gains):
    A, B, C, P, Q, R = gains.A, gains.B, gains.C, gains.P, gains.Qe, gains.R
    S = R + B.T @ P @ B
    assert np.allclose(gains.K, np.linalg.solve(S, B.T @ P @ A), rtol=1e-12, atol=0)
    acl_t = (A - B @ gains.K).T
    f3 = np.linalg.solve(S, B.T @ np.linalg.matrix_power(acl_t, 2) @ C.T @ Q)
    assert np.allclose(gains.f[2], f3, rtol=1e-10, atol=1e-14)


def test_closed_loop_is_stable(gains):
    assert np.abs(np.linalg.eigvals(gains.closed_loop)).max() < 1.0


def test_held_reference_is_tracked_without_offset(gains):
    # the tail of the feedforward makes sum f_i equal the static gain: a step of the reference
    # 2 m away ends with zero error (the truncated gains leave about 1 % of it)
    ref = np.tile([2.0, -1.0], (3000, 1))
    res = track(gains, ref, np.zeros(6))
    assert np.abs(res.p[-1] - ref[-1]).max() < 1e-8
    assert np.abs(res.x[-1, [1, 2, 4, 5]]).max() < 1e-8


def test_step_by_step_equals_batch(gains):
    rng = np.random.default_rng(0)
    ref = np.cumsum(rng.normal(0, 0.01, (500, 2)), axis=0)
    batch = track(gains, ref, np.zeros(6))
    ctl = PreviewController(gains)
    ctl.reset(np.zeros(6))
    us = np.array([ctl.step(ref[k : k + gains.horizon])[0] for k in range(len(ref))])
    assert np.abs(us - batch.u).max() < 1e-9 * np.abs(batch.u).max()


def test_modal_simulation_equals_loop():
    rng = np.random.default_rng(1)
    F = rng.normal(size=(5, 5))
    F *= 0.9 / np.abs(np.linalg.eigvals(F)).max()
    G = rng.normal(size=(5, 2))
    v = rng.normal(size=(400, 2))
    x0 = rng.normal(size=5)
    assert np.allclose(lti.simulate(F, G, v, x0), lti.simulate_loop(F, G, v, x0), atol=1e-10)


def test_bad_weights_are_refused():
    m = CartTable(0.8, 0.005)
    with pytest.raises(ParameterError):
        preview_gains(m.A1, m.B1, m.C1, -1.0, 1e-6, 100)
    with pytest.raises(ParameterError):
        preview_gains(m.A1, m.B1, m.C1, 1.0, 1e-6, 0)
    with pytest.raises(ParameterError):
        preview_gains(m.A1, m.B1[:3], m.C1, 1.0, 1e-6, 10)
