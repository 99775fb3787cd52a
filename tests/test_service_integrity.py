"""Service integrity with real processes: a killed worker, cancellation that cancels, a client that leaves.

A uvicorn server with ONE worker process (so the busy worker is the only one, and a task can
only run once the one before it has stopped), on a free loopback port.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import httpx
import pytest

from tests_support import live_server, wait_for, worker_pids

pytestmark = pytest.mark.slow  # a live server in a subprocess, workers killed and replaced

API = "/api/v1"
LONG = {
    "engine": "offline",
    "walk": {"steps": 190, "stride": 0.2},
}  # seconds of Gauss-Newton iterations (a 40-step walk can end within 1 s)
SHORT = {"engine": "cart_table", "walk": {"steps": 2}}
GUARD = 120.0  # [s] hang guard, never a timing assertion


@pytest.fixture(scope="module")
def server():
    with live_server(GUARD, workers=1) as srv:
        yield srv


def health(base: str) -> dict:
    return httpx.get(f"{base}{API}/health", timeout=10).json()


def busy(base: str) -> bool:
    return health(base)["inflight"] >= 1


def test_sigkill_of_a_busy_worker_is_a_503_then_walks_succeed_again(server):
    base, pid = server
    answer: dict = {}

    def long_walk():
        answer["r"] = httpx.post(f"{base}{API}/walks", json=LONG, timeout=GUARD)

    t = threading.Thread(target=long_walk)
    t.start()
    wait_for(lambda: busy(base), "the walk started", GUARD)
    time.sleep(0.3)  # the worker has taken it
    (victim,) = worker_pids(pid)
    os.kill(victim, signal.SIGKILL)
    t.join(GUARD)
    r = answer["r"]
    assert r.status_code == 503, r.text
    body = r.json()
    assert body["type"] == "worker_lost" and body["retryable"] is True and int(r.headers["Retry-After"]) >= 1
    assert health(base)["status"] == "degraded"  # its replacement is still starting
    # walks succeed again (bench/bench_service.py measures how soon)
    wait_for(
        lambda: httpx.post(f"{base}{API}/walks", json=SHORT, timeout=GUARD).status_code == 200,
        "a walk answered 200",
        GUARD,
    )
    wait_for(lambda: health(base)["status"] == "ok", "the pool whole again", GUARD)
    assert health(base)["workers_lost"] >= 1 and victim not in worker_pids(pid)


def test_a_client_that_disconnects_stops_its_walk(server):
    base, _ = server
    wait_for(lambda: health(base)["status"] == "ok", "the pool whole", GUARD)
    before = health(base)["tasks_stopped"]
    with pytest.raises(httpx.ReadTimeout):
        httpx.post(f"{base}{API}/walks", json=LONG, timeout=httpx.Timeout(GUARD, read=1.0))
    # one worker: this walk runs once the abandoned one has stopped
    assert httpx.post(f"{base}{API}/walks", json=SHORT, timeout=GUARD).status_code == 200
    assert health(base)["tasks_stopped"] == before + 1  # stopped before its end, not computed to it


def test_delete_of_a_running_offline_job_frees_its_worker(server):
    base, _ = server
    wait_for(lambda: health(base)["status"] == "ok", "the pool whole", GUARD)
    before = health(base)["tasks_stopped"]
    with httpx.Client(base_url=base + API, timeout=GUARD) as c:
        jid = c.post("/jobs", json=LONG).json()["id"]
        wait_for(lambda: c.get(f"/jobs/{jid}").json()["progress"] > 0, "the job running", GUARD)
        assert c.delete(f"/jobs/{jid}").json()["state"] == "cancelled"
        assert c.post("/walks", json=SHORT).status_code == 200  # the only worker is free again
        assert c.get(f"/jobs/{jid}").json()["state"] == "cancelled"
    assert health(base)["tasks_stopped"] == before + 1


def test_a_closed_websocket_stops_its_offline_computation(server):
    import asyncio
    import json

    import websockets

    base, _ = server
    wait_for(lambda: health(base)["status"] == "ok", "the pool whole", GUARD)
    before = health(base)["tasks_stopped"]

    async def leave_early():
        async with websockets.connect(base.replace("http://", "ws://") + API + "/walks/stream", max_size=2**24) as ws:
            await ws.send(json.dumps(LONG))
            async for raw in ws:
                if json.loads(raw)["type"] == "progress":
                    return  # the engine is iterating: close now

    asyncio.run(leave_early())
    assert httpx.post(f"{base}{API}/walks", json=SHORT, timeout=GUARD).status_code == 200  # the worker is free
    wait_for(lambda: health(base)["tasks_stopped"] == before + 1, "the stream's task stopped", GUARD)
