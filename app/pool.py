"""The bounded worker pool that runs walks and jobs off the event loop, and heals.

Processes come from ``pebble.ProcessPool`` rather than concurrent.futures' ProcessPoolExecutor
(one dead worker breaks the whole executor for good: BrokenProcessPool) or loky (a dead worker
fails every task in flight, and a running task cannot be stopped). Pebble restarts a worker that
dies, fails only the task that worker held (ProcessExpired), and terminates and replaces the
worker of a running task whose future is cancelled. This module adds what the service needs
on top:

- its own queue, handing pebble a task when a worker is free *or about to be*: ``prefetch``
  tasks beyond the running ones wait in pebble's channel, so that a worker that answers takes
  its next task at once instead of idling while the answer crosses this process's threads and
  the next task crosses back (the dispatch round trip, milliseconds under load: it cost a third
  of the throughput, docs/results.md). A task cancelled while it waits there is answered at
  once, and its worker returns at once when it takes it (its token is checked first);
- a rebuild of the pebble pool when pebble gives up on it (it does when a worker dies while no
  task runs, e.g. an idle worker killed); the tasks that had not started on it are handed to
  the new one, never failed for it;
- a rebuild too when a worker died holding pebble's channel lock: a worker takes a task and
  acknowledges it inside that lock, so its task shows as running a moment before the lock is
  released, and a worker killed in that moment leaves the lock held for good. Pebble does not
  see it: every later worker waits on the lock (60 s, then exits), so the tasks waiting in the
  channel never start. After a worker is lost the lock is tried (``channel_grace``); held all
  that time, the pool is rebuilt as above;
- the order of a task's reports and its answer: the reports come through the progress queue and
  this process's reader thread, the answer through pebble's channel (a thread's future), and
  under load the answer overtook reports the worker had put before it (a stream sent its
  samples with none of its progress). A task with a listener puts an end marker on the queue
  after its last report (app.worker.END), and is answered once both its answer and its marker
  have come, by whichever of the two comes second; a task whose worker was lost or terminated
  is answered at once (no marker comes), one whose marker does not come after ``end_grace``;
- cancellation in two steps: the task's token is set in a shared array (its progress callback
  raises, app.worker), then, if it still runs after ``cancel_grace``, its worker is terminated;
- the health of the pool (``degraded`` while a worker is being replaced) from the workers' own
  "ready" messages, and a Retry-After from the measured drain rate.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import itertools
import logging
import math
import multiprocessing as mp
import os
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

from app import worker
from app.failures import WorkerLostError
from engine.errors import CancelledError

log = logging.getLogger("quadgait.pool")
DRAIN_WINDOW = 20  # completions the drain rate is measured over


class Busy(Exception):
    """The queue bound is reached: answer 503 with Retry-After."""

    def __init__(self, retry_after: int) -> None:
        super().__init__(f"the service is busy; retry after {retry_after} s")
        self.retry_after = retry_after


def lost_tuple(exitcode, retry_after: int) -> tuple:
    """The worker answer of a task whose worker died (app.errors: 503 worker_lost)."""
    return ("error", WorkerLostError(exitcode, retry_after))


def default_memory_limit(workers: int) -> int:
    """[bytes] per worker: 80 % of the machine's memory shared by the workers, at least 1 GiB
    (a warm worker maps well under that: docs/results.md, service)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return 4 * 2**30
    return max(2**30, int(0.8 * total / max(1, workers)))


def _is_cancelled(result) -> bool:
    return (
        isinstance(result, tuple) and len(result) > 1 and result[0] == "error" and isinstance(result[1], CancelledError)
    )


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] not in (b"Z", b"X")
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
            return True
        except OSError:
            return False


def _channel_mutex(pool):
    """The lock pebble's workers take to hand a task over and to answer (None if this pebble has none)."""
    manager = getattr(getattr(pool, "_pool_manager", None), "worker_manager", None)
    return getattr(getattr(manager, "workers_channel", None), "mutex", None)


def _answer(fut: cf.Future, result) -> bool:
    """Set ``fut``'s result unless it has one (a cancellation and the worker's answer may race)."""
    try:
        fut.set_result(result)
        return True
    except cf.InvalidStateError:
        return False


