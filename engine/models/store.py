"""Where identified quadratic systems are kept, and how an engine finds the one it needs.

A model is valid for one robot, sampling period and CoM height. Two places are searched,
in this order: the model folder (``QUADGAIT_MODEL_DIR``, default ``~/.cache/quadgait/models``;
``quadgait identify`` writes there) and the models shipped inside the package
(``engine/data``, produced by the same command). File name: ``{robot}_ts{Ts in us}_quadratic.json``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

from engine.errors import ModelNotIdentifiedError
from engine.models.quadratic import QuadraticSystem

# [m] a model identified at a CoM height this close serves (the robot file's measured height
# and the built-in parameters round differently); further off, the cart-table block differs
COM_HEIGHT_TOL = 1e-3
PACKAGE_DIR = Path(__file__).resolve().parent.parent / "data"


def default_model_dir() -> Path:
    """The writable model folder (``QUADGAIT_MODEL_DIR`` or ``~/.cache/quadgait/models``)."""
    env = os.environ.get("QUADGAIT_MODEL_DIR")
    return Path(env) if env else Path.home() / ".cache" / "quadgait" / "models"


def model_filename(robot: str, sampling_period: float) -> str:
    return f"{robot}_ts{int(round(sampling_period * 1e6))}_quadratic.json"


def search_dirs(model_dir: str | Path | None = None) -> list[Path]:
    return [Path(model_dir) if model_dir is not None else default_model_dir(), PACKAGE_DIR]


def find_model(robot: str, sampling_period: float, com_height: float, model_dir: str | Path | None = None) -> QuadraticSystem | None:
    """The identified model of ``robot`` at this period and CoM height, or None.

    A file whose period differs from the one asked for, or whose CoM height differs by more
    than COM_HEIGHT_TOL, is not used: the second block was identified for that
    discretisation and that cart-table.
    """
    for d in search_dirs(model_dir):
        path = d / model_filename(robot, sampling_period)
        if not path.is_file():
            continue
        model = QuadraticSystem.load(path)
        if math.isclose(model.sampling_period, sampling_period, rel_tol=1e-9) and abs(model.com_height - com_height) <= COM_HEIGHT_TOL:
            return model
    return None


def require_model(robot: str, sampling_period: float, com_height: float, model_dir: str | Path | None = None) -> QuadraticSystem:
    """:func:`find_model`, or a ModelNotIdentifiedError that says how to get one."""
    model = find_model(robot, sampling_period, com_height, model_dir)
    if model is None:
        raise ModelNotIdentifiedError(robot, sampling_period, com_height)
    return model
