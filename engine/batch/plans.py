"""The generator's random plans: families with ranges, one plan per walk index and seed.

A family named as one of the identification's (engine.identification.dataset.FAMILIES) is
drawn as the identification draws it (ranges that are fractions of the robot's step limits
and envelope). A family given with its own ranges draws each walk-command value uniformly
in its range (a number fixes it); values not given keep the walk command's defaults.

Walk i is drawn from its own generator ``default_rng([seed, i])``: it depends on the seed
and its index only, never on which walks were drawn before, so a resumed batch draws the same
plans as the first run and any subset can be redrawn alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.errors import PlanError
from engine.identification.dataset import FAMILIES, MAX_DRAWS, random_plan
from engine.planning.footsteps import FootstepPlan, Timing, plan_walk

# the walk-command values a family's ranges may set, with the defaults of the values not given
RANGE_KEYS = ("steps", "stride", "width", "turn", "lateral", "single_support", "double_support")
_DEFAULT_TIMING = Timing()


@dataclass(frozen=True)
class Family:
    """One family of generated walks.

    Attributes:
        name: its name (a row's ``family``).
        ranges: (key, (low, high)) for the keys of RANGE_KEYS given; empty: the identification's
            draw of the family ``name``.
    """

    name: str
    ranges: tuple[tuple[str, tuple[float, float]], ...] = ()

    def to_json(self) -> dict:
        return {"name": self.name, **{k: list(v) for k, v in self.ranges}}


def draw_plan(family: Family, params, seed: int, index: int, sampling_period: float) -> FootstepPlan:
    """The plan of walk ``index`` of ``family`` (module docstring).

    Raises:
        PlanError: MAX_DRAWS draws in a row outside the robot's limits or envelope.
    """
    rng = np.random.default_rng([seed, index])
    if not family.ranges:
        return random_plan(rng, params, sampling_period, family=family.name)
    ranges = dict(family.ranges)
    ts = sampling_period
    last: PlanError | None = None
    for _ in range(MAX_DRAWS):
        v = {k: float(rng.uniform(lo, hi)) if hi > lo else float(lo) for k, (lo, hi) in ranges.items()}
        steps = int(round(v.get("steps", 10)))
        timing = Timing(
            single_support=round(round(v.get("single_support", _DEFAULT_TIMING.single_support) / ts) * ts, 9),
            double_support=round(round(v.get("double_support", _DEFAULT_TIMING.double_support) / ts) * ts, 9),
        )
        try:
            return plan_walk(
                params,
                steps,
                v.get("stride", 0.2),
                v.get("width"),
                v.get("turn", 0.0),
                v.get("lateral", 0.0),
                timing,
                ts,
            )
        except PlanError as exc:
            last = exc
    assert last is not None
    raise PlanError(
        f"no valid walk of family {family.name!r} in {MAX_DRAWS} draws inside the robot's limits; the last: {last.message}",
        field=last.field,
    )


def known_family(name: str) -> bool:
    return name in FAMILIES
