"""app/api/stream.py's small parts on their own contracts: a message's size limit and its field root, the pace as a
speed factor, and the receiver's end of a socket (what the stream's loop reads once the client is gone)."""

from __future__ import annotations

import asyncio
import json
import time
from types import SimpleNamespace

import pytest

from app.api.stream import _CLOSED, ERROR_WAIT, Stream, _Closed, _Ended
from app.errors import BodyError


def _stream(max_body_bytes: int = 64) -> SimpleNamespace:
    return SimpleNamespace(settings=SimpleNamespace(max_body_bytes=max_body_bytes))


def test_a_message_of_exactly_the_body_limit_is_read_and_one_byte_more_is_refused():
    # the limit is inclusive, as for an HTTP body (app/errors.py refuses a body only past max_body_bytes)
    text = '{"type": "replan", "x": "' + "a" * 10 + '"}'
    assert Stream.parse(_stream(len(text)), text, "message") == {"type": "replan", "x": "a" * 10}
    with pytest.raises(BodyError) as e:
        Stream.parse(_stream(len(text) - 1), text, "message")
    assert e.value.detail[0]["loc"] == ["message"] and e.value.detail[0]["type"] == "too_large"


def test_a_bad_message_is_named_under_the_root_it_was_read_as():
    with pytest.raises(BodyError) as e:
        Stream.parse(_stream(), '{"footsteps": [1, }', "replan")
    assert e.value.detail[0]["loc"][0] == "replan"


@pytest.mark.parametrize("pace, speed", [("fast", None), ("realtime", 1.0), (2.5, 2.5), (0.5, 0.5)])
def test_the_pace_is_the_speed_factor_of_real_time(pace, speed):
    # schemas.StreamRequest.pace: 'realtime' sends the samples as their time comes (1x), a number that many times
    # real time, 'fast' as computed (no pacing)
    assert Stream.speed(None, SimpleNamespace(pace=pace)) == speed


class _Socket:
    """Starlette's WebSocket.receive as the stream sees it: the messages, then the disconnect, after which a
    further receive raises RuntimeError."""

    def __init__(self, messages: list[dict]) -> None:
        self.messages = [*messages, {"type": "websocket.disconnect", "code": 1000}]

    async def receive(self) -> dict:
        if not self.messages:
            raise RuntimeError('Cannot call "receive" once a disconnect message has been received.')
        return self.messages.pop(0)


def test_the_receiver_queues_each_message_then_one_end_mark_and_marks_the_stream_closed():
    async def run() -> tuple[list, SimpleNamespace]:
        s = SimpleNamespace(
            ws=_Socket([{"type": "websocket.receive", "text": "a"}, {"type": "websocket.receive", "bytes": b"b"}]),
            incoming=asyncio.Queue(),
            closed=False,
        )
        await Stream.receive_loop(s)
        got = []
        while not s.incoming.empty():
            got.append(s.incoming.get_nowait())
        return got, s

    got, s = asyncio.run(run())
    # the disconnect ends the loop itself: nothing is queued for it but the one end mark
    assert got[:2] == ["a", b"b"] and len(got) == 3 and got[2] is _CLOSED
    assert s.closed is True


class _Client:
    """A WebSocket that reads everything at once: what was sent, and how it was closed."""

    def __init__(self) -> None:
        self.sent: list[dict] = []
        self.closed_with: tuple | None = None

    async def send_text(self, text: str) -> None:
        self.sent.append(json.loads(text))

    async def close(self, code: int, reason: str) -> None:
        self.closed_with = (code, reason)


def _live(deadline: float) -> Stream:
    s = object.__new__(Stream)  # the sending half only: no socket scope, no event loop of its own
    s.ws, s.closed, s.deadline = _Client(), False, deadline
    s.settings = SimpleNamespace(stream_max_seconds=60, stream_send_timeout_seconds=2.0)
    return s


def test_past_the_longest_stream_an_error_still_goes_out_and_anything_else_ends_the_stream():
    async def run() -> None:
        late = _live(time.monotonic() - 1.0)
        error = {"type": "error", "status": 422, "detail": "the replan names no footstep"}
        await Stream.send(late, error)  # the error the client is owed is sent as it is
        assert late.ws.sent == [error] and late.ws.closed_with is None
        with pytest.raises(_Ended):
            await Stream.send(late, {"type": "samples", "k0": 0})
        last = late.ws.sent[-1]
        assert len(late.ws.sent) == 2 and (last["status"], last["error_type"]) == (408, "stream_too_long")
        assert "stream_max_seconds" in last["detail"] and late.ws.closed_with[0] == 1008 and late.closed
        on_time = _live(time.monotonic() + 60.0)
        await Stream.send(on_time, {"type": "samples", "k0": 0})
        assert on_time.ws.sent == [{"type": "samples", "k0": 0}] and on_time.ws.closed_with is None

    asyncio.run(run())


def test_a_stream_at_exactly_its_longest_has_not_run_longer_and_still_sends(monkeypatch):
    # the 408 says the stream "ran longer than" stream_max_seconds: at the deadline itself it has not
    import app.api.stream as stream

    monkeypatch.setattr(stream, "time", SimpleNamespace(monotonic=lambda: 100.0))  # the stream's clock only

    async def run() -> None:
        at = _live(100.0)
        await Stream.send(at, {"type": "samples", "k0": 0})
        assert at.ws.sent == [{"type": "samples", "k0": 0}] and at.ws.closed_with is None and not at.closed

    asyncio.run(run())


def test_a_slow_reader_s_error_waits_error_wait_send_timeouts_for_the_client():
    # ERROR_WAIT: the error (queued behind the frame the client did not read) is given that many send timeouts
    class Stalled(_Client):
        async def send_text(self, text: str) -> None:
            await asyncio.sleep(3600)  # the reader never reads

    async def run() -> list:
        s = _live(time.monotonic() + 60.0)
        s.ws, s.settings.stream_send_timeout_seconds = Stalled(), 0.01
        ends: list = []

        async def end(status, detail, kind, wait=None):
            ends.append((status, kind, wait))
            raise _Ended()

        s.end = end
        with pytest.raises(_Ended):
            await Stream.send(s, {"type": "samples", "k0": 0})
        return ends

    assert asyncio.run(run()) == [(408, "slow_reader", ERROR_WAIT * 0.01)]


def test_a_send_to_a_client_that_left_marks_the_stream_closed_and_nothing_more_is_sent():
    from starlette.websockets import WebSocketDisconnect

    class Gone(_Client):
        async def send_text(self, text: str) -> None:
            self.sent.append(text)
            raise WebSocketDisconnect(1001)

    async def run() -> Stream:
        s = _live(time.monotonic() + 60.0)
        s.ws = Gone()
        for _ in range(2):  # the second send does not reach the socket
            with pytest.raises(_Closed):
                await Stream.send(s, {"type": "samples", "k0": 0})
        return s

    s = asyncio.run(run())
    assert len(s.ws.sent) == 1 and s.closed


def test_a_client_gone_before_its_first_message_is_sent_nothing_and_not_closed_again():
    from app.settings import Settings

    class Left(_Client):
        scope: dict = {}

        async def receive(self) -> dict:
            return {"type": "websocket.disconnect", "code": 1001}

        async def close(self, code: int = 1000, reason: str = "") -> None:
            self.closed_with = (code, reason)

    async def run() -> Left:
        ws = Left()
        await Stream(ws, SimpleNamespace(settings=Settings())).run()
        return ws

    ws = asyncio.run(run())
    # the disconnect is the end: no refusal of an empty "first message" goes out to nobody
    assert ws.sent == [] and ws.closed_with is None
