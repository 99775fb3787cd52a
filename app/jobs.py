"""Jobs: walks computed in the background, polled, fetched, cancelled; results kept for a while."""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field

FINISHED = ("done", "failed", "cancelled")
MAX_MESSAGES = 50


@dataclass
class Job:
    id: str
    seq: int
    state: str = "queued"
    progress: float = 0.0
    messages: list[str] = field(default_factory=list)
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    result: bytes | None = None
    error: tuple[int, dict] | None = None  # (status, body) of a failed job
    future: object = None

    def status(self) -> dict:
        return {
            "id": self.id,
            "state": self.state,
            "progress": self.progress,
            "messages": list(self.messages),
            "created": self.created,
            "started": self.started,
            "finished": self.finished,
            "error": self.error[1] if self.error else None,
        }


class JobStore:
    """Thread-safe: updated from the event loop, the pool's callbacks and the progress reader."""

    def __init__(self, ttl_seconds: float, max_results: int) -> None:
        self.ttl = ttl_seconds
        self.max_results = max_results
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._by_seq: dict[int, Job] = {}
        self._seq = itertools.count(1)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._jobs)

    def create(self) -> Job:
        with self._lock:
            self._prune()
            job = Job(id=uuid.uuid4().hex, seq=next(self._seq))
            self._jobs[job.id] = job
            self._by_seq[job.seq] = job
            return job

    def get(self, job_id: str) -> Job | None:
        with self._lock:
            self._prune()
            return self._jobs.get(job_id)

    def remove(self, job_id: str) -> None:
        with self._lock:
            job = self._jobs.pop(job_id, None)
            if job is not None:
                self._by_seq.pop(job.seq, None)

    def progress(self, seq: int, fraction: float, message: str) -> None:
        with self._lock:
            job = self._by_seq.get(seq)
            if job is None or job.state in FINISHED:
                return
            if job.state == "queued":
                job.state, job.started = "running", time.time()
            job.progress = max(job.progress, min(1.0, max(0.0, fraction)))
            if message and (not job.messages or job.messages[-1] != message):
                job.messages.append(message)
                del job.messages[:-MAX_MESSAGES]

    def finish(self, job: Job, state: str, result: bytes | None = None, error: tuple[int, dict] | None = None) -> None:
        with self._lock:
            if job.state in FINISHED:
                return
            job.state = state
            job.finished = time.time()
            if job.started is None:
                job.started = job.finished if state != "cancelled" else None
            if state == "done":
                job.progress = 1.0
                job.result = result
            job.error = error
            self._prune()

    def _prune(self) -> None:
        now = time.time()
        finished = [j for j in self._jobs.values() if j.state in FINISHED]
        drop = {j.id for j in finished if now - (j.finished or now) > self.ttl}
        alive = [j for j in finished if j.id not in drop]
        if len(alive) > self.max_results:
            alive.sort(key=lambda j: j.finished or 0.0)
            drop.update(j.id for j in alive[: len(alive) - self.max_results])
        for jid in drop:
            j = self._jobs.pop(jid)
            self._by_seq.pop(j.seq, None)
