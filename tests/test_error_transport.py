"""Engine errors pickle with their evidence, cross the worker process boundary as themselves,
and are answered by class in one place (app.errors.HTTP)."""

from __future__ import annotations

import importlib
import pickle
import pkgutil
from pathlib import Path

import pytest

import app
import engine
from app.api.deps import outcome
from app.errors import HTTP, answer_of, error_body
from app.failures import MemoryLimitError, WorkerLostError
from app.models import ModelMissing
from app.pool import WorkerPool
from app.robots import RobotUnavailable
from app.worker import Paths, compute_walk
from engine.errors import (
    CancelledError,
    ConvergenceError,
    DivergenceError,
    EngineError,
    EnvelopeError,
    ExportError,
    IKError,
    ModelError,
    ModelNameError,
    ModelNotIdentifiedError,
    OptionError,
    ParameterError,
    PlanError,
    PromotionRefusedError,
    RobotError,
    UnknownEngineError,
    UnknownModelVersionError,
    UnknownRobotError,
)
from engine.planning.footsteps import plan_walk
from engine.robots.params import TALOS

GUARD = 60.0  # [s] a hang guard, never a timing assertion

# one instance of every EngineError class, with evidence set (a new class must be added here)
EXAMPLES = [
    EngineError("root", field="x"),
    PlanError("footstep 3 is too far", field="footsteps[3]", footstep=3),
    EnvelopeError(
        "footsteps[3] swings at 0.833 m/s, faster than the 0.75 m/s (max_swing_speed) of the cart_table engine's envelope",
        bound="max_swing_speed",
        limit=0.75,
        value=0.833,
        unit="m/s",
        field="footsteps[3]",
        footstep=3,
        engine="cart_table",
    ),
    ParameterError("bad weight", field="options"),
    OptionError("qe", "option qe must be a number in [1, 2], got 3", bound="a number in [1, 2]", minimum=1, maximum=2),
    ModelError("bad matrix"),
    ModelNameError("robot name 'a b' cannot name a model folder"),
    ModelNotIdentifiedError("talos", 0.005, 0.8),
    UnknownModelVersionError("talos", "v9"),
    PromotionRefusedError("talos", "v2", "v1", 0.3, 0.2),
    RobotError("no frames"),
    UnknownRobotError("nao", ["talos"]),
    UnknownEngineError("fast", ["cart_table", "online1"]),
    IKError("not reached", sample=12, residual=0.01, footstep=2),
    ConvergenceError("no convergence", residual=1e-3, iterations=30),
    DivergenceError("online1", "talos feet_input shipped", 412, 0.12, 0.1),
    DivergenceError("online2", "talos paper shipped", 7, float("nan"), 0.1),
    CancelledError("stopped"),
    ExportError("no joints", format="joints.csv", part="joints"),
    RobotUnavailable("g1", "g1.urdf is missing"),
    ModelMissing("talos", TALOS, 0.005),
    WorkerLostError(-9, 3),
    MemoryLimitError(2**30),
]


def example(cls: type) -> EngineError:
    """The example of class ``cls``."""
    return next(e for e in EXAMPLES if type(e) is cls)


def subclasses(cls: type) -> set[type]:
    out = {cls}
    for c in cls.__subclasses__():
        out |= subclasses(c)
    return out


def every_error_class() -> set[type]:
    """EngineError and its subclasses in every module of engine and app (imported to be seen)."""
    for pkg in (engine, app):
        for m in pkgutil.walk_packages(pkg.__path__, pkg.__name__ + "."):
            importlib.import_module(m.name)
    return {c for c in subclasses(EngineError) if not c.__module__.startswith("tests")}


def test_every_engine_error_class_has_an_example():
    public = {c for c in every_error_class() if not c.__name__.startswith("_")}
    assert public == {type(e) for e in EXAMPLES}


