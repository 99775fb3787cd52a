"""Generate in the viewer: a walk command computed the way ``POST /jobs`` computes it.

The viewer's Generate button builds a :class:`~app.schemas.WalkRequest` from its fields, prepares it
with the service's own checks (``app.service.prepare``: robot catalog, engine options, limits) and runs
it as a job of the service's worker pool, so that the engine never runs on a viser thread, the pool's
queue bound holds for the viewer too, iterative engines report progress through the job store, and
the pattern is also at ``GET /api/v1/jobs/{id}/result``. Every failure becomes a :class:`GenerateError`
whose text the GUI shows.
"""

from __future__ import annotations

import asyncio
import concurrent.futures as cf
import logging
from typing import Any, Callable

import orjson
from pydantic import ValidationError

from app.api.deps import AppState, outcome
from app.errors import Crash, error_body, validation_detail
from app.pool import Busy
from app.schemas import WalkRequest
from app.service import default_engine, prepare
from engine.engines import ENGINES
from engine.errors import EngineError

log = logging.getLogger("quadgait.viewer")
POLL_SECONDS = 0.1  # progress bar refresh while a job runs [s]


class GenerateError(Exception):
    """A Generate that failed, with the text to show (what and where, as the API's 4xx bodies say)."""


def describe(status: int, body: dict) -> str:
    """One line per problem of an API error body: ``walk.steps: must be at most 200``."""
    detail = body.get("detail")
    if isinstance(detail, list):
        lines = [f"{'.'.join(str(x) for x in d.get('loc', [])[1:]) or 'request'}: {d.get('msg', '')}" for d in detail]
    else:
        lines = [str(detail)]
    if body.get("known"):
        lines.append("known: " + ", ".join(map(str, body["known"])))
    return f"({status}) " + "\n".join(lines)


class ViewerWalks:
    """The service's robots, engines and job path, as the viewer's GUI sees them."""

    def __init__(self, state: AppState) -> None:
        self.state = state

    def robot_names(self) -> list[str]:
        return self.state.catalog.names()

    def engine_names(self) -> list[str]:
        return list(ENGINES)  # read each time: engines register at import, others may be added

    def default_engine(self) -> str:
        return default_engine()

    def robot(self, name: str):
        return self.state.catalog.get(name)

    def generate(self, body: dict, on_progress: Callable[[float, str], None] | None = None) -> tuple[dict, Any, str]:
        """(pattern JSON, loaded robot, job id) of a walk request body; GenerateError when it fails.

        Runs in the caller's thread (the GUI's generate thread), waiting on the worker pool.
        """
        st = self.state
        try:
            req = WalkRequest.model_validate(body)
        except ValidationError as exc:
            raise GenerateError(describe(422, {"detail": validation_detail(exc.errors(), "body")})) from None
        try:
            prep = asyncio.run(prepare(req, st.catalog, st.settings, st.models))
        except EngineError as exc:
            raise GenerateError(describe(*error_body(exc, "viewer"))) from None
        try:
            st.pool.reserve()
        except Busy as exc:
            raise GenerateError(f"(503) {exc}") from None
        job = st.jobs.create()
        try:
            fut = st.pool.submit(*prep.worker_args(st.settings, job.seq))
        except BaseException:
            st.pool.release()
            st.jobs.remove(job.id)
            raise
        job.future = fut
        while True:
            try:
                result = fut.result(timeout=POLL_SECONDS)
                break
            except cf.TimeoutError:
                if on_progress is not None:
                    on_progress(job.progress, job.messages[-1] if job.messages else "")
        try:
            data = outcome(result)
        except EngineError as exc:
            status, err = error_body(exc, job.id)
            st.jobs.finish(job, "failed", error=(status, err))
            raise GenerateError(describe(status, err)) from None
        except Crash as exc:
            log.error("viewer job %s: worker failure:\n%s", job.id, exc)
            st.jobs.finish(job, "failed", error=(500, {"detail": "internal server error", "request_id": job.id}))
            raise GenerateError(f"(500) internal server error (logged as job {job.id})") from None
        st.jobs.finish(job, "done", result=data)
        if on_progress is not None:
            on_progress(1.0, "done")
        return orjson.loads(data), prep.robot, job.id
