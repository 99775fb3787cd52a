"""engine.control.bspline, engine.control.preview and engine.models judged whole (docs/results.md "tests", session
11, mut11a): the smallest cubic basis is the Bernstein polynomials, a basis of more functions than samples is
refused when one of them has no sample and accepted when each has one, and its states stay its responses."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from engine.control.bspline import design_matrix, local_basis
from engine.control.preview import PreviewController, gain_pairs, preview_gains, window_feedforward
from engine.errors import ConvergenceError, ModelError, ParameterError
from engine.models.cart_table import CartTable
from engine.models.store import ModelStore
from engine.models.walk_frame import WalkFrame, feet_input, plan_com, walk_frame
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS


def test_the_smallest_cubic_basis_is_the_four_bernstein_polynomials():
    """Four clamped cubic B-splines have one knot interval: B_i(t) = C(3, i) t^i (1 - t)^(3 - i) on t in [0, 1]."""
    n = 33
    t = np.linspace(0.0, 1.0, n)
    want = np.column_stack([math.comb(3, i) * t**i * (1.0 - t) ** (3 - i) for i in range(4)])
    np.testing.assert_allclose(design_matrix(n, 4).toarray(), want, rtol=0, atol=1e-14)


def _responses(W: np.ndarray, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    x = np.zeros((A.shape[0], W.shape[1]))
    out = np.empty((W.shape[0], A.shape[0], W.shape[1]))
    for k in range(W.shape[0]):
        x = A @ x + np.outer(b, W[k])
        out[k] = x
    return out


def test_a_basis_of_more_functions_than_samples_is_refused_only_when_one_has_no_sample():
    """30 functions over 20 samples: each still has a sample (some exactly one), and the local basis is the
    B-splines recombined (W = B T) with its states the responses x_k = A x_{k-1} + b w_k; 40 over 10: some have
    none, refused naming options.basis_size."""
    ct = CartTable(0.8, 0.005)
    A, b = ct.A, ct.B[:, 0]
    Bm = design_matrix(20, 30)
    assert np.diff(Bm.indptr).min() == 1
    lb = local_basis(20, 30, A, b)
    W = lb.inputs.toarray()
    np.testing.assert_allclose(W, Bm.toarray() @ lb.change.toarray(), rtol=0, atol=1e-12)
    dense = _responses(W, A, b)
    for i in range(3):
        np.testing.assert_allclose(lb.states[i].toarray(), dense[:, i, :], rtol=0, atol=1e-9 * np.abs(dense).max())
    with pytest.raises(ParameterError) as e:
        local_basis(10, 40, A, b)
    assert e.value.field == "options.basis_size"
    assert e.value.message == "a B-spline of the basis has no sample: fewer functions or more samples"


def test_a_b_spline_is_recombined_only_where_its_system_can_come_back_to_rest_before_the_end():
    """Module docstring: w_j = b_j + sum_i c_ji b_(j+i) (i = 1 .. n) when n B-splines follow b_j and their joint
    support ends before the last sample; there its response is zero after that end. Where fewer follow, or the joint
    support reaches the last sample anyway, w_j = b_j: T's column j is e_j."""
    ct = CartTable(0.8, 0.005)
    A, b = ct.A, ct.B[:, 0]
    n, size, ns = 120, 16, 3
    Bm = design_matrix(n, size).toarray()
    last = np.array([np.flatnonzero(Bm[:, j]).max() for j in range(size)])
    lb = local_basis(n, size, A, b)
    T, x = lb.change.toarray(), lb.states[0].toarray()
    combined = 0
    for j in range(size):
        if j + ns < size and last[j : j + ns + 1].max() < n - 1:
            end = last[j : j + ns + 1].max()
            assert np.any(T[j + 1 : j + ns + 1, j] != 0.0)
            assert not x[end + 1 :, j].any()  # back at rest: no response after the joint support
            combined += 1
        else:
            np.testing.assert_array_equal(T[:, j], np.eye(size)[j], err_msg=f"column {j}")
            assert x[n - 1, j] != 0.0  # its response runs to the end
    assert 0 < combined < size - ns


