"""The on-line engines' per-sample and block steps judged whole (docs/results.md "tests", session 11, mut11a): a
reference that is not a number stops both as a DivergenceError at the same sample, its distance infinite, for the
steps one by one and the block steps alike (a NaN never compares, so the refusal is the only thing that notices it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.engines.base import Stepper
from engine.engines.divergence import ZMP_BOUND
from engine.engines.online1 import Online1Options, _Batch
from engine.errors import DivergenceError
from engine.generate import make_stepper
from engine.models.store import ModelStore
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS


@pytest.fixture(scope="module")
def paper():
    return ModelStore(None).require("talos", 0.005, TALOS.com_height, "paper")


def test_a_reference_that_is_not_a_number_is_a_divergence_at_the_same_sample_one_by_one_and_in_blocks(paper):
    """online1: a NaN entering the preview window at the 42nd sample of a 100-sample block (after a first block of
    10): the steps one by one and the block steps both refuse it as a DivergenceError at sample 10 + 42, its
    |p - p_ref| no number (value None, "a non-finite state"), the bound ZMP_BOUND."""
    errors = []
    for per_sample in (True, False):
        st = make_stepper("online1", TALOS, 0.005, model=paper)
        h = st.horizon
        st.steps(np.zeros((10 + h - 1, 2)), None, 10)
        ref = np.zeros((100 + h - 1, 2))
        ref[h + 40 :, 0] = math.nan  # the window of the block's sample i reads rows i .. i + h - 1
        with pytest.raises(DivergenceError) as e:
            Stepper.steps(st, ref, None, 100) if per_sample else st.steps(ref, None, 100)
        errors.append(e.value)
    one, block = errors
    assert one.engine == block.engine == "online1"
    assert one.sample == block.sample == 10 + 42
    assert one.value is None and block.value is None and "a non-finite state" in str(block)
    assert one.bound == block.bound == ZMP_BOUND


def _rot(heading: float) -> np.ndarray:
    """Rot(theta): both (x, y) pairs of a cart-table state turned by -theta (world -> frame), 6 x 6."""
    c, s = math.cos(heading), math.sin(heading)
    rot = np.zeros((6, 6))
    for i in range(3):
        rot[np.ix_([i, 3 + i], [i, 3 + i])] = [[c, s], [-s, c]]
    return rot


@pytest.mark.parametrize("cls", ["paper", "paper_walk_frame"])
def test_a_batch_block_ends_at_the_first_sample_whose_linearisation_test_fails(cls):
    """_Batch._block returns the first sample j of its block whose paper test fails, ||X1~_{j-1} - X1~*|| > eps or
    |theta_j - theta*| > eps_heading (X1_{j-1} in the frame of sample j, written out here: Rot(theta_j) (X1 - o_j);
    the world: X1 itself), or the block's end if none does; a block of two samples is tested at its second too.
    eps 0.05 on a 2-step turning walk away from the origin (X1* = the start point c0 != 0, theta* = 0.5 rad in the
    walk frame): the first failing sample lies well inside a 400-sample block, not at its second sample."""
    plan = plan_walk(TALOS, 2, 0.15, turn=0.2, start=(0.4, -0.3, 0.5))
    model = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height, cls).model
    options = Online1Options(eps=0.05)
    batch = _Batch(model, options, build_timeline(plan, TALOS), TALOS)
    n = batch.n
    u, x1, x2u = np.zeros((n, 2)), np.zeros((n, 6)), np.zeros((n, model.n2))
    st = batch.stepper
    st._linearise(*batch._local_state(x1[0], 1))
    assert st._star is not None
    x1_star, theta_star = st._star[0], st._star[1]
    stop = 401
    cut = batch._block(1, stop, u, x1, x2u)

    c0 = batch.c0
    c0_state = np.array([c0[0], 0.0, 0.0, c0[1], 0.0, 0.0])
    frame = batch.frame
    failing = []
    for j in range(2, stop):
        x1w = x1[j - 1] + c0_state
        if frame is None:
            xl, heading = x1w, 0.0
        else:
            o, heading = frame.origin[j], float(frame.heading[j])
            xl = _rot(heading) @ (x1w - np.array([o[0], 0.0, 0.0, o[1], 0.0, 0.0]))
        if np.linalg.norm(xl - x1_star) > options.eps or abs(heading - theta_star) > options.eps_heading:
            failing.append(j)
    assert failing and 2 < failing[0] < stop - 1  # the test fails inside the block, not at its first tested sample
    assert np.linalg.norm(x1_star) > options.eps  # X1* off 0: a sign or component mix-up fails at once
    if frame is not None:
        assert abs(theta_star) > options.eps_heading
    assert cut == failing[0]
    # a block of the last accepted sample and the first failing one: cut at the failing one
    assert batch._block(cut - 1, cut + 1, u, x1, x2u) == cut


def test_a_batch_block_is_not_cut_where_the_frame_turned_by_exactly_eps_heading():
    """The paper's test is strict (> eps_heading), as the stepper's: with eps_heading put at exactly the walk's first
    turn |theta_j - theta*| (a float difference the block computes the same way), the block runs through that
    step and ends at the first sample that turned further, or at its end."""
    plan = plan_walk(TALOS, 2, 0.15, turn=0.2, start=(0.4, -0.3, 0.5))
    model = ModelStore(None).require("talos", plan.sampling_period, TALOS.com_height, "paper_walk_frame").model
    timeline = build_timeline(plan, TALOS)
    first = _Batch(model, Online1Options(), timeline, TALOS)
    assert first.frame is not None
    heading = np.asarray(first.frame.heading, dtype=float)
    turn = np.abs(heading - heading[1])
    step = float(turn[turn > 0].min())  # the first turn of the walk [rad]
    options = Online1Options(eps=10.0, eps_heading=step)  # the distance never asks for a linearisation
    batch = _Batch(model, options, timeline, TALOS)
    n = batch.n
    u, x1, x2u = np.zeros((n, 2)), np.zeros((n, 6)), np.zeros((n, model.n2))
    batch.stepper._linearise(*batch._local_state(x1[0], 1))
    stop = min(n, 801)
    j = np.arange(2, stop)
    assert (turn[j] == step).any()  # the boundary is met inside the block
    beyond = j[turn[j] > step]
    assert batch._block(1, stop, u, x1, x2u) == (int(beyond[0]) if beyond.size else stop)
