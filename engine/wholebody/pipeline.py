"""The whole-body part of a pattern: IK along the CoM and the feet, then the multi-body ZMP.

The CoM targets are the engine's (x, y) at the robot's nominal height zc, and the feet
follow the timeline's sole trajectories; the multi-body ZMP of the joint motion that the
IK produces is the ground truth every figure of merit is measured on; so is the yaw moment
(:mod:`engine.wholebody.yaw_moment`) that motion needs about its ZMP, against the soles' friction.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

from engine.pattern import Joints, Pattern, zmp_error_metrics
from engine.planning.timeline import Timeline
from engine.wholebody.ik import build_ik, solve_ik
from engine.wholebody.yaw_moment import yaw_moment
from engine.wholebody.zmp import multibody_zmp_of_model


# the upper body's yaw cancelling the legs' angular momentum about the vertical (engine.wholebody.ik);
# on by default: measured in docs/results.md ("Yaw moment"), bench/bench_simulation.py --yaw-study
YAW_COMPENSATION = True


# what a pattern is flagged against (not refused: the cart-table baseline is reported as it is, and a pattern whose
# multi-body ZMP leaves the polygon briefly may still walk; the simulation's verdict says whether it does). Where an
# engine's pattern is measured to leave it, the robot file bounds that engine there and the plan is refused before
# any pattern (engine.robots.params.EngineEnvelope: HRP-4C's cart-table, max_swing_speed)
SUPPORT_BOUND = "the multi-body ZMP inside the support polygon (margin >= 0 m)"


def support_flags(margin: np.ndarray, t: np.ndarray) -> list[str]:
    """The pattern's flags from the multi-body ZMP's support margin (N,) [m] at times t (N,) [s]: empty when inside.

    One message naming how far outside, when, for how long, and the bound (SUPPORT_BOUND).
    """
    out = margin < 0.0
    if not out.any():
        return []
    k = int(np.argmin(margin))
    ts = float(t[1] - t[0]) if t.size > 1 else 0.0
    return [
        f"multi-body ZMP {-margin[k] * 1e3:.1f} mm outside the support polygon at t = {t[k]:.3f} s "
        f"({int(out.sum())} samples, {out.sum() * ts:.3f} s in all); bound: {SUPPORT_BOUND}"
    ]


def add_wholebody(
    pattern: Pattern,
    timeline: Timeline,
    robot,
    multibody: bool = True,
    yaw_compensation: bool | None = None,
    progress=None,
) -> Pattern:
    """The pattern with ``joints`` (and, when ``multibody``, ``zmp_multibody`` with its metrics and
    the parts ``yaw_moment``, ``yaw_moment_capacity`` [N m] per sample, metrics ``yaw_moment_max`` [N m]
    and ``yaw_moment_ratio_max`` [-], null when some sample's capacity is not positive; ``flags``: a
    message where the multi-body ZMP leaves the support polygon, see :func:`support_flags`).

    Args:
        yaw_compensation: the IK's yaw compensation (:mod:`engine.wholebody.ik`); None: YAW_COMPENSATION.

    Raises:
        IKError: a sample whose targets cannot be reached (names the sample and the footstep).
    """
    comp = YAW_COMPENSATION if yaw_compensation is None else bool(yaw_compensation)
    t0 = time.perf_counter()
    ik = solve_ik(
        robot,
        pattern.com,
        timeline.feet,
        footstep_index=timeline.footstep_index,
        yaw_compensation=comp,
        sampling_period=pattern.sampling_period,
        progress=progress,
    )
    t1 = time.perf_counter()
    metrics = dict(pattern.metrics)
    metrics["ik_residual_max"] = float(ik.residual_max)
    metrics["ik_yaw_compensation"] = comp
    metrics["ik_seconds"] = t1 - t0
    zmp_mb = None
    extras = dict(pattern.extras)
    if multibody:
        # on the IK's model (the legs, and the upper body's yaw: the joints that move), the others locked where
        # ik.q holds them: the full model's ZMP with a third of its bodies (tests/test_wholebody.py)
        solver = build_ik(robot, comp)
        mb = multibody_zmp_of_model(solver.reduced, solver.to_reduced(ik.q), pattern.sampling_period)
        zmp_mb = mb.zmp
        metrics.update(zmp_error_metrics(zmp_mb, pattern.zmp_reference, prefix="multibody_zmp"))
        margin = timeline.support_margin(zmp_mb)
        metrics["multibody_support_margin_min"] = float(margin.min())
        extras["flags"] = support_flags(margin, pattern.t)
        yaw = yaw_moment(robot, mb, timeline.feet)
        metrics["yaw_moment_max"] = float(np.abs(yaw.moment).max())
        # null (not inf: JSON has none) where the soles cannot carry the wrench whatever its yaw moment
        metrics["yaw_moment_ratio_max"] = yaw.ratio_max if math.isfinite(yaw.ratio_max) else None
        extras["yaw_moment"] = yaw.moment.tolist()
        extras["yaw_moment_capacity"] = yaw.capacity.tolist()
        metrics["multibody_seconds"] = time.perf_counter() - t1
    return replace(
        pattern, joints=Joints(tuple(robot.joint_names), ik.q), zmp_multibody=zmp_mb, metrics=metrics, extras=extras
    )
