"""Identification through the service: the model status of GET /robots/{name}, identification jobs, first use, protection.

No test runs a real identification (minutes): ``engine.identification.run.identify`` is replaced by
a stand-in that reports progress like the real one and writes a small valid model version into
the store it is given, so that what is checked is the service's side: where the model goes, what
the engines then find, the admin token, promotion, the job lifecycle, cancellation, one
identification per robot, and a walk job that identifies a robot without any model first.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.models import identification_period
from app.settings import Settings
from engine.engines import ENGINES
from engine.models import store
from engine.models.quadratic import QuadraticSystem
from test_api import _wait as wait  # tests/ is on sys.path under pytest
from test_api import qstate

API = "/api/v1"
TOKEN = "s3cret-admin"
ADMIN = {"Authorization": f"Bearer {TOKEN}"}
QUADRATIC_ENGINES = [n for n, e in ENGINES.items() if e.needs_model]
needs_quadratic_engine = pytest.mark.skipif(
    not QUADRATIC_ENGINES, reason="no engine that needs the quadratic model is registered"
)


def small_model(com_height: float, provenance: dict, sampling_period: float | None = None) -> QuadraticSystem:
    """A valid quadratic system (stable A2, small second block) standing in for an identified one (drawn from its report's seed)."""
    rng = np.random.default_rng((provenance.get("dataset") or {}).get("seed", 0))
    n2 = 2
    return QuadraticSystem(
        com_height,
        identification_period() if sampling_period is None else sampling_period,
        A2=np.diag([0.5, 0.8]),
        B2=1e-6 * rng.standard_normal((n2, 12)),
        C2=1e-3 * rng.standard_normal((2, n2)),
        E2=1e-6 * rng.standard_normal((n2, 5)),
        frame="stance_foot",  # the class the engines use: stance-foot frame with the feet input
        provenance=provenance,
    )


def fake_report(robot: str, com_height: float, plans: int = 4, seed: int = 0, ratio: float = 0.5) -> dict:
    """A fit report as identify writes it, for small_model's class, with held-out RMS ratio ``ratio``."""
    held = {"ratio_rms": ratio, "quadratic_rms": 0.01 * ratio, "cart_table_rms": 0.01}
    return {
        "robot": robot,
        "sampling_period": identification_period(),
        "com_height": com_height,
        "dataset": {"plans": plans, "seed": seed},
        "shipped": {"frame": "stance_foot", "feet_input": True, "n2": 2, "held_out": held},
    }


class FakeIdentify:
    """Stands in for engine.identification.run.identify: progress per walk, then the model file.

    ``gate`` (when set up) holds it after its first report, so that tests can look at a running
    identification; it then reports again, where a cancelled job stops.
    """

    def __init__(
        self, fail: Exception | None = None, hold: bool = False, walk_seconds: float = 0.0, ratio: float = 0.5
    ) -> None:
        self.ratio = ratio  # the held-out RMS ratio its report gives
        self.calls: list[dict] = []
        self.reports = 0
        self.fail = fail
        self.gate = threading.Event() if hold else None
        self.walk_seconds = walk_seconds

    def __call__(self, robot, n_plans=40, seed=0, store=None, progress=None, **kw):
        self.calls.append({"robot": robot.name, "n_plans": n_plans, "seed": seed, "store": str(store.root)})
        say = progress or (lambda f, m: None)
        say(0.0, "fit data: walk 0")
        self.reports += 1
        if self.gate is not None:
            assert self.gate.wait(20), "the test never opened the gate"
        for i in range(n_plans):
            time.sleep(self.walk_seconds)
            say(0.9 * (i + 1) / n_plans, f"fit data: walk {i + 1}/{n_plans}")
            self.reports += 1
        if self.fail is not None:
            raise self.fail
        report = fake_report(robot.name, robot.params.com_height, n_plans, seed, self.ratio)
        info = store.write(small_model(robot.params.com_height, report), report, robot.name)
        say(1.0, "done")
        return {**report, "model_version": info.to_json()}


@pytest.fixture
def env(tmp_path, monkeypatch):
    """An empty model folder, and no shipped models: every robot starts unidentified."""
    import engine.identification.run as run

    shipped = tmp_path / "shipped"
    shipped.mkdir()
    monkeypatch.setattr(store, "SHIPPED_DIR", shipped)
    fake = FakeIdentify()
    monkeypatch.setattr(run, "identify", fake)
    return {"models": tmp_path / "models", "fake": fake, "monkeypatch": monkeypatch, "run": run}


def client_for(env, **kw) -> TestClient:
    kw.setdefault("pool", "thread")
    kw.setdefault("workers", 2)
    kw.setdefault("admin_token", TOKEN)
    return TestClient(create_app(Settings(model_dir=env["models"], **kw)), raise_server_exceptions=False)


def wait_until(cond, timeout: float = 20.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert time.monotonic() - t0 < timeout, "condition never met"
        time.sleep(0.02)


def talos_params():
    from engine.robots.registry import load_robot

    return load_robot("talos").params


# ----------------------------------------------------------------------------- status


def test_status_follows_the_model_store(env):
    params = talos_params()
    ts = identification_period()
    with client_for(env) as c:
        q = c.get(f"{API}/robots/talos").json()["quadratic_model"]
        assert q["identified"] is False and q["fit_report"] is None and q["version"] is None
        assert q["sampling_period"] == ts and q["com_height"] == params.com_height

        models = store.ModelStore(env["models"])
        report = fake_report(params.name, params.com_height, 7, 3)
        v1 = models.write(small_model(params.com_height, report), report)
        q = c.get(f"{API}/robots/talos").json()["quadratic_model"]
        assert (
            q["identified"] is True
            and q["fit_report"] == report
            and q["version"]["version"] == v1.version == "v1"
            and q["n2"] == 2
        )
        assert "file" not in q and str(env["models"]) not in str(q)  # no server path

        # a model of another CoM height is not this robot's: the engines would not use it either
        models.write(small_model(params.com_height + 0.05, report), report)
        assert c.get(f"{API}/robots/talos").json()["quadratic_model"]["version"]["version"] == "v1"

        (env["models"] / "active.json").write_text("{not json")
        r = c.get(f"{API}/robots/talos")
        assert (
            r.status_code == 200
            and r.json()["quadratic_model"]["identified"] is False
            and "error" in r.json()["quadratic_model"]
        )


def test_status_of_the_shipped_model(tmp_path):
    shipped = store.SHIPPED_DIR / store.shipped_filename("talos", identification_period())
    if not shipped.is_file():
        pytest.skip("no shipped TALOS model in this checkout")
    with TestClient(create_app(Settings(pool="thread", workers=1, model_dir=tmp_path))) as c:
        q = c.get(f"{API}/robots/talos").json()["quadratic_model"]
    assert q["identified"] is True and q["version"]["version"] == "shipped:ts5000" and q["version"]["shipped"]
    assert q["fit_report"] == QuadraticSystem.load(shipped).provenance


def test_the_model_dir_setting_is_the_services_store(env, monkeypatch):
    monkeypatch.setenv("QUADGAIT_MODEL_DIR", "/somewhere/else")
    assert Settings().model_dir == __import__("pathlib").Path("/somewhere/else")
    with client_for(env) as c:
        assert qstate(c).models.root == env["models"]
        assert (
            os.environ["QUADGAIT_MODEL_DIR"] == "/somewhere/else"
        )  # given to the workers, not through the environment


# ----------------------------------------------------------------------------- identification jobs


def test_identification_job_lifecycle(env):
    fake = FakeIdentify(hold=True)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    with client_for(env) as c:
        r = c.post(f"{API}/jobs", json={"kind": "identify", "robot": "talos", "plans": 5, "seed": 2}, headers=ADMIN)
        assert r.status_code == 202, r.text
        created = r.json()
        assert created["kind"] == "identify"
        wait_until(lambda: "fit data: walk 0" in c.get(created["status_url"]).json()["messages"])
        s = c.get(created["status_url"]).json()
        assert s["state"] == "running" and s["progress"] < 1 and "5 random walks (seed 2)" in s["messages"][0]
        assert c.get(created["result_url"]).status_code == 409
        fake.gate.set()
        s = wait(c, created["id"])
        assert s["state"] == "done" and s["progress"] == 1.0 and s["kind"] == "identify" and s["robot"] == "talos"
        r = c.get(created["result_url"])
        report = r.json()
        assert report["dataset"] == {"plans": 5, "seed": 2}
        assert fake.calls == [{"robot": "talos", "n_plans": 5, "seed": 2, "store": str(env["models"])}]
        assert (
            report["model_version"]["version"] == "v1" and str(env["models"]) not in r.text
        )  # a version, no server path
        q = c.get(f"{API}/robots/talos").json()["quadratic_model"]
        assert (
            q["identified"]
            and q["fit_report"]["dataset"] == report["dataset"]
            and q["version"] == report["model_version"]
        )
        assert qstate(c).pool.inflight == 0


def test_identification_job_describes_itself_before_its_worker_starts(env):
    # the worker's first report ("started") can reach the job before the submitting thread goes on:
    # the job's description must already be its first message when the work is handed over
    with client_for(env) as c:
        pool = qstate(c).pool
        seen: list[list[str]] = []
        submit = pool.submit_task

        def recording(*args, **kw):
            seen.append(list(qstate(c).jobs._by_seq[kw["token"]].messages))
            return submit(*args, **kw)

        env["monkeypatch"].setattr(pool, "submit_task", recording)
        r = c.post(f"{API}/jobs", json={"kind": "identify", "robot": "talos", "plans": 5, "seed": 2}, headers=ADMIN)
        assert r.status_code == 202, r.text
        wait(c, r.json()["id"])
    assert len(seen) == 1 and len(seen[0]) == 1 and "5 random walks (seed 2)" in seen[0][0], seen


@pytest.mark.parametrize(
    "body, loc",
    [
        ({"kind": "identify", "plans": 3}, ["body", "plans"]),
        ({"kind": "identify", "plans": 401}, ["body", "plans"]),
        ({"kind": "identify", "plans": "40"}, ["body", "plans"]),
        ({"kind": "identify", "plans": 4.5}, ["body", "plans"]),
        ({"kind": "identify", "seed": -1}, ["body", "seed"]),
        ({"kind": "identify", "engine": "online1"}, ["body", "engine"]),
        ({"kind": "identify", "walk": {"steps": 2}}, ["body", "walk"]),
        ({"kind": "dance", "walk": {"steps": 2}}, ["body", "kind"]),
        ({"walk": {"steps": 0}}, ["body", "walk", "steps"]),  # a walk body's errors as POST /walks names them
        ([1, 2], ["body"]),
    ],
)
def test_bad_job_bodies_are_422_naming_the_field(env, body, loc):
    with client_for(env, workers=1) as c:
        r = c.post(f"{API}/jobs", json=body)
        assert r.status_code == 422, r.text
        assert loc in [d["loc"] for d in r.json()["detail"]]
        if loc == ["body", "walk", "steps"]:
            assert c.post(f"{API}/walks", json=body).json()["detail"][0]["loc"] == loc
    assert env["fake"].calls == []


def test_unknown_robot_identification_is_404(env):
    with client_for(env, workers=1) as c:
        r = c.post(f"{API}/jobs", json={"kind": "identify", "robot": "nao"}, headers=ADMIN)
        assert r.status_code == 404 and "talos" in r.json()["known"]


def test_one_identification_per_robot(env):
    fake = FakeIdentify(hold=True)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    body = {"kind": "identify", "robot": "talos", "plans": 4}
    with client_for(env) as c:
        first = c.post(f"{API}/jobs", json=body, headers=ADMIN)
        assert first.status_code == 202
        jid = first.json()["id"]
        wait_until(lambda: fake.reports >= 1)
        again = c.post(f"{API}/jobs", json={**body, "seed": 9}, headers=ADMIN)
        assert again.status_code == 200 and again.json()["id"] == jid  # the running one, not a second
        assert c.get(f"{API}/robots/talos").json()["quadratic_model"]["identification_job"] == jid
        fake.gate.set()
        assert wait(c, jid)["state"] == "done"
        assert len(fake.calls) == 1
        wait_until(lambda: qstate(c).jobs.identification("talos") is None)
        assert c.get(f"{API}/robots/talos").json()["quadratic_model"]["identification_job"] is None
        nxt = c.post(f"{API}/jobs", json=body, headers=ADMIN)
        assert nxt.status_code == 202 and nxt.json()["id"] != jid


def test_cancel_an_identification(env):
    fake = FakeIdentify(hold=True)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    body = {"kind": "identify", "robot": "talos", "plans": 50}
    with client_for(env) as c:
        jid = c.post(f"{API}/jobs", json=body, headers=ADMIN).json()["id"]
        wait(c, jid, ("running",))
        r = c.delete(f"{API}/jobs/{jid}")
        assert r.status_code == 200 and r.json()["state"] == "cancelled"
        # its worker is held: until it stops, a new identification of the robot is refused
        busy = c.post(f"{API}/jobs", json=body, headers=ADMIN)
        assert busy.status_code == 409 and jid in busy.json()["detail"]
        fake.gate.set()  # the worker's next progress report stops it
        wait_until(lambda: qstate(c).jobs.identification("talos") is None)
        assert fake.reports == 1  # no walk after the cancel
        assert store.ModelStore(env["models"]).versions("talos") == []
        assert c.get(f"{API}/jobs/{jid}/result").status_code == 410
        assert qstate(c).pool.inflight == 0
        assert c.post(f"{API}/jobs", json={**body, "plans": 4}, headers=ADMIN).status_code == 202


def test_shutdown_cancels_a_running_identification(env):
    fake = FakeIdentify(walk_seconds=0.05)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    with client_for(env) as c:
        jid = c.post(f"{API}/jobs", json={"kind": "identify", "plans": 400}, headers=ADMIN).json()["id"]
        wait(c, jid, ("running",))
    # the service stopped without waiting for the 400 walks, and wrote no model
    assert 1 <= fake.reports < 400
    assert store.ModelStore(env["models"]).versions("talos") == []


def test_failed_identification_keeps_its_error(env):
    from engine.errors import ParameterError

    env["monkeypatch"].setattr(
        env["run"], "identify", FakeIdentify(fail=ParameterError("no walk of this robot can be planned", field="robot"))
    )
    with client_for(env) as c:
        jid = c.post(f"{API}/jobs", json={"kind": "identify", "plans": 4}, headers=ADMIN).json()["id"]
        assert wait(c, jid)["state"] == "failed"
        r = c.get(f"{API}/jobs/{jid}/result")
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "robot"]


# ----------------------------------------------------------------------------- first use


@needs_quadratic_engine
def test_walks_answer_409_with_the_job_route(env):
    walk = {"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}}
    with client_for(env) as c:
        r = c.post(f"{API}/walks", json=walk)
        assert r.status_code == 409
        body = r.json()
        assert (
            "/api/v1/jobs" in body["detail"]
            and body["jobs"] == "/api/v1/jobs"
            and body["identify_body"] == {"kind": "identify", "robot": "talos"}
        )
        assert body["robot"] == "talos" and body["sampling_period"] == identification_period()
        # at a period the identification does not produce, no job can help: the hint says so
        other = c.post(
            f"{API}/jobs",
            json={
                **walk,
                "sampling_period": 2 * identification_period(),
                "timing": {"single_support": 0.8, "double_support": 0.2},
            },
        )
        assert other.status_code == 409 and "identify_body" not in other.json()
    assert env["fake"].calls == []


@needs_quadratic_engine
def test_first_walk_job_identifies_then_walks(env):
    fake = FakeIdentify(hold=True)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    engine = QUADRATIC_ENGINES[0]
    walk = {"engine": engine, "walk": {"steps": 2}}
    with client_for(env, identify_plans=6) as c:
        r = c.post(f"{API}/jobs", json=walk)
        assert r.status_code == 202 and r.json()["kind"] == "walk"
        jid = r.json()["id"]
        wait_until(lambda: fake.reports >= 1)
        ident = qstate(c).jobs.identification("talos")
        second = c.post(f"{API}/jobs", json=walk).json()["id"]  # joins the same identification
        s = c.get(f"{API}/jobs/{jid}").json()
        assert any("no quadratic model" in m and ident.id in m for m in s["messages"]) and s["progress"] < 1
        fake.gate.set()
        s = wait(c, jid)
        assert s["state"] == "done", s
        assert any(m.startswith("identifying talos: fit data") for m in s["messages"]) and any(
            "computing the walk" in m for m in s["messages"]
        )
        assert wait(c, second)["state"] == "done"
        assert len(fake.calls) == 1 and fake.calls[0]["n_plans"] == 6 and fake.calls[0]["store"] == str(env["models"])
        assert wait(c, ident.id)["state"] == "done"
        pattern = c.get(f"{API}/jobs/{jid}/result").json()
        assert pattern["engine"] == engine and pattern["model"]["version"] == "v1"  # the robot's first model, active
        # the model is there now: the synchronous route computes the same walk
        direct = c.post(f"{API}/walks", json=walk)
        assert direct.status_code == 200 and direct.json()["zmp"] == pattern["zmp"]
        assert qstate(c).pool.inflight == 0


@needs_quadratic_engine
def test_cancelling_the_first_walk_job_cancels_its_identification(env):
    fake = FakeIdentify(hold=True)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    with client_for(env) as c:
        jid = c.post(f"{API}/jobs", json={"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}}).json()["id"]
        wait_until(lambda: fake.reports >= 1)
        ident = qstate(c).jobs.identification("talos")
        assert c.delete(f"{API}/jobs/{jid}").json()["state"] == "cancelled"
        assert c.get(f"{API}/jobs/{ident.id}").json()["state"] == "cancelled"  # nothing else waited for it
        fake.gate.set()
        wait_until(lambda: qstate(c).jobs.identification("talos") is None)
        assert qstate(c).pool.inflight == 0 and fake.reports == 1


@needs_quadratic_engine
def test_a_walk_job_fails_with_its_identification(env):
    from engine.errors import ParameterError

    env["monkeypatch"].setattr(
        env["run"], "identify", FakeIdentify(fail=ParameterError("no walk of this robot can be planned", field="robot"))
    )
    with client_for(env) as c:
        jid = c.post(f"{API}/jobs", json={"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}}).json()["id"]
        assert wait(c, jid)["state"] == "failed"
        r = c.get(f"{API}/jobs/{jid}/result")
        assert r.status_code == 422 and r.json()["identification_job"]
        assert c.get(f"{API}/jobs/{r.json()['identification_job']}").json()["state"] == "failed"
        assert qstate(c).pool.inflight == 0


def test_cart_table_jobs_need_no_model(env):
    with client_for(env) as c:
        jid = c.post(f"{API}/jobs", json={"engine": "cart_table", "walk": {"steps": 2}}).json()["id"]
        assert wait(c, jid)["state"] == "done"
    assert env["fake"].calls == []


def test_job_examples_are_valid_bodies(env):
    from app.schemas import JOB_EXAMPLES, IdentifyRequest, JobRequest, WalkRequest

    kinds = {type(JobRequest.model_validate(ex["value"]).root) for ex in JOB_EXAMPLES.values()}
    assert kinds == {WalkRequest, IdentifyRequest}
    with client_for(env) as c:
        spec = c.get("/openapi.json").json()["paths"]["/api/v1/jobs"]["post"]["requestBody"]["content"][
            "application/json"
        ]
        assert set(spec["examples"]) == set(JOB_EXAMPLES)
        r = c.post(f"{API}/jobs", json=JOB_EXAMPLES["identification"]["value"], headers=ADMIN)
        assert r.status_code == 202 and wait(c, r.json()["id"])["state"] == "done"


# ----------------------------------------------------------------------------- the stream, first use


@needs_quadratic_engine
def test_a_stream_identifies_first_with_progress_then_streams(env):
    """WS /walks/stream for a robot without a model: identification progress, then the walk."""
    fake = FakeIdentify(walk_seconds=0.05)
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    walk = {"engine": "online1", "walk": {"steps": 2}}
    with client_for(env, identify_plans=6) as c:
        with c.websocket_connect(f"{API}/walks/stream") as ws:
            ws.send_json(walk)
            msgs = []
            while True:
                m = ws.receive_json()
                msgs.append(m)
                if m["type"] in ("done", "error"):
                    break
        kinds = [m["type"] for m in msgs]
        assert kinds[0] == "progress" and "identifying" in msgs[0]["message"]
        first_start = kinds.index("started")
        progress = [m for m in msgs[:first_start] if m["type"] == "progress"]
        assert any("identification: " in m["message"] for m in progress)
        assert [m["fraction"] for m in progress] == sorted(m["fraction"] for m in progress) and progress[-1][
            "fraction"
        ] == 1.0
        assert kinds[-1] == "done" and "samples" in kinds
        assert len(fake.calls) == 1 and fake.calls[0]["n_plans"] == 6
        # the model is kept: the same walk by POST /walks equals the streamed samples
        direct = c.post(f"{API}/walks", json=walk).json()
        zmp = np.array([z for m in msgs if m["type"] == "samples" for z in m["zmp"]])
        assert np.abs(zmp - np.array(direct["zmp"])).max() < 1e-9


class TwoClassIdentify(FakeIdentify):
    """FakeIdentify that also writes a ``paper`` class model (no walk frame, no feet input), with a worse held-out
    ratio than its ``feet_input`` one: the robot's best class is not ``paper``."""

    def __call__(self, robot, n_plans=40, seed=0, store=None, progress=None, **kw):
        out = super().__call__(robot, n_plans, seed, store, progress, **kw)
        report = fake_report(robot.name, robot.params.com_height, n_plans, seed, ratio=0.9)
        m = small_model(robot.params.com_height, report)
        paper = QuadraticSystem(m.com_height, m.sampling_period, m.A2, m.B2, m.C2, frame=None, provenance=report)
        store.write(paper, report, robot.name)
        return out


@needs_quadratic_engine
def test_a_stream_that_identifies_first_walks_the_model_class_it_asked_for(env):
    """After the first-use identification the stream takes the active model OF THE REQUEST'S model_class, as
    POST /walks does, not the robot's best-fitting class."""
    fake = TwoClassIdentify()
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    walk = {"engine": "online1", "walk": {"steps": 2}, "model_class": "paper"}
    with client_for(env, identify_plans=4) as c:
        with c.websocket_connect(f"{API}/walks/stream") as ws:
            ws.send_json(walk)
            msgs = [ws.receive_json()]
            while msgs[-1]["type"] not in ("done", "error"):
                msgs.append(ws.receive_json())
        (started,) = [m for m in msgs if m["type"] == "started"]
        assert msgs[-1]["type"] == "done" and started["model_class"] == "paper"
        best = c.post(f"{API}/walks", json={k: v for k, v in walk.items() if k != "model_class"}).json()
        assert best["model"]["model_class"] == "feet_input"  # the class the request did not ask for is the best


@needs_quadratic_engine
def test_a_stream_reports_a_failed_identification(env):
    fake = FakeIdentify(fail=RuntimeError("boom"))
    env["monkeypatch"].setattr(env["run"], "identify", fake)
    with client_for(env, identify_plans=4) as c:
        with c.websocket_connect(f"{API}/walks/stream") as ws:
            ws.send_json({"engine": "online2", "walk": {"steps": 2}})
            while True:
                m = ws.receive_json()
                if m["type"] in ("done", "error"):
                    break
        assert m["type"] == "error" and m["status"] >= 400 and "job" in m
        assert c.get(f"{API}/health").status_code == 200


@needs_quadratic_engine
def test_a_stream_whose_identification_left_no_model_gets_the_409_without_the_first_use_way_out(env):
    # identify_first said done, yet the store has no model for the walk (promoted elsewhere, another key): the
    # stream answers the missing model, and does not offer the first-use identification it has just run
    from app.api.stream import Stream

    async def done(self, name, prep) -> bool:
        return True

    env["monkeypatch"].setattr(Stream, "identify_first", done)
    with client_for(env, workers=1) as c:
        with c.websocket_connect(f"{API}/walks/stream") as ws:
            ws.send_json({"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}})
            m = ws.receive_json()
    assert m["type"] == "error" and m["status"] == 409
    assert "admin token" in m["detail"] and "this same body" not in m["detail"]
    assert env["fake"].calls == []


# ----------------------------------------------------------------------------- protection


def test_identification_over_http_needs_the_admin_token(env):
    body = {"kind": "identify", "robot": "talos", "plans": 4}
    with client_for(env, admin_token=None) as c:
        r = c.post(f"{API}/jobs", json=body, headers=ADMIN)
        assert r.status_code == 403 and "off" in r.json()["detail"] and "QUADGAIT_ADMIN_TOKEN" in r.json()["detail"]
        assert c.post(f"{API}/models/talos/rollback", headers=ADMIN).status_code == 403
    with client_for(env) as c:
        r = c.post(f"{API}/jobs", json=body)
        assert r.status_code == 401 and r.headers["www-authenticate"] == "Bearer"
        assert c.post(f"{API}/jobs", json=body, headers={"Authorization": "Bearer guess"}).status_code == 403
        assert c.post(f"{API}/jobs", json=body, headers={"Authorization": f"Basic {TOKEN}"}).status_code == 401
        assert env["fake"].calls == []
        r = c.post(f"{API}/jobs", json=body, headers=ADMIN)
        assert r.status_code == 202 and wait(c, r.json()["id"])["state"] == "done"
    assert len(env["fake"].calls) == 1


@needs_quadratic_engine
def test_an_identification_changes_the_model_in_use_only_when_promoted(env):
    params = talos_params()
    models = store.ModelStore(env["models"])
    report = fake_report(params.name, params.com_height, ratio=0.5)
    assert models.write(small_model(params.com_height, report), report).version == "v1"  # the robot's first: active
    walk = {"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}}
    env["monkeypatch"].setattr(env["run"], "identify", FakeIdentify(ratio=0.3))
    with client_for(env) as c:
        before = c.post(f"{API}/walks", json=walk).json()
        assert (
            before["model"]["version"] == "v1"
            and before["model"]["robot"] == "talos"
            and before["model"]["fit"]["held_out_ratio_rms"] == 0.5
        )
        jid = c.post(f"{API}/jobs", json={"kind": "identify", "plans": 4, "seed": 5}, headers=ADMIN).json()["id"]
        assert wait(c, jid)["state"] == "done"
        assert c.get(f"{API}/jobs/{jid}/result").json()["model_version"]["version"] == "v2"
        assert c.post(f"{API}/walks", json=walk).json()["model"]["version"] == "v1"  # written, not in use

        listed = c.get(f"{API}/models", params={"robot": "talos"}).json()
        assert [(m["version"], m["active"]) for m in listed["models"]] == [("v1", True), ("v2", False)]
        assert c.post(f"{API}/models/talos/promote", json={"version": "v2"}).status_code == 401
        r = c.post(f"{API}/models/talos/promote", json={"version": "v2"}, headers=ADMIN)
        assert r.status_code == 200 and r.json()["version"] == "v2"
        after = c.post(f"{API}/walks", json=walk).json()
        assert after["model"]["version"] == "v2" and after["zmp"] != before["zmp"]  # another second block

        # a worse version is refused unless forced; an unknown one is 404
        worse = fake_report(params.name, params.com_height, ratio=0.7)
        models.write(small_model(params.com_height, worse), worse)
        r = c.post(f"{API}/models/talos/promote", json={"version": "v3"}, headers=ADMIN)
        assert r.status_code == 409 and "does not beat" in r.json()["detail"]
        assert c.post(f"{API}/models/talos/promote", json={"version": "v9"}, headers=ADMIN).status_code == 404
        assert (
            c.post(f"{API}/models/talos/promote", json={"version": "v3", "force": True}, headers=ADMIN).json()[
                "version"
            ]
            == "v3"
        )
        r = c.post(f"{API}/models/talos/rollback", headers=ADMIN)
        assert r.status_code == 200 and r.json()["active"]["version"] == "v2"
        assert c.post(f"{API}/walks", json=walk).json()["model"]["version"] == "v2"
        assert c.post(f"{API}/walks", json={**walk, "engine": "cart_table"}).json()["model"] is None
    # the store survives the restart, and the CLI sees (and moves) the same one
    from app.cli import main

    with client_for(env) as c:
        assert c.post(f"{API}/walks", json=walk).json()["model"]["version"] == "v2"
        assert main(["model", "rollback", "talos", "--model-dir", str(env["models"])]) == 0
        assert c.post(f"{API}/walks", json=walk).json()["model"]["version"] == "v1"
        assert main(["model", "promote", "talos", "v3", "--model-dir", str(env["models"])]) == 2  # refused: 0.7 vs 0.5
        assert main(["model", "promote", "talos", "v2", "--model-dir", str(env["models"])]) == 0
        assert c.post(f"{API}/walks", json=walk).json()["model"]["version"] == "v2"


def test_the_cli_lists_the_versions(env, capsys):
    from app.cli import main

    params = talos_params()
    models = store.ModelStore(env["models"])
    for ratio in (0.5, 0.4):
        report = fake_report(params.name, params.com_height, ratio=ratio)
        models.write(small_model(params.com_height, report), report)
    assert main(["model", "list", "--model-dir", str(env["models"])]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("* talos v1") and out[1].startswith("  talos v2") and "held-out ratio 0.4000" in out[1]


@needs_quadratic_engine
def test_no_first_use_identification_when_the_setting_is_off(env):
    with client_for(env, identify_on_first_use=False) as c:
        r = c.post(f"{API}/jobs", json={"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}})
        assert (
            r.status_code == 409 and "admin token" in r.json()["detail"] and "this same body" not in r.json()["detail"]
        )
    assert env["fake"].calls == []


@needs_quadratic_engine
def test_worker_processes_use_the_version_the_request_found(env):
    """With real worker processes: the model version goes with the walk (no environment variable), a promotion is seen at once."""
    params = talos_params()
    models = store.ModelStore(env["models"])
    for seed, ratio in ((1, 0.5), (2, 0.4)):
        report = fake_report(params.name, params.com_height, seed=seed, ratio=ratio)
        models.write(small_model(params.com_height, report), report)
    walk = {"engine": QUADRATIC_ENGINES[0], "walk": {"steps": 2}}
    with client_for(env, pool="process", workers=1) as c:
        first = c.post(f"{API}/walks", json=walk)
        assert first.status_code == 200 and first.json()["model"]["version"] == "v1"
        assert c.post(f"{API}/models/talos/promote", json={"version": "v2"}, headers=ADMIN).status_code == 200
        second = c.post(f"{API}/walks", json=walk).json()
        assert second["model"]["version"] == "v2" and second["zmp"] != first.json()["zmp"]
