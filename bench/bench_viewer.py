"""The viewer's cost: one playback frame of a 12 s pattern, and the REST API's latency while it plays.

    .venv/bin/python bench/bench_viewer.py [--requests N]

1. Server-side cost of a frame: ``ClientScene.set_frame(k)`` (one browser's scene) for the samples a 60 fps playback at 1x
   shows (every 1/60 s of a pattern of at least 12 s, TALOS, cart-table, whole body), with one viser
   websocket client connected and reading; the planned robot alone, then with a simulated robot too
   (the planned configurations replayed as the simulated ones: the cost does not depend on the values).
   Target: p99 below one 60 fps frame period (16.7 ms).
2. The service as ``quadgait serve`` runs it (uvicorn, process worker pool, viewer in the same process):
   sequential POST /walks (cart-table, 10 steps) latency p50/p95 with the viewer idle and while it plays
   the 12 s pattern at 60 fps to a connected client, and the frame rate the playback thread achieved.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DURATION = 12.0  # [s] of pattern
FPS = 60.0
WALK = {"engine": "cart_table", "walk": {"steps": 10, "stride": 0.2}}
ROUNDS = 5  # idle / playing blocks of POST /walks, alternated


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pattern_of_at_least(duration: float, robot) -> dict:
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk

    steps = 1
    while plan_walk(robot.params, steps).duration() < duration:
        steps += 1
    return generate(plan_walk(robot.params, steps), robot, "cart_table", include={"joints", "multibody"}).to_json()


def stats_ms(xs: list[float]) -> str:
    ms = sorted(x * 1e3 for x in xs)
    p = lambda q: ms[min(len(ms) - 1, int(q * (len(ms) - 1) + 0.5))]  # noqa: E731
    return f"mean {statistics.mean(ms):.2f} ms, p50 {p(0.5):.2f} ms, p95 {p(0.95):.2f} ms, p99 {p(0.99):.2f} ms, max {ms[-1]:.2f} ms"


def frame_costs(scene, t: np.ndarray) -> list[float]:
    out = []
    for k in np.searchsorted(t, np.arange(0.0, t[-1], 1.0 / FPS)):
        t0 = time.perf_counter()
        scene.set_frame(int(k))
        out.append(time.perf_counter() - t0)
    return out


def part_frames(robot, pattern: dict) -> None:
    from app.viewer import Viewer
    from tests.viser_client import connect

    viewer = Viewer(free_port(), playback=False).start()
    client, scene = connect(viewer)
    try:
        t0 = time.perf_counter()
        scene.show(pattern, robot)
        print(f"show (URDF + meshes the first time, scene handles): {(time.perf_counter() - t0) * 1e3:.0f} ms")
        t = np.asarray(pattern["t"])
        costs = frame_costs(scene, t)
        p99 = sorted(costs)[int(0.99 * (len(costs) - 1))] * 1e3
        print(
            f"set_frame, planned robot, {len(costs)} frames at {FPS:.0f} fps: {stats_ms(costs)} (target p99 < {1e3 / FPS:.1f} ms: {'ok' if p99 < 1e3 / FPS else 'MISSED'})"
        )
        sim = {
            **pattern,
            "simulation": {"walked": True, "fall_time": None, "cop": pattern["zmp"], "q": pattern["joints"]["q"]},
        }
        t0 = time.perf_counter()
        scene.show(sim, robot)
        print(
            f"show with a simulated robot (its tinted meshes the first time): {(time.perf_counter() - t0) * 1e3:.0f} ms"
        )
        costs = frame_costs(scene, t)
        p99 = sorted(costs)[int(0.99 * (len(costs) - 1))] * 1e3
        print(
            f"set_frame, planned + simulated robots: {stats_ms(costs)} (target p99 < {1e3 / FPS:.1f} ms: {'ok' if p99 < 1e3 / FPS else 'MISSED'})"
        )
        time.sleep(0.5)
        print(f"the client received {client.messages} messages, {client.bytes / 1e6:.1f} MB")
    finally:
        client.close()
        viewer.stop()


def latencies(base: str, n: int) -> list[float]:
    import httpx

    out = []
    with httpx.Client(base_url=base, timeout=60) as c:
        for _ in range(n):
            t0 = time.perf_counter()
            r = c.post("/api/v1/walks", json=WALK)
            out.append(time.perf_counter() - t0)
            r.raise_for_status()
    return out


def part_api(robot, pattern: dict, n: int) -> None:
    from tests.browser.conftest import LiveServer

    from tests.viser_client import connect

    with LiveServer(viewer_enabled=True, viewer_port=free_port()) as srv:
        srv.app.state.viewer.show(pattern, robot)
        client, scene = connect(srv.app.state.viewer)  # the browser's scene: it plays
        try:
            latencies(srv.url, 5)  # warm the workers
            scene.playing = True
            f0, m0, t0 = scene.frames_played, client.messages, time.monotonic()
            time.sleep(3.0)
            dt = time.monotonic() - t0
            scene.playing = False
            print(
                f"playback alone: {(scene.frames_played - f0) / dt:.1f} frames/s played, {(client.messages - m0) / dt:.1f} messages/s to the client (target {FPS:.0f})"
            )
            # idle and playing blocks interleaved, so that the machine's other load weighs on both alike
            idle, playing, frames, messages, busy = [], [], 0, 0, 0.0
            for _ in range(ROUNDS):
                idle += latencies(srv.url, n // ROUNDS)
                scene.playing = True
                f0, m0, t0 = scene.frames_played, client.messages, time.monotonic()
                playing += latencies(srv.url, n // ROUNDS)
                busy += time.monotonic() - t0
                frames += scene.frames_played - f0
                messages += client.messages - m0
                scene.playing = False
            print(
                f"POST /walks ({srv.settings.pool} pool, {srv.settings.workers} workers), viewer idle:    {stats_ms(idle)}"
            )
            print(f"POST /walks, viewer playing at {FPS:.0f} fps: {stats_ms(playing)}")
            q95 = lambda xs: sorted(xs)[int(0.95 * (len(xs) - 1))]  # noqa: E731
            print(
                f"playback during those requests: {frames / busy:.1f} frames/s played, {messages / busy:.1f} messages/s to the client; "
                f"POST /walks playing/idle: p50 {statistics.median(playing) / statistics.median(idle):.2f}, p95 {q95(playing) / q95(idle):.2f}"
            )
        finally:
            client.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--requests", type=int, default=200, help="POST /walks per condition")
    args = ap.parse_args()
    from engine.robots.registry import load_robot

    robot = load_robot("talos")
    pattern = pattern_of_at_least(DURATION, robot)
    print(
        f"pattern {pattern['t'][-1]:.2f} s, {len(pattern['t'])} samples, {len(pattern['footsteps']) - 2} steps, {len(pattern['joints']['names'])} joints"
    )
    part_frames(robot, pattern)
    part_api(robot, pattern, args.requests)


if __name__ == "__main__":
    main()
