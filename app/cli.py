"""quadgait's command line: ``walk`` writes a pattern, ``batch`` a data set of walks, ``identify`` writes a model version, ``model`` lists, promotes and rolls back versions, ``robot`` derives and checks robot files, ``serve`` runs the service.

``walk`` and ``identify`` are the engine's (engine.commands): this module gives them the model
store and the mesh cache folder of the settings (app.settings; ``--model-dir`` overrides the
store's folder). Errors print one clear line on stderr and exit with status 2 (bad input) or 1 (failure).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from engine.errors import EngineError


def _walk(args: argparse.Namespace) -> int:
    from engine import commands

    settings = _settings(args)
    return commands.walk(args, settings.model_store(), settings.mesh_cache())


def _identify(args: argparse.Namespace) -> int:
    import os

    from engine import commands

    args.ray = args.ray or os.environ.get("QUADGAIT_RAY_ADDRESS") or None  # as for batch
    return commands.identify(args, _store(args))


def _batch(args: argparse.Namespace) -> int:
    import os

    from engine.batch.command import batch

    settings = _settings(args)
    args.ray = args.ray or os.environ.get("QUADGAIT_RAY_ADDRESS") or None
    return batch(args, settings.model_store(), settings.mesh_cache(), settings.data_dir)


def _settings(args: argparse.Namespace):
    """The service's settings (the environment's QUADGAIT_*), with ``--model-dir`` over ``model_dir``."""
    from app.settings import Settings

    return Settings(model_dir=args.model_dir) if getattr(args, "model_dir", None) else Settings()


def _store(args: argparse.Namespace):
    return _settings(args).model_store()


def _is_active(store, v: dict) -> bool:
    from engine.commands import is_active

    return is_active(store, v)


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
            out.parent.mkdir(parents=True, exist_ok=True)  # minutes of IK checks must not end in a missing folder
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
    from engine import commands

    p = argparse.ArgumentParser(
        prog="quadgait", description="Dynamically stable walking patterns with the quadratic system model."
    )
    sub = p.add_subparsers(dest="command", required=True)

    w = commands.add_walk_arguments(
        sub.add_parser("walk", help="write the walking pattern of a walk command or a footstep file")
    )
    w.set_defaults(func=_walk)

    i = commands.add_identify_arguments(
        sub.add_parser("identify", help="identify the quadratic system of a robot and print the fit report")
    )
    i.set_defaults(func=_identify)

    from engine.batch.command import add_batch_arguments

    b = add_batch_arguments(
        sub.add_parser("batch", help="compute a batch of walks into a Parquet data set (resumable)")
    )
    b.set_defaults(func=_batch)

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
    for sp in (w, i, b, ml, mp, mr):
        sp.add_argument(
            "--model-dir",
            default=None,
            help="the model store's folder (default QUADGAIT_MODEL_DIR, else $XDG_CACHE_HOME/quadgait/models or ~/.cache/quadgait/models; engine/data holds the shipped models, read-only)",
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
    from app.blas import one_thread

    one_thread()  # before the engine loads numpy: this is where the process starts
    args = parser().parse_args(argv)
    try:
        return args.func(args)
    except EngineError as e:
        where = f" ({e.field})" if e.field else ""
        print(f"quadgait: error{where}: {e.message}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
