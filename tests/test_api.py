"""The REST API through fastapi's TestClient: every endpoint and every error class."""

from __future__ import annotations

import re
import time

import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings

API = "/api/v1"
WALK = {"engine": "cart_table", "walk": {"steps": 4, "stride": 0.2}}


def make_client(**kw) -> TestClient:
    kw.setdefault("pool", "thread")
    kw.setdefault("workers", 2)
    return TestClient(create_app(Settings(**kw)), raise_server_exceptions=False)


def qstate(client):
    return client.app.state.quadgait


# ----------------------------------------------------------------------------- walks


def test_walk_returns_the_pattern(client):
    r = client.post(f"{API}/walks", json=WALK)
    assert r.status_code == 200, r.text
    p = r.json()
    n = len(p["t"])
    assert p["engine"] == "cart_table" and p["robot"] == "talos"
    assert len(p["com"]) == n and len(p["zmp"]) == n and len(p["zmp_reference"]) == n
    assert len(p["footsteps"]) == 6 and p["metrics"]["support_margin_min"] > 0
    assert re.fullmatch(r"[0-9a-f]{32}", r.headers["x-request-id"])


def test_walk_equals_the_engine(client, talos):
    from engine.generate import generate
    from engine.planning.footsteps import plan_walk

    got = client.post(f"{API}/walks", json=WALK).json()
    robot = talos
    want = generate(plan_walk(robot.params, 4, 0.2), robot.params, "cart_table").to_json()
    assert got["com"] == want["com"] and got["zmp"] == want["zmp"] and got["footsteps"] == want["footsteps"]


def test_walk_with_footsteps_and_options(client):
    fs = [
        {"side": "right", "x": 0.0, "y": -0.085},
        {"side": "left", "x": 0.0, "y": 0.085},
        {"side": "right", "x": 0.2, "y": -0.085},
        {"side": "left", "x": 0.2, "y": 0.085},
    ]
    body = {
        "footsteps": fs,
        "engine": "cart_table",
        "options": {"qe": 2.0, "preview_horizon": 1.2},
        "timing": {"single_support": 0.7},
    }
    r = client.post(f"{API}/walks", json=body)
    assert r.status_code == 200, r.text
    assert r.json()["footsteps"][2]["touch_down"] == pytest.approx(1.6 + 0.7)


def test_default_engine_is_online1(client):
    r = client.post(f"{API}/walks", json={"walk": {"steps": 1}})
    assert r.status_code == 200
    assert r.json()["engine"] == "online1"


