"""engine.identification.fit judged by its contracts on hand-made walks (issue 18: 915 mutants, read
before through slow identifications and one Jacobian test): the start poles, the walk's regressors in
its frame, the built system's output as the sum of its sections' filters, the choice of the number of
sections (a larger model must earn 2 % on validation), what each pole search is given, and the
held-out figures by their definitions. The pole search itself is stood in for where the choice is
the point; no identification walk is computed."""

from __future__ import annotations

import cmath
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import lfilter

from engine.identification import fit
from engine.identification.dataset import Walk
from engine.models.quadratic import kron_input

TS = 0.005  # [s]
N_FEET = 11


class _Frame:
    """A walk frame whose local axes are the world's scaled (so that the frame is seen to be used)."""

    def __init__(self, n, rng):
        self.feet_input = rng.normal(size=(n, N_FEET))

    def to_local_vector(self, v):
        return 2.0 * v

    def to_local_state(self, x):
        return 3.0 * x

    def to_world_vector(self, v):
        return 0.5 * v


def _walks(count, n, seed, frame=False, zero_channel=False):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        weight = np.ones(n)
        weight[: 3 + i] = 0.0  # the edges do not count
        x1 = rng.normal(size=(n, 6))
        if zero_channel:
            x1[:, 5] = 0.0  # a channel the walks never excite: its scale is 1
        out.append(
            Walk(
                plan=SimpleNamespace(sampling_period=TS),
                u=rng.normal(size=(n, 2)),
                x1=x1,
                residual=0.01 * rng.normal(size=(n, 2)),
                frame=_Frame(n, rng) if frame else None,
                weight=weight,
            )
        )
    return out


def test_the_start_poles_are_lightly_damped_pairs_at_the_start_frequencies():
    for m in range(1, len(fit.START_HZ) + 1):
        theta = fit._theta_start(m, TS)
        dens = fit._den(theta)
        assert theta.shape == (2 * m,) and len(dens) == m
        for f, den in zip(fit.START_HZ, dens):
            w = 2 * math.pi * f * TS
            rho = math.exp(-fit.START_DAMPING * w)
            z = cmath.rect(rho, w * math.sqrt(1 - fit.START_DAMPING**2))
            assert den[0] == 1.0
            assert np.allclose(den, [1.0, -2 * z.real, abs(z) ** 2], rtol=1e-12, atol=1e-15)


def test_the_denominator_is_the_reflection_coefficients_own():
    theta = np.array([0.3, -0.8, -1.5, 0.2])
    for (k1, k2), den in zip(np.tanh(theta.reshape(-1, 2)), fit._den(theta)):
        assert den.tolist() == pytest.approx([1.0, k1 * (1 + k2), k2], rel=1e-15)


def test_a_walk_s_regressors_are_u_kron_x1_in_its_frame_then_its_feet_input():
    (walk,) = _walks(1, 30, 1, frame=True)
    w, r = fit.local_io(walk)
    assert np.array_equal(w, kron_input(2.0 * walk.u, 3.0 * walk.x1)) and np.array_equal(r, 2.0 * walk.residual)
    w, r = fit.local_io(walk, True, True)
    assert w.shape == (30, 12 + N_FEET) and np.array_equal(w[:, 12:], walk.frame.feet_input)
    assert np.array_equal(w[:, :12], kron_input(2.0 * walk.u, 3.0 * walk.x1))
    w, r = fit.local_io(walk, False)
    assert np.array_equal(w, kron_input(walk.u, walk.x1)) and np.array_equal(r, walk.residual)
    with pytest.raises(ValueError) as e:
        fit.local_io(walk, False, True)
    assert str(e.value) == "the feet input is defined in a walk frame"
    walk.frame.feet_input = None
    with pytest.raises(ValueError) as e:
        fit.local_io(walk, True, True)
    assert str(e.value) == "the walk's frame carries no feet input (engine.models.walk_frame.walk_frame computes it)"


def _sections_output(axes, scale, w):
    """r(axis) = sum_i sum_ch (beta0 + beta1 z^-1) / den_i(z) w_ch / scale_ch (the module docstring)."""
    out = np.zeros((w.shape[0], 2))
    for axis, ax in enumerate(axes):
        m = ax.theta.size // 2
        beta = ax.beta.reshape(m, 2, scale.size)
        for i, den in enumerate(fit._den(ax.theta)):
            for ch in range(scale.size):
                out[:, axis] += lfilter([beta[i, 0, ch], beta[i, 1, ch]], den, w[:, ch] / scale[ch])
    return out


