"""The paper's three engines on the shipped quadratic system of TALOS.

Each engine starts and ends at rest and meets its own bound on the model; the on-line
engines' sample-by-sample output equals their batch output; offline's Jacobian matches
finite differences; online2's correction pass brings the model ZMP closer to the reference
than its first pass; a plan moved and turned in the world gives the same pattern moved and
turned.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from engine.engines import ENGINES, get_engine
from engine.engines.base import options_from_dict
from engine.engines.offline import OfflineOptions, OfflineProblem
from engine.engines.online1 import linearised_system
from engine.errors import ModelNotIdentifiedError, ParameterError
from engine.generate import generate, make_stepper
from engine.models.store import ModelStore
from engine.models.walk_frame import walk_frame
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS
from engine.streaming import OnlineSession

QUADRATIC = ("offline", "online1", "online2")


@pytest.fixture(scope="module")
def model():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height).model


@pytest.fixture(scope="module")
def walk():
    plan = plan_walk(TALOS, 4, 0.2)
    return plan, build_timeline(plan, TALOS)


def solve(name, timeline, model, **options):
    eng = get_engine(name)
    return eng.solve(timeline, TALOS, options_from_dict(eng.options_type, options), model=model)


def rms(e):
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


def test_all_engines_are_registered():
    assert set(ENGINES) == {"cart_table", *QUADRATIC}


@pytest.mark.parametrize("name", QUADRATIC)
def test_engines_start_and_end_at_rest_and_track_on_the_model(name, walk, model):
    plan, tl = walk
    out = solve(name, tl, model)
    ref = tl.zmp_reference
    # at rest at the start: the cart at the start point with no velocity or acceleration
    assert np.allclose(out.x1[0], [ref[0, 0], 0, 0, ref[0, 1], 0, 0])
    assert np.allclose(out.u[0], 0)
    # at rest at the end: velocity and acceleration small, CoM over the last reference point
    end = out.x1[-1]
    assert abs(end[1]) < 5e-3 and abs(end[4]) < 5e-3 and abs(end[2]) < 5e-2 and abs(end[5]) < 5e-2
    assert np.hypot(end[0] - ref[-1, 0], end[3] - ref[-1, 1]) < 0.01
    # the CoM is the X1 of the quadratic system under the engine's input
    ct = model.cart_table
    x1 = ct.simulate(out.u[1:], out.x1[0])
    assert np.abs(x1 - out.x1[1:]).max() < 1e-9
    # the reported ZMP is the quadratic system's (eq. 9), and it tracks the reference
    _, corr = model.correction(out.u, out.x1, walk_frame(tl, TALOS, model.frame))
    assert np.abs(out.x1 @ ct.C1.T + corr - out.zmp).max() < 1e-9
    ct_out = solve("cart_table", tl, None)
    _, ct_corr = model.correction(ct_out.u, ct_out.x1, walk_frame(tl, TALOS, model.frame))
    ct_model_err = rms(ct_out.x1 @ ct.C1.T + ct_corr - ref)
    # every quadratic engine does better on the model than the cart-table pattern does
    assert rms(out.zmp - ref) < ct_model_err


@pytest.mark.parametrize("name", ["online1", "online2"])
def test_online_steps_equal_the_batch(name, walk, model):
    plan, tl = walk
    batch = solve(name, tl, model)
    s = OnlineSession(plan, TALOS, make_stepper(name, TALOS, plan.sampling_period))
    while not s.done:
        s.next_chunk(97)
    u, x1, zmp = s.outputs()
    # the batch runs the same recursion vectorised (modal lfilter, FFT preview, fixed-point
    # blocks): equal to rounding, which the modal form amplifies by its eigenvector condition
    # number (< 1e6, engine.control.lti): 1e-8 of each quantity's size
    for got, want in ((u, batch.u), (x1, batch.x1), (zmp, batch.zmp)):
        assert np.abs(got - want).max() < 1e-8 * max(1.0, np.abs(want).max())
    if name == "online1":
        assert s.stepper.relinearisations == batch.info["relinearisations"]


def test_online2_correction_pass_improves_on_its_first_pass(walk, model):
    _, tl = walk
    out = solve("online2", tl, model)
    assert out.info["zmp_error_rms_model"] < out.info["first_pass_zmp_error_rms"]
    more = solve("online2", tl, model, passes=3)
    assert more.info["zmp_error_rms_model"] <= out.info["zmp_error_rms_model"] * 1.001


def test_online1_paper_linearisation_is_eq18s_b2_star_u(model):
    """Eq. 16-18 as printed: B2 (u~ (x) X1*) equals B2* u of eq. 18 for any u, with the frame's rotation (an identity, not the tangent: test_paper_model.py)."""
    rng = np.random.default_rng(0)
    x1s = rng.normal(size=6)
    heading = 0.7
    A, B, C = linearised_system(model, x1s, heading)
    n2 = model.n2
    c, s = math.cos(heading), math.sin(heading)
    for _ in range(3):
        u = rng.normal(size=2)
        ul = np.array([[c, s], [-s, c]]) @ u
        assert np.allclose(B[6:] @ u, model.B2 @ np.kron(ul, x1s))
    assert A.shape == (6 + n2, 6 + n2) and C.shape == (2, 6 + n2)
    # local_sample is the frame's transform of one sample
    from engine.models.walk_frame import WalkFrame, local_sample

    x, u, o = rng.normal(size=6), rng.normal(size=2), rng.normal(size=2)
    f = WalkFrame(o[None, :], np.array([heading]))
    ul, xl = local_sample(u, x, o, heading)
    assert np.allclose(xl, f.to_local_state(x[None, :])[0]) and np.allclose(ul, f.to_local_vector(u[None, :])[0])


