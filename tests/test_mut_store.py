"""engine.models.store's contract judged whole (docs/results.md "tests", session 9, mut9a): every field a written
version carries (the file and the ModelVersion read back), the promotions' history entries, how versions are
numbered and found (shipped, written, broken, changed files), and each error's evidence. Tiny models, a temporary
folder: milliseconds each."""

from __future__ import annotations

import json
import os
import time

import numpy as np
import pytest

from engine.errors import ModelError, ModelNameError, ModelNotIdentifiedError, ParameterError, UnknownModelVersionError
from engine.models.quadratic import QuadraticSystem
from engine.models.store import (
    FORMAT,
    STATE_FORMAT,
    ModelStore,
    ModelVersion,
    check_model_class,
    fit_figures,
    model_class,
    shipped_filename,
)

ZC, TS = 0.87, 0.005


def system(
    seed: int = 0, *, feet: bool = True, frame: str | None = "stance_foot", zc: float = ZC, ts: float = TS, n2=2
):
    rng = np.random.default_rng(seed)
    return QuadraticSystem(
        zc,
        ts,
        A2=np.diag(np.linspace(0.5, 0.8, n2)),
        B2=1e-6 * rng.standard_normal((n2, 12)),
        C2=1e-3 * rng.standard_normal((2, n2)),
        E2=1e-6 * rng.standard_normal((n2, 5)) if feet else None,
        frame=frame,
    )


def report(ratio: float, *, feet: bool = True, frame: str | None = "stance_foot", n2: int = 2, robot="bot") -> dict:
    held = {"ratio_rms": ratio, "quadratic_rms": 2 * ratio, "cart_table_rms": 3 * ratio, "variance_explained": 0.9}
    return {
        "robot": robot,
        "dataset": {"plans": 11, "seed": 4, "held_out": 3},
        "fitted": {
            "frame": frame,
            "feet_input": feet,
            "n2": n2,
            "held_out": held,
            "held_out_excited": {"ratio_rms": ratio / 2},
        },
    }


@pytest.fixture
def store(tmp_path):
    return ModelStore(tmp_path / "models", shipped_dir=tmp_path / "shipped")


def test_fit_figures_are_every_held_out_figure_of_the_models_entry():
    m = system()
    assert fit_figures(report(0.4), m) == {
        "held_out_ratio_rms": 0.4,
        "held_out_rms": 0.8,
        "held_out_cart_table_rms": pytest.approx(1.2),
        "held_out_variance_explained": 0.9,
        "held_out_excited_ratio_rms": 0.2,
        "held_out_walks": 3,
        "plans": 11,
        "seed": 4,
    }
    # the entry must match frame, feet input and n2; entries that are not fits are skipped
    r = report(0.4)
    other = {"note": "x", "bad": {"held_out": 1}, "wrong_n2": {**r["fitted"], "n2": 3}}
    assert fit_figures(other, m) == {}
    assert fit_figures({**other, **r}, m)["held_out_ratio_rms"] == 0.4
    assert fit_figures(report(0.4, feet=False), m) == {}
    assert fit_figures(report(0.4, frame=None), m) == {}
    assert fit_figures(report(0.4, feet=False, frame=None), system(feet=False, frame=None))["plans"] == 11
    # no n2 in the entry: any n2; no dataset, no excited walks: those figures absent, never None
    bare = {"e": {"frame": "stance_foot", "feet_input": True, "held_out": {"ratio_rms": 0.3}}}
    assert fit_figures(bare, m) == {"held_out_ratio_rms": 0.3}
    assert fit_figures(None, m) == {} and fit_figures({}, m) == {}


def test_the_model_class_is_named_by_frame_and_feet_input():
    assert model_class(system(frame=None, feet=False)) == "paper"
    assert model_class(system(feet=False)) == "paper_walk_frame"
    assert model_class(system()) == "feet_input"
    assert check_model_class(None) is None and check_model_class("paper") == "paper"
    with pytest.raises(ParameterError) as e:
        check_model_class("best" * 40)
    assert e.value.field == "model_class" and "paper, paper_walk_frame, feet_input" in e.value.message
    assert ("best" * 16)[:64] in e.value.message and "best" * 17 not in e.value.message  # the name cut at 64


