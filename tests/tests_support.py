"""Helpers of the tests that run real servers and worker processes."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(cond, what: str, guard: float = 60.0, every: float = 0.05) -> None:
    """Poll ``cond`` until true; fail after ``guard`` seconds (a hang guard, not a timing assertion)."""
    deadline = time.monotonic() + guard
    while not cond():
        assert time.monotonic() < deadline, f"not {what} within {guard} s"
        time.sleep(every)


def hold(release: str, guard: float = 60.0) -> None:
    """A worker's task that runs until the file ``release`` exists (the test says when it may end,
    instead of a fixed sleep the test would wait out); an error after ``guard`` seconds (a hang guard)."""
    deadline = time.monotonic() + guard
    while not os.path.exists(release):
        if time.monotonic() > deadline:
            raise TimeoutError(f"{release} not created within {guard} s")
        time.sleep(0.01)


def report(token: int, n: int) -> tuple:
    """A worker's task that puts ``n`` progress reports of ``token`` on its pool's queue, then answers
    ("ok", n) at once (the reports may still be on their way when the answer comes)."""
    from app import worker

    queue = worker._channel().progress
    for i in range(n):
        queue.put((token, (i + 1) / n, f"report {i + 1}"))
    return ("ok", n)


def children(pid: int) -> list[int]:
    """Child processes of every thread of ``pid`` (a pool spawns its workers from any thread)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(p) for p in (task / "children").read_text().split()]
        except OSError:
            pass
    return sorted(set(out))


def worker_pids(server_pid: int) -> list[int]:
    """The spawned worker processes of a server (its children running multiprocessing's spawn_main)."""
    out = []
    for k in children(server_pid):
        try:
            cmd = Path(f"/proc/{k}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
            out.append(k)
    return out


@contextmanager
def live_server(guard: float = 120.0, root: Path = ROOT, **settings):
    """(base URL, server pid) of a uvicorn serving the app in a subprocess on a free loopback port,
    with ``settings`` as QUADGAIT_* variables and a temporary model folder; ``root``: the checkout
    whose app it serves (another commit's, for a benchmark against it)."""
    port = free_port()
    env = dict(
        os.environ,
        QUADGAIT_POOL="process",
        QUADGAIT_LOG_LEVEL="warning",
        QUADGAIT_VIEWER_ENABLED="false",
        QUADGAIT_MODEL_DIR=tempfile.mkdtemp(prefix="quadgait-models-"),
        QUADGAIT_STATE_DIR=tempfile.mkdtemp(prefix="quadgait-state-"),  # its jobs.sqlite, not the user's
    )
    env.update({f"QUADGAIT_{k.upper()}": str(v) for k, v in settings.items()})
    proc = subprocess.Popen(
        [sys.executable, "-c", f"from app.main import run; run('127.0.0.1', {port})"],
        cwd=root,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # its own process group: the workers of a server stopped mid-start go with it
    )
    base = f"http://127.0.0.1:{port}"

    def up() -> bool:
        if proc.poll() is not None:
            raise RuntimeError("the server exited")
        try:
            return httpx.get(f"{base}/api/v1/health", timeout=1.0).json()["status"] == "ok"
        except httpx.HTTPError:
            return False

    try:
        wait_for(up, "the server up", guard)
        yield base, proc.pid
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        try:  # what is left of its group: the workers of a server stopped before its lifespan ran
            os.killpg(proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
