"""The request and response models: the only place where pydantic meets the engine's types."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, RootModel, StrictBool, StrictFloat, StrictInt, model_validator

from engine.planning.footsteps import Footstep, Timing

# strict: "0.2" is refused as "3" is for an integer (a string is not a number); an integer is a number
Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
OptionValue = Union[
    StrictBool,
    StrictInt,
    StrictFloat,
    Annotated[str, Field(max_length=200)],
    Annotated[list[Union[StrictInt, StrictFloat]], Field(max_length=64)],
]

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
    turn: Finite = Field(
        0.0,
        description="heading change of each leading step (the left foot's when positive), the other foot closing in: the walk turns this much every two steps [rad]",
    )
    lateral: Finite = Field(
        0.0,
        description="sideways step of the leading foot (the left one when positive), the other closing in: the walk moves this much every two steps [m]",
    )


class TimingIn(BaseModel):
    """Phase durations [s]; each a multiple of the sampling period."""

    model_config = ConfigDict(extra="forbid")
    single_support: Finite = _DEFAULT_TIMING.single_support
    double_support: Finite = _DEFAULT_TIMING.double_support
    initial_double_support: Finite = _DEFAULT_TIMING.initial_double_support
    final_double_support: Finite = _DEFAULT_TIMING.final_double_support

    def to_engine(self) -> Timing:
        return Timing(
            float(self.single_support),
            float(self.double_support),
            float(self.initial_double_support),
            float(self.final_double_support),
        )


class IncludeIn(BaseModel):
    """Heavy parts to add to the pattern."""

    model_config = ConfigDict(extra="forbid")
    joints: StrictBool = Field(False, description="whole-body joint trajectory (IK)")
    multibody: StrictBool = Field(False, description="multi-body ZMP of that motion (implies joints)")
    simulation: StrictBool = Field(
        False,
        description="that motion walked in MuJoCo: walked, drifted or fell, measured CoP, simulated q (implies joints)",
    )

    def flags(self) -> tuple[str, ...]:
        out = []
        if self.joints or self.multibody or self.simulation:
            out.append("joints")
        if self.multibody:
            out.append("multibody")
        if self.simulation:
            out.append("simulation")
        return tuple(out)


ONE_PLAN = [{"required": ["footsteps"]}, {"required": ["walk"]}]


class PlanRequest(BaseModel):
    """A footstep plan: explicit ``footsteps`` or a ``walk`` command, with timing and sampling period."""

    robot: Annotated[str, Field(max_length=64)] = Field("talos", description="robot name (GET /robots)")
    # not nullable (the default None means absent): the schema's oneOf says exactly one is given
    footsteps: Annotated[list[FootstepIn], Field(max_length=10_002)] = Field(
        None, description="the footsteps, the first two being where the feet start (one of each side)"
    )
    walk: WalkCommand = Field(None, description="a walk command (instead of footsteps)")
    timing: TimingIn = Field(default_factory=TimingIn)
    sampling_period: Finite = Field(0.005, description="Ts [s]")
    model_config = ConfigDict(extra="forbid", json_schema_extra={"oneOf": ONE_PLAN})

    @model_validator(mode="after")
    def _one_plan(self):
        if (self.footsteps is None) == (self.walk is None):
            raise ValueError("give exactly one of 'footsteps' and 'walk'")
        return self


class WalkRequest(PlanRequest):
    """A walk to compute: the plan, the engine and its options, the heavy parts to include."""

    engine: Annotated[str, Field(max_length=64)] | None = Field(
        None, description="engine name (GET /engines); default online1 if present, else cart_table"
    )
    options: Annotated[dict[Annotated[str, Field(max_length=64)], OptionValue], Field(max_length=64)] = Field(
        default_factory=dict, description="engine options (GET /engines lists them with their defaults)"
    )
    include: IncludeIn = Field(default_factory=IncludeIn)
    model_class: Literal["paper", "paper_walk_frame", "feet_input"] | None = Field(
        None,
        description="the quadratic system's class: 'paper' (eq. 9 as printed), 'paper_walk_frame', 'feet_input';"
        " default: the robot's class with the best held-out fit (GET /models)",
    )


class StreamRequest(WalkRequest):
    """The first WebSocket message: a walk, plus how to send it."""

    type: Literal["start"] | None = None
    pace: Literal["realtime", "fast"] | Annotated[float, Field(strict=True, gt=0.0, le=1000.0, allow_inf_nan=False)] = (
        Field(
            "fast",
            description="'realtime': samples sent as their time comes; a number: that many times real time; 'fast': as computed",
        )
    )
    chunk: StrictInt = Field(100, ge=1, description="samples per 'samples' message")


class ReplanMessage(BaseModel):
    """Mid-stream: new footsteps (the whole list, walked ones unchanged) or a walk continuing from the current stance."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"oneOf": ONE_PLAN})
    type: Literal["replan"]
    footsteps: Annotated[list[FootstepIn], Field(max_length=10_002)] = None
    walk: WalkCommand = None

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
    plans: StrictInt = Field(
        40, ge=4, le=400, description="random walks the fit learns from (a quarter as many are held out)"
    )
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
    kind: Literal["walk", "identify", "batch"] = "walk"
    state: str
    status_url: str
    result_url: str


