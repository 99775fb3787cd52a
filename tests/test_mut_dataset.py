"""engine.identification.dataset's walk pieces judged by their contracts with the costly parts stood in
for (issue 18: walk_body, draw_excitation, pattern_of, walk_of and make_datasets' exhausted draws were
read only through slow identifications): the excitation's draws and their order, the perturbation reaching
the tracked reference, the whole-body walk's inputs and its residual's definition, and the error that
names the family when a walk cannot be drawn. No IK, no multi-body ZMP."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import butter, filtfilt

from engine.errors import IKError, ParameterError, PlanError
from engine.identification import dataset
from engine.models.cart_table import CartTable
from engine.planning.footsteps import plan_walk
from engine.robots.params import TALOS


def _plan(n=300, ts=0.005):
    return SimpleNamespace(sampling_period=ts, n_samples=lambda: n)


@pytest.mark.parametrize("excitation", [0.0, -0.01])
def test_a_plain_walk_draws_nothing(excitation):
    rng = np.random.default_rng(1)
    assert dataset.draw_excitation(_plan(), excitation, rng) == (None, None)
    assert rng.random() == np.random.default_rng(1).random()  # the generator untouched
    assert dataset.draw_excitation(_plan(), excitation, None) == (None, None)


def test_an_excited_walk_needs_its_generator():
    with pytest.raises(ParameterError) as e:
        dataset.draw_excitation(_plan(), 0.01, None)
    assert e.value.field == "rng"
    assert e.value.message == "an excited identification walk needs its random generator (rng)"


@pytest.mark.parametrize("ts", [0.005, 0.01])
def test_the_excitation_is_a_log_uniform_jerk_weight_then_low_pass_noise_of_its_rms(ts):
    """The draws' order and recipe are the contract (a walk computed on any executor is the same)."""
    n = 400
    r, noise = dataset.draw_excitation(_plan(n, ts), 0.02, np.random.default_rng(7))
    again = np.random.default_rng(7)
    assert r == 10 ** again.uniform(-7, -5) and type(r) is float and 1e-7 <= r <= 1e-5
    b, a = butter(2, dataset.EXCITATION_HZ * 2 * ts)
    raw = filtfilt(b, a, again.normal(size=(n, 2)), axis=0)
    assert noise.shape == (n, 2)
    assert np.allclose(noise, raw * (0.02 / raw.std()), rtol=1e-12, atol=0)
    assert noise.std() == pytest.approx(0.02, rel=1e-12)


def test_the_pattern_tracks_the_perturbed_reference_from_the_plain_reference_s_start(monkeypatch):
    plan = plan_walk(TALOS, steps=2)
    robot = SimpleNamespace(params=TALOS)
    seen = {}

    def cart_table_gains(params, ts, options):
        seen["gains"] = (params, ts, options)
        return "K", "gains"

    def track_from_rest(gains, ref, c0):
        seen["track"] = (gains, ref, c0)
        return "u", "x1", None

    monkeypatch.setattr(dataset, "cart_table_gains", cart_table_gains)
    monkeypatch.setattr(dataset, "track_from_rest", track_from_rest)
    tl = dataset.build_timeline(plan, TALOS)
    pert = np.random.default_rng(2).normal(scale=0.01, size=(tl.n_samples, 2))
    got_plan, got_tl, u, x1 = dataset.pattern_of(plan, robot, 3e-6, pert)
    assert got_plan is plan and (u, x1) == ("u", "x1") and np.array_equal(got_tl.zmp_reference, tl.zmp_reference)
    params, ts, options = seen["gains"]
    assert params is TALOS and ts == plan.sampling_period and options == dataset.PreviewOptions(r=3e-6)
    gains, ref, c0 = seen["track"]
    c = tl.zmp_reference[0]
    assert gains == "gains" and np.array_equal(c0, c)
    assert np.allclose(ref, tl.zmp_reference[1:] + pert[1:] - c, rtol=0, atol=1e-15)
    dataset.pattern_of(plan, robot)  # plain: the default preview weights, the reference itself
    assert seen["gains"][2] == dataset.PreviewOptions()
    assert np.allclose(seen["track"][1], tl.zmp_reference[1:] - c, rtol=0, atol=1e-15)


