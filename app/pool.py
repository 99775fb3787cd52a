"""The bounded worker pool that runs walks and jobs off the event loop."""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import logging
import math
import multiprocessing as mp
import queue
import threading
import time
from collections import deque
from typing import Callable

from app import worker

log = logging.getLogger("quadgait.pool")


class Busy(Exception):
    """The queue bound is reached: answer 503 with Retry-After."""

    def __init__(self, retry_after: int) -> None:
        super().__init__(f"the service is busy; retry after {retry_after} s")
        self.retry_after = retry_after


class WorkerPool:
    """A process (or thread) pool with a bound on the tasks queued or running.

    Args:
        kind: "process" (spawned worker processes) or "thread".
        workers: pool size.
        queue_bound: tasks queued or running at once; :meth:`reserve` beyond it raises Busy.
        on_progress: called in a reader thread with (seq, fraction, message) of jobs.
    """

    def __init__(self, kind: str, workers: int, queue_bound: int, on_progress: Callable | None = None, warm: tuple | None = None) -> None:
        self.kind = kind
        self.workers = workers
        self.queue_bound = queue_bound
        self.on_progress = on_progress
        self.warm = warm
        self.inflight = 0
        self._lock = threading.Lock()
        self._durations: deque[float] = deque(maxlen=50)
        self._cancel_pos = 0
        self.executor: cf.Executor | None = None
        self._reader: threading.Thread | None = None

    def start(self) -> None:
        if self.kind == "process":
            ctx = mp.get_context("spawn")
            self.progress_queue = ctx.Queue()
            self.cancelled = ctx.RawArray("q", worker.CANCEL_SLOTS)
            self.executor = cf.ProcessPoolExecutor(
                self.workers, mp_context=ctx, initializer=worker.init_worker, initargs=(self.progress_queue, self.cancelled, self.warm)
            )
        else:
            self.progress_queue = queue.SimpleQueue()
            self.cancelled = mp.RawArray("q", worker.CANCEL_SLOTS)
            worker.init_worker(self.progress_queue, self.cancelled, None)
            self.executor = cf.ThreadPoolExecutor(self.workers, thread_name_prefix="quadgait-worker")
        for i in range(worker.CANCEL_SLOTS):
            self.cancelled[i] = -1
        self._reader = threading.Thread(target=self._read_progress, name="quadgait-progress", daemon=True)
        self._reader.start()

    def warm_up(self) -> list:
        """Start every worker and compute a short walk in each (so the first request is fast)."""
        if self.kind != "process":
            return [cf.wait([self.executor.submit(worker.warm_up, *(self.warm or ("talos", None)))])]
        futs = [self.executor.submit(time.sleep, 0.0) for _ in range(self.workers)]
        cf.wait(futs)
        return futs

    def _read_progress(self) -> None:
        while True:
            try:
                item = self.progress_queue.get()
            except (EOFError, OSError, ValueError):
                return
            if item is None:
                return
            if self.on_progress is not None:
                try:
                    self.on_progress(*item)
                except Exception:
                    log.exception("progress callback")

    def shutdown(self) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)  # running walks take milliseconds
        try:
            self.progress_queue.put(None)
            if self._reader is not None:
                self._reader.join(2.0)
            if hasattr(self.progress_queue, "close"):
                self.progress_queue.close()
                self.progress_queue.join_thread()
        except Exception:
            pass

    # ------------------------------------------------------------------ bound
    def retry_after(self) -> int:
        avg = sum(self._durations) / len(self._durations) if self._durations else 0.05
        return max(1, math.ceil(avg * self.inflight / self.workers))

    def reserve(self) -> None:
        with self._lock:
            if self.inflight >= self.queue_bound:
                raise Busy(self.retry_after())
            self.inflight += 1

    def release(self) -> None:
        with self._lock:
            self.inflight = max(0, self.inflight - 1)

    # ------------------------------------------------------------------ tasks
    def submit(self, *args) -> cf.Future:
        """compute_walk(*args) in the pool (the caller has reserved a slot; released when done)."""
        t0 = time.perf_counter()
        fut = self.executor.submit(worker.compute_walk, *args)

        def done(_f) -> None:
            self._durations.append(time.perf_counter() - t0)
            self.release()

        fut.add_done_callback(done)
        return fut

    async def run(self, *args) -> tuple:
        self.reserve()
        try:
            fut = self.submit(*args)
        except BaseException:
            self.release()
            raise
        return await asyncio.wrap_future(fut)

    def cancel(self, seq: int) -> None:
        with self._lock:
            self.cancelled[self._cancel_pos % worker.CANCEL_SLOTS] = seq
            self._cancel_pos += 1
