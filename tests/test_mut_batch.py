"""The batch's contracts, judged whole function by function (docs/results.md "tests", session 9, mut9a).

engine.batch.spec: what a spec parses to (every field of the Generator and of each task, the defaults being the
walk command's and POST /walks' own), what it refuses (the field named, the message naming the value and the
bound), and the tasks' rows. The plans are compared with a second computation (plan_walk / make_plan called
directly with the same values), never with numbers of a previous run. All fast: parsing and planning only.
"""

from __future__ import annotations

import hashlib
import inspect
import json

import pytest

import engine.batch.spec as spec_mod
from engine.batch.plans import Family, draw_plan
from engine.batch.spec import (
    BatchSpec,
    Generator,
    WalkTask,
    canonical,
    error_of,
    load_spec,
    parse_spec,
    tasks,
)
from engine.engines import DEFAULT_ENGINE
from engine.errors import EngineError, ParameterError, PlanError
from engine.identification.dataset import FAMILIES
from engine.planning.footsteps import Timing, footsteps_from_json, make_plan, plan_walk
from engine.robots.params import TALOS


def refused(spec) -> ParameterError:
    with pytest.raises(ParameterError) as e:
        parse_spec(spec)
    assert type(e.value) is ParameterError
    return e.value


# ----------------------------------------------------------------------------- generate: what it parses to


def test_a_minimal_generate_spec_takes_every_default():
    """{"generate": {"count"}} alone: seed 0, the identification's six families in their order, the walk
    command's sampling period, the default engine, no parts, no options, the best model class."""
    s = parse_spec({"generate": {"count": 3}})
    ts = inspect.signature(plan_walk).parameters["sampling_period"].default
    assert s == BatchSpec(
        "talos",
        generator=Generator(3, 0, tuple(Family(f) for f in FAMILIES), ts, (DEFAULT_ENGINE,), (), (), None),
    )
    g = s.generator
    assert type(g.count) is int and type(g.seed) is int and type(g.sampling_period) is float
    assert s.walks == () and s.size == 3 and s.source == {"generate": {"count": 3}}


def test_a_full_generate_spec_keeps_every_field():
    source = {
        "robot": "talos",
        "generate": {
            "count": 4,
            "seed": 7,
            "sampling_period": 0.01,
            "families": [
                "sideways",
                {"name": "mine", "steps": [2, 5], "stride": 0.1, "turn": [-0.2, 0.3]},
                {"name": "backward"},  # a known family given as an object without ranges: the identification's
            ],
        },
        "engines": ["online2", "cart_table"],
        "include": ["simulation"],  # implies the joints (both are parts of the whole-body motion)
        "options": {"online2": {"passes": 1, "horizon": 1.2}},
        "model_class": "paper",
    }
    s = parse_spec(json.loads(json.dumps(source)))
    g = s.generator
    assert (g.count, g.seed, g.sampling_period) == (4, 7, 0.01)
    assert g.families == (
        Family("sideways"),
        Family("mine", (("steps", (2.0, 5.0)), ("stride", (0.1, 0.1)), ("turn", (-0.2, 0.3)))),
        Family("backward"),
    )
    assert g.engines == ("online2", "cart_table")  # the spec's order: a row's engine is engines[row % E]
    assert g.include == ("joints", "simulation")
    assert g.options == (("online2", canonical({"passes": 1, "horizon": 1.2})),)
    assert g.model_class == "paper"
    assert s.size == 8 and s.source == source and s.robot == "talos"


def test_include_as_an_object_of_booleans_is_the_list_of_the_true_ones():
    as_dict = parse_spec({"generate": {"count": 1}, "include": {"joints": False, "multibody": True}}).generator
    assert as_dict.include == ("joints", "multibody")  # multibody implies the joints
    only = parse_spec({"generate": {"count": 1}, "include": {"joints": True, "simulation": False}}).generator
    assert only.include == ("joints",)
    none = parse_spec({"generate": {"count": 1}, "include": {"joints": False}}).generator
    assert none.include == ()


def test_the_digest_is_the_sha256_of_the_canonical_source_whatever_its_key_order():
    a = parse_spec({"generate": {"count": 2, "seed": 1}, "engines": ["cart_table"]})
    b = parse_spec({"engines": ["cart_table"], "generate": {"seed": 1, "count": 2}})
    want = hashlib.sha256(b'{"engines":["cart_table"],"generate":{"count":2,"seed":1}}').hexdigest()
    assert a.digest() == b.digest() == want
    assert parse_spec({"generate": {"count": 3, "seed": 1}, "engines": ["cart_table"]}).digest() != want


# ----------------------------------------------------------------------------- generate: what it refuses


