"""engine.engines.online2's block steps judged fast (docs/results.md "tests", session 9, mut9a): a short turning walk
away from the origin for the three model classes and one and two correction passes, in chunks under and over a
block, against one step() per sample and against the batch solve."""

from __future__ import annotations

import numpy as np
import pytest

from engine.engines import get_engine
from engine.engines.base import options_from_dict
from engine.models.store import ModelStore
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS
from tests.chunked_walk import walk_in_chunks

PLAN = plan_walk(TALOS, 2, 0.15, turn=0.2, timing=Timing(0.6, 0.1, 0.5, 0.5), start=(0.4, -0.3, 0.5))


def _walk(stored, options, chunk, per_sample):
    return walk_in_chunks("online2", PLAN, stored, options, chunk, per_sample)


@pytest.mark.parametrize("cls", ["feet_input", "paper", "paper_walk_frame"])
@pytest.mark.parametrize("passes", [1, 2])
def test_online2s_block_steps_are_its_steps_one_by_one_and_its_batch(cls, passes):
    stored = ModelStore(None).require("talos", PLAN.sampling_period, TALOS.com_height, cls)
    options = {"passes": passes}
    ref = _walk(stored, options, 50, True)
    (u0, x10, p0) = ref.outputs()
    for chunk in (37, 300):
        s = _walk(stored, options, chunk, False)
        u, x1, p = s.outputs()
        assert u.shape == u0.shape
        assert np.abs(x1[:, [0, 3]] - x10[:, [0, 3]]).max() < 1e-9
        assert np.abs(x1 - x10).max() < 1e-7 * max(1.0, np.abs(x10).max())
        assert np.abs(p - p0).max() < 1e-9
        assert np.abs(u - u0).max() < 1e-7 * max(1.0, np.abs(u0).max())
    eng = get_engine("online2")
    out = eng.solve(
        build_timeline(PLAN, TALOS), TALOS, options_from_dict(eng.options_type, options), model=stored.model
    )
    assert np.abs(x10[:, [0, 3]] - out.x1[:, [0, 3]]).max() < 1e-9 and np.abs(p0 - out.zmp).max() < 1e-9


@pytest.mark.parametrize("passes", [1, 2])
def test_online2s_lookahead_metric_is_every_pass_previewing_past_the_last(passes):
    """info's lookahead_seconds: the first pass reads N_L - 1 samples past the last's N_L, per pass, and the sample
    itself: ((passes + 1) (N_L - 1) + 1) ts [s]."""
    stored = ModelStore(None).require("talos", PLAN.sampling_period, TALOS.com_height, "paper")
    eng = get_engine("online2")
    options = options_from_dict(eng.options_type, {"passes": passes, "preview_horizon": 0.3})
    ts = PLAN.sampling_period
    out = eng.solve(build_timeline(PLAN, TALOS), TALOS, options, model=stored.model)
    n_l = round(0.3 / ts)
    assert out.info["passes"] == passes
    assert out.info["lookahead_seconds"] == pytest.approx(((passes + 1) * (n_l - 1) + 1) * ts, rel=1e-12)
