"""Footsteps, timing, footstep plans and the walk-command generator.

A footstep is where a sole frame lands on the ground plane: ``(side, x, y, yaw)`` in the
world [m, m, rad]. A plan is the ordered list of footsteps, the first two being where the
feet start, plus the timing of the phases and the sampling period Ts of the pattern.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Iterable, Sequence

import numpy as np

from engine.errors import PlanError
from engine.geometry import wrap_angle
from engine.planning import feasibility
from engine.robots.params import RobotParameters

SIDES = ("left", "right")


@dataclass(frozen=True)
class Footstep:
    """One sole placed on the ground.

    Attributes:
        side: "left" or "right".
        x: x of the sole frame in the world [m].
        y: y of the sole frame in the world [m].
        yaw: heading of the sole frame about the vertical [rad].
    """

    side: str
    x: float  # [m]
    y: float  # [m]
    yaw: float = 0.0  # [rad]

    def position(self) -> np.ndarray:
        """(x, y) [m]."""
        return np.array([self.x, self.y])

    def moved(self, dx: float, dy: float, dyaw: float) -> "Footstep":
        """The footstep turned by ``dyaw`` about the world origin, then moved by (dx, dy)."""
        c, s = math.cos(dyaw), math.sin(dyaw)
        return Footstep(self.side, c * self.x - s * self.y + dx, s * self.x + c * self.y + dy, self.yaw + dyaw)

    def to_dict(self) -> dict:
        return {"side": self.side, "x": self.x, "y": self.y, "yaw": self.yaw}


@dataclass(frozen=True)
class Timing:
    """Durations of the phases of a walk [s].

    Attributes:
        single_support: one foot in the air [s].
        double_support: both feet down between two steps [s].
        initial_double_support: standing before the first step; the ZMP stays in the middle
            of the feet for its first half and moves to the first stance foot in the second.
            Default: the preview horizon, so that the preview sees the first move coming
            while there is still time to prepare it without a ZMP excursion [s].
        final_double_support: standing after the last step; the ZMP moves to the middle of
            the feet during its first quarter and stays there so that the CoM comes to rest [s].
    """

    single_support: float = 0.8  # [s]
    double_support: float = 0.2  # [s]
    initial_double_support: float = 1.6  # [s]
    final_double_support: float = 1.6  # [s]


@dataclass(frozen=True)
class FootstepPlan:
    """An ordered list of footsteps with their timing and the sampling period.

    Attributes:
        footsteps: the footsteps; the first two are the starting feet (one of each side),
            each later one is a step of the foot of its side.
        timing: phase durations.
        sampling_period: Ts of the pattern [s].
    """

    footsteps: tuple[Footstep, ...]
    timing: Timing = field(default_factory=Timing)
    sampling_period: float = 0.005  # [s]

    @property
    def n_steps(self) -> int:
        """Number of steps walked (footsteps after the two starting ones)."""
        return len(self.footsteps) - 2

    def duration(self) -> float:
        """Total duration of the walk [s]."""
        t = self.timing
        walking = self.n_steps * (t.single_support + t.double_support) - t.double_support if self.n_steps else 0.0
        return t.initial_double_support + walking + t.final_double_support

    def n_samples(self) -> int:
        """Number of samples, t_k = k Ts for k = 0 .. n-1, the last at the end of the walk."""
        return int(round(self.duration() / self.sampling_period)) + 1

    def moved(self, dx: float, dy: float, dyaw: float) -> "FootstepPlan":
        """The same plan turned by ``dyaw`` about the world origin and moved by (dx, dy)."""
        return replace(self, footsteps=tuple(f.moved(dx, dy, dyaw) for f in self.footsteps))

    def to_dict(self) -> dict:
        t = self.timing
        return {
            "footsteps": [f.to_dict() for f in self.footsteps],
            "timing": {
                "single_support": t.single_support,
                "double_support": t.double_support,
                "initial_double_support": t.initial_double_support,
                "final_double_support": t.final_double_support,
            },
            "sampling_period": self.sampling_period,
        }


def _finite(value, where: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise PlanError(f"{where} must be a number, got {value!r}", field=where) from None
    if not math.isfinite(v):
        raise PlanError(f"{where} must be finite, got {v}", field=where)
    return v


def footsteps_from_json(data) -> list[Footstep]:
    """Footsteps from a JSON list of ``{side, x, y, yaw}`` or an object with a ``footsteps`` list."""
    if isinstance(data, dict):
        if "footsteps" not in data:
            raise PlanError("a footstep object must have a 'footsteps' list", field="footsteps")
        data = data["footsteps"]
    if not isinstance(data, list):
        raise PlanError("footsteps must be a list of {side, x, y, yaw} objects", field="footsteps")
    out = []
    for i, f in enumerate(data):
        if not isinstance(f, dict):
            raise PlanError(f"footsteps[{i}] must be an object", field=f"footsteps[{i}]", footstep=i)
        side = f.get("side")
        if side not in SIDES:
            raise PlanError(
                f"footsteps[{i}].side must be 'left' or 'right', got {side!r}", field=f"footsteps[{i}].side", footstep=i
            )
        for k in ("x", "y"):
            if k not in f:
                raise PlanError(f"footsteps[{i}].{k} is missing", field=f"footsteps[{i}].{k}", footstep=i)
        out.append(
            Footstep(
                side,
                _finite(f["x"], f"footsteps[{i}].x"),
                _finite(f["y"], f"footsteps[{i}].y"),
                _finite(f.get("yaw", 0.0), f"footsteps[{i}].yaw"),
            )
        )
    return out


def _relative(prev: Footstep, f: Footstep) -> tuple[float, float, float]:
    """Position (forward, lateral towards the stepping side) and yaw of ``f`` in ``prev``'s frame."""
    c, s = math.cos(prev.yaw), math.sin(prev.yaw)
    dx, dy = f.x - prev.x, f.y - prev.y
    fwd, lat = c * dx + s * dy, -s * dx + c * dy
    if f.side == "right":
        lat = -lat
    return fwd, lat, float(wrap_angle(f.yaw - prev.yaw))


