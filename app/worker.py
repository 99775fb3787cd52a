"""What runs in the worker pool: a walk's pattern, or a robot's identification, as JSON bytes.

Workers are separate processes (``settings.pool = "process"``, spawned) or threads. Each
loads robots itself from a catalog key, through the registry (engine.robots.registry, the
one robot cache of a process), so that no pinocchio model is pickled. The folders a task
needs come with it (:class:`Paths`, from the service's settings), never from the environment.
An engine error comes back as itself (every EngineError pickles with its evidence), in the
answer ``("error", exc)``, and progress and cancellation of jobs cross the process boundary through a queue and a shared
array, the pool's :class:`Channel` (a worker process's set up by :func:`init_worker`, a thread pool's handed to each task). A walk comes with the model version it uses (looked up by
the service in its model store when the request came); an identification writes a new
version into the store's folder it is given.
"""

from __future__ import annotations

import os
import pickle
import threading
import time
import traceback
from pathlib import Path
from typing import NamedTuple

import numpy as np
import orjson  # the pattern JSON in ~1 ms instead of ~11 ms with json (p50 target of POST /walks)

from app.failures import MemoryLimitError
from engine.errors import CancelledError, EngineError, ParameterError

CANCEL_SLOTS = 256
READY = "ready"  # first item of the message a worker puts on the progress queue once warm
PART = "part"  # first item of (PART, seq, JSON bytes): a walk's pattern before its whole body is added
# first item of (END, token): the task ``token`` put its last report; it follows them on the same queue
# (FIFO per producer), so the pool answers a task with a listener only once it has seen it (app.pool)
END = "end"


class Channel(NamedTuple):
    """What a task shares with the pool that runs it.

    A worker process has one, set by :func:`init_worker` (the process belongs to one pool); a
    thread pool's workers are threads of the server, possibly of several pools (tests, the
    viewer's), so a thread pool hands its channel to every task (:func:`run_task`).

    Attributes:
        progress: the queue of (seq, fraction, message) reports (and the READY messages).
        cancelled: the shared array of cancelled task tokens (a ring of CANCEL_SLOTS).
        memory_limit: [bytes] the worker's address-space limit named by a 507, or None.
    """

    progress: object
    cancelled: object
    memory_limit: int | None = None


_process_channel: Channel | None = None  # a worker process's, from init_worker
_task = threading.local()  # the token and channel of the task this thread runs


class Paths(NamedTuple):
    """The folders of the service's settings a task needs (plain strings: they are pickled to the workers).

    Attributes:
        data_dir: robot files known by name (None: the project's robots/).
        cache_dir: meshes converted for MuJoCo (settings.mesh_cache()).
        model_dir: the model store's folder, where an identification writes (settings.model_folder()).
    """

    data_dir: str | None = None
    cache_dir: str | None = None
    model_dir: str | None = None

    @classmethod
    def of(cls, settings) -> Paths:
        """The paths of an ``app.settings.Settings``."""
        return cls(
            str(settings.data_dir) if settings.data_dir else None,
            str(settings.mesh_cache()),
            str(settings.model_folder()),
        )


def init_worker(
    progress_queue,
    cancelled,
    warm: tuple[str, str | None] | None = None,
    memory_limit: int | None = None,
    nice: int = 0,
) -> None:
    """Set up a worker: the shared queue and cancel array, its memory limit and priority, a warm-up walk.

    Args:
        memory_limit: [bytes] address-space limit of this process (RLIMIT_AS; None: none). An
            allocation beyond it raises MemoryError in the task, answered 507 naming the limit,
            instead of the machine swapping or the kernel's OOM killer choosing a victim.
        nice: niceness added to this process (a worker process only: a thread pool's workers
            are the server's threads, whose priority is the event loop's).
    """
    global _process_channel
    from app.blas import one_thread

    one_thread()  # a spawned worker may come from a process that did not set it (create_app under uvicorn)
    _process_channel = Channel(progress_queue, cancelled, memory_limit)
    if memory_limit is not None:
        import resource

        resource.setrlimit(resource.RLIMIT_AS, (memory_limit, memory_limit))
    if nice:
        os.nice(nice)
    if warm is not None:
        try:
            warm_up(*warm)
        except Exception:  # a failing warm-up shows on the first request instead
            pass
    if progress_queue is not None:
        progress_queue.put((READY, os.getpid(), ""))


