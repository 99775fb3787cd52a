"""What the three engines of the quadratic system share: the model check and its walk frame.

Every quadratic engine is built around an identified :class:`QuadraticSystem` (eq. 9). The
CoM is always the X1 part of that system driven by the engine's input (the paper's last
sentences of III-A and III-B), and the ZMP an engine reports is the quadratic system's,
C1 X1 + C2 X2, simulated in full: that is what the engine claims the robot's ZMP will be.
"""

from __future__ import annotations

from engine.errors import ModelError
from engine.models.quadratic import QuadraticSystem
from engine.models.store import COM_HEIGHT_TOL
from engine.models.walk_frame import WalkFrame, walk_frame
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters


def check_model(model: QuadraticSystem | None, robot: RobotParameters, ts: float, engine: str) -> QuadraticSystem:
    """The model an engine was given, checked against the robot's CoM height and the plan's Ts."""
    if model is None:
        raise ModelError(f"engine {engine} needs the robot's identified quadratic system", field="engine")
    if abs(model.sampling_period - ts) > 1e-12 or abs(model.com_height - robot.com_height) > COM_HEIGHT_TOL:
        raise ModelError(
            f"the quadratic system was identified for Ts = {model.sampling_period:g} s and zc = {model.com_height:g} m,"
            f" not Ts = {ts:g} s and zc = {robot.com_height:g} m",
            field="sampling_period",
        )
    return model


def frame_of(model: QuadraticSystem, timeline: Timeline, robot: RobotParameters) -> WalkFrame | None:
    """The walk frame the model's second block works in, for every sample (None: the world)."""
    return None if model.frame is None else walk_frame(timeline, robot, model.frame)
