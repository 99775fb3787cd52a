"""GET /health: answered on the event loop, never behind the worker pool."""

from __future__ import annotations

import time

from fastapi import APIRouter, Request

from app.api.deps import state
from app.schemas import Health

router = APIRouter(tags=["health"])


@router.get("/health", response_model=Health, summary="Liveness and load")
async def health(request: Request):
    st = state(request)
    from app import __version__

    status, ready = st.pool.health()
    return Health(
        status=status,
        version=__version__,
        pool=st.pool.kind,
        workers=st.pool.workers,
        workers_ready=ready,
        workers_lost=st.pool.lost,
        tasks_stopped=st.pool.stopped,
        inflight=st.pool.inflight,
        queue_bound=st.pool.queue_bound,
        jobs=len(st.jobs),
        streams=st.streams,
        uptime_seconds=time.monotonic() - st.started,
    )
