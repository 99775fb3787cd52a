"""engine/control/riccati.py's failure reports (issue 18: mutation testing): the evidence a
ConvergenceError carries says which path failed, after how many doublings, and why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.control import riccati
from engine.errors import ConvergenceError
from engine.models.cart_table import CartTable


def _cart_table_dare():
    ct = CartTable(0.85, 0.005)
    return ct.A1, ct.B1, ct.C1.T @ ct.C1, 1e-6 * np.eye(2)


def test_a_singular_first_doubling_reports_doubling_1_and_no_residual_yet():
    A = np.array([[0.9, 0.2], [0.0, 0.5]])
    B = np.array([[1.0], [0.0]])
    Q, R = np.diag([-1.0, 1.0]), np.eye(1)
    with pytest.raises(ConvergenceError) as info:
        riccati.solve_dare(A, B, Q, R, "the test model")
    e = info.value
    assert str(e).startswith(
        "the Riccati equation (eq. 24) of the test model has no stabilising solution: the doubling failed at doubling 1 ("
    )
    assert "), SciPy's QZ solver: " in str(e)
    assert e.iterations == 1 and e.residual == math.inf  # it failed before any change of H was measured


def test_an_overflowing_doubling_names_the_doubling_it_overflowed_at():
    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(ConvergenceError) as info:
        riccati.solve_dare(A, B, np.eye(2), np.eye(1), "the unreachable model")
    e = info.value
    assert f"the doubling overflowed at doubling {e.iterations}, SciPy's QZ solver: " in str(e)
    assert 1 < e.iterations < riccati.MAX_DOUBLINGS  # H grows as 2^(2^k): it overflows within a few doublings


def test_a_doubling_that_stops_short_and_a_refusing_scipy_report_both(monkeypatch):
    def refuse(*a, **k):
        raise ValueError("eigenvalues too close to the unit circle")

    monkeypatch.setattr(riccati, "MAX_DOUBLINGS", 2)
    monkeypatch.setattr(riccati, "solve_discrete_are", refuse)
    A, B, Q, R = _cart_table_dare()
    with pytest.raises(ConvergenceError) as info:
        riccati.solve_dare(A, B, Q, R, "the cart")
    e = info.value
    assert str(e) == (
        "the Riccati equation (eq. 24) of the cart has no stabilising solution: the doubling did not converge "
        "in 2 doublings, SciPy's QZ solver: eigenvalues too close to the unit circle"
    )
    assert e.iterations == 2 and 0 < e.residual < math.inf  # the last change of H


def test_a_non_finite_scipy_answer_is_a_convergence_error_not_a_gain(monkeypatch):
    monkeypatch.setattr(riccati, "MAX_DOUBLINGS", 1)
    monkeypatch.setattr(riccati, "solve_discrete_are", lambda *a: np.full((6, 6), np.nan))
    A, B, Q, R = _cart_table_dare()
    with pytest.raises(ConvergenceError) as info:
        riccati.solve_dare(A, B, Q, R, "the cart")
    e = info.value
    assert str(e) == "the Riccati equation (eq. 24) of the cart: SciPy's QZ solver returned non-finite values"
    assert e.iterations == 1 and 0 < e.residual < math.inf


def test_the_doubling_stops_once_h_changes_by_less_than_its_tolerance(monkeypatch):
    """The answer is H at the first doubling whose change is within TOL of |H| (the SDA's stopping
    rule), symmetrised: it satisfies eq. 24 and is never the SciPy fallback."""
    calls = []
    real = np.linalg.solve

    def counting(a, b):
        calls.append(1)
        return real(a, b)

    monkeypatch.setattr(riccati, "solve_discrete_are", lambda *a: pytest.fail("the fallback was used"))
    A, B, Q, R = _cart_table_dare()
    monkeypatch.setattr(riccati.np.linalg, "solve", counting)
    P = riccati.solve_dare(A, B, Q, R)
    monkeypatch.setattr(riccati.np.linalg, "solve", real)
    doublings = (len(calls) - 1) // 2  # one solve for G_0, two per doubling
    assert 1 < doublings < riccati.MAX_DOUBLINGS
    S = R + B.T @ P @ B
    rhs = A.T @ P @ A + Q - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)
    assert np.abs(rhs - P).max() < 1e-9 * np.abs(P).max()
    assert np.array_equal(P, P.T)
    # one doubling fewer has not converged: its H is not yet the solution
    monkeypatch.setattr(riccati, "MAX_DOUBLINGS", doublings - 1)
    monkeypatch.setattr(riccati, "solve_discrete_are", lambda *a: (_ for _ in ()).throw(ValueError("stop")))
    with pytest.raises(ConvergenceError, match=f"did not converge in {doublings - 1} doublings"):
        riccati.solve_dare(A, B, Q, R)


def test_the_error_names_the_model_by_default_and_a_singular_input_weight_fails_before_any_doubling(monkeypatch):
    A, B, Q, _ = _cart_table_dare()
    monkeypatch.setattr(riccati, "solve_discrete_are", lambda *a: (_ for _ in ()).throw(ValueError("singular R")))
    with pytest.raises(ConvergenceError) as info:
        riccati.solve_dare(A, B, Q, np.zeros((2, 2)))  # R^-1 does not exist: G_0 cannot be formed
    e = info.value
    assert str(e).startswith(
        "the Riccati equation (eq. 24) of the model has no stabilising solution: the doubling failed at doubling 0 ("
    )
    assert e.iterations == 0 and e.residual == math.inf


def test_an_overflowing_doubling_raises_no_floating_point_warning():
    """The overflow is expected and reported as a ConvergenceError: numpy's overflow and invalid
    warnings are silenced for the doubling (a service running with warnings as errors still answers)."""
    import warnings

    A = np.diag([2.0, 0.5])
    B = np.array([[0.0], [1.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ConvergenceError, match="overflowed at doubling"):
            riccati.solve_dare(A, B, np.eye(2), np.eye(1), "the unreachable model")
