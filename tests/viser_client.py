"""A browser stand-in for viser: a websocket client that connects like the viser page and reads what it is sent.

viser counts a client as connected (and runs ``on_client_connect``) once the page has sent its camera, so
the stand-in sends one camera message as the page does; then the server's per-client scene and panel
exist for it (``Viewer.sessions[client_id]``), each as a real browser would get them.
"""

from __future__ import annotations

import threading
import time

import msgspec


class ViserClient:
    """A websocket client of a viser server on ``port`` that drops what it receives (and counts it)."""

    def __init__(self, port: int, path: str = "") -> None:
        import viser
        from websockets.sync.client import connect

        self.ws = connect(f"ws://127.0.0.1:{port}{path}", max_size=None, subprotocols=[f"viser-v{viser.__version__}"])
        self.messages = self.bytes = 0
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        self.ws.send(
            msgspec.msgpack.encode(
                {
                    "type": "ViewerCameraMessage",
                    "wxyz": [1.0, 0.0, 0.0, 0.0],
                    "position": [1.6, -2.6, 1.5],
                    "fov": 1.0,
                    "near": 0.01,
                    "far": 100.0,
                    "image_height": 720,
                    "image_width": 1280,
                    "look_at": [0.3, 0.0, 0.6],
                    "up_direction": [0.0, 0.0, 1.0],
                }
            )
        )

    def _read(self) -> None:
        try:
            while True:
                m = self.ws.recv()
                self.messages += 1
                self.bytes += len(m)
        except Exception:
            return

    def close(self) -> None:
        self.ws.close()


def connect(viewer, timeout: float = 60.0, key: str | None = None):
    """(a new ViserClient of ``viewer``, its ClientScene) once the viewer has made the client's scene and panel;
    with ``key``, as a page's embedded view of that session (viser's websocket at /s/<key>)."""
    before = set(viewer.sessions)
    client = ViserClient(viewer.port, f"/s/{key}" if key else "")
    deadline = time.monotonic() + timeout
    while True:
        new = set(viewer.sessions) - before
        if new:  # registered once it shows the viewer's last pattern
            return client, viewer.sessions[new.pop()]
        if time.monotonic() > deadline:
            client.close()
            raise AssertionError("the viewer made no scene for the new client")
        time.sleep(0.02)
