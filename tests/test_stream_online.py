"""The on-line stream (app.api.stream.Stream.online and its replans) against the same walk by POST /walks.

The engine's options, the pace, the "online" flag of "started" and a replan's width and lateral
step reach the stepper: each checked against what the engine gives for the same request.
"""

from __future__ import annotations

import os
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings

API = "/api/v1"


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(pool="thread", workers=1, state_dir=tmp_path_factory.mktemp("online-state"))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def stream(c, body: dict, replan: dict | None = None, at: int = 100) -> list[dict]:
    with c.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json(body)
        msgs = [ws.receive_json()]
        sent = False
        while msgs[-1]["type"] not in ("done",) and not (msgs[-1]["type"] == "error" and msgs[-1]["status"] != 422):
            m = ws.receive_json()
            msgs.append(m)
            if replan is not None and not sent and m["type"] == "samples" and m["k0"] + len(m["t"]) >= at:
                ws.send_json({"type": "replan", **replan})
                sent = True
    return msgs


def zmp_of(msgs: list[dict]) -> np.ndarray:
    return np.array([z for m in msgs if m["type"] == "samples" for z in m["zmp"]])


def test_the_stream_takes_the_engine_s_options():
    """A weight far from its default changes the pattern; the stream's equals the /walks one."""
    body = {"engine": "online1", "walk": {"steps": 3, "stride": 0.2}, "options": {"r": 1e-3}}
    with TestClient(create_app(Settings(pool="thread", workers=1)), raise_server_exceptions=False) as c:
        want = np.array(c.post(f"{API}/walks", json=body).json()["zmp"])
        default = np.array(c.post(f"{API}/walks", json={**body, "options": {}}).json()["zmp"])
        msgs = stream(c, {**body, "chunk": 200})
    assert msgs[0]["type"] == "started" and msgs[0]["online"] is True
    assert np.abs(want - default).max() > 1e-4  # the option matters [m]
    assert np.abs(zmp_of(msgs) - want).max() < 1e-9


def test_an_online_stream_is_paced_by_its_samples_time(client):
    pace = 20.0
    t0 = time.monotonic()
    msgs = stream(client, {"engine": "online1", "walk": {"steps": 1, "stride": 0.1}, "chunk": 100, "pace": pace})
    took = time.monotonic() - t0
    n, ts = msgs[-1]["n_samples"], msgs[0]["sampling_period"]
    assert msgs[-1]["type"] == "done"
    assert took >= (n - 100) * ts / pace - 0.02  # the last chunk waits for its samples' time
    assert took < n * ts / pace + 5.0


@pytest.mark.parametrize("key, value", [("lateral", 0.06), ("width", 0.22)])  # TALOS: 0.17 m apart, at most 0.28
@pytest.mark.skipif(
    "MUTANT_UNDER_TEST"
    in os.environ,  # ./dev mutate at nice 19 under load: 5 footsteps locked in one stream, 6 in the other
    reason="its two paced streams take the replan at load-dependent samples",
)
def test_a_replanned_walk_takes_its_width_and_lateral_step(client, key, value):
    """The same replan with and without the key: only the footsteps it moves differ, as it says."""
    body = {"engine": "online1", "walk": {"steps": 6, "stride": 0.15}, "chunk": 50, "pace": "fast"}
    plain = {"walk": {"steps": 3, "stride": 0.1}}
    asked = {"walk": {"steps": 3, "stride": 0.1, key: value}}

    def replanned(replan):
        msgs = stream(client, body, replan, at=100)
        (r,) = [m for m in msgs if m["type"] == "replanned"]
        return r["footsteps"], msgs[-1]

    a, done_a = replanned(plain)
    b, done_b = replanned(asked)
    assert done_a["type"] == done_b["type"] == "done" and len(done_a["replans"]) == len(done_b["replans"]) == 1
    assert len(a) == len(b)
    ya, yb = np.array([f["y"] for f in a]), np.array([f["y"] for f in b])
    moved = np.abs(ya - yb) > 1e-9
    assert moved.any()
    if key == "lateral":
        assert np.all(yb[moved] > ya[moved])  # a lateral step to the left moves the new footsteps left
    else:
        left = np.array([f["side"] == "left" for f in b])
        # wider: left footsteps further left, right ones further right, wherever they moved
        assert np.all(yb[moved & left] > ya[moved & left]) and np.all(yb[moved & ~left] < ya[moved & ~left])
