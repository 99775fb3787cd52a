"""/docs in headless chromium with every request off this service refused: Swagger UI still renders the API."""

from __future__ import annotations

from tests.browser.conftest import save


def test_docs_render_offline(browser, live):
    ctx = browser.new_context(viewport={"width": 1280, "height": 900})
    outside: list[str] = []

    def route(r):
        if r.request.url.startswith(live.url):
            r.continue_()
        else:  # the network is off
            outside.append(r.request.url)
            r.abort()

    try:
        ctx.route("**/*", route)
        pg = ctx.new_page()
        failed: list[str] = []
        errors: list[str] = []
        pg.on("requestfailed", lambda req: failed.append(req.url))
        pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        pg.goto(live.url + "/docs")
        pg.wait_for_selector(".opblock", timeout=60_000)  # an operation of the API, drawn by Swagger UI
        assert pg.locator(".opblock").count() >= 10
        assert "quadgait" in pg.locator(".title").first.inner_text()
        save(pg.screenshot(), "docs.png")
        assert outside == [] and failed == [] and errors == [], (outside, failed, errors)
    finally:
        ctx.close()
