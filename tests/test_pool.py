"""The healing worker pool with real worker processes: killed workers, cancellation, the memory limit."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest
import tests_support as support

from app.errors import error_body
from app.failures import MemoryLimitError, WorkerLostError
from app.api.deps import outcome
from app.pool import WorkerPool
from engine.errors import CancelledError

GUARD = 60.0  # [s] a hang guard, never a timing assertion


@pytest.fixture
def pool(request):
    p = WorkerPool("process", getattr(request, "param", 2), queue_bound=8)
    p.start()
    p.warm_up()
    yield p
    p.shutdown()


def wait_for(cond, what: str) -> None:
    support.wait_for(cond, what, GUARD, 0.02)


def test_a_killed_worker_fails_only_its_task_and_is_replaced(pool, tmp_path):
    assert pool.status() == "ok" and pool.ready_workers() == 2
    release = tmp_path / "release"  # both tasks run until it exists: the other one ends only when told
    futs = [pool.submit_task(support.hold, str(release)) for _ in range(2)]
    wait_for(
        lambda: len(pool._running) == 2 and all(t.inner.running() for t in pool._running.values()), "both tasks running"
    )
    victim = sorted(pool._ready)[0]
    os.kill(victim, signal.SIGKILL)
    wait_for(lambda: any(f.done() for f in futs), "the killed worker's task answered")
    release.touch()
    results = [f.result(GUARD) for f in futs]
    lost = [r for r in results if r is not None]
    assert len(lost) == 1 and results.count(None) == 1  # the other worker's task is untouched
    with pytest.raises(WorkerLostError) as e:
        outcome(lost[0])
    status, body = error_body(e.value, "t")
    assert status == 503 and body["type"] == "worker_lost" and body["retryable"] and body["exitcode"] == -signal.SIGKILL
    assert pool.lost == 1
    # the pool works again, and is whole again
    assert isinstance(pool.submit_task(os.getpid).result(GUARD), int)
    wait_for(lambda: pool.status() == "ok", "the pool whole again")
    assert victim not in pool._ready


def test_an_idle_worker_killed_does_not_break_the_pool(pool):
    victim = sorted(pool._ready)[0]
    os.kill(victim, signal.SIGKILL)
    wait_for(lambda: pool.status() == "degraded" or victim not in pool._ready, "the death seen")
    # pebble gives up on a pool whose worker dies while no task runs: the pool is rebuilt
    assert isinstance(pool.submit_task(os.getpid).result(GUARD), int)
    wait_for(lambda: pool.status() == "ok", "the pool whole again")


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_cancel_terminates_a_task_that_never_reports(pool):
    """A task without progress reports (time.sleep) is terminated after the grace; with one
    worker, the next task can only run once that worker was replaced."""
    (old,) = pool._ready
    slow = pool.submit_task(time.sleep, 3600.0)
    wait_for(lambda: all(t.inner.running() for t in pool._running.values()), "the task running")
    pool.cancel(slow.token)
    assert isinstance(slow.result(GUARD)[1], CancelledError)
    pid = pool.submit_task(os.getpid).result(GUARD)
    assert pid != old  # a new worker ran it
    assert pool.lost == 0  # a cancellation is not a lost worker


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_a_queued_task_cancelled_never_runs(pool, tmp_path):
    release = tmp_path / "release"  # the first task runs until the other one is cancelled
    first = pool.submit_task(support.hold, str(release))
    queued = pool.submit_task(os.getpid)
    pool.cancel(queued.token)
    assert queued.cancelled() or isinstance(queued.result(GUARD)[1], CancelledError)
    release.touch()
    assert first.result(GUARD) is None
    (pid,) = pool._ready
    assert pool.submit_task(os.getpid).result(GUARD) == pid  # no worker was replaced for it


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_a_task_waiting_for_a_worker_cancelled_is_answered_at_once_and_never_runs(pool, tmp_path):
    """A task handed to pebble ahead of time (``prefetch``) waits in its channel: cancelled there,
    it is answered before the worker is free, and the worker skips it."""
    mark, release = tmp_path / "ran", tmp_path / "release"
    busy = pool.submit_task(support.hold, str(release))  # runs until the waiting task was answered
    waiting = pool.submit_task(Path.touch, mark)
    wait_for(lambda: pool._running[busy.token].inner.running(), "the first task running")
    assert waiting.token in pool._running and not pool._pending  # handed over, not in the pool's own queue
    pool.cancel(waiting.token)
    assert isinstance(waiting.result(GUARD)[1], CancelledError) and not busy.done()
    release.touch()
    assert busy.result(GUARD) is None
    (pid,) = pool._ready
    assert pool.submit_task(os.getpid).result(GUARD) == pid  # no worker was replaced for it
    assert not mark.exists() and pool.stopped == 1


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_a_task_waiting_for_a_worker_survives_that_workers_death(pool):
    busy = pool.submit_task(time.sleep, 3.0)
    waiting = pool.submit_task(os.getpid)
    wait_for(lambda: pool._running[busy.token].inner.running(), "the first task running")
    assert not pool._running[waiting.token].inner.running()  # waiting in pebble's channel
    (victim,) = pool._ready
    os.kill(victim, signal.SIGKILL)
    assert isinstance(busy.result(GUARD)[1], WorkerLostError)
    pid = waiting.result(GUARD)
    assert isinstance(pid, int) and pid != victim and pool.lost == 1  # the replacement ran it


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_a_task_waiting_for_a_worker_survives_that_worker_dying_in_the_channel_lock(pool, tmp_path):
    """The worker killed while it holds pebble's channel lock (as between acknowledging a task and
    releasing the lock, the window the test above can hit under load): pebble's replacement worker
    waits on that lock for good, so the waiting task runs only on a new pebble pool."""
    from wedged_channel import hold_the_channel_lock

    pool.channel_grace = 0.2
    mark = tmp_path / "held"
    busy = pool.submit_task(hold_the_channel_lock, mark)
    waiting = pool.submit_task(os.getpid)
    wait_for(lambda: mark.exists() and pool._running[busy.token].inner.running(), "the channel lock held")
    (victim,) = pool._ready
    os.kill(victim, signal.SIGKILL)
    assert isinstance(busy.result(GUARD)[1], WorkerLostError)
    pid = waiting.result(GUARD)
    assert isinstance(pid, int) and pid != victim and pool.lost == 1


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_a_task_handed_to_a_pebble_pool_that_breaks_before_it_starts_runs_on_the_next(pool):
    """The only worker killed while idle, a task submitted at once: pebble gives up on its pool
    (no task ran) and fails what it holds, or refuses the task; either way it runs on the new pool."""
    (victim,) = pool._ready
    os.kill(victim, signal.SIGKILL)
    fut = pool.submit_task(os.getpid)
    pid = fut.result(GUARD)
    assert isinstance(pid, int) and pid != victim and pool.lost == 0


def test_the_memory_limit_is_a_507_naming_it_and_the_worker_lives():
    limit = 1536 * 2**20
    p = WorkerPool("process", 1, queue_bound=4, memory_limit=limit)
    p.start()
    try:
        p.warm_up()
        (pid,) = p._ready
        r = p.submit_task(bytearray, 4 * limit).result(GUARD)
        with pytest.raises(MemoryLimitError) as e:
            outcome(r)
        status, body = error_body(e.value, "t")
        assert (
            status == 507
            and body["limit_bytes"] == limit
            and "1536 MiB" in body["detail"]
            and body["setting"] == "worker_memory_mb"
        )
        assert p.submit_task(os.getpid).result(GUARD) == pid
    finally:
        p.shutdown()


def test_retry_after_follows_the_measured_drain_rate():
    p = WorkerPool("thread", 2, queue_bound=4)
    now = 100.0
    p._completions.extend([now + 0.1 * i for i in range(11)])  # 10 completions/s
    p.inflight = 30
    assert p.retry_after() == 3
    p.inflight = 5
    assert p.retry_after() == 1  # at least 1 s (the header is whole seconds)
    p._completions.clear()
    p._completions.extend([now + 2.0 * i for i in range(3)])  # 0.5 completions/s
    assert p.retry_after() == 10


def test_two_thread_pools_in_one_process_keep_their_own_progress_and_cancellations():
    """Each thread pool hands its own channel to its tasks (issue 15: no module global that the
    pool started last would own): a cancellation in one is not seen by the other's task of the same
    token, and a task's progress goes to its own pool's listener."""
    from app.worker import Paths, compute_walk
    from engine.planning.footsteps import plan_walk
    from engine.robots.params import TALOS

    got: dict[str, list] = {"a": [], "b": []}
    a = WorkerPool("thread", 1, queue_bound=4, on_progress=lambda *m: got["a"].append(m))
    b = WorkerPool("thread", 1, queue_bound=4, on_progress=lambda *m: got["b"].append(m))
    a.start()
    b.start()
    try:
        b.cancel(7)  # b's task 7, which a knows nothing of
        plan = plan_walk(TALOS, 1)
        r = a.submit_task(compute_walk, "talos", Paths(), plan, "cart_table", {}, (), None, 7, token=7).result(GUARD)
        assert r[0] == "ok", r
        wait_for(lambda: got["a"], "a's progress report")
        assert got["a"][0][:2] == (7, 0.0) and got["b"] == []
        r = b.submit_task(compute_walk, "talos", Paths(), plan, "cart_table", {}, (), None, 7, token=7).result(GUARD)
        assert r[0] == "error" and isinstance(r[1], CancelledError)  # b's own cancellation holds in b
    finally:
        a.shutdown()
        b.shutdown()


def test_worker_processes_run_at_the_niceness_asked_and_the_server_keeps_its_own():
    """settings.worker_nice: the walks take the CPU the event loop leaves (docs/results.md, service)."""
    own = os.getpriority(os.PRIO_PROCESS, 0)
    p = WorkerPool("process", 1, queue_bound=4, nice=5)
    p.start()
    try:
        p.warm_up()
        pid = p.submit_task(os.getpid).result(GUARD)
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(19, own + 5)
        assert os.getpriority(os.PRIO_PROCESS, 0) == own
    finally:
        p.shutdown()


def _reports_reach_their_listener_before_the_answer(p: WorkerPool) -> None:
    """A task puts its reports, then answers; its listener holds the reader thread on the first report
    until the pool has the answer, so that the answer comes first (what load did): the future is
    completed only once every report the task put reached the listener."""
    n = 3
    answer_in = threading.Event()
    got: list[tuple] = []
    at_answer: list[list] = []

    def listener(*report) -> None:  # the pool's reader thread
        answer_in.wait(GUARD)
        got.append(report)

    token = p.new_token()
    fut = p.submit_task(support.report, token, n, token=token, on_progress=listener)
    fut.add_done_callback(lambda _f: at_answer.append(list(got)))
    # the answer is in: the future completed (the race) or its answer is held for the reports
    wait_for(
        lambda: fut.done() or any(t.held is not None for t in getattr(p, "_ordered", {}).values()),
        "the task's answer in the pool",
    )
    answer_in.set()
    assert fut.result(GUARD) == ("ok", n)
    assert at_answer == [[(token, (i + 1) / n, f"report {i + 1}") for i in range(n)]]
    assert token not in p._listeners and token not in p._ordered


@pytest.mark.parametrize("pool", [1], indirect=True)
def test_a_process_pool_answers_a_task_only_after_its_listener_got_every_report_it_put(pool):
    _reports_reach_their_listener_before_the_answer(pool)


def test_a_thread_pool_answers_a_task_only_after_its_listener_got_every_report_it_put():
    p = WorkerPool("thread", 1, queue_bound=4)
    p.start()
    try:
        _reports_reach_their_listener_before_the_answer(p)
    finally:
        p.shutdown()
