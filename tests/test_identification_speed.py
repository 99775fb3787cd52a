"""The identification's fast paths: the pole search's exact Jacobian, and walks computed on several cores."""

import numpy as np
import pytest

from engine.identification import fit


def _axis_data(seed, walks=3, n=400, channels=5):
    rng = np.random.default_rng(seed)
    data = []
    for _ in range(walks):
        w = rng.normal(size=(channels, n))
        r = np.sin(np.arange(n) * 0.05) + 0.1 * rng.normal(size=n)
        sw = np.ones(n)
        sw[:2] = 0.0
        data.append((w, r, sw))
    return data


@pytest.mark.parametrize("m", [1, 2, 3])
def test_the_pole_search_jacobian_is_the_derivative_of_its_residuals(m):
    data = _axis_data(m)
    problem = fit._Projection(data)
    # poles well inside the unit circle, where central differences are accurate to ~1e-9
    theta = 0.5 * fit._theta_start(m, 0.005) + np.random.default_rng(9).normal(size=2 * m) * 0.05
    J = problem.jacobian(theta)
    h = 1e-5
    fd = np.column_stack(
        [(problem.residuals(theta + h * e) - problem.residuals(theta - h * e)) / (2 * h) for e in np.eye(theta.size)]
    )
    assert J.shape == (sum(d[1].size for d in data), 2 * m) and np.all(np.isfinite(J))
    assert np.abs(J - fd).max() <= 1e-6 * np.abs(fd).max()  # not relative to J's own size: an infinite J passed


def test_the_betas_are_the_ridge_least_squares_solution_of_their_normal_equations():
    data = _axis_data(4)
    theta = fit._theta_start(2, 0.005)
    beta = fit._solve_beta_on(theta, data)
    regs = [fit._Regressors(fit._den(theta), w) for w, _, _ in data]
    G = sum((reg.phi * sw**2) @ reg.phi.T for reg, (_, _, sw) in zip(regs, data))
    h = sum((reg.phi * sw**2) @ r for reg, (_, r, sw) in zip(regs, data))
    G = G + fit.RIDGE * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
    assert np.allclose(G @ beta, h, rtol=0, atol=1e-9 * np.abs(h).max())


