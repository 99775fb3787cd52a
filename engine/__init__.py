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

Every error is an :class:`EngineError` carrying its evidence. The names below are imported on
first use (``import engine.errors`` must not pay for pinocchio, scipy.signal and MuJoCo).
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

# name -> the module that defines it
_EXPORTS = {
    # the pipeline
    "generate": "engine.generate",
    "Pattern": "engine.pattern",
    "Joints": "engine.pattern",
    # robots
    "load_robot": "engine.robots.registry",
    "robot_names": "engine.robots.registry",
    "Robot": "engine.robots.robot",
    "RobotParameters": "engine.robots.params",
    "SoleRectangle": "engine.robots.params",
    "StepLimits": "engine.robots.params",
    "TALOS": "engine.robots.params",
    # plans
    "Footstep": "engine.planning.footsteps",
    "FootstepPlan": "engine.planning.footsteps",
    "Timing": "engine.planning.footsteps",
    "make_plan": "engine.planning.footsteps",
    "plan_walk": "engine.planning.footsteps",
    "footsteps_from_json": "engine.planning.footsteps",
    # engines
    "ENGINES": "engine.engines",
    "get_engine": "engine.engines",
    "Engine": "engine.engines.base",
    "OnlineEngine": "engine.engines.base",
    "Stepper": "engine.engines.base",
    # errors
    "EngineError": "engine.errors",
    "PlanError": "engine.errors",
    "ParameterError": "engine.errors",
    "OptionError": "engine.errors",
    "ModelError": "engine.errors",
    "ModelNotIdentifiedError": "engine.errors",
    "RobotError": "engine.errors",
    "UnknownRobotError": "engine.errors",
    "UnknownEngineError": "engine.errors",
    "IKError": "engine.errors",
    "ConvergenceError": "engine.errors",
    "CancelledError": "engine.errors",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'engine' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # once imported, a plain attribute
    return value


class _FrontDoor(types.ModuleType):
    """The package keeps its exported objects when a submodule of the same name loads.

    ``engine.generate`` is both a module and the function it defines; the import system sets a
    package attribute to each submodule it loads, which would replace the function by its module
    whenever ``engine.generate`` is imported before the name is first read.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if isinstance(value, types.ModuleType) and _EXPORTS.get(name) == value.__name__:
            value = getattr(value, name)
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _FrontDoor


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


if TYPE_CHECKING:  # what type checkers and IDEs read; at run time __getattr__ imports them
    from engine.engines import ENGINES, get_engine
    from engine.engines.base import Engine, OnlineEngine, Stepper
    from engine.errors import (
        CancelledError,
        ConvergenceError,
        EngineError,
        IKError,
        ModelError,
        ModelNotIdentifiedError,
        OptionError,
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
    from engine.robots.registry import load_robot, robot_names
    from engine.robots.robot import Robot
