"""The paper's own model beside the extension (issue 17): every engine, every model class, both robots.

For TALOS (its shipped models: ``paper``, ``paper_walk_frame``, ``feet_input``) and HRP-4C
(when /work/shared/robots/hrp4c_description is there: identified into a temporary model
folder first, or read from ``--hrp4c-models``; skipped with a note when absent), on the
paper-figure plans of bench/common.py (10-step and turning walk, 0.8 / 0.2 s, Ts = 5 ms):

1. every engine with every model class: the multi-body ZMP error max / RMS (whole-body IK,
   then the multi-body ZMP of that motion), the model ZMP error, or the error that replaced
   the pattern (engine.engines.divergence);
2. online1 with both linearisations (``paper``: eq. 16; ``tangent``), every class, on those
   plans and on the robot's envelope plans (bench/bench_envelope.py's families);
3. the cart-table baseline in both forms (``eq21``, ``kajita2003``) on the same plans.

    ./dev run python bench/bench_paper.py [--robots talos,hrp4c] [--hrp4c-models DIR] [--hrp4c-plans 40]
                                          [--no-envelope] [--write] [--linearisations-only]

``--write`` puts each robot's tables into docs/results.md between its ``paper-bench-{robot}``
markers (inside the hand-written "Against the paper" section), so that one robot can be re-run alone.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np
from common import HRP4C_DIR, PLANS, TIMING, write_section

from engine.errors import EngineError
from engine.generate import generate
from engine.models.store import MODEL_CLASSES, ModelStore
from engine.planning.footsteps import plan_walk
from engine.robots.registry import load_robot

ENGINES = ("cart_table", "offline", "online1", "online2")


def mm(v) -> str:
    return "-" if v is None else f"{v * 1e3:.1f}"


def run(robot, plan, engine: str, store: ModelStore, cls: str | None, options: dict | None = None) -> dict:
    """One pattern with its multi-body ZMP: errors [m], or the engine's error."""
    t0 = time.perf_counter()
    try:
        p = generate(plan, robot, engine, options, include={"joints", "multibody"}, models=store, model_class=cls)
    except EngineError as exc:
        return {"error": f"{type(exc).__name__}: {exc.message}", "sample": getattr(exc, "sample", None)}
    m = p.metrics
    gap = np.linalg.norm(p.zmp_multibody - p.zmp, axis=1)  # Fig. 8's error: multi-body against the model
    return {
        "mb_model_max": float(gap.max()),
        "mb_model_rms": float(np.sqrt(np.mean(gap**2))),
        "mb_max": m["multibody_zmp_error_max"],
        "mb_rms": m["multibody_zmp_error_rms"],
        "model_max": m["zmp_error_max"],
        "model_rms": m["zmp_error_rms"],
        "relin": m.get("relinearisations"),
        "class": p.model_class,
        "seconds": time.perf_counter() - t0,
    }


def cell(r: dict) -> str:
    if "error" in r:
        return f"no pattern ({r['error'].split(':')[0]}{', sample ' + str(r['sample']) if r.get('sample') else ''})"
    return f"{mm(r['mb_max'])} / {mm(r['mb_rms'])}"


def store_for(name: str, args) -> ModelStore | None:
    if name == "talos":
        return ModelStore(None)  # the shipped models only
    folder = args.hrp4c_models or tempfile.mkdtemp(prefix="quadgait-hrp4c-")
    store = ModelStore(folder)
    robot = load_robot("hrp4c")
    missing = [c for c in MODEL_CLASSES if store.active(robot.params.name, 0.005, robot.params.com_height, c) is None]
    if missing:
        from engine.identification.run import identify

        print(f"hrp4c: identifying every class into {folder} ({args.hrp4c_plans} plans)", flush=True)
        t0 = time.perf_counter()
        identify(robot, n_plans=args.hrp4c_plans, store=store)
        print(f"hrp4c: identified in {time.perf_counter() - t0:.0f} s", flush=True)
    return store


