"""Tests written for the survivors of stratum A's mutation sample (docs/results.md "tests", session 8): each checks a
defining equation or an invariant the sample showed unchecked. All fast: no identification, no process, no MuJoCo."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest

from engine.engines.online1 import Online1Stepper
from engine.engines.options import Bounds, EngineOptions, option
from engine.errors import OptionError, ParameterError
from engine.models.cart_table import CartTable
from engine.pattern import zmp_error_metrics
from engine.planning.footsteps import plan_walk
from engine.robots.params import TALOS


@dataclass(frozen=True)
class _Opts(EngineOptions):
    gain: float = option(1.0, lo=0.5, hi=2.0, unit="s")
    form: str = option("a", choices=("a", "b"))


def test_an_option_error_carries_its_bound_as_evidence():
    with pytest.raises(OptionError) as e:
        _Opts(gain=3.0)
    ev = e.value.evidence()
    assert (ev["field"], ev["option"], ev["minimum"], ev["maximum"]) == ("options.gain", "gain", 0.5, 2.0)
    with pytest.raises(OptionError) as e:
        _Opts(form="c")
    assert e.value.choices == ["a", "b"] and e.value.bound == "one of a, b"  # the choices as a list in words
    assert "one of a, b" in e.value.message and "'c'" in e.value.message


def test_a_bound_is_a_number_range_or_a_choice_never_both_or_neither():
    with pytest.raises(TypeError, match=r"^an option is either a number in \[lo, hi\] or a choice$"):
        Bounds()
    with pytest.raises(TypeError, match="either a number"):
        Bounds(0.0, 1.0, choices=("a",))


@pytest.mark.parametrize("xy", [(0.3, -0.2), (-1.0, 2.5)])
def test_the_cart_at_rest_stays_at_rest_over_its_zmp(xy):
    """X1 = (x, 0, 0, y, 0, 0): with no jerk (eq. 7) it stays, and its ZMP (eq. 4: p = x - zc/g x'') is (x, y)."""
    cart = CartTable(0.8, 0.005)
    x0 = cart.rest_state(np.array(xy))
    x = cart.simulate(np.zeros((50, 2)), x0)
    np.testing.assert_array_equal(x, np.tile(x0, (50, 1)))
    np.testing.assert_allclose(x0 @ cart.C1.T, xy, atol=1e-15)


def test_online1s_affine_term_is_e0_less_g_times_the_frame_origin_as_a_state():
    """The tangent's affine part e_k = e0 - G O_k, O_k = (o_x, 0, 0, o_y, 0, 0) with o = origin_k - c0 (positions
    only: the walk frame moves, it does not move fast); rows past the plan's end hold its last origin."""
    rng = np.random.default_rng(3)
    n2 = 4
    G, e0 = rng.normal(size=(n2, 6)), rng.normal(size=n2)
    s = Online1Stepper.__new__(Online1Stepper)  # only the tangent and c0 are read
    s._tangent, s._c0 = (G, e0, None), np.array([0.1, -0.05])
    origin = rng.normal(size=(5, 2))
    rows = np.array([0, 2, 4, 7])
    got = s._affine_e(SimpleNamespace(origin=origin), rows)
    o = origin[np.minimum(rows, 4)] - s._c0
    as_state = np.column_stack([o[:, 0], 0 * o[:, 0], 0 * o[:, 0], o[:, 1], 0 * o[:, 0], 0 * o[:, 0]])
    np.testing.assert_allclose(got, e0 - as_state @ G.T, atol=1e-14)
    # the world (no frame): O_k = -c0 at every row
    np.testing.assert_allclose(s._affine_e(None, rows[:2]), np.tile(e0 + G[:, [0, 3]] @ s._c0, (2, 1)), atol=1e-14)


def test_walk_command_turns_and_prints_its_margin_in_mm(tmp_path, capsys):
    from app.cli import main

    out = tmp_path / "w.json"
    assert (
        main(["walk", "--engine", "cart_table", "--steps", "4", "--turn", "0.1", "--no-wholebody", "--out", str(out)])
        == 0
    )
    p = json.loads(out.read_text())
    # the same footsteps as the engine's plan of that command: --turn is a number of radians per step
    want = plan_walk(TALOS, 4, 0.2, turn=0.1).footsteps
    assert [f["yaw"] for f in p["footsteps"]] == pytest.approx([f.yaw for f in want], abs=1e-12)
    assert max(f.yaw for f in want) > 0.1
    line = capsys.readouterr().out
    margin = float(re.search(r"support margin min (-?[\d.]+) mm", line).group(1))
    assert margin == pytest.approx(p["metrics"]["support_margin_min"] * 1e3, abs=0.05)


def test_a_batch_spec_number_below_its_bound_says_which_bound_and_what_came():
    from engine.batch.spec import parse_spec
    from engine.errors import ParameterError

    with pytest.raises(ParameterError) as e:
        parse_spec({"generate": {"count": 0}})
    assert e.value.field == "generate.count" and e.value.message == "generate.count must be at least 1, got 0"


def test_a_batch_interrupted_between_rows_closes_its_executors_run_at_once(tmp_path):
    """run_batch closes the executor's iterator when it stops early (its pool shut down, no task left queued), not
    whenever the iterator happens to be collected: here the traceback still holds it."""
    from engine.batch.executor import LocalExecutor
    from engine.batch.runner import run_batch
    from engine.batch.spec import parse_spec

    class Recording(LocalExecutor):
        closed = False

        def run(self, ctx, tasks):
            try:
                yield from super().run(ctx, tasks)
            finally:
                Recording.closed = True

    class Stop(Exception):
        pass

    calls = []

    def progress(done, size):
        calls.append(done)
        if len(calls) == 2:  # the first row is staged: stop the batch here
            raise Stop

    spec = parse_spec({"generate": {"count": 3, "seed": 1}, "engines": ["cart_table"]})
    held = None
    try:
        run_batch(spec, tmp_path / "d", Recording(1), progress=progress)
    except Stop as e:
        held = e.__traceback__  # keeps run_batch's frame, and so its iterator, alive (pytest.raises would not)
    assert held is not None and Recording.closed and calls == [0, 1]


