"""Helpers of the tests that run real servers and worker processes."""

from __future__ import annotations

import socket
import time
from pathlib import Path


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


def worker_pids(server_pid: int) -> list[int]:
    """The spawned worker processes of a server (its children running multiprocessing's spawn_main)."""
    out = []
    for task in Path(f"/proc/{server_pid}/task").glob("*"):
        try:
            kids = [int(p) for p in (task / "children").read_text().split()]
        except OSError:
            continue
        for k in kids:
            try:
                cmd = Path(f"/proc/{k}/cmdline").read_bytes()
            except OSError:
                continue
            if b"spawn_main" in cmd and b"resource_tracker" not in cmd:
                out.append(k)
    return sorted(set(out))
