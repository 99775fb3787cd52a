"""The stream's error messages and its closing handshake (app.api.stream.Stream), on fake sockets.

What a TestClient cannot make happen: a client that reads neither the error nor the close, a
worker that dies under a stream (its error typed in ``error_type``, since the message's own
``type`` is "error"), an engine error without an HTTP mapping (500 with the stream's request id).
"""

from __future__ import annotations

import asyncio
import json
import time
from types import SimpleNamespace

import pytest

from app.api.stream import Stream, _Ended
from app.errors import error_body
from app.failures import WorkerLostError
from app.settings import Settings
from engine.errors import EngineError


class Socket:
    """Records what the stream sends; ``stall_send`` / ``stall_close``: that call never completes."""

    def __init__(self, stall_send: bool = False, stall_close: bool = False, request_id: str = "rid-7") -> None:
        self.scope = {"state": {"request_id": request_id}}
        self.sent: list[dict] = []
        self.closed_with: tuple | None = None
        self.stall_send, self.stall_close = stall_send, stall_close

    async def send_text(self, text: str) -> None:
        self.sent.append(json.loads(text))
        if self.stall_send:
            await asyncio.sleep(3600)

    async def close(self, code: int = 1000, reason: str = "") -> None:
        self.closed_with = (code, reason)
        if self.stall_close:
            await asyncio.sleep(3600)


def run_end(ws: Socket, detail: str, wait: float | None) -> float:
    """Stream.end on ``ws``; the seconds it took (it must raise _Ended)."""

    async def main():
        stream = Stream(ws, SimpleNamespace(settings=Settings(stream_send_timeout_seconds=0.3)))
        t0 = time.monotonic()
        with pytest.raises(_Ended):
            await stream.end(408, detail, "some_kind", wait=wait)
        assert stream.closed
        return time.monotonic() - t0

    return asyncio.run(main())


def test_end_sends_the_error_then_closes_with_1008_and_the_reason_cut_to_120_characters():
    ws = Socket()
    detail = "x" * 80 + "y" * 80
    run_end(ws, detail, None)
    assert ws.sent == [{"type": "error", "status": 408, "detail": detail, "error_type": "some_kind"}]
    assert ws.closed_with == (1008, detail[:120])


@pytest.mark.parametrize("stall", ["send", "close", "both"])
def test_end_gives_up_on_a_client_that_reads_nothing_within_its_wait(stall):
    ws = Socket(stall_send=stall in ("send", "both"), stall_close=stall in ("close", "both"))
    took = run_end(ws, "gone", 0.5)
    # the error and the close share one wait: the close gets what the send left (at least 0.1 s)
    assert took < 0.5 + 0.1 + 2.0  # returns (a hang would be the bug), with room for a loaded machine
    if stall == "close":
        assert 0.45 <= took < 0.5 + 0.5  # the send took no time: the close had the rest of the wait, no more
    if stall == "both":
        assert took < 0.5 + 0.1 + 0.6  # the send took the whole wait: the close gets its 0.1 s floor only


def test_end_without_a_wait_waits_the_send_timeout_setting():
    took = run_end(Socket(stall_close=True), "gone", None)
    assert 0.28 <= took < 0.3 + 2.0


def engine_error_message(exc: EngineError) -> list[dict]:
    ws = Socket()

    async def main():
        stream = Stream(ws, SimpleNamespace(settings=Settings()))
        await stream.engine_error(exc, "body")

    asyncio.run(main())
    return ws.sent


def test_a_worker_lost_under_a_stream_is_an_error_message_typed_worker_lost():
    exc = WorkerLostError(-9, 3)
    (msg,) = engine_error_message(exc)
    status, body = error_body(exc, "rid-7", "body")
    assert msg["type"] == "error" and msg["status"] == status == 503
    assert msg["error_type"] == body["type"] == "worker_lost"
    assert msg["detail"] == exc.message and "killed by signal 9" in msg["detail"]
    assert (msg["exitcode"], msg["retryable"], msg["retry_after"]) == (-9, True, 3)


def test_an_engine_error_without_an_http_answer_is_a_500_with_the_stream_s_request_id():
    (msg,) = engine_error_message(EngineError("a bug"))
    assert msg == {"type": "error", "status": 500, "detail": "internal server error", "request_id": "rid-7"}


def test_a_422_engine_error_names_its_field_under_the_root():
    from engine.errors import ParameterError

    (msg,) = engine_error_message(ParameterError("steps must be at least 1", field="walk.steps"))
    assert msg["type"] == "error" and msg["status"] == 422 and "error_type" not in msg
    assert (
        msg["detail"][0]["loc"] == ["body", "walk", "steps"] and msg["detail"][0]["msg"] == "steps must be at least 1"
    )