class JobStatus(BaseModel):
    id: str
    kind: Literal["walk", "identify", "batch"] = "walk"
    robot: str | None = None
    state: Literal["queued", "running", "done", "failed", "cancelled"]
    progress: float = Field(ge=0.0, le=1.0)
    messages: list[str]
    created: float
    started: float | None
    finished: float | None
    error: Any | None = None
    parts: list[Literal["pattern"]] = Field(
        default_factory=list,
        description='parts of the result ready before it: "pattern" (a walk\'s engine pattern: CoM, ZMP, metrics, '
        "before its whole body), fetched with GET /jobs/{id}/result?part=pattern",
    )


class OptionBounds(BaseModel):
    """The values one engine option takes, as declared on its field (engine.engines.options)."""

    minimum: float | None = Field(None, description="lower bound of a number option (inclusive)")
    maximum: float | None = Field(None, description="upper bound of a number option (inclusive)")
    choices: list[str] | None = Field(None, description="the values of a choice option")
    integer: bool = Field(description="the option is an integer")
    nullable: bool = Field(description="null is a value too (the default null means derived)")
    unit: str | None = None
    cost: str | None = Field(None, description="what the computation grows with, bounded by the service")
    setting: str | None = Field(None, description="the service setting that limits this option further")
    service_maximum: float | None = Field(None, description="this service's own upper limit on the option")


class EngineInfo(BaseModel):
    name: str
    online: bool = Field(description="has a stepper: streams sample by sample and can be replanned")
    default: bool
    description: str
    options: dict[str, Any] = Field(description="each option's default")
    bounds: dict[str, OptionBounds] = Field(description="each option's bounds (422 naming the option beyond them)")


class Health(BaseModel):
    status: Literal["ok", "degraded"] = Field(
        description="'degraded' while a worker that died or was stopped is being replaced"
    )
    version: str
    pool: str
    workers: int
    workers_ready: int = Field(description="worker processes alive and warm")
    workers_lost: int = Field(description="requests whose worker died since the start (each answered 503 worker_lost)")
    tasks_stopped: int = Field(
        description="walks and jobs a cancellation (DELETE, closed stream, client gone) stopped before their end"
    )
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
            "timing": {
                "single_support": 0.7,
                "double_support": 0.15,
                "initial_double_support": 1.6,
                "final_double_support": 1.6,
            },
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
    "walk command": {
        "summary": "the footsteps of a walk command",
        "value": {"robot": "talos", "walk": {"steps": 4, "stride": 0.2, "turn": 0.1}},
    },
    "footsteps": {
        "summary": "check and time explicit footsteps",
        "value": {k: v for k, v in WALK_EXAMPLES["footsteps"]["value"].items() if k != "engine"},
    },
}


