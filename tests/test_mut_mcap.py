"""engine.export.mcap.pattern_mcap judged whole (issue 18): an MCAP export of a hand-made pattern with
every part reads back to the same samples, channel by channel, each message following its schema, in
log-time order with each channel's own sequence. No walk: milliseconds (tests/test_export.py reads a
real walk's export back; this one needs no generate)."""

from __future__ import annotations

import io
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from engine.export import export
from engine.export.mcap import BASE, SCHEMAS, WORLD, nanoseconds, pattern_mcap
from test_export import check_schema  # tests/ is on sys.path under pytest

TS = 0.005  # [s]


def _full_pattern(n=4, m=3):
    """Every part an MCAP carries: two joints, three ZMPs, a measured CoP that stops early (M < N),
    footsteps, support polygons and the names of the metadata. Values distinct per part and sample."""
    rng = np.random.default_rng(3)
    t = (np.arange(n) * TS).tolist()
    q = rng.normal(size=(n, 9))
    q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    return {
        "robot": "talos",
        "engine": "online2",
        "sampling_period": TS,
        "t": t,
        "com": rng.normal(size=(n, 3)).tolist(),
        "zmp_reference": rng.normal(size=(n, 2)).tolist(),
        "zmp": rng.normal(size=(n, 2)).tolist(),
        "zmp_multibody": rng.normal(size=(n, 2)).tolist(),
        "joints": {"names": ["knee", "ankle"], "q": q.tolist()},
        "simulation": {"walked": False, "cop": rng.normal(size=(m, 2)).tolist()},
        "footsteps": [  # the initial stance (both at time 0, on one channel), then a step landing at 2 s
            {"side": "left", "x": 0.0, "y": 0.1, "yaw": 0.0},
            {"side": "right", "x": 0.0, "y": -0.1, "yaw": 0.0},
            {"side": "right", "x": 0.2, "y": -0.1, "yaw": 0.3, "lift_off": 1.5, "touch_down": 2.0},
        ],
        "support_polygons": [
            {"t_start": 0.0, "t_end": 0.0075, "vertices": [[0.0, 0.0], [0.1, 0.0], [0.1, 0.1]]},
            {"t_start": 0.0075, "t_end": 0.015, "vertices": [[0.2, 0.0], [0.3, 0.0], [0.3, 0.1], [0.2, 0.1]]},
        ],
    }


def _stamp_ns(stamp: dict) -> int:
    assert 0 <= stamp["nsec"] < 10**9
    return stamp["sec"] * 10**9 + stamp["nsec"]


