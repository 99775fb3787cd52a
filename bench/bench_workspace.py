"""The workspace page's latency: from the Compute click to the plots drawn and the robot updated in the 3-D view.

    .venv/bin/python bench/bench_workspace.py [--rounds N] [--steps 10] [--engine NAME] [--view both|embedded|none]
        [--worker-nice N]

The service as ``quadgait serve`` runs it (uvicorn, process worker pool), the page in headless Debian
chromium at 1920x1080. A walk of ``--steps`` steps with the whole body (joints, multi-body ZMP) is computed
``--rounds`` times after one warm-up, the stride alternating between 0.20 and 0.22 m so that every round is
a new pattern. ``--view``: with the 3-D view embedded in the page (viser, software WebGL in this headless
chromium), with it off (no WebGL in the browser: what the browser's software rendering costs the plots),
or both in turn (the default). Per round, from the click (the page's submit handler, ``performance.now()``):

- plots: CoM, ZMP: the four plots drawn from the engine's pattern, which the job sends ahead of its whole
  body (``state.timing.plots_ms``; GET /jobs/{id}/result?part=pattern);
- plots + whole body: redrawn with the multi-body ZMP once the job is done (``full_plots_ms``);
- robot updated: the plots drawn AND the page's 3-D view holding the new walk: POST /viewer/show answers
  once the browser's viser client confirmed it received the new scene (a round trip behind the scene's
  messages on its websocket, ``received``) (``robot_ms``);
- robot drawn: the bench then asks that viser client for a frame (``ClientHandle.get_render``, which
  reflects every scene update sent before it): the time it comes back, from the bench's own click
  (an upper bound: it includes the bench's polling and the render of a 64x48 frame in software WebGL).

Where the time goes, per round (medians printed):

- wall [ms], from the page's marks and the job's times: job created (POST /jobs), queued, computed in the
  worker (engine, whole-body IK, multi-body ZMP as the pattern's metrics report them), the pattern seen,
  fetched and plotted, the job seen done (held status requests, ``?wait=``), the result fetched without its
  joints (``?exclude=``) and parsed, the plots redrawn (plotly), the view's show (load the job's JSON,
  prepare the arrays, make the scene's messages, the browser's round trip);
- CPU [ms] over the round, per process (Linux /proc): the service's threads (uvicorn, viser, the viewer),
  the worker processes (the walk), chromium's renderers (the page's JS, plotly, viser's client) and its GPU
  process (software WebGL), playwright's driver and the bench's own thread. CPU time does not depend on
  the machine's load as wall time does; beside it, each role's wait for a core (``waiting for a core: ...``,
  /proc/<pid>/task/*/schedstat): the part of a wall time the scheduler adds (a lower priority, others' load).

Each round starts once chromium is idle (the 3-D view's frames of the previous round rendered), as a user's
click would, or after 20 s: with the 3-D view, viser's client renders a frame every second even when nothing
changes, which software WebGL makes a large part of a core (printed: the browser's CPU at the click). After the rounds, the worker's phases are timed as CPU in the bench's own process (the same walk:
engine, whole-body IK, multi-body ZMP and yaw moment, the pattern's JSON), and the targeted figures are
printed again beside the target. ``--worker-nice``: the workers' niceness (default: the service's).

Target (issue 13): under 1 s to the plots and the robot. Wall figures depend on the machine's load:
the load average is printed with them.
"""

from __future__ import annotations

import argparse
import math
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
NAN = float("nan")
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


def _waited(pid: int) -> float:
    """Seconds the threads of process ``pid`` have spent runnable, waiting for a core (/proc/<pid>/task/*/schedstat's
    second field, ns): the scheduler's share of a wall time, apart from the CPU time."""
    total = 0
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return 0.0
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
                total += int(f.read().split()[1])
        except (OSError, IndexError, ValueError):
            pass
    return total / 1e9


WAIT = "waiting for a core: "  # prefix of the roles' run-queue waits in cpu_by_role's answer


def cpu_by_role() -> dict[str, float]:
    """CPU seconds so far of this process's threads and of its descendants, by role; and, as ``WAIT + role``,
    the seconds those processes' threads waited runnable for a core (what a lower priority, or others' load, costs)."""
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
            role = "bench + playwright client" if int(tid) == main else "service (uvicorn, viser, viewer)"
            add(role, st[1])
            try:
                with open(f"/proc/{me}/task/{tid}/schedstat") as f:
                    add(WAIT + role, int(f.read().split()[1]) / 1e9)
            except (OSError, IndexError, ValueError):
                pass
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
        add(WAIT + role, _waited(pid))
    return out


