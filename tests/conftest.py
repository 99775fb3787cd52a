"""What every test shares: the service's folders are temporary, never the user's; no 3-D viewer unless asked.

The model store's folder and the service's data folder (jobs.sqlite) come from
``QUADGAIT_MODEL_DIR`` / ``QUADGAIT_STATE_DIR`` when a test's Settings do not name them: a
session-wide temporary pair (for module-scoped apps), and a fresh data folder per test, so
that no test sees another's persisted jobs. Every test's service starts without the 3-D viewer
unless the test asks for it (``viewer_enabled=True``): a viser server per app would take ports
and threads the test does not use.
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
