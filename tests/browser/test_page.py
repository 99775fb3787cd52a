"""The workspace page at / in headless chromium: the 3-D view first, plots sharing its time, plans edited in
place (the footstep table, footsteps dragged in the 3-D view), engines compared, exports downloaded, the
390 px layout, errors in the words of the form.

Each test computes small walks on a loaded 2-core machine: deadlines are generous, and what is checked is
the page's and the session's state (GET /viewer/sessions/{key}), the pixels only where a drawing is the point.
"""

from __future__ import annotations

import csv
import io
import json
import time
from urllib.parse import urlsplit

import httpx
import numpy as np
import pytest

from tests.browser.conftest import save

REF = (0x1F, 0x77, 0xB4)
MODEL = (0xD6, 0x27, 0x28)
MB = (0x2C, 0xA0, 0x2C)
LEFT = (0xFF, 0x7F, 0x0E)
RIGHT = (0x17, 0xBE, 0xCF)
COP = (0x8C, 0x56, 0x4B)
PLOTS = ("plot-zmp-x", "plot-zmp-y", "plot-error", "plot-top")
DEADLINE = 240.0  # [s] a computation and its 3-D view, on a loaded machine
BIG = {"width": 1920, "height": 1080}
PHONE = {"width": 390, "height": 844}


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def near(img: np.ndarray, rgb, tol: int = 40) -> int:
    """Pixels within tol (per channel) of a colour."""
    return int((np.abs(img - np.array(rgb)).max(axis=2) <= tol).sum())


def crop(img: np.ndarray, box: dict, scale: float) -> np.ndarray:
    x0, y0 = int(box["x"] * scale), int(box["y"] * scale)
    return img[y0 : y0 + int(box["height"] * scale), x0 : x0 + int(box["width"] * scale)]


def open_page(browser, live, viewport=None, *, viewer_reachable: bool = True, **ctx_args):
    ctx = browser.new_context(viewport=viewport or {"width": 1280, "height": 900}, device_scale_factor=1, **ctx_args)
    if not viewer_reachable:  # as from a browser that cannot reach the viewer's port
        port = live.app.state.viewer.port  # on whichever host name the page embeds it from
        ctx.route(lambda url: urlsplit(url).port == port, lambda route: route.abort())
    pg = ctx.new_page()
    pg.set_default_timeout(120_000)  # software WebGL of the 3-D view shares 2 loaded cores with everything
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    # a refused plan is answered 422, which chromium logs as a failed resource: that one is the page's input
    pg.on(
        "console",
        lambda m: errors.append(m.text) if m.type == "error" and "status of 422" not in m.text else None,
    )
    pg.goto(live.url + "/")
    pg.wait_for_selector("body[data-ready='1']", timeout=60_000)
    return ctx, pg, errors


@pytest.fixture()
def page(browser, live):
    ctx, pg, errors = open_page(browser, live)
    yield pg
    ctx.close()
    assert not errors, errors


def compute(pg, steps: str = "4", *, multibody: bool = False, engine: str | None = None, simulate: bool = False) -> str:
    """Fill the walk command, click Compute, wait for the answer: 'plotted' or 'error'."""
    pg.check("input[name=source][value=walk]")
    pg.fill("input[name=steps]", steps)
    (pg.check if multibody else pg.uncheck)("input[name=multibody]")
    (pg.check if simulate else pg.uncheck)("input[name=simulation]")
    if engine:
        pg.select_option("#engine", engine)
    return click_compute(pg)


def click_compute(pg) -> str:
    before = pg.evaluate("window.quadgait.state.seq")
    pg.click("#go")
    pg.wait_for_function(
        f"window.quadgait.state.seq > {before} && ['plotted', 'error'].includes(document.body.dataset.state)",
        timeout=DEADLINE * 1000,
    )
    return pg.evaluate("document.body.dataset.state")


def view_connected(live, pg, timeout: float = DEADLINE) -> None:
    """Once the page's 3-D view has connected. It is embedded from another site than the page (its own
    renderer process), which the browser starts only while the view is on screen: a Compute click on a phone
    scrolls it away."""
    key, deadline = pg.evaluate("window.quadgait.session"), time.monotonic() + timeout
    while httpx.get(f"{live.url}/api/v1/viewer/sessions/{key}", timeout=30).status_code != 200:
        assert time.monotonic() < deadline, "the page's 3-D view never connected"
        time.sleep(0.2)


