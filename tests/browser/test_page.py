"""The web page at / in headless chromium: a plan submitted, the plots drawn (checked from the pixels)."""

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


def pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def near(img: np.ndarray, rgb, tol: int = 40) -> int:
    """Pixels within tol (per channel) of a colour."""
    return int((np.abs(img - np.array(rgb)).max(axis=2) <= tol).sum())


def crop(img: np.ndarray, box: dict, scale: float) -> np.ndarray:
    x0, y0 = int(box["x"] * scale), int(box["y"] * scale)
    return img[y0 : y0 + int(box["height"] * scale), x0 : x0 + int(box["width"] * scale)]


@pytest.fixture()
def page(browser, live):
    ctx = browser.new_context(viewport={"width": 1280, "height": 1100}, device_scale_factor=1)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.goto(live.url + "/")
    pg.wait_for_selector("#engine option", state="attached")
    yield pg
    ctx.close()
    assert not errors, errors


def test_page_plots_a_walk(page):
    page.fill("input[name=steps]", "6")
    page.fill("input[name=stride]", "0.2")
    page.fill("input[name=turn]", "0.1")
    page.check("input[name=multibody]")
    page.click("#go")
    page.wait_for_function("document.body.dataset.state !== 'loading' && document.body.dataset.state !== 'idle'", timeout=120_000)
    assert page.evaluate("document.body.dataset.state") == "plotted", page.inner_text("#error")
    assert page.is_hidden("#error")
    rows = page.locator("#metrics tbody tr").count()
    assert rows >= 8  # model and multi-body metrics
    assert "multibody_zmp_error_max" in page.inner_text("#metrics")

    png = page.screenshot(full_page=True)
    save(png, "page.png", docs=True)
    img = pixels(png)
    want = {"plot-zmp-x": (REF, MODEL, MB), "plot-zmp-y": (REF, MODEL, MB), "plot-error": (MB, MODEL), "plot-top": (REF, MODEL, MB, LEFT, RIGHT)}
    for cid, colours in want.items():
        box = page.locator(f"#{cid}").bounding_box()
        region = crop(img, box, 1.0)
        assert region.size, cid
        for rgb in colours:
            n = near(region, rgb)
            assert n >= 150, f"{cid}: only {n} pixels of colour {rgb}"
        # and the rest is mostly the white background: curves, not a filled box
        bg = near(region, (255, 255, 255), 6) / (region.shape[0] * region.shape[1])
        assert 0.3 < bg < 0.995, f"{cid}: background fraction {bg:.3f}"


def test_page_shows_api_errors(page):
    page.fill("input[name=steps]", "4")
    page.fill("input[name=stride]", "2.0")  # beyond the robot's step limit: 422 plan_error
    page.uncheck("input[name=multibody]")
    page.click("#go")
    page.wait_for_function("document.body.dataset.state === 'error'", timeout=60_000)
    text = page.inner_text("#error")
    assert "HTTP 422" in text and "footsteps" in text and "limit" in text, text
    save(page.screenshot(), "page-error.png")
