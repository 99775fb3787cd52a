"""The on-line engines' per-sample and block steps judged whole (docs/results.md "tests", session 11, mut11a): a
reference that is not a number stops both as a DivergenceError at the same sample, its distance infinite, for the
steps one by one and the block steps alike (a NaN never compares, so the refusal is the only thing that notices it)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from engine.engines.base import Stepper
from engine.engines.divergence import ZMP_BOUND
from engine.errors import DivergenceError
from engine.generate import make_stepper
from engine.models.store import ModelStore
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
