"""One mapping from the engine's errors to HTTP errors (by class: :data:`HTTP`), and the request-id / limits middleware.

=====================================  =======  ===============================================
error                                  status   body
=====================================  =======  ===============================================
PlanError, ParameterError, IKError,    422      {"detail": [{"loc", "msg", "type"}], ...evidence}
ConvergenceError
OptionError (an engine option beyond   422      same (type "parameter_error"), with "option",
its declared bound, or the service's)           "bound", "minimum"/"maximum" or "choices", "setting"
UnknownEngineError                     422      same, with "known": engine names
EnvelopeError (a plan outside the      422      same (as PlanError: type "plan_error"), with "bound",
robot's envelope, or the engine's)              "limit", "value", "unit", "footstep", "engine" (the
                                                engine whose own bound it is, else absent)
UnknownRobotError                      404      {"detail": msg, "known": robot names}
RobotUnavailable (a configured robot   503      {"detail": msg, "robot", "reason"} (no server path)
whose files are missing or broken)
CancelledError                         409      {"detail": msg}
ModelNotIdentifiedError                409      {"detail": msg (how to identify), "robot", "sampling_period"}
UnknownModelVersionError               404      {"detail": msg, "robot", "version"}
ModelNameError (a robot name that      404      {"detail": msg}
cannot name a model folder)
ExportError (a format the pattern      422      {"detail": [{"loc": ["query", "format"], "msg",
lacks a part for)                               "type": "export_error"}], "format", "part"}
PromotionRefusedError                  409      {"detail": msg, "robot", "version", "active", held-out ratios}
Busy (queue bound)                     503      {"detail": msg}, header Retry-After
WorkerLostError (its worker died)      503      {"detail", "type": "worker_lost", "retryable", "exitcode"},
                                                header Retry-After
MemoryLimitError (worker's limit)      507      {"detail" (names the limit), "type": "memory_limit",
                                                "limit_bytes", "setting"}
body too large                         413      {"detail": msg}
body not JSON, not UTF-8, nested too   422      {"detail": [{"loc" (the field, or the byte
deeply, an integer too long                     offset), "msg", "type"}]} (app.errors.loads_body)
anything else (ModelError, bugs)       500      {"detail": "internal server error",
                                                "request_id"}; logged with its traceback
=====================================  =======  ===============================================

The evidence is the error's own (EngineError.evidence): e.g. an OptionError's option and bound.
An error from a worker process is the worker's exception itself (it pickles with its evidence).
"""

from __future__ import annotations

import json
import logging
import re
import uuid
from dataclasses import dataclass
from typing import Any

import orjson
from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute

from app.failures import MemoryLimitError, WorkerLostError
from app.pool import Busy
from app.robots import RobotUnavailable
from engine.errors import (
    CancelledError,
    ConvergenceError,
    EngineError,
    ExportError,
    IKError,
    ModelNameError,
    ModelNotIdentifiedError,
    ParameterError,
    PlanError,
    PromotionRefusedError,
    UnknownEngineError,
    UnknownModelVersionError,
    UnknownRobotError,
)

log = logging.getLogger("quadgait.app")
_RID_RE = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
_TOKEN_RE = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


@dataclass(frozen=True)
class Answer:
    """How an error class is answered.

    Attributes:
        status: the HTTP status.
        type: the body's ``type`` (a 422's goes in its detail list, ``plan_error``), or None.
        evidence: whether the body carries the error's evidence.
        root: the first part of a 422's ``loc`` when it is not the caller's (a query parameter's "query").
    """

    status: int
    type: str | None = None
    evidence: bool = True
    root: str | None = None


def _snake(cls: type) -> str:
    return re.sub(r"(?<!^)(?=[A-Z])", "_", cls.__name__).lower()  # PlanError -> plan_error


# the answer of each error class: an error is answered as the first class of its MRO listed here
# (ModelMissing as ModelNotIdentifiedError, OptionError as ParameterError, EnvelopeError as PlanError); any other: 500
HTTP: dict[type, Answer] = {
    **{c: Answer(422, _snake(c)) for c in (PlanError, ParameterError, IKError, ConvergenceError, UnknownEngineError)},
    UnknownRobotError: Answer(404),
    RobotUnavailable: Answer(503),
    WorkerLostError: Answer(503, "worker_lost"),
    MemoryLimitError: Answer(507, "memory_limit"),
    CancelledError: Answer(409, evidence=False),
    ModelNotIdentifiedError: Answer(409),
    UnknownModelVersionError: Answer(404),
    ModelNameError: Answer(404, evidence=False),
    ExportError: Answer(422, "export_error", root="query"),
    PromotionRefusedError: Answer(409),
}


