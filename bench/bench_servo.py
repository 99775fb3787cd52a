"""The servo rule, measured: why TALOS's fast walk slid with the old gains and walks with the new.

For TALOS (and HRP-4C when its description is beside the repository): the joints' inertias (I,
the foot free; L, standing on a sole), the gains of engine.simulation.servo (kp = min(L w_s^2,
I (w / dt)^2) at engine.simulation's 0.5 ms step) beside the former rule's (kp = min(effort / 0.005 rad,
I 1000^2), kv on I, at 1 ms), and
each joint's loaded bandwidth sqrt(kp / L), for the joints the integrator bound caps. Then the
issue's fast walk (10 steps of 0.3 m at 0.6 s / 0.1 s, online1 and cart_table) simulated under
both rules: the verdict, the soles' slip, the joint tracking error, and the swing foot's landings:
how early the sole touches the ground before its planned touch-down, how late it leaves it,
and the largest normal force on a sole the plan has in the air (the landing impact).

    nice ./dev run python bench/bench_servo.py [--no-write]
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import mujoco
import numpy as np
from bench_engines import MODELS
from common import HRP4C_DIR, write_section
from engine.generate import generate
from engine.planning.footsteps import Timing, plan_walk
from engine.robots.registry import load_robot
from engine.simulation import model as sim_model_module
from engine.simulation.feedforward import CONTACT_HEIGHT, feedforward_torques, planned_soles
from engine.simulation.run import SimulationOptions, simulate
from engine.simulation.servo import DEFAULT, JointGains, joint_gains, joint_inertias
from engine.wholebody.zmp import finite_differences

SIDES = ("left", "right")
FORMER_STEP = 0.001  # [s] the simulator step of the former rule
NEW_STEP = SimulationOptions().timestep  # [s] engine.simulation's (0.5 ms)


def former_gains(robot, params, timestep: float) -> JointGains:
    """The rule before issue 19: kp = min(effort / 0.005 rad, I 1000^2), kv = 2 sqrt(kp I)."""
    new = joint_gains(robot, params, timestep)
    kp = np.minimum(new.effort / 0.005, new.inertia * 1000.0**2)
    return dataclasses.replace(new, kp=kp, kv=2.0 * np.sqrt(kp * new.inertia))


def gain_lines(robot) -> list[str]:
    new = joint_gains(robot, DEFAULT, NEW_STEP)
    old = former_gains(robot, DEFAULT, FORMER_STEP)
    inertia, load = joint_inertias(robot)
    out = []
    for i in np.argsort(-(load / inertia))[:4]:
        out.append(
            f"| {robot.name} | {robot.joint_names[i]} | {inertia[i]:.4f} | {load[i]:.3f} | {old.kp[i]:.0f} / {new.kp[i]:.0f} | "
            f"{np.sqrt(old.kp[i] / load[i]):.0f} / {np.sqrt(new.kp[i] / load[i]):.0f} |"
        )
    return out


def landings(robot, q: np.ndarray, ts: float, servo_rule, dt: float) -> tuple[float, float, float]:
    """The swing soles' ground contacts of q walked under ``servo_rule`` (the settling and servo
    law of engine.simulation.run, contacts read per step).

    Returns:
        (earliest touch-down before the plan's [s], latest contact after the plan's lift-off [s],
        largest normal force on a sole the plan has in the air [N]).
    """
    sim_model_module.joint_gains = servo_rule
    try:
        sim = sim_model_module.build_model(robot, timestep=dt)
    finally:
        sim_model_module.joint_gains = joint_gains
    m = sim.model
    soles = planned_soles(robot, q)
    on = {s: np.abs(soles[s][:, 2]) < CONTACT_HEIGHT for s in SIDES}
    v, a = finite_differences(robot.model, q, ts)
    jv = np.array([robot.model.idx_vs[robot.model.getJointId(n)] for n in robot.joint_names])
    kp, kv = sim.gains.kp, sim.gains.kv
    ctrl = q[:, sim.pin_q] + (kv / kp) * v[:, jv] + feedforward_torques(robot, q, v, a) / kp
    rest = np.zeros((1, robot.model.nv))
    hold = q[0, sim.pin_q] + feedforward_torques(robot, q[:1], rest, rest)[0] / kp
    data = mujoco.MjData(m)
    data.qpos[:] = sim.qpos_of(q[0])
    mujoco.mj_forward(m, data)
    for _ in range(int(round(0.5 / dt))):
        data.ctrl[sim.actuator] = hold
        mujoco.mj_step(m, data)
    k_steps = int(round(ts / dt))
    frac = np.arange(k_steps)[:, None] / k_steps
    f6 = np.zeros(6)
    early = late = force = 0.0
    for k in range(q.shape[0] - 1):
        for c in (1.0 - frac) * ctrl[k] + frac * ctrl[k + 1]:
            data.ctrl[sim.actuator] = c
            mujoco.mj_step(m, data)
            for i in range(data.ncon):
                con = data.contact[i]
                for s in SIDES:
                    if sim.sole_geoms[s] not in (con.geom1, con.geom2) or on[s][k + 1]:
                        continue
                    mujoco.mj_contactForce(m, data, i, f6)
                    force = max(force, abs(f6[0]))
                    down = np.flatnonzero(on[s][k + 1 :])  # samples to the next touch-down
                    up = np.flatnonzero(on[s][: k + 1])  # the last lift-off
                    to_down = (down[0] + 1) * ts if down.size else np.inf
                    from_up = (k - up[-1]) * ts if up.size else np.inf
                    if to_down < from_up:
                        early = max(early, to_down)
                    else:
                        late = max(late, from_up)
        if not np.all(np.isfinite(data.qpos)):
            break
    return early, late, force


def run_rule(robot, engine: str, rule, label: str) -> str:
    timing = Timing(single_support=0.6, double_support=0.1)
    env = dataclasses.replace(
        robot.params.envelope, min_single_support=0.6, min_double_support=0.1, max_forward_speed=9.0
    )
    bot = dataclasses.replace(robot, params=dataclasses.replace(robot.params, envelope=env))
    stride = 0.3 * (bot.params.limits.max_forward / 0.3) if bot.name != "talos" else 0.3
    plan = plan_walk(bot.params, steps=10, stride=stride, timing=timing)
    p = generate(plan, bot, engine, include={"joints"}, models=MODELS)
    sim_model_module.joint_gains = rule
    try:
        # a fresh MuJoCo model per rule: the cache key is the servo figures, so a copy of DEFAULT
        # with a distinct friction (1e-12 off) keeps the two rules' models apart
        servo = dataclasses.replace(
            DEFAULT, friction=DEFAULT.friction * (1.0 + (1e-12 if rule is former_gains else 0.0))
        )
        t0 = time.perf_counter()
        dt = FORMER_STEP if rule is former_gains else NEW_STEP
        res = simulate(
            bot, p.joints.q, p.sampling_period, SimulationOptions(timestep=dt, servo=servo), footsteps=p.footsteps
        )
        wall = time.perf_counter() - t0
    finally:
        sim_model_module.joint_gains = joint_gains
    early, late, force = landings(bot, p.joints.q[: max(res.q.shape[0], 2)], p.sampling_period, rule, dt)
    why = res.fall_reason or res.drift_reason
    line = (
        f"| {bot.name} | {engine} (stride {stride:g} m) | {label} | {res.verdict}{' (' + why + ')' if why else ''} | "
        f"{res.slip_max * 1e3:.1f} | {res.tracking_error_max * 1e3:.1f} | {early * 1e3:.0f} | {late * 1e3:.0f} | {force:.0f} | {wall:.0f} |"
    )
    print(line, flush=True)
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--engines", nargs="*", default=["online1", "cart_table"])
    args = ap.parse_args()
    robots = [load_robot("talos")] + ([load_robot("hrp4c")] if HRP4C_DIR.is_dir() else [])
    gains = [line for r in robots for line in gain_lines(r)]
    walks = [
        run_rule(robots[0], e, rule, label)
        for e in args.engines
        for rule, label in ((former_gains, "former rule"), (joint_gains, "inertia and load"))
    ]
    text = "\n".join(
        [
            "## Servo rule: gains from each joint's inertia and load (`bench/bench_servo.py`)",
            "",
            "The joints whose loaded inertia L (standing on a sole) is farthest above their own I (foot free), the "
            "former rule's gains (kp = min(effort / 0.005 rad, I 1000^2)) and the new (kp = min(L w_s^2, I (w / dt)^2), "
            "w_s = 200 rad/s, w = 1, dt = 0.5 ms; the former at its 1 ms), and the loaded loop's bandwidth sqrt(kp / L):",
            "",
            "| robot | joint | I [kg m^2] | L [kg m^2] | kp former / new [N m/rad] | sqrt(kp / L) former / new [rad/s] |",
            "|---|---|---|---|---|---|",
            *gains,
            "",
            "The issue's fast walk (10 steps of 0.3 m at 0.6 s / 0.1 s) under each rule. Early landing: how long before "
            "its planned touch-down a swing sole first touched the ground; late lift-off: how long after its planned lift-off "
            "a sole still touched it; impact: the largest normal force on a sole the plan has in the air:",
            "",
            "| robot | engine | servo rule | verdict | slip max [mm] | joint tracking max [mrad] | early landing max [ms] | late lift-off max [ms] | impact max [N] | simulation [s] |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *walks,
        ]
    )
    print(text)
    if not args.no_write:
        write_section("servo", text)


if __name__ == "__main__":
    main()
