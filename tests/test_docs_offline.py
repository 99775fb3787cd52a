"""/docs and /redoc work without internet: every asset they load is served by the service itself."""

from __future__ import annotations

from html.parser import HTMLParser

import pytest


class Urls(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.urls: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.urls += [v for k, v in attrs if k in ("src", "href") and v]


@pytest.mark.parametrize("page", ["/docs", "/redoc"])
def test_docs_load_only_local_assets(client, page):
    r = client.get(page)
    assert r.status_code == 200
    parser = Urls()
    parser.feed(r.text)
    assert len(parser.urls) >= 2, parser.urls  # the script and the stylesheet or favicon at least
    for url in parser.urls:
        assert url.startswith("/") and not url.startswith("//"), f"{page} loads {url} from elsewhere"
        got = client.get(url)
        assert got.status_code == 200 and len(got.content) > 0, url
    assert "cdn" not in r.text.lower()
    js = next(u for u in parser.urls if u.endswith(".js"))
    assert b"SwaggerUIBundle" in client.get(js).content if page == "/docs" else b"Redoc" in client.get(js).content
    assert client.get("/openapi.json").json()["info"]["title"] == "quadgait"


def test_favicon_answers(client):
    r = client.get("/favicon.ico")
    assert r.status_code == 200 and r.headers["content-type"] == "image/png" and r.content[:4] == b"\x89PNG"