@dataclass(eq=False)
class _Task:
    fn: Callable
    args: tuple
    token: int
    timed: bool
    outer: cf.Future
    inner: object = None  # pebble's ProcessFuture (process pool) once handed to a worker
    pool: object = None  # the pebble pool it was handed to
    cancelling: bool = False
    retried: bool = False  # handed again once after its pebble pool broke before it started
    ordered: bool = False  # answered after its end marker (app.worker.END): it has a listener
    ended: bool = False  # its end marker came (its reports were all relayed)
    held: tuple | None = None  # its answer, come before its end marker
    timer: threading.Timer | None = None  # answers ``held`` if the marker does not come
    t0: float = field(default_factory=time.perf_counter)


class WorkerPool:
    """A process (or thread) pool with a bound on the tasks queued or running.

    Args:
        kind: "process" (spawned worker processes that are replaced when they die) or "thread".
        workers: pool size.
        queue_bound: tasks queued or running at once; :meth:`reserve` beyond it raises Busy.
        on_progress: called in a reader thread with (seq, fraction, message) of jobs.
        on_part: called in that thread with (seq, JSON bytes) of a part of a job's result sent ahead of
            it (app.worker.PART: a walk's pattern before its whole body).
        warm: (robot key, app.worker.Paths) each worker loads and walks once before taking tasks.
        memory_limit: [bytes] address-space limit of each worker process (None: none).
        nice: niceness each worker process adds to its own (0: none). The event loop shares the
            machine's cores with the workers; a walk is throughput, the loop is latency (/health,
            the dispatch of the next task), so the workers take what CPU the loop leaves.
        cancel_grace: [s] how long a cancelled running task may take to stop by itself before
            its worker is terminated (and replaced).
        prefetch: tasks handed to pebble beyond one per worker (None: one more per worker), so
            that no worker waits for the dispatch round trip between two tasks.
        channel_grace: [s] how long pebble's channel lock may stay held after a worker was lost
            before the pool is taken as wedged by it and rebuilt (a live worker holds it for one
            task's hand-over or one answer's send).
        end_grace: [s] how long the answer of a task with a listener waits for its end marker (the
            reports it put before it) once the answer has come; past it the task is answered
            without (logged): a marker lost with its worker can never hang the answer.
        reader_grace: [s] how long shutdown waits for the progress reader to relay what was queued
            before the stop: a listener stuck in its callback must not hold the service's stop.
    """

    def __init__(
        self,
        kind: str,
        workers: int,
        queue_bound: int,
        on_progress: Callable | None = None,
        warm: tuple | None = None,
        memory_limit: int | None = None,
        nice: int = 0,
        cancel_grace: float = 0.1,
        prefetch: int | None = None,
        on_part: Callable | None = None,
        channel_grace: float = 2.0,
        end_grace: float = 2.0,
        reader_grace: float = 2.0,
    ) -> None:
        self.kind = kind
        self.workers = workers
        self.queue_bound = queue_bound
        self.on_progress = on_progress
        self.on_part = on_part
        self.warm = warm
        self.memory_limit = memory_limit
        self.nice = nice
        self.cancel_grace = cancel_grace
        self.channel_grace = channel_grace
        self.end_grace = end_grace
        self.reader_grace = reader_grace
        self.prefetch = workers if prefetch is None else prefetch
        self.inflight = 0
        self.lost = 0  # tasks whose worker died
        self.stopped = 0  # tasks a cancellation stopped before their end
        self.restarts = 0  # workers terminated by cancellation or found dead
        self._lock = threading.RLock()
        self._durations: deque[float] = deque(maxlen=50)
        self._completions: deque[float] = deque(maxlen=DRAIN_WINDOW)
        self._cancel_pos = 0
        self._tokens = itertools.count(1)
        self._pending: deque[_Task] = deque()
        self._running: dict[int, _Task] = {}
        self._listeners: dict[int, Callable] = {}
        self._ordered: dict[int, _Task] = {}  # tasks whose end marker is awaited (by token)
        self._ready: set[int] = set()
        self._closing = False
        self._pebble = None
        self.executor: cf.Executor | None = None  # the thread pool (kind "thread")
        self._reader: threading.Thread | None = None
        self._reading = False  # the reader thread reads the queue (it answers tasks held for their marker)

    # ------------------------------------------------------------------ life
    def start(self) -> None:
        if self.kind == "process":
            self._ctx = mp.get_context("spawn")
            self.progress_queue = self._ctx.Queue()
            self.cancelled = self._ctx.RawArray("q", worker.CANCEL_SLOTS)
            self._pebble = self._new_pebble()
        else:
            self.progress_queue = queue.SimpleQueue()
            self.cancelled = mp.RawArray("q", worker.CANCEL_SLOTS)
            self.executor = cf.ThreadPoolExecutor(self.workers, thread_name_prefix="quadgait-worker")
        for i in range(worker.CANCEL_SLOTS):
            self.cancelled[i] = 0
        self._channel = worker.Channel(self.progress_queue, self.cancelled, None)
        self._reader = threading.Thread(target=self._read_progress, name="quadgait-progress", daemon=True)
        self._reading = True
        self._reader.start()

    def _new_pebble(self):
        import pebble

        return pebble.ProcessPool(
            max_workers=self.workers,
            initializer=worker.init_worker,
            initargs=(self.progress_queue, self.cancelled, self.warm, self.memory_limit, self.nice),
            context=self._ctx,
        )

    def warm_up(self, timeout: float = 120.0) -> None:
        """Start every worker and wait until each has walked once (so the first request is fast)."""
        if self.kind != "process":
            cf.wait(
                [self.executor.submit(worker.warm_up, *(self.warm or ("talos",)))]
            )  # a failure shows on the first request
            return
        with self._lock:
            self._pebble.schedule(time.sleep, (0.0,))  # pebble starts its workers on first use
        deadline = time.monotonic() + timeout
        while self.ready_workers() < self.workers and time.monotonic() < deadline:
            time.sleep(0.05)

    def shutdown(self) -> None:
        with self._lock:
            self._closing = True
            pending, self._pending = list(self._pending), deque()
        for task in pending:
            if task.outer.set_running_or_notify_cancel():
                task.outer.set_result(worker.cancelled_tuple("the service is stopping"))
        if self._pebble is not None:
            self._reap(
                self._pebble, "the service is stopping"
            )  # running walks take milliseconds; jobs were cancelled before
        if self.executor is not None:
            self.executor.shutdown(wait=True, cancel_futures=True)
        try:
            self.progress_queue.put(None)
            if self._reader is not None:
                self._reader.join(self.reader_grace)
            self._release_held()
            if hasattr(self.progress_queue, "close"):
                self.progress_queue.close()
                self.progress_queue.join_thread()
        except Exception:
            pass

    def _read_progress(self) -> None:
        try:
            self._read_items()
        finally:
            with self._lock:
                self._reading = False  # no marker is read any more: what is held goes now
            self._release_held()

    def _read_items(self) -> None:
        while True:
            try:
                item = self.progress_queue.get()
            except (EOFError, OSError, ValueError):
                return
            if item is None:
                return
            if item[0] == worker.END:
                self._ended(item[1])
                continue
            if item[0] == worker.READY:
                with self._lock:
                    self._ready.add(item[1])
                continue
            if item[0] == worker.PART:
                # a task with its own progress listener (a stream's) is no job: its part has no reader
                if self.on_part is not None and item[1] not in self._listeners:
                    try:
                        self.on_part(item[1], item[2])
                    except Exception:
                        log.exception("result part callback")
                continue
            target = self._listeners.get(item[0], self.on_progress)
            if target is not None:
                try:
                    target(*item)
                except Exception:
                    log.exception("progress callback")

    # ------------------------------------------------------------------ health
    def ready_workers(self) -> int:
        """Worker processes alive and warm (the configured count for a thread pool)."""
        if self.kind != "process":
            return self.workers
        with self._lock:
            alive = {p for p in self._ready if _alive(p)}
            died, self._ready = alive != self._ready, alive
            pool = self._pebble
        if died:  # a worker killed between taking a task and acknowledging it fails no task
            self._check_channel(pool)
        return len(alive)

    def status(self) -> str:
        """ "ok", or "degraded" while fewer workers than configured are ready (one is being replaced)."""
        return self.health()[0]

    def health(self) -> tuple[str, int]:
        """(:meth:`status`, :meth:`ready_workers`) from one look at the workers."""
        if self.kind == "process" and self._pebble is not None and not self._pebble.active and not self._closing:
            self._rebuild(self._pebble)
        ready = self.ready_workers()
        return ("ok" if ready >= self.workers else "degraded"), ready

    # ------------------------------------------------------------------ bound
    def drain_rate(self) -> float | None:
        """[tasks/s] completions over the last DRAIN_WINDOW ones (None before two)."""
        c = list(self._completions)
        if len(c) < 2 or c[-1] <= c[0]:
            return None
        return (len(c) - 1) / (c[-1] - c[0])

    def retry_after(self) -> int:
        """[s] until the tasks queued or running now have drained, at the measured rate."""
        rate = self.drain_rate()
        if rate is None:
            avg = sum(self._durations) / len(self._durations) if self._durations else 0.05
            rate = self.workers / max(avg, 1e-3)
        return max(1, math.ceil(self.inflight / rate))

    def reserve(self) -> None:
        with self._lock:
            if self.inflight >= self.queue_bound:
                raise Busy(self.retry_after())
            self.inflight += 1

    def release(self) -> None:
        with self._lock:
            self.inflight = max(0, self.inflight - 1)

    # ------------------------------------------------------------------ tasks
    def new_token(self) -> int:
        """A cancel token for a task that is not a job (job tokens are their positive seq)."""
        return -next(self._tokens)

    def submit(self, *args) -> cf.Future:
        """compute_walk(*args) in the pool (the caller has reserved a slot; released when done).

        Its token (``future.token``) is the job's seq (the last argument) or a new one.
        """
        seq = args[-1] if args else None
        fut = self.submit_task(worker.compute_walk, *args, token=seq if seq is not None else None, timed=True)
        fut.add_done_callback(lambda _f: self.release())
        return fut

    def submit_task(
        self, fn: Callable, *args, token: int | None = None, timed: bool = False, on_progress: Callable | None = None
    ) -> cf.Future:
        """``fn(*args)`` in the pool; a future of its worker answer tuple (never an exception).

        ``on_progress(seq, fraction, message)`` receives the reports of the task whose progress key
        is ``token``; ``timed`` tasks set the Retry-After (walks, not identifications).
        """
        token = self.new_token() if token is None else token
        outer: cf.Future = cf.Future()
        outer.token = token
        task = _Task(fn, args, token, timed, outer)
        # a job's reports (positive tokens) go to the pool's own listeners; other tasks have none
        task.ordered = on_progress is not None or (
            token > 0 and (self.on_progress is not None or self.on_part is not None)
        )
        if on_progress is not None:
            self._listeners[token] = on_progress
        if task.ordered:
            self._ordered[token] = task
        outer.add_done_callback(lambda _f: self._forget(task))
        if self.kind != "process":
            # this pool's own channel with the task (the server may hold several thread pools)
            inner = self.executor.submit(worker.run_task, token, fn, args, self._channel, task.ordered)
            task.inner = inner
            outer.set_running_or_notify_cancel()
            inner.add_done_callback(lambda f: self._finished(task, f))
            return outer
        with self._lock:
            if self._closing:
                raise RuntimeError("the pool is shut down")
            self._pending.append(task)
        self._dispatch()
        return outer

    def _dispatch(self) -> None:
        """Hand queued tasks to pebble while workers are free or about to be (``prefetch``)."""
        handed = []
        with self._lock:
            while self._pending and len(self._running) < self.workers + self.prefetch and not self._closing:
                task = self._pending.popleft()
                if task.outer.done():
                    continue  # cancelled while queued (or answered while handed again)
                if not task.outer.running() and not task.outer.set_running_or_notify_cancel():
                    continue  # cancelled while queued
                try:
                    task.inner = self._pebble.schedule(
                        worker.run_task, (task.token, task.fn, task.args, None, task.ordered)
                    )
                except RuntimeError:  # pebble gave up on this pool: a new one, then this task again
                    self._rebuild(self._pebble)
                    task.inner = self._pebble.schedule(
                        worker.run_task, (task.token, task.fn, task.args, None, task.ordered)
                    )
                task.pool = self._pebble
                self._running[task.token] = task
                handed.append(task)
        for task in handed:
            task.inner.add_done_callback(lambda f, task=task: self._finished(task, f))

    def _hand_again(self, tasks: list[_Task]) -> None:
        """Queue again, first, tasks whose pebble pool broke before they started."""
        with self._lock:
            for t in reversed(tasks):
                t.inner, t.pool, t.retried, t.ended = None, None, True, False
                self._running.pop(t.token, None)
                self._pending.appendleft(t)

    def _rebuild(self, broken) -> None:
        with self._lock:
            if self._pebble is not broken or self._closing:
                return
            log.error("the worker pool failed (a worker died while none was computing); starting a new one")
            self.restarts += self.workers
            self._pebble = self._new_pebble()
            self._pebble.schedule(time.sleep, (0.0,))
        threading.Thread(target=self._reap, args=(broken,), name="quadgait-pool-reaper", daemon=True).start()

    def _check_channel(self, pool) -> None:
        """Rebuild ``pool`` (in a thread) if a dead worker holds its channel lock (module docstring)."""
        if pool is None or self._closing:
            return
        threading.Thread(target=self._try_channel, args=(pool,), name="quadgait-channel-check", daemon=True).start()

    def _try_channel(self, pool) -> None:
        mutex = _channel_mutex(pool)
        try:
            held = mutex is not None and not mutex.acquire(block=True, timeout=self.channel_grace)
        except Exception:  # the pool was stopped meanwhile (its lock is unlinked)
            return
        if not held:
            if mutex is not None:
                mutex.release()
            return
        log.error("a dead worker holds the worker pool's channel lock: starting a new pool")
        self._rebuild(pool)

    def _reap(self, pool, message: str | None = None) -> None:
        """Stop ``pool``; the tasks it held and did not answer are lost (or cancelled, at shutdown),
        but for those that had not started: they go to the new pool."""
        pool.stop()
        pool.join()
        with self._lock:
            orphans = [t for t in self._running.values() if t.pool is pool and not t.inner.done()]
            waiting = [t for t in orphans if not t.inner.running() and not t.retried and message is None]
            orphans = [t for t in orphans if t not in waiting]
            for t in orphans:
                self._running.pop(t.token, None)
        self._hand_again(waiting)
        for t in orphans:
            if not t.outer.done():
                t.outer.set_result(worker.cancelled_tuple(message) if message else lost_tuple(None, self.retry_after()))
        if not self._closing:
            self._dispatch()

    def _finished(self, task: _Task, inner) -> None:
        """The answer tuple of ``task`` from its inner future, then the next queued task."""
        from concurrent.futures.process import BrokenProcessPool

        if inner is not task.inner:
            return  # the answer of a pebble pool this task was taken from (it runs on another)
        if (
            self.kind == "process"
            and not inner.cancelled()
            and isinstance(inner.exception(), BrokenProcessPool)
            and type(inner.exception()).__name__ != "ProcessExpired"
            and not task.retried
            and not task.cancelling
            and not self._closing
        ):
            # pebble fails every task it holds when it gives up on its pool, and it gives up only
            # when a worker dies while none runs a task: these never started, so they run again
            self._hand_again([task])
            self._dispatch()
            return
        # marked: whether an end marker will come; a worker that was terminated (or a task that never
        # started) put none, nor one that died
        if inner.cancelled():
            result, marked = worker.cancelled_tuple(), False
        else:
            exc = inner.exception()
            died = type(exc).__name__ == "ProcessExpired" or isinstance(exc, BrokenProcessPool)
            marked = not died
            if exc is None:
                result = inner.result()
            elif task.cancelling:
                result = worker.cancelled_tuple()
            elif died:
                with self._lock:
                    self.lost += 1
                    self.restarts += 1
                log.error("task %s: worker lost (%s)", task.token, exc)
                result = lost_tuple(getattr(exc, "exitcode", None), self.retry_after())
                self._check_channel(task.pool)
            else:
                result = ("crash", f"{type(exc).__name__}: {exc}\n{getattr(exc, 'traceback', '')}")
        with self._lock:
            self._running.pop(task.token, None)
            self._completions.append(time.monotonic())
            if task.timed and result[0] == "ok":
                self._durations.append(time.perf_counter() - task.t0)
        if not (task.ordered and marked and self._hold(task, result)):
            self._deliver(task, result)
        if self.kind == "process":
            self._dispatch()

    def _deliver(self, task: _Task, result) -> None:
        # a task cancelled before it started was answered (and counted) then
        if _answer(task.outer, result) and _is_cancelled(result):
            with self._lock:
                self.stopped += 1

    # ------------------------------------------------------------------ order of reports and answers
    def _hold(self, task: _Task, result) -> bool:
        """Keep ``task``'s answer until its end marker comes (False: it came, answer now)."""
        with self._lock:
            if task.ended or not self._reading or task.outer.done():
                return False
            task.held = result
            task.timer = threading.Timer(self.end_grace, self._marker_late, (task,))
        task.timer.daemon = True
        task.timer.start()
        return True

    def _ended(self, token: int) -> None:
        """The end marker of ``token``: every report it put was relayed; its held answer goes now."""
        with self._lock:
            task = self._ordered.get(token)
            if task is None:  # answered already (cancelled while queued), or no listener
                return
            task.ended = True
            result, task.held = task.held, None
        if result is not None:
            if task.timer is not None:
                task.timer.cancel()
            self._deliver(task, result)

    def _marker_late(self, task: _Task) -> None:
        with self._lock:
            result, task.held = task.held, None
        if result is not None:
            log.warning(
                "task %s: no end marker within %.2f s of its answer; answered, its last reports may follow it",
                task.token,
                self.end_grace,
            )
            self._deliver(task, result)

    def _release_held(self) -> None:
        """Answer every held task (the reader stopped: no marker comes)."""
        with self._lock:
            held = [(t, t.held) for t in self._ordered.values() if t.held is not None]
            for t, _ in held:
                t.held = None
        for t, result in held:
            if t.timer is not None:
                t.timer.cancel()
            self._deliver(t, result)

    def _forget(self, task: _Task) -> None:
        """``task`` is answered: its listener and its wait for a marker go."""
        self._listeners.pop(task.token, None)
        with self._lock:
            if self._ordered.get(task.token) is task:
                del self._ordered[task.token]

    async def run(self, *args) -> tuple:
        self.reserve()
        try:
            fut = self.submit(*args)
        except BaseException:
            self.release()
            raise
        return await asyncio.wrap_future(fut)

    # ------------------------------------------------------------------ cancellation
    def cancel(self, token: int) -> None:
        """Stop the task ``token``: a queued one never starts; a running one stops at its next
        progress report, or its worker is terminated after ``cancel_grace`` (and replaced)."""
        with self._lock:
            self.cancelled[self._cancel_pos % worker.CANCEL_SLOTS] = token
            self._cancel_pos += 1
            queued = next((t for t in self._pending if t.token == token), None)
            if queued is not None:
                self._pending.remove(queued)
            running = self._running.get(token)
        if queued is not None:
            with self._lock:
                self.stopped += 1
            queued.outer.cancel() or queued.outer.set_result(worker.cancelled_tuple())
            return
        if running is not None and self.kind == "process":
            running.cancelling = True
            inner = running.inner  # None for a moment while a broken pebble pool's task is handed again
            if inner is None or not inner.running():
                # waiting in pebble's channel: answered now; the worker that takes it returns at
                # once (run_task checks the token, set above, before anything else)
                if _answer(running.outer, worker.cancelled_tuple()):
                    with self._lock:
                        self.stopped += 1
                return
            t = threading.Timer(self.cancel_grace, self._terminate, (running,))
            t.daemon = True
            t.start()

    def _terminate(self, task: _Task) -> None:
        if task.inner is not None and not task.inner.done():
            log.info(
                "task %s did not stop within %.2f s of its cancellation: terminating its worker",
                task.token,
                self.cancel_grace,
            )
            with self._lock:
                self.restarts += 1
            task.inner.cancel()  # pebble terminates the worker and starts another
