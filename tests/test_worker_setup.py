"""How the service sets up its worker processes: their niceness from the settings, warmed with the whole body.

A warm worker has built the robot's IK solver before its first request (app.worker.warm_up); what it computes is
what a cold one computes. The niceness the settings name is the one the service's workers run at.
"""

from __future__ import annotations

import os

import orjson
import pytest
from fastapi.testclient import TestClient

from app import worker
from app.main import create_app
from app.settings import Settings
from engine.planning.footsteps import plan_walk
from engine.robots.registry import load_robot
from engine.wholebody import ik
from engine.wholebody.pipeline import YAW_COMPENSATION

WHOLE = ("joints", "multibody")
TIMINGS = ("compute_seconds", "ik_seconds", "multibody_seconds")  # wall times: the only fields two runs may differ in


def _walk(plan) -> dict:
    status, body = worker.compute_walk("talos", worker.Paths(), plan, "cart_table", {}, WHOLE)
    assert status == "ok", body
    out = orjson.loads(body)
    for k in TIMINGS:
        out["metrics"].pop(k)
    return out


@pytest.fixture
def no_solvers():
    """The IK solvers of this process forgotten (they are rebuilt on use), and forgotten again after the test."""
    ik._SOLVERS.clear()
    yield
    ik._SOLVERS.clear()


def test_warm_up_builds_the_whole_bodys_ik_solver_before_any_walk(no_solvers):
    robot = load_robot("talos")
    worker.warm_up("talos", worker.Paths(), whole_body=False)
    assert robot not in ik._SOLVERS  # the plain warm-up builds no IK
    worker.warm_up("talos", worker.Paths())
    solver = ik._SOLVERS[robot][YAW_COMPENSATION]
    assert ik.build_ik(robot, YAW_COMPENSATION) is solver  # the one a walk with the whole body then uses


def test_a_warm_worker_computes_the_same_whole_body_walk_as_a_cold_one(no_solvers):
    robot = load_robot("talos")
    plan = plan_walk(robot.params, 2)
    cold = _walk(plan)  # builds its solver itself
    ik._SOLVERS.clear()
    worker.warm_up("talos", worker.Paths())
    warm = _walk(plan)
    assert warm["joints"] == cold["joints"] and warm["zmp_multibody"] == cold["zmp_multibody"]
    assert warm == cold


@pytest.mark.parametrize("nice", [0, 3])
def test_the_services_workers_run_at_the_niceness_of_its_settings(nice, tmp_path):
    own = os.getpriority(os.PRIO_PROCESS, 0)
    settings = Settings(pool="process", workers=1, worker_nice=nice, state_dir=tmp_path, model_dir=tmp_path / "m")
    with TestClient(create_app(settings)) as client:
        pool = client.app.state.quadgait.pool
        pid = pool.submit_task(os.getpid).result(60)
        assert pid != os.getpid()
        assert os.getpriority(os.PRIO_PROCESS, pid) == min(19, own + nice)
        assert client.get("/api/v1/health").json()["status"] == "ok"


def test_the_workers_are_not_niced_unless_the_settings_say_so():
    """The default: a walk the page waits for is not behind every other process of the service's priority (the
    browser's, on the same machine): docs/results.md, web."""
    assert Settings().worker_nice == 0
