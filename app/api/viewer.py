"""POST /viewer/show: put a pattern (the JSON of POST /walks) in the 3-D viewer."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Body, HTTPException, Request

from app.api.deps import state

router = APIRouter(tags=["viewer"])


@router.post("/viewer/show", summary="Show a pattern in the 3-D viewer (viser, on viewer_port)")
async def post_viewer_show(request: Request, pattern: dict[str, Any] = Body(..., description="a pattern, as POST /walks returns it")):
    scene = getattr(request.app.state, "viewer", None)
    if scene is None:
        raise HTTPException(409, "the viewer is off (settings.viewer_enabled / QUADGAIT_VIEWER_ENABLED)")
    for key in ("t", "com", "zmp", "zmp_reference"):
        if not isinstance(pattern.get(key), list) or not pattern[key]:
            raise HTTPException(422, [{"loc": ["body", key], "msg": f"a pattern needs a non-empty {key!r} list", "type": "value_error"}])
    st = state(request)
    robot = await asyncio.to_thread(st.catalog.get, pattern.get("robot", "talos"))
    try:
        summary = await asyncio.to_thread(scene.show, pattern, robot)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        raise HTTPException(422, [{"loc": ["body"], "msg": f"not a pattern: {exc}", "type": "value_error"}]) from exc
    return {**summary, "url": scene.url}
