"""The interface every engine implements.

An engine turns a plan's timeline (the ZMP reference, sample by sample) into the input
u_k and the cart-table state X1_k (the CoM is X1: eq. 7), plus the ZMP of the engine's
own model. ``solve`` does the whole plan at once; on-line engines also offer
``stepper()``, a stateful object run sample by sample with the previewed window.

Every engine works in coordinates relative to the starting CoM ground point c0 (the
middle of the starting feet): both the cart-table and the walk-frame quadratic model are
invariant to where the walk starts, and the cart at rest at c0 is then the zero state,
so that a preview that already sees the first step does not kick.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, Callable, Protocol

import numpy as np

from engine.errors import ParameterError
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters

ProgressCallback = Callable[[float, str], None]


@dataclass(frozen=True)
class EngineOutput:
    """What an engine computes over samples k = 0 .. N-1 (sample 0 is the initial rest).

    Attributes:
        u: (N, 2) jerk input [m/s^3]; u_0 = 0.
        x1: (N, 6) cart-table state X1 = (x, x', x'', y, y', y'') [m, m/s, m/s^2].
        zmp: (N, 2) ZMP of the engine's model [m].
        info: engine counters (iterations, re-linearisations, ...), JSON-ready.
    """

    u: np.ndarray
    x1: np.ndarray
    zmp: np.ndarray
    info: dict = field(default_factory=dict)


class Engine(Protocol):
    name: str
    options_type: type

    def solve(
        self, timeline: Timeline, robot: RobotParameters, options: Any, progress: ProgressCallback | None = None
    ) -> EngineOutput: ...


def to_world(x1_rel: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Cart-table states (..., 6) relative to the start point c0 (engines' working coordinates) in the world."""
    x1 = np.array(x1_rel, dtype=float)
    x1[..., 0] += c0[0]
    x1[..., 3] += c0[1]
    return x1


def options_from_dict(options_type: type, values: dict | None):
    """An options dataclass from a dict, refusing unknown names and non-numbers."""
    values = dict(values or {})
    names = {f.name: f for f in fields(options_type)}
    unknown = sorted(set(values) - set(names))
    if unknown:
        raise ParameterError(
            f"unknown option(s) {', '.join(unknown)}; known: {', '.join(names)}", field=f"options.{unknown[0]}"
        )
    return options_type(**values)


def options_schema(options_type: type) -> dict:
    """Option names with their defaults (for ``GET /engines``)."""
    inst = options_type()
    return {f.name: getattr(inst, f.name) for f in fields(options_type)}