def test_a_written_version_is_the_model_its_report_its_figures_and_its_time(store):
    m, r = system(1), report(0.5)
    before = time.time()
    info = store.write(m, r)
    after = time.time()
    assert info == ModelVersion("bot", "v1", TS, ZC, "feet_input", 2, fit_figures(r, m), info.created)
    assert before <= info.created <= after and not info.shipped and info.score == 0.5
    data = json.loads((store.root / "bot" / "v1.json").read_text())
    assert set(data) == {"format", "robot", "version", "created", "fit", "model"}
    assert (data["format"], data["robot"], data["version"], data["created"]) == (FORMAT, "bot", "v1", info.created)
    assert data["fit"] == fit_figures(r, m)
    back = QuadraticSystem.from_dict(data["model"])
    for k in ("A2", "B2", "C2", "E2"):
        np.testing.assert_array_equal(getattr(back, k), getattr(m, k))
    assert (back.com_height, back.sampling_period, back.frame, back.provenance) == (ZC, TS, "stance_foot", r)
    got = store.get("bot", "v1")
    assert got.info == info and got.model.provenance == r
    # only the version file is left: the temporary file is gone, the lock stays beside active.json
    assert sorted(p.name for p in (store.root / "bot").iterdir()) == ["v1.json"]
    assert info.to_json() == {
        "robot": "bot",
        "version": "v1",
        "shipped": False,
        "model_class": "feet_input",
        "sampling_period": TS,
        "com_height": ZC,
        "n2": 2,
        "fit": fit_figures(r, m),
        "created": info.created,
    }


def test_the_first_version_of_a_key_is_promoted_with_its_reason_and_time(store):
    v1 = store.write(system(1), report(0.5))
    [entry] = store.history("bot")
    assert entry == {"version": "v1", "previous": None, "forced": False, "reason": "first", "at": v1.created}
    state = json.loads((store.root / "active.json").read_text())
    assert state == {"format": STATE_FORMAT, "robots": {"bot": [entry]}}
    # a second version of the key is not promoted; a version of another key (another class) is its first
    store.write(system(2), report(0.4))
    v3 = store.write(system(3, feet=False), report(0.3, feet=False))
    assert [h["version"] for h in store.history("bot")] == ["v1", "v3"] and v3.model_class == "paper_walk_frame"
    assert store.active("bot", TS, ZC, "paper_walk_frame").info.version == "v3"
    # promote_first False: written only
    store.write(system(4, frame=None, feet=False), report(0.3, frame=None, feet=False), promote_first=False)
    assert store.active("bot", TS, ZC, "paper") is None and len(store.history("bot")) == 2


def test_a_promotion_records_what_it_replaced_and_whether_forced(store):
    store.write(system(1), report(0.5))
    store.write(system(2), report(0.4))
    store.write(system(3), report(0.6))
    t0 = time.time()
    store.promote("bot", "v2")
    store.promote("bot", "v3", force=True)
    h = store.history("bot")
    assert [{k: e[k] for k in ("version", "previous", "forced", "reason")} for e in h[1:]] == [
        {"version": "v2", "previous": "v1", "forced": False, "reason": "promote"},
        {"version": "v3", "previous": "v2", "forced": True, "reason": "promote"},
    ]
    assert t0 <= h[1]["at"] <= h[2]["at"] <= time.time()
    assert store.promote("bot", "v3") == store.get("bot", "v3").info and len(store.history("bot")) == 3  # a no-op


def test_the_robot_is_the_reports_unless_named_and_must_name_a_folder(store):
    assert store.write(system(1), report(0.5, robot="other")).robot == "other"
    assert store.write(system(1), report(0.5, robot="other"), "mine").robot == "mine"
    assert (store.root / "mine" / "v1.json").is_file() and (store.root / "other" / "v1.json").is_file()
    for bad in ("../up", "", "a/b", "x" * 65, ".hidden"):
        with pytest.raises(ModelNameError) as e:
            store.write(system(1), report(0.5), bad)
        assert repr(bad[:64]) in e.value.message
    assert store.write(system(1), report(0.5), "x" * 64).robot == "x" * 64
    with pytest.raises(ModelNameError):
        store.write(system(1), {})  # no robot anywhere


