"""app/errors.py in-process: the class -> HTTP mapping, the body parser's named faults, the limits middleware.

The live-server tests (test_stream_hardening.py) send the same faults over a socket; these call the
functions and the ASGI middleware directly, so that each rule is checked in milliseconds and by the
process that mutation testing watches (tools/mutate.py).
"""

from __future__ import annotations

import asyncio
import json
import logging
import re

import numpy as np
import pytest
from pydantic import BaseModel

from app import errors
from app.errors import (
    HTTP,
    MAX_DEPTH,
    MAX_INT_DIGITS,
    BodyError,
    RequestContext,
    answer_of,
    error_body,
    field_loc,
    loads_body,
    retry_header,
    validation_detail,
)
from engine.errors import (
    CancelledError,
    ConvergenceError,
    DivergenceError,
    EngineError,
    ExportError,
    IKError,
    ModelError,
    ModelNotIdentifiedError,
    OptionError,
    ParameterError,
    PlanError,
    UnknownEngineError,
    UnknownRobotError,
)


class Body(BaseModel):  # a route's body (module level: the route's annotations are resolved here)
    a: int


# ------------------------------------------------------------------------------ the mapping by class
def test_a_422_types_its_detail_with_the_class_name_in_snake_case():
    assert HTTP[PlanError].type == "plan_error" and HTTP[ParameterError].type == "parameter_error"
    assert HTTP[UnknownEngineError].type == "unknown_engine_error" and HTTP[IKError].type == "i_k_error"
    assert {c for c, a in HTTP.items() if a.status == 422} == {
        PlanError,
        ParameterError,
        IKError,
        ConvergenceError,
        UnknownEngineError,
        ExportError,  # a part or format the pattern cannot be exported in (query parameter)
    }


def test_an_error_is_answered_as_the_first_listed_class_of_its_mro():
    opt = OptionError("horizon", "too long", bound="a number in [0.1, 5]")
    assert answer_of(opt) is HTTP[ParameterError]  # OptionError is not listed itself
    assert answer_of(DivergenceError("online2", "talos/paper", 3, 0.5, 0.2)) is HTTP[ConvergenceError]
    assert answer_of(UnknownRobotError("x", ["talos"])).status == 404
    assert answer_of(ModelError("a bad file")) is None  # not listed anywhere in its MRO: a 500
    assert answer_of(EngineError("anything")) is None


@pytest.mark.parametrize(
    "field, root, loc",
    [
        ("footsteps[3].yaw", "body", ["body", "footsteps", 3, "yaw"]),
        ("options.horizon", "replan", ["replan", "options", "horizon"]),
        ("walk.steps", "", ["walk", "steps"]),
        (None, "body", ["body"]),
        ("a[0][12]", "body", ["body", "a", 0, 12]),
    ],
)
def test_field_loc_splits_names_and_indices(field, root, loc):
    assert field_loc(field, root) == loc


def test_a_422_body_names_the_field_and_carries_the_evidence_json_ready():
    exc = PlanError("step 2 is too long", field="footsteps[2].x", footstep=2)
    status, body = error_body(exc, "rid-1")
    assert status == 422
    assert body["detail"] == [{"loc": ["body", "footsteps", 2, "x"], "msg": "step 2 is too long", "type": "plan_error"}]
    assert body["footstep"] == 2 and body["message"] == "step 2 is too long" and body["field"] == "footsteps[2].x"
    # numpy numbers become JSON numbers, a non-finite one null
    ik = IKError("not reached", sample=np.int64(7), residual=np.float64(np.nan))
    status, body = error_body(ik, "rid-2", root="replan")
    assert status == 422 and body["sample"] == 7 and type(body["sample"]) is int and body["residual"] is None
    assert body["detail"][0]["loc"] == ["replan"]
    json.dumps(body, allow_nan=False)