def session(live, pg, *, job: str | None = None, timeout: float = DEADLINE) -> dict:
    """The page's 3-D view as the service sees it, once it shows ``job`` (the page's last one by default)."""
    key = pg.evaluate("window.quadgait.session")
    job = job or pg.evaluate("window.quadgait.state.runs[0].job")
    deadline = time.monotonic() + timeout
    while True:
        r = httpx.get(f"{live.url}/api/v1/viewer/sessions/{key}", timeout=30)
        if r.status_code == 200 and r.json()["job"] == job:
            return r.json()
        assert time.monotonic() < deadline, f"the page's 3-D view never showed job {job}: {r.status_code} {r.text}"
        time.sleep(0.2)


def test_default_serve_shows_the_robot_in_the_first_viewport(browser, live):
    from app.settings import Settings

    # `./dev serve` starts the 3-D view (the test suite's environment turns it off for the other tests)
    assert Settings.model_fields["viewer_enabled"].default is True
    ctx, pg, errors = open_page(browser, live, BIG)
    try:
        assert compute(pg, "10", multibody=True) == "plotted", pg.inner_text("#error")
        st = session(live, pg)
        assert st["samples"] == pg.evaluate("window.quadgait.pattern.t.length") and st["footsteps"] == 12
        box = pg.locator("#viewer").bounding_box()
        # the 3-D view in the first viewport, most of the width
        assert box["y"] >= 0 and box["y"] + box["height"] <= BIG["height"] and box["width"] >= 0.6 * BIG["width"], box
        src = pg.get_attribute("#viewer", "src")
        assert f":{live.app.state.viewer.port}/?websocket=" in src and pg.evaluate("window.quadgait.session") in src
        # from another site than the page's (127.0.0.1 -> localhost): the 3-D view runs in its own renderer
        # process, and its software WebGL does not hold up the page's requests and plots
        assert urlsplit(src).hostname == "localhost" and urlsplit(live.url).hostname == "127.0.0.1"
        # the robot drawn: the view's middle is not the empty background any more (polls: software WebGL)
        deadline, img = time.monotonic() + DEADLINE, None
        while time.monotonic() < deadline:
            img = crop(pixels(pg.screenshot()), box, 1.0)
            mid = img[int(0.2 * len(img)) : int(0.8 * len(img)), int(0.3 * img.shape[1]) : int(0.7 * img.shape[1])]
            if (np.abs(mid - np.median(mid.reshape(-1, 3), axis=0)).max(axis=2) > 40).mean() > 0.01:
                break
            time.sleep(1.0)
        else:
            raise AssertionError("the 3-D view stayed empty")
        assert near(img, LEFT) + near(img, RIGHT) > 50, "no sole drawn in the 3-D view"
        save(pg.screenshot(), "workspace-1920.png", docs=True)
        assert pg.evaluate("document.documentElement.scrollWidth") <= BIG["width"]
    finally:
        ctx.close()
    assert not errors, errors


# what is on top at a grid of points over viser's page in the iframe: the 3-D canvas, or what covers it
HITS = """() => {
  const canvas = [...document.querySelectorAll('canvas')].sort((a, b) => b.width * b.height - a.width * a.height)[0];
  if (!canvas) return null;
  const out = { view: 0, covered: 0, by: {} }, W = window.innerWidth, H = window.innerHeight;
  for (let i = 0; i < 10; i++) for (let j = 0; j < 10; j++) {
    const el = document.elementFromPoint((i + 0.5) * W / 10, (j + 0.5) * H / 10);
    if (el && (el === canvas || el.contains(canvas) || el.tagName === 'CANVAS')) out.view++;
    else { out.covered++; const k = el ? el.tagName + '.' + String(el.className).slice(0, 40) : 'none'; out.by[k] = (out.by[k] || 0) + 1; }
  }
  return out;
}"""


