"""engine.identification.parallel's contract (issue 18: forked_map, default_workers and _die_with_parent
were read only through a fit on two processes): results in order, computed in forked workers that
inherit a closure and die with their caller, serially here when one worker is asked for or allowed,
never re-entered. Forks of this process only; a few tens of milliseconds."""

from __future__ import annotations

import ctypes
import os
import signal
from types import SimpleNamespace

import pytest

from engine.identification import parallel

PR_GET_PDEATHSIG = 2


def _death_signal() -> int:
    value = ctypes.c_int(-1)
    ctypes.CDLL(None, use_errno=True).prctl(PR_GET_PDEATHSIG, ctypes.byref(value))
    return value.value


def test_one_worker_computes_here_in_order(monkeypatch):
    seen = []
    out = list(parallel.forked_map(lambda a, b: seen.append(a) or (a * b, os.getpid()), [(1, 2), (3, 4), (5, 6)], 1))
    assert [v for v, _ in out] == [2, 12, 30] and {pid for _, pid in out} == {os.getpid()}
    assert seen == [1, 3, 5]  # run in this process: its side effects are seen
    # more workers than tasks: as many as tasks, so one task is computed here too
    ((value, pid),) = parallel.forked_map(lambda a: (a, os.getpid()), [(7,)], 4)
    assert (value, pid) == (7, os.getpid())
    assert list(parallel.forked_map(lambda a: a, [], 3)) == []
    # no worker count: default_workers(), here one
    monkeypatch.setattr(parallel, "default_workers", lambda: 1)
    assert list(parallel.forked_map(lambda a: (a, os.getpid()), [(1,), (2,)])) == [(1, os.getpid()), (2, os.getpid())]


def test_several_workers_are_forked_inherit_the_closure_die_with_the_caller_and_answer_in_order():
    secret = {"k": 10}  # a closure over unpicklable state: inherited by the fork, not sent

    def work(i):
        return i + secret["k"], os.getpid(), os.getppid(), _death_signal()

    out = list(parallel.forked_map(work, [(i,) for i in range(5)], 2))
    assert [v for v, *_ in out] == [10, 11, 12, 13, 14]
    pids = {pid for _, pid, _, _ in out}
    assert os.getpid() not in pids and 1 <= len(pids) <= 2
    assert {ppid for _, _, ppid, _ in out} == {os.getpid()}
    assert {sig for *_, sig in out} == {int(signal.SIGTERM)}  # PR_SET_PDEATHSIG: ended with the caller
    assert parallel._JOB is None  # released for the next map


def test_a_map_inside_a_map_is_refused(monkeypatch):
    monkeypatch.setattr(parallel, "_JOB", (len, [()]))
    with pytest.raises(RuntimeError) as e:
        next(parallel.forked_map(lambda a: a, [(1,), (2,)], 2))
    assert str(e.value) == "forked_map is not re-entrant"
    assert parallel._JOB == (len, [()])  # the running map's job untouched


def test_a_worker_asks_to_be_ended_with_its_caller():
    """In this process (so that the call is seen here): the death signal set, and the process goes on
    because its parent is the one named. The signal is put back as it was."""
    before = _death_signal()
    try:
        assert parallel._die_with_parent(os.getppid()) is None
        assert _death_signal() == int(signal.SIGTERM)
    finally:
        ctypes.CDLL(None, use_errno=True).prctl(1, before)  # PR_SET_PDEATHSIG
    assert _death_signal() == before


def _exit_code_of_child_watching(parent_of) -> int:
    """The exit code of a forked child that calls _die_with_parent(parent_of()) and then exits with 7."""
    pid = os.fork()
    if pid == 0:
        try:
            parallel._die_with_parent(parent_of())
        finally:
            os._exit(7)
    _, status = os.waitpid(pid, 0)
    return os.waitstatus_to_exitcode(status)


def test_a_worker_whose_caller_is_gone_exits_at_once():
    assert _exit_code_of_child_watching(os.getpid) == 1  # its "parent" is a process that is not its parent
    assert _exit_code_of_child_watching(os.getppid) == 7  # its real parent: it goes on


def test_the_default_workers_are_this_process_s_cores_or_one_where_no_child_may_be_forked(monkeypatch):
    assert parallel.default_workers() == len(os.sched_getaffinity(0))
    monkeypatch.setattr(parallel.os, "sched_getaffinity", lambda pid: {0, 1, 2})
    assert parallel.default_workers() == 3
    monkeypatch.setattr(parallel.mp, "get_all_start_methods", lambda: ["spawn"])
    assert parallel.default_workers() == 1
    monkeypatch.undo()
    monkeypatch.setattr(parallel.mp, "current_process", lambda: SimpleNamespace(daemon=True))
    assert parallel.default_workers() == 1


def test_the_workers_are_gone_when_the_map_returns():
    """The pool is shut down waiting for its workers: none outlives the map (nor holds the CPU after it)."""
    import multiprocessing as mp

    assert list(parallel.forked_map(lambda i: i * i, [(i,) for i in range(4)], 2)) == [0, 1, 4, 9]
    assert mp.active_children() == []
