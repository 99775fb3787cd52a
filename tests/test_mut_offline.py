"""engine.engines.offline's solver and problem judged by their defining equations (docs/results.md "tests",
session 10, mut10a1).

``gauss_newton`` on a small problem of known form (two independent residuals atan(z_a), whose Gauss-Newton step
from z = 2 overshoots: the Levenberg-Marquardt damping must act): every step taken is (J^T J + mu D) dz = -J^T e for
one mu >= 0 shared by both axes, D the cart-table part's diagonal; a step that raised the cost is never kept; after a
kept step the damping falls, back to the plain Gauss-Newton step (mu = 0) before the end. ``OfflineProblem.build``:
the reduced parameters are jerks whose cart-table response from rest at c0 is the problem's own state, ending at
rest over the last reference point, and its residuals are eq. 9's ZMP against the reference and the weighted jerk.
"""

from __future__ import annotations

import math
import re
import types

import numpy as np
import pytest
from scipy import sparse

from engine.engines.offline import OfflineOptions, OfflineProblem, gauss_newton, lower_banded
from engine.errors import ConvergenceError, ParameterError
from engine.models.store import ModelStore
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS


class _Atan:
    """e(z) = (atan(z_x), atan(z_y)) with one parameter per axis; the cart-table part's normal matrix is h0.

    Records the point of every iteration (``_local`` is called once per iteration, at the point it starts from)."""

    def __init__(self, start: tuple[float, float], h0: float = 2.0, uphill: bool = False) -> None:
        self.h0 = h0
        self.start = np.array(start)
        self.ref = np.zeros((1, 2))
        self.points: list[np.ndarray] = []
        self.uphill = uphill  # every move away from the start raises the cost (the Jacobian then lies)

    def linear_normal_matrix(self):
        return sparse.csr_matrix([[self.h0]])

    def slow_preconditioner(self):
        return None

    def linear_gradient(self):
        return -self.h0 * self.start[None, :]  # z = -H0^-1 g: the start

    def residuals(self, z):
        e = np.arctan(z) + (np.linalg.norm(z - self.start) if self.uphill else 0.0)
        return e.copy(), e[None, :]

    def _local(self, z):
        self.points.append(z.copy())
        return ("local", z.copy())

    def jvp(self, z, v, local=None):
        assert local is not None and np.array_equal(local[1], z)  # the point's own local part
        return v / (1.0 + z**2)

    def vjp(self, z, y, local=None):
        assert local is not None and np.array_equal(local[1], z)
        return y / (1.0 + z**2)


def _damping_of(prob: _Atan, z0: np.ndarray, z1: np.ndarray) -> np.ndarray:
    """mu per axis of the step z0 -> z1, from (J^2 + mu D) dz = -J e (D = h0): the LM equation solved for mu."""
    J, e = 1.0 / (1.0 + z0**2), np.arctan(z0)
    return (-J * e / (z1 - z0) - J**2) / prob.h0


def test_gauss_newton_damps_a_step_that_raises_the_cost_and_returns_to_the_plain_step():
    prob = _Atan((2.0, 1.8), h0=1e3)  # Newton's step on atan from beyond 1.39 overshoots: the cost would rise
    costs = []
    z, rep = gauss_newton(
        prob,  # type: ignore[arg-type]
        OfflineOptions(tolerance=1e-9, max_iterations=40),
        lambda f, m: costs.append(float(re.search(r"cost (\S+),", m).group(1))),
    )
    assert np.abs(z).max() < 1e-9 and rep["converged"]  # the root of atan
    points = [*prob.points, z]
    assert np.allclose(points[0], prob.start)  # the start: the cart-table part's optimum -H0^-1 g
    mus = [(a, _damping_of(prob, a, b)) for a, b in zip(points[:-1], points[1:]) if np.abs(a).max() > 1e-6]
    for a, mu in mus:  # every step solves the LM equation with one damping for both axes (where CG's 1e-4
        # relative residual leaves neither axis inexact: both residuals of a size)
        if np.abs(a).min() > 1e-2 * np.abs(a).max():
            assert mu[0] == pytest.approx(mu[1], rel=1e-6, abs=1e-12) and mu.min() > -1e-12
    mu = [float(m[np.argmax(np.abs(a))]) for a, m in mus]  # the damping read on the larger residual
    plain = prob.start - np.arctan(prob.start) * (1.0 + prob.start**2)  # the undamped Gauss-Newton step's end
    assert np.allclose(_damping_of(prob, prob.start, plain), 0.0, atol=1e-12)  # (the equation read back)
    assert float(np.sum(np.arctan(plain) ** 2)) > float(np.sum(np.arctan(prob.start) ** 2))  # it raises the cost,
    assert mu[0] * prob.h0 > 1e-2  # so the first step taken is damped (mu D against J^2 < 1)
    assert 1e-3 * mu[0] < mu[1] < mu[0]  # after a kept damped step the damping is lowered, not dropped at once
    # and the last one is a plain Gauss-Newton step again (the least damping, 1e-6 D, would read as 1e-6)
    assert abs(mu[-1]) < 1e-8
    full = [float(np.sum(np.arctan(p) ** 2)) for p in points]
    assert all(b < a for a, b in zip(full[:-1], full[1:]) if a > 1e-30)  # no step kept that raised the cost
    assert costs == pytest.approx(full[1:], rel=1e-3)  # the progress reports the cost reached
    assert rep["iterations"] == len(costs) == len(prob.points)
    assert rep["cost"] == pytest.approx(full[-1], abs=1e-30)