def validate_plan(plan: FootstepPlan, robot: RobotParameters, engine: str | None = None) -> FootstepPlan:
    """Check a plan against the robot's limits (and ``engine``'s own envelope, when it is known and the
    robot states one); returns it unchanged or raises PlanError (EnvelopeError for the envelope).

    Checks: at least the two starting footsteps, one of each side; sides alternate; every
    number finite; each footstep within the step limits of the previous one (forward,
    backward, lateral, yaw); the soles apart by the clearance at touch-down and along every
    swing, and the walk inside the robot's envelope (timing, speeds;
    :mod:`engine.planning.feasibility`); timing positive and the sampling period dividing
    the phases; the number of samples bounded by ``robot.max_samples``.
    """
    fs = plan.footsteps
    if len(fs) < 2:
        raise PlanError(f"a plan needs at least the two starting footsteps, got {len(fs)}", field="footsteps")
    ts = _finite(plan.sampling_period, "sampling_period")
    if not 0.001 <= ts <= 0.05:
        raise PlanError(f"sampling_period must be within [0.001, 0.05] s, got {ts}", field="sampling_period")
    t = plan.timing
    for name, lo, hi in (
        ("single_support", 0.1, 5.0),
        ("double_support", 0.0, 5.0),
        ("initial_double_support", 0.1, 10.0),
        ("final_double_support", 0.1, 10.0),
    ):
        v = _finite(getattr(t, name), f"timing.{name}")
        if not lo <= v <= hi:
            raise PlanError(f"timing.{name} must be within [{lo}, {hi}] s, got {v}", field=f"timing.{name}")
        n = v / ts
        if abs(n - round(n)) > 1e-6:
            raise PlanError(
                f"timing.{name} = {v} s is not a multiple of the sampling period {ts} s", field=f"timing.{name}"
            )
    if t.double_support == 0.0 and len(fs) > 3:
        raise PlanError(
            "timing.double_support must be positive for walks of more than one step", field="timing.double_support"
        )
    for i, f in enumerate(fs):
        if f.side not in SIDES:
            raise PlanError(
                f"footsteps[{i}].side must be 'left' or 'right', got {f.side!r}",
                field=f"footsteps[{i}].side",
                footstep=i,
            )
        for k in ("x", "y", "yaw"):
            v = getattr(f, k)
            if not math.isfinite(v):
                raise PlanError(f"footsteps[{i}].{k} must be finite, got {v}", field=f"footsteps[{i}].{k}", footstep=i)
            if abs(v) > 1e4:
                raise PlanError(
                    f"footsteps[{i}].{k} = {v} is out of range (|value| <= 1e4)",
                    field=f"footsteps[{i}].{k}",
                    footstep=i,
                )
    for i in range(1, len(fs)):
        if fs[i].side == fs[i - 1].side:
            raise PlanError(
                f"footsteps[{i}] is a {fs[i].side} step after a {fs[i - 1].side} one: sides must alternate",
                field=f"footsteps[{i}].side",
                footstep=i,
            )
    lim = robot.limits
    # RobotParameters.__post_init__ fills min_lateral in from the sole (min_lateral_of) when StepLimits leaves it None
    min_lateral = lim.min_lateral
    assert min_lateral is not None
    for i in range(1, len(fs)):
        fwd, lat, dyaw = _relative(fs[i - 1], fs[i])
        what = f"footsteps[{i}]"
        if fwd > lim.max_forward + 1e-12:
            raise PlanError(
                f"{what} is {fwd:.3f} m ahead of footsteps[{i - 1}], more than the {lim.max_forward} m limit",
                field=what,
                footstep=i,
            )
        if -fwd > lim.max_backward + 1e-12:
            raise PlanError(
                f"{what} is {-fwd:.3f} m behind footsteps[{i - 1}], more than the {lim.max_backward} m limit",
                field=what,
                footstep=i,
            )
        if lat < min_lateral - 1e-12:
            raise PlanError(
                f"{what} is {lat:.3f} m beside footsteps[{i - 1}], less than the {min_lateral:.3f} m needed to keep the feet apart (sole width and clearance)",
                field=what,
                footstep=i,
            )
        if lat > lim.max_lateral + 1e-12:
            raise PlanError(
                f"{what} is {lat:.3f} m beside footsteps[{i - 1}], more than the {lim.max_lateral} m limit",
                field=what,
                footstep=i,
            )
        if abs(dyaw) > lim.max_yaw + 1e-12:
            raise PlanError(
                f"{what} turns {dyaw:.3f} rad from footsteps[{i - 1}], more than the {lim.max_yaw} rad limit",
                field=f"{what}.yaw",
                footstep=i,
            )
        if i >= 2:
            # the swing foot travels from its own previous footstep: bound that too (2 x forward)
            a, b = fs[i - 2], fs[i]
            travel = math.hypot(b.x - a.x, b.y - a.y)
            if travel > 2.0 * max(lim.max_forward, lim.max_lateral) + 1e-12:
                raise PlanError(
                    f"{what} is {travel:.3f} m from the same foot's previous footstep", field=what, footstep=i
                )
    feasibility.check_soles(fs, robot)
    feasibility.check_envelope(fs, t, robot, engine)
    n = plan.n_samples()
    if n > robot.max_samples:
        raise PlanError(f"the plan has {n} samples, more than the limit of {robot.max_samples}", field="footsteps")
    return plan


