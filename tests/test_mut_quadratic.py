"""engine.models.quadratic's model checks and data file judged whole (docs/results.md "tests", session 9, mut9a):
each matrix's shape and finiteness refused naming it and both shapes, the legacy feet inputs padded with zero
columns (the same model), the frame rules, stability by the spectral radius, and the file's round trip and
refusals."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from engine.errors import ModelError, ParameterError
from engine.models.quadratic import QuadraticSystem

ZC, TS = 0.8, 0.005


def parts(n2=3, e=11, seed=0):
    rng = np.random.default_rng(seed)
    return dict(
        A2=np.diag(np.linspace(0.2, 0.9, n2)),
        B2=rng.normal(size=(n2, 12)),
        C2=rng.normal(size=(2, n2)),
        E2=None if e is None else rng.normal(size=(n2, e)),
    )


@pytest.mark.parametrize(
    "name, shape, message",
    [
        ("B2", (3, 11), "B2 must be 3x12, got (3, 11)"),
        ("B2", (2, 12), "B2 must be 3x12, got (2, 12)"),
        ("C2", (3, 3), "C2 must be 2x3, got (3, 3)"),
        ("C2", (2, 4), "C2 must be 2x3, got (2, 4)"),
        ("E2", (3, 10), "E2 must be 3x11, got (3, 10)"),
        ("E2", (2, 11), "E2 must be 3x11, got (2, 11)"),
    ],
)
def test_each_matrix_of_the_wrong_shape_is_refused_naming_it_and_both_shapes(name, shape, message):
    p = parts()
    p[name] = np.ones(shape)
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, **p)
    assert e.value.message == message


@pytest.mark.parametrize("name", ["A2", "B2", "C2", "E2"])
def test_a_non_finite_entry_is_refused_naming_its_matrix(name):
    p = parts()
    bad = np.array(p[name], dtype=float)
    bad[-1, -1] = np.nan if name != "C2" else np.inf
    p[name] = bad
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, **p)
    assert e.value.message == f"{name} has non-finite entries"


@pytest.mark.parametrize("A2", [np.zeros(3), np.zeros((0, 0)), np.zeros((2, 2, 2))])
def test_a2_must_be_a_square_matrix_with_at_least_one_state(A2):
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, A2, np.zeros((1, 12)), np.zeros((2, 1)))
    assert e.value.message == f"A2 must be a square matrix, got shape {np.shape(A2)}"


def test_a2_that_is_not_square_is_refused_as_its_shape():
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, np.zeros((3, 2)), np.zeros((3, 12)), np.zeros((2, 3)))
    assert e.value.message == "A2 must be 3x3, got (3, 2)"


@pytest.mark.parametrize("rho, stable", [(0.999, True), (1.0, False), (-1.0001, False)])
def test_a2_is_stable_by_its_spectral_radius(rho, stable):
    p = parts(e=None)
    # a rotation of radius rho: complex eigenvalues, rho's modulus (the spectral radius, not the largest real part)
    p["A2"] = np.array([[0.0, -rho, 0.0], [rho, 0.0, 0.0], [0.0, 0.0, 0.1]])
    if stable:
        assert QuadraticSystem(ZC, TS, **p).n2 == 3
        return
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, **p)
    assert e.value.message == f"A2 is not stable: spectral radius {abs(rho):.6f} >= 1"


@pytest.mark.parametrize("columns", [5, 9])
def test_a_legacy_feet_input_is_the_same_model_with_zero_columns_for_the_later_channels(columns):
    p = parts(e=columns)
    m = QuadraticSystem(ZC, TS, **p)
    assert m.E2.shape == (3, 11) and m.E2.dtype == float
    np.testing.assert_array_equal(m.E2[:, :columns], p["E2"])
    np.testing.assert_array_equal(m.E2[:, columns:], 0.0)
    with pytest.raises(ModelError, match="E2 must be 3x11, got"):
        QuadraticSystem(ZC, TS, **{**p, "E2": np.ones((2, columns))})  # the legacy widths only with n2 rows


def test_the_frame_rules():
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, **parts(), frame=None)
    assert e.value.message == "a model with a feet input (E2) needs a walk frame"
    with pytest.raises(ModelError) as e:
        QuadraticSystem(ZC, TS, **parts(e=None), frame="pelvis")
    assert e.value.message == "unknown walk frame 'pelvis'; known: stance_foot, zmp_reference or none"
    for frame in (None, "stance_foot", "zmp_reference"):
        assert QuadraticSystem(ZC, TS, **parts(e=None), frame=frame).frame == frame
    m = QuadraticSystem(ZC, TS, [[0.5]], [[1] * 12], [[1], [2]], frame=None)  # lists of integers: float matrices
    assert m.A2.dtype == m.B2.dtype == m.C2.dtype == float and m.n2 == 1


def test_the_data_file_round_trips_every_field_and_refuses_what_is_not_one(tmp_path):
    for e in (11, None):
        m = QuadraticSystem(ZC, TS, **parts(e=e), frame="zmp_reference", provenance={"robot": "bot", "seed": 3})
        d = m.to_dict()
        assert d["format"] == "quadgait.quadratic_system/1" and d["frame"] == "zmp_reference"
        assert (d["com_height"], d["sampling_period"], d["provenance"]) == (ZC, TS, {"robot": "bot", "seed": 3})
        assert (d["E2"] is None) == (e is None)
        path = tmp_path / "m.json"
        m.save(path)
        back = QuadraticSystem.load(path)
        assert json.loads(path.read_text()) == d
        for k in ("A2", "B2", "C2"):
            np.testing.assert_array_equal(getattr(back, k), getattr(m, k))
        assert (back.E2 is None) == (e is None) and (e is None or np.array_equal(back.E2, m.E2))
        assert (back.com_height, back.sampling_period, back.frame, back.provenance) == (
            ZC,
            TS,
            "zmp_reference",
            m.provenance,
        )
    d = QuadraticSystem(ZC, TS, **parts(e=None), frame=None).to_dict()
    del d["provenance"]
    assert QuadraticSystem.from_dict(d).provenance == {} and QuadraticSystem.from_dict(d).frame is None
    for bad, message in (
        ([], "not a quadgait quadratic-system file"),
        ({**d, "format": "other"}, "not a quadgait quadratic-system file"),
        ({k: v for k, v in d.items() if k != "C2"}, "quadratic-system file lacks 'C2'"),
        ({k: v for k, v in d.items() if k != "frame"}, "quadratic-system file lacks 'frame'"),
    ):
        with pytest.raises(ModelError) as err:
            QuadraticSystem.from_dict(bad)
        assert err.value.message.startswith(message)
    with pytest.raises(ModelError) as err:
        QuadraticSystem.load(tmp_path / "none.json")
    assert str(tmp_path / "none.json") in err.value.message and "cannot read" in err.value.message
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ModelError, match="cannot read quadratic-system file"):
        QuadraticSystem.load(tmp_path / "bad.json")


# ----------------------------------------------------------------------------- models.cart_table


def test_the_cart_tables_matrices_are_eq_5_to_8_for_its_height_period_and_gravity():
    from engine.models.cart_table import GRAVITY, CartTable

    ct = CartTable(0.9, 0.01, gravity=9.7)
    ts = 0.01
    np.testing.assert_array_equal(ct.A, [[1.0, ts, ts * ts / 2], [0.0, 1.0, ts], [0.0, 0.0, 1.0]])
    np.testing.assert_array_equal(ct.B, [[ts**3 / 6], [ts * ts / 2], [ts]])
    np.testing.assert_array_equal(ct.C, [[1.0, 0.0, -0.9 / 9.7]])
    np.testing.assert_array_equal(ct.A1, np.kron(np.eye(2), ct.A))
    np.testing.assert_array_equal(ct.B1, np.kron(np.eye(2), ct.B))
    np.testing.assert_array_equal(ct.C1, np.kron(np.eye(2), ct.C))
    assert CartTable(0.9, 0.01).C[0, 2] == -0.9 / GRAVITY and GRAVITY == 9.81
    for zc, ts, field in (
        (0.0, 0.01, "com_height"),
        (math.nan, 0.01, "com_height"),
        (0.9, -0.01, "sampling_period"),
        (0.9, math.inf, "sampling_period"),
    ):
        with pytest.raises(ParameterError) as e:
            CartTable(zc, ts)
        assert e.value.field == field and "must be positive" in e.value.message and field in e.value.message


def test_the_cart_tables_states_are_the_recursion_of_eq_5_from_any_start():
    """axis_states / simulate judged whole: the cumulative sums are z_k = A z_{k-1} + B u_k from any (x, x', x'')_0,
    column by column, both axes of simulate independently."""
    from engine.models.cart_table import CartTable

    ct = CartTable(0.8, 0.005)
    rng = np.random.default_rng(4)
    u = rng.normal(size=(40, 2))
    x0 = np.array([0.3, -0.2, 0.5, -1.0, 0.7, -0.4])
    want, z = [], x0.copy()
    for uk in u:
        z = ct.A1 @ z + ct.B1 @ uk
        want.append(z)
    np.testing.assert_allclose(ct.simulate(u, x0), np.array(want), rtol=1e-12, atol=1e-12)
    pos, vel, acc = ct.axis_states(u, (0.3, -0.2, 0.5))  # two columns: two independent sequences
    for col in range(2):
        z, rows = np.array([0.3, -0.2, 0.5]), []
        for uk in u[:, col]:
            z = ct.A @ z + ct.B[:, 0] * uk
            rows.append(z)
        np.testing.assert_allclose(
            np.column_stack([pos[:, col], vel[:, col], acc[:, col]]), rows, rtol=1e-12, atol=1e-12
        )
    p, v, a = ct.axis_states(np.zeros(5))
    assert p.shape == (5,) and not p.any() and not v.any() and not a.any()
    np.testing.assert_array_equal(ct.rest_state(np.array([0.4, -0.1])), [0.4, 0, 0, -0.1, 0, 0])


# ----------------------------------------------------------------------------- control.bspline


def test_the_local_basis_is_the_b_splines_recombined_and_its_states_are_its_responses():
    """design_matrix / local_basis judged whole: the clamped cubic B-splines are a partition of unity, non-negative,
    each on at most four knot intervals; the new basis W = B T with T unit lower triangular of bandwidth n; each state
    matrix is what the dense recursion x_k = A x_{k-1} + b u_k gives for each column of W, and the recombined
    columns' responses are zero after their joint support (local) while the last ones run to the end."""
    from engine.control.bspline import design_matrix, local_basis
    from engine.models.cart_table import CartTable

    n, size = 240, 24
    Bm = design_matrix(n, size).toarray()
    assert Bm.shape == (n, size) and Bm.min() >= 0.0
    np.testing.assert_allclose(Bm.sum(axis=1), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Bm[0], np.eye(size)[0], atol=1e-15)
    np.testing.assert_allclose(Bm[-1], np.eye(size)[-1], atol=1e-15)
    interval = (n - 1) / (size - 3)
    for j in range(size):
        nz = np.flatnonzero(Bm[:, j])
        assert nz.size and nz[-1] - nz[0] <= 4 * interval + 1
    ct = CartTable(0.8, 0.005)
    A, b = ct.A, ct.B[:, 0]
    lb = local_basis(n, size, A, b)
    T = lb.change.toarray()
    np.testing.assert_array_equal(np.diag(T), 1.0)
    assert not np.triu(T, 1).any() and not np.tril(T, -4).any()  # bandwidth 3 below the diagonal
    W = lb.inputs.toarray()
    np.testing.assert_allclose(W, Bm @ T, rtol=0, atol=1e-12)
    x = np.zeros((3, size))
    dense = np.empty((n, 3, size))
    for k in range(n):
        x = A @ x + np.outer(b, W[k])
        dense[k] = x
    scale = np.abs(dense).max()
    for i in range(3):
        np.testing.assert_allclose(lb.states[i].toarray(), dense[:, i, :], rtol=0, atol=1e-9 * scale)
    ends = [np.flatnonzero(np.abs(lb.states[0].toarray()[:, j]) > 0).max() for j in range(size)]
    assert ends[0] < n // 2 and ends[-1] == n - 1  # the first ones local, the last ones to the end
    with pytest.raises(ParameterError) as e:
        design_matrix(n, 3)
    assert e.value.field == "options.basis_size" and "at least 4 functions, got 3" in e.value.message


# ----------------------------------------------------------------------------- control.preview


@pytest.mark.parametrize("horizon", [1, 17, 40])
def test_the_preview_gains_are_eq_23_24_by_a_plain_loop_with_the_tail_summed(horizon):
    """preview_gains judged whole: P solves the DARE, K = (R + B'PB)^-1 B'PA, f_i = (R + B'PB)^-1 B' (A_cl')^i C'Qe for
    i < N_L, the last one with the tail sum over i >= N_L folded in ((I - A_cl')^-1 A_cl'^N_L C'Qe); weights as
    scalars or matrices; cached and read-only; bad shapes, weights and horizons refused naming them."""
    from engine.control.preview import preview_gains
    from engine.models.cart_table import CartTable

    ct = CartTable(0.8, 0.01)
    A, B, C = ct.A1, ct.B1, ct.C1
    Q, R = np.array([[2.0, 0.3], [0.3, 1.0]]), 1e-5
    g = preview_gains(A, B, C, Q, R, horizon)
    Rm = R * np.eye(2)
    P = g.P
    S = Rm + B.T @ P @ B
    np.testing.assert_allclose(
        A.T @ P @ A - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A) + C.T @ Q @ C, P, rtol=1e-9, atol=1e-12
    )
    np.testing.assert_allclose(g.K, np.linalg.solve(S, B.T @ P @ A), rtol=1e-9, atol=1e-12)
    Acl = (A - B @ g.K).T
    want, M = [], C.T @ Q
    for _ in range(horizon):
        want.append(np.linalg.solve(S, B.T @ M))
        M = Acl @ M
    tail = np.linalg.solve(S, B.T @ np.linalg.solve(np.eye(6) - Acl, M))
    want[-1] = want[-1] + tail
    assert g.f.shape == (horizon, 2, 2) and g.horizon == horizon
    np.testing.assert_allclose(g.f, np.array(want), rtol=1e-9, atol=1e-12 * np.abs(g.f).max())
    np.testing.assert_allclose(g.closed_loop, A - B @ g.K, rtol=0, atol=1e-15)
    assert g.riccati_residual() < 1e-9
    assert preview_gains(A, B, C, Q, R, horizon) is g and not g.f.flags.writeable and not g.K.flags.writeable
    same = preview_gains(A, B, C, Q, Rm, horizon)  # a scalar weight is that times the identity
    np.testing.assert_array_equal(same.K, g.K)
    for bad, field in (
        (dict(horizon=0), "preview_horizon"),
        (dict(horizon=2.0), "preview_horizon"),
        (dict(R=-1.0), "R"),
        (dict(Qe=np.eye(3)), "Qe"),
        (dict(Qe=np.array([[1.0, 0], [0, np.nan]])), "Qe"),
        (dict(B=B[:5]), "B"),
        (dict(C=C[:, :5]), "C"),
    ):
        kw = dict(A=A, B=B, C=C, Qe=Q, R=R, horizon=horizon) | bad
        with pytest.raises(ParameterError) as e:
            preview_gains(kw["A"], kw["B"], kw["C"], kw["Qe"], kw["R"], kw["horizon"])
        assert e.value.field == field