@pytest.mark.parametrize(
    "spec, field, evidence",
    [
        ("walks", "spec", ["JSON object"]),
        ({"generate": {"count": 3}, "colour": 1}, "colour", ["'colour'", "robot, walks, generate"]),
        ({"robot": "", "generate": {"count": 3}}, "robot", ["robot"]),
        ({"robot": 3, "generate": {"count": 3}}, "robot", ["robot"]),
        ({"robot": "talos"}, "walks", ["'walks'", "'generate'"]),
        ({"generate": [3]}, "generate", ["generate"]),
        ({"generate": {"count": 3, "size": 2}}, "generate.size", ["'size'", "count, seed, families"]),
        ({"generate": {"count": True}}, "generate.count", ["generate.count", "an integer", "True"]),
        ({"generate": {"count": 0}}, "generate.count", ["generate.count", "at least 1", "got 0"]),
        ({"generate": {"count": 3, "seed": 1.5}}, "generate.seed", ["generate.seed", "an integer", "1.5"]),
        ({"generate": {"count": 3, "sampling_period": 5e-5}}, "generate.sampling_period", ["at least 0.0001"]),
        ({"generate": {"count": 3, "sampling_period": "fast"}}, "generate.sampling_period", ["a finite number"]),
        ({"generate": {"count": 3, "sampling_period": float("nan")}}, "generate.sampling_period", ["nan"]),
        ({"generate": {"count": 3, "sampling_period": float("inf")}}, "generate.sampling_period", ["inf"]),
        ({"generate": {"count": 3, "families": "mixed"}}, "generate.families", ["non-empty list"]),
        ({"generate": {"count": 3, "families": [3]}}, "generate.families[0]", ["generate.families[0]", "object"]),
        ({"generate": {"count": 3, "families": ["mixed", "flying"]}}, "generate.families[1]", ["'flying'"]),
        ({"generate": {"count": 3, "families": [{"steps": 3}]}}, "generate.families[0].name", ["'name'"]),
        ({"generate": {"count": 3, "families": [{"name": ""}]}}, "generate.families[0].name", ["'name'"]),
        ({"generate": {"count": 3, "families": [{"name": "f", "legs": 2}]}}, "generate.families[0].legs", ["'legs'"]),
        ({"generate": {"count": 3, "families": [{"name": "f"}]}}, "generate.families[0].name", ["'f'", "ranges"]),
        (
            {"generate": {"count": 3, "families": [{"name": "f", "stride": [0.1, 0.2, 0.3]}]}},
            "generate.families[0].stride",
            ["generate.families[0].stride", "[low, high]"],
        ),
        (
            {"generate": {"count": 3, "families": [{"name": "f", "steps": [0, 3]}]}},
            "generate.families[0].steps",
            ["at least 1", "got 0"],
        ),
        (
            {"generate": {"count": 3, "families": [{"name": "f", "steps": [2, 3.5]}]}},
            "generate.families[0].steps",
            ["an integer", "3.5"],
        ),
        (
            {"generate": {"count": 3, "families": [{"name": "f", "turn": [0.3, -0.1]}]}},
            "generate.families[0].turn",
            ["generate.families[0].turn", "high end is below its low end"],
        ),
        ({"generate": {"count": 3}, "engines": "online1"}, "engines", ["engines", "distinct"]),
        ({"generate": {"count": 3}, "engines": []}, "engines", ["engines"]),
        ({"generate": {"count": 3}, "engines": ["online1", "teleport"]}, "engines[1]", ["'teleport'", "online2"]),
        ({"generate": {"count": 3}, "options": []}, "options", ["options", "object"]),
        ({"generate": {"count": 3}, "options": {"online2": {}}}, "options.online2", ["'online2'", "not one of"]),
        (
            {"generate": {"count": 3}, "options": {"online1": {"eps": {"a": 1}}}},
            "options.online1.eps",
            ["options.online1.eps", "a number, a boolean"],
        ),
        ({"generate": {"count": 3}, "options": {"online1": [1]}}, "options.online1", ["options.online1", "object"]),
        ({"generate": {"count": 3}, "include": "joints"}, "include", ["include", "list of part names"]),
        ({"generate": {"count": 3}, "include": {"legs": True}}, "include.legs", ["'legs'", "joints, multibody"]),
        (
            {"generate": {"count": 3}, "include": {"joints": "yes"}},
            "include.joints",
            ["include.joints", "true or false"],
        ),
        ({"generate": {"count": 3}, "include": ["joints", "legs"]}, "include[1]", ["'legs'", "joints, multibody"]),
        ({"generate": {"count": 3}, "model_class": "best"}, "model_class", ["'best'", "paper, paper_walk_frame"]),
        # the refusals in the spec's own spelling
        ({"walks": []}, "walks", ["walks", "non-empty list"]),
        ({"generate": {"seed": 1}}, "generate.count", ["generate.count", "missing"]),
        ({"generate": {"count": 1}, "engines": ["x"]}, "engines[0]", ["known: cart_table, offline, online1, online2"]),
        (
            {"generate": {"count": 1, "families": [{"name": "f", "steps": [2.5, 3]}]}},
            "generate.families[0].steps",
            ["an integer", "2.5"],
        ),
        (
            {"generate": {"count": 1, "families": [{"name": "f", "steps": [1, 0]}]}},
            "generate.families[0].steps",
            ["at least 1", "got 0"],
        ),
    ],
)
def test_a_bad_generate_spec_is_refused_naming_the_field_and_the_value(spec, field, evidence):
    e = refused(spec)
    assert e.field == field
    for word in evidence:
        assert word in e.message, (word, e.message)


@pytest.mark.parametrize("walks", [[], {"plan": {}}, "walk"])
def test_walks_that_are_not_a_non_empty_list_are_refused_in_words(walks):
    """The whole message (the substring checks above admit a message with anything around them)."""
    e = refused({"walks": walks})
    assert e.field == "walks" and e.message == "walks must be a non-empty list of /walks bodies"


def test_the_batch_size_bound_counts_rows_of_every_engine(monkeypatch):
    monkeypatch.setattr(spec_mod, "MAX_WALKS", 6)
    assert parse_spec({"generate": {"count": 3}, "engines": ["cart_table", "online1"]}).size == 6  # at the bound
    e = refused({"generate": {"count": 4}, "engines": ["cart_table", "online1"]})
    assert e.field == "generate.count" and "at most 6 rows" in e.message and "4 x 2" in e.message
    assert len(parse_spec({"walks": [{"walk": {"steps": 1}}] * 6}).walks) == 6
    e = refused({"walks": [{"walk": {"steps": 1}}] * 7})
    assert e.field == "walks" and "at most 6 walks" in e.message and "got 7" in e.message


def test_a_family_range_may_be_negative_but_steps_are_at_least_one():
    g = parse_spec(
        {"generate": {"count": 1, "families": [{"name": "f", "turn": [-0.3, -0.1], "lateral": -0.02, "steps": 1}]}}
    ).generator
    assert g.families[0].ranges == (("steps", (1.0, 1.0)), ("turn", (-0.3, -0.1)), ("lateral", (-0.02, -0.02)))


# ----------------------------------------------------------------------------- walks: what they parse to


def test_listed_walks_are_kept_as_canonical_json_in_their_order():
    walks = [
        {"walk": {"steps": 2, "width": None}, "engine": "cart_table", "robot": "talos"},
        {"footsteps": [{"side": "left", "x": 0, "y": 0.1}], "timing": {"single_support": 0.0}},
        {
            "walk": {"steps": 1, "stride": 0.1, "turn": 0.1, "lateral": 0.01},
            "sampling_period": 1e-4,
            "options": {"eps": 1, "flag": True, "name": "x", "list": [1]},
            "include": ["multibody"],
            "model_class": "feet_input",
        },
    ]
    s = parse_spec(walks)  # a bare list is the spec's walks
    assert s.walks == tuple(canonical(b) for b in walks) and s.generator is None
    assert s.size == 3 and s.robot == "talos" and s.source == {"walks": walks}


