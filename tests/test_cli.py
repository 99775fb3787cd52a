"""The command line: ``quadgait walk`` writes the pattern; bad input is one clear line."""

import json

import pytest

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


@pytest.mark.slow  # two fresh interpreters that load the service and numpy
def test_blas_threads_are_set_where_the_process_starts_not_on_import(tmp_path):
    """Importing app.cli (or app.worker) leaves the BLAS alone; ``main`` limits it, unless the environment says otherwise."""
    import os
    import subprocess
    import sys

    from app.blas import VARIABLES

    env = {k: v for k, v in os.environ.items() if k not in VARIABLES}
    probe = (
        "import os, app.cli, app.worker; before = [v for v in {vs} if v in os.environ]; "
        "app.cli.main(['model', 'list', '--model-dir', {out!r}]); import numpy, scipy.linalg; "
        "from threadpoolctl import threadpool_info; "
        "print(before, [os.environ.get(v) for v in {vs}], sorted({{i['num_threads'] for i in threadpool_info()}}))"
    ).format(vs=VARIABLES, out=str(tmp_path / "models"))
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == "[] ['1', '1', '1'] [1]"
    env["OPENBLAS_NUM_THREADS"] = "3"  # told otherwise: left as it is
    out = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1].startswith("['OPENBLAS_NUM_THREADS'] ['3', None, None]")
