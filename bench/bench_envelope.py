"""The walking envelope measured: every engine's pattern of every family, walked in MuJoCo.

For TALOS (and HRP-4C when its description is beside the repository), plans across the
robot's envelope (engine.robots.params.Envelope / the robot file's [envelope] and
[step_limits]; lengths are fractions of the robot's own limits, so HRP-4C's are scaled by its
legs), 10 steps each:

* forward slow: 2/3 of max_forward at 1.4 s / 0.4 s;
* forward: 2/3 of max_forward at 0.8 s / 0.2 s (the engines bench's walk);
* forward fast: max_forward at the envelope's shortest phases (TALOS: 0.3 m at 0.6 s / 0.1 s);
* backward: max_backward at the shortest phases;
* sideways: the largest sideways step (max_lateral - foot spacing - 1 cm) at the shortest phases;
* turn in place: max_yaw a leading step at the shortest phases;
* mixed: half of max_forward, a third of the sideways step, half of max_yaw, shortest phases.

Each pattern (every engine of engine.engines.ENGINES) goes through the whole-body IK and is
simulated (engine.simulation defaults); where one does not walk, the same family is run again
with 3/4 and then 1/2 of its steps, and with its steps at 0.7 s / 0.15 s and 0.8 s / 0.2 s
(the edge of the measured envelope). A row: multi-body ZMP error max / RMS [mm], the
smallest multi-body support margin [mm] (the ZMP's room in the sole), the verdict (walked /
drifted / fell, and why), the largest touch-down placement error [mm / rad], the final drift
[mm / rad], the largest yaw-moment ratio (vertical moment needed about the ZMP over the
friction's capacity; "-" when the whole body does not report it) and the servos' torque
saturation (the share of samples where a joint's torque is at its limit). Then the issue's
targets, checked family by family, and the feasibility check's cost on a 40-step plan.

    nice ./dev run python bench/bench_envelope.py [--robots talos hrp4c] [--engines ...] [--families ...] [--no-write]
        [--options '{"online2": {"passes": 1}}']

The quadratic engines need the robot's identified model (QUADGAIT_MODEL_DIR, then the shipped
ones); a robot without one is run with cart_table only (identify it first:
``quadgait identify --robot hrp4c --model-dir DIR`` and QUADGAIT_MODEL_DIR=DIR).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import time

import numpy as np

from bench_engines import MODELS  # the shipped models and the user's (HRP-4C's)
from bench_simulation import blame  # pattern or servo: the same pattern with better servos
from common import HRP4C_DIR, bench_robot, write_section
from engine.engines import ENGINES
from engine.errors import EngineError, EnvelopeError
from engine.generate import generate
from engine.models.walk_frame import WalkFrame, walk_frame
from engine.planning import feasibility
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.simulation.pipeline import add_simulation
from engine.simulation.run import SimulationOptions

QUADRATIC = ("offline", "online1", "online2")


def families(params, fast: Timing | None = None) -> dict[str, tuple[dict, Timing]]:
    """The bench's plans of ``params``'s envelope: name -> (walk command, timing).

    Args:
        fast: the timing of the fast families; default the envelope's shortest phases.
    """
    lim, env = params.limits, params.envelope
    fast = fast or Timing(single_support=env.min_single_support, double_support=env.min_double_support)
    side = round(lim.max_lateral - params.foot_spacing - 0.01, 3)
    fwd = round(2.0 * lim.max_forward / 3.0, 3)
    return {
        "forward slow": (dict(steps=10, stride=fwd), Timing(single_support=1.4, double_support=0.4)),
        "forward": (dict(steps=10, stride=fwd), Timing(single_support=0.8, double_support=0.2)),
        "forward fast": (dict(steps=10, stride=lim.max_forward), fast),
        "backward": (dict(steps=10, stride=-lim.max_backward), fast),
        "sideways": (dict(steps=10, stride=0.0, lateral=side), fast),
        "turn in place": (dict(steps=10, stride=0.0, turn=lim.max_yaw), fast),
        "mixed": (
            dict(
                steps=10,
                stride=round(lim.max_forward / 2, 3),
                lateral=round(side / 3, 3),
                turn=round(lim.max_yaw / 2, 3),
            ),
            fast,
        ),
    }


def describe(cmd: dict, timing: Timing) -> str:
    parts = [f"{k} {v:g}" for k, v in cmd.items() if k != "steps" and v != 0.0]
    return f"{', '.join(parts) or 'in place'} at {timing.single_support:g} / {timing.double_support:g} s"


def run_case(
    robot, engine: str, family: str, cmd: dict, timing: Timing, who: bool = False, options: dict | None = None
) -> dict:
    row = {"robot": robot.name, "engine": engine, "family": family, "plan": describe(cmd, timing)}
    try:
        # planned for the engine: a plan past the engine's own envelope on this robot is refused, as the service does
        plan = plan_walk(robot.params, timing=timing, **cmd, engine=engine)
        pattern = generate(plan, robot, engine, options=options, include={"joints", "multibody"}, models=MODELS)
        pattern = add_simulation(pattern, robot)
    except EnvelopeError as exc:
        if exc.engine is None:
            raise  # the robot's own envelope: the bench's families lie inside it
        row["refused"] = refused(exc)
        # the step scale that brings the plan to the bound (speeds and swings scale with the steps)
        row["to_bound"] = math.floor(exc.limit / exc.value * 1e3) / 1e3
        # the pattern it would have given (its multi-body ZMP only): why the bound is there, and the cart-table
        # figure the quadratic engines' "half the cart-table's" target is measured against on the same plan
        env = robot.params.envelope
        unbound = dataclasses.replace(env, engines=tuple(e for e in env.engines if e.engine != engine))
        free = dataclasses.replace(robot, params=dataclasses.replace(robot.params, envelope=unbound))
        plan = plan_walk(free.params, timing=timing, **cmd)
        m = generate(plan, free, engine, options=options, include={"multibody"}, models=MODELS).metrics
        row["unrefused"] = dict(mb_max=m["multibody_zmp_error_max"], margin=m["multibody_support_margin_min"])
        row["refused"] += (
            f"; its pattern, were it not refused: multi-body error max {m['multibody_zmp_error_max'] * 1e3:.1f} mm, "
            f"margin {m['multibody_support_margin_min'] * 1e3:.1f} mm"
        )
        print(f"{robot.name:6s} {engine:10s} {family:14s} refused ({row['refused']})", flush=True)
        return row
    except EngineError as exc:
        row["error"] = exc.message
        print(f"{robot.name:6s} {engine:10s} {family:14s} no pattern: {exc.message}", flush=True)
        return row
    m, sim = pattern.metrics, pattern.extras["simulation"]
    verdict = sim.get("verdict", "walked" if sim["walked"] else "fell")
    why = sim.get("fall_reason") if verdict == "fell" else sim.get("drift_reason") if verdict == "drifted" else None
    drift = sim.get("final_drift") or {"position": sim["base_drift"], "yaw": None}
    # the multi-body error split: the engine's model ZMP against the multi-body ZMP of the same motion (the
    # model's part) and against the reference (the tracking's part); their sum is the multi-body error
    inner = slice(2, -2)  # the multi-body ZMP's one-sided differences at the ends
    norm = lambda v: float(np.linalg.norm(v[inner], axis=1).max())  # noqa: E731
    row.update(
        model_err=norm(pattern.zmp_multibody - pattern.zmp),
        tracking=norm(pattern.zmp - pattern.zmp_reference),
    )
    row.update(
        mb_max=m["multibody_zmp_error_max"],
        mb_rms=m["multibody_zmp_error_rms"],
        margin=m["multibody_support_margin_min"],
        verdict=verdict,
        why=why,
        fall_time=sim["fall_time"],
        place=sim.get("placement_error_max"),
        place_yaw=sim.get("placement_yaw_error_max"),
        yaw_slip=sim.get("yaw_slip_max"),
        drift=drift["position"],
        drift_yaw=drift["yaw"],
        yaw_ratio=m.get("yaw_moment_ratio_max"),
        saturation=sim["torque_saturation"],
        cop_max=sim["cop_error_max"],
        flags=list(pattern.extras.get("flags", [])),
        blame=blame(robot, pattern, SimulationOptions()) if who and verdict != "walked" else None,
    )
    print(
        f"{robot.name:6s} {engine:10s} {family:14s} {verdict:8s} mb {row['mb_max'] * 1e3:5.1f} / {row['mb_rms'] * 1e3:4.1f} mm, margin "
        f"{row['margin'] * 1e3:5.1f} mm, placement {fmt(row['place'], 1e3)} mm / {fmt(row['place_yaw'], 1, 3)} rad, drift "
        f"{fmt(row['drift'], 1e3)} mm / {fmt(row['drift_yaw'], 1, 3)} rad, yaw ratio {fmt(row['yaw_ratio'], 1, 2)}, "
        f"saturation {row['saturation']:.3f}{'; ' + why if why else ''}",
        flush=True,
    )
    if row["blame"]:
        print(f"    to blame: {row['blame']}", flush=True)
    return row


def refused(exc: EnvelopeError) -> str:
    """The bound of an engine's own envelope a plan is refused by, and the plan's figure."""
    return (
        f"bound {exc.bound} = {exc.limit:g} {exc.unit} of {exc.engine} on this robot; "
        f"footsteps[{exc.footstep}] at {exc.value:.3f} {exc.unit}"
    )


def fmt(v, scale: float = 1.0, digits: int = 1) -> str:
    return "-" if v is None else f"{v * scale:.{digits}f}"


def targets(rows: list[dict]) -> list[str]:
    """The issue's targets, family by family and engine by engine, with the figures beside them.

    A row per (robot, family, engine): walked (and the multi-body ZMP inside the polygon), the
    multi-body ZMP error max, its ratio to the cart-table's on the same plan, then the two
    targets of the quadratic engines ("<= 15 mm", "<= half the cart-table's": met / NOT met),
    and where one is not met which part limits it: the model (multi-body ZMP - the engine's
    model ZMP along the same motion) or the tracking (the engine's model ZMP - the reference).
    """
    out = [
        "| robot | family | engine | walked | multi-body error max [mm] | ratio to cart-table | <= 15 mm | <= half cart-table "
        "| model / tracking part [mm] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    keys = sorted({(r["robot"], r["family"]) for r in rows}, key=lambda k: (k[0], list(FAMILY_ORDER).index(k[1])))
    for robot, fam in keys:
        got = {r["engine"]: r for r in rows if r["robot"] == robot and r["family"] == fam}
        ct = got.get("cart_table")
        ct_max = (
            None
            if ct is None
            else ct["mb_max"]
            if "mb_max" in ct
            else ct["unrefused"]["mb_max"]
            if "unrefused" in ct
            else None
        )
        for e, r in got.items():
            head = f"| {robot} | {fam} | {e} |"
            if "refused" in r:
                out.append(f"{head} refused ({r['refused']}) | | | | | |")
                continue
            if "error" in r:
                out.append(f"{head} no pattern ({r['error']}) | | | | | |")
                continue
            walked = "yes" if r["verdict"] == "walked" else r["verdict"] + (f" ({r['why']})" if r["why"] else "")
            if r["margin"] <= 0.0:
                walked += f"; multi-body ZMP {-r['margin'] * 1e3:.1f} mm outside the polygon"
            ratio = f"{r['mb_max'] / ct_max:.2f}" if ct_max else "-"
            if e in QUADRATIC:
                abs_ok = "met" if r["mb_max"] <= 0.015 else "NOT met"
                half_ok = "-" if ct_max is None else "met" if r["mb_max"] <= 0.5 * ct_max else "NOT met"
                parts = f"{r['model_err'] * 1e3:.1f} / {r['tracking'] * 1e3:.1f}"
            else:
                abs_ok = half_ok = "(baseline)"
                parts = f"{r['model_err'] * 1e3:.1f} / {r['tracking'] * 1e3:.1f}"
            out.append(f"{head} {walked} | {r['mb_max'] * 1e3:.1f} | {ratio} | {abs_ok} | {half_ok} | {parts} |")
    return out


def verdict_lines(rows: list[dict]) -> list[str]:
    """One line per (robot, family, engine) where a target is not met, naming which."""
    out = []
    for line in targets(rows)[2:]:
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[3].startswith("refused"):
            continue  # outside this engine's own envelope on the robot: refused, as the service does, not a miss
        if not cells[8]:  # no pattern: nothing to split
            out.append(f"- {cells[0]}, {cells[1]}, {cells[2]}: {cells[3]}")
            continue
        missed = [f"walked: {cells[3]}"] if cells[3] != "yes" else []
        missed += [name for i, name in ((6, "<= 15 mm"), (7, "<= half the cart-table's")) if cells[i] == "NOT met"]
        if missed:
            model, tracking = (float(v) for v in cells[8].split(" / "))
            limit = f"the model ({model:.1f} mm)" if model >= tracking else f"the tracking ({tracking:.1f} mm)"
            out.append(
                f"- {cells[0]}, {cells[1]}, {cells[2]} ({cells[4]} mm, ratio {cells[5]}): {'; '.join(missed)}; limited by {limit}"
            )
    return out or ["- (every target met on every family run)"]


FAMILY_ORDER = ("forward slow", "forward", "forward fast", "backward", "sideways", "turn in place", "mixed")


EDGE_FRACTIONS = (0.75, 0.5)


def scaled(cmd: dict, a: float) -> dict:
    """The walk command with its stride, sideways step and turn scaled by ``a``."""
    return {k: (round(v * a, 4) if k in ("stride", "lateral", "turn") else v) for k, v in cmd.items()}


SLOWER = (Timing(single_support=0.7, double_support=0.15), Timing(single_support=0.8, double_support=0.2))


def edge(robot, rows: list[dict], fams: dict) -> list[dict]:
    """Where a family's pattern did not walk (or its plan was refused by the engine's own bound: first its
    steps scaled to that bound): shorter steps (3/4, 1/2; same timing), then the full steps at slower
    timing (0.7 s / 0.15 s, 0.8 s / 0.2 s), each until one walks.

    The rows say where the edge of the measured envelope lies for that engine.
    """
    out = []
    for r in rows:
        if r["robot"] != robot.name or r.get("verdict") == "walked":
            continue
        cmd, timing = fams[r["family"]]
        # a plan refused by the engine's own bound: first its steps scaled to just inside the bound
        at_bound = (
            [(scaled(cmd, r["to_bound"]), timing, f"its own bound ({r['to_bound']:g} of its steps)")]
            if "to_bound" in r
            else []
        )
        for variants in (
            at_bound + [(scaled(cmd, a), timing, f"{a:g} of its steps") for a in EDGE_FRACTIONS],
            [(cmd, t, "its steps, slower") for t in SLOWER if t.single_support > timing.single_support],
        ):
            for c, t, what in variants:
                row = run_case(robot, r["engine"], r["family"], c, t)
                row["variant"] = what
                out.append(row)
                if row.get("verdict") == "walked":
                    break
    return out


def edge_lines(rows: list[dict]) -> list[str]:
    out = []
    for r in rows:
        what = (
            "refused: " + r["refused"]
            if "refused" in r
            else "no pattern: " + r["error"]
            if "error" in r
            else r["verdict"] + (f" ({r['why']})" if r["why"] else "")
        )
        fig = (
            ""
            if "mb_max" not in r
            else f", multi-body error max {r['mb_max'] * 1e3:.1f} mm, margin {r['margin'] * 1e3:.1f} mm"
        )
        out.append(f"- {r['robot']} {r['engine']}, {r['family']} at {r['variant']} ({r['plan']}): {what}{fig}")
    return out


def model_check(robot, fams: dict, families_run: list[str]) -> list[str]:
    """Where the quadratic model holds: its ZMP error along the cart-table's own trajectory.

    The identification's walks are cart-table walks, so along the cart-table pattern of each
    family the model is where its data are. There, the model's ZMP (C1 X1 + R C2 X2, the second
    block run on the cart-table's jerk and state) is compared with the multi-body ZMP of the same
    motion, beside the cart-table's own error. A model whose largest error there is not under half
    the cart-table's cannot give an engine that trusts it the "half the cart-table's" target on
    that family, whatever the engine does (the engine's own trajectory only moves it further).
    """
    stored = MODELS.active(robot.name, 0.005, robot.params.com_height)
    if stored is None:
        return [f"- {robot.name}: no identified model"]
    model = stored.model
    out = []
    for fam in families_run:
        cmd, timing = fams[fam]
        plan = plan_walk(robot.params, timing=timing, **cmd)
        p = generate(plan, robot, "cart_table", include={"multibody"}, models=MODELS)
        fr = walk_frame(build_timeline(plan, robot.params), robot.params, model.frame) if model.frame else None
        if fr is not None:
            fr = WalkFrame(fr.origin[1:], fr.heading[1:], None if fr.feet_input is None else fr.feet_input[1:])
        c0 = p.zmp_reference[0]
        ct = model.cart_table
        x1 = ct.simulate(p.jerk[1:], np.array([c0[0], 0.0, 0.0, c0[1], 0.0, 0.0]))
        _, corr = model.correction(p.jerk[1:], x1, fr)
        mb = p.zmp_multibody[1:]
        e_ct = np.linalg.norm(mb - x1 @ ct.C1.T, axis=1)
        e_q = np.linalg.norm(mb - x1 @ ct.C1.T - corr, axis=1)
        rms = lambda e: float(np.sqrt(np.mean(e**2)))  # noqa: E731
        out.append(
            f"- {robot.name}, {fam} ({describe(cmd, timing)}): cart-table {e_ct.max() * 1e3:.1f} / {rms(e_ct) * 1e3:.1f} mm, "
            f"quadratic model {e_q.max() * 1e3:.1f} / {rms(e_q) * 1e3:.1f} mm (max / RMS); max ratio {e_q.max() / e_ct.max():.2f}, "
            f"RMS ratio {rms(e_q) / rms(e_ct):.2f}"
        )
        print(out[-1], flush=True)
    return out


def feasibility_cost(params, repeat: int = 300) -> float:
    """Median cost of the sole and envelope checks of a 40-step turning walk [s]."""
    plan = plan_walk(params, steps=40, stride=0.2, turn=0.1)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        feasibility.check_soles(plan.footsteps, params)
        feasibility.check_envelope(plan.footsteps, plan.timing, params)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def envelope_lines(robot) -> list[str]:
    p = robot.params
    lim, env = p.limits, p.envelope
    return [
        f"- {robot.name}: steps up to {lim.max_forward} m forward, {lim.max_backward} m back, sole frames {lim.min_lateral:.3f}-{lim.max_lateral} m "
        f"apart (foot spacing {p.foot_spacing:.3f} m; clearance {lim.clearance} m), {lim.max_yaw} rad a step; single support >= "
        f"{env.min_single_support} s, double >= {env.min_double_support} s; speeds up to {env.max_forward_speed} m/s forward, "
        f"{env.max_backward_speed} m/s back, {env.max_lateral_speed} m/s sideways, {env.max_turn_rate} rad/s turning"
        + "".join(
            f"; {e.engine} only: "
            + ", ".join(f"{k} {v:g}" for k, v in e.stated().items())
            + " (its own bound, tools/envelope_sweep.py)"
            for e in env.engines
        )
    ]


def table(rows: list[dict]) -> list[str]:
    out = [
        "| robot | family (plan) | engine | verdict | multi-body ZMP error max / RMS [mm] | margin min [mm] | placement max [mm / rad] "
        "| final drift [mm / rad] | yaw-moment ratio max | torque saturation |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        head = f"| {r['robot']} | {r['family']} ({r['plan']}) | {r['engine']} |"
        if "refused" in r:
            out.append(f"{head} refused ({r['refused']}) | | | | | | |")
            continue
        if "error" in r:
            out.append(f"{head} no pattern: {r['error']} | | | | | | |")
            continue
        v = r["verdict"] + (
            f" at {r['fall_time']:.2f} s ({r['why']})"
            if r["verdict"] == "fell"
            else f" ({r['why']})"
            if r["why"]
            else ""
        )
        out.append(
            f"{head} {v} | {r['mb_max'] * 1e3:.1f} / {r['mb_rms'] * 1e3:.1f} | {r['margin'] * 1e3:.1f} | {fmt(r['place'], 1e3)} / "
            f"{fmt(r['place_yaw'], 1, 3)} | {fmt(r['drift'], 1e3)} / {fmt(r['drift_yaw'], 1, 3)} | {fmt(r['yaw_ratio'], 1, 2)} | {r['saturation']:.3f} |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="*", default=["talos", "hrp4c", "g1"])  # g1: `robot init`'s file
    ap.add_argument("--engines", nargs="*", default=list(ENGINES))
    ap.add_argument("--families", nargs="*", default=list(FAMILY_ORDER))
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument(
        "--fast",
        nargs=2,
        type=float,
        metavar=("SS", "DS"),
        default=None,
        help="single and double support of the fast families [s] (default: the envelope's shortest); "
        "plans outside the envelope are then planned with the envelope's timing bounds lifted",
    )
    ap.add_argument(
        "--options",
        type=json.loads,
        default={},
        help='engine options by engine, JSON (e.g. \'{"online2": {"passes": 1}}\'); default every engine\'s defaults',
    )
    ap.add_argument("--section", default="envelope", help="the docs/results.md section written")
    ap.add_argument("--no-edge", action="store_true", help="do not look for the edge of the families that did not walk")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows, env_lines, robots, edges, checks = [], [], [], [], []
    for name in args.robots:
        if name == "hrp4c" and not HRP4C_DIR.is_dir():
            print(f"hrp4c: no description at {HRP4C_DIR}, skipped")
            continue
        robot = bench_robot(name)
        if args.fast:
            # the target timing may lie outside the measured envelope: lift the timing bounds only
            env = dataclasses.replace(
                robot.params.envelope,
                min_single_support=min(args.fast[0], robot.params.envelope.min_single_support),
                min_double_support=min(args.fast[1], robot.params.envelope.min_double_support),
                max_forward_speed=9.0,
                max_backward_speed=9.0,
                max_lateral_speed=9.0,
                max_turn_rate=9.0,
            )
            robot = dataclasses.replace(robot, params=dataclasses.replace(robot.params, envelope=env))
        robots.append(robot)
        env_lines += envelope_lines(bench_robot(name))
        fams = families(robot.params, Timing(*args.fast) if args.fast else None)
        mine = []
        for fam in args.families:
            cmd, timing = fams[fam]
            for engine in args.engines:
                mine.append(run_case(robot, engine, fam, cmd, timing, who=True, options=args.options.get(engine)))
        rows += mine
        checks += model_check(robot, fams, args.families)
        if not args.no_edge:
            edges += edge(robot, mine, fams)
    cost = feasibility_cost(robots[0].params) if robots else float("nan")
    wall = time.perf_counter() - t0
    text = "\n".join(
        [
            "## The walking envelope (`bench/bench_envelope.py`)"
            if not args.fast
            else f"## The issue's target timing, {args.fast[0]:g} s / {args.fast[1]:g} s (`bench/bench_envelope.py --fast {args.fast[0]:g} {args.fast[1]:g}`)",
            "",
            "The envelope the robot files state (TALOS: engine/robots/params.py's defaults; HRP-4C: robots/hrp4c.toml):",
            "",
            *env_lines,
            "",
            "Every engine's pattern of each family (10 steps), walked in MuJoCo (engine.simulation defaults, the verdict of "
            "engine/simulation/verdict.py). Margin: the smallest signed distance of the multi-body ZMP to the support polygon "
            "(positive inside). Yaw-moment ratio: the vertical moment the motion needs about the ZMP over the friction's capacity "
            "('-' where the whole body does not report it).",
            "",
            *table(rows),
            "",
            "The issue's targets (every engine walked with the multi-body ZMP inside the polygon; the quadratic engines at most "
            "15 mm and at most half the cart-table's), family by family and engine by engine. The last column splits the "
            "multi-body error: the model's part (multi-body ZMP - the engine's model ZMP, along the same motion) and the "
            "tracking's (the engine's model ZMP - the reference); where a target is not met it names the part that limits it:",
            "",
            *targets(rows),
            "",
            "Not met:",
            "",
            *verdict_lines(rows),
            "",
            "What the product does where the multi-body ZMP leaves the support polygon: where the robot file states the "
            "engine's own bound there ([envelope.<engine>], measured by tools/envelope_sweep.py) it refuses the plan for that "
            "engine (422 naming the bound: the 'refused' rows); elsewhere it flags the pattern (its `flags`, "
            "engine.wholebody.pipeline.support_flags) and does not refuse it; the simulation's verdict says whether it walks:",
            "",
            *(
                [f"- {r['robot']} {r['engine']}, {r['family']}: {f}" for r in rows for f in r.get("flags") or []]
                or ["- (no pattern flagged)"]
            ),
            "",
            "Who is to blame where a pattern did not walk (bench_simulation.py's test: the planned multi-body ZMP's margin, "
            "then the same joint trajectory with servos 2 and 4 times as stiff):",
            "",
            *(
                [f"- {r['robot']} {r['engine']}, {r['family']}: {r['blame']}" for r in rows if r.get("blame")]
                or ["- (every pattern walked)"]
            ),
            "",
            "Where a pattern did not walk (or its plan was refused by the engine's own bound: first its steps scaled to just "
            "inside that bound), the same family with shorter steps (3/4, then 1/2 of them; same timing), then with "
            "its steps at slower timing (0.7 s / 0.15 s, then 0.8 s / 0.2 s):",
            "",
            *(edge_lines(edges) or ["- (every pattern walked)"]),
            "",
            "Where the quadratic model holds (`model_check`): along the cart-table's own pattern of each family (the kind of "
            "walk the identification data are), the multi-body ZMP error of the cart-table model and of the quadratic model "
            "(C1 X1 + R C2 X2 on the cart-table's jerk and state). Where the model's largest error there is not under half "
            "the cart-table's, no engine that trusts the model can reach the target's 'half the cart-table's' on that family:",
            "",
            *(checks or ["- (no model)"]),
            "",
            f"Feasibility checks (soles at touch-down and along every swing, envelope) of a 40-step plan: {cost * 1e3:.3f} ms "
            f"(median of 300, on this 2-core machine shared with other jobs). Whole run: {wall:.0f} s.",
        ]
    )
    print(text)
    if not args.no_write:
        write_section(args.section, text)


if __name__ == "__main__":
    main()
