"""``quadgait robot check``: a robot file loaded and walked by the whole-body IK, every problem with its key.

The checks, each problem naming the robot-file key that changes it:

* the file loads (a :class:`~engine.errors.RobotError` names its key);
* the half-sitting posture ``q_init`` keeps every leg joint ``MARGIN`` inside its limits
  (``posture.bend``);
* a short walk of each envelope family at the robot's own limit and shortest timing
  (``FAMILY_WALKS``: forward at ``step_limits.max_forward``, backward at ``max_backward``,
  sideways out to ``max_lateral``, turning by ``max_yaw``; and the identification's slowest,
  widest walks, ``posture.bend``), as the cart-table pattern, is
  followed by the whole-body IK (engine.wholebody.ik: joint limits respected, the CoM and the
  soles held to 1e-10 m) with no leg joint reaching a limit; a walk it cannot follow, or that
  drives a joint to its limit (the pelvis then yields), is a problem of that family's key.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from engine.errors import EngineError

MARGIN = 0.02  # [rad] a leg joint of the half-sitting posture closer than this to a limit is reported
STEPS = 4
# family -> (the key its extreme is read from, the walk command at it)
FAMILY_WALKS = {
    "forward": "step_limits.max_forward",
    "backward": "step_limits.max_backward",
    "sideways": "step_limits.max_lateral",
    "turn": "step_limits.max_yaw",
    # the identification's slowest and widest corner (engine.identification.dataset): the CoM
    # over each stance foot for long, the swing leg out over a wide step; the standing posture's
    # feet (posture.bend) decide how far the legs tilt then
    "slow": "posture.bend",
}


@dataclass(frozen=True)
class Problem:
    """One thing a robot file gets wrong.

    Attributes:
        key: the robot-file key to change ("step_limits.max_forward", "posture.bend"...).
        message: what went wrong, with the evidence.
    """

    key: str
    message: str


def family_walk(params, family: str):
    """The walk of ``family`` at the robot's own limit and shortest timing (a FootstepPlan)."""
    from engine.planning.footsteps import Timing, plan_walk

    lim, env = params.limits, params.envelope
    timing = Timing(single_support=env.min_single_support, double_support=env.min_double_support)
    stride = lateral = turn = 0.0
    if family == "slow":
        from engine.identification.dataset import SLOW_PHASES, WIDTH_RANGE

        slow = Timing(single_support=SLOW_PHASES[0][1], double_support=SLOW_PHASES[1][1])
        width = max(params.foot_spacing * WIDTH_RANGE[1], lim.min_lateral)
        return plan_walk(params, STEPS, stride=0.5 * lim.max_forward, width=width, timing=slow)
    if family == "forward":
        stride = lim.max_forward
    elif family == "backward":
        stride = -lim.max_backward
    elif family == "sideways":
        lateral = max(lim.max_lateral - params.foot_spacing, 0.0)
    elif family == "turn":
        turn = lim.max_yaw
    else:
        raise ValueError(f"unknown family {family!r}; known: {', '.join(FAMILY_WALKS)}")
    return plan_walk(params, STEPS, stride=stride, turn=turn, lateral=lateral, timing=timing)


def family_problems(robot) -> list[Problem]:
    """The problems of a loaded robot: its half-sitting posture and a walk of every family."""
    problems = []
    model = robot.model
    for side, names in robot.leg_joints.items():
        for name in names:
            j = model.getJointId(name)
            i = model.idx_qs[j]
            v, lo, hi = robot.q_init[i], model.lowerPositionLimit[i], model.upperPositionLimit[i]
            if min(v - lo, hi - v) < MARGIN:
                problems.append(
                    Problem(
                        "posture.bend",
                        f"half-sitting posture: {name} = {v:.4f} rad is within {MARGIN} rad of its limits "
                        f"[{lo:.4f}, {hi:.4f}]: bend the legs differently",
                    )
                )
    for family, key in FAMILY_WALKS.items():
        try:
            ik = family_ik(robot, family_walk(robot.params, family))
        except EngineError as exc:
            problems.append(Problem(key, f"{family} walk at {key}: {exc.message}"))
            continue
        if ik.limited.any():
            # the IK kept the soles and the CoM by tilting the pelvis: legal, but the edge of the
            # envelope should leave the joints clear of their stops
            i = int(np.argmax(ik.limited))
            q = ik.q[ik.limited]
            at = sorted(name for names in robot.leg_joints.values() for name in names if _at_limit(model, name, q))
            problems.append(
                Problem(
                    key,
                    f"{family} walk at {key}: whole-body IK at sample {i} needs {', '.join(at)} at its limit"
                    f" ({int(ik.limited.sum())} samples; the pelvis yields there): narrow {key}",
                )
            )
    return problems


def _at_limit(model, name: str, q: np.ndarray) -> bool:
    i = model.idx_qs[model.getJointId(name)]
    return bool(
        np.any((q[:, i] <= model.lowerPositionLimit[i] + 1e-9) | (q[:, i] >= model.upperPositionLimit[i] - 1e-9))
    )


def family_ik(robot, plan):
    """The cart-table pattern of ``plan`` walked by the whole-body IK (its IKResult), as the pipeline moves it."""
    from engine.engines.cart_table import PreviewOptions, cart_table_gains, track_from_rest
    from engine.planning.timeline import build_timeline
    from engine.wholebody.ik import solve_ik
    from engine.wholebody.pipeline import YAW_COMPENSATION

    params = robot.params
    ts = plan.sampling_period
    tl = build_timeline(plan, params)
    c0 = tl.zmp_reference[0]
    _, x1, _ = track_from_rest(cart_table_gains(params, ts, PreviewOptions())[1], tl.zmp_reference[1:] - c0, c0)
    com = np.column_stack([x1[:, 0], x1[:, 3], np.full(tl.n_samples, params.com_height)])
    return solve_ik(
        robot, com, tl.feet, footstep_index=tl.footstep_index, yaw_compensation=YAW_COMPENSATION, sampling_period=ts
    )


def check_robot(path: str | Path) -> list[Problem]:
    """Every problem of the robot file at ``path`` (an empty list: it loads and walks every family)."""
    from engine.robots.registry import load_robot_file

    try:
        robot = load_robot_file(Path(path), cache=False)
    except EngineError as exc:
        return [Problem(exc.field or "robot", exc.message)]
    return family_problems(robot)


def summary(robot) -> str:
    """One line on a loaded robot: mass, CoM height, spacing, limits."""
    p = robot.params
    lim = p.limits
    return (
        f"{p.name}: {robot.mass:.1f} kg, CoM {p.com_height:.3f} m above the soles, soles {p.foot_spacing:.3f} m apart,"
        f" sole {p.sole.length:.3f} x {p.sole.width:.3f} m; steps forward {lim.max_forward:.3f} m, backward"
        f" {lim.max_backward:.3f} m, lateral {lim.min_lateral:.3f}..{lim.max_lateral:.3f} m, yaw {lim.max_yaw:.2f} rad;"
        f" timing {p.envelope.min_single_support:g} s / {p.envelope.min_double_support:g} s; "
        f"{int(np.sum(robot.model.nqs[2:]))} joints"
    )