def test_preview_tracking_is_eq_22_by_a_plain_loop_over_held_windows():
    """feedforward / window_feedforward / track / PreviewController judged whole against eq. 22 written as a loop:
    u_k = -K X_{k-1} + sum_i f_i p_ref_{k-1+i}, the window held at the reference's last row past its end;
    X_k = A X_{k-1} + B u_k, p_k = C X_k; from any X_0; the direct and FFT correlations and the stepped form agree."""
    from engine.control.preview import (
        PreviewController,
        feedforward,
        gain_pairs,
        preview_gains,
        track,
        window_feedforward,
    )
    from engine.models.cart_table import CartTable

    ct = CartTable(0.8, 0.01)
    g = preview_gains(ct.A1, ct.B1, ct.C1, 1.0, 1e-6, 30)
    rng = np.random.default_rng(9)
    n = 80
    ref = np.cumsum(rng.normal(scale=0.01, size=(n, 2)), axis=0)
    x0 = rng.normal(scale=0.01, size=6)
    h = g.horizon
    padded = np.vstack([ref, np.repeat(ref[-1:], h, axis=0)])
    want_v = np.array([sum(g.f[i] @ padded[k + i] for i in range(h)) for k in range(n)])
    np.testing.assert_allclose(feedforward(g, ref), want_v, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(window_feedforward(g.f, padded[: n + h - 1]), want_v, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(
        window_feedforward(g.f, padded[: n + h - 1], pairs=gain_pairs(g.f)), want_v, rtol=1e-10, atol=1e-12
    )
    assert [(a, b) for a, b, _ in gain_pairs(g.f)] == [(0, 0), (1, 1)]  # x and y decoupled
    x, us, xs = x0.copy(), [], []
    for k in range(n):
        u = -g.K @ x + want_v[k]
        x = g.A @ x + g.B @ u
        us.append(u), xs.append(x)
    t = track(g, ref, x0)
    np.testing.assert_allclose(t.u, us, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(t.x, xs, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(t.p, np.array(xs) @ g.C.T, rtol=1e-9, atol=1e-12)
    c = PreviewController(g)
    with pytest.raises(RuntimeError, match="before reset"):
        c.state
    c.reset(x0)
    for k in range(n):
        u, xk, p = c.step(padded[k : k + h][: max(1, min(h, n - k))])  # windows shorter near the end: held
        np.testing.assert_allclose(u, us[k], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(xk, xs[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(p, g.C @ xs[k], rtol=1e-9, atol=1e-12)
