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
        fit_second_block(train, val, TALOS.com_height, sections=(1, 2), frame=qs.frame, feet=False, max_nfev=40, progress=progress)
    assert len(calls) == 3 and all(0 <= f <= 1 for f, _ in calls)
