"""GET /models (the model store's versions), POST /models/{robot}/promote and /rollback (admin token).

The robot here is the model's robot name (``robot`` of a version: its parameters' name).
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Query, Request

from app.errors import ParsedBodyRoute
from app.api.deps import state
from app.auth import admin
from app.schemas import ERROR_RESPONSES, ModelList, ModelVersionOut, PromoteRequest, RollbackResult
from engine.models.store import ModelStore, ModelVersion

router = APIRouter(tags=["models"], route_class=ParsedBodyRoute)  # the JSON body parsed once (app.errors)
ADMIN_ERRORS = ERROR_RESPONSES(401, 403)


def _listing(store: ModelStore, robot: str | None) -> dict:
    out = []
    for v in store.versions(robot):
        act = store.active(v.robot, v.sampling_period, v.com_height, v.model_class)
        out.append({**v.to_json(), "active": act is not None and act.info.version == v.version})
    return {"models": out, "history": {r: store.history(r) for r in sorted({v["robot"] for v in out})}}


async def _store_call(fn, *args, **kw):
    """A store operation off the event loop; its errors are answered by class (app.errors.HTTP): an
    unknown version and a robot name that names no model folder 404, a refused promotion 409."""
    return await asyncio.to_thread(fn, *args, **kw)


def _out(v: ModelVersion | None) -> dict | None:
    return v.to_json() if v is not None else None


@router.get(
    "/models",
    response_model=ModelList,
    responses=ERROR_RESPONSES(404, 422),
    summary="The model store's versions (with which is active) and promotions",
)
async def get_models(request: Request, robot: str | None = Query(None, max_length=64, description="only this robot's")):
    return await _store_call(_listing, state(request).models, robot)


@router.post(
    "/models/{robot}/promote",
    response_model=ModelVersionOut,
    dependencies=[admin("model promotion")],
    responses={**ADMIN_ERRORS, **ERROR_RESPONSES(400, 404, 409, 413, 422)},
    summary="Make a version the active model of its key (only if its held-out fit beats the active one's, unless forced)",
)
async def promote(request: Request, robot: str, body: PromoteRequest):
    st = state(request)
    return _out(await _store_call(st.models.promote, robot, body.version, force=body.force))


@router.post(
    "/models/{robot}/rollback",
    response_model=RollbackResult,
    dependencies=[admin("model rollback")],
    responses={**ADMIN_ERRORS, **ERROR_RESPONSES(404, 409)},
    summary="Undo the robot's last promotion",
)
async def rollback(request: Request, robot: str):
    st = state(request)
    return {"active": _out(await _store_call(st.models.rollback, robot))}
