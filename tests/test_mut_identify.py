"""engine.identification.run.identify's whole contract, with its expensive steps replaced by recorders.

The data walks (make_datasets), the fit (fit_second_blocks) and the held-out figures (evaluate)
are stubs that record what they are given and return tagged objects, so that every field of the
report can be traced back to the call that must have produced it (issue 18: identify's mutants
survived because only a real, slow identification reached the report).
"""

from __future__ import annotations

import subprocess
from types import SimpleNamespace

import numpy as np
import pytest

from engine.identification import run
from engine.identification.dataset import FAMILIES, redraw_summary


class _Clock:
    """time.perf_counter returning 1, 2, 4, 8, ... : every difference of two readings is unique."""

    def __init__(self):
        self.readings: list[float] = []

    def __call__(self) -> float:
        self.readings.append(float(2 ** len(self.readings)))
        return self.readings[-1]


class _Store:
    def __init__(self):
        self.written = []

    def write(self, model, report, robot=None):
        self.written.append((model, report, robot))
        return SimpleNamespace(to_json=lambda n=len(self.written): {"version": n, "model": model.tag})


def _walk(tag: str, family: str, samples: int):
    return SimpleNamespace(
        tag=tag, family=family, u=np.zeros((samples, 2)), plan=SimpleNamespace(sampling_period=0.005 + samples * 1e-6)
    )


def _recorded_identify(monkeypatch, n_plans=12, seed=7, variants=run.VARIANTS, store=None):
    """identify with recording stubs; returns (report, calls, progress)."""
    calls: dict = {"evaluate": []}
    # fit walks of distinct lengths (their sum over the train split is checked), held-out walks of every family
    fit_set = [_walk(f"fit{i}", FAMILIES[i % len(FAMILIES)], 10 + i) for i in range(n_plans)]
    held = [_walk(f"held{i}", FAMILIES[i % len(FAMILIES)], 5) for i in range(2 * len(FAMILIES) + 1)]
    held_x = [_walk(f"heldx{i}", FAMILIES[i % len(FAMILIES)], 5) for i in range(3)]

    def make_datasets(robot, sets, progress=None, executor=None, **kw):
        calls["make_datasets"] = (robot, [s[:3] for s in sets], executor)
        for i, s in enumerate(sets):  # each set's own redraw list: a refused draw in each, told apart
            s[3].extend([{"family": FAMILIES[i], "stage": "plan", "reason": f"r{i}"}] * (i + 1))
        progress(0.5, "walk 1/2")
        return fit_set, held, held_x

    def fit_second_blocks(train, val, com_height, classes, progress=None, **kw):
        calls["fit"] = (train, val, com_height, classes)
        progress(0.5, "axis x")
        return [
            SimpleNamespace(
                sections=(k + 1, k + 2),
                validation_rms=0.1 * (k + 1),
                model=SimpleNamespace(n2=k + 3, tag=f"model{k}"),
            )
            for k in range(len(classes))
        ]

    def evaluate(model, walks):
        calls["evaluate"].append((model.tag, [w.tag for w in walks]))
        return {"model": model.tag, "walks": [w.tag for w in walks]}

    clock = _Clock()
    monkeypatch.setattr(run, "make_datasets", make_datasets)
    monkeypatch.setattr(run, "fit_second_blocks", fit_second_blocks)
    monkeypatch.setattr(run, "evaluate", evaluate)
    monkeypatch.setattr(run, "_code_version", lambda: "v-test")
    monkeypatch.setattr(run, "time", SimpleNamespace(perf_counter=clock))  # this module's clock only
    robot = SimpleNamespace(name="stubbot", params=SimpleNamespace(com_height=0.77))
    progress: list = []
    executor = object()
    report = run.identify(
        robot,
        n_plans,
        seed,
        store=store,
        progress=lambda f, m: progress.append((f, m)),
        variants=variants,
        executor=executor,
    )
    calls["robot"], calls["executor"], calls["clock"] = robot, executor, clock.readings
    calls["sets"] = (fit_set, held, held_x)
    return report, calls, progress


