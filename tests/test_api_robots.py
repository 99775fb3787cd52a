"""The service's robots: unavailable robots said so (never a 500), no server path in any answer,
the mesh route limited to what the URDF references, and no start-up without TALOS."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.robots import MESH_SUFFIXES, public_reason, referenced_files
from app.settings import Settings

API = "/api/v1"
ADMIN = "smoke-admin-token"  # identification over HTTP needs it
REPO = Path(__file__).resolve().parents[1]


def make_client(**kw) -> TestClient:
    kw.setdefault("pool", "thread")
    kw.setdefault("workers", 1)
    return TestClient(create_app(Settings(**kw)), raise_server_exceptions=False)


@pytest.fixture(scope="module")
def clone(tmp_path_factory):
    """A robots folder as in a clone without ../shared: hrp4c's file, its description absent."""
    data = tmp_path_factory.mktemp("clone") / "repo" / "robots"
    data.mkdir(parents=True)
    shutil.copy(REPO / "robots" / "hrp4c.toml", data / "hrp4c.toml")
    return data


@pytest.fixture(scope="module")
def client(clone):
    with make_client(data_dir=clone, admin_token=ADMIN) as c:
        yield c


def strings(obj):
    if isinstance(obj, str):
        yield obj
    elif isinstance(obj, dict):
        for k, v in obj.items():
            yield from strings(k)
            yield from strings(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from strings(v)


def server_paths(obj) -> list[str]:
    """Absolute file-system paths anywhere in a JSON answer (URLs of this API excepted)."""
    return [m for s in strings(obj) for m in re.findall(r"(?<![\w.:/])/[^\s'\"]+", s) if not m.startswith(API + "/")]


def test_a_robot_with_missing_files_is_listed_unavailable_with_the_reason(client, clone):
    listed = {r["name"]: r for r in client.get(f"{API}/robots").json()}
    assert listed["talos"]["available"] is True and "reason" not in listed["talos"]
    h = listed["hrp4c"]
    assert h["available"] is False
    # the reason names the URDF as the robot file does, relative to it
    assert (
        "../../shared/robots/hrp4c_description/urdf/HRP4Cmain.urdf" in h["reason"] and "does not exist" in h["reason"]
    )
    assert str(clone) not in json.dumps(listed)


@pytest.mark.parametrize(
    "method, path, body",
    [
        ("get", "/robots/hrp4c", None),
        ("get", "/robots/hrp4c/urdf", None),
        ("get", "/robots/hrp4c/meshes/hrp4c_description/meshes/HRP4Cmain/BODY_mesh.dae", None),
        ("post", "/walks", {"robot": "hrp4c", "engine": "cart_table", "walk": {"steps": 2}}),
        ("post", "/footsteps", {"robot": "hrp4c", "walk": {"steps": 2}}),
        ("post", "/jobs", {"robot": "hrp4c", "engine": "cart_table", "walk": {"steps": 2}}),
        ("post", "/jobs", {"kind": "identify", "robot": "hrp4c", "plans": 4}),
    ],
)
def test_every_route_of_an_unavailable_robot_is_503_saying_why(client, clone, method, path, body):
    auth = {"headers": {"Authorization": f"Bearer {ADMIN}"}} if body and body.get("kind") == "identify" else {}
    r = getattr(client, method)(API + path, **({"json": body} if body is not None else {}), **auth)
    assert r.status_code == 503, r.text
    d = r.json()
    assert d["robot"] == "hrp4c" and "unavailable" in d["detail"] and "HRP4Cmain.urdf" in d["reason"]
    assert "retry-after" not in r.headers  # missing files do not come back by waiting
    assert str(clone) not in r.text and not server_paths(d)


def test_the_stream_of_an_unavailable_robot_is_an_error_503(client, clone):
    with client.websocket_connect(f"{API}/walks/stream") as ws:
        ws.send_json({"robot": "hrp4c", "engine": "cart_table", "walk": {"steps": 2}})
        msg = ws.receive_json()
    assert (
        msg["type"] == "error"
        and msg["status"] == 503
        and msg["robot"] == "hrp4c"
        and "HRP4Cmain.urdf" in msg["reason"]
    )
    assert str(clone) not in str(msg)


def test_an_unknown_robot_is_still_404(client):
    assert client.get(f"{API}/robots/asimo").status_code == 404


def test_a_robot_file_that_fails_to_build_is_503_and_then_listed_unavailable(tmp_path):
    from engine.robots.registry import example_robot_data_dir

    urdf = example_robot_data_dir() / "robots" / "talos_data" / "robots" / "talos_reduced.urdf"
    bad = tmp_path / "nosole.toml"
    bad.write_text(
        f'name = "nosole"\nurdf = "{urdf}"\n[sole_frames]\nleft = "no_such_frame"\nright = "right_sole_link"\n[sole]\nlength = 0.2\nwidth = 0.1\n'
    )
    with make_client(robot_files=[bad]) as c:
        assert {r["name"]: r["available"] for r in c.get(f"{API}/robots").json()}["nosole"] is True  # its files exist
        r = c.get(f"{API}/robots/nosole")
        assert r.status_code == 503 and "no_such_frame" in r.json()["reason"]
        assert str(tmp_path) not in r.text and not server_paths(r.json())
        listed = {r["name"]: r for r in c.get(f"{API}/robots").json()}
        assert listed["nosole"]["available"] is False and "no_such_frame" in listed["nosole"]["reason"]


def test_no_robots_answer_shows_a_server_path(client):
    answers = [
        client.get(f"{API}/robots").json(),
        client.get(f"{API}/robots/talos").json(),
        client.get(f"{API}/robots/hrp4c").json(),
    ]
    for a in answers:
        assert server_paths(a) == [], a
    assert answers[1]["urdf"] == f"{API}/robots/talos/urdf"


def test_public_reason_writes_paths_as_the_robot_file_does(tmp_path):
    f = tmp_path / "robots" / "x.toml"
    msg = f"robot file {str(f)!r}: urdf {str(tmp_path / 'shared' / 'x.urdf')!r} does not exist"
    assert public_reason(msg, f) == "robot file 'x.toml': urdf '../shared/x.urdf' does not exist"


def test_the_mesh_route_serves_exactly_what_the_urdf_references(client):
    from engine.robots.registry import load_robot

    talos = load_robot("talos")
    refs = referenced_files(talos.urdf_path)
    served = sorted(refs)[0]
    r = client.get(f"{API}/robots/talos/meshes/{served}")
    assert r.status_code == 200 and len(r.content) > 1000
    # files under the same package folders that the URDF does not reference: other robots'
    # meshes, documentation images, TALOS meshes of other models
    base = talos.package_dirs[0]
    others = [
        p.relative_to(base).as_posix()
        for p in base.rglob("*")
        if p.is_file() and p.suffix.lower() in MESH_SUFFIXES and p.relative_to(base).as_posix() not in refs
    ]
    assert others, "the test needs an unreferenced mesh-like file under TALOS's package folder"
    picks = {o.split("/")[2] if o.count("/") > 2 else o: o for o in others}  # one per robot folder
    for rel in list(picks.values())[:10]:
        assert client.get(f"{API}/robots/talos/meshes/{rel}").status_code == 404, rel


def test_the_service_does_not_start_without_talos(monkeypatch):
    from engine.errors import RobotError
    from engine.robots import registry

    def broken(*a, **k):
        raise RobotError("TALOS needs the example-robot-data package", field="robot")

    # the registry is the one robot cache: empty it (for this test only) so that TALOS is loaded again
    monkeypatch.setattr(registry, "_CACHE", {})
    monkeypatch.setattr(registry, "example_robot_data_dir", broken)
    with pytest.raises(RobotError, match="example-robot-data"):
        with make_client():
            pass


def test_a_robot_is_built_once_per_process_and_shared():
    """The registry is the one robot cache: the catalog and the (thread) worker get its object."""
    from app import worker
    from app.robots import RobotCatalog
    from engine.robots.registry import load_robot, loaded

    talos = load_robot("talos")
    catalog = RobotCatalog([], None)
    assert loaded("talos") is talos and catalog.is_loaded("talos")
    assert catalog.get("talos") is talos
    assert worker._robot("talos", worker.Paths()) is talos
    assert not hasattr(catalog, "_cache") and not hasattr(worker, "_robots")


def test_the_catalog_lists_the_robots_folder_again_only_when_it_changes(tmp_path, monkeypatch):
    """Every request checks its robot name against the catalog's names: the folder is scanned
    once per change of its mtime (a robot file added, removed or renamed), not once per request."""
    import os

    import app.robots as robots

    scans = []
    real = robots.robot_names
    monkeypatch.setattr(robots, "robot_names", lambda **kw: scans.append(1) or real(**kw))
    catalog = robots.RobotCatalog([], tmp_path)
    first = catalog.names()
    assert "talos" in first and catalog.names() == first and catalog.names() == first and len(scans) == 1
    (tmp_path / "nao.toml").write_text("")
    os.utime(tmp_path, ns=(1, os.stat(tmp_path).st_mtime_ns + 1))  # a new mtime even on a coarse clock
    assert "nao" in catalog.names() and len(scans) == 2
    (tmp_path / "nao.toml").rename(tmp_path / "nao2.toml")
    os.utime(tmp_path, ns=(1, os.stat(tmp_path).st_mtime_ns + 1))
    names = catalog.names()
    assert "nao" not in names and "nao2" in names and len(scans) == 3
