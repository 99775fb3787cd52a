"""Server-side cost of one viewer frame: ViewerScene.set_frame(k) over a 12 s pattern (target < 16 ms, 60 fps).

Runs a viser server on a free port with no browser attached (the cost measured is the scene update:
the robot's forward kinematics in ViserUrdf.update_cfg, the markers, the support polygon, the GUI
slider, all in one server.atomic()).
"""

from __future__ import annotations

import socket
import statistics
import time


def main() -> None:
    from app.viewer import ViewerScene
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk
    from engine.robots.registry import load_robot

    robot = load_robot("talos")
    # 12 s: 1.6 + 1.6 initial/final double support, (0.8 + 0.2) per step
    steps = 8
    from app.main import create_app  # noqa: F401  (the same import path the service uses)
    from fastapi.testclient import TestClient
    from app.settings import Settings

    with TestClient(create_app(Settings(pool="thread", workers=1))) as c:
        r = c.post("/api/v1/walks", json={"engine": "cart_table", "walk": {"steps": steps + 1}, "include": {"joints": True, "multibody": True}})
        r.raise_for_status()
        pattern = r.json()
    del generate, plan_walk
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    scene = ViewerScene(port, playback=False).start()
    try:
        t0 = time.perf_counter()
        scene.show(pattern, robot)
        show_s = time.perf_counter() - t0
        n = scene.n_samples
        ks = range(0, n, 2)  # a 60 fps playback at 1x shows every ~3rd sample of 5 ms; every 2nd here
        times = []
        for k in ks:
            t = time.perf_counter()
            scene.set_frame(k)
            times.append(time.perf_counter() - t)
        ms = sorted(x * 1e3 for x in times)
        p50, p99 = statistics.median(ms), ms[int(0.99 * (len(ms) - 1))]
        print(f"pattern {pattern['t'][-1]:.2f} s, {n} samples, {len(pattern['joints']['names'])} joints")
        print(f"show (URDF + meshes the first time, scene handles): {show_s * 1e3:.0f} ms")
        print(f"set_frame over {len(ms)} frames: mean {statistics.mean(ms):.2f} ms, p50 {p50:.2f} ms, p99 {p99:.2f} ms, max {ms[-1]:.2f} ms "
              f"(target < 16 ms: {'ok' if p99 < 16 else 'MISSED'})")
    finally:
        scene.stop()


if __name__ == "__main__":
    main()
