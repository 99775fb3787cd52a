"""The workspace page's latency: from the Compute click to the plots drawn and the robot updated in the 3-D view.

    .venv/bin/python bench/bench_workspace.py [--rounds N] [--steps 10] [--engine NAME]

The service as ``quadgait serve`` runs it (uvicorn, process worker pool, the 3-D view on), the page in
headless Debian chromium at 1920x1080 (software WebGL). A walk of ``--steps`` steps with the whole body
(joints, multi-body ZMP) is computed ``--rounds`` times after one warm-up, the stride alternating between
0.20 and 0.22 m so that every round is a new pattern. Per round:

- plots: the click (the page's submit handler) to the four plots drawn (``state.timing.plots_ms``);
- robot (service): the click to POST /viewer/show answered, i.e. the page's 3-D view has the new pattern
  and its messages are queued to the browser (``state.timing.robot_ms``);
- robot (browser): the click to the viser client in the iframe holding the new last footstep's pose
  (its scene tree, ``window.__viserSceneTree``), polled every 20 ms.

Target (issue 13): under 1 s to the plots and the robot. Every figure depends on the machine's load:
the load average is printed with them.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FOOT_X = """(want) => {
  const st = window.__viserSceneTree && window.__viserSceneTree.getState();
  if (!st) return null;
  const names = Object.keys(st).filter((n) => /^\\/footsteps\\/\\d+$/.test(n)).sort();
  if (!names.length) return null;
  const node = st[names[names.length - 1]], m = node && (node.message || node);
  const pos = (m.props && m.props.position) || m.position || (node.poseUpdateState && node.position);
  return pos ? [names.length, pos[0]] : [names.length, null];
}"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--engine", default=None, help="default: the service's default engine")
    args = ap.parse_args()
    os.environ.setdefault("QUADGAIT_MODEL_DIR", tempfile.mkdtemp(prefix="quadgait-bench-"))
    from playwright.sync_api import sync_playwright

    from tests.browser.conftest import ARGS, CHROMIUM, LiveServer, free_port

    rows = []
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
        frame = None
        for r in range(args.rounds + 1):
            stride = 0.2 if r % 2 == 0 else 0.22
            pg.fill("input[name=stride]", f"{stride}")
            seq = pg.evaluate("window.quadgait.state.seq")
            want_x = None
            pg.click("#go")
            t0 = time.perf_counter()
            pg.wait_for_function(
                f"window.quadgait.state.seq > {seq} && ['plotted', 'error'].includes(document.body.dataset.state)"
            )
            if pg.evaluate("document.body.dataset.state") != "plotted":
                raise SystemExit("the walk failed: " + pg.inner_text("#error"))
            timing = pg.evaluate("window.quadgait.state.timing")
            want_x = pg.evaluate("(() => { const f = window.quadgait.pattern.footsteps; return f[f.length - 1].x; })()")
            frame = frame or next(
                (f for f in pg.frames if f.url.startswith(f"http://127.0.0.1:{live.app.state.viewer.port}")), None
            )
            browser_s = None
            while frame is not None and time.perf_counter() - t0 < 60:
                got = frame.evaluate(FOOT_X)
                if got and got[1] is not None and abs(got[1] - want_x) < 1e-6:
                    browser_s = time.perf_counter() - t0  # measured from the bench's click: an upper bound
                    break
                time.sleep(0.02)
            if r == 0:
                continue  # warm-up: worker processes, URDF meshes, the browser's first scene
            rows.append((timing["plots_ms"], timing["robot_ms"], browser_s * 1e3 if browser_s else float("nan")))
            print(
                f"round {r}: plots {timing['plots_ms']:.0f} ms, robot (service) {timing['robot_ms']:.0f} ms, "
                f"robot (browser) {rows[-1][2]:.0f} ms"
            )
        browser.close()
    load = os.getloadavg()
    print(
        f"\n{args.steps}-step walk, whole body, {args.rounds} rounds, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}"
    )
    for i, what in enumerate(("click -> plots", "click -> robot (service)", "click -> robot (browser)")):
        v = [row[i] for row in rows]
        print(f"{what:28s} median {statistics.median(v):7.0f} ms   max {max(v):7.0f} ms   (target < 1000 ms)")


if __name__ == "__main__":
    main()