def test_fit_figures_are_those_of_the_models_own_entry_of_the_report():
    """Each figure from its key of the report's held-out block, of the entry whose frame, feet input and n2 are the
    model's (another class's entry, listed first, is not taken)."""
    from engine.models.store import SCORE, fit_figures

    def entry(feet, scale):
        held = {SCORE: 1.0 * scale, "quadratic_rms": 2.0 * scale, "cart_table_rms": 3.0 * scale}
        held["variance_explained"] = 0.5 * scale
        return {
            "frame": "walk",
            "feet_input": feet,
            "n2": 4,
            "held_out": held,
            "held_out_excited": {SCORE: 4.0 * scale},
        }

    report = {"feet_input": entry(True, 10.0), "paper_walk_frame": entry(False, 1.0)}
    report["dataset"] = {"held_out": 6, "plans": 40, "seed": 7}
    model = SimpleNamespace(frame="walk", E2=None, n2=4)
    assert fit_figures(report, model) == {
        "held_out_ratio_rms": 1.0,
        "held_out_rms": 2.0,
        "held_out_cart_table_rms": 3.0,
        "held_out_variance_explained": 0.5,
        "held_out_excited_ratio_rms": 4.0,
        "held_out_walks": 6,
        "plans": 40,
        "seed": 7,
    }
    assert fit_figures(report, SimpleNamespace(frame="walk", E2=np.zeros(1), n2=4))["held_out_rms"] == 20.0
    assert fit_figures(report, SimpleNamespace(frame="world", E2=None, n2=4)) == {}


def test_the_zmp_reference_frame_sits_on_the_reference_and_turns_with_the_feet():
    """The walk frame "zmp_reference": origin_k = p_ref,k, heading_k = the mean yaw of the two feet at k."""
    from engine.errors import ModelError
    from engine.geometry import mean_yaw
    from engine.models.walk_frame import walk_frame
    from engine.planning.timeline import build_timeline

    tl = build_timeline(plan_walk(TALOS, 4, 0.2, turn=0.15), TALOS)
    f = walk_frame(tl, TALOS, "zmp_reference")
    np.testing.assert_array_equal(f.origin, tl.zmp_reference)
    np.testing.assert_allclose(f.heading, mean_yaw(tl.feet["left"][:, 3], tl.feet["right"][:, 3]), atol=1e-15)
    assert np.ptp(f.heading) > 0.2  # it did turn
    with pytest.raises(ModelError, match="unknown walk frame 'nope'"):
        walk_frame(tl, TALOS, "nope")


def test_identify_command_prints_its_progress_and_each_figure_in_its_unit(monkeypatch, capsys):
    """``quadgait identify``'s output: the bar (fraction of 40 marks, percent, message), each class's held-out RMS in
    mm and its ratio, the redrawn plans by reason, and whether each version written is active (the identification
    itself is engine.identification's, replaced here by one that reports known figures)."""
    import argparse

    import engine.identification.run as run
    from engine.commands import identify

    # figures whose mm differ in the second decimal from any other scale than 1e3 (x 1001: 13.11, not 13.10)
    h = {"cart_table_rms_x": 0.0101, "cart_table_rms_y": 0.0202, "quadratic_rms_x": 0.0131, "quadratic_rms_y": 0.0142}
    h |= {"ratio_rms": 0.35, "variance_explained": 0.87}
    hx = {k: 2 * v for k, v in h.items()}
    versions = {
        c: {"robot": "talos", "version": f"v{i}", "sampling_period": 0.005, "com_height": 0.8, "model_class": c}
        for i, (c, *_) in enumerate(run.VARIANTS)
    }
    report = {c: {"n2": 4, "held_out": h, "held_out_excited": hx} for c, *_ in run.VARIANTS}
    report["dataset"] = {
        "redrawn": {"train": {"count": 3, "by_reason": {"envelope": 1, "swing": 2}}, "held_out": {"count": 0}}
    }
    report["model_versions"] = versions

    def fake(robot, plans, seed, models_given, progress, executor):
        assert (robot.params.name, plans, seed, executor) == ("talos", 3, 5, None) and models_given is models
        progress(0.5, "walks")
        progress(1.0, "done")
        return report

    active = versions["paper"]
    models = SimpleNamespace(
        root="/store",
        active=lambda r, ts, zc, cls: (
            SimpleNamespace(info=SimpleNamespace(version=active["version"]))
            if (r, ts, zc, cls) == ("talos", 0.005, 0.8, "paper")
            else None
        ),
    )
    monkeypatch.setattr(run, "identify", fake)
    assert identify(argparse.Namespace(robot="talos", plans=3, seed=5, workers=None, ray=None), models) == 0
    out, err = capsys.readouterr()
    assert (
        err
        == "\r["
        + "#" * 20
        + "." * 20
        + "]  50.0% "
        + "walks".ljust(30)
        + "\r["
        + "#" * 40
        + "] 100.0% "
        + "done".ljust(30)
        + "\n"
    )
    lines = out.splitlines()
    assert lines[0] == (
        "feet_input (held_out): n2 = 4, RMS x/y: cart-table 10.10/20.20 mm, quadratic 13.10/14.20 mm, ratio 0.35,"
        " variance explained 0.87"
    )
    assert lines[1].startswith("feet_input (held_out_excited): n2 = 4, RMS x/y: cart-table 20.20/40.40 mm,")
    assert lines[1].endswith("ratio 0.70, variance explained 1.74")
    assert [ln.split(" (")[0] for ln in lines[:6]] == [c for c, *_ in run.VARIANTS for _ in (0, 1)]
    assert lines[6] == "train: 3 draws the robot cannot walk were drawn again (swing x2, envelope x1)"  # most first
    assert lines[7] == "model talos v0 (feet_input) written to /store; not active: `quadgait model promote talos v0`"
    assert lines[9] == "model talos v2 (paper) written to /store; active (the robot's first model for this key)"
    assert len(lines) == 10
    del report["dataset"]["redrawn"]  # an identification that redrew nothing: no such line
    assert identify(argparse.Namespace(robot="talos", plans=3, seed=5, workers=None, ray=None), models) == 0
    assert len(capsys.readouterr().out.splitlines()) == 9


