"""The WebSocket stream's own limits, in this process (app/api/stream.py through a TestClient).

tests/test_stream_hardening.py checks the same limits against a real uvicorn (slow, in a
subprocess); these run the stream's code here, where the quick suite and the mutation runs see it:
the first message's deadline, the lowest pace and the longest stream, the chunk bound, the
message size bound mid-stream, the origin check, and a reader that stops reading.
"""

from __future__ import annotations

import asyncio
import json
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from app.api.stream import Stream, _Ended, origin_allowed
from app.main import create_app
from app.settings import Settings

API = "/api/v1"
URL = f"{API}/walks/stream"
BODY = {"engine": "cart_table", "walk": {"steps": 2, "stride": 0.2}}
LIMITS = dict(
    stream_first_message_seconds=0.3,
    stream_max_seconds=60.0,
    stream_min_pace=0.5,
    max_chunk=500,
    max_body_bytes=2_000,
)


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(pool="thread", workers=1, state_dir=tmp_path_factory.mktemp("limits-state"), **LIMITS)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def until_end(ws) -> list[dict]:
    """The messages up to "done" or the first error that is not a 422 of a replan."""
    out = []
    while True:
        m = ws.receive_json()
        out.append(m)
        if m["type"] == "done" or (m["type"] == "error" and m["status"] != 422):
            return out


def test_a_socket_without_a_first_message_gets_a_408_and_a_1008_close(client):
    with client.websocket_connect(URL) as ws:
        m = ws.receive_json()
        closing = ws.receive()
    assert m["type"] == "error" and m["status"] == 408 and m["error_type"] == "first_message_timeout"
    assert "0.3 s" in m["detail"] and "stream_first_message_seconds" in m["detail"]
    assert closing["type"] == "websocket.close" and closing["code"] == 1008
    assert closing["reason"] == m["detail"][:120]


@pytest.mark.parametrize("pace", [0.01, 0.49])
def test_a_pace_below_the_lowest_is_a_422_naming_the_setting(client, pace):
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "pace": pace})
        m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 422
    d = m["detail"][0]
    assert d["loc"] == ["body", "pace"] and d["type"] == "greater_than_equal"
    assert "0.5 times real time" in d["msg"] and "stream_min_pace" in d["msg"]


def test_the_lowest_pace_itself_streams(client):
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "walk": {"steps": 1, "stride": 0.1}, "pace": 0.5, "chunk": 500})
        started = ws.receive_json()
        assert started["type"] == "started"
        # a paced stream waits for its samples' time: the first chunk is there at once, then time passes
        assert ws.receive_json()["type"] == "samples"


def test_a_walk_longer_than_the_longest_stream_at_its_pace_is_refused_up_front(client):
    with client.websocket_connect(URL) as ws:
        # 60 steps: over 60 s of walk; at half speed, twice that, over the 60 s limit
        ws.send_json({**BODY, "walk": {"steps": 60, "stride": 0.2}, "pace": 0.5})
        m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 422
    d = m["detail"][0]
    assert d["loc"] == ["body", "pace"] and d["type"] == "stream_too_long"
    assert "at pace 0.5" in d["msg"] and "60 s" in d["msg"] and "stream_max_seconds" in d["msg"]
    # the same walk streamed as fast as computed is not paced: no up-front refusal
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "walk": {"steps": 60, "stride": 0.2}, "pace": "fast", "chunk": 500})
        assert ws.receive_json()["type"] == "started"


def test_a_stream_past_its_longest_is_ended_with_a_408():
    settings = Settings(pool="thread", workers=1, stream_max_seconds=1e-6)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        with c.websocket_connect(URL) as ws:
            ws.send_json({**BODY, "pace": "fast"})
            m = ws.receive_json()
            closing = ws.receive()
    # the deadline passed before the first message out: that message is the error, then the close
    assert m["type"] == "error" and m["status"] == 408 and m["error_type"] == "stream_too_long"
    assert "stream_max_seconds" in m["detail"]
    assert closing["type"] == "websocket.close" and closing["code"] == 1008


def test_a_walk_of_exactly_the_longest_stream_at_its_pace_is_not_refused(client):
    # the refusal says the walk "streams longer than" stream_max_seconds: at exactly the limit it streams
    from app.schemas import StreamRequest
    from app.service import prepare

    st = client.app.state.quadgait
    prep = asyncio.run(prepare(StreamRequest.model_validate(BODY), st.catalog, st.settings, st.models))
    limit = prep.plan.duration() / 0.5  # exact: a halving of the divisor is a doubling
    settings = Settings(pool="thread", workers=1, stream_max_seconds=limit, stream_min_pace=0.5)
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        with c.websocket_connect(URL) as ws:
            ws.send_json({**BODY, "pace": 0.5})
            assert ws.receive_json()["type"] == "started"


