"""What walking needs to know of a robot, before any multi-body model is loaded.

The cart-table engine and the footstep planner need only a handful of numbers: the CoM
height of the cart-table model, the sole rectangle and the kinematic limits of a step. They
live in :class:`RobotParameters`, a frozen dataclass; the robot registry (``engine.robots``)
builds one for every robot, from its URDF where it can.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.errors import ParameterError


@dataclass(frozen=True)
class SoleRectangle:
    """The contact rectangle of a sole, in the sole frame (x forward, y left, z up).

    Attributes:
        length: extent along the sole frame's x axis [m].
        width: extent along the sole frame's y axis [m].
        center_x: x of the rectangle's centre in the sole frame [m].
        center_y: y of the rectangle's centre in the sole frame [m].
    """

    length: float  # [m]
    width: float  # [m]
    center_x: float = 0.0  # [m]
    center_y: float = 0.0  # [m]

    def __post_init__(self) -> None:
        for name in ("length", "width"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ParameterError(f"sole {name} must be a positive finite number, got {v}", field=f"sole.{name}")

    def corners(self) -> np.ndarray:
        """The four corners in the sole frame, counter-clockwise [m], shape (4, 2)."""
        hx, hy = 0.5 * self.length, 0.5 * self.width
        cx, cy = self.center_x, self.center_y
        return np.array([[cx - hx, cy - hy], [cx + hx, cy - hy], [cx + hx, cy + hy], [cx - hx, cy + hy]])


@dataclass(frozen=True)
class StepLimits:
    """Kinematic limits of one step, in the frame of the foot the step starts from.

    A footstep is checked against the previous footstep (the other foot): its position in
    that foot's frame, with y measured towards the stepping side, and the yaw between them.

    Attributes:
        max_forward: largest forward offset [m].
        max_backward: largest backward offset [m].
        min_lateral: smallest lateral distance between the sole frames (feet must not collide) [m].
        max_lateral: largest lateral distance [m].
        max_yaw: largest yaw change between consecutive footsteps [rad].
    """

    max_forward: float = 0.35  # [m]
    max_backward: float = 0.25  # [m]
    min_lateral: float = 0.12  # [m]
    max_lateral: float = 0.40  # [m]
    max_yaw: float = 0.45  # [rad]


@dataclass(frozen=True)
class RobotParameters:
    """The few numbers of a robot that planning and the cart-table model need.

    Attributes:
        name: registry name of the robot.
        com_height: CoM height zc of the cart-table model (eq. 1-2) [m].
        sole: the sole rectangle, the same for both feet (mirrored in y for the right one).
        foot_spacing: lateral distance between the sole frames when standing [m].
        step_height: apex of the swing foot above the ground [m].
        limits: kinematic limits of a step.
        max_samples: bound on the number of samples of one pattern (a request bound).
    """

    name: str
    com_height: float  # [m]
    sole: SoleRectangle
    foot_spacing: float  # [m]
    step_height: float = 0.05  # [m]
    limits: StepLimits = StepLimits()
    max_samples: int = 40_000

    def __post_init__(self) -> None:
        if not (math.isfinite(self.com_height) and 0.1 < self.com_height < 3.0):
            raise ParameterError(f"com_height must be in (0.1, 3.0) m, got {self.com_height}", field="com_height")

    def sole_corners(self, side: str) -> np.ndarray:
        """Sole corners in the sole frame of ``side`` ('left' or 'right') [m], counter-clockwise."""
        c = self.sole.corners()
        if side == "right":
            # mirrored in y; reverse the order to keep the polygon counter-clockwise
            c = c[::-1] * np.array([1.0, -1.0])
            c = np.roll(c, 1, axis=0)
        return c


# TALOS (example-robot-data, talos_reduced.urdf): CoM height 0.8767 m in the SRDF's half_sitting
# pose, sole frames 0.17 m apart; the sole rectangle is PAL's contact rectangle (0.10 m ahead of
# and 0.11 m behind the ankle, 0.069 m to each side), as used by TSID's TALOS configuration.
# engine.robots.registry recomputes com_height and foot_spacing from the URDF when it loads it.
TALOS = RobotParameters(
    name="talos",
    com_height=0.8767,
    sole=SoleRectangle(length=0.21, width=0.138, center_x=-0.005),
    foot_spacing=0.17,
)
