"""The viewer scene (viser, no browser), the /viewer/show route and the page served at /."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from app.viewer.scene import LEFT_RGB, RIGHT_RGB, SWING_POINTS, TRAIL_SECONDS, swing_paths
from engine.engines import ENGINES

API = "/api/v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(Settings(pool="thread", workers=1, viewer_enabled=True, viewer_port=free_port())), raise_server_exceptions=False) as c:
        yield c


@pytest.fixture(scope="module")
def pattern(client):
    r = client.post(f"{API}/walks", json={"engine": "cart_table", "walk": {"steps": 3}, "include": {"joints": True, "multibody": True}})
    assert r.status_code == 200, r.text
    return r.json()


def test_page_is_served(client):
    r = client.get("/")
    assert r.status_code == 200 and "<canvas" in r.text and "app.js" in r.text
    assert client.get("/app.js").status_code == 200 and client.get("/style.css").status_code == 200
    assert client.get(f"{API}/health").status_code == 200  # the API still wins over the static mount


def test_show_and_frames(client, pattern):
    r = client.post(f"{API}/viewer/show", json=pattern)
    assert r.status_code == 200, r.text
    assert r.json()["robot"] is True and r.json()["footsteps"] == len(pattern["footsteps"])
    scene = client.app.state.viewer
    k = len(pattern["t"]) // 2
    handles = dict(scene._h)
    scene.set_frame(k)
    assert dict(scene._h) == handles  # updated, not re-added
    np.testing.assert_allclose(scene._h["/com/point"].position, pattern["com"][k], atol=1e-9)
    np.testing.assert_allclose(scene._h["/com/ground"].position[:2], pattern["com"][k][:2], atol=1e-9)
    # the support polygon drawn is the one of sample k, every edge of it
    poly = next(sp for sp in reversed(pattern["support_polygons"]) if sp["t_start"] <= pattern["t"][k])
    v = np.asarray(poly["vertices"])
    drawn = np.asarray(scene._h["/support"].points)
    np.testing.assert_allclose(drawn[: len(v), 0, :2], v, atol=1e-9)
    np.testing.assert_allclose(drawn[: len(v), 1, :2], np.roll(v, -1, axis=0), atol=1e-9)
    for name, series in (("reference", "zmp_reference"), ("model", "zmp"), ("multibody", "zmp_multibody")):
        np.testing.assert_allclose(scene._h[f"/zmp/{name}"].position[:2], pattern[series][k], atol=1e-6)
        trail = np.asarray(scene._h[f"/trails/{name}"].points)
        # a connected polyline from TRAIL_SECONDS ago to the marker
        np.testing.assert_allclose(trail[1:, 0], trail[:-1, 1], atol=1e-6)
        np.testing.assert_allclose(trail[-1, 1, :2], pattern[series][k], atol=1e-6)
        k0 = k - scene._arrays["trail_offsets"][0]
        np.testing.assert_allclose(trail[0, 0, :2], pattern[series][k0], atol=1e-6)
        assert pattern["t"][k] - pattern["t"][k0] == pytest.approx(TRAIL_SECONDS, abs=2 * pattern["sampling_period"])
    np.testing.assert_allclose(scene._h["/robot"].position, pattern["joints"]["q"][k][:3], atol=1e-9)
    # the vectorized joint frames equal ViserUrdf.update_cfg's
    motion = scene._arrays["motions"]["/robot"]
    view = motion.view
    fast = [(f.wxyz.copy(), f.position.copy()) for f in view._joint_frames]
    view.update_cfg(motion.cfg[k])
    for (w1, p1), f in zip(fast, view._joint_frames):
        assert min(np.abs(w1 - f.wxyz).max(), np.abs(w1 + f.wxyz).max()) < 1e-6
        np.testing.assert_allclose(p1, f.position, atol=1e-6)
    scene.seek(1.0)
    assert abs(scene._arrays["t"][scene.k] - 1.0) < 0.006


def test_playback_moves_the_frames_and_the_slider(client, pattern):
    scene = client.app.state.viewer
    client.post(f"{API}/viewer/show", json=pattern).raise_for_status()
    assert scene.k == 0
    scene.speed = 4.0
    scene.playing = True
    try:
        deadline = time.monotonic() + 60
        while scene.k < 10:
            assert time.monotonic() < deadline, "playback did not advance"
            time.sleep(0.02)
    finally:
        scene.playing = False
    with scene._lock:  # a frame being drawn finishes; none follows
        k = scene.k
    time.sleep(0.2)  # paused: the playback thread leaves the frame alone
    assert scene.k == k
    assert scene.gui.time.value == pytest.approx(pattern["t"][k], abs=1e-6)
    scene.speed = 1.0


def drawn_link_position(scene, root: str, link: str) -> np.ndarray:
    """World position of a URDF link as the viewer draws it: the root's pose, then the joint frames."""
    import viser.transforms as tf

    view = scene._arrays["motions"][root].view
    joints = list(view._urdf.joint_map.values())
    by_child = {j.child: i for i, j in enumerate(joints)}
    chain = []
    while link in by_child:
        i = by_child[link]
        chain.append(view._joint_frames[i])
        link = joints[i].parent
    h = scene._h[root]
    T = tf.SE3.from_rotation_and_translation(tf.SO3(np.asarray(h.wxyz)), np.asarray(h.position))
    for f in reversed(chain):
        T = T @ tf.SE3.from_rotation_and_translation(tf.SO3(np.asarray(f.wxyz)), np.asarray(f.position))
    return T.translation()