def view_coverage(pg, live, timeout: float = 60.0) -> dict:
    """The 3-D view's share of its iframe not covered by viser's panel (or anything), once viser's page is up."""
    port = live.app.state.viewer.port
    deadline = time.monotonic() + timeout
    while True:
        frame = next((f for f in pg.frames if urlsplit(f.url).port == port), None)
        if frame is not None:
            # viser tells a browser rendering WebGL in software (this test's chromium; not a browser with a GPU)
            # so in a notification the user closes: closed by its button's click event (playwright's mouse
            # click does not find the button's point in a scaled iframe of another site, a process of its own)
            for close in frame.locator(".mantine-Notification-closeButton").all():
                close.dispatch_event("click")
        hits = frame.evaluate(HITS) if frame is not None else None
        if hits is not None and hits["view"] >= 90:
            return hits
        if time.monotonic() > deadline:
            save(pg.screenshot(), "covered-view.png")
            notes = frame.evaluate(
                "[...document.querySelectorAll('.mantine-Notification-root')].map((n) => n.innerText)"
            )
            raise AssertionError(f"the 3-D view is covered: {hits}; notifications {notes}")
        time.sleep(0.5)


def test_390px_has_no_horizontal_overflow_and_the_view_is_not_covered(browser, live):
    ctx, pg, errors = open_page(browser, live, PHONE, is_mobile=True, has_touch=True)
    try:
        view_connected(live, pg)
        assert compute(pg, "4") == "plotted", pg.inner_text("#error")
        session(live, pg)
        pg.wait_for_timeout(500)
        assert pg.evaluate("document.documentElement.scrollWidth") <= PHONE["width"]
        box = pg.locator("#viewer").bounding_box()
        assert box["width"] >= PHONE["width"] - 20 and box["y"] < PHONE["height"] / 2, box  # full width, first
        assert box["height"] >= 0.3 * PHONE["height"], box  # a view, not a strip
        pg.evaluate("window.scrollTo(0, 0)")  # the Compute click scrolled down to the button
        box = pg.locator("#viewer").bounding_box()
        # nothing of the page over the view: its middle and corners hit the iframe
        for fx, fy in ((0.5, 0.5), (0.1, 0.1), (0.9, 0.1), (0.1, 0.9), (0.9, 0.9)):
            x, y = box["x"] + fx * box["width"], box["y"] + fy * box["height"]
            assert pg.evaluate(f"document.elementFromPoint({x}, {y}).id") == "viewer", (fx, fy)
        # inside it, viser's own panel (minimized for the page's view) leaves at least 90 % of the 3-D canvas on top
        hits = view_coverage(pg, live)
        assert hits["view"] >= 90, hits
        for cid in PLOTS:
            b = pg.locator(f"#{cid}").bounding_box()
            assert b["x"] >= 0 and b["x"] + b["width"] <= PHONE["width"] + 0.5, (cid, b)
        pg.evaluate("window.scrollTo(0, 0)")
        save(pg.screenshot(), "workspace-390.png", docs=True)
        save(pg.screenshot(full_page=True), "workspace-390-full.png", docs=True)
    finally:
        ctx.close()
    assert not errors, errors


def cursor_t(pg, cid: str = "plot-zmp-x") -> float:
    return float(
        pg.evaluate(f"document.querySelector('#{cid}').parentElement.querySelector('.cursor').dataset.t || 'NaN'")
    )


def until(live, key: str, cond, timeout: float = 30.0) -> dict:
    """The session's state once ``cond`` holds for it."""
    deadline = time.monotonic() + timeout
    while not cond(st := httpx.get(f"{live.url}/api/v1/viewer/sessions/{key}").json()):
        assert time.monotonic() < deadline, st
        time.sleep(0.1)
    return st


def cursors_at(pg, t: float, timeout: float = 15.0) -> None:
    """Every time plot's cursor at t [s] (within a sample or so), once the page has caught up."""
    deadline = time.monotonic() + timeout
    while True:
        at = {cid: cursor_t(pg, cid) for cid in ("plot-zmp-x", "plot-zmp-y", "plot-error")}
        if all(abs(v - t) < 0.02 for v in at.values()):
            return
        assert time.monotonic() < deadline, (at, t)
        time.sleep(0.1)


