"""The on-line stream (app.api.stream.Stream.online and its replans) against the same walk by POST /walks.

The engine's options, the pace, the "online" flag of "started" and a replan's width and lateral
step reach the stepper: each checked against what the engine gives for the same request.
"""

from __future__ import annotations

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


def test_an_online_stream_is_paced_by_its_samples_time(client, monkeypatch):
    """Each chunk waits for its last sample's time at the asked pace: Stream.pace gets exactly that (a starved
    nice-19 mutant process passed the wall-clock bound unpaced), and the stream takes about that long."""
    from app.api.stream import Stream

    calls, real = [], Stream.pace

    async def spy(self, t0, sample_time, speed):
        calls.append((sample_time, speed))
        return await real(self, t0, sample_time, speed)

    monkeypatch.setattr(Stream, "pace", spy)
    pace = 20.0
    t0 = time.monotonic()
    msgs = stream(client, {"engine": "online1", "walk": {"steps": 1, "stride": 0.1}, "chunk": 100, "pace": pace})
    took = time.monotonic() - t0
    n, ts = msgs[-1]["n_samples"], msgs[0]["sampling_period"]
    assert msgs[-1]["type"] == "done"
    chunks = [m for m in msgs if m["type"] == "samples"]
    assert calls == [(pytest.approx((m["k0"] + len(m["t"])) * ts, abs=1e-12), pace) for m in chunks]
    assert took >= (n - 100) * ts / pace - 0.02  # the last chunk waits for its samples' time
    assert took < n * ts / pace + 5.0


def replanned_at_start(c, body: dict, replan: dict) -> list[dict]:
    """A stream whose replan is sent with its request, before any sample is read: the server takes it at
    its first chunk boundary that sees it, long before the walk's closing phase, whatever the load."""
    with c.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json(body)
        ws.send_json({"type": "replan", **replan})
        msgs = [ws.receive_json()]
        while msgs[-1]["type"] not in ("done", "error"):
            msgs.append(ws.receive_json())
    return msgs


def locked_at(started: dict, from_k: int) -> int:
    """The footsteps a replan at sample ``from_k`` keeps (docs/api.md): the two starting ones, and each
    footstep whose lift-off sample was computed before ``from_k``."""
    ts, locked = started["sampling_period"], 2
    for i, f in enumerate(started["footsteps"][2:], start=2):
        if int(round(f["lift_off"] / ts)) < from_k:
            locked = i + 1
    return locked