def run_task(token: int, fn, args: tuple, channel: Channel | None = None, end: bool = False):
    """``fn(*args)`` as the pool's task ``token``: its progress reports raise CancelledError once
    the token is cancelled (the pool terminates the worker if it does not stop soon enough).

    ``channel``: the pool's (a thread pool's); None in a worker process, whose own is used.
    ``end``: put (END, token) on the progress queue after the task's last report, however it ends:
    its answer travels another way (pebble's channel, a thread's future) that may overtake the
    reports, and the pool holds it until this marker has come through the queue after them.
    """
    ch = channel if channel is not None else _process_channel
    _task.token, _task.channel = token, ch
    try:
        if is_cancelled(token):  # cancelled while queued
            return cancelled_tuple()
        return fn(*args)
    except MemoryError:  # beyond the worker's limit outside the guarded work (e.g. unpickling)
        return memory_tuple()
    finally:
        _task.token = _task.channel = None
        if end and ch is not None and ch.progress is not None:
            try:
                ch.progress.put((END, token))
            except Exception:  # the pool answers without it after its end_grace
                pass


def _channel() -> Channel | None:
    """The channel of the task this thread runs (None outside a pool: a direct call)."""
    return getattr(_task, "channel", None)


def cancelled_tuple(message: str = "the job was cancelled") -> tuple:
    return ("error", CancelledError(message))


def warm_up(robot_key: str = "talos", paths: Paths = Paths(), whole_body: bool = True) -> int:
    """Import the engine, load the default robot and compute a short walk (gains cached).

    ``whole_body``: also import the whole-body part (IK, multi-body ZMP, yaw moment) and build the robot's IK solver
    as a walk with the whole body uses it (its model reduced to the legs: engine.wholebody.ik.build_ik, cached per
    robot), so that a worker's first whole-body walk does not pay for them (about 40 ms: docs/results.md, web).
    Built, not run: a thread pool's workers are the server's threads, warmed at every start of an app.
    """
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk

    robot = _robot(robot_key, paths)
    generate(plan_walk(robot.params, 1), robot.params, "cart_table")
    if whole_body:
        from engine.wholebody.ik import build_ik
        from engine.wholebody.pipeline import YAW_COMPENSATION

        build_ik(robot, YAW_COMPENSATION)
    return os.getpid()


def dumps(obj) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


def _robot(key: str, paths: Paths):
    from engine.robots.registry import load_robot  # cached there, once per process

    return load_robot(key, data_dir=Path(paths.data_dir) if paths.data_dir else None)


def is_cancelled(token: int | None) -> bool:
    ch = _channel()
    if token is None or ch is None or ch.cancelled is None:
        return False
    return token in ch.cancelled[:]


def _stopping(seq: int | None) -> bool:
    """Whether the running task (its pool token, or the job ``seq`` it computes) was cancelled."""
    return is_cancelled(getattr(_task, "token", None)) or is_cancelled(seq)


def _progress(seq: int | None):
    last = [0.0, -1.0]
    ch = _channel()
    queue = ch.progress if ch is not None else None

    def report(fraction: float, message: str = "") -> None:
        if _stopping(seq):
            raise CancelledError("the job was cancelled")
        now = time.monotonic()
        if (
            queue is not None
            and seq is not None
            and (now - last[0] > 0.05 or fraction - last[1] >= 0.01 or fraction >= 1.0)
        ):
            last[0], last[1] = now, fraction
            queue.put((seq, float(fraction), str(message)[:200]))

    return report


