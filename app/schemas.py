"""The request and response models: the only place where pydantic meets the engine's types."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, RootModel, StrictBool, StrictFloat, StrictInt, model_validator

from engine.planning.footsteps import Footstep, Timing

Finite = Annotated[float, Field(allow_inf_nan=False)]
OptionValue = Union[StrictBool, StrictInt, StrictFloat, Annotated[str, Field(max_length=200)], Annotated[list[Union[StrictInt, StrictFloat]], Field(max_length=64)]]

_DEFAULT_TIMING = Timing()


class FootstepIn(BaseModel):
    """Where a sole frame lands: side, x [m], y [m], yaw [rad]."""

    model_config = ConfigDict(extra="forbid")
    side: Literal["left", "right"]
    x: Finite
    y: Finite
    yaw: Finite = 0.0

    def to_engine(self) -> Footstep:
        return Footstep(self.side, float(self.x), float(self.y), float(self.yaw))


class WalkCommand(BaseModel):
    """A walk command: ``steps`` steps of ``stride`` [m]; the foot on the side of ``turn`` [rad] / ``lateral`` [m] leads them, the other closes in."""

    model_config = ConfigDict(extra="forbid")
    steps: StrictInt = Field(ge=1, description="number of steps (footsteps after the two starting ones)")
    stride: Finite = Field(0.2, description="advance per step [m]")
    width: Finite | None = Field(None, description="distance between the feet [m]; default the robot's")
    turn: Finite = Field(0.0, description="heading change of each leading step (the left foot's when positive), the other foot closing in: the walk turns this much every two steps [rad]")
    lateral: Finite = Field(0.0, description="sideways step of the leading foot (the left one when positive), the other closing in: the walk moves this much every two steps [m]")


class TimingIn(BaseModel):
    """Phase durations [s]; each a multiple of the sampling period."""

    model_config = ConfigDict(extra="forbid")
    single_support: Finite = _DEFAULT_TIMING.single_support
    double_support: Finite = _DEFAULT_TIMING.double_support
    initial_double_support: Finite = _DEFAULT_TIMING.initial_double_support
    final_double_support: Finite = _DEFAULT_TIMING.final_double_support

    def to_engine(self) -> Timing:
        return Timing(float(self.single_support), float(self.double_support), float(self.initial_double_support), float(self.final_double_support))


class IncludeIn(BaseModel):
    """Heavy parts to add to the pattern."""

    model_config = ConfigDict(extra="forbid")
    joints: StrictBool = Field(False, description="whole-body joint trajectory (IK)")
    multibody: StrictBool = Field(False, description="multi-body ZMP of that motion (implies joints)")
    simulation: StrictBool = Field(False, description="that motion walked in MuJoCo: walked, drifted or fell, measured CoP, simulated q (implies joints)")

    def flags(self) -> tuple[str, ...]:
        out = []
        if self.joints or self.multibody or self.simulation:
            out.append("joints")
        if self.multibody:
            out.append("multibody")
        if self.simulation:
            out.append("simulation")
        return tuple(out)


class PlanRequest(BaseModel):
    """A footstep plan: explicit ``footsteps`` or a ``walk`` command, with timing and sampling period."""

    model_config = ConfigDict(extra="forbid")
    robot: Annotated[str, Field(max_length=64)] = Field("talos", description="robot name (GET /robots)")
    footsteps: Annotated[list[FootstepIn], Field(max_length=10_002)] | None = Field(
        None, description="the footsteps, the first two being where the feet start (one of each side)"
    )
    walk: WalkCommand | None = Field(None, description="a walk command (instead of footsteps)")
    timing: TimingIn = Field(default_factory=TimingIn)
    sampling_period: Finite = Field(0.005, description="Ts [s]")

    @model_validator(mode="after")
    def _one_plan(self):
        if (self.footsteps is None) == (self.walk is None):
            raise ValueError("give exactly one of 'footsteps' and 'walk'")
        return self


class WalkRequest(PlanRequest):
    """A walk to compute: the plan, the engine and its options, the heavy parts to include."""

    engine: Annotated[str, Field(max_length=64)] | None = Field(None, description="engine name (GET /engines); default online1 if present, else cart_table")
    options: Annotated[dict[Annotated[str, Field(max_length=64)], OptionValue], Field(max_length=64)] = Field(
        default_factory=dict, description="engine options (GET /engines lists them with their defaults)"
    )
    include: IncludeIn = Field(default_factory=IncludeIn)


class StreamRequest(WalkRequest):
    """The first WebSocket message: a walk, plus how to send it."""

    type: Literal["start"] | None = None
    pace: Literal["realtime", "fast"] | Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)] = Field(
        "fast", description="'realtime': samples sent as their time comes; a number: that many times real time; 'fast': as computed"
    )
    chunk: StrictInt = Field(100, ge=1, description="samples per 'samples' message")


class ReplanMessage(BaseModel):
    """Mid-stream: new footsteps (the whole list, walked ones unchanged) or a walk continuing from the current stance."""

    model_config = ConfigDict(extra="forbid")
    type: Literal["replan"]
    footsteps: Annotated[list[FootstepIn], Field(max_length=10_002)] | None = None
    walk: WalkCommand | None = None

    @model_validator(mode="after")
    def _one(self):
        if (self.footsteps is None) == (self.walk is None):
            raise ValueError("give exactly one of 'footsteps' and 'walk'")
        return self


class IdentifyRequest(BaseModel):
    """An identification job: the quadratic system of ``robot`` fitted on ``plans`` random walks drawn from ``seed``."""

    model_config = ConfigDict(extra="forbid")
    kind: Literal["identify"]
    robot: Annotated[str, Field(max_length=64)] = Field("talos", description="robot name (GET /robots)")
    # at least 4 walks: one in five is the validation walk that chooses n2, the others are fitted;
    # the run time grows with the walks (minutes for 40), 400 bounds one job
    plans: StrictInt = Field(40, ge=4, le=400, description="random walks the fit learns from (a quarter as many are held out)")
    seed: StrictInt = Field(0, ge=0, le=2**32 - 1, description="seed of the random walks")


class JobRequest(RootModel[Union[WalkRequest, IdentifyRequest]]):
    """The body of POST /jobs: a walk (the /walks body), or an identification (``"kind": "identify"``).

    Dispatched on ``kind`` before validation, so that a walk body's errors name its fields
    exactly as POST /walks does (a plain union would prefix them with the member's name).
    """

    @model_validator(mode="wrap")
    @classmethod
    def _dispatch(cls, data, handler):
        if isinstance(data, dict) and data.get("kind") == "identify":
            data = IdentifyRequest.model_validate(data)
        elif not isinstance(data, (WalkRequest, IdentifyRequest)):
            data = WalkRequest.model_validate(data)
        return handler(data)


class JobCreated(BaseModel):
    id: str
    kind: Literal["walk", "identify"] = "walk"
    state: str
    status_url: str
    result_url: str


class JobStatus(BaseModel):
    id: str
    kind: Literal["walk", "identify"] = "walk"
    robot: str | None = None
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float = Field(ge=0.0, le=1.0)
    messages: list[str]
    created: float
    started: float | None
    finished: float | None
    error: Any | None = None


class EngineInfo(BaseModel):
    name: str
    online: bool = Field(description="has a stepper: streams sample by sample and can be replanned")
    default: bool
    description: str
    options: dict[str, Any]


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(description="'degraded' while a worker that died or was stopped is being replaced")
    version: str
    pool: str
    workers: int
    workers_ready: int = Field(description="worker processes alive and warm")
    workers_lost: int = Field(description="requests whose worker died since the start (each answered 503 worker_lost)")
    tasks_stopped: int = Field(description="walks and jobs a cancellation (DELETE, closed stream, client gone) stopped before their end")
    inflight: int
    queue_bound: int
    jobs: int
    streams: int
    uptime_seconds: float


# ---------------------------------------------------------------------- OpenAPI examples
WALK_EXAMPLES = {
    "walk command": {
        "summary": "10 steps of 0.2 m (cart-table)",
        "value": {"robot": "talos", "engine": "cart_table", "walk": {"steps": 10, "stride": 0.2}},
    },
    "turning walk": {
        "summary": "6 steps turning 0.2 rad each, custom timing and weights",
        "value": {
            "walk": {"steps": 6, "stride": 0.15, "turn": 0.2},
            "timing": {"single_support": 0.7, "double_support": 0.1, "initial_double_support": 1.6, "final_double_support": 1.6},
            "engine": "cart_table",
            "options": {"qe": 1.0, "r": 1e-6, "preview_horizon": 1.6},
        },
    },
    "footsteps": {
        "summary": "explicit footsteps (the first two are the starting feet)",
        "value": {
            "engine": "cart_table",
            "footsteps": [
                {"side": "right", "x": 0.0, "y": -0.085, "yaw": 0.0},
                {"side": "left", "x": 0.0, "y": 0.085, "yaw": 0.0},
                {"side": "right", "x": 0.2, "y": -0.085, "yaw": 0.0},
                {"side": "left", "x": 0.4, "y": 0.085, "yaw": 0.0},
                {"side": "right", "x": 0.4, "y": -0.085, "yaw": 0.0},
            ],
            "sampling_period": 0.005,
        },
    },
    "with whole body": {
        "summary": "with the whole-body joints and multi-body ZMP (when the build has them)",
        "value": {"walk": {"steps": 4}, "include": {"joints": True, "multibody": True}},
    },
}

JOB_EXAMPLES = {
    **WALK_EXAMPLES,
    "identification": {
        "summary": "identify a robot's quadratic system (its result is the fit report)",
        "value": {"kind": "identify", "robot": "talos", "plans": 40, "seed": 0},
    },
}

PLAN_EXAMPLES = {
    "walk command": {"summary": "the footsteps of a walk command", "value": {"robot": "talos", "walk": {"steps": 4, "stride": 0.2, "turn": 0.1}}},
    "footsteps": {
        "summary": "check and time explicit footsteps",
        "value": {k: v for k, v in WALK_EXAMPLES["footsteps"]["value"].items() if k != "engine"},
    },
}
