"""CPU time per POST /walks in the server process and in its workers, of this checkout's app or another's.

    .venv/bin/python bench/bench_service_cpu.py CHECKOUT [-n 100] [--clients 8] [--engines cart_table,online1]

On a machine shared with other jobs the wall-clock req/s of bench_service.py says more about the
load than about the service; the CPU a request costs (/proc ticks of the server and its workers
over n requests at 8 clients, per thread of the server) moves far less with the load, and bounds
the throughput of a 2-core machine at about 2 / (server + workers) requests per CPU-second.
CHECKOUT: a `git worktree` of another commit to compare (e.g. session 2's f4bff3b), or ".".
"""

import argparse
import asyncio
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from tests.tests_support import live_server, worker_pids  # noqa: E402
from bench_service import load  # noqa: E402

TCK = os.sysconf("SC_CLK_TCK")


def ticks(pid):
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return int(f[11]) + int(f[12])


def threads_ticks(pid):
    out = {}
    for t in Path(f"/proc/{pid}/task").iterdir():
        try:
            st = (t / "stat").read_text()
            name = st.split("(", 1)[1].rsplit(")", 1)[0]
            f = st.rsplit(")", 1)[1].split()
            out[t.name] = (name, int(f[11]) + int(f[12]))
        except OSError:
            pass
    return out


ap = argparse.ArgumentParser()
ap.add_argument("root", nargs="?", default=str(ROOT), help="the checkout whose app is measured (default this one)")
ap.add_argument("--engines", default="cart_table,online1")
ap.add_argument("-n", type=int, default=120)
ap.add_argument("--clients", type=int, default=8)
a = ap.parse_args()
with live_server(600.0, root=Path(a.root).resolve(), pool="process", log_level="warning", queue_bound=256) as (
    base,
    pid,
):
    for engine in a.engines.split(","):
        body = {"walk": {"steps": 10, "stride": 0.2}, "engine": engine}
        asyncio.run(load(base, body, 2, 10, 60))  # warm
        ws = worker_pids(pid)
        s0, w0, th0 = ticks(pid), {w: ticks(w) for w in ws}, threads_ticks(pid)
        t0 = time.monotonic()
        r = asyncio.run(load(base, body, a.clients, a.n, 600))
        wall = time.monotonic() - t0
        s1, w1, th1 = ticks(pid), {w: ticks(w) for w in ws if Path(f"/proc/{w}").exists()}, threads_ticks(pid)
        n = r["n"]
        srv = (s1 - s0) / TCK / n * 1e3
        wrk = sum(w1[w] - w0[w] for w in w1) / TCK / n * 1e3
        per_thread = {}
        for tid, (name, t) in th1.items():
            d = t - th0.get(tid, (name, 0))[1]
            if d:
                per_thread[name] = per_thread.get(name, 0) + d / TCK / n * 1e3
        top = ", ".join(f"{k} {v:.1f}" for k, v in sorted(per_thread.items(), key=lambda kv: -kv[1])[:6])
        print(
            f"{Path(a.root).resolve().name:10} {engine:10} n={n} errors={r['errors']} wall {wall:.1f} s: CPU/request server {srv:.1f} ms, workers {wrk:.1f} ms  [threads: {top}]",
            flush=True,
        )
