"""What the exports read from a pattern, judged whole by mutation testing (issue 18): each refusal's
evidence (the format, the part, the shapes), the measured CoP's forms, and the CSV writers' columns on
a hand-made pattern. No walk: microseconds."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from engine.errors import ExportError
from engine.export import export, format_named, format_of_path
from engine.export.parts import cop, joints, require, samples


def _pattern(n=3, **parts):
    p = {"t": [0.0, 0.005, 0.01][:n], "com": np.zeros((n, 3)).tolist()}
    p.update(parts)
    return p


@pytest.mark.parametrize(
    "call, fmt, part, words",
    [
        (
            lambda: require({"t": [0.0]}, "zmp", "csv"),
            "csv",
            "zmp",
            "format 'csv' needs the pattern's 'zmp', which this result lacks",
        ),
        (lambda: require({"n2": 4}, "t", "mcap"), "mcap", "t", "which this result lacks (it is not a walking pattern)"),
        (lambda: require([1, 2], "t", "mcap"), "mcap", "t", "(it is not a walking pattern)"),
        (lambda: require({"t": [0.0], "zmp": None}, "zmp", "csv", hint=" (a hint)"), "csv", "zmp", "lacks (a hint)"),
        (
            lambda: samples(_pattern(com=[[0.0, 0.0]] * 3), "com", "csv", 3),
            "csv",
            "com",
            "the pattern's 'com' is (3, 2), expected (3, 3)",
        ),
        (
            lambda: samples(_pattern(com=[[0.0] * 3] * 2), "com", "mcap", 3),
            "mcap",
            "com",
            "the pattern's 'com' is (2, 3), expected (3, 3)",
        ),
        (
            lambda: samples(_pattern(com=[0.0] * 3), "com", "csv", 1),
            "csv",
            "com",
            "the pattern's 'com' is (3,), expected (3, 1)",
        ),
        (lambda: joints(_pattern(), "joints.csv"), "joints.csv", "joints", "(computed without the whole body)"),
        (
            lambda: joints(_pattern(joints={"names": ["a"], "q": [[0.0] * 7] * 3}), "mcap"),
            "mcap",
            "q",
            "the pattern's 'q' is (3, 7), expected (3, 8)",
        ),
    ],
)
def test_each_refusal_carries_its_format_and_part(call, fmt, part, words):
    with pytest.raises(ExportError) as e:
        call()
    assert (e.value.format, e.value.part, e.value.field) == (fmt, part, "format")
    assert words in e.value.message


def test_the_parts_read_back():
    p = _pattern(joints={"names": ["a", "b"], "q": np.arange(27.0).reshape(3, 9).tolist()})
    names, q = joints(p, "mcap")
    assert names == ["a", "b"] and q.shape == (3, 9) and q[2, 8] == 26.0
    assert samples(p, "com", "csv", 3).shape == (3, 3)
    assert cop(p) is None and cop({**p, "simulation": {"cop": []}}) is None and cop({**p, "simulation": {}}) is None
    m = cop({**p, "simulation": {"cop": [[1.0, 2.0], [3.0, 4.0]]}})
    assert m.shape == (2, 2) and m[1, 0] == 3.0


def _rows(data: bytes):
    table = list(csv.reader(io.StringIO(data.decode())))
    return table[0], table[1:]


def test_the_csvs_of_a_hand_made_pattern():
    n = 3
    rng = np.random.default_rng(0)
    p = _pattern(
        com=rng.normal(size=(n, 3)).tolist(),
        zmp_reference=rng.normal(size=(n, 2)).tolist(),
        zmp=rng.normal(size=(n, 2)).tolist(),
        joints={"names": ["knee"], "q": rng.normal(size=(n, 8)).tolist()},
        simulation={"cop": [[0.5, 0.25]]},
    )
    header, body = _rows(export(p, "csv"))
    assert header == ["t [s]", "com_x [m]", "com_y [m]", "com_z [m]"] + [
        f"{part}_{a} [m]" for part in ("zmp_reference", "zmp") for a in "xy"
    ] + ["cop_x [m]", "cop_y [m]"]
    assert [float(v) for v in body[1][:8]] == [p["t"][1], *p["com"][1], *p["zmp_reference"][1], *p["zmp"][1]]
    assert body[0][8:] == ["0.5", "0.25"] and body[1][8:] == ["", ""] and len(body) == n
    header, body = _rows(export(p, "joints.csv"))
    assert header[0] == "t [s]" and header[1:8] == [
        f"base_{c} [{u}]" for c, u in zip(("x", "y", "z", "qx", "qy", "qz", "qw"), "mmm----")
    ]
    assert header[8:] == ["knee [rad]"] and [float(v) for v in body[2]] == [p["t"][2], *p["joints"]["q"][2]]
    assert export(p, "csv").endswith(b"\n") and b"\r" not in export(p, "csv")


def test_formats_are_found_by_name_and_by_their_longest_suffix():
    assert (
        format_named("joints.csv").suffix == ".joints.csv" and format_named("mcap").media_type == "application/x-mcap"
    )
    with pytest.raises(ExportError) as e:
        format_named("xlsx")
    assert (
        e.value.format == "xlsx"
        and e.value.message == "unknown export format 'xlsx'; known formats: json, csv, joints.csv, mcap"
    )
    assert format_of_path("A/B.JOINTS.CSV").name == "joints.csv"
    with pytest.raises(ExportError) as e:
        format_of_path("walk.tar.gz")
    assert e.value.format == ".gz"
    assert (
        e.value.message
        == "cannot tell the export format of 'walk.tar.gz' from its suffix; known suffixes: .json, .csv, .joints.csv, .mcap"
    )


def test_a_support_polygon_is_a_closed_line_on_the_ground_living_from_its_start_to_its_end():
    from engine.export.mcap import LINE_LOOP, WORLD, _polygon_messages

    polygons = [
        {"t_start": 0.5, "t_end": 1.25, "vertices": [[0.0, 0.1], [0.2, 0.1], [0.2, -0.1]]},
        {"t_start": 2.0, "t_end": 1.5, "vertices": [[1, 2], [3, 4], [5, 6]]},  # an end before its start: no lifetime
    ]
    (s0, m0), (s1, m1) = _polygon_messages(polygons)
    assert (s0, s1) == (500_000_000, 2_000_000_000) and m0["deletions"] == []
    (e,) = m0["entities"]
    assert e["timestamp"] == {"sec": 0, "nsec": 500_000_000} and e["lifetime"] == {"sec": 0, "nsec": 750_000_000}
    assert e["frame_id"] == WORLD and e["id"] == "support_polygon" and not e["frame_locked"]
    (line,) = e["lines"]
    assert line["type"] == LINE_LOOP == 1  # foxglove.LineType's loop: the polygon closes
    assert line["pose"] == {
        "position": {"x": 0.0, "y": 0.0, "z": 0.0},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
    }
    assert line["points"] == [
        {"x": 0.0, "y": 0.1, "z": 0.0},
        {"x": 0.2, "y": 0.1, "z": 0.0},
        {"x": 0.2, "y": -0.1, "z": 0.0},
    ]
    assert line["thickness"] > 0.0 and line["color"]["a"] == 1.0 and line["colors"] == line["indices"] == []
    assert m1["entities"][0]["lifetime"] == {"sec": 0, "nsec": 0}
    assert all(isinstance(p["x"], float) for p in m1["entities"][0]["lines"][0]["points"])


def test_a_footstep_message_is_its_pose_at_its_touch_down():
    import math

    from engine.export.mcap import _footstep_messages

    steps = [
        {"side": "left", "x": 0.1, "y": 0.2, "yaw": 0.5, "lift_off": 1.0, "touch_down": 1.75},
        {"side": "right", "x": 0, "y": -1, "yaw": 0},  # the initial stance: no timing
    ]
    (s0, m0), (s1, m1) = _footstep_messages({"t": [0.0], "footsteps": steps})
    assert s0 == 1_750_000_000 and m0["timestamp"] == {"sec": 1, "nsec": 750_000_000} and m0["frame_id"] == "world"
    assert (m0["index"], m0["side"], m0["yaw"], m0["lift_off"], m0["touch_down"]) == (0, "left", 0.5, 1.0, 1.75)
    assert m0["pose"]["position"] == {"x": 0.1, "y": 0.2, "z": 0.0}
    assert m0["pose"]["orientation"] == pytest.approx({"x": 0.0, "y": 0.0, "z": math.sin(0.25), "w": math.cos(0.25)})
    assert s1 == 0 and (m1["index"], m1["lift_off"], m1["touch_down"]) == (1, 0.0, 0.0)
    assert isinstance(m1["pose"]["position"]["x"], float) and isinstance(m1["yaw"], float)
    with pytest.raises(ExportError) as e:
        _footstep_messages({"t": [0.0]})
    assert (e.value.format, e.value.part) == ("mcap", "footsteps")


def test_an_mcap_of_a_hand_made_pattern_keeps_each_sample_s_channels_in_order():
    """Log time order across channels, a sample's channels in the order they were registered (the sort
    is stable), the publish time the log time, and no channel for a part the pattern lacks."""
    import json

    from mcap.reader import make_reader

    from engine.export.mcap import pattern_mcap

    p = _pattern(
        zmp_reference=[[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]],
        zmp=[[0.0, 0.1], [0.1, 0.1], [0.2, 0.1]],
        footsteps=[{"side": "left", "x": 0.0, "y": 0.1, "yaw": 0.0, "touch_down": 0.005}],
        support_polygons=[],
        sampling_period=0.005,
    )
    reader = make_reader(io.BytesIO(pattern_mcap(p)))
    got = [
        (c.topic, m.log_time, m.publish_time, json.loads(m.data))
        for _, c, m in reader.iter_messages(log_time_order=False)
    ]
    assert [(topic, stamp) for topic, stamp, _, _ in got] == [
        ("/com", 0),
        ("/zmp/reference", 0),
        ("/zmp/model", 0),
        ("/com", 5_000_000),
        ("/zmp/reference", 5_000_000),
        ("/zmp/model", 5_000_000),
        ("/footsteps", 5_000_000),
        ("/com", 10_000_000),
        ("/zmp/reference", 10_000_000),
        ("/zmp/model", 10_000_000),
    ]
    assert all(pub == log for _, log, pub, _ in got)
    assert [b["pose"]["position"]["x"] for topic, _, _, b in got if topic == "/zmp/reference"] == [0.0, 0.1, 0.2]
    assert {c.topic for c in reader.get_summary().channels.values()} == {
        "/com",
        "/zmp/reference",
        "/zmp/model",
        "/footsteps",
    }
    meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    assert meta == {"quadgait": {"robot": "", "engine": "", "sampling_period": "0.005"}}


def test_the_parts_are_float_arrays_whatever_numbers_the_pattern_holds():
    """A pattern read back from JSON may hold integers (0 for 0.0): every export writes them as floats."""
    p = _pattern(joints={"names": ["a"], "q": [[0] * 8] * 3})
    _, q = joints(p, "mcap")
    assert q.dtype == np.float64
    assert samples({"t": [0, 1], "com": [[1, 2, 3]] * 2}, "com", "csv", 3).dtype == np.float64


def test_an_mcap_of_a_malformed_joint_trajectory_is_refused_as_the_mcap_s():
    from engine.export.mcap import FORMAT, pattern_mcap

    with pytest.raises(ExportError) as e:
        pattern_mcap(_pattern(joints={"names": ["a"], "q": [[0.0] * 7] * 3}))
    assert (e.value.format, e.value.part) == (FORMAT, "q") and FORMAT == "mcap"
