"""The Dockerfile, checked without a Docker engine: its steps parsed, the robot pruning run on a copy."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]


def instructions() -> list[tuple[str, str]]:
    text = (ROOT / "Dockerfile").read_text()
    text = re.sub(r"\\\n", " ", text)
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def env() -> dict:
    out = {}
    for op, rest in instructions():
        if op == "ENV":
            for k, v in re.findall(r"(\w+)=(\S+)", rest):
                out[k] = v
    return out


def test_base_user_ports_healthcheck():
    """The base is chosen by the BASE build argument (default: Debian bookworm, whose Python is 3.11)."""
    ins = instructions()
    assert ins[0][0] == "ARG" and ins[0][1].startswith("BASE=debian:bookworm")
    assert ins[1] == ("FROM", "${BASE}")
    users = [r for op, r in ins if op == "USER"]
    assert users and users[-1] not in ("root", "0")
    expose = " ".join(r for op, r in ins if op == "EXPOSE").split()
    assert {"8000", "8080"} <= set(expose)
    hc = [r for op, r in ins if op == "HEALTHCHECK"]
    assert hc and "/api/v1/health" in hc[0]
    assert env()["QUADGAIT_HOST"] == "0.0.0.0"
    cmd = [r for op, r in ins if op == "CMD"][-1]
    assert "quadgait" in cmd and "serve" in cmd


def test_install_path_is_the_readme_one():
    """./dev: a venv and pip install of the project; the image: the same, non-editable."""
    runs = " ".join(r for op, r in instructions() if op == "RUN")
    assert "python3 -m venv /opt/venv" in runs and re.search(
        r"/opt/venv/bin/python -m pip install (--no-deps )?\.(\s|$)", runs
    )
    # the dependencies are installed from pyproject.toml's list before the code is copied
    assert "['project']['dependencies']" in runs and "pip check" in runs
    dev = (ROOT / "dev").read_text()
    assert "-m venv .venv" in dev and "pip install -q -e '.[test,bench]'" in dev
    copied = " ".join(r for op, r in instructions() if op == "COPY")
    for part in ("pyproject.toml", "engine", "app", "static"):
        assert part in copied
    # every package's source folder is copied (the page's, static/, is mapped by package-dir)
    import tomllib

    conf = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    for pkg in conf["packages"]:
        folder = conf.get("package-dir", {}).get(pkg, pkg.replace(".", "/"))
        assert folder.split("/")[0] in copied, pkg


def test_every_package_of_the_source_tree_is_installed():
    """The packages are listed in pyproject.toml (the page's mapping needs it): a new one must be too."""
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in ("engine", "app")
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found <= listed, sorted(found - listed)
    assert (ROOT / "static" / "index.html").is_file() and "app.static" in listed


def test_example_robot_data_path_matches_the_install():
    """ERD_DIR is where pip puts example-robot-data in a venv (as in this project's .venv)."""
    from engine.robots.registry import example_robot_data_dir

    here = example_robot_data_dir()
    suffix = here.as_posix().split("/lib/python3.11/site-packages/")[-1]
    assert env()["ERD_DIR"] == f"/opt/venv/lib/python3.11/site-packages/{suffix}"


def test_pruning_step_keeps_only_talos(tmp_path):
    from engine.robots.registry import example_robot_data_dir

    run = next(r for op, r in instructions() if op == "RUN" and "talos_data" in r and "find" in r)
    erd = tmp_path / "example-robot-data"
    src = example_robot_data_dir() / "robots" / "talos_data"
    for sub in ("robots", "srdf"):
        shutil.copytree(src / sub, erd / "robots" / "talos_data" / sub)
    (erd / "robots" / "talos_data" / "meshes").mkdir()
    for other in ("panda_description", "solo_description", "ur_description"):
        (erd / "robots" / other / "meshes").mkdir(parents=True)
        (erd / "robots" / other / "meshes" / "x.stl").write_bytes(b"solid x")
    (erd / "robots" / "stray_file.txt").write_text("x")
    r = subprocess.run(
        ["sh", "-c", run], env=dict(os.environ, ERD_DIR=str(erd)), capture_output=True, text=True, timeout=30
    )
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (erd / "robots").iterdir()) == ["talos_data"]
    assert (erd / "robots" / "talos_data" / "robots" / "talos_reduced.urdf").is_file()


def test_pruning_step_fails_loudly_without_talos(tmp_path):
    run = next(r for op, r in instructions() if op == "RUN" and "talos_data" in r and "find" in r)
    (tmp_path / "robots" / "panda_description").mkdir(parents=True)
    r = subprocess.run(
        ["sh", "-c", run], env=dict(os.environ, ERD_DIR=str(tmp_path)), capture_output=True, text=True, timeout=30
    )
    assert r.returncode != 0 and (tmp_path / "robots" / "panda_description").is_dir()


def test_system_libraries_the_wheels_need():
    """pinocchio's wheel links libgomp without carrying it; tests/docker/smoke.sh checks the rest with ldd."""
    apt = next(r for op, r in instructions() if op == "RUN" and "apt-get install" in r)
    assert {"python3", "python3-venv", "ca-certificates", "libgomp1"} <= set(apt.split())


def test_smoke_script_is_in_ci_behind_its_switch():
    ci = (ROOT / ".ci" / "run").read_text()
    assert "QUADGAIT_DOCKER_TEST" in ci and "tests/docker/smoke.sh" in ci
    for script in ("smoke.sh", "make_base.sh"):
        path = ROOT / "tests" / "docker" / script
        assert os.access(path, os.X_OK)
        r = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True, timeout=30)
        assert r.returncode == 0, r.stderr


def test_dockerignore_keeps_the_build_context_small():
    ignored = (ROOT / ".dockerignore").read_text().split()
    for p in (".venv/", ".git/", "**/__pycache__/"):
        assert p in ignored
    for needed in ("engine", "app", "pyproject.toml", "robots"):
        assert not any(i.rstrip("/") == needed for i in ignored)