def envelope_plans(params) -> dict:
    from bench_envelope import families

    return families(params)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="talos,hrp4c")
    ap.add_argument("--hrp4c-models", default=None, help="a model folder holding HRP-4C's models (else identified)")
    ap.add_argument("--hrp4c-plans", type=int, default=40, help="identification walks for HRP-4C")
    ap.add_argument("--no-envelope", action="store_true", help="online1/cart_table on the paper plans only")
    ap.add_argument("--write", action="store_true", help="write the tables into docs/results.md")
    ap.add_argument(
        "--linearisations-only",
        action="store_true",
        help="only online1's two linearisations (table 2; printed, never written: --write needs all three tables)",
    )
    args = ap.parse_args()
    if args.write and args.linearisations_only:
        ap.error("--write writes the three tables: not with --linearisations-only")
    sections: dict[str, list[str]] = {}
    for name in args.robots.split(","):
        load = os.getloadavg()[0]
        flags = "--linearisations-only" if args.linearisations_only else "--write"
        out = sections[name] = [
            f"`./dev run python bench/bench_paper.py --robots {name} {flags}` (load average {load:.1f} at its start)."
        ]
        if name == "hrp4c" and not HRP4C_DIR.is_dir():
            print(f"hrp4c: {HRP4C_DIR} is absent: skipped", flush=True)
            out.append(f"\nHRP-4C: skipped ({HRP4C_DIR.name} absent).")
            continue
        robot = load_robot(name)
        store = store_for(name, args)
        plans = {k: plan_walk(robot.params, timing=TIMING, **v) for k, v in PLANS.items()}
        # 1. every engine x every class (the tables of 1 and 3 are left out with --linearisations-only)
        full = not args.linearisations_only
        table = out if full else []
        table.append(f"\n**{name}**: multi-body ZMP error max / RMS [mm], per engine and model class\n")
        table.append("| engine | " + " | ".join(f"{c} ({p})" for c in MODEL_CLASSES for p in plans) + " |")
        table.append("|---|" + "---|" * (len(MODEL_CLASSES) * len(plans)))
        fig = {}  # (engine, class, plan) -> row, for the table beside the paper's figures
        for eng in () if args.linearisations_only else ENGINES:
            cells = []
            ct = {}  # the cart-table uses no class: one run per plan
            for cls in MODEL_CLASSES:
                for pname, plan in plans.items():
                    if eng == "cart_table":
                        r = ct[pname] = ct.get(pname) or run(robot, plan, eng, store, cls)
                    else:
                        r = run(robot, plan, eng, store, cls)
                    fig[eng, cls, pname] = r
                    print(f"{name:6s} {eng:10s} {cls:16s} {pname:8s} {cell(r)}", flush=True)
                    cells.append(cell(r))
            out.append(f"| {eng} | " + " | ".join(cells) + " |")
        table.append(
            f"\n**{name}**, 10-step walk: multi-body ZMP against the reference (Fig. 6, 10) and against the engine's"
            " model ZMP (Fig. 8), max / RMS [mm]\n"
        )
        table.append("| engine | class | multi-body - reference | multi-body - model |")
        table.append("|---|---|---|---|")
        for eng in () if args.linearisations_only else ENGINES:
            for cls in MODEL_CLASSES if eng != "cart_table" else MODEL_CLASSES[:1]:
                r = fig[eng, cls, "10-step"]
                if "error" in r:
                    out.append(f"| {eng} | {cls} | {cell(r)} | - |")
                else:
                    gap = f"{mm(r['mb_model_max'])} / {mm(r['mb_model_rms'])}"
                    out.append(f"| {eng} | {cls if eng != 'cart_table' else '-'} | {cell(r)} | {gap} |")
        # 2. online1's linearisations, 3. cart_table's forms
        cases = dict(plans)
        if not args.no_envelope:
            for fam, (cmd, timing) in envelope_plans(robot.params).items():
                try:
                    cases[fam] = plan_walk(robot.params, timing=timing, **cmd)
                except EngineError as exc:
                    print(f"{name} {fam}: no plan ({exc.message})", flush=True)
        out.append(
            f"\n**{name}**: online1's linearisations (multi-body max / RMS [mm], re-linearisations), per class\n"
        )
        out.append("| plan | " + " | ".join(f"{cls}: paper | {cls}: tangent" for cls in MODEL_CLASSES) + " |")
        out.append("|---|" + "---|---|" * len(MODEL_CLASSES))
        for pname, plan in cases.items():
            cells = []
            for cls in MODEL_CLASSES:
                for lin in ("paper", "tangent"):
                    r = run(robot, plan, "online1", store, cls, {"linearisation": lin})
                    print(
                        f"{name:6s} online1/{lin:8s} {cls:16s} {pname:14s} {cell(r)} relin {r.get('relin')}", flush=True
                    )
                    cells.append(cell(r) + (f" ({r['relin']})" if "error" not in r else ""))
            out.append(f"| {pname} | " + " | ".join(cells) + " |")
        table = out if full else []
        table.append(f"\n**{name}**: cart_table's forms (multi-body max / RMS, model ZMP max [mm])\n")
        table.append("| plan | eq21 | kajita2003 |")
        table.append("|---|---|---|")
        for pname, plan in {} if args.linearisations_only else cases.items():
            cells = []
            for form in ("eq21", "kajita2003"):
                r = run(robot, plan, "cart_table", store, None, {"form": form})
                print(
                    f"{name:6s} cart_table/{form:10s} {pname:14s} {cell(r)} model {mm(r.get('model_max'))}", flush=True
                )
                cells.append(cell(r) + (f", model {mm(r['model_max'])}" if "error" not in r else ""))
            out.append(f"| {pname} | " + " | ".join(cells) + " |")
    for name, out in sections.items():
        text = "\n".join(out)
        print("\n" + text)
        if args.write:
            write_section(f"paper-bench-{name}", text)


if __name__ == "__main__":
    main()
