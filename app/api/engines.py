"""GET /engines: the engines, their options with their defaults and bounds."""

from __future__ import annotations

from fastapi import APIRouter, Request

from app.api.deps import state
from app.schemas import EngineInfo
from app.service import default_engine, service_limits
from engine.engines import ENGINES
from engine.engines.options import option_bounds, options_schema

router = APIRouter(tags=["engines"])


def _bounds(name: str, options_type: type, settings) -> dict:
    """Each option's declared bounds, with the service's own limit on it (``service_maximum``, ``setting``)."""
    limits = service_limits(name, settings)
    out = {}
    for opt, b in option_bounds(options_type).items():
        out[opt] = b.to_json()
        if opt in limits:
            out[opt].update(setting=limits[opt][0], service_maximum=limits[opt][1])
    return out


@router.get(
    "/engines", response_model=list[EngineInfo], summary="The engines and their options (with defaults and bounds)"
)
async def get_engines(request: Request):
    default = default_engine()
    settings = state(request).settings
    return [
        EngineInfo(
            name=name,
            online=e.online,
            default=name == default,
            description=e.description,
            options=options_schema(e.options_type),
            bounds=_bounds(name, e.options_type, settings),
        )
        for name, e in ENGINES.items()
    ]