@pytest.mark.parametrize("A2", [0.5, [0.5, 0.2], [[[0.5]]]])
def test_a_model_whose_a2_is_not_a_matrix_is_a_model_error(A2):
    """Not an IndexError on a scalar A2 (which the service would answer with a 500): the engine's own ModelError."""
    from engine.errors import ModelError
    from engine.models.quadratic import QuadraticSystem

    with pytest.raises(ModelError, match=r"^A2 must be a square matrix, got shape"):
        QuadraticSystem(0.8, 0.005, A2, np.zeros((2, 12)), np.zeros((2, 2)), frame=None)


def test_a_basis_too_small_for_cubic_splines_is_refused_naming_the_minimum():
    from engine.control.bspline import design_matrix
    from engine.errors import ParameterError

    with pytest.raises(ParameterError) as e:
        design_matrix(100, 3)
    assert e.value.field == "options.basis_size" and e.value.message == "the basis needs at least 4 functions, got 3"
    assert design_matrix(100, 4).shape == (100, 4)


# ----------------------------------------------------------------------------- phase 2's survivors ("after")


def test_a_non_finite_state_is_reported_at_its_own_sample():
    from engine.engines.divergence import check_output
    from engine.errors import DivergenceError

    n = 20
    u, x1, zmp = np.zeros((n, 2)), np.zeros((n, 6)), np.zeros((n, 2))
    x1[12, 4] = np.nan  # only the state of sample 12 (its y velocity) is not finite
    with pytest.raises(DivergenceError) as e:
        check_output("online1", u, x1, zmp, np.zeros((n, 2)), "m", k0=100)
    assert e.value.sample == 112 and e.value.value is None


def test_a_missing_model_names_the_field_the_caller_chose():
    from engine.errors import ModelNotIdentifiedError

    assert ModelNotIdentifiedError("talos", 0.005, 0.8).field == "robot"  # any class: the robot has none
    assert ModelNotIdentifiedError("talos", 0.005, 0.8, "paper").field == "model_class"


def test_zmp_error_metrics_per_axis():
    e = np.array([[0.003, -0.001], [-0.004, 0.0], [0.0, 0.002]])
    m = zmp_error_metrics(e, np.zeros((3, 2)))
    assert (m["zmp_error_max_x"], m["zmp_error_max_y"]) == (0.004, 0.002)
    assert m["zmp_error_max"] == pytest.approx(0.004)
    assert m["zmp_error_rms_x"] == pytest.approx(np.sqrt((9 + 16) / 3) * 1e-3)


def test_preview_gains_are_read_only_being_shared_by_the_cache():
    from engine.control.preview import preview_gains

    cart = CartTable(0.8, 0.005)
    g = preview_gains(cart.A, cart.B, cart.C, 1.0, 1e-6, 40)
    assert not any(a.flags.writeable for a in (g.A, g.B, g.C, g.Qe, g.R, g.P, g.K, g.f))
    with pytest.raises(ParameterError) as e:
        preview_gains(cart.A, cart.B, cart.C, 1.0, np.eye(2), 40)
    assert e.value.field == "R"


def test_the_basis_has_the_knots_a_short_double_support_asks_for():
    """l = max(8, round(per_second x duration)), per_second at least KNOTS_PER_DOUBLE_SUPPORT / double support."""
    from engine.engines.offline import KNOTS_PER_DOUBLE_SUPPORT, OfflineOptions

    o = OfflineOptions()
    assert o.size_for(10.0, 0.05) == round(max(o.basis_per_second, KNOTS_PER_DOUBLE_SUPPORT / 0.05) * 10.0)
    assert o.size_for(10.0, 0.05) > o.size_for(10.0, None) == round(o.basis_per_second * 10.0)


def test_a_model_keeps_float_matrices_of_integer_input():
    from engine.models.quadratic import QuadraticSystem

    m = QuadraticSystem(0.8, 0.005, [[0]], [[0] * 12], [[0], [0]], frame=None)
    assert all(isinstance(a, np.ndarray) and a.dtype == float for a in (m.A2, m.B2, m.C2))


def test_the_front_doors_lazy_export_is_the_object_every_time():
    import engine

    name = "generate"
    saved = engine.__dict__.pop(name)
    try:
        first, again = getattr(engine, name), getattr(engine, name)
        assert first is again is saved
    finally:
        engine.__dict__[name] = saved


@pytest.mark.parametrize("ray, workers", [(None, 2), ("auto", None), ("local", 3), ("absent", "absent")])
def test_identify_command_with_workers_or_ray_runs_on_their_executor(monkeypatch, ray, workers):
    """--ray and --workers each make the executor (both passed on as given), closed though the identification
    failed; neither given (or a namespace without them, as a caller may build it): no executor."""
    import argparse

    import engine.batch.command as command
    import engine.identification.run as run
    from engine.commands import identify

    made = []

    class Executor:
        def close(self):
            made.append("closed")

    monkeypatch.setattr(command, "make_executor", lambda ray, workers: made.append((ray, workers)) or Executor())

    def fake(robot, plans, seed, models, progress, executor):
        made.append(type(executor).__name__)
        raise RuntimeError("stop here")  # the report is the other test's

    monkeypatch.setattr(run, "identify", fake)
    given = {} if ray == "absent" else {"ray": ray, "workers": workers}
    with pytest.raises(RuntimeError):
        identify(argparse.Namespace(robot="talos", plans=3, seed=0, **given), SimpleNamespace(root="/s"))
    assert made == (["NoneType"] if ray == "absent" else [(ray, workers), "Executor", "closed"])