class Identification:
    """A job whose state and progress move on each time the stream looks (app.jobs.Job's fields):
    a new progress value comes with a new message, a repeated one with none."""

    def __init__(self, states: list[str], progress: list[float], error=None) -> None:
        self.id = "job-1"
        self._states, self._progress = list(states), list(progress)
        self.progress = 0.0
        self.messages: list[str] = []
        self.error = error

    @property
    def state(self) -> str:
        s = self._states.pop(0) if len(self._states) > 1 else self._states[0]
        if s == "running" and self._progress:
            p = self._progress.pop(0)
            if p != self.progress:
                self.messages.append(f"walk {len(self.messages) + 1}")
            self.progress = p
        return s


def identify_first(monkeypatch, job: Identification) -> tuple[bool, list[dict], list]:
    import app.api.stream as stream_module

    calls = []

    st = SimpleNamespace(settings=Settings(identify_plans=7))
    robot = object()

    def start(st_, name, robot_, plans, seed, rid, loop, auto=False):
        assert isinstance(loop, asyncio.AbstractEventLoop)  # the stream's loop: the job's callbacks go there
        # the service's own state (its job table and pool) and the robot the stream prepared
        assert st_ is st and robot_ is robot
        calls.append(dict(name=name, plans=plans, seed=seed, rid=rid))
        return job, True

    monkeypatch.setattr(stream_module, "start_identification", start)
    monkeypatch.setattr(stream_module, "IDENTIFY_POLL", 0.001)
    ws = Socket()

    async def main():
        stream = Stream(ws, st)
        return await stream.identify_first("talos", SimpleNamespace(robot=robot))

    return asyncio.run(main()), ws.sent, calls


def test_a_stream_relays_its_identification_s_progress_from_queued_to_done(monkeypatch):
    job = Identification(["queued", "queued", "running", "running", "running", "running", "done"], [0.12345, 0.5, 0.5])
    ok, sent, calls = identify_first(monkeypatch, job)
    assert ok is True
    # the identification a stream starts is the service's default one (seed 0, the identify_plans
    # setting), started for this stream's request
    assert calls == [dict(name="talos", plans=7, seed=0, rid="rid-7")]
    assert sent[0]["type"] == "progress" and sent[0]["fraction"] == 0.0 and "job-1" in sent[0]["message"]
    assert sent[-1] == {"type": "progress", "fraction": 1.0, "message": "identification done (job job-1)"}
    # each change of the job's (progress, last message) relayed once, the progress to 3 decimals;
    # while queued the job has no message yet
    assert sent[1:-1] == [
        {"type": "progress", "fraction": 0.0, "message": "identification: "},
        {"type": "progress", "fraction": 0.123, "message": "identification: walk 1"},
        {"type": "progress", "fraction": 0.5, "message": "identification: walk 2"},
    ]


@pytest.mark.parametrize(
    "state, error, status, words",
    [
        ("failed", (500, {"detail": "boom"}), 500, "boom"),
        ("cancelled", None, 409, "the identification of 'talos' was cancelled"),
    ],
)
def test_a_stream_whose_identification_did_not_end_done_gets_its_error(monkeypatch, state, error, status, words):
    ok, sent, _ = identify_first(monkeypatch, Identification(["queued", "running", state], [0.3], error))
    assert ok is False
    assert sent[-1] == {"type": "error", "status": status, "detail": words, "job": "job-1"}


def test_an_offline_stream_relays_the_engine_s_own_progress_and_gives_its_pool_slot_back():
    """The iterative engine's reports reach the client as they are (not the worker's "started"),
    the stream's walk counts in the pool's walk durations (the Retry-After) and frees its slot."""
    from fastapi.testclient import TestClient

    from app.main import create_app

    with TestClient(create_app(Settings(pool="thread", workers=1)), raise_server_exceptions=False) as c:
        pool = c.app.state.quadgait.pool
        before = len(pool._durations)
        with c.websocket_connect("/api/v1/walks/stream") as ws:
            ws.send_json({"engine": "offline", "walk": {"steps": 2}, "chunk": 70, "pace": "fast"})
            msgs = [ws.receive_json()]
            while msgs[-1]["type"] not in ("done", "error"):
                msgs.append(ws.receive_json())
        deadline = time.monotonic() + 10.0
        while pool.inflight and time.monotonic() < deadline:
            time.sleep(0.01)
        assert pool.inflight == 0
        assert len(pool._durations) == before + 1
    assert msgs[0]["type"] == "started" and msgs[0]["chunk"] == 70 and msgs[0]["online"] is False
    assert msgs[-1]["type"] == "done"
    progress = [m for m in msgs if m["type"] == "progress"]
    assert progress and all(set(m) == {"type", "fraction", "message"} for m in progress)
    assert all(m["message"].startswith("iteration ") for m in progress)  # engine.engines.offline's reports


@pytest.fixture(scope="module")
def one_worker():
    from fastapi.testclient import TestClient

    from app.main import create_app

    with TestClient(create_app(Settings(pool="thread", workers=1)), raise_server_exceptions=False) as c:
        yield c


