"""What runs in the worker pool: a walk's pattern, or a robot's identification, as JSON bytes.

Workers are separate processes (``settings.pool = "process"``, spawned) or threads. Each
loads robots itself (cached per process) from a catalog key, so that no pinocchio model is
pickled. Engine errors come back as plain tuples (their classes do not all pickle), and
progress and cancellation of jobs cross the process boundary through a queue and a shared
array set up by :func:`init_worker`. A walk comes with the model version it uses (looked up by
the service in its model store when the request came); an identification writes a new
version into the store's folder it is given.
"""

from __future__ import annotations

import os
import time
import traceback
from pathlib import Path

import numpy as np
import orjson  # the pattern JSON in ~1 ms instead of ~11 ms with json (p50 target of POST /walks)

from engine.errors import CancelledError, EngineError

CANCEL_SLOTS = 256
_progress_queue = None
_cancelled = None  # shared array of cancelled job sequence numbers (ring)
_robots: dict = {}


def init_worker(progress_queue, cancelled, warm: tuple[str, str | None] | None = None) -> None:
    global _progress_queue, _cancelled
    _progress_queue = progress_queue
    _cancelled = cancelled
    if warm is not None:
        try:
            warm_up(*warm)
        except Exception:  # a failing warm-up shows on the first request instead
            pass


def warm_up(robot_key: str = "talos", data_dir: str | None = None) -> int:
    """Import the engine, load the default robot and compute a short walk (gains cached)."""
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk

    robot = _robot(robot_key, data_dir)
    generate(plan_walk(robot.params, 1), robot.params, "cart_table")
    return os.getpid()


def dumps(obj) -> bytes:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)


def _robot(key: str, data_dir: str | None):
    robot = _robots.get((key, data_dir))
    if robot is None:
        from app.robots import load

        robot = load(key, Path(data_dir) if data_dir else None)
        _robots[(key, data_dir)] = robot
    return robot


def is_cancelled(seq: int | None) -> bool:
    if seq is None or _cancelled is None:
        return False
    return seq in _cancelled[:]


def _progress(seq: int | None):
    last = [0.0, -1.0]

    def report(fraction: float, message: str = "") -> None:
        if is_cancelled(seq):
            raise CancelledError("the job was cancelled")
        now = time.monotonic()
        if _progress_queue is not None and seq is not None and (now - last[0] > 0.05 or fraction - last[1] >= 0.01 or fraction >= 1.0):
            last[0], last[1] = now, fraction
            _progress_queue.put((seq, float(fraction), str(message)[:200]))

    return report


def error_tuple(exc: EngineError) -> tuple:
    return ("error", tuple(c.__name__ for c in type(exc).__mro__), exc.message, exc.field, _jsonable(exc.evidence()))


def _jsonable(d: dict) -> dict:
    return orjson.loads(dumps(d))


def _started(seq: int | None) -> None:
    if seq is not None:
        if is_cancelled(seq):
            raise CancelledError("the job was cancelled")
        if _progress_queue is not None:
            _progress_queue.put((seq, 0.0, "started"))


def _walk_failure(exc: Exception) -> tuple | None:
    if isinstance(exc, np.linalg.LinAlgError):
        # the engine's linear algebra fails only for degenerate weights/horizons
        return ("error", ("ParameterError", "EngineError"), f"the engine cannot be computed with these options: {exc}", "options", {"message": str(exc), "field": "options"})
    if isinstance(exc, ImportError):
        return ("error", ("ParameterError", "EngineError"), f"the whole-body part is not available: {exc}", "include", {"message": str(exc), "field": "include"})
    return None


def _guarded(work, failure=lambda exc: None) -> tuple:
    """("ok", work()) | ("error", class names, message, field, evidence) | ("crash", text)."""
    try:
        return ("ok", work())
    except EngineError as exc:
        return error_tuple(exc)
    except Exception as exc:
        known = failure(exc)
        return known if known is not None else ("crash", traceback.format_exc())


def compute_walk(robot_key: str, data_dir: str | None, plan, engine: str, options: dict, include: tuple, seq: int | None = None, model=None) -> tuple:
    """("ok", pattern JSON bytes) | ("error", class names, message, field, evidence) | ("crash", text).

    ``model``: the engine's quadratic system (engine.models.store.StoredModel), None for the cart-table.
    """
    from engine.generate import generate

    def work() -> bytes:
        _started(seq)
        robot = _robot(robot_key, data_dir)
        target = robot if include else robot.params
        pattern = generate(plan, target, engine, options, include=set(include), progress=_progress(seq), model=model)
        return dumps(pattern.to_json())

    return _guarded(work, _walk_failure)


def identify_robot(robot_key: str, data_dir: str | None, model_dir: str, plans: int, seed: int, seq: int | None = None) -> tuple:
    """Identify a robot's quadratic system as a new version of the model store at ``model_dir``: ("ok", fit report JSON bytes) | error | crash.

    Progress goes through the job's queue; a cancelled job stops at the identification's
    next report (one per identification walk, then one per model class fitted).
    """
    def work() -> bytes:
        from engine.errors import ParameterError
        from engine.identification import run
        from engine.models.store import ModelStore

        _started(seq)
        robot = _robot(robot_key, data_dir)
        if getattr(robot, "model", None) is None:
            raise ParameterError(f"robot {robot_key!r} has no multi-body model in this build: its quadratic system cannot be identified", field="robot")
        return dumps(run.identify(robot, n_plans=plans, seed=seed, store=ModelStore(model_dir), progress=_progress(seq)))

    return _guarded(work)
