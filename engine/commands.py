"""The ``walk`` and ``identify`` commands of the command line: their arguments and what they do.

They use only the engine, so they live here; ``quadgait`` (app.cli) dispatches to them and
hands them the model store and the mesh cache folder built from its settings: a command is
given its configuration, it never looks it up (no environment, no default folder of its own).

- ``walk`` writes the pattern of a walk command or a footstep file (its format by suffix,
  engine.export), optionally with the whole body and a MuJoCo simulation.
- ``identify`` identifies the robot's quadratic system, writes it as a new model version into
  the store (engine.models.store) and prints the held-out fit report.

Bad input raises an :class:`~engine.errors.EngineError` (the caller prints it as one line);
an unreadable footstep file is a ``SystemExit`` with its message.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from engine.engines import DEFAULT_ENGINE
from engine.models.store import ModelStore

DEFAULT_ROBOT = "talos"
DEFAULT_PLANS = 40  # identification walks (the identification's dataset, engine.identification.dataset)


def add_walk_arguments(w: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of ``walk`` on the (sub)parser ``w``."""
    w.add_argument("--robot", default=DEFAULT_ROBOT, help=f"robot name or robot file (default {DEFAULT_ROBOT})")
    w.add_argument(
        "--engine",
        default=DEFAULT_ENGINE,
        help=f"engine name: cart_table, offline, online1, online2 (default {DEFAULT_ENGINE})",
    )
    w.add_argument("--steps", type=int, default=10)
    w.add_argument("--stride", type=float, default=0.2, help="[m] advance per step")
    w.add_argument("--width", type=float, default=None, help="[m] distance between the feet (default: the robot's)")
    w.add_argument("--turn", type=float, default=0.0, help="[rad] heading change per step")
    w.add_argument("--lateral", type=float, default=0.0, help="[m] sideways advance per step")
    w.add_argument("--footsteps", help="JSON file: a list of {side, x, y, yaw} or an object with a 'footsteps' list")
    w.add_argument("--single-support", type=float, default=None, help="[s]")
    w.add_argument("--double-support", type=float, default=None, help="[s]")
    w.add_argument("--initial-double-support", type=float, default=None, help="[s]")
    w.add_argument("--final-double-support", type=float, default=None, help="[s]")
    w.add_argument("--ts", type=float, default=0.005, help="[s] sampling period")
    w.add_argument(
        "--model-class",
        choices=("paper", "paper_walk_frame", "feet_input"),
        default=None,
        help="the quadratic system's class: paper (eq. 9 as printed), paper_walk_frame, feet_input"
        " (default: the class with the best held-out fit)",
    )
    w.add_argument(
        "--no-wholebody", action="store_true", help="CoM/ZMP only: skip the whole-body IK and multi-body ZMP"
    )
    w.add_argument(
        "--simulate",
        action="store_true",
        help="also walk the joint trajectory in MuJoCo (the pattern's simulation part: walked, drifted or fell, measured CoP)",
    )
    w.add_argument(
        "--out",
        required=True,
        help="output file, its format by suffix: .json (the pattern), .csv (t, CoM, ZMP), .joints.csv (the joint trajectory),"
        " .mcap (for Foxglove); or - for the JSON on stdout",
    )
    return w