def test_a_walk_job_is_walked_with_its_own_draws_or_refused_with_a_reason(monkeypatch):
    seen = []
    job = dataset.WalkJob((1, 3), "plan", 2e-6, np.ones((4, 2)))
    monkeypatch.setattr(
        dataset, "pattern_of", lambda plan, robot, r, p: seen.append((plan, robot, r, p)) or (1, 2, 3, 4)
    )
    monkeypatch.setattr(dataset, "walk_body", lambda robot, *a: ("walk", robot, a))
    assert dataset.walk_of("robot", job, "world") == ("walk", "robot", (1, 2, 3, 4, "world"))
    assert seen == [("plan", "robot", 2e-6, job.perturbation)]
    assert dataset.walk_of("robot", job)[2][-1] == dataset.DEFAULT_FRAME

    def refuse(robot, *a):
        raise IKError("whole-body IK at sample 4: out of reach (residual 1)", sample=4, residual=1.0)

    monkeypatch.setattr(dataset, "walk_body", refuse)
    assert dataset.walk_of("robot", job) == ("refused", "IKError: out of reach")

    def bad_plan(plan, robot, r, p):
        raise PlanError("step too long", field="footsteps[3].x")

    monkeypatch.setattr(dataset, "pattern_of", bad_plan)
    assert dataset.walk_of("robot", job) == ("refused", "PlanError: footsteps[k].x")


def test_a_walk_s_residual_is_the_multibody_zmp_less_the_cart_table_s_and_its_edges_do_not_count(monkeypatch):
    n, ts = 30, 0.01
    rng = np.random.default_rng(3)
    x1 = rng.normal(size=(n, 6))
    u = rng.normal(size=(n, 2))
    tl = SimpleNamespace(n_samples=n, feet="feet", footstep_index="index")
    plan = SimpleNamespace(sampling_period=ts)
    robot = SimpleNamespace(params=TALOS)
    seen = {}
    zmp = rng.normal(size=(n, 2))

    def solve_ik(robot_, com, feet, footstep_index, yaw_compensation, sampling_period):
        seen["ik"] = (robot_, com, feet, footstep_index, yaw_compensation, sampling_period)
        return SimpleNamespace(q="q")

    def multibody_zmp(robot_, q, ts_):
        seen["zmp"] = (robot_, q, ts_)
        return SimpleNamespace(zmp=zmp)

    monkeypatch.setattr(dataset, "solve_ik", solve_ik)
    monkeypatch.setattr(dataset, "multibody_zmp", multibody_zmp)
    monkeypatch.setattr(dataset, "walk_frame", lambda tl_, params, frame: ("frame", tl_, params, frame))
    walk = dataset.walk_body(robot, plan, tl, u, x1, "world")
    robot_, com, feet, index, yaw, period = seen["ik"]
    assert robot_ is robot and (feet, index, period) == ("feet", "index", ts) and yaw == dataset.YAW_COMPENSATION
    assert np.array_equal(com, np.column_stack([x1[:, 0], x1[:, 3], np.full(n, TALOS.com_height)]))
    assert seen["zmp"] == (robot, "q", ts)
    c1 = CartTable(TALOS.com_height, ts).C1
    assert np.allclose(walk.residual, zmp - x1 @ c1.T, rtol=0, atol=1e-15)
    assert walk.plan is plan and walk.u is u and walk.x1 is x1 and walk.frame == ("frame", tl, TALOS, "world")
    e = dataset.EDGE
    assert walk.weight.shape == (n,) and not walk.weight[:e].any() and not walk.weight[-e:].any()
    assert np.all(walk.weight[e:-e] == 1.0)
    assert dataset.walk_body(robot, plan, tl, u, x1).frame[-1] == dataset.DEFAULT_FRAME


