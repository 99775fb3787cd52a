"""A walk job's result in parts (issue 13: the workspace's plots before the whole body): the engine's
pattern as soon as the engine is done (GET /jobs/{id}/result?part=pattern), a held status request
(GET /jobs/{id}?wait=&until=) instead of a poll loop, and the result without its heavy parts (?exclude=).

The worker is held at two gates (a thread pool: the same process), so that each state is seen for sure:
before the pattern is sent, and between the pattern and the whole body.
"""

from __future__ import annotations

import threading

import pytest

API = "/api/v1"
WALK = {"walk": {"steps": 2}, "engine": "cart_table", "include": {"joints": True, "multibody": True}}


@pytest.fixture
def gates(monkeypatch):
    """(pattern gate, whole-body gate): the worker waits at each until the test opens it."""
    import app.worker as worker
    import engine.wholebody.pipeline as pipeline

    before_pattern, before_body = threading.Event(), threading.Event()
    send_pattern, add_wholebody = worker._send_pattern, pipeline.add_wholebody

    def held_sender(seq):
        send = send_pattern(seq)

        def held(pattern):
            assert before_pattern.wait(20)
            send(pattern)

        return None if send is None else held

    def held_body(*args, **kw):
        assert before_body.wait(20)
        return add_wholebody(*args, **kw)

    monkeypatch.setattr(worker, "_send_pattern", held_sender)
    monkeypatch.setattr(pipeline, "add_wholebody", held_body)
    yield before_pattern, before_body
    before_pattern.set()
    before_body.set()


def test_the_pattern_comes_before_the_whole_body_and_equals_the_results(client, gates):
    before_pattern, before_body = gates
    jid = client.post(f"{API}/jobs", json=WALK).json()["id"]
    # held: the engine's pattern is not there yet, and waiting for it answers when the wait is over
    s = client.get(f"{API}/jobs/{jid}", params={"wait": 0.2, "until": "pattern"}).json()
    assert s["state"] in ("queued", "running") and s["parts"] == []
    r = client.get(f"{API}/jobs/{jid}/result", params={"part": "pattern"})
    assert r.status_code == 409 and "not ready" in r.json()["detail"]
    before_pattern.set()
    s = client.get(f"{API}/jobs/{jid}", params={"wait": 10, "until": "pattern"}).json()
    assert s["state"] == "running" and s["parts"] == ["pattern"]
    part = client.get(f"{API}/jobs/{jid}/result", params={"part": "pattern"})
    assert part.status_code == 200
    p = part.json()
    assert "joints" not in p and "zmp_multibody" not in p and len(p["com"]) == len(p["t"]) > 0
    # the whole body not done: the job's result itself is still refused
    assert client.get(f"{API}/jobs/{jid}/result").status_code == 409
    before_body.set()
    s = client.get(f"{API}/jobs/{jid}", params={"wait": 10}).json()
    assert s["state"] == "done" and s["parts"] == []
    full = client.get(f"{API}/jobs/{jid}/result").json()
    assert "joints" in full and "zmp_multibody" in full
    # the same engine output: the whole body only adds to it
    for key in ("t", "com", "zmp", "zmp_reference", "footsteps", "support_polygons"):
        assert full[key] == p[key], key
    # so a reader that has the part (the workspace page) fetches only what the whole body adds: the part and
    # that, merged, are the result without its heavy parts
    heavy = "joints,yaw_moment,yaw_moment_capacity"
    slim = client.get(f"{API}/jobs/{jid}/result", params={"exclude": heavy + ",t,com,zmp,zmp_reference"})
    assert slim.status_code == 200 and "t" not in slim.json() and "zmp_multibody" in slim.json()
    assert {**p, **slim.json()} == {k: v for k, v in full.items() if k not in heavy.split(",")}
    # a finished job's part=pattern is its result
    assert client.get(f"{API}/jobs/{jid}/result", params={"part": "pattern"}).json()["joints"] == full["joints"]


def test_a_walk_without_the_whole_body_sends_no_part(client, gates):
    before_pattern, _ = gates
    jid = client.post(f"{API}/jobs", json={**WALK, "include": {}}).json()["id"]
    s = client.get(f"{API}/jobs/{jid}", params={"wait": 10}).json()
    assert s["state"] == "done" and s["parts"] == []
    assert not before_pattern.is_set()  # it never waited at the gate: no pattern was sent ahead


def test_the_result_without_its_heavy_parts(client):
    jid = client.post(f"{API}/jobs", json=WALK).json()["id"]
    assert client.get(f"{API}/jobs/{jid}", params={"wait": 10}).json()["state"] == "done"
    full = client.get(f"{API}/jobs/{jid}/result").json()
    r = client.get(f"{API}/jobs/{jid}/result", params={"exclude": "joints,yaw_moment,yaw_moment_capacity"})
    assert r.status_code == 200
    light = r.json()
    assert set(full) - set(light) == {"joints", "yaw_moment", "yaw_moment_capacity"}
    assert all(light[k] == full[k] for k in light)
    assert len(r.content) < len(client.get(f"{API}/jobs/{jid}/result").content) / 2


@pytest.mark.parametrize(
    "params, loc",
    [
        ({"exclude": "joints,bones"}, ["query", "exclude"]),
        ({"part": "joints"}, ["query", "part"]),
    ],
)
def test_unknown_parts_are_422_naming_the_parameter(client, params, loc):
    jid = client.post(f"{API}/jobs", json={**WALK, "include": {}}).json()["id"]
    r = client.get(f"{API}/jobs/{jid}/result", params=params)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == loc
    if "exclude" in params:
        assert "'bones'" in r.json()["detail"][0]["msg"]


@pytest.mark.parametrize("params", [{"wait": -1}, {"wait": 11}, {"until": "joints"}])
def test_a_wait_out_of_bounds_is_422(client, params):
    jid = client.post(f"{API}/jobs", json={**WALK, "include": {}}).json()["id"]
    r = client.get(f"{API}/jobs/{jid}", params=params)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"][:2] == ["query", next(iter(params))]


def test_the_pools_reader_hands_a_part_to_its_job_not_to_a_tasks_own_listener():
    """(PART, seq, bytes) on the progress queue goes to on_part; a task with its own progress listener
    (a stream's, whose token is no job's seq) keeps its part to itself."""
    import time

    from app import worker
    from app.pool import WorkerPool

    got: list = []
    pool = WorkerPool("thread", 1, queue_bound=2, on_part=lambda seq, data: got.append((seq, data)))
    pool.start()
    try:
        hold = threading.Event()
        fut = pool.submit_task(hold.wait, 5, token=7, on_progress=lambda *a: None)
        pool.progress_queue.put((worker.PART, 7, b"{}"))  # the listener's token: dropped
        pool.progress_queue.put((worker.PART, 3, b'{"t": [0]}'))
        deadline = time.monotonic() + 5
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got == [(3, b'{"t": [0]}')]
        hold.set()
        fut.result(5)
    finally:
        pool.shutdown()
