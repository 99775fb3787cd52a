"""Issue 16: the on-line steppers' block steps and the off-line engine's slow-mode preconditioner.

``Stepper.steps`` (a block of samples per call, as the stream's chunks) gives the samples of
``step`` called once per sample; the stream's output equals the batch solve; the modal scan
of engine.control.lti.BlockRecursion is the recursion it replaces. The off-line engine's
preconditioner with A2's slow modes (engine.engines.slow_mode) finds the same optimum and
keeps the conjugate-gradient count from growing with the walk's length.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from engine.control import lti
from engine.engines import get_engine
from engine.engines.base import Stepper, options_from_dict
from engine.engines.offline import OfflineOptions, OfflineProblem, gauss_newton
from engine.engines.slow_mode import slow_modes
from engine.generate import make_stepper
from engine.models.store import ModelStore
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS
from engine.streaming import OnlineSession

CASES = [
    ("online1", {}),
    ("online1", {"eps": 0.3, "eps_heading": 0.02}),  # many linearisations: blocks cut by the test
    ("online2", {}),
    ("online2", {"passes": 1}),  # the paper's one correction pass (the default: two)
]


@pytest.fixture(scope="module")
def model():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height).model


def _plan(options):
    return plan_walk(TALOS, 4, 0.15, turn=0.1)


def _stream(name, options, plan, chunk, per_sample: bool):
    st = make_stepper(name, TALOS, plan.sampling_period, options)
    if per_sample:  # the contract's own loop: one step() per sample
        st.steps = lambda r, f, c: Stepper.steps(st, r, f, c)  # type: ignore[method-assign]
    s = OnlineSession(plan, TALOS, st)
    while not s.done:
        s.next_chunk(chunk)
    return s


@pytest.mark.parametrize("name, options", CASES)
def test_block_steps_are_the_steps_one_by_one(name, options):
    """Chunks of 97 and of 700 samples (more than a block holds: cut) against one step() per sample:
    the positions and ZMP to 1e-9 m, the same linearisations."""
    turning = _plan(options)
    ref = _stream(name, options, turning, 50, per_sample=True)
    for chunk in (97, 700):
        s = _stream(name, options, turning, chunk, per_sample=False)
        for got, want in zip(s.outputs(), ref.outputs()):
            assert got.shape == want.shape
        (u, x1, p), (u0, x10, p0) = s.outputs(), ref.outputs()
        assert np.abs(x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9  # CoM [m]
        assert np.abs(p - p0).max() < 1e-9  # model ZMP [m]
        assert np.abs(u - u0).max() < 1e-8 * max(1.0, np.abs(u0).max())  # jerk, to rounding of its size
        if name == "online1":
            assert s.stepper.relinearisations == ref.stepper.relinearisations


@pytest.mark.parametrize("name, options", CASES)
def test_the_stream_equals_the_batch(name, options, model):
    turning = _plan(options)
    s = _stream(name, options, turning, 100, per_sample=False)
    eng = get_engine(name)
    tl = build_timeline(turning, TALOS)
    batch = eng.solve(tl, TALOS, options_from_dict(eng.options_type, options), model=model)
    _, x1, p = s.outputs()
    assert np.abs(x1[:, [0, 3]] - batch.x1[:, [0, 3]]).max() < 1e-9
    assert np.abs(p - batch.zmp).max() < 1e-9


@pytest.mark.parametrize("name", ["online1", "online2"])
@pytest.mark.parametrize("cls", ["paper", "paper_walk_frame"])
def test_the_stream_equals_the_batch_with_the_papers_classes(name, cls):
    """The block steps in the world frame (the paper's eq. 9: no walk frame, X1~ = X1, so that the start point
    enters the second block) and in the walk frame without the feet input: the stream's samples are the
    batch's to 1e-9 m."""
    store = ModelStore(None)
    stored = store.require("talos", 0.005, TALOS.com_height, cls)
    plan = plan_walk(TALOS, 3, 0.15, turn=0.1, start=(0.7, -0.4, 0.3))  # away from the origin: c0 != 0
    st = make_stepper(name, TALOS, plan.sampling_period, model=stored)
    s = OnlineSession(plan, TALOS, st)
    while not s.done:
        s.next_chunk(100)
    eng = get_engine(name)
    batch = eng.solve(build_timeline(plan, TALOS), TALOS, options_from_dict(eng.options_type, {}), model=stored.model)
    _, x1, p = s.outputs()
    assert np.abs(x1[:, [0, 3]] - batch.x1[:, [0, 3]]).max() < 1e-9
    assert np.abs(p - batch.zmp).max() < 1e-9


