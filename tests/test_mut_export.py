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