@pytest.mark.parametrize("n_plans", [12, 100])
def test_identify_asks_for_the_fit_walks_and_the_two_held_out_sets_of_its_seed(monkeypatch, n_plans):
    report, calls, _ = _recorded_identify(monkeypatch, n_plans=n_plans, seed=7)
    robot, sets, executor = calls["make_datasets"]
    assert robot is calls["robot"] and executor is calls["executor"]
    n_test = max(2 * len(FAMILIES), n_plans // 4)  # at least two held-out walks of every family
    assert n_test == (2 * len(FAMILIES) if n_plans == 12 else 25)
    other = 7 + run.HELD_OUT_SEED_OFFSET
    assert sets == [(n_plans, 7, run.EXCITATION), (n_test, other, 0.0), (n_test, other, run.EXCITATION)]
    assert all(type(s[0]) is int for s in sets)  # walk counts
    d = report["dataset"]
    assert (d["plans"], d["seed"], d["excitation_m"], d["held_out_seed"]) == (n_plans, 7, run.EXCITATION, other)
    assert d["families"] == list(FAMILIES)


def test_identify_splits_one_walk_in_five_for_validation_and_reports_the_split(monkeypatch):
    report, calls, _ = _recorded_identify(monkeypatch, n_plans=12)
    fit_set, held, _ = calls["sets"]
    train, val, com_height, classes = calls["fit"]
    assert [w.tag for w in val] == ["fit0", "fit5", "fit10"]
    assert [w.tag for w in train] == [f"fit{i}" for i in range(12) if i % 5]
    assert com_height == 0.77
    assert classes == tuple((frame, feet) for _, frame, feet in run.VARIANTS)
    d = report["dataset"]
    assert (d["train"], d["validation"], d["held_out"]) == (9, 3, len(held))
    assert d["samples_train"] == sum(10 + i for i in range(12) if i % 5)
    assert isinstance(d["samples_train"], int)
    assert report["robot"] == "stubbot" and report["com_height"] == 0.77
    assert report["sampling_period"] == fit_set[0].plan.sampling_period
    assert report["code_version"] == "v-test"
    import platform

    assert report["python"] == platform.python_version()


def test_identify_reports_each_set_s_redraws_under_its_own_name(monkeypatch):
    report, _, _ = _recorded_identify(monkeypatch)
    redrawn = report["dataset"]["redrawn"]
    assert list(redrawn) == ["fit", "held_out", "held_out_excited"]
    for i, name in enumerate(redrawn):
        refused = [{"family": FAMILIES[i], "stage": "plan", "reason": f"r{i}"}] * (i + 1)
        assert redrawn[name] == redraw_summary(refused) and redrawn[name]["count"] == i + 1


def test_identify_reports_every_class_s_fit_and_its_held_out_figures(monkeypatch):
    report, calls, _ = _recorded_identify(monkeypatch)
    _, held, held_x = calls["sets"]
    for k, (name, frame, feet) in enumerate(run.VARIANTS):
        r = report[name]
        assert (r["frame"], r["feet_input"]) == (frame, feet)
        assert r["sections"] == [k + 1, k + 2] and isinstance(r["sections"], list)
        assert (r["n2"], r["validation_rms"]) == (k + 3, pytest.approx(0.1 * (k + 1)))
        tag = f"model{k}"
        assert r["held_out"] == {"model": tag, "walks": [w.tag for w in held]}
        assert r["held_out_excited"] == {"model": tag, "walks": [w.tag for w in held_x]}
        assert list(r["held_out_by_family"]) == list(FAMILIES)
        for f in FAMILIES:
            assert r["held_out_by_family"][f] == {"model": tag, "walks": [w.tag for w in held if w.family == f]}


def test_identify_times_the_fit_and_the_whole_run_from_their_own_starts(monkeypatch):
    report, calls, _ = _recorded_identify(monkeypatch)
    t = calls["clock"]
    assert len(t) == 4  # start, fit start, fit end, end (readings 1, 2, 4, 8)
    assert report["fit_seconds"] == t[2] - t[1] == 2.0
    assert report["seconds"] == t[3] - t[0] == 7.0


def test_identify_progress_is_the_data_walks_then_the_fit_then_done(monkeypatch):
    _, _, progress = _recorded_identify(monkeypatch)
    assert progress == [(0.25, "data: walk 1/2"), (0.75, "fitting: axis x"), (1.0, "done")]


def test_identify_without_a_progress_callback_runs(monkeypatch):
    monkeypatch.setattr(
        run, "make_datasets", lambda robot, sets, progress=None, executor=None: progress(1, "x") or 1 / 0
    )
    with pytest.raises(ZeroDivisionError):  # the default callback took the data walks' report
        run.identify(SimpleNamespace(name="r", params=None), 5)


def test_identify_writes_every_class_s_model_with_its_report_and_names_the_versions(monkeypatch):
    store = _Store()
    report, _, _ = _recorded_identify(monkeypatch, store=store)
    names = [name for name, _, _ in run.VARIANTS]
    assert [(m.tag, rep is report, robot) for m, rep, robot in store.written] == [
        (f"model{k}", True, "stubbot") for k in range(len(names))
    ]
    assert report["model_versions"] == {n: {"version": k + 1, "model": f"model{k}"} for k, n in enumerate(names)}
    assert report["model_version"] == report["model_versions"][names[0]]


def test_identify_without_a_store_writes_nothing_and_names_no_version(monkeypatch):
    report, _, _ = _recorded_identify(monkeypatch, store=None)
    assert "model_versions" not in report and "model_version" not in report


def test_identify_fits_only_the_variants_asked_for(monkeypatch):
    store = _Store()
    one = (run.VARIANTS[2],)
    report, calls, _ = _recorded_identify(monkeypatch, variants=one, store=store)
    assert calls["fit"][3] == ((None, False),)
    assert "paper" in report and "feet_input" not in report and "paper_walk_frame" not in report
    assert report["model_version"] == {"version": 1, "model": "model0"}


def test_the_code_version_is_git_s_description_of_the_checkout_or_unknown(monkeypatch):
    seen = []

    def fake_run(args, **kw):
        seen.append((args, kw))
        return SimpleNamespace(stdout=" abc123-dirty\n")

    monkeypatch.setattr(run.subprocess, "run", fake_run)
    assert run._code_version() == "abc123-dirty"
    ((args, kw),) = seen
    root = str(run.Path(run.__file__).resolve().parents[2])
    assert args == ["git", "-C", root, "describe", "--always", "--dirty"]
    assert kw["capture_output"] is True and kw["text"] is True and kw["timeout"] == 5
    monkeypatch.setattr(run.subprocess, "run", lambda *a, **k: SimpleNamespace(stdout="\n"))
    assert run._code_version() == "unknown"
    for exc in (OSError("no git"), subprocess.TimeoutExpired("git", 5)):

        def failing(*a, exc=exc, **k):
            raise exc

        monkeypatch.setattr(run.subprocess, "run", failing)
        assert run._code_version() == "unknown"


# ----------------------------------------------------------------------------------------
# random_plan: what each family draws, against its documented ranges (plan_walk recorded)


def _drawn(monkeypatch, family, n=400, params=None, ts=0.005, seed=5):
    """The plan_walk arguments of n draws of ``family`` (every draw accepted)."""
    from engine.identification import dataset
    from engine.robots.params import TALOS

    params = params or TALOS
    seen = []

    def plan_walk(p, steps, stride, width, turn, lateral, timing, sampling_period):
        assert p is params and sampling_period == ts
        seen.append(
            SimpleNamespace(
                steps=steps,
                stride=stride,
                width=width,
                turn=turn,
                lateral=lateral,
                ss=timing.single_support,
                ds=timing.double_support,
            )
        )
        return ("plan", len(seen))

    monkeypatch.setattr(dataset, "plan_walk", plan_walk)
    rng = np.random.default_rng(seed)
    for k in range(n):
        assert dataset.random_plan(rng, params, ts, family) == ("plan", k + 1)  # the plan drawn, returned
    return seen, params


def _spans(values, lo, hi, slack=0.12):
    """Every value in [lo, hi], and the draws reach both ends (within ``slack`` of the range)."""
    v = np.asarray(values, dtype=float)
    tol = 1e-9 + 0.0025  # phases are rounded to the 5 ms grid
    assert v.min() >= lo - tol and v.max() <= hi + tol, (v.min(), v.max(), lo, hi)
    assert v.min() <= lo + slack * (hi - lo) + tol and v.max() >= hi - slack * (hi - lo) - tol, (v.min(), v.max())


def _common(seen, params, ts=0.005):
    from engine.identification.dataset import WIDTH_RANGE

    steps = [d.steps for d in seen]
    assert set(steps) == set(range(4, 11))  # 4 to 10 steps
    for d in seen:
        for phase in (d.ss, d.ds):
            assert phase == round(round(phase / ts) * ts, 9)  # on the sample grid
        assert d.width >= params.limits.min_lateral
        # the leading foot lands width + lateral beside the other: inside max_lateral
        assert abs(d.lateral) <= max(params.limits.max_lateral - d.width - 1e-4, 0.0) + 1e-12
    lo, hi = (params.foot_spacing * w for w in WIDTH_RANGE)
    _spans([max(d.width, lo) for d in seen], max(lo, params.limits.min_lateral), hi)


def test_forward_slow_draws_short_strides_at_the_slow_phases(monkeypatch):
    from engine.identification.dataset import SLOW_PHASES

    seen, p = _drawn(monkeypatch, "forward_slow")
    _spans([d.stride / p.limits.max_forward for d in seen], 0.1, 0.6)
    _spans([d.ss for d in seen], *SLOW_PHASES[0])
    _spans([d.ds for d in seen], *SLOW_PHASES[1])
    assert all(d.turn == 0.0 and d.lateral == 0.0 for d in seen)
    _common(seen, p)


def test_forward_fast_draws_long_strides_at_the_envelope_s_shortest_phases(monkeypatch):
    seen, p = _drawn(monkeypatch, "forward_fast")
    env = p.envelope
    _spans([d.stride / p.limits.max_forward for d in seen], 0.6, 1.0)
    _spans([d.ss for d in seen], env.min_single_support, env.min_single_support + 0.2)
    _spans([d.ds for d in seen], env.min_double_support, env.min_double_support + 0.1)
    assert all(d.turn == 0.0 and d.lateral == 0.0 for d in seen)
    _common(seen, p)


def test_backward_draws_backward_strides_at_any_phases_of_the_envelope(monkeypatch):
    seen, p = _drawn(monkeypatch, "backward")
    env = p.envelope
    _spans([-d.stride / p.limits.max_backward for d in seen], 0.3, 1.0)
    _spans([d.ss for d in seen], env.min_single_support, 1.2)
    _spans([d.ds for d in seen], env.min_double_support, 0.3)
    assert all(d.turn == 0.0 and d.lateral == 0.0 for d in seen)
    _common(seen, p)


def test_a_robot_whose_shortest_phases_are_long_draws_them_exactly(monkeypatch):
    import dataclasses

    from engine.robots.params import TALOS

    slow = dataclasses.replace(
        TALOS, envelope=dataclasses.replace(TALOS.envelope, min_single_support=1.3, min_double_support=0.35)
    )
    seen, _ = _drawn(monkeypatch, "backward", n=20, params=slow)
    assert {(d.ss, d.ds) for d in seen} == {(1.3, 0.35)}  # between the shortest phase and max(1.2 / 0.3, it)


def test_sideways_draws_a_side_step_of_the_room_beside_the_spacing_either_way(monkeypatch):
    seen, p = _drawn(monkeypatch, "sideways")
    room = p.limits.max_lateral - p.foot_spacing - 0.01
    # clipped to what the drawn width leaves: the fraction of the side room reaches 0.3 .. (at most) 1
    fractions = [abs(d.lateral) / room for d in seen]
    assert min(fractions) == pytest.approx(0.3, abs=0.05) and max(fractions) <= 1.0 + 1e-9
    unclipped = [f for d, f in zip(seen, fractions) if abs(d.lateral) < p.limits.max_lateral - d.width - 1e-4 - 1e-9]
    _spans(unclipped, 0.3, max(unclipped), slack=0.2)
    assert {np.sign(d.lateral) for d in seen} == {-1.0, 1.0}
    assert sum(d.lateral > 0 for d in seen) == pytest.approx(len(seen) / 2, rel=0.2)
    assert all(d.stride == 0.0 and d.turn == 0.0 for d in seen)
    _common(seen, p)


def test_turn_in_place_draws_a_turn_of_the_yaw_limit_either_way(monkeypatch):
    seen, p = _drawn(monkeypatch, "turn_in_place")
    _spans([abs(d.turn) / p.limits.max_yaw for d in seen], 0.3, 1.0)
    assert sum(d.turn > 0 for d in seen) == pytest.approx(len(seen) / 2, rel=0.2)
    assert all(d.stride == 0.0 and d.lateral == 0.0 for d in seen)
    _common(seen, p)


def test_mixed_draws_any_stride_some_side_steps_and_turns(monkeypatch):
    seen, p = _drawn(monkeypatch, "mixed")
    lim = p.limits
    room = lim.max_lateral - p.foot_spacing - 0.01
    _spans([d.stride for d in seen], -0.5 * lim.max_backward, 0.7 * lim.max_forward)
    _spans([abs(d.turn) / lim.max_yaw for d in seen], 0.0, 0.7)
    assert sum(d.turn > 0 for d in seen) == pytest.approx(len(seen) / 2, rel=0.2)
    sideways = [d.lateral for d in seen if d.lateral != 0.0]
    assert len(sideways) == pytest.approx(len(seen) / 2, rel=0.2)  # half the mixed walks step sideways
    assert max(abs(v) for v in sideways) <= 0.5 * room + 1e-12
    assert max(abs(v) for v in sideways) >= 0.4 * room
    assert {np.sign(v) for v in sideways} == {-1.0, 1.0}
    _common(seen, p)


def test_a_random_plan_without_a_family_draws_every_family_and_names_the_last_refusal(monkeypatch):
    from engine.errors import PlanError
    from engine.identification import dataset
    from engine.robots.params import TALOS

    calls = []

    def plan_walk(*a):
        calls.append(a)
        raise PlanError(f"refusal {len(calls)} [m]", field=f"footsteps[{len(calls)}].x")

    monkeypatch.setattr(dataset, "plan_walk", plan_walk)
    redraws: list = []
    with pytest.raises(PlanError) as e:
        dataset.random_plan(np.random.default_rng(1), TALOS, redraws=redraws)
    assert len(calls) == len(redraws) == dataset.MAX_DRAWS
    assert {r["family"] for r in redraws} == set(FAMILIES)
    assert all(r["stage"] == "plan" and r["reason"] == "PlanError: footsteps[k].x" for r in redraws)
    assert e.value.field == f"footsteps[{dataset.MAX_DRAWS}].x"
    assert e.value.message == (
        f"no valid random walk in {dataset.MAX_DRAWS} draws inside the robot's step limits and envelope;"
        f" the last: refusal {dataset.MAX_DRAWS} [m]"
    )
    with pytest.raises(PlanError) as e:  # a family's walk names it, and no redraw list is needed
        dataset.random_plan(np.random.default_rng(1), TALOS, family="sideways")
    assert e.value.message.startswith(f"no valid sideways walk in {dataset.MAX_DRAWS} draws")


def test_a_refused_draw_is_drawn_again_from_the_same_generator(monkeypatch):
    from engine.errors import PlanError
    from engine.identification import dataset
    from engine.robots.params import TALOS

    calls = []

    def plan_walk(*a):
        calls.append(a)
        if len(calls) < 3:
            raise PlanError("too wide", field="width")
        return "third"

    monkeypatch.setattr(dataset, "plan_walk", plan_walk)
    redraws: list = []
    assert dataset.random_plan(np.random.default_rng(2), TALOS, family="backward", redraws=redraws) == "third"
    assert redraws == [{"family": "backward", "stage": "plan", "reason": "PlanError: width"}] * 2
    assert len({a[2] for a in calls}) == 3  # three strides drawn: each draw is a new one


def test_an_unknown_family_names_the_known_ones():
    from engine.identification import dataset
    from engine.robots.params import TALOS

    with pytest.raises(ValueError) as e:
        dataset.random_plan(np.random.default_rng(0), TALOS, family="hopping")
    assert str(e.value) == f"unknown family 'hopping'; known: {', '.join(FAMILIES)}"


@pytest.mark.parametrize(
    "error, reason",
    [
        ("joint", "IKError: joint limit of leg_left_4_joint"),
        ("ik", "IKError: no motion within the joint limits"),
        ("field", "PlanError: footsteps[k].x"),
        ("none", "PlanError: a message without its field"),
    ],
)
def test_a_refusal_s_reason_is_its_class_and_its_joint_field_or_message(error, reason):
    from engine.errors import IKError, PlanError
    from engine.identification.dataset import _reason

    exc = {
        "joint": IKError("sample 4 needs leg_left_4_joint = 2.9 rad outside its limits", sample=4, residual=0.0),
        "ik": IKError(
            "whole-body IK at sample 9: no motion within the joint limits (residual 1e-3)", sample=9, residual=1e-3
        ),
        "field": PlanError("footstep 3 too far", field="footsteps[3].x"),
        "none": PlanError("a message without its field" + " and a long tail" * 10),
    }[error]
    # a field-less error's message, cut to 80 characters
    assert _reason(exc) == (reason if error != "none" else f"PlanError: {exc.message[:80]}")
    assert _reason(exc).startswith(reason)


# ----------------------------------------------------------------------------------------
# make_datasets on a recording executor: what it is sent, and what it does with each answer


class _Results:
    def __init__(self, items):
        self.items, self.closed = list(items), False

    def __iter__(self):
        return iter(self.items)

    def close(self):
        self.closed = True


class _Executor:
    """Answers every job with ``answer(job)``, in reversed order (an executor's order is its own)."""

    def __init__(self, answer):
        self.answer, self.closed, self.runs = answer, False, []

    def run(self, ctx, jobs):
        self.runs.append((ctx, list(jobs)))
        self.results = _Results([(j.key, self.answer(j)) for j in reversed(jobs)])
        return self.results

    def close(self):
        self.closed = True


def _stub_walks(monkeypatch):
    from engine.identification import dataset

    monkeypatch.setattr(dataset, "build_ik", lambda *a: None)
    return dataset


def test_make_datasets_sends_every_walk_longest_first_with_the_robot_s_context(monkeypatch):
    from test_identification import _StubRobot

    dataset = _stub_walks(monkeypatch)
    built = []
    monkeypatch.setattr(dataset, "build_ik", lambda *a: built.append(a))
    ex = _Executor(lambda job: dataset.Walk(job.plan, None, None, None, None, None))
    robot = _StubRobot()
    robot.name = "stubbot"
    progress = []
    out = dataset.make_datasets(
        robot, [(3, 1, 0.0, None), (2, 2, 0.02, None)], "world", lambda f, m: progress.append((f, m)), executor=ex
    )
    # the solver the walks use built once, before the executor forks its workers
    assert len(built) == 1 and built[0][0] is robot and built[0][1:] == (dataset.YAW_COMPENSATION,)
    ((ctx, jobs),) = ex.runs
    assert ctx.robot == dataset.robot_reference(robot) == "stubbot" and ctx.frame == "world" and ctx.local is robot
    assert sorted(j.key for j in jobs) == [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1)]
    lengths = [j.plan.n_samples() for j in jobs]
    assert lengths == sorted(lengths, reverse=True)
    # plain walks carry no excitation draws, excited ones both
    for j in jobs:
        assert (j.r is None and j.perturbation is None) if j.key[0] == 0 else (1e-7 <= j.r <= 1e-5)
    assert progress == [(k / 5, f"walk {k}/5") for k in range(1, 6)]
    assert [len(s) for s in out] == [3, 2]
    assert [w.family for w in out[0]] == list(FAMILIES[:3]) and [w.family for w in out[1]] == list(FAMILIES[:2])
    by_key = {j.key: j.plan for j in jobs}
    assert [w.plan for w in out[0]] == [by_key[(0, i)] for i in range(3)]
    assert ex.results.closed and not ex.closed  # a caller's executor stays open