def test_versions_are_numbered_after_the_highest_and_listed_in_number_order(store):
    d = store.root / "bot"
    d.mkdir(parents=True)
    store.write(system(1), report(0.5))
    data = json.loads((d / "v1.json").read_text())
    (d / "v9.json").write_text(json.dumps({**data, "version": "v9"}))  # a gap: the next is 10, and 10 sorts after 9
    (d / "v1.json").unlink()
    for junk in ("v0.json", "v01.json", "vx.json", "w5.json", "v12.txt"):
        (d / junk).write_text("{}")
    assert store.write(system(2), report(0.4)).version == "v10"
    assert [v.version for v in store.versions("bot")] == ["v9", "v10"]
    (d / "v11.json").write_text("not json")  # a broken version file is no version
    assert [v.version for v in store.versions("bot")] == ["v9", "v10"]
    with pytest.raises(ModelError) as e:
        store.get("bot", "v11")
    assert "v11.json" in e.value.message and "cannot read" in e.value.message


def test_get_names_the_robot_and_version_it_does_not_hold(store):
    store.write(system(1), report(0.5))
    for version in ("v2", "v0", "1", "latest", 3, "shipped:ts5000"):
        with pytest.raises(UnknownModelVersionError) as e:
            store.get("bot", version)
        assert (e.value.robot, e.value.version, e.value.field) == ("bot", str(version), "version")
    with pytest.raises(UnknownModelVersionError) as e:
        ModelStore(None).get("bot", "v1")
    assert (e.value.robot, e.value.version) == ("bot", "v1")


def test_a_changed_version_file_is_read_again_an_unchanged_one_is_not(store):
    store.write(system(1), report(0.5))
    path = store.root / "bot" / "v1.json"
    a = store.get("bot", "v1")
    assert store.get("bot", "v1") is a  # parsed once
    data = json.loads(path.read_text())
    data["fit"]["held_out_ratio_rms"] = 0.25
    path.write_text(json.dumps(data))
    st = path.stat()
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    b = store.get("bot", "v1")
    assert b is not a and b.info.score == 0.25


def _ship(folder, m, name):
    folder.mkdir(exist_ok=True)
    QuadraticSystem(
        m.com_height, m.sampling_period, m.A2, m.B2, m.C2, E2=m.E2, frame=m.frame, provenance=report(0.7)
    ).save(folder / name)


def test_a_shipped_file_without_a_robot_in_its_name_is_its_reports_robot(tmp_path):
    """A file named "_ts<period>_quadratic.json" names no robot: the version is its report's robot's, a
    non-default name (the class tagged on), not a robot called ""."""
    shipped = tmp_path / "shipped"
    _ship(shipped, system(1), "_ts5000_quadratic.json")
    (v,) = ModelStore(None, shipped_dir=shipped).versions()
    assert (v.robot, v.version) == ("bot", "shipped:ts5000:feet_input")


def test_shipped_models_are_found_per_robot_named_by_period_and_class(tmp_path):
    shipped = tmp_path / "shipped"
    _ship(shipped, system(1), shipped_filename("bot", TS))
    _ship(shipped, system(2, feet=False, frame=None), shipped_filename("bot", TS, "paper"))
    _ship(shipped, system(3, ts=0.01), shipped_filename("bot", 0.01))
    _ship(shipped, system(4), shipped_filename("other", TS))
    (shipped / "broken_ts5000_quadratic.json").write_text("{")
    (shipped / "bot_notes.json").write_text("{}")
    s = ModelStore(None, shipped_dir=shipped)
    assert shipped_filename("bot", TS) == "bot_ts5000_quadratic.json"
    assert shipped_filename("bot", 0.01, "paper") == "bot_ts10000_paper_quadratic.json"
    infos = {v.version: v for v in s.versions("bot")}
    assert sorted(infos) == ["shipped:ts10000", "shipped:ts5000", "shipped:ts5000:paper"]
    v = infos["shipped:ts5000"]
    m = system(1)
    assert v == ModelVersion("bot", "shipped:ts5000", TS, ZC, "feet_input", 2, fit_figures(report(0.7), m), None)
    assert v.shipped and v.to_json()["shipped"] is True
    assert infos["shipped:ts5000:paper"].model_class == "paper"
    assert {v.robot for v in s.versions()} == {"bot", "other"}  # every robot's, the broken file skipped
    assert s.get("bot", "shipped:ts5000:paper").info == infos["shipped:ts5000:paper"]
    assert s.active("bot", 0.01, ZC).info.version == "shipped:ts10000"
    assert ModelStore(None, shipped_dir=tmp_path / "none").versions() == []
    assert repr(s) == "ModelStore(None)" and repr(ModelStore(tmp_path)) == f"ModelStore({str(tmp_path)!r})"


