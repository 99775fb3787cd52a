"""How fast one engine can walk a family before its multi-body ZMP leaves the support polygon.

    nice ./dev run python tools/envelope_sweep.py --robot hrp4c --engine cart_table --family forward \
        --strides 0.20 0.21 0.22 0.23 0.24 0.25 --timings 0.6/0.1 0.8/0.2 [--steps 10]

For each timing T_ss / T_ds and each step length (the ``stride`` of a forward / backward walk, the
``lateral`` of a sideways one: bench/bench_envelope.py's walk commands, 10 steps) the engine's
pattern goes through the whole-body IK and the multi-body ZMP (engine.wholebody.pipeline, no
MuJoCo), and a row prints the walk's speed (as engine.planning.feasibility.check_envelope measures
it: each foot's move over two step periods) and its fastest swing foot (the distance between a foot's
two footsteps over the single support), the multi-body ZMP error max [mm] and the smallest
support margin [mm] (positive: inside the polygon). The speed bounds of the robot file's
envelope are lifted for the sweep (the timing and step limits stay), so that the edge can be
looked for past the stated bound; the last line names the fastest swing with margin >= 0 at
each timing and the slowest without.

This is what an engine's own envelope bound (a robot file's ``[envelope.<engine>]`` table,
engine.robots.params.Envelope.engines) is measured with.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from bench_engines import MODELS  # noqa: E402  the shipped models and the user's (QUADGAIT_MODEL_DIR)

from engine.errors import EngineError  # noqa: E402
from engine.generate import generate  # noqa: E402
from engine.planning import feasibility  # noqa: E402
from engine.planning.footsteps import Timing, plan_walk  # noqa: E402
from engine.robots.registry import load_robot  # noqa: E402

FAMILIES = {"forward": "stride", "backward": "stride", "sideways": "lateral"}


def lifted(robot):
    """The robot with its envelope's speed bounds (its own and every engine's) lifted: timing and step limits kept."""
    env = dataclasses.replace(
        robot.params.envelope,
        max_forward_speed=9.0,
        max_backward_speed=9.0,
        max_lateral_speed=9.0,
        max_turn_rate=9.0,
        engines=(),
    )
    return dataclasses.replace(robot, params=dataclasses.replace(robot.params, envelope=env))


def speed(plan, family: str) -> tuple[float, float]:
    """The plan's fastest walk in the family's direction and its fastest swing foot [m/s] (check_envelope's measures)."""
    fwd, lat, _ = feasibility.foot_speeds(plan.footsteps, plan.timing)
    walk = np.abs(lat).max() if family == "sideways" else (fwd.max() if family == "forward" else (-fwd).max())
    return float(walk), float(feasibility.swing_speeds(plan.footsteps, plan.timing).max())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="hrp4c")
    ap.add_argument("--engine", default="cart_table")
    ap.add_argument("--family", choices=list(FAMILIES), default="forward")
    ap.add_argument("--strides", nargs="+", type=float, required=True, help="step lengths [m] (backward: positive)")
    ap.add_argument("--timings", nargs="+", default=["0.6/0.1"], help="SS/DS [s]")
    ap.add_argument("--steps", type=int, default=10)
    args = ap.parse_args()
    robot = lifted(load_robot(args.robot))
    key = FAMILIES[args.family]
    sign = -1.0 if args.family == "backward" else 1.0
    print(
        f"{robot.name} {args.engine} {args.family}, {args.steps} steps: speeds [m/s], multi-body error max, margin min [mm]"
    )
    for spec in args.timings:
        ss, ds = (float(v) for v in spec.split("/"))
        timing = Timing(single_support=ss, double_support=ds)
        inside, outside = [], []
        for s in args.strides:
            cmd = {"steps": args.steps, "stride": 0.0, key: sign * s}
            t0 = time.process_time()
            try:
                plan = plan_walk(robot.params, timing=timing, **cmd)
                p = generate(plan, robot, args.engine, include={"multibody"}, models=MODELS)
            except EngineError as exc:
                print(f"  {ss:g} / {ds:g} s, {key} {sign * s:+.3f} m: no pattern: {exc.message}", flush=True)
                continue
            v, swing = speed(plan, args.family)
            margin = float(p.metrics["multibody_support_margin_min"])
            err = float(p.metrics["multibody_zmp_error_max"])
            (inside if margin >= 0.0 else outside).append((v, swing))
            print(
                f"  {ss:g} / {ds:g} s, {key} {sign * s:+.3f} m: walk {v:.3f} m/s, swing {swing:.3f} m/s, error {err * 1e3:5.1f} mm, "
                f"margin {margin * 1e3:+6.1f} mm ({time.process_time() - t0:.1f} s CPU)",
                flush=True,
            )
        fast_in = "walk {:.3f} m/s, swing {:.3f} m/s".format(*max(inside, key=lambda r: r[1])) if inside else "none"
        slow_out = "walk {:.3f} m/s, swing {:.3f} m/s".format(*min(outside, key=lambda r: r[1])) if outside else "none"
        print(f"  {ss:g} / {ds:g} s: fastest inside the polygon {fast_in}; slowest outside {slow_out}", flush=True)


if __name__ == "__main__":
    main()
