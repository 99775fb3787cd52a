"""Cost of the cart-table pattern of the 10-step walk (issue 2's target: under 10 ms).

Run: ./dev run python bench/bench_cart_table.py
Prints the median of repeated runs of the whole generation (validation, timeline, preview,
metrics) and of the preview alone, and the cost per sample.
"""

from __future__ import annotations

import statistics
import time

from engine.engines.cart_table import CartTableEngine, PreviewOptions
from engine.generate import generate
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS


def median_seconds(fn, repeat: int = 50) -> float:
    fn()  # warm the gain cache and the allocator
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    plan = plan_walk(TALOS, steps=10, stride=0.2, timing=Timing(single_support=0.8, double_support=0.2))
    n = plan.n_samples()
    tl = build_timeline(plan, TALOS)
    eng, opt = CartTableEngine(), PreviewOptions()
    whole = median_seconds(lambda: generate(plan, TALOS))
    timeline = median_seconds(lambda: build_timeline(plan, TALOS))
    preview = median_seconds(lambda: eng.solve(tl, TALOS, opt))
    print(f"10-step walk: {plan.duration():.1f} s, {n} samples (Ts = {plan.sampling_period * 1e3:.0f} ms)")
    print(
        f"  whole pattern  {whole * 1e3:7.2f} ms   {whole / n * 1e6:6.2f} us/sample   {plan.duration() / whole:8.0f}x real time   (target < 10 ms)"
    )
    print(f"  timeline       {timeline * 1e3:7.2f} ms")
    print(f"  preview        {preview * 1e3:7.2f} ms   {preview / n * 1e6:6.2f} us/sample")


if __name__ == "__main__":
    main()
