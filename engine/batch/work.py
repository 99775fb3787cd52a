"""One batch task computed in a worker: the walk's pattern as a data-set row, or its error.

A :class:`Worker` is built once per worker process (or Ray actor) from the batch's
:class:`BatchContext`: it loads the robot then (engine.robots.registry caches it) and holds
the quadratic systems the parent resolved once for the whole batch, so that a task carries a
plan only and every row of a batch names the same model version. A task that fails (its plan
refused, an engine that diverged, an IK that cannot follow) is a row with its error class,
message and field: the batch goes on.

The row's verdict: with the simulation part, the simulation's (engine.simulation.verdict:
walked, drifted, fell); else ``supported`` when the engine's ZMP (and the multi-body ZMP,
when computed) stays inside the support polygon at every sample (margin >= 0), ``unsupported``
when not; ``failed`` for a row with an error.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from engine.batch.spec import WalkTask, error_of
from engine.models.store import StoredModel

# the metrics given their own columns (the others are in the row's ``metrics`` JSON)
METRIC_COLUMNS = (
    "zmp_error_max",
    "zmp_error_rms",
    "support_margin_min",
    "multibody_zmp_error_max",
    "multibody_zmp_error_rms",
    "multibody_support_margin_min",
    "compute_seconds",
)
# metrics that are timings: not part of what a walk is (two runs of one spec differ only there)
TIMING_METRICS = ("compute_seconds", "ik_seconds", "multibody_seconds", "simulation_seconds")


@dataclass(frozen=True)
class BatchContext:
    """What every worker of a batch needs, sent once per worker (never per task).

    Attributes:
        robot: the robot's name or robot file.
        data_dir: the folder of robot files known by name (None: the project's robots/).
        cache_dir: meshes converted for the simulation (engine.simulation.meshes).
        models: ((sampling period [s], model class or None), the active StoredModel, or the
            (class, message, field) of its absence) for every quadratic engine's key in the batch.
    """

    robot: str
    data_dir: str | None = None
    cache_dir: str | None = None
    models: tuple[tuple[tuple[float, str | None], StoredModel | tuple], ...] = field(default=())

    def worker(self) -> "Worker":
        """The worker of one process (engine.batch.executor.WorkContext)."""
        return Worker(self)

    def failed(self, task: WalkTask, error: tuple) -> dict:
        """The row of a task whose worker died or raised (engine.batch.executor.WorkContext)."""
        return failed_row(task, self.robot, error)

    def model_for(self, sampling_period: float, model_class: str | None):
        for key, m in self.models:
            if key == (sampling_period, model_class):
                return m
        return None


class Worker:
    """Computes the tasks of one batch; built once per process (the robot loaded here)."""

    def __init__(self, ctx: BatchContext) -> None:
        from engine.robots.registry import load_robot

        self.ctx = ctx
        self.robot = load_robot(ctx.robot, data_dir=Path(ctx.data_dir) if ctx.data_dir else None)

    def run(self, task: WalkTask) -> dict:
        """The row of ``task`` (engine.batch.dataset.SCHEMA), never an exception for the walk's failure."""
        from engine.engines import get_engine
        from engine.generate import generate

        row = _base_row(task, self.robot.params.name)
        if task.error is not None or task.plan is None:
            return _failed(row, task.error or ("PlanError", "no plan", None))
        plan = task.plan
        t0 = time.perf_counter()
        try:
            model = None
            if get_engine(task.engine).needs_model:
                model = self.ctx.model_for(plan.sampling_period, task.model_class)
                if isinstance(model, tuple):
                    return _failed(row, model)
            pattern = generate(
                plan,
                self.robot if task.include else self.robot.params,
                task.engine,
                task.options,
                include=task.include,
                model=model,
                cache_dir=Path(self.ctx.cache_dir) if self.ctx.cache_dir else None,
            )
        except Exception as exc:  # any failure of one walk is its row, never the end of the batch
            row["compute_seconds"] = time.perf_counter() - t0
            return _failed(row, error_of(exc))
        return _pattern_row(row, pattern)


def _base_row(task: WalkTask, robot: str) -> dict:
    plan = task.plan
    return {
        "row": task.row,
        "walk": task.walk,
        "engine": task.engine,
        "family": task.family,
        "robot": robot,
        "plan": json.dumps(plan.to_dict()) if plan is not None else None,
        "sampling_period": plan.sampling_period if plan is not None else None,
        "include": list(task.include),
        "options": json.dumps(task.options, sort_keys=True),
    }


def failed_row(task: WalkTask, robot: str, error: tuple) -> dict:
    """The row of a task that failed outside a worker's walk (its worker died): ``error`` = (class, message, field)."""
    return _failed(_base_row(task, robot), error)


def _failed(row: dict, error: tuple) -> dict:
    row["verdict"] = "failed"
    row["error_type"], row["error"], row["error_field"] = error
    return row


def _pattern_row(row: dict, pattern) -> dict:
    m = pattern.metrics
    row.update({k: (float(m[k]) if m.get(k) is not None else None) for k in METRIC_COLUMNS})
    row["metrics"] = json.dumps({k: _plain(v) for k, v in m.items()}, sort_keys=True)
    row["n_samples"] = pattern.n_samples
    row["model_version"] = pattern.model["version"] if pattern.model else None
    row["model_class"] = pattern.model_class
    row["t"] = pattern.t
    row["com"] = pattern.com
    row["zmp_reference"] = pattern.zmp_reference
    row["zmp"] = pattern.zmp
    row["jerk"] = pattern.jerk
    row["zmp_multibody"] = pattern.zmp_multibody
    row["joint_q"] = pattern.joints.q if pattern.joints is not None else None
    sim = pattern.extras.get("simulation")
    row["simulation"] = json.dumps(sim) if sim is not None else None
    if sim is not None:
        row["verdict"] = sim["verdict"]
    else:
        margins = [m["support_margin_min"], m.get("multibody_support_margin_min", 0.0)]
        row["verdict"] = "supported" if min(margins) >= 0.0 else "unsupported"
    return row


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None
    return v