def test_online1_relinearises_and_reports_it(model):
    # two steps, not the module's four: the fine threshold still relinearises ~300 times and the coarse
    # one twice (four steps: ~600 and 6, for 2 s of CPU instead of 0.7 s)
    tl = build_timeline(plan_walk(TALOS, 2, 0.2), TALOS)
    fine = solve("online1", tl, model, eps=0.01)
    coarse = solve("online1", tl, model, eps=1.0)
    assert fine.info["relinearisations"] > coarse.info["relinearisations"] >= 1


def test_offline_jacobian_matches_finite_differences(walk, model):
    _, tl = walk
    prob = OfflineProblem.build(tl, TALOS, model, OfflineOptions(basis_size=12))
    rng = np.random.default_rng(1)
    z = rng.normal(size=prob.n_params) * 0.5
    J = prob.jacobian(z)
    h = 1e-6
    for j in rng.choice(prob.n_params, 5, replace=False):
        dz = np.zeros(prob.n_params)
        dz[j] = h
        fd = (prob.residuals(z + dz)[0] - prob.residuals(z - dz)[0]) / (2 * h)
        assert np.abs(fd - J[:, j]).max() < 1e-5 * max(1.0, np.abs(J[:, j]).max())


def test_offline_adjoint_is_the_transpose_of_the_jacobian(walk, model):
    """<J v, y> = <v, J^T y>: the solver's J^T y (reverse-time recursion) is the adjoint of J v."""
    _, tl = walk
    prob = OfflineProblem.build(tl, TALOS, model, OfflineOptions(basis_size=12))
    rng = np.random.default_rng(2)
    z = rng.normal(size=prob.n_params) * 0.5
    for _ in range(3):
        v = rng.normal(size=prob.n_params)
        jv = prob.jvp(z, v)
        y = rng.normal(size=jv.size)
        assert abs(jv @ y - v @ prob.vjp(z, y)) < 1e-9 * np.linalg.norm(jv) * np.linalg.norm(y)


def test_offline_converges_and_reports(walk, model):
    _, tl = walk
    out = solve("offline", tl, model)
    info = out.info
    assert info["converged"] and info["zmp_change_rms"] < info["tolerance"] and info["iterations"] >= 1
    with pytest.raises(ParameterError):
        OfflineOptions(basis_size=3)


@pytest.mark.parametrize("name", QUADRATIC)
def test_a_plan_moved_and_turned_gives_the_pattern_moved_and_turned(name, model):
    plan = plan_walk(TALOS, 3, 0.15, turn=0.1)
    th, dx, dy = 0.8, 1.5, -2.0
    moved = plan.moved(dx, dy, th)
    a = solve(name, build_timeline(plan, TALOS), model)
    b = solve(name, build_timeline(moved, TALOS), model)
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    assert np.abs(a.zmp @ R.T + [dx, dy] - b.zmp).max() < 1e-6
    assert (
        np.abs(
            np.column_stack([a.x1[:, 0], a.x1[:, 3]]) @ R.T + [dx, dy] - np.column_stack([b.x1[:, 0], b.x1[:, 3]])
        ).max()
        < 1e-6
    )


def test_a_robot_without_a_model_gets_a_clear_error(tmp_path):
    store = ModelStore(tmp_path)
    assert store.active("nobody", 0.005, 0.8) is None
    nobody = dataclasses.replace(TALOS, name="nobody")
    with pytest.raises(ModelNotIdentifiedError, match="identify"):
        generate(plan_walk(nobody, 2), nobody, "online1", models=store)
    with pytest.raises(ModelNotIdentifiedError):
        generate(plan_walk(TALOS, 2, sampling_period=0.01), TALOS, "offline")


