"""What a batch is: its spec (JSON), and the tasks it expands to.

A spec is a JSON object (or a bare list, read as its ``walks``) with

- ``robot``: the robot's name or robot file (default "talos"): one robot per batch, so that a
  worker loads it once;
- either ``walks``: a list of ``POST /walks`` bodies (``footsteps`` or ``walk``, ``timing``,
  ``sampling_period``, ``engine``, ``options``, ``include``, ``model_class``), one task each;
- or ``generate``: ``{"count", "seed", "families", "sampling_period"}``, ``families`` being a list
  of names of the identification's families (engine.identification.dataset.FAMILIES) and/or
  of ``{"name", "steps": [lo, hi], "stride": [lo, hi], ...}`` objects (engine.batch.plans), walk
  i of family ``families[i % len(families)]``; with ``engines`` (a list, one task per walk and
  engine), ``include`` (as in /walks, or a list of part names), ``options`` (by engine name)
  and ``model_class``.

A spec that is not of this form is refused up front (ParameterError naming the field, e.g.
``walks[3].walk.steps``); a walk whose plan the robot cannot walk is not: it is a task that
carries its error, and becomes a row with that error.

Every task has a ``row`` number, its place in the expansion: the data set's key, the same in
every run of the same spec (engine.batch.runner resumes by it).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from engine.batch.plans import RANGE_KEYS, Family, draw_plan, known_family
from engine.engines import DEFAULT_ENGINE, ENGINES
from engine.errors import EngineError, ParameterError, PlanError
from engine.generate import INCLUDE
from engine.models.store import MODEL_CLASSES
from engine.planning.footsteps import FootstepPlan, Timing, footsteps_from_json, make_plan, plan_walk

MAX_WALKS = 1_000_000  # rows of one batch (a bound on a spec's expansion, not a target)
SPEC_KEYS = ("robot", "walks", "generate", "engines", "include", "options", "model_class")
BODY_KEYS = (
    "robot",
    "footsteps",
    "walk",
    "timing",
    "sampling_period",
    "engine",
    "options",
    "include",
    "model_class",
)
WALK_KEYS = ("steps", "stride", "width", "turn", "lateral")
TIMING_KEYS = ("single_support", "double_support", "initial_double_support", "final_double_support")
GENERATE_KEYS = ("count", "seed", "families", "sampling_period")


@dataclass(frozen=True)
class WalkTask:
    """One walk of a batch: what a worker receives (a plan, never a pattern).

    Attributes:
        row: the task's key in the data set (its place in the spec's expansion).
        walk: the walk's index (a generated walk computed by several engines has one per engine).
        engine: engine name.
        family: the generator family ("" for a listed walk).
        plan: the footstep plan, or None when it could not be made (``error``).
        options: the engine's options.
        include: the heavy parts (engine.generate.INCLUDE), implied ones added.
        model_class: the quadratic system's class, or None (the best by held-out fit).
        error: (error class, message, field) of a plan that could not be made, else None.
    """

    row: int
    walk: int
    engine: str
    family: str
    plan: FootstepPlan | None
    options: dict = field(default_factory=dict)
    include: tuple[str, ...] = ()
    model_class: str | None = None
    error: tuple[str, str, str | None] | None = None


@dataclass(frozen=True)
class Generator:
    """The generator part of a spec (module docstring)."""

    count: int
    seed: int
    families: tuple[Family, ...]
    sampling_period: float  # [s]
    engines: tuple[str, ...]
    include: tuple[str, ...]
    options: tuple[tuple[str, str], ...]  # (engine, its options as canonical JSON): hashable
    model_class: str | None


@dataclass(frozen=True)
class BatchSpec:
    """A checked batch spec: ``walks`` (canonical JSON of each body) or ``generator``.

    Attributes:
        robot: the robot's name or robot file.
        walks: the listed /walks bodies, as canonical JSON strings.
        generator: the generator, or None.
        source: the spec as given (JSON-ready), written into the data set's manifest.
    """

    robot: str
    walks: tuple[str, ...] = ()
    generator: Generator | None = None
    source: dict = field(default_factory=dict, compare=False)

    @property
    def size(self) -> int:
        """Rows of the batch."""
        if self.generator is not None:
            return self.generator.count * len(self.generator.engines)
        return len(self.walks)

    def digest(self) -> str:
        """SHA-256 of the canonical spec: a resumed data set must have been started by the same spec."""
        return hashlib.sha256(canonical(self.source).encode()).hexdigest()


def canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def load_spec(path: str | Path) -> BatchSpec:
    """The spec of a JSON file.

    Raises:
        ParameterError: unreadable, not JSON, or not a spec (the field named).
    """
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ParameterError(f"cannot read the batch spec {str(path)!r}: {exc.strerror}", field="spec") from None
    except json.JSONDecodeError as exc:
        raise ParameterError(f"the batch spec {str(path)!r} is not JSON: {exc}", field="spec") from None
    return parse_spec(data)


def parse_spec(data) -> BatchSpec:
    """The checked spec of its JSON form (module docstring).

    Raises:
        ParameterError: not a spec; ``field`` names where (``generate.families[2].stride``).
    """
    if isinstance(data, list):
        data = {"walks": data}
    if not isinstance(data, dict):
        raise ParameterError("a batch spec is a JSON object (or a list of /walks bodies)", field="spec")
    _known(data, SPEC_KEYS, "")
    robot = data.get("robot", "talos")
    if not isinstance(robot, str) or not robot:
        raise ParameterError("robot must be a robot name or robot file", field="robot")
    if ("walks" in data) == ("generate" in data):
        raise ParameterError("give exactly one of 'walks' (a list of /walks bodies) and 'generate'", field="walks")
    if "walks" in data:
        for key in ("engines", "include", "options", "model_class"):
            if key in data:
                raise ParameterError(f"{key!r} belongs to 'generate' specs: a listed walk names its own", field=key)
        walks = data["walks"]
        if not isinstance(walks, list) or not walks:
            raise ParameterError("walks must be a non-empty list of /walks bodies", field="walks")
        if len(walks) > MAX_WALKS:
            raise ParameterError(f"at most {MAX_WALKS} walks, got {len(walks)}", field="walks")
        bodies = tuple(canonical(_check_body(b, f"walks[{i}]", robot)) for i, b in enumerate(walks))
        return BatchSpec(robot, walks=bodies, source=data)
    return BatchSpec(robot, generator=_generator(data), source=data)


def _known(obj: dict, keys: tuple[str, ...], where: str) -> None:
    for k in obj:
        if k not in keys:
            at = f"{where}.{k}" if where else str(k)
            raise ParameterError(f"unknown key {k!r}; known: {', '.join(keys)}", field=at)


def _number(v, where: str, *, integer: bool = False, low: float | None = None) -> float:
    ok = isinstance(v, int) if integer else isinstance(v, (int, float))
    if isinstance(v, bool) or not ok or v != v or v in (float("inf"), float("-inf")):
        raise ParameterError(
            f"{where} must be {'an integer' if integer else 'a finite number'}, got {v!r}", field=where
        )
    if low is not None and v < low:
        raise ParameterError(f"{where} must be at least {low:g}, got {v}", field=where)
    return v


def _object(v, where: str) -> dict:
    if not isinstance(v, dict):
        raise ParameterError(f"{where} must be an object", field=where)
    return v


def _engine(v, where: str) -> str:
    if v not in ENGINES:
        raise ParameterError(f"unknown engine {v!r}; known: {', '.join(ENGINES)}", field=where)
    return v


def _model_class(v, where: str) -> str | None:
    if v is not None and v not in MODEL_CLASSES:
        raise ParameterError(f"unknown model class {v!r}; known: {', '.join(MODEL_CLASSES)}", field=where)
    return v


def _include(v, where: str) -> tuple[str, ...]:
    """The parts as engine.generate takes them: {joints, multibody, simulation} booleans or a list of names."""
    if isinstance(v, dict):
        _known(v, INCLUDE, where)
        for k, b in v.items():
            if not isinstance(b, bool):
                raise ParameterError(f"{where}.{k} must be true or false", field=f"{where}.{k}")
        names = {k for k, b in v.items() if b}
    elif isinstance(v, list):
        for i, k in enumerate(v):
            if k not in INCLUDE:
                raise ParameterError(f"unknown part {k!r}; known: {', '.join(INCLUDE)}", field=f"{where}[{i}]")
        names = set(v)
    else:
        raise ParameterError("include must be an object of booleans or a list of part names", field=where)
    if names & {"multibody", "simulation"}:
        names.add("joints")  # both parts are of the whole-body motion (as POST /walks)
    return tuple(k for k in INCLUDE if k in names)


def _options(v, where: str) -> dict:
    v = _object(v, where)
    for k, x in v.items():
        if not isinstance(x, (bool, int, float, str, list)):
            raise ParameterError(f"{where}.{k} must be a number, a boolean, a string or a list", field=f"{where}.{k}")
        # a spec file's NaN / Infinity (json.loads takes them) is no option value: refused here, not by canonical()
        if any(isinstance(e, float) and not math.isfinite(e) for e in (x if isinstance(x, list) else [x])):
            raise ParameterError(f"{where}.{k} must be finite, got {x!r}", field=f"{where}.{k}")
    return v


def _check_body(body, where: str, robot: str) -> dict:
    """A /walks body's form (types, known keys; its plan is made with the robot, in :func:`tasks`)."""
    body = _object(body, where)
    _known(body, BODY_KEYS, where)
    if body.get("robot", robot) != robot:
        raise ParameterError(
            f"a batch has one robot ({robot!r}); this walk names {body['robot']!r}", field=f"{where}.robot"
        )
    if ("footsteps" in body) == ("walk" in body):
        raise ParameterError("give exactly one of 'footsteps' and 'walk'", field=f"{where}.walk")
    if "walk" in body:
        w = _object(body["walk"], f"{where}.walk")
        _known(w, WALK_KEYS, f"{where}.walk")
        if "steps" not in w:
            raise ParameterError("walk.steps is missing", field=f"{where}.walk.steps")
        _number(w["steps"], f"{where}.walk.steps", integer=True, low=1)
        for k in WALK_KEYS[1:]:
            if k in w and not (k == "width" and w[k] is None):
                _number(w[k], f"{where}.walk.{k}")
    else:
        try:
            footsteps_from_json(body["footsteps"])
        except PlanError as exc:
            raise ParameterError(exc.message, field=f"{where}.{exc.field}") from None
    if "timing" in body:
        t = _object(body["timing"], f"{where}.timing")
        _known(t, TIMING_KEYS, f"{where}.timing")
        for k, x in t.items():
            _number(x, f"{where}.timing.{k}", low=0)
    if "sampling_period" in body:
        _number(body["sampling_period"], f"{where}.sampling_period", low=1e-4)
    _engine(body.get("engine", DEFAULT_ENGINE), f"{where}.engine")
    _options(body.get("options", {}), f"{where}.options")
    _include(body.get("include", {}), f"{where}.include")
    _model_class(body.get("model_class"), f"{where}.model_class")
    return body


