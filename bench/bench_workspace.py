"""The workspace page's latency: from the Compute click to the plots drawn and the robot updated in the 3-D view.

    .venv/bin/python bench/bench_workspace.py [--rounds N] [--steps 10] [--engine NAME]

The service as ``quadgait serve`` runs it (uvicorn, process worker pool, the 3-D view on), the page in
headless Debian chromium at 1920x1080 (software WebGL). A walk of ``--steps`` steps with the whole body
(joints, multi-body ZMP) is computed ``--rounds`` times after one warm-up, the stride alternating between
0.20 and 0.22 m so that every round is a new pattern. Per round, from the click (the page's submit
handler, ``performance.now()``):

- plots: the four plots drawn (``state.timing.plots_ms``);
- plots + robot: the plots drawn AND the page's 3-D view holding the new pattern: POST /viewer/show
  answers once the browser's viser client confirmed it received the new scene (a round trip behind the
  scene's messages on its websocket, ``received``) (``state.timing.robot_ms``). This is the issue's figure;
- robot drawn: the bench then asks that viser client for a frame (``ClientHandle.get_render``, which
  reflects every scene update sent before it): the time it comes back, from the bench's own click
  (an upper bound: it includes the bench's polling and the render of a 64x48 frame).

Where the time goes, per round (medians printed):

- wall [ms], from the page's marks and the job's times: job created (POST /jobs), queued, computed in the
  worker (engine, whole-body IK, multi-body ZMP as the pattern's metrics report them), seen done (the
  page's polling), the result fetched and parsed (JSON, its size), the plots drawn (plotly), the view's
  show (load the job's JSON, prepare the arrays, make the scene's messages, the browser's round trip);
- CPU [ms] over the round, per process (Linux /proc): the service's threads (uvicorn, viser, the viewer),
  the worker processes (the walk), chromium's renderers (the page's JS, plotly, viser's client) and its GPU
  process (software WebGL), playwright's driver and the bench's own thread. CPU time does not depend on
  the machine's load as wall time does.

Target (issue 13): under 1 s to the plots and the robot. Wall figures depend on the machine's load:
the load average is printed with them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TICK = os.sysconf("SC_CLK_TCK")
TARGET_MS = 1000.0


def _stat(path: str) -> tuple[int, float] | None:
    """(parent pid, CPU seconds user + system) of /proc/<pid>[/task/<tid>]/stat, None if gone."""
    try:
        with open(path) as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / TICK


def _cmdline(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def cpu_by_role() -> dict[str, float]:
    """CPU seconds so far of this process's threads and of its descendants, by role."""
    me = os.getpid()
    procs: dict[int, tuple[int, float]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit() and (st := _stat(f"/proc/{d}/stat")) is not None:
            procs[int(d)] = st
    children: dict[int, list[int]] = {}
    for pid, (ppid, _cpu) in procs.items():
        children.setdefault(ppid, []).append(pid)
    out: dict[str, float] = {}

    def add(role: str, cpu: float) -> None:
        out[role] = out.get(role, 0.0) + cpu

    main = threading.main_thread().native_id
    for tid in os.listdir(f"/proc/{me}/task"):
        st = _stat(f"/proc/{me}/task/{tid}/stat")
        if st is not None:
            add("bench + playwright client" if int(tid) == main else "service (uvicorn, viser, viewer)", st[1])
    todo = list(children.get(me, []))
    while todo:
        pid = todo.pop()
        todo.extend(children.get(pid, []))
        cmd = _cmdline(pid)
        if "chrom" in cmd:
            role = (
                "chromium renderers (page JS, plotly, viser client)"
                if "--type=renderer" in cmd
                else "chromium GPU (software WebGL)"
                if "--type=gpu-process" in cmd
                else "chromium other"
            )
        elif "node" in cmd.split(" ", 1)[0] or "playwright" in cmd:
            role = "playwright driver"
        else:
            role = "workers (the walk)"
        add(role, procs[pid][1])
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--engine", default=None, help="default: the service's default engine")
    args = ap.parse_args()
    os.environ.setdefault("QUADGAIT_MODEL_DIR", tempfile.mkdtemp(prefix="quadgait-bench-"))
    from playwright.sync_api import sync_playwright

    from tests.browser.conftest import ARGS, CHROMIUM, LiveServer, free_port

    rows: list[dict[str, float]] = []
    cpus: list[dict[str, float]] = []
    info: dict = {}
    with (
        LiveServer(pool="process", workers=2, viewer_enabled=True, viewer_port=free_port()) as live,
        sync_playwright() as pw,
    ):
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        pg = browser.new_page(viewport={"width": 1920, "height": 1080})
        pg.set_default_timeout(300_000)
        pg.goto(live.url + "/")
        pg.wait_for_selector("body[data-ready='1']")
        pg.fill("input[name=steps]", str(args.steps))
        pg.check("input[name=multibody]")
        if args.engine:
            pg.select_option("#engine", args.engine)
        key = pg.evaluate("window.quadgait.session")
        viewer, jobs = live.app.state.viewer, live.app.state.quadgait.jobs
        for r in range(args.rounds + 1):
            pg.fill("input[name=stride]", "0.2" if r % 2 == 0 else "0.22")
            seq = pg.evaluate("window.quadgait.state.seq")
            cpu0 = cpu_by_role()
            t0 = time.perf_counter()
            pg.click("#go")
            pg.wait_for_function(
                f"window.quadgait.state.seq > {seq} && ['plotted', 'error'].includes(document.body.dataset.state)"
            )
            if pg.evaluate("document.body.dataset.state") != "plotted":
                raise SystemExit("the walk failed: " + pg.inner_text("#error"))
            timing = pg.evaluate("window.quadgait.state.timing")
            shown = timing["shown"] or {}
            view = viewer.session(key)
            drawn = None
            if view is not None and view.job == timing["job"]:
                view.client.get_render(48, 64, timeout=120)
                drawn = (time.perf_counter() - t0) * 1e3
            cpu1 = cpu_by_role()
            if r == 0:
                continue  # warm-up: worker processes, URDF meshes, the browser's first scene
            job = jobs.get(timing["job"])
            m = pg.evaluate("window.quadgait.pattern.metrics")
            marks, vt = timing["marks"], shown.get("timing") or {}
            row = {
                "plots": timing["plots_ms"],
                "plots + robot (received)": timing["robot_ms"] if shown.get("received") else float("nan"),
                "robot drawn (get_render)": drawn if drawn is not None else float("nan"),
                "POST /jobs answered": marks["created"],
                "queued in the service": (job.started - job.created) * 1e3,
                "worker: whole walk": (job.finished - job.started) * 1e3,
                "  engine (CoM, ZMP)": m.get("compute_seconds", float("nan")) * 1e3,
                "  whole-body IK": m.get("ik_seconds", float("nan")) * 1e3,
                "  multi-body ZMP": m.get("multibody_seconds", float("nan")) * 1e3,
                "done seen by the page (polling)": marks["done"],
                "result fetched": marks["fetched"] - marks["done"],
                "result parsed (JSON.parse)": marks["parsed"] - marks["fetched"],
                "plots drawn (plotly)": marks["plots"] - marks["parsed"],
                "view: job JSON loaded (server)": vt.get("load_wall", float("nan")) * 1e3,
                "view: arrays prepared (server)": vt.get("prepare_wall", float("nan")) * 1e3,
                "view: scene messages made (server)": vt.get("scene_wall", float("nan")) * 1e3,
                "view: browser's round trip": vt.get("received_wall", float("nan")) * 1e3,
            }
            info["bytes"] = marks.get("bytes")
            rows.append(row)
            cpus.append({k: (cpu1.get(k, 0.0) - cpu0.get(k, 0.0)) * 1e3 for k in cpu1})
            print(
                f"round {r}: plots {row['plots']:.0f} ms, plots + robot {row['plots + robot (received)']:.0f} ms, "
                f"robot drawn {row['robot drawn (get_render)']:.0f} ms"
            )
        browser.close()
    load = os.getloadavg()
    med = lambda vals: statistics.median(vals) if vals else float("nan")  # noqa: E731
    print(
        f"\n{args.steps}-step walk, whole body, {args.rounds} rounds after a warm-up, result JSON "
        f"{(info.get('bytes') or 0) / 1e6:.2f} MB, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}\n"
    )
    print(f"{'wall [ms] from the click':42s} {'median':>8s} {'max':>8s}")
    for name in rows[0]:
        v = [row[name] for row in rows]
        line = f"{name:42s} {med(v):8.0f} {max(v):8.0f}"
        if name in ("plots", "plots + robot (received)", "robot drawn (get_render)"):
            ok = med(v) < TARGET_MS
            line += f"   target < {TARGET_MS:.0f} ms: {'met' if ok else 'NOT met'}"
        print(line)
    print(f"\n{'CPU [ms] per round (all threads of)':52s} {'median':>8s}")
    for name in sorted({k for c in cpus for k in c}):
        print(f"{name:52s} {med([c.get(name, 0.0) for c in cpus]):8.0f}")


if __name__ == "__main__":
    main()