def test_walks_computed_on_two_processes_are_the_serial_walks():
    from engine.identification.dataset import make_dataset
    from engine.robots.registry import load_robot

    robot = load_robot("talos")
    serial = make_dataset(robot, 2, 3, 0.02, workers=1)
    parallel = make_dataset(robot, 2, 3, 0.02, workers=2)
    for a, b in zip(serial, parallel, strict=True):
        assert a.plan == b.plan and a.family == b.family
        for name in ("u", "x1", "residual", "weight"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_several_classes_fitted_in_one_pool_are_each_class_fitted_alone():
    """fit_second_blocks (every class's pole searches in one pool, costliest first) = one fit_second_block per class."""
    from test_identification import known_system, simulated_walks

    from engine.robots.params import TALOS

    qs = known_system(feet=True)
    train, val = simulated_walks(qs, 3, 1), simulated_walks(qs, 2, 2)
    classes = ((qs.frame, True), (qs.frame, False))
    together = fit.fit_second_blocks(train, val, TALOS.com_height, classes, sections=(1, 2), max_nfev=6, workers=2)
    for (frame, feet), got in zip(classes, together, strict=True):
        alone = fit.fit_second_block(
            train, val, TALOS.com_height, sections=(1, 2), frame=frame, feet=feet, max_nfev=6, workers=1
        )
        assert (got.sections, got.feet, got.validation_rms) == (alone.sections, alone.feet, alone.validation_rms)
        for name in ("A2", "B2", "C2"):
            assert np.array_equal(getattr(got.model, name), getattr(alone.model, name)), name
        assert (got.model.E2 is None) == (not feet)


def test_data_sets_computed_in_one_pool_are_the_sets_of_their_own_calls(monkeypatch):
    """make_datasets (all walks in one pool, the longest first) = one make_dataset per set, redraws included."""
    from test_identification import _StubRobot

    from engine.errors import IKError
    from engine.identification import dataset

    def walk_body(robot, plan, tl, u, x1, frame):
        if len(plan.footsteps) % 3 == 0:  # a third of the draws (by their step count): refused, drawn again
            raise IKError("whole-body IK at sample 9: no motion within the joint limits", sample=9, residual=1e-3)
        return dataset.Walk(plan, None, None, None, None, None)

    monkeypatch.setattr(dataset, "pattern_of", lambda plan, *a: (plan, None, None, None))
    monkeypatch.setattr(dataset, "walk_body", walk_body)
    monkeypatch.setattr(dataset, "build_ik", lambda *a: None)
    sets = [(7, 3, 0.0), (6, 5, 0.02), (6, 5, 0.0)]
    alone = []
    for n, seed, exc in sets:
        refused: list = []
        alone.append((dataset.make_dataset(_StubRobot(), n, seed, exc, redraws=refused, workers=1), refused))
    lists: list[list] = [[] for _ in sets]
    together = dataset.make_datasets(_StubRobot(), [(*s, r) for s, r in zip(sets, lists)], workers=2)
    assert sum(len(r) for r in lists) > 0  # some draws were refused and drawn again
    for (walks, refused), got, got_refused in zip(alone, together, lists, strict=True):
        assert [(w.plan, w.family) for w in got] == [(w.plan, w.family) for w in walks]
        assert got_refused == refused


def _old_walks(robot, n, seed, excitation):
    """The walks as the identification made them before its walks ran on the batch executor: every draw and the
    cart-table pattern here, in walk order (that code, verbatim), the whole body after."""
    from scipy.signal import butter, filtfilt

    from engine.engines.cart_table import PreviewOptions, cart_table_gains, track_from_rest
    from engine.identification import dataset
    from engine.planning.timeline import build_timeline

    plans, noise_rng = np.random.default_rng([seed, 0]), np.random.default_rng([seed, 1])
    out = []
    for i in range(n):
        plan = dataset.random_plan(plans, robot.params, family=dataset.FAMILIES[i % len(dataset.FAMILIES)])
        params, ts = robot.params, plan.sampling_period
        tl = build_timeline(plan, params)
        ref = tl.zmp_reference
        options = PreviewOptions()
        if excitation > 0:
            options = PreviewOptions(r=float(10 ** noise_rng.uniform(-7, -5)))
            b, a = butter(2, dataset.EXCITATION_HZ * 2 * ts)
            noise = filtfilt(b, a, noise_rng.normal(size=ref.shape), axis=0)
            ref = ref + noise * (excitation / noise.std())
        c0 = tl.zmp_reference[0]
        u, x1, _ = track_from_rest(cart_table_gains(params, ts, options)[1], ref[1:] - c0, c0)
        out.append(dataset.walk_body(robot, plan, tl, u, x1))
    return out


def _same_walks(got, want):
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        assert a.plan == b.plan
        for name in ("u", "x1", "residual", "weight"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name


@pytest.mark.parametrize("excitation", [0.0, 0.02])
def test_walks_on_the_batch_executor_are_the_walks_drawn_and_made_in_the_caller(excitation):
    """The data walks run on the local pool (two processes; tasks carry plans and their excitation's draws) and
    are, array for array, the walks the identification made before (draws and pattern in the caller)."""
    from engine.batch.executor import LocalExecutor
    from engine.identification.dataset import make_dataset
    from engine.robots.registry import load_robot

    robot = load_robot("talos")
    redraws: list = []
    got = make_dataset(robot, 3, 5, excitation, redraws=redraws, executor=LocalExecutor(2))
    assert redraws == []  # no draw refused: the old path (which had no redraw here) is comparable
    _same_walks(got, _old_walks(robot, 3, 5, excitation))


def test_a_walk_whose_worker_dies_ends_the_identification_naming_it(monkeypatch):
    """A data walk that kills its worker (each time) is not taken for a draw the robot cannot walk: an EngineError."""
    import os

    from test_identification import _StubRobot

    from engine.batch.executor import LocalExecutor
    from engine.errors import EngineError
    from engine.identification import dataset

    parent = os.getpid()

    def walk_of(robot, job, frame=None):
        if job.key == (0, 2) and os.getpid() != parent:
            os._exit(9)  # as the OOM killer would end the worker
        return dataset.Walk(job.plan, None, None, None, None, None)

    monkeypatch.setattr(dataset, "walk_of", walk_of)  # the forked workers inherit it
    monkeypatch.setattr(dataset, "build_ik", lambda *a: None)
    with pytest.raises(EngineError, match="walk 2 of data set 0: WorkerDied") as info:
        dataset.make_dataset(_StubRobot(), 6, 0, executor=LocalExecutor(2))
    assert info.value.field == "workers"
    assert len(dataset.make_dataset(_StubRobot(), 6, 0, executor=LocalExecutor(1))) == 6  # in this process: no death


@pytest.mark.slow
def test_walks_on_ray_are_the_walks_of_the_local_pool():
    """A real local Ray instance (2 CPUs, loopback): its actors load the robot by name and make the same walks."""
    from engine.batch.executor import LocalExecutor
    from engine.batch.ray_executor import RayExecutor
    from engine.identification.dataset import make_dataset
    from engine.robots.registry import load_robot

    robot = load_robot("talos")
    ray_ex = RayExecutor("local", num_cpus=2)
    try:
        on_ray = make_dataset(robot, 3, 5, 0.02, executor=ray_ex)
    finally:
        ray_ex.close()
    _same_walks(on_ray, make_dataset(robot, 3, 5, 0.02, executor=LocalExecutor(2)))


def test_identify_and_the_service_worker_hand_the_data_walks_to_their_executor(monkeypatch, tmp_path):
    """identify(executor=...) runs its data walks there; the service's worker makes the executor of its Ray address."""
    import engine.batch.command as command
    from app import worker
    from engine.identification import run
    from engine.robots.registry import load_robot

    seen = []

    class Stop(Exception):
        pass

    def make_datasets(robot, sets, progress=None, executor=None, **kw):
        seen.append(executor)
        raise Stop  # what follows the data walks is not the point here

    monkeypatch.setattr(run, "make_datasets", make_datasets)
    given = object()
    with pytest.raises(Stop):
        run.identify(load_robot("talos"), 6, executor=given)
    assert seen == [given]

    class Recorded:
        closed = False

        def close(self):
            self.closed = True

    made = []
    monkeypatch.setattr(command, "make_executor", lambda ray, workers: made.append((ray, workers)) or Recorded())
    worker.identify_robot("talos", worker.Paths(model_dir=str(tmp_path)), 6, 0, None, "ray://head:10001")
    assert made == [("ray://head:10001", None)]
    assert isinstance(seen[-1], Recorded) and seen[-1].closed  # closed after the identification, even a failed one
    worker.identify_robot("talos", worker.Paths(model_dir=str(tmp_path)), 6, 0, None, None)
    assert seen[-1] is None and len(made) == 1  # no address: the worker's own processes (the default executor)


def test_a_serial_fit_reports_its_progress_up_to_one_and_stops_each_search_at_max_nfev():
    """On one worker every pole search reports from its own evaluations (the task's start
    fraction, at most max_nfev of them: the evaluation budget is the search's), and each finished
    search its share, the last one 1."""
    from test_identification import known_system, simulated_walks

    from engine.robots.params import TALOS

    qs = known_system()
    train, val = simulated_walks(qs, 2, 1), simulated_walks(qs, 1, 2)
    seen: list[tuple[float, str]] = []
    fit.fit_second_blocks(
        train,
        val,
        TALOS.com_height,
        ((qs.frame, False),),
        sections=(1, 2),
        max_nfev=3,
        workers=1,
        progress=lambda f, msg: seen.append((f, msg)),
    )
    assert seen[-1][0] == 1.0
    assert all(0.0 <= f <= 1.0 for f, _ in seen)
    assert len({m for _, m in seen}) == 2 * 2  # two axes, two numbers of sections
    for msg in {m for _, m in seen}:
        evaluations = sum(m == msg for _, m in seen) - 1  # less the search's own "finished" report
        assert 1 <= evaluations <= 3, (msg, evaluations)


def test_identify_reports_its_data_walks_as_the_first_half_of_its_progress(monkeypatch):
    from engine.identification import run
    from engine.robots.registry import load_robot

    class Stop(Exception):
        pass

    def make_datasets(robot, sets, progress=None, executor=None, **kw):
        progress(0.5, "walk 3/6")
        progress(1.0, "walk 6/6")
        raise Stop  # the fit is not the point here

    monkeypatch.setattr(run, "make_datasets", make_datasets)
    seen = []
    with pytest.raises(Stop):
        run.identify(load_robot("talos"), 6, progress=lambda f, m: seen.append((f, m)))
    assert seen[-2:] == [(0.25, "data: walk 3/6"), (0.5, "data: walk 6/6")]


def test_a_walk_no_draw_of_which_can_be_walked_names_its_family_s_key_and_every_reason(monkeypatch):
    from test_identification import _StubRobot

    from engine.errors import IKError, PlanError
    from engine.identification import dataset

    def walk_body(robot, plan, tl, u, x1, frame):
        # two kinds of refusal, by the draw's step count: each reason is listed once, sorted
        if len(plan.footsteps) % 2:
            raise IKError("no motion within the joint limits", sample=9, residual=1e-3)
        raise PlanError("a swing too fast", field="footsteps")

    monkeypatch.setattr(dataset, "pattern_of", lambda plan, *a: (plan, None, None, None))
    monkeypatch.setattr(dataset, "walk_body", walk_body)
    monkeypatch.setattr(dataset, "build_ik", lambda *a: None)
    with pytest.raises(PlanError) as e:
        dataset.make_datasets(_StubRobot(), [(1, 3, 0.0, [])], workers=1)
    family = e.value.message.split("(")[1].split(")")[0]
    assert e.value.field == dataset.FAMILY_KEYS[family]
    assert "cannot be walked (IKError: no motion within the joint limits; PlanError: footsteps);" in e.value.message
