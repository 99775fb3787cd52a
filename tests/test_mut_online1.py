"""engine.engines.online1 judged function by function (docs/results.md "tests", session 9, mut9a): the block steps
against the steps one by one where they refuse a reference (the error's every field), the tangent's rolled affine
window against the window rebuilt from its recursion, the batch solve of the tangent against its stream."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from engine.control import lti
from engine.engines.base import Stepper, options_from_dict
from engine.engines.divergence import ZMP_BOUND, describe_model
from engine.engines.online1 import Online1Engine, Online1Options, Online1Stepper
from engine.errors import DivergenceError
from engine.generate import make_stepper
from engine.models.store import ModelStore
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS
from engine.streaming import OnlineSession
from tests.chunked_walk import walk_in_chunks


@pytest.fixture(scope="module")
def paper():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height, "paper")


@pytest.mark.parametrize("jump_at", [40, 300])
def test_block_steps_refuse_a_reference_they_cannot_follow_as_the_steps_one_by_one_do(paper, jump_at):
    """A reference that jumps 0.5 m (five times the bound): both refuse it with a DivergenceError naming the engine,
    the model, the same sample and |p - p_ref| there; the block's sample counts from the stepper's own k."""
    errors = []
    for per_sample in (True, False):
        st = make_stepper("online1", TALOS, 0.005, model=paper)
        h = st.horizon
        st.steps(np.zeros((20 + h - 1, 2)), None, 20)  # a first block: the error's sample counts on from 21
        ref = np.zeros((500 + h - 1, 2))
        ref[jump_at:, 1] = 0.5
        with pytest.raises(DivergenceError) as e:
            Stepper.steps(st, ref, None, 500) if per_sample else st.steps(ref, None, 500)
        errors.append(e.value)
    one, block = errors
    assert one.engine == block.engine == "online1"
    assert one.model == block.model == describe_model(paper.model) and "talos" in block.model
    assert block.sample == one.sample and 20 < one.sample <= 20 + jump_at + 1
    assert block.value == pytest.approx(one.value, rel=1e-9) and block.value > ZMP_BOUND
    assert block.bound == one.bound == ZMP_BOUND


def test_the_tangents_affine_window_rolled_on_is_the_window_rebuilt_from_its_recursion():
    """X2e_k = A2 X2e_{k-1} + e_k over the preview window: moving the window on by one sample (its last row from
    the window's last frame row) gives what simulating the whole new window from X2e_{k-1} gives, also across the
    frame's steps (its origin changes)."""
    model = ModelStore(None).require("talos", 0.005, TALOS.com_height, "feet_input").model
    rng = np.random.default_rng(5)
    n2 = model.n2

    def stepper():
        s = Online1Stepper(model, 0.005, Online1Options(linearisation="tangent", preview_horizon=0.1))
        s._tangent = (1e-3 * rng.normal(size=(n2, 6)), 1e-4 * rng.normal(size=n2), rng.normal(size=(2, n2)))
        s._c0 = np.array([0.2, -0.1])
        return s

    roll = stepper()
    h = roll.horizon
    origin = np.repeat(rng.normal(size=(8, 2)), 7, axis=0)  # a new step's origin every 7 samples
    frame = lambda k: SimpleNamespace(origin=origin[k : k + h])  # noqa: E731
    roll._x2e = 1e-3 * rng.normal(size=n2)
    win, zmp = roll._affine_ahead(frame(0), True)
    want = lti.simulate(model.A2, np.eye(n2), roll._affine_e(frame(0), np.arange(h)), roll._x2e)
    np.testing.assert_allclose(win, want, rtol=0, atol=1e-15)
    np.testing.assert_allclose(zmp, win @ roll._tangent[2].T, rtol=0, atol=1e-15)
    for k in range(1, 30):
        roll._x2e = win[0]
        win, zmp = roll._affine_ahead(frame(k), False)
        want = lti.simulate(model.A2, np.eye(n2), roll._affine_e(frame(k), np.arange(h)), roll._x2e)
        np.testing.assert_allclose(win, want, rtol=1e-12, atol=1e-15, err_msg=f"sample {k}")
        np.testing.assert_allclose(zmp, win @ roll._tangent[2].T, rtol=1e-12, atol=1e-15)


def test_the_batch_solve_of_the_tangent_is_its_stream():
    """online1's batch runs the tangent by the stepper itself (its u* moves every sample): the same samples."""
    plan = plan_walk(TALOS, 2, 0.15, turn=0.1, timing=Timing(0.7, 0.1, 0.8, 0.6))
    st = make_stepper("online1", TALOS, plan.sampling_period, {"linearisation": "tangent"})
    s = OnlineSession(plan, TALOS, st)
    while not s.done:
        s.next_chunk(400)
    model = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height).model
    out = Online1Engine().solve(
        build_timeline(plan, TALOS),
        TALOS,
        options_from_dict(Online1Options, {"linearisation": "tangent"}),
        model=model,
    )
    u, x1, p = s.outputs()
    assert np.abs(x1 - out.x1).max() < 1e-9 and np.abs(p - out.zmp).max() < 1e-9 and np.abs(u - out.u).max() < 1e-6
    assert out.info["relinearisations"] == st.relinearisations > 10


