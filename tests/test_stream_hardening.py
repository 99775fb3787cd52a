"""Bad input on HTTP and on the WebSocket, and the stream's own limits, against a real uvicorn."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
import websockets

from tests_support import live_server

pytestmark = pytest.mark.slow  # a live server in a subprocess

API = "/api/v1"
BODY = {"engine": "cart_table", "walk": {"steps": 10, "stride": 0.2}}
NESTED = "[" * 5000 + "]" * 5000


@pytest.fixture(scope="module")
def server():
    settings = dict(
        stream_first_message_seconds=1.0, stream_send_timeout_seconds=2.0, stream_max_seconds=60, stream_min_pace=0.5
    )
    with live_server(workers=1, **settings) as (base, _):
        yield base


def ws_url(base: str) -> str:
    return base.replace("http://", "ws://") + API + "/walks/stream"


async def messages(ws, until=("done", "error")):
    out = []
    async for raw in ws:
        m = json.loads(raw)
        out.append(m)
        if m["type"] in until:
            break
    return out


def test_nested_json_mid_stream_is_a_422_and_the_stream_completes(server):
    async def main():
        async with websockets.connect(ws_url(server), max_size=2**24) as ws:
            await ws.send(json.dumps({**BODY, "chunk": 20, "pace": 20}))
            sent, msgs = False, []
            async for raw in ws:
                m = json.loads(raw)
                msgs.append(m)
                if m["type"] == "samples" and not sent:
                    await ws.send('{"type": "replan", "walk": ' + NESTED + "}")
                    sent = True
                if m["type"] == "done":
                    break
            return msgs

    msgs = asyncio.run(main())
    err = [m for m in msgs if m["type"] == "error"]
    assert len(err) == 1 and err[0]["status"] == 422
    assert err[0]["detail"][0]["loc"][0] == "replan" and err[0]["detail"][0]["type"] == "json_too_deep"
    assert msgs[-1]["type"] == "done" and msgs[-1]["n_samples"] == sum(
        len(m["t"]) for m in msgs if m["type"] == "samples"
    )


BAD = [
    (b'{"engine": "cart_table", "walk": {"steps": 1' + b"0" * 5000 + b"}}", ["walk", "steps"], "int_too_long"),
    (b'{"engine": "cart_table", "robot": "ta\xfflos", "walk": {"steps": 2}}', ["robot"], "utf8_invalid"),
    (b'{"engine": "cart_table", "options": ' + NESTED.encode() + b"}", [], "json_too_deep"),
]


@pytest.mark.parametrize("raw, field, kind", BAD)
def test_bad_bodies_name_the_field_over_http(server, raw, field, kind):
    r = httpx.post(f"{server}{API}/walks", content=raw, headers={"content-type": "application/json"}, timeout=30)
    assert r.status_code == 422, r.text
    (d,) = r.json()["detail"]
    assert d["loc"][: 1 + len(field)] == ["body", *field] and d["type"] == kind


@pytest.mark.parametrize("raw, field, kind", BAD)
def test_bad_first_messages_name_the_field_on_the_stream(server, raw, field, kind):
    async def main():
        async with websockets.connect(ws_url(server)) as ws:
            await ws.send(raw)  # a binary frame: its bytes as they are
            return await messages(ws)

    (m,) = asyncio.run(main())
    assert m["type"] == "error" and m["status"] == 422
    assert m["detail"][0]["loc"][: 1 + len(field)] == ["body", *field] and m["detail"][0]["type"] == kind


def test_a_socket_without_a_first_message_is_closed(server):
    async def main():
        async with websockets.connect(ws_url(server)) as ws:
            msgs = await messages(ws)
            await ws.wait_closed()
            return msgs, ws.close_code

    msgs, code = asyncio.run(main())
    assert (
        msgs[0]["type"] == "error" and msgs[0]["status"] == 408 and "stream_first_message_seconds" in msgs[0]["detail"]
    )
    assert code == 1008


def test_the_lowest_pace_and_the_longest_stream(server):
    async def one(body):
        async with websockets.connect(ws_url(server)) as ws:
            await ws.send(json.dumps(body))
            return (await messages(ws))[-1]

    slow = asyncio.run(one({**BODY, "pace": 0.01}))
    assert (
        slow["status"] == 422
        and slow["detail"][0]["loc"] == ["body", "pace"]
        and "stream_min_pace" in slow["detail"][0]["msg"]
    )
    long = asyncio.run(one({**BODY, "walk": {"steps": 60}, "pace": 0.5}))  # 63 s of walk at half speed: 126 s > 60 s
    assert long["status"] == 422 and long["detail"][0]["type"] == "stream_too_long"


def test_cross_origin_websockets_are_refused_by_default(server):
    async def connect(origin):
        async with websockets.connect(ws_url(server), origin=origin) as ws:
            await ws.send(json.dumps({**BODY, "walk": {"steps": 1}}))
            return (await messages(ws))[-1]["type"]

    with pytest.raises(websockets.exceptions.InvalidStatus) as e:
        asyncio.run(connect("http://elsewhere.example"))
    assert e.value.response.status_code == 403
    host = server.removeprefix("http://")
    assert asyncio.run(connect(f"http://{host}")) == "done"  # the service's own page