def test_a_non_422_body_is_its_message_type_and_evidence_never_an_evidence_detail():
    class WithDetail(ModelNotIdentifiedError):
        EVIDENCE, EVIDENCE_IF_SET = ("robot", "detail"), ()

        def __init__(self):
            EngineError.__init__(self, "identify it first")
            self.robot, self.detail = "talos", "shadowing"

    status, body = error_body(WithDetail(), "rid")
    assert status == 409 and body["detail"] == "identify it first" and "type" not in body and body["robot"] == "talos"
    status, body = error_body(UnknownRobotError("nao", ["talos", "g1"]), "rid")
    assert status == 404 and body["known"] == ["talos", "g1"] and "nao" in body["detail"]


def test_a_cancelled_error_has_no_evidence():
    status, body = error_body(CancelledError("the caller left", field="walk"), "rid")
    assert (status, body) == (409, {"detail": "the caller left"})


def test_an_unmapped_engine_error_is_a_500_with_the_request_id_and_is_logged(caplog):
    with caplog.at_level(logging.ERROR, logger="quadgait.app"):
        status, body = error_body(ModelError("secret path /home/x"), "rid-9")
    assert (status, body) == (500, {"detail": "internal server error", "request_id": "rid-9"})
    # the log has what the body hides, as one line starting with the request id
    (line,) = [r.getMessage() for r in caplog.records if r.name == "quadgait.app"]
    assert line == "request rid-9: engine error ModelError: secret path /home/x"


def test_retry_after_header_only_for_an_integer_retry_after():
    assert retry_header({"retry_after": 3}) == {"Retry-After": "3"}
    assert retry_header({"retry_after": "3"}) is None and retry_header({}) is None


def test_validation_detail_never_echoes_a_long_name_and_can_be_rooted():
    name = "h" * 100
    errs = [{"loc": ("options", name), "msg": "m" * 600, "type": "extra_forbidden", "input": "x" * 10**4}]
    (d,) = validation_detail(errs)
    assert d["loc"][0] == "options" and d["loc"][1] == "h" * errors.LOC_MAX + "...(100 characters)"
    assert d["msg"] == "m" * 500 and d["type"] == "extra_forbidden" and set(d) == {"loc", "msg", "type"}
    (r,) = validation_detail([{"loc": ("walk", "steps"), "msg": "too big", "type": "less_than"}], root="replan")
    assert r == {"loc": ["replan", "walk", "steps"], "msg": "too big", "type": "less_than"}
    (short,) = validation_detail([{"loc": ("o", "h" * errors.LOC_MAX), "msg": "m", "type": "t"}])
    assert short["loc"][1] == "h" * errors.LOC_MAX  # at the limit: whole
    assert validation_detail([{}]) == [{"loc": [], "msg": "", "type": ""}]


# ------------------------------------------------------------------------------ the body parser
def _fault(raw) -> dict:
    with pytest.raises(BodyError) as e:
        loads_body(raw)
    (d,) = e.value.detail
    assert str(e.value) == d["msg"]
    return d


def test_valid_bodies_parse_as_json_does():
    text = '{"a": [1, -2, 3.5, "x[{"], "b": {"c": null}, "n": ' + "9" * MAX_INT_DIGITS + "}"
    assert loads_body(text.encode()) == json.loads(text) == loads_body(text)


def test_an_integer_longer_than_the_bound_is_named_by_its_field():
    ok = loads_body(b'{"a": [-' + b"1" * MAX_INT_DIGITS + b"]}")
    assert ok["a"][0] == -int("1" * MAX_INT_DIGITS)  # the sign is not a digit
    d = _fault(b'{"a": {"b": [0, ' + b"1" * (MAX_INT_DIGITS + 1) + b"]}}")
    assert d["loc"] == ["body", "a", "b", 1] and d["type"] == "int_too_long"
    assert f"{MAX_INT_DIGITS + 1} digits" in d["msg"] and f"at most {MAX_INT_DIGITS}" in d["msg"]