def test_gauss_newton_without_a_descent_direction_ends_at_its_bound():
    """Residuals that every move raises: no damping makes a step lower the cost; each iteration stops raising the
    damping past 1e6, takes that step, and the optimisation ends at its iteration bound as a ConvergenceError (no
    hang)."""
    prob = _Atan((0.5, 0.4), uphill=True)
    with pytest.raises(ConvergenceError) as err:
        gauss_newton(prob, OfflineOptions(tolerance=1e-9, max_iterations=3))  # type: ignore[arg-type]
    assert err.value.iterations == 3 and len(prob.points) == 3
    assert not np.array_equal(prob.points[1], prob.start)  # the step at the largest damping was taken
    assert err.value.residual > 0.0


class _Linear:
    """Residuals J z_a - b_a per axis (no second block): J^T J is exactly the cart-table part's normal matrix H0, so
    its banded Cholesky factor is an exact preconditioner. The start (-H0^-1 g) is the optimum of another b, one
    Gauss-Newton step away from this one's. ``slow``: a stand-in for the slow-mode preconditioner that records the
    points it is taken at and gives the same exact factor."""

    def __init__(self, slow: bool = False) -> None:
        rng = np.random.default_rng(6)
        n, m = 24, 6
        self.J = np.zeros((n, m))
        for j in range(m):  # local support: H0 banded
            self.J[4 * j : 4 * j + 7, j] = rng.normal(size=len(range(4 * j, min(n, 4 * j + 7))))
        self.b = rng.normal(size=(n, 2))
        self.b_start = self.b + rng.normal(size=(n, 2))
        self.ref = np.zeros((n, 2))
        self.H0 = self.J.T @ self.J
        self.taken: list[tuple] = []
        self.slow = slow

    def linear_normal_matrix(self):
        return sparse.csr_matrix(self.H0)

    def linear_gradient(self):
        return -self.J.T @ self.b_start

    def slow_preconditioner(self):
        if not self.slow:
            return None
        prob = self

        class Slow:
            def at(self, ul, xl, to_world):
                prob.taken.append((ul.copy(), xl.copy(), to_world))

                def factory(mu):
                    H = prob.H0 + (mu + 1e-12) * np.diag(np.diag(prob.H0))
                    return lambda r: np.linalg.solve(H, r.reshape(2, -1).T).T.ravel()

                return factory

        return Slow()

    def world_sensitivity(self, gu, gx):
        return gu, gx

    def residuals(self, z):
        p = self.J @ z.reshape(2, -1).T - self.b  # (n, 2): the "ZMP" error, both axes
        return p.T.ravel(), p

    def _local(self, z):
        return z.reshape(2, -1).T.copy(), 2.0 * z.reshape(2, -1).T  # (u~, X1~): any pair the point determines

    def jvp(self, z, v, local=None):
        return (self.J @ v.reshape(2, -1).T).T.ravel()

    def vjp(self, z, y, local=None):
        return (self.J.T @ y.reshape(2, -1).T).T.ravel()


