"""Browser tests: a real uvicorn of the app on a free port, and headless Debian chromium via Playwright.

Chromium is /usr/bin/chromium (``./dev test`` installs Debian's package when missing and running as root);
Playwright's own browser downloads are never used. Without chromium and without root the tests skip.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = ROOT / "artifacts"
SCREENSHOTS = ROOT / "docs" / "screenshots"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def need_chromium() -> None:
    if CHROMIUM.exists():
        return
    if os.geteuid() != 0:
        pytest.skip(
            f"{CHROMIUM} is missing and this process is not root (install Debian's chromium, or run ./dev test as root)"
        )
    pytest.fail(f"{CHROMIUM} is missing: ./dev test installs it (apt-get install chromium)")


class LiveServer:
    def __init__(self, **settings) -> None:
        import uvicorn

        from app.main import create_app
        from app.settings import Settings

        self.port = free_port()
        self.settings = Settings(host="127.0.0.1", port=self.port, **settings)
        self.app = create_app(self.settings)
        self.server = uvicorn.Server(
            uvicorn.Config(self.app, host="127.0.0.1", port=self.port, lifespan="on", log_level="warning")
        )
        self.thread = threading.Thread(target=self.server.run, name="uvicorn-browser-test", daemon=True)
        self.url = f"http://127.0.0.1:{self.port}"

    def __enter__(self) -> "LiveServer":
        self.thread.start()
        deadline = time.monotonic() + 120
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("uvicorn did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc) -> None:
        self.server.should_exit = True
        self.thread.join(timeout=30)


@pytest.fixture(scope="session")
def live():
    with LiveServer(pool="thread", workers=2, viewer_enabled=True, viewer_port=free_port()) as srv:
        yield srv


@pytest.fixture(scope="module")  # not session: a live sync_playwright keeps an asyncio loop running in this thread
def browser():
    need_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=ARGS)
        try:
            yield b
        finally:
            b.close()


def save(png: bytes, name: str, *, docs: bool = False) -> Path:
    """The screenshot as a test artefact (artifacts/); also the README's copy in docs/screenshots
    when ``docs`` and QUADGAIT_UPDATE_SCREENSHOTS=1 (a test run does not change tracked files)."""
    ARTIFACTS.mkdir(exist_ok=True)
    out = ARTIFACTS / name
    out.write_bytes(png)
    if docs and os.environ.get("QUADGAIT_UPDATE_SCREENSHOTS") == "1":
        SCREENSHOTS.mkdir(parents=True, exist_ok=True)
        (SCREENSHOTS / name).write_bytes(png)
    return out
