"""Engine options: every field's bounds declared once, on the field, and checked by one function.

An engine's options are a frozen dataclass deriving from :class:`EngineOptions` whose every
field is declared with :func:`option`: its default, the values it takes (:class:`Bounds`), its
unit and what a computation's cost grows with (``cost``). :func:`check_options` (run by
``EngineOptions.__post_init__``) refuses a value out of its bounds with an
:class:`~engine.errors.OptionError` naming the option and the bound; a service reads the same
declarations (:func:`option_bounds`) to apply its own, tighter limits to the options tagged
with a ``cost`` and to publish the bounds.
"""

from __future__ import annotations

import math
from dataclasses import MISSING, Field, dataclass, field, fields
from typing import Any

from engine.errors import OptionError, ParameterError

BOUNDS = "quadgait.bounds"  # the key of a field's Bounds in its dataclass metadata

# what a computation's cost grows with, for a service to bound (Bounds.cost)
PREVIEW_SECONDS = "preview_seconds"  # a preview horizon [s]: gains and window grow with it
BASIS_SIZE = "basis_size"  # a number of basis functions: the off-line problem grows with it
COSTS = (PREVIEW_SECONDS, BASIS_SIZE)


@dataclass(frozen=True)
class Bounds:
    """The values one option takes.

    Attributes:
        lo, hi: the closed interval of a number option (None for a choice).
        integer: the number is an int (a bool is not); else any finite int or float.
        choices: the strings a choice option takes (lo, hi then None).
        nullable: None is a value too (an option whose default None means "derived": offline's basis_size).
        unit: the option's unit, as the docstrings write it ("s", "1/m^2"), or None.
        cost: what a service bounds because the computation grows with it (one of COSTS), or None.
    """

    lo: float | None = None
    hi: float | None = None
    integer: bool = False
    choices: tuple[str, ...] | None = None
    nullable: bool = False
    unit: str | None = None
    cost: str | None = None

    def __post_init__(self) -> None:
        if (self.choices is None) == (self.lo is None or self.hi is None):
            raise TypeError("an option is either a number in [lo, hi] or a choice")
        if self.cost is not None and self.cost not in COSTS:
            raise TypeError(f"unknown cost {self.cost!r}; known: {COSTS}")

    def describe(self) -> str:
        """The bound in words, as an error message states it."""
        if self.choices is not None:
            what = f"one of {', '.join(self.choices)}"
        elif self.integer:
            what = f"an integer in [{self.lo:g}, {self.hi:g}]"
        else:
            what = f"a number in [{self.lo:g}, {self.hi:g}]"
        return what + (" (or null)" if self.nullable else "")

    def admits(self, v: Any) -> bool:
        if v is None:
            return self.nullable
        if self.choices is not None:
            return isinstance(v, str) and v in self.choices
        if isinstance(v, bool) or not isinstance(v, int if self.integer else (int, float)):
            return False
        lo, hi = self.lo, self.hi
        return lo is not None and hi is not None and math.isfinite(v) and lo <= v <= hi

    def to_json(self) -> dict:
        """The bound for ``GET /engines``: minimum/maximum or choices, integer, nullable, unit, cost."""
        out: dict = {"integer": self.integer, "nullable": self.nullable, "unit": self.unit, "cost": self.cost}
        if self.choices is not None:
            out["choices"] = list(self.choices)
        else:
            out.update(minimum=self.lo, maximum=self.hi)
        return out


def option(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    integer: bool = False,
    choices: tuple[str, ...] | None = None,
    unit: str | None = None,
    cost: str | None = None,
) -> Any:
    """A dataclass field of an options class with its bounds (``nullable`` when the default is None).

    Example: ``preview_horizon: float = option(1.6, lo=0.05, hi=5.0, unit="s", cost=PREVIEW_SECONDS)``.
    """
    bounds = Bounds(lo, hi, integer, tuple(choices) if choices is not None else None, default is None, unit, cost)
    if not bounds.admits(default):
        raise TypeError(f"the default {default!r} is not {bounds.describe()}")
    return field(default=default, metadata={BOUNDS: bounds})


def bounds_of(f: Field) -> Bounds:
    """The bounds declared on an options field (TypeError for a field not declared with :func:`option`)."""
    try:
        return f.metadata[BOUNDS]
    except KeyError:
        raise TypeError(f"option {f.name} is declared without bounds: use engine.engines.options.option") from None


def option_bounds(options_type: type) -> dict[str, Bounds]:
    """Every option of an options class with its bounds, in declaration order."""
    return {f.name: bounds_of(f) for f in fields(options_type)}


def check_options(options: Any) -> None:
    """Refuse an option out of its declared bounds: OptionError naming the option and the bound (422)."""
    for f in fields(options):
        b = bounds_of(f)
        v = getattr(options, f.name)
        if not b.admits(v):
            raise OptionError(
                f.name,
                f"option {f.name} must be {b.describe()}, got {v!r:.80}",
                bound=b.describe(),
                minimum=b.lo,
                maximum=b.hi,
                choices=list(b.choices) if b.choices is not None else None,
            )


@dataclass(frozen=True)
class EngineOptions:
    """Base of every engine's options: its fields declared with :func:`option`, checked on construction."""

    def __post_init__(self) -> None:
        check_options(self)


def options_from_dict(options_type: type, values: dict | None) -> Any:
    """An options dataclass from a dict, refusing unknown names and values out of bounds."""
    values = dict(values or {})
    names = [f.name for f in fields(options_type)]
    unknown = sorted(set(values) - set(names), key=str)
    if unknown:
        raise ParameterError(
            f"unknown option(s) {', '.join(map(str, unknown))}; known: {', '.join(names)}",
            field=f"options.{unknown[0]}",
        )
    return options_type(**values)


def options_schema(options_type: type) -> dict:
    """Option names with their defaults (for ``GET /engines``)."""
    return {f.name: f.default if f.default is not MISSING else None for f in fields(options_type)}