@pytest.mark.parametrize("slow", [False, True])
def test_gauss_newton_on_a_linear_problem_is_one_step_of_one_preconditioned_cg_iteration(slow):
    """The cart-table part's banded factor is J^T J itself here: each Gauss-Newton step takes one CG iteration, the
    first reaches the least-squares optimum and the second confirms it (the report counts both, and its ZMP change is
    the RMS over samples of the last step's change); with a slow-mode preconditioner it is taken at every
    iteration's point (u~, X1~) with the problem's own world sensitivities."""
    prob = _Linear(slow)
    z, rep = gauss_newton(prob, OfflineOptions(tolerance=1e-6))  # type: ignore[arg-type]
    want = np.linalg.lstsq(prob.J, prob.b, rcond=None)[0]  # (m, 2)
    np.testing.assert_allclose(z.reshape(2, -1).T, want, rtol=0, atol=1e-9)
    assert rep["iterations"] == 2 and rep["cg_iterations"] == 2 and rep["converged"]
    start = np.linalg.solve(prob.H0, prob.J.T @ prob.b_start)
    change = prob.J @ (want - start)  # the first step's change of the "ZMP": the second one's is ~0
    assert np.sqrt(np.mean(np.sum(change**2, axis=1))) > 1e-3 > rep["zmp_change_rms"]
    e, p = prob.residuals(z)
    assert rep["cost"] == pytest.approx(float(e @ e), rel=1e-12)
    assert rep["zmp_error_rms_model"] == pytest.approx(float(np.sqrt(np.mean(np.sum(p**2, axis=1)))), rel=1e-12)
    if slow:
        assert len(prob.taken) == 2
        ul, xl, to_world = prob.taken[0]
        np.testing.assert_allclose(ul, start, atol=1e-9)
        np.testing.assert_allclose(xl, 2.0 * start, atol=1e-9)
        assert to_world == prob.world_sensitivity
        np.testing.assert_allclose(prob.taken[1][0], want, atol=1e-9)


def test_gauss_newton_reports_the_rms_over_samples_of_the_last_change():
    """With the tolerance above the first step's change, the optimisation stops after it: the report's ZMP change is
    sqrt(mean_k |p_k^new - p_k^old|^2) of that step."""
    prob = _Linear()
    start = np.linalg.solve(prob.H0, prob.J.T @ prob.b_start)
    want = np.linalg.lstsq(prob.J, prob.b, rcond=None)[0]
    change = prob.J @ (want - start)
    rms = float(np.sqrt(np.mean(np.sum(change**2, axis=1))))
    _, rep = gauss_newton(prob, OfflineOptions(tolerance=min(1.0, 2 * rms)))  # type: ignore[arg-type]
    assert rep["iterations"] == 1 and rep["cg_iterations"] == 1
    assert rep["zmp_change_rms"] == pytest.approx(rms, rel=1e-6)


def test_gauss_newton_reports_its_progress_and_its_failure_in_millimetres():
    """progress(fraction, message): it / max_iterations, below 1 also at the last iteration (the caller's 100 % is
    the returned pattern), the cost and the step's ZMP change in mm; at the bound the ConvergenceError names the
    last change and the tolerance in mm."""
    prob = _Linear()
    start = np.linalg.solve(prob.H0, prob.J.T @ prob.b_start)
    want = np.linalg.lstsq(prob.J, prob.b, rcond=None)[0]
    rms = float(np.sqrt(np.mean(np.sum((prob.J @ (want - start)) ** 2, axis=1))))
    assert rms > 0.1  # [m]: printed to 0.001 mm, a factor of 1.001 shows
    calls = []
    z, rep = gauss_newton(prob, OfflineOptions(max_iterations=2), lambda f, m: calls.append((f, m)))  # type: ignore[arg-type]
    assert [f for f, _ in calls][0] == 0.5 and 0.9 < calls[1][0] < 1.0
    e0 = prob.residuals(start.T.ravel() + np.linalg.solve(prob.H0, prob.J.T @ (prob.b - prob.b_start)).T.ravel())[0]
    assert calls[0][1] == f"iteration 1: cost {float(e0 @ e0):.3e}, ZMP change {rms * 1e3:.3f} mm"
    assert rep["tolerance"] == 1e-4
    with pytest.raises(ConvergenceError) as err:
        gauss_newton(prob, OfflineOptions(max_iterations=1, tolerance=1e-3))  # type: ignore[arg-type]
    assert err.value.message == (
        f"the off-line optimisation did not converge in 1 iterations: the last step changed the ZMP by"
        f" {rms * 1e3:.3f} mm RMS (tolerance 1.000 mm)"
    )
    assert err.value.residual == pytest.approx(rms, rel=1e-6)


def test_lower_banded_is_lapacks_storage_of_the_lower_band():
    H = sparse.csr_matrix(np.array([[4.0, 1.0, 0.0], [1.0, 5.0, 2.0], [0.0, 2.0, 6.0]]))
    assert lower_banded(H).tolist() == [[4.0, 5.0, 6.0], [1.0, 2.0, 0.0]]


@pytest.fixture(scope="module")
def stored():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height, "feet_input")


PLAN = plan_walk(TALOS, 1, 0.1, turn=0.1, timing=Timing(0.6, 0.1, 0.4, 0.4), start=(0.3, -0.2, 0.4))