def test_identify_commands_bar_is_flushed_at_every_update(monkeypatch):
    """The progress bar reaches the terminal at each update (stderr flushed), not when a buffer fills."""
    import argparse
    import io
    import sys

    import engine.identification.run as run
    from engine.commands import identify

    flushed = []

    class Err(io.StringIO):
        def flush(self):
            flushed.append(self.getvalue())

    err = Err()
    monkeypatch.setattr(sys, "stderr", err)

    def fake(robot, plans, seed, models, progress, executor):
        progress(0.25, "walks")
        raise RuntimeError("stop here")

    monkeypatch.setattr(run, "identify", fake)
    with pytest.raises(RuntimeError):
        identify(argparse.Namespace(robot="talos", plans=3, seed=0, workers=None, ray=None), SimpleNamespace())
    assert flushed and flushed[0].startswith("\r[" + "#" * 10 + "." * 30 + "]  25.0% walks")


def test_a_plan_without_steps_holds_the_zmp_between_the_two_soles():
    """Two footsteps, no step: one double support whose ZMP reference stays at the middle of the soles' centres."""
    from engine.planning.footsteps import make_plan
    from engine.planning.timeline import build_timeline, sole_center

    two = plan_walk(TALOS, 1, 0.2).footsteps[:2]
    tl = build_timeline(make_plan(two, TALOS), TALOS)
    mid = 0.5 * (sole_center(two[0], TALOS) + sole_center(two[1], TALOS))
    np.testing.assert_allclose(tl.zmp_reference, np.tile(mid, (tl.n_samples, 1)), atol=1e-12)
    assert tl.n_samples > 1


def test_the_offline_basis_may_have_up_to_half_the_samples():
    """At most (n - 1) // 2 B-splines for the n - 1 inputs: that many build, one more is refused naming the option."""
    import dataclasses

    from engine.engines.offline import OfflineOptions, OfflineProblem
    from engine.models.store import ModelStore
    from engine.planning.footsteps import make_plan
    from engine.planning.timeline import build_timeline

    tl = build_timeline(make_plan(plan_walk(TALOS, 1, 0.2).footsteps[:2], TALOS), TALOS)
    model = ModelStore(None).require(TALOS.name, tl.plan.sampling_period, TALOS.com_height).model
    top = (tl.n_samples - 1) // 2
    OfflineProblem.build(tl, TALOS, model, dataclasses.replace(OfflineOptions(), basis_size=top))
    with pytest.raises(ParameterError) as e:
        OfflineProblem.build(tl, TALOS, model, dataclasses.replace(OfflineOptions(), basis_size=top + 1))
    assert e.value.field == "options.basis_size" and f"at most {top}" in e.value.message


def test_the_feet_inputs_moment_channels_add_both_feet():
    """s_k[3:5] = sum over the two feet of (their (x, y) - the frame's origin, in the frame) x their vertical
    acceleration: the left foot's swing is not overwritten by the right foot's standing still."""
    from engine.models.walk_frame import feet_input, walk_frame
    from engine.planning.timeline import build_timeline

    tl = build_timeline(plan_walk(TALOS, 3, 0.2, turn=0.1), TALOS)
    frame = walk_frame(tl, TALOS)
    s = feet_input(tl, frame)
    ts = tl.plan.sampling_period
    want = np.zeros((tl.n_samples, 2))
    for side in ("left", "right"):
        pos = tl.feet[side][:, :3]
        acc_z = np.gradient(np.gradient(pos[:, 2], ts), ts)
        want += frame.to_local_vector(pos[:, :2] - frame.origin) * acc_z[:, None]
    np.testing.assert_allclose(s[:, 3:5], want, atol=1e-9)
    assert np.abs(want).max() > 1e-3  # both feet swing in this walk


def test_a_feet_input_model_stepped_without_the_feet_is_refused_naming_them():
    from engine.engines.quadratic_base import SecondBlockStepper
    from engine.models.quadratic import QuadraticSystem
    from engine.models.walk_frame import N_FEET_INPUT

    m = QuadraticSystem(0.8, 0.005, 0.5 * np.eye(2), np.zeros((2, 12)), np.ones((2, 2)), E2=np.zeros((2, N_FEET_INPUT)))
    s = SecondBlockStepper(m, np.zeros(2))
    with pytest.raises(ParameterError) as e:
        s.step(np.zeros(2), np.zeros(6), np.zeros(2), 0.0)
    assert e.value.field == "feet" and "feet" in e.value.message
    np.testing.assert_array_equal(s.step(np.zeros(2), np.zeros(6), np.zeros(2), 0.0, feet=np.zeros(N_FEET_INPUT)), 0.0)


def test_a_model_in_another_walk_frame_is_named_by_it():
    from engine.models.store import model_class

    assert model_class(SimpleNamespace(frame="zmp_reference", E2=None)) == "zmp_reference"
    assert model_class(SimpleNamespace(frame="zmp_reference", E2=np.zeros(1))) == "zmp_reference+feet"
    assert model_class(SimpleNamespace(frame=None, E2=None)) == "paper"


def test_walk_command_timing_flags_each_set_their_phase(tmp_path):
    """Each --*-support flag changes its own phase of the timing: the walk lasts that much longer, no more."""
    from app.cli import main

    def duration(*flags):
        out = tmp_path / "w.json"
        assert (
            main(["walk", "--engine", "cart_table", "--steps", "2", "--no-wholebody", *flags, "--out", str(out)]) == 0
        )
        p = json.loads(out.read_text())
        return p["t"][-1]

    base = duration()
    for flag in ("--initial-double-support", "--final-double-support"):
        default = getattr(plan_walk(TALOS, 2, 0.2).timing, flag[2:].replace("-", "_"))
        assert duration(flag, str(default + 0.5)) == pytest.approx(base + 0.5, abs=0.011), flag