@pytest.mark.parametrize("chunk, ok", [(500, True), (501, False)])
def test_the_chunk_bound_is_the_setting(client, chunk, ok):
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "pace": "fast", "chunk": chunk})
        msgs = until_end(ws) if ok else [ws.receive_json()]
    if ok:
        assert msgs[0]["type"] == "started" and msgs[0]["chunk"] == chunk and msgs[-1]["type"] == "done"
        assert max(len(m["t"]) for m in msgs if m["type"] == "samples") == chunk
    else:
        m = msgs[0]
        assert m["type"] == "error" and m["status"] == 422
        assert m["detail"] == [
            {"loc": ["body", "chunk"], "msg": "chunk must be at most 500", "type": "less_than_equal"}
        ]


def test_a_first_message_over_the_size_bound_is_a_422(client):
    with client.websocket_connect(URL) as ws:
        ws.send_text(json.dumps({**BODY, "pad": "x" * 2_000}))
        m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 422
    assert m["detail"][0]["loc"] == ["body"] and m["detail"][0]["type"] == "too_large"
    assert "2000 bytes" in m["detail"][0]["msg"]


def test_a_replan_over_the_size_bound_is_a_422_and_the_stream_goes_on(client):
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "engine": "online1", "walk": {"steps": 4}, "chunk": 20, "pace": 20.0})
        assert ws.receive_json()["type"] == "started"
        assert ws.receive_json()["type"] == "samples"
        ws.send_text(json.dumps({"type": "replan", "walk": {"steps": 2}, "pad": "x" * 2_000}))
        msgs = until_end(ws)
    errors = [m for m in msgs if m["type"] == "error"]
    assert len(errors) == 1 and errors[0]["status"] == 422
    assert errors[0]["detail"][0]["loc"] == ["replan"] and errors[0]["detail"][0]["type"] == "too_large"
    assert msgs[-1]["type"] == "done" and msgs[-1]["replans"] == []


def test_an_offline_stream_refuses_a_replan_and_completes(client):
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "engine": "offline", "walk": {"steps": 2}, "chunk": 50, "pace": "fast"})
        started = ws.receive_json()
        assert started["type"] == "started" and started["online"] is False
        ws.send_json({"type": "replan", "walk": {"steps": 2}})
        msgs = until_end(ws)
    # the replan arrives while the pattern is computed (tenths of a second of Gauss-Newton): refused, once
    refused = [m for m in msgs if m["type"] == "error"]
    assert len(refused) == 1
    m = refused[0]
    assert m["status"] == 422 and m["detail"][0]["type"] == "not_online" and m["detail"][0]["loc"] == ["replan"]
    assert "'offline' is not on-line" in m["detail"][0]["msg"]
    assert msgs[-1]["type"] == "done" and msgs[-1]["replans"] == []
    chunks = [m for m in msgs if m["type"] == "samples"]
    assert [m["k0"] for m in chunks] == [50 * i for i in range(len(chunks))]  # in order, each its chunk
    # the iterative engine's progress, relayed while it computes: before the first samples, never back
    kinds = [m["type"] for m in msgs if m["type"] != "error"]
    progress = [m["fraction"] for m in msgs if m["type"] == "progress"]
    assert progress and kinds.index("samples") > max(i for i, k in enumerate(kinds) if k == "progress")
    assert progress == sorted(progress) and 0.0 <= progress[0] and progress[-1] <= 1.0
    assert sum(len(m["t"]) for m in chunks) == msgs[-1]["n_samples"] == started["n_samples"]
    t = [x for m in chunks for x in m["t"]]
    assert t == sorted(t) and len(set(t)) == len(t)


def test_an_offline_stream_relays_every_report_queued_before_its_answer(client, monkeypatch):
    # the pool's reader thread relays reports, its future carries the answer: here every report of
    # the task is relayed just before the answer is set, the latest they can come and still be sent
    import concurrent.futures
    import threading

    pool = client.app.state.quadgait.pool
    submit = pool.submit_task

    def late_reports(fn, *args, on_progress=None, **kw):
        held: list[tuple] = []
        inner = submit(fn, *args, on_progress=lambda *r: held.append(r), **kw)
        outer: concurrent.futures.Future = concurrent.futures.Future()

        def settle() -> None:
            result = inner.result()
            for report in held:
                on_progress(*report)
            outer.set_result(result)

        threading.Thread(target=settle, daemon=True).start()
        return outer

    monkeypatch.setattr(pool, "submit_task", late_reports)
    _every_report_before_the_samples(client)


