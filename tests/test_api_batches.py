"""POST /api/v1/batches: a batch job (progress, cancel, its listing) writing the engine's Parquet data set."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from engine.batch.dataset import open_dataset


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    settings = Settings(pool="thread", workers=2, state_dir=tmp_path_factory.mktemp("batch-state"))
    with TestClient(create_app(settings), raise_server_exceptions=False) as c:
        yield c


def wait_for(client, job_id: str, states=("done", "failed", "cancelled"), timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = client.get(f"/api/v1/jobs/{job_id}").json()
        if s["state"] in states:
            return s
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} still {s['state']} after {timeout} s")


@pytest.mark.parametrize(
    "body, loc",
    [
        ({"generate": {"count": 0}}, ["body", "generate", "count"]),
        ({"generate": {"count": 3, "colour": 1}}, ["body", "generate", "colour"]),
        ({"walks": [{"walk": {"steps": 2}}, {"walk": {"steps": "x"}}]}, ["body", "walks", 1, "walk", "steps"]),
        # the engine's checks (engine names, a range's ends, one robot), named as the pydantic ones are
        ({"generate": {"count": 3}, "engines": ["cart_table", "nope"]}, ["body", "engines", 1]),
        (
            {"generate": {"count": 3, "families": [{"name": "f", "stride": [0.3, 0.1]}]}},
            ["body", "generate", "families", 0, "stride"],
        ),
        ({"walks": [{"walk": {"steps": 2}, "robot": "hrp4c"}]}, ["body", "walks", 0, "robot"]),
    ],
)
def test_a_bad_batch_is_422_naming_the_field(client, body, loc):
    r = client.post("/api/v1/batches", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == loc


def test_a_batch_job_writes_its_data_set_and_lists_it(client):
    body = {"generate": {"count": 5, "seed": 1}, "engines": ["cart_table", "online1"]}
    r = client.post("/api/v1/batches", json=body)
    assert r.status_code == 202, r.text
    created = r.json()
    assert created["kind"] == "batch"
    s = wait_for(client, created["id"])
    assert s["state"] == "done" and s["progress"] == 1.0, s
    listing = client.get(created["result_url"]).json()
    assert (listing["rows"], listing["done"], listing["computed"], listing["failed"]) == (10, 10, 10, 0)
    assert listing["by_engine"] == {"cart_table": 5, "online1": 5}
    assert sum(f["rows"] for f in listing["files"]) == 10
    table = open_dataset(listing["out"]).to_table(columns=["row", "engine", "verdict"])
    assert sorted(table.column("row").to_pylist()) == list(range(10))
    assert all((Path(listing["out"]) / f["path"]).is_file() for f in listing["files"])


def test_a_cancelled_batch_stops_and_keeps_its_rows(client):
    # 1000 rows: many seconds of walks on two workers (the cancel lands mid-batch), 1 s to draw the plans up front
    r = client.post("/api/v1/batches", json={"generate": {"count": 1000, "seed": 2}, "engines": ["cart_table"]})
    assert r.status_code == 202, r.text
    job = r.json()["id"]
    deadline = time.monotonic() + 120
    while client.get(f"/api/v1/jobs/{job}").json()["progress"] <= 0.0:
        assert time.monotonic() < deadline, "the batch never progressed"
        time.sleep(0.05)
    assert client.delete(f"/api/v1/jobs/{job}").json()["state"] == "cancelled"
    assert client.get(f"/api/v1/jobs/{job}/result").status_code == 410
    from app.api.batches import batch_folder

    folder = batch_folder(client.app.state.settings, job)
    # the worker stops at its next row: its task ends and gives its pool slot back (this module's
    # only job in flight), well before the 1000 rows would be done
    pool = client.app.state.quadgait.pool
    while pool.inflight:
        assert time.monotonic() < deadline, "the cancelled batch's worker never stopped"
        time.sleep(0.02)
    from engine.batch.dataset import BatchDataset

    kept = len(BatchDataset(folder).recover())
    assert 0 < kept < 1000
