"""The web page at / in headless chromium: a plan submitted, the plots drawn (checked from the pixels), the
measured CoP of a simulation part plotted with them, the 3-D view embedded, API errors shown."""

from __future__ import annotations

import io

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


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def near(img: np.ndarray, rgb, tol: int = 40) -> int:
    """Pixels within tol (per channel) of a colour."""
    return int((np.abs(img - np.array(rgb)).max(axis=2) <= tol).sum())


def crop(img: np.ndarray, box: dict, scale: float) -> np.ndarray:
    x0, y0 = int(box["x"] * scale), int(box["y"] * scale)
    return img[y0 : y0 + int(box["height"] * scale), x0 : x0 + int(box["width"] * scale)]


def open_page(browser, live, *, viewer_reachable: bool = True):
    ctx = browser.new_context(viewport={"width": 1280, "height": 1100}, device_scale_factor=1)
    if not viewer_reachable:  # as from a browser that cannot reach the viewer's port
        ctx.route(f"http://127.0.0.1:{live.app.state.viewer.port}/**", lambda route: route.abort())
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(live.url + "/")
    pg.wait_for_selector("#engine option", state="attached")
    return ctx, pg, errors


@pytest.fixture()
def page(browser, live):
    ctx, pg, errors = open_page(browser, live)
    yield pg
    ctx.close()
    assert not errors, errors


@pytest.fixture()
def page_unreachable_viewer(browser, live):
    ctx, pg, errors = open_page(browser, live, viewer_reachable=False)
    yield pg
    ctx.close()
    assert not errors, errors


def submit(page, steps: str = "6", stride: str = "0.2", turn: str = "0.1", multibody: bool = True) -> str:
    page.fill("input[name=steps]", steps)
    page.fill("input[name=stride]", stride)
    page.fill("input[name=turn]", turn)
    (page.check if multibody else page.uncheck)("input[name=multibody]")
    # the service's default engine is preselected; the test then takes the cart-table, whose
    # multi-body ZMP strays from the reference far enough (3 cm) for every curve to show in pixels
    assert page.input_value("#engine") == "online1"
    page.select_option("#engine", "cart_table")
    page.click("#go")
    page.wait_for_function("!['loading', 'idle'].includes(document.body.dataset.state)", timeout=180_000)
    return page.evaluate("document.body.dataset.state")


def regions(page, png: bytes) -> dict:
    img = pixels(png)
    return {cid: crop(img, page.locator(f"#{cid}").bounding_box(), 1.0) for cid in PLOTS}


def test_page_plots_a_walk(page, live):
    assert submit(page) == "plotted", page.inner_text("#error")
    assert page.is_hidden("#error")
    rows = page.locator("#metrics tbody tr").count()
    assert rows >= 8  # model and multi-body metrics
    assert "multibody_zmp_error_max" in page.inner_text("#metrics")

    # the 3-D view: embedded (the viewer's port answers here) and showing this pattern
    page.wait_for_function("document.body.dataset.viewer === 'shown'", timeout=120_000)
    src = page.get_attribute("#viewer", "src")
    assert page.is_visible("#viewer") and src.endswith(f":{live.app.state.viewer.port}/"), src
    assert live.app.state.viewer.n_samples == page.evaluate("window.quadgait.pattern.t.length")

    png = page.screenshot(full_page=True)
    save(png, "page.png", docs=True)
    want = {
        "plot-zmp-x": (REF, MODEL, MB),
        "plot-zmp-y": (REF, MODEL, MB),
        "plot-error": (MB, MODEL),
        "plot-top": (REF, MODEL, MB, LEFT, RIGHT),
    }
    for cid, region in regions(page, png).items():
        assert region.size, cid
        for rgb in want[cid]:
            n = near(region, rgb)
            assert n >= 150, f"{cid}: only {n} pixels of colour {rgb}"
        # and the rest is mostly the white background: curves, not a filled box
        bg = near(region, (255, 255, 255), 6) / (region.shape[0] * region.shape[1])
        assert 0.3 < bg < 0.995, f"{cid}: background fraction {bg:.3f}"


def test_page_plots_the_measured_cop_of_a_simulation(page_unreachable_viewer, live):
    """A pattern with issue 8's simulation part (cop [[x, y]] per sample, q, walked, fall_time): the CoP is drawn.

    The viewer's port does not answer this browser: the page links to it instead of embedding it.
    """
    page = page_unreachable_viewer
    port = live.app.state.viewer.port
    page.wait_for_function("!document.getElementById('viewer-note').textContent.includes('looking')", timeout=60_000)
    assert page.is_hidden("#viewer") and "not reachable" in page.inner_text("#viewer-note")
    assert page.get_attribute("#viewer-note a", "href") == f"http://127.0.0.1:{port}/"
    assert submit(page, steps="3", multibody=False) == "plotted", page.inner_text("#error")
    assert page.is_hidden(".legend .sim-only")
    before = {cid: near(r, COP, 20) for cid, r in regions(page, page.screenshot(full_page=True)).items()}
    page.evaluate(
        """() => {
        const p = window.quadgait.pattern, m = Math.floor(p.t.length * 0.7);
        const cop = p.zmp.slice(0, m).map(([x, y], k) => (k > 200 && k < 260 ? [null, null] : [x + 0.02 * Math.sin(k / 40), y + 0.03]));
        const sim = { walked: false, fall_time: p.t[m - 1], cop, q: [], cop_error_max: 0.031, cop_error_rms: 0.02 };
        return window.quadgait.render({ ...p, simulation: sim });
        }"""
    )
    assert page.is_visible(".legend .sim-only")
    text = page.inner_text("#metrics")
    assert "simulation.walked" in text and "simulation.fall_time" in text and "simulation.q" not in text
    png = page.screenshot(full_page=True)
    save(png, "page-simulation.png")
    for cid, region in regions(page, png).items():
        n = near(region, COP, 20)
        assert n >= before[cid] + 150, f"{cid}: {n} pixels of the CoP colour, {before[cid]} without the simulation part"


def test_page_shows_api_errors(page_unreachable_viewer):
    page = page_unreachable_viewer
    # beyond the robot's step limit: 422 plan_error
    assert submit(page, steps="4", stride="2.0", multibody=False) == "error"
    text = page.inner_text("#error")
    assert "HTTP 422" in text and "footsteps" in text and "limit" in text, text
    save(page.screenshot(), "page-error.png")
