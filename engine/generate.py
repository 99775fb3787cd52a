"""From a footstep plan to a pattern: timeline, engine, metrics (and later the whole body).

This is the one entry point the CLI and the service call.
"""

from __future__ import annotations

import time

import numpy as np

from engine.engines import get_engine
from engine.engines.base import ProgressCallback, options_from_dict
from engine.pattern import Pattern, zmp_error_metrics
from engine.planning.footsteps import FootstepPlan, validate_plan
from engine.planning.timeline import Timeline, build_timeline
from engine.robots.params import RobotParameters


def generate(
    plan: FootstepPlan,
    robot: RobotParameters,
    engine: str = "cart_table",
    options: dict | object | None = None,
    progress: ProgressCallback | None = None,
) -> Pattern:
    """The walking pattern of ``plan`` by ``engine``.

    Args:
        plan: the footstep plan (validated here against the robot's limits).
        robot: the robot's parameters.
        engine: engine name.
        options: the engine's options, as its options dataclass or a dict of them.
        progress: called with (fraction, message) by engines that iterate.
    """
    eng = get_engine(engine)
    if options is None or isinstance(options, dict):
        options = options_from_dict(eng.options_type, options)
    t0 = time.perf_counter()
    validate_plan(plan, robot)
    timeline = build_timeline(plan, robot)
    out = eng.solve(timeline, robot, options, progress)
    elapsed = time.perf_counter() - t0
    return assemble(timeline, robot, engine, out.u, out.x1, out.zmp, out.info, elapsed)


def assemble(timeline: Timeline, robot: RobotParameters, engine: str, u, x1, zmp, info: dict, compute_seconds: float) -> Pattern:
    """The pattern of an engine's output, with its metrics."""
    n = timeline.n_samples
    com = np.column_stack([x1[:, 0], x1[:, 3], np.full(n, robot.com_height)])
    metrics = zmp_error_metrics(zmp, timeline.zmp_reference)
    metrics["support_margin_min"] = float(timeline.support_margin(zmp).min())
    metrics["compute_seconds"] = compute_seconds
    metrics.update(info)
    return Pattern(
        robot=robot.name,
        engine=engine,
        sampling_period=timeline.plan.sampling_period,
        t=timeline.t,
        com=com,
        zmp_reference=timeline.zmp_reference,
        zmp=zmp,
        footsteps=timeline.plan.footsteps,
        footstep_timing=timeline.footstep_timing,
        support_polygons=timeline.polygons,
        metrics=metrics,
        jerk=u,
    )