def _generator(data: dict) -> Generator:
    g = _object(data["generate"], "generate")
    _known(g, GENERATE_KEYS, "generate")
    if "count" not in g:
        raise ParameterError("generate.count is missing", field="generate.count")
    count = int(_number(g["count"], "generate.count", integer=True, low=1))
    seed = int(_number(g.get("seed", 0), "generate.seed", integer=True, low=0))
    ts = float(_number(g.get("sampling_period", 0.005), "generate.sampling_period", low=1e-4))
    fams = g.get("families", ["forward_slow", "forward_fast", "backward", "sideways", "turn_in_place", "mixed"])
    if not isinstance(fams, list) or not fams:
        raise ParameterError("generate.families must be a non-empty list", field="generate.families")
    families = tuple(_family(f, f"generate.families[{i}]") for i, f in enumerate(fams))
    engines = data.get("engines", [DEFAULT_ENGINE])
    if not isinstance(engines, list) or not engines or len(set(engines)) != len(engines):
        raise ParameterError("engines must be a non-empty list of distinct engine names", field="engines")
    engines = tuple(_engine(e, f"engines[{i}]") for i, e in enumerate(engines))
    if count * len(engines) > MAX_WALKS:
        raise ParameterError(f"at most {MAX_WALKS} rows, got {count} x {len(engines)} engines", field="generate.count")
    options = _object(data.get("options", {}), "options")
    for e, o in options.items():
        if e not in engines:
            raise ParameterError(f"options for {e!r}, which is not one of the engines", field=f"options.{e}")
        _options(o, f"options.{e}")
    return Generator(
        count,
        seed,
        families,
        ts,
        engines,
        _include(data.get("include", {}), "include"),
        tuple((e, canonical(options[e])) for e in engines if e in options),
        _model_class(data.get("model_class"), "model_class"),
    )