def test_include_flags_are_validated(client):
    r = client.post(f"{API}/walks", json={**WALK, "include": {"joints": "yes"}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "include", "joints"]
    r = client.post(f"{API}/walks", json={**WALK, "include": {"skeleton": True}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "include", "skeleton"]
    r = client.post(f"{API}/walks", json={**WALK, "walk": {"steps": 1}, "include": {"joints": True}})
    assert r.status_code == 200, r.text
    assert "joints" in r.json()


def test_footsteps_endpoint(client):
    r = client.post(f"{API}/footsteps", json={"walk": {"steps": 3, "stride": 0.1, "turn": 0.1}})
    assert r.status_code == 200, r.text
    d = r.json()
    assert len(d["footsteps"]) == 5 and d["n_samples"] == round(d["duration"] / d["sampling_period"]) + 1
    assert {"lift_off", "touch_down"} <= set(d["footsteps"][2]) and d["support_polygons"]


# ----------------------------------------------------------------------------- 422 / 404


@pytest.mark.parametrize(
    "body, loc",
    [
        ({"walk": {"steps": 4, "stride": 0.9}}, ["body", "footsteps", 2]),
        ({"walk": {"steps": 0}}, ["body", "walk", "steps"]),
        ({"walk": {"steps": 201}}, ["body", "walk", "steps"]),
        ({"walk": {"steps": "four"}}, ["body", "walk", "steps"]),
        ({"walk": {"steps": 2}, "timing": {"single_support": 0.8123}}, ["body", "timing", "single_support"]),
        ({"walk": {"steps": 2}, "sampling_period": 0.5}, ["body", "sampling_period"]),
        ({"walk": {"steps": 2}, "options": {"qe": -1.0}}, ["body", "options", "qe"]),
        ({"walk": {"steps": 2}, "options": {"preview_horizon": 4.0}}, ["body", "options", "preview_horizon"]),
        ({"walk": {"steps": 2}, "options": {"bogus": 1.0}}, ["body", "options", "bogus"]),
        ({"footsteps": [{"side": "left", "x": 0, "y": 0}]}, ["body", "footsteps"]),
        ({"footsteps": [{"side": "up", "x": 0, "y": 0}]}, ["body", "footsteps", 0, "side"]),
        (
            {"footsteps": [{"side": "right", "x": 0, "y": -0.085}, {"side": "right", "x": 0, "y": 0.085}]},
            ["body", "footsteps", 1, "side"],
        ),
        ({"walk": {"steps": 2}, "footsteps": []}, ["body"]),
        ({}, ["body"]),
        ({"walk": {"steps": 2}, "surprise": 1}, ["body", "surprise"]),
        ({"walk": {"steps": 2}, "robot": "../../etc/passwd"}, None),
    ],
)
def test_invalid_bodies_name_the_field(client, body, loc):
    r = client.post(f"{API}/walks", json=body)
    if loc is None:  # a path is not a robot name
        assert r.status_code == 404
        return
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert isinstance(detail, list) and detail[0]["loc"] == loc and detail[0]["msg"]


def test_nan_is_refused(client):
    r = client.post(
        f"{API}/walks", content=b'{"walk": {"steps": 2, "stride": NaN}}', headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "walk", "stride"]


def test_too_many_samples(client):
    with make_client(max_samples=500) as c:
        r = c.post(f"{API}/walks", json={"walk": {"steps": 10}})
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "walk", "steps"]


def test_limits_from_settings():
    with make_client(max_steps=3, max_preview_seconds=1.0) as c:
        r = c.post(f"{API}/walks", json={"walk": {"steps": 4}})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "walk", "steps"]
        fs = [
            {"side": "right" if i % 2 == 0 else "left", "x": 0.1 * (i // 2), "y": -0.085 if i % 2 == 0 else 0.085}
            for i in range(6)
        ]
        r = c.post(f"{API}/walks", json={"footsteps": fs})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "footsteps"]
        r = c.post(f"{API}/walks", json={"walk": {"steps": 2}, "options": {"preview_horizon": 1.5}})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "options", "preview_horizon"]


def test_unknown_engine_is_422_with_known_names(client):
    r = client.post(f"{API}/walks", json={"walk": {"steps": 2}, "engine": "warp_drive"})
    assert r.status_code == 422
    body = r.json()
    assert body["detail"][0]["loc"] == ["body", "engine"] and "cart_table" in body["known"]


def test_unknown_robot_is_404_with_known_names(client):
    r = client.post(f"{API}/walks", json={"walk": {"steps": 2}, "robot": "r2d2"})
    assert r.status_code == 404
    assert "talos" in r.json()["known"]
    assert client.get(f"{API}/robots/r2d2").status_code == 404
    assert client.post(f"{API}/footsteps", json={"walk": {"steps": 2}, "robot": "r2d2"}).status_code == 404


def test_body_too_large():
    with make_client(max_body_bytes=2000) as c:
        big = {"walk": {"steps": 2}, "options": {f"o{i}": 1.0 for i in range(200)}}
        r = c.post(f"{API}/walks", json=big)
    assert r.status_code == 413