# ---------------------------------------------------------------------- responses
class ErrorItem(BaseModel):
    loc: list[str | int] = Field(description="where: 'body' then the field's path")
    msg: str
    type: str


class ErrorBody(BaseModel):
    """An error: ``detail`` says what and why; other keys carry the evidence (``known`` names, ``retry_after`` [s], ``request_id``, ...)."""

    model_config = ConfigDict(extra="allow")
    detail: str


class InvalidBody(BaseModel):
    """A 422: every invalid field, ``loc`` naming it; engine refusals add their evidence (footstep, bound, ...)."""

    model_config = ConfigDict(extra="allow")
    detail: list[ErrorItem]


_ERRORS = {
    400: (ErrorBody, "malformed request: not JSON, not UTF-8, too deeply nested"),
    401: (ErrorBody, "no admin token (header Authorization: Bearer <token>)"),
    403: (ErrorBody, "wrong admin token, or this action is off (the service has no admin token)"),
    404: (
        ErrorBody,
        "unknown robot, job or model version (the body names it; for robots, 'known' lists the known ones)",
    ),
    409: (
        ErrorBody,
        "conflict: the robot has no model for this engine (the body says how to get one), the job is not finished, a promotion refused",
    ),
    410: (ErrorBody, "the job was cancelled"),
    413: (ErrorBody, "the request body is larger than the service's limit"),
    422: (InvalidBody, "invalid body: detail[].loc names the field, detail[].msg the reason"),
    500: (ErrorBody, "internal error: the body carries the request id of the logged traceback"),
    503: (ErrorBody, "busy (queue full; header Retry-After) or a worker was lost"),
    507: (ErrorBody, "the computation exceeded a worker's memory limit"),
}


def ERROR_RESPONSES(*codes: int) -> dict:  # noqa: N802 (reads as the constant it builds)
    """The ``responses=`` of a route for these error statuses, each with its body model."""
    return {c: {"model": _ERRORS[c][0], "description": _ERRORS[c][1]} for c in codes}


class FootstepOut(BaseModel):
    side: Literal["left", "right"]
    x: float = Field(description="[m]")
    y: float = Field(description="[m]")
    yaw: float = Field(description="[rad]")
    lift_off: float = Field(description="[s]")
    touch_down: float = Field(description="[s]")


class SupportPolygonOut(BaseModel):
    t_start: float = Field(description="[s]")
    t_end: float = Field(description="[s]")
    vertices: list[list[float]] = Field(description="[[x, y], ...] counter-clockwise [m]")


class ModelVersionOut(BaseModel):
    """A model version of the store (engine.models.store.ModelVersion)."""

    robot: str
    version: str = Field(description="'v{n}' (written by an identification) or 'shipped:ts{us}' (shipped, read-only)")
    shipped: bool
    model_class: str = Field(
        description="'paper' (eq. 9 as printed, world frame), 'paper_walk_frame' (eq. 9 in the stance-foot frame),"
        " 'feet_input' (that plus the feet input E2 s_k)"
    )
    sampling_period: float = Field(description="[s]")
    com_height: float = Field(description="[m]")
    n2: int
    fit: dict[str, float | int] = Field(
        description="held-out figures; held_out_ratio_rms (lower is better) is what promotion compares"
    )
    created: float | None = Field(description="when written [s since the epoch]; null for a shipped one")


class ModelVersionListed(ModelVersionOut):
    active: bool = Field(description="the model the engines use for its key")


class Promotion(BaseModel):
    version: str
    previous: str | None
    forced: bool
    reason: Literal["first", "promote"] = Field(
        description="'first': the first model of a key without any, promoted by its identification"
    )
    at: float


class ModelList(BaseModel):
    models: list[ModelVersionListed]
    history: dict[str, list[Promotion]] = Field(
        description="per robot, its promotions oldest first (rollback undoes the last)"
    )


class PromoteRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    version: Annotated[str, Field(max_length=64)] = Field(description="the version to make active, e.g. 'v3'")
    force: StrictBool = Field(False, description="promote even if its held-out fit does not beat the active model's")


class RollbackResult(BaseModel):
    active: ModelVersionOut | None = Field(
        description="the model now active for the key of the promotion undone (null: none)"
    )


class RobotListed(BaseModel):
    """A robot of GET /robots; one whose files are missing or broken is listed with the reason (no server path)."""

    name: str
    source: Literal["builtin", "file"] = Field(description="built into the service, or a robot file (robots/*.toml)")
    url: str = Field(description="its GET /robots/{name}")
    available: bool = Field(description="false: its files are missing or broken; its routes answer 503")
    reason: str | None = Field(None, description="why it is unavailable")


class SoleOut(BaseModel):
    length: float = Field(description="[m]")
    width: float = Field(description="[m]")
    center_x: float = Field(description="sole centre in the sole frame [m]")
    center_y: float = Field(description="[m]")


class QuadraticModelStatus(BaseModel):
    """Whether the robot's quadratic system is identified at the identification period, and which version the engines use."""

    identified: bool
    version: ModelVersionOut | None = Field(description="the active version (null: none)")
    fit_report: dict[str, Any] | None = Field(description="the active version's fit report (its provenance)")
    sampling_period: float = Field(description="the identification period Ts [s]")
    com_height: float = Field(description="[m]")
    n2: int | None = Field(None, description="the model's order (with a model)")
    error: str | None = Field(None, description="the store could not be read (the robot itself is fine)")
    identification_job: str | None = Field(description="the id of the identification job running for it (null: none)")


class RobotOut(BaseModel):
    """GET /robots/{name}: the robot's parameters the engines use, its joints and its model status."""

    model_config = ConfigDict(extra="allow")
    name: str
    source: Literal["builtin", "file"]
    mass: float = Field(description="[kg]")
    com_height: float = Field(description="[m]")
    foot_spacing: float = Field(description="distance between the sole frames standing [m]")
    step_height: float = Field(description="swing foot height [m]")
    sole: SoleOut
    step_limits: dict[str, float | None] = Field(description="engine.robots.params.StepLimits [m], [rad]")
    envelope: dict[str, float | None] = Field(
        description="engine.robots.params.Envelope [s], [m/s], [rad/s] (null: not bounded), every engine's"
    )
    engine_envelopes: dict[str, dict[str, float]] = Field(
        description="engines' own narrower bounds on this robot (the robot file's [envelope.<engine>]), by engine; "
        "a plan beyond one is refused for that engine only (422 plan_error naming the bound and the engine)"
    )
    max_samples: int
    joint_names: list[str]
    quadratic_model: QuadraticModelStatus
    urdf: str | None = Field(description="its GET /robots/{name}/urdf (null: no URDF in this build)")


class ViewerStatus(BaseModel):
    enabled: bool = Field(description="false: settings.viewer_enabled is off")
    port: int | None = Field(description="the viewer's port (null when off)")
    host: str | None = Field(
        None, description="settings.viewer_host: the host the page embeds it from (null: the page's choice)"
    )
    samples: int = Field(description="samples of the pattern shown last (0: none)")


class ViewerShown(BaseModel):
    """What POST /viewer/show drew."""

    samples: int
    duration: float = Field(description="[s]")
    robot: bool = Field(description="the robot's joint motion is drawn (the pattern has joints)")
    simulated_robot: bool = Field(description="the simulated motion is drawn too (the pattern has a simulation)")
    footsteps: int
    clients: int | None = Field(
        default=None, description="browsers connected to the viewer (a shared view; absent for a page's own view)"
    )
    connected: bool | None = Field(
        default=None, description="a page's own view (``session``): whether its browser is connected yet"
    )
    received: bool | None = Field(
        default=None,
        description="a page's own view, connected: its browser confirmed it holds the new scene before this answer",
    )
    timing: dict[str, float] | None = Field(
        default=None,
        description="a page's own view: [s] where drawing went (prepare, scene, received; wall and CPU time)",
    )
    url: str
    port: int


