"""Jobs: walks and identifications computed in the background, polled, fetched, cancelled; results kept for a while.

At most one identification runs per robot (keyed by the robot's model name, the name its model
file has): the store remembers it until its worker has stopped. A walk job whose engine needs
a model the robot lacks *follows* that identification: it shows the identification's progress
(on the first IDENTIFY_SHARE of its bar) and its walk is held (``pending``, with its pool slot)
until the model is there.
"""

from __future__ import annotations

import itertools
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field

FINISHED = ("done", "failed", "cancelled")
MAX_MESSAGES = 50
# share of a first-use walk job's progress bar shown for the identification it waits for: a
# display choice (the identification takes minutes, the walk seconds), not a measurement
IDENTIFY_SHARE = 0.95


@dataclass
class Job:
    id: str
    seq: int
    kind: str = "walk"  # "walk" | "identify"
    robot: str | None = None  # the robot's name in the request
    state: str = "queued"
    progress: float = 0.0
    messages: list[str] = field(default_factory=list)
    created: float = field(default_factory=time.time)
    started: float | None = None
    finished: float | None = None
    result: bytes | None = None
    error: tuple[int, dict] | None = None  # (status, body) of a failed job
    future: object = None
    span: tuple[float, float] = (0.0, 1.0)  # where the job's own progress reports land on its bar
    auto: bool = False  # an identification started by a walk job (first use)
    followers: list = field(default_factory=list)  # walk jobs waiting for this identification
    waiting_on: "Job | None" = None  # the identification this walk job waits for
    pending: object = None  # the held walk (worker args) of a walk job waiting for an identification

    def status(self) -> dict:
        return {
            "id": self.id,
            "kind": self.kind,
            "robot": self.robot,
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
        self._identifying: dict[str, Job] = {}

    def __len__(self) -> int:
        return len(self._jobs)

    def create(self, kind: str = "walk", robot: str | None = None) -> Job:
        with self._lock:
            return self._create(kind, robot)

    def _create(self, kind: str, robot: str | None) -> Job:
        self._prune()
        job = Job(id=uuid.uuid4().hex, seq=next(self._seq), kind=kind, robot=robot)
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
            fraction = min(1.0, max(0.0, fraction))
            lo, hi = job.span
            _advance(job, lo + (hi - lo) * fraction, message)
            for f in job.followers:
                if f.state not in FINISHED:
                    _advance(f, IDENTIFY_SHARE * fraction, f"identifying {job.robot}: {message}" if message else "")

    def unfinished(self) -> list[Job]:
        with self._lock:
            return [j for j in self._jobs.values() if j.state not in FINISHED]

    def note(self, job: Job, message: str) -> None:
        with self._lock:
            _message(job, message)

    # ------------------------------------------------------------------ identifications
    def claim_identification(self, model_name: str, robot: str, auto: bool = False) -> tuple[Job, bool]:
        """(the identification of ``model_name`` still registered, False), or (a new one, True)."""
        with self._lock:
            job = self._identifying.get(model_name)
            if job is not None:
                return job, False
            job = self._create("identify", robot)
            job.auto = auto
            self._identifying[model_name] = job
            return job, True

    def identification(self, model_name: str) -> Job | None:
        with self._lock:
            return self._identifying.get(model_name)

    def end_identification(self, model_name: str, job: Job) -> list[Job]:
        """Forget the identification (its worker has stopped); returns the walk jobs that followed it."""
        with self._lock:
            if self._identifying.get(model_name) is job:
                del self._identifying[model_name]
            followers, job.followers = job.followers, []
            for f in followers:
                f.waiting_on = None
            return followers

    def follow(self, walk: Job, ident: Job, pending) -> bool:
        """Hold ``walk`` (its worker args ``pending``) until ``ident`` ends; False if it has ended."""
        with self._lock:
            if ident.state in FINISHED:
                return False
            walk.pending, walk.waiting_on = pending, ident
            ident.followers.append(walk)
            return True

    def take_pending(self, walk: Job):
        """The held walk, once: whoever takes it submits it or releases its pool slot."""
        with self._lock:
            pending, walk.pending = walk.pending, None
            return pending

    def unfollow(self, walk: Job) -> Job | None:
        """Stop ``walk`` following; returns its identification if that was started for walks and none follows it now."""
        with self._lock:
            ident, walk.waiting_on = walk.waiting_on, None
            if ident is None:
                return None
            ident.followers = [f for f in ident.followers if f is not walk]
            orphan = ident.auto and not ident.followers and ident.state not in FINISHED
            return ident if orphan else None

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

    def _prune(self) -> None:  # under the lock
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


def _advance(job: Job, fraction: float, message: str) -> None:
    if job.state == "queued":
        job.state, job.started = "running", time.time()
    job.progress = max(job.progress, min(1.0, max(0.0, fraction)))
    _message(job, message)


def _message(job: Job, message: str) -> None:
    if message and (not job.messages or job.messages[-1] != message):
        job.messages.append(message)
        del job.messages[:-MAX_MESSAGES]
