"""The cart-table model (eq. 1-8) and the cart-table engine on the paper's kind of walk."""

import math

import numpy as np
import pytest

from engine.engines.cart_table import CartTableEngine, PreviewOptions
from engine.errors import ParameterError
from engine.generate import generate
from engine.models.cart_table import CartTable
from engine.planning.footsteps import Timing, plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS

TS = 0.005


@pytest.fixture(scope="module")
def ten_steps():
    plan = plan_walk(TALOS, steps=10, stride=0.2, timing=Timing(single_support=0.8, double_support=0.2))
    return plan, generate(plan, TALOS)


def test_discretisation_is_exact_for_constant_jerk():
    m = CartTable(0.8, TS)
    u = np.full((200, 2), 0.7)
    x = m.simulate(u, np.zeros(6))
    t = TS * np.arange(1, 201)
    assert np.allclose(x[:, 0], 0.7 * t**3 / 6, rtol=1e-12, atol=1e-15)
    assert np.allclose(x[:, 1], 0.7 * t**2 / 2, rtol=1e-12, atol=1e-15)
    # and the recursion of eq. 7
    xk, A1, B1 = np.zeros(6), m.A1, m.B1
    for k in range(200):
        xk = A1 @ xk + B1 @ u[k]
    assert np.allclose(xk, x[-1], rtol=1e-12)


def test_output_is_the_zmp_of_eq_2():
    m = CartTable(0.9, TS)
    x = np.array([0.3, 0.1, -2.0, -0.2, 0.0, 1.5])
    assert np.allclose(m.C1 @ x, [0.3 - 0.9 / 9.81 * -2.0, -0.2 - 0.9 / 9.81 * 1.5])


def test_invalid_model_parameters():
    with pytest.raises(ParameterError):
        CartTable(-1.0, TS)
    with pytest.raises(ParameterError):
        CartTable(0.8, 0.0)
    with pytest.raises(ParameterError):
        PreviewOptions(r=float("nan"))


def test_tracks_the_reference_on_the_ten_step_walk(ten_steps):
    _, p = ten_steps
    err = np.linalg.norm(p.zmp - p.zmp_reference, axis=1)
    inner = (p.t > 1.0) & (p.t < p.t[-1] - 1.0)
    assert err[inner].max() < 0.005
    assert err.max() < 0.01  # the start included: no kick
    assert p.metrics["zmp_error_max"] == pytest.approx(err.max())


def test_zmp_stays_in_the_support_polygon(ten_steps):
    _, p = ten_steps
    assert p.metrics["support_margin_min"] > 0.02


def test_model_zmp_is_the_cart_table_output(ten_steps):
    _, p = ten_steps
    # p = x - zc/g x'' with x'' from the CoM by finite differences (eq. 2)
    acc = (p.com[2:, :2] - 2 * p.com[1:-1, :2] + p.com[:-2, :2]) / TS**2
    zmp = p.com[1:-1, :2] - TALOS.com_height / 9.81 * acc
    assert np.abs(zmp - p.zmp[1:-1]).max() < 2e-4  # O(Ts^2 x'''') from the differences


def test_starts_and_ends_at_rest(ten_steps):
    plan, p = ten_steps
    c0 = 0.5 * (plan.footsteps[0].position() + plan.footsteps[1].position()) + [TALOS.sole.center_x, 0.0]
    assert np.allclose(p.com[0, :2], c0, atol=1e-12)
    assert np.abs(p.jerk[0]).max() == 0.0
    v = np.diff(p.com[:, :2], axis=0) / TS
    # the preview sees the first move coming and starts the CoM from rest while the ZMP
    # stays near the reference: a gentle start, no kick
    assert np.abs(v[0]).max() < 1e-4
    assert np.abs(p.zmp[p.t < 1.0] - p.zmp_reference[p.t < 1.0]).max() < 0.005
    # at the end: the CoM has settled over the middle of the last two feet
    end = p.zmp_reference[-1]
    assert np.linalg.norm(p.com[-1, :2] - end) < 1e-3
    assert np.abs(v[-1]).max() < 2e-3  # [m/s]; it converges with the pendulum's sqrt(zc/g)
    a = np.diff(v, axis=0) / TS
    assert np.abs(a[-1]).max() < 0.02


@pytest.mark.parametrize("turn", [0.0, 0.15])
def test_moved_and_turned_plan_gives_moved_and_turned_pattern(turn):
    plan = plan_walk(TALOS, steps=6, stride=0.15, turn=turn)
    dx, dy, th = 3.2, -1.7, 2.4
    p = generate(plan, TALOS)
    q = generate(plan.moved(dx, dy, th), TALOS)
    R = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])
    assert np.abs(p.com[:, :2] @ R.T + [dx, dy] - q.com[:, :2]).max() < 1e-9
    assert np.abs(p.zmp @ R.T + [dx, dy] - q.zmp).max() < 1e-9
    assert np.abs(p.zmp_reference @ R.T + [dx, dy] - q.zmp_reference).max() < 1e-9


def test_stepper_equals_batch():
    plan = plan_walk(TALOS, steps=4, stride=0.2, turn=0.1)
    p = generate(plan, TALOS)
    tl = build_timeline(plan, TALOS)
    st = CartTableEngine().stepper(TALOS, TS, PreviewOptions())
    st.reset(tl.zmp_reference[0])
    ref = tl.zmp_reference
    out = np.array([st.step(ref[k : k + st.horizon])[1] for k in range(1, len(ref))])
    assert np.abs(out[:, [0, 3]] - p.com[1:, :2]).max() < 1e-10


def test_json_form_has_the_wire_fields(ten_steps):
    _, p = ten_steps
    j = p.to_json()
    for key in (
        "robot",
        "engine",
        "sampling_period",
        "t",
        "com",
        "zmp_reference",
        "zmp",
        "footsteps",
        "support_polygons",
        "metrics",
    ):
        assert key in j
    assert len(j["t"]) == len(j["com"]) == len(j["zmp"]) == p.n_samples
    assert {"side", "x", "y", "yaw", "lift_off", "touch_down"} <= set(j["footsteps"][2])
    for k in ("zmp_error_max", "zmp_error_rms", "support_margin_min", "compute_seconds"):
        assert isinstance(j["metrics"][k], float)