@pytest.mark.parametrize(
    "body, field, evidence",
    [
        (3, "walks[1]", ["walks[1]", "object"]),
        ({"walk": {"steps": 2}, "colour": 1}, "walks[1].colour", ["'colour'", "footsteps, walk"]),
        ({"walk": {"steps": 2}, "robot": "g1"}, "walks[1].robot", ["'talos'", "'g1'"]),
        ({}, "walks[1].walk", ["'footsteps'", "'walk'"]),
        ({"walk": {"steps": 2}, "footsteps": []}, "walks[1].walk", ["'footsteps'", "'walk'"]),
        ({"walk": 2}, "walks[1].walk", ["walks[1].walk", "object"]),
        ({"walk": {"steps": 2, "speed": 1}}, "walks[1].walk.speed", ["'speed'", "steps, stride, width"]),
        ({"walk": {"stride": 0.1}}, "walks[1].walk.steps", ["walk.steps", "missing"]),
        ({"walk": {"steps": 0}}, "walks[1].walk.steps", ["walks[1].walk.steps", "at least 1"]),
        ({"walk": {"steps": 2.0}}, "walks[1].walk.steps", ["an integer", "2.0"]),
        ({"walk": {"steps": 2, "turn": "left"}}, "walks[1].walk.turn", ["walks[1].walk.turn", "'left'"]),
        ({"walk": {"steps": 2, "lateral": None}}, "walks[1].walk.lateral", ["None"]),
        ({"footsteps": [{"side": "up", "x": 0, "y": 0}]}, "walks[1].footsteps[0].side", ["side"]),
        ({"walk": {"steps": 2}, "timing": 0.8}, "walks[1].timing", ["walks[1].timing", "object"]),
        ({"walk": {"steps": 2}, "timing": {"swing": 0.8}}, "walks[1].timing.swing", ["'swing'", "single_support"]),
        ({"walk": {"steps": 2}, "timing": {"double_support": -0.1}}, "walks[1].timing.double_support", ["at least 0"]),
        ({"walk": {"steps": 2}, "sampling_period": 5e-5}, "walks[1].sampling_period", ["at least 0.0001"]),
        ({"walk": {"steps": 2}, "engine": "teleport"}, "walks[1].engine", ["'teleport'", "cart_table"]),
        ({"walk": {"steps": 2}, "options": 1}, "walks[1].options", ["walks[1].options", "object"]),
        ({"walk": {"steps": 2}, "options": {"eps": None}}, "walks[1].options.eps", ["walks[1].options.eps"]),
        ({"walk": {"steps": 2}, "include": {"legs": True}}, "walks[1].include.legs", ["'legs'"]),
        ({"walk": {"steps": 2}, "model_class": "best"}, "walks[1].model_class", ["'best'", "feet_input"]),
    ],
)
def test_a_bad_listed_walk_is_refused_naming_the_field_and_the_value(body, field, evidence):
    e = refused({"walks": [{"walk": {"steps": 1}}, body]})
    assert e.field == field
    for word in evidence:
        assert word in e.message, (word, e.message)


@pytest.mark.parametrize(
    "spec, field",
    [
        ({"walks": []}, "walks"),
        ({"walks": {"walk": {"steps": 1}}}, "walks"),
        ({"walks": [{"walk": {"steps": 1}}], "generate": {"count": 1}}, "walks"),
        ({"walks": [{"walk": {"steps": 1}}], "include": ["joints"]}, "include"),
        ({"walks": [{"walk": {"steps": 1}}], "options": {}}, "options"),
        ({"walks": [{"walk": {"steps": 1}}], "model_class": "paper"}, "model_class"),
    ],
)
def test_a_walks_spec_names_what_belongs_elsewhere(spec, field):
    e = refused(spec)
    assert e.field == field
    if field not in ("walks",):
        assert f"{field!r} belongs to 'generate'" in e.message


def test_a_spec_file_is_the_spec_of_its_json_and_a_bad_file_is_refused_naming_it(tmp_path):
    src = {"walks": [{"walk": {"steps": 2}}]}
    (tmp_path / "s.json").write_text(json.dumps(src))
    assert load_spec(tmp_path / "s.json") == parse_spec(src)
    assert load_spec(str(tmp_path / "s.json")) == parse_spec(src)
    with pytest.raises(ParameterError) as e:
        load_spec(tmp_path / "missing.json")
    assert e.value.field == "spec" and "missing.json" in e.value.message and "cannot read" in e.value.message
    (tmp_path / "bad.json").write_text("{walks")
    with pytest.raises(ParameterError) as e:
        load_spec(tmp_path / "bad.json")
    assert e.value.field == "spec" and "bad.json" in e.value.message and "not JSON" in e.value.message
    (tmp_path / "no.json").write_text('{"walks": []}')
    with pytest.raises(ParameterError) as e:
        load_spec(tmp_path / "no.json")
    assert e.value.field == "walks"


# ----------------------------------------------------------------------------- tasks


def test_a_listed_walk_is_the_walk_command_of_its_body_and_its_defaults_are_the_commands():
    """Each task's plan is plan_walk / make_plan called with the body's values (the defaults plan_walk's own),
    and every other field of the task is the body's."""
    footsteps = [
        {"side": "right", "x": 0.0, "y": -0.1},
        {"side": "left", "x": 0.1, "y": 0.1},
        {"side": "right", "x": 0.2, "y": -0.1},
    ]
    walks = [
        {"walk": {"steps": 3}},
        {
            "walk": {"steps": 2, "stride": 0.15, "width": 0.2, "turn": 0.1, "lateral": 0.02},
            "timing": {"single_support": 0.9, "final_double_support": 1.2},
            "sampling_period": 0.01,
            "engine": "cart_table",
            "options": {"horizon": 1.5},
            "include": {"multibody": True},
            "model_class": "paper",
        },
        {"footsteps": footsteps, "engine": "online2", "timing": {"double_support": 0.2}},
    ]
    got = tasks(parse_spec({"walks": walks}), TALOS)
    t = Timing(single_support=0.9, final_double_support=1.2)
    want = [
        WalkTask(0, 0, DEFAULT_ENGINE, "", plan_walk(TALOS, 3, engine=DEFAULT_ENGINE)),
        WalkTask(
            1,
            1,
            "cart_table",
            "",
            plan_walk(TALOS, 2, 0.15, 0.2, 0.1, 0.02, t, 0.01, engine="cart_table"),
            {"horizon": 1.5},
            ("joints", "multibody"),
            "paper",
        ),
        WalkTask(
            2,
            2,
            "online2",
            "",
            make_plan(footsteps_from_json(footsteps), TALOS, Timing(double_support=0.2), 0.005, engine="online2"),
        ),
    ]
    assert got == want
    assert got[1].plan.timing == t and got[1].plan.sampling_period == 0.01  # the timing's other fields kept


def test_a_listed_walk_the_robot_cannot_walk_is_a_task_carrying_its_error():
    got = tasks(parse_spec({"walks": [{"walk": {"steps": 2}}, {"walk": {"steps": 3, "stride": 5.0}}]}), TALOS)
    assert got[0].error is None and got[0].plan is not None
    bad = got[1]
    assert (bad.row, bad.walk, bad.plan) == (1, 1, None)
    with pytest.raises(PlanError) as e:
        plan_walk(TALOS, 3, 5.0, engine=DEFAULT_ENGINE)
    assert bad.error == ("PlanError", e.value.message, e.value.field) and e.value.field


def test_generated_tasks_are_one_row_per_walk_and_engine_sharing_the_walks_plan():
    s = parse_spec(
        {
            "generate": {"count": 3, "seed": 5, "families": ["forward_slow", "sideways"]},
            "engines": ["cart_table", "online1"],
            "options": {"online1": {"eps": 1.0}},
            "include": ["joints"],
            "model_class": "paper",
        }
    )
    got = tasks(s, TALOS)
    fams = [Family("forward_slow"), Family("sideways")]
    want = []
    for i in range(3):
        plan = draw_plan(fams[i % 2], TALOS, 5, i, 0.005)
        for j, e in enumerate(("cart_table", "online1")):
            opts = {"eps": 1.0} if e == "online1" else {}
            want.append(WalkTask(2 * i + j, i, e, fams[i % 2].name, plan, opts, ("joints",), "paper"))
    assert got == want