def test_playback_moves_every_cursor_and_a_plot_click_seeks_the_robot(page, live):
    assert compute(page, "4") == "plotted", page.inner_text("#error")
    key = page.evaluate("window.quadgait.session")
    session(live, page)
    # play: the service's clock of this view runs, and every plot's cursor follows it
    page.click("#play")
    page.wait_for_function(
        "document.querySelector('#plot-zmp-x').parentElement.querySelector('.cursor').dataset.t > 0.5", timeout=60_000
    )
    page.click("#play")  # pause: one control for the robot and the plots
    st = until(live, key, lambda s: s["playing"] is False)
    assert st["t"] > 0.5
    cursors_at(page, st["t"])
    assert abs(float(page.input_value("#time")) - st["t"]) < 0.05  # the slider too
    # a click on a plot at t = 2.5 s seeks the robot there
    gd = page.locator("#plot-zmp-y")
    box = gd.bounding_box()
    px = page.evaluate(
        "(() => { const fl = document.getElementById('plot-zmp-y')._fullLayout; return [fl._size.l + fl.xaxis.l2p(2.5), fl._size.t + fl._size.h / 2]; })()"
    )
    page.mouse.click(box["x"] + px[0], box["y"] + px[1])
    until(live, key, lambda s: abs(s["t"] - 2.5) < 0.05)
    cursors_at(page, 2.5)
    # the cursor is drawn where the plot's axis puts 2.5 s
    left = page.evaluate(
        "parseFloat(document.querySelector('#plot-zmp-y').parentElement.querySelector('.cursor').style.left)"
    )
    assert abs(left - px[0]) < 2.0
    save(page.screenshot(full_page=True), "workspace-cursor.png", docs=True)


def test_two_browser_contexts_keep_their_own_views_and_panels(browser, live):
    (ca, a, ea), (cb, b, eb) = open_page(browser, live), open_page(browser, live)
    try:
        assert compute(a, "3") == "plotted" and compute(b, "5") == "plotted"
        sa, sb = session(live, a), session(live, b)
        assert sa["key"] != sb["key"] and sa["job"] != sb["job"]
        assert (sa["footsteps"], sb["footsteps"]) == (5, 7)
        assert a.locator("#footsteps tbody tr").count() == 5 and b.locator("#footsteps tbody tr").count() == 7
        # one's playback is not the other's
        a.click("#play")
        a.wait_for_function("window.quadgait.state.clock.t > 0.3", timeout=60_000)
        a.click("#play")
        key_b = b.evaluate("window.quadgait.session")
        assert httpx.get(f"{live.url}/api/v1/viewer/sessions/{key_b}").json()["t"] == 0.0
        # an error in one page stays in that page
        b.fill("input[name=steps]", "x")
        b.click("#go")
        assert b.is_visible("#error") and a.is_hidden("#error")
    finally:
        ca.close()
        cb.close()
    assert not ea and not eb, (ea, eb)


SETTLED = "['plotted', 'error'].includes(document.body.dataset.state)"  # not computing, not partly plotted


def project(view, point) -> tuple[float, float]:
    """Where a world point [m] is on the viser canvas [CSS px], by the camera the browser reported (viser's
    camera follows OpenCV's convention: x right, y down, z forward; ``fov`` vertical [rad])."""
    import viser.transforms as tf

    cam = view.client.camera
    p = tf.SO3(np.asarray(cam.wxyz)).inverse().apply(np.asarray(point, dtype=float) - np.asarray(cam.position))
    f = 0.5 * cam.image_height / np.tan(0.5 * cam.fov)
    return 0.5 * cam.image_width + f * p[0] / p[2], 0.5 * cam.image_height + f * p[1] / p[2]


