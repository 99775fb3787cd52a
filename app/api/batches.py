"""POST /batches: a batch of walks computed in the background into a Parquet data set (engine.batch).

The body is a batch spec (engine.batch.spec) checked here by pydantic, so that a bad one is a
422 naming its field as POST /walks does (``walks.3.walk.steps``, ``generate.count``); the
engine's own check of the spec (an unknown engine, a family's range) answers 422 too. The batch
is a job (app.jobs, kind ``batch``): GET /jobs/{id} shows its progress (rows done), DELETE
/jobs/{id} cancels it (the rows computed stay in its folder), GET /jobs/{id}/result is its
listing (engine.batch.runner.BatchSummary: rows, failures, verdicts, the part files). The data
set is written to the service's data folder, ``batches/<job id>``; with ``settings.ray_address``
the walks run on that Ray cluster.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Union

from fastapi import APIRouter, Body, Request
from pydantic import BaseModel, ConfigDict, Field, StrictInt, model_validator

from app.api.deps import state
from app.auth import TOKEN_OPTIONAL
from app.errors import ParsedBodyRoute
from app.schemas import ERROR_RESPONSES, Finite, IncludeIn, JobCreated, OptionValue, WalkRequest
from app.worker import Paths
from engine.errors import ParameterError

router = APIRouter(tags=["jobs"], route_class=ParsedBodyRoute)
MAX_ROWS = 100_000  # rows of one batch job (a 10,000-walk multi-body set is hours on two cores)
RANGE = Union[Finite, Annotated[list[Finite], Field(min_length=2, max_length=2)]]


class FamilyIn(BaseModel):
    """A generated family with its own ranges: each value drawn uniformly in [low, high] (a number fixes it)."""

    model_config = ConfigDict(extra="forbid")
    name: Annotated[str, Field(min_length=1, max_length=64)]
    steps: RANGE | None = None
    stride: RANGE | None = None
    width: RANGE | None = None
    turn: RANGE | None = None
    lateral: RANGE | None = None
    single_support: RANGE | None = None
    double_support: RANGE | None = None


class GenerateIn(BaseModel):
    """Random walks: ``count`` of them from ``seed``, walk i of ``families[i % len(families)]``."""

    model_config = ConfigDict(extra="forbid")
    count: StrictInt = Field(ge=1, le=MAX_ROWS)
    seed: StrictInt = Field(0, ge=0, le=2**32 - 1)
    families: list[Union[Annotated[str, Field(max_length=64)], FamilyIn]] | None = Field(
        None,
        max_length=64,
        description="names of the identification's families (forward_slow, forward_fast, backward, sideways, turn_in_place, mixed) or families with ranges; default all six",
    )
    sampling_period: Finite = Field(0.005, gt=0, description="Ts [s]")


class BatchRequest(BaseModel):
    """A batch: a list of /walks bodies, or a generator with its engines and parts."""

    model_config = ConfigDict(extra="forbid")
    robot: Annotated[str, Field(max_length=64)] = Field("talos", description="robot name (GET /robots)")
    walks: Annotated[list[WalkRequest], Field(min_length=1, max_length=10_000)] | None = None
    generate: GenerateIn | None = None
    engines: Annotated[list[Annotated[str, Field(max_length=64)]], Field(min_length=1, max_length=8)] | None = None
    include: IncludeIn | None = None
    options: (
        dict[Annotated[str, Field(max_length=64)], dict[Annotated[str, Field(max_length=64)], OptionValue]] | None
    ) = None
    model_class: Literal["paper", "paper_walk_frame", "feet_input"] | None = None

    @model_validator(mode="after")
    def _one_kind(self):
        if (self.walks is None) == (self.generate is None):
            raise ValueError("give exactly one of 'walks' (a list of /walks bodies) and 'generate'")
        return self

    def spec(self) -> dict:
        """The engine's spec (engine.batch.spec) of this body."""
        if self.walks is not None:
            walks = []
            for i, w in enumerate(self.walks):
                if "robot" in w.model_fields_set and w.robot != self.robot:
                    raise ParameterError(
                        f"a batch has one robot ({self.robot!r}); this walk names {w.robot!r}",
                        field=f"walks[{i}].robot",
                    )
                walks.append(w.model_dump(exclude_none=True, exclude={"robot"}))
            return {"robot": self.robot, "walks": walks}
        out = {"robot": self.robot, "generate": self.generate.model_dump(exclude_none=True)}
        if self.engines is not None:
            out["engines"] = self.engines
        if self.include is not None:
            out["include"] = self.include.model_dump()
        if self.options is not None:
            out["options"] = self.options
        if self.model_class is not None:
            out["model_class"] = self.model_class
        return out


EXAMPLES = {
    "generated": {
        "summary": "200 random walks of the six families, by the cart-table and on-line I, with the multi-body ZMP",
        "value": {
            "generate": {"count": 200, "seed": 0},
            "engines": ["cart_table", "online1"],
            "include": {"multibody": True},
        },
    },
    "listed": {
        "summary": "two /walks bodies",
        "value": {"walks": [{"walk": {"steps": 4}}, {"walk": {"steps": 6, "stride": 0.1}, "engine": "cart_table"}]},
    },
}


def batch_folder(settings, job_id: str) -> Path:
    from app.main import state_folder  # the service's data folder (app.main owns its default)

    return state_folder(settings) / "batches" / job_id


@router.post(
    "/batches",
    status_code=202,
    response_model=JobCreated,
    responses=ERROR_RESPONSES(400, 404, 413, 422, 500, 503),
    openapi_extra=TOKEN_OPTIONAL,
    summary="Start a batch of walks (a Parquet data set) in the background",
)
async def post_batch(request: Request, body: Annotated[BatchRequest, Body(openapi_examples=EXAMPLES)]):
    from app.api.jobs import _created, _settle
    from app.batches import run_batch_job
    from engine.batch.spec import parse_spec

    st = state(request)
    rid = getattr(request.state, "request_id", None) or "batch"
    source = body.spec()
    source["robot"] = st.catalog.key(body.robot)  # UnknownRobotError (404) up front; the workers load it by its key
    spec = parse_spec(source)  # the engine's checks (engine names, ranges): 422 naming the field
    if spec.size > MAX_ROWS:
        raise ParameterError(f"at most {MAX_ROWS} rows in one batch job, got {spec.size}", field="generate.count")
    st.pool.reserve()
    job = st.jobs.create("batch", body.robot)
    out = batch_folder(st.settings, job.id)
    st.jobs.note(job, f"batch of {spec.size} walks into {out}")  # before the worker's own "started"
    try:
        fut = st.pool.submit_task(
            run_batch_job,
            source,
            str(out),
            Paths.of(st.settings)._replace(model_dir=str(st.models.root) if st.models.root else None),
            st.settings.ray_address,
            job.seq,
            token=job.seq,
        )
    except BaseException:
        st.pool.release()
        st.jobs.remove(job.id)
        raise
    job.future = fut

    def done(f) -> None:
        st.pool.release()
        _settle(st, job, f, rid)

    fut.add_done_callback(done)
    return _created(request, job)
