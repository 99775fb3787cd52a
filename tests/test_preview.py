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


@pytest.mark.parametrize("seed", range(5))
def test_the_pair_shortcut_equals_the_loop(seed):
    """A real system with real and complex-conjugate modes (one of each pair filtered)."""
    rng = np.random.default_rng(seed)
    n = 7
    F = rng.normal(size=(n, n))
    F *= 0.97 / np.abs(np.linalg.eigvals(F)).max()
    G = rng.normal(size=(n, 3))
    v, x0 = rng.normal(size=(300, 3)), rng.normal(size=n)
    rec = lti.Recursion(F, G)
    assert rec.pairs_ok and np.iscomplexobj(rec.lam_c) and rec.lam_c.size >= 1
    assert np.abs(rec.run(v, x0) - lti.simulate_loop(F, G, v, x0)).max() < 1e-10


def test_bad_weights_are_refused():
    m = CartTable(0.8, 0.005)
    with pytest.raises(ParameterError):
        preview_gains(m.A1, m.B1, m.C1, -1.0, 1e-6, 100)
    with pytest.raises(ParameterError):
        preview_gains(m.A1, m.B1, m.C1, 1.0, 1e-6, 0)
    with pytest.raises(ParameterError):
        preview_gains(m.A1, m.B1[:3], m.C1, 1.0, 1e-6, 10)


def _riccati_residual(A, B, Q, R, P):
    S = R + B.T @ P @ B
    rhs = A.T @ P @ A + Q - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)
    return np.abs(rhs - P).max() / np.abs(P).max()


def test_doubling_solves_eq_24_where_the_input_barely_reaches_slow_modes():
    """The linearised quadratic system's case: lightly damped modes the input hardly moves."""
    from scipy.linalg import solve_discrete_are

    from engine.control.riccati import solve_dare

    ct = CartTable(0.85, 0.005)
    rng = np.random.default_rng(3)
    n2 = 6
    blocks = []
    for f in (0.9, 1.7, 3.1):
        w = 2 * np.pi * f * 0.005
        rho = 0.9995
        blocks.append(np.array([[2 * rho * np.cos(w), 1.0], [-rho * rho, 0.0]]))
    A2 = np.zeros((n2, n2))
    for i, b in enumerate(blocks):
        A2[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = b
    A = np.block([[ct.A1, np.zeros((6, n2))], [np.zeros((n2, 6)), A2]])
    B = np.vstack([ct.B1, 1e-6 * rng.normal(size=(n2, 2))])
    C = np.hstack([ct.C1, rng.normal(size=(2, n2))])
    Q, R = C.T @ C, 1e-6 * np.eye(2)
    P = solve_dare(A, B, Q, R)
    assert _riccati_residual(A, B, Q, R, P) < 1e-9
    assert np.allclose(P, P.T) and np.linalg.eigvalsh(P).min() > -1e-9 * np.abs(P).max()
    # on the cart-table alone it agrees with SciPy's QZ solver
    Qc = ct.C1.T @ ct.C1
    assert (
        np.abs(solve_dare(ct.A1, ct.B1, Qc, R) - solve_discrete_are(ct.A1, ct.B1, Qc, R)).max()
        < 1e-8 * np.abs(solve_discrete_are(ct.A1, ct.B1, Qc, R)).max()
    )


def _cart_table_dare():
    ct = CartTable(0.85, 0.005)
    return ct.A1, ct.B1, ct.C1.T @ ct.C1, 1e-6 * np.eye(2)


def test_riccati_doubling_answers_alone(monkeypatch):
    """The doubling path solves eq. 24 without SciPy's solver (made to fail here)."""
    import engine.control.riccati as riccati

    def refuse(*a, **k):
        raise AssertionError("the fallback was used")

    monkeypatch.setattr(riccati, "solve_discrete_are", refuse)
    A, B, Q, R = _cart_table_dare()
    P = riccati.solve_dare(A, B, Q, R)
    assert _riccati_residual(A, B, Q, R, P) < 1e-10 and np.array_equal(P, P.T)


def test_a_singular_doubling_becomes_a_convergence_error_naming_the_model():
    """W_0 = I + B R^-1 B^T Q singular (an indefinite weight): neither the doubling nor SciPy's
    QZ solver has a stabilising solution, and the caller gets the engine's error, never a LinAlgError."""
    from engine.control.riccati import solve_dare
    from engine.errors import ConvergenceError

    A = np.array([[0.9, 0.2], [0.0, 0.5]])
    B = np.array([[1.0], [0.0]])
    Q, R = np.diag([-1.0, 1.0]), np.eye(1)
    assert abs(np.linalg.det(np.eye(2) + B @ B.T @ Q)) < 1e-15
    with pytest.raises(ConvergenceError, match="test model") as info:
        solve_dare(A, B, Q, R, "the test model")
    assert "failed at doubling 1" in str(info.value) and "QZ" in str(info.value)


def test_a_model_that_is_not_stabilisable_becomes_a_convergence_error():
    """An unstable mode the input cannot reach: the doubling overflows, QZ refuses, ConvergenceError."""
    from engine.control.riccati import solve_dare
    from engine.errors import ConvergenceError

    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ConvergenceError, match="unreachable"):
        solve_dare(A, B, np.eye(2), np.eye(1), "the unreachable model")


def test_scipy_solves_eq_24_when_the_doubling_stops_short(monkeypatch):
    from scipy.linalg import solve_discrete_are

    from engine.control import riccati

    ct = CartTable(0.85, 0.005)
    Q, R = ct.C1.T @ ct.C1, 1e-6 * np.eye(2)
    monkeypatch.setattr(riccati, "MAX_DOUBLINGS", 1)
    P = riccati.solve_dare(ct.A1, ct.B1, Q, R)
    assert _riccati_residual(ct.A1, ct.B1, Q, R, P) < 1e-9
    assert np.allclose(P, solve_discrete_are(ct.A1, ct.B1, Q, R))


@pytest.mark.parametrize("seed", range(3))
def test_the_modal_output_is_the_output_of_the_loop(seed):
    """Recursion.output(v, C) = C x of the plain recursion from rest (the off-line engine's J v, J^T y)."""
    rng = np.random.default_rng(10 + seed)
    n = 6
    F = rng.normal(size=(n, n))
    F *= 0.999 / np.abs(np.linalg.eigvals(F)).max()
    G, C = rng.normal(size=(n, 4)), rng.normal(size=(3, n))
    v = rng.normal(size=(500, 4))
    want = lti.simulate_loop(F, G, v, np.zeros(n)) @ C.T
    assert np.abs(lti.Recursion(F, G).output(v, C) - want).max() < 1e-10 * np.abs(want).max()