def test_a_footstep_dragged_with_the_mouse_in_3d_replans(page, live):
    """A real drag: the mouse presses the x arrow of footstep 3's transform gizmo in the 3-D view, moves 6 cm
    along it, lets go; the page re-plans the walk with the footstep moved, and the plots change."""
    from app.viewer.scene import GIZMO_SCALE

    page.uncheck("#follow")  # the camera stays where this test puts it
    assert compute(page, "4") == "plotted", page.inner_text("#error")
    st = session(live, page)
    view = live.app.state.viewer.session(st["key"])
    before = page.evaluate("window.quadgait.pattern.footsteps[3]")
    zmp_before = page.evaluate("document.getElementById('plot-zmp-x').data.map((d) => d.y)")
    fx, fy = before["x"], before["y"]
    # a camera looking down at footstep 3 from behind and above, and the browser's report of it
    # (viser moves look_at with the position: the position first)
    eye, target = (fx - 0.35, fy - 0.05, 0.55), (fx, fy, 0.0)
    view.client.camera.position = eye
    view.client.camera.look_at = target
    deadline = time.monotonic() + 60
    cam = view.client.camera
    while np.linalg.norm(np.asarray(cam.position) - eye) + np.linalg.norm(np.asarray(cam.look_at) - target) > 2e-3:
        assert time.monotonic() < deadline, (cam.position, cam.look_at)
        time.sleep(0.1)
    port = live.app.state.viewer.port
    frame = next(f for f in page.frames if urlsplit(f.url).port == port)
    for close in frame.locator(".mantine-Notification-closeButton").all():  # viser's software-WebGL notice
        close.click()
    page.wait_for_timeout(1500)  # a few frames drawn with it (software WebGL)
    box = page.locator("#viewer").bounding_box()
    scale = float(page.get_attribute("#viewer", "data-scale") or 1)

    def on_page(point):
        u, v = project(view, point)
        return box["x"] + scale * u, box["y"] + scale * v

    grab = 0.6 * GIZMO_SCALE  # on the x arrow's shaft
    x0, y0 = on_page((fx + grab, fy, 0.0))
    x1, y1 = on_page((fx + grab + 0.06, fy, 0.0))
    page.mouse.move(x0 - 3, y0)
    page.mouse.move(x0, y0)
    page.wait_for_timeout(500)  # the arrow is hovered (drei's gizmo picks on pointer move)
    png = page.screenshot()
    save(png, "workspace-drag.png", docs=True)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=12)
    page.wait_for_timeout(300)
    page.mouse.up()
    ctl = view._h["/footsteps/003"]
    assert (
        page.wait_for_function(
            f"(window.quadgait.state.runs[0].job !== '{st['job']}' && {SETTLED})"
            f" || ({SETTLED} && performance.now() > {page.evaluate('performance.now()')} + 30000)",
            timeout=DEADLINE * 1000,
        )
        and page.evaluate("window.quadgait.state.runs[0].job") != st["job"]
    ), (
        f"no re-plan: grab at ({x0:.0f}, {y0:.0f}) px -> ({x1:.0f}, {y1:.0f}); the gizmo at {tuple(ctl.position)}; "
        f"the view's drag events {list(view.events)}"
    )
    assert page.evaluate("document.body.dataset.state") == "plotted", page.inner_text("#error")
    after = page.evaluate("window.quadgait.pattern.footsteps[3]")
    assert after["x"] == pytest.approx(fx + 0.06, abs=0.02), (before, after)  # along the arrow dragged
    assert after["y"] == pytest.approx(fy, abs=0.005), (before, after)
    assert page.is_checked("input[name=source][value=footsteps]")
    assert page.evaluate("window.quadgait.state.footsteps[3].x") == pytest.approx(after["x"], abs=1e-3)
    zmp_after = page.evaluate("document.getElementById('plot-zmp-x').data.map((d) => d.y)")
    assert zmp_after != zmp_before  # the plots show the re-planned walk
    assert session(live, page)["job"] == page.evaluate("window.quadgait.state.runs[0].job")  # and the 3-D view


def test_an_infeasible_footstep_dragged_in_3d_is_marked(page, live):
    assert compute(page, "4") == "plotted", page.inner_text("#error")
    st = session(live, page)
    view = live.app.state.viewer.session(st["key"])
    # dragged 1.5 m forward (the end of a drag, as viser's transform controls report it: a mouse drag that far
    # leaves the view): infeasible; the 422 names footstep 3, shown on its row and in the 3-D view
    job = page.evaluate("window.quadgait.state.runs[0].job")
    before = page.evaluate("window.quadgait.pattern.footsteps[3]")
    view.drag_footstep(3, (before["x"] + 1.5, before["y"], 0.0))
    page.wait_for_function("document.body.dataset.state === 'error'", timeout=DEADLINE * 1000)
    assert "Footstep 3" in page.inner_text("#error"), page.inner_text("#error")
    assert page.locator("#footsteps tbody tr.fault[data-index='3']").count() == 1
    assert page.evaluate("window.quadgait.state.runs[0].job") == job  # the previous walk stays, marked stale
    assert page.is_visible("#stale-badge") and "stale" in page.inner_text("#stale-badge")
    deadline = time.monotonic() + 30
    while (view.fault or {}).get("footstep") != 3:
        assert time.monotonic() < deadline, view.fault
        time.sleep(0.1)
    save(page.screenshot(full_page=True), "workspace-fault.png", docs=True)


