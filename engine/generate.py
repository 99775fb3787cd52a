"""From a footstep plan to a pattern: timeline, engine, metrics (and later the whole body).

This is the one entry point the CLI and the service call.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from engine.engines import get_engine
from engine.engines.base import ProgressCallback, options_from_dict
from engine.pattern import Pattern, zmp_error_metrics
from engine.planning.footsteps import FootstepPlan, validate_plan
from engine.planning.timeline import Timeline, build_timeline
from engine.errors import ParameterError
from engine.models.store import ModelStore, StoredModel
from engine.robots.params import RobotParameters

INCLUDE = ("joints", "multibody", "simulation")


def robot_parameters(robot) -> RobotParameters:
    """The parameters of a registry Robot, or the RobotParameters given."""
    return robot if isinstance(robot, RobotParameters) else robot.params


def engine_model(
    eng, params: RobotParameters, sampling_period: float, models: ModelStore | None = None
) -> StoredModel | None:
    """The active quadratic system of ``models`` an engine needs (None for the cart-table).

    Without a store, the shipped models only (engine/data): a library user who identified a
    robot passes ``ModelStore(folder)``.
    """
    if not getattr(eng, "needs_model", False):
        return None
    return (models if models is not None else ModelStore(None)).require(params.name, sampling_period, params.com_height)


def _model_for(
    eng, params: RobotParameters, sampling_period: float, model: StoredModel | None, models: ModelStore | None
) -> StoredModel | None:
    if not getattr(eng, "needs_model", False):
        return None
    return model if model is not None else engine_model(eng, params, sampling_period, models)


def make_stepper(
    engine: str,
    params: RobotParameters,
    sampling_period: float,
    options: dict | object | None = None,
    *,
    model: StoredModel | None = None,
    models: ModelStore | None = None,
):
    """The stepper of an on-line engine, with its options and model (``model``, else the active one of ``models``; for engine.streaming)."""
    eng = get_engine(engine)
    if options is None or isinstance(options, dict):
        options = options_from_dict(eng.options_type, options)
    stored = _model_for(eng, params, sampling_period, model, models)
    return eng.stepper(params, sampling_period, options, model=stored.model if stored else None)


def generate(
    plan: FootstepPlan,
    robot,
    engine: str = "cart_table",
    options: dict | object | None = None,
    *,
    include: frozenset[str] | set[str] | tuple = (),
    progress: ProgressCallback | None = None,
    model: StoredModel | None = None,
    models: ModelStore | None = None,
    cache_dir: Path | None = None,
) -> Pattern:
    """The walking pattern of ``plan`` by ``engine``.

    Args:
        plan: the footstep plan (validated here against the robot's limits).
        robot: a registry ``Robot`` (engine.robots.registry), or bare ``RobotParameters``
            when no whole-body part is asked for.
        engine: engine name.
        options: the engine's options, as its options dataclass or a dict of them.
        include: heavy parts to add: "joints" (whole-body IK), "multibody" (the multi-body
            ZMP of that motion; implies the IK) and/or "simulation" (that motion walked in
            MuJoCo, engine.simulation; implies the IK).
        progress: called with (fraction, message) by engines that iterate, by the whole-body IK
            and by the simulation; a cancelled caller's callback raises CancelledError.
        model: the quadratic system (and its version) for an engine that needs one; default
            the active one of ``models`` for the robot, period and CoM height.
        models: the model store (default: the shipped models only).
        cache_dir: the folder of meshes converted for the simulation (engine.simulation.meshes).

    The pattern's ``model`` names the model used (robot, version, class, fit figures).
    """
    include = frozenset(include)
    unknown = include - set(INCLUDE)
    if unknown:
        raise ParameterError(f"unknown include flag(s) {sorted(unknown)}; known: {list(INCLUDE)}", field="include")
    params = robot_parameters(robot)
    if include and isinstance(robot, RobotParameters):
        raise ParameterError("the whole-body part needs a loaded robot model, not bare parameters", field="include")
    eng = get_engine(engine)
    if options is None or isinstance(options, dict):
        options = options_from_dict(eng.options_type, options)
    stored = _model_for(eng, params, plan.sampling_period, model, models)
    t0 = time.perf_counter()
    validate_plan(plan, params)
    timeline = build_timeline(plan, params)
    out = eng.solve(timeline, params, options, progress, model=stored.model if stored else None)
    elapsed = time.perf_counter() - t0
    pattern = assemble(
        timeline, params, engine, out.u, out.x1, out.zmp, out.info, elapsed, stored.info.to_json() if stored else None
    )
    if include:
        from engine.wholebody.pipeline import add_wholebody  # pinocchio only when asked for

        pattern = add_wholebody(pattern, timeline, robot, multibody="multibody" in include, progress=progress)
    if "simulation" in include:
        from engine.simulation.pipeline import add_simulation  # mujoco only when asked for

        pattern = add_simulation(pattern, robot, progress=progress, cache_dir=cache_dir)
    return pattern


def assemble(
    timeline: Timeline,
    robot: RobotParameters,
    engine: str,
    u,
    x1,
    zmp,
    info: dict,
    compute_seconds: float,
    model: dict | None = None,
) -> Pattern:
    """The pattern of an engine's output, with its metrics and the name of the model it used (None: the cart-table alone)."""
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
        model=model,
    )
