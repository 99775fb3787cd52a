"""The executor interface of batches, and its local implementation: a process pool on this machine's cores.

An executor takes the batch's :class:`~engine.batch.work.BatchContext` (sent once to each
worker, which builds its :class:`~engine.batch.work.Worker` from it: the robot and the models
loaded once) and the tasks (plans), and yields the rows as they come back, in any order. At
most ``2 * workers`` tasks are in flight, so that a 10,000-walk batch holds a few rows in
memory, and a caller that stops iterating (cancelled) leaves no work queued. The
implementations: :class:`LocalExecutor` (here) and :class:`~engine.batch.ray_executor.RayExecutor`.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
from typing import Iterable, Iterator, Protocol

from engine.batch.spec import WalkTask
from engine.batch.work import BatchContext, Worker
from engine.identification.parallel import _die_with_parent, default_workers

_WORKER: Worker | None = None  # the worker of a pool process, built by its initializer


class Executor(Protocol):
    """Computes a batch's tasks on some processes."""

    name: str
    workers: int  # processes computing at once

    def run(self, ctx: BatchContext, tasks: Iterable[WalkTask]) -> Iterator[dict]:
        """The row of every task (engine.batch.work.Worker.run), as each finishes."""
        ...

    def close(self) -> None:
        """Release what the executor holds (its processes, its cluster connection)."""
        ...


def _init(ctx: BatchContext, parent: int) -> None:
    global _WORKER
    _die_with_parent(parent)  # a killed batch leaves no worker computing behind it
    _WORKER = Worker(ctx)


def _run(task: WalkTask) -> dict:
    assert _WORKER is not None, "a pool process runs tasks after its initializer"
    return _WORKER.run(task)


class LocalExecutor:
    """A process pool of this machine (concurrent.futures, forked: the parent's loaded robot and
    imports are inherited); one worker computes in this process.

    Args:
        workers: processes (None: the cores this process may use, engine.identification.parallel.default_workers).
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = max(1, default_workers() if workers is None else int(workers))

    def run(self, ctx: BatchContext, tasks: Iterable[WalkTask]) -> Iterator[dict]:
        if self.workers == 1:
            worker = Worker(ctx)
            for t in tasks:
                yield worker.run(t)
            return
        pool = cf.ProcessPoolExecutor(
            self.workers, mp_context=mp.get_context("fork"), initializer=_init, initargs=(ctx, os.getpid())
        )
        todo = iter(tasks)
        running: set[cf.Future] = set()
        try:
            for t in todo:
                running.add(pool.submit(_run, t))
                if len(running) >= 2 * self.workers:
                    break
            while running:
                finished, running = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for f in finished:
                    nxt = next(todo, None)
                    if nxt is not None:
                        running.add(pool.submit(_run, nxt))
                    yield f.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        pass  # the pool lives for one run
