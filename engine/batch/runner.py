"""A batch run: the spec's tasks not yet in the data set, computed on an executor, each row on disk as it comes.

Resume: the rows already in the folder (engine.batch.dataset.BatchDataset.recover: compacted
or staged, whatever stopped the previous run) are not computed again; the others are, and the
run ends with every row of the spec exactly once. The quadratic systems are pinned by the
manifest: the first run resolves the active model of every (sampling period, class) a
quadratic engine of the batch needs and writes its version there, and a resumed run loads
those same versions (engine.models.store.ModelStore.get), so that a promotion between two runs
never mixes two models in one data set.

Cancellation: ``progress`` may raise (engine.errors.CancelledError): the executor stops (no task
left queued), the rows already back are compacted and kept, and the error goes on.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from engine.batch.dataset import PART_ROWS, BatchDataset, Manifest, open_dataset
from engine.batch.executor import Executor, LocalExecutor
from engine.batch.spec import BatchSpec, WalkTask, error_of, tasks
from engine.batch.work import BatchContext
from engine.engines import get_engine
from engine.errors import EngineError, ModelError
from engine.models.store import ModelStore

BatchProgress = Callable[[int, int], None]  # (rows done, rows of the batch)


@dataclass(frozen=True)
class BatchSummary:
    """What a run did and what the data set holds.

    Attributes:
        out: the data set folder.
        rows: rows of the batch.
        done: rows in the data set.
        computed: rows computed by this run.
        resumed: rows found in the folder when it started.
        failed: rows with an error (in the data set).
        by_engine: rows per engine; by_verdict: rows per verdict.
        files: the part files (engine.batch.dataset.BatchDataset.files).
        seconds: this run's wall time [s].
        executor: the executor's name; workers: its processes.
    """

    out: str
    rows: int
    done: int
    computed: int
    resumed: int
    failed: int
    by_engine: dict
    by_verdict: dict
    files: list
    seconds: float
    executor: str
    workers: int

    @property
    def walks_per_second(self) -> float:
        return self.computed / self.seconds if self.seconds > 0 else 0.0

    def to_json(self) -> dict:
        return {**self.__dict__, "walks_per_second": self.walks_per_second}


def _models(spec_tasks: list[WalkTask], params, store: ModelStore, pinned: dict | None) -> dict:
    """{(Ts, class): StoredModel or error tuple} for the quadratic tasks (pinned versions when resuming)."""
    out: dict = {}
    for t in spec_tasks:
        if t.plan is None or not get_engine(t.engine).needs_model:
            continue
        key = (t.plan.sampling_period, t.model_class)
        if key in out:
            continue
        name = model_key(*key)
        try:
            if pinned is not None and name in pinned:
                out[key] = _pinned(store, params, key, pinned[name])
            else:
                out[key] = store.require(params.name, key[0], params.com_height, key[1])
        except EngineError as exc:
            out[key] = error_of(exc)
    return out


def _pinned(store: ModelStore, params, key: tuple, version: dict):
    """The model version the data set was started with (or the error its rows carry)."""
    if "error" in version:
        return tuple(version["error"])
    try:
        active = store.require(params.name, key[0], params.com_height, key[1])
        if (active.info.version, active.info.model_class) == (version["version"], version["model_class"]):
            return active
    except EngineError:
        pass
    m = store.get(params.name, version["version"])
    if m.info.model_class != version["model_class"]:
        raise ModelError(
            f"the data set was started with model {version['version']} ({version['model_class']}), which this model"
            " store does not hold: resume it with the model folder it was started with"
        )
    return m


def model_key(sampling_period: float, model_class: str | None) -> str:
    return f"{sampling_period:g}/{model_class or 'best'}"


def run_batch(
    spec: BatchSpec,
    out: str | Path,
    executor: Executor | None = None,
    *,
    models: ModelStore | None = None,
    data_dir: str | Path | None = None,
    cache_dir: str | Path | None = None,
    progress: BatchProgress | None = None,
    part_rows: int = PART_ROWS,
) -> BatchSummary:
    """Compute the rows of ``spec`` missing from the data set ``out`` (module docstring).

    Args:
        executor: where the walks run (default: LocalExecutor on this machine's cores).
        models: the model store of the quadratic engines (default: the shipped models only).
        data_dir: robot files known by name (None: the project's robots/).
        cache_dir: meshes converted for the simulation.
        progress: called with (rows done, rows) once at the start and after each row.
        part_rows: rows of one part file.

    Raises:
        ParameterError: ``out`` holds the data set of another spec.
        EngineError: the robot cannot be loaded; or what ``progress`` raised.
    """
    from engine.robots.registry import load_robot

    t0 = time.perf_counter()
    executor = executor if executor is not None else LocalExecutor()
    robot = load_robot(spec.robot, data_dir=Path(data_dir) if data_dir else None)
    store = models if models is not None else ModelStore(None)
    todo_all = tasks(spec, robot.params)
    data = BatchDataset(out, part_rows)
    old = data.manifest()
    resolved = _models(todo_all, robot.params, store, old.get("models") if old else None)
    pinned = {
        model_key(*k): ({"error": list(m)} if isinstance(m, tuple) else m.info.to_json()) for k, m in resolved.items()
    }
    names = list(robot.joint_names)
    data.start(Manifest(spec.digest(), spec.size, spec.source, robot.params.name, pinned, names, time.time()))
    done = data.recover()
    resumed = len(done)
    todo = [t for t in todo_all if t.row not in done]
    ctx = BatchContext(
        spec.robot,
        str(data_dir) if data_dir else None,
        str(cache_dir) if cache_dir else None,
        tuple(resolved.items()),
    )
    if progress is not None:
        progress(resumed, spec.size)
    computed = 0
    rows = executor.run(ctx, todo)
    try:
        for row in rows:
            data.stage(row)
            computed += 1
            if progress is not None:
                progress(resumed + computed, spec.size)
    finally:
        close = getattr(rows, "close", None)
        if close is not None:
            close()  # the executor's pool shut down, no task left queued
        data.compact()
    return summarize(data, spec.size, computed, resumed, time.perf_counter() - t0, executor)


def summarize(data: BatchDataset, rows: int, computed: int, resumed: int, seconds: float, executor) -> BatchSummary:
    table = open_dataset(data.root).to_table(columns=["engine", "verdict"]) if data.files() else None
    engines = Counter(table.column("engine").to_pylist()) if table is not None else Counter()
    verdicts = Counter(table.column("verdict").to_pylist()) if table is not None else Counter()
    return BatchSummary(
        str(data.root),
        rows,
        data.done(),
        computed,
        resumed,
        verdicts.get("failed", 0),
        dict(sorted(engines.items())),
        dict(sorted(verdicts.items())),
        data.files(),
        seconds,
        executor.name,
        executor.workers,
    )
