"""The service's side of the model store: which model a walk uses, what it lacks, what /robots shows.

The service owns one :class:`engine.models.store.ModelStore` (built by app.main with
``settings.model_store()``); a walk's model is looked up once, when the request is prepared, and
goes to the worker with the walk, so the pattern names the version it was computed with.
"""

from __future__ import annotations

import inspect
import logging
import math

from engine.errors import ModelError, ModelNotIdentifiedError
from engine.models.store import ModelStore, StoredModel
from engine.robots.params import RobotParameters

log = logging.getLogger("quadgait.models")


def identification_period() -> float:
    """Ts [s] engine.identification identifies at: the period its random plans are drawn at."""
    from engine.identification.dataset import random_plan

    return float(inspect.signature(random_plan).parameters["sampling_period"].default)


def needs_model(engine: str) -> bool:
    from engine.engines import get_engine

    return get_engine(engine).needs_model


class ModelMissing(ModelNotIdentifiedError):
    """ModelNotIdentifiedError with the service's way out: a job (never a synchronous identification: it takes minutes)."""

    def __init__(
        self,
        name: str,
        params: RobotParameters,
        sampling_period: float,
        first_use: bool = True,
        model_class: str | None = None,
    ) -> None:
        super().__init__(params.name, sampling_period, params.com_height, model_class)
        self.catalog_name = name
        self.identifiable = math.isclose(sampling_period, identification_period(), rel_tol=1e-9)
        self.first_use = first_use and self.identifiable
        if self.identifiable:
            self.message += f'; here: an identification job, POST /api/v1/jobs with {{"kind": "identify", "robot": "{name}"}} and the admin token'
            if self.first_use:
                self.message += ", or POST /api/v1/jobs with this same body (a walk job identifies a robot without any model first, then computes the walk)"
        else:
            self.message += f"; this service identifies at Ts = {identification_period():g} s only"

    def evidence(self) -> dict:
        out = super().evidence()
        if self.identifiable:
            out["jobs"] = "/api/v1/jobs"
            out["identify_body"] = {"kind": "identify", "robot": self.catalog_name}
        return out


def active_model(
    store: ModelStore, engine: str, params: RobotParameters, sampling_period: float, model_class: str | None = None
) -> StoredModel | None:
    """The model a walk of ``engine`` uses (None: the engine needs none, or the robot has none for this key).

    ``model_class`` None: the robot's class with the best held-out fit.
    """
    if not needs_model(engine):
        return None
    return store.active(params.name, sampling_period, params.com_height, model_class)


def model_status(robot, store: ModelStore) -> dict:
    """Whether the robot's quadratic system is identified at the identification period: its active version and fit report.

    ``identified`` is what the engines will find; ``version`` names it (no server path);
    ``fit_report`` is its provenance (the report written by the identification).
    """
    p = robot.params
    ts = identification_period()
    out: dict = {
        "identified": False,
        "version": None,
        "fit_report": None,
        "sampling_period": ts,
        "com_height": p.com_height,
    }
    try:
        s = store.active(p.name, ts, p.com_height)
    except ModelError as exc:  # a broken store must not break GET /robots/{name}
        log.warning("quadratic model of %s: %s", p.name, exc)
        return {**out, "error": exc.message}
    if s is not None:
        out.update(identified=True, version=s.info.to_json(), fit_report=s.model.provenance, n2=s.model.n2)
    return out
