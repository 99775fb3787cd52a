"""The paper's own model beside the extension (issue 17).

Model classes as a choice (each shipped class loads and runs every engine, the default is
the best by held-out fit, patterns name their class), on-line I's two linearisations (the
tangent checked against finite differences of the second block), the cart-table's two forms
(ref [3]'s servo's defining properties) and the errors that replace a diverged pattern.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import create_app
from app.settings import Settings
from engine.engines.cart_table import CartTableEngine, CartTableOptions
from engine.engines.divergence import ZMP_BOUND, describe_model
from engine.engines.online1 import Online1Options, coupling, linearised_system
from engine.errors import ConvergenceError, DivergenceError, ModelNotIdentifiedError, ParameterError
from engine.generate import generate
from engine.models.cart_table import CartTable
from engine.models.quadratic import QuadraticSystem
from engine.models.store import MODEL_CLASSES, ModelStore, ModelVersion, StoredModel, model_class
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS

TS = 0.005  # [s]
ENGINES = ("cart_table", "offline", "online1", "online2")


@pytest.fixture(scope="module")
def plan():
    return plan_walk(TALOS, 3, 0.15)


def shipped_classes() -> list[str]:
    store = ModelStore(None)
    return [c for c in MODEL_CLASSES if store.active("talos", TS, TALOS.com_height, c) is not None]


def stored(m: QuadraticSystem, version: str = "v1") -> StoredModel:
    return StoredModel(ModelVersion("talos", version, TS, m.com_height, model_class(m), m.n2), m)


def synthetic(scale_b2: float, scale_c2: float = 1.0) -> QuadraticSystem:
    """A paper-class (world frame) model whose second block is ``scale_b2`` times too strong."""
    return QuadraticSystem(
        TALOS.com_height, TS, np.diag([0.99, 0.5]), scale_b2 * np.ones((2, 12)), scale_c2 * np.ones((2, 2)), frame=None
    )


# ---------------------------------------------------------------------------- model classes
def test_talos_ships_a_model_of_every_class():
    assert shipped_classes() == list(MODEL_CLASSES)


@pytest.mark.parametrize("cls", MODEL_CLASSES)
@pytest.mark.parametrize("engine", ENGINES)
def test_each_class_loads_and_runs_every_engine(plan, cls, engine):
    p = generate(plan, TALOS, engine, model_class=cls)
    if engine == "cart_table":
        assert p.model is None and p.model_class is None and p.to_json()["model_class"] is None
    else:
        assert p.model_class == cls and p.model["model_class"] == cls and p.to_json()["model_class"] == cls
    assert p.metrics["zmp_error_max"] < ZMP_BOUND


def test_the_default_class_is_the_best_by_held_out_fit():
    store = ModelStore(None)
    best = store.active("talos", TS, TALOS.com_height)
    scores = {c: store.active("talos", TS, TALOS.com_height, c).info.score for c in shipped_classes()}
    assert best.info.model_class == min(scores, key=scores.get)


def test_classes_are_named_by_frame_and_feet_input():
    world = synthetic(1e-6)
    walk = QuadraticSystem(TALOS.com_height, TS, world.A2, world.B2, world.C2, frame="stance_foot")
    feet = QuadraticSystem(TALOS.com_height, TS, world.A2, world.B2, world.C2, E2=np.zeros((2, 5)), frame="stance_foot")
    assert [model_class(m) for m in (world, walk, feet)] == ["paper", "paper_walk_frame", "feet_input"]


def test_a_store_writes_every_class_as_its_own_version_and_picks_the_best(tmp_path):
    store = ModelStore(tmp_path / "m", shipped_dir=tmp_path / "none")
    world = synthetic(1e-6)
    feet = QuadraticSystem(TALOS.com_height, TS, world.A2, world.B2, world.C2, E2=np.zeros((2, 5)), frame="stance_foot")
    report = {
        "robot": "bot",
        "feet_input": {"frame": "stance_foot", "feet_input": True, "n2": 2, "held_out": {"ratio_rms": 0.3}},
        "paper": {"frame": None, "feet_input": False, "n2": 2, "held_out": {"ratio_rms": 0.7}},
    }
    v1, v2 = store.write(world, report, "bot"), store.write(feet, report, "bot")
    assert (v1.model_class, v2.model_class) == ("paper", "feet_input")  # both active: the first of their key
    assert store.active("bot", TS, TALOS.com_height).info.version == v2.version  # 0.3 < 0.7
    assert store.active("bot", TS, TALOS.com_height, "paper").info.version == v1.version
    with pytest.raises(ModelNotIdentifiedError) as e:
        store.require("bot", TS, TALOS.com_height, "paper_walk_frame")
    assert e.value.evidence()["model_class"] == "paper_walk_frame"


def test_an_unknown_class_is_a_parameter_error(plan):
    with pytest.raises(ParameterError) as e:
        generate(plan, TALOS, "online1", model_class="kajita")
    assert e.value.field == "model_class"


# ---------------------------------------------------------------------------- on-line I
def second_block_step(model, x1_prev, x2_prev, u, heading):
    """X2_k of eq. 9 (walk frame of heading theta, origin 0) from X1_{k-1}, X2_{k-1} and u_k."""
    ct = model.cart_table
    x1 = ct.A1 @ x1_prev + ct.B1 @ u
    c, s = math.cos(heading), math.sin(heading)
    Rt = np.array([[c, s], [-s, c]])
    return x1, model.A2 @ x2_prev + model.B2 @ np.kron(Rt @ u, np.kron(Rt, np.eye(3)) @ x1)


@pytest.mark.parametrize("cls", ["feet_input", "paper"])
def test_tangent_linearisation_is_the_finite_difference_jacobian_of_the_second_block(cls):
    """d X2_k / d (X1_{k-1}, X2_{k-1}, u_k) by central differences equals the tangent's (A, B) rows of X2;
    the paper's eq. 16 misses the X1 -> X2 column block and part of the u column."""
    model = ModelStore(None).require("talos", TS, TALOS.com_height, cls).model
    rng = np.random.default_rng(3)
    n2, heading = model.n2, 0.4
    x1_prev, x2_prev, u_star = rng.normal(size=6) * 0.3, rng.normal(size=n2) * 1e-3, rng.normal(size=2)
    x1_now, _ = second_block_step(model, x1_prev, x2_prev, u_star, heading)
    c, s = math.cos(heading), math.sin(heading)
    x1_local = np.kron(np.array([[c, s], [-s, c]]), np.eye(3)) @ x1_now  # the linearisation point X1~*
    A, B, _ = linearised_system(model, x1_local, heading, u_star)
    z0 = np.concatenate([x1_prev, x2_prev, u_star])
    h = 1e-6
    J = np.zeros((n2, z0.size))
    for j in range(z0.size):
        dz = np.zeros(z0.size)
        dz[j] = h
        hi = second_block_step(model, (z0 + dz)[:6], (z0 + dz)[6 : 6 + n2], (z0 + dz)[6 + n2 :], heading)[1]
        lo = second_block_step(model, (z0 - dz)[:6], (z0 - dz)[6 : 6 + n2], (z0 - dz)[6 + n2 :], heading)[1]
        J[:, j] = (hi - lo) / (2 * h)
    tangent = np.hstack([A[6:], B[6:]])
    scale = np.abs(J).max()
    fd_error = np.abs(J - tangent).max()
    assert fd_error <= 1e-7 * scale
    A_p, B_p, _ = linearised_system(model, x1_local, heading)  # eq. 16: no u* (x) dX1 term
    assert np.abs(A_p[6:, :6]).max() == 0.0 and np.abs(J[:, :6]).max() > 1e3 * fd_error
    assert np.allclose(A_p[6:, 6:], J[:, 6 : 6 + n2]) and np.allclose(
        coupling(model, u_star, heading) @ model.cart_table.A1, J[:, :6]
    )


