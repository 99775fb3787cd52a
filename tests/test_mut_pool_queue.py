"""app/pool.py's process-pool queue against a stand-in for pebble (issue 18: the survivors of its mutation run).

The queue, the hand-over to pebble, the answers of lost, broken and cancelled tasks and the rebuild
are the pool's own logic; a fake pebble pool whose futures the test resolves makes each case
deterministic and starts no process, so that each mutant's run stays short. tests/test_pool.py
checks the same paths with real worker processes.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import os
import threading
import time
from concurrent.futures.process import BrokenProcessPool

import pytest

from app import worker
from app.failures import WorkerLostError
from app.pool import WorkerPool, _is_cancelled

GUARD = 5.0  # [s] a hang guard (only this process's threads are waited for), never a timing assertion


class FakeFuture(cf.Future):
    """pebble's ProcessFuture: cancelling a running one terminates its worker, so it succeeds."""

    def cancel(self) -> bool:
        with self._condition:
            if self._state == "RUNNING":
                self._state = "PENDING"
        return super().cancel()


class FakePebble:
    def __init__(self) -> None:
        self.scheduled: list[tuple] = []  # (fn, args, future)
        self.active = True
        self.stopped = False
        self.refuse = False

    def schedule(self, fn, args):
        if self.refuse:
            raise RuntimeError("Pool not running")
        fut = FakeFuture()
        self.scheduled.append((fn, args, fut))
        return fut

    def stop(self) -> None:
        self.stopped = True

    def join(self) -> None:
        pass

    def tasks(self) -> list[tuple]:
        """The (token, fn, args) of the tasks handed to this pool (not the pool's own sleeps)."""
        return [a for f, a, _ in self.scheduled if f is worker.run_task]

    def future_of(self, token: int) -> FakeFuture:
        return [fut for f, a, fut in self.scheduled if f is worker.run_task and a[0] == token][-1]


class ProcessExpired(Exception):
    """pebble's ProcessExpired (the pool tells it by name): a worker died while running a task."""

    def __init__(self, exitcode: int) -> None:
        super().__init__(f"Abnormal termination (exit code {exitcode})")
        self.exitcode = exitcode


@pytest.fixture
def made(monkeypatch):
    pebbles: list[FakePebble] = []

    def new_pebble(self):
        pebbles.append(FakePebble())
        return pebbles[-1]

    monkeypatch.setattr(WorkerPool, "_new_pebble", new_pebble)
    pools = []

    def make(workers: int = 2, prefetch: int | None = 1, **kw) -> WorkerPool:
        p = WorkerPool("process", workers, queue_bound=16, prefetch=prefetch, **kw)
        p.start()
        pools.append(p)
        return p

    yield make, pebbles
    for p in pools:
        p.shutdown()


def _wait(cond, what: str) -> None:
    import tests_support as support

    support.wait_for(cond, what, GUARD, 0.01)


def _running(made, cancel_grace: float):
    """A one-worker pool without prefetch, one task submitted and running in the stand-in for pebble:
    (the pool, the task, pebble's future of it)."""
    make, pebbles = made
    p = make(workers=1, prefetch=0, cancel_grace=cancel_grace)
    task = p.submit_task(divmod, 1, 3)
    inner = pebbles[0].future_of(task.token)
    inner.set_running_or_notify_cancel()
    return p, task, inner


def test_tasks_are_handed_to_pebble_up_to_the_workers_plus_the_prefetch(made):
    make, pebbles = made
    p = make(workers=2, prefetch=1)
    futs = [p.submit_task(divmod, i, 3) for i in range(5)]
    peb = pebbles[0]
    assert [t[0] for t in peb.tasks()] == [f.token for f in futs[:3]]  # 2 workers + 1 ahead, in order
    assert peb.tasks()[0][1:] == (divmod, (0, 3), None, False)  # no listener: no end marker asked
    assert len(p._pending) == 2
    peb.future_of(futs[0].token).set_result(("ok", "first"))
    assert futs[0].result(GUARD) == ("ok", "first")
    assert [t[0] for t in peb.tasks()] == [f.token for f in futs[:4]]  # one answer, one more handed
    assert futs[3].token in p._running and futs[0].token not in p._running
    assert all(f.running() for f in futs[1:4]) and not futs[4].running()