def test_a_generated_walk_that_cannot_be_drawn_is_a_row_of_each_engine_with_its_error():
    # strides no robot takes: every draw fails, the walk's rows carry the draw's error
    fam = {"name": "far", "stride": [4.0, 5.0], "steps": 2}
    s = parse_spec({"generate": {"count": 1, "families": [fam]}, "engines": ["cart_table", "online2"]})
    got = tasks(s, TALOS)
    with pytest.raises(PlanError) as e:
        draw_plan(s.generator.families[0], TALOS, 0, 0, 0.005)
    err = ("PlanError", e.value.message, e.value.field)
    assert [(t.row, t.walk, t.engine, t.family, t.plan, t.error) for t in got] == [
        (0, 0, "cart_table", "far", None, err),
        (1, 0, "online2", "far", None, err),
    ]


def test_an_error_of_a_row_is_its_class_message_and_field():
    assert error_of(PlanError("too far", field="footsteps[2].x")) == ("PlanError", "too far", "footsteps[2].x")
    assert error_of(EngineError("no")) == ("EngineError", "no", None)
    assert error_of(ValueError("boom")) == ("ValueError", "boom", None)


# ----------------------------------------------------------------------------- plans.draw_plan


def test_a_family_with_ranges_draws_each_value_uniformly_from_walk_index_and_seed_alone():
    """draw_plan judged whole: walk i's values come from default_rng([seed, i]), one uniform draw per range in the
    family's order (a fixed value is not drawn), the timings on the sample grid, every value not given the walk
    command's default; the plan is plan_walk of those values."""
    import numpy as np

    fam = Family(
        "mine", (("steps", (2.0, 4.0)), ("stride", (0.05, 0.15)), ("turn", (0.1, 0.1)), ("single_support", (0.6, 0.9)))
    )
    base = Timing()
    sig = inspect.signature(plan_walk).parameters
    for seed, index, ts in ((3, 0, 0.005), (3, 7, 0.005), (11, 2, 0.01)):
        rng = np.random.default_rng([seed, index])
        steps, stride, ss = rng.uniform(2.0, 4.0), rng.uniform(0.05, 0.15), rng.uniform(0.6, 0.9)  # turn is fixed
        timing = Timing(single_support=round(round(ss / ts) * ts, 9), double_support=base.double_support)
        want = plan_walk(
            TALOS, int(round(steps)), stride, sig["width"].default, 0.1, sig["lateral"].default, timing, ts
        )
        got = draw_plan(fam, TALOS, seed, index, ts)
        assert got == want
        assert abs(got.timing.single_support / ts - round(got.timing.single_support / ts)) < 1e-9
    # nothing but the double support given: the walk command's 10 steps, its stride, width, turn and lateral
    only = draw_plan(Family("ds", (("double_support", (0.1, 0.3)),)), TALOS, 1, 1, 0.005)
    rng = np.random.default_rng([1, 1])
    ds = round(round(rng.uniform(0.1, 0.3) / 0.005) * 0.005, 9)
    assert only == plan_walk(TALOS, 10, timing=Timing(single_support=base.single_support, double_support=ds))


@pytest.mark.parametrize(
    "key, value",
    [
        ("steps", 3.0),
        ("stride", 0.1),
        ("width", 0.22),
        ("turn", 0.1),
        ("lateral", 0.02),
        ("single_support", 0.7),
        ("double_support", 0.1),
    ],
)
def test_each_range_key_of_a_family_sets_its_own_walk_command_value(key, value):
    """A family fixing one value of RANGE_KEYS (low = high: not drawn) walks plan_walk with that value and every other
    the walk command's default: each key is read under its own name (session 9 seed 4's draw_plan 94, the width)."""
    from engine.batch.plans import RANGE_KEYS

    assert key in RANGE_KEYS
    kw = {"steps": 10, "stride": 0.2, "width": None, "turn": 0.0, "lateral": 0.0}
    t = {"single_support": Timing().single_support, "double_support": Timing().double_support}
    (kw if key in kw else t)[key] = int(value) if key == "steps" else value
    want = plan_walk(TALOS, kw.pop("steps"), **kw, timing=Timing(**t), sampling_period=0.005)
    assert draw_plan(Family("one", ((key, (value, value)),)), TALOS, 2, 5, 0.005) == want


def test_a_known_family_without_ranges_is_drawn_as_the_identification_draws_it():
    import numpy as np

    from engine.identification.dataset import random_plan

    for name in ("sideways", "turn_in_place"):
        want = random_plan(np.random.default_rng([4, 3]), TALOS, 0.005, family=name)
        assert draw_plan(Family(name), TALOS, 4, 3, 0.005) == want


def test_a_family_no_draw_of_which_the_robot_can_walk_names_itself_the_draws_and_the_last_refusal():
    from engine.identification.dataset import MAX_DRAWS

    fam = Family("far", (("stride", (4.0, 5.0)), ("steps", (2.0, 2.0))))
    with pytest.raises(PlanError) as e:
        draw_plan(fam, TALOS, 0, 0, 0.005)
    # the last draw's own refusal, by the same draw made alone
    import numpy as np

    rng = np.random.default_rng([0, 0])
    for _ in range(MAX_DRAWS):
        stride = rng.uniform(4.0, 5.0)
    with pytest.raises(PlanError) as last:
        plan_walk(TALOS, 2, stride)
    m = e.value.message
    assert m.startswith(f"no valid walk of family 'far' in {MAX_DRAWS} draws inside the robot's limits; the last: ")
    assert m.endswith(last.value.message) and e.value.field == last.value.field and e.value.field
    # a range straddling the limit: the draws go on after each refusal, to the first the robot can walk
    wide = Family("wide", (("stride", (0.1, 2.0)), ("steps", (2.0, 2.0))))
    rng, refusals = np.random.default_rng([0, 0]), 0
    while True:
        try:
            want = plan_walk(TALOS, 2, rng.uniform(0.1, 2.0))
            break
        except PlanError:
            refusals += 1
    assert refusals >= 1 and draw_plan(wide, TALOS, 0, 0, 0.005) == want


# ----------------------------------------------------------------------------- work: a task's row