def test_a_system_that_cannot_come_back_to_rest_keeps_every_b_spline_and_its_response_to_the_end():
    """x_k = x_{k-1} + (1, 0, 0) u_k: the B-splines following b_j leave end states in one direction only (their
    matrix is singular, beyond _COND_MAX), so no c_j brings the system back to rest: T = I, W = B, and each state
    is the running sum of its B-spline up to the last sample."""
    n, size = 60, 10
    A, b = np.eye(3), np.array([1.0, 0.0, 0.0])
    lb = local_basis(n, size, A, b)
    np.testing.assert_array_equal(lb.change.toarray(), np.eye(size))
    Bm = design_matrix(n, size).toarray()
    np.testing.assert_allclose(lb.inputs.toarray(), Bm, rtol=0, atol=0)
    np.testing.assert_allclose(lb.states[0].toarray(), np.cumsum(Bm, axis=0), rtol=0, atol=1e-12)
    assert not lb.states[1].toarray().any() and not lb.states[2].toarray().any()


def test_the_riccati_residual_is_eq_24s_residual_relative_to_the_largest_entry_of_p():
    """riccati_residual(): max |A'PA + C'QC - A'PB (R + B'PB)^-1 B'PA - P| / max |P| (eq. 24), at the gains' own P
    (below 1e-12) and at a P moved off the solution by hand (the formula written out here)."""

    ct = CartTable(0.8, 0.005)
    g = preview_gains(ct.A1, ct.B1, ct.C1, 1.0, 1e-6, 40)
    assert g.riccati_residual() < 1e-12
    P = np.array(g.P) * 3.0  # a P that does not solve eq. 24, its largest entry 3 max |P|
    A, B, C, Q, R = g.A, g.B, g.C, g.Qe, g.R
    rhs = A.T @ P @ A + C.T @ Q @ C - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    want = np.abs(rhs - P).max() / np.abs(P).max()
    assert dataclasses.replace(g, P=P).riccati_residual() == pytest.approx(want, rel=1e-12)
    assert np.abs(rhs - P).max() > 1.0 > want  # max |P| is of order 1e2 here: the relative figure is the smaller


