"""The cooperative half of cancellation: the whole-body IK and the simulation report progress,
and a callback that raises (a cancelled caller) stops them."""

from __future__ import annotations

import pytest

from engine.errors import CancelledError
from engine.generate import generate
from engine.planning.footsteps import plan_walk


def cancel_at(stage: str):
    seen = []

    def progress(fraction: float, message: str = "") -> None:
        seen.append(message)
        if message == stage:
            raise CancelledError(f"cancelled during {stage}")

    return progress, seen


@pytest.mark.parametrize("stage, include", [("whole-body IK", {"joints"}), ("simulation", {"joints", "simulation"})])
def test_a_cancelled_caller_stops_the_heavy_parts(talos, stage, include):
    progress, seen = cancel_at(stage)
    with pytest.raises(CancelledError, match=stage):
        generate(plan_walk(talos.params, 2), talos, "cart_table", include=include, progress=progress)
    assert seen[-1] == stage


def test_reports_reach_the_end_of_the_whole_body_part(talos):
    fractions = []
    plan = plan_walk(talos.params, 2)
    generate(plan, talos, "cart_table", include={"joints"}, progress=lambda f, m="": fractions.append((f, m)))
    ik = [f for f, m in fractions if m == "whole-body IK"]
    n = plan.n_samples()
    assert len(ik) == -(-n // 100) and ik == sorted(ik) and ik[0] == 0.0 and ik[-1] < 1.0
