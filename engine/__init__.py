"""quadgait's engine: dynamically stable walking patterns with the quadratic system model.

Suleiman et al., "Generating Dynamically Stable Walking Patterns for Humanoid Robots Using
Quadratic System Model": a footstep plan goes through the timeline (ZMP reference, support
polygons) to an engine (``cart_table``, the paper's ``offline``, ``online1``, ``online2``), then
optionally to whole-body IK, the multi-body ZMP and a MuJoCo walk::

    import engine

    robot = engine.load_robot("talos")
    plan = engine.plan_walk(robot.params, steps=4, stride=0.2)
    pattern = engine.generate(plan, robot, "online1", include={"multibody"})
    pattern.metrics["multibody_zmp_error_max"]  # [m]

Every error is an :class:`EngineError` carrying its evidence.

``engine.generate`` is the function, as in pink's ``__init__`` (its module is
``sys.modules["engine.generate"]``): it is imported here, so that it is bound after the
submodule of the same name. The robot registry's names are imported on first use: they
load pinocchio, which a plan or a cart-table pattern does not need.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from engine.engines import ENGINES, get_engine
from engine.errors import (
    CancelledError,
    ConvergenceError,
    EngineError,
    IKError,
    ModelError,
    ModelNotIdentifiedError,
    ParameterError,
    PlanError,
    RobotError,
    UnknownEngineError,
    UnknownRobotError,
)
from engine.generate import generate
from engine.pattern import Joints, Pattern
from engine.planning.footsteps import Footstep, FootstepPlan, Timing, footsteps_from_json, make_plan, plan_walk
from engine.robots.params import TALOS, RobotParameters, SoleRectangle, StepLimits

if TYPE_CHECKING:  # at run time, __getattr__ imports them on first use
    from engine.robots.registry import load_robot, robot_names
    from engine.robots.robot import Robot

_LAZY = {"load_robot": "engine.robots.registry", "robot_names": "engine.robots.registry", "Robot": "engine.robots.robot"}

__all__ = [
    # the pipeline
    "generate",
    "Pattern",
    "Joints",
    # robots
    "load_robot",
    "robot_names",
    "Robot",
    "RobotParameters",
    "SoleRectangle",
    "StepLimits",
    "TALOS",
    # plans
    "Footstep",
    "FootstepPlan",
    "Timing",
    "make_plan",
    "plan_walk",
    "footsteps_from_json",
    # engines
    "ENGINES",
    "get_engine",
    # errors
    "EngineError",
    "PlanError",
    "ParameterError",
    "ModelError",
    "ModelNotIdentifiedError",
    "RobotError",
    "UnknownRobotError",
    "UnknownEngineError",
    "IKError",
    "ConvergenceError",
    "CancelledError",
]


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'engine' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once imported, a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