def browser_cpu() -> float:
    """CPU seconds so far of this process's chromium descendants (renderers, GPU process)."""
    return sum(v for k, v in cpu_by_role().items() if k.startswith("chromium"))


def wait_browser_idle(quiet_s: float = 0.4, limit_s: float = 20.0) -> tuple[float, float]:
    """Wait until chromium has used under 5 % of a core for ``quiet_s`` (the 3-D view's frames after the last
    scene change rendered), at most ``limit_s``; returns (the wait [s], chromium's CPU over the last ``quiet_s``
    [ms per s]). A round then starts as a user's click does, not while the software WebGL still renders the previous
    walk (its frames would be counted in this one). With the 3-D view on, chromium may never be idle: viser's client
    renders a frame every second (its heartbeat) even when nothing changes, and in software WebGL a frame of the
    robot's meshes costs its GPU process a large part of a second of CPU: the round then starts at ``limit_s``."""
    t0 = time.perf_counter()
    last = browser_cpu()
    rate = NAN
    while time.perf_counter() - t0 < limit_s:
        time.sleep(quiet_s)
        now = browser_cpu()
        rate = (now - last) / quiet_s * 1e3
        if now - last < 0.05 * quiet_s:
            break
        last = now
    return time.perf_counter() - t0, rate


TARGETED = (
    "plots: CoM, ZMP (the engine's pattern)",
    "plots: + whole body (multi-body ZMP)",
    "robot updated (received)",
)


def run(
    view: str, rounds: int, steps: int, engine: str | None, worker_nice: int | None = None
) -> tuple[list[dict], list[dict], dict]:
    """``rounds`` timed rounds (after a warm-up) with the 3-D view embedded in the page or off (``none``)."""
    from playwright.sync_api import sync_playwright

    from tests.browser.conftest import ARGS, CHROMIUM, LiveServer, free_port

    rows: list[dict[str, float]] = []
    cpus: list[dict[str, float]] = []
    info: dict = {}
    on = view == "embedded"
    with (
        LiveServer(
            pool="process",
            workers=2,
            viewer_enabled=on,
            **({"viewer_port": free_port()} if on else {}),
            **({"worker_nice": worker_nice} if worker_nice is not None else {}),
        ) as live,
        sync_playwright() as pw,
    ):
        browser = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        pg = browser.new_page(viewport={"width": 1920, "height": 1080})
        pg.set_default_timeout(300_000)
        pg.goto(live.url + "/")
        pg.wait_for_selector("body[data-ready='1']")
        pg.fill("input[name=steps]", str(steps))
        pg.check("input[name=multibody]")
        if engine:
            pg.select_option("#engine", engine)
        key = pg.evaluate("window.quadgait.session")
        viewer, jobs = getattr(live.app.state, "viewer", None), live.app.state.quadgait.jobs
        for r in range(rounds + 1):
            pg.fill("input[name=stride]", "0.2" if r % 2 == 0 else "0.22")
            seq = pg.evaluate("window.quadgait.state.seq")
            _waited, browser_rate = wait_browser_idle()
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
            session = viewer.session(key) if viewer is not None else None
            drawn = None
            if session is not None and session.job == timing["job"]:
                session.client.get_render(48, 64, timeout=120)
                drawn = (time.perf_counter() - t0) * 1e3
            cpu1 = cpu_by_role()
            if r == 0:
                continue  # warm-up: worker processes, URDF meshes, the browser's first scene
            job = jobs.get(timing["job"])
            m = pg.evaluate("window.quadgait.pattern.metrics")
            mk, vt = timing["marks"], shown.get("timing") or {}
            mark = lambda k: mk.get(k, NAN)  # noqa: E731
            row = {
                TARGETED[0]: timing["plots_ms"],
                TARGETED[1]: timing["full_plots_ms"],
                TARGETED[2]: timing["robot_ms"] if shown.get("received") else NAN,
                "robot drawn (get_render, upper bound)": drawn if drawn is not None else NAN,
                "POST /jobs answered": mark("created"),
                "queued in the service": (job.started - job.created) * 1e3,
                "worker: whole walk": (job.finished - job.started) * 1e3,
                "  engine (CoM, ZMP)": m.get("compute_seconds", NAN) * 1e3,
                "  whole-body IK": m.get("ik_seconds", NAN) * 1e3,
                "  multi-body ZMP": m.get("multibody_seconds", NAN) * 1e3,
                "pattern seen by the page": mark("pattern_seen"),
                "pattern fetched": mark("pattern_fetched") - mark("pattern_seen"),
                "pattern plots drawn (plotly)": mark("pattern") - mark("pattern_fetched"),
                "done seen by the page": mark("done"),
                "result fetched (no joints)": mark("fetched") - mark("done"),
                "result parsed (JSON.parse)": mark("parsed") - mark("fetched"),
                "plots redrawn (plotly)": mark("plots") - mark("parsed"),
                "view: job JSON loaded (server)": vt.get("load_wall", NAN) * 1e3,
                "view: arrays prepared (server)": vt.get("prepare_wall", NAN) * 1e3,
                "view: scene messages made (server)": vt.get("scene_wall", NAN) * 1e3,
                "view: browser's round trip": vt.get("received_wall", NAN) * 1e3,
                "view: arrays prepared, CPU (server thread)": vt.get("prepare_cpu", NAN) * 1e3,
                "view: scene messages made, CPU (server thread)": vt.get("scene_cpu", NAN) * 1e3,
            }
            info.setdefault("browser at the click", []).append(browser_rate)
            info["engine"] = pg.evaluate("window.quadgait.pattern.engine")
            info["bytes"] = mk.get("bytes")
            rows.append(row)
            cpus.append({k: (cpu1.get(k, 0.0) - cpu0.get(k, 0.0)) * 1e3 for k in cpu1})
            print(
                f"[{view}] round {r}: plots {row[TARGETED[0]]:.0f} ms, with the whole body {row[TARGETED[1]]:.0f} ms, "
                f"robot {row[TARGETED[2]]:.0f} ms, robot drawn {row['robot drawn (get_render, upper bound)']:.0f} ms",
                flush=True,
            )
        browser.close()
    return rows, cpus, info