def test_a_walk_drawn_max_draws_times_in_a_row_names_its_family_its_key_and_the_reasons(monkeypatch):
    from test_mut_identify import _Executor, _stub_walks

    from test_identification import _StubRobot

    _stub_walks(monkeypatch)
    monkeypatch.setattr(dataset, "MAX_DRAWS", 4)
    ex = _Executor(
        lambda job: (
            ("refused", "IKError: b") if job.key == (0, 1) else dataset.Walk(job.plan, None, None, None, None, None)
        )
    )
    again = []

    def walk_of(robot, job, frame):
        again.append(job.key)
        return ("refused", ["IKError: a", "IKError: b", "PlanError: c"][len(again) % 3])

    monkeypatch.setattr(dataset, "walk_of", walk_of)
    redraws: list = []
    with pytest.raises(PlanError) as e:
        dataset.make_datasets(_StubRobot(), [(2, 4, 0.0, redraws)], executor=ex)
    family = dataset.FAMILIES[1]
    key = dataset.FAMILY_KEYS[family]
    assert e.value.field == key
    assert e.value.message == (
        f"walk 1 ({family}): 4 draws in a row cannot be walked (IKError: a; IKError: b; PlanError: c);"
        f" narrow the robot file's {key} or its [envelope]"
    )
    assert again == [(0, 1)] * 3  # the first draw on the executor, three more here
    assert [r["reason"] for r in redraws if r["stage"] == "whole-body IK"] == [
        "IKError: b",  # the executor's answer
        "IKError: b",  # then each draw again, the last one's reason too
        "PlanError: c",
        "IKError: a",
    ]


def test_the_walk_wrappers_pass_their_draws_and_arguments_through(monkeypatch):
    """make_walk = walk_body(walk_pattern(...)), walk_pattern = pattern_of(draw_excitation(...)),
    make_dataset = make_datasets' first set: each argument reaches the call that uses it."""
    calls = []
    monkeypatch.setattr(
        dataset, "draw_excitation", lambda plan, e, rng: calls.append(("draw", plan, e, rng)) or ("r", "p")
    )
    monkeypatch.setattr(dataset, "pattern_of", lambda *a: calls.append(("pattern", *a)) or ("P", "T", "U", "X"))
    monkeypatch.setattr(dataset, "walk_body", lambda *a: calls.append(("body", *a)) or "walk")
    assert dataset.walk_pattern("plan", "robot", 0.02, "rng") == ("P", "T", "U", "X")
    assert calls == [("draw", "plan", 0.02, "rng"), ("pattern", "plan", "robot", "r", "p")]
    calls.clear()
    assert dataset.make_walk("plan", "robot", 0.03, "rng", "world") == "walk"
    assert calls[-1] == ("body", "robot", "P", "T", "U", "X", "world") and calls[0] == ("draw", "plan", 0.03, "rng")
    calls.clear()
    dataset.make_walk("plan", "robot")
    assert calls[0] == ("draw", "plan", 0.0, None) and calls[-1][-1] == dataset.DEFAULT_FRAME
    seen = {}

    def make_datasets(robot, sets, frame, progress, workers, executor):
        seen.update(robot=robot, sets=sets, frame=frame, progress=progress, workers=workers, executor=executor)
        return [["first"], ["second"]]

    monkeypatch.setattr(dataset, "make_datasets", make_datasets)
    redraws: list = []
    got = dataset.make_dataset("robot", 5, 9, 0.01, "world", "progress", 3, redraws, "executor")
    assert got == ["first"]
    assert seen == {
        "robot": "robot",
        "sets": [(5, 9, 0.01, redraws)],
        "frame": "world",
        "progress": "progress",
        "workers": 3,
        "executor": "executor",
    }
    assert seen["sets"][0][3] is redraws
    dataset.make_dataset("robot", 2, 1)
    assert seen["sets"] == [(2, 1, 0.0, None)] and seen["frame"] == dataset.DEFAULT_FRAME
    assert (seen["progress"], seen["workers"], seen["executor"]) == (None, None, None)
