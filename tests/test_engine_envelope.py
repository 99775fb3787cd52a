"""An engine's own envelope on a robot ([envelope.<engine>]): refused for that engine only, with the bound named."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from engine.engines import ENGINES
from engine.errors import EnvelopeError, ParameterError, PlanError, RobotError
from engine.generate import generate, make_stepper
from engine.planning import feasibility
from engine.planning.footsteps import Footstep, Timing, make_plan, plan_walk
from engine.robots.params import TALOS, EngineEnvelope, Envelope
from engine.robots.registry import example_robot_data_dir, load_robot
from engine.streaming import OnlineSession
from tests.test_robots import HRP4C_DIR, _talos_file_text

API = "/api/v1"
FAST = Timing(0.6, 0.1)
SWING = 0.8  # [m/s] a cart-table bound for the tests on TALOS (its own is none: it keeps 17 mm at 1.0 m/s)
BOUNDED = dataclasses.replace(
    TALOS, envelope=dataclasses.replace(TALOS.envelope, engines=(EngineEnvelope("cart_table", max_swing_speed=SWING),))
)


def stride_at(swing: float, timing: Timing = FAST) -> float:
    """The stride whose full steps swing at ``swing`` [m/s]: a foot moves two strides in one single support."""
    return swing * timing.single_support / 2.0


def test_swing_speed_is_the_distance_between_a_foots_footsteps_over_the_single_support():
    fs = [
        Footstep("right", 0.0, -0.085),
        Footstep("left", 0.0, 0.085),
        Footstep("right", 0.2, -0.1, 0.1),
        Footstep("left", 0.35, 0.12),
    ]
    got = feasibility.swing_speeds(fs, FAST)
    want = [math.hypot(0.2, -0.015) / 0.6, math.hypot(0.35, 0.035) / 0.6]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_a_cart_table_plan_just_past_its_own_bound_is_refused_naming_it():
    s = stride_at(SWING * 1.01)
    with pytest.raises(EnvelopeError) as e:
        plan_walk(BOUNDED, steps=10, stride=s, timing=FAST, engine="cart_table")
    err = e.value
    assert isinstance(err, PlanError)  # answered as a PlanError: a 422
    # the first full step (footsteps[3]: footsteps[2] moves its foot one stride from beside the other)
    assert err.footstep == 3 and err.field == "footsteps[3]"
    assert (err.bound, err.limit, err.unit, err.engine) == ("max_swing_speed", SWING, "m/s", "cart_table")
    assert err.value == pytest.approx(2 * s / FAST.single_support)
    for needle in (
        "footsteps[3]",
        f"{2 * s / 0.6:.3f} m/s",
        f"{SWING} m/s",
        "max_swing_speed",
        "cart_table",
        "online2",
    ):
        assert needle in err.message, needle
    assert err.evidence()["engine"] == "cart_table" and err.evidence()["bound"] == "max_swing_speed"


def test_the_same_plan_is_accepted_just_inside_the_bound_and_for_every_other_engine():
    plan_walk(BOUNDED, steps=10, stride=stride_at(SWING * 0.99), timing=FAST, engine="cart_table")
    beyond = stride_at(SWING * 1.01)
    for engine in [e for e in ENGINES if e != "cart_table"] + [None]:
        plan_walk(BOUNDED, steps=10, stride=beyond, timing=FAST, engine=engine)
    # a longer single support at the same stride swings slower: inside
    plan_walk(BOUNDED, steps=10, stride=beyond, timing=Timing(0.7, 0.1), engine="cart_table")


def test_generate_checks_the_engine_it_is_given():
    plan = plan_walk(BOUNDED, steps=4, stride=stride_at(SWING * 1.01), timing=FAST)  # no engine yet: accepted
    with pytest.raises(EnvelopeError, match="max_swing_speed"):
        generate(plan, BOUNDED, "cart_table")
    p = generate(plan, BOUNDED, "online2")  # TALOS's shipped model
    assert p.engine == "online2" and p.zmp.shape == (plan.n_samples(), 2)


def test_an_online_session_checks_its_engine_at_the_start_and_on_a_replan():
    inside = plan_walk(BOUNDED, steps=4, stride=stride_at(SWING * 0.99), timing=FAST)
    beyond = plan_walk(BOUNDED, steps=4, stride=stride_at(SWING * 1.01), timing=FAST)
    stepper = make_stepper("cart_table", BOUNDED, inside.sampling_period)
    with pytest.raises(EnvelopeError):
        OnlineSession(beyond, BOUNDED, stepper, engine="cart_table")
    session = OnlineSession(inside, BOUNDED, stepper, engine="cart_table")
    with pytest.raises(EnvelopeError, match="cart_table"):
        session.replan(beyond.footsteps)
    assert session.plan is not beyond  # unchanged


def test_a_robot_without_engine_bounds_checks_every_engine_alike():
    env = TALOS.envelope
    assert env.engines == () and env.max_swing_speed is None
    assert all(env.for_engine(e) == env for e in ENGINES)
    fs = plan_walk(TALOS, steps=10, stride=TALOS.limits.max_forward, timing=FAST).footsteps
    slow = dataclasses.replace(TALOS, envelope=dataclasses.replace(env, max_forward_speed=0.3))
    messages = set()
    for engine in [*ENGINES, None]:
        feasibility.check_envelope(fs, FAST, TALOS, engine)
        with pytest.raises(EnvelopeError) as e:
            feasibility.check_envelope(fs, FAST, slow, engine)
        assert e.value.engine is None and e.value.bound == "max_forward_speed"
        messages.add(e.value.message)
    assert len(messages) == 1 and "the robot's envelope" in next(iter(messages))


def test_an_engine_bound_may_only_narrow_the_robots_envelope():
    with pytest.raises(ParameterError, match="only narrow"):
        Envelope(engines=(EngineEnvelope("cart_table", max_forward_speed=0.5),))
    with pytest.raises(ParameterError, match="only narrow"):
        Envelope(engines=(EngineEnvelope("cart_table", min_single_support=0.5),))
    with pytest.raises(ParameterError, match="twice"):
        Envelope(engines=(EngineEnvelope("cart_table", max_swing_speed=1.0), EngineEnvelope("cart_table")))
    with pytest.raises(ParameterError, match="envelope.cart_table.max_swing_speed"):
        EngineEnvelope("cart_table", max_swing_speed=-1.0)
    # a narrower timing bound of one engine refuses that engine only
    slow = dataclasses.replace(
        TALOS,
        envelope=dataclasses.replace(TALOS.envelope, engines=(EngineEnvelope("cart_table", min_single_support=0.8),)),
    )
    fs = [Footstep("right", 0.0, -0.085), Footstep("left", 0.0, 0.085), Footstep("right", 0.1, -0.085)]
    make_plan(fs, slow, Timing(0.7, 0.2), engine="online1")
    with pytest.raises(EnvelopeError) as e:
        make_plan(fs, slow, Timing(0.7, 0.2), engine="cart_table")
    assert e.value.field == "timing.single_support" and e.value.engine == "cart_table"


TALOS_URDF = example_robot_data_dir() / "robots" / "talos_data" / "robots" / "talos_reduced.urdf"
BOUND_TABLE = f"{{ max_turn_rate = 0.2, cart_table = {{ max_swing_speed = {SWING} }} }}"


def test_a_robot_file_states_an_engines_bound_in_its_envelope_table(tmp_path):
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(TALOS_URDF), envelope=BOUND_TABLE))
    env = load_robot(str(path)).params.envelope
    assert env.max_turn_rate == 0.2 and env.max_swing_speed is None
    assert env.engines == (EngineEnvelope("cart_table", max_swing_speed=SWING),)
    assert env.for_engine("cart_table").max_swing_speed == SWING and env.for_engine("offline").max_swing_speed is None


@pytest.mark.parametrize(
    "table, needle",
    [
        ("{ cart_tabel = { max_swing_speed = 0.8 } }", "cart_tabel"),
        ("{ cart_table = { max_speed = 0.8 } }", "max_speed"),
        ("{ cart_table = { max_forward_speed = 0.9 } }", "only narrow"),
        ('{ cart_table = { max_swing_speed = "fast" } }', "envelope.cart_table.max_swing_speed"),
    ],
)
def test_a_broken_engine_table_is_a_robot_error(tmp_path, table, needle):
    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(TALOS_URDF), envelope=table))
    with pytest.raises(RobotError) as e:
        load_robot(str(path))
    assert needle in e.value.message


def _walk(robot: str, engine: str, stride: float) -> dict:
    return {
        "robot": robot,
        "engine": engine,
        "walk": {"steps": 4, "stride": stride},
        "timing": {"single_support": FAST.single_support, "double_support": FAST.double_support},
    }


def test_the_service_refuses_a_plan_past_the_engines_bound_with_a_422_naming_it(tmp_path):
    from tests.test_api import make_client

    path = tmp_path / "talos_file.toml"
    path.write_text(_talos_file_text(str(TALOS_URDF), envelope=BOUND_TABLE))
    beyond, inside = stride_at(SWING * 1.01), stride_at(SWING * 0.99)
    with make_client(robot_files=[path]) as c:
        out = c.get(f"{API}/robots/talos_file").json()
        assert out["engine_envelopes"] == {"cart_table": {"max_swing_speed": SWING}}
        assert out["envelope"]["max_swing_speed"] is None
        for route in ("walks", "jobs"):  # a walk's worker and a job's submission build the plan for the engine
            r = c.post(f"{API}/{route}", json=_walk("talos_file", "cart_table", beyond))
            assert r.status_code == 422, r.text
            body = r.json()
            assert body["detail"][0]["loc"] == ["body", "footsteps", 3] and body["detail"][0]["type"] == "plan_error"
            assert (body["bound"], body["limit"], body["engine"]) == ("max_swing_speed", SWING, "cart_table")
            assert "cart_table" in body["detail"][0]["msg"] and "online2" in body["detail"][0]["msg"]
        r = c.post(f"{API}/walks", json=_walk("talos_file", "cart_table", inside))
        assert r.status_code == 200, r.text
        # online2: the plan passes; the robot file's robot has no identified model (409), named after the plan
        r = c.post(f"{API}/walks", json=_walk("talos_file", "online2", beyond))
        assert r.status_code == 409, r.text


# ------------------------------------------------------------------------------------------------ HRP-4C
needs_hrp4c = pytest.mark.skipif(not HRP4C_DIR.is_dir(), reason=f"HRP-4C description not found at {HRP4C_DIR}")


@needs_hrp4c
def test_hrp4c_states_the_cart_tables_swing_bound_and_its_pattern_inside_keeps_the_zmp_in_the_sole():
    robot = load_robot("hrp4c")
    own = robot.params.envelope.engine_bounds("cart_table")
    assert own is not None and own.max_swing_speed is not None
    bound = own.max_swing_speed
    # the fast forward corner of its envelope (0.25 m at 0.6 s / 0.1 s): refused for the cart-table only
    with pytest.raises(EnvelopeError, match="cart_table"):
        plan_walk(robot.params, steps=10, stride=robot.params.limits.max_forward, timing=FAST, engine="cart_table")
    plan_walk(robot.params, steps=10, stride=robot.params.limits.max_forward, timing=FAST, engine="online1")
    # just inside the bound, its multi-body ZMP stays in the support polygon (what the bound is measured on)
    plan = plan_walk(robot.params, steps=10, stride=stride_at(bound * 0.999), timing=FAST, engine="cart_table")
    p = generate(plan, robot, "cart_table", include={"multibody"})
    assert p.metrics["multibody_support_margin_min"] >= 0.0
    assert p.extras["flags"] == []


@needs_hrp4c
def test_the_service_refuses_hrp4c_cart_tables_fast_corner(client):
    r = client.post(f"{API}/walks", json=_walk("hrp4c", "cart_table", 0.25))
    assert r.status_code == 422, r.text
    assert r.json()["bound"] == "max_swing_speed" and r.json()["engine"] == "cart_table"


def test_the_engine_names_below_the_engines_are_the_engines():
    from engine.engine_names import ENGINE_NAMES

    assert ENGINE_NAMES == tuple(ENGINES)
