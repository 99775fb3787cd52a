"""Identification speed: `quadgait identify` on TALOS (40 and 400 plans) and a new robot's first quadratic walk.

Prints, for each run, the wall time and the held-out ratio of the shipped model class
(RMS of p_multibody - p_model over that of the cart-table alone, plain held-out walks) next
to the shipped model's own report (engine/data/*_fit_report.json), and the load average
when the run started and ended; writes them into docs/results.md (section ``identify``).
Models go to a temporary model folder, never the user's.

    ./dev run python bench/bench_identify.py                 # TALOS 40 plans, HRP-4C's first walk
    ./dev run python bench/bench_identify.py --plans 40,400  # and 400 plans (minutes)

Targets (issue 14): 40 plans under 30 s with a ratio no worse than the shipped model's,
400 plans under 5 minutes, HRP-4C from no model to its first quadratic walk under 45 s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time

from common import HRP4C_DIR, REPO_ROOT, write_section

from engine.generate import generate
from engine.identification.run import identify
from engine.models.store import ModelStore
from engine.planning.footsteps import plan_walk
from engine.robots.registry import load_robot

SHIPPED_REPORT = REPO_ROOT / "engine" / "data" / "talos_ts5000_fit_report.json"
CLASS = "feet_input"  # the shipped model class (the reports hold one section per class)


def load() -> str:
    return "/".join(f"{v:.1f}" for v in os.getloadavg())


def cpu() -> float:
    """CPU seconds of this process and of its finished children (the forked walk and fit workers) [s]."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def show(r: dict) -> dict:
    """Print a run's figures as soon as it ends (a long bench shows its first runs before the last)."""
    print(
        f"{r['what']}: {r['wall']:.1f} s wall, {r['cpu']:.1f} s CPU (parent + workers), ratio {r['ratio']:.4f}, load {r['load']}",
        flush=True,
    )
    return r


def talos_run(plans: int) -> dict:
    robot = load_robot("talos")
    with tempfile.TemporaryDirectory() as d:
        la = load()
        t0, c0 = time.perf_counter(), cpu()
        rep = identify(robot, n_plans=plans, store=ModelStore(d))
        wall = time.perf_counter() - t0
    return show(
        dict(
            what=f"talos, {plans} plans",
            wall=wall,
            cpu=cpu() - c0,
            ratio=rep[CLASS]["held_out"]["ratio_rms"],
            ratio_excited=rep[CLASS]["held_out_excited"]["ratio_rms"],
            sections=rep[CLASS]["sections"],
            load=f"{la} -> {load()}",
        )
    )


def first_walk(name: str) -> dict:
    """From no model to the first on-line II walk of a robot: load, identify (defaults), walk."""
    with tempfile.TemporaryDirectory() as d:
        la = load()
        t0, c0 = time.perf_counter(), cpu()
        robot = load_robot(name)
        store = ModelStore(d)
        rep = identify(robot, store=store)
        t_id = time.perf_counter() - t0
        generate(plan_walk(robot.params, 6, 0.5 * robot.params.limits.max_forward), robot, "online2", models=store)
        wall = time.perf_counter() - t0
    return show(
        dict(
            what=f"{robot.name}: no model -> first online2 walk (identify {rep['dataset']['plans']} plans)",
            wall=wall,
            cpu=cpu() - c0,
            identify=t_id,
            ratio=rep[CLASS]["held_out"]["ratio_rms"],
            ratio_excited=rep[CLASS]["held_out_excited"]["ratio_rms"],
            sections=rep[CLASS]["sections"],
            load=f"{la} -> {load()}",
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--plans", default="40", help="comma-separated plan counts for TALOS ('' for none)")
    ap.add_argument("--no-hrp4c", action="store_true")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    shipped = json.loads(SHIPPED_REPORT.read_text())[CLASS]
    rows = [talos_run(int(p)) for p in args.plans.split(",") if p.strip()]
    if not args.no_hrp4c and HRP4C_DIR.is_dir():
        rows.append(first_walk("hrp4c"))  # robots/hrp4c.toml, its description in HRP4C_DIR
    ref = shipped["held_out"]["ratio_rms"]
    lines = [
        "Identification speed (`./dev run python bench/bench_identify.py`, this 2-core machine; walks and pole searches"
        " on one forked worker per core; load average 1/5/15 min at start -> end of each run; the CPU time, of this"
        " process and its workers, is the load-independent figure: on 2 otherwise idle cores the wall time is at"
        " least half of it).",
        "",
        "| run | wall [s] | CPU, parent + workers [s] | held-out ratio (plain / excited) | sections x, y | load |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['what']} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['ratio']:.4f} / {r['ratio_excited']:.4f} | {r['sections']} | {r['load']} |"
        )
    lines += [
        "",
        f"Shipped TALOS model (engine/data/talos_ts5000_fit_report.json): held-out ratio {ref:.4f} / "
        f"{shipped['held_out_excited']['ratio_rms']:.4f}, sections {shipped['sections']}.",
    ]
    print("\n".join(lines))
    for r in rows:
        if r["what"].startswith("talos"):
            plans = int(r["what"].split(", ")[1].split()[0])
            bound = 30.0 if plans <= 40 else 300.0
            print(
                f"- {r['what']}: {r['wall']:.1f} s {'<' if r['wall'] < bound else 'NOT <'} {bound:.0f} s;"
                f" ratio {r['ratio']:.4f} {'<=' if r['ratio'] <= ref * 1.0001 else '>'} shipped {ref:.4f}"
            )
        else:
            print(f"- {r['what']}: {r['wall']:.1f} s {'<' if r['wall'] < 45 else 'NOT <'} 45 s")
    if not args.no_write:
        write_section("identify", "\n".join(lines))


if __name__ == "__main__":
    main()
