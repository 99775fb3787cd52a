"""The viewer: one viser server, a ClientScene per connected browser, and the playback clock.

Each browser that connects gets its own scene and panel (app.viewer.scene.ClientScene on viser's
per-client handles), made in ``on_client_connect`` and dropped when it disconnects (a reload is a new
client). ``show(pattern, robot)`` (``POST /api/v1/viewer/show``) draws a pattern in every connected
browser and is what a browser that connects later starts with; a Generate of a browser's panel draws
in that browser only. The ground grid is the server's, shared.

A browser may connect with a session key (the page's embedded view: viser's websocket at
``/s/<key>``, the page passes ``?websocket=ws://host:port/s/<key>`` to viser's client): that client is
the page's 3-D view (``keyed[key]``). ``show_session(key, ...)`` draws in it only, its footsteps can be
dragged, and the page drives its playback (``/api/v1/viewer/sessions/{key}``); a keyed client does not get
``show``'s patterns. A pattern shown to a key before its client connected is what it starts with.

One playback thread steps every playing client at 60 Hz on a fixed schedule.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from collections import OrderedDict
from typing import Any
from urllib.parse import urlsplit

from app.viewer.scene import ClientScene, Shown, UrdfCache, prepare

log = logging.getLogger("quadgait.viewer")

FPS = 60.0
CATCH_UP_SECONDS = 0.1  # a playback late by less catches up (frames a little early); by more, starts again
INITIAL_CAMERA = ((1.6, -2.6, 1.5), (0.3, 0.0, 0.6))  # position, look-at [m]
SESSION_PREFIX = "/s/"  # the page's embedded view connects viser's websocket at /s/<key>
SESSION_KEY = re.compile(r"[A-Za-z0-9_-]{8,64}")
KEPT_PATTERNS = 64  # patterns shown to keys whose client has not connected (or went away), the oldest dropped
SYNC_SECONDS = 10.0  # [s] the longest POST /viewer/show may wait for a page's view to confirm it holds the pattern


class _Clock:
    """Laps of wall time and of this thread's CPU time [s] (where the time of a show goes)."""

    def __init__(self) -> None:
        self.laps: dict[str, float] = {}
        self._wall, self._cpu = time.perf_counter(), time.thread_time()

    def lap(self, name: str) -> None:
        wall, cpu = time.perf_counter(), time.thread_time()
        self.laps[name + "_wall"], self.laps[name + "_cpu"] = wall - self._wall, cpu - self._cpu
        self._wall, self._cpu = wall, cpu


def session_key(path: str | None) -> str | None:
    """The session key of a websocket request path (``/s/<key>``), or None."""
    if not path:
        return None
    p = urlsplit(path).path
    if not p.startswith(SESSION_PREFIX):
        return None
    key = p[len(SESSION_PREFIX) :].strip("/")
    return key if SESSION_KEY.fullmatch(key) else None


class ViserInternalsChanged(RuntimeError):
    """The installed viser does not keep its clients' websocket connections where ``websocket_path`` reads them."""


def websocket_path(server, client_id: int) -> str | None:
    """The request path (``/s/<key>?...``) a viser client opened its websocket with; None once it is gone.

    viser has no public API for it (``ClientHandle`` and ``on_client_connect`` give no request, and
    viser 1.1's client sends no URL): this is the one place that reads viser's private
    ``ViserServer._websock_server._live_connections`` (client id -> the websockets ServerConnection,
    whose ``request.path`` is the path). tests/test_viewer.py checks it against a real viser, so an
    upgrade that moves it fails there, loudly, instead of silently making every page's view the shared one.

    Raises:
        ViserInternalsChanged: the attributes are not where viser 1.1 keeps them.
    """
    try:
        live = server._websock_server._live_connections
    except AttributeError as exc:
        raise ViserInternalsChanged(f"viser {_viser_version()} has no _websock_server._live_connections") from exc
    conn = live.get(client_id)
    if conn is None:
        return None
    try:
        return conn.request.path
    except AttributeError as exc:
        raise ViserInternalsChanged(
            f"viser {_viser_version()}'s connection {type(conn).__name__} has no request.path"
        ) from exc


def _viser_version() -> str:
    import viser

    return getattr(viser, "__version__", "?")