def _fake_pattern(metrics, *, model=None, sim=None, joints=None, mb=None):
    from types import SimpleNamespace

    import numpy as np

    n = 4
    return SimpleNamespace(
        metrics=metrics,
        n_samples=n,
        model=model,
        model_class="paper" if model else None,
        t=np.arange(n) * 0.005,
        com=np.ones((n, 3)),
        zmp_reference=np.full((n, 2), 2.0),
        zmp=np.full((n, 2), 3.0),
        jerk=np.full((n, 2), 4.0),
        zmp_multibody=mb,
        joints=joints,
        extras={} if sim is None else {"simulation": sim},
    )


def test_a_pattern_row_carries_every_metric_and_array_and_the_support_verdict():
    """_pattern_row judged whole: the metric columns (None where a metric is absent), every metric in the JSON
    (numpy scalars as numbers, non-finite ones null), the arrays, the model's version and class, and the verdict:
    supported when the engine's and the multi-body ZMP's margins are both >= 0, else unsupported."""
    from types import SimpleNamespace

    import numpy as np

    from engine.batch.work import METRIC_COLUMNS, _pattern_row

    metrics = {
        "zmp_error_max": np.float64(0.01),
        "zmp_error_rms": 0.005,
        "support_margin_min": 0.0,  # on the edge: supported
        "compute_seconds": 0.25,
        "relinearisations": np.int64(3),
        "odd": float("inf"),
    }
    mb = np.full((4, 2), 5.0)
    joints = SimpleNamespace(q=np.zeros((4, 7)))
    row = _pattern_row({"row": 9}, _fake_pattern(metrics, model={"version": "v4"}, joints=joints, mb=mb))
    p = _fake_pattern(metrics)
    for k in METRIC_COLUMNS:
        assert row[k] == (float(metrics[k]) if k in metrics else None) and (row[k] is None or type(row[k]) is float)
    assert json.loads(row["metrics"]) == {
        "zmp_error_max": 0.01,
        "zmp_error_rms": 0.005,
        "support_margin_min": 0.0,
        "compute_seconds": 0.25,
        "relinearisations": 3,
        "odd": None,
    }
    assert list(json.loads(row["metrics"])) == sorted(metrics)  # sorted keys: two runs' rows compare as text
    assert (row["row"], row["n_samples"], row["model_version"], row["model_class"]) == (9, 4, "v4", "paper")
    for k in ("t", "com", "zmp_reference", "zmp", "jerk"):
        np.testing.assert_array_equal(row[k], getattr(p, k))
    assert row["zmp_multibody"] is mb and row["joint_q"] is joints.q
    assert row["simulation"] is None and row["verdict"] == "supported"
    bare = _pattern_row({}, _fake_pattern(metrics))
    assert bare["model_version"] is None and bare["model_class"] is None and bare["joint_q"] is None
    assert bare["zmp_multibody"] is None
    for margins, verdict in (
        ((0.01, -1e-6), "unsupported"),
        ((-1e-6, 0.01), "unsupported"),
        ((0.01, 0.0), "supported"),
    ):
        m = {"support_margin_min": margins[0], "multibody_support_margin_min": margins[1]}
        assert _pattern_row({}, _fake_pattern(m))["verdict"] == verdict
    assert _pattern_row({}, _fake_pattern({"support_margin_min": -1e-6}))["verdict"] == "unsupported"
    # with the simulation part, its verdict and its JSON
    sim = {"verdict": "fell", "fall_reason": "tilt", "time": 1.5}
    r = _pattern_row({}, _fake_pattern({"support_margin_min": 0.02}, sim=sim))
    assert r["verdict"] == "fell" and json.loads(r["simulation"]) == sim


def test_a_worker_turns_each_task_into_its_row_or_its_error_row(talos):
    """Worker.run judged whole: a task with an error (or without a plan) is a failed row with the error's class,
    message and field; a quadratic engine whose model is missing fails with the context's reason; a walk that
    raises is a failed row of its error, with the time it took; a walk is _pattern_row of generate's pattern on
    the task's base row (every field of the task)."""
    import numpy as np

    from engine.batch.work import BatchContext, _base_row, _pattern_row
    from engine.generate import generate

    ctx = BatchContext("talos", models=(((0.005, "paper"), ("ModelNotIdentifiedError", "none here", "model_class")),))
    worker = ctx.worker()
    plan = plan_walk(TALOS, 2, 0.1)
    base = {
        "row": 5,
        "walk": 2,
        "engine": "cart_table",
        "family": "fam",
        "robot": talos.params.name,
        "plan": json.dumps(plan.to_dict()),
        "sampling_period": 0.005,
        "include": [],
        "options": json.dumps({"r": 1e-6, "qe": 1.0}, sort_keys=True),
    }
    task = WalkTask(5, 2, "cart_table", "fam", plan, {"r": 1e-6, "qe": 1.0})
    assert _base_row(task, talos.params.name) == base
    row = worker.run(task)
    p = generate(plan, talos.params, "cart_table", {"r": 1e-6, "qe": 1.0})
    want = _pattern_row(dict(base), p)
    for k, v in want.items():
        if k in ("compute_seconds", "metrics"):
            continue
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(row[k], v, err_msg=k)
        else:
            assert row[k] == v, k
    assert row["options"] == '{"qe": 1.0, "r": 1e-06}'
    err = ("PlanError", "too far", "footsteps[3].x")
    failed = worker.run(WalkTask(1, 1, "online1", "", None, error=err))
    assert failed == {
        **base,
        "row": 1,
        "walk": 1,
        "engine": "online1",
        "family": "",
        "plan": None,
        "sampling_period": None,
        "options": "{}",
        "verdict": "failed",
        "error_type": "PlanError",
        "error": "too far",
        "error_field": "footsteps[3].x",
    }
    nothing = worker.run(WalkTask(1, 1, "online1", "", None))
    assert (nothing["error_type"], nothing["error"], nothing["error_field"]) == ("PlanError", "no plan", None)
    missing = worker.run(WalkTask(2, 2, "online1", "", plan, model_class="paper"))
    assert (missing["verdict"], missing["error_type"], missing["error"], missing["error_field"]) == (
        "failed",
        "ModelNotIdentifiedError",
        "none here",
        "model_class",
    )
    bad = worker.run(WalkTask(3, 3, "cart_table", "", plan, {"r": -1.0}))
    assert bad["verdict"] == "failed" and bad["error_type"] == "OptionError" and bad["error_field"] == "options.r"
    assert bad["compute_seconds"] >= 0.0 and "r" in bad["error"]
    assert ctx.model_for(0.005, "paper") == ctx.models[0][1] and ctx.model_for(0.005, None) is None
    assert ctx.model_for(0.01, "paper") is None
    assert ctx.failed(task, err) == {
        **base,
        "verdict": "failed",
        "error_type": "PlanError",
        "error": "too far",
        "error_field": "footsteps[3].x",
    }


# ----------------------------------------------------------------------------- dataset.start