@pytest.mark.parametrize("exc", EXAMPLES, ids=lambda e: type(e).__name__)
def test_every_engine_error_survives_pickling_with_its_evidence(exc):
    back = pickle.loads(pickle.dumps(exc))
    assert type(back) is type(exc) and str(back) == str(exc) and back.message == exc.message
    assert back.field == exc.field and back.evidence() == exc.evidence()
    assert vars(back) == vars(exc)


@pytest.mark.parametrize("exc", EXAMPLES, ids=lambda e: type(e).__name__)
def test_status_by_class(exc):
    """The status is the first class of the error's MRO in the table; the body keeps the evidence."""
    status, body = error_body(exc, "rid")
    listed = next((c for c in type(exc).__mro__ if c in HTTP), None)
    if listed is None:
        assert status == 500 and body == {"detail": "internal server error", "request_id": "rid"}
        return
    assert status == HTTP[listed].status and answer_of(exc) is HTTP[listed]
    if status == 422:
        assert body["detail"][0]["msg"] == exc.message and body["detail"][0]["type"] == HTTP[listed].type
    else:
        assert body["detail"] == exc.message
    if HTTP[listed].evidence:
        ev = {k: v for k, v in exc.evidence().items()}
        assert {k: body[k] for k in ev} == ev


def test_the_subclasses_that_the_service_answers_as_their_parent():
    assert error_body(ModelMissing("talos", TALOS, 0.005), "r")[0] == 409
    status, body = error_body(example(EnvelopeError), "r")  # a PlanError: a PlanError with the bound and the engine
    assert (
        status == 422
        and body["detail"][0]["type"] == "plan_error"
        and body["detail"][0]["loc"] == ["body", "footsteps", 3]
    )
    assert (body["bound"], body["limit"], body["engine"]) == ("max_swing_speed", 0.75, "cart_table")
    assert error_body(example(OptionError), "r")[1]["detail"][0]["type"] == "parameter_error"
    assert error_body(RobotError("broken"), "r")[0] == 500
    assert error_body(UnknownRobotError("nao", ["talos"]), "r")[0] == 404


def test_export_and_model_name_errors_are_answered_by_class_where_they_are_raised(client):
    """Issue 15: no route catches them to answer itself; the one table does (a 422 on the query's format,
    a 404 for a robot name that names no model folder, while a broken model file stays a 500)."""
    status, body = error_body(ExportError("no joints", format="joints.csv", part="joints"), "r")
    assert status == 422 and body["detail"][0]["loc"] == ["query", "format"] and body["part"] == "joints"
    assert error_body(ModelNameError("bad"), "r") == (404, {"detail": "bad"})
    assert error_body(ModelError("bad matrix"), "r")[0] == 500
    r = client.get("/api/v1/models", params={"robot": "a b"})
    assert r.status_code == 404 and "cannot name a model folder" in r.json()["detail"]
    for route in ("exports.py", "models.py"):
        src = (Path(app.__file__).parent / "api" / route).read_text()
        assert "except ExportError" not in src and "except ModelError" not in src and "HTTPException(" not in src


def test_an_engine_error_comes_back_from_a_worker_process_as_itself():
    """An option out of bounds raised inside a spawned worker arrives as the OptionError, with its evidence."""
    pool = WorkerPool("process", 1, queue_bound=2)
    pool.start()
    try:
        plan = plan_walk(TALOS, 1)
        fut = pool.submit_task(compute_walk, "talos", Paths(), plan, "cart_table", {"qe": -1.0}, (), None, None)
        kind, exc = fut.result(GUARD)
        assert kind == "error" and type(exc) is OptionError
        assert exc.option == "qe" and exc.field == "options.qe" and exc.minimum == 1e-12
        with pytest.raises(OptionError):
            outcome((kind, exc))
        status, body = error_body(exc, "rid")
        assert status == 422 and body["option"] == "qe" and body["detail"][0]["loc"] == ["body", "options", "qe"]
    finally:
        pool.shutdown()