def test_the_default_prefetch_is_one_task_per_worker(made):
    make, pebbles = made
    p = make(workers=2, prefetch=None)
    for i in range(6):
        p.submit_task(divmod, i, 3)
    assert len(pebbles[0].tasks()) == 4


def test_a_queued_task_cancelled_is_answered_at_once_never_handed_and_counted(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    first = p.submit_task(divmod, 1, 3)
    queued = p.submit_task(divmod, 2, 3)
    p.cancel(queued.token)
    assert queued.cancelled() or _is_cancelled(queued.result(GUARD))
    assert p.stopped == 1 and queued.token not in [t.token for t in p._pending]
    pebbles[0].future_of(first.token).set_result(("ok", 1))
    assert first.result(GUARD) == ("ok", 1)
    assert [t[0] for t in pebbles[0].tasks()] == [first.token]  # the cancelled one never reached a worker
    assert p.cancelled[0] == queued.token  # and its token is set for a worker that would take it


def test_a_task_cancelled_while_waiting_in_pebbles_channel_is_answered_at_once(made):
    make, pebbles = made
    p = make(workers=1, prefetch=1)
    running = p.submit_task(divmod, 1, 3)
    waiting = p.submit_task(divmod, 2, 3)
    pebbles[0].future_of(running.token).set_running_or_notify_cancel()
    p.cancel(waiting.token)
    r = waiting.result(GUARD)
    assert _is_cancelled(r) and p.stopped == 1
    assert p._running[waiting.token].cancelling
    # the worker that takes it returns the cancelled answer (run_task checks the token): counted once
    pebbles[0].future_of(waiting.token).set_result(worker.cancelled_tuple())
    _wait(lambda: waiting.token not in p._running, "the task finished")
    assert p.stopped == 1


def test_a_running_task_cancelled_is_terminated_after_the_grace_and_answered_cancelled(made, caplog):
    p, task, inner = _running(made, cancel_grace=0.05)
    with caplog.at_level(logging.INFO, logger="quadgait.pool"):
        p.cancel(task.token)
        assert not task.done()  # it may still stop by itself within the grace
        r = task.result(GUARD)
    assert _is_cancelled(r) and inner.cancelled()
    assert p.restarts == 1 and p.stopped == 1
    assert any("did not stop within 0.05 s" in m.getMessage() for m in caplog.records)


def test_a_running_task_that_stops_within_the_grace_is_not_terminated(made):
    p, task, inner = _running(made, cancel_grace=0.2)
    p.cancel(task.token)
    inner.set_result(worker.cancelled_tuple())  # its progress report raised: it stopped by itself
    assert _is_cancelled(task.result(GUARD))
    time.sleep(0.3)  # past the grace: the timer finds the task done
    assert p.restarts == 0 and not inner.cancelled() and p.stopped == 1


def test_a_cancelled_task_whose_worker_raises_is_answered_cancelled_not_crashed(made):
    p, task, inner = _running(made, cancel_grace=5.0)
    p.cancel(task.token)
    inner.set_exception(ValueError("interrupted"))
    assert _is_cancelled(task.result(GUARD)) and p.stopped == 1


def test_a_worker_that_dies_running_a_task_loses_only_that_task(made, caplog):
    make, pebbles = made
    p = make(workers=2, prefetch=0)
    p.lost, p.restarts = 2, 2  # counts that add up
    a = p.submit_task(divmod, 1, 3)
    b = p.submit_task(divmod, 2, 3)
    with caplog.at_level(logging.ERROR, logger="quadgait.pool"):
        pebbles[0].future_of(a.token).set_exception(ProcessExpired(-9))
    kind, err = a.result(GUARD)
    assert kind == "error" and isinstance(err, WorkerLostError) and err.exitcode == -9
    assert err.retry_after == p.retry_after()
    assert p.lost == 3 and p.restarts == 3 and not b.done()
    assert f"task {a.token}: worker lost (Abnormal termination (exit code -9))" in [
        m.getMessage() for m in caplog.records
    ]
    pebbles[0].future_of(b.token).set_result(("ok", 2))
    assert b.result(GUARD) == ("ok", 2) and p.lost == 3


def test_a_task_pebble_failed_before_it_started_runs_again_once_then_is_lost(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    task = p.submit_task(divmod, 1, 3)
    pebbles[0].future_of(task.token).set_exception(BrokenProcessPool("gave up"))
    assert not task.done() and len(pebbles[0].tasks()) == 2  # handed again
    again = pebbles[0].future_of(task.token)
    again.set_exception(BrokenProcessPool("gave up again"))  # a second time: lost, not a loop
    kind, err = task.result(GUARD)
    assert kind == "error" and isinstance(err, WorkerLostError) and err.exitcode is None
    assert p.lost == 1


def test_a_stale_answer_of_a_pool_the_task_was_taken_from_is_ignored(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    task = p.submit_task(divmod, 1, 3)
    first = pebbles[0].future_of(task.token)
    first.set_exception(BrokenProcessPool("gave up"))
    again = pebbles[0].future_of(task.token)
    assert again is not first
    p._finished(p._running[task.token], first)  # the old future's answer arriving late
    assert not task.done()
    again.set_result(("ok", 9))
    assert task.result(GUARD) == ("ok", 9)


def test_a_task_that_raises_in_its_worker_is_a_crash_with_the_remote_traceback(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    task = p.submit_task(divmod, 1, 3)
    exc = ValueError("bad input")
    exc.traceback = "Traceback: line 1"
    pebbles[0].future_of(task.token).set_exception(exc)
    assert task.result(GUARD) == ("crash", "ValueError: bad input\nTraceback: line 1")
    assert p.lost == 0 and p.restarts == 0


def test_a_pebble_future_cancelled_answers_cancelled(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    p.stopped = 4
    task = p.submit_task(divmod, 1, 3)
    pebbles[0].future_of(task.token).cancel()
    assert _is_cancelled(task.result(GUARD)) and p.stopped == 5


def test_a_pool_pebble_refuses_is_replaced_and_the_task_handed_to_the_new_one(made):
    make, pebbles = made
    p = make(workers=2, prefetch=0)
    pebbles[0].refuse = True
    task = p.submit_task(divmod, 1, 3)
    assert len(pebbles) == 2 and p._pebble is pebbles[1]
    assert [t[0] for t in pebbles[1].tasks()] == [task.token]
    assert p.restarts == 2  # every worker of the broken pool
    assert pebbles[1].scheduled[0][:2] == (time.sleep, (0.0,))  # the new pool starts its workers at once
    _wait(lambda: pebbles[0].stopped, "the broken pool reaped")
    pebbles[1].future_of(task.token).set_result(("ok", 3))
    assert task.result(GUARD) == ("ok", 3)


def test_health_rebuilds_a_pool_pebble_gave_up_on_and_hands_it_the_tasks_that_had_not_started(made):
    make, pebbles = made
    p = make(workers=2, prefetch=1)
    started = p.submit_task(divmod, 1, 3)
    waiting = p.submit_task(divmod, 2, 3)
    pebbles[0].future_of(started.token).set_running_or_notify_cancel()
    pebbles[0].active = False
    assert p.health() == ("degraded", 0)
    assert len(pebbles) == 2 and p._pebble is pebbles[1] and p.restarts == 2
    _wait(lambda: started.done(), "the started task answered lost")
    kind, err = started.result(GUARD)
    assert kind == "error" and isinstance(err, WorkerLostError) and err.retry_after >= 1
    _wait(lambda: pebbles[1].tasks(), "the waiting task handed to the new pool")
    assert [t[0] for t in pebbles[1].tasks()] == [waiting.token] and not waiting.done()
    assert p._running[waiting.token].retried
    p.health()
    assert len(pebbles) == 2  # the new pool is active: no second rebuild


def test_shutdown_answers_every_task_it_held_as_stopping(made):
    make, pebbles = made
    p = make(workers=1, prefetch=1)
    started = p.submit_task(divmod, 1, 3)
    waiting = p.submit_task(divmod, 2, 3)
    queued = p.submit_task(divmod, 3, 3)
    pebbles[0].future_of(started.token).set_running_or_notify_cancel()
    p.shutdown()
    for f in (started, waiting, queued):
        r = f.result(GUARD)
        assert _is_cancelled(r) and str(r[1]) == "the service is stopping"
    assert pebbles[0].stopped and len(pebbles) == 1  # stopped, not rebuilt


def test_warm_up_waits_for_every_worker_to_report_ready_and_gives_up_at_its_timeout(made):
    make, pebbles = made
    p = make(workers=2)
    t0 = time.monotonic()
    p.warm_up(timeout=0.2)  # no worker reports: returns at the timeout
    assert 0.2 <= time.monotonic() - t0 < GUARD
    assert pebbles[0].scheduled[0][:2] == (time.sleep, (0.0,))
    assert p.health() == ("degraded", 0) and p.status() == "degraded"
    p.progress_queue.put((worker.READY, os.getpid(), ""))
    p.progress_queue.put((worker.READY, os.getppid(), ""))
    _wait(lambda: p.ready_workers() == 2, "both ready")
    t0 = time.monotonic()
    p.warm_up(timeout=GUARD)  # ready: returns at once
    assert time.monotonic() - t0 < GUARD / 2
    assert p.health() == ("ok", 2) and p.status() == "ok"


def test_a_ready_worker_that_died_is_no_longer_counted(made):
    import subprocess

    make, pebbles = made
    p = make(workers=2)
    child = subprocess.Popen(["true"])
    child.wait()
    p._ready |= {os.getpid(), child.pid}
    assert p.ready_workers() == 1 and p._ready == {os.getpid()}


def test_the_rebuild_logs_why_counts_every_worker_and_reaps_in_a_daemon_thread(made, caplog):
    import threading

    make, pebbles = made
    p = make(workers=2, prefetch=0)
    p.restarts = 1
    release = threading.Event()
    pebbles[0].join = lambda: release.wait(GUARD)  # the broken pool's join blocks, as a stuck one does
    pebbles[0].active = False
    with caplog.at_level(logging.ERROR, logger="quadgait.pool"):
        p.health()
    try:
        assert p.restarts == 3
        assert "the worker pool failed (a worker died while none was computing); starting a new one" in [
            r.getMessage() for r in caplog.records
        ]
        reapers = [t for t in threading.enumerate() if t.name == "quadgait-pool-reaper"]
        assert len(reapers) == 1 and reapers[0].daemon  # a stuck old pool never holds up the server's exit
    finally:
        release.set()


def test_cancellations_add_to_the_stopped_count(made):
    make, pebbles = made
    p = make(workers=1, prefetch=1)
    p.stopped = 5
    running = p.submit_task(divmod, 1, 3)
    waiting = p.submit_task(divmod, 2, 3)
    queued = p.submit_task(divmod, 3, 3)
    pebbles[0].future_of(running.token).set_running_or_notify_cancel()
    p.cancel(queued.token)
    assert p.stopped == 6
    p.cancel(waiting.token)
    assert p.stopped == 7


def test_a_task_handed_back_and_cancelled_while_queued_again_is_answered_cancelled(made):
    make, pebbles = made
    p = make(workers=1, prefetch=1)
    running = p.submit_task(divmod, 1, 3)
    waiting = p.submit_task(divmod, 2, 3)
    pebbles[0].future_of(running.token).set_running_or_notify_cancel()
    p._hand_again([p._running[waiting.token]])  # its pebble pool broke before it started
    assert waiting.running()  # it was handed once: its future cannot be cancelled any more
    p.cancel(waiting.token)
    r = waiting.result(GUARD)
    assert _is_cancelled(r)


def test_cancelling_a_token_the_process_pool_does_not_hold_only_marks_it(made):
    make, pebbles = made
    p = make(workers=1)
    p.cancel(12345)  # a task that already finished, or a job that never reached the pool
    assert p.cancelled[0] == 12345 and p.stopped == 0


def test_a_task_whose_future_the_caller_cancelled_is_skipped_and_the_next_one_handed(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    a = p.submit_task(divmod, 1, 3)
    b = p.submit_task(divmod, 2, 3)
    c = p.submit_task(divmod, 3, 3)
    assert b.cancel()  # the caller gave up on it while it was queued
    pebbles[0].future_of(a.token).set_result(("ok", 1))
    assert [t[0] for t in pebbles[0].tasks()] == [a.token, c.token]


def test_reaping_a_broken_pool_leaves_the_tasks_of_its_replacement_alone(made):
    import threading

    make, pebbles = made
    p = make(workers=2, prefetch=0)
    started = p.submit_task(divmod, 1, 3)
    pebbles[0].future_of(started.token).set_running_or_notify_cancel()
    release = threading.Event()
    pebbles[0].join = lambda: release.wait(GUARD)
    pebbles[0].active = False
    p.health()  # rebuilt; the reaper waits for the old pool to stop
    _wait(lambda: pebbles[0].stopped, "the reaper started")
    fresh = p.submit_task(divmod, 2, 3)  # not started yet, handed to the new pool
    assert [t[0] for t in pebbles[1].tasks()] == [fresh.token]
    pebbles[1].future_of(fresh.token).set_running_or_notify_cancel()  # a worker of the new pool runs it
    release.set()
    _wait(lambda: started.done(), "the old pool's task answered lost")
    assert isinstance(started.result(GUARD)[1], WorkerLostError)
    assert started.token not in p._running  # the lost task is forgotten
    assert not fresh.done() and fresh.token in p._running  # the new pool's task is not lost with it
    assert [t[0] for t in pebbles[1].tasks()] == [fresh.token]  # nor handed a second time


# ---------------------------------------------------------------- the answer after the reports


def test_a_task_with_a_listener_is_answered_once_both_its_answer_and_its_end_marker_came(made):
    make, pebbles = made
    p = make(workers=1, prefetch=1, end_grace=100 * GUARD)  # never the fallback here
    seen: list[tuple] = []
    first = p.submit_task(divmod, 1, 3, on_progress=lambda *r: seen.append(r))
    second = p.submit_task(divmod, 2, 3, on_progress=lambda *r: seen.append(r))
    assert [t[3:] for t in pebbles[0].tasks()] == [(None, True), (None, True)]  # its worker puts the marker
    # the answer first: held until the marker came after the task's reports
    pebbles[0].future_of(first.token).set_result(("ok", 1))
    _wait(lambda: p._ordered[first.token].held is not None, "the answer held")
    assert not first.done() and first.token not in p._running  # the worker is free meanwhile
    timer = p._ordered[first.token].timer
    assert timer.daemon  # a held answer never holds up the server's exit
    p.progress_queue.put((first.token, 0.5, "late"))
    p.progress_queue.put((worker.END, first.token))
    assert first.result(GUARD) == ("ok", 1) and seen == [(first.token, 0.5, "late")]
    assert timer.finished.is_set()  # its fallback is called off, not left to fire
    # the marker first: the answer is given as it comes
    p.progress_queue.put((worker.END, second.token))
    _wait(lambda: p._ordered[second.token].ended, "the marker seen")
    pebbles[0].future_of(second.token).set_result(("ok", 2))
    assert second.done() and second.result() == ("ok", 2)
    assert not p._ordered and not p._listeners
    p.progress_queue.put((worker.END, second.token))  # a marker of no task waiting (answered) is dropped
    p.progress_queue.put((worker.END, -999))
    assert p.submit_task(divmod, 3, 3).token not in p._ordered  # no listener: not waited for


@pytest.mark.parametrize("listens", ["on_part", "on_progress"])
def test_a_jobs_task_waits_for_its_marker_when_the_pool_has_a_listener_for_jobs(made, listens):
    make, pebbles = made
    p = make(workers=1, prefetch=0, end_grace=100 * GUARD, **{listens: lambda *a: None})
    job = p.submit_task(divmod, 1, 3, token=1)  # a job's token: its seq, positive from 1
    other = p.submit_task(divmod, 1, 3)
    assert job.token in p._ordered and other.token not in p._ordered
    assert pebbles[0].tasks()[0][3:] == (None, True)
    pebbles[0].future_of(job.token).set_result(("ok", 1))
    p.progress_queue.put((worker.END, job.token))
    assert job.result(GUARD) == ("ok", 1)
    assert job.token not in p._ordered  # answered: no marker awaited any more (a job has no listener of its own)


def test_a_jobs_task_of_a_pool_without_listeners_waits_for_no_marker(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0)
    job = p.submit_task(divmod, 1, 3, token=1)
    assert job.token not in p._ordered and pebbles[0].tasks()[0][3:] == (None, False)


def test_a_task_with_a_listener_whose_worker_died_or_was_terminated_is_answered_at_once(made):
    make, pebbles = made
    p = make(workers=2, prefetch=0, end_grace=100 * GUARD, cancel_grace=0.01)  # a held answer would hang
    died = p.submit_task(divmod, 1, 3, on_progress=lambda *r: None)
    stopped = p.submit_task(divmod, 2, 3, on_progress=lambda *r: None)
    for f in (died, stopped):
        pebbles[0].future_of(f.token).set_running_or_notify_cancel()
    pebbles[0].future_of(died.token).set_exception(ProcessExpired(-9))
    assert isinstance(died.result(GUARD)[1], WorkerLostError)
    p.cancel(stopped.token)  # it does not stop: its worker is terminated (its future cancelled)
    assert _is_cancelled(stopped.result(GUARD))
    assert pebbles[0].future_of(stopped.token).cancelled()


def test_an_end_marker_that_never_comes_delays_the_answer_by_the_grace_only_and_is_logged(made, caplog):
    make, pebbles = made
    p = make(workers=1, prefetch=0, end_grace=0.05)
    fut = p.submit_task(divmod, 1, 3, on_progress=lambda *r: None)
    with caplog.at_level(logging.WARNING, logger="quadgait.pool"):
        pebbles[0].future_of(fut.token).set_result(("ok", 1))
        assert fut.result(GUARD) == ("ok", 1)
    assert f"task {fut.token}: no end marker within 0.05 s of its answer; answered, its last reports may follow it" in [
        r.getMessage() for r in caplog.records
    ]
    assert not p._ordered


def test_a_held_answer_is_given_when_the_pool_shuts_down(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0, end_grace=100 * GUARD)
    fut = p.submit_task(divmod, 1, 3, on_progress=lambda *r: None)
    pebbles[0].future_of(fut.token).set_result(("ok", 1))
    _wait(lambda: p._ordered[fut.token].held is not None, "the answer held")
    timer = p._ordered[fut.token].timer
    p.shutdown()  # the reader stops: no marker can come any more
    assert fut.result(GUARD) == ("ok", 1)
    assert timer.finished.is_set()  # its fallback called off


# ---------------------------------------------------------------- the channel lock a dead worker holds


class FakeMutex:
    """pebble's ChannelMutex: ``acquire(block, timeout)`` fails while a (dead) worker holds it."""

    def __init__(self, held: bool = False, gone: bool = False) -> None:
        self.held, self.gone = held, gone
        self.acquired: list[tuple] = []
        self.released = 0

    def acquire(self, block: bool = True, timeout: float | None = None) -> bool:
        if self.gone:  # the pool was stopped meanwhile: its semaphores are unlinked
            raise FileNotFoundError("semaphore gone")
        self.acquired.append((block, timeout))
        return not self.held

    def release(self) -> None:
        self.released += 1


def _lock(pebble, mutex) -> None:
    """Puts ``mutex`` where pebble keeps its channel's lock."""
    from types import SimpleNamespace

    channel = SimpleNamespace(mutex=mutex)
    pebble._pool_manager = SimpleNamespace(worker_manager=SimpleNamespace(workers_channel=channel))


def test_the_channel_lock_is_found_where_pebble_keeps_it_and_none_where_it_has_none():
    import multiprocessing as mp
    from types import SimpleNamespace

    import pebble

    from app.pool import _channel_mutex

    pool = pebble.ProcessPool(max_workers=1, context=mp.get_context("spawn"))  # no worker until a task comes
    manager = pool._pool_manager.worker_manager
    manager.create_channels()
    try:
        assert _channel_mutex(pool) is manager.workers_channel.mutex
    finally:
        manager.close_channels()
    assert _channel_mutex(object()) is None
    assert _channel_mutex(SimpleNamespace(_pool_manager=SimpleNamespace())) is None
    assert _channel_mutex(SimpleNamespace(_pool_manager=SimpleNamespace(worker_manager=SimpleNamespace()))) is None
    assert _channel_mutex(FakePebble()) is None


def test_a_free_channel_lock_is_given_back_and_the_pool_kept(made):
    make, pebbles = made
    p = make(workers=1, channel_grace=0.25)
    mutex = FakeMutex()
    _lock(pebbles[0], mutex)
    p._try_channel(pebbles[0])
    assert mutex.acquired == [(True, 0.25)] and mutex.released == 1
    assert len(pebbles) == 1 and p._pebble is pebbles[0] and p.restarts == 0


def test_a_channel_lock_held_past_the_grace_rebuilds_the_pool_and_says_why(made, caplog):
    make, pebbles = made
    p = make(workers=2, channel_grace=0.25)
    mutex = FakeMutex(held=True)
    _lock(pebbles[0], mutex)
    with caplog.at_level(logging.ERROR, logger="quadgait.pool"):
        p._try_channel(pebbles[0])
    assert mutex.acquired == [(True, 0.25)] and mutex.released == 0  # never taken: nothing to give back
    assert len(pebbles) == 2 and p._pebble is pebbles[1] and p.restarts == 2
    assert "a dead worker holds the worker pool's channel lock: starting a new pool" in [
        r.getMessage() for r in caplog.records
    ]
    _wait(lambda: pebbles[0].stopped, "the wedged pool reaped")


def test_a_pool_without_a_channel_lock_or_stopped_meanwhile_is_kept(made):
    make, pebbles = made
    p = make(workers=1)
    p._try_channel(pebbles[0])  # a pebble without the lock (the stand-in has none)
    gone = FakeMutex(gone=True)
    _lock(pebbles[0], gone)
    p._try_channel(pebbles[0])
    assert len(pebbles) == 1 and p._pebble is pebbles[0] and gone.released == 0


def _checks(p) -> list[tuple]:
    """Replaces ``p``'s channel check by a record of (pool, thread name, daemon) of each check."""
    import threading

    seen: list[tuple] = []

    def record(pool) -> None:
        t = threading.current_thread()
        seen.append((pool, t.name, t.daemon))

    p._try_channel = record
    return seen


def _join_checks() -> None:
    import threading

    for t in threading.enumerate():
        if t.name == "quadgait-channel-check":
            t.join(GUARD)


def test_the_channel_is_checked_in_a_daemon_thread_unless_there_is_no_pool_or_it_is_closing(made):
    make, pebbles = made
    p = make(workers=1)
    seen = _checks(p)
    p._check_channel(None)
    p._check_channel(pebbles[0])
    _join_checks()
    assert seen == [(pebbles[0], "quadgait-channel-check", True)]  # a stuck check never holds up the exit
    p._closing = True
    p._check_channel(pebbles[0])
    _join_checks()
    assert len(seen) == 1


def test_a_ready_worker_found_dead_or_a_worker_lost_checks_the_channel_and_nothing_else_does(made):
    import subprocess

    make, pebbles = made
    p = make(workers=2, prefetch=0)
    seen = _checks(p)
    p._ready |= {os.getpid()}
    assert p.ready_workers() == 1
    crashed = p.submit_task(divmod, 1, 3)
    pebbles[0].future_of(crashed.token).set_exception(ValueError("bad"))
    assert crashed.result(GUARD)[0] == "crash"
    _join_checks()
    assert seen == []  # every ready worker alive, a task that raised: the channel is not suspect
    child = subprocess.Popen(["true"])
    child.wait()
    p._ready |= {child.pid}
    assert p.ready_workers() == 1
    _join_checks()
    assert [s[0] for s in seen] == [pebbles[0]]
    lost = p.submit_task(divmod, 2, 3)
    pebbles[0].future_of(lost.token).set_exception(ProcessExpired(-9))
    assert isinstance(lost.result(GUARD)[1], WorkerLostError)
    _join_checks()
    assert [s[0] for s in seen] == [pebbles[0], pebbles[0]]


def test_a_task_with_a_listener_is_answered_at_once_when_no_marker_can_come_any_more(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0, end_grace=100 * GUARD)  # a held answer would hang
    p.progress_queue.put(None)  # the reader thread stops (as at shutdown, or its queue broke): no marker is read
    p._reader.join(GUARD)
    assert not p._reader.is_alive()
    fut = p.submit_task(divmod, 1, 3, on_progress=lambda *r: None)
    pebbles[0].future_of(fut.token).set_result(("ok", 1))
    assert fut.done() and fut.result() == ("ok", 1)


def test_a_task_with_a_listener_handed_again_still_waits_for_its_marker(made):
    make, pebbles = made
    p = make(workers=1, prefetch=0, end_grace=100 * GUARD)
    fut = p.submit_task(divmod, 1, 3, on_progress=lambda *r: None)
    pebbles[0].future_of(fut.token).set_exception(BrokenProcessPool("gave up"))  # it never started: again
    pebbles[0].future_of(fut.token).set_result(("ok", 1))
    _wait(lambda: p._ordered[fut.token].held is not None, "the answer held")
    assert not fut.done()
    p.progress_queue.put((worker.END, fut.token))
    assert fut.result(GUARD) == ("ok", 1)


def test_shutdown_answers_the_held_tasks_only_after_the_reader_relayed_what_was_queued(made):
    import threading

    make, pebbles = made
    p = make(workers=1, prefetch=0, end_grace=100 * GUARD)
    calls: list[tuple] = []
    release = p._release_held

    def recorded() -> None:
        calls.append((threading.current_thread() is p._reader, p._reader.is_alive()))
        release()

    p._release_held = recorded
    seen: list[tuple] = []
    fut = p.submit_task(divmod, 1, 3, on_progress=lambda *r: seen.append(r))
    pebbles[0].future_of(fut.token).set_result(("ok", 1))
    _wait(lambda: p._ordered[fut.token].held is not None, "the answer held")
    p.progress_queue.put((fut.token, 0.5, "last"))
    p.shutdown()
    assert fut.result(GUARD) == ("ok", 1) and seen == [(fut.token, 0.5, "last")]
    assert (True, True) in calls  # the reader's own, as it stops
    assert all(alive is False for own, alive in calls if not own)  # shutdown's, once the reader is done


def test_the_progress_reader_is_a_named_daemon_thread(made):
    make, pebbles = made
    p = make(workers=1)
    assert p._reader.name == "quadgait-progress" and p._reader.daemon  # never holds up the server's exit


def test_the_workers_are_spawned_never_forked(made):
    """The service's process runs threads (uvicorn's, the progress reader, pebble's own): a forked worker would
    inherit the locks they hold at the fork (a logging handler's, the allocator's) and could hang on its first use.
    pebble is handed the pool's context (app.pool._new_pebble), and its queue and cancel slots are made from it."""
    make, _ = made
    assert make()._ctx.get_start_method() == "spawn"


def test_shutdown_does_not_wait_for_a_listener_stuck_in_its_callback(made):
    """The reader is given ``reader_grace`` to relay what was queued before the stop, no more: a stream's listener
    stuck in its callback (its event loop gone) must not hold the service's stop."""
    make, _ = made
    pool = make(reader_grace=0.05)
    inside, release = threading.Event(), threading.Event()

    def stuck(*_report) -> None:
        inside.set()
        release.wait(30.0)

    fut = pool.submit_task(os.getpid, on_progress=stuck)
    pool.progress_queue.put((fut.token, 0.5, "a report"))
    try:
        assert inside.wait(GUARD), "the reader never called the listener"
        stop = threading.Thread(target=pool.shutdown, daemon=True)
        stop.start()
        stop.join(GUARD)  # shutdown waits 0.05 s for the reader
        assert not stop.is_alive(), "shutdown waited for the stuck listener"
    finally:
        release.set()