def _family(f, where: str) -> Family:
    if isinstance(f, str):
        if not known_family(f):
            raise ParameterError(f"unknown family {f!r}: give its ranges as an object with a 'name'", field=where)
        return Family(f)
    f = _object(f, where)
    _known(f, ("name", *RANGE_KEYS), where)
    name = f.get("name")
    if not isinstance(name, str) or not name:
        raise ParameterError("a family needs a 'name'", field=f"{where}.name")
    ranges = []
    for k in RANGE_KEYS:
        if k not in f:
            continue
        v = f[k]
        if isinstance(v, list) and len(v) == 2:
            lo, hi = v
        elif isinstance(v, list):
            raise ParameterError(f"{where}.{k} must be a number or a [low, high] pair", field=f"{where}.{k}")
        else:
            lo = hi = v
        lo = _number(lo, f"{where}.{k}", integer=k == "steps", low=1 if k == "steps" else None)
        hi = _number(hi, f"{where}.{k}", integer=k == "steps", low=1 if k == "steps" else None)
        if hi < lo:
            raise ParameterError(f"{where}.{k}: the range's high end is below its low end", field=f"{where}.{k}")
        ranges.append((k, (float(lo), float(hi))))
    if not ranges and not known_family(name):
        raise ParameterError(f"family {name!r} is not a known family and gives no ranges", field=f"{where}.name")
    return Family(name, tuple(ranges))