def make_plan(
    footsteps: Sequence[Footstep] | Iterable[Footstep],
    robot: RobotParameters,
    timing: Timing | None = None,
    sampling_period: float = 0.005,
    *,
    engine: str | None = None,
) -> FootstepPlan:
    """A validated plan from footsteps (the first two being the starting feet); ``engine``: the one that
    will walk it, whose own envelope on the robot is checked too (None: the robot's envelope only)."""
    plan = FootstepPlan(tuple(footsteps), timing or Timing(), sampling_period)
    return validate_plan(plan, robot, engine)


def centre_line_foot(side: str, cx: float, cy: float, heading: float, width: float) -> Footstep:
    """The footstep of ``side`` beside the centre-line point (cx, cy) [m] facing ``heading`` [rad]."""
    sgn = 1.0 if side == "left" else -1.0
    return Footstep(
        side, cx - sgn * 0.5 * width * math.sin(heading), cy + sgn * 0.5 * width * math.cos(heading), heading
    )


def _as_row(f: Footstep) -> tuple[float, float, float, float]:
    return (f.x, f.y, f.yaw, 1.0 if f.side == "left" else -1.0)


def _clear_of(f: Footstep, start: Footstep, stance: Footstep, robot: RobotParameters, heading: float) -> Footstep:
    """``f`` moved outwards (across ``heading``, away from the stance foot) until its sole keeps the clearance.

    A foot that opens its toe to turn swings its heel towards the other foot: on a robot whose
    soles are wide for their spacing (TALOS: 0.138 m soles, 0.17 m apart) the heel would
    reach the stance sole. A gait planner then places the leading foot wider; this is that.
    """
    sgn = 1.0 if f.side == "left" else -1.0
    nx, ny = -sgn * math.sin(heading), sgn * math.cos(heading)
    out = f
    for _ in range(6):
        gap = feasibility.swing_gap(_as_row(start), _as_row(out), _as_row(stance), robot)
        if gap > 0.0:
            return out
        push = -gap + 1e-4  # the separation grows about one for one with the outward push
        out = Footstep(out.side, out.x + push * nx, out.y + push * ny, out.yaw)
    return out  # still too close: validate_plan refuses it, naming the footstep


