"""Benchmark of the service over real loopback HTTP/WebSocket (bounded in count and time).

    .venv/bin/python bench/bench_service.py [--pool process|thread] [--workers N] [--quick]

Starts uvicorn on a free 127.0.0.1 port (a subprocess, as `quadgait serve` runs), then prints:
p50/p99 latency and throughput of POST /walks (cart_table; online1 when present; with and without
the whole-body part when available) at 1, 8 and 32 concurrent clients; the time to the first
WebSocket "samples" message; the server's RSS (and its workers') over 1,000 requests.
Targets: walk without whole-body p50 < 30 ms at 1 client; first WS samples within 50 ms; /health
within 50 ms (median) while the pool is busy (the event loop is never blocked by a walk). These
latencies are measured here, never asserted by the tests (tests/test_server_live.py checks the answers).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

import httpx
import websockets

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def rss_kib(pid: int) -> tuple[int, int]:
    """(VmRSS, VmHWM) of a process [KiB]."""
    out = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(("VmRSS:", "VmHWM:")):
                k, v = line.split(":")
                out[k] = int(v.split()[0])
    except OSError:
        return 0, 0
    return out.get("VmRSS", 0), out.get("VmHWM", 0)


def children(pid: int) -> list[int]:
    """Child processes of every thread of ``pid`` (the pool spawns its workers from any thread)."""
    out = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            out += [int(p) for p in (task / "children").read_text().split()]
        except OSError:
            pass
    return sorted(set(out))


def tree_rss(pid: int) -> tuple[int, int]:
    """(server RSS, server + workers RSS) [KiB]."""
    own = rss_kib(pid)[0]
    return own, own + sum(rss_kib(c)[0] for c in children(pid))


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


async def load(base: str, body: dict, clients: int, total: int, budget: float) -> dict:
    lat: list[float] = []
    errors = 0
    deadline = time.perf_counter() + budget
    counter = iter(range(total))

    async def one(c: httpx.AsyncClient):
        nonlocal errors
        for _ in counter:
            if time.perf_counter() > deadline:
                return
            t0 = time.perf_counter()
            r = await c.post("/api/v1/walks", json=body)
            dt = time.perf_counter() - t0
            if r.status_code != 200:
                errors += 1
            else:
                lat.append(dt)

    limits = httpx.Limits(max_connections=clients + 2, max_keepalive_connections=clients + 2)
    async with httpx.AsyncClient(base_url=base, timeout=120, limits=limits) as c:
        t0 = time.perf_counter()
        await asyncio.gather(*(one(c) for _ in range(clients)))
        wall = time.perf_counter() - t0
    return {"n": len(lat), "errors": errors, "p50": pct(lat, 0.5) if lat else float("nan"), "p99": pct(lat, 0.99) if lat else float("nan"), "rps": len(lat) / wall}


async def first_samples(base: str, body: dict, trials: int) -> list[float]:
    url = base.replace("http://", "ws://") + "/api/v1/walks/stream"
    out = []
    for _ in range(trials):
        async with websockets.connect(url, max_size=2**24) as ws:
            t0 = time.perf_counter()
            await ws.send(json.dumps({**body, "chunk": 100}))
            async for raw in ws:
                m = json.loads(raw)
                if m["type"] == "samples":
                    out.append(time.perf_counter() - t0)
                    break
                if m["type"] == "error":
                    raise RuntimeError(m)
    return out


def health_while_busy(base: str, body: dict) -> list[float]:
    """/health latency while 16 walks run; the load comes from other threads, so that the
    probe's own client is never busy reading a walk's response (it was, with one event loop)."""
    from concurrent.futures import ThreadPoolExecutor

    def walk() -> None:
        with httpx.Client(base_url=base, timeout=120) as c:
            c.post("/api/v1/walks", json=body).raise_for_status()

    with ThreadPoolExecutor(16) as ex, httpx.Client(base_url=base, timeout=5) as probe:
        busy = [ex.submit(walk) for _ in range(16)]
        time.sleep(0.02)
        lat = []
        while not all(f.done() for f in busy):
            t0 = time.perf_counter()
            probe.get("/api/v1/health").raise_for_status()
            lat.append(time.perf_counter() - t0)
            time.sleep(0.005)
        for f in busy:
            f.result()
    return lat


def _target(value: float, bound: float) -> str:
    """The target beside a measured latency [s]."""
    return f"  (target < {bound * 1e3:.0f} ms: {'met' if value < bound else 'NOT met'})"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pool", default="process", choices=["process", "thread"])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="fewer requests")
    args = ap.parse_args()

    port = free_port()
    env = dict(os.environ, QUADGAIT_POOL=args.pool, QUADGAIT_LOG_LEVEL="warning", QUADGAIT_QUEUE_BOUND="256")
    if args.workers:
        env["QUADGAIT_WORKERS"] = str(args.workers)
    proc = subprocess.Popen([sys.executable, "-c", f"from app.main import run; run('127.0.0.1', {port})"], cwd=ROOT, env=env)
    base = f"http://127.0.0.1:{port}"
    try:
        t0 = time.monotonic()
        while True:
            try:
                h = httpx.get(f"{base}/api/v1/health", timeout=1.0)
                if h.status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if proc.poll() is not None or time.monotonic() - t0 > 60:
                raise SystemExit("server did not start")
            time.sleep(0.1)
        info = h.json()
        print(f"server pid {proc.pid} on {base}: pool={info['pool']} workers={info['workers']} (startup {time.monotonic() - t0:.1f} s, {os.cpu_count()} CPUs)")
        engines = [e["name"] for e in httpx.get(f"{base}/api/v1/engines").json()]
        walk = {"walk": {"steps": 10, "stride": 0.2}}
        wb = httpx.post(f"{base}/api/v1/walks", json={**walk, "walk": {"steps": 1}, "include": {"joints": True, "multibody": True}}, timeout=120).status_code == 200
        cases = [("cart_table", False)] + ([("online1", False)] if "online1" in engines else [])
        if wb:
            cases += [(e, True) for e, _ in list(cases)]
        scale = 0.25 if args.quick else 1.0
        print("\nPOST /walks, 10 steps (2601 samples, ~0.3 MB JSON)")
        print(f"{'engine':<12}{'whole-body':<12}{'clients':>8}{'n':>6}{'p50 ms':>9}{'p99 ms':>9}{'req/s':>8}")
        for engine, whole in cases:
            body = {**walk, "engine": engine, **({"include": {"joints": True, "multibody": True}} if whole else {})}
            for clients in (1, 8, 32):
                total = int((30 if whole else 200) * scale * (1 if clients == 1 else 2)) + clients
                r = asyncio.run(load(base, body, clients, total, budget=(20.0 if not whole else 40.0) * scale + 5))
                print(f"{engine:<12}{str(whole):<12}{clients:>8}{r['n']:>6}{r['p50'] * 1e3:>9.1f}{r['p99'] * 1e3:>9.1f}{r['rps']:>8.1f}" + (f"  errors {r['errors']}" if r["errors"] else ""))
        if not wb:
            print("(whole-body part not available: only without it)")

        ws = asyncio.run(first_samples(base, {**walk, "engine": cases[0][0]}, 20))
        print(f"\nWebSocket: first 'samples' message after {statistics.median(ws) * 1e3:.1f} ms (median of {len(ws)}), max {max(ws) * 1e3:.1f} ms" + _target(statistics.median(ws), 0.05))

        hl = health_while_busy(base, {**walk, "engine": "cart_table", "walk": {"steps": 40}})
        print(f"/health while 16 walks of 40 steps run: median {statistics.median(hl) * 1e3:.1f} ms, max {max(hl) * 1e3:.1f} ms over {len(hl)} probes" + _target(statistics.median(hl), 0.05))

        n_total = int(1000 * scale)
        print(f"\nRSS over {n_total} requests (8 clients), KiB: server / server + workers")
        rows = [tree_rss(proc.pid)]
        done = 0
        while done < n_total:
            asyncio.run(load(base, {**walk, "engine": "cart_table"}, 8, n_total // 5, budget=60))
            done += n_total // 5
            rows.append(tree_rss(proc.pid))
            print(f"  after {done:>5}: {rows[-1][0]:>8} / {rows[-1][1]:>8}")
        hwm = rss_kib(proc.pid)[1]
        growth = rows[-1][1] - rows[1][1]
        print(f"  server peak (VmHWM) {hwm} KiB; growth from the first {n_total // 5} to the last: {growth} KiB ({'flat' if abs(growth) < 0.05 * rows[1][1] else 'NOT flat'})")
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


if __name__ == "__main__":
    main()
