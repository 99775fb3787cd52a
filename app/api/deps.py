"""What every router reaches through the app state."""

from __future__ import annotations

from fastapi import Request
from fastapi.responses import JSONResponse

from app.errors import Crash


class AppState:
    """Set up by the lifespan (app.main): settings, catalog, pool, jobs, streams, the model store."""

    def __init__(self, settings, catalog, pool, jobs, stream_executor, models) -> None:
        self.settings = settings
        self.catalog = catalog
        self.pool = pool
        self.jobs = jobs
        self.stream_executor = stream_executor
        self.models = models
        self.streams = 0
        self.started = 0.0


def state(request: Request) -> AppState:
    return request.app.state.quadgait


def outcome(result: tuple) -> bytes:
    """The pattern bytes of a worker's answer, or the exception it stands for (the worker's EngineError itself)."""
    kind = result[0]
    if kind == "ok":
        return result[1]
    if kind == "error":
        raise result[1]
    raise Crash(result[1])


class JSONBytes(JSONResponse):
    """JSON already serialised (orjson bytes from a worker), sent as is.

    A JSONResponse so that the OpenAPI document declares the route's body by its ``responses``
    model (a plain Response would be declared as a string).
    """

    def render(self, content) -> bytes:
        return content
