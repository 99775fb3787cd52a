"""Every engine's patterns walked in MuJoCo: walked, drifted or fell, measured CoP error, drift, cost.

For TALOS (and HRP-4C when its description is beside the repository; its quadratic system
identified first when it has none, as bench_engines.py does) and every engine in
engine.engines.ENGINES, two plans (single support 0.8 s, double support 0.2 s, Ts = 5 ms):
the 10-step walk (stride 0.2 m, as bench_wholebody.py) and a turning walk (10 steps, stride
0.15 m, 0.1 rad per step). Each pattern goes through the whole-body IK and is simulated
(engine.simulation, default options: 0.5 ms step, 0.5 s settling, PD + inverse-dynamics
feed-forward). Printed and written to docs/results.md (between the simulation markers):

* the verdict (walked, drifted or fell, engine.simulation.verdict) and its reason;
* the measured CoP's error against the ZMP reference (max, RMS) beside the pattern's own
  multi-body ZMP error (the planned motion's, the best the simulated robot can do);
* the base at the end against the plan (x, y [m], yaw [rad]) and the drift;
* the simulation's cost (computer seconds, and simulated seconds per computer second).

Where a robot falls, who is to blame: the pattern when its planned multi-body ZMP leaves the
support polygon; else the servo when the same pattern walks with better servos (feed-forward
on, then 2 and 4 times as stiff).
A servo sweep (TALOS, 10-step walk of the cart-table and of the first quadratic engine:
stance bandwidth w_s, feed-forward) shows how much of the CoP error is the servo's; beside every
largest CoP error, when it happens (how long after a touch-down).

The yaw study (``--yaw-study``, its own section): the upper body's yaw compensation
(engine.wholebody.ik) off and on, on the walks that need the most yaw moment: turning in place
(the walk command's, 0.3 rad a leading step, the other foot closing in), fast walks
(10 steps of 0.3 m at 0.6 s / 0.1 s; HRP-4C's strides scaled by its legs, 0.69 / 0.82) with and
without a turn, beside the 10-step walk: needed yaw moment and its ratio to the friction's
capacity (engine.wholebody.yaw_moment), the upper body's yaw, the multi-body ZMP error, and the
MuJoCo verdict with its yaw slip, placement error and final drift. Engines whose model is not
identified are left out (HRP-4C's model stays out of the repository).

    ./dev run python bench/bench_simulation.py [--no-write] [--yaw-study] [--robots talos,hrp4c]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
from bench_engines import MODELS, ensure_model  # the quadratic engines need the robot's identified model (in MODELS)
from common import HRP4C_DIR, PLANS, RESULTS, TIMING, bench_robot, write_section
from engine.engines import ENGINES
from engine.errors import EngineError
from engine.generate import generate
from engine.planning.footsteps import Timing, plan_walk
from engine.robots.registry import load_robot
from engine.simulation.pipeline import simulation_part
from engine.simulation.run import SimulationOptions, simulate
from engine.simulation.servo import servo_parameters
from engine.simulation.verdict import describe


def mm(v) -> str:
    return "-" if v is None else f"{v * 1e3:.1f}"


def verdict(sim: dict) -> str:
    return describe(sim)


def blame(robot, pattern, options: SimulationOptions) -> str:
    """Pattern or servo: the planned multi-body ZMP's margin, then runs with better servos.

    Better servos: the feed-forward switched on (when it was off), then servos 2 and 4 times as
    stiff (engine.simulation.servo: the stance bandwidth w_s times sqrt(2) at the same step, then
    w_s times 2 at half the step, so that the integrator's bound on the smallest inertia is 4
    times as high too). The first that walks the same pattern puts the blame on the servo.
    """
    margin = pattern.metrics["multibody_support_margin_min"]
    if margin < 0.0:
        return f"the pattern: its planned multi-body ZMP leaves the support polygon by {-margin * 1e3:.1f} mm"
    base = options.servo or servo_parameters(robot)
    tries = [] if options.feedforward else [("the feed-forward on", replace(options, feedforward=True))]
    for factor, dt in ((2, options.timestep), (4, 0.5 * options.timestep)):
        ws = base.stance_bandwidth * factor**0.5
        tries.append(
            (
                f"servos {factor} times as stiff (w_s = {ws:.0f} rad/s, step {dt * 1e3:g} ms, feed-forward on)",
                replace(options, feedforward=True, timestep=dt, servo=replace(base, stance_bandwidth=ws)),
            )
        )
    for what, opts in tries:
        res = simulate(robot, pattern.joints.q, pattern.sampling_period, opts, footsteps=pattern.footsteps)
        if res.walked:
            return f"the servo: the planned multi-body ZMP stays {margin * 1e3:.1f} mm inside the support polygon, and with {what} the robot walks it"
    return (
        f"undecided: the planned multi-body ZMP stays {margin * 1e3:.1f} mm inside, and with {tries[-1][0]} "
        f"the robot still does not walk it ({res.verdict}: {res.fall_reason or res.drift_reason})"
    )


TOUCH_DOWN_WINDOW = 0.1  # [s] a largest error this close to a touch-down is counted as the landing's


def where_max(sim: dict, pattern) -> tuple[str, float | None]:
    """When the CoP error is largest, and its signed distance to the nearest touch-down [s]."""
    cop = np.array(sim["cop"], dtype=float)
    err = np.linalg.norm(cop - pattern.zmp_reference[: len(cop)], axis=1)
    if not np.isfinite(err).any():
        return "-", None
    t = float(pattern.t[int(np.nanargmax(err))])
    downs = [f.touch_down for f in pattern.footstep_timing if f.touch_down > 0.0]
    if not downs:
        return f"t = {t:.2f} s", None
    d = t - min(downs, key=lambda td: abs(t - td))
    return f"t = {t:.2f} s, {abs(d):.2f} s {'after' if d >= 0.0 else 'before'} a touch-down", d


def run_case(robot, engine: str, plan_name: str, options: SimulationOptions) -> dict:
    plan = plan_walk(robot.params, timing=TIMING, **PLANS[plan_name])
    try:
        pattern = generate(plan, robot, engine, include={"joints", "multibody"}, models=MODELS)
    except EngineError as exc:  # e.g. a quadratic engine whose model is not identified yet
        print(f"{robot.name:6s} {engine:11s} {plan_name:8s} no pattern: {exc.message}")
        return {
            "robot": robot.name,
            "engine": engine,
            "plan": plan_name,
            "sim": None,
            "error": exc.message,
            "blame": None,
        }
    res = simulate(robot, pattern.joints.q, pattern.sampling_period, options, footsteps=pattern.footsteps)
    sim = simulation_part(res, pattern, options)
    row = {
        "robot": robot.name,
        "engine": engine,
        "plan": plan_name,
        "sim": sim,
        "mb_max": pattern.metrics["multibody_zmp_error_max"],
        "mb_rms": pattern.metrics["multibody_zmp_error_rms"],
        "blame": None if sim["walked"] else blame(robot, pattern, options),
    }
    row["where_max"], row["touch_down_offset"] = where_max(sim, pattern)
    fb, pb = sim["final_base"], sim["final_base_planned"]
    print(f"{robot.name:6s} {engine:11s} {plan_name:8s} {verdict(sim)}")
    print(
        f"    CoP error max {mm(sim['cop_error_max'])} mm ({row['where_max']}), RMS {mm(sim['cop_error_rms'])} mm "
        f"(planned multi-body ZMP: max {mm(row['mb_max'])}, RMS {mm(row['mb_rms'])} mm); "
        f"joint tracking max {sim['tracking_error_max'] * 1e3:.2f} mrad, slip max {mm(sim['slip_max'])} mm, "
        f"yaw slip max {sim['yaw_slip_max'] * 1e3:.1f} mrad, placement error max {mm(sim['placement_error_max'])} mm / "
        f"{sim['placement_yaw_error_max'] * 1e3:.1f} mrad"
    )
    print(
        f"    final base ({fb[0]:.3f}, {fb[1]:.3f}, {fb[2]:.3f}) vs plan ({pb[0]:.3f}, {pb[1]:.3f}, {pb[2]:.3f}) [m, m, rad], "
        f"drift {mm(sim['base_drift'])} mm; cost {sim['sim_seconds']:.2f} s for {sim['simulated_seconds']:.2f} s "
        f"({sim['real_time_factor']:.1f}x real time)"
    )
    if row["blame"]:
        print(f"    to blame: {row['blame']}")
    return row


def servo_sweep(robot, engines: list[str]) -> list[dict]:
    """The 10-step walk of each engine in ``engines`` with other servos (cart-table: feed-forward off too)."""
    plan = plan_walk(robot.params, timing=TIMING, **PLANS["10-step"])
    base = servo_parameters(robot)
    rows = []
    for engine in engines:
        pattern = generate(plan, robot, engine, include={"joints", "multibody"}, models=MODELS)
        ws = base.stance_bandwidth
        cases = [(0.5 * ws, True), (0.75 * ws, True), (ws, True), (1.25 * ws, True)]
        if engine == "cart_table":
            cases += [(ws, False), (0.5 * ws, False)]
        for theta, ff in cases:
            opts = SimulationOptions(feedforward=ff, servo=replace(base, stance_bandwidth=theta))
            res = simulate(robot, pattern.joints.q, pattern.sampling_period, opts, footsteps=pattern.footsteps)
            sim = simulation_part(res, pattern, opts)
            why = None if sim["walked"] else blame(robot, pattern, opts)
            rows.append(
                {
                    "engine": engine,
                    "theta": theta,
                    "ff": ff,
                    "sim": sim,
                    "blame": why,
                    "where_max": where_max(sim, pattern)[0],
                }
            )
            print(
                f"  {engine}, servo w_s {theta:g} rad/s, feed-forward {'on' if ff else 'off'}: {verdict(sim)}; CoP error max {mm(sim['cop_error_max'])} mm "
                f"({rows[-1]['where_max']}), RMS {mm(sim['cop_error_rms'])} mm, joint tracking max {sim['tracking_error_max'] * 1e3:.2f} mrad"
            )
        if why:
            print(f"    to blame: {why}")
    return rows


def sweep_comparison(sweep: list[dict]) -> list[str]:
    """At every servo setting of the sweep, which engines' CoP error max/RMS is below the cart-table's."""
    base = {(r["theta"], r["ff"]): r["sim"] for r in sweep if r["engine"] == "cart_table"}
    out = []
    for (theta, ff), b in base.items():
        others = [r for r in sweep if r["engine"] != "cart_table" and (r["theta"], r["ff"]) == (theta, ff)]
        if not others or not b["walked"]:
            continue
        below_max = [
            r["engine"] for r in others if r["sim"]["walked"] and r["sim"]["cop_error_max"] < b["cop_error_max"]
        ]
        below_rms = [
            r["engine"] for r in others if r["sim"]["walked"] and r["sim"]["cop_error_rms"] < b["cop_error_rms"]
        ]
        out.append(
            f"- w_s {theta:g} rad/s: below the cart-table's CoP error max ({mm(b['cop_error_max'])} mm): {', '.join(below_max) or 'none'};"
            f" below its RMS ({mm(b['cop_error_rms'])} mm): {', '.join(below_rms) or 'none'}"
        )
    return out


def markdown(rows: list[dict], sweep: list[dict], sweep_robot: str, elapsed: float) -> str:
    out = [
        "## Simulation: the patterns walked in MuJoCo",
        "",
        "`./dev run python bench/bench_simulation.py` (engine.simulation defaults: 0.5 ms step, 0.5 s settling in q_0, "
        "PD servos + inverse-dynamics feed-forward, sole boxes as the only contacts, friction 1; the servos' loaded "
        "bandwidth 200 rad/s, the G1's 300 rad/s from the [simulation] table `robot init` writes; the G1 is that file, "
        "unedited). Plans: the 10-step walk "
        "(stride 0.2 m) and a turning walk (10 steps, stride 0.15 m, 0.1 rad per step); single support 0.8 s, double "
        "support 0.2 s, Ts = 5 ms. CoP error: measured CoP of both feet's ground reaction against the ZMP reference; "
        "beside it the planned motion's own multi-body ZMP error. Cost: computer time of the simulation (settling "
        "included), and simulated seconds per computer second.",
        "",
        "| robot | engine | plan | result | CoP error max / RMS [mm] | where the max is | planned multi-body ZMP error max / RMS [mm] | final base x, y, yaw (plan) [m, m, rad] | drift [mm] | placement error max [mm] / yaw slip max [mrad] | cost [s] (x real time) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["sim"]
        if s is None:
            out.append(
                f"| {r['robot']} | {r['engine']} | {r['plan']} | no pattern: {r['error']} | - | - | - | - | - | - | - |"
            )
            continue
        fb, pb = s["final_base"], s["final_base_planned"]
        out.append(
            f"| {r['robot']} | {r['engine']} | {r['plan']} | {verdict(s)} | {mm(s['cop_error_max'])} / {mm(s['cop_error_rms'])} | {r['where_max']} | "
            f"{mm(r['mb_max'])} / {mm(r['mb_rms'])} | {fb[0]:.3f}, {fb[1]:.3f}, {fb[2]:.3f} ({pb[0]:.3f}, {pb[1]:.3f}, {pb[2]:.3f}) | "
            f"{mm(s['base_drift'])} | {mm(s['placement_error_max'])} / {s['yaw_slip_max'] * 1e3:.1f} | {s['sim_seconds']:.2f} ({s['real_time_factor']:.1f}x) |"
        )
    falls = [r for r in rows if r["blame"]]
    out.append("")
    if falls:
        out.append("Falls and drifts, and what is to blame:")
        out.append("")
        out += [f"- {r['robot']} / {r['engine']} / {r['plan']}: {r['blame']}." for r in falls]
    elif all(r["sim"] is not None for r in rows):
        out.append("Every pattern walked: no fall, every footstep stood on, the base where the plan ends.")
    else:
        out.append(
            "Every pattern that could be made walked: no fall, every footstep stood on, the base where the plan ends."
        )
    near = [
        r
        for r in rows
        if r["sim"] is not None
        and r.get("touch_down_offset") is not None
        and abs(r["touch_down_offset"]) <= TOUCH_DOWN_WINDOW
    ]
    done = [r for r in rows if r["sim"] is not None]
    out += [
        "",
        f"The largest CoP error is within {TOUCH_DOWN_WINDOW:g} s of a touch-down in {len(near)} of {len(done)} runs "
        "(a landing foot's impact and the servos' response to it; the servo sweep below shows how much of the error the servo's stiffness decides).",
    ]
    compared = []
    for r in rows:
        base = next(
            (b for b in rows if b["engine"] == "cart_table" and b["robot"] == r["robot"] and b["plan"] == r["plan"]),
            None,
        )
        if r["engine"] == "cart_table" or r["sim"] is None or base is None or base["sim"] is None:
            continue
        a, b = r["sim"]["cop_error_rms"], base["sim"]["cop_error_rms"]
        am, bm = r["sim"]["cop_error_max"], base["sim"]["cop_error_max"]
        if None not in (a, b, am, bm):
            compared.append(
                f"- {r['robot']} / {r['plan']}: {r['engine']} CoP error RMS {mm(a)} mm, "
                f"{'below' if a < b else 'not below'} the cart-table's {mm(b)} mm; max {mm(am)} mm, "
                f"{'below' if am < bm else 'not below'} its {mm(bm)} mm."
            )
    if compared:
        out += ["", "Against the cart-table:", ""] + compared
    out += [
        "",
        f"Servo sweep ({sweep_robot}, 10-step walk): the servo's share of the CoP error.",
        "",
        "| engine | stance bandwidth w_s [rad/s] | feed-forward | result | CoP error max / RMS [mm] | where the max is | joint tracking max [mrad] | to blame |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in sweep:
        s = r["sim"]
        out.append(
            f"| {r['engine']} | {r['theta']:g} | {'on' if r['ff'] else 'off'} | {verdict(s)} | {mm(s['cop_error_max'])} / {mm(s['cop_error_rms'])} | "
            f"{r['where_max']} | {s['tracking_error_max'] * 1e3:.2f} | {r['blame'] or '-'} |"
        )
    out += ["", *sweep_comparison(sweep), "", f"Whole bench: {elapsed:.0f} s."]
    return "\n".join(out)


FAST = Timing(single_support=0.6, double_support=0.1)
LEG_SCALE = {"talos": 1.0, "hrp4c": 0.69 / 0.82}  # hip-to-ankle length over TALOS's


def yaw_plans(robot) -> dict:
    k = LEG_SCALE.get(robot.name, 1.0)
    cm = lambda v: np.floor(v * 100.0 + 1e-9) / 100.0  # noqa: E731  scaled strides, down to the centimetre
    return {
        "10-step": plan_walk(robot.params, timing=TIMING, **PLANS["10-step"]),
        "turn in place 0.3": plan_walk(robot.params, steps=10, stride=0.0, turn=0.3, timing=TIMING),
        f"fast {cm(0.3 * k):.2f} m": plan_walk(robot.params, steps=10, stride=cm(0.3 * k), timing=FAST),
        f"fast turning {cm(0.2 * k):.2f} m 0.15": plan_walk(
            robot.params, steps=10, stride=cm(0.2 * k), turn=0.15, timing=FAST
        ),
    }


def yaw_study(robots: list[str]) -> list[dict]:
    """Every plan of :func:`yaw_plans`, every engine with a model, compensation off and on."""
    from engine.planning.timeline import build_timeline
    from engine.simulation.pipeline import add_simulation
    from engine.wholebody.ik import build_ik
    from engine.wholebody.pipeline import add_wholebody

    rows = []
    for name in robots:
        robot = bench_robot(name)
        has_model = MODELS.active(robot.name, 0.005, robot.params.com_height) is not None
        engines = [e for e in ENGINES if e == "cart_table" or has_model]
        jq = robot.model.idx_qs[robot.model.getJointId(build_ik(robot, True).yaw_joint)]
        for plan_name, plan in yaw_plans(robot).items():
            timeline = build_timeline(plan, robot.params)
            for engine in engines:
                try:
                    base = generate(plan, robot, engine, models=MODELS)
                except EngineError as exc:  # a plan the robot's envelope refuses
                    print(f"{name:6s} {plan_name:24s} {engine:10s} refused: {exc.message}", flush=True)
                    break
                for comp in (False, True):
                    p = add_simulation(add_wholebody(base, timeline, robot, yaw_compensation=comp), robot)
                    s, m = p.extras["simulation"], p.metrics
                    theta = p.joints.q[:, jq] - robot.q_rest[jq]
                    row = {
                        "robot": name,
                        "plan": plan_name,
                        "engine": engine,
                        "comp": comp,
                        "sim": s,
                        "yaw_max": m["yaw_moment_max"],
                        "ratio": m["yaw_moment_ratio_max"],
                        "theta": (float(theta.min()), float(theta.max())),
                        "mb_max": m["multibody_zmp_error_max"],
                        "margin": m["multibody_support_margin_min"],
                    }
                    rows.append(row)
                    print(
                        f"{name:6s} {plan_name:24s} {engine:10s} compensation {'on ' if comp else 'off'}: yaw moment max {row['yaw_max']:.1f} N m, "
                        f"ratio {ratio(row['ratio'])}, upper-body yaw [{theta.min():.3f}, {theta.max():.3f}] rad, multi-body ZMP error {mm(row['mb_max'])} mm; "
                        f"{verdict(s)}; measured ratio {ratio(s['yaw_moment_ratio_max'])}; yaw slip {s['yaw_slip_max'] * 1e3:.0f} mrad, placement {mm(s['placement_error_max'])} mm, "
                        f"final drift {mm(s['final_drift']['position'])} mm / {s['final_drift']['yaw'] * 1e3:.0f} mrad",
                        flush=True,
                    )
    return rows


def ratio(v) -> str:
    return "no capacity" if v is None else f"{v:.2f}"


def yaw_markdown(rows: list[dict], elapsed: float) -> str:
    out = [
        "## Yaw moment: the upper body's yaw compensation, off and on",
        "",
        "`./dev run python bench/bench_simulation.py --yaw-study` (simulation defaults as above). Yaw moment: the vertical "
        "moment about the multi-body ZMP the motion needs (engine.wholebody.yaw_moment); ratio: over the soles' friction "
        "capacity for it (Caron et al.'s contact wrench cone, friction 1); upper-body yaw: the torso yaw joint off its rest "
        "angle; measured ratio: the same ratio for MuJoCo's ground wrench about its measured CoP, on the sole touching the ground "
        "where it is, in single support (at most 1 by physics: at 1 the ground is at its friction limit about the vertical and "
        "the sole turns; \"no capacity\": at some sample the sole could not carry that wrench at all). Compensation: engine.wholebody.ik's yaw compensation (the whole body's angular momentum about the vertical "
        "held to the base's turning, the upper body taking up the legs'). Turn in place: the walk command `--stride 0 --turn 0.3` "
        "(the leading foot turns 0.3 rad, the other closes). Single / double support 0.6 / 0.1 s for the fast walks, 0.8 / 0.2 s otherwise.",
        "",
        "| robot | plan | engine | compensation | yaw moment max [N m] | ratio max | upper-body yaw [rad] | multi-body ZMP error max [mm] | verdict | measured ratio max | yaw slip max [mrad] | placement error max [mm] | final drift [mm / mrad] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["sim"]
        out.append(
            f"| {r['robot']} | {r['plan']} | {r['engine']} | {'on' if r['comp'] else 'off'} | {r['yaw_max']:.1f} | {ratio(r['ratio'])} | "
            f"{r['theta'][0]:.3f} .. {r['theta'][1]:.3f} | {mm(r['mb_max'])} | {verdict(s)} | {ratio(s['yaw_moment_ratio_max'])} | {s['yaw_slip_max'] * 1e3:.0f} | "
            f"{mm(s['placement_error_max'])} | {mm(s['final_drift']['position'])} / {s['final_drift']['yaw'] * 1e3:.0f} |"
        )
    changed = [
        f"{a['robot']} / {a['plan']} / {a['engine']}: {a['sim']['verdict']} -> {b['sim']['verdict']}"
        for a, b in zip(rows[::2], rows[1::2])
        if a["sim"]["verdict"] != b["sim"]["verdict"]
    ]
    out += ["", "Verdicts the compensation changes (off -> on): " + ("; ".join(changed) if changed else "none") + "."]
    walked = {c: sum(r["sim"]["walked"] for r in rows if r["comp"] == c) for c in (False, True)}
    out += [
        "",
        f"Walked: {walked[False]} of {len(rows) // 2} without the compensation, {walked[True]} of {len(rows) // 2} with it. "
        f"Whole study {elapsed:.0f} s of computer time (2 shared cores, other jobs running).",
    ]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/results.md alone")
    ap.add_argument("--yaw-study", action="store_true", help="only the yaw compensation study (its own section)")
    ap.add_argument(
        "--robots", default="talos,hrp4c", help="comma-separated robots (hrp4c: identified first when it has no model)"
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    if args.yaw_study:
        rows = yaw_study(["talos"] + (["hrp4c"] if HRP4C_DIR.is_dir() else []))
        if not args.no_write:
            write_section("yaw", yaw_markdown(rows, time.perf_counter() - t0))
            print(f"wrote the yaw section of {RESULTS}")
        return
    robots = [r for r in args.robots.split(",") if r != "hrp4c" or HRP4C_DIR.is_dir()]
    if "hrp4c" in args.robots.split(",") and "hrp4c" not in robots:
        print(f"hrp4c: skipped ({HRP4C_DIR} not found)")
    robots.append("g1")  # `robot init`'s file of example-robot-data's G1, unedited
    options = SimulationOptions()
    rows = []
    for name in robots:
        robot = bench_robot(name)
        ensure_model(robot)
        for engine in ENGINES:
            for plan_name in PLANS:
                rows.append(run_case(robot, engine, plan_name, options))
    print("servo sweep, talos, 10-step:")
    sweep = servo_sweep(load_robot("talos"), list(ENGINES))
    elapsed = time.perf_counter() - t0
    print(f"whole bench {elapsed:.0f} s")
    if not args.no_write:
        write_section("simulation", markdown(rows, sweep, "talos", elapsed))
        print(f"wrote the simulation section of {RESULTS}")


if __name__ == "__main__":
    main()