@pytest.mark.parametrize("side", ["left", "right"])
@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.3])
def test_a_turned_sole_centre_is_the_centre_of_its_turned_polygon(side, yaw):
    """sole_center is the centroid of sole_polygon for an off-centre sole (HRP-4C's kind: centre 20 mm ahead,
    10 mm outwards, mirrored for the right foot), for every heading: both are the sole frame's rectangle turned."""
    import dataclasses

    from engine.planning.footsteps import Footstep
    from engine.planning.timeline import sole_center, sole_polygon

    robot = dataclasses.replace(TALOS, sole=dataclasses.replace(TALOS.sole, center_x=0.02, center_y=0.01))
    f = Footstep(side, 0.3, -0.1, yaw)
    np.testing.assert_allclose(sole_center(f, robot), sole_polygon(f, robot).mean(axis=0), atol=1e-12)
    outwards = np.array([-np.sin(yaw), np.cos(yaw)]) * (1.0 if side == "left" else -1.0)
    assert (sole_center(f, robot) - f.position()) @ outwards == pytest.approx(0.01, abs=1e-12)


def test_the_walk_commands_defaults_are_the_walk_commands_own_and_each_flag_has_its_type():
    """`quadgait walk`'s flags (engine.commands.add_walk_arguments), judged whole: no flag given, every default is
    plan_walk's, Timing's (None: the plan's own) and the engine's; each flag parses to its type; quantities' help
    starts with their unit in brackets, as the project writes units."""
    import argparse
    import inspect

    from engine.commands import DEFAULT_PLANS, DEFAULT_ROBOT, add_identify_arguments, add_walk_arguments
    from engine.engines import DEFAULT_ENGINE, ENGINES
    from engine.export import FORMATS

    p = add_walk_arguments(argparse.ArgumentParser())
    a = vars(p.parse_args(["--out", "w.json"]))
    sig = inspect.signature(plan_walk).parameters
    assert a == {
        "robot": DEFAULT_ROBOT,
        "engine": DEFAULT_ENGINE,
        "steps": 10,
        "stride": sig["stride"].default,
        "width": sig["width"].default,
        "turn": sig["turn"].default,
        "lateral": sig["lateral"].default,
        "footsteps": None,
        "single_support": None,
        "double_support": None,
        "initial_double_support": None,
        "final_double_support": None,
        "ts": sig["sampling_period"].default,
        "model_class": None,
        "no_wholebody": False,
        "simulate": False,
        "out": "w.json",
    }
    given = p.parse_args(
        "--robot g1 --engine offline --steps 3 --stride 0.1 --width 0.25 --turn -0.1 --lateral 0.02 --footsteps f.json"
        " --single-support 0.7 --double-support 0.2 --initial-double-support 1.1 --final-double-support 1.3 --ts 0.01"
        " --model-class paper --no-wholebody --simulate --out -".split()
    )
    want = {
        "robot": "g1",
        "engine": "offline",
        "steps": 3,
        "stride": 0.1,
        "width": 0.25,
        "turn": -0.1,
        "lateral": 0.02,
        "footsteps": "f.json",
        "single_support": 0.7,
        "double_support": 0.2,
        "initial_double_support": 1.1,
        "final_double_support": 1.3,
        "ts": 0.01,
        "model_class": "paper",
        "no_wholebody": True,
        "simulate": True,
        "out": "-",
    }
    assert vars(given) == want
    assert {k: type(v) for k, v in vars(given).items()} == {k: type(v) for k, v in want.items()}
    for bad in (["--model-class", "best", "--out", "x"], [], ["--steps", "2.5", "--out", "x"]):
        with pytest.raises(SystemExit):
            p.parse_args(bad)
    helps = {x.dest: x.help or "" for x in p._actions}
    for dest, unit in [("stride", "[m]"), ("width", "[m]"), ("turn", "[rad]"), ("lateral", "[m]"), ("ts", "[s]")]:
        assert helps[dest].startswith(unit + " "), (dest, helps[dest])
    for dest in ("single_support", "double_support", "initial_double_support", "final_double_support"):
        assert helps[dest] == "[s]"
    assert f"(default {DEFAULT_ROBOT})" in helps["robot"] and f"(default {DEFAULT_ENGINE})" in helps["engine"]
    assert all(name in helps["engine"] for name in ENGINES)
    assert all(f".{suffix}" in helps["out"] for suffix in FORMATS) and "JSON" in helps["footsteps"]
    from engine.models.store import MODEL_CLASSES

    for cls in MODEL_CLASSES:  # every class of the store is a choice (and named in the help)
        assert cls in helps["model_class"]
        assert p.parse_args(["--model-class", cls, "--out", "x"]).model_class == cls
    assert "IK" in helps["no_wholebody"] and "MuJoCo" in helps["simulate"]
    # the help says what the flag does from its first word (a user reads it in --help)
    assert helps["simulate"].startswith("also walk the joint trajectory in MuJoCo"), helps["simulate"]
    assert helps["simulate"].endswith("measured CoP)"), helps["simulate"]

    i = add_identify_arguments(argparse.ArgumentParser())
    assert vars(i.parse_args([])) == {
        "robot": DEFAULT_ROBOT,
        "plans": DEFAULT_PLANS,
        "seed": 0,
        "workers": None,
        "ray": None,
    }
    got = vars(i.parse_args("--robot g1 --plans 8 --seed 3 --workers 2 --ray auto".split()))
    assert got == {"robot": "g1", "plans": 8, "seed": 3, "workers": 2, "ray": "auto"}
    assert type(got["plans"]) is int and type(got["seed"]) is int and type(got["workers"]) is int
    ray = next(x for x in i._actions if x.dest == "ray")
    assert ray.metavar == "ADDRESS" and "'local'" in ray.help and "'auto'" in ray.help and "ray://" in ray.help
    assert "one per core" in next(x for x in i._actions if x.dest == "workers").help


def _soles_robot(cy: float):
    import dataclasses

    from engine.robots.params import SoleRectangle

    limits = dataclasses.replace(TALOS.limits, clearance=0.02, min_lateral=None)  # derived from the sole
    return dataclasses.replace(TALOS, sole=SoleRectangle(0.2, 0.12, 0.01, cy), limits=limits)


