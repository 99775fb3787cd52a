"""Background jobs: POST /jobs (a walk or an identification), GET /jobs/{id}, GET /jobs/{id}/result, DELETE /jobs/{id}.

An identification job needs the admin token (app.auth). It runs engine.identification in the
worker pool and writes a new model version into the service's model store; that version is
used only once promoted (POST /models/{robot}/promote), except the first model of a robot that
had none; its result is the fit report, naming the version. One runs per robot at a time:
asking again while it runs answers 200 with the running job (a new one is 202).

A walk job whose engine needs a model the robot lacks altogether starts (or joins) that
robot's identification without the token (``settings.identify_on_first_use``), then computes
the walk with the model it gave; POST /walks never does, it answers 409 (an identification
takes minutes).
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace
from typing import Annotated, Literal

import orjson

from fastapi import APIRouter, Body, HTTPException, Query, Request, Response
from fastapi.responses import JSONResponse

from app import worker
from app.api.deps import JSONBytes, outcome, state
from app.auth import TOKEN_OPTIONAL, Credentials, check_admin
from app.api.exports import FORMAT_DOC, ExportFormat, export_response
from app.errors import Crash, ParsedBodyRoute, error_body, log
from app.jobs import FINISHED, IDENTIFY_SHARE, Job, interrupted_error
from app.models import active_model, identification_period
from app.schemas import (
    ERROR_RESPONSES,
    JOB_EXAMPLES,
    ErrorBody,
    IdentifyRequest,
    JobCreated,
    JobRequest,
    JobResult,
    JobStatus,
)
from app.service import prepare, robot_of
from engine.errors import CancelledError, EngineError

router = APIRouter(tags=["jobs"], route_class=ParsedBodyRoute)  # the JSON body parsed once (app.errors)
INTERNAL = {"detail": "internal server error"}

JOB_DOC = {
    200: {"description": "an identification of this robot is already running: that job", "model": JobCreated},
    **ERROR_RESPONSES(400, 401, 403, 404, 413, 422, 500, 503),
    409: {
        "model": ErrorBody,
        "description": "the robot has no model for this engine and none can be identified here, or its previous identification is still stopping",
    },
}
RESULT_DOC = {
    200: {
        "model": JobResult,
        "description": "the pattern (walk job) or the fit report naming the model version written (identification job)",
    },
    **ERROR_RESPONSES(404, 409, 410, 422, 500, 503, 507),
}
for _status, _text in (
    (409, "the job is not finished (its state and progress), or it failed with a 409"),
    (410, "the job was cancelled"),
):
    RESULT_DOC[_status] = {**RESULT_DOC[_status], "description": _text}


@router.post(
    "/jobs",
    status_code=202,
    response_model=JobCreated,
    responses=JOB_DOC,
    openapi_extra=TOKEN_OPTIONAL,
    summary="Start a walk or an identification in the background",
)
async def post_job(
    request: Request,
    response: Response,
    body: Annotated[JobRequest, Body(openapi_examples=JOB_EXAMPLES)],
    credentials: Credentials,
):
    st = state(request)
    rid = getattr(request.state, "request_id", None) or "job"
    loop = asyncio.get_running_loop()
    req = body.root
    if isinstance(req, IdentifyRequest):
        check_admin(st.settings, credentials, "identification")
        robot = await robot_of(st.catalog, req.robot)
        job, created = start_identification(st, req.robot, robot, req.plans, req.seed, rid, loop)
        if not created:
            response.status_code = 200
        return _created(request, job)

    prep = await prepare(req, st.catalog, st.settings, st.models, require_model=False)
    missing = prep.missing(st.settings.identify_on_first_use)
    if missing is not None and not missing.first_use:
        raise missing  # 409: no identification at this period, or none on first use
    st.pool.reserve()
    job = st.jobs.create("walk", req.robot)
    try:
        if missing is None:
            _submit_walk(st, job, prep, rid)
        else:
            ident, _ = start_identification(
                st, req.robot, prep.robot, st.settings.identify_plans, 0, rid, loop, auto=True
            )
            st.jobs.note(
                job,
                f"robot {req.robot!r} has no quadratic model for Ts = {prep.plan.sampling_period:g} s: identifying it first (job {ident.id})",
            )
            if not st.jobs.follow(job, ident, prep):
                job.pending = prep
                _resume(st, job, ident, rid)
    except BaseException:
        st.pool.release()
        st.jobs.remove(job.id)
        raise
    return _created(request, job)


def _created(request: Request, job: Job) -> JobCreated:
    base = str(request.url_for("get_job", job_id=job.id).path)
    return JobCreated(id=job.id, kind=job.kind, state=job.state, status_url=base, result_url=base + "/result")


def _settle(st, job: Job, f, rid: str) -> None:
    """Finish ``job`` from its future (the pattern or fit report bytes, or the error)."""
    if f.cancelled():
        st.jobs.finish(job, "cancelled")
        return
    try:
        data = outcome(f.result())
    except EngineError as exc:
        if isinstance(exc, CancelledError):
            st.jobs.finish(job, "cancelled")
        else:
            st.jobs.finish(job, "failed", error=error_body(exc, rid))
    except Crash as exc:
        log.error("job %s (request %s): worker failure:\n%s", job.id, rid, exc)
        st.jobs.finish(job, "failed", error=(500, {**INTERNAL, "request_id": rid}))
    except Exception:
        log.exception("job %s (request %s)", job.id, rid)
        st.jobs.finish(job, "failed", error=(500, {**INTERNAL, "request_id": rid}))
    else:
        st.jobs.finish(job, "done", result=data)


def _submit_walk(st, job: Job, prep, rid: str) -> None:
    """The walk into the pool (its slot is reserved)."""
    fut = st.pool.submit(*prep.worker_args(st.settings, job.seq))
    job.future = fut
    fut.add_done_callback(lambda f: _settle(st, job, f, rid))


def start_identification(
    st, name: str, robot, plans: int, seed: int, rid: str, loop, auto: bool = False
) -> tuple[Job, bool]:
    """(the robot's running identification, False) or (a new one started, True)."""
    model_name = robot.params.name
    job, created = st.jobs.claim_identification(model_name, name, auto)
    if not created:
        if job.state in FINISHED:
            raise HTTPException(
                409,
                f"the previous identification of {name!r} (job {job.id}) is {job.state} and its worker is still stopping; retry in a few seconds",
            )
        return job, False
    try:
        st.pool.reserve()
    except BaseException:
        st.jobs.end_identification(model_name, job)
        st.jobs.remove(job.id)
        raise
    # noted before the submission: the worker's own "started" may otherwise come first
    st.jobs.note(
        job,
        f"identifying the quadratic system of {name!r} at Ts = {identification_period():g} s from {plans} random walks (seed {seed})",
    )
    try:
        # not pool.submit: that runs walks, and its durations set the Retry-After of walks
        fut = st.pool.submit_task(
            worker.identify_robot,
            st.catalog.key(name),
            worker.Paths.of(st.settings)._replace(model_dir=str(st.models.root)),
            plans,
            seed,
            job.seq,
            st.settings.ray_address,  # the data walks on the service's Ray cluster, as its batches
            token=job.seq,
        )
    except BaseException:
        st.pool.release()
        st.jobs.end_identification(model_name, job)
        st.jobs.remove(job.id)
        raise
    job.future = fut

    def done(f) -> None:
        st.pool.release()
        _settle(st, job, f, rid)
        for walk in st.jobs.end_identification(model_name, job):
            _resume_soon(st, walk, job, rid, loop)

    fut.add_done_callback(done)
    return job, True


def _resume_soon(st, walk: Job, ident: Job, rid: str, loop) -> None:
    # on the event loop: the process pool's callbacks run in its manager thread, which must not submit
    try:
        loop.call_soon_threadsafe(_resume, st, walk, ident, rid)
    except RuntimeError:  # the loop is closed: the service is stopping
        if st.jobs.take_pending(walk) is not None:
            st.pool.release()
        st.jobs.finish(
            walk, "failed", error=(503, {"detail": "the service stopped before this walk could be computed"})
        )


def _resume(st, walk: Job, ident: Job, rid: str) -> None:
    """After the identification ``walk`` waited for: compute the walk, or fail as the identification did."""
    prep = st.jobs.take_pending(walk)
    if prep is None:  # cancelled meanwhile (its slot is released)
        return
    if ident.state == "done" and walk.state not in FINISHED:
        try:
            prep = replace(
                prep,
                model=active_model(st.models, prep.engine, prep.params, prep.plan.sampling_period, prep.model_class),
            )
            missing = prep.missing(False)
            if missing is not None:  # rolled back meanwhile
                st.pool.release()
                status, body = error_body(missing, rid)
                st.jobs.finish(walk, "failed", error=(status, {**body, "identification_job": ident.id}))
                return
            walk.span = (IDENTIFY_SHARE, 1.0)
            st.jobs.note(walk, f"identified (job {ident.id}); computing the walk with model {prep.model.info.version}")
            _submit_walk(st, walk, prep, rid)
        except BaseException:
            st.pool.release()
            log.exception("job %s: submitting the walk", walk.id)
            st.jobs.finish(walk, "failed", error=(500, {**INTERNAL, "request_id": rid}))
        return
    st.pool.release()
    if ident.state == "failed":
        status, body = ident.error
        st.jobs.finish(walk, "failed", error=(status, {**body, "identification_job": ident.id}))
    else:
        detail = f"the identification of robot {walk.robot!r} this walk needs (job {ident.id}) was {ident.state}"
        st.jobs.finish(walk, "failed", error=(409, {"detail": detail, "identification_job": ident.id}))


def _job(request: Request, job_id: str):
    job = state(request).jobs.get(job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id!r} (unknown, or its result expired)")
    return job


WAIT_MAX = 10.0  # [s] the longest GET /jobs/{id}?wait= holds its answer
WAIT_POLL = 0.01  # [s] how often a held answer looks at the job (the event loop's, no request)
# the heavy parts a reader may leave out, and the engine pattern's series (the same in the result as in its part:
# a reader that has the part, the workspace page, needs only what the whole body adds)
EXCLUDABLE = ("joints", "yaw_moment", "yaw_moment_capacity", "simulation.q", "t", "com", "zmp", "zmp_reference")


@router.get(
    "/jobs/{job_id}",
    response_model=JobStatus,
    responses=ERROR_RESPONSES(404, 422),
    name="get_job",
    summary="A job's state and progress",
)
async def get_job(
    request: Request,
    job_id: str,
    wait: Annotated[
        float,
        Query(
            ge=0.0,
            le=WAIT_MAX,
            description="hold the answer up to this long [s] until the job is finished (or, with until=pattern, "
            "until its pattern part is ready): one request instead of a poll loop",
        ),
    ] = 0.0,
    until: Annotated[Literal["done", "pattern"], Query(description="what wait waits for")] = "done",
):
    job = _job(request, job_id)
    deadline = time.monotonic() + wait
    while not _reached(job, until) and time.monotonic() < deadline:
        await asyncio.sleep(WAIT_POLL)
    return job.status()


def _reached(job: Job, until: str) -> bool:
    return job.state in FINISHED or (until == "pattern" and job.pattern is not None)


def _parse_exclude(exclude: str | None) -> tuple[str, ...]:
    names = tuple(x.strip() for x in (exclude or "").split(",") if x.strip())
    bad = [x for x in names if x not in EXCLUDABLE]
    if bad:
        raise HTTPException(
            422,
            [
                {
                    "loc": ["query", "exclude"],
                    "msg": f"cannot exclude {', '.join(map(repr, bad))}; known: {', '.join(EXCLUDABLE)}",
                    "type": "value_error",
                }
            ],
        )
    return names


def _without(data: bytes, names: tuple[str, ...]) -> bytes:
    """The pattern JSON without the parts ``names`` (top-level keys, or ``simulation.q``)."""
    obj = orjson.loads(data)
    if not isinstance(obj, dict):
        return data
    for name in names:
        head, _, tail = name.partition(".")
        if tail:
            if isinstance(obj.get(head), dict):
                obj[head].pop(tail, None)
        else:
            obj.pop(head, None)
    return orjson.dumps(obj)


@router.get(
    "/jobs/{job_id}/result",
    response_class=JSONBytes,
    responses=RESULT_DOC,
    summary="A finished job's pattern or fit report (or its error)",
)
async def get_job_result(
    request: Request,
    job_id: str,
    format: Annotated[ExportFormat, Query(description=FORMAT_DOC)] = "json",
    part: Annotated[
        Literal["pattern"] | None,
        Query(
            description="pattern: a walk's engine pattern (CoM, ZMP, metrics) while its whole body is computed, "
            "once GET /jobs/{id} lists it in parts (409 before); a finished job answers its result"
        ),
    ] = None,
    exclude: Annotated[
        str | None,
        Query(description=f"json only: leave these parts out, comma-separated ({', '.join(EXCLUDABLE)})"),
    ] = None,
):
    job = _job(request, job_id)
    names = _parse_exclude(exclude)
    if part == "pattern" and job.state not in FINISHED:
        data = job.pattern
        if data is None:
            return JSONResponse(
                {"detail": f"the job is {job.state} and its pattern is not ready yet", "state": job.state},
                status_code=409,
            )
        return JSONBytes(data)
    if job.state == "done":
        if format != "json":
            return await export_response(job.result, format, job.id)
        if names and job.kind == "walk":
            return JSONBytes(await asyncio.to_thread(_without, job.result, names))
        return JSONBytes(job.result)
    if job.state == "failed":
        status, body = job.error
        return JSONResponse(body, status_code=status)
    if job.state == "cancelled":
        return JSONResponse({"detail": "the job was cancelled", "state": job.state}, status_code=410)
    return JSONResponse(
        {"detail": f"the job is {job.state}", "state": job.state, "progress": job.progress}, status_code=409
    )


def _cancel(st, job: Job, state: str = "cancelled", error: tuple | None = None) -> None:
    st.pool.cancel(job.seq)  # a queued job never starts; a running one stops, or its worker is replaced
    st.jobs.finish(job, state, error=error)
    if st.jobs.take_pending(job) is not None:  # a walk waiting for an identification: its slot
        st.pool.release()
    orphan = st.jobs.unfollow(job)
    if orphan is not None:  # started for walks, and no walk waits for it any more
        _cancel(st, orphan, state, error)


def interrupt_all(st) -> None:
    """At shutdown: every queued or running job stopped and failed as ``interrupted`` (a restart shows it so)."""
    for job in st.jobs.unfinished():
        if job.state not in FINISHED:
            _cancel(st, job, "failed", interrupted_error(job.state))


@router.delete(
    "/jobs/{job_id}",
    response_model=JobStatus,
    responses=ERROR_RESPONSES(404, 422),
    summary="Cancel a job (or drop a finished one)",
)
async def delete_job(request: Request, job_id: str):
    st = state(request)
    job = _job(request, job_id)
    if job.state in ("queued", "running"):
        _cancel(st, job)
    else:
        st.jobs.remove(job.id)
    await asyncio.sleep(0)
    return job.status()
