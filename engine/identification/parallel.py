"""The identification's pole searches computed on the machine's cores, and the worker count of its pools.

The pole searches of the fit (one per class, axis and number of sections) are most of its fit
time and independent of one another. They run in forked worker processes, one per core, which
inherit what the work needs (the fit's data) instead of receiving it: only an index goes to a
worker and its result comes back. (The data walks run on a batch executor instead,
engine.identification.dataset.make_datasets: the local pool or Ray.)

Serial when one worker is asked for or the caller cannot have children (a daemonic
process). The service's identification jobs run in its pool's (non-daemonic) workers and so
use the cores too; a worker is terminated with its caller (PR_SET_PDEATHSIG), so a
cancelled job (its pool worker ended) leaves none behind.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from typing import Callable, Iterator, Sequence

_JOB: tuple | None = None  # (function, argument tuples) the forked workers inherit


def default_workers() -> int:
    """Worker processes: the cores this process may run on, 1 in a daemonic process (no children allowed)."""
    if mp.current_process().daemon or "fork" not in mp.get_all_start_methods():
        return 1
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def _die_with_parent(parent: int) -> None:
    """Worker start (Linux): be terminated when the caller dies, so that a caller killed mid-way
    (the service cancelling an identification ends its worker) leaves no worker behind."""
    try:
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != parent:  # the caller died before the request took effect
        os._exit(1)


def _run(i: int):
    assert _JOB is not None, "a worker of forked_map runs with the job it was forked with"
    fn, args = _JOB
    return fn(*args[i])


def forked_map(fn: Callable, args: Sequence[tuple], workers: int | None = None) -> Iterator:
    """fn(*a) for every a of ``args``, in order, on ``workers`` forked processes.

    ``fn`` and ``args`` are inherited by the workers, not pickled (a closure is fine); the
    results are pickled back.

    Args:
        workers: processes (None: default_workers()); 1 computes here.
    """
    global _JOB
    n = min(default_workers() if workers is None else workers, len(args))
    if n <= 1:
        for a in args:
            yield fn(*a)
        return
    if _JOB is not None:
        raise RuntimeError("forked_map is not re-entrant")
    _JOB = (fn, list(args))
    pool = ProcessPoolExecutor(
        n, mp_context=mp.get_context("fork"), initializer=_die_with_parent, initargs=(os.getpid(),)
    )
    try:
        futures = [pool.submit(_run, i) for i in range(len(args))]
        for f in futures:
            yield f.result()
    finally:
        # a caller that stops early (cancelled) leaves no queued work behind
        pool.shutdown(wait=True, cancel_futures=True)
        _JOB = None