def test_invalid_utf8_is_named_by_the_string_or_the_name_that_holds_it():
    d = _fault(b'{"robot": "ta\xfflos", "walk": {"steps": 2}}')
    assert d == {"loc": ["body", "robot"], "msg": "invalid UTF-8 in this string", "type": "utf8_invalid"}
    d = _fault(b'{"walk": {"st\xffeps": 2}}')
    assert d["loc"][:2] == ["body", "walk"] and d["type"] == "utf8_invalid" and "name" in d["msg"]
    assert d["loc"][2].startswith("st") and len(d["loc"]) == 3
    # invalid UTF-8 that is not even JSON: its byte offset
    d = _fault(b'{"a": 1,, \xff}')
    assert d == {"loc": ["body", 10], "msg": "invalid UTF-8 at byte 10", "type": "utf8_invalid"}


def test_invalid_json_names_the_offset_line_and_column():
    d = _fault(b'{"a": 1,\n "b": }')
    assert d["type"] == "json_invalid" and d["loc"] == ["body", 15]
    assert "line 2, column 7" in d["msg"] and d["msg"].startswith("invalid JSON: ")


def _nested(levels: int) -> str:
    return '{"a": ' + "[" * (levels - 1) + "]" * (levels - 1) + "}"


def test_nesting_is_bounded_at_max_depth_and_brackets_in_strings_do_not_count():
    assert errors._depth(_nested(MAX_DEPTH)) == MAX_DEPTH
    assert errors._depth('{"s": "[[[[{{{{", "t": ["\\"[["]}') == 2
    assert loads_body(_nested(MAX_DEPTH).encode()) == json.loads(_nested(MAX_DEPTH))
    inner = '{"a": ' + "[" * (MAX_DEPTH - 1) + '1, "s"' + "]" * (MAX_DEPTH - 1) + "}"  # a scalar is no level
    assert errors._depth(inner) == MAX_DEPTH and loads_body(inner) == json.loads(inner)
    d = _fault(_nested(MAX_DEPTH + 1).encode())  # empty at the bottom: the level is the container's
    assert d["type"] == "json_too_deep" and f"more than {MAX_DEPTH} levels" in d["msg"]
    assert d["loc"] == ["body", "a", 0, 0, 0, 0, "..."]  # the path down to it, cut short
    d = _fault(("[" * 100_000 + "]" * 100_000).encode())  # json's own recursion limit
    assert d["type"] == "json_too_deep" and d["loc"] == ["body"]


# ------------------------------------------------------------------------------ the middleware
async def _echo(scope, receive, send):
    """An app that reads its whole body as ASGI says (http.request messages until more_body is false)
    and answers its length, the messages it took and the parsed value."""
    body, more, n = b"", True, 0
    while more:
        msg = await receive()
        assert msg["type"] == "http.request", msg
        body += msg.get("body", b"")
        more = msg.get("more_body", False)
        n += 1
    parsed = scope["state"].get(errors.PARSED_BODY, None)
    data = {"length": len(body), "messages": n, "parsed": parsed, "rid": scope["state"]["request_id"]}
    await send({"type": "http.response.start", "status": 200, "headers": [(b"content-type", b"application/json")]})
    await send({"type": "http.response.body", "body": json.dumps(data).encode()})


def _call(app, chunks, headers=(), method="POST", limit=100, kind="http"):
    """The messages the middleware sends for a request whose body comes in ``chunks``."""
    scope = {"type": kind, "method": method, "path": "/"}
    if headers is not None:
        scope["headers"] = list(headers)
    incoming = [{"type": "http.request", "body": c, "more_body": i < len(chunks) - 1} for i, c in enumerate(chunks)]
    for m in incoming:  # ASGI's defaults: a missing body is b"", a missing more_body False
        if m["body"] is None:
            del m["body"]
        if not m["more_body"]:
            del m["more_body"]
    incoming.append({"type": "http.disconnect"})
    sent = []

    async def receive():
        return incoming.pop(0)

    async def send(msg):
        sent.append(msg)

    asyncio.run(RequestContext(app, limit)(scope, receive, send))
    return sent