def _heading_relinearisations(heading: np.ndarray, eps_heading: float) -> int:
    """The paper's rule on the walk frame's heading alone: linearise at sample 1, again whenever
    the heading is more than eps_heading from the last linearisation's."""
    star, count = heading[1], 0
    for h in heading[2:]:
        if abs(h - star) > eps_heading:
            star, count = h, count + 1
    return count


def test_online1_relinearises_on_the_heading_of_a_turning_walk(model):
    """With eps at its bound (10, far above the walk-frame state's excursions) only the heading test can fire: a turning walk re-linearises as often as its frame turns by eps_heading."""
    turning = build_timeline(plan_walk(TALOS, 4, 0.1, turn=0.2), TALOS)
    heading = walk_frame(turning, TALOS, model.frame).heading
    assert heading.max() - heading.min() > 0.3  # [rad]
    for eps_heading in (0.05, 0.15):
        want = _heading_relinearisations(heading, eps_heading)
        assert want >= 2
        got = solve("online1", turning, model, eps=10.0, eps_heading=eps_heading)
        assert got.info["relinearisations"] == want, eps_heading
    # the stepper (streaming) applies the same rule sample by sample
    s = OnlineSession(turning.plan, TALOS, make_stepper("online1", TALOS, 0.005, {"eps": 10.0, "eps_heading": 0.05}))
    list(s.chunks(500))
    assert s.stepper.relinearisations == _heading_relinearisations(heading, 0.05)
    assert solve("online1", turning, model, eps=10.0, eps_heading=10.0).info["relinearisations"] == 0
    straight = build_timeline(plan_walk(TALOS, 4, 0.1), TALOS)
    assert solve("online1", straight, model, eps=10.0, eps_heading=0.05).info["relinearisations"] == 0


def test_offline_at_its_iteration_bound_is_a_convergence_error(walk, model):
    """The bound stops Gauss-Newton with the evidence: the iterations run and the last ZMP change (> tolerance)."""
    from engine.errors import ConvergenceError

    _, tl = walk
    with pytest.raises(ConvergenceError) as e:
        solve("offline", tl, model, max_iterations=1, tolerance=1e-9)
    assert e.value.iterations == 1 and e.value.residual > 1e-9
    ok = solve("offline", tl, model, max_iterations=30)
    assert (
        ok.info["converged"]
        and 1 < ok.info["iterations"] <= 30
        and ok.info["zmp_change_rms"] < OfflineOptions().tolerance
    )


def _dense_reference_optimum(tl, model, size):
    """The off-line problem (eq. 11-15) solved the direct way, independently of the engine's
    machinery: the plain B-spline basis (dense), the cart-table and the second block simulated
    (eq. 9), the end constraints eliminated with a dense null space, and Gauss-Newton on a
    Jacobian by central differences (exact: the residuals are quadratic in the coefficients)."""
    from scipy.interpolate import BSpline
    from scipy.linalg import null_space

    n = tl.n_samples
    knots = np.concatenate([np.zeros(3), np.linspace(0.0, 1.0, size - 2), np.ones(3)])
    Bm = BSpline.design_matrix(np.linspace(0.0, 1.0, n - 1), knots, 3).toarray()  # u_k = (I2 (x) B_k)^T u_B
    ct = model.cart_table
    pos, vel, acc = ct.axis_states(Bm)
    ref = tl.zmp_reference
    c0 = ref[0]
    M = np.vstack([pos[-1], vel[-1], acc[-1], Bm[-1]])
    N = null_space(M)
    t = [np.linalg.lstsq(M, [ref[-1, a] - c0[a], 0, 0, 0], rcond=None)[0] for a in range(2)]
    frame = walk_frame(tl, TALOS, model.frame)[1:]
    qe, r = OfflineOptions().qe, OfflineOptions().r

    def pattern(y):
        ya = y.reshape(2, -1)
        u = np.column_stack([Bm @ (t[a] + N @ ya[a]) for a in range(2)])
        x1 = ct.simulate(u, np.array([c0[0], 0, 0, c0[1], 0, 0]))
        _, corr = model.correction(u, x1, frame)
        return u, x1, x1 @ ct.C1.T + corr

    def residuals(y):
        u, _, p = pattern(y)
        return np.concatenate([math.sqrt(qe) * (p - ref[1:]).ravel(), math.sqrt(r) * u.ravel()])

    y = np.zeros(2 * N.shape[1])
    for _ in range(30):
        e = residuals(y)
        J = np.column_stack([(residuals(y + 1e-2 * d) - residuals(y - 1e-2 * d)) / 2e-2 for d in np.eye(y.size)])
        step = np.linalg.lstsq(J, -e, rcond=None)[0]
        y = y + step
        if np.abs(step).max() <= 1e-12 * max(1.0, np.abs(y).max()):
            break
    return pattern(y)


