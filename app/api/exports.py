"""A finished walk's pattern in an export format (``?format=`` of GET /jobs/{id}/result).

The export runs in a thread: an MCAP of a long walk with the whole body takes long enough to stall
the event loop. A part the pattern lacks is a 422 on ``query.format``, like an unknown format.
"""

from __future__ import annotations

import asyncio
from typing import Literal

import orjson
from fastapi.responses import Response

from engine.export import FORMATS, format_named

ExportFormat = Literal[tuple(FORMATS)]  # FastAPI's 422 for any other value lists these
FORMAT_DOC = "the result as `json` (the pattern), `csv` (t, CoM, ZMP), `joints.csv` (the joint trajectory) or `mcap` (for Foxglove); see docs/api.md"


async def export_response(result: bytes, name: str, job_id: str) -> Response:
    """The job's result bytes (the pattern JSON) as a download in format ``name``."""
    fmt = format_named(name)
    # an ExportError (a part the pattern lacks) is answered by class: 422 on query.format (app.errors.HTTP)
    data = await asyncio.to_thread(lambda: fmt.write(orjson.loads(result)))
    return Response(
        data,
        media_type=fmt.media_type,
        headers={"content-disposition": f'attachment; filename="quadgait-{job_id}{fmt.suffix}"'},
    )