def test_a_single_walk_s_progress_ends_at_one_on_an_executor_whose_answers_have_no_close(monkeypatch):
    from test_identification import _StubRobot

    dataset = _stub_walks(monkeypatch)

    class Plain:
        def run(self, ctx, jobs):
            return [(j.key, dataset.Walk(j.plan, None, None, None, None, None)) for j in jobs]  # a list: no close

    progress = []
    out = dataset.make_datasets(
        _StubRobot(), [(1, 3, 0.0, None)], progress=lambda f, m: progress.append((f, m)), executor=Plain()
    )
    assert progress == [(1.0, "walk 1/1")] and [len(s) for s in out] == [1]


def test_make_datasets_closes_what_it_opened_when_the_caller_gives_up(monkeypatch):
    from test_identification import _StubRobot

    from engine.batch import executor as executor_module

    dataset = _stub_walks(monkeypatch)
    ex = _Executor(lambda job: dataset.Walk(job.plan, None, None, None, None, None))
    monkeypatch.setattr(executor_module, "LocalExecutor", lambda workers: ex.__setattr__("workers", workers) or ex)

    class Cancelled(Exception):
        pass

    def progress(f, m):
        raise Cancelled

    with pytest.raises(Cancelled):
        dataset.make_datasets(_StubRobot(), [(2, 1, 0.0, None)], progress=progress, workers=3)
    assert ex.workers == 3
    assert ex.results.closed and ex.closed  # no walk left queued, the pool it made closed


