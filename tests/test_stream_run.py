"""Stream.run's answers, each with every field the protocol gives it and the close that follows
(app/api/stream.py through a TestClient): a stream over the service's limit of streams, a full pool,
a failure inside the stream, the closing handshake after "done" and after an error, binary frames.
"""

from __future__ import annotations

import json
import logging

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings

URL = "/api/v1/walks/stream"
BODY = {"engine": "cart_table", "walk": {"steps": 1, "stride": 0.1}, "chunk": 500}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(pool="thread", workers=1, state_dir=tmp_path_factory.mktemp("run-state"))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def to_the_close(ws) -> tuple[list[dict], dict]:
    """Every message up to the server's close, and the close (its code and reason)."""
    msgs = []
    while True:
        m = ws.receive()
        if m["type"] == "websocket.close":
            return msgs, m
        msgs.append(json.loads(m["text"]))


def test_a_finished_stream_is_closed_normally_after_done(client):
    with client.websocket_connect(URL) as ws:
        ws.send_json(BODY)
        msgs, close = to_the_close(ws)
    assert [m["type"] for m in msgs] == ["started", "samples", "samples", "done"] or msgs[-1]["type"] == "done"
    assert msgs[0]["type"] == "started" and msgs[-1]["type"] == "done"
    assert close["code"] == 1000  # not 1008: nothing went wrong
    assert client.app.state.quadgait.streams == 0


def test_a_refused_first_message_is_one_422_then_a_normal_close(client):
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "chunk": 0})
        msgs, close = to_the_close(ws)
    (m,) = msgs
    assert m["type"] == "error" and m["status"] == 422 and m["detail"][0]["loc"] == ["body", "chunk"]
    assert close["code"] == 1000


def test_binary_frames_are_read_as_their_utf8_text(client):
    """A first message and a replan in binary frames stream as in text frames; invalid UTF-8 names its field."""
    with client.websocket_connect(URL) as ws:
        ws.send_bytes(json.dumps({**BODY, "engine": "online1", "walk": {"steps": 4}, "chunk": 20}).encode())
        ws.send_bytes(json.dumps({"type": "replan", "walk": {"steps": 2}}).encode())
        msgs, close = to_the_close(ws)
    assert msgs[0]["type"] == "started" and msgs[-1]["type"] == "done" and close["code"] == 1000
    (r,) = [m for m in msgs if m["type"] == "replanned"]
    assert msgs[-1]["replans"] == [r["from_k"]] and len(r["footsteps"]) == 2 + 2
    with client.websocket_connect(URL) as ws:
        ws.send_bytes(b'{"engine": "cart_table", "robot": "ta\xfflos", "walk": {"steps": 2}}')
        msgs, close = to_the_close(ws)
    (m,) = msgs
    assert m["status"] == 422 and m["detail"][0]["loc"] == ["body", "robot"]
    assert m["detail"][0]["type"] == "utf8_invalid"
    with client.websocket_connect(URL) as ws:
        ws.send_bytes(b"")  # an empty frame is no JSON: named at its offset 0
        (m,), close = to_the_close(ws)
    assert m["status"] == 422 and m["detail"][0]["loc"] == ["body", 0] and m["detail"][0]["type"] == "json_invalid"


def test_a_stream_over_the_limit_of_streams_is_a_503_naming_the_count_with_retry_after():
    with TestClient(create_app(Settings(pool="thread", workers=1, max_streams=2))) as c:
        st = c.app.state.quadgait
        st.streams = 2  # two streams running
        with c.websocket_connect(URL) as ws:
            ws.send_json(BODY)
            (m,), close = to_the_close(ws)
        assert st.streams == 2  # a refused stream takes no slot, and gives none back
        st.streams = 1
        with c.websocket_connect(URL) as ws:
            ws.send_json(BODY)
            msgs, _ = to_the_close(ws)
        assert msgs[-1]["type"] == "done" and st.streams == 1
    assert m == {
        "type": "error",
        "status": 503,
        "detail": "2 streams running, the limit; retry later",
        "retry_after": 1,
    }
    assert close["code"] == 1000


def test_an_offline_stream_on_a_full_pool_is_a_503_with_the_pool_s_retry_after(client):
    pool = client.app.state.quadgait.pool
    saved = pool.inflight
    pool.inflight = pool.queue_bound
    try:
        want = pool.retry_after()
        with client.websocket_connect(URL) as ws:
            ws.send_json({**BODY, "include": {"multibody": True}})
            msgs, close = to_the_close(ws)
    finally:
        pool.inflight = saved
    assert msgs[0]["type"] == "started" and msgs[0]["online"] is False
    err = msgs[-1]
    assert err == {
        "type": "error",
        "status": 503,
        "detail": f"the service is busy; retry after {want} s",
        "retry_after": want,
    }
    assert close["code"] == 1000 and client.app.state.quadgait.streams == 0


