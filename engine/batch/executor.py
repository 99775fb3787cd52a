"""The executor interface of batches, and its local implementation: a process pool on this machine's cores.

An executor takes a context (:class:`WorkContext`: a batch's :class:`~engine.batch.work.BatchContext`,
or the identification's :class:`~engine.identification.dataset.WalkContext`), sent once to each
worker, which builds its worker from it (the robot, and a batch's models, loaded once), and the
tasks (plans), and yields the results as they come back, in any order. At
most ``2 * workers`` tasks are in flight, so that a 10,000-walk batch holds a few rows in
memory, and a caller that stops iterating (cancelled) leaves no work queued. The
implementations: :class:`LocalExecutor` (here) and :class:`~engine.batch.ray_executor.RayExecutor`.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from collections import deque
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Iterable, Iterator, Protocol

from engine.identification.parallel import _die_with_parent, default_workers


class TaskWorker(Protocol):
    def run(self, task: Any) -> Any: ...


class WorkContext(Protocol):
    """What every worker of one run needs (picklable for Ray), and how a task that lost its worker ends."""

    def worker(self) -> TaskWorker:
        """The worker of one process (built once per process or Ray actor)."""
        ...

    def failed(self, task: Any, error: tuple) -> Any:
        """The result of ``task`` when its worker died or raised: ``error`` = (class, message, field)."""
        ...


_WORKER: TaskWorker | None = None  # the worker of a pool process, built by its initializer


class Executor(Protocol):
    """Computes a run's tasks on some processes."""

    name: str
    workers: int  # processes computing at once

    def run(self, ctx: Any, tasks: Iterable[Any]) -> Iterator[Any]:
        """The result of every task (ctx.worker().run(task); ctx.failed for a task that lost its worker), as each finishes."""
        ...

    def close(self) -> None:
        """Release what the executor holds (its processes, its cluster connection)."""
        ...


def _init(ctx: WorkContext, parent: int) -> None:
    global _WORKER
    _die_with_parent(parent)  # a killed batch leaves no worker computing behind it
    _WORKER = ctx.worker()


def _run(task: Any) -> Any:
    assert _WORKER is not None, "a pool process runs tasks after its initializer"
    return _WORKER.run(task)


class LocalExecutor:
    """A process pool of this machine (concurrent.futures, forked: the parent's loaded robot and
    imports are inherited); one worker computes in this process.

    A worker process that dies (killed, out of memory, a crash in a native library) breaks a
    concurrent.futures pool and fails every task in flight: the pool is started again and those
    tasks are computed again one at a time, so that the one that kills its worker is known; that
    one ends as ``ctx.failed(task, DIED)`` (a batch's row with a ``WorkerDied`` error), and the run goes on.

    Args:
        workers: processes (None: the cores this process may use, engine.identification.parallel.default_workers).
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, default_workers() if workers is None else int(workers))

    def _pool(self, ctx: WorkContext) -> cf.ProcessPoolExecutor:
        return cf.ProcessPoolExecutor(
            self.workers, mp_context=mp.get_context("fork"), initializer=_init, initargs=(ctx, os.getpid())
        )

    def run(self, ctx: WorkContext, tasks: Iterable[Any]) -> Iterator[Any]:
        if self.workers == 1:
            worker = ctx.worker()
            for t in tasks:
                yield worker.run(t)
            return
        pool = self._pool(ctx)
        todo = iter(tasks)
        suspects: deque[Any] = deque()  # in flight when a worker died: computed again one at a time
        running: dict[cf.Future, Any] = {}
        unsent: deque[Any] = deque()  # refused by a pool that had just broken
        order: dict[int, int] = {}  # id(task) -> its place in the run: suspects are computed again in that order
        try:
            while True:
                window = 1 if suspects else 2 * self.workers
                while len(running) < window:
                    suspect = bool(suspects)
                    nxt = suspects.popleft() if suspect else (unsent.popleft() if unsent else next(todo, None))
                    if nxt is None:
                        break
                    order.setdefault(id(nxt), len(order))
                    try:
                        running[pool.submit(_run, nxt)] = nxt
                    except BrokenProcessPool:  # a worker died since the last wait: its futures say which
                        (suspects if suspect else unsent).appendleft(nxt)  # not sent: sent again first
                        if running:
                            break
                        pool.shutdown(wait=True, cancel_futures=True)  # nothing in flight: only a new pool
                        pool = self._pool(ctx)
                if not running:
                    return
                finished, _ = cf.wait(list(running), return_when=cf.FIRST_COMPLETED)
                broken = []
                for f in finished:
                    t = running.pop(f)
                    try:
                        row = f.result()
                    except BrokenProcessPool:
                        broken.append(t)
                        continue
                    yield row
                if broken:
                    alone = len(running) + len(broken) == 1 and window == 1
                    broken += list(running.values())  # every task in flight failed with the pool
                    running.clear()
                    pool.shutdown(wait=True, cancel_futures=True)
                    pool = self._pool(ctx)
                    if alone:  # it was computed alone: it is the one that kills its worker
                        yield ctx.failed(broken[0], DIED)
                    else:
                        suspects.extend(sorted(broken, key=lambda t: order[id(t)]))
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        pass  # the pool lives for one run


DIED = (
    "WorkerDied",
    "the worker process computing this walk died (killed, out of memory, or a crash in a native library),"
    " also when it was computed alone",
    None,
)
