"""GET /engines: the engines, their options and defaults."""

from __future__ import annotations

from fastapi import APIRouter

from app.schemas import EngineInfo
from app.service import default_engine
from engine.engines import ENGINES
from engine.engines.base import options_schema

router = APIRouter(tags=["engines"])


def _doc(obj) -> str:
    return ((obj.__doc__ or "").strip().splitlines() or [""])[0]


@router.get("/engines", response_model=list[EngineInfo], summary="The engines and their options (with defaults)")
async def get_engines():
    default = default_engine()
    return [
        EngineInfo(
            name=name,
            online=callable(getattr(e, "stepper", None)),
            default=name == default,
            description=_doc(type(e)),
            options=options_schema(e.options_type),
        )
        for name, e in ENGINES.items()
    ]