@pytest.mark.parametrize("key, value", [("lateral", 0.06), ("width", 0.22), ("turn", 0.1)])  # TALOS: 0.17 m apart
def test_a_replanned_walk_takes_its_width_lateral_step_and_turn(client, key, value):
    """A replan's walk command continues from the footsteps locked at its from_k (computed here from
    "started"'s timing, so the sample the stream reached does not matter), with every field it names."""
    from engine.planning.footsteps import Footstep
    from engine.streaming import continue_walk

    params = client.app.state.quadgait.catalog.get("talos").params
    body = {"engine": "online1", "walk": {"steps": 6, "stride": 0.15}, "chunk": 50, "pace": "fast"}
    walk = {"steps": 3, "stride": 0.1, key: value}
    msgs = replanned_at_start(client, body, {"walk": walk})
    started, done = msgs[0], msgs[-1]
    (r,) = [m for m in msgs if m["type"] == "replanned"]
    assert done["type"] == "done" and done["replans"] == [r["from_k"]] and done["n_samples"] == r["n_samples"]
    sent = sum(len(m["t"]) for m in msgs[: msgs.index(r)] if m["type"] == "samples")
    assert r["from_k"] == max(1, sent)  # taken between two chunks (sample 0, the rest, is never stepped)
    walked = [Footstep(f["side"], f["x"], f["y"], f["yaw"]) for f in started["footsteps"]]
    locked = locked_at(started, r["from_k"])

    def as_rows(fs):
        return [(f.side, f.x, f.y, f.yaw) for f in fs]

    got = [(f["side"], f["x"], f["y"], f["yaw"]) for f in r["footsteps"]]
    want = as_rows(continue_walk(params, walked, locked, **walk))
    plain = as_rows(continue_walk(params, walked, locked, walk["steps"], walk["stride"]))
    assert [g[0] for g in got] == [w[0] for w in want] and np.allclose([g[1:] for g in got], [w[1:] for w in want])
    assert got[:locked] == as_rows(walked[:locked])  # the locked footsteps kept exactly
    # the replanned message describes the new plan as POST /walks does: each footstep's lift-off and
    # touch-down, the support polygons, the samples
    plan = {"engine": "online1", "footsteps": [{k: f[k] for k in ("side", "x", "y", "yaw")} for f in r["footsteps"]]}
    direct = client.post(f"{API}/walks", json=plan).json()
    assert r["footsteps"] == direct["footsteps"] and r["support_polygons"] == direct["support_polygons"]
    assert r["n_samples"] == len(direct["t"])
    ya, yb = np.array([f[2] for f in plain]), np.array([f[2] for f in want])
    moved = np.abs(ya - yb) > 1e-9
    assert moved.any()  # the key matters: the stream's replan took it
    if key == "lateral":
        assert np.all(yb[moved] > ya[moved])  # a lateral step to the left moves the new footsteps left
    elif key == "width":
        left = np.array([f[0] == "left" for f in want])
        # wider: left footsteps further left, right ones further right, wherever they moved
        assert np.all(yb[moved & left] > ya[moved & left]) and np.all(yb[moved & ~left] < ya[moved & ~left])
    else:
        assert want[-1][3] > plain[-1][3]  # turning left: the walk ends heading further left


@pytest.fixture(scope="module")
def diverging(tmp_path_factory):
    """A service whose TALOS model is a paper-class model with a second block 10x too strong in C2: the
    on-line steppers diverge on it (tests/test_paper_model.py's synthetic model)."""
    from engine.models.store import ModelStore
    from tests.test_paper_model import synthetic

    folder = tmp_path_factory.mktemp("diverging-models")
    store = ModelStore(folder)
    version = store.write(synthetic(0.1, 10.0), {"robot": "talos"}, "talos")
    store.promote("talos", version.version, force=True)
    settings = Settings(model_dir=folder, pool="thread", workers=1, state_dir=tmp_path_factory.mktemp("div-state"))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


@pytest.mark.parametrize("engine", ["online1", "online2"])
def test_a_stream_that_diverges_ends_with_the_422_of_walks_naming_its_engine_model_and_sample(diverging, engine):
    """online2 checks each chunk in the session (OnlineSession's engine and model names), online1's stepper checks
    itself before its next linearisation: either way the error is the one POST /walks gives for the same request,
    with the engine, the model's robot, class and version, the sample."""
    body = {"engine": engine, "walk": {"steps": 2, "stride": 0.1}, "model_class": "paper"}
    want = diverging.post(f"{API}/walks", json=body)
    assert want.status_code == 422, want.text
    with diverging.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({**body, "chunk": 100})
        msgs = [ws.receive_json()]
        while msgs[-1]["type"] not in ("done", "error"):
            msgs.append(ws.receive_json())
    err = msgs[-1]
    assert err["type"] == "error" and err["status"] == 422
    (d,), (w,) = err["detail"], want.json()["detail"]
    assert d["loc"] == w["loc"] == ["body"] and d["type"] == w["type"] == "convergence_error"
    for key in ("engine", "model", "sample", "bound"):
        assert err[key] == want.json()[key], key
    assert err["value"] == pytest.approx(want.json()["value"], rel=1e-9)  # the same divergence, to rounding
    assert err["engine"] == engine and err["model"] == "of talos, class paper, version v1" and err["sample"] >= 1
    assert all(m["k0"] + len(m["t"]) <= err["sample"] for m in msgs if m["type"] == "samples")  # none past it