def test_the_tangent_runs_its_steps_one_by_one_and_diverges_where_they_do():
    """online1's tangent linearisation (u* moves every sample) keeps Stepper.steps' loop. With u* put at
    the last input (u_star_step 1) it diverges on the shipped model, and the block call raises the same
    error at the same sample; with the default step it walks, and the block call gives the same samples."""
    from engine.errors import DivergenceError

    plan = plan_walk(TALOS, 4, 0.15)
    errors = []
    for per_sample in (True, False):
        with pytest.raises(DivergenceError) as e:
            _stream("online1", {"linearisation": "tangent", "u_star_step": 1.0}, plan, 100, per_sample)
        errors.append(str(e.value))
    assert errors[0] == errors[1]
    # the walk that does not diverge: two steps (1,001 samples, 122 linearisations) instead of the four
    # (1,401, 279) that u* at the last input needs to diverge (at sample 690); half the CPU
    plan = plan_walk(TALOS, 2, 0.15)
    a, b = (_stream("online1", {"linearisation": "tangent"}, plan, 100, per_sample) for per_sample in (True, False))
    assert a.stepper.relinearisations > 10  # u* moves: the tangent linearises again and again
    for got, want in zip(b.outputs(), a.outputs()):
        assert np.abs(got - want).max() <= 1e-12 * max(1.0, np.abs(want).max())


@pytest.mark.parametrize("name", ["online1", "online2"])
def test_a_replan_between_blocks_matches_the_steps_one_by_one(name):
    """After a rewind (the replan) the block steps go on from the state of the last output sample."""
    plan = plan_walk(TALOS, 6, 0.2)
    outs = []
    for per_sample in (True, False):
        st = make_stepper(name, TALOS, plan.sampling_period)
        if per_sample:
            st.steps = lambda r, f, c, st=st: Stepper.steps(st, r, f, c)  # type: ignore[method-assign]
        s = OnlineSession(plan, TALOS, st)
        s.next_chunk(400)
        s.next_chunk(333)
        fs = list(s.plan.footsteps)
        locked = s.locked_footsteps()
        fs[locked:] = [dataclasses.replace(f, x=f.x + 0.03) for f in fs[locked:]]
        s.replan(fs)
        while not s.done:
            s.next_chunk(150)
        outs.append(s.outputs())
    (_, xa, pa), (_, xb, pb) = outs
    assert np.abs(xa[:, [0, 3]] - xb[:, [0, 3]]).max() < 1e-9
    assert np.abs(pa - pb).max() < 1e-9


@pytest.mark.parametrize("length", [1, 2, 7, 64, 300, 3000])
@pytest.mark.parametrize("fast_mode", [False, True])
def test_block_recursion_is_the_recursion(length, fast_mode):
    """The scan over the modes gives x_k = F x_{k-1} + G v_k (real and complex modes): the scaled prefix sum,
    span by span over a long block, and the doubling where a mode is too fast for a span (fast_mode)."""
    rng = np.random.default_rng(length)
    F = rng.normal(size=(5, 5))
    F *= 0.95 / np.abs(np.linalg.eigvals(F)).max()
    if fast_mode:  # one mode decays by 1e-12 a sample: |lambda|^-16 would leave the floating-point range
        lam, V = np.linalg.eig(F)
        lam[np.argmax(lam.imag == 0.0)] = 1e-12
        F = (V @ np.diag(lam) @ np.linalg.inv(V)).real
    G = rng.normal(size=(5, 3))
    v, x0 = rng.normal(size=(length, 3)), rng.normal(size=5)
    rec = lti.BlockRecursion(F, G)
    assert rec.fast and (rec.span < lti.SPAN_MIN) == fast_mode
    if length == 3000 and not fast_mode:
        assert rec.span < length  # several spans, each from the last state of the one before
    want = lti.simulate_loop(F, G, v, x0)
    assert np.abs(rec.run(v, x0) - want).max() < 1e-12 * max(1.0, np.abs(want).max())
    # the same recursion in two blocks, the second from the first's last state
    cut = length // 2
    if cut:
        first = rec.run(v[:cut], x0)
        again = np.vstack([first, rec.run(v[cut:], first[-1])])
        assert np.abs(again - want).max() < 1e-12 * max(1.0, np.abs(want).max())