def test_the_drawn_robot_stands_on_its_footsteps(client, pattern):
    """The robot's drawn soles are at the footsteps the rectangles are drawn at (start and stance feet)."""
    scene = client.app.state.viewer
    client.post(f"{API}/viewer/show", json=pattern).raise_for_status()
    robot = client.app.state.quadgait.catalog.get("talos")
    sole = robot.params.sole
    fs = pattern["footsteps"]
    t = np.asarray(pattern["t"])
    checks = [(0, fs[0]), (0, fs[1])]
    for j in range(2, len(fs)):  # mid-swing of footstep j: footstep j-1 is the stance foot
        k = int(np.searchsorted(t, 0.5 * (fs[j]["lift_off"] + fs[j]["touch_down"])))
        checks.append((k, fs[j - 1]))
    for k, f in checks:
        scene.set_frame(k)
        p = drawn_link_position(scene, "/robot", robot.sole_frames[f["side"]])
        np.testing.assert_allclose(p, [f["x"], f["y"], 0.0], atol=1e-6)
    for i, f in enumerate(fs):  # and each rectangle is that footstep's sole
        box = scene._h[f"/footsteps/{i:03d}"]
        cy = sole.center_y if f["side"] == "left" else -sole.center_y
        c, s = np.cos(f["yaw"]), np.sin(f["yaw"])
        np.testing.assert_allclose(box.position[:2], [f["x"] + c * sole.center_x - s * cy, f["y"] + s * sole.center_x + c * cy], atol=1e-9)
        np.testing.assert_allclose(box.dimensions[:2], [sole.length, sole.width])


