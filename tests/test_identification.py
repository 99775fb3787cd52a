"""Identification of the second block: it recovers a known quadratic system from its own data."""

import numpy as np
import pytest

from engine.engines.cart_table import CartTableEngine, PreviewOptions
from engine.identification.dataset import EDGE, Walk, random_plan
from engine.identification.fit import evaluate, fit_second_block
from engine.models.quadratic import QuadraticSystem
from engine.models.walk_frame import walk_frame
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS

pytestmark = pytest.mark.slow  # identifications and their held-out walks


def known_system(feet=False):
    # one lightly damped pair per axis at the gait frequency, as the multi-body residual has
    ts, blocks = 0.005, []
    for f, zeta in ((0.9, 0.2), (1.4, 0.3)):
        w = 2 * np.pi * f * ts
        rho = np.exp(-zeta * w)
        blocks.append(np.array([[2 * rho * np.cos(w), 1.0], [-rho * rho, 0.0]]))
    A2 = np.zeros((4, 4))
    A2[:2, :2], A2[2:, 2:] = blocks
    rng = np.random.default_rng(7)
    B2 = rng.normal(size=(4, 12)) * 1e-5
    C2 = np.zeros((2, 4))
    C2[0, 0] = C2[1, 2] = 1.0
    E2 = rng.normal(size=(4, 5)) * 1e-4 if feet else None
    return QuadraticSystem(TALOS.com_height, ts, A2, B2, C2, E2=E2)


def simulated_walks(qs, n, seed):
    rng = np.random.default_rng(seed)
    walks = []
    for _ in range(n):
        plan = random_plan(rng, TALOS)
        tl = build_timeline(plan, TALOS)
        out = CartTableEngine().solve(tl, TALOS, PreviewOptions())
        frame = walk_frame(tl, TALOS, qs.frame)
        _, corr = qs.correction(out.u, out.x1, frame)
        weight = np.ones(tl.n_samples)
        weight[:EDGE] = weight[-EDGE:] = 0
        walks.append(Walk(plan, out.u, out.x1, corr, frame, weight))
    return walks


@pytest.mark.parametrize("feet", [False, True])
def test_recovers_a_known_system_from_its_own_data(feet):
    qs = known_system(feet)
    train, val, test = simulated_walks(qs, 4, 1), simulated_walks(qs, 2, 2), simulated_walks(qs, 3, 3)
    fit = fit_second_block(train, val, TALOS.com_height, sections=(1, 2), frame=qs.frame, feet=feet, max_nfev=40)
    report = evaluate(fit.model, test)
    # the data is exactly of the model class: the held-out error is a small fraction of the signal
    assert report["ratio_rms"] < 0.05
    assert report["variance_explained"] > 0.99
    assert np.abs(np.linalg.eigvals(fit.model.A2)).max() < 1.0


def test_the_fit_reports_progress_and_stops_when_its_caller_cancels():
    from engine.errors import CancelledError

    qs = known_system()
    train, val = simulated_walks(qs, 2, 1), simulated_walks(qs, 1, 2)
    calls = []

    def progress(fraction, message):
        calls.append((fraction, message))
        if len(calls) == 3:
            raise CancelledError("cancelled")

    with pytest.raises(CancelledError):
        fit_second_block(
            train, val, TALOS.com_height, sections=(1, 2), frame=qs.frame, feet=False, max_nfev=40, progress=progress
        )
    assert len(calls) == 3 and all(0 <= f <= 1 for f, _ in calls)


def test_the_identification_walks_span_the_envelope_families():
    from engine.identification.dataset import FAMILIES

    rng = np.random.default_rng(11)
    lim, env = TALOS.limits, TALOS.envelope
    for family in FAMILIES:
        plans = [random_plan(rng, TALOS, family=family) for _ in range(5)]
        strides = [p.footsteps[-2].x - p.footsteps[1].x for p in plans]  # net advance along the start heading
        timing = [p.timing for p in plans]
        assert all(
            t.single_support >= env.min_single_support and t.double_support >= env.min_double_support for t in timing
        )
        if family == "forward_fast":
            assert min(strides) > 0 and all(t.single_support <= env.min_single_support + 0.2 + 1e-9 for t in timing)
        if family == "backward":
            assert max(strides) < 0
        if family == "sideways":
            assert all(abs(p.footsteps[-1].y - p.footsteps[1].y) > 0.05 for p in plans)
        if family == "turn_in_place":
            assert all(abs(p.footsteps[-1].yaw) >= 0.3 * lim.max_yaw for p in plans)


