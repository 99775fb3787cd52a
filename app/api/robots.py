"""GET /robots, /robots/{name}, /robots/{name}/urdf and the meshes it refers to."""

from __future__ import annotations

import asyncio
import dataclasses
from pathlib import Path

from fastapi import APIRouter, HTTPException, Request
from fastapi.responses import FileResponse, Response

from app.api.deps import state
from app.jobs import FINISHED
from app.models import model_status
from app.robots import mesh_file, rewrite_urdf
from app.schemas import ERROR_RESPONSES, RobotListed, RobotOut
from app.service import robot_of

router = APIRouter(tags=["robots"])
PREFIX = "/api/v1"


@router.get(
    "/robots",
    response_model=list[RobotListed],
    response_model_exclude_unset=True,  # "reason" only for an unavailable robot, as before the model
    summary="The robots the service knows; those whose files are missing or broken with the reason",
)
async def get_robots(request: Request):
    st = state(request)
    return await asyncio.to_thread(_listing, st.catalog)  # reads the robot files not yet loaded


def _listing(catalog) -> list[dict]:
    out = []
    for n in catalog.names():
        why = catalog.reason(n)
        out.append(
            {
                "name": n,
                "source": catalog.source(n),
                "url": f"{PREFIX}/robots/{n}",
                "available": why is None,
                **({"reason": why} if why else {}),
            }
        )
    return out


@router.get(
    "/robots/{name}",
    response_model=RobotOut,
    response_model_exclude_unset=True,  # the model status's "n2" / "error" only when they apply
    responses=ERROR_RESPONSES(404, 422, 503),
    summary="A robot: mass, CoM height, sole, joints, quadratic model status",
)
async def get_robot(request: Request, name: str):
    st = state(request)
    robot = await robot_of(st.catalog, name)
    p = robot.params
    lim = p.limits
    return {
        "name": name,
        "source": st.catalog.source(name),
        "mass": robot.mass,
        "com_height": p.com_height,
        "foot_spacing": p.foot_spacing,
        "step_height": p.step_height,
        "sole": {
            "length": p.sole.length,
            "width": p.sole.width,
            "center_x": p.sole.center_x,
            "center_y": p.sole.center_y,
        },
        "step_limits": dataclasses.asdict(lim),
        "envelope": p.envelope.bounds(),
        "engine_envelopes": {e.engine: e.stated() for e in p.envelope.engines},
        "max_samples": p.max_samples,
        "joint_names": list(robot.joint_names),
        "quadratic_model": await _model_status(st, robot),
        "urdf": f"{PREFIX}/robots/{name}/urdf" if robot.urdf_path else None,
    }


async def _model_status(st, robot) -> dict:
    """model_status (off the event loop: it may read model files), with the running identification's job."""
    status = await asyncio.to_thread(model_status, robot, st.models)
    job = st.jobs.identification(robot.params.name)
    status["identification_job"] = job.id if job is not None and job.state not in FINISHED else None
    return status


@router.get(
    "/robots/{name}/urdf",
    response_class=Response,
    responses={
        200: {"content": {"application/xml": {"schema": {"type": "string"}}}, "description": "the URDF (XML)"},
        **ERROR_RESPONSES(404, 422, 503),
    },
    summary="The robot's URDF, package:// URIs rewritten to this service's mesh URLs",
)
async def get_urdf(request: Request, name: str):
    st = state(request)
    robot = await robot_of(st.catalog, name)
    if not robot.urdf_path:
        raise HTTPException(404, f"robot {name!r} has no URDF in this build")
    text = await asyncio.to_thread(Path(robot.urdf_path).read_text)
    return Response(rewrite_urdf(text, name, PREFIX), media_type="application/xml")


@router.get(
    "/robots/{name}/meshes/{path:path}",
    response_class=FileResponse,
    responses={
        200: {
            "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
            "description": "the mesh file (its own media type: model/stl, model/vnd.collada+xml, image/png, ...)",
        },
        **ERROR_RESPONSES(404, 422, 503),
    },
    summary="A mesh file that the robot's URDF references (none other)",
)
async def get_mesh(request: Request, name: str, path: str):
    st = state(request)
    robot = await robot_of(st.catalog, name)
    f = mesh_file(robot, path)
    if f is None:
        raise HTTPException(404, f"no mesh {path!r} for robot {name!r}")
    return FileResponse(f)