def test_swing_paths_are_the_motion_of_the_swing_soles(client, pattern):
    import pinocchio as pin

    robot = client.app.state.quadgait.catalog.get("talos")
    fs = pattern["footsteps"]
    segs, colours = swing_paths(fs, robot.params.step_height)
    per = SWING_POINTS - 1
    assert len(segs) == per * (len(fs) - 2)
    data = robot.model.createData()
    t = np.asarray(pattern["t"])
    for j in range(2, len(fs)):
        path = segs[(j - 2) * per : (j - 1) * per]
        prev = next(f for f in reversed(fs[:j]) if f["side"] == fs[j]["side"])
        np.testing.assert_allclose(path[0, 0], [prev["x"], prev["y"], 0.0], atol=1e-12)
        np.testing.assert_allclose(path[-1, 1], [fs[j]["x"], fs[j]["y"], 0.0], atol=1e-12)
        assert path[:, :, 2].max() == pytest.approx(robot.params.step_height, rel=1e-2)
        assert tuple(colours[(j - 2) * per, 0]) == (LEFT_RGB if fs[j]["side"] == "left" else RIGHT_RGB)
        # at mid-swing the sole frame of the joint trajectory is on the path's middle point
        k = int(np.searchsorted(t, 0.5 * (fs[j]["lift_off"] + fs[j]["touch_down"])))
        tau = (t[k] - fs[j]["lift_off"]) / (fs[j]["touch_down"] - fs[j]["lift_off"])
        pin.framesForwardKinematics(robot.model, data, np.asarray(pattern["joints"]["q"][k]))
        sole = data.oMf[robot.model.getFrameId(robot.sole_frames[fs[j]["side"]])].translation
        mid = path[per // 2, 0]  # SWING_POINTS is odd: the middle point is tau = 1/2
        assert tau == pytest.approx(0.5, abs=0.01)
        np.testing.assert_allclose(sole, mid, atol=1e-6)


def with_simulation(pattern: dict, walked_fraction: float = 0.6) -> dict:
    """A synthetic ``simulation`` part in issue 8's format: a CoP off the model ZMP, a robot 5 cm aside that stops early."""
    n = len(pattern["t"])
    m = int(n * walked_fraction)
    q = np.asarray(pattern["joints"]["q"])[:m].copy()
    q[:, 1] += 0.05
    cop = (np.asarray(pattern["zmp"])[:m] + [0.01, -0.005]).tolist()
    cop[10:20] = [[None, None]] * 10  # no foot touching: null, as engine.simulation writes it
    return {**pattern, "simulation": {"walked": False, "fall_time": pattern["t"][m - 1], "cop": cop, "q": q.tolist(),
                                      "cop_error_max": 0.02, "cop_error_rms": 0.01}}


def test_show_replays_a_simulation_beside_the_plan(client, pattern):
    scene = client.app.state.viewer
    p = with_simulation(pattern)
    robot = client.app.state.quadgait.catalog.get("talos")
    summary = scene.show(p, robot)  # (over HTTP it is more than the body limit: {"job": id} shows such patterns)
    assert summary["simulated_robot"] is True and summary["robot"] is True
    m = len(p["simulation"]["q"])
    for k in (m // 2, m + 10):  # past the fall: the simulated robot and CoP hold their last sample
        scene.set_frame(k)
        ks = min(k, m - 1)
        np.testing.assert_allclose(scene._h["/sim_robot"].position, p["simulation"]["q"][ks][:3], atol=1e-9)
        np.testing.assert_allclose(scene._h["/robot"].position, p["joints"]["q"][k][:3], atol=1e-9)
        np.testing.assert_allclose(scene._h["/zmp/cop"].position[:2], p["simulation"]["cop"][ks], atol=1e-6)
    scene.set_frame(15)
    assert not scene._h["/zmp/cop"].visible
    scene.set_frame(25)
    assert scene._h["/zmp/cop"].visible
    trail = np.asarray(scene._h["/trails/cop"].points)
    assert np.isfinite(trail).all()
    fs = p["footsteps"]
    scene.set_frame(0)
    np.testing.assert_allclose(drawn_link_position(scene, "/sim_robot", robot.sole_frames["left"]), [fs[1]["x"], fs[1]["y"] + 0.05, 0.0], atol=1e-6)
    assert "fell at" in scene.gui.info.content and scene.gui.simulated.visible
    # hidden: not drawn and not updated
    scene.set_robot_visible("/sim_robot", False)
    before = tuple(scene._h["/sim_robot"].position)
    scene.set_frame(m // 4)
    assert not scene._h["/sim_robot"].visible and tuple(scene._h["/sim_robot"].position) == before
    scene.set_robot_visible("/sim_robot", True)
    bad = {**p, "simulation": {**p["simulation"], "q": [[0.0, 1.0]]}}
    with pytest.raises(ValueError, match="simulation.q"):
        scene.show(bad, robot)
    assert scene._pattern is p  # the scene kept the pattern it had


def finished_job(client, body: dict, timeout: float = 300.0) -> str:
    """The id of a job of ``body``, once it is done (polled; the deadline is generous for a loaded machine)."""
    r = client.post(f"{API}/jobs", json=body)
    assert r.status_code == 202, r.text
    jid = r.json()["id"]
    deadline = time.monotonic() + timeout
    while (state := client.get(f"{API}/jobs/{jid}").json()["state"]) not in ("done", "failed"):
        assert time.monotonic() < deadline, f"job {jid} still {state}"
        time.sleep(0.05)
    assert state == "done", client.get(f"{API}/jobs/{jid}/result").text
    return jid


def test_a_simulated_pattern_is_replayed(client):
    """A real simulation part (include.simulation: engine.simulation in MuJoCo), shown by its job id."""
    jid = finished_job(client, {"engine": "cart_table", "walk": {"steps": 1}, "include": {"simulation": True}})
    p = client.get(f"{API}/jobs/{jid}/result").json()
    r = client.post(f"{API}/viewer/show", json={"job": jid})
    assert r.status_code == 200, r.text
    assert r.json()["simulated_robot"] is True
    scene = client.app.state.viewer
    sim = p["simulation"]
    k = len(sim["q"]) // 2
    scene.set_frame(k)
    np.testing.assert_allclose(scene._h["/sim_robot"].position, sim["q"][k][:3], atol=1e-9)
    if sim["cop"][k][0] is not None:
        np.testing.assert_allclose(scene._h["/zmp/cop"].position[:2], sim["cop"][k], atol=1e-6)
    assert ("walked" if sim["walked"] else "fell at") in scene.gui.info.content


def test_metrics_are_listed_in_the_panel(client, pattern):
    client.post(f"{API}/viewer/show", json=pattern).raise_for_status()
    text = client.app.state.viewer.gui.info.content
    for key in ("zmp_error_max", "multibody_zmp_error_max", "support_margin_min", "compute_seconds"):
        assert f"{pattern['metrics'][key] * 1e3:.2f}" in text, key


def test_show_without_joints(client):
    p = client.post(f"{API}/walks", json={"engine": "cart_table", "walk": {"steps": 2}}).json()
    r = client.post(f"{API}/viewer/show", json=p)
    assert r.status_code == 200 and r.json()["robot"] is False
    assert not client.app.state.viewer._h["/robot"].visible


def test_show_a_job_by_id(client):
    jid = finished_job(client, {"engine": "cart_table", "walk": {"steps": 2}})
    r = client.post(f"{API}/viewer/show", json={"job": jid})
    assert r.status_code == 200, r.text
    assert r.json()["samples"] == len(client.get(f"{API}/jobs/{jid}/result").json()["t"])
    assert client.post(f"{API}/viewer/show", json={"job": "nope"}).status_code == 404
    v = client.get(f"{API}/viewer").json()
    assert v["enabled"] is True and v["port"] == client.app.state.viewer.port and v["samples"] == r.json()["samples"]


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_generate_from_the_panel(client, engine):
    """Generate runs as a job of the service and does what POST /walks does with the same request:
    shows the same pattern, or the same error (e.g. a quadratic engine for a robot not identified yet)."""
    gui = client.app.state.viewer.gui
    assert set(gui.engine.options) == set(ENGINES) and "talos" in gui.robot.options
    gui.engine.value = engine
    gui.steps.value = 2
    gui.wholebody.value = False
    seen = []
    walks = gui.walks
    real = walks.generate
    walks.generate = lambda body, progress: real(body, lambda f, m: (seen.append(f), progress(f, m)))
    try:
        th = gui.start_generate()
        assert th is not None
        th.join(300)
    finally:
        walks.generate = real
    assert not th.is_alive()
    assert not gui.progress.visible and not gui.generate.disabled
    direct = client.post(f"{API}/walks", json=gui.request_body())
    if direct.status_code != 200:
        detail = direct.json()["detail"]
        msg = detail[0]["msg"] if isinstance(detail, list) else detail
        assert "Generate failed" in gui.status.content and f"({direct.status_code})" in gui.status.content and msg in gui.status.content, gui.status.content
        return
    assert "job `" in gui.status.content, gui.status.content
    jid = gui.status.content.split("`")[1]
    assert client.get(f"{API}/jobs/{jid}").json()["state"] == "done"
    scene = client.app.state.viewer
    assert scene.n_samples == len(direct.json()["t"]) and scene._pattern["engine"] == engine
    np.testing.assert_allclose(scene._arrays["zmp"], direct.json()["zmp"], atol=1e-9)
    assert seen and seen[-1] == 1.0 and all(b >= a for a, b in zip(seen, seen[1:]))


def test_generate_shows_the_progress_of_an_iterative_engine(client, monkeypatch):
    from engine.engines.cart_table import CartTableEngine

    class Iterating(CartTableEngine):
        """A test double: the cart-table's pattern, reported as 5 iterations."""

        name = "iterating"

        def solve(self, timeline, robot, options, progress=None, *rest, **kw):
            for i in range(5):
                if progress is not None:
                    progress(i / 5, f"iteration {i + 1}/5")
                time.sleep(0.3)  # long enough for the panel's polling to see every report
            return super().solve(timeline, robot, options, progress, *rest, **kw)

    monkeypatch.setitem(ENGINES, "iterating", Iterating())
    gui = client.app.state.viewer.gui
    gui.engine.options = gui.walks.engine_names()  # as when a browser connects
    gui.engine.value = "iterating"
    gui.steps.value, gui.stride.value = 2, 0.2
    gui.wholebody.value = False
    bars, texts = [], []
    th = gui.start_generate()
    while th.is_alive():
        bars.append(gui.progress.value)
        texts.append(gui.status.content)
        time.sleep(0.05)
    assert "job `" in gui.status.content, gui.status.content
    assert any(0.0 < b < 100.0 for b in bars), bars
    assert any("iteration" in t and "%" in t for t in texts)
    assert not gui.progress.visible


def test_generate_errors_are_shown_and_the_viewer_stays_up(client):
    gui = client.app.state.viewer.gui
    gui.engine.value = "cart_table"
    gui.wholebody.value = False
    for field, value, words in (("steps", 0, ("walk.steps",)), ("stride", 2.0, ("422", "limit"))):
        getattr(gui, field).value = value
        th = gui.start_generate()
        th.join(120)
        assert "Generate failed" in gui.status.content and all(w in gui.status.content for w in words), gui.status.content
        gui.steps.value, gui.stride.value = 2, 0.2
    scene = client.app.state.viewer
    scene.set_frame(3)  # still drawing
    assert scene.k == min(3, scene.n_samples - 1) and not gui.generate.disabled


def test_show_rejects_a_non_pattern(client):
    assert client.post(f"{API}/viewer/show", json={"t": [0.0]}).status_code == 422
    assert client.post(f"{API}/viewer/show", json={"t": [0.0], "com": [[0, 0, 1]], "zmp": [[0, 0]], "zmp_reference": [[0, 0]], "simulation": []}).status_code == 422


@pytest.mark.parametrize("break_it", [
    lambda p: p["footsteps"][2].pop("x"),
    lambda p: p["footsteps"][0].update(side=None),
    lambda p: p.update(com=p["com"][:-3]),
    lambda p: p["joints"].update(q=[row[:-2] for row in p["joints"]["q"]]),
    lambda p: p["support_polygons"][0].update(vertices=[[0.0]]),
    lambda p: p.update(robot="no_such_robot"),
], ids=["footstep-without-x", "footstep-side", "short-com", "narrow-q", "polygon", "robot"])
def test_a_broken_pattern_is_a_4xx_and_the_scene_keeps_its_own(client, pattern, break_it):
    import copy

    scene = client.app.state.viewer
    client.post(f"{API}/viewer/show", json=pattern).raise_for_status()
    shown, footsteps = scene._pattern, [n for n in scene._h if n.startswith("/footsteps/")]
    bad = copy.deepcopy(pattern)
    break_it(bad)
    r = client.post(f"{API}/viewer/show", json=bad)
    assert r.status_code in (404, 422), (r.status_code, r.text[:300])
    assert scene._pattern is shown and [n for n in scene._h if n.startswith("/footsteps/")] == footsteps
    scene.set_frame(5)
    assert scene.k == 5


def test_viewer_off():
    with TestClient(create_app(Settings(pool="thread", workers=1))) as c:
        assert c.post(f"{API}/viewer/show", json={"t": [0.0]}).status_code == 409
        assert c.get(f"{API}/viewer").json() == {"enabled": False, "port": None, "samples": 0}


def test_page_is_served_from_a_wheel_install(tmp_path):
    """The Docker image pip-installs the project non-editable: the page must come with the package.

    The wheel is built from exactly what the Dockerfile copies, unpacked, and imported with the
    repository off the path (cwd elsewhere, the unpacked wheel first on PYTHONPATH).
    """
    import os
    import shutil
    import subprocess
    import sys
    import zipfile

    from tests.test_docker_steps import ROOT, instructions

    src = tmp_path / "src"
    src.mkdir()
    for op, rest in instructions():
        if op != "COPY":
            continue
        *sources, _dest = rest.split()
        for pattern in sources:
            for p in ROOT.glob(pattern):
                dest = src / p.name
                if p.is_dir():
                    shutil.copytree(p, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
                else:
                    shutil.copy2(p, dest)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "dist"), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = (tmp_path / "dist").glob("quadgait-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    for f in ("index.html", "app.js", "style.css"):
        assert f"app/static/{f}" in names, names
    site = tmp_path / "site"
    zipfile.ZipFile(whl).extractall(site)
    probe = (
        "import sys, app.main as m\n"
        "from fastapi.testclient import TestClient\n"
        f"assert str(m.STATIC_DIR).startswith({str(site)!r}), m.STATIC_DIR\n"
        "r = TestClient(m.create_app()).get('/')\n"
        "assert r.status_code == 200 and 'app.js' in r.text, r.status_code\n"
        "print('ok', m.STATIC_DIR)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout + r.stderr[-2000:]
