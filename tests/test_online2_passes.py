"""online2's correction passes (issue 11): each pass is eq. 27 on the previous pass's correction.

Pass J tracks p_ref - d(u_{J-1}) on the cart-table, d the quadratic system's correction under the
previous pass's input; its model ZMP is off the reference by the cart-table's tracking plus
d(u_J) - d(u_{J-1}), the change of the correction the pass leaves. The default's second pass
shrinks that change on a fast walk (the reason it is the default); the stepper that runs the
passes sample block by sample block keeps its states in windows whose ends move
(engine.control.window), and the block feedforward reads only the non-zero gain sequences.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.control.preview import gain_pairs, window_feedforward
from engine.control.window import SlidingWindow
from engine.engines import get_engine
from engine.engines.base import options_from_dict
from engine.engines.cart_table import cart_table_gains, track_from_rest
from engine.engines.online2 import Online2Options
from engine.models.store import ModelStore
from engine.models.walk_frame import walk_frame
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS


@pytest.fixture(scope="module")
def model():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height).model


@pytest.fixture(scope="module")
def fast():
    """The envelope's fast corner, shortened: 0.3 m steps at 0.6 s / 0.1 s."""
    plan = plan_walk(TALOS, 4, 0.3, timing=Timing(single_support=0.6, double_support=0.1))
    return build_timeline(plan, TALOS)


def _solve(tl, model, **options):
    eng = get_engine("online2")
    return eng.solve(tl, TALOS, options_from_dict(eng.options_type, options), model=model)


def test_each_pass_tracks_the_reference_less_the_previous_pass_s_correction(fast, model):
    """u_J = track(p_ref - d(u_{J-1})) with u_0 the cart-table's preview of p_ref (eq. 25-27), for J = 1, 2, 3:
    the engine's output with J passes from the one with J - 1, computed apart."""
    tl = fast
    ref, c0 = tl.zmp_reference, tl.zmp_reference[0]
    frame = walk_frame(tl, TALOS, model.frame)
    gains = cart_table_gains(TALOS, tl.plan.sampling_period, Online2Options())[1]
    u, x1, _ = track_from_rest(gains, ref[1:] - c0, c0)  # the first pass: the cart-table alone
    for passes in (1, 2, 3):
        _, d = model.correction(u, x1, frame)
        want_u, want_x1, _ = track_from_rest(gains, ref[1:] - c0 - d[1:], c0)
        out = _solve(tl, model, passes=passes)
        scale = np.abs(want_u).max()
        assert np.abs(out.u - want_u).max() < 1e-9 * scale
        assert np.abs(out.x1 - want_x1).max() < 1e-9
        # the reported ZMP is the quadratic system's under that input (eq. 9)
        _, d_out = model.correction(out.u, out.x1, frame)
        assert np.abs(out.zmp - (out.x1 @ model.cart_table.C1.T + d_out)).max() < 1e-12
        u, x1 = out.u, out.x1


def test_the_second_pass_shrinks_what_the_first_leaves_on_a_fast_walk(fast, model):
    """The model ZMP's error is the cart-table's tracking of p_ref - d(u_{J-1}) plus d(u_J) - d(u_{J-1}):
    the second pass's change of the correction is smaller than the first's, and so is the model ZMP's error."""
    tl = fast
    ref = tl.zmp_reference
    frame = walk_frame(tl, TALOS, model.frame)
    outs = {j: _solve(tl, model, passes=j) for j in (1, 2)}
    d = {j: model.correction(o.u, o.x1, frame)[1] for j, o in outs.items()}
    gains = cart_table_gains(TALOS, tl.plan.sampling_period, Online2Options())[1]
    u0, x10, _ = track_from_rest(gains, ref[1:] - ref[0], ref[0])
    d[0] = model.correction(u0, x10, frame)[1]
    change = {j: np.abs(d[j] - d[j - 1]).max() for j in (1, 2)}
    assert change[2] < 0.7 * change[1]
    err = {j: np.abs(outs[j].zmp - ref).max() for j in (1, 2)}
    assert err[2] < err[1]
    # the decomposition: model ZMP - p_ref = [C1 X1_J - (p_ref - d_{J-1})] + [d_J - d_{J-1}]
    C1 = model.cart_table.C1
    for j in (1, 2):
        tracking = outs[j].x1 @ C1.T - (ref - d[j - 1])
        assert np.abs(outs[j].zmp - ref - tracking - (d[j] - d[j - 1])).max() < 1e-12
    assert Online2Options().passes == 2 and Online2Options(passes=1).lookahead(0.005) < Online2Options().lookahead(
        0.005
    )


