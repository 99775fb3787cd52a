"""What walking needs to know of a robot, before any multi-body model is loaded.

The cart-table engine and the footstep planner need only a handful of numbers: the CoM
height of the cart-table model, the sole rectangle and the kinematic limits of a step. They
live in :class:`RobotParameters`, a frozen dataclass; the robot registry (``engine.robots``)
builds one for every robot, from its URDF where it can.
"""

from __future__ import annotations

import dataclasses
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
    The defaults are TALOS's envelope, measured by ``bench/bench_envelope.py`` (docs/results.md).

    Attributes:
        max_forward: largest forward offset [m].
        max_backward: largest backward offset [m].
        min_lateral: smallest lateral distance between the sole frames [m]; None: derived
            from the sole rectangle and the clearance (:func:`min_lateral_of`), and a stated
            value smaller than that is refused.
        max_lateral: largest lateral distance [m].
        max_yaw: largest yaw change between consecutive footsteps [rad].
        clearance: the smallest gap kept between the two sole rectangles, at touch-down and
            along the swing foot's path [m].
    """

    max_forward: float = 0.30  # [m]
    max_backward: float = 0.15  # [m]
    min_lateral: float | None = None  # [m]
    max_lateral: float = 0.28  # [m]
    max_yaw: float = 0.30  # [rad]
    clearance: float = 0.01  # [m]


ENVELOPE_BOUNDS = (
    "min_single_support",
    "min_double_support",
    "max_forward_speed",
    "max_backward_speed",
    "max_lateral_speed",
    "max_turn_rate",
    "max_swing_speed",
)


@dataclass(frozen=True)
class EngineEnvelope:
    """One engine's own bounds inside the robot's envelope: where that engine's pattern stops holding before
    the others' do (a robot file's ``[envelope.<engine>]`` table).

    Each bound None is the robot's; a stated one may only narrow the envelope (a shorter speed,
    a longer phase): the robot's envelope is every engine's. Measured, not guessed:
    ``tools/envelope_sweep.py`` (the multi-body ZMP's margin in the support polygon).

    Attributes:
        engine: the engine's name (engine.engines.ENGINES).
        min_single_support, min_double_support: shortest phases [s].
        max_forward_speed, max_backward_speed, max_lateral_speed: fastest walks [m/s].
        max_turn_rate: fastest turn [rad/s].
        max_swing_speed: fastest swing foot: the distance between a foot's two footsteps over the
            single support [m/s] (engine.planning.feasibility.swing_speeds).
    """

    engine: str
    min_single_support: float | None = None  # [s]
    min_double_support: float | None = None  # [s]
    max_forward_speed: float | None = None  # [m/s]
    max_backward_speed: float | None = None  # [m/s]
    max_lateral_speed: float | None = None  # [m/s]
    max_turn_rate: float | None = None  # [rad/s]
    max_swing_speed: float | None = None  # [m/s]

    def __post_init__(self) -> None:
        for name in ENVELOPE_BOUNDS:
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ParameterError(
                    f"envelope.{self.engine}.{name} must be a positive finite number, got {v!r}",
                    field=f"envelope.{self.engine}.{name}",
                )

    def stated(self) -> dict[str, float]:
        """The bounds this engine states (name -> value)."""
        return {n: v for n in ENVELOPE_BOUNDS if (v := getattr(self, n)) is not None}


@dataclass(frozen=True)
class Envelope:
    """The walking envelope: the timing and speeds inside which every engine's pattern walks.

    Speeds are those of a foot between two of its footsteps, which in a steady walk are the
    robot's: a stride s at single / double support T_ss / T_ds walks s / (T_ss + T_ds); a
    sideways step L (the leading foot steps out by L, the other closes in) L / (2 (T_ss + T_ds)).
    The defaults are TALOS's, measured by ``bench/bench_envelope.py`` (docs/results.md).

    Attributes:
        min_single_support: shortest single support [s].
        min_double_support: shortest double support between two steps [s].
        max_forward_speed: fastest forward walk [m/s].
        max_backward_speed: fastest backward walk [m/s].
        max_lateral_speed: fastest sideways walk [m/s].
        max_turn_rate: fastest turn [rad/s].
        max_swing_speed: fastest swing foot, the distance between a foot's two footsteps over the
            single support [m/s]; None: not bounded beyond what the step limits and the timing give.
        engines: engines' own narrower bounds (:class:`EngineEnvelope`, one per engine); none by default.
    """

    # TALOS walks 0.3 m steps, 0.1 m sideways steps and 0.3 rad turns at 0.6 s / 0.1 s under every
    # engine, with the servos of engine.simulation.servo (their gains from each joint's inertia and
    # load; with the old effort-based gains its soles slid there): docs/results.md, "The walking envelope"
    min_single_support: float = 0.6  # [s]
    min_double_support: float = 0.1  # [s]
    max_forward_speed: float = 0.43  # [m/s] 0.3 m steps at 0.6 s / 0.1 s
    max_backward_speed: float = 0.22  # [m/s] 0.15 m steps
    max_lateral_speed: float = 0.072  # [m/s] 0.1 m sideways steps (the walk moves one every two steps)
    max_turn_rate: float = 0.22  # [rad/s] 0.3 rad turning steps
    max_swing_speed: float | None = None  # [m/s]
    engines: tuple[EngineEnvelope, ...] = ()

    def __post_init__(self) -> None:
        for name in ENVELOPE_BOUNDS:
            v = getattr(self, name)
            if v is None and name == "max_swing_speed":
                continue
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise ParameterError(
                    f"envelope.{name} must be a positive finite number, got {v!r}", field=f"envelope.{name}"
                )
        seen: set[str] = set()
        for e in self.engines:
            if e.engine in seen:
                raise ParameterError(f"envelope.{e.engine} is stated twice", field=f"envelope.{e.engine}")
            seen.add(e.engine)
            for name, v in e.stated().items():
                own = getattr(self, name)
                # a bound that widened the robot's would promise what no measurement behind the robot's covers
                if own is not None and ((v < own) if name.startswith("min_") else (v > own)):
                    raise ParameterError(
                        f"envelope.{e.engine}.{name} = {v} is outside the robot's envelope ({name} = {own}):"
                        " an engine's bound may only narrow it",
                        field=f"envelope.{e.engine}.{name}",
                    )

    def bounds(self) -> dict[str, float | None]:
        """The robot's bounds, every engine's (name -> value; None: not bounded)."""
        return {n: getattr(self, n) for n in ENVELOPE_BOUNDS}

    def engine_bounds(self, engine: str | None) -> EngineEnvelope | None:
        """The engine's own bounds, None when it states none (or ``engine`` is None)."""
        return next((e for e in self.engines if e.engine == engine), None)

    def for_engine(self, engine: str | None) -> Envelope:
        """The envelope ``engine`` walks in: the robot's, narrowed by the engine's own bounds (no ``engines``)."""
        own = self.engine_bounds(engine)
        return dataclasses.replace(self, engines=(), **(own.stated() if own else {}))


def min_lateral_of(sole: SoleRectangle, clearance: float) -> float:
    """Smallest lateral distance of the two sole frames, feet parallel, that keeps ``clearance`` [m].

    The left rectangle reaches ``width / 2 - center_y`` inside its sole frame and the right
    one (mirrored) as far: side by side, the sole frames must be twice that plus the clearance apart.
    """
    return 2.0 * (0.5 * sole.width - sole.center_y) + clearance


@dataclass(frozen=True)
class RobotParameters:
    """The few numbers of a robot that planning and the cart-table model need.

    Attributes:
        name: registry name of the robot.
        com_height: CoM height zc of the cart-table model (eq. 1-2) [m].
        sole: the sole rectangle, the same for both feet (mirrored in y for the right one).
        foot_spacing: lateral distance between the sole frames when standing [m].
        step_height: apex of the swing foot above the ground [m].
        limits: kinematic limits of a step (``min_lateral`` filled in from the sole when None).
        envelope: the walking envelope (timing, speeds).
        max_samples: bound on the number of samples of one pattern (a request bound).
    """

    name: str
    com_height: float  # [m]
    sole: SoleRectangle
    foot_spacing: float  # [m]
    step_height: float = 0.05  # [m]
    limits: StepLimits = StepLimits()
    envelope: Envelope = Envelope()
    max_samples: int = 40_000

    def __post_init__(self) -> None:
        if not (math.isfinite(self.com_height) and 0.1 < self.com_height < 3.0):
            raise ParameterError(f"com_height must be in (0.1, 3.0) m, got {self.com_height}", field="com_height")
        lim = self.limits
        for f in dataclasses.fields(lim):
            v = getattr(lim, f.name)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ParameterError(
                    f"step_limits.{f.name} must be a finite number >= 0, got {v!r}", field=f"step_limits.{f.name}"
                )
        need = min_lateral_of(self.sole, lim.clearance)
        if lim.min_lateral is None:
            # frozen: the derived bound is written once, here, so that every reader sees a number
            object.__setattr__(self, "limits", dataclasses.replace(lim, min_lateral=need))
        elif lim.min_lateral < need - 1e-12:
            raise ParameterError(
                f"step_limits.min_lateral = {lim.min_lateral} m lets the soles come closer than the {lim.clearance} m clearance:"
                f" the sole rectangle needs at least {need:.4f} m",
                field="step_limits.min_lateral",
            )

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