def test_the_reduced_parameters_are_jerks_from_rest_at_c0_to_rest_over_the_last_reference(stored):
    """For any z: states(z) is the cart-table driven by u(z) from rest (relative to c0 = the first reference point),
    ending at rest at p_ref_N - c0 (the end constraints hold for every z, not only at the optimum); the ZMP is eq. 9's
    in the model's walk frame; the residuals are sqrt(qe) (p - p_ref) and sqrt(r) u, axis by axis."""
    from engine.engines.quadratic_base import frame_of

    model = stored.model
    tl = build_timeline(PLAN, TALOS)
    opts = OfflineOptions(qe=2.0, r=3e-6)
    prob = OfflineProblem.build(tl, TALOS, model, opts)
    ref = tl.zmp_reference
    np.testing.assert_array_equal(prob.c0, ref[0])
    np.testing.assert_allclose(prob.ref, ref[1:] - ref[0], atol=1e-15)
    assert prob.qe == 2.0 and prob.r == 3e-6 and prob.basis_size == opts.size_for(tl.t[-1], 0.1)
    assert prob.n_params == 2 * (prob.basis_size - 4)
    rng = np.random.default_rng(4)
    z = 0.05 * rng.normal(size=prob.n_params)
    u, x1 = prob.states(z)
    assert u.shape == (tl.n_samples - 1, 2) and x1.shape == (tl.n_samples - 1, 6)
    np.testing.assert_allclose(x1, model.cart_table.simulate(u, np.zeros(6)), atol=1e-9)
    end = ref[-1] - ref[0]
    np.testing.assert_allclose(x1[-1], [end[0], 0, 0, end[1], 0, 0], atol=1e-9)
    np.testing.assert_allclose(u[-1], 0.0, atol=1e-9)
    frame = frame_of(model, tl, TALOS)
    x0 = np.array([ref[0, 0], 0, 0, ref[0, 1], 0, 0])
    _, _, p = model.simulate(u, x0, frame[1:])
    e, p_rel = prob.residuals(z)
    np.testing.assert_allclose(p_rel, p - ref[0], atol=1e-9)
    want = np.concatenate([math.sqrt(2.0) * (p - ref[1:]).T.ravel(), math.sqrt(3e-6) * u.T.ravel()])
    np.testing.assert_allclose(e, want, atol=1e-9)
    uz, x1w, pz = prob.zmp(z)
    np.testing.assert_allclose(x1w, x1 + x0, atol=1e-12)
    np.testing.assert_allclose(pz, p_rel, atol=1e-12)


def test_the_cart_table_start_is_the_optimum_of_the_linear_part(stored):
    """linear_gradient / linear_normal_matrix: z = -H0^-1 g minimises qe |p_ct - p_ref|^2 + r |u|^2 with the
    cart-table ZMP p_ct = x - z_c/g x'' (central differences of that cost vanish there)."""
    prob = OfflineProblem.build(build_timeline(PLAN, TALOS), TALOS, stored.model, OfflineOptions(r=1e-5))
    H0 = prob.linear_normal_matrix().toarray()
    g = prob.linear_gradient()
    z = -np.linalg.solve(H0, g)  # (m, 2)
    ct = stored.model.cart_table

    def cost(za):
        zz = za.T.ravel()
        u, x1 = prob.states(zz)
        p = x1 @ ct.C1.T
        return prob.qe * np.sum((p - prob.ref) ** 2) + prob.r * np.sum(u**2)

    rng = np.random.default_rng(1)
    c = cost(z)
    for _ in range(3):
        d = rng.normal(size=z.shape)
        d *= 1e-3 / np.linalg.norm(d)
        assert cost(z + d) > c and cost(z - d) > c
        assert abs(cost(z + d) - cost(z - d)) < 1e-6 * (cost(z + d) + cost(z - d) - 2 * c) + 1e-18


@pytest.mark.parametrize(
    "timing, options, words",
    [
        ("short", {}, "the plan has 15 samples; the off-line engine needs at least 16"),
        (None, {"basis_size": 400}, "at most"),
    ],
)
def test_the_offline_problem_refuses_a_plan_too_short_or_a_basis_too_large(stored, timing, options, words):
    # a timeline of 15 samples (no walk is that short: the refusal reads only its count)
    tl = build_timeline(PLAN, TALOS) if timing is None else types.SimpleNamespace(n_samples=15)
    with pytest.raises(ParameterError) as err:
        OfflineProblem.build(tl, TALOS, stored.model, OfflineOptions(**options))
    assert words in err.value.message
    assert err.value.field == ("footsteps" if timing is not None else "options.basis_size")
    if timing is None:
        n = tl.n_samples
        assert f"400 B-splines for {n - 1} samples: at most {(n - 1) // 2}" == err.value.message
