"""POST /walks (a pattern) and POST /footsteps (the plan of a walk command)."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Body, Request, Response

from app.errors import ParsedBodyRoute
from app.api.deps import JSONBytes, outcome, state
from app.schemas import ERROR_RESPONSES, PLAN_EXAMPLES, WALK_EXAMPLES, PatternOut, PlanOut, PlanRequest, WalkRequest
from app.service import build_plan, prepare, robot_of
from app.worker import dumps
from engine.planning.timeline import build_timeline

router = APIRouter(tags=["walks"], route_class=ParsedBodyRoute)  # the JSON body parsed once (app.errors)

PATTERN_EXAMPLE = {
    "robot": "talos",
    "engine": "cart_table",
    "sampling_period": 0.005,
    "t": [0.0, 0.005],
    "com": [[0.0, 0.0, 0.8767], [0.0, 0.0, 0.8767]],
    "zmp_reference": [[0.0, 0.0], [0.0, 0.0]],
    "zmp": [[0.0, 0.0], [0.0, 0.0]],
    "footsteps": [{"side": "right", "x": 0.0, "y": -0.085, "yaw": 0.0, "lift_off": 0.0, "touch_down": 0.0}],
    "support_polygons": [{"t_start": 0.0, "t_end": 1.6, "vertices": [[0.1, -0.15], [0.1, 0.15], [-0.1, 0.15]]}],
    "metrics": {"zmp_error_max": 0.0042, "support_margin_min": 0.068, "compute_seconds": 0.008},
    "model": None,
}
BODY_ERRORS = (400, 404, 413, 422, 500, 503)
PATTERN_DOC = {
    200: {
        "model": PatternOut,
        "description": "the walking pattern (engine.pattern.Pattern.to_json)",
        "content": {"application/json": {"example": PATTERN_EXAMPLE}},
    },
    **ERROR_RESPONSES(*BODY_ERRORS, 409, 507),
}


@router.post("/walks", response_class=JSONBytes, responses=PATTERN_DOC, summary="Compute a walking pattern")
async def post_walk(request: Request, body: Annotated[WalkRequest, Body(openapi_examples=WALK_EXAMPLES)]):
    st = state(request)
    prep = await prepare(body, st.catalog, st.settings, st.models, build=False)  # the worker builds the plan
    st.pool.reserve()
    try:
        fut = st.pool.submit(*prep.worker_args(st.settings))
    except BaseException:
        st.pool.release()
        raise
    result = await until_disconnect(request, fut, st.pool)
    if result is None:  # nobody is listening any more
        return Response(status_code=499)
    return JSONBytes(outcome(result))


async def until_disconnect(request: Request, fut, pool):
    """The worker answer of ``fut``, or None once the client has gone (its task is cancelled:
    a client that gives up frees its worker instead of holding the pool)."""
    answer = asyncio.wrap_future(fut)
    gone = asyncio.ensure_future(_disconnected(request))
    try:
        await asyncio.wait([answer, gone], return_when=asyncio.FIRST_COMPLETED)
    finally:
        gone.cancel()
    if answer.done():
        return answer.result()
    pool.cancel(fut.token)
    return None


async def _disconnected(request: Request) -> None:
    # the body has been read: what the server receives next is the client's disconnect
    while (await request.receive())["type"] != "http.disconnect":
        pass


def plan_json(plan, params) -> dict:
    tl = build_timeline(plan, params)
    d = plan.to_dict()
    d["footsteps"] = [
        {**f.to_dict(), "lift_off": ft.lift_off, "touch_down": ft.touch_down}
        for f, ft in zip(plan.footsteps, tl.footstep_timing)
    ]
    d["n_samples"] = plan.n_samples()
    d["duration"] = plan.duration()
    d["support_polygons"] = [p.to_dict() for p in tl.polygons]
    return d


@router.post(
    "/footsteps",
    response_class=JSONBytes,
    responses={200: {"model": PlanOut, "description": "the timed plan"}, **ERROR_RESPONSES(*BODY_ERRORS)},
    summary="The footstep plan of a walk command (or check explicit footsteps)",
)
async def post_footsteps(request: Request, body: Annotated[PlanRequest, Body(openapi_examples=PLAN_EXAMPLES)]):
    st = state(request)
    robot = await robot_of(st.catalog, body.robot)
    plan = build_plan(body, robot.params, st.settings)
    return JSONBytes(dumps(plan_json(plan, robot.params)))
