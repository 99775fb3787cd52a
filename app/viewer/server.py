"""The viewer: one viser server, a ClientScene per connected browser, and the playback clock.

Each browser that connects gets its own scene and panel (app.viewer.scene.ClientScene on viser's
per-client handles), made in ``on_client_connect`` and dropped when it disconnects (a reload is a new
client). ``show(pattern, robot)`` (``POST /api/v1/viewer/show``) draws a pattern in every connected
browser and is what a browser that connects later starts with; a Generate of a browser's panel draws
in that browser only. The ground grid is the server's, shared.

One playback thread steps every playing client at 60 Hz on a fixed schedule.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

from app.viewer.scene import ClientScene, Shown, UrdfCache, prepare

log = logging.getLogger("quadgait.viewer")

FPS = 60.0
CATCH_UP_SECONDS = 0.1  # a playback late by less catches up (frames a little early); by more, starts again
INITIAL_CAMERA = ((1.6, -2.6, 1.5), (0.3, 0.0, 0.6))  # position, look-at [m]


class Viewer:
    """The viser server of the service and its clients' scenes.

    Args:
        port: viser port (0: any free one; ``port`` then holds the one taken).
        host: address to listen on.
        playback: run the 60 Hz playback thread.
        walks: the service's robots, engines and job path (app.viewer.walks) for the panels' Generate;
            None: the panels show patterns only.
    """

    def __init__(self, port: int = 8080, host: str = "127.0.0.1", *, playback: bool = True, walks=None) -> None:
        self.host, self.port = host, port
        self.server = None
        self.walks = walks
        self.urdfs = UrdfCache()
        self.sessions: dict[int, ClientScene] = {}
        self._lock = threading.Lock()
        self._last: Shown | None = None  # what show() drew last: a new client starts with it
        self._playback = playback
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "Viewer":
        import viser

        self.server = viser.ViserServer(host=self.host, port=self.port, label="quadgait", verbose=False)
        self.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.scene.add_grid("/ground", width=6.0, height=6.0, plane="xy", cell_size=0.1, section_size=1.0)
        self.server.initial_camera.position, self.server.initial_camera.look_at = INITIAL_CAMERA
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        if self._playback:
            self._thread = threading.Thread(target=self._run, name="quadgait-viewer", daemon=True)
            self._thread.start()
        log.info("viewer on http://%s:%d/", self.host, self.port)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self.server is not None:
            self.server.stop()
            self.server = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    def _connect(self, client) -> None:  # on viser's thread pool: loading meshes does not stall its event loop
        session = ClientScene(client, self.urdfs, self.walks)
        shown = None
        while True:  # registered once it shows the latest pattern (one shown meanwhile is shown too)
            with self._lock:
                if self._last is shown:
                    self.sessions[client.client_id] = session
                    return
                shown = self._last
            try:
                session.show(shown)
            except Exception:
                log.exception("viewer: showing the last pattern to client %s", client.client_id)

    def _disconnect(self, client) -> None:
        with self._lock:
            self.sessions.pop(client.client_id, None)

    def clients(self) -> list[ClientScene]:
        with self._lock:
            return list(self.sessions.values())

    # ------------------------------------------------------------------ patterns

    def show(self, pattern: dict, robot: Any = None, sole: dict | None = None) -> dict:
        """Draw a pattern in every connected browser (and every one that connects later); returns a summary.

        A pattern that is not one raises (KeyError / ValueError / TypeError / IndexError) before any
        scene changes: every client keeps what it showed.
        """
        shown = prepare(pattern, robot, sole)
        with self._lock:
            self._last = shown
        for session in self.clients():
            try:
                session.show(shown)
            except Exception:  # a browser that went away meanwhile: the others still get the pattern
                log.exception("viewer: showing a pattern to client %s", session.client_id)
        return {**shown.summary(), "clients": len(self.sessions)}

    @property
    def n_samples(self) -> int:
        """Samples of the pattern ``show`` drew last (0: none)."""
        return self._last.n_samples if self._last is not None else 0

    # ------------------------------------------------------------------ playback

    def _run(self) -> None:
        period = 1.0 / FPS
        last = tick = time.monotonic()
        while True:
            tick += period  # a fixed schedule: the frame's own cost does not lower the rate
            if self._stop.wait(max(0.0, tick - time.monotonic())):
                return
            now = time.monotonic()
            if now - tick > CATCH_UP_SECONDS:  # a long stall (a busy machine): start again, do not burst
                tick = now
            dt, last = now - last, now
            for session in self.clients():
                try:
                    session.advance(dt)
                except Exception:  # a client gone mid-update must not stop the others' playback
                    log.exception("viewer frame (client %s)", session.client_id)
