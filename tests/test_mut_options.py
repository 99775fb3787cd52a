"""engine.engines.options judged whole (docs/results.md "tests", session 9, mut9a): each kind of bound in words,
what it admits at and past its ends, its JSON, the option() declaration's checks, and every refusal's evidence."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import pytest

from engine.engines.options import (
    BASIS_SIZE,
    PREVIEW_SECONDS,
    Bounds,
    EngineOptions,
    bounds_of,
    check_options,
    option,
    option_bounds,
    options_from_dict,
    options_schema,
)
from engine.errors import OptionError, ParameterError


@dataclass(frozen=True)
class Opts(EngineOptions):
    horizon: float = option(1.5, lo=0.05, hi=5.0, unit="s", cost=PREVIEW_SECONDS)
    size: int | None = option(None, lo=4, hi=100, integer=True, cost=BASIS_SIZE)
    mode: str = option("a", choices=("a", "b"))
    passes: int = option(2, lo=1, hi=3, integer=True)


def test_a_bound_in_words_names_its_kind_its_ends_and_null():
    assert Bounds(0.05, 5.0).describe() == "a number in [0.05, 5]"
    assert Bounds(1, 3, integer=True).describe() == "an integer in [1, 3]"
    assert Bounds(4, 100, integer=True, nullable=True).describe() == "an integer in [4, 100] (or null)"
    assert Bounds(choices=("a", "b", "c")).describe() == "one of a, b, c"
    assert Bounds(choices=("a",), nullable=True).describe() == "one of a (or null)"
    with pytest.raises(TypeError, match="unknown cost 'time'"):
        Bounds(0.0, 1.0, cost="time")
    with pytest.raises(TypeError):
        Bounds(0.0)  # a number needs both ends


def test_a_bound_admits_its_closed_interval_and_nothing_else():
    b = Bounds(0.5, 2.0)
    assert [b.admits(v) for v in (0.5, 2.0, 1, 1.25)] == [True] * 4
    assert [b.admits(v) for v in (0.4999, 2.0001, math.nan, math.inf, True, "1", None)] == [False] * 7
    i = Bounds(1, 3, integer=True)
    assert [i.admits(v) for v in (1, 3, 2)] == [True] * 3
    assert [i.admits(v) for v in (0, 4, 2.0, False, None)] == [False] * 5
    assert Bounds(1, 3, integer=True, nullable=True).admits(None)
    c = Bounds(choices=("a", "b"))
    assert c.admits("a") and c.admits("b") and not c.admits("c") and not c.admits(1) and not c.admits(None)


def test_a_bounds_json_is_what_get_engines_publishes():
    assert Bounds(0.05, 5.0, unit="s", cost=PREVIEW_SECONDS).to_json() == {
        "integer": False,
        "nullable": False,
        "unit": "s",
        "cost": PREVIEW_SECONDS,
        "minimum": 0.05,
        "maximum": 5.0,
    }
    assert Bounds(choices=("a", "b"), nullable=True).to_json() == {
        "integer": False,
        "nullable": True,
        "unit": None,
        "cost": None,
        "choices": ["a", "b"],
    }


def test_an_option_declares_its_bounds_on_its_field_and_its_default_must_be_admitted():
    b = option_bounds(Opts)
    assert list(b) == ["horizon", "size", "mode", "passes"]  # declaration order
    assert b["horizon"] == Bounds(0.05, 5.0, False, None, False, "s", PREVIEW_SECONDS)
    assert b["size"] == Bounds(4, 100, True, None, True, None, BASIS_SIZE)  # a None default: nullable
    assert b["mode"] == Bounds(None, None, False, ("a", "b"), False, None, None)
    with pytest.raises(TypeError, match=r"the default 9 is not an integer in \[1, 3\]"):
        option(9, lo=1, hi=3, integer=True)
    with pytest.raises(TypeError, match="the default 'z' is not one of a, b"):
        option("z", choices=["a", "b"])
    assert option("a", choices=["a", "b"]).metadata["quadgait.bounds"].choices == ("a", "b")  # a list kept as tuple

    @dataclass(frozen=True)
    class Bare(EngineOptions):
        x: float = field(default=1.0)

    with pytest.raises(TypeError, match="option x is declared without bounds"):
        Bare()
    with pytest.raises(TypeError, match="option x is declared without bounds"):
        bounds_of(next(iter(Bare.__dataclass_fields__.values())))


@pytest.mark.parametrize(
    "values, option_name, bound, lo, hi, choices",
    [
        ({"horizon": 6.0}, "horizon", "a number in [0.05, 5]", 0.05, 5.0, None),
        ({"size": 3}, "size", "an integer in [4, 100] (or null)", 4, 100, None),
        ({"mode": "c"}, "mode", "one of a, b", None, None, ["a", "b"]),
        ({"passes": 2.5}, "passes", "an integer in [1, 3]", 1, 3, None),
    ],
)
def test_an_option_out_of_its_bound_is_refused_with_the_bound_as_evidence(values, option_name, bound, lo, hi, choices):
    with pytest.raises(OptionError) as e:
        options_from_dict(Opts, values)
    err = e.value
    assert (err.option, err.field, err.bound, err.minimum, err.maximum, err.choices) == (
        option_name,
        f"options.{option_name}",
        bound,
        lo,
        hi,
        choices,
    )
    assert err.message == f"option {option_name} must be {bound}, got {values[option_name]!r}"


def test_a_long_bad_value_is_cut_in_the_message():
    with pytest.raises(OptionError) as e:
        Opts(mode="x" * 200)
    assert e.value.message.endswith("got " + repr("x" * 200)[:80])


def test_unknown_options_are_all_named_the_first_as_the_field():
    with pytest.raises(ParameterError) as e:
        options_from_dict(Opts, {"zeta": 1, "alpha": 2, "horizon": 1.0})
    assert type(e.value) is ParameterError and e.value.field == "options.alpha"
    assert e.value.message == "unknown option(s) alpha, zeta; known: horizon, size, mode, passes"
    assert options_from_dict(Opts, None) == Opts() == options_from_dict(Opts, {})
    assert options_from_dict(Opts, {"size": 10, "mode": "b"}) == Opts(size=10, mode="b")
    check_options(Opts(passes=3))  # at the bound: accepted


def test_unknown_options_of_mixed_key_types_are_refused_by_name_not_a_type_error():
    """A Python caller's dict may have non-string keys: they are sorted by their text, never compared raw."""
    with pytest.raises(ParameterError) as e:
        options_from_dict(Opts, {3: 1, "alpha": 2, None: 0})
    assert e.value.message.startswith("unknown option(s) 3, None, alpha; known:")


def test_the_options_schema_is_every_option_with_its_default():
    assert options_schema(Opts) == {"horizon": 1.5, "size": None, "mode": "a", "passes": 2}