def test_online1_linearisation_option_is_checked_and_tangent_matches_paper_when_u_star_is_zero(plan):
    with pytest.raises(ParameterError) as e:
        Online1Options(linearisation="exact")
    assert e.value.field == "options.linearisation"
    # u* = 0 and no re-linearisation: the tangent is eq. 16 exactly (its coupling vanishes)
    a = generate(plan, TALOS, "online1", {"linearisation": "paper"})
    b = generate(plan, TALOS, "online1", {"linearisation": "tangent", "eps_jerk": 1000.0})
    assert a.metrics["relinearisations"] == b.metrics["relinearisations"] == 0
    assert np.allclose(a.zmp, b.zmp, atol=1e-9) and np.allclose(a.jerk, b.jerk, atol=1e-9)


# ---------------------------------------------------------------------------- cart-table forms
def test_cart_table_forms_both_track_and_the_servo_holds_its_defining_equations():
    plan = plan_walk(TALOS, 4, 0.2)
    tl = build_timeline(plan, TALOS)
    ref = tl.zmp_reference
    ct = CartTable(TALOS.com_height, TS)
    eq21 = CartTableEngine().solve(tl, TALOS, CartTableOptions(form="eq21"))
    servo = CartTableEngine().solve(tl, TALOS, CartTableOptions(form="kajita2003"))
    for out in (eq21, servo):
        assert np.allclose(out.x1[1:], ct.simulate(out.u[1:], out.x1[0]), atol=1e-9)  # X1 is the cart-table of u
        assert np.allclose(out.zmp, out.x1 @ ct.C1.T)
        assert np.abs(out.zmp - ref).max() < 0.02
        assert np.abs(out.zmp[-1] - ref[-1]).max() < 1e-4  # ends at rest on the held reference
    assert not np.allclose(eq21.u, servo.u)  # two different controllers
    # the stepper is the solve, sample by sample
    st = CartTableEngine().stepper(TALOS, TS, CartTableOptions(form="kajita2003"))
    st.reset(ref[0])
    steps = np.array([st.step(ref[k : k + st.horizon])[2] for k in range(1, tl.n_samples)])
    assert np.allclose(steps, servo.zmp[1:], atol=1e-12)
    with pytest.raises(ParameterError):
        CartTableOptions(form="kajita")