class Viewer:
    """The viser server of the service and its clients' scenes.

    Args:
        port: viser port (0: any free one; ``port`` then holds the one taken).
        host: address to listen on.
        playback: run the 60 Hz playback thread.
        walks: the service's robots, engines and job path (app.viewer.walks) for the panels' Generate;
            None: the panels show patterns only.
        shadows: the default lights cast shadows (settings.viewer_shadows). Each frame then renders the robot twice
            (its shadow map, then the view): in a browser without a GPU (software WebGL) that doubles the view's
            CPU, taken from the walks and the page on the same cores (docs/results.md, web).
        environment_map: light the scene with viser's environment map too (settings.viewer_environment_map), not
            only its default lights: image-based lighting, whose frames in software WebGL kept the view's browser
            busy for seconds after each show (docs/results.md, web).
    """

    def __init__(
        self,
        port: int = 8080,
        host: str = "127.0.0.1",
        *,
        playback: bool = True,
        walks=None,
        shadows: bool = False,
        environment_map: bool = False,
    ) -> None:
        self.host, self.port = host, port
        self.shadows, self.environment_map = shadows, environment_map
        self.server = None
        self.walks = walks
        self.urdfs = UrdfCache()
        self.sessions: dict[int, ClientScene] = {}
        # the pages' embedded views by session key, newest last (a page's viser client may reconnect, and
        # its connect callbacks run on a thread pool: an old connection can register after the new one)
        self.keyed: dict[str, list[ClientScene]] = {}
        self._gone: set[int] = set()  # clients disconnected (a late _connect must not register them)
        self._kept: OrderedDict[str, Shown] = OrderedDict()  # key -> what was shown to it last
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
        self.server.scene.configure_default_lights(True, cast_shadow=self.shadows)
        if not self.environment_map:
            self.server.scene.configure_environment_map(None)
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

    def _key_of(self, client) -> str | None:
        """The session key of the client's websocket path (None: a browser on the viewer's own page)."""
        try:
            return session_key(websocket_path(self.server, client.client_id))
        except ViserInternalsChanged:
            log.exception("viewer: the pages' own views cannot be told apart; this client gets the shared view")
            return None

    def _connect(self, client) -> None:  # on viser's thread pool: loading meshes does not stall its event loop
        key = self._key_of(client)
        if key is not None:
            self._connect_keyed(client, key)
            return
        session = ClientScene(client, self.urdfs, self.walks)
        shown = None
        while True:  # registered once it shows the latest pattern (one shown meanwhile is shown too)
            with self._lock:
                if self._last is shown:
                    if client.client_id in self._gone:  # it went away while its scene was made
                        self._gone.discard(client.client_id)
                        return
                    self.sessions[client.client_id] = session
                    return
                shown = self._last
            try:
                session.show(shown)
            except Exception:
                log.exception("viewer: showing the last pattern to client %s", client.client_id)

    def _connect_keyed(self, client, key: str) -> None:
        session = ClientScene(client, self.urdfs, None, key=key)
        shown = None
        while True:  # as _connect, with what was shown to this key
            with self._lock:
                if self._kept.get(key) is shown:
                    if client.client_id in self._gone:
                        self._gone.discard(client.client_id)
                        return
                    self.sessions[client.client_id] = session
                    self.keyed.setdefault(key, []).append(session)
                    return
                shown = self._kept.get(key)
            try:
                session.show(shown)
            except Exception:
                log.exception("viewer: showing session %s its pattern", key)

    def _disconnect(self, client) -> None:
        with self._lock:
            session = self.sessions.pop(client.client_id, None)
            if session is None:
                self._gone.add(client.client_id)  # its _connect has not registered it yet
            elif session.key is not None:
                views = self.keyed.get(session.key, [])
                if session in views:
                    views.remove(session)
                if not views:
                    self.keyed.pop(session.key, None)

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
            if session.key is not None:
                continue  # a page's view shows what that page computed
            try:
                session.show(shown)
            except Exception:  # a browser that went away meanwhile: the others still get the pattern
                log.exception("viewer: showing a pattern to client %s", session.client_id)
        return {**shown.summary(), "clients": len(self.sessions)}

    def show_session(
        self, key: str, pattern: dict, robot: Any = None, job: str | None = None, *, wait: float = 0.0
    ) -> dict:
        """Draw a pattern in the page's view of session ``key`` only (kept for it if it is not connected yet).

        With ``wait`` > 0 [s] it returns once the browser's viser client has received the new scene (a round
        trip behind the scene's messages, ``ClientScene.sync``), at most ``wait`` [s] later: ``received``
        says whether it did. ``timing`` [s]: prepare (the pattern's arrays), scene (the handles' messages
        made), received (the round trip), each as wall time and this thread's CPU time.
        """
        clock = _Clock()
        shown = prepare(pattern, robot)
        shown.job = job
        clock.lap("prepare")
        with self._lock:
            self._kept[key] = shown
            self._kept.move_to_end(key)
            while len(self._kept) > KEPT_PATTERNS:
                self._kept.popitem(last=False)
            views = list(self.keyed.get(key, []))
        for session in views:
            session.show(shown)
        clock.lap("scene")
        received = None
        if views and wait > 0:
            received = all(session.sync(wait) for session in views)
            clock.lap("received")
        out = {**shown.summary(), "connected": bool(views), "timing": clock.laps}
        if received is not None:
            out["received"] = received
        return out

    def session(self, key: str) -> ClientScene | None:
        """The newest view of session ``key`` (None: none connected)."""
        with self._lock:
            views = self.keyed.get(key)
            return views[-1] if views else None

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