def test_a_data_sets_manifest_is_written_once_and_a_resume_must_be_of_the_same_spec(tmp_path):
    """BatchDataset.start judged whole: a new (or missing) folder gets the manifest and its staging folder and the
    manifest is returned; a folder with it again returns what is on disk; another spec's is refused naming both
    digests (field spec); a folder of other files is refused naming it (field out) and left untouched; a folder
    with only an empty staging folder is a new data set."""
    from engine.batch.dataset import MANIFEST, STAGING, BatchDataset, Manifest

    def manifest(digest):
        return Manifest(digest, 3, {"walks": []}, "talos", {}, ["j1"], 12.5)

    m = manifest("a" * 64)
    root = tmp_path / "new" / "d"
    got = BatchDataset(root).start(m)
    assert got == m.to_json() and got["digest"] == "a" * 64 and got["rows"] == 3
    assert json.loads((root / MANIFEST).read_text()) == m.to_json() and (root / STAGING).is_dir()
    # resumed: the manifest on disk is the one in force (its own models, time)
    on_disk = {**m.to_json(), "created": 1.0, "models": {"0.005/paper": {"version": "v2"}}}
    (root / MANIFEST).write_text(json.dumps(on_disk))
    assert BatchDataset(root).start(m) == on_disk
    other = manifest("b" * 12 + "c" * 52)
    with pytest.raises(ParameterError) as e:
        BatchDataset(root).start(other)
    assert e.value.field == "spec" and str(root) in e.value.message
    assert "digest aaaaaaaaaaaa," in e.value.message and "this spec's bbbbbbbbbbbb)" in e.value.message
    assert json.loads((root / MANIFEST).read_text()) == on_disk  # not overwritten
    # a folder of other files
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("mine")
    with pytest.raises(ParameterError) as e:
        BatchDataset(tmp_path / "notes").start(m)
    assert e.value.field == "out" and str(tmp_path / "notes") in e.value.message and "--out" in e.value.message
    assert sorted(p.name for p in (tmp_path / "notes").iterdir()) == ["a.txt"]
    # only a staging folder left by a first stage(): still a new data set
    (tmp_path / "staged" / STAGING).mkdir(parents=True)
    assert BatchDataset(tmp_path / "staged").start(m) == m.to_json()


# ----------------------------------------------------------------------------- runner.run_batch


class _Here:
    """An executor that computes the rows in this process (the runner's bookkeeping judged without processes)."""

    name, workers = "here", 1

    def __init__(self) -> None:
        self.ctxs: list = []
        self.closed = 0

    def run(self, ctx, todo):
        self.ctxs.append(ctx)
        worker = ctx.worker()

        def rows():
            try:
                for t in todo:
                    yield worker.run(t)
            finally:
                self.closed += 1

        return rows()

    def close(self) -> None:
        pass


def test_a_batch_run_computes_each_missing_row_once_reports_it_and_pins_its_models(tmp_path):
    """run_batch judged whole on an in-process executor: the summary's every field, progress from the rows found
    to the batch's size, the models every quadratic row used pinned in the manifest (a model missing for a class:
    its error, which its rows carry), the context the workers get, and a second run that computes nothing."""
    from engine.batch.dataset import open_dataset
    from engine.batch.runner import model_key, run_batch
    from engine.models.store import ModelStore

    walks = [
        {"walk": {"steps": 1, "stride": 0.1}, "engine": "cart_table"},
        {"walk": {"steps": 1, "stride": 5.0}, "engine": "cart_table"},  # refused: a failed row
        {"walk": {"steps": 1, "stride": 0.1}, "engine": "online1"},
        {"walk": {"steps": 1, "stride": 0.1}, "engine": "online1", "model_class": "paper"},
        {"walk": {"steps": 1}, "engine": "online2", "sampling_period": 0.01},  # no model at 10 ms
    ]
    spec = parse_spec({"walks": walks})
    seen = []
    ex = _Here()
    s = run_batch(
        spec,
        tmp_path / "d",
        ex,
        data_dir=tmp_path / "robots",
        cache_dir=tmp_path / "c",
        progress=lambda *a: seen.append(a),
    )
    assert seen == [(0, 5), (1, 5), (2, 5), (3, 5), (4, 5), (5, 5)]
    assert (s.out, s.rows, s.done, s.computed, s.resumed, s.failed) == (str(tmp_path / "d"), 5, 5, 5, 0, 2)
    assert s.by_engine == {"cart_table": 2, "online1": 2, "online2": 1} and list(s.by_engine) == sorted(s.by_engine)
    assert (
        s.by_verdict["failed"] == 2 and sum(s.by_verdict.values()) == 5 and list(s.by_verdict) == sorted(s.by_verdict)
    )
    assert sum(f["rows"] for f in s.files) == 5 and {f["engine"] for f in s.files} == set(s.by_engine)
    assert s.seconds > 0 and (s.executor, s.workers) == ("here", 1) and ex.closed == 1
    assert s.to_json()["walks_per_second"] == pytest.approx(5 / s.seconds) and s.to_json()["rows"] == 5
    ctx = ex.ctxs[0]
    assert (ctx.robot, ctx.data_dir, ctx.cache_dir) == ("talos", str(tmp_path / "robots"), str(tmp_path / "c"))
    store = ModelStore(None)
    best = store.require("talos", 0.005, TALOS.com_height)
    paper = store.require("talos", 0.005, TALOS.com_height, "paper")
    manifest = json.loads((tmp_path / "d" / "_batch.json").read_text())
    pinned = manifest["models"]
    assert set(pinned) == {model_key(0.005, None), model_key(0.005, "paper"), model_key(0.01, None)}
    assert model_key(0.005, None) == "0.005/best" and model_key(0.01, "paper") == "0.01/paper"
    assert pinned["0.005/best"] == best.info.to_json() and pinned["0.005/paper"] == paper.info.to_json()
    assert pinned["0.01/best"]["error"][0] == "ModelNotIdentifiedError"
    assert (manifest["digest"], manifest["rows"], manifest["spec"], manifest["robot"]) == (
        spec.digest(),
        5,
        spec.source,
        "talos",
    )
    t = open_dataset(tmp_path / "d").to_table().sort_by("row").to_pylist()
    assert [r["model_version"] for r in t] == [None, None, best.info.version, paper.info.version, None]
    assert t[4]["error_type"] == "ModelNotIdentifiedError" and t[1]["error_type"] == "PlanError"
    # resumed: nothing computed, the models the manifest pinned
    seen.clear()
    again = run_batch(spec, tmp_path / "d", _Here(), progress=lambda *a: seen.append(a))
    assert (again.computed, again.resumed, again.done, again.failed) == (0, 5, 5, 2) and seen == [(5, 5)]
    assert json.loads((tmp_path / "d" / "_batch.json").read_text())["models"] == pinned


