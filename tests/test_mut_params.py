"""The robot parameters' rules judged whole by mutation testing (issue 18): every refusal names its
field and the value, the derived min_lateral, the sole's corners (mirrored for the right foot,
counter-clockwise), and an engine's envelope narrowing the robot's. Dataclasses only: microseconds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from engine.errors import ParameterError
from engine.robots.params import (
    ENVELOPE_BOUNDS,
    EngineEnvelope,
    Envelope,
    RobotParameters,
    SoleRectangle,
    StepLimits,
    min_lateral_of,
)

SOLE = SoleRectangle(length=0.2, width=0.1, center_x=0.01, center_y=0.005)


def _robot(**kw):
    return RobotParameters(**{"name": "r", "com_height": 0.8, "sole": SOLE, "foot_spacing": 0.2, **kw})


@pytest.mark.parametrize(
    "make, field, words",
    [
        (lambda: SoleRectangle(0.0, 0.1), "sole.length", "sole length must be a positive finite number, got 0.0"),
        (lambda: SoleRectangle(0.2, -0.1), "sole.width", "sole width must be a positive finite number, got -0.1"),
        (lambda: SoleRectangle(math.inf, 0.1), "sole.length", "got inf"),
        (lambda: SoleRectangle(0.2, math.nan), "sole.width", "got nan"),
        (lambda: _robot(com_height=0.1), "com_height", "com_height must be in (0.1, 3.0) m, got 0.1"),
        (lambda: _robot(com_height=3.0), "com_height", "got 3.0"),
        (lambda: _robot(com_height=math.nan), "com_height", "got nan"),
        (
            lambda: _robot(limits=StepLimits(max_forward=-0.1)),
            "step_limits.max_forward",
            "step_limits.max_forward must be a finite number >= 0, got -0.1",
        ),
        (lambda: _robot(limits=StepLimits(max_yaw=math.inf)), "step_limits.max_yaw", "got inf"),
        (lambda: _robot(limits=StepLimits(clearance="1")), "step_limits.clearance", "got '1'"),
        (
            lambda: _robot(limits=StepLimits(min_lateral=0.09)),
            "step_limits.min_lateral",
            "step_limits.min_lateral = 0.09 m lets the soles come closer than the 0.01 m clearance: the sole rectangle needs at least 0.1000 m",
        ),
        (
            lambda: Envelope(min_single_support=0.0),
            "envelope.min_single_support",
            "envelope.min_single_support must be a positive finite number, got 0.0",
        ),
        (lambda: Envelope(max_turn_rate=math.inf), "envelope.max_turn_rate", "got inf"),
        (lambda: Envelope(max_swing_speed=-1.0), "envelope.max_swing_speed", "got -1.0"),
        (lambda: Envelope(max_forward_speed=True and "fast"), "envelope.max_forward_speed", "got 'fast'"),
        (
            lambda: EngineEnvelope("online1", max_lateral_speed=0.0),
            "envelope.online1.max_lateral_speed",
            "envelope.online1.max_lateral_speed must be a positive finite number, got 0.0",
        ),
        (
            lambda: EngineEnvelope("online1", min_double_support=math.nan),
            "envelope.online1.min_double_support",
            "got nan",
        ),
        (lambda: EngineEnvelope("online1", max_swing_speed="x"), "envelope.online1.max_swing_speed", "got 'x'"),
        (
            lambda: Envelope(engines=(EngineEnvelope("online2"), EngineEnvelope("online2", max_turn_rate=0.1))),
            "envelope.online2",
            "envelope.online2 is stated twice",
        ),
        (
            lambda: Envelope(engines=(EngineEnvelope("online2", max_turn_rate=0.3),)),
            "envelope.online2.max_turn_rate",
            "envelope.online2.max_turn_rate = 0.3 is outside the robot's envelope (max_turn_rate = 0.22): an engine's bound may only narrow it",
        ),
        (
            lambda: Envelope(engines=(EngineEnvelope("online2", min_double_support=0.05),)),
            "envelope.online2.min_double_support",
            "(min_double_support = 0.1)",
        ),
    ],
)
def test_each_refusal_names_its_field_and_value(make, field, words):
    with pytest.raises(ParameterError) as e:
        make()
    assert e.value.field == field and words in e.value.message


def test_the_bounds_that_are_allowed():
    """At the edges the values that are legal: zero step limits, the derived min_lateral itself,
    an engine bound equal to the robot's, a swing speed the robot leaves unbounded."""
    need = min_lateral_of(SOLE, 0.01)
    assert need == pytest.approx(2.0 * (0.05 - 0.005) + 0.01)
    r = _robot(limits=StepLimits(max_backward=0.0, min_lateral=need))
    assert r.limits.min_lateral == need and r.limits.max_backward == 0.0
    assert _robot().limits.min_lateral == need  # derived when None
    assert _robot(limits=StepLimits(min_lateral=0.3)).limits.min_lateral == 0.3
    assert _robot(com_height=2.9).com_height == 2.9
    env = Envelope(
        max_swing_speed=None,
        engines=(
            EngineEnvelope("online1", max_turn_rate=0.22, min_single_support=0.6, max_swing_speed=0.5),
            EngineEnvelope("online2", max_forward_speed=0.2, min_double_support=0.2),
        ),
    )
    assert env.bounds() == {n: getattr(Envelope(), n) for n in ENVELOPE_BOUNDS}
    assert env.engine_bounds("online2").stated() == {"min_double_support": 0.2, "max_forward_speed": 0.2}
    assert env.engine_bounds("cart_table") is None and env.engine_bounds(None) is None
    narrowed = env.for_engine("online2")
    assert narrowed.engines == () and (narrowed.max_forward_speed, narrowed.min_double_support) == (0.2, 0.2)
    assert narrowed.max_turn_rate == env.max_turn_rate
    assert env.for_engine("online1").max_swing_speed == 0.5  # the robot leaves it unbounded: the engine's holds
    assert env.for_engine("offline") == dataclasses.replace(env, engines=())


def test_the_sole_corners_are_counter_clockwise_and_mirrored_for_the_right_foot():
    r = _robot()
    left = r.sole_corners("left")
    assert np.allclose(left, [[-0.09, -0.045], [0.11, -0.045], [0.11, 0.055], [-0.09, 0.055]])
    right = r.sole_corners("right")
    # the same rectangle mirrored in y (centre_y to the outside of each foot)
    assert sorted(map(tuple, np.round(right, 12))) == sorted(map(tuple, np.round(left * [1.0, -1.0], 12)))

    def area(c):  # the shoelace formula: positive for a counter-clockwise polygon
        x, y = c[:, 0], c[:, 1]
        return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))

    assert area(left) == pytest.approx(0.02) and area(right) == pytest.approx(0.02)