def test_window_feedforward_is_the_sum_over_each_window():
    """Row i = sum_l f_l src_{i+l}, with the zero gain sequences left out (gain_pairs) or not."""
    rng = np.random.default_rng(3)
    f = rng.normal(size=(7, 2, 3))
    f[:, 1, 0] = 0.0
    f[:, 0, 2] = 0.0
    src = rng.normal(size=(12, 3))
    want = np.array([sum(f[l] @ src[i + l] for l in range(7)) for i in range(6)])
    pairs = gain_pairs(f)
    assert {(a, b) for a, b, _ in pairs} == {(0, 0), (0, 1), (1, 1), (1, 2)}
    for got in (window_feedforward(f, src), window_feedforward(f, src, pairs=pairs)):
        assert np.allclose(got, want, atol=1e-12)


def test_sliding_window_drops_rows_at_both_ends():
    w = SlidingWindow(2, 3)
    w.push_rows(np.arange(10.0).reshape(5, 2))
    w.drop_first(1)
    w.drop_last(2)
    assert np.array_equal(w.view(), [[2.0, 3.0], [4.0, 5.0]])
    w.drop_last(0)
    w.drop_last(-1)  # nothing to drop: unchanged
    assert len(w) == 2
    w.drop_last(5)  # at most all of them
    assert len(w) == 0
    w.push(np.array([7.0, 8.0]))
    assert np.array_equal(w.view(), [[7.0, 8.0]])


def test_sliding_window_pushes_column_blocks_as_the_rows_they_make():
    """push_columns((n, 1), (n, 2)) holds what push_rows of the joined rows holds, through compaction and growth."""
    rng = np.random.default_rng(5)
    a, b = SlidingWindow(3, 4), SlidingWindow(3, 4)
    for n, drop in ((3, 2), (5, 4), (9, 1), (2, 6), (20, 3)):
        left, right = rng.normal(size=(n, 1)), rng.normal(size=(n, 2))
        a.push_columns(left, right)
        b.push_rows(np.hstack([left, right]))
        assert np.array_equal(a.view(), b.view())
        a.drop_first(drop)
        b.drop_first(drop)
    assert len(a) == len(b) > 0


@pytest.mark.parametrize("passes", [1, 2])
def test_a_rewind_on_an_unchanged_plan_recomputes_the_same_samples(passes):
    """rewind() forgets what every pass computed ahead of the last output sample and goes back to its state
    there: on the same plan the passes compute it again, and the walk is the one never rewound."""
    from engine.generate import make_stepper
    from engine.streaming import OnlineSession

    plan = plan_walk(TALOS, 4, 0.2, turn=0.1)

    def run(rewind_at):
        s = OnlineSession(plan, TALOS, make_stepper("online2", TALOS, plan.sampling_period, {"passes": passes}))
        while not s.done:
            s.next_chunk(73)
            if s.k in rewind_at:
                s.stepper.rewind()
        return s.outputs()

    want = run(())
    got = run({146, 365, 730, 1095})
    for g, w in zip(got, want):
        # the blocks fall elsewhere after a rewind: equal to the doubling scans' rounding
        assert np.abs(g - w).max() < 1e-9 * max(1.0, np.abs(w).max())