def walk_centre_line(
    side: str,
    cx: float,
    cy: float,
    heading: float,
    steps: int,
    stride: float,
    width: float,
    turn: float,
    lateral: float,
    robot: RobotParameters | None = None,
    feet: dict[str, Footstep] | None = None,
) -> list[Footstep]:
    """The ``steps`` footsteps of a walk along a centre line, the first of foot ``side``.

    As a robot's own gait planner does, so that the feet never cross or collide: every step
    advances the centre line by ``stride`` along its mid-step heading; the sideways part
    ``lateral`` and the turn ``turn`` are stepped by the foot on their side (the left foot
    for a positive one), which leads, and the other foot closes in beside it. The centre line
    thus moves ``lateral`` and turns ``turn`` every two steps. The last step (of a walk of more
    than one) lands beside the previous one on the same centre point, closing the feet.

    Args:
        robot, feet: when given (the robot's sole and clearance, the footsteps the feet stand
            on now), a leading foot that would come closer to the other than the clearance is
            placed wider (:func:`_clear_of`).
    """
    first = side
    out, headings = [], []
    for j in range(steps):
        if j < steps - 1 or steps == 1:
            lat = lateral if lateral != 0.0 and (lateral > 0.0) == (side == "left") else 0.0
            rot = turn if turn != 0.0 and (turn > 0.0) == (side == "left") else 0.0
            hm = heading + 0.5 * rot
            cx += stride * math.cos(hm) - lat * math.sin(hm)
            cy += stride * math.sin(hm) + lat * math.cos(hm)
            heading += rot
        out.append(centre_line_foot(side, cx, cy, heading, width))
        headings.append(heading)
        side = "left" if side == "right" else "right"
    if robot is None or feet is None:
        return out
    # step j (index j + 2 of seq) swings from seq[j] past seq[j + 1]; a step moved wider changes
    # the swings of the two after it only, so the gaps are evaluated for all steps at once, and
    # again from the step after each one moved (the centre line itself never changes)
    seq = [feet[first], feet["left" if first == "right" else "right"], *out]
    k = 2
    while k < len(seq):
        rows = np.array([_as_row(f) for f in seq])
        gaps = (
            feasibility.swing_separation(rows[k - 2 : -2], rows[k:], rows[k - 1 : -1], robot) - robot.limits.clearance
        )
        bad = np.flatnonzero(gaps <= 0.0)
        if not bad.size:
            break
        k += int(bad[0])
        seq[k] = _clear_of(seq[k], seq[k - 2], seq[k - 1], robot, headings[k - 2])
        k += 1
    return seq[2:]


