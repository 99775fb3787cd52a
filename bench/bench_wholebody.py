"""The multi-body ground truth of the cart-table pattern, and what it costs.

Runs the cart-table pattern of the 10-step walk (stride 0.2 m, single support 0.8 s, double
support 0.2 s, Ts = 5 ms) through the whole-body IK and the multi-body ZMP, for TALOS and
for HRP-4C when its description is beside the repository (../shared/robots/hrp4c_description).
Prints per robot: the multi-body ZMP error against the reference (max and RMS per axis), the
smallest support margin, the IK residual, the cost per sample of the IK and of the multi-body
ZMP (best of --repeat), and the gap to the independent RNEA computation of the ZMP.

    ./dev run python bench/bench_wholebody.py [--repeat 3]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from engine.generate import generate
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.registry import load_robot
from engine.wholebody.ik import solve_ik
from engine.wholebody.zmp import multibody_zmp, multibody_zmp_rnea

REPO_ROOT = Path(__file__).resolve().parents[1]
HRP4C_DIR = REPO_ROOT.parent / "shared" / "robots" / "hrp4c_description"


def _best(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench(name: str, repeat: int) -> None:
    robot = load_robot(name)
    plan = plan_walk(robot.params, steps=10, stride=0.2, timing=Timing(single_support=0.8, double_support=0.2))
    tl = build_timeline(plan, robot.params)
    pattern = generate(plan, robot)
    n = pattern.n_samples
    t_ik, ik = _best(lambda: solve_ik(robot, pattern.com, tl.feet, footstep_index=tl.footstep_index), repeat)
    t_zmp, mb = _best(lambda: multibody_zmp(robot, ik.q, plan.sampling_period), repeat)
    rnea = multibody_zmp_rnea(robot, ik.q, plan.sampling_period)
    e = mb.zmp - pattern.zmp_reference
    margin = tl.support_margin(mb.zmp).min()
    print(f"{name}: 10-step cart-table walk, {n} samples, mass {robot.mass:.2f} kg, zc {robot.params.com_height:.4f} m")
    print(
        f"  multi-body ZMP error   x: max {np.abs(e[:, 0]).max() * 1e3:6.1f} mm  RMS {np.sqrt(np.mean(e[:, 0] ** 2)) * 1e3:5.1f} mm"
    )
    print(
        f"                         y: max {np.abs(e[:, 1]).max() * 1e3:6.1f} mm  RMS {np.sqrt(np.mean(e[:, 1] ** 2)) * 1e3:5.1f} mm"
    )
    print(f"  model (cart-table) ZMP error max {pattern.metrics['zmp_error_max'] * 1e3:.1f} mm")
    print(f"  smallest multi-body support margin {margin * 1e3:.1f} mm")
    print(f"  IK residual max {ik.residual_max:.1e} m, Newton steps/sample {ik.iterations_mean:.2f}")
    print(
        f"  cost/sample: IK {t_ik / n * 1e3:.3f} ms, multi-body ZMP {t_zmp / n * 1e6:.1f} us, together {(t_ik + t_zmp) / n * 1e3:.3f} ms (target < 0.2 ms)"
    )
    print(f"  centroidal vs RNEA ZMP gap {np.abs(mb.zmp - rnea.zmp).max():.1e} m")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    bench("talos", args.repeat)
    if HRP4C_DIR.is_dir():
        bench("hrp4c", args.repeat)
    else:
        print(f"hrp4c: skipped ({HRP4C_DIR} not found)")


if __name__ == "__main__":
    main()