def _turned(fs, theta: float, dx: float, dy: float):
    """The footsteps turned by theta about the origin and moved by (dx, dy): the soles' gaps are the same."""
    import math

    from engine.planning.footsteps import Footstep

    c, s = math.cos(theta), math.sin(theta)
    return [Footstep(f.side, c * f.x - s * f.y + dx, s * f.x + c * f.y + dy, f.yaw + theta) for f in fs]


@pytest.mark.parametrize("cy", [0.0, 0.01])
@pytest.mark.parametrize("theta", [0.0, 2.2])
def test_side_by_side_soles_are_as_far_apart_as_their_frames_less_the_inner_half_soles(cy, theta):
    """check_soles judged whole on its defining geometry: feet parallel d apart, sole width w with its centre cy
    outwards, the gap is d - (w - 2 cy) = d - min_lateral + clearance, whatever the plan's place and heading; under
    the clearance the refusal names the footstep, the other one, where (start, touch-down, swing), the gap in mm,
    overlapping or apart, and the robot's own clearance."""
    from engine.errors import PlanError
    from engine.planning.feasibility import check_soles
    from engine.planning.footsteps import Footstep
    from engine.robots.params import min_lateral_of

    robot = _soles_robot(cy)
    need = min_lateral_of(robot.sole, 0.02)
    assert need == pytest.approx(0.12 - 2 * cy + 0.02)

    def start(d):
        return [Footstep("right", 0.3, -d / 2, 0.0), Footstep("left", 0.3, d / 2, 0.0)]

    for d in (need + 1e-6, need + 0.05):
        check_soles(_turned(start(d), theta, 0.4, -0.7), robot)
    for d, gap, word in ((need - 0.005, 15.0, "apart"), (need - 0.03, -10.0, "overlapping")):
        with pytest.raises(PlanError) as e:
            check_soles(_turned(start(d), theta, 0.4, -0.7), robot)
        err = e.value
        assert (err.footstep, err.field) == (1, "footsteps[1]")
        m = err.message
        assert m.startswith("footsteps[1] (left): where the feet start its sole comes within")
        assert f"{gap:.1f} mm of footsteps[0]'s ({word})" in m and "than the 20 mm clearance" in m

    # a touch-down 12 mm from the stance sole (its x 5 cm on: the lateral gap decides); the start is clear
    d = need + 0.01
    fs = [*start(d), Footstep("right", 0.35, d / 2 - (need - 0.008), 0.0)]
    with pytest.raises(PlanError) as e:
        check_soles(_turned(fs, theta, 0.4, -0.7), robot)
    assert (e.value.footstep, e.value.field) == (2, "footsteps[2]")
    assert e.value.message.startswith(
        "footsteps[2] (right): at touch-down its sole comes within 12.0 mm of footsteps[1]'s (apart)"
    )


def test_the_first_footstep_too_close_is_named_whether_its_swing_or_its_touch_down_fails():
    from engine.errors import PlanError
    from engine.planning.feasibility import check_soles, swing_separation
    from engine.planning.footsteps import Footstep

    robot = _soles_robot(0.0)
    w = 0.3  # the feet 30 cm apart: wide of the 16 cm they need
    # the swing of footstep 2 passes through the stance sole; its touch-down is clear
    through = [Footstep("right", -0.4, -w / 2), Footstep("left", 0.0, w / 2), Footstep("right", 0.4, w / 2)]
    bad_td = Footstep("left", 0.45, w / 2 - 0.13)  # footstep 3 lands 1 cm from footstep 2 (12 cm soles)
    rows = np.array([(f.x, f.y, f.yaw, 1.0 if f.side == "left" else -1.0) for f in through])
    gap = float(swing_separation(rows[0:1], rows[2:3], rows[1:2], robot)[0])
    assert gap < 0
    for fs in (through, [*through, bad_td]):
        with pytest.raises(PlanError) as e:
            check_soles(fs, robot)
        assert e.value.footstep == 2
        assert f"footsteps[2] (right): during its swing from footsteps[0] its sole comes within {gap * 1e3:.1f} mm" in (
            e.value.message
        )
    # a touch-down too close before a later bad swing: the touch-down, at its own footstep
    early = [Footstep("right", 0.0, -w / 2), Footstep("left", 0.0, w / 2), Footstep("right", 0.02, w / 2 - 0.13)]
    with pytest.raises(PlanError) as e:
        check_soles([*early, Footstep("left", 0.5, -0.5)], robot)
    assert e.value.footstep == 2 and "at touch-down" in e.value.message and "10.0 mm" in e.value.message


def test_the_modal_recursion_without_its_pairs_shortcut_is_the_recursion():
    """Recursion.run's general modal path (a complex system, or complex inputs: no real/conjugate-pair shortcut)
    gives x_k = F x_{k-1} + G v_k as a plain loop does, complex parts included."""
    from engine.control.lti import Recursion

    rng = np.random.default_rng(2)
    F = np.array([[0.9, 0.2, 0, 0], [-0.2, 0.9, 0, 0], [0, 0, 0.5, 0], [0, 0, 0.1, 0.7]])
    G = rng.normal(size=(4, 2))
    x0 = rng.normal(size=4)

    def loop(F, v):
        x, out = x0.astype(complex), []
        for vk in v:
            x = F @ x + G @ vk
            out.append(x)
        return np.array(out)

    v = rng.normal(size=(30, 2))
    for F_, v_ in ((F + 0.01j * np.eye(4), v), (F, v + 1j * rng.normal(size=(30, 2)))):
        r = Recursion(F_, G)
        assert r.modal
        got = r.run(v_, x0)
        np.testing.assert_allclose(got, loop(F_, v_), rtol=0, atol=1e-12)
        assert np.abs(got.imag).max() > 1e-3
    np.testing.assert_allclose(Recursion(F, G).run(v, x0), loop(F, v).real, rtol=0, atol=1e-12)  # the shortcut


