"""The quadratic system (eq. 9-10): state space, Volterra form, data file."""

import math

import numpy as np
import pytest

from engine.errors import ModelError
from engine.models.quadratic import QuadraticSystem
from engine.models.walk_frame import WalkFrame


def random_system(n2=4, seed=0, rho=0.95):
    rng = np.random.default_rng(seed)
    A2 = rng.normal(size=(n2, n2))
    A2 *= rho / np.abs(np.linalg.eigvals(A2)).max()
    return QuadraticSystem(
        0.85, 0.005, A2, rng.normal(size=(n2, 12)), rng.normal(size=(2, n2)), provenance={"robot": "test"}
    )


def test_state_space_equals_volterra_kernels():
    qs = random_system()
    u = np.random.default_rng(1).normal(size=(25, 2)) * 50.0
    _, _, p = qs.simulate(u, np.zeros(6))
    assert np.abs(p - qs.volterra_output(u)).max() < 1e-10 * max(1.0, np.abs(p).max())


def test_save_and_load_round_trip(tmp_path):
    qs = random_system()
    qs.save(tmp_path / "m.json")
    back = QuadraticSystem.load(tmp_path / "m.json")
    assert np.array_equal(back.A2, qs.A2) and np.array_equal(back.B2, qs.B2) and np.array_equal(back.C2, qs.C2)
    assert back.provenance == qs.provenance


def test_malformed_models_are_refused(tmp_path):
    qs = random_system()
    with pytest.raises(ModelError, match="stable"):
        QuadraticSystem(0.85, 0.005, 1.01 * np.eye(4), qs.B2, qs.C2)
    with pytest.raises(ModelError, match="B2"):
        QuadraticSystem(0.85, 0.005, qs.A2, qs.B2[:, :6], qs.C2)
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(ModelError):
        QuadraticSystem.load(tmp_path / "bad.json")


def test_walk_frame_correction_is_invariant_to_moving_and_turning():
    qs = random_system(seed=3)
    rng = np.random.default_rng(4)
    n = 300
    u = rng.normal(size=(n, 2))
    x1 = np.cumsum(rng.normal(size=(n, 6)) * 0.01, axis=0)
    frame = WalkFrame(np.column_stack([x1[:, 0], x1[:, 3]]) + 0.01, np.linspace(0.0, 0.6, n))
    _, corr = qs.correction(u, x1, frame)
    dx, dy, th = 2.0, -3.0, 1.1
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    x1m = x1.copy()
    for d in range(3):
        v = x1[:, [d, 3 + d]] @ R.T
        x1m[:, d], x1m[:, 3 + d] = v[:, 0], v[:, 1]
    x1m[:, 0] += dx
    x1m[:, 3] += dy
    frame_m = WalkFrame(frame.origin @ R.T + [dx, dy], frame.heading + th)
    _, corr_m = qs.correction(u @ R.T, x1m, frame_m)
    assert np.abs(corr @ R.T - corr_m).max() < 1e-10 * np.abs(corr).max()


def test_the_shipped_model_loads_and_its_provenance_matches_its_file():
    """The TALOS model in the package was written by tools/ship_models.py (one identification) with its fit report."""
    import json

    from engine.models.store import SHIPPED_DIR, ModelStore, shipped_filename
    from engine.robots.params import TALOS

    path = SHIPPED_DIR / shipped_filename("talos", 0.005)
    qs = QuadraticSystem.load(path)
    prov = qs.provenance
    assert prov["robot"] == "talos" and prov["sampling_period"] == qs.sampling_period == 0.005
    assert abs(prov["com_height"] - qs.com_height) < 1e-12 and abs(qs.com_height - TALOS.com_height) < 1e-3
    report = json.loads(path.with_name(path.name.replace("_quadratic.json", "_fit_report.json")).read_text())
    assert report == prov
    shipped = prov["feet_input"]  # the class a shipped file without a class in its name holds
    assert prov["shipped_by"]["command"].startswith("nice ./dev run python tools/ship_models.py --robot talos")
    assert shipped["n2"] == qs.n2 and shipped["frame"] == qs.frame and shipped["feet_input"] == (qs.E2 is not None)
    active = ModelStore(None).active("talos", 0.005, TALOS.com_height)
    assert active.info.version == "shipped:ts5000" and active.model.to_dict() == qs.to_dict()
    assert active.info.fit["held_out_ratio_rms"] == shipped["held_out"]["ratio_rms"]


@pytest.mark.slow
def test_the_shipped_model_does_on_its_held_out_walks_what_its_report_says():
    """The held-out walks are drawn again from the report's seed and the figures recomputed."""
    from engine.identification.dataset import make_dataset
    from engine.identification.fit import evaluate
    from engine.models.store import SHIPPED_DIR, shipped_filename
    from engine.robots.registry import load_robot

    qs = QuadraticSystem.load(SHIPPED_DIR / shipped_filename("talos", 0.005))
    ds = qs.provenance["dataset"]
    # drawn in the envelope of today's TALOS: the walks the model was identified on
    walks = make_dataset(load_robot("talos"), ds["held_out"], ds["held_out_seed"], 0.0, frame=qs.frame)
    got = evaluate(qs, walks)
    want = qs.provenance["feet_input"]["held_out"]
    for key in ("cart_table_rms", "quadratic_rms", "ratio_rms"):
        assert got[key] == pytest.approx(want[key], rel=1e-6), key
    assert got["ratio_rms"] <= 0.5  # the target


def test_the_identified_model_corrects_a_moved_and_turned_plan_the_same_way():
    """The shipped model in its stance-foot frame, on a cart-table walk and the same walk moved and turned."""
    from engine.engines.cart_table import CartTableEngine, PreviewOptions
    from engine.models.store import SHIPPED_DIR, shipped_filename
    from engine.models.walk_frame import walk_frame
    from engine.planning.footsteps import plan_walk
    from engine.planning.timeline import build_timeline
    from engine.robots.params import TALOS

    qs = QuadraticSystem.load(SHIPPED_DIR / shipped_filename("talos", 0.005))
    plan = plan_walk(TALOS, 4, 0.2, turn=0.15, lateral=0.02)
    dx, dy, th = -3.0, 5.0, 2.2
    c, s = math.cos(th), math.sin(th)
    R = np.array([[c, -s], [s, c]])
    corr = []
    for p in (plan, plan.moved(dx, dy, th)):
        tl = build_timeline(p, TALOS)
        out = CartTableEngine().solve(tl, TALOS, PreviewOptions())
        corr.append(qs.correction(out.u, out.x1, walk_frame(tl, TALOS, qs.frame))[1])
    assert np.abs(corr[0]).max() > 1e-3  # the model does correct this walk
    assert np.abs(corr[0] @ R.T - corr[1]).max() < 1e-9
