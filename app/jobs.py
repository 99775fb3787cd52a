"""Jobs: walks and identifications computed in the background, polled, fetched, cancelled; results kept for a while.

At most one identification runs per robot (keyed by the robot's model name, the name its model
file has): the store remembers it until its worker has stopped. A walk job whose engine needs
a model the robot lacks *follows* that identification: it shows the identification's progress
(on the first IDENTIFY_SHARE of its bar) and its walk is held (``pending``, with its pool slot)
until the model is there.

Jobs persist (``JobStore(db_path=...)``: SQLite, stdlib sqlite3, in the service's data folder):
each job is written when created and when it finishes, so a finished job's state and result
are there for its TTL after a restart, and a job that was queued or running when the service
stopped comes back ``failed`` with the reason ``interrupted`` (never vanishes). Progress
messages of a running job are not written (it cannot survive the restart anyway).
"""

from __future__ import annotations

import itertools
import json
import sqlite3
import threading
import time
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

FINISHED = ("done", "failed", "cancelled")
MAX_MESSAGES = 50
# share of a first-use walk job's progress bar shown for the identification it waits for: a
# display choice (the identification takes minutes, the walk seconds), not a measurement
IDENTIFY_SHARE = 0.95
INTERRUPTED = 503  # the status of a job the service stopped under: retryable, as a lost worker's
SCHEMA = """CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY, seq INTEGER NOT NULL, kind TEXT NOT NULL, robot TEXT, state TEXT NOT NULL,
    progress REAL NOT NULL, messages TEXT NOT NULL, created REAL NOT NULL, started REAL, finished REAL,
    result BLOB, error_status INTEGER, error_body TEXT)"""
COLUMNS = (
    "id, seq, kind, robot, state, progress, messages, created, started, finished, result, error_status, error_body"
)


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
    pattern: bytes | None = None  # a walk's engine pattern, sent ahead of its whole body (not persisted)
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
            "parts": ["pattern"] if self.pattern is not None and self.state not in FINISHED else [],
        }


class JobStore:
    """Thread-safe: updated from the event loop, the pool's callbacks and the progress reader.

    Args:
        ttl_seconds: how long a finished job is kept [s].
        max_results: how many finished jobs are kept.
        db_path: the SQLite file the jobs persist in (None: in memory only).
    """

    def __init__(self, ttl_seconds: float, max_results: int, db_path: str | Path | None = None) -> None:
        self.ttl = ttl_seconds
        self.max_results = max_results
        self._jobs: OrderedDict[str, Job] = OrderedDict()
        self._by_seq: dict[int, Job] = {}
        self._lock = threading.Lock()
        self._identifying: dict[str, Job] = {}
        self._db: sqlite3.Connection | None = None
        last_seq = 0
        if db_path is not None:
            Path(db_path).parent.mkdir(parents=True, exist_ok=True)
            # one connection shared by the threads, every use under self._lock
            self._db = sqlite3.connect(str(db_path), check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute(SCHEMA)
            last_seq = self._load()
        self._seq = itertools.count(last_seq + 1)

    def _load(self) -> int:
        """The jobs of the previous runs: unfinished ones failed as interrupted; returns the last sequence number."""
        now = time.time()
        rows = self._db.execute(f"SELECT {COLUMNS} FROM jobs ORDER BY created").fetchall()
        last = 0
        for jid, seq, kind, robot, state, progress, messages, created, started, finished, result, est, ebody in rows:
            last = max(last, seq)
            job = Job(
                id=jid,
                seq=seq,
                kind=kind,
                robot=robot,
                state=state,
                progress=progress,
                messages=json.loads(messages),
                created=created,
                started=started,
                finished=finished,
                result=result,
                error=(est, json.loads(ebody)) if est is not None else None,
            )
            if job.state not in FINISHED:
                was = job.state
                job.state, job.finished = "failed", now
                job.error = interrupted_error(was)
                _message(job, "interrupted: the service stopped")
                self._save(job)
            self._jobs[job.id] = job
            self._by_seq[job.seq] = job
        self._prune()
        return last

    def _save(self, job: Job) -> None:  # under the lock (or before the store is shared)
        if self._db is None:
            return
        est, ebody = (job.error[0], json.dumps(job.error[1])) if job.error else (None, None)
        self._db.execute(
            f"INSERT OR REPLACE INTO jobs ({COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                job.id,
                job.seq,
                job.kind,
                job.robot,
                job.state,
                job.progress,
                json.dumps(job.messages),
                job.created,
                job.started,
                job.finished,
                job.result,
                est,
                ebody,
            ),
        )

    def _delete(self, ids) -> None:  # under the lock
        if self._db is not None and ids:
            self._db.executemany("DELETE FROM jobs WHERE id = ?", [(i,) for i in ids])

    def close(self) -> None:
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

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
        self._save(job)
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
                self._delete([job.id])

    def progress(self, seq: int, fraction: float, message: str) -> None:
        with self._lock:
            job = self._by_seq.get(seq)
            if job is None or job.state in FINISHED:
                return
            fraction = min(1.0, max(0.0, fraction))
            lo, hi = job.span
            queued = job.state == "queued"
            _advance(job, lo + (hi - lo) * fraction, message)
            if queued:
                self._save(job)  # it started: what a restart reports it was doing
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

    def part(self, seq: int, data: bytes) -> None:
        """A walk job's engine pattern (JSON bytes) before its whole body: ``GET /jobs/{id}/result?part=pattern``."""
        with self._lock:
            job = self._by_seq.get(seq)
            if job is not None and job.state not in FINISHED:
                job.pattern = data

    def finish(self, job: Job, state: str, result: bytes | None = None, error: tuple[int, dict] | None = None) -> None:
        with self._lock:
            if job.state in FINISHED:
                return
            job.pattern = None  # the result supersedes it
            job.state = state
            job.finished = time.time()
            if job.started is None:
                job.started = job.finished if state != "cancelled" else None
            if state == "done":
                job.progress = 1.0
                job.result = result
            job.error = error
            self._save(job)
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
        self._delete(drop)


def interrupted_error(was: str) -> tuple[int, dict]:
    """The error of a job the service stopped under (at a shutdown, or found unfinished at the start)."""
    return (
        INTERRUPTED,
        {
            "detail": f"interrupted: the service stopped while this job was {was}; submit it again",
            "reason": "interrupted",
            "retryable": True,
        },
    )


def _advance(job: Job, fraction: float, message: str) -> None:
    if job.state == "queued":
        job.state, job.started = "running", time.time()
    job.progress = max(job.progress, min(1.0, max(0.0, fraction)))
    _message(job, message)


def _message(job: Job, message: str) -> None:
    if message and (not job.messages or job.messages[-1] != message):
        job.messages.append(message)
        del job.messages[:-MAX_MESSAGES]