def test_servo_has_integral_action_against_a_constant_input_disturbance():
    """Ref [3]'s servo integrates the ZMP error: a constant jerk disturbance leaves no steady ZMP offset."""
    from engine.engines.cart_table import servo_gains
    from engine.control.preview import PreviewController

    ct = CartTable(TALOS.com_height, TS)
    g = servo_gains(TALOS, TS, CartTableOptions(form="kajita2003"))
    ctl = PreviewController(g)
    ctl.reset(np.zeros(8))
    u, x = np.zeros(2), np.zeros(6)
    for _ in range(4000):
        du = ctl.input(np.zeros((g.horizon, 2)))
        u = u + du
        x_new = ct.A1 @ x + ct.B1 @ (u + 0.05)  # the plant sees u + a constant disturbance
        ctl.set_state(np.concatenate([ct.C1 @ x_new, x_new - x]))
        x = x_new
    assert np.abs(ct.C1 @ x).max() < 1e-4


# ---------------------------------------------------------------------------- no raw numerical failure
@pytest.mark.parametrize("engine", ["online1", "online2", "offline"])
def test_a_diverging_engine_returns_an_error_not_a_pattern(plan, engine):
    model = stored(synthetic(0.1, 10.0))
    with pytest.raises(ConvergenceError) as e:
        generate(
            plan,
            TALOS,
            engine,
            # two Gauss-Newton steps: the second starts from the diverged first (metres of ZMP change), where a
            # raw overflow would show; each further step costs a second of CG and checks the same path
            {"max_iterations": 2} if engine == "offline" else None,
            model=model,
        )
    if isinstance(e.value, DivergenceError):
        ev = e.value.evidence()
        assert ev["engine"] == engine and ev["sample"] >= 1 and ev["bound"] == ZMP_BOUND
        # the model as it was loaded (robot and version), whichever check saw the divergence: online1's
        # stepper checks itself before its next linearisation and knows only the model's arrays
        assert ev["model"] == describe_model(model.model, model.info.to_json()) == "of talos, class paper, version v1"


@pytest.fixture()
def bad_store(tmp_path):
    store = ModelStore(tmp_path / "models")
    report = {"robot": "talos"}
    singular = store.write(synthetic(1e30), report, "talos")  # the doubling's W is singular, QZ fails too
    store.promote("talos", singular.version, force=True)
    return tmp_path / "models"


def test_a_model_that_makes_the_doubling_singular_gets_422_not_500(bad_store):
    with TestClient(
        create_app(Settings(model_dir=bad_store, pool="thread", workers=1)), raise_server_exceptions=False
    ) as c:
        body = {"walk": {"steps": 2, "stride": 0.1}, "engine": "online1", "model_class": "paper"}
        r = c.post("/api/v1/walks", json=body)
        assert r.status_code == 422, r.text
        d = r.json()
        assert d["detail"][0]["type"] == "convergence_error" and "Riccati" in d["detail"][0]["msg"]
        r = c.post("/api/v1/walks", json={**body, "engine": "online2"})  # diverges instead: still 422
        assert r.status_code == 422 and r.json()["detail"][0]["type"] == "convergence_error"
        assert "sample" in r.json()
        r = c.post("/api/v1/walks", json={**body, "model_class": "nope"})
        assert r.status_code == 422


@pytest.mark.parametrize("cls", MODEL_CLASSES)
def test_requests_the_stream_and_the_cli_take_the_model_class(cls, tmp_path):
    import json

    from app.cli import main

    with TestClient(create_app(Settings(pool="thread", workers=1)), raise_server_exceptions=False) as c:
        body = {"walk": {"steps": 2, "stride": 0.1}, "engine": "online1", "model_class": cls}
        p = c.post("/api/v1/walks", json=body).json()
        assert p["model_class"] == cls and p["model"]["model_class"] == cls
        with c.websocket_connect("/api/v1/walks/stream") as ws:
            ws.send_json({**body, "chunk": 500})
            started = ws.receive_json()
        assert started["type"] == "started" and started["model_class"] == cls
        jid = c.post("/api/v1/jobs", json=body).json()["id"]
        for _ in range(2000):  # a walk job: the same body, the same class
            if c.get(f"/api/v1/jobs/{jid}").json()["state"] in ("done", "failed"):
                break
            time.sleep(0.02)
        assert c.get(f"/api/v1/jobs/{jid}/result").json()["model_class"] == cls
        default = c.post("/api/v1/walks", json={**body, "model_class": None}).json()
        assert default["model_class"] == ModelStore(None).active("talos", TS, TALOS.com_height).info.model_class
    out = tmp_path / "w.json"
    assert main(["walk", "--steps", "2", "--no-wholebody", "--model-class", cls, "--out", str(out)]) == 0
    assert json.loads(out.read_text())["model_class"] == cls