@pytest.mark.parametrize("horizon", [2, 5])
def test_the_preview_controller_is_eq_22_for_a_model_of_one_input_and_two_outputs(horizon):
    """PreviewController.step on a model whose input and output counts differ (m = 1, p = 2): u_k = sum_i f_i
    p_ref_(k-1+i) - K X_(k-1), X_k = A X_(k-1) + B u_k, p_k = C X_k, also for a window cut short at the plan's end
    (one row: held at its last value)."""

    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.0, 0.0, 0.7]])
    B = np.array([[0.0], [0.5], [1.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]])
    g = preview_gains(A, B, C, 1.0, 0.1, horizon)
    assert g.f.shape == (horizon, 1, 2)
    rng = np.random.default_rng(3)
    ctl = PreviewController(g)
    x = rng.normal(size=3)
    ctl.reset(x)
    for rows in (horizon, horizon, 1):
        window = rng.normal(size=(rows, 2))
        held = np.vstack([window, np.repeat(window[-1:], horizon - rows, axis=0)])
        u = sum(g.f[i] @ held[i] for i in range(horizon)) - g.K @ x
        x = A @ x + B @ u
        got = ctl.step(window)
        np.testing.assert_allclose(got[0], u, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(got[1], x, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(got[2], C @ x, rtol=1e-12, atol=1e-14)


def test_the_models_own_stepper_is_its_correction_sample_by_sample_and_eq_9s_zmp():
    """QuadraticStepper.step, a sample at a time in a walk frame given by its origin alone (heading 0 by default),
    is correction() over the same samples in the frame of heading 0, and its ZMP is C1 X1 + that correction (eq. 9);
    a frame without feet input keeps none when sliced."""

    model = ModelStore(None).require("talos", 0.005, TALOS.com_height, "paper_walk_frame").model
    assert model.E2 is None
    rng = np.random.default_rng(11)
    n = 12
    u, x1 = rng.normal(size=(n, 2)), 0.1 * rng.normal(size=(n, 6))
    frame = WalkFrame(np.repeat(rng.normal(size=(3, 2)), 4, axis=0), np.zeros(n))
    part = frame[2:7]
    assert part.feet_input is None
    np.testing.assert_array_equal(part.origin, frame.origin[2:7])
    np.testing.assert_array_equal(part.heading, frame.heading[2:7])
    _, want = model.correction(u, x1, frame)
    st = model.stepper()
    for k in range(n):
        corr, p = st.step(u[k], x1[k], frame.origin[k])
        np.testing.assert_allclose(corr, want[k], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(p, model.cart_table.C1 @ x1[k] + want[k], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("with_com", [True, False])
def test_the_feet_input_is_the_module_docstrings_sum_over_both_feet(with_com):
    """s_k (engine.models.walk_frame's docstring), written out with the frame's rotation R(theta_k)^T by hand, the
    feet's velocities and accelerations the finite differences of their positions [m/s, m/s^2]: (a~_x, a~_y, a_z,
    r~_x a_z, r~_y a_z) summed over both feet, the plan's CoM (c*'_x, c*''_x, c*'_y, c*''_y) in the frame, and
    (d'_x^2, d'_x v_fz) with d'_x = v~_fx - c*'_x; without the plan's CoM its channels are zero and d'_x = v~_fx."""

    tl = build_timeline(plan_walk(TALOS, 2, 0.15, turn=0.3, start=(0.3, -0.2, 0.4)), TALOS)
    frame = walk_frame(tl, TALOS)
    com = plan_com(tl, TALOS) if with_com else None
    s = feet_input(tl, frame, com)
    ts = tl.plan.sampling_period
    c, sn = np.cos(frame.heading), np.sin(frame.heading)

    def local(v):  # R(theta)^T v, row by row
        return np.column_stack([c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1]])

    want = np.zeros((tl.n_samples, 11))
    com_vx = np.zeros(tl.n_samples)
    if com is not None:
        vel_c, acc_c = local(com[:, [1, 4]]), local(com[:, [2, 5]])
        want[:, 5:9] = np.column_stack([vel_c[:, 0], acc_c[:, 0], vel_c[:, 1], acc_c[:, 1]])
        com_vx = vel_c[:, 0]
    for side in ("left", "right"):
        pos = tl.feet[side][:, :3]
        vel = np.gradient(pos, ts, axis=0)
        acc = np.gradient(vel, ts, axis=0)
        want[:, 0:2] += local(acc[:, :2])
        want[:, 2] += acc[:, 2]
        want[:, 3:5] += local(pos[:, :2] - frame.origin) * acc[:, 2:3]
        d = local(vel[:, :2])[:, 0] - com_vx
        want[:, 9] += d * d
        want[:, 10] += d * vel[:, 2]
    assert s.shape == want.shape
    for ch in range(11):
        scale = max(1.0, np.abs(want[:, ch]).max())
        np.testing.assert_allclose(s[:, ch], want[:, ch], rtol=0, atol=1e-9 * scale, err_msg=f"channel {ch}")
    assert np.all(np.abs(want[:, [0, 1, 2, 3, 4, 9, 10]]).max(axis=0) > 1e-3)  # every channel moves in this walk


def test_the_plans_com_moved_with_the_plan_is_moved_and_starts_at_rest_on_its_first_reference():
    """plan_com of a plan started 0.3 m forward and 0.2 m to the right is the unmoved plan's with (x, y) moved by
    the same (velocities and accelerations equal: the preview is linear and the cart starts at rest on p_ref_0)."""
    here = build_timeline(plan_walk(TALOS, 2, 0.15), TALOS)
    there = build_timeline(plan_walk(TALOS, 2, 0.15, start=(0.3, -0.2, 0.0)), TALOS)
    a, b = plan_com(here, TALOS), plan_com(there, TALOS)
    shift = np.array([0.3, 0.0, 0.0, -0.2, 0.0, 0.0])
    np.testing.assert_allclose(b, a + shift, rtol=0, atol=1e-9)
    c0 = there.zmp_reference[0]
    np.testing.assert_allclose(b[0], [c0[0], 0.0, 0.0, c0[1], 0.0, 0.0], rtol=0, atol=1e-15)


def test_an_unknown_walk_frame_is_refused_naming_the_known_ones():
    tl = build_timeline(plan_walk(TALOS, 1, 0.1), TALOS)
    with pytest.raises(ModelError) as e:
        walk_frame(tl, TALOS, "pelvis")
    assert e.value.message == "unknown walk frame 'pelvis'; known: stance_foot, zmp_reference"


def test_eq_9_simulated_in_a_walk_frame_from_a_second_block_not_at_rest_is_the_plain_recursion():
    """QuadraticSystem.simulate(u, X1_0, frame, X2_0) against eq. 9 written out sample by sample: X1_k = A1 X1_(k-1)
    + B1 u_k, X2_k = A2 X2_(k-1) + B2 (u~_k (x) X1~_k) in the frame (heading 0.4, a moving origin), p_k = C1 X1_k +
    R(theta) C2 X2_k, from an X2_0 that is not zero."""
    model = ModelStore(None).require("talos", 0.005, TALOS.com_height, "paper_walk_frame").model
    ct = model.cart_table
    rng = np.random.default_rng(4)
    n = 10
    u = rng.normal(size=(n, 2))
    x1_0, x2_0 = 0.1 * rng.normal(size=6), rng.normal(size=model.n2)
    frame = WalkFrame(0.1 * rng.normal(size=(n, 2)), np.full(n, 0.4))
    x1, x2, p = model.simulate(u, x1_0, frame, x2_0)
    c, s = math.cos(0.4), math.sin(0.4)
    R = np.array([[c, -s], [s, c]])
    a, b = x1_0, x2_0
    for k in range(n):
        a = ct.A1 @ a + ct.B1 @ u[k]
        o = frame.origin[k]
        rel = a - np.array([o[0], 0.0, 0.0, o[1], 0.0, 0.0])
        ul = R.T @ u[k]
        xl = np.concatenate([R.T @ rel[[0, 3]], R.T @ rel[[1, 4]], R.T @ rel[[2, 5]]])[[0, 2, 4, 1, 3, 5]]
        b = model.A2 @ b + model.B2 @ np.outer(ul, xl).ravel()
        np.testing.assert_allclose(x1[k], a, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(x2[k], b, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(p[k], ct.C1 @ a + R @ (model.C2 @ b), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("framed", [False, True])
def test_a_feet_input_models_correction_without_the_feet_input_is_refused(framed):
    """A model with E2 (the feet input) asked for its correction in the world or in a frame without s_k."""
    model = ModelStore(None).require("talos", 0.005, TALOS.com_height, "feet_input").model
    assert model.E2 is not None
    frame = WalkFrame(np.zeros((3, 2)), np.zeros(3)) if framed else None
    with pytest.raises(ModelError) as e:
        model.correction(np.zeros((3, 2)), np.zeros((3, 6)), frame)
    assert e.value.message == "this quadratic system needs the walk frame's feet input"


@pytest.mark.parametrize("fft", [False, True])
def test_the_window_feedforward_is_eq_22s_sum_for_a_model_whose_input_reads_both_outputs(fft):
    """window_feedforward's row i = sum_l f_l src_(i+l) for a model of one input and two coupled outputs (both of
    its gain sequences non-zero: they add), by direct correlation and through FFTs alike."""
    A = np.array([[0.9, 0.1, 0.0], [0.0, 0.8, 0.2], [0.0, 0.0, 0.7]])
    B = np.array([[0.0], [0.5], [1.0]])
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.5]])
    f = preview_gains(A, B, C, 1.0, 0.1, 6).f
    assert [(a, b) for a, b, _ in gain_pairs(f)] == [(0, 0), (0, 1)]
    src = np.random.default_rng(8).normal(size=(6 + 9, 2))
    want = np.array([sum(f[l] @ src[i + l] for l in range(6)) for i in range(10)])
    np.testing.assert_allclose(window_feedforward(f, src, fft=fft), want, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize(
    "A, B, Qe, R, field, message",
    [
        (np.zeros((3, 2)), np.zeros((3, 1)), 1.0, 1.0, "A", "A must be square, got shape (3, 2)"),
        (np.zeros((3, 3, 3)), np.zeros((3, 1)), 1.0, 1.0, "A", "A must have 3 rows, got shape (3, 3, 3)"),
        (np.eye(3), np.zeros((2, 1)), 1.0, 1.0, "B", "B must have 3 rows, got shape (2, 1)"),
        (
            np.eye(3),
            np.ones((3, 1)),
            np.ones(3),
            1.0,
            "Qe",
            "Qe must be a finite scalar or a 1x1 matrix, got shape (3,)",
        ),
        (np.eye(3), np.ones((3, 1)), 1.0, 0.0, "R", "R must be positive definite"),
        (np.eye(2), np.ones((2, 1)), 1.0, 1.0, "C", "C must have 2 columns, got shape (1, 3)"),
    ],
)
def test_a_model_or_weight_preview_gains_cannot_use_is_refused_naming_it(A, B, Qe, R, field, message):
    """Shapes and weights checked before any Riccati solution; a zero weight is not positive definite."""
    with pytest.raises(ParameterError) as e:
        preview_gains(A, B, np.ones((1, 3)), Qe, R, 4)
    assert e.value.field == field and e.value.message == message


def test_a_horizon_that_is_not_a_positive_number_of_samples_is_refused():
    ct = CartTable(0.8, 0.005)
    with pytest.raises(ParameterError) as e:
        preview_gains(ct.A1, ct.B1, ct.C1, 1.0, 1e-6, 0)
    assert e.value.field == "preview_horizon"
    assert e.value.message == "preview horizon must be a positive number of samples, got 0"


@pytest.mark.parametrize("model, named", [(None, "the model"), ("talos v3", "talos v3")])
def test_a_model_without_a_stabilising_riccati_solution_is_named_in_the_error(model, named):
    """An unstable mode the input cannot reach (A = 1.5 I, B's second row zero): eq. 24 has no stabilising solution,
    and the ConvergenceError names what the gains were for (by default "the model")."""
    A, B, C = 1.5 * np.eye(2), np.array([[1.0], [0.0]]), np.eye(2)
    kw = {} if model is None else {"model": model}
    with pytest.raises(ConvergenceError) as e:
        preview_gains(A, B, C, 1.0, 1.0, 3, **kw)
    assert str(e.value).startswith(f"the Riccati equation (eq. 24) of {named} has no stabilising solution")


def test_two_models_whose_matrices_hold_the_same_numbers_in_other_shapes_get_their_own_gains():
    """The gains' cache is per model, weights and horizon: B (2, 1), C (2, 2), Qe (2, 2), R (1, 1) and B (2, 2),
    C (1, 2), Qe (1, 1), R (2, 2) hold the same eleven numbers in the same order; each gets gains of its own shape,
    K (m, n) and f (N_L, m, p)."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    s = np.array([1.0, 0.5, 0.3, 0.2, 1.0, 0.0, 1.0, 0.1, 0.1, 0.1, 1.0])
    one = preview_gains(A, s[0:2].reshape(2, 1), s[2:6].reshape(2, 2), s[6:10].reshape(2, 2), s[10:].reshape(1, 1), 4)
    two = preview_gains(A, s[0:4].reshape(2, 2), s[4:6].reshape(1, 2), s[6:7].reshape(1, 1), s[7:].reshape(2, 2), 4)
    assert one.K.shape == (1, 2) and one.f.shape == (4, 1, 2)
    assert two.K.shape == (2, 2) and two.f.shape == (4, 2, 1)


def test_the_gains_cache_holds_at_most_its_bound_and_forgets_the_oldest_first():
    """Seventy one-state models through preview_gains: the cache never holds more than _CACHE_MAX entries, the last
    one asked for is served from it (the same object), the first one was forgotten (computed again: a new object)."""
    from engine.control import preview

    models = [(np.array([[0.5 + 0.005 * i]]), np.ones((1, 1)), np.ones((1, 1))) for i in range(70)]
    first = preview_gains(*models[0], 1.0, 1.0, 2)
    for A, B, C in models[1:]:
        last = preview_gains(A, B, C, 1.0, 1.0, 2)
        assert len(preview._CACHE) <= preview._CACHE_MAX
    assert preview_gains(*models[-1], 1.0, 1.0, 2) is last
    assert preview_gains(*models[0], 1.0, 1.0, 2) is not first