def test_with_no_class_asked_the_best_held_out_fit_serves_and_one_without_figures_last(store):
    store.write(system(1), report(0.5))
    store.write(system(2, feet=False), {"robot": "bot"})  # no figures
    assert store.active("bot", TS, ZC).info.model_class == "feet_input"
    store.write(system(3, frame=None, feet=False), report(0.2, frame=None, feet=False))
    assert store.active("bot", TS, ZC).info.model_class == "paper"  # the lowest ratio
    assert store.require("bot", TS, ZC, "paper_walk_frame").info.version == "v2"
    with pytest.raises(ModelNotIdentifiedError) as e:
        store.require("bot", 0.01, ZC, "paper")
    assert (e.value.robot, e.value.sampling_period, e.value.model_class, e.value.field) == (
        "bot",
        0.01,
        "paper",
        "model_class",
    )


def test_a_state_file_that_is_not_the_stores_is_an_error_naming_it(store):
    store.write(system(1), report(0.5))
    (store.root / "active.json").write_text('{"format": "other"}')
    with pytest.raises(ModelError, match="active.json is not a quadgait model store state"):
        store.history("bot")
    (store.root / "active.json").write_text("[")
    with pytest.raises(ModelError, match="cannot read the model store's active.json"):
        store.active("bot", TS, ZC)
    assert ModelStore(None).history("bot") == []


def test_a_promoted_version_removed_by_hand_hands_over_to_the_one_before(store):
    store.write(system(1), report(0.5))
    store.write(system(2), report(0.4))
    store.promote("bot", "v2")
    (store.root / "bot" / "v2.json").unlink()
    assert store.active("bot", TS, ZC).info.version == "v1"
    assert store.rollback("bot") is None  # the undone version is gone: nothing to say what is active


def test_a_promotion_needs_a_strictly_better_known_score_and_says_which_versions_it_compared(store):
    """promote's refusals judged whole: an equal score, an unknown one (no figures) on either side, each refused with
    robot, candidate and active version and both scores; a key with no active model takes any version (previous
    None in its history)."""
    from engine.errors import PromotionRefusedError

    store.write(system(1), report(0.5))  # v1, the first: active
    store.write(system(2), report(0.5))  # v2, the same score
    store.write(system(3), {"robot": "bot"})  # v3, no figures
    for version, score in (("v2", 0.5), ("v3", None)):
        with pytest.raises(PromotionRefusedError) as e:
            store.promote("bot", version)
        ev = e.value.evidence()
        assert (
            ev["robot"],
            ev["version"],
            ev["active"],
            ev["held_out_ratio_rms"],
            ev["active_held_out_ratio_rms"],
        ) == (
            "bot",
            version,
            "v1",
            score,
            0.5,
        )
    store.promote("bot", "v3", force=True)  # now the active one has no score: nothing beats it unforced
    with pytest.raises(PromotionRefusedError) as e:
        store.promote("bot", "v2")
    assert (e.value.score, e.value.active_score, e.value.active) == (0.5, None, "v3")
    # another class, nothing active for its key: promoted at once, previous None
    store.write(system(4, feet=False), report(0.4, feet=False), promote_first=False)
    assert store.promote("bot", "v4").version == "v4"
    assert store.history("bot")[-1] | {"at": 0} == {
        "version": "v4",
        "previous": None,
        "forced": False,
        "reason": "promote",
        "at": 0,
    }
