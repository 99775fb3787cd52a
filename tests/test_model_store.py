"""engine.models.store: versions beside each other, the shipped model read-only, promotion on evidence, rollback, restarts."""

from __future__ import annotations

import multiprocessing as mp

import numpy as np
import pytest

from engine.errors import ModelError, ModelNotIdentifiedError, PromotionRefusedError, UnknownModelVersionError
from engine.models.quadratic import QuadraticSystem
from engine.models.store import SHIPPED_DIR, ModelStore, fit_figures, model_class, shipped_filename

ZC = 0.87  # [m]
TS = 0.005  # [s]


def model(ratio: float, seed: int = 0, com_height: float = ZC, feet: bool = True) -> tuple[QuadraticSystem, dict]:
    """A valid quadratic system and a report whose held-out ratio is ``ratio``."""
    rng = np.random.default_rng(seed)
    m = QuadraticSystem(
        com_height,
        TS,
        A2=np.diag([0.5, 0.8]),
        B2=1e-6 * rng.standard_normal((2, 12)),
        C2=1e-3 * rng.standard_normal((2, 2)),
        E2=1e-6 * rng.standard_normal((2, 5)) if feet else None,
        frame="stance_foot",
    )
    held = {
        "ratio_rms": ratio,
        "quadratic_rms": ratio * 0.01,
        "cart_table_rms": 0.01,
        "variance_explained": 1 - ratio**2,
    }
    report = {
        "robot": "bot",
        "dataset": {"plans": 8, "seed": seed, "held_out": 2},
        "shipped": {"frame": "stance_foot", "feet_input": feet, "n2": 2, "held_out": held, "held_out_excited": held},
    }
    return m, report


@pytest.fixture
def store(tmp_path):
    return ModelStore(tmp_path / "models", shipped_dir=tmp_path / "shipped")


def test_fit_figures_are_the_entry_of_the_models_class():
    m, report = model(0.4)
    assert fit_figures(report, m)["held_out_ratio_rms"] == 0.4 and fit_figures(report, m)["plans"] == 8
    other, _ = model(0.4, feet=False)
    assert fit_figures(report, other) == {}  # the report has no entry of that class
    assert model_class(m) == "feet_input" and model_class(other) == "paper_walk_frame"


def test_versions_are_written_beside_each_other_and_only_the_first_becomes_active(store):
    assert store.active("bot", TS, ZC) is None
    m1, r1 = model(0.5, 1)
    v1 = store.write(m1, r1)
    assert v1.version == "v1" and store.active("bot", TS, ZC).info.version == "v1"  # the robot had no model at all
    m2, r2 = model(0.3, 2)
    v2 = store.write(m2, r2)
    assert v2.version == "v2" and store.active("bot", TS, ZC).info.version == "v1"  # written, not in use
    assert [v.version for v in store.versions("bot")] == ["v1", "v2"]
    got = store.get("bot", "v2")
    assert (
        got.model.to_dict()["B2"] == m2.B2.tolist()
        and got.model.provenance == r2
        and got.info.fit["held_out_ratio_rms"] == 0.3
    )
    # a CoM height outside the tolerance is another key
    assert store.active("bot", TS, ZC + 0.01) is None and store.active("bot", TS, ZC + 0.0005) is not None


def test_promotion_needs_a_better_held_out_fit_unless_forced(store):
    store.write(*model(0.5, 1))
    store.write(*model(0.6, 2))
    store.write(*model(0.4, 3))
    with pytest.raises(PromotionRefusedError, match="does not beat") as e:
        store.promote("bot", "v2")
    assert e.value.evidence()["held_out_ratio_rms"] == 0.6 and e.value.evidence()["active_held_out_ratio_rms"] == 0.5
    assert store.active("bot", TS, ZC).info.version == "v1"
    assert store.promote("bot", "v3").version == "v3" and store.active("bot", TS, ZC).info.version == "v3"
    assert store.promote("bot", "v2", force=True).version == "v2" and store.active("bot", TS, ZC).info.version == "v2"
    assert [h["version"] for h in store.history("bot")] == ["v1", "v3", "v2"] and store.history("bot")[-1]["forced"]
    with pytest.raises(UnknownModelVersionError):
        store.promote("bot", "v9")
    with pytest.raises(UnknownModelVersionError):
        store.promote("bot", "../../etc")


def test_rollback_undoes_the_last_promotion(store):
    store.write(*model(0.5, 1))
    store.write(*model(0.4, 2))
    store.promote("bot", "v2")
    assert store.rollback("bot").version == "v1" and store.active("bot", TS, ZC).info.version == "v1"
    assert store.rollback("bot") is None and store.active("bot", TS, ZC) is None  # the first promotion undone: no model
    with pytest.raises(PromotionRefusedError, match="no promotion"):
        store.rollback("bot")


def test_the_shipped_model_is_read_only_and_active_until_a_promotion(tmp_path):
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    m0, r0 = model(0.5, 0)
    path = shipped / shipped_filename("bot", TS)
    QuadraticSystem(m0.com_height, TS, m0.A2, m0.B2, m0.C2, E2=m0.E2, frame=m0.frame, provenance=r0).save(path)
    before = path.read_bytes()
    store = ModelStore(tmp_path / "models", shipped_dir=shipped)
    assert store.active("bot", TS, ZC).info.version == "shipped:ts5000" and store.active("bot", TS, ZC).info.shipped
    v = store.write(*model(0.3, 1))
    assert (
        store.active("bot", TS, ZC).info.version == "shipped:ts5000"
    )  # the shipped one is a model: no first promotion
    store.promote("bot", v.version)
    assert store.active("bot", TS, ZC).info.version == "v1"
    store.promote("bot", "shipped:ts5000", force=True)
    assert store.active("bot", TS, ZC).info.version == "shipped:ts5000"
    assert path.read_bytes() == before and sorted(p.name for p in shipped.iterdir()) == [path.name]


def test_the_store_survives_a_restart(store, tmp_path):
    store.write(*model(0.5, 1))
    store.write(*model(0.4, 2))
    store.promote("bot", "v2")
    again = ModelStore(store.root, shipped_dir=store.shipped_dir)
    assert again.active("bot", TS, ZC).info.version == "v2" and [v.version for v in again.versions()] == ["v1", "v2"]


def test_a_store_without_a_folder_holds_the_shipped_models_only():
    s = ModelStore(None)
    with pytest.raises(ModelError, match="read-only"):
        s.write(*model(0.5))
    if (SHIPPED_DIR / shipped_filename("talos", TS)).is_file():
        # one shipped version per class: the feet-input one keeps the plain name
        assert sorted(v.version for v in s.versions("talos")) == [
            "shipped:ts5000",
            "shipped:ts5000:paper",
            "shipped:ts5000:paper_walk_frame",
        ]
    with pytest.raises(ModelNotIdentifiedError):
        s.require("bot", TS, ZC)
    with pytest.raises(ModelError):
        s.active("../x", TS, ZC)


def _write_one(root: str, seed: int) -> str:
    return ModelStore(root).write(*model(0.5, seed)).version


@pytest.mark.slow
def test_concurrent_writers_never_share_a_version(tmp_path):
    root = str(tmp_path / "models")
    with mp.get_context("spawn").Pool(4) as pool:
        versions = pool.starmap(_write_one, [(root, i) for i in range(8)])
    assert sorted(versions, key=lambda v: int(v[1:])) == [f"v{i}" for i in range(1, 9)]
    store = ModelStore(root)
    assert len(store.history("bot")) == 1  # one of them was the first: only it was promoted
