"""The identification's fast paths: the pole search's exact Jacobian, and walks computed on several cores."""

import numpy as np
import pytest

from engine.identification import fit


def _axis_data(seed, walks=3, n=400, channels=5):
    rng = np.random.default_rng(seed)
    data = []
    for _ in range(walks):
        w = rng.normal(size=(channels, n))
        r = np.sin(np.arange(n) * 0.05) + 0.1 * rng.normal(size=n)
        sw = np.ones(n)
        sw[:2] = 0.0
        data.append((w, r, sw))
    return data


@pytest.mark.parametrize("m", [1, 2, 3])
def test_the_pole_search_jacobian_is_the_derivative_of_its_residuals(m):
    data = _axis_data(m)
    problem = fit._Projection(data)
    # poles well inside the unit circle, where central differences are accurate to ~1e-9
    theta = 0.5 * fit._theta_start(m, 0.005) + np.random.default_rng(9).normal(size=2 * m) * 0.05
    J = problem.jacobian(theta)
    h = 1e-5
    fd = np.column_stack(
        [(problem.residuals(theta + h * e) - problem.residuals(theta - h * e)) / (2 * h) for e in np.eye(theta.size)]
    )
    assert J.shape == (sum(d[1].size for d in data), 2 * m)
    assert np.abs(J - fd).max() <= 1e-6 * np.abs(J).max()


def test_the_betas_are_the_ridge_least_squares_solution_of_their_normal_equations():
    data = _axis_data(4)
    theta = fit._theta_start(2, 0.005)
    beta = fit._solve_beta_on(theta, data)
    regs = [fit._Regressors(fit._den(theta), w) for w, _, _ in data]
    G = sum((reg.phi * sw**2) @ reg.phi.T for reg, (_, _, sw) in zip(regs, data))
    h = sum((reg.phi * sw**2) @ r for reg, (_, r, sw) in zip(regs, data))
    G = G + fit.RIDGE * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
    assert np.allclose(G @ beta, h, rtol=0, atol=1e-9 * np.abs(h).max())


def test_walks_computed_on_two_processes_are_the_serial_walks():
    from engine.identification.dataset import make_dataset
    from engine.robots.registry import load_robot

    robot = load_robot("talos")
    serial = make_dataset(robot, 2, 3, 0.02, workers=1)
    parallel = make_dataset(robot, 2, 3, 0.02, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        assert a.plan == b.plan and a.family == b.family
        for name in ("u", "x1", "residual", "weight"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