def test_engine_comparison_draws_a_curve_per_engine(page, live):
    engines = page.evaluate("[...document.querySelectorAll('#engine option')].map((o) => o.value)")
    assert len(engines) >= 2
    primary, other = engines[0], engines[1]
    page.check(f"input[name=compare][value={other}]")
    assert compute(page, "4", engine=primary) == "plotted", page.inner_text("#error")
    page.wait_for_function("document.body.dataset.compared === '2'", timeout=DEADLINE * 1000)
    for cid in ("plot-zmp-x", "plot-zmp-y"):
        names = page.evaluate(
            f"document.getElementById('{cid}').data.filter((d) => d.meta && d.meta.engine).map((d) => d.meta.engine)"
        )
        assert sorted(names) == sorted([primary, other]), names
        n = page.evaluate(
            f"document.getElementById('{cid}').data.filter((d) => d.meta && d.meta.engine).map((d) => d.y.length)"
        )
        assert min(n) > 100
    heads = page.locator("#metrics thead th").all_inner_texts()
    assert heads == ["metric", primary, other], heads
    assert " mm" in page.inner_text("#metrics") and " ms" in page.inner_text("#metrics")
    save(page.screenshot(full_page=True), "workspace-compare.png", docs=True)


def test_each_export_downloads_and_parses(page, live, tmp_path):
    assert compute(page, "3", multibody=True) == "plotted", page.inner_text("#error")
    n = page.evaluate("window.quadgait.pattern.t.length")
    got = {}
    for link in ("#dl-json", "#dl-csv", "#dl-joints", "#dl-mcap"):
        with page.expect_download(timeout=120_000) as d:
            page.click(link)
        path = tmp_path / d.value.suggested_filename
        d.value.save_as(path)
        got[link] = path
    pattern = json.loads(got["#dl-json"].read_text())
    assert len(pattern["t"]) == n and pattern["joints"]["names"]
    rows = list(csv.reader(io.StringIO(got["#dl-csv"].read_text())))
    assert rows[0][0].startswith("t") and len(rows) == n + 1
    assert float(rows[-1][0]) == pytest.approx(pattern["t"][-1])
    joints = list(csv.reader(io.StringIO(got["#dl-joints"].read_text())))
    assert len(joints) == n + 1 and len(joints[0]) >= 1 + len(pattern["joints"]["names"])
    from mcap.reader import make_reader

    with open(got["#dl-mcap"], "rb") as f:
        topics = {}
        for _schema, channel, _message in make_reader(f).iter_messages():
            topics[channel.topic] = topics.get(channel.topic, 0) + 1
    assert topics and max(topics.values()) >= n // 2, topics
    # the footstep table exports its plan as JSON too, and imports it back
    with page.expect_download() as d:
        page.click("#fs-export")
    fs = tmp_path / "footsteps.json"
    d.value.save_as(fs)
    steps = json.loads(fs.read_text())["footsteps"]
    assert [s["side"] for s in steps] == [f["side"] for f in pattern["footsteps"]]
    page.click(".fs-del >> nth=4")
    assert page.locator("#footsteps tbody tr").count() == len(steps) - 1
    page.set_input_files("#fs-import", str(fs))
    page.wait_for_function(f"document.querySelectorAll('#footsteps tbody tr').length === {len(steps)}")
    assert "imported" in page.inner_text("#status")


