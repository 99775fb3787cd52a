"""app/pool.py's behaviour that tests/test_pool.py leaves unchecked (issue 18: the survivors of its
mutation run). Thread pools wherever the behaviour is the pool's own bookkeeping: they start in
milliseconds, so each mutant's run stays short; worker processes only where the process is the point.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import logging
import os
import subprocess
import threading
import time

import pytest

from app import pool as pool_module
from app import worker
from app.failures import WorkerLostError
from app.pool import Busy, WorkerPool, _alive, _answer, _is_cancelled, default_memory_limit, lost_tuple
from engine.errors import CancelledError

GUARD = 10.0  # [s] a hang guard, never a timing assertion


@pytest.fixture
def threads():
    p = WorkerPool("thread", 2, queue_bound=3)
    p.start()
    yield p
    p.shutdown()


def _wait(cond, what: str) -> None:
    import tests_support as support

    support.wait_for(cond, what, GUARD, 0.01)


# ---------------------------------------------------------------- small helpers


def test_busy_names_its_retry_after_in_the_message_and_carries_it():
    e = Busy(7)
    assert e.retry_after == 7
    assert str(e) == "the service is busy; retry after 7 s"


def test_a_lost_worker_answer_is_an_error_tuple_with_the_exit_code_and_retry_after():
    kind, err = lost_tuple(-9, 4)
    assert kind == "error" and isinstance(err, WorkerLostError)
    assert err.exitcode == -9 and err.retry_after == 4 and err.retryable is True


def test_the_default_memory_limit_shares_80_percent_of_the_memory_with_a_1_gib_floor(monkeypatch):
    total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    assert default_memory_limit(2) == max(2**30, int(0.8 * total / 2))
    assert default_memory_limit(0) == max(2**30, int(0.8 * total))  # no division by zero: one worker
    assert default_memory_limit(1) == max(2**30, int(0.8 * total))
    assert default_memory_limit(10**9) == 2**30  # the floor

    def no_sysconf(name):
        raise ValueError(name)

    monkeypatch.setattr(os, "sysconf", no_sysconf)
    assert default_memory_limit(2) == 4 * 2**30  # unknown memory: 4 GiB


def test_a_cancelled_answer_is_recognised_and_only_that():
    assert _is_cancelled(("error", CancelledError("x")))
    assert not _is_cancelled(("error", ValueError("x")))
    assert not _is_cancelled(("ok", CancelledError("x")))
    assert not _is_cancelled(("error",))
    assert not _is_cancelled(["error", CancelledError("x")])  # only the worker's tuple


def test_an_answer_is_set_once_and_the_second_reports_it_lost():
    fut: cf.Future = cf.Future()
    assert _answer(fut, ("ok", 1)) is True
    assert _answer(fut, ("ok", 2)) is False
    assert fut.result() == ("ok", 1)


def test_a_process_is_alive_until_reaped_and_a_zombie_is_not():
    assert _alive(os.getpid())
    child = subprocess.Popen(["true"])
    _wait(lambda: not _alive(child.pid), "the exited child seen as a zombie, not alive")
    child.wait()
    assert not _alive(child.pid)  # reaped: no /proc entry


# ---------------------------------------------------------------- the bound and the Retry-After


def test_reserve_refuses_beyond_the_queue_bound_with_the_retry_after_and_release_frees_a_slot():
    p = WorkerPool("thread", 2, queue_bound=2)
    p.reserve()
    p.reserve()
    assert p.inflight == 2
    with pytest.raises(Busy) as e:
        p.reserve()
    assert e.value.retry_after == p.retry_after() >= 1
    assert p.inflight == 2  # the refused one took no slot
    p.release()
    assert p.inflight == 1
    p.reserve()
    p.release()
    p.release()
    p.release()  # one more release than reserves never goes below 0
    assert p.inflight == 0


def test_the_drain_rate_needs_two_distinct_completions():
    p = WorkerPool("thread", 1, queue_bound=4)
    assert p.drain_rate() is None
    p._completions.append(5.0)
    assert p.drain_rate() is None
    p._completions.append(5.0)  # two at the same instant: no rate
    assert p.drain_rate() is None
    p._completions.append(7.0)
    assert p.drain_rate() == pytest.approx(2 / 2.0)  # 2 intervals over 2 s


def test_without_a_drain_rate_the_retry_after_uses_the_mean_walk_time_per_worker():
    p = WorkerPool("thread", 2, queue_bound=100)
    p.inflight = 40
    assert p.retry_after() == 1  # no walk measured: 50 ms per walk, 2 workers -> 40 tasks in 1 s
    p._durations.extend([1.0, 3.0])  # mean 2 s, 2 workers: 1 task/s
    assert p.retry_after() == 40
    p.inflight = 0
    assert p.retry_after() == 1  # never 0
    p._durations.clear()
    p._durations.extend([0.0, 0.0])  # the mean is floored at 1 ms: 2000 tasks/s
    p.inflight = 4001
    assert p.retry_after() == 3


# ---------------------------------------------------------------- tasks on a thread pool


def test_a_thread_pool_is_ok_with_all_its_workers_ready(threads):
    assert threads.ready_workers() == 2
    assert threads.health() == ("ok", 2)
    assert threads.status() == "ok"


def test_a_thread_pools_workers_are_named_after_it(threads):
    import threading

    name = threads.submit_task(lambda: ("ok", threading.current_thread().name)).result(GUARD)[1]
    assert name.startswith("quadgait-worker_")


def test_new_tokens_are_negative_and_never_repeat(threads):
    a, b = threads.new_token(), threads.new_token()
    assert a < 0 and b < 0 and a != b


def test_submit_runs_the_walk_under_the_jobs_seq_and_frees_its_slot(threads, monkeypatch):
    seen = []

    def walk(*args):
        seen.append(args)
        return ("ok", "pattern")

    monkeypatch.setattr(worker, "compute_walk", walk)
    threads.reserve()
    fut = threads.submit("talos", 41)
    assert fut.result(GUARD) == ("ok", "pattern")
    assert fut.token == 41 and seen == [("talos", 41)]
    _wait(lambda: threads.inflight == 0, "the slot released")
    assert len(threads._durations) == 1  # a walk is timed
    fut = threads.submit("talos", None)  # no seq: a token of its own
    assert fut.result(GUARD)[0] == "ok" and fut.token < 0
    fut = threads.submit()  # no arguments at all
    assert fut.result(GUARD)[0] == "ok" and fut.token < 0


def test_run_reserves_a_slot_awaits_the_answer_and_releases_it(threads, monkeypatch):
    monkeypatch.setattr(worker, "compute_walk", lambda *a: ("ok", a))
    assert asyncio.run(threads.run("x", 3)) == ("ok", ("x", 3))
    _wait(lambda: threads.inflight == 0, "the slot released")

    def broken(*args, **kw):
        raise RuntimeError("submit failed")

    monkeypatch.setattr(threads, "submit", broken)
    with pytest.raises(RuntimeError, match="submit failed"):
        asyncio.run(threads.run("x", 4))
    assert threads.inflight == 0  # a failed submit gives its slot back

    threads.inflight = threads.queue_bound
    with pytest.raises(Busy):
        asyncio.run(threads.run("x", 5))


def test_a_task_that_raises_answers_a_crash_naming_the_exception(threads):
    def boom():
        raise ValueError("bad thing")

    kind, text = threads.submit_task(boom).result(GUARD)
    assert (kind, text) == ("crash", "ValueError: bad thing\n")  # no remote traceback in a thread


def test_only_timed_tasks_that_answer_ok_feed_the_walk_durations(threads):
    threads.submit_task(lambda: ("ok", 1)).result(GUARD)
    threads.submit_task(lambda: ("error", ValueError())).result(GUARD)
    threads.submit_task(lambda: ("error", ValueError()), timed=True).result(GUARD)
    _wait(lambda: len(threads._completions) == 3, "three completions counted")
    assert len(threads._durations) == 0
    t0 = time.perf_counter()
    threads.submit_task(lambda: ("ok", 1), timed=True).result(GUARD)
    _wait(lambda: len(threads._durations) == 1, "the timed ok task measured")
    assert len(threads._completions) == 4 and 0.0 <= threads._durations[0] <= time.perf_counter() - t0
    assert all(isinstance(c, float) for c in threads._completions)  # monotonic instants: a drain rate
    assert threads.drain_rate() is None or threads.drain_rate() > 0


def test_a_tasks_progress_goes_to_its_own_listener_which_is_dropped_when_it_is_done(threads):
    seen_own, seen_pool = [], []
    threads.on_progress = lambda *m: seen_pool.append(m)

    def task():
        threads.progress_queue.put((token, 0.5, "half"))
        _wait(lambda: seen_own, "the report relayed")
        return ("ok", None)

    token = threads.new_token()
    fut = threads.submit_task(task, token=token, on_progress=lambda *m: seen_own.append(m))
    assert fut.result(GUARD) == ("ok", None)
    assert seen_own == [(token, 0.5, "half")] and seen_pool == []
    assert token not in threads._listeners
    threads.progress_queue.put((token, 1.0, "after"))  # no listener now: the pool's
    _wait(lambda: seen_pool, "the pool's listener")
    assert seen_pool == [(token, 1.0, "after")]


def test_a_thread_pools_task_with_a_listener_puts_its_end_marker_and_is_answered_after_its_reports():
    p = WorkerPool("thread", 1, queue_bound=3, end_grace=100 * GUARD)  # without the marker: a hang
    p.start()
    try:
        seen = []

        def task():
            p.progress_queue.put((token, 0.5, "half"))
            return ("ok", None)

        token = p.new_token()
        fut = p.submit_task(task, token=token, on_progress=lambda *m: seen.append(m))
        assert fut.result(GUARD) == ("ok", None) and seen == [(token, 0.5, "half")]
    finally:
        p.shutdown()


def test_a_failing_progress_callback_is_logged_and_the_reader_goes_on(threads, caplog):
    got = []

    def bad(*m):
        raise RuntimeError("listener broke")

    threads.on_progress = bad
    with caplog.at_level(logging.ERROR, logger="quadgait.pool"):
        threads.progress_queue.put((1, 0.1, "a"))
        threads.on_part = lambda seq, data: got.append((seq, data))
        threads.progress_queue.put((worker.PART, 9, b"{}"))
        _wait(lambda: got, "the part after a failed progress callback")
    assert got == [(9, b"{}")]
    assert any(r.getMessage() == "progress callback" for r in caplog.records)


def test_a_part_goes_to_on_part_unless_its_task_has_a_listener_and_a_failing_on_part_is_logged(threads, caplog):
    got = []
    threads.on_part = lambda seq, data: got.append((seq, data))
    threads._listeners[5] = lambda *m: None  # a stream's task: its part has no reader
    threads.progress_queue.put((worker.PART, 5, b"x"))
    threads.progress_queue.put((worker.PART, 6, b"y"))
    _wait(lambda: got, "the job's part")
    assert got == [(6, b"y")]

    def bad(seq, data):
        raise RuntimeError("part broke")

    threads.on_part = bad
    seen = []
    threads.on_progress = lambda *m: seen.append(m)
    with caplog.at_level(logging.ERROR, logger="quadgait.pool"):
        threads.progress_queue.put((worker.PART, 7, b"z"))
        threads.progress_queue.put((8, 0.25, "next"))
        _wait(lambda: seen, "the report after a failed part callback")
    assert seen == [(8, 0.25, "next")]
    assert any(r.getMessage() == "result part callback" for r in caplog.records)


def test_a_ready_message_is_no_progress_report(threads):
    seen = []
    threads.on_progress = lambda *m: seen.append(m)
    threads.progress_queue.put((worker.READY, os.getpid(), ""))
    threads.progress_queue.put((3, 0.5, ""))
    _wait(lambda: seen, "the report after the ready message")
    assert seen == [(3, 0.5, "")]
    assert threads._ready == {os.getpid()}


def test_a_cancelled_token_answers_a_cancelled_thread_task_without_running_it(threads):
    ran = []
    token = threads.new_token()
    threads.cancel(token)
    r = threads.submit_task(lambda: ran.append(1) or ("ok", 1), token=token).result(GUARD)
    assert _is_cancelled(r) and ran == []
    assert threads.stopped == 1  # counted as stopped
    assert threads._cancel_pos == 1 and threads.cancelled[0] == token


def test_cancellations_fill_the_shared_slots_in_a_ring():
    p = WorkerPool("thread", 1, queue_bound=1)
    p.start()
    try:
        for t in range(worker.CANCEL_SLOTS + 2):
            p.cancel(1000 + t)
        assert p.cancelled[0] == 1000 + worker.CANCEL_SLOTS
        assert p.cancelled[1] == 1001 + worker.CANCEL_SLOTS
        assert p.cancelled[2] == 1002
    finally:
        p.shutdown()


def test_a_fresh_pool_clears_its_cancel_slots(threads):
    assert list(threads.cancelled[:]) == [0] * worker.CANCEL_SLOTS


def test_the_thread_pool_warms_up_the_robot_it_was_given(monkeypatch):
    seen = []
    monkeypatch.setattr(worker, "warm_up", lambda *a: seen.append(a))
    p = WorkerPool("thread", 1, queue_bound=1, warm=("g1", "paths"))
    p.start()
    try:
        p.warm_up()
        assert seen == [("g1", "paths")]
        p.warm = None
        p.warm_up()
        assert seen[-1] == ("talos",)
    finally:
        p.shutdown()


def test_shutdown_stops_the_progress_reader(threads):
    threads.shutdown()
    threads._reader.join(GUARD)
    assert not threads._reader.is_alive()


def test_a_thread_pool_runs_its_workers_tasks_at_once_and_shutdown_waits_for_them_and_drops_the_queued():
    """workers=1: a second task waits for the first; shutdown waits for the running one to end and answers
    the one still queued as cancelled without running it (start's pool size, shutdown's wait and
    cancel_futures)."""
    p = WorkerPool("thread", 1, queue_bound=3)
    p.start()
    gate, started, ran = threading.Event(), threading.Event(), []

    def first():
        started.set()
        gate.wait(GUARD)
        ran.append("first")
        return ("ok", 1)

    def second():
        ran.append("second")
        return ("ok", 2)

    a, b = p.submit_task(first), p.submit_task(second)
    try:
        assert started.wait(GUARD)
        closing = threading.Thread(target=p.shutdown)
        closing.start()
        closing.join(0.3)  # a guard: with the first task held, shutdown cannot have returned
        assert closing.is_alive() and ran == []  # one worker: the second has not started either
    finally:
        gate.set()
    closing.join(GUARD)
    assert not closing.is_alive()
    assert a.result(GUARD) == ("ok", 1) and ran == ["first"]  # shutdown waited for it, the second never ran
    assert _is_cancelled(b.result(GUARD))


# ---------------------------------------------------------------- a process pool's queue (no worker needed)


def _queue_only_process_pool() -> WorkerPool:
    """A started process pool whose pebble pool is stopped and dropped: its tasks stay queued, as when every
    worker is busy."""
    p = WorkerPool("process", 1, queue_bound=4)
    p.start()
    real, p._pebble = p._pebble, None
    real.stop()
    real.join()
    p.workers = 0
    p.prefetch = 0
    return p


def test_a_shut_down_process_pool_refuses_new_tasks_and_answers_the_queued_as_stopping():
    p = _queue_only_process_pool()
    try:
        fut = p.submit_task(time.sleep, 0.0)
        assert not fut.done()
        p.shutdown()
        r = fut.result(GUARD)
        assert _is_cancelled(r) and str(r[1]) == "the service is stopping"
        with pytest.raises(RuntimeError, match="^the pool is shut down$"):
            p.submit_task(time.sleep, 0.0)
    finally:
        p._closing = True


def test_a_queued_process_task_cancelled_is_answered_cancelled_and_counted():
    p = _queue_only_process_pool()
    try:
        fut = p.submit_task(time.sleep, 0.0)
        p.cancel(fut.token)
        assert fut.cancelled() or _is_cancelled(fut.result(GUARD))
        assert p.stopped == 1 and len(p._pending) == 0
    finally:
        p.shutdown()


def test_the_drain_rate_of_exactly_two_completions_and_of_a_tie_at_the_end():
    p = WorkerPool("thread", 1, queue_bound=4)
    p._completions.extend([5.0, 7.0])
    assert p.drain_rate() == pytest.approx(1 / 2.0)  # two completions are enough
    p._completions.clear()
    p._completions.extend([5.0, 7.0, 7.0])  # the last two at the same instant: the window still spans 2 s
    assert p.drain_rate() == pytest.approx(2 / 2.0)


def test_submit_takes_the_jobs_seq_from_the_last_argument(threads, monkeypatch):
    monkeypatch.setattr(worker, "compute_walk", lambda *a: ("ok", a))
    fut = threads.submit("talos", "paths", "plan", 43)
    assert fut.token == 43 and fut.result(GUARD) == ("ok", ("talos", "paths", "plan", 43))


def test_a_rebuild_is_only_of_the_pool_that_broke_and_never_while_closing():
    p = WorkerPool("process", 1, queue_bound=4)
    p.start()
    try:
        current = p._pebble
        p._rebuild(object())  # a pool this one has already replaced
        assert p._pebble is current and p.restarts == 0
        p._closing = True
        p._rebuild(current)  # shutting down: no new pool
        assert p._pebble is current and p.restarts == 0
    finally:
        p._closing = False
        p.shutdown()


def test_terminate_leaves_an_answered_task_alone_and_otherwise_cancels_its_worker_and_says_so(caplog):
    from app.pool import _Task

    p = WorkerPool("thread", 1, queue_bound=4, cancel_grace=0.25)
    p.restarts = 3
    done: cf.Future = cf.Future()
    done.set_result(("ok", 1))
    p._terminate(_Task(time.sleep, (), 5, False, cf.Future(), inner=done))
    assert p.restarts == 3 and not done.cancelled()
    running: cf.Future = cf.Future()
    with caplog.at_level(logging.INFO, logger="quadgait.pool"):
        p._terminate(_Task(time.sleep, (), 5, False, cf.Future(), inner=running))
    assert running.cancelled() and p.restarts == 4
    assert "task 5 did not stop within 0.25 s of its cancellation: terminating its worker" in [
        r.getMessage() for r in caplog.records
    ]
    p._terminate(_Task(time.sleep, (), 6, False, cf.Future(), inner=None))  # not handed yet: nothing to stop
    assert p.restarts == 4


def test_the_listeners_given_to_the_pool_receive_its_reports_and_parts():
    reports, parts = [], []
    p = WorkerPool(
        "thread", 1, queue_bound=2, on_progress=lambda *m: reports.append(m), on_part=lambda *m: parts.append(m)
    )
    p.start()
    try:

        def task():
            worker._progress(21)(0.5, "half")  # the engine's progress callback, through the task's channel
            return ("ok", None)

        assert p.submit_task(task).result(GUARD) == ("ok", None)
        p.progress_queue.put((worker.PART, 21, b"{}"))
        _wait(lambda: reports and parts, "the report and the part")
        assert reports == [(21, 0.5, "half")] and parts == [(21, b"{}")]
    finally:
        p.shutdown()


def test_the_retry_after_uses_the_last_50_walks_and_the_drain_rate_the_last_completions():
    p = WorkerPool("thread", 1, queue_bound=100)
    p._durations.extend([100.0] * 50 + [1.0] * 50)  # the older walks have left the window
    p.inflight = 10
    assert p.retry_after() == 10
    p._completions.extend([float(i) for i in range(10)])  # 1 completion/s, then
    p._completions.extend([10.0 + 0.1 * i for i in range(pool_module.DRAIN_WINDOW)])  # 10/s: the window
    assert p.drain_rate() == pytest.approx(10.0)


def test_run_task_puts_its_end_marker_only_when_asked_and_leaves_no_channel_behind(monkeypatch):
    import queue

    q: queue.SimpleQueue = queue.SimpleQueue()
    ch = worker.Channel(q, None, None)  # no cancel slots: nothing reads as cancelled
    assert worker.run_task(5, divmod, (7, 3), ch) == (2, 1)  # no marker unless asked
    assert worker.run_task(6, divmod, (7, 3), ch, False) == (2, 1)
    assert q.empty()
    assert worker.run_task(7, divmod, (7, 3), ch, True) == (2, 1)
    assert q.get_nowait() == (worker.END, 7) and q.empty()
    assert worker._channel() is None and not worker.is_cancelled(7)  # the thread holds no task's channel after
    monkeypatch.setattr(worker, "_process_channel", ch)  # a worker process: its own channel when none is given
    seen = []
    worker.run_task(8, lambda: seen.append(worker._channel()), (), None, True)
    assert seen == [ch] and q.get_nowait() == (worker.END, 8)
    monkeypatch.setattr(worker, "_process_channel", None)  # no channel at all: no marker, no error
    assert worker.run_task(9, divmod, (7, 3), None, True) == (2, 1)
