"""Background jobs: POST /jobs, GET /jobs/{id}, GET /jobs/{id}/result, DELETE /jobs/{id}."""

from __future__ import annotations

import asyncio
from typing import Annotated

from fastapi import APIRouter, Body, HTTPException, Request
from fastapi.responses import JSONResponse

from app.api.deps import JSONBytes, outcome, state
from app.errors import Crash, EngineFailure, error_body, log
from app.schemas import WALK_EXAMPLES, JobCreated, JobStatus, WalkRequest
from app.service import prepare

router = APIRouter(tags=["jobs"])


@router.post("/jobs", status_code=202, response_model=JobCreated, summary="Start computing a walk in the background")
async def post_job(request: Request, body: Annotated[WalkRequest, Body(openapi_examples=WALK_EXAMPLES)]):
    st = state(request)
    prep = await prepare(body, st.catalog, st.settings)
    st.pool.reserve()
    job = st.jobs.create()
    try:
        fut = st.pool.submit(*prep.worker_args(st.settings.data_dir, job.seq))
    except BaseException:
        st.pool.release()
        st.jobs.remove(job.id)
        raise
    job.future = fut
    rid = getattr(request.state, "request_id", job.id)

    def done(f) -> None:
        if f.cancelled():
            st.jobs.finish(job, "cancelled")
            return
        try:
            data = outcome(f.result())
        except EngineFailure as exc:
            if "CancelledError" in exc.kinds:
                st.jobs.finish(job, "cancelled")
            else:
                st.jobs.finish(job, "failed", error=error_body(exc, rid))
        except Crash as exc:
            log.error("job %s (request %s): worker failure:\n%s", job.id, rid, exc)
            st.jobs.finish(job, "failed", error=(500, {"detail": "internal server error", "request_id": rid}))
        except Exception:
            log.exception("job %s (request %s)", job.id, rid)
            st.jobs.finish(job, "failed", error=(500, {"detail": "internal server error", "request_id": rid}))
        else:
            st.jobs.finish(job, "done", result=data)

    fut.add_done_callback(done)
    base = str(request.url_for("get_job", job_id=job.id).path)
    return JobCreated(id=job.id, state=job.state, status_url=base, result_url=base + "/result")


def _job(request: Request, job_id: str):
    job = state(request).jobs.get(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r} (unknown, or its result expired)")
    return job


@router.get("/jobs/{job_id}", response_model=JobStatus, name="get_job", summary="A job's state and progress")
async def get_job(request: Request, job_id: str):
    return _job(request, job_id).status()


@router.get("/jobs/{job_id}/result", response_class=JSONBytes, summary="A finished job's pattern (or its error)")
async def get_job_result(request: Request, job_id: str):
    job = _job(request, job_id)
    if job.state == "done":
        return JSONBytes(job.result)
    if job.state == "failed":
        status, body = job.error
        return JSONResponse(body, status_code=status)
    if job.state == "cancelled":
        return JSONResponse({"detail": "the job was cancelled", "state": job.state}, status_code=410)
    return JSONResponse({"detail": f"the job is {job.state}", "state": job.state, "progress": job.progress}, status_code=409)


@router.delete("/jobs/{job_id}", response_model=JobStatus, summary="Cancel a job (or drop a finished one)")
async def delete_job(request: Request, job_id: str):
    st = state(request)
    job = _job(request, job_id)
    if job.state in ("queued", "running"):
        st.pool.cancel(job.seq)  # a running job stops at its next progress report
        if job.future is not None:
            job.future.cancel()  # a queued one never starts
        st.jobs.finish(job, "cancelled")
    else:
        st.jobs.remove(job.id)
    await asyncio.sleep(0)
    return job.status()
