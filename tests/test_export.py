"""Exports of a pattern (engine.export): each format parses back to the pattern's values.

The MCAP is read back with the ``mcap`` package's reader; the CSVs with the csv module.
The same exports through the CLI (``--out`` by suffix) and the API (``?format=``).
"""

from __future__ import annotations

import csv
import io
import json
import time

import numpy as np
import pytest
from mcap.reader import make_reader

from engine.errors import ExportError
from engine.export import FORMATS, export, format_of_path
from engine.export.mcap import SCHEMAS, nanoseconds


@pytest.fixture(scope="module")
def pattern(talos) -> dict:
    """A short whole-body walk of TALOS (joints and multi-body ZMP), with a made-up measured CoP that stops early (a fall)."""
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk

    robot = talos
    p = generate(plan_walk(robot.params, 2, 0.1), robot, "cart_table", include={"joints", "multibody"}).to_json()
    n = len(p["t"])
    rng = np.random.default_rng(0)
    p["simulation"] = {
        "walked": False,
        "cop": (np.asarray(p["zmp"])[: n // 2] + rng.normal(0, 1e-3, (n // 2, 2))).tolist(),
    }
    return p


@pytest.fixture(scope="module")
def light(pattern) -> dict:
    """The same pattern without its whole-body parts (as ``--no-wholebody`` computes it)."""
    return {k: v for k, v in pattern.items() if k not in ("joints", "zmp_multibody", "simulation")}


def rows(data: bytes) -> tuple[list[str], list[list[str]]]:
    table = list(csv.reader(io.StringIO(data.decode())))
    return table[0], table[1:]


def test_trajectory_csv_columns_units_and_values(pattern, light):
    header, body = rows(export(pattern, "csv"))
    assert header[:4] == ["t [s]", "com_x [m]", "com_y [m]", "com_z [m]"]
    assert header[4:] == [f"{p}_{a} [m]" for p in ("zmp_reference", "zmp", "zmp_multibody", "cop") for a in "xy"]
    n = len(pattern["t"])
    assert len(body) == n
    full = np.array([[float(v) for v in r[:10]] for r in body])
    # the shortest round-trip float form: the values come back exactly
    assert np.array_equal(full[:, 0], pattern["t"])
    assert np.array_equal(full[:, 1:4], pattern["com"])
    assert np.array_equal(full[:, 4:6], pattern["zmp_reference"])
    assert np.array_equal(full[:, 6:8], pattern["zmp"])
    assert np.array_equal(full[:, 8:10], pattern["zmp_multibody"])
    cop = pattern["simulation"]["cop"]
    assert [[float(v) for v in r[10:]] for r in body[: len(cop)]] == cop
    assert all(r[10:] == ["", ""] for r in body[len(cop) :])  # after the fall: no measurement, not a zero
    h2, b2 = rows(export(light, "csv"))
    assert h2 == header[:8] and len(b2) == n


def test_joints_csv_columns_units_and_values(pattern, light):
    header, body = rows(export(pattern, "joints.csv"))
    names = pattern["joints"]["names"]
    assert header == [
        "t [s]",
        "base_x [m]",
        "base_y [m]",
        "base_z [m]",
        "base_qx [-]",
        "base_qy [-]",
        "base_qz [-]",
        "base_qw [-]",
    ] + [f"{n} [rad]" for n in names]
    table = np.array(body, dtype=float)
    assert np.array_equal(table[:, 0], pattern["t"]) and np.array_equal(table[:, 1:], pattern["joints"]["q"])
    with pytest.raises(ExportError) as e:
        export(light, "joints.csv")
    assert e.value.part == "joints" and "whole body" in e.value.message


def _read_mcap(data: bytes):
    reader = make_reader(io.BytesIO(data))
    msgs = [
        (schema.name, channel.topic, m.log_time, json.loads(m.data))
        for schema, channel, m in reader.iter_messages(log_time_order=False)
    ]
    return reader, msgs


def test_mcap_reads_back_with_the_patterns_values(pattern):
    reader, msgs = _read_mcap(export(pattern, "mcap"))
    n, names = len(pattern["t"]), pattern["joints"]["names"]
    by_topic: dict[str, list] = {}
    for schema, topic, stamp, body in msgs:
        by_topic.setdefault(topic, []).append((schema, stamp, body))
    counts = {topic: len(v) for topic, v in by_topic.items()}
    assert counts == {
        "/joint_states": n,
        "/tf": n,
        "/com": n,
        "/zmp/reference": n,
        "/zmp/model": n,
        "/zmp/multibody": n,
        "/cop": len(pattern["simulation"]["cop"]),
        "/footsteps": len(pattern["footsteps"]),
        "/support_polygon": len(pattern["support_polygons"]),
    }
    assert reader.get_summary().statistics.message_count == len(msgs)
    # written in time order across channels; each channel's samples strictly increasing, at t_k
    stamps = [stamp for _, _, stamp, _ in msgs]
    assert stamps == sorted(stamps)
    want = [nanoseconds(t) for t in pattern["t"]]
    for topic in ("/joint_states", "/com", "/zmp/model"):
        got = [s for _, s, _ in by_topic[topic]]
        assert got == want and all(b > a for a, b in zip(got, got[1:]))
        # the message's own timestamp is its log time
        assert all(b["timestamp"]["sec"] * 10**9 + b["timestamp"]["nsec"] == s for _, s, b in by_topic[topic])
    q = np.asarray(pattern["joints"]["q"])
    js = by_topic["/joint_states"]
    assert all(schema == "foxglove.JointStates" for schema, _, _ in js)
    assert all([j["name"] for j in b["joints"]] == names for _, _, b in js)
    assert np.array_equal([[j["position"] for j in b["joints"]] for _, _, b in js], q[:, 7:])
    tf = [b for _, _, b in by_topic["/tf"]]
    assert np.array_equal(
        [[b["translation"][c] for c in "xyz"] + [b["rotation"][c] for c in "xyzw"] for b in tf], q[:, :7]
    )
    pos = lambda topic, axes: [[b["pose"]["position"][c] for c in axes] for _, _, b in by_topic[topic]]  # noqa: E731
    assert np.array_equal(pos("/com", "xyz"), pattern["com"])
    assert np.array_equal(pos("/zmp/reference", "xy"), pattern["zmp_reference"])
    assert np.array_equal(pos("/zmp/model", "xy"), pattern["zmp"])
    assert np.array_equal(pos("/zmp/multibody", "xy"), pattern["zmp_multibody"])
    assert np.array_equal(pos("/cop", "xy"), pattern["simulation"]["cop"])
    steps = by_topic["/footsteps"]
    for (schema, stamp, b), f in zip(steps, pattern["footsteps"]):
        assert stamp == nanoseconds(f["touch_down"]) and (b["side"], b["lift_off"], b["touch_down"]) == (
            f["side"],
            f["lift_off"],
            f["touch_down"],
        )
        p = b["pose"]
        assert (p["position"]["x"], p["position"]["y"]) == (f["x"], f["y"])
        assert np.isclose(2 * np.arctan2(p["orientation"]["z"], p["orientation"]["w"]), f["yaw"])
    for (_, stamp, b), sp in zip(by_topic["/support_polygon"], pattern["support_polygons"]):
        (entity,) = b["entities"]
        assert (
            stamp == nanoseconds(sp["t_start"])
            and entity["lifetime"]["sec"] * 10**9 + entity["lifetime"]["nsec"] == nanoseconds(sp["t_end"]) - stamp
        )
        assert [[q["x"], q["y"]] for q in entity["lines"][0]["points"]] == sp["vertices"]


def check_schema(value, schema, where):
    """``value`` has only its schema's fields, each of its schema's type (Foxglove reads them by layout)."""
    if schema.get("type") == "object":
        assert isinstance(value, dict) and set(value) <= set(schema["properties"]), where
        for k, v in value.items():
            check_schema(v, schema["properties"][k], f"{where}.{k}")
    elif schema.get("type") == "array":
        assert isinstance(value, list), where
        for v in value:
            check_schema(v, schema["items"], where)
    else:
        kind = {"number": (int, float), "integer": int, "string": str, "boolean": bool}[schema["type"]]
        assert isinstance(value, kind) and (kind is bool or not isinstance(value, bool)), where
        if "enum" in schema:
            assert value in schema["enum"], where


def test_mcap_messages_follow_their_schemas(pattern):
    """Every message's fields are its schema's (Foxglove matches the well-known schemas by name and layout)."""
    reader = make_reader(io.BytesIO(export(pattern, "mcap")))

    seen = set()
    for schema, channel, m in reader.iter_messages():
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        assert json.loads(schema.data) == SCHEMAS[schema.name]
        check_schema(json.loads(m.data), SCHEMAS[schema.name], channel.topic)
        seen.add(schema.name)
    assert seen == set(SCHEMAS)
    meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    assert (
        meta["quadgait"]["robot"] == "talos"
        and float(meta["quadgait"]["sampling_period"]) == pattern["sampling_period"]
    )


def test_mcap_without_the_whole_body_has_no_joint_channels(light):
    _, msgs = _read_mcap(export(light, "mcap"))
    assert {topic for _, topic, _, _ in msgs} == {
        "/com",
        "/zmp/reference",
        "/zmp/model",
        "/footsteps",
        "/support_polygon",
    }


def test_formats_by_name_and_suffix(pattern):
    assert json.loads(export(pattern, "json")) == pattern
    assert (
        format_of_path("out/W.MCAP").name == "mcap"
        and format_of_path("w.joints.csv").name == "joints.csv"
        and format_of_path("w.csv").name == "csv"
    )
    for bad in ("w.txt", "w"):
        with pytest.raises(ExportError, match=r"\.mcap"):
            format_of_path(bad)
    with pytest.raises(ExportError, match="known formats"):
        export(pattern, "xlsx")
    with pytest.raises(ExportError, match="not a walking pattern"):
        export({"n2": 4}, "csv")  # a fit report


# ----------------------------------------------------------------------------- the CLI


def test_cli_out_by_suffix(tmp_path, capsys):
    from app.cli import main

    base = ["walk", "--steps", "1", "--stride", "0.1", "--engine", "cart_table", "--no-wholebody"]
    assert main(base + ["--out", str(tmp_path / "w.csv")]) == 0
    header, body = rows((tmp_path / "w.csv").read_bytes())
    assert header[0] == "t [s]" and len(body) > 100
    assert main(base + ["--out", str(tmp_path / "w.mcap")]) == 0
    _, msgs = _read_mcap((tmp_path / "w.mcap").read_bytes())
    assert sum(topic == "/com" for _, topic, _, _ in msgs) == len(body)
    assert main(base + ["--out", str(tmp_path / "w.json")]) == 0
    assert len(json.loads((tmp_path / "w.json").read_text())["t"]) == len(body)
    capsys.readouterr()
    assert main(base + ["--out", str(tmp_path / "w.joints.csv")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'joints'" in err and not (tmp_path / "w.joints.csv").exists()
    assert main(base + ["--out", str(tmp_path / "w.xlsx")]) == 2
    assert ".mcap" in capsys.readouterr().err


# ----------------------------------------------------------------------------- the API


def _job(client, body) -> str:
    jid = client.post("/api/v1/jobs", json=body).json()["id"]
    t0 = time.monotonic()
    while client.get(f"/api/v1/jobs/{jid}").json()["state"] not in ("done", "failed", "cancelled"):
        assert time.monotonic() - t0 < 60
        time.sleep(0.02)
    return jid


def test_api_result_formats(client):
    jid = _job(
        client,
        {"engine": "cart_table", "walk": {"steps": 1, "stride": 0.1}, "include": {"joints": True, "multibody": True}},
    )
    pattern = client.get(f"/api/v1/jobs/{jid}/result").json()
    assert client.get(f"/api/v1/jobs/{jid}/result?format=json").json() == pattern
    for name, f in FORMATS.items():
        r = client.get(f"/api/v1/jobs/{jid}/result", params={"format": name})
        assert r.status_code == 200 and r.headers["content-type"].startswith(f.media_type)
        if name != "json":
            assert r.content == export(pattern, name) and r.headers["content-disposition"].endswith(f'{f.suffix}"')
    r = client.get(f"/api/v1/jobs/{jid}/result?format=xlsx")
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["query", "format"]


def test_api_result_format_needs_the_part(client):
    jid = _job(
        client,
        {"engine": "cart_table", "walk": {"steps": 1, "stride": 0.1}, "include": {"joints": False, "multibody": False}},
    )
    r = client.get(f"/api/v1/jobs/{jid}/result?format=joints.csv")
    assert r.status_code == 422
    d = r.json()["detail"][0]
    assert d["loc"] == ["query", "format"] and d["type"] == "export_error" and "'joints'" in d["msg"]
    assert r.json()["part"] == "joints" and r.json()["format"] == "joints.csv"  # its evidence, as every 422's
    assert client.get(f"/api/v1/jobs/{jid}/result?format=mcap").status_code == 200