def test_a_resumed_batch_keeps_the_model_it_started_with_after_a_promotion(tmp_path):
    from engine.batch.dataset import STAGING, open_dataset
    from engine.batch.runner import run_batch
    from engine.models.store import ModelStore

    store = ModelStore(tmp_path / "models")
    shipped = store.require("talos", 0.005, TALOS.com_height, "feet_input")
    spec = parse_spec({"walks": [{"walk": {"steps": 1, "stride": s}, "engine": "online1"} for s in (0.05, 0.1)]})
    ex = _Here()
    first = ex.run
    ex.run = lambda ctx, todo: first(ctx, todo[:1])  # a run stopped after its first row
    run_batch(spec, tmp_path / "d", ex, models=store)
    # a new version of the class promoted between the runs (the shipped model's matrices, other provenance)
    v = store.write(shipped.model, {"robot": "talos", "fitted": {"frame": "stance_foot", "feet_input": True}}, "talos")
    store.promote("talos", v.version, force=True)
    assert store.require("talos", 0.005, TALOS.com_height, "feet_input").info.version == v.version
    s = run_batch(spec, tmp_path / "d", _Here(), models=store)
    assert (s.computed, s.resumed) == (1, 1)
    rows = open_dataset(tmp_path / "d").to_table().sort_by("row").to_pylist()
    assert [r["model_version"] for r in rows] == [shipped.info.version] * 2
    # a pinned version the store does not hold, or holds as another class: every row of it carries that error
    manifest = json.loads((tmp_path / "d" / "_batch.json").read_text())
    key = next(iter(manifest["models"]))
    for version, cls, error, words in (
        ("v7", "feet_input", "UnknownModelVersionError", ["'v7'"]),
        (v.version, "paper", "ModelError", [f"model {v.version} (paper)", "model folder it was started with"]),
    ):
        manifest["models"][key] = {**manifest["models"][key], "version": version, "model_class": cls}
        (tmp_path / "d" / "_batch.json").write_text(json.dumps(manifest))
        for p in (tmp_path / "d").rglob("*.parquet"):
            p.unlink()  # its rows to compute again
        assert (tmp_path / "d" / STAGING).is_dir()
        run_batch(spec, tmp_path / "d", _Here(), models=store)
        rows = open_dataset(tmp_path / "d").to_table().to_pylist()
        assert [r["error_type"] for r in rows] == [error, error]
        assert all(w in rows[0]["error"] for w in words), rows[0]["error"]


# ----------------------------------------------------------------------------- batch/command.py


def test_the_batch_commands_flags_and_its_run_on_the_executor_it_makes(tmp_path, monkeypatch, capsys):
    """`quadgait batch` judged whole: its flags' defaults and types, the executor of --workers, and a run: the
    summary (without the file list) as JSON on stdout, --part-rows into the data set, the bar on stderr from the
    rows already there (none with --no-progress), the executor closed also when the run fails."""
    import argparse

    import engine.batch.command as command
    from engine.batch.dataset import PART_ROWS
    from engine.batch.executor import LocalExecutor

    p = command.add_batch_arguments(argparse.ArgumentParser())
    assert vars(p.parse_args(["s.json", "--out", "d"])) == {
        "spec": "s.json",
        "out": "d",
        "workers": None,
        "ray": None,
        "part_rows": None,
        "no_progress": False,
    }
    a = p.parse_args("s.json --out d --workers 3 --ray auto --part-rows 2 --no-progress".split())
    assert (a.workers, a.ray, a.part_rows, a.no_progress) == (3, "auto", 2, True) and type(a.part_rows) is int
    for bad in ([], ["s.json"], ["s.json", "--out", "d", "--workers", "two"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)
    helps = {x.dest: x.help for x in p._actions}
    assert "JSON" in helps["spec"] and "resumed" in helps["out"] and f"default {PART_ROWS}" in helps["part_rows"]
    assert next(x for x in p._actions if x.dest == "ray").metavar == "ADDRESS"
    ex = command.make_executor(None, 2)
    assert isinstance(ex, LocalExecutor) and ex.workers == 2
    ex.close()

    made = []

    def here(ray, workers):
        ex = _Here()
        ex.close = lambda: made.append("closed")
        made.append((ray, workers))
        return ex

    monkeypatch.setattr(command, "make_executor", here)
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"generate": {"count": 3, "seed": 1}, "engines": ["cart_table"]}))
    out = tmp_path / "d"
    args = p.parse_args([str(spec), "--out", str(out), "--workers", "1", "--part-rows", "2"])
    assert command.batch(args, None) == 0
    io = capsys.readouterr()
    summary = json.loads(io.out)
    assert "files" not in summary and (summary["rows"], summary["computed"], summary["done"]) == (3, 3, 3)
    assert summary["executor"] == "here" and "walks_per_second" in summary
    assert made == [(None, 1), "closed"]
    from engine.batch.dataset import BatchDataset

    assert sorted(f["rows"] for f in BatchDataset(out).files()) == [1, 2]  # parts of at most 2 rows
    assert "3/3" in io.err and "walk" in io.err
    # resumed: the bar starts at the 3 rows there; --no-progress: no bar
    command.batch(args, None)
    assert "3/3" in capsys.readouterr().err
    command.batch(p.parse_args([str(spec), "--out", str(out), "--no-progress"]), None)
    assert capsys.readouterr().err == ""
    # another spec into the same folder: refused, the executor closed all the same
    made.clear()
    other = tmp_path / "o.json"
    other.write_text(json.dumps({"generate": {"count": 2, "seed": 1}, "engines": ["cart_table"]}))
    with pytest.raises(ParameterError) as e:
        command.batch(p.parse_args([str(other), "--out", str(out)]), None)
    assert e.value.field == "spec" and made == [(None, None), "closed"]


# ----------------------------------------------------------------------------- the spec's survivors, as classes


@pytest.mark.parametrize(
    "text, field",
    [
        ('{"walks": [{"walk": {"steps": 1}, "options": {"eps": NaN}}]}', "walks[0].options.eps"),
        ('{"walks": [{"walk": {"steps": 1}, "options": {"w": [1.0, Infinity]}}]}', "walks[0].options.w"),
        (
            '{"generate": {"count": 1}, "engines": ["online1"], "options": {"online1": {"eps": -Infinity}}}',
            "options.online1.eps",
        ),
    ],
)
def test_a_non_finite_option_in_a_spec_file_is_refused_naming_it(tmp_path, text, field):
    """json.loads takes NaN and Infinity: an option's value that is not finite is a ParameterError naming it (it was a
    bare ValueError from canonical(), a traceback instead of the field)."""
    (tmp_path / "s.json").write_text(text)
    with pytest.raises(ParameterError) as e:
        load_spec(tmp_path / "s.json")
    assert e.value.field == field and "must be finite" in e.value.message