def _send_pattern(seq: int | None):
    """The callback that sends a walk's engine pattern ahead of its whole body (None: no job to send it to)."""
    ch = _channel()
    if seq is None or ch is None or ch.progress is None:
        return None

    def send(pattern) -> None:
        if _stopping(seq):
            raise CancelledError("the job was cancelled")
        ch.progress.put((PART, seq, dumps(pattern.to_json())))

    return send


def _started(seq: int | None) -> None:
    if _stopping(seq):
        raise CancelledError("the job was cancelled")
    ch = _channel()
    if seq is not None and ch is not None and ch.progress is not None:
        ch.progress.put((seq, 0.0, "started"))


def _walk_failure(exc: Exception) -> tuple | None:
    if isinstance(exc, np.linalg.LinAlgError):
        # the engine's linear algebra fails only for degenerate weights/horizons
        return ("error", ParameterError(f"the engine cannot be computed with these options: {exc}", field="options"))
    return None


def _guarded(work, failure=lambda exc: None) -> tuple:
    """("ok", work()) | ("error", the EngineError) | ("crash", text)."""
    try:
        return ("ok", work())
    except EngineError as exc:
        try:  # it crosses the process boundary pickled: one whose evidence does not pickle is a bug here
            pickle.dumps(exc)
        except Exception:
            return ("crash", traceback.format_exc())
        return ("error", exc.with_traceback(None))  # the traceback stays here (it does not pickle)
    except MemoryError:
        return memory_tuple()
    except Exception as exc:
        known = failure(exc)
        return known if known is not None else ("crash", traceback.format_exc())


def memory_tuple() -> tuple:
    ch = _channel() or _process_channel
    return ("error", MemoryLimitError(ch.memory_limit if ch is not None else None))


def compute_walk(
    robot_key: str,
    paths: Paths,
    plan,
    engine: str,
    options: dict,
    include: tuple,
    model=None,
    seq: int | None = None,
) -> tuple:
    """("ok", pattern JSON bytes) | ("error", the EngineError) | ("crash", text).

    ``plan``: the FootstepPlan, or the app.plans.PlanSpec it is built from here (its PlanError is the answer);
    ``model``: the engine's quadratic system (engine.models.store.StoredModel), None for the cart-table;
    ``seq``: the job's sequence number, last (the pool's token).
    """
    from app.plans import PlanSpec
    from engine.generate import generate

    def work() -> bytes:
        _started(seq)
        robot = _robot(robot_key, paths)
        walk = plan.build(robot.params, engine) if isinstance(plan, PlanSpec) else plan
        target = robot if include else robot.params
        pattern = generate(
            walk,
            target,
            engine,
            options,
            include=set(include),
            progress=_progress(seq),
            model=model,
            cache_dir=Path(paths.cache_dir) if paths.cache_dir else None,
            on_pattern=_send_pattern(seq),
        )
        return dumps(pattern.to_json())

    return _guarded(work, _walk_failure)


def identify_robot(
    robot_key: str, paths: Paths, plans: int, seed: int, seq: int | None = None, ray_address: str | None = None
) -> tuple:
    """Identify a robot's quadratic system as a new version of the model store at ``paths.model_dir``: ("ok", fit report JSON bytes) | error | crash.

    The data walks run on the Ray cluster of ``ray_address`` (settings.ray_address, as batches)
    when one is set, else on this worker's own processes (engine.batch.executor.LocalExecutor).

    Progress goes through the job's queue; a cancelled job stops at the identification's
    next report (one per identification walk, then one per model class fitted).
    """

    def work() -> bytes:
        from engine.identification import run
        from engine.models.store import ModelStore

        _started(seq)
        robot = _robot(robot_key, paths)  # a registry Robot: its multi-body model is always there
        store = ModelStore(paths.model_dir)
        executor = None
        if ray_address:
            from engine.batch.command import make_executor

            executor = make_executor(ray_address, None)
        try:
            report = run.identify(
                robot, n_plans=plans, seed=seed, store=store, progress=_progress(seq), executor=executor
            )
        finally:
            if executor is not None:
                executor.close()
        return dumps(report)

    return _guarded(work)