def check_walk_command(
    robot: RobotParameters, steps, stride, width, turn, lateral
) -> tuple[float, float, float, float]:
    """A walk command's (stride, width, turn, lateral) as floats, or PlanError naming the field."""
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise PlanError(f"steps must be a positive integer, got {steps!r}", field="walk.steps")
    if steps > 200:
        raise PlanError(f"steps must be at most 200, got {steps}", field="walk.steps")
    stride = _finite(stride, "walk.stride")
    turn = _finite(turn, "walk.turn")
    lateral = _finite(lateral, "walk.lateral")
    width = robot.foot_spacing if width is None else _finite(width, "walk.width")
    if width <= 0:
        raise PlanError(f"walk.width must be positive, got {width}", field="walk.width")
    return stride, width, turn, lateral


def plan_walk(
    robot: RobotParameters,
    steps: int,
    stride: float = 0.2,
    width: float | None = None,
    turn: float = 0.0,
    lateral: float = 0.0,
    timing: Timing | None = None,
    sampling_period: float = 0.005,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    *,
    engine: str | None = None,
) -> FootstepPlan:
    """The footstep plan of a walk command.

    The walk follows a centre line that starts at ``start`` = (x, y, heading). Each step
    advances the centre line by ``stride`` along its heading; the foot on the side of the
    sideways move ``lateral`` (and of the turn ``turn``) leads: its steps carry them, the
    other foot's steps close in beside it (:func:`walk_centre_line`), so the walk moves
    ``lateral`` and turns ``turn`` every two steps. A footstep lies ``width / 2`` beside the
    centre line (wider where a leading foot would come within the clearance of the other),
    with its yaw equal to the heading. The last step brings the feet side by side.
    ``stride = 0`` with ``turn != 0`` turns in place; negative ``stride`` walks backwards.

    Args:
        robot: robot parameters (foot spacing, limits).
        steps: number of steps (footsteps after the two starting ones), >= 1.
        stride: advance per step [m].
        width: lateral distance between the feet [m]; default the robot's foot spacing.
        turn: heading change of a leading step [rad] (the walk turns that much every two steps).
        lateral: sideways step of the leading foot [m], positive to the left (the walk moves
            that much every two steps).
        timing: phase durations.
        sampling_period: Ts [s].
        start: (x [m], y [m], heading [rad]) of the centre line at the start.
        engine: the engine that will walk the plan: its own envelope on the robot is checked
            too (engine.robots.params.EngineEnvelope); None: the robot's envelope only.
    """
    stride, width, turn, lateral = check_walk_command(robot, steps, stride, width, turn, lateral)
    x0, y0, h0 = (_finite(v, "walk.start") for v in start)

    # the first foot to move is the one on the side the walk goes to
    first = "left" if (lateral > 0.0 or (lateral == 0.0 and turn > 0.0)) else "right"
    other = "right" if first == "left" else "left"
    # the foot that moves first starts the list (sides alternate from there)
    fs = [centre_line_foot(first, x0, y0, h0, width), centre_line_foot(other, x0, y0, h0, width)]
    fs += walk_centre_line(first, x0, y0, h0, steps, stride, width, turn, lateral, robot, {first: fs[0], other: fs[1]})
    return make_plan(fs, robot, timing, sampling_period, engine=engine)
