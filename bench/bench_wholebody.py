"""What does the multi-body ground truth cost? IK and multi-body ZMP per sample, per robot.

Runs a synthetic 10-step turning walk (engine.wholebody.synthetic, T = 5 ms) through the
whole-body IK and both multi-body ZMP computations, for TALOS and for HRP-4C when its
description is beside the repository (../shared/robots/hrp4c_description). Prints, per robot:
the IK cost per sample [ms], the Newton steps per sample, the IK residual [m], the ZMP cost per
sample [us] (centroidal and RNEA) and the gap between the two ZMPs [m]. Best of ``--repeat``.

    .venv/bin/python bench/bench_wholebody.py [--repeat 3] [--steps 10]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO_ROOT))

from engine.robots.registry import load_robot  # noqa: E402
from engine.wholebody.ik import solve_ik  # noqa: E402
from engine.wholebody.synthetic import synthetic_walk  # noqa: E402
from engine.wholebody.zmp import multibody_zmp, multibody_zmp_rnea  # noqa: E402

HRP4C_DIR = REPO_ROOT.parent / "shared" / "robots" / "hrp4c_description"
T = 0.005  # [s]


def _best(fn, repeat: int):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def bench(name: str, repeat: int, steps: int) -> None:
    t0 = time.perf_counter()
    robot = load_robot(name)
    load = time.perf_counter() - t0
    w = synthetic_walk(robot.params, steps=steps, stride=0.2 if name == "talos" else 0.15, turn=0.05, com_bob=0.01, sampling_period=T)
    n = len(w.t)
    t_ik, res = _best(lambda: solve_ik(robot, w.com, w.feet, footstep_index=w.footstep_index), repeat)
    t_zmp, z = _best(lambda: multibody_zmp(robot, res.q, T), repeat)
    t_rnea, z2 = _best(lambda: multibody_zmp_rnea(robot, res.q, T), repeat)
    print(f"{name}: mass {robot.mass:.2f} kg, com_height {robot.params.com_height:.4f} m, "
          f"foot_spacing {robot.params.foot_spacing:.4f} m, nq {robot.model.nq}, load {load * 1e3:.0f} ms")
    print(f"  walk: {steps} steps, {n} samples of {T * 1e3:.0f} ms")
    print(f"  IK:   {t_ik / n * 1e3:.4f} ms/sample ({t_ik * 1e3:.1f} ms), {res.iterations_mean:.2f} Newton steps/sample, "
          f"residual max {res.residual_max:.2e} m")
    print(f"  ZMP:  centroidal {t_zmp / n * 1e6:.1f} us/sample, rnea {t_rnea / n * 1e6:.1f} us/sample, "
          f"gap {np.abs(z.zmp - z2.zmp).max():.1e} m")
    print(f"        |zmp - com_xy| max {np.abs(z.zmp - z.com[:, :2]).max():.4f} m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    bench("talos", args.repeat, args.steps)
    if HRP4C_DIR.is_dir():
        bench("hrp4c", args.repeat, args.steps)
    else:
        print(f"hrp4c: skipped, no description at {HRP4C_DIR}")


if __name__ == "__main__":
    main()