def stream_all(c, body: dict) -> list[dict]:
    with c.websocket_connect("/api/v1/walks/stream") as ws:
        ws.send_json(body)
        msgs = [ws.receive_json()]
        while msgs[-1]["type"] not in ("done", "error"):
            msgs.append(ws.receive_json())
    return msgs


def test_an_offline_stream_is_paced_by_its_samples_time(one_worker, monkeypatch):
    """Each chunk waits for its last sample's time at the asked pace: Stream.pace gets that time and that speed
    (read exactly: a wall-clock bound alone passed unpaced in a starved nice-19 mutant process), and the
    stream takes about that long."""
    calls = []
    real = Stream.pace

    async def spy(self, t0, sample_time, speed):
        calls.append((sample_time, speed))
        return await real(self, t0, sample_time, speed)

    monkeypatch.setattr(Stream, "pace", spy)
    pace, chunk = 20.0, 100
    with one_worker.websocket_connect("/api/v1/walks/stream") as ws:
        ws.send_json(
            {"engine": "cart_table", "include": {"multibody": True}, "walk": {"steps": 2}, "chunk": chunk, "pace": pace}
        )
        msgs = [ws.receive_json()]
        while msgs[-1]["type"] not in ("done", "error"):
            msgs.append(ws.receive_json())
            if msgs[-1]["type"] == "samples" and len([m for m in msgs if m["type"] == "samples"]) == 1:
                t0 = time.monotonic()  # the first chunk goes at once; the last is due at its samples' time
        took = time.monotonic() - t0
    assert msgs[0]["online"] is False and msgs[-1]["type"] == "done"
    ts = msgs[0]["sampling_period"]
    chunks = [m for m in msgs if m["type"] == "samples"]
    assert calls == [(pytest.approx((m["k0"] + len(m["t"])) * ts, abs=1e-12), pace) for m in chunks]
    last = chunks[-1]
    due = (last["k0"] + len(last["t"])) * ts / pace  # [s] after the stream's start
    first_due = chunk * ts / pace
    assert took >= due - first_due - 0.02
    assert took < due + 3.0  # and not later than its time, with room for a loaded machine


def test_an_offline_stream_s_done_carries_the_whole_body(one_worker):
    msgs = stream_all(
        one_worker, {"engine": "cart_table", "include": {"joints": True}, "walk": {"steps": 1}, "chunk": 500}
    )
    done = msgs[-1]
    assert done["type"] == "done" and len(done["joints"]["q"]) == done["n_samples"]


def test_a_client_that_leaves_an_offline_stream_stops_its_computation(one_worker):
    pool = one_worker.app.state.quadgait.pool
    stopped = pool.stopped
    with one_worker.websocket_connect("/api/v1/walks/stream") as ws:
        ws.send_json({"engine": "offline", "walk": {"steps": 12}, "pace": "fast"})
        assert ws.receive_json()["type"] == "started"
    # the server may not have handed the walk to the pool yet when the socket closed: wait for its end
    deadline = time.monotonic() + 30.0
    while (pool.inflight or pool.stopped == stopped) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert pool.inflight == 0 and pool.stopped == stopped + 1  # cancelled at its next report, not run to its end


@pytest.mark.parametrize(
    "replan, loc, words",
    [
        ({"walk": {"steps": 6}}, ["replan", "walk", "steps"], "walk.steps must be at most 5, got 6"),
        (
            {
                "footsteps": [
                    {"side": "left" if i % 2 else "right", "x": 0.1 * i, "y": 0.1 - 0.2 * (i % 2 == 0)}
                    for i in range(8)
                ]
            },
            ["replan", "footsteps"],
            "at most 5 steps (7 footsteps), got 8 footsteps",
        ),
    ],
    ids=["walk", "footsteps"],
)
def test_a_replan_past_the_service_s_step_limit_is_a_422_and_the_stream_goes_on(replan, loc, words):
    from fastapi.testclient import TestClient

    from app.main import create_app

    with TestClient(create_app(Settings(pool="thread", workers=1, max_steps=5)), raise_server_exceptions=False) as c:
        with c.websocket_connect("/api/v1/walks/stream") as ws:
            ws.send_json({"engine": "online1", "walk": {"steps": 4}, "chunk": 20, "pace": 20.0})
            assert ws.receive_json()["type"] == "started"
            assert ws.receive_json()["type"] == "samples"
            ws.send_json({"type": "replan", **replan})
            msgs = [ws.receive_json()]
            while msgs[-1]["type"] != "done":
                msgs.append(ws.receive_json())
    (err,) = [m for m in msgs if m["type"] == "error"]
    assert err["status"] == 422 and err["detail"][0]["loc"] == loc and err["detail"][0]["msg"] == words
    assert msgs[-1]["replans"] == []
