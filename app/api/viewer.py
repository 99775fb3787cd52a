"""The 3-D viewer from the API: GET /viewer (is it on, where), POST /viewer/show (a pattern or a job's),
and the page's embedded view of a session (GET /viewer/sessions/{key}, WebSocket
/viewer/sessions/{key}/ws).

The session websocket is how the page and its 3-D view share one time: the page sends
``{"play": bool}``, ``{"seek": t}``, ``{"speed": x}``, ``{"follow": bool}``, ``{"labels": bool}`` (the markers'
names), ``{"planned": bool}`` / ``{"simulated": bool}`` (which robots are drawn), ``{"fault": {"footstep": i,
"message": ..., "x": .., "y": ..}}`` or ``{"fault": null}``; the service sends the view's state (``type:
"state"``: t [s], playing, the job shown, ...) whenever it changes (at most every ``STATE_SECONDS``),
and every footstep dragged in the 3-D view (``type: "drag"``: index, x, y [m], yaw [rad]).
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any

import orjson
from fastapi import APIRouter, Body, HTTPException, Request, WebSocket, WebSocketDisconnect

from app.errors import ParsedBodyRoute
from app.api.deps import state
from app.schemas import ERROR_RESPONSES, ViewerSession, ViewerShown, ViewerStatus

router = APIRouter(tags=["viewer"], route_class=ParsedBodyRoute)  # the JSON body parsed once (app.errors)
STATE_SECONDS = 0.04  # the page's view state sent at most this often [s] (25 Hz: the plots' time cursor)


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
        return {"enabled": False, "port": None, "host": None, "samples": 0}
    return {
        "enabled": True,
        "port": scene.port,
        "host": state(request).settings.viewer_host,
        "samples": scene.n_samples,
    }


@router.post(
    "/viewer/show",
    response_model=ViewerShown,
    response_model_exclude_unset=True,  # "clients" for the shared view, "connected" for a page's own
    responses=ERROR_RESPONSES(400, 404, 409, 413, 422, 503),
    summary="Show a pattern in the 3-D viewer (viser, on viewer_port)",
)
async def post_viewer_show(
    request: Request,
    body: dict[str, Any] = Body(
        ...,
        description='a pattern, as POST /walks returns it, or {"job": id} of a finished job; {"job": id, "session":'
        ' key} draws it in that page\'s own view only, and with "wait": seconds answers once that browser confirmed'
        ' it holds the new scene ("received"), waiting at most that long',
    ),
):
    scene = _scene(request)
    st = state(request)
    view = body.get("session") if set(body) in ({"job", "session"}, {"job", "session", "wait"}) else None
    wait = 0.0
    if view is not None:
        from app.viewer.server import SESSION_KEY, SYNC_SECONDS

        if not isinstance(view, str) or not SESSION_KEY.fullmatch(view):
            raise _invalid("session", "a session key is 8 to 64 letters, digits, '-' or '_'")
        wait = body.get("wait", 0.0)
        if isinstance(wait, bool) or not isinstance(wait, (int, float)) or not 0 <= wait <= SYNC_SECONDS:
            raise _invalid("wait", f"wait is a number of seconds from 0 to {SYNC_SECONDS:g}")
        body = {"job": body["job"]}
    loaded = None
    if set(body) == {"job"}:
        job = st.jobs.get(str(body["job"]))
        if job is None:
            raise HTTPException(404, f"no job {str(body['job'])[:64]!r} (unknown, or its result expired)")
        if job.state != "done":
            raise HTTPException(409, f"the job is {job.state}; only a finished job's pattern can be shown")
        t0 = time.perf_counter()
        pattern = await asyncio.to_thread(orjson.loads, job.result)
        loaded = time.perf_counter() - t0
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
        if view is not None:
            summary = await asyncio.to_thread(
                scene.show_session, view, pattern, robot, str(body["job"]), wait=float(wait)
            )
            if loaded is not None:
                summary["timing"] = {"load_wall": loaded, **summary["timing"]}
        else:
            summary = await asyncio.to_thread(scene.show, pattern, robot)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise HTTPException(422, [{"loc": ["body"], "msg": f"not a pattern: {exc}", "type": "value_error"}]) from exc
    return {**summary, "url": scene.url, "port": scene.port}


@router.get(
    "/viewer/sessions/{key}",
    response_model=ViewerSession,
    responses=ERROR_RESPONSES(404, 409),
    summary="What a page's embedded 3-D view shows: the job, the time, the playback",
)
async def get_viewer_session(request: Request, key: str):
    session = _scene(request).session(key)
    if session is None:
        raise HTTPException(404, f"no 3-D view connected for session {key[:64]!r}")
    return session.state()


def _apply(session, msg: dict) -> None:
    """One command of the page to its view (unknown keys are ignored: a newer page, an older service)."""
    if "speed" in msg and isinstance(msg["speed"], (int, float)) and 0.05 <= msg["speed"] <= 10:
        session.speed = float(msg["speed"])
    if "seek" in msg and isinstance(msg["seek"], (int, float)) and math.isfinite(msg["seek"]):
        session.seek(float(msg["seek"]))
    if "play" in msg and isinstance(msg["play"], bool):
        session.playing = msg["play"]
    if "follow" in msg and isinstance(msg["follow"], bool):
        session.follow = msg["follow"]
        session.gui.follow.value = msg["follow"]
    if "labels" in msg and isinstance(msg["labels"], bool):
        session.set_labels_visible(msg["labels"])
    for key, root in (("planned", "/robot"), ("simulated", "/sim_robot")):
        if key in msg and isinstance(msg[key], bool):
            session.set_robot_visible(root, msg[key])
    if "fault" in msg:
        f = msg["fault"]
        if isinstance(f, dict):
            i = f.get("footstep")
            where = (
                {"x": f["x"], "y": f["y"]}
                if isinstance(f.get("x"), (int, float)) and isinstance(f.get("y"), (int, float))
                else None
            )
            session.mark_fault(i if isinstance(i, int) else None, str(f.get("message", ""))[:200], where)
        else:
            session.clear_fault()


@router.websocket("/viewer/sessions/{key}/ws")
async def viewer_session_ws(ws: WebSocket, key: str):
    await ws.accept()
    scene = getattr(ws.app.state, "viewer", None)
    if scene is None:
        await ws.close(1008, "the viewer is off")
        return

    async def commands() -> None:  # the page's commands, applied as they come
        while True:
            raw = await ws.receive_text()
            session = scene.session(key)
            try:
                msg = orjson.loads(raw)
            except orjson.JSONDecodeError:
                continue
            if session is not None and isinstance(msg, dict):
                await asyncio.to_thread(_apply, session, msg)

    reader = asyncio.create_task(commands())
    last: dict | None = None
    try:
        while not reader.done():
            session = scene.session(key)
            if session is None:
                now = {"type": "state", "connected": False}
            else:
                now = {"type": "state", "connected": True, **session.state()}
                while session.events:
                    await ws.send_text(orjson.dumps(session.events.popleft()).decode())
            if now != last:
                await ws.send_text(orjson.dumps(now).decode())
                last = now
            await asyncio.wait({reader}, timeout=STATE_SECONDS)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        reader.cancel()
        await asyncio.gather(reader, return_exceptions=True)