def test_a_walk_whose_worker_died_names_its_set_and_walk(monkeypatch):
    from test_identification import _StubRobot

    from engine.errors import EngineError

    dataset = _stub_walks(monkeypatch)

    def answer(job):
        if job.key == (1, 0):
            return ("died", "WorkerDied", "signal 9")
        return dataset.Walk(job.plan, None, None, None, None, None)

    ex = _Executor(answer)
    with pytest.raises(EngineError) as e:
        dataset.make_datasets(_StubRobot(), [(2, 1, 0.0, None), (1, 2, 0.0, None)], executor=ex)
    assert e.value.field == "workers"
    assert e.value.message == "identification walk 0 of data set 1: WorkerDied: signal 9"
    assert ex.results.closed


def test_a_refused_walk_is_drawn_again_in_the_caller_and_recorded(monkeypatch):
    from test_identification import _StubRobot

    dataset = _stub_walks(monkeypatch)
    ex = _Executor(
        lambda job: (
            ("refused", "IKError: out of reach")
            if job.key == (0, 1)
            else dataset.Walk(job.plan, None, None, None, None, None)
        )
    )
    again = []

    def walk_of(robot, job, frame):
        again.append((robot, job.key, frame))
        return ("refused", "PlanError: width") if len(again) == 1 else dataset.Walk(job.plan, 1, 2, 3, 4, 5)

    monkeypatch.setattr(dataset, "walk_of", walk_of)
    robot = _StubRobot()
    redraws: list = []
    (walks,) = dataset.make_datasets(robot, [(3, 4, 0.0, redraws)], "world", executor=ex)
    assert [k for _, k, _ in again] == [(0, 1), (0, 1)] and all(r is robot and f == "world" for r, _, f in again)
    ik = [r for r in redraws if r["stage"] == "whole-body IK"]
    assert ik == [
        {"walk": 1, "family": FAMILIES[1], "stage": "whole-body IK", "reason": "IKError: out of reach"},
        {"walk": 1, "family": FAMILIES[1], "stage": "whole-body IK", "reason": "PlanError: width"},
    ]
    assert walks[1].u == 1 and walks[1].family == FAMILIES[1]  # the third draw's walk, of its family


def test_identify_s_defaults_are_forty_plans_of_seed_zero(monkeypatch):
    seen = []

    class Stop(Exception):
        pass

    def make_datasets(robot, sets, progress=None, executor=None, **kw):
        seen.append([s[:3] for s in sets])
        raise Stop

    monkeypatch.setattr(run, "make_datasets", make_datasets)
    with pytest.raises(Stop):
        run.identify(SimpleNamespace(name="r", params=None))
    other = run.HELD_OUT_SEED_OFFSET
    assert seen == [[(40, 0, run.EXCITATION), (12, other, 0.0), (12, other, run.EXCITATION)]]


@pytest.mark.parametrize(
    "message, reason",
    [
        ("sample 3: knee: out of reach (residual 0.1)", "knee: out of reach"),  # after the first ": " only
        ("out of reach", "out of reach"),  # no ": " at all: the whole message
        ("at: " + "x" * 100, "x" * 80),  # cut to 80 characters
    ],
)
def test_an_ik_refusal_s_reason_is_its_message_after_the_first_colon(message, reason):
    from engine.errors import IKError
    from engine.identification.dataset import _reason

    assert _reason(IKError(message, sample=3, residual=0.1)) == f"IKError: {reason}"