def test_block_recursion_of_a_growing_system_does_not_overflow():
    """An unstable F (a model whose pattern diverges: the engines' check must see finite numbers grow, not an
    overflow of the scan's powers): slow modes alone would allow the longest span, over which 2.5^span overflows;
    the growing mode shortens the spans, and the states are the recursion's."""
    rng = np.random.default_rng(11)
    V = rng.normal(size=(5, 5))
    F = V @ np.diag([0.99, 0.98, 0.97, 0.95, 2.5]) @ np.linalg.inv(V)
    G = rng.normal(size=(5, 3))
    v, x0 = rng.normal(size=(600, 3)), rng.normal(size=5)
    rec = lti.BlockRecursion(F, G)
    want = lti.simulate_loop(F, G, v, x0)
    got = rec.run(v, x0)
    assert np.isfinite(want).all() and np.isfinite(got).all() and rec.span < 600
    assert np.abs(got - want).max() < 1e-10 * np.abs(want).max()


def test_slow_modes_are_eigenvectors_of_a2(model):
    modes = slow_modes(model.A2, model.C2, 100.0)
    assert modes.count >= 1  # the shipped TALOS model has one (|lambda| 0.99997: a 200 s time constant)
    lam, V = np.linalg.eig(model.A2)
    for j in range(modes.count):
        assert np.allclose(modes.w[j] @ model.A2, modes.lam[j] * modes.w[j], atol=1e-10)  # left eigenvector
        assert 1.0 - abs(modes.lam[j]) < 1.0 / 100.0
        v = V[:, np.argmin(np.abs(lam - modes.lam[j]))].real  # the right one
        assert np.allclose(modes.c[j], model.C2 @ v / (modes.w[j] @ v), atol=1e-8)  # its ZMP per unit xi


def _solve_without_slow_modes(prob, opts):
    """gauss_newton with the cart-table part alone as its preconditioner (the engine before issue 16's fix)."""
    orig = OfflineProblem.slow_preconditioner
    try:
        OfflineProblem.slow_preconditioner = lambda self: None  # type: ignore[method-assign]
        return gauss_newton(prob, opts)
    finally:
        OfflineProblem.slow_preconditioner = orig  # type: ignore[method-assign]


def test_slow_mode_preconditioner_keeps_the_optimum_and_the_cg_count(model):
    """The same converged pattern as the cart-table preconditioner (1e-6 m), and CG iterations per
    Gauss-Newton step that do not grow on a walk 6x longer, and never more than the cart-table part
    alone needs (how much more that needs depends on how slow the identified model's slow mode is:
    with the feet-input class re-identified on the envelope both counts stay near 5)."""
    opts = OfflineOptions()
    per_step = {}
    for steps in (10, 60):
        tl = build_timeline(plan_walk(TALOS, steps, 0.2), TALOS)
        prob = OfflineProblem.build(tl, TALOS, model, opts)
        assert prob.slow_preconditioner() is not None
        z, rep = gauss_newton(prob, opts)
        z_old, rep_old = _solve_without_slow_modes(prob, opts)
        _, x1 = prob.states(z)
        _, x1_old = prob.states(z_old)
        assert np.abs(x1[:, [0, 3]] - x1_old[:, [0, 3]]).max() < 1e-6  # [m]
        per_step[steps] = tuple(r["cg_iterations"] / r["iterations"] for r in (rep, rep_old))
    assert per_step[60][0] <= per_step[10][0] + 0.5
    assert per_step[60][1] >= per_step[60][0]


def test_slow_mode_preconditioner_is_symmetric_positive_definite(model):
    """CG needs an SPD preconditioner: the x block of the augmented factor's inverse is one."""
    opts = OfflineOptions()
    tl = build_timeline(plan_walk(TALOS, 4, 0.2), TALOS)
    prob = OfflineProblem.build(tl, TALOS, model, opts)
    pre = prob.slow_preconditioner()
    assert pre is not None
    z = np.zeros(prob.n_params)
    apply = pre.at(*prob._local(z), prob.world_sensitivity)(0.0)
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=prob.n_params), rng.normal(size=prob.n_params)
    pa, pb = apply(a), apply(b)
    assert abs(a @ pb - b @ pa) < 1e-8 * abs(a @ pb) + 1e-300
    assert a @ pa > 0 and b @ pb > 0