def test_an_mcap_of_every_part_reads_back_to_the_same_samples_in_time_order():
    p = _full_pattern()
    data = pattern_mcap(p)
    assert export(p, "mcap") == data  # export's mcap is this writer
    reader = make_reader(io.BytesIO(data))
    msgs = [(s, c, m, json.loads(m.data)) for s, c, m in reader.iter_messages(log_time_order=False)]
    by: dict[str, list] = {}
    for s, c, m, body in msgs:
        by.setdefault(c.topic, []).append((s, c, m, body))
    n, m_cop = len(p["t"]), len(p["simulation"]["cop"])
    assert {k: len(v) for k, v in by.items()} == {
        "/joint_states": n,
        "/tf": n,
        "/com": n,
        "/zmp/reference": n,
        "/zmp/model": n,
        "/zmp/multibody": n,
        "/cop": m_cop,
        "/footsteps": 3,
        "/support_polygon": 2,
    }
    summary = reader.get_summary()
    assert summary.statistics.message_count == len(msgs) == sum((n,) * 6) + m_cop + 5
    assert summary.statistics.channel_count == 9 and summary.statistics.schema_count == len(SCHEMAS)
    # the file is written in log-time order across channels; each channel numbers its own messages 0, 1, ...
    stamps = [m.log_time for _, _, m, _ in msgs]
    assert stamps == sorted(stamps)
    for topic, rows in by.items():
        assert [m.sequence for _, _, m, _ in rows] == list(range(len(rows))), topic
        for s, c, m, body in rows:
            assert m.publish_time == m.log_time, topic
            assert s.encoding == "jsonschema" and c.message_encoding == "json" and s.id == c.schema_id
            assert json.loads(s.data) == SCHEMAS[s.name]
            check_schema(body, SCHEMAS[s.name], topic)
    want = [nanoseconds(v) for v in p["t"]]
    schema_of = {"/joint_states": "foxglove.JointStates", "/tf": "foxglove.FrameTransform"}
    for topic in ("/joint_states", "/tf", "/com", "/zmp/reference", "/zmp/model", "/zmp/multibody", "/cop"):
        rows = by[topic]
        assert [m.log_time for _, _, m, _ in rows] == want[: len(rows)], topic
        assert [_stamp_ns(b["timestamp"]) for *_, b in rows] == want[: len(rows)], topic
        assert all(s.name == schema_of.get(topic, "foxglove.PoseInFrame") for s, *_ in rows), topic
    q = np.asarray(p["joints"]["q"])
    js = [b for *_, b in by["/joint_states"]]
    assert all([j["name"] for j in b["joints"]] == p["joints"]["names"] for b in js)
    assert np.array_equal([[j["position"] for j in b["joints"]] for b in js], q[:, 7:])
    tf = [b for *_, b in by["/tf"]]
    assert all((b["parent_frame_id"], b["child_frame_id"]) == (WORLD, BASE) for b in tf)
    assert np.array_equal([[b["translation"][c] for c in "xyz"] for b in tf], q[:, :3])
    assert np.array_equal([[b["rotation"][c] for c in "xyzw"] for b in tf], q[:, 3:7])

    def poses(topic):
        rows = [b for *_, b in by[topic]]
        assert all(b["frame_id"] == WORLD for b in rows), topic
        assert all(b["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0} for b in rows), topic
        return np.array([[b["pose"]["position"][c] for c in "xyz"] for b in rows])

    assert np.array_equal(poses("/com"), p["com"])
    for topic, part in (
        ("/zmp/reference", "zmp_reference"),
        ("/zmp/model", "zmp"),
        ("/zmp/multibody", "zmp_multibody"),
    ):
        got = poses(topic)
        assert np.array_equal(got[:, :2], p[part]) and not got[:, 2].any(), topic  # on the ground
    got = poses("/cop")
    assert np.array_equal(got[:, :2], p["simulation"]["cop"]) and not got[:, 2].any()
    for (_, _, m, b), f in zip(by["/footsteps"], p["footsteps"]):
        assert m.log_time == nanoseconds(f.get("touch_down", 0.0)) == _stamp_ns(b["timestamp"])
        assert (b["side"], b["yaw"], b["pose"]["position"]["x"], b["pose"]["position"]["y"]) == (
            f["side"],
            f["yaw"],
            f["x"],
            f["y"],
        )
        assert math.isclose(2 * math.atan2(b["pose"]["orientation"]["z"], b["pose"]["orientation"]["w"]), f["yaw"])
    assert [b["index"] for *_, b in by["/footsteps"]] == [0, 1, 2]
    for (_, _, m, b), sp in zip(by["/support_polygon"], p["support_polygons"]):
        (entity,) = b["entities"]
        assert m.log_time == nanoseconds(sp["t_start"]) == _stamp_ns(entity["timestamp"])
        assert _stamp_ns(entity["lifetime"]) == nanoseconds(sp["t_end"]) - nanoseconds(sp["t_start"])
        assert [[pt["x"], pt["y"]] for pt in entity["lines"][0]["points"]] == sp["vertices"]
    meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    assert meta == {"quadgait": {"robot": "talos", "engine": "online2", "sampling_period": repr(TS)}}
    assert reader.get_header().library == "quadgait"


@pytest.mark.parametrize(
    "missing", ["joints", "zmp_reference", "zmp", "zmp_multibody", "simulation", "support_polygons"]
)
def test_a_part_the_pattern_lacks_has_no_channel_and_the_others_keep_their_samples(missing):
    p = _full_pattern()
    p[missing] = None if missing != "support_polygons" else []
    reader = make_reader(io.BytesIO(pattern_mcap(p)))
    topics = [c.topic for _, c, _ in reader.iter_messages(log_time_order=False)]
    gone = {
        "joints": {"/joint_states", "/tf"},
        "zmp_reference": {"/zmp/reference"},
        "zmp": {"/zmp/model"},
        "zmp_multibody": {"/zmp/multibody"},
        "simulation": {"/cop"},
        "support_polygons": {"/support_polygon"},
    }[missing]
    every = {"/joint_states", "/tf", "/com", "/zmp/reference", "/zmp/model", "/zmp/multibody", "/cop"}
    every |= {"/footsteps", "/support_polygon"}
    assert set(topics) == every - gone
    assert {c.topic for c in reader.get_summary().channels.values()} == every - gone
    assert topics.count("/com") == len(p["t"])


def test_a_support_polygon_s_line_is_drawn_in_metres_on_the_ground():
    """The loop's thickness is a length in the world (scale_invariant False: Foxglove reads it in metres,
    not pixels), as the module's table states for /support_polygon."""
    p = _full_pattern()
    reader = make_reader(io.BytesIO(pattern_mcap(p)))
    lines = [
        line
        for _, c, m in reader.iter_messages(log_time_order=False)
        if c.topic == "/support_polygon"
        for line in json.loads(m.data)["entities"][0]["lines"]
    ]
    assert len(lines) == 2 and all(line["scale_invariant"] is False and line["thickness"] > 0.0 for line in lines)


@pytest.mark.parametrize(
    "change, part",
    [
        (lambda p: p.pop("t"), "t"),
        (lambda p: p.pop("com"), "com"),
        (lambda p: p.update(com=p["com"][:-1]), "com"),
        (lambda p: p.update(zmp=[[0.0, 0.0, 0.0]] * len(p["t"])), "zmp"),
        (lambda p: p.update(zmp_multibody=p["zmp_multibody"][1:]), "zmp_multibody"),
    ],
)
def test_a_pattern_missing_or_misshaping_a_part_is_refused_as_the_mcap_s(change, part):
    from engine.errors import ExportError

    p = _full_pattern()
    change(p)
    with pytest.raises(ExportError) as e:
        pattern_mcap(p)
    assert (e.value.format, e.value.part) == ("mcap", part)


def test_the_recording_has_no_ros_profile():
    """Every channel is JSON with a JSON schema: the header names no well-known profile (ros1, ros2), so
    a reader takes the channels as generic ones."""
    header = make_reader(io.BytesIO(pattern_mcap(_full_pattern()))).get_header()
    assert header.profile == "" and header.library == "quadgait"
