"""What every test shares: the service's folders are temporary, never the user's; no 3-D viewer unless asked;
one default service and one TALOS for the whole session.

The model store's folder and the service's data folder (jobs.sqlite) come from
``QUADGAIT_MODEL_DIR`` / ``QUADGAIT_STATE_DIR`` when a test's Settings do not name them: a
session-wide temporary pair (for module-scoped apps), and a fresh data folder per test, so
that no test sees another's persisted jobs. Every test's service starts without the 3-D viewer
unless the test asks for it (``viewer_enabled=True``): a viser server per app would take ports
and threads the test does not use.

Shared, session-scoped (built once, ~1 s each): ``client``, a TestClient of the default service
(a thread pool of two workers), for tests that only send it requests: a test that changes
the app (monkeypatches its pool, its settings), needs other settings or asserts the progress
of a thread-pool task (app.worker's progress queue is a module global that the last thread-pool
app started takes over) builds its own; and
``talos``, the built-in robot (the registry caches it per process: the fixture names it); and
``g1_derived``, the Unitree G1 as ``robot init`` derives it (``(Derived, path of its file)``;
deriving reads the URDF and its meshes, seconds each time).
A module that defines its own ``client`` fixture overrides this one.

Markers: ``slow`` (pyproject.toml) marks the tests that take many seconds each;
``./dev test -m "not slow"`` skips them while iterating, ``.ci/run`` runs everything.
"""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("QUADGAIT_VIEWER_ENABLED", "false")


@pytest.fixture(scope="session", autouse=True)
def _service_folders(tmp_path_factory):
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("QUADGAIT_MODEL_DIR", str(tmp_path_factory.mktemp("models")))
        mp.setenv("QUADGAIT_STATE_DIR", str(tmp_path_factory.mktemp("state")))
        yield


@pytest.fixture(autouse=True)
def _job_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("QUADGAIT_STATE_DIR", str(tmp_path / "state"))


@pytest.fixture(scope="session")
def client(_service_folders, tmp_path_factory):
    """The default service, shared by the session (its own data folder: no test's persisted jobs)."""
    from fastapi.testclient import TestClient

    from app.main import create_app
    from app.settings import Settings

    settings = Settings(pool="thread", workers=2, state_dir=tmp_path_factory.mktemp("shared-state"))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


@pytest.fixture(scope="session")
def talos():
    """The built-in TALOS (engine.robots.registry.load_robot)."""
    from engine.robots.registry import load_robot

    return load_robot("talos")


@pytest.fixture(scope="session")
def g1_derived(tmp_path_factory):
    """The G1 derived from example-robot-data's URDF and its robot file: ``(Derived, Path)``."""
    from engine.robots.derive import derive_robot
    from tests.g1 import G1_URDF

    out = tmp_path_factory.mktemp("g1") / "g1.toml"
    derived = derive_robot(G1_URDF, name="g1")
    out.write_text(derived.to_toml(out))
    return derived, out