class _OffBy(__import__("engine.engines.base", fromlist=["Stepper"]).Stepper):
    """A stepper whose ZMP is the reference's plus ``off`` from sample ``at`` on (a stand-in for a diverging engine)."""

    horizon = 4
    frame_kind = None

    def __init__(self, at: int, off: float) -> None:
        self.at, self.off = at, off

    def reset(self, c0):
        self.k = 0

    def rewind(self):
        pass

    def step(self, window, frame=None):
        self.k += 1
        p = np.asarray(window[0], dtype=float) + (self.off if self.k >= self.at else 0.0)
        return np.zeros(2), np.array([p[0], 0, 0, p[1], 0, 0]), p


def test_a_session_whose_stepper_leaves_the_bound_stops_at_that_sample_naming_engine_and_model():
    """OnlineSession.next_chunk checks each chunk's own samples (k .. stop): the DivergenceError names the sample
    where the model ZMP left the bound, the session's engine and model names (defaults 'on-line', 'of this
    stepper'), |p - p_ref| and the bound; chunks before it are handed out."""
    from engine.engines.divergence import ZMP_BOUND
    from engine.errors import DivergenceError
    from engine.streaming import OnlineSession

    plan = plan_walk(TALOS, 2, 0.1, start=(1.0, 0.5, 0.3))  # away from the origin: a sample not computed is far off
    s = OnlineSession(plan, TALOS, _OffBy(at=150, off=0.15))
    assert [s.next_chunk(60).k0 for _ in range(2)] == [0, 60]
    with pytest.raises(DivergenceError) as e:
        s.next_chunk(60)  # samples 120 .. 179: the stepper's 150th step is sample 150
    err = e.value
    assert (err.engine, err.model, err.sample, err.bound) == ("on-line", "of this stepper", 150, ZMP_BOUND)
    assert err.value == pytest.approx(0.15 * np.sqrt(2))
    named = OnlineSession(plan, TALOS, _OffBy(at=20, off=-0.2), engine="online9", model="of bot, class paper")
    with pytest.raises(DivergenceError) as e:
        named.next_chunk(500)
    assert (e.value.engine, e.value.model, e.value.sample) == ("online9", "of bot, class paper", 20)


def test_the_walk_command_walks_the_plan_of_its_flags_and_says_what_it_wrote(tmp_path, monkeypatch, capsys):
    """engine.commands.walk judged whole (generate itself stood in for, so that no whole body or MuJoCo runs): the
    plan is plan_walk of the flags (or make_plan of a footstep file, a list or an object), generate gets the engine,
    the parts of --no-wholebody / --simulate, the store, the cache and the class; the file is the format of its
    suffix; the summary line names the samples, the class and each figure in mm; '-' writes the JSON to stdout only."""
    import argparse
    import importlib

    from engine.commands import add_walk_arguments, walk
    from engine.errors import ExportError
    from engine.export import FORMATS
    from engine.models.store import ModelStore
    from engine.planning.footsteps import Timing, make_plan

    gen = importlib.import_module("engine.generate")  # the module (engine's front door exports its function)
    calls, robots = [], []
    real = gen.generate

    def generate(plan, robot, engine, **kw):
        calls.append((plan, engine, kw))
        robots.append(robot)
        p = real(plan, robot.params, "cart_table")
        if kw["include"] >= {"simulation"}:
            p.extras["simulation"] = {"verdict": "fell", "fall_time": 1.25, "fall_reason": "tilt"}
        if kw["include"] >= {"multibody"}:
            p.metrics["multibody_zmp_error_max"] = 0.0123
        return p

    monkeypatch.setattr(gen, "generate", generate)
    parser = add_walk_arguments(argparse.ArgumentParser())
    store, cache = ModelStore(None), tmp_path / "cache"

    def run(*flags):
        calls.clear()
        assert walk(parser.parse_args([*flags]), store, cache) == 0
        return calls[0], capsys.readouterr().out

    out = tmp_path / "w.csv"
    flags = "--engine online2 --steps 3 --stride 0.12 --width 0.22 --turn 0.1 --lateral 0.01 --single-support 0.7"
    flags += " --double-support 0.15 --initial-double-support 1.2 --final-double-support 1.4 --ts 0.01"
    (plan, engine, kw), line = run(*flags.split(), "--model-class", "paper", "--no-wholebody", "--out", str(out))
    timing = Timing(0.7, 0.15, 1.2, 1.4)
    params = robots[-1].params  # the robot file's talos (load_robot), whose plan the command makes
    assert plan == plan_walk(params, 3, 0.12, 0.22, 0.1, 0.01, timing, 0.01) and engine == "online2"
    assert robots[-1].params.name == "talos"
    assert kw == {"include": set(), "models": store, "cache_dir": cache, "model_class": "paper"}
    p = real(plan, params, "cart_table")
    assert out.read_bytes() == FORMATS["csv"].write(p.to_json())  # the format of the suffix
    m = p.metrics
    assert line == (
        f"{out}: {p.n_samples} samples, model class none (cart-table), ZMP error max {m['zmp_error_max'] * 1e3:.2f} mm,"
        f" support margin min {m['support_margin_min'] * 1e3:.1f} mm\n"
    )
    # the defaults: the whole body (joints and multi-body ZMP); --simulate adds the simulation
    (plan, engine, kw), line = run("--steps", "2", "--out", str(tmp_path / "w.json"))
    assert plan == plan_walk(params, 2) and kw["include"] == {"joints", "multibody"} and kw["model_class"] is None
    assert ", multi-body ZMP error max 12.30 mm, support margin min" in line
    assert line.startswith(f"{tmp_path / 'w.json'}: {plan.n_samples()} samples, model class")  # added to, not replaced
    (plan, engine, kw), line = run("--steps", "2", "--no-wholebody", "--simulate", "--out", str(tmp_path / "w.json"))
    assert kw["include"] == {"joints", "simulation"} and line.rstrip().endswith(", simulated: fell at 1.25 s: tilt")
    assert line.startswith(f"{tmp_path / 'w.json'}: {plan.n_samples()} samples, model class")
    (plan, engine, kw), line = run("--steps", "2", "--simulate", "--out", str(tmp_path / "w.json"))
    assert kw["include"] == {"joints", "multibody", "simulation"}  # --simulate adds to the whole body, keeps it
    # to stdout: the pattern's JSON and nothing else
    (plan, engine, kw), text = run("--steps", "1", "--no-wholebody", "--out", "-")
    got, want = json.loads(text), json.loads(FORMATS["json"].write(real(plan, params, "cart_table").to_json()))
    got["metrics"].pop("compute_seconds"), want["metrics"].pop("compute_seconds")  # the only figure two runs differ in
    assert text.endswith("\n") and got == want
    assert not (tmp_path / "-").exists()
    # a footstep file: a list, or an object with a list
    fs = [
        {"side": "right", "x": 0.0, "y": -0.1},
        {"side": "left", "x": 0.0, "y": 0.1},
        {"side": "right", "x": 0.1, "y": -0.1},
    ]
    for data in (fs, {"footsteps": fs}):
        path = tmp_path / "fs.json"
        path.write_text(json.dumps(data))
        (plan, _, _), _ = run(
            "--footsteps", str(path), "--ts", "0.01", "--single-support", "0.9", "--no-wholebody", "--out", str(out)
        )
        from engine.planning.footsteps import footsteps_from_json

        assert plan == make_plan(footsteps_from_json(fs), params, Timing(single_support=0.9), 0.01)
    with pytest.raises(SystemExit) as e:
        walk(parser.parse_args(["--footsteps", str(tmp_path / "none.json"), "--out", str(out)]), store)
    assert str(e.value) == f"quadgait: cannot read {tmp_path / 'none.json'}: No such file or directory"
    (tmp_path / "bad.json").write_text("[{")
    with pytest.raises(SystemExit) as e:
        walk(parser.parse_args(["--footsteps", str(tmp_path / "bad.json"), "--out", str(out)]), store)
    assert str(e.value).startswith(f"quadgait: {tmp_path / 'bad.json'} is not JSON: ")
    calls.clear()
    with pytest.raises(ExportError):
        walk(parser.parse_args(["--out", str(tmp_path / "w.txt")]), store)
    assert calls == []  # refused before the walk


