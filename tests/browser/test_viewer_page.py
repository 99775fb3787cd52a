"""The 3-D viewer (viser) in headless chromium: after POST /viewer/show, the robot is drawn where it stands.

The scene streams in over the websocket and software WebGL renders it at its own pace on a loaded
machine, so every check polls screenshots until a condition holds (or a generous deadline passes).
"""

from __future__ import annotations

import time

import httpx
import numpy as np

from tests.browser.conftest import save
from tests.browser.test_page import pixels

VIEW = {"width": 1000, "height": 760}
DEADLINE = 120.0  # [s] to render on a loaded 2-core machine
POLL = 0.5  # [s] between screenshots while waiting


def robot_region(img: np.ndarray) -> np.ndarray:
    # the robot stands near the origin, which the initial camera looks at: the middle of the canvas
    h, w = img.shape[:2]
    return img[int(h * 0.15) : int(h * 0.85), int(w * 0.3) : int(w * 0.7)]


def changed(a: np.ndarray, b: np.ndarray) -> float:
    """Fraction of pixels of the robot's region that differ by more than 30 in some channel."""
    return float((np.abs(robot_region(a) - robot_region(b)).max(axis=2) > 30).mean())


def settled(pg, deadline: float) -> np.ndarray:
    """A screenshot once two in a row agree (the scene has arrived and is rendered)."""
    prev = pixels(pg.screenshot())
    while time.monotonic() < deadline:
        time.sleep(POLL)
        cur = pixels(pg.screenshot())
        if changed(prev, cur) < 1e-3 and (cur < 250).any():
            return cur
        prev = cur
    raise AssertionError("the viewer page never settled")


def session_of(viewer, before: set, timeout: float = DEADLINE):
    """The ClientScene the viewer made for the browser that connected after ``before`` was taken."""
    deadline = time.monotonic() + timeout
    while not (new := set(viewer.sessions) - before):
        assert time.monotonic() < deadline, "the viewer made no scene for the browser"
        time.sleep(0.05)
    (cid,) = new
    return viewer.sessions[cid]


def test_viewer_shows_the_robot(browser, live):
    viewer = live.app.state.viewer
    assert viewer is not None and viewer.server is not None
    with httpx.Client(base_url=live.url + "/api/v1", timeout=180) as c:
        jid = c.post(
            "/jobs",
            json={
                "engine": "cart_table",
                "walk": {"steps": 4, "stride": 0.2},
                "include": {"joints": True, "multibody": True},
            },
        ).json()["id"]
        while c.get(f"/jobs/{jid}").json()["state"] not in ("done", "failed"):
            time.sleep(0.05)
        p = c.get(f"/jobs/{jid}/result")
        assert p.status_code == 200, p.text
        r = c.post("/viewer/show", json={"job": jid})  # a pattern with joints is larger than the body limit
        assert r.status_code == 200, r.text
        assert r.json()["robot"] is True and r.json()["samples"] == len(p.json()["t"])
    ctx = browser.new_context(viewport=VIEW, device_scale_factor=1)
    ctx.set_default_timeout(DEADLINE * 1e3)  # software WebGL on a loaded machine: a screenshot or a click can take long
    try:
        pg = ctx.new_page()
        before = set(viewer.sessions)
        pg.goto(viewer.url)
        pg.wait_for_selector("canvas", state="attached", timeout=60_000)
        scene = session_of(viewer, before)  # this browser's scene, showing the pattern shown last
        assert scene.n_samples == len(p.json()["t"])
        deadline = time.monotonic() + DEADLINE
        scene.set_labels_visible(False)  # the labels are drawn over the robot: off, only the meshes change below
        scene.follow = False  # a camera close to the robot, held: the comparison below is about its meshes
        scene.client.camera.position = (1.2, -1.9, 1.2)
        scene.client.camera.look_at = (0.0, 0.0, 0.6)
        scene.set_robot_visible("/robot", False)
        without = settled(pg, deadline)
        save(pg.screenshot(), "viewer-without-robot.png")
        scene.set_robot_visible("/robot", True)
        frac = 0.0
        while time.monotonic() < deadline:
            shot = pixels(png := pg.screenshot())
            frac = changed(shot, without)
            if frac > 0.03:
                break
            time.sleep(POLL)
        save(png, "viewer-with-robot.png")
        assert frac > 0.03, f"only {frac:.3%} of the robot's region changed when the robot was shown"
        # the README's picture: mid-walk, closer, with the ZMP trails, the swing-foot paths and the labels
        scene.set_labels_visible(True)
        k = int(
            np.searchsorted(
                scene._arrays["t"],
                0.5 * (p.json()["footsteps"][3]["lift_off"] + p.json()["footsteps"][3]["touch_down"]),
            )
        )
        scene.set_frame(k)
        com = scene._arrays["com"][k]
        scene.client.camera.position = (com[0] + 1.3, com[1] - 1.9, 1.9)
        scene.client.camera.look_at = (com[0] + 0.15, com[1], 0.25)
        close = pg.locator(".mantine-Notification-closeButton")  # the "software WebGL" notice
        if close.count():
            close.first.click()
        save(pixels_to_png(settled(pg, time.monotonic() + DEADLINE)), "viewer.png", docs=True)
    finally:
        ctx.close()


def pixels_to_png(img: np.ndarray) -> bytes:
    import io

    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(img.astype(np.uint8)).save(out, format="PNG")
    return out.getvalue()


def test_viewer_show_rejects_a_non_pattern(live):
    with httpx.Client(base_url=live.url + "/api/v1", timeout=30) as c:
        r = c.post("/viewer/show", json={"t": []})
        assert r.status_code == 422


def test_two_browsers_have_their_own_panels(browser, live):
    """Two browser contexts on the viewer: one's failed Generate shows in its panel only."""
    viewer = live.app.state.viewer
    ctxs, pages, sessions = [], [], []
    try:
        for _ in range(2):
            ctx = browser.new_context(viewport=VIEW, device_scale_factor=1)
            ctx.set_default_timeout(DEADLINE * 1e3)
            pg = ctx.new_page()
            before = set(viewer.sessions)
            pg.goto(viewer.url)
            pg.wait_for_selector("canvas", state="attached", timeout=60_000)
            ctxs.append(ctx)
            pages.append(pg)
            sessions.append(session_of(viewer, before))
        a, b = sessions
        assert a is not b
        a.gui.engine.value = "cart_table"
        a.gui.steps.value = 0  # as typed in A's panel
        th = a.gui.start_generate()
        th.join(120)
        assert "Generate failed" in a.gui.status.content
        pages[0].get_by_text("Generate failed").first.wait_for(timeout=60_000)
        save(pages[0].screenshot(), "viewer-panel-a.png")
        time.sleep(1.0)  # B's page had as long to receive what A got
        assert pages[1].get_by_text("Generate failed").count() == 0
        assert pages[1].get_by_text("walk.steps").count() == 0
        save(pages[1].screenshot(), "viewer-panel-b.png")
    finally:
        for ctx in ctxs:
            ctx.close()
