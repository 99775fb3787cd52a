"""The whole-body part of a pattern: IK along the CoM and the feet, then the multi-body ZMP.

The CoM targets are the engine's (x, y) at the robot's nominal height zc, and the feet
follow the timeline's sole trajectories; the multi-body ZMP of the joint motion that the
IK produces is the ground truth every figure of merit is measured on.
"""

from __future__ import annotations

import time
from dataclasses import replace


from engine.pattern import Joints, Pattern, zmp_error_metrics
from engine.planning.timeline import Timeline
from engine.wholebody.ik import solve_ik
from engine.wholebody.zmp import multibody_zmp


def add_wholebody(pattern: Pattern, timeline: Timeline, robot, multibody: bool = True, progress=None) -> Pattern:
    """The pattern with ``joints`` (and ``zmp_multibody`` with its metrics when ``multibody``).

    Raises:
        IKError: a sample whose targets cannot be reached (names the sample and the footstep).
    """
    t0 = time.perf_counter()
    ik = solve_ik(robot, pattern.com, timeline.feet, footstep_index=timeline.footstep_index, progress=progress)
    t1 = time.perf_counter()
    metrics = dict(pattern.metrics)
    metrics["ik_residual_max"] = float(ik.residual_max)
    metrics["ik_seconds"] = t1 - t0
    zmp_mb = None
    if multibody:
        mb = multibody_zmp(robot, ik.q, pattern.sampling_period)
        zmp_mb = mb.zmp
        metrics.update(zmp_error_metrics(zmp_mb, pattern.zmp_reference, prefix="multibody_zmp"))
        metrics["multibody_support_margin_min"] = float(timeline.support_margin(zmp_mb).min())
        metrics["multibody_seconds"] = time.perf_counter() - t1
    return replace(pattern, joints=Joints(tuple(robot.joint_names), ik.q), zmp_multibody=zmp_mb, metrics=metrics)