def _answer(sent):
    start, body = sent[0], sent[-1]
    return start["status"], dict(start["headers"]), json.loads(body["body"])


JSON = (b"content-type", b"application/json")


def test_a_chunked_json_body_over_the_limit_is_a_413_and_one_at_it_passes():
    at = [b'{"a": "' + b"x" * 40, b"y" * 51 + b'"}']  # 100 bytes in two chunks
    status, headers, body = _answer(_call(_echo, at, [JSON]))
    assert status == 200 and body["length"] == 100 and body["parsed"] == {"a": "x" * 40 + "y" * 51}
    assert body["messages"] == 1  # handed to the app as one message, then the client's next one
    assert headers[b"content-type"] == b"application/json" and headers[b"x-request-id"] == body["rid"].encode()
    status, headers, body = _answer(_call(_echo, [*at[:1], b" " + at[1]], [JSON]))
    assert status == 413 and body == {"detail": "the request body is larger than 100 bytes"}
    assert headers[b"content-type"] == b"application/json" and int(headers[b"content-length"]) > 0
    assert headers[b"x-request-id"]


def test_a_chunked_body_of_another_type_is_bounded_while_the_app_reads_it():
    from starlette.middleware.exceptions import ExceptionMiddleware

    app = ExceptionMiddleware(_echo)  # as in the service: the app answers the HTTPException its read raised
    ok = _call(app, [b"x" * 60, b"x" * 40], [(b"content-type", b"text/plain")])
    status, _, body = _answer(ok)
    assert status == 200 and body["length"] == 100 and body["parsed"] is None  # not parsed as JSON
    sent = _call(app, [b"x" * 60, b"x" * 41], [(b"content-type", b"text/plain")])
    assert sent[0]["status"] == 413 and b"larger than 100 bytes" in sent[-1]["body"]


def test_a_declared_content_length_over_the_limit_is_refused_before_reading():
    read = []

    async def app(scope, receive, send):  # pragma: no cover - must not be reached
        read.append(True)

    status, headers, body = _answer(_call(app, [b"{}"], [JSON, (b"content-length", b"101")]))
    assert status == 413 and not read and str(100) in body["detail"]
    assert headers[b"content-type"] == b"application/json"
    status, _, _ = _answer(_call(_echo, [b"{}"], [JSON, (b"content-length", b"100")]))
    assert status == 200
    status, _, _ = _answer(_call(_echo, [b"{}"], [JSON, (b"content-length", b"many")]))
    assert status == 200  # an unreadable length: the count of what comes bounds it


def test_a_bad_json_body_is_a_422_before_the_app_and_json_types_count():
    for ctype in (b"application/json; charset=utf-8", b"Application/Problem+JSON"):
        status, _, body = _answer(_call(_echo, [b'{"a": 1' + b"0" * 40 + b"}"], [(b"content-type", ctype)]))
        assert status == 422 and body["detail"][0]["type"] == "int_too_long"
    for method in ("POST", "PUT", "PATCH"):  # every method with a body (ASGI methods are upper case)
        status, _, body = _answer(_call(_echo, [b'{"a": 1' + b"0" * 40 + b"}"], [JSON], method=method))
        assert status == 422 and body["detail"][0]["loc"] == ["body", "a"], method
    status, _, body = _answer(_call(_echo, [b'{"a": 1' + b"0" * 40 + b"}"], [JSON], method="GET"))
    assert status == 200 and body["parsed"] is None  # a GET's body is the app's business
    status, _, body = _answer(_call(_echo, [b""], [JSON]))
    assert status == 200 and body["parsed"] is None  # no body: nothing parsed


def test_the_request_id_is_the_clients_when_well_formed_else_a_new_one():
    status, headers, body = _answer(_call(_echo, [b"{}"], [JSON, (b"x-request-id", b"req-1.a_B")]))
    assert body["rid"] == "req-1.a_B" and headers[b"x-request-id"] == b"req-1.a_B"
    for bad in (b"has space", b"x" * 65, b""):
        _, headers, body = _answer(_call(_echo, [b"{}"], [JSON, (b"x-request-id", bad)]))
        assert re.fullmatch(r"[0-9a-f]{32}", body["rid"]) and headers[b"x-request-id"] == body["rid"].encode()