def test_chunked_body_over_the_limit_is_413():
    """A body without Content-Length is counted as it arrives: past the limit it is refused, not parsed."""
    limit = 2000
    walk = b'{"engine": "cart_table", "walk": {"steps": 1}}'

    def chunked(size):  # valid JSON padded with spaces to ``size`` bytes, sent in pieces
        body = walk + b" " * (size - len(walk))
        return (body[i : i + 256] for i in range(0, size, 256))

    with make_client(max_body_bytes=limit) as c:
        headers = {"content-type": "application/json"}
        small = c.post(f"{API}/walks", content=chunked(limit - 100), headers=headers)
        big = c.post(f"{API}/walks", content=chunked(limit + limit // 4), headers=headers)
    assert "content-length" not in small.request.headers and small.request.headers["transfer-encoding"] == "chunked"
    assert small.status_code == 200, small.text
    assert big.status_code == 413 and str(limit) in big.json()["detail"]


# ----------------------------------------------------------------------------- 503 / 500


def test_queue_full_is_503_with_retry_after(client):
    pool = qstate(client).pool
    saved = pool.inflight
    pool.inflight = pool.queue_bound
    try:
        r = client.post(f"{API}/walks", json=WALK)
        assert r.status_code == 503 and int(r.headers["retry-after"]) >= 1
        r = client.post(f"{API}/jobs", json=WALK)
        assert r.status_code == 503 and "retry-after" in r.headers
        assert client.get(f"{API}/health").status_code == 200
    finally:
        pool.inflight = saved


def test_internal_error_is_500_with_request_id_and_no_traceback(client, monkeypatch, caplog):
    import app.api.walks as walks

    async def boom(*a, **k):
        raise RuntimeError("secret internals /etc/shadow")

    monkeypatch.setattr(walks, "prepare", boom)
    r = client.post(f"{API}/walks", json=WALK, headers={"x-request-id": "req-123"})
    assert r.status_code == 500
    body = r.json()
    assert body["request_id"] == "req-123" and r.headers["x-request-id"] == "req-123"
    assert "Traceback" not in r.text and "secret" not in r.text
    assert "req-123" in caplog.text


def test_worker_failure_is_500_with_request_id(client, monkeypatch):
    import importlib

    def boom(*a, **k):
        raise ZeroDivisionError("deep inside")

    # the module (engine.generate, the package's attribute, is the function: engine/__init__.py)
    monkeypatch.setattr(importlib.import_module("engine.generate"), "generate", boom)
    r = client.post(f"{API}/walks", json=WALK)
    assert r.status_code == 500 and re.fullmatch(r"[0-9a-f]{32}", r.json()["request_id"])
    assert "ZeroDivisionError" not in r.text and "Traceback" not in r.text


def test_robot_error_of_a_configured_file_is_503_with_the_reason(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text('name = "broken"\nurdf = "nowhere.urdf"\n')
    with make_client(robot_files=[bad]) as c:
        listed = {r["name"]: r for r in c.get(f"{API}/robots").json()}
        assert listed["broken"]["available"] is False and "nowhere.urdf" in listed["broken"]["reason"]
        r = c.post(f"{API}/walks", json={"walk": {"steps": 2}, "robot": "broken"})
        assert r.status_code == 503 and r.json()["robot"] == "broken" and "nowhere.urdf" in r.json()["reason"]
        assert str(tmp_path) not in r.text


# ----------------------------------------------------------------------------- jobs


def _wait(client, jid, states=("done", "failed", "cancelled"), timeout=20.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        s = client.get(f"{API}/jobs/{jid}").json()
        if s["state"] in states:
            return s
        time.sleep(0.02)
    raise AssertionError(f"job {jid} still {s['state']}")


def test_job_lifecycle(client):
    r = client.post(f"{API}/jobs", json=WALK)
    assert r.status_code == 202
    jid = r.json()["id"]
    s = _wait(client, jid)
    assert s["state"] == "done" and s["progress"] == 1.0
    res = client.get(f"{API}/jobs/{jid}/result")
    assert res.status_code == 200 and res.json()["com"] == client.post(f"{API}/walks", json=WALK).json()["com"]
    assert client.delete(f"{API}/jobs/{jid}").status_code == 200
    assert client.get(f"{API}/jobs/{jid}").status_code == 404


# the off-line engine stopped after one Gauss-Newton iteration: a ConvergenceError
NOT_CONVERGING = {"engine": "offline", "walk": {"steps": 2}, "options": {"max_iterations": 1, "tolerance": 1e-9}}


def test_offline_that_does_not_converge_is_a_422_convergence_error(client):
    r = client.post(f"{API}/walks", json=NOT_CONVERGING)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["detail"][0]["type"] == "convergence_error" and body["detail"][0]["loc"] == ["body"]
    assert body["iterations"] == 1 and body["residual"] > NOT_CONVERGING["options"]["tolerance"]


def test_failed_job_keeps_its_error(client):
    r = client.post(f"{API}/jobs", json=NOT_CONVERGING)
    assert r.status_code == 202
    jid = r.json()["id"]
    s = _wait(client, jid)
    assert s["state"] == "failed"
    want = client.post(f"{API}/walks", json=NOT_CONVERGING).json()  # the same error as the synchronous walk
    assert s["error"] == want and s["error"]["detail"][0]["type"] == "convergence_error"
    res = client.get(f"{API}/jobs/{jid}/result")
    assert res.status_code == 422 and res.json() == want
    # plan errors are caught before the job starts:
    assert client.post(f"{API}/jobs", json={"walk": {"steps": 2, "stride": 0.9}}).status_code == 422
    assert client.get(f"{API}/jobs/nope").status_code == 404
    assert client.get(f"{API}/jobs/nope/result").status_code == 404


def test_cancel_a_queued_job():
    with make_client(workers=1) as c:
        st = qstate(c)
        import threading

        gate = threading.Event()
        st.pool.executor.submit(gate.wait, 10)  # the only worker is busy
        try:
            jid = c.post(f"{API}/jobs", json=WALK).json()["id"]
            assert c.get(f"{API}/jobs/{jid}").json()["state"] == "queued"
            assert c.get(f"{API}/jobs/{jid}/result").status_code == 409
            r = c.delete(f"{API}/jobs/{jid}")
            assert r.status_code == 200 and r.json()["state"] == "cancelled"
        finally:
            gate.set()
        time.sleep(0.1)
        assert c.get(f"{API}/jobs/{jid}").json()["state"] == "cancelled"
        assert c.get(f"{API}/jobs/{jid}/result").status_code == 410
        assert st.pool.inflight == 0


def test_job_progress_and_cancel_of_a_running_iterative_engine(monkeypatch):
    """An engine that reports progress stops at its next report once its job is cancelled."""
    gen = __import__("importlib").import_module(
        "engine.generate"
    )  # the module (engine.generate, the attribute, is the function)

    started = []

    def slow(plan, robot, engine="cart_table", options=None, *, include=(), progress=None, **kw):
        for i in range(200):
            progress(i / 200, f"iteration {i}")
            started.append(i)
            time.sleep(0.01)
        raise AssertionError("not cancelled")

    monkeypatch.setattr(gen, "generate", slow)
    with make_client(workers=1) as c:
        jid = c.post(f"{API}/jobs", json=WALK).json()["id"]
        s = _wait(c, jid, ("running",))
        time.sleep(0.15)
        s = c.get(f"{API}/jobs/{jid}").json()
        assert s["state"] == "running" and 0 < s["progress"] < 1 and s["messages"][-1].startswith("iteration")
        c.delete(f"{API}/jobs/{jid}")
        n = len(started)
        time.sleep(0.15)
        assert len(started) <= n + 1


def test_job_results_expire_by_count_and_time():
    with make_client(job_max_results=2, job_ttl_seconds=0.5) as c:
        ids = [
            c.post(f"{API}/jobs", json={"walk": {"steps": 1}, "engine": "cart_table"}).json()["id"] for _ in range(3)
        ]
        for j in ids:  # a job may already have expired (ttl 0.5 s) when we look at it: that is a 404
            t0 = time.monotonic()
            while time.monotonic() - t0 < 20:
                r = c.get(f"{API}/jobs/{j}")
                if r.status_code == 404 or r.json()["state"] == "done":
                    break
                time.sleep(0.02)
            else:
                raise AssertionError(f"job {j} never finished")
        time.sleep(0.05)
        alive = [j for j in ids if c.get(f"{API}/jobs/{j}").status_code == 200]
        assert len(alive) <= 2
        time.sleep(0.6)
        assert all(c.get(f"{API}/jobs/{j}").status_code == 404 for j in ids)


# ----------------------------------------------------------------------------- robots, engines, health, docs


def test_robots(client):
    names = [r["name"] for r in client.get(f"{API}/robots").json()]
    assert names[0] == "talos"
    r = client.get(f"{API}/robots/talos")
    assert r.status_code == 200
    d = r.json()
    assert d["mass"] > 50 and 0.7 < d["com_height"] < 1.0 and d["sole"]["length"] > 0
    assert len(d["joint_names"]) > 10


def test_robot_says_whether_its_quadratic_model_is_identified(tmp_path):
    """``identified`` is what the engines will find in the service's model store (or shipped)."""
    from engine.models.store import ModelStore

    with make_client(model_dir=tmp_path) as c:
        qm = c.get(f"{API}/robots/talos").json()["quadratic_model"]
    found = ModelStore(tmp_path).active("talos", qm["sampling_period"], qm["com_height"])
    assert qm["identified"] is (found is not None)
    if found is None:
        assert qm["fit_report"] is None and qm["version"] is None
    else:
        assert (
            qm["fit_report"] == found.model.provenance
            and qm["n2"] == found.model.n2
            and qm["version"] == found.info.to_json()
        )


def test_urdf_and_meshes(client):
    r = client.get(f"{API}/robots/talos/urdf")
    assert r.status_code == 200 and "package://" not in r.text
    meshes = re.findall(r'<mesh[^>]*filename="([^"]+)"', r.text)
    assert meshes and all(m.startswith(f"{API}/robots/talos/meshes/") for m in meshes)
    m = client.get(meshes[0])
    assert m.status_code == 200 and len(m.content) > 1000


@pytest.mark.parametrize(
    "path",
    [
        "../../../../etc/passwd",
        "example-robot-data/../../../../../etc/passwd",
        "%2e%2e/%2e%2e/%2e%2e/etc/passwd",
        "..%2F..%2F..%2Fetc%2Fpasswd",
        "example-robot-data/robots/talos_data/robots/talos_reduced.urdf",  # not a mesh
        "/etc/passwd",
        "example-robot-data/robots/talos_data/meshes/missing.stl",
    ],
)
def test_mesh_route_serves_only_meshes_under_package_dirs(client, path):
    r = client.get(f"{API}/robots/talos/meshes/{path}")
    assert r.status_code == 404
    assert "root:" not in r.text


def test_engines(client):
    from engine.engines import ENGINES

    d = client.get(f"{API}/engines").json()
    assert [e["name"] for e in d] == list(ENGINES)
    ct = next(e for e in d if e["name"] == "cart_table")
    assert ct["options"] == {"qe": 1.0, "r": 1e-6, "preview_horizon": 1.6, "form": "eq21"} and ct["online"] is True
    assert sum(e["default"] for e in d) == 1


def test_health(client):
    r = client.get(f"{API}/health")
    assert r.status_code == 200 and r.json()["status"] == "ok"


def test_openapi_has_examples_for_every_body(client):
    spec = client.get("/openapi.json").json()
    for path, method in (("/api/v1/walks", "post"), ("/api/v1/jobs", "post"), ("/api/v1/footsteps", "post")):
        content = spec["paths"][path][method]["requestBody"]["content"]["application/json"]
        assert len(content["examples"]) >= 2
    assert client.get("/docs").status_code == 200


def test_openapi_examples_are_valid(client):
    spec = client.get("/openapi.json").json()
    for path in ("/api/v1/walks", "/api/v1/footsteps"):
        for name, ex in spec["paths"][path]["post"]["requestBody"]["content"]["application/json"]["examples"].items():
            r = client.post(path, json=ex["value"])
            assert r.status_code == 200 or (r.status_code == 422 and "include" in str(r.json())), (name, r.text[:300])


def test_cors_off_by_default_on_when_configured(client):
    r = client.options(f"{API}/walks", headers={"origin": "http://x.example", "access-control-request-method": "POST"})
    assert "access-control-allow-origin" not in r.headers
    with make_client(cors_origins=["http://x.example"]) as c:
        r = c.options(f"{API}/walks", headers={"origin": "http://x.example", "access-control-request-method": "POST"})
        assert r.headers["access-control-allow-origin"] == "http://x.example"


def test_settings_from_environment(monkeypatch):
    monkeypatch.setenv("QUADGAIT_PORT", "9001")
    monkeypatch.setenv("QUADGAIT_ROBOT_FILES", '["/srv/a.toml"]')
    monkeypatch.setenv("QUADGAIT_CORS_ORIGINS", '["http://a"]')
    s = Settings()
    assert s.port == 9001 and [str(p) for p in s.robot_files] == ["/srv/a.toml"] and s.cors_origins == ["http://a"]
    assert s.host == "127.0.0.1" and s.max_steps == 200


# ----------------------------------------------------------------------------- persistence


def test_jobs_persist_across_a_restart_and_running_ones_come_back_interrupted(tmp_path, monkeypatch):
    """Finished jobs keep their state and result for their TTL; a job running at the shutdown comes back failed: interrupted."""
    gen = __import__("importlib").import_module(
        "engine.generate"
    )  # the module (engine.generate, the attribute, is the function)

    release = __import__("threading").Event()
    real = gen.generate

    def held(plan, robot, engine="cart_table", options=None, *, include=(), progress=None, **kw):
        if len(plan.footsteps) > 6:  # the 6-step walk: reports progress until the test lets it go
            while not release.wait(0.01):
                progress(0.1, "held")
        return real(plan, robot, engine, options, include=include, progress=progress, **kw)

    monkeypatch.setattr(gen, "generate", held)
    settings = Settings(pool="thread", workers=2, state_dir=tmp_path / "state")
    with TestClient(create_app(settings)) as c:
        done = c.post(f"{API}/jobs", json=WALK).json()["id"]
        assert _wait(c, done)["state"] == "done"
        result = c.get(f"{API}/jobs/{done}/result").content
        running = c.post(f"{API}/jobs", json={**WALK, "walk": {"steps": 6}}).json()["id"]
        _wait(c, running, ("running",))
    release.set()
    assert (tmp_path / "state" / "jobs.sqlite").is_file()
    with TestClient(create_app(settings)) as c:
        s = c.get(f"{API}/jobs/{done}").json()
        assert s["state"] == "done" and c.get(f"{API}/jobs/{done}/result").content == result
        s = c.get(f"{API}/jobs/{running}").json()
        assert s["state"] == "failed" and s["error"]["reason"] == "interrupted"
        r = c.get(f"{API}/jobs/{running}/result")
        assert r.status_code == 503 and r.json()["reason"] == "interrupted"
        new = c.post(f"{API}/jobs", json=WALK).json()["id"]  # new jobs beside the old ones
        assert _wait(c, new)["state"] == "done"
        assert c.delete(f"{API}/jobs/{done}").status_code == 200
    with TestClient(create_app(settings)) as c:
        assert c.get(f"{API}/jobs/{done}").status_code == 404  # dropped stays dropped
        assert c.get(f"{API}/jobs/{new}").json()["state"] == "done"
    # past the TTL, a restart forgets them
    with TestClient(
        create_app(Settings(pool="thread", workers=1, state_dir=tmp_path / "state", job_ttl_seconds=1e-3))
    ) as c:
        assert c.get(f"{API}/jobs/{new}").status_code == 404


def test_a_job_found_unfinished_at_the_start_is_failed_as_interrupted(tmp_path):
    """As after a kill -9 of the service: the row says running; the next start says why it stopped."""
    from app.jobs import JobStore

    store = JobStore(600, 100, tmp_path / "jobs.sqlite")
    job = store.create("walk", "talos")
    store.progress(job.seq, 0.3, "working")
    # no finish, no close: the process died
    again = JobStore(600, 100, tmp_path / "jobs.sqlite")
    j = again.get(job.id)
    assert j.state == "failed" and j.error[0] == 503 and "while this job was running" in j.error[1]["detail"]
    assert again.create("walk").seq > job.seq


def test_strict_numbers_and_no_huge_name_echoed(client):
    """A number given as a string is refused everywhere (as an integer's is); a 100 KB option name is not echoed whole."""
    for body, loc in (
        (
            {"footsteps": [{"side": "right", "x": "0.2", "y": 0.0}, {"side": "left", "x": 0.0, "y": 0.2}]},
            ["body", "footsteps", 0, "x"],
        ),
        ({"walk": {"steps": 2, "stride": "0.2"}}, ["body", "walk", "stride"]),
        ({"walk": {"steps": "3"}}, ["body", "walk", "steps"]),
        ({"walk": {"steps": 2}, "sampling_period": "0.005"}, ["body", "sampling_period"]),
        ({"walk": {"steps": 2}, "timing": {"single_support": "0.8"}}, ["body", "timing", "single_support"]),
        ({"walk": {"steps": 2}, "footsteps": None}, ["body", "footsteps"]),  # exactly one of the two, and not null
    ):
        r = client.post(f"{API}/walks", json=body)
        assert r.status_code == 422 and loc in [d["loc"] for d in r.json()["detail"]], (body, r.text[:300])
    r = client.post(f"{API}/walks", json={"walk": {"steps": 2}, "options": {"q" * 100_000: 1}})
    assert r.status_code == 422 and len(r.content) < 2_000 and r.json()["detail"][0]["loc"][:2] == ["body", "options"]
