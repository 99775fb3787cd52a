"""Benchmark of the service over real loopback HTTP/WebSocket (bounded in count and time).

    .venv/bin/python bench/bench_service.py [--pool process|thread] [--workers N] [--quick]
    .venv/bin/python bench/bench_service.py --quick --against ../old-checkout   # old vs new, row by row

Starts uvicorn on a free 127.0.0.1 port (a subprocess, as `quadgait serve` runs), then prints:
p50/p99 latency, throughput and errors of POST /walks (cart_table; online1 when present; with and
without the whole-body part when available) at 1, 8 and 32 concurrent clients, with the p99 of
/health probed meanwhile from a process of its own, and per request the server's CPU, its event loop's
CPU and the loop's wait for a core (/proc: figures that move less with the machine's load than latencies); the time to the first WebSocket "samples" message; the service's
integrity (the time from SIGKILL of a busy worker to the next walk answered 200 and to /health
"ok"; the time from a cancellation to its task stopped, for DELETE /jobs/{id}, a closed WebSocket
and an HTTP client that disconnects, each on a 190-step offline walk, which the linear-time engine still computes for seconds); the RSS of
the server and of each worker over 1,000 requests (--rss-requests), the server's verdict (flat) apart from the
workers' (warm-up over the first half, plateau over the second).
Targets: walk without whole-body p50 < 30 ms at 1 client; first WS samples within 50 ms; 0 errors
under load; /health p99 < 50 ms under load; recovery < 5 s; cancellation < 0.5 s.
These latencies are measured here, never asserted by the tests (tests/test_server_live.py checks the answers).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import statistics
import subprocess
import threading
import sys
import time
from pathlib import Path

import httpx
import websockets

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.tests_support import children, live_server, worker_pids  # noqa: E402 - the servers the live tests start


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
    return {
        "n": len(lat),
        "errors": errors,
        "p50": pct(lat, 0.5) if lat else float("nan"),
        "p99": pct(lat, 0.99) if lat else float("nan"),
        "rps": len(lat) / wall,
    }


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


PROBE = """
import json, signal, sys, threading, time, httpx
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *a: stop.set())
lat = []
with httpx.Client(base_url=sys.argv[1], timeout=10) as c:
    print("up", flush=True)
    while not stop.is_set():
        t0 = time.perf_counter()
        c.get("/api/v1/health").raise_for_status()
        lat.append(time.perf_counter() - t0)
        stop.wait(0.02)