def test_an_offline_stream_sends_every_report_when_the_pools_reader_lags_behind_the_answer(client, monkeypatch):
    # the race under load: the pool's reader thread relays the reports, the answer comes another way;
    # here the reader is held on the first report until the answer is in (the stream sends samples,
    # or the pool holds the answer for the reports): every report still goes out, before the samples
    import tests_support as support

    pool = client.app.state.quadgait.pool
    submit = pool.submit_task
    sent: list[str] = []
    send = Stream.send

    async def recording(self, msg: dict) -> None:
        sent.append(msg["type"])
        await send(self, msg)

    def answer_in() -> bool:
        return "samples" in sent or any(t.held is not None for t in getattr(pool, "_ordered", {}).values())

    def lagging(fn, *args, on_progress=None, **kw):
        def relay(*report) -> None:  # the pool's reader thread
            support.wait_for(answer_in, "the answer in", 10.0, 0.005)
            on_progress(*report)

        return submit(fn, *args, on_progress=relay, **kw)

    monkeypatch.setattr(Stream, "send", recording)
    monkeypatch.setattr(pool, "submit_task", lagging)
    _every_report_before_the_samples(client)


def _every_report_before_the_samples(client) -> None:
    """An offline stream's progress: one report per Gauss-Newton iteration (more than one), in order, all before
    the first samples, then "done"."""
    with client.websocket_connect(URL) as ws:
        ws.send_json({**BODY, "engine": "offline", "walk": {"steps": 2}, "chunk": 50, "pace": "fast"})
        msgs = until_end(ws)
    kinds = [m["type"] for m in msgs]
    progress = [m["fraction"] for m in msgs if m["type"] == "progress"]
    assert len(progress) > 1 and progress == sorted(progress), kinds
    assert kinds.index("samples") > max(i for i, k in enumerate(kinds) if k == "progress")
    assert kinds[-1] == "done"


def test_cross_origin_sockets_are_refused_before_accept(client):
    with pytest.raises(WebSocketDisconnect) as e:
        with client.websocket_connect(URL, headers={"origin": "http://elsewhere.example"}):
            pass
    assert e.value.code == 1008
    # the service's own origin (its Host) streams
    with client.websocket_connect(URL, headers={"origin": "http://testserver"}) as ws:
        ws.send_json({**BODY, "pace": "fast"})
        assert until_end(ws)[-1]["type"] == "done"


def _ws(origin: str | None, host: str | None = "svc:8000") -> SimpleNamespace:
    headers = {k: v for k, v in (("origin", origin), ("host", host)) if v is not None}
    return SimpleNamespace(headers=headers)


@pytest.mark.parametrize(
    "origin, host, allowed, ok",
    [
        (None, "svc:8000", [], True),  # not a browser
        ("http://svc:8000", "svc:8000", [], True),  # the service's own page
        ("HTTP://SVC:8000/", "svc:8000", [], True),  # origins compare without case and trailing slash
        ("http://other:8000", "svc:8000", [], False),
        ("http://other:8000", "svc:8000", ["*"], True),
        ("http://other:8000", "svc:8000", ["http://OTHER:8000/"], True),
        ("http://other:8000", "svc:8000", ["http://other:9000"], False),
        ("http://other:8000/", "svc:8000", ["http://other:8000"], True),  # the origin's own trailing slash
        ("http://sandbox", "svc:8000", ["HTTP://SANDBOX/"], True),  # an allowed entry's case and slash
        ("HTTP://SANDBOX", "svc:8000", ["http://sandbox"], True),  # only the slash is stripped, not a final X
        ("http://svc:8000", None, [], False),  # no Host: nothing to compare the origin with
        ("http://svc:8000", "", [], False),
    ],
)
def test_origin_allowed(origin, host, allowed, ok):
    assert origin_allowed(_ws(origin, host), allowed) is ok


def test_a_reader_that_stops_gets_an_error_not_a_bare_close():
    """A client that stops reading: the stream waits for it (backpressure) at most
    stream_send_timeout_seconds, then sends an error naming the cause and closes with 1008.

    A fake socket whose sends never complete stands for the stalled reader (on loopback the
    kernel's buffers take in a whole stream: a real client cannot stall the server).
    """

    class Stalled:
        scope: dict = {}

        def __init__(self):
            self.sent: list = []
            self.closed_with = None

        async def send_text(self, text):
            self.sent.append(json.loads(text))
            if self.sent[-1]["type"] != "error":
                await asyncio.sleep(3600)  # the reader never reads

        async def close(self, code=1000, reason=""):
            self.closed_with = (code, reason)

    async def main():
        ws = Stalled()
        stream = Stream(ws, SimpleNamespace(settings=Settings(stream_send_timeout_seconds=0.2)))
        with pytest.raises(_Ended):
            await stream.send({"type": "samples", "k0": 0})
        assert stream.closed
        return ws

    ws = asyncio.run(main())
    assert [m["type"] for m in ws.sent] == ["samples", "error"]
    err = ws.sent[-1]
    assert err["status"] == 408 and err["error_type"] == "slow_reader"
    assert "0.2 s" in err["detail"] and "stream_send_timeout_seconds" in err["detail"]
    assert ws.closed_with == (1008, err["detail"][:120])
