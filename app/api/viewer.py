"""The 3-D viewer from the API: GET /viewer (is it on, where), POST /viewer/show (a pattern or a job's)."""

from __future__ import annotations

import asyncio
from typing import Any

import orjson
from fastapi import APIRouter, Body, HTTPException, Request

from app.errors import ParsedBodyRoute
from app.api.deps import state
from app.schemas import ERROR_RESPONSES, ViewerShown, ViewerStatus

router = APIRouter(tags=["viewer"], route_class=ParsedBodyRoute)  # the JSON body parsed once (app.errors)


def _scene(request: Request):
    scene = getattr(request.app.state, "viewer", None)
    if scene is None:
        raise HTTPException(409, "the viewer is off (settings.viewer_enabled / QUADGAIT_VIEWER_ENABLED)")
    return scene


def _invalid(key: str, msg: str) -> HTTPException:
    return HTTPException(422, [{"loc": ["body", key], "msg": msg, "type": "value_error"}])


@router.get(
    "/viewer",
    response_model=ViewerStatus,
    summary="Whether the 3-D viewer runs, and on which port (the page embeds it)",
)
async def get_viewer(request: Request):
    scene = getattr(request.app.state, "viewer", None)
    if scene is None:
        return {"enabled": False, "port": None, "samples": 0}
    return {"enabled": True, "port": scene.port, "samples": scene.n_samples}


@router.post(
    "/viewer/show",
    response_model=ViewerShown,
    responses=ERROR_RESPONSES(400, 404, 409, 413, 422, 503),
    summary="Show a pattern in the 3-D viewer (viser, on viewer_port)",
)
async def post_viewer_show(
    request: Request,
    body: dict[str, Any] = Body(
        ..., description='a pattern, as POST /walks returns it, or {"job": id} of a finished job'
    ),
):
    scene = _scene(request)
    st = state(request)
    if set(body) == {"job"}:
        job = st.jobs.get(str(body["job"]))
        if job is None:
            raise HTTPException(404, f"no job {str(body['job'])[:64]!r} (unknown, or its result expired)")
        if job.state != "done":
            raise HTTPException(409, f"the job is {job.state}; only a finished job's pattern can be shown")
        pattern = await asyncio.to_thread(orjson.loads, job.result)
    else:
        pattern = body
    for key in ("t", "com", "zmp", "zmp_reference"):
        if not isinstance(pattern.get(key), list) or not pattern[key]:
            raise _invalid(key, f"a pattern needs a non-empty {key!r} list")
    sim = pattern.get("simulation")
    if sim is not None and not isinstance(sim, dict):
        raise _invalid("simulation", "simulation must be an object")
    robot = await asyncio.to_thread(st.catalog.get, pattern.get("robot", "talos"))
    try:
        summary = await asyncio.to_thread(scene.show, pattern, robot)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise HTTPException(422, [{"loc": ["body"], "msg": f"not a pattern: {exc}", "type": "value_error"}]) from exc
    return {**summary, "url": scene.url, "port": scene.port}