def test_errors_speak_of_the_field_and_results_go_stale(page, live):
    assert compute(page, "3") == "plotted", page.inner_text("#error")
    # letters in a number field: refused in the page, in the field's words; nothing computed
    seq = page.evaluate("window.quadgait.state.seq")
    page.fill("input[name=stride]", "0.2x")
    page.click("#go")
    page.wait_for_timeout(300)
    text = page.inner_text("#error")
    assert page.evaluate("window.quadgait.state.seq") == seq
    assert "Stride: not a number" in text, text
    assert "not a number" in page.inner_text("label:has(input[name=stride]) .field-error")
    assert page.get_attribute("input[name=stride]", "aria-invalid") == "true"
    page.fill("input[name=stride]", "0.2")
    page.fill("input[name=steps]", "0")
    page.click("#go")
    assert "Steps: at least 1" in page.inner_text("#error")
    # a plan the service refuses: the footstep at fault named, the old results marked stale
    page.fill("input[name=steps]", "3")
    page.fill("#footsteps tbody tr[data-index='4'] input >> nth=0", "3.0")
    page.dispatch_event("#footsteps tbody tr[data-index='4'] input >> nth=0", "change")
    assert click_compute(page) == "error"
    assert "Footstep 4" in page.inner_text("#error") and "body.footsteps" not in page.inner_text("#error")
    assert page.evaluate("document.body.classList.contains('stale')")
    save(page.screenshot(full_page=True), "workspace-error.png", docs=True)


def test_simulation_verdict_banner(browser, live):
    ctx, pg, errors = open_page(browser, live, viewer_reachable=False)
    try:
        pg.wait_for_function("document.getElementById('viewer-note').textContent.includes('not reachable')")
        errors.remove("Failed to load resource: net::ERR_FAILED")  # the page's probe of the refused port
        assert compute(pg, "2", simulate=True) == "plotted", pg.inner_text("#error")
        verdict = pg.get_attribute("#verdict", "data-verdict")
        sim = pg.evaluate("window.quadgait.pattern.simulation")
        assert verdict == sim.get("verdict", "walked" if sim["walked"] else "fell")
        assert pg.inner_text("#verdict").startswith("Simulation: " + verdict)
        assert pg.is_visible(".legend .sim-only")
        assert "measured CoP error" in pg.inner_text("#metrics")
        # the playback runs on the page's own clock when the 3-D view is not reachable
        pg.click("#play")
        pg.wait_for_function("window.quadgait.state.clock.t > 0.3", timeout=60_000)
        pg.click("#play")
        assert abs(cursor_t(pg) - pg.evaluate("window.quadgait.state.clock.t")) < 0.1
    finally:
        ctx.close()
    assert not errors, errors


def test_the_plots_come_before_the_whole_body(page, live):
    """A walk with the whole body: the page plots the engine's CoM and ZMP as soon as the engine is done
    (state "partial", no multi-body curve yet, marked as such), then the whole body's (multi-body ZMP), and
    only then says the robot is up; its copy of the result leaves the joints out, the joints CSV link stays."""
    view_connected(live, page)
    page.evaluate(
        """() => { window.__stages = [];
        new MutationObserver(() => { const s = document.body.dataset.state; const names = (document.getElementById('plot-zmp-x').data || []).map((d) => d.name);
          window.__stages.push({ state: s, multibody: names.includes('ZMP multi-body'), badge: !document.getElementById('stale-badge').hidden }); })
          .observe(document.body, { attributes: true, attributeFilter: ['data-state'] }); }"""
    )
    assert compute(page, "10", multibody=True) == "plotted", page.inner_text("#error")
    stages = page.evaluate("window.__stages")
    assert [s["state"] for s in stages] == ["computing", "partial", "plotted"], stages
    assert not stages[1]["multibody"] and stages[1]["badge"]  # CoM and ZMP first, said so
    assert stages[2]["multibody"] and not stages[2]["badge"]
    t = page.evaluate("window.quadgait.state.timing")
    m = t["marks"]
    assert m["created"] <= m["pattern_seen"] <= m["pattern"] <= m["done"] <= m["plots"], m
    assert t["plots_ms"] == pytest.approx(m["pattern"]) and t["full_plots_ms"] == pytest.approx(m["plots"])
    assert t["robot_ms"] >= t["full_plots_ms"] and t["shown"]["received"]
    assert page.evaluate("window.quadgait.pattern.joints") is None  # drawn by the 3-D view, not fetched
    assert page.evaluate("window.quadgait.pattern.zmp_multibody.length") == page.evaluate(
        "window.quadgait.pattern.t.length"
    )
    assert page.is_visible("#dl-joints")
    assert session(live, page)["job"] == t["job"]
