"""The command line: ``quadgait walk`` writes the pattern; bad input is one clear line."""

import json

from app.cli import main


def test_walk_writes_the_pattern(tmp_path, capsys):
    out = tmp_path / "w.json"
    assert main(["walk", "--steps", "4", "--stride", "0.15", "--no-wholebody", "--out", str(out)]) == 0
    p = json.loads(out.read_text())
    assert p["engine"] == "online1" and p["robot"] == "talos"
    assert len(p["footsteps"]) == 6
    assert "ZMP error max" in capsys.readouterr().out


def test_walk_from_a_footstep_file(tmp_path):
    steps = [
        {"side": "right", "x": 0, "y": -0.085},
        {"side": "left", "x": 0, "y": 0.085},
        {"side": "right", "x": 0.2, "y": -0.085},
    ]
    f = tmp_path / "f.json"
    f.write_text(json.dumps({"footsteps": steps}))
    out = tmp_path / "w.json"
    assert main(["walk", "--footsteps", str(f), "--no-wholebody", "--out", str(out)]) == 0
    assert [s["x"] for s in json.loads(out.read_text())["footsteps"]] == [0, 0, 0.2]


def test_errors_are_one_line_and_non_zero(tmp_path, capsys):
    steps = [{"side": "right", "x": 0, "y": -0.085}, {"side": "right", "x": 0.2, "y": -0.085}]
    f = tmp_path / "f.json"
    f.write_text(json.dumps(steps))
    assert main(["walk", "--footsteps", str(f), "--no-wholebody", "--out", str(tmp_path / "w.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "alternate" in err and "footsteps[1]" in err
    assert main(["walk", "--steps", "0", "--no-wholebody", "--out", "-"]) == 2
    assert main(["walk", "--robot", "nao", "--no-wholebody", "--out", "-"]) == 2
    assert "known robots" in capsys.readouterr().err