def test_an_app_that_fails_before_answering_is_a_500_with_the_request_id(caplog):
    async def broken(scope, receive, send):
        raise RuntimeError("a bug with a secret")

    with caplog.at_level(logging.ERROR, logger="quadgait.app"):
        status, headers, body = _answer(_call(broken, [b"{}"], [JSON, (b"x-request-id", b"r1")]))
    assert (status, body) == (500, {"detail": "internal server error", "request_id": "r1"})
    assert "secret" not in json.dumps(body) and "a bug with a secret" in caplog.text
    (rec,) = [r for r in caplog.records if r.name == "quadgait.app"]
    assert rec.getMessage() == "request r1 failed" and "a bug with a secret" in str(rec.exc_info[1])  # its traceback

    async def half(scope, receive, send):
        await send({"type": "http.response.start", "status": 200, "headers": []})
        raise RuntimeError("after the start")

    sent = _call(half, [b"{}"], [JSON])
    assert len(sent) == 1 and sent[0]["status"] == 200  # too late for a 500: nothing more is sent


def test_websockets_get_a_request_id_and_no_body_bound():
    seen = {}

    async def app(scope, receive, send):
        seen.update(scope["state"])
        seen["receive"] = receive

    _call(app, [b"x" * 1000], [(b"x-request-id", b"ws-1")], kind="websocket")
    assert seen["request_id"] == "ws-1"
    assert (asyncio.run(seen["receive"]()))["body"] == b"x" * 1000  # the socket's own receive, unbounded

    lifespan = []

    async def other(scope, receive, send):
        lifespan.append(scope)

    asyncio.run(RequestContext(other, 10)({"type": "lifespan"}, None, None))
    assert lifespan == [{"type": "lifespan"}]  # passed through untouched


def test_the_walk_that_names_a_fault_allows_max_depth_levels_and_cuts_long_names():
    # the walk runs when some fault is found; a value MAX_DEPTH levels deep beside it is no fault
    deep = "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1)
    d = _fault(('{"n": 1' + "0" * MAX_INT_DIGITS + ', "deep": ' + deep + "}").encode())
    assert d["type"] == "int_too_long" and d["loc"] == ["body", "n"]
    # an escaped lone surrogate is valid JSON: only bytes that were invalid UTF-8 are named so
    d = _fault(('{"n": 1' + "0" * MAX_INT_DIGITS + ', "s": "\\ud800"}').encode())
    assert d["type"] == "int_too_long"
    name = "k" * 100
    d = _fault(('{"' + name + '": [1' + "0" * MAX_INT_DIGITS + "]}").encode())
    assert d["loc"] == ["body", "k" * 64, 0]  # a name in loc: its first 64 characters
    d = _fault(b'{"' + b"\xff" * 3 + b"n" * 100 + b'": 1}')
    assert d["msg"] == "invalid UTF-8 in this name" and d["loc"][1] == "???" + "n" * 61


def test_the_middlewares_own_answers_are_well_formed_asgi_messages():
    sent = _call(_echo, [b"{}"], [JSON, (b"content-length", b"101")])
    assert [m["type"] for m in sent] == ["http.response.start", "http.response.body"]
    assert sent[0]["status"] == 413 and int(dict(sent[0]["headers"])[b"content-length"]) == len(sent[1]["body"])


def test_request_id_is_the_middlewares_or_a_fresh_one():
    class State:
        pass

    class Req:
        state = State()

    r = Req()
    r.state.request_id = "abc"
    assert errors.request_id(r) == "abc"
    r.state = State()
    assert re.fullmatch(r"[0-9a-f]{32}", errors.request_id(r))