def answer_of(exc: EngineError) -> Answer | None:
    """The answer of an error's class (None: a 500)."""
    return next((HTTP[c] for c in type(exc).__mro__ if c in HTTP), None)


def field_loc(field: str | None, root: str = "body") -> list:
    """``"footsteps[3].yaw"`` -> ``["body", "footsteps", 3, "yaw"]``."""
    loc: list = [root] if root else []
    for name, index in _TOKEN_RE.findall(field or ""):
        loc.append(int(index) if index else name)
    return loc


class Crash(Exception):
    """A worker failure that is not an engine error (the text is logged, never sent)."""


def error_body(exc: EngineError, request_id: str, root: str = "body") -> tuple[int, dict]:
    """(status, JSON body) of an engine error, by its class (:data:`HTTP`)."""
    ans = answer_of(exc)
    if ans is None:
        log.error("request %s: engine error %s: %s", request_id, type(exc).__name__, exc.message)
        return 500, {"detail": "internal server error", "request_id": request_id}
    # JSON-ready: numpy numbers as numbers, a non-finite one as null
    ev = orjson.loads(orjson.dumps(exc.evidence(), option=orjson.OPT_SERIALIZE_NUMPY)) if ans.evidence else {}
    ev.pop("detail", None)
    if ans.status == 422:
        loc = field_loc(exc.field, ans.root or root)
        return 422, {"detail": [{"loc": loc, "msg": exc.message, "type": ans.type}], **ev}
    typed = {"type": ans.type} if ans.type is not None else {}
    return ans.status, {"detail": exc.message, **typed, **ev}


def retry_header(body: dict) -> dict | None:
    """The Retry-After header of a retryable error body."""
    return {"Retry-After": str(body["retry_after"])} if isinstance(body.get("retry_after"), int) else None


def request_id(request) -> str:
    return getattr(request.state, "request_id", None) or uuid.uuid4().hex


def validation_detail(errors: list, root: str | None = None) -> list:
    """pydantic errors as [{"loc", "msg", "type"}]: the input is not echoed (it may be NaN or huge)."""
    out = []
    for e in errors:
        loc = [_short(p) for p in e.get("loc", ())]  # a dict key is part of loc: never echoed whole
        if root is not None:
            loc = [root, *loc]
        out.append({"loc": loc, "msg": str(e.get("msg", ""))[:500], "type": str(e.get("type", ""))})
    return out


LOC_MAX = 64  # characters of a name in an error's loc (a client may send a 100 KB option name)


def _short(part):
    if isinstance(part, str) and len(part) > LOC_MAX:
        return part[:LOC_MAX] + f"...({len(part)} characters)"
    return part