def _walk(name_or_cls, options, chunk, per_sample, plan):
    stored = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height, name_or_cls)
    return walk_in_chunks("online1", plan, stored, options, chunk, per_sample)


@pytest.mark.parametrize("cls", ["feet_input", "paper", "paper_walk_frame"])
def test_block_steps_are_the_steps_one_by_one_on_a_short_turning_walk(cls):
    """Online1Stepper.steps / _steps judged whole, fast: a short turning walk away from the origin with a small eps
    (blocks cut by the linearisation test and by the turn), in chunks of 37 and of 300 (more than a block holds),
    against one step() per sample: every output sample to rounding, the same linearisations, the same state."""
    plan = plan_walk(TALOS, 2, 0.15, turn=0.2, timing=Timing(0.6, 0.1, 0.5, 0.5), start=(0.4, -0.3, 0.5))
    options = {"eps": 0.1, "eps_heading": 0.03}
    ref = _walk(cls, options, 50, True, plan)
    assert ref.stepper.relinearisations > 3
    for chunk in (37, 300):
        s = _walk(cls, options, chunk, False, plan)
        (u, x1, p), (u0, x10, p0) = s.outputs(), ref.outputs()
        assert u.shape == u0.shape and x1.shape == x10.shape and p.shape == p0.shape
        assert np.abs(x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9  # CoM [m]
        assert np.abs(x1 - x10).max() < 1e-7 * max(1.0, np.abs(x10).max())  # with velocity and acceleration
        assert np.abs(p - p0).max() < 1e-9
        assert np.abs(u - u0).max() < 1e-8 * max(1.0, np.abs(u0).max())
        assert s.stepper.relinearisations == ref.stepper.relinearisations
        a, b = s.stepper, ref.stepper
        assert a._k == b._k and np.abs(a._x2u - b._x2u).max() < 1e-12 and np.abs(a._x2s_now - b._x2s_now).max() < 1e-15
    # the batch (_Batch: blocks solved as a fixed point, cut by the linearisation test; with linearisations this
    # frequent, segments shorter than SHORT hand the rest to the stepper) gives the same samples
    stored = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height, cls)
    for opts in (options, {"eps": 1.0, "eps_heading": 0.05}):
        walked = ref if opts is options else _walk(cls, opts, 300, False, plan)
        out = Online1Engine().solve(
            build_timeline(plan, TALOS), TALOS, options_from_dict(Online1Options, opts), model=stored.model
        )
        u0, x10, p0 = walked.outputs()
        assert np.abs(out.x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9 and np.abs(out.zmp - p0).max() < 1e-9
        assert np.abs(out.u - u0).max() < 1e-6 * max(1.0, np.abs(u0).max())
        assert out.info["relinearisations"] == walked.stepper.relinearisations


def test_the_linearised_system_is_eq_19_20_and_the_tangents_coupling_its_derivative():
    """linearised_system / coupling judged whole: A = diag(A1, A2), B = [B1; B2 (R(theta*)^T (x) X1*)],
    C = [C1, R(theta*) C2] (eq. 16-20); with u*, G = d(B2 (u~ (x) X1~))/dX1 by finite differences of the second
    block's input, A's lower-left G A1 and B's lower part + G B1."""
    import math

    from engine.engines.online1 import coupling, linearised_system
    from engine.models.quadratic import kron_input

    model = ModelStore(None).require("talos", 0.005, TALOS.com_height).model
    ct = model.cart_table
    rng = np.random.default_rng(6)
    x1s, theta, us = rng.normal(size=6), 0.8, rng.normal(size=2)
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s], [s, c]])
    A, B, C = linearised_system(model, x1s, theta)
    n2 = model.n2
    np.testing.assert_array_equal(A[:6, :6], ct.A1)
    np.testing.assert_array_equal(A[6:, 6:], model.A2)
    assert not A[:6, 6:].any() and not A[6:, :6].any()
    np.testing.assert_array_equal(B[:6], ct.B1)
    want_b2 = np.column_stack([model.B2 @ np.kron(R.T[:, m], x1s) for m in range(2)])  # B2 (e_m~ (x) X1*)
    np.testing.assert_allclose(B[6:], want_b2, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(C, np.hstack([ct.C1, R @ model.C2]), rtol=0, atol=1e-15)
    # the tangent: G = d/dX1 of B2 (u~* (x) Rot (X1 - o)) (world X1, frame theta), by central differences
    G = coupling(model, us, theta)
    rot = np.kron(R.T, np.eye(3))
    f = lambda x: model.B2 @ kron_input((R.T @ us)[None, :], (rot @ x)[None, :])[0]  # noqa: E731
    x0, h = rng.normal(size=6), 1e-6
    fd = np.column_stack([(f(x0 + h * e) - f(x0 - h * e)) / (2 * h) for e in np.eye(6)])
    np.testing.assert_allclose(G, fd, rtol=1e-6, atol=1e-9)
    At, Bt, Ct = linearised_system(model, x1s, theta, us)
    np.testing.assert_allclose(At[6:, :6], G @ ct.A1, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Bt[6:], want_b2 + G @ ct.B1, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(At[6:, 6:], model.A2)
    np.testing.assert_array_equal(Ct, C)
    assert At.shape == (6 + n2, 6 + n2) and Bt.shape == (6 + n2, 2)


def test_a_chunk_that_starts_one_sample_before_a_turn_is_cut_at_the_turn():
    """The block steps' heading test starts at the sample after the block's first: a chunk that begins one sample
    before the walk frame turns gives the per-sample steps' samples (the block is cut at the turn)."""
    plan = plan_walk(TALOS, 2, 0.1, turn=0.25, timing=Timing(0.6, 0.1, 0.5, 0.5))
    options = {"eps": 2.0, "eps_heading": 0.01}
    ref = _walk("feet_input", options, 50, True, plan)
    heading = ref._frame.heading
    turns = np.flatnonzero(np.abs(np.diff(heading)) > 0.01) + 1  # samples where the frame has turned
    assert turns.size
    first = int(turns[0])  # chunks ending at first - 1: the next block starts one sample before the turn
    stored = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height, "feet_input")
    st = make_stepper("online1", TALOS, plan.sampling_period, options, model=stored)
    s = OnlineSession(plan, TALOS, st)
    s.next_chunk(first - 1)
    while not s.done:
        s.next_chunk(400)
    (_, x1, p), (_, x10, p0) = s.outputs(), ref.outputs()
    assert np.abs(x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9 and np.abs(p - p0).max() < 1e-9
    assert s.stepper.relinearisations == ref.stepper.relinearisations


@pytest.mark.parametrize("sweeps", [2, 4])
def test_a_batch_block_that_does_not_settle_is_halved_and_gives_the_same_samples(monkeypatch, paper, sweeps):
    """_Batch._block's fixed point cut to a few sweeps: the blocks that do not settle are halved (one sample settles
    in two), the segments come out short and the stepper takes the rest; the samples are the stream's, one step()
    per sample."""
    from engine.engines import online1

    plan = plan_walk(TALOS, 1, 0.1, timing=Timing(0.6, 0.1, 0.4, 0.4), start=(0.2, 0.1, 0.3))
    ref = _walk("paper", {}, 50, True, plan)
    u0, x10, p0 = ref.outputs()
    tl = build_timeline(plan, TALOS)
    calls = []
    block = online1._Batch._block

    def spy(self, k, stop, u, x1, x2u):
        got = block(self, k, stop, u, x1, x2u)
        calls.append((k, stop, got))
        return got

    monkeypatch.setattr(online1._Batch, "MAX_SWEEPS", sweeps)
    monkeypatch.setattr(online1._Batch, "_block", spy)
    out = Online1Engine().solve(tl, TALOS, Online1Options(), model=paper.model)
    assert calls and calls[0][2] < calls[0][1]  # the first block was cut short: it did not settle
    assert np.abs(out.x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9 and np.abs(out.zmp - p0).max() < 1e-9
    assert np.abs(out.u - u0).max() < 1e-6 * max(1.0, np.abs(u0).max())
    assert out.info["relinearisations"] == ref.stepper.relinearisations


@pytest.mark.parametrize(
    "options, chunk",
    [
        ({"eps": 0.1, "eps_heading": 0.03}, 3),  # blocks of two samples after a cut: the second's linearisation test
        ({"eps": 1.0, "eps_heading": 1.0}, 300),  # turns under eps_heading: blocks of several headings
    ],
)
def test_block_steps_of_two_samples_and_across_small_turns_are_the_steps_one_by_one(options, chunk):
    plan = plan_walk(TALOS, 2, 0.15, turn=0.2, timing=Timing(0.6, 0.1, 0.5, 0.5), start=(0.4, -0.3, 0.5))
    ref = _walk("paper_walk_frame", options, 50, True, plan)
    s = _walk("paper_walk_frame", options, chunk, False, plan)
    (u, x1, p), (u0, x10, p0) = s.outputs(), ref.outputs()
    assert np.abs(x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9 and np.abs(p - p0).max() < 1e-9
    assert np.abs(u - u0).max() < 1e-8 * max(1.0, np.abs(u0).max())
    assert s.stepper.relinearisations == ref.stepper.relinearisations