class ViewerFault(BaseModel):
    footstep: int = Field(description="the index of the footstep the last re-plan refused")
    message: str


class ViewerSession(BaseModel):
    """What a page's own 3-D view shows (GET /viewer/sessions/{key})."""

    key: str
    job: str | None = Field(description="the job whose pattern is shown (None before the first)")
    version: int = Field(description="bumped by every pattern shown")
    samples: int
    duration: float = Field(description="[s]")
    t: float = Field(description="the playback time [s]")
    k: int = Field(description="the playback sample")
    playing: bool
    speed: float = Field(description="playback speed, 1 = real time")
    follow: bool = Field(description="the camera follows the robot")
    footsteps: int
    fault: ViewerFault | None = Field(description="the footstep a re-plan refused, and why")


class JointsOut(BaseModel):
    names: list[str]
    q: list[list[float]] = Field(description="a row per sample, free flyer first as x, y, z, qx, qy, qz, qw")


class PatternOut(BaseModel):
    """The walking pattern (engine.pattern.Pattern.to_json; README "The pattern")."""

    model_config = ConfigDict(extra="allow")
    robot: str
    engine: str
    sampling_period: float = Field(description="Ts [s]")
    t: list[float] = Field(description="[s]")
    com: list[list[float]] = Field(description="[[x, y, z]] [m]")
    zmp_reference: list[list[float]] = Field(description="[[x, y]] [m]")
    zmp: list[list[float]] = Field(description="[[x, y]] the engine's model ZMP [m]")
    footsteps: list[FootstepOut]
    support_polygons: list[SupportPolygonOut]
    metrics: dict[str, Any]
    model: ModelVersionOut | None = Field(
        description="the identified model the engine used; null: the cart-table alone"
    )
    model_class: str | None = Field(None, description="the class of that model; null: the cart-table alone")
    zmp_multibody: list[list[float]] | None = Field(None, description="with include.multibody [m]")
    joints: JointsOut | None = Field(None, description="with include.joints")
    simulation: dict[str, Any] | None = Field(None, description="with include.simulation")


class PlanOut(BaseModel):
    """The timed footstep plan of POST /footsteps."""

    footsteps: list[FootstepOut]
    timing: dict[str, float] = Field(description="the phase durations [s]")
    sampling_period: float = Field(description="[s]")
    n_samples: int
    duration: float = Field(description="[s]")
    support_polygons: list[SupportPolygonOut]


class FitReport(BaseModel):
    """The result of an identification job: the fit report (engine.identification.run.identify)."""

    model_config = ConfigDict(extra="allow")
    robot: str
    sampling_period: float
    com_height: float
    dataset: dict[str, Any]
    model_version: ModelVersionOut = Field(
        description="the version written of the first class (active only if the robot had no model for its key)"
    )
    model_versions: dict[str, ModelVersionOut] | None = Field(
        None, description="every class's version written, by class (paper, paper_walk_frame, feet_input)"
    )


class BatchSummaryOut(BaseModel):
    """The result of a batch job: its data set's listing (engine.batch.runner.BatchSummary)."""

    model_config = ConfigDict(extra="allow")
    out: str = Field(description="the data set's folder (Parquet, hive-partitioned by engine)")
    rows: int
    done: int
    computed: int
    resumed: int
    failed: int
    by_engine: dict[str, int]
    by_verdict: dict[str, int]
    files: list[dict[str, Any]] = Field(description="the part files: path (in the folder), engine, rows, bytes")


class JobResult(RootModel[Union[PatternOut, FitReport, BatchSummaryOut]]):
    """A finished job's result: a pattern (walk job), a fit report (identification job) or a batch's listing."""

    model_config = ConfigDict(json_schema_extra=lambda s: s.update(oneOf=s.pop("anyOf")) if "anyOf" in s else None)
