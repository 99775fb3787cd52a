"""A real uvicorn (process pool, as deployed) on a free loopback port, over real HTTP and WebSocket."""

from __future__ import annotations

import asyncio
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets

pytestmark = pytest.mark.slow  # live servers in subprocesses

ROOT = Path(__file__).resolve().parents[1]
BODY = {"engine": "cart_table", "walk": {"steps": 10, "stride": 0.2}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def server():
    port = free_port()
    env = dict(os.environ, QUADGAIT_WORKERS="2", QUADGAIT_POOL="process", QUADGAIT_LOG_LEVEL="warning")
    proc = subprocess.Popen(
        [sys.executable, "-c", f"from app.main import run; run('127.0.0.1', {port})"],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    base = f"http://127.0.0.1:{port}"
    t0 = time.monotonic()
    while True:
        try:
            if httpx.get(f"{base}/api/v1/health", timeout=1.0).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() - t0 > 180:  # a hang guard: a loaded machine starts slowly
            proc.kill()
            raise RuntimeError("the server did not start:\n" + proc.stdout.read().decode(errors="replace"))
        time.sleep(0.1)
    yield base
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()


def test_http_walk_robots_and_errors(server):
    with httpx.Client(base_url=server, timeout=30) as c:
        r = c.post("/api/v1/walks", json=BODY)
        assert r.status_code == 200 and len(r.json()["t"]) == 2601
        assert c.get("/api/v1/robots/talos").json()["mass"] > 50
        r = c.post("/api/v1/walks", json={"walk": {"steps": 2}, "robot": "/etc/passwd"})
        assert r.status_code == 404
        r = c.post("/api/v1/walks", json={"walk": {"steps": 2, "stride": 0.9}})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "footsteps", 2]
        want = c.post("/api/v1/walks", json=BODY).json()
        jid = c.post("/api/v1/jobs", json=BODY).json()["id"]
        for _ in range(500):
            if c.get(f"/api/v1/jobs/{jid}").json()["state"] == "done":
                break
            time.sleep(0.02)
        assert c.get(f"/api/v1/jobs/{jid}/result").json()["com"] == want["com"]


def test_health_answers_while_the_pool_is_busy(server):
    async def main():
        async with httpx.AsyncClient(base_url=server, timeout=60) as c:
            busy = [
                asyncio.create_task(c.post("/api/v1/walks", json={**BODY, "walk": {"steps": 40}})) for _ in range(8)
            ]
            await asyncio.sleep(0.05)
            answers = 0
            while not all(t.done() for t in busy):
                r = await c.get("/api/v1/health")
                assert r.status_code == 200
                answers += 1
                await asyncio.sleep(0.01)
            results = await asyncio.gather(*busy)
            assert all(r.status_code == 200 for r in results)
            return answers

    # it answered, several times, while the walks ran (how fast: bench/bench_service.py, not a test)
    assert asyncio.run(main()) >= 3


def test_websocket_stream_equals_walks(server):
    want = httpx.post(f"{server}/api/v1/walks", json=BODY, timeout=30).json()
    url = server.replace("http://", "ws://") + "/api/v1/walks/stream"

    async def main():
        async with websockets.connect(url, max_size=2**24) as ws:
            await ws.send(json.dumps({**BODY, "chunk": 200}))
            msgs = []
            async for raw in ws:
                m = json.loads(raw)
                msgs.append(m)
                if m["type"] in ("done", "error"):
                    break
            return msgs

    msgs = asyncio.run(main())
    assert msgs[0]["type"] == "started" and msgs[-1]["type"] == "done"
    com = np.array([row for m in msgs if m["type"] == "samples" for row in m["com"]])
    assert np.abs(com - np.array(want["com"])).max() < 1e-11  # the time to the first samples: bench/bench_service.py


def test_websocket_replan_over_the_wire(server):
    url = server.replace("http://", "ws://") + "/api/v1/walks/stream"

    async def main():
        async with websockets.connect(url, max_size=2**24) as ws:
            # pace 4: the server walks 800 samples per second, so the replan sent at sample 200 may
            # reach it up to 2.6 s late and still come before the walk's closing phase (sample 2280),
            # after which adding steps is refused (engine.streaming; at pace 20 a client 0.4 s late
            # under load missed it: tests/test_streaming.py has that case, deterministically)
            await ws.send(json.dumps({**BODY, "chunk": 20, "pace": 4}))
            sent, msgs = False, []
            async for raw in ws:
                m = json.loads(raw)
                msgs.append(m)
                if m["type"] == "samples" and not sent and m["k0"] >= 200:
                    await ws.send(json.dumps({"type": "replan", "walk": {"steps": 3, "stride": 0.1}}))
                    sent = True
                if m["type"] in ("done",):
                    break
            return msgs

    msgs = asyncio.run(main())
    rp = [m for m in msgs if m["type"] == "replanned"]
    ends = [m for m in msgs if m["type"] in ("replanned", "error", "done")]
    assert rp and msgs[-1]["type"] == "done" and msgs[-1]["replans"] == [rp[0]["from_k"]], ends
    com = np.array([row for m in msgs if m["type"] == "samples" for row in m["com"]])
    assert len(com) == rp[0]["n_samples"]
    assert np.linalg.norm(np.diff(com, axis=0), axis=1).max() < 0.0025
