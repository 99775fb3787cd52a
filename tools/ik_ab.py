"""The whole-body IK of this checkout against the one of another commit: CPU, Newton steps, and the postures' gap.

    ./dev run python tools/ik_ab.py [--base COMMIT] [--repeat 6] [robot ...]

Both solvers (``engine/wholebody/ik.py`` of ``--base``, read with ``git show``, and this checkout's) solve the
same 10-step walk (stride 0.2 m, the cart-table pattern), with and without yaw compensation, alternately, best of
``--repeat`` ``time.process_time()`` each (CPU: what the machine's load changes least). Prints per robot and
option the CPU [ms], the Newton steps per sample, the largest difference between their postures and the residual:
a faster IK must reach the same postures to within its tolerance.
"""

from __future__ import annotations

import argparse
import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _base_module(commit: str):
    src = subprocess.run(
        ["git", "show", f"{commit}:engine/wholebody/ik.py"], cwd=ROOT, check=True, capture_output=True, text=True
    ).stdout
    path = Path(tempfile.mkdtemp(prefix="quadgait-ik-")) / "ik_base.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("ik_base", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["ik_base"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", default="6a1eb0b", help="the commit to compare with (default: session 7's start)")
    ap.add_argument("--repeat", type=int, default=6)
    ap.add_argument("robots", nargs="*", default=["talos"])
    args = ap.parse_args()

    from engine.generate import generate
    from engine.planning.footsteps import plan_walk
    from engine.planning.timeline import build_timeline
    from engine.robots.registry import load_robot
    from engine.wholebody import ik as ik_here

    ik_base = _base_module(args.base)
    for name in args.robots:
        robot = load_robot(name)
        plan = plan_walk(robot.params, steps=10, stride=0.2)
        tl = build_timeline(plan, robot.params)
        pattern = generate(plan, robot.params, "cart_table")
        for yaw in (True, False):
            solvers = {
                args.base: ik_base.LegIK(
                    robot.model, robot.sole_frames, robot.q_rest, torso_frame=robot.torso_frame, yaw_compensation=yaw
                ),
                "here": ik_here.LegIK(
                    robot.model, robot.sole_frames, robot.q_rest, torso_frame=robot.torso_frame, yaw_compensation=yaw
                ),
            }
            best = dict.fromkeys(solvers, float("inf"))
            out = {}
            for _ in range(args.repeat):
                for key, solver in solvers.items():
                    c0 = time.process_time()
                    out[key] = solver.solve(pattern.com, tl.feet, sampling_period=pattern.sampling_period)
                    best[key] = min(best[key], time.process_time() - c0)
            gap = float(np.abs(out[args.base].q - out["here"].q).max())
            print(
                f"{name}, yaw compensation {'on ' if yaw else 'off'}: CPU "
                + ", ".join(
                    f"{k} {v * 1e3:.0f} ms ({out[k].iterations_mean:.3f} steps/sample)" for k, v in best.items()
                )
                + f"; postures within {gap:.1e}; residual max {out['here'].residual_max:.1e} m"
            )


if __name__ == "__main__":
    main()