print(json.dumps(lat), flush=True)
"""


class HealthProbe:
    """/health latencies from a process of its own while a load runs: a client apart from the load's.

    A thread of this process (as before) shares the GIL with the load's 32 clients, which parse
    0.3 MB answers in pure Python (h11): its requests waited for the GIL, at most a switch interval
    (5 ms) each time, several times a request, and that was counted as the service's latency.
    """

    def __init__(self, base: str) -> None:
        self.base, self.lat = base, []

    def __enter__(self):
        self._p = subprocess.Popen([sys.executable, "-c", PROBE, self.base], stdout=subprocess.PIPE, text=True)
        self._p.stdout.readline()  # its client is up
        return self

    def __exit__(self, *exc) -> None:
        self._p.send_signal(signal.SIGTERM)
        out, _ = self._p.communicate(timeout=60)
        self.lat = json.loads(out.strip().splitlines()[-1])


LONG = {"engine": "offline", "walk": {"steps": 190, "stride": 0.2}}
SHORT = {"engine": "cart_table", "walk": {"steps": 2}}


def health(base: str) -> dict:
    return httpx.get(f"{base}/api/v1/health", timeout=10).json()


def until(cond, guard: float = 120.0, every: float = 0.005) -> float:
    """Poll ``cond`` until true; the time it took [s]."""
    t0 = time.perf_counter()
    while not cond():
        if time.perf_counter() - t0 > guard:
            raise RuntimeError("timed out")
        time.sleep(every)
    return time.perf_counter() - t0


def cpu_ticks(pid: int) -> int:
    try:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return int(f[11]) + int(f[12])
    except OSError:
        return 0


def loop_sched(pid: int) -> tuple[int, int]:
    """(on-CPU, waiting in the run queue) [ns] of the server's main thread, the event loop's (schedstat)."""
    try:
        on, wait = Path(f"/proc/{pid}/task/{pid}/schedstat").read_text().split()[:2]
        return int(on), int(wait)
    except (OSError, ValueError):
        return 0, 0


def recovery(base: str, server_pid: int) -> tuple[float, float, int]:
    """(s to a walk answered 200, s to /health ok, status of the killed request) after SIGKILL of a busy worker."""
    until(lambda: health(base)["status"] == "ok")
    answer: dict = {}
    t = threading.Thread(
        target=lambda: answer.setdefault("r", httpx.post(f"{base}/api/v1/walks", json=LONG, timeout=120))
    )
    pids = worker_pids(server_pid)
    before = {p: cpu_ticks(p) for p in pids}
    t.start()
    until(lambda: any(cpu_ticks(p) > before[p] + 20 for p in pids))  # the busy one: 0.2 s of CPU
    victim = max(pids, key=lambda p: cpu_ticks(p) - before[p])
    t0 = time.perf_counter()
    os.kill(victim, signal.SIGKILL)
    t.join()

    def walk_ok() -> bool:
        return httpx.post(f"{base}/api/v1/walks", json=SHORT, timeout=120).status_code == 200

    until(walk_ok, every=0.01)
    to_walk = time.perf_counter() - t0
    until(lambda: health(base)["status"] == "ok", every=0.01)
    return to_walk, time.perf_counter() - t0, answer["r"].status_code


def cancel_latency(base: str, how: str) -> float:
    """[s] from the cancellation to the task stopped (/health tasks_stopped counts it)."""
    until(lambda: health(base)["status"] == "ok")
    before = health(base)["tasks_stopped"]
    if how == "job":
        with httpx.Client(base_url=f"{base}/api/v1", timeout=120) as c:
            jid = c.post("/jobs", json=LONG).json()["id"]
            until(lambda: c.get(f"/jobs/{jid}").json()["state"] == "running")
            time.sleep(0.5)  # computing (the 190-step walk takes seconds)
            t0 = time.perf_counter()
            c.delete(f"/jobs/{jid}")
    elif how == "websocket":
        import websockets

        async def leave() -> float:
            async with websockets.connect(base.replace("http://", "ws://") + "/api/v1/walks/stream") as ws:
                await ws.send(json.dumps(LONG))
                async for raw in ws:
                    if json.loads(raw)["type"] == "started":
                        await asyncio.sleep(0.5)  # computing
                        return time.perf_counter()  # closed as the block exits

        t0 = asyncio.run(leave())
    else:
        try:
            httpx.post(f"{base}/api/v1/walks", json=LONG, timeout=httpx.Timeout(120, read=1.5))
        except httpx.ReadTimeout:
            t0 = time.perf_counter()
    until(lambda: health(base)["tasks_stopped"] > before)
    return time.perf_counter() - t0


def integrity(base: str, server_pid: int, quick: bool) -> None:
    print("\nIntegrity (190-step offline walks)")
    to_walk, to_ok, status = recovery(base, server_pid)
    print(
        f"  SIGKILL of the busy worker: its request {status}; next walk 200 after {to_walk:.2f} s, /health ok after {to_ok:.2f} s"
    )
    for how in ("job", "websocket", "disconnect"):
        lat = [cancel_latency(base, how) for _ in range(1 if quick else 3)]
        print(
            f"  cancel by {how:<10}: task stopped after {statistics.median(lat) * 1e3:.0f} ms (median of {len(lat)}, max {max(lat) * 1e3:.0f} ms)"
        )


def _target(value: float, bound: float) -> str:
    """The target beside a measured latency [s]."""
    return f"  (target < {bound * 1e3:.0f} ms: {'met' if value < bound else 'NOT met'})"


def side_by_side(roots: list[Path], settings: dict, scale: float) -> None:
    """POST /walks throughput of several checkouts' apps served at once, each row measured on one
    after the other (the order rotated every row), so that all see the same machine load; the idle
    ones wait meanwhile."""
    from contextlib import ExitStack

    walk = {"walk": {"steps": 10, "stride": 0.2}}
    with ExitStack() as stack:
        bases = [stack.enter_context(live_server(600.0, root=r, **settings))[0] for r in roots]
        print(
            "POST /walks, 10 steps, without whole body: " + ", ".join(f"{r.name} ({b})" for r, b in zip(roots, bases))
        )
        print(
            f"{'engine':<12}{'clients':>8}"
            + "".join(f"{r.name[:12] + ' req/s':>20}{'p50 ms':>9}{'err':>5}" for r in roots)
        )
        for engine in ("cart_table", "online1"):
            body = {**walk, "engine": engine}
            for base in bases:  # the first walks of an engine load its model: not measured
                asyncio.run(load(base, body, 2, 6, 120))
            for row, clients in enumerate((1, 8, 32)):
                total = int(200 * scale * (1 if clients == 1 else 2)) + clients
                order = bases[row % len(bases) :] + bases[: row % len(bases)]
                got = {base: asyncio.run(load(base, body, clients, total, budget=20.0 * scale + 5)) for base in order}
                print(
                    f"{engine:<12}{clients:>8}"
                    + "".join(f"{got[x]['rps']:>20.1f}{got[x]['p50'] * 1e3:>9.1f}{got[x]['errors']:>5}" for x in bases)
                )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--pool", default="process", choices=["process", "thread"])
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="fewer requests")
    ap.add_argument("--integrity", action="store_true", help="only the integrity figures (recovery, cancellation)")
    ap.add_argument(
        "--app-root",
        type=Path,
        default=ROOT,
        help="serve the app of this checkout instead (e.g. a `git worktree` of an older commit, for a side-by-side run)",
    )
    ap.add_argument("--load-only", action="store_true", help="only the POST /walks load table")
    ap.add_argument("--no-whole-body", action="store_true", help="the load table without the whole-body rows")
    ap.add_argument(
        "--rss-requests", type=int, default=None, help="requests of the RSS block (default 1000, 250 with --quick)"
    )
    ap.add_argument(
        "--against",
        type=Path,
        action="append",
        default=[],
        help="another checkout served beside this one (repeatable): the load table of all, row by row in turn (old vs new in one run)",
    )
    args = ap.parse_args()

    settings = dict(
        pool=args.pool, log_level="warning", queue_bound=256, **({"workers": args.workers} if args.workers else {})
    )
    if args.against:
        return side_by_side(
            [args.app_root.resolve(), *(r.resolve() for r in args.against)], settings, 0.25 if args.quick else 1.0
        )
    t0 = time.monotonic()
    with live_server(120.0, root=args.app_root.resolve(), **settings) as (base, pid):
        h = httpx.get(f"{base}/api/v1/health", timeout=10)
        info = h.json()
        print(
            f"server pid {pid} on {base}: pool={info['pool']} workers={info['workers']} (startup {time.monotonic() - t0:.1f} s, {os.cpu_count()} CPUs)"
        )
        engines = [e["name"] for e in httpx.get(f"{base}/api/v1/engines").json()]
        walk = {"walk": {"steps": 10, "stride": 0.2}}
        wb = (
            httpx.post(
                f"{base}/api/v1/walks",
                json={**walk, "walk": {"steps": 1}, "include": {"joints": True, "multibody": True}},
                timeout=120,
            ).status_code
            == 200
        )
        cases = [("cart_table", False)] + ([("online1", False)] if "online1" in engines else [])
        if wb and not args.no_whole_body:
            cases += [(e, True) for e, _ in list(cases)]
        scale = 0.25 if args.quick else 1.0
        if args.integrity:
            return integrity(base, pid, args.quick)
        print("\nPOST /walks, 10 steps (2601 samples, ~0.3 MB JSON)")
        print(
            "(loop CPU / loop wait: the event loop's thread on a core / runnable but waiting for one, per request [ms];\n"
            " server CPU: all the server's threads per request [ms], from /proc: these move less with the machine's load)"
        )
        print(
            f"{'engine':<12}{'whole-body':<12}{'clients':>8}{'n':>6}{'p50 ms':>9}{'p99 ms':>9}{'req/s':>8}{'errors':>8}{'/health p99 ms':>16}"
            f"{'server CPU':>12}{'loop CPU':>10}{'loop wait':>11}"
        )
        for engine, whole in cases:
            body = {**walk, "engine": engine, **({"include": {"joints": True, "multibody": True}} if whole else {})}
            for clients in (1, 8, 32):
                total = int((30 if whole else 200) * scale * (1 if clients == 1 else 2)) + clients
                with HealthProbe(base) as probe:
                    c0, s0 = cpu_ticks(pid), loop_sched(pid)
                    r = asyncio.run(load(base, body, clients, total, budget=(20.0 if not whole else 40.0) * scale + 5))
                    c1, s1 = cpu_ticks(pid), loop_sched(pid)
                hp = pct(probe.lat, 0.99) * 1e3 if probe.lat else float("nan")
                n = max(1, r["n"])
                srv = (c1 - c0) / os.sysconf("SC_CLK_TCK") / n * 1e3
                loop_cpu, loop_wait = ((b - a) / 1e6 / n for a, b in zip(s0, s1))
                flag = "" if clients < 32 or hp < 50 else "  (/health target < 50 ms: NOT met)"
                print(
                    f"{engine:<12}{str(whole):<12}{clients:>8}{r['n']:>6}{r['p50'] * 1e3:>9.1f}{r['p99'] * 1e3:>9.1f}{r['rps']:>8.1f}{r['errors']:>8}{hp:>16.1f}"
                    f"{srv:>12.1f}{loop_cpu:>10.1f}{loop_wait:>11.1f}{flag}"
                )
        if not wb:
            print("(whole-body part not available: only without it)")
        if args.load_only:
            return

        ws = asyncio.run(first_samples(base, {**walk, "engine": cases[0][0]}, 20))
        print(
            f"\nWebSocket: first 'samples' message after {statistics.median(ws) * 1e3:.1f} ms (median of {len(ws)}), max {max(ws) * 1e3:.1f} ms"
            + _target(statistics.median(ws), 0.05)
        )

        hl = health_while_busy(base, {**walk, "engine": "cart_table", "walk": {"steps": 40}})
        print(
            f"/health while 16 walks of 40 steps run: median {statistics.median(hl) * 1e3:.1f} ms, max {max(hl) * 1e3:.1f} ms over {len(hl)} probes"
            + _target(statistics.median(hl), 0.05)
        )

        integrity(base, pid, args.quick)

        n_total = int(args.rss_requests or 1000 * scale)
        rss_block(base, pid, {**walk, "engine": "cart_table"}, n_total)


def rss_block(base: str, pid: int, body: dict, n_total: int, blocks: int = 5) -> None:
    """RSS of the server and of each worker over ``n_total`` requests, with the verdicts kept apart.

    The server must be flat. A worker's RSS is not a leak by growing once: after the load table's
    whole-body rows its heap holds freed pages that glibc keeps, and the first cart-table walks touch
    them again (its "warm-up", printed as such); a leak is growth that goes on, so the workers'
    verdict is their growth over the second half of the run (plateau: under 2 % of their RSS).
    """
    print(f"\nRSS over {n_total} requests (8 clients), KiB: server / each worker")
    rows = [(rss_kib(pid)[0], [rss_kib(w)[0] for w in worker_pids(pid)])]
    print(f"  before     : {rows[0][0]:>8} / {rows[0][1]}")
    per = max(1, n_total // blocks)
    done = 0
    while done < n_total:
        asyncio.run(load(base, body, 8, per, budget=120))
        done += per
        rows.append((rss_kib(pid)[0], [rss_kib(w)[0] for w in worker_pids(pid)]))
        print(f"  after {done:>5}: {rows[-1][0]:>8} / {rows[-1][1]}")
    hwm = rss_kib(pid)[1]
    server = rows[-1][0] - rows[1][0]
    print(
        f"  server: peak (VmHWM) {hwm} KiB; growth from the first {per} requests to the last: {server} KiB"
        f" ({'flat' if abs(server) < 0.05 * rows[1][0] else 'NOT flat'}; target: flat, under 5 %)"
    )
    mid = rows[len(rows) // 2]
    if len(rows[1][1]) == len(mid[1]) == len(rows[-1][1]):  # no worker replaced meanwhile
        warm = sum(mid[1]) - sum(rows[1][1])
        late = sum(rows[-1][1]) - sum(mid[1])
        verdict = "plateau" if late < 0.02 * sum(mid[1]) else "STILL GROWING"
        print(
            f"  workers: warm-up growth (requests {per}..{(len(rows) // 2) * per}) {warm} KiB, then to the last {late} KiB"
            f" ({verdict}; target: plateau, under 2 % over the second half)"
        )
    else:
        print("  workers: a worker was replaced during the run; no verdict")


if __name__ == "__main__":
    main()
