"""From a footstep plan to a pattern: timeline, engine, metrics (and later the whole body).

This is the one entry point the CLI and the service call.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Callable

import numpy as np

from engine.engines import get_engine
from engine.engines.base import Engine, EngineOptions, ProgressCallback, Stepper
from engine.pattern import Pattern, zmp_error_metrics
from engine.planning.footsteps import FootstepPlan, validate_plan
from engine.planning.timeline import Timeline, build_timeline
from engine.errors import ConvergenceError, DivergenceError, ParameterError
from engine.engines.divergence import check_output, describe_model, renamed
from engine.models.store import ModelStore, StoredModel, check_model_class
from engine.robots.params import RobotParameters

INCLUDE = ("joints", "multibody", "simulation")


def robot_parameters(robot) -> RobotParameters:
    """The parameters of a registry Robot, or the RobotParameters given."""
    return robot if isinstance(robot, RobotParameters) else robot.params


def engine_model(
    eng: Engine,
    params: RobotParameters,
    sampling_period: float,
    models: ModelStore | None = None,
    model_class: str | None = None,
) -> StoredModel | None:
    """The active quadratic system of ``models`` an engine needs (None for the cart-table).

    Without a store, the shipped models only (engine/data): a library user who identified a
    robot passes ``ModelStore(folder)``. ``model_class`` (engine.models.store.MODEL_CLASSES)
    None: the class with the best held-out fit.
    """
    check_model_class(model_class)
    if not eng.needs_model:
        return None
    store = models if models is not None else ModelStore(None)
    return store.require(params.name, sampling_period, params.com_height, model_class)


def _model_for(
    eng: Engine,
    params: RobotParameters,
    sampling_period: float,
    model: StoredModel | None,
    models: ModelStore | None,
    model_class: str | None = None,
) -> StoredModel | None:
    if model is not None and model_class is not None and model.info.model_class != model_class:
        raise ParameterError(
            f"the model given is of class {model.info.model_class!r}, not {model_class!r}", field="model_class"
        )
    if not eng.needs_model:
        return None
    return model if model is not None else engine_model(eng, params, sampling_period, models, model_class)


def make_stepper(
    engine: str,
    params: RobotParameters,
    sampling_period: float,
    options: dict | EngineOptions | None = None,
    *,
    model: StoredModel | None = None,
    models: ModelStore | None = None,
    model_class: str | None = None,
) -> Stepper:
    """The stepper of an on-line engine, with its options and model (``model``, else the active one of ``models``
    of ``model_class``; for engine.streaming)."""
    eng = get_engine(engine)
    options = eng.make_options(options)
    stored = _model_for(eng, params, sampling_period, model, models, model_class)
    return eng.stepper(params, sampling_period, options, model=stored.model if stored else None)


def generate(
    plan: FootstepPlan,
    robot,
    engine: str = "cart_table",
    options: dict | EngineOptions | None = None,
    *,
    include: frozenset[str] | set[str] | tuple = (),
    progress: ProgressCallback | None = None,
    model: StoredModel | None = None,
    models: ModelStore | None = None,
    model_class: str | None = None,
    cache_dir: Path | None = None,
    on_pattern: Callable[[Pattern], None] | None = None,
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
        model_class: the class of the model (engine.models.store.MODEL_CLASSES: ``paper``,
            ``paper_walk_frame``, ``feet_input``); None: the best by held-out fit.
        cache_dir: the folder of meshes converted for the simulation (engine.simulation.meshes).
        on_pattern: with ``include``, called with the engine's pattern (CoM, ZMP, metrics) before the
            whole body is added, so that a caller can show it while the IK runs (the workspace's plots).

    The pattern's ``model`` names the model used (robot, version, class, fit figures).

    Raises:
        DivergenceError: the engine's model ZMP left engine.engines.divergence.ZMP_BOUND
            (or its state is not finite): no pattern.
    """
    include = frozenset(include)
    unknown = include - set(INCLUDE)
    if unknown:
        raise ParameterError(f"unknown include flag(s) {sorted(unknown)}; known: {list(INCLUDE)}", field="include")
    params = robot_parameters(robot)
    if include and isinstance(robot, RobotParameters):
        raise ParameterError("the whole-body part needs a loaded robot model, not bare parameters", field="include")
    eng = get_engine(engine)
    options = eng.make_options(options)  # before the model: an unknown option is the first error
    stored = _model_for(eng, params, plan.sampling_period, model, models, model_class)
    t0 = time.perf_counter()
    validate_plan(plan, params, engine)  # the engine's own envelope too (a robot file's [envelope.<engine>])
    timeline = build_timeline(plan, params)
    what = describe_model(stored.model if stored else None, stored.info.to_json() if stored else None)
    try:
        out = eng.solve(timeline, params, options, progress, model=stored.model if stored else None)
    except DivergenceError as exc:
        raise renamed(exc, what) from None
    except (np.linalg.LinAlgError, FloatingPointError) as exc:
        raise _numerical_failure(engine, what, exc) from None
    except ValueError as exc:  # SciPy's check of finite arrays: a state that overflowed inside the engine
        if "inf" not in str(exc).lower() and "nan" not in str(exc).lower():
            raise
        raise _numerical_failure(engine, what, exc) from None
    elapsed = time.perf_counter() - t0
    check_output(engine, out.u, out.x1, out.zmp, timeline.zmp_reference, what)
    pattern = assemble(
        timeline, params, engine, out.u, out.x1, out.zmp, out.info, elapsed, stored.info.to_json() if stored else None
    )
    if include and on_pattern is not None:
        on_pattern(pattern)
    if include:
        from engine.wholebody.pipeline import add_wholebody  # pinocchio only when asked for

        pattern = add_wholebody(pattern, timeline, robot, multibody="multibody" in include, progress=progress)
    if "simulation" in include:
        from engine.simulation.pipeline import add_simulation  # mujoco only when asked for

        pattern = add_simulation(pattern, robot, progress=progress, cache_dir=cache_dir)
    return pattern


def _numerical_failure(engine: str, model: str, exc: Exception) -> ConvergenceError:
    """The engine's error for a raw numerical failure inside an engine (never sent on as such)."""
    return ConvergenceError(
        f"engine {engine} failed numerically with the quadratic system {model}: {type(exc).__name__}: {exc}"
        " (its state diverged, or the model is ill-conditioned); no pattern is returned",
        residual=float("nan"),
    )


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