def phase_cpu(engine: str, steps: int, rounds: int) -> dict[str, list[float]]:
    """CPU [ms] per phase of the worker's walk, the same walk computed in this process (``time.process_time``,
    one thread: what the machine's load changes least): the engine, the whole-body IK, the multi-body ZMP and
    the yaw moment, the pattern's JSON; the stride alternating as the rounds' does."""
    import orjson

    from engine.generate import generate
    from engine.planning.footsteps import plan_walk
    from engine.planning.timeline import build_timeline
    from engine.robots.registry import load_robot
    from engine.wholebody.ik import build_ik, solve_ik
    from engine.wholebody.pipeline import YAW_COMPENSATION, add_wholebody
    from engine.wholebody.yaw_moment import yaw_moment
    from engine.wholebody.zmp import multibody_zmp_of_model

    robot = load_robot("talos")
    out: dict[str, list[float]] = {}
    for r in range(rounds + 1):
        plan = plan_walk(robot.params, steps=steps, stride=0.2 if r % 2 == 0 else 0.22)
        tl = build_timeline(plan, robot.params)
        c0 = time.process_time()
        pattern = generate(plan, robot, engine)
        c1 = time.process_time()
        ik = solve_ik(
            robot,
            pattern.com,
            tl.feet,
            footstep_index=tl.footstep_index,
            yaw_compensation=YAW_COMPENSATION,
            sampling_period=pattern.sampling_period,
        )
        c2 = time.process_time()
        solver = build_ik(robot, YAW_COMPENSATION)  # as add_wholebody computes them
        mb = multibody_zmp_of_model(solver.reduced, solver.to_reduced(ik.q), pattern.sampling_period)
        yaw_moment(robot, mb, tl.feet)
        c3 = time.process_time()
        whole = add_wholebody(pattern, tl, robot)  # (not timed: the IK again)
        c4 = time.process_time()
        orjson.dumps(whole.to_json(), option=orjson.OPT_SERIALIZE_NUMPY)
        c5 = time.process_time()
        if r == 0:
            continue  # warm-up: the robot, the engine's gains, the IK's model
        for name, v in (
            ("engine (CoM, ZMP)", c1 - c0),
            ("whole-body IK", c2 - c1),
            ("multi-body ZMP + yaw moment", c3 - c2),
            ("pattern JSON (to_json + orjson)", c5 - c4),
        ):
            out.setdefault(name, []).append(v * 1e3)
    return out