def test_the_modal_recursions_outputs_are_c_times_its_states():
    """Recursion.output judged whole: C x_1 .. C x_N from rest without forming the states, for systems with real
    modes, complex pairs and both, against the plain loop; and simulate() is Recursion.run."""
    from engine.control.lti import Recursion, simulate, simulate_loop

    rng = np.random.default_rng(4)
    systems = [
        np.diag([0.9, 0.5, -0.3]),  # real modes
        np.array([[0.9, 0.3, 0.0], [-0.3, 0.9, 0.0], [0.0, 0.0, 0.2]]),  # a pair and a real mode
        np.array([[0.8, 0.4, 0, 0], [-0.4, 0.8, 0, 0], [0, 0, 0.5, 0.6], [0, 0, -0.6, 0.5]]),  # two pairs
    ]
    for F in systems:
        n = F.shape[0]
        G, C = rng.normal(size=(n, 2)), rng.normal(size=(3, n))
        v = rng.normal(size=(50, 2))
        want = simulate_loop(F, G, v, np.zeros(n)) @ C.T
        np.testing.assert_allclose(Recursion(F, G).output(v, C), want, rtol=1e-10, atol=1e-12)
        x0 = rng.normal(size=n)
        np.testing.assert_allclose(simulate(F, G, v, x0), simulate_loop(F, G, v, x0), rtol=1e-10, atol=1e-12)


def test_the_sliding_window_is_a_fifo_of_rows_whatever_the_order_of_its_operations():
    """SlidingWindow judged whole against a Python list doing the same operations: push, push_rows (growing past
    its buffer), push_columns, pop, drop_first / drop_last (clipped at what is held), clear; view is always the
    held rows in order, contiguous."""
    from engine.control.window import SlidingWindow

    rng = np.random.default_rng(12)
    w, ref = SlidingWindow(3, 4), []
    for step in range(400):
        op = rng.integers(0, 7)
        if op == 0:
            r = rng.normal(size=3)
            w.push(r), ref.append(r)
        elif op == 1:
            rows = rng.normal(size=(int(rng.integers(0, 9)), 3))
            w.push_rows(rows), ref.extend(rows)
        elif op == 2:
            rows = rng.normal(size=(int(rng.integers(1, 5)), 3))
            w.push_columns(rows[:, :1], rows[:, 1:]), ref.extend(rows)
        elif op == 3 and ref:
            np.testing.assert_array_equal(w.pop(), ref.pop(0))
        elif op == 4:
            n = int(rng.integers(0, 6))
            w.drop_first(n)
            del ref[:n]
        elif op == 5:
            n = int(rng.integers(-1, 6))
            w.drop_last(n)
            if n > 0:
                del ref[max(0, len(ref) - n) :]
        elif op == 6 and step % 50 == 0:
            w.clear(), ref.clear()
        while len(ref) > 12:  # keep it small (pushes are bounded by the capacity only in use)
            w.drop_first(1)
            ref.pop(0)
        v = w.view()
        assert len(w) == len(ref) == v.shape[0] and v.flags.c_contiguous
        np.testing.assert_array_equal(v, np.array(ref).reshape(-1, 3))


def test_a_sliding_window_wider_than_its_buffer_grows_when_rows_do_not_fit():
    """The buffer grows on its row count (2 capacity), not its width: here width 10 > 2 rows held."""
    from engine.control.window import SlidingWindow

    w = SlidingWindow(10, 1)
    rows = np.arange(50.0).reshape(5, 10)
    w.push_rows(rows[:3])
    w.push_columns(rows[3:, :4], rows[3:, 4:])
    np.testing.assert_array_equal(w.view(), rows)