def install(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def _invalid(request: Request, exc: RequestValidationError):
        return JSONResponse({"detail": validation_detail(exc.errors())}, status_code=422)

    @app.exception_handler(EngineError)
    async def _engine(request: Request, exc: EngineError):
        status, body = error_body(exc, request_id(request))
        return JSONResponse(body, status_code=status, headers=retry_header(body))

    @app.exception_handler(Busy)
    async def _busy(request: Request, exc: Busy):
        return JSONResponse(
            {"detail": str(exc), "retry_after": exc.retry_after},
            status_code=503,
            headers={"Retry-After": str(exc.retry_after)},
        )

    @app.exception_handler(Crash)
    async def _crash(request: Request, exc: Crash):
        rid = request_id(request)
        log.error("request %s: worker failure:\n%s", rid, exc)
        return JSONResponse({"detail": "internal server error", "request_id": rid}, status_code=500)


MAX_DEPTH = 32  # [levels] of JSON nesting in a request; the deepest body the API defines has 5
MAX_INT_DIGITS = 30  # digits of a JSON integer (every integer the API takes is far shorter)


class BodyError(ValueError):
    """A request body (or WebSocket message) that is not acceptable JSON; ``detail`` names where."""

    def __init__(self, detail: list) -> None:
        super().__init__(detail[0]["msg"])
        self.detail = detail


class _LongInt:
    def __init__(self, digits: int) -> None:
        self.digits = digits


_STRING_RE = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKET_RE = re.compile(r"[\[\]{}]")


def _depth(text: str) -> int:
    """[levels] of nesting of a valid JSON text (its brackets outside strings)."""
    depth = deepest = 0
    for b in _BRACKET_RE.findall(_STRING_RE.sub("", text)):
        if b in "[{":
            depth += 1
            deepest = max(deepest, depth)
        else:
            depth -= 1
    return deepest


def loads_body(raw: bytes | str, root: str = "body") -> Any:
    """The JSON value of a request body, or BodyError naming the field at fault.

    json.loads alone answers invalid UTF-8, an integer of thousands of digits or a deeply nested
    value with an exception that names no field (or a RecursionError): here invalid UTF-8 inside
    a string and a too long integer are found in the parsed value and named by their field, and
    nesting deeper than MAX_DEPTH is refused naming the path down to it.
    """
    bad_utf8 = False
    if isinstance(raw, (bytes, bytearray, memoryview)):
        try:
            text = bytes(raw).decode("utf-8")
        except UnicodeDecodeError as exc:
            bad_utf8 = True  # kept as lone surrogates, to find the string that holds them
            text = bytes(raw).decode("utf-8", "surrogateescape")
            where = exc.start
    else:
        text = raw
    long_ints = []

    def _int(digits: str):
        n = len(digits.lstrip("-"))
        if n <= MAX_INT_DIGITS:
            return int(digits)
        long_ints.append(n)
        return _LongInt(n)

    try:
        value = json.loads(text, parse_int=_int)
    except RecursionError:
        raise BodyError(
            [{"loc": [root], "msg": f"the JSON is nested more than {MAX_DEPTH} levels deep", "type": "json_too_deep"}]
        ) from None
    except json.JSONDecodeError as exc:
        if bad_utf8:
            raise BodyError(
                [{"loc": [root, where], "msg": f"invalid UTF-8 at byte {where}", "type": "utf8_invalid"}]
            ) from None
        raise BodyError(
            [
                {
                    "loc": [root, exc.pos],
                    "msg": f"invalid JSON: {exc.msg} (line {exc.lineno}, column {exc.colno})",
                    "type": "json_invalid",
                }
            ]
        ) from None
    # the walk over every value that names the field at fault, only when there is one: it costs
    # twice the parse on a large body (a pattern of 2601 samples for POST /viewer/show)
    if bad_utf8 or long_ints or _depth(text) > MAX_DEPTH:
        _check_value(value, [root], bad_utf8)
    return value


def _check_value(value, root: list, bad_utf8: bool) -> None:
    stack = [(value, root)]
    while stack:
        v, loc = stack.pop()
        # a container's loc has one entry per level down to it (the root's is [root]); scalars are no level
        if isinstance(v, (dict, list)) and len(loc) > MAX_DEPTH:
            shown = loc[:6] + ["..."]
            raise BodyError(
                [
                    {
                        "loc": shown,
                        "msg": f"the JSON is nested more than {MAX_DEPTH} levels deep",
                        "type": "json_too_deep",
                    }
                ]
            )
        if isinstance(v, _LongInt):
            raise BodyError(
                [
                    {
                        "loc": loc,
                        "msg": f"an integer of {v.digits} digits: at most {MAX_INT_DIGITS}",
                        "type": "int_too_long",
                    }
                ]
            )
        if isinstance(v, str):
            if bad_utf8 and _surrogate(v):
                raise BodyError([{"loc": loc, "msg": "invalid UTF-8 in this string", "type": "utf8_invalid"}])
        elif isinstance(v, dict):
            for k, item in v.items():
                if bad_utf8 and _surrogate(k):
                    shown = k.encode("utf-8", "replace").decode("utf-8")[:64]
                    raise BodyError(
                        [{"loc": [*loc, shown], "msg": "invalid UTF-8 in this name", "type": "utf8_invalid"}]
                    )
                stack.append((item, [*loc, k[:64]]))
        elif isinstance(v, list):
            stack.extend((item, [*loc, i]) for i, item in enumerate(v))


def _surrogate(s: str) -> bool:
    try:
        s.encode("utf-8")
        return False
    except UnicodeEncodeError:
        return True


PARSED_BODY = "quadgait.json_body"  # the request state's key of the body RequestContext parsed
_UNSET = object()


class _ParsedBodyRequest(Request):
    async def json(self) -> Any:
        parsed = self.scope.get("state", {}).get(PARSED_BODY, _UNSET)
        return parsed if parsed is not _UNSET else await super().json()


class ParsedBodyRoute(APIRoute):
    """A route whose JSON body is the value RequestContext parsed and checked (loads_body), not parsed again.

    FastAPI's body reading asks ``request.json()``; the route hands it a request whose ``json()``
    answers the middleware's value (the route class of FastAPI's "custom Request" recipe).
    """

    def get_route_handler(self):
        handler = super().get_route_handler()

        async def parsed_body_handler(request: Request):
            return await handler(_ParsedBodyRequest(request.scope, request.receive))

        return parsed_body_handler


class BodyTooLarge(HTTPException):
    def __init__(self, limit: int) -> None:
        super().__init__(413, f"the request body is larger than {limit} bytes")


class RequestContext:
    """Pure ASGI middleware: request id (header X-Request-ID), body size bound, last-resort 500.

    The 500 answer carries the request id and never a traceback; the traceback goes to the log.
    """

    def __init__(self, app, max_body_bytes: int) -> None:
        self.app = app
        self.max_body = max_body_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] not in ("http", "websocket"):
            return await self.app(scope, receive, send)
        rid = None
        for k, v in scope.get("headers", ()):
            if k == b"x-request-id":
                text = v.decode("latin-1")
                rid = text if _RID_RE.match(text) else None
        rid = rid or uuid.uuid4().hex
        scope.setdefault("state", {})["request_id"] = rid
        if scope["type"] == "websocket":
            return await self.app(scope, receive, send)

        limit = self.max_body
        for k, v in scope.get("headers", ()):
            if k == b"content-length":
                try:
                    too_big = int(v) > limit
                except ValueError:
                    too_big = False
                if too_big:
                    return await _send_json(
                        send, 413, {"detail": f"the request body is larger than {limit} bytes"}, rid
                    )
        seen = 0
        started = False

        async def limited_receive():
            nonlocal seen
            msg = await receive()
            if msg["type"] == "http.request":
                seen += len(msg.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit)
            return msg

        body_read = _is_json(scope)
        if body_read:
            # the whole body first (bounded): refused here, naming the field, when json.loads
            # would fail without naming one; then handed to the app as it came
            chunks, more = [], True
            while more:
                try:
                    msg = await limited_receive()
                except BodyTooLarge as exc:
                    return await _send_json(send, 413, {"detail": exc.detail}, rid)
                if msg["type"] != "http.request":
                    return
                chunks.append(msg.get("body", b""))
                more = msg.get("more_body", False)
            body = b"".join(chunks)
            if body:
                try:
                    scope["state"][PARSED_BODY] = loads_body(body)  # the routes take it (ParsedBodyRoute)
                except BodyError as exc:
                    return await _send_json(send, 422, {"detail": exc.detail}, rid)
            replayed = False

            async def replay_receive():  # the body once, then the client's next message (its disconnect)
                nonlocal replayed
                if not replayed:
                    replayed = True
                    return {"type": "http.request", "body": body, "more_body": False}
                return await receive()

        async def tagged_send(msg):
            nonlocal started
            if msg["type"] == "http.response.start":
                started = True
                msg = dict(msg)
                msg["headers"] = list(msg.get("headers", [])) + [(b"x-request-id", rid.encode())]
            await send(msg)

        try:
            await self.app(scope, replay_receive if body_read else limited_receive, tagged_send)
        except Exception:
            log.exception("request %s failed", rid)
            if not started:
                await _send_json(send, 500, {"detail": "internal server error", "request_id": rid}, rid)


def _is_json(scope) -> bool:
    if scope.get("method") not in ("POST", "PUT", "PATCH"):
        return False
    for k, v in scope.get("headers", ()):
        if k == b"content-type":
            mt = v.split(b";")[0].strip().lower()
            return mt == b"application/json" or mt.endswith(b"+json")
    return False


async def _send_json(send, status: int, body: dict, rid: str) -> None:
    data = orjson.dumps(body)
    await send(
        {
            "type": "http.response.start",
            "status": status,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(data)).encode()),
                (b"x-request-id", rid.encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": data})