def report(view: str, rows: list[dict], cpus: list[dict], info: dict, steps: int) -> None:
    load = os.getloadavg()
    med = lambda vals: statistics.median(vals) if vals else NAN  # noqa: E731
    what = (
        "3-D view embedded (headless chromium: software WebGL)"
        if view == "embedded"
        else "3-D view off (no WebGL in the browser: plots only)"
    )
    print(
        f"\n== {what}: {steps}-step walk, whole body, {len(rows)} rounds after a warm-up, result JSON read by the "
        f"page {(info.get('bytes') or 0) / 1e6:.2f} MB, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}\n"
    )
    print(f"{'wall [ms] from the click':46s} {'median':>8s} {'max':>8s}")
    for name in rows[0]:
        v = [row[name] for row in rows]
        line = f"{name:46s} {med(v):8.0f} {max(v):8.0f}"
        if name in TARGETED:
            if math.isnan(med(v)):
                line += "   (no 3-D view)"
            else:
                line += f"   target < {TARGET_MS:.0f} ms: {'met' if med(v) < TARGET_MS else 'NOT met'}"
        print(line)
    rates = info.get("browser at the click") or []
    if rates:
        idle = sum(1 for r in rates if r < 50.0)
        print(
            f"\nthe browser at the click: idle (< 5 % of a core) in {idle} of {len(rates)} rounds; its CPU then "
            f"{statistics.median(rates):.0f} ms per s (median; with the 3-D view: its frames in software WebGL)"
        )
    print(f"\n{'CPU [ms] per round (all threads of), and their waits for a core':66s} {'median':>8s}")
    for name in sorted({k for c in cpus for k in c}):
        print(f"{name:66s} {med([c.get(name, 0.0) for c in cpus]):8.0f}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--engine", default=None, help="default: the service's default engine")
    ap.add_argument(
        "--view",
        choices=("both", "embedded", "none"),
        default="both",
        help="the 3-D view embedded in the page, off (the browser's software WebGL out of the figures), or both in turn",
    )
    ap.add_argument(
        "--worker-nice",
        type=int,
        default=None,
        help="the workers' niceness (default: the service's, settings.worker_nice): what the walk's priority against "
        "the browser's software WebGL on the same cores costs",
    )
    args = ap.parse_args()
    os.environ.setdefault("QUADGAIT_MODEL_DIR", tempfile.mkdtemp(prefix="quadgait-bench-"))
    views = ("embedded", "none") if args.view == "both" else (args.view,)
    results = [(v, *run(v, args.rounds, args.steps, args.engine, args.worker_nice)) for v in views]
    for view, rows, cpus, info in results:
        report(view, rows, cpus, info, args.steps)
    engine = args.engine or next((info.get("engine") for _v, _r, _c, info in results if info.get("engine")), None)
    if engine:
        phases = phase_cpu(engine, args.steps, max(args.rounds, 3))
        print(
            f"\nworker phases, CPU [ms] (the same {args.steps}-step walk, {engine}, in this process, median of "
            f"{len(next(iter(phases.values())))}; load average {os.getloadavg()[0]:.2f})"
        )
        for name, v in phases.items():
            print(f"{name:46s} {statistics.median(v):8.0f}")
    print("\ntargets (issue 13: from the click, under 1 s, medians):")
    for view, rows, _cpus, _info in results:
        for name in TARGETED:
            v = statistics.median([row[name] for row in rows])
            if not math.isnan(v):
                print(
                    f"  [{view}] {name:42s} {v:6.0f} ms   target < {TARGET_MS:.0f} ms: {'met' if v < TARGET_MS else 'NOT met'}"
                )
    if len(results) == 2:
        (_, emb, cpu_e, _), (_, off, cpu_o, _) = results
        med = lambda rows, k: statistics.median([r[k] for r in rows])  # noqa: E731
        gpu = statistics.median([c.get("chromium GPU (software WebGL)", 0.0) for c in cpu_e])
        print(
            f"\nthe browser's software WebGL (this machine's, not the product's): click -> plots "
            f"{med(emb, TARGETED[0]):.0f} ms with the 3-D view, {med(off, TARGETED[0]):.0f} ms without it; "
            f"chromium's GPU process {gpu:.0f} ms of CPU per round with it"
        )


if __name__ == "__main__":
    main()
