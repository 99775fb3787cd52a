"""quadgait's command line: ``walk`` writes a pattern, ``identify`` writes a model version, ``model`` lists, promotes and rolls back versions, ``robot`` derives and checks robot files, ``serve`` runs the service.

Errors print one clear line on stderr and exit with status 2 (bad input) or 1 (failure).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

# one BLAS thread per process unless told otherwise, set before numpy loads: the engines'
# matrices are small and the service runs one process per core; with two OpenBLAS threads on
# this loaded 2-core machine a 256 x 256 Cholesky took up to 29 ms (0.4 ms median), with one
# at most 1 ms, and the offline engine's 10-step pattern 1.03 s instead of 0.42 s
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

from engine.errors import EngineError  # noqa: E402


def _walk(args: argparse.Namespace) -> int:
    from engine.export import FORMATS, format_of_path
    from engine.generate import generate
    from engine.planning.footsteps import Timing, footsteps_from_json, make_plan, plan_walk
    from engine.robots.registry import load_robot

    fmt = (
        FORMATS["json"] if args.out == "-" else format_of_path(args.out)
    )  # an unknown suffix fails before the walk is computed
    robot = load_robot(args.robot)
    params = robot.params
    base = Timing()
    timing = Timing(
        single_support=args.single_support if args.single_support is not None else base.single_support,
        double_support=args.double_support if args.double_support is not None else base.double_support,
        initial_double_support=args.initial_double_support
        if args.initial_double_support is not None
        else base.initial_double_support,
        final_double_support=args.final_double_support
        if args.final_double_support is not None
        else base.final_double_support,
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
    pattern = generate(plan, robot, args.engine, include=include, models=_store(args))
    data = fmt.write(pattern.to_json())
    if args.out == "-":
        sys.stdout.write(data.decode() + "\n")
    else:
        Path(args.out).write_bytes(data)
        m = pattern.metrics
        line = f"{args.out}: {pattern.n_samples} samples, ZMP error max {m['zmp_error_max'] * 1e3:.2f} mm"
        if "multibody_zmp_error_max" in m:
            line += f", multi-body ZMP error max {m['multibody_zmp_error_max'] * 1e3:.2f} mm"
        line += f", support margin min {m['support_margin_min'] * 1e3:.1f} mm"
        sim = pattern.extras.get("simulation")
        if sim is not None:
            from engine.simulation.verdict import describe

            line += f", simulated: {describe(sim)}"
        print(line)
    return 0


def _identify(args: argparse.Namespace) -> int:
    from engine.identification.run import VARIANTS, identify
    from engine.robots.registry import load_robot

    robot = load_robot(args.robot)

    def bar(fraction: float, message: str) -> None:
        n = int(40 * fraction)
        print(
            f"\r[{'#' * n}{'.' * (40 - n)}] {fraction * 100:5.1f}% {message:30s}", end="", file=sys.stderr, flush=True
        )

    report = identify(robot, args.plans, args.seed, _store(args), progress=bar)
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
    v = report["model_version"]
    note = (
        "active (the robot's first model for this key)"
        if _is_active(_store(args), v)
        else f"not active: `quadgait model promote {v['robot']} {v['version']}`"
    )
    print(f"model {v['robot']} {v['version']} written to {_store(args).root}; {note}")
    return 0


def _store(args: argparse.Namespace):
    from engine.models.store import ModelStore, default_model_dir

    return ModelStore(args.model_dir if args.model_dir else default_model_dir())


def _is_active(store, v: dict) -> bool:
    a = store.active(v["robot"], v["sampling_period"], v["com_height"], v["model_class"])
    return a is not None and a.info.version == v["version"]


def _describe(v) -> str:
    score = v.score
    return f"{v.robot} {v.version:14s} {v.model_class:18s} Ts {v.sampling_period:g} s  zc {v.com_height:.4f} m  n2 {v.n2:3d}  held-out ratio {'-' if score is None else f'{score:.4f}'}"


def _model(args: argparse.Namespace) -> int:
    store = _store(args)
    if args.model_command == "list":
        for v in store.versions(args.robot):
            print(("* " if _is_active(store, v.to_json()) else "  ") + _describe(v))
        return 0
    if args.model_command == "promote":
        v = store.promote(args.robot, args.version, force=args.force)
        print(f"active: {_describe(v)}")
        return 0
    v = store.rollback(args.robot)
    print(f"active: {_describe(v)}" if v is not None else f"robot {args.robot!r} has no active model for that key now")
    return 0


def _robot(args: argparse.Namespace) -> int:
    from engine.robots.check import check_robot, summary

    if args.robot_command == "init":
        from engine.robots.derive import derive_robot

        out = Path(args.out) if args.out else None
        # the file's stem is the robot's name everywhere (CLI, service, model store)
        name = args.name or (out.stem if out is not None else None)
        derived = derive_robot(args.urdf, name=name, check=not args.no_check)
        for g in derived.guesses:
            print(f"{g.key}: {g.why}", file=sys.stderr)
        text = derived.to_toml(out)
        if out is None:
            sys.stdout.write(text)
        else:
            out.write_text(text)
            print(f"{out}: robot {derived.name!r} written; check it with `quadgait robot check {out}`", file=sys.stderr)
        return 0
    problems = check_robot(args.file)
    if not problems:
        from engine.robots.registry import load_robot_file

        print(summary(load_robot_file(args.file)))
        print(f"{args.file}: no problem (it loads and the IK follows a walk of every family at its limits)")
        return 0
    for p in problems:
        print(f"{args.file}: {p.key}: {p.message}")
    return 2


def _serve(args: argparse.Namespace) -> int:
    from app.main import run

    run(host=args.host, port=args.port)
    return 0


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadgait", description="Dynamically stable walking patterns with the quadratic system model."
    )
    sub = p.add_subparsers(dest="command", required=True)

    w = sub.add_parser("walk", help="write the walking pattern of a walk command or a footstep file")
    w.add_argument("--robot", default="talos", help="robot name or robot file (default talos)")
    w.add_argument("--engine", default="online1", help="engine name: cart_table, offline, online1 (default), online2")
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
    w.set_defaults(func=_walk)

    i = sub.add_parser("identify", help="identify the quadratic system of a robot and print the fit report")
    i.add_argument("--robot", default="talos")
    i.add_argument("--plans", type=int, default=40)
    i.add_argument("--seed", type=int, default=0)
    i.set_defaults(func=_identify)

    m = sub.add_parser("model", help="the model store's versions: list, promote, rollback")
    msub = m.add_subparsers(dest="model_command", required=True)
    ml = msub.add_parser("list", help="every version (* marks the active ones)")
    ml.add_argument("--robot", default=None)
    mp = msub.add_parser(
        "promote", help="make a version active (only if its held-out fit beats the active one's, unless --force)"
    )
    mp.add_argument("robot")
    mp.add_argument("version", help="e.g. v3, or shipped:ts5000")
    mp.add_argument("--force", action="store_true")
    mr = msub.add_parser("rollback", help="undo the robot's last promotion")
    mr.add_argument("robot")
    m.set_defaults(func=_model)
    for sp in (w, i, ml, mp, mr):
        sp.add_argument(
            "--model-dir",
            default=None,
            help="the model store's folder (default QUADGAIT_MODEL_DIR or ~/.cache/quadgait/models; engine/data holds the shipped models, read-only)",
        )

    r = sub.add_parser("robot", help="robot files: init (derive one from a URDF), check (load and walk it by IK)")
    rsub = r.add_subparsers(dest="robot_command", required=True)
    ri = rsub.add_parser("init", help="write a robot file guessed from a URDF and say what was guessed and why")
    ri.add_argument("urdf")
    ri.add_argument("--out", default=None, help="robot file to write (default: stdout); its stem is the robot's name")
    ri.add_argument("--name", default=None, help="the robot's name (default: --out's stem, else the URDF's name)")
    ri.add_argument("--no-check", action="store_true", help="do not check (and shrink) the step limits by IK")
    rc = rsub.add_parser("check", help="load a robot file, walk every envelope family by IK, list each problem's key")
    rc.add_argument("file")
    r.set_defaults(func=_robot)

    s = sub.add_parser("serve", help="run the HTTP/WebSocket service")
    s.add_argument("--host", default=None)
    s.add_argument("--port", type=int, default=None)
    s.set_defaults(func=_serve)
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except EngineError as e:
        where = f" ({e.field})" if e.field else ""
        print(f"quadgait: error{where}: {e.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