@pytest.mark.slow
def test_offline_optimum_is_the_direct_dense_solution(model):
    """The engine's linear-time solver (local basis, sparse, banded) finds the optimum of the
    plain dense formulation of eq. 11-15 on a short walk."""
    plan = plan_walk(TALOS, 2, 0.2, turn=0.1)
    tl = build_timeline(plan, TALOS)
    size = 20
    u, x1, p = _dense_reference_optimum(tl, model, size)
    out = solve("offline", tl, model, basis_size=size, tolerance=1e-9, max_iterations=50)
    assert out.info["basis_size"] == size
    assert np.abs(out.x1[1:] - x1).max() < 1e-6  # [m, m/s, m/s^2]
    assert np.abs(out.zmp[1:] - p).max() < 1e-6  # [m]


def test_offline_optimum_meets_the_first_order_condition(walk, model):
    """J^T e = 0 at the optimum (least squares), checked with the exact adjoint on the walk,
    against the gradient at the Gauss-Newton start (the cart-table optimum, where the second
    block is not yet accounted for: one Gauss-Newton step leaves about 1e-2 of it)."""
    from scipy.linalg import cho_solve_banded, cholesky_banded

    from engine.engines.offline import gauss_newton, lower_banded

    _, tl = walk
    opts = OfflineOptions(tolerance=1e-9, max_iterations=50)
    prob = OfflineProblem.build(tl, TALOS, model, opts)
    z, _ = gauss_newton(prob, opts)
    e, _ = prob.residuals(z)
    factor = cholesky_banded(lower_banded(prob.linear_normal_matrix()), lower=True)
    z_ct = -cho_solve_banded((factor, True), prob.linear_gradient()).T.ravel()
    e_ct, _ = prob.residuals(z_ct)
    assert np.linalg.norm(prob.vjp(z, e)) < 1e-7 * np.linalg.norm(prob.vjp(z_ct, e_ct))


def test_offline_local_basis_spans_the_b_splines_and_its_responses_are_the_cart_table(model):
    from engine.control.bspline import design_matrix, local_basis

    ct = model.cart_table
    n, size = 900, 40
    lb = local_basis(n, size, ct.A, ct.B[:, 0])
    T = lb.change.toarray()
    assert np.allclose(np.diag(T), 1.0) and np.allclose(np.triu(T, 1), 0.0)  # invertible: the same space
    W = lb.inputs.toarray()
    assert np.abs(design_matrix(n, size).toarray() @ T - W).max() < 1e-12
    for got, want in zip(lb.states, ct.axis_states(W)):
        assert np.abs(got.toarray() - want).max() < 1e-10 * np.abs(want).max()
    # local support: every response is confined to seven knot intervals (plus the last functions')
    per_column = np.diff(lb.states[0].tocsc().indptr)
    assert np.median(per_column) <= 7 * (n / (size - 3)) + 2


def test_offline_reports_progress_per_iteration_and_stops_at_the_bound(walk, model):
    from engine.errors import ConvergenceError

    _, tl = walk
    calls = []
    eng = get_engine("offline")
    out = eng.solve(tl, TALOS, OfflineOptions(), progress=lambda f, m: calls.append(f), model=model)
    assert len(calls) == out.info["iterations"] and all(0 < f < 1 for f in calls)
    with pytest.raises(ConvergenceError):
        eng.solve(tl, TALOS, OfflineOptions(tolerance=1e-9, max_iterations=1), model=model)


@pytest.mark.parametrize("framed", [True, False])
def test_the_steppers_second_block_is_eq_9(model, framed):
    """SecondBlockStepper (bilinear per-frame form) advances X2 as the model's own stepper does (eq. 9)."""
    from engine.engines.quadratic_base import SecondBlockStepper

    rng = np.random.default_rng(4)
    c0 = rng.normal(size=2)
    ref, fast = model.stepper(), SecondBlockStepper(model, c0, feet=framed)
    if not framed:
        ref.model = dataclasses.replace(model, E2=None, frame=None)
    for k in range(20):
        u, x = rng.normal(size=2), rng.normal(size=6)
        origin, heading = rng.normal(size=2), 0.3 * (k // 5)  # the frame changes every five samples
        feet = rng.normal(size=model.E2.shape[1])
        x1 = x + [c0[0], 0, 0, c0[1], 0, 0]
        want, _ = ref.step(u, x1, origin, heading, feet) if framed else ref.step(u, x1)
        got = fast.step(u, x, origin, heading, feet) if framed else fast.step(u, x)
        assert np.abs(got - want).max() < 1e-14 and np.abs(fast.state - ref.state).max() < 1e-14
