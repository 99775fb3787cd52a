"""From a validated request body to what the engine is called with, under the service's limits."""

from __future__ import annotations

import asyncio
from dataclasses import asdict, dataclass
from functools import cached_property

from app.models import ModelMissing, active_model, needs_model
from app.plans import PlanSpec, WalkCommand
from app.robots import RobotCatalog
from app.worker import Paths
from app.schemas import PlanRequest, WalkRequest
from app.settings import Settings
from engine.engines import DEFAULT_ENGINE, get_engine
from engine.engines.options import BASIS_SIZE, PREVIEW_SECONDS, option_bounds
from engine.errors import OptionError, ParameterError, PlanError
from engine.models.store import ModelStore, StoredModel
from engine.planning.footsteps import FootstepPlan
from engine.robots.registry import Robot


def default_engine() -> str:
    """The engine of a request that names none."""
    return DEFAULT_ENGINE


def is_online(engine_name: str) -> bool:
    return get_engine(engine_name).online


def service_limits(engine: str, settings: Settings) -> dict[str, tuple[str, float]]:
    """The service's own upper limits on an engine's options: {option: (setting, limit)}, for
    the options whose declared bounds name a cost the service bounds (engine.engines.options)."""
    by_cost = {
        PREVIEW_SECONDS: ("max_preview_seconds", settings.max_preview_seconds),
        BASIS_SIZE: ("max_basis_size", settings.max_basis_size),
    }
    return {
        name: by_cost[b.cost] for name, b in option_bounds(get_engine(engine).options_type).items() if b.cost in by_cost
    }


@dataclass(frozen=True)
class Prepared:
    """A request checked and turned into engine inputs (its plan built when first asked, see app.plans)."""

    robot_name: str
    robot_key: str
    robot: Robot
    spec: PlanSpec
    engine: str
    options: dict
    include: tuple[str, ...]
    model: StoredModel | None = None  # the engine's quadratic system, as active when the request came
    model_class: str | None = None  # the class asked for (None: the best by held-out fit)

    @property
    def params(self):
        return self.robot.params

    @cached_property
    def plan(self) -> FootstepPlan:
        """The validated plan, inside the engine's own envelope too (PlanError if it is not feasible)."""
        return self.spec.build(self.params, self.engine)

    @property
    def sampling_period(self) -> float:
        return self.spec.sampling_period

    def missing(self, first_use: bool = True) -> ModelMissing | None:
        """The error of an engine that needs a model the robot lacks, or None."""
        if self.model is not None or not needs_model(self.engine):
            return None
        return ModelMissing(self.robot_name, self.params, self.sampling_period, first_use, self.model_class)

    def worker_args(self, settings: Settings, seq: int | None = None) -> tuple:
        """The arguments of app.worker.compute_walk, with the folders of ``settings``: the plan if
        it is built, else its spec (the worker builds it)."""
        return (
            self.robot_key,
            Paths.of(settings),
            self.__dict__.get("plan", self.spec),
            self.engine,
            self.options,
            self.include,
            self.model,
            seq,
        )  # seq last: the pool's token


async def robot_of(catalog: RobotCatalog, name: str):
    """The loaded robot; off the event loop the first time (loading a URDF takes ~0.5 s)."""
    catalog.key(name)  # UnknownRobotError before any loading
    if catalog.is_loaded(name):
        return catalog.get(name)
    return await asyncio.to_thread(catalog.get, name)


def check_steps(n_footsteps: int | None, walk_steps: int | None, settings: Settings) -> None:
    if walk_steps is not None and walk_steps > settings.max_steps:
        raise PlanError(f"walk.steps must be at most {settings.max_steps}, got {walk_steps}", field="walk.steps")
    if n_footsteps is not None and n_footsteps - 2 > settings.max_steps:
        raise PlanError(
            f"at most {settings.max_steps} steps ({settings.max_steps + 2} footsteps), got {n_footsteps} footsteps",
            field="footsteps",
        )


def plan_spec(req: PlanRequest, settings: Settings) -> PlanSpec:
    """The plan a request asks for, its step count checked against the service's limit."""
    check_steps(
        len(req.footsteps) if req.footsteps is not None else None, req.walk.steps if req.walk else None, settings
    )
    w = req.walk
    return PlanSpec(
        tuple(f.to_engine() for f in req.footsteps) if req.footsteps is not None else None,
        WalkCommand(w.steps, w.stride, w.width, w.turn, w.lateral) if w is not None else None,
        req.timing.to_engine(),
        float(req.sampling_period),
        settings.max_samples,
    )


def build_plan(req: PlanRequest, params, settings: Settings) -> FootstepPlan:
    return plan_spec(req, settings).build(params)


def check_options(engine: str, options: dict, settings: Settings) -> dict:
    """The engine's options checked against their declared bounds, and against the service's
    limits on the options that declare a cost (the engine's own defaults are within them)."""
    eng = get_engine(engine)
    try:
        opts = eng.make_options(options)
    except (TypeError, ValueError) as exc:
        raise ParameterError(f"invalid engine options: {exc}", field="options") from None
    bounds, values = option_bounds(eng.options_type), asdict(opts)
    for name, (setting, limit) in service_limits(engine, settings).items():
        v = values[name]
        if name in options and v is not None and v > limit:
            unit = f" {bounds[name].unit}" if bounds[name].unit else ""
            raise OptionError(
                name,
                f"option {name} = {v} is more than the service's limit of {limit}{unit} (setting {setting})",
                bound=f"at most {limit}{unit}",
                maximum=limit,
                setting=setting,
            )
    return dict(options)


async def prepare(
    req: WalkRequest,
    catalog: RobotCatalog,
    settings: Settings,
    models: ModelStore,
    *,
    require_model: bool = True,
    build: bool = True,
) -> Prepared:
    """The engine inputs of ``req``, with the active model of ``models`` the engine needs; with ``require_model``,
    a ModelNotIdentifiedError (409) up front when the robot lacks it (POST /jobs identifies it instead).
    With ``build`` the plan is built (and a PlanError raised) now; without, by the worker (app.plans)."""
    engine = req.engine if req.engine is not None else default_engine()
    get_engine(engine)  # UnknownEngineError with the known names
    robot = await robot_of(catalog, req.robot)
    options = check_options(engine, req.options, settings)
    include = req.include.flags()
    spec = plan_spec(req, settings)
    model = active_model(
        models, engine, robot.params, spec.sampling_period, req.model_class
    )  # files parsed once per change (ModelStore caches)
    prep = Prepared(req.robot, catalog.key(req.robot), robot, spec, engine, options, include, model, req.model_class)
    if build:
        prep.plan  # noqa: B018 - built now: its PlanError is the answer
    missing = prep.missing(settings.identify_on_first_use)
    if require_model and missing is not None:
        prep.plan  # noqa: B018 - a plan at fault is named first (422), then the missing model (409)
        raise missing
    return prep
