"""The viewer scene (viser, no browser), the /viewer/show route and the page served at /."""

from __future__ import annotations

import socket

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings

API = "/api/v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def client():
    with TestClient(create_app(Settings(pool="thread", workers=1, viewer_enabled=True, viewer_port=free_port())), raise_server_exceptions=False) as c:
        yield c


@pytest.fixture(scope="module")
def pattern(client):
    r = client.post(f"{API}/walks", json={"engine": "cart_table", "walk": {"steps": 3}, "include": {"joints": True, "multibody": True}})
    assert r.status_code == 200, r.text
    return r.json()


def test_page_is_served(client):
    r = client.get("/")
    assert r.status_code == 200 and "<canvas" in r.text and "app.js" in r.text
    assert client.get("/app.js").status_code == 200 and client.get("/style.css").status_code == 200
    assert client.get(f"{API}/health").status_code == 200  # the API still wins over the static mount


def test_show_and_frames(client, pattern):
    r = client.post(f"{API}/viewer/show", json=pattern)
    assert r.status_code == 200, r.text
    assert r.json()["robot"] is True and r.json()["footsteps"] == len(pattern["footsteps"])
    scene = client.app.state.viewer
    k = len(pattern["t"]) // 2
    handles = dict(scene._h)
    scene.set_frame(k)
    assert dict(scene._h) == handles  # updated, not re-added
    np.testing.assert_allclose(scene._h["/com/point"].position, pattern["com"][k], atol=1e-9)
    np.testing.assert_allclose(scene._h["/zmp/multibody"].position[:2], pattern["zmp_multibody"][k], atol=1e-9)
    np.testing.assert_allclose(scene._h["/robot"].position, pattern["joints"]["q"][k][:3], atol=1e-9)
    # the vectorized joint frames equal ViserUrdf.update_cfg's
    view = scene._arrays["robot"]
    fast = [(f.wxyz.copy(), f.position.copy()) for f in view._joint_frames]
    view.update_cfg(scene._arrays["cfg"][k])
    for (w1, p1), f in zip(fast, view._joint_frames):
        assert min(np.abs(w1 - f.wxyz).max(), np.abs(w1 + f.wxyz).max()) < 1e-6
        np.testing.assert_allclose(p1, f.position, atol=1e-6)
    scene.seek(1.0)
    assert abs(scene._arrays["t"][scene.k] - 1.0) < 0.006


def test_show_without_joints(client):
    p = client.post(f"{API}/walks", json={"engine": "cart_table", "walk": {"steps": 2}}).json()
    r = client.post(f"{API}/viewer/show", json=p)
    assert r.status_code == 200 and r.json()["robot"] is False


def test_show_rejects_a_non_pattern(client):
    assert client.post(f"{API}/viewer/show", json={"t": [0.0]}).status_code == 422


def test_viewer_off():
    with TestClient(create_app(Settings(pool="thread", workers=1))) as c:
        assert c.post(f"{API}/viewer/show", json={"t": [0.0]}).status_code == 409


def test_page_is_served_from_a_wheel_install(tmp_path):
    """The Docker image pip-installs the project non-editable: the page must come with the package.

    The wheel is built from exactly what the Dockerfile copies, unpacked, and imported with the
    repository off the path (cwd elsewhere, the unpacked wheel first on PYTHONPATH).
    """
    import os
    import shutil
    import subprocess
    import sys
    import zipfile
    from pathlib import Path

    from tests.test_docker_steps import ROOT, instructions

    src = tmp_path / "src"
    src.mkdir()
    for op, rest in instructions():
        if op != "COPY":
            continue
        *sources, _dest = rest.split()
        for pattern in sources:
            for p in ROOT.glob(pattern):
                dest = src / p.name
                if p.is_dir():
                    shutil.copytree(p, dest, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
                else:
                    shutil.copy2(p, dest)
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path / "dist"), str(src)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    (whl,) = (tmp_path / "dist").glob("quadgait-*.whl")
    names = zipfile.ZipFile(whl).namelist()
    for f in ("index.html", "app.js", "style.css"):
        assert f"app/static/{f}" in names, names
    site = tmp_path / "site"
    zipfile.ZipFile(whl).extractall(site)
    probe = (
        "import sys, app.main as m\n"
        "from fastapi.testclient import TestClient\n"
        f"assert str(m.STATIC_DIR).startswith({str(site)!r}), m.STATIC_DIR\n"
        "r = TestClient(m.create_app()).get('/')\n"
        "assert r.status_code == 200 and 'app.js' in r.text, r.status_code\n"
        "print('ok', m.STATIC_DIR)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and r.stdout.startswith("ok"), r.stdout + r.stderr[-2000:]