def tasks(spec: BatchSpec, params) -> list[WalkTask]:
    """Every task of ``spec`` in row order, the plans made (or their errors) for robot ``params``."""
    if spec.generator is None:
        return [_body_task(i, json.loads(b), params) for i, b in enumerate(spec.walks)]
    g = spec.generator
    options = {e: json.loads(o) for e, o in g.options}
    out = []
    for i in range(g.count):
        fam = g.families[i % len(g.families)]
        plan, error = None, None
        try:
            plan = draw_plan(fam, params, g.seed, i, g.sampling_period)
        except EngineError as exc:
            error = error_of(exc)
        for j, e in enumerate(g.engines):
            out.append(
                WalkTask(
                    i * len(g.engines) + j, i, e, fam.name, plan, options.get(e, {}), g.include, g.model_class, error
                )
            )
    return out


def error_of(exc: BaseException) -> tuple[str, str, str | None]:
    """(error class, message, field) of a failed walk: what its row carries."""
    if isinstance(exc, EngineError):
        return (type(exc).__name__, exc.message, exc.field)
    return (type(exc).__name__, str(exc), None)


def _body_task(i: int, body: dict, params) -> WalkTask:
    engine = body.get("engine", DEFAULT_ENGINE)
    t = body.get("timing", {})
    base = Timing()
    timing = Timing(**{k: float(t.get(k, getattr(base, k))) for k in TIMING_KEYS})
    ts = float(body.get("sampling_period", 0.005))
    plan, error = None, None
    try:
        if "footsteps" in body:
            plan = make_plan(
                footsteps_from_json(body["footsteps"]),
                params,
                timing,
                ts,
                engine=engine if isinstance(engine, str) else None,
            )
        else:
            w = body["walk"]
            plan = plan_walk(
                params,
                int(w["steps"]),
                float(w.get("stride", 0.2)),
                w.get("width"),
                float(w.get("turn", 0.0)),
                float(w.get("lateral", 0.0)),
                timing,
                ts,
                engine=engine if isinstance(engine, str) else None,  # the engine's own envelope too
            )
    except EngineError as exc:
        error = error_of(exc)
    return WalkTask(
        i,
        i,
        engine,
        "",
        plan,
        dict(body.get("options", {})),
        _include(body.get("include", {}), "include"),
        body.get("model_class"),
        error,
    )