@pytest.mark.parametrize("feet", [False, True])
def test_the_built_system_s_output_is_the_sum_of_its_sections_filters(feet):
    rng = np.random.default_rng(2)
    nw = 12 + (N_FEET if feet else 0)
    axes = [
        fit._Axis(0.4 * fit._theta_start(2, TS), rng.normal(size=2 * 2 * nw)),
        fit._Axis(0.3 * fit._theta_start(3, TS), rng.normal(size=3 * 2 * nw)),
    ]
    scale = rng.uniform(0.5, 2.0, size=nw)
    prov = {"robot": "x"}
    frame = "stance_foot" if feet else None
    model = fit._build(axes, scale, 0.8, TS, frame, prov)
    assert model.com_height == 0.8 and model.sampling_period == TS and model.frame == frame
    assert model.provenance == prov and model.n2 == 10
    assert (model.E2 is not None) == feet
    # observer canonical form: each section's block [[-a1, 1], [-a2, 0]], its output the first state
    for i, den in enumerate(fit._den(axes[0].theta) + fit._den(axes[1].theta)):
        assert np.array_equal(model.A2[2 * i : 2 * i + 2, 2 * i : 2 * i + 2], [[-den[1], 1.0], [-den[2], 0.0]])
        assert model.C2[:, 2 * i].tolist() == ([1.0, 0.0] if i < 2 else [0.0, 1.0])
        assert not model.C2[:, 2 * i + 1].any()
    off = model.A2.copy()
    for i in range(5):
        off[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = 0.0
    assert not off.any()
    n = 60
    u, x1 = rng.normal(size=(n, 2)), rng.normal(size=(n, 6))
    w = kron_input(u, x1)
    if feet:
        frame_obj = SimpleNamespace(
            feet_input=rng.normal(size=(n, N_FEET)),
            to_local_vector=lambda v: v,
            to_local_state=lambda x: x,
            to_world_vector=lambda v: v,
        )
        w = np.hstack([w, frame_obj.feet_input])
        _, corr = model.correction(u, x1, frame_obj)
    else:
        _, corr = model.correction(u, x1)
    assert np.allclose(corr, _sections_output(axes, scale, w), rtol=1e-9, atol=1e-12)


# ----------------------------------------------------------------------------------------
# fit_second_blocks: the choice of sections, what every search is given


def _stub_searches(monkeypatch, table, nw):
    """forked_map replaced: each task's (rms, axis) from ``table`` {(c, axis, m): rms}; the calls recorded."""
    seen = {}

    def forked_map(fn, tasks, workers):
        seen["tasks"], seen["workers"] = list(tasks), workers
        rng = np.random.default_rng(0)
        return [(table[t], fit._Axis(0.5 * fit._theta_start(t[2], TS), rng.normal(size=2 * t[2] * nw))) for t in tasks]

    monkeypatch.setattr(fit, "forked_map", forked_map)
    return seen


def test_a_larger_number_of_sections_must_earn_two_percent_on_validation(monkeypatch):
    train, val = _walks(3, 40, 3), _walks(2, 40, 4)
    table = {
        (0, 0, 2): 1.0,
        (0, 0, 3): 0.985,  # not 2 % better: 2 kept
        (0, 0, 4): 0.97,  # 3 % better than 2's
        (0, 1, 2): 1.0,
        (0, 1, 3): 0.5,
        (0, 1, 4): 0.495,  # 1 % better than 3's
    }
    seen = _stub_searches(monkeypatch, table, 12)
    calls = []
    (got,) = fit.fit_second_blocks(
        train, val, 0.8, ((None, False),), (2, 3, 4), provenance={"a": 1}, progress=lambda f, m: calls.append((f, m))
    )
    assert got.sections == (4, 3) and got.frame is None and got.feet is False
    assert got.validation_rms == {"x2": 1.0, "x3": 0.985, "x4": 0.97, "y2": 1.0, "y3": 0.5, "y4": 0.495}
    assert got.model.n2 == 2 * (4 + 3) and got.model.provenance == {"a": 1} and got.model.frame is None
    assert got.model.com_height == 0.8 and got.model.sampling_period == TS
    # the costliest searches first (channels x sections), one progress call after each
    assert seen["tasks"] == [(0, 0, 4), (0, 1, 4), (0, 0, 3), (0, 1, 3), (0, 0, 2), (0, 1, 2)]
    assert calls == [((i + 1) / 6, f"world, axis {'xy'[a]}, {m} sections") for i, (_, a, m) in enumerate(seen["tasks"])]
    assert seen["workers"] == fit.default_workers()
    # the order given is the order of the 2 % rule: from the largest down, a smaller one must be 2 % better
    (down,) = fit.fit_second_blocks(train, val, 0.8, ((None, False),), (4, 3, 2), workers=3)
    assert down.sections == (4, 4) and seen["workers"] == 3
    table[(0, 1, 3)] = 0.48  # 3 % better than 4's 0.495
    (down,) = fit.fit_second_blocks(train, val, 0.8, ((None, False),), (4, 3, 2), workers=1)
    assert down.sections == (4, 3)


def test_every_class_gets_its_own_choice_and_channels(monkeypatch):
    train, val = _walks(2, 40, 5, frame=True), _walks(1, 40, 6, frame=True)
    table = {(c, a, m): 1.0 - 0.1 * m * (c == 1) for c in range(2) for a in range(2) for m in (1, 2)}
    seen = _stub_searches(monkeypatch, table, 12)
    calls = []

    def forked_map(fn, tasks, workers):  # the feet class's searches have 23 channels
        seen["tasks"] = list(tasks)
        rng = np.random.default_rng(0)
        nw = {0: 12 + N_FEET, 1: 12}
        return [
            (table[t], fit._Axis(0.5 * fit._theta_start(t[2], TS), rng.normal(size=2 * t[2] * nw[t[0]]))) for t in tasks
        ]

    monkeypatch.setattr(fit, "forked_map", forked_map)
    classes = (("stance_foot", True), ("stance_foot", False))
    fits = fit.fit_second_blocks(train, val, 0.8, classes, (1, 2), progress=lambda f, m: calls.append(m))
    assert [f.sections for f in fits] == [(1, 1), (2, 2)]
    assert [(f.frame, f.feet) for f in fits] == list(classes)
    assert fits[0].model.E2 is not None and fits[1].model.E2 is None
    assert seen["tasks"][:2] == [(0, 0, 2), (0, 1, 2)]  # 23 channels x 2 sections first
    assert calls[0] == "stance_foot + feet, axis x, 2 sections" and "stance_foot, axis x, 2 sections" in calls


def test_no_candidate_number_of_sections_is_refused(monkeypatch):
    _stub_searches(monkeypatch, {}, 12)
    with pytest.raises(ValueError) as e:
        fit.fit_second_blocks(_walks(1, 30, 7), _walks(1, 30, 8), 0.8, ((None, False),), ())
    assert str(e.value) == "no candidate number of sections to choose from (sections is empty)"
    with pytest.raises(ValueError) as e:
        fit._gram([], [], [])
    assert str(e.value) == "no walk to fit on"


def test_each_search_fits_the_picked_pole_walks_and_is_scored_on_the_validation_walks(monkeypatch):
    train, val = _walks(5, 50, 9, zero_channel=True), _walks(2, 50, 10)
    searched = []
    ticks = []

    def fit_axis(data, m, ts, max_nfev, tick=None):
        searched.append((data, m, ts, max_nfev))
        tick()
        return 0.5 * fit._theta_start(m, ts) + 0.01 * len(searched)

    monkeypatch.setattr(fit, "_fit_axis", fit_axis)
    (got,) = fit.fit_second_blocks(
        train,
        val,
        0.8,
        ((None, False),),
        (1, 2),
        max_nfev=7,
        pole_walks=2,
        workers=1,
        progress=lambda f, msg: ticks.append((f, msg)),
    )
    w_all = np.vstack([fit.local_io(w, False)[0] for w in train])
    scale = np.sqrt(np.mean(w_all**2, axis=0))
    assert scale[5] == 0.0 and scale[11] == 0.0  # x1's sixth channel is never excited: scaled by 1
    scale[scale == 0] = 1.0
    assert len(searched) == 4
    tasks = [(0, 0, 2), (0, 1, 2), (0, 0, 1), (0, 1, 1)]
    for (data, m, ts, nfev), (_, axis, m_task) in zip(searched, tasks):
        assert (m, ts, nfev) == (m_task, TS, 7)
        assert len(data) == 2  # the first and the last training walk (evenly picked)
        for (wt, r, sw), walk in zip(data, (train[0], train[4])):
            assert np.allclose(wt, (fit.local_io(walk, False)[0] / scale).T, rtol=1e-12)
            assert np.array_equal(r, walk.residual[:, axis]) and np.array_equal(sw, np.sqrt(walk.weight))
    # serial: every evaluation's progress names the search and where it is among them; then its end
    names = [f"world, axis {'xy'[a]}, {m} sections" for _, a, m in tasks]
    assert ticks == [x for i, name in enumerate(names) for x in ((i / 4, name), ((i + 1) / 4, name))]
    # each candidate's betas on ALL training walks, its score the RMS over the validation samples that count
    for i, (_, axis, m) in enumerate(tasks):
        theta = 0.5 * fit._theta_start(m, TS) + 0.01 * (i + 1)
        data = [((fit.local_io(w, False)[0] / scale).T, w.residual[:, axis], np.sqrt(w.weight)) for w in train]
        beta = fit._solve_beta_on(theta, data)
        err = []
        for w in val:
            wt = (fit.local_io(w, False)[0] / scale).T
            err.append((beta @ fit._Regressors(fit._den(theta), wt).phi - w.residual[:, axis])[w.weight > 0])
        want = math.sqrt(np.mean(np.concatenate(err) ** 2))
        assert got.validation_rms[f"{'xy'[axis]}{m}"] == pytest.approx(want, rel=1e-9)


def test_the_pole_search_starts_at_the_start_poles_and_keeps_them_inside_the_unit_circle(monkeypatch):
    seen = {}

    def least_squares(fun, x0, jac, method, x_scale, max_nfev):
        seen.update(x0=x0, method=method, x_scale=x_scale, max_nfev=max_nfev)
        seen["jac"] = jac(x0)
        assert np.array_equal(fun(x0), seen["problem"].residuals(x0))
        return SimpleNamespace(x=np.array([9.0, -9.0, 0.3, 7.5]))

    data = [(np.random.default_rng(1).normal(size=(3, 40)), np.ones(40), np.ones(40))]
    ticks = []
    seen["problem"] = fit._Projection(data)
    monkeypatch.setattr(fit, "least_squares", least_squares)
    theta = fit._fit_axis(data, 2, TS, 11, lambda: ticks.append(1))
    assert ticks == [1]  # the search's own problem evaluated once at the start, with the tick given
    assert theta.tolist() == [7.0, -7.0, 0.3, 7.0]
    assert np.array_equal(seen["x0"], fit._theta_start(2, TS))
    assert (seen["method"], seen["x_scale"], seen["max_nfev"]) == ("trf", 1.0, 11)
    assert np.allclose(seen["jac"], seen["problem"].jacobian(seen["x0"]))


def test_the_projection_evaluates_once_per_new_pole_and_ticks_each_time():
    data = [(np.random.default_rng(2).normal(size=(3, 40)), np.ones(40), np.ones(40))]
    ticks = []
    problem = fit._Projection(data, tick=lambda: ticks.append(1))
    theta = fit._theta_start(1, TS)
    problem.residuals(theta)
    problem.jacobian(theta)
    problem.residuals(theta.copy())
    assert len(ticks) == 1
    problem.jacobian(theta + 0.1)
    assert len(ticks) == 2


# ----------------------------------------------------------------------------------------
# evaluate: the held-out figures


def test_the_held_out_figures_are_the_residual_s_before_and_after_the_correction():
    walks = _walks(3, 30, 11, frame=True)
    rng = np.random.default_rng(12)
    corrections = {id(w): rng.normal(scale=0.005, size=(30, 2)) for w in walks}
    frames = []

    def correction(u, x1, frame):
        frames.append(frame)
        (w,) = [w for w in walks if w.u is u]
        assert w.x1 is x1
        return None, corrections[id(w)]

    for model_frame in ("stance_foot", None):
        frames.clear()
        model = SimpleNamespace(frame=model_frame, correction=correction)
        got = fit.evaluate(model, walks)
        assert frames == ([w.frame for w in walks] if model_frame else [None] * 3)
        r = np.vstack([w.residual[w.weight > 0] for w in walks])
        e = np.vstack([(w.residual - corrections[id(w)])[w.weight > 0] for w in walks])
        want = {}
        for name, v in (("cart_table", r), ("quadratic", e)):
            for i, ax in enumerate("xy"):
                want[f"{name}_rms_{ax}"] = math.sqrt(np.mean(v[:, i] ** 2))
                want[f"{name}_max_{ax}"] = np.abs(v[:, i]).max()
            want[f"{name}_rms"] = math.sqrt(np.mean(np.sum(v**2, axis=1)))
        want["ratio_rms"] = want["quadratic_rms"] / want["cart_table_rms"]
        want["variance_explained"] = 1.0 - np.sum((e - e.mean(0)) ** 2) / np.sum((r - r.mean(0)) ** 2)
        want["samples"] = r.shape[0]
        assert got.keys() == want.keys()
        for key, value in want.items():
            assert got[key] == pytest.approx(value, rel=1e-12), key
        assert got["samples"] == 3 * 30 - (3 + 4 + 5) and type(got["samples"]) is int


# ----------------------------------------------------------------------------------------
# the pole search's exact Jacobian against central differences, where each of its terms weighs


@pytest.mark.parametrize("ridge", [fit.RIDGE, 0.05])
def test_the_jacobian_is_the_derivative_of_the_residuals_with_any_weights_and_ridge(monkeypatch, ridge):
    """Walks of different lengths, sample weights other than 0 and 1, and a ridge large enough that
    its dependence on the poles (dlam) is seen: every term of the Golub-Pereyra derivative counts."""
    monkeypatch.setattr(fit, "RIDGE", ridge)
    rng = np.random.default_rng(21)
    data = []
    for n in (90, 70):
        w = rng.normal(size=(4, n))
        r = np.sin(np.arange(n) * 0.07) + 0.2 * rng.normal(size=n)
        sw = rng.uniform(0.2, 1.5, size=n)
        sw[:3] = 0.0
        data.append((w, r, sw))
    problem = fit._Projection(data)
    theta = np.array([0.4, -0.3, -0.6, 0.5, 0.2, 0.7])  # three sections: every section's rows offset
    J = problem.jacobian(theta)
    h = 1e-6
    fd = np.column_stack(
        [(problem.residuals(theta + h * e) - problem.residuals(theta - h * e)) / (2 * h) for e in np.eye(theta.size)]
    )
    assert J.shape == (160, 6) and np.all(np.isfinite(J))
    assert np.abs(J - fd).max() <= 1e-6 * np.abs(fd).max()  # relative to the differences' (J's may be off)


def test_one_class_s_fit_is_the_several_classes_fit_of_that_class_alone(monkeypatch):
    seen = {}

    def fit_second_blocks(*args):
        seen["args"] = args
        return ["the fit", "another"]

    monkeypatch.setattr(fit, "fit_second_blocks", fit_second_blocks)
    got = fit.fit_second_block("train", "val", 0.8, (1, 2), None, False, 9, 3, {"p": 1}, "progress", 2)
    assert got == "the fit"
    assert seen["args"] == ("train", "val", 0.8, ((None, False),), (1, 2), 9, 3, {"p": 1}, "progress", 2)
    fit.fit_second_block("train", "val", 0.8)
    assert seen["args"] == ("train", "val", 0.8, (("stance_foot", True),), (2, 3, 4), fit.MAX_NFEV, 8, None, None, None)


def test_the_regressors_are_each_section_s_state_and_its_delay_and_the_derivative_s_filter():
    rng = np.random.default_rng(4)
    wT = rng.normal(size=(3, 25))
    dens = fit._den(np.array([0.3, -0.4, 0.8, 0.1, -0.5, 0.6]))
    reg = fit._Regressors(dens, wT, second=True)
    assert reg.phi.shape == (2 * 3 * 3, 25) and len(reg.y2) == 3
    for i, den in enumerate(dens):
        y = lfilter([1.0], den, wT, axis=-1)
        assert np.allclose(reg.phi[6 * i : 6 * i + 3], y, rtol=1e-12, atol=1e-14)
        assert np.array_equal(reg.phi[6 * i + 3 : 6 * i + 6, 0], np.zeros(3))  # z^-1 y from a zero state
        assert np.allclose(reg.phi[6 * i + 3 : 6 * i + 6, 1:], y[:, :-1], rtol=1e-12, atol=1e-14)
        assert np.allclose(reg.y2[i], lfilter([1.0], den, y, axis=-1), rtol=1e-12, atol=1e-14)
    assert fit._Regressors(dens, wT).y2 == []