def add_identify_arguments(i: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The arguments of ``identify`` on the (sub)parser ``i``."""
    i.add_argument("--robot", default=DEFAULT_ROBOT)
    i.add_argument("--plans", type=int, default=DEFAULT_PLANS)
    i.add_argument("--seed", type=int, default=0)
    i.add_argument(
        "--workers", type=int, default=None, help="local processes of the data walks (default: one per core)"
    )
    i.add_argument(
        "--ray",
        default=None,
        metavar="ADDRESS",
        help="the data walks on Ray: 'local' (a Ray instance here, --workers CPUs), 'auto' (this machine's cluster)"
        " or ray://host:port (the pole searches stay on this machine)",
    )
    return i


def walk(args: argparse.Namespace, models: ModelStore, cache_dir: Path | None = None) -> int:
    """Write the pattern ``args`` ask for; print a one-line summary (unless it goes to stdout).

    Args:
        args: parsed :func:`add_walk_arguments`.
        models: the model store the quadratic engines take their model from.
        cache_dir: the folder of meshes converted for the simulation (engine.simulation.meshes).
    """
    from engine.export import FORMATS, format_of_path
    from engine.generate import generate
    from engine.planning.footsteps import Timing, footsteps_from_json, make_plan, plan_walk
    from engine.robots.registry import load_robot

    fmt = FORMATS["json"] if args.out == "-" else format_of_path(args.out)  # an unknown suffix fails before the walk
    robot = load_robot(args.robot)
    params = robot.params
    base = Timing()

    def given(value: float | None, default: float) -> float:
        return value if value is not None else default

    timing = Timing(
        single_support=given(args.single_support, base.single_support),
        double_support=given(args.double_support, base.double_support),
        initial_double_support=given(args.initial_double_support, base.initial_double_support),
        final_double_support=given(args.final_double_support, base.final_double_support),
    )
    if args.footsteps:
        try:
            data = json.loads(Path(args.footsteps).read_text())
        except OSError as e:
            raise SystemExit(f"quadgait: cannot read {args.footsteps}: {e.strerror}") from None
        except json.JSONDecodeError as e:
            raise SystemExit(f"quadgait: {args.footsteps} is not JSON: {e}") from None
        plan = make_plan(footsteps_from_json(data), params, timing, args.ts)
    else:
        plan = plan_walk(params, args.steps, args.stride, args.width, args.turn, args.lateral, timing, args.ts)
    include = set() if args.no_wholebody else {"joints", "multibody"}
    if args.simulate:
        include |= {"joints", "simulation"}
    pattern = generate(
        plan, robot, args.engine, include=include, models=models, cache_dir=cache_dir, model_class=args.model_class
    )
    out = fmt.write(pattern.to_json())
    if args.out == "-":
        sys.stdout.write(out.decode() + "\n")
        return 0
    Path(args.out).write_bytes(out)
    m = pattern.metrics
    line = (
        f"{args.out}: {pattern.n_samples} samples, model class {pattern.model_class or 'none (cart-table)'},"
        f" ZMP error max {m['zmp_error_max'] * 1e3:.2f} mm"
    )
    if "multibody_zmp_error_max" in m:
        line += f", multi-body ZMP error max {m['multibody_zmp_error_max'] * 1e3:.2f} mm"
    line += f", support margin min {m['support_margin_min'] * 1e3:.1f} mm"
    sim = pattern.extras.get("simulation")
    if sim is not None:
        from engine.simulation.verdict import describe

        line += f", simulated: {describe(sim)}"
    print(line)
    return 0


def identify(args: argparse.Namespace, models: ModelStore) -> int:
    """Identify the robot of ``args`` into ``models`` (a new version), with a progress bar on stderr and the fit report on stdout.

    Args:
        args: parsed :func:`add_identify_arguments`.
        models: the store the new version is written to (it must have a folder).
    """
    from engine.identification.run import VARIANTS
    from engine.identification.run import identify as run_identification
    from engine.robots.registry import load_robot

    robot = load_robot(args.robot)

    def bar(fraction: float, message: str) -> None:
        n = int(40 * fraction)
        print(
            f"\r[{'#' * n}{'.' * (40 - n)}] {fraction * 100:5.1f}% {message:30s}", end="", file=sys.stderr, flush=True
        )

    executor = None
    if getattr(args, "ray", None) or getattr(args, "workers", None):
        from engine.batch.command import make_executor

        executor = make_executor(args.ray, args.workers)
    try:
        report = run_identification(robot, args.plans, args.seed, models, progress=bar, executor=executor)
    finally:
        if executor is not None:
            executor.close()
    print(file=sys.stderr)
    for key, *_ in VARIANTS:
        r = report[key]
        for split in ("held_out", "held_out_excited"):
            h = r[split]
            print(
                f"{key} ({split}): n2 = {r['n2']}, RMS x/y: cart-table {h['cart_table_rms_x'] * 1e3:.2f}/{h['cart_table_rms_y'] * 1e3:.2f} mm,"
                f" quadratic {h['quadratic_rms_x'] * 1e3:.2f}/{h['quadratic_rms_y'] * 1e3:.2f} mm, ratio {h['ratio_rms']:.2f},"
                f" variance explained {h['variance_explained']:.2f}"
            )
    for split, r in report["dataset"].get("redrawn", {}).items():
        if r["count"]:
            why = ", ".join(f"{k} x{n}" for k, n in sorted(r["by_reason"].items(), key=lambda kv: -kv[1]))
            print(f"{split}: {r['count']} draws the robot cannot walk were drawn again ({why})")
    for cls, v in report["model_versions"].items():
        note = (
            "active (the robot's first model for this key)"
            if is_active(models, v)
            else f"not active: `quadgait model promote {v['robot']} {v['version']}`"
        )
        print(f"model {v['robot']} {v['version']} ({cls}) written to {models.root}; {note}")
    return 0


def is_active(models: ModelStore, version: dict) -> bool:
    """Whether the model version (its ``to_json``) is the active one of its key in ``models``."""
    a = models.active(version["robot"], version["sampling_period"], version["com_height"], version["model_class"])
    return a is not None and a.info.version == version["version"]
