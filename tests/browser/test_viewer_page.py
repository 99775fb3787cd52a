"""The 3-D viewer (viser) in headless chromium: after POST /viewer/show, the robot is drawn where it stands."""

from __future__ import annotations

import time

import httpx
import numpy as np

from tests.browser.conftest import save
from tests.browser.test_page import pixels

VIEW = {"width": 1000, "height": 760}


def shot(browser, url: str, settle: float) -> bytes:
    ctx = browser.new_context(viewport=VIEW, device_scale_factor=1)
    try:
        pg = ctx.new_page()
        pg.goto(url)
        pg.wait_for_selector("canvas", state="attached", timeout=60_000)
        time.sleep(settle)  # meshes stream in over the websocket, then render
        return pg.screenshot()
    finally:
        ctx.close()


def test_viewer_shows_the_robot(browser, live):
    scene = live.app.state.viewer
    assert scene is not None and scene.server is not None
    url = scene.url
    empty = pixels(shot(browser, url, 4.0))
    save(shot(browser, url, 0.5), "viewer-empty.png")

    with httpx.Client(base_url=live.url + "/api/v1", timeout=120) as c:
        p = c.post("/walks", json={"engine": "cart_table", "walk": {"steps": 4, "stride": 0.2}, "include": {"joints": True, "multibody": True}})
        assert p.status_code == 200, p.text
        r = c.post("/viewer/show", json=p.json())
        assert r.status_code == 200, r.text
        assert r.json()["robot"] is True and r.json()["samples"] == len(p.json()["t"])
    png = shot(browser, url, 8.0)
    save(png, "viewer.png", docs=True)
    full = pixels(png)
    # the robot stands at the origin, which the initial camera looks at: the middle of the canvas
    h, w = full.shape[:2]
    box = (slice(int(h * 0.15), int(h * 0.85)), slice(int(w * 0.3), int(w * 0.7)))
    diff = np.abs(full[box] - empty[box]).max(axis=2) > 30
    frac = float(diff.mean())
    assert frac > 0.03, f"only {frac:.3%} of the robot's region changed"


def test_viewer_show_rejects_a_non_pattern(live):
    with httpx.Client(base_url=live.url + "/api/v1", timeout=30) as c:
        r = c.post("/viewer/show", json={"t": []})
        assert r.status_code == 422
