"""The service's own failures of a computation, raised and answered like the engine's errors.

A worker that dies under a task, or a task beyond the worker's memory limit, is not the
engine's doing, but it is answered the same way: an :class:`~engine.errors.EngineError` that
carries its evidence, pickles across the worker process boundary and is mapped to its HTTP
status by class in app.errors.
"""

from __future__ import annotations

from engine.errors import EngineError


class WorkerLostError(EngineError):
    """The worker process computing a task died (killed, crashed): 503, retryable.

    Attributes:
        exitcode: the process's exit code (negative: the signal that killed it), or None.
        retryable: always True (the worker is being replaced).
        retry_after: [s] when to retry (the pool's measured drain rate).
    """

    EVIDENCE = ("exitcode", "retryable", "retry_after")

    def __init__(self, exitcode: int | None, retry_after: int) -> None:
        how = f"killed by signal {-exitcode}" if isinstance(exitcode, int) and exitcode < 0 else f"exit code {exitcode}"
        super().__init__(f"the worker computing this request died ({how}); it is being replaced: retry")
        self.exitcode = exitcode
        self.retryable = True
        self.retry_after = retry_after


class MemoryLimitError(EngineError):
    """A task that needs more memory than a worker may use: 507, naming the limit and its setting.

    Attributes:
        limit_bytes: the worker's address-space limit [bytes], or None (the machine's memory).
        setting: the setting that sets it.
    """

    EVIDENCE = ("limit_bytes", "setting")

    def __init__(self, limit_bytes: int | None) -> None:
        mib = f"{limit_bytes / 2**20:.0f} MiB" if limit_bytes else "the machine's memory"
        super().__init__(
            f"the computation needs more memory than a worker may use ({mib}, setting worker_memory_mb):"
            " ask for fewer steps or samples"
        )
        self.limit_bytes = limit_bytes
        self.setting = "worker_memory_mb"