def test_a_listed_walk_is_planned_with_its_engines_own_envelope_timing_and_period():
    """The body's engine reaches make_plan / plan_walk: a robot whose cart_table envelope is narrower refuses the
    cart_table walk (an error row naming the engine) and plans the same walk for online1; a footstep body's timing
    and period are its own."""
    import dataclasses

    from engine.robots.params import EngineEnvelope

    env = dataclasses.replace(TALOS.envelope, engines=(EngineEnvelope("cart_table", min_single_support=0.9),))
    robot = dataclasses.replace(TALOS, envelope=env)
    footsteps = [
        {"side": "right", "x": 0.0, "y": -0.1},
        {"side": "left", "x": 0.0, "y": 0.1},
        {"side": "right", "x": 0.1, "y": -0.1},
    ]
    walks = [
        {"walk": {"steps": 2}, "engine": "cart_table"},
        {"walk": {"steps": 2}, "engine": "online1"},
        {"footsteps": footsteps, "engine": "cart_table"},
        {"footsteps": footsteps, "engine": "online2", "timing": {"double_support": 0.15}, "sampling_period": 0.01},
    ]
    got = tasks(parse_spec({"walks": walks}), robot)
    for t in (got[0], got[2]):
        assert t.plan is None and t.error[0] == "EnvelopeError" and "cart_table" in t.error[1]
    assert got[1].error is None and got[1].plan == plan_walk(robot, 2)
    want = make_plan(footsteps_from_json(footsteps), robot, Timing(double_support=0.15), 0.01, engine="online2")
    assert got[3].plan == want and got[3].plan.sampling_period == 0.01 and got[3].plan.timing.double_support == 0.15


# ----------------------------------------------------------------------------- dataset: the array columns


def test_array_columns_hold_each_rows_array_exactly_and_null_rows_as_null():
    """_matrix_column / rows_table judged whole against pyarrow's own list building: (N,), (N, 3), (N, 2) and
    (N, nq) arrays of different lengths and widths per row, rows without the part (null), an all-null column."""
    import numpy as np

    from engine.batch.dataset import ARRAY_COLUMNS, SCHEMA, array, rows_table

    rng = np.random.default_rng(8)
    rows = []
    for i, n in enumerate((5, 0, 3, 7)):
        rows.append(
            {
                "row": i,
                "engine": "cart_table",
                "t": rng.normal(size=n),
                "com": rng.normal(size=(n, 3)),
                "zmp_reference": rng.normal(size=(n, 2)),
                "zmp": None if i == 2 else rng.normal(size=(n, 2)),
                "zmp_multibody": None,
                "jerk": rng.normal(size=(n, 2)),
                "joint_q": None if i == 1 else rng.normal(size=(n, 4 + i)),
            }
        )
    t = rows_table(rows)
    assert t.schema == SCHEMA and t.num_rows == 4
    for c in ARRAY_COLUMNS:
        want = [None if r.get(c) is None else r[c].tolist() for r in rows]
        assert t.column(c).to_pylist() == want, c
        for i, r in enumerate(rows):
            got = array(t, c, i)
            if r.get(c) is None:
                assert got is None
            else:
                np.testing.assert_array_equal(got, r[c])
    assert t.column("zmp_multibody").null_count == 4 and t.column("zmp").null_count == 1
    assert t.column("row").to_pylist() == [0, 1, 2, 3] and t.column("verdict").null_count == 4  # a key not given: null


def test_staged_rows_are_compacted_per_engine_into_parts_in_row_order_and_listed(tmp_path):
    """BatchDataset.stage / compact / done / files / recover judged whole: each row staged at once (a second time is
    refused), an engine's part written when it has part_rows staged, parts of at most part_rows rows named by their
    first and last row, in row order, per engine folder; done counts staged and compacted rows; files lists each part's
    path, engine (an engine name with '=' in it too), rows and bytes; recover finds every row again."""
    import numpy as np
    import pyarrow.parquet as pq

    from engine.batch.dataset import STAGING, BatchDataset, open_dataset

    def row(i, engine):
        return {"row": i, "walk": i, "engine": engine, "verdict": "supported", "t": np.arange(3) * 0.1}

    d = BatchDataset(tmp_path / "d", part_rows=2)
    for i, e in ((5, "online1"), (1, "a=b"), (3, "online1")):
        d.stage(row(i, e))
    assert d.done() == 3 and sorted(p.name for p in (d.root / "engine=online1").iterdir()) == [
        "part-0000003-0000005.parquet"
    ]
    assert sorted(p.name for p in (d.root / STAGING).iterdir()) == ["row-0000001.arrow"]  # a=b has one: not yet
    with pytest.raises(ValueError, match="row 3 is already in the data set"):
        d.stage(row(3, "online1"))
    with pytest.raises(ValueError, match="row 1 is already"):
        d.stage(row(1, "a=b"))
    for i in (7, 0, 9):
        d.stage(row(i, "a=b"))  # 1 and 7 compacted on reaching 2; 0 and 9 too
    d.stage(row(11, "online1"))
    d.compact()  # the rest, whatever their count
    assert d.done() == 7 and not list((d.root / STAGING).iterdir())
    files = d.files()
    assert [f["path"] for f in files] == [
        "engine=a=b/part-0000000-0000009.parquet",
        "engine=a=b/part-0000001-0000007.parquet",
        "engine=online1/part-0000003-0000005.parquet",
        "engine=online1/part-0000011-0000011.parquet",
    ]
    assert [f["engine"] for f in files] == ["a=b", "a=b", "online1", "online1"]
    assert [f["rows"] for f in files] == [2, 2, 2, 1]
    for f in files:
        p = d.root / f["path"]
        assert f["bytes"] == p.stat().st_size and pq.ParquetFile(p).metadata.num_rows == f["rows"]
        assert pq.read_table(p).column("row").to_pylist() == sorted(pq.read_table(p).column("row").to_pylist())
    t = open_dataset(d.root).to_table().sort_by("row")
    assert t.column("row").to_pylist() == [0, 1, 3, 5, 7, 9, 11]
    assert t.column("engine").to_pylist() == ["a=b", "a=b", "online1", "online1", "a=b", "a=b", "online1"]
    again = BatchDataset(d.root, part_rows=2)
    assert again.recover() == {0, 1, 3, 5, 7, 9, 11} and again.done() == 7


def test_a_quadratic_walk_without_a_plan_needs_no_model_and_is_its_error_row(tmp_path):
    """runner._models skips the tasks without a plan whatever their engine (no period to pin a model for): a batch of
    an online1 walk the robot cannot walk is one failed row with the plan's error, and no model pinned for it."""
    from engine.batch.dataset import open_dataset
    from engine.batch.runner import run_batch

    spec = parse_spec({"walks": [{"walk": {"steps": 2, "stride": 5.0}, "engine": "online1"}]})
    s = run_batch(spec, tmp_path / "d", _Here())
    assert (s.rows, s.failed) == (1, 1)
    assert open_dataset(tmp_path / "d").to_table().column("error_type").to_pylist() == ["PlanError"]
    assert json.loads((tmp_path / "d" / "_batch.json").read_text())["models"] == {}