def test_the_shipped_fit_report_gives_each_family_its_held_out_figures():
    """Per family, the held-out walks are drawn again and the report's figures recomputed."""
    from engine.identification.dataset import FAMILIES, make_dataset
    from engine.models.store import SHIPPED_DIR, shipped_filename
    from engine.robots.registry import load_robot

    qs = QuadraticSystem.load(SHIPPED_DIR / shipped_filename("talos", 0.005))
    ds = qs.provenance["dataset"]
    by_family = qs.provenance["feet_input"]["held_out_by_family"]
    assert set(by_family) == set(FAMILIES) == set(ds["families"])
    # drawn in the envelope of today's TALOS (0.6 s / 0.1 s): the walks the model was identified on
    walks = make_dataset(load_robot("talos"), ds["held_out"], ds["held_out_seed"], 0.0, frame=qs.frame)
    for family in FAMILIES:
        mine = [w for w in walks if w.family == family]
        assert len(mine) >= 2  # walks the fit never saw, of every family
        got = evaluate(qs, mine)
        assert got["ratio_rms"] == pytest.approx(by_family[family]["ratio_rms"], rel=1e-6), family
        assert got["ratio_rms"] < 1.0, family  # the quadratic system beats the cart-table on every family
        # and its largest error is under half the cart-table's (issue 11's target, for the model itself)
        q_max = max(got["quadratic_max_x"], got["quadratic_max_y"])
        assert q_max <= 0.5 * max(got["cart_table_max_x"], got["cart_table_max_y"]), family


class _StubRobot:
    """A robot for the draws alone: make_walk is replaced, only the parameters are read."""

    params = TALOS


def test_draws_the_robot_cannot_walk_are_redrawn_and_counted(monkeypatch):
    from engine.errors import IKError
    from engine.identification import dataset

    calls = []

    def walk_body(robot, plan, tl, u, x1, frame):
        calls.append(plan)
        if len(calls) % 3 == 1:  # every third walk: the IK cannot follow it
            raise IKError("whole-body IK at sample 9: no motion within the joint limits", sample=9, residual=1e-3)
        return Walk(plan, None, None, None, None, None)

    monkeypatch.setattr(dataset, "pattern_of", lambda plan, *a: (plan, None, None, None))
    monkeypatch.setattr(dataset, "walk_body", walk_body)
    monkeypatch.setattr(dataset, "build_ik", lambda *a: None)
    redraws = []
    walks = dataset.make_dataset(_StubRobot(), 6, seed=3, redraws=redraws, workers=1)
    assert len(walks) == 6 and [w.family for w in walks] == list(dataset.FAMILIES)
    ik = [r for r in redraws if r["stage"] == "whole-body IK"]
    assert len(ik) == len(calls) - 6  # every failed walk drawn again, and only those
    assert all(r["reason"].startswith("IKError") for r in ik)
    # the walk that counted is the draw after the refused one, of the same family
    assert [r["walk"] for r in ik] == sorted(r["walk"] for r in ik)
    summary = dataset.redraw_summary(redraws)
    assert summary["count"] == len(redraws)
    assert sum(summary["by_family"].values()) == len(redraws) == sum(summary["by_reason"].values())


def test_a_family_the_robot_never_walks_names_its_key(monkeypatch):
    from engine.errors import IKError, PlanError
    from engine.identification import dataset

    def walk_body(robot, plan, tl, u, x1, frame):
        if plan.footsteps[2].x == plan.footsteps[0].x and plan.footsteps[2].yaw == plan.footsteps[0].yaw:
            raise IKError("whole-body IK at sample 1: out of reach", sample=1, residual=1.0)  # sideways: never
        return Walk(plan, None, None, None, None, None)

    monkeypatch.setattr(dataset, "pattern_of", lambda plan, *a: (plan, None, None, None))
    monkeypatch.setattr(dataset, "walk_body", walk_body)
    monkeypatch.setattr(dataset, "build_ik", lambda *a: None)
    monkeypatch.setattr(dataset, "MAX_DRAWS", 5)
    with pytest.raises(PlanError) as info:
        dataset.make_dataset(_StubRobot(), 6, seed=0, workers=1)
    assert info.value.field == "step_limits.max_lateral"
    assert "walk 3 (sideways): 5 draws" in info.value.message


def test_sideways_draws_stay_inside_max_lateral_whatever_the_width_drawn():
    """The leading foot lands width + lateral beside the other: the draw keeps that inside max_lateral."""
    from engine.identification.dataset import FAMILIES

    rng = np.random.default_rng(3)
    for i in range(120):
        redraws: list = []
        random_plan(rng, TALOS, family=FAMILIES[i % len(FAMILIES)], redraws=redraws)
        assert redraws == []  # no draw outside the step limits (plan_walk refuses those) to draw again