def test_a_failure_inside_the_stream_is_a_500_with_the_request_id_and_its_traceback_logged(client, monkeypatch, caplog):
    import app.api.stream as stream

    def broken(*args, **kwargs):
        raise RuntimeError("a bug")

    monkeypatch.setattr(stream, "make_stepper", broken)
    with caplog.at_level(logging.ERROR, logger="quadgait.stream"):
        with client.websocket_connect(URL, headers={"x-request-id": "rid-stream-9"}) as ws:
            ws.send_json({**BODY, "engine": "online1"})
            msgs, close = to_the_close(ws)
    assert msgs[-1] == {"type": "error", "status": 500, "detail": "internal server error", "request_id": "rid-stream-9"}
    assert "a bug" not in json.dumps(msgs)  # the client gets no traceback
    (rec,) = [r for r in caplog.records if r.name == "quadgait.stream"]
    assert rec.getMessage() == "stream rid-stream-9 failed" and "a bug" in str(rec.exc_info[1])
    assert close["code"] == 1000 and client.app.state.quadgait.streams == 0


@pytest.mark.parametrize("replan", ["walk", "footsteps"])
def test_a_replan_past_the_service_s_limit_of_samples_is_a_422_naming_it_and_the_walk_goes_on(replan):
    """The setting max_samples bounds a replanned walk as it bounds the first plan (it was a 500)."""
    with TestClient(create_app(Settings(pool="thread", workers=1, max_samples=1_500))) as c:
        with c.websocket_connect(URL) as ws:
            ws.send_json({"engine": "online1", "walk": {"steps": 2, "stride": 0.1}, "chunk": 20})
            started = ws.receive_json()
            more = [{k: f[k] for k in ("side", "x", "y", "yaw")} for f in started["footsteps"]]
            for i in range(6):  # six more steps: past 1,500 samples
                last = more[-2]
                more.append({**last, "x": last["x"] + 0.1 * (i + 1)})
            asked = {"walk": {"steps": 8, "stride": 0.1}} if replan == "walk" else {"footsteps": more}
            ws.send_json({"type": "replan", **asked})
            msgs, close = to_the_close(ws)
    assert started["n_samples"] <= 1_500
    (err,) = [m for m in msgs if m["type"] == "error"]
    (d,) = err["detail"]
    assert err["status"] == 422 and d["type"] == "plan_error"
    assert d["loc"] == (["replan", "walk", "steps"] if replan == "walk" else ["replan", "footsteps"])
    assert "service's limit of 1500" in d["msg"]
    n = int(d["msg"].split("the walk has ")[1].split(" samples")[0])
    assert n > 1_500
    assert msgs[-1]["type"] == "done" and msgs[-1]["replans"] == [] and msgs[-1]["n_samples"] == started["n_samples"]
    assert close["code"] == 1000


def test_an_online_stream_computes_on_the_service_s_stream_threads(client, monkeypatch):
    """The session's build, its chunks, a replan and the final pattern run on the stream executor (at most
    max_streams threads, "quadgait-stream"), never on the event loop's default executor."""
    import threading

    import app.api.stream as stream
    from engine.streaming import OnlineSession

    seen: dict[str, set] = {}

    def spy(name, fn):
        def wrapped(*args, **kwargs):
            seen.setdefault(name, set()).add(threading.current_thread().name.split("_")[0])
            return fn(*args, **kwargs)

        return wrapped

    monkeypatch.setattr(stream, "make_stepper", spy("build", stream.make_stepper))
    monkeypatch.setattr(stream, "continue_walk", spy("replan", stream.continue_walk))
    monkeypatch.setattr(stream, "session_pattern", spy("pattern", stream.session_pattern))
    monkeypatch.setattr(OnlineSession, "next_chunk", spy("chunk", OnlineSession.next_chunk))
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "engine": "online1", "walk": {"steps": 3}, "chunk": 50})
        ws.send_json({"type": "replan", "walk": {"steps": 2}})
        msgs, _ = to_the_close(ws)
    assert msgs[-1]["type"] == "done" and [m for m in msgs if m["type"] == "replanned"]
    assert seen == {k: {"quadgait-stream"} for k in ("build", "replan", "pattern", "chunk")}


def test_a_replan_of_exactly_the_service_s_limit_of_samples_is_taken_counted_at_the_walk_s_own_period(client):
    """The limit is inclusive (as app.plans' for the first plan), and counts samples at the request's own sampling
    period (here 10 ms, where the default 5 ms would count twice as many)."""
    body = {"engine": "cart_table", "walk": {"steps": 2, "stride": 0.1}, "chunk": 50, "sampling_period": 0.01}
    replan = {"type": "replan", "walk": {"steps": 8, "stride": 0.1}}

    def replanned(c):
        with c.websocket_connect(URL) as ws:
            ws.send_json(body)
            ws.send_json(replan)  # taken at the first chunk boundary: the same replan both times
            msgs, _ = to_the_close(ws)
        return msgs

    first = replanned(client)
    (r,) = [m for m in first if m["type"] == "replanned"]
    n = r["n_samples"]
    assert first[0]["sampling_period"] == 0.01 and first[0]["n_samples"] < n
    with TestClient(create_app(Settings(pool="thread", workers=1, max_samples=n))) as c:
        msgs = replanned(c)
    assert [m for m in msgs if m["type"] == "error"] == []
    (again,) = [m for m in msgs if m["type"] == "replanned"]
    assert again["n_samples"] == n == msgs[-1]["n_samples"]