def test_a_parsed_body_route_takes_the_middlewares_value_and_parses_otherwise():
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    app = FastAPI()
    app.router.route_class = errors.ParsedBodyRoute

    @app.post("/echo")
    def echo(body: Body) -> dict:
        return {"a": body.a}

    inner = app

    async def substituting(scope, receive, send):  # as RequestContext does: the value it parsed
        if scope["type"] == "http" and scope.get("path") == "/echo" and b"sub" in scope.get("query_string", b""):
            scope.setdefault("state", {})[errors.PARSED_BODY] = {"a": 7}
        await inner(scope, receive, send)

    with TestClient(substituting) as c:
        assert c.post("/echo?sub=1", json={"a": 1}).json() == {"a": 7}  # the middleware's value, not re-parsed
        assert c.post("/echo", json={"a": 1}).json() == {"a": 1}  # none: the body itself
        assert c.post("/echo", content=b'{"a": "x"}', headers={"content-type": "application/json"}).status_code == 422


def test_asgi_defaults_a_message_without_body_or_more_body_and_a_scope_without_headers():
    status, _, body = _answer(_call(_echo, [b'{"a": ', None, b"1}"], [JSON]))
    assert status == 200 and body["parsed"] == {"a": 1} and body["length"] == 8
    status, _, body = _answer(_call(_echo, [b"{}"], None))  # no headers at all: not JSON, a fresh id
    assert status == 200 and body["parsed"] is None and re.fullmatch(r"[0-9a-f]{32}", body["rid"])


def test_the_replayed_body_is_followed_by_the_clients_own_messages():
    got = []

    async def app(scope, receive, send):
        got.append(await receive())
        got.append(await receive())
        await send({"type": "http.response.start", "status": 204, "headers": []})
        await send({"type": "http.response.body", "body": b""})

    sent = _call(app, [b'{"a":', b" 1}"], [JSON])
    assert got == [{"type": "http.request", "body": b'{"a": 1}', "more_body": False}, {"type": "http.disconnect"}]
    assert sent[0]["headers"] == [(b"x-request-id", dict(sent[0]["headers"])[b"x-request-id"])]


def test_the_brackets_counted_go_down_and_up_again():
    # one level down and back, then MAX_DEPTH - 1 more below the same list: MAX_DEPTH + 1 levels in all
    text = '{"a": [[], ' + "[" * (MAX_DEPTH - 1) + "]" * (MAX_DEPTH - 1) + "]}"
    assert errors._depth(text) == MAX_DEPTH + 1
    assert _fault(text.encode())["type"] == "json_too_deep"
    assert errors._depth("[[], [], [], []]") == 2 and errors._depth('{"a": {}, "b": [{}]}') == 3


def test_field_loc_roots_in_the_body_by_default_and_typed_errors_keep_their_type():
    from app.failures import WorkerLostError

    assert field_loc("walk.steps") == ["body", "walk", "steps"]
    status, body = error_body(WorkerLostError(-9, 2), "rid")
    assert status == 503 and body["type"] == "worker_lost" and body["retry_after"] == 2 and body["exitcode"] == -9
    assert retry_header(body) == {"Retry-After": "2"}


def test_other_scopes_pass_through_with_their_own_receive_and_send():
    seen = []

    async def app(scope, receive, send):
        seen.append((receive, send))

    async def receive():  # pragma: no cover - identity only
        return {}

    async def send(msg):  # pragma: no cover - identity only
        pass

    for kind in ("lifespan", "websocket"):
        asyncio.run(RequestContext(app, 10)({"type": kind, "headers": []}, receive, send))
    assert seen == [(receive, send), (receive, send)]


def test_a_response_start_without_headers_gets_the_request_id():
    async def bare(scope, receive, send):
        await send({"type": "http.response.start", "status": 204})  # ASGI: headers may be left out
        await send({"type": "http.response.body", "body": b""})

    sent = _call(bare, [b"{}"], [JSON, (b"x-request-id", b"r2")])
    assert sent[0]["status"] == 204 and sent[0]["headers"] == [(b"x-request-id", b"r2")]
