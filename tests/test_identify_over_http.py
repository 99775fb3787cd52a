"""A real identification over HTTP, nothing stubbed: the admin token, a new version beside the shipped model, promotion.

The smallest identification the API takes (4 random walks, and the held-out walks of every
family) runs through the service's job route on TALOS: a minute or more of the suite's time,
the one test that runs engine.identification end to end as a client reaches it (the others,
test_api_identify.py, replace it by a stand-in to test the service's side).
"""

from __future__ import annotations

import time

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from engine.engines import ENGINES
from engine.models import store

API = "/api/v1"
TOKEN = "real-admin-token"
ADMIN = {"Authorization": f"Bearer {TOKEN}"}
GUARD = 1800.0  # [s] a hang guard for the identification on a loaded machine, not a timing assertion
ENGINE = next((n for n, e in ENGINES.items() if getattr(e, "needs_model", False)), None)
WALK = {"engine": ENGINE, "walk": {"steps": 2}}


def wait_done(c: TestClient, jid: str) -> dict:
    deadline = time.monotonic() + GUARD
    while True:
        s = c.get(f"{API}/jobs/{jid}").json()
        if s["state"] in ("done", "failed", "cancelled"):
            return s
        assert time.monotonic() < deadline, f"identification still {s['state']} after {GUARD} s"
        time.sleep(0.5)


@pytest.mark.skipif(ENGINE is None, reason="no engine that needs the quadratic model is registered")
@pytest.mark.slow  # a real identification (4 walks): about 2 minutes
def test_a_real_identification_is_a_new_version_used_only_once_promoted(tmp_path):
    shipped_file = store.SHIPPED_DIR / store.shipped_filename("talos", 0.005)
    if not shipped_file.is_file():
        pytest.skip("no shipped TALOS model in this checkout")
    settings = Settings(
        pool="thread", workers=1, admin_token=TOKEN, model_dir=tmp_path / "models", state_dir=tmp_path / "state"
    )
    with TestClient(create_app(settings)) as c:
        before = c.post(f"{API}/walks", json=WALK).json()
        shipped = before["model"]
        assert shipped["shipped"] and shipped["version"].startswith("shipped:")

        body = {"kind": "identify", "robot": "talos", "plans": 4, "seed": 1}
        assert c.post(f"{API}/jobs", json=body).status_code == 401  # no token, no identification
        r = c.post(f"{API}/jobs", json=body, headers=ADMIN)
        assert r.status_code == 202, r.text
        status = wait_done(c, r.json()["id"])
        assert status["state"] == "done", status
        report = c.get(f"{API}/jobs/{r.json()['id']}/result").json()
        written = report["model_version"]
        assert written["version"] == "v1" and not written["shipped"] and report["dataset"]["plans"] == 4

        # written beside the shipped model, which stays in use
        listed = {m["version"]: m for m in c.get(f"{API}/models", params={"robot": "talos"}).json()["models"]}
        assert listed["v1"]["active"] is False and listed[shipped["version"]]["active"] is True
        assert {k: v for k, v in listed["v1"].items() if k != "active"} == written
        again = c.post(f"{API}/walks", json=WALK).json()
        assert again["model"] == shipped and again["zmp"] == before["zmp"]

        # promotion follows the held-out fit: refused unless v1 beats the shipped model, then forced
        beats = written["fit"]["held_out_ratio_rms"] < shipped["fit"]["held_out_ratio_rms"]
        r = c.post(f"{API}/models/talos/promote", json={"version": "v1"}, headers=ADMIN)
        assert r.status_code == (200 if beats else 409), r.text
        if not beats:
            assert "does not beat" in r.json()["detail"]
            r = c.post(f"{API}/models/talos/promote", json={"version": "v1", "force": True}, headers=ADMIN)
            assert r.status_code == 200 and r.json()["version"] == "v1"
        assert c.get(f"{API}/models").json()["history"]["talos"][-1]["forced"] is (not beats)
        # its class named: with none, the default is the class of the best held-out fit, which a forced
        # promotion of a worse model may hand to another class
        promoted = c.post(f"{API}/walks", json={**WALK, "model_class": written["model_class"]}).json()
        assert promoted["model"] == written and promoted["zmp"] != before["zmp"]  # another second block

        # rollback: the shipped model again, and the very same pattern
        assert c.post(f"{API}/models/talos/rollback", headers=ADMIN).json()["active"] == shipped
        assert c.post(f"{API}/walks", json=WALK).json()["zmp"] == before["zmp"]
    assert shipped_file.is_file()  # the shipped model is never overwritten
