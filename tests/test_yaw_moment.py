"""The yaw moment about the ZMP and the friction's capacity for it (engine.wholebody.yaw_moment)."""

import numpy as np
import pytest
from scipy.optimize import linprog

from engine.generate import generate
from engine.planning.footsteps import Timing, plan_walk
from engine.robots.registry import load_robot
from engine.simulation.run import simulate
from engine.simulation.servo import servo_parameters
from engine.wholebody.yaw_moment import needed_yaw_moment, sole_yaw_bounds, yaw_capacity, yaw_moment
from engine.wholebody.zmp import multibody_zmp

TS = 0.005  # [s]


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


@pytest.fixture(scope="module")
def turning_walk(talos):
    plan = plan_walk(
        talos.params, steps=4, stride=0.15, turn=0.2, timing=Timing(single_support=0.8, double_support=0.2)
    )
    return generate(plan, talos, include={"joints", "multibody"})


def _corner_lp(force, torque, x, y, mu, sense):
    """max (sense=-1) or min (sense=+1) tau_z over corner forces in friction pyramids summing to (f, tau_x, tau_y)."""
    corners = np.array([[x, y], [-x, y], [-x, -y], [x, -y]])
    # unknowns: (fx, fy, fz) per corner; |fx|, |fy| <= mu fz
    a_eq, b_eq = [], []
    for k in range(3):
        row = np.zeros(12)
        row[k::3] = 1.0
        a_eq.append(row), b_eq.append(force[k])
    row_x, row_y, row_z = np.zeros(12), np.zeros(12), np.zeros(12)
    for i, (px, py) in enumerate(corners):
        row_x[3 * i + 2] = py  # tau_x = sum p_y f_z
        row_y[3 * i + 2] = -px  # tau_y = -sum p_x f_z
        row_z[3 * i], row_z[3 * i + 1] = -py, px  # tau_z = sum p_x f_y - p_y f_x
    a_eq += [row_x, row_y]
    b_eq += [torque[0], torque[1]]
    a_ub = []
    for i in range(4):
        for k in (0, 1):
            for s in (1.0, -1.0):
                row = np.zeros(12)
                row[3 * i + k], row[3 * i + 2] = s, -mu
                a_ub.append(row)
    res = linprog(sense * row_z, A_ub=a_ub, b_ub=np.zeros(len(a_ub)), A_eq=a_eq, b_eq=b_eq, bounds=[(None, None)] * 12)
    return sense * res.fun if res.status == 0 else None


def test_sole_bounds_are_the_corner_forces_extreme_yaw_moments():
    """Caron et al.'s closed form = the LP over the four corners' friction pyramids (its definition)."""
    rng = np.random.default_rng(1)
    x, y, mu = 0.105, 0.069, 0.8
    checked = 0
    for _ in range(40):
        fz = rng.uniform(100.0, 900.0)
        f = np.array([rng.uniform(-0.5, 0.5) * mu * fz, rng.uniform(-0.5, 0.5) * mu * fz, fz])
        t = np.array([rng.uniform(-0.8, 0.8) * y * fz, rng.uniform(-0.8, 0.8) * x * fz, 0.0])
        lo, hi = sole_yaw_bounds(f[None], t[None], x, y, mu)
        lp_lo, lp_hi = _corner_lp(f, t, x, y, mu, 1.0), _corner_lp(f, t, x, y, mu, -1.0)
        if lp_lo is None:
            assert lo[0] > hi[0]  # no feasible wrench: the closed form's interval is empty too
            continue
        assert np.isclose(lo[0], lp_lo, atol=1e-6 * fz) and np.isclose(hi[0], lp_hi, atol=1e-6 * fz)
        checked += 1
    assert checked > 20


def test_needed_yaw_moment_is_the_measured_ground_moment_about_the_cop(talos, turning_walk):
    """n_z about the multi-body ZMP of the simulated q = MuJoCo's contact moment about its measured CoP.

    Same footing as the CoP test in test_simulation.py (the triangular window of the second
    difference); tolerance 0.1 N m against a yaw moment of some 5 N m on this walk. Its first half is
    simulated (700 of 1,401 samples: the first turning steps, with the walk's largest yaw moment; the
    identity holds sample by sample, and the whole walk cost twice the CPU).
    """
    res = simulate(talos, turning_walk.joints.q[:700], TS)
    assert res.walked
    nz = needed_yaw_moment(multibody_zmp(talos, res.q, TS))
    f, n, cop = res.contact_force, res.contact_moment, res.cop
    measured = n[:, 2] - (cop[:, 0] * f[:, 1] - cop[:, 1] * f[:, 0])
    assert np.abs(nz).max() > 2.0  # a turning walk needs a real yaw moment (20 times the tolerance)
    assert np.abs(measured[1:-1] - nz[1:-1]).max() < 0.1


def test_single_support_capacity_is_the_stance_soles_cone():
    """One sole on the ground: the bounds about the ZMP are the sole's moved from its centre."""
    x, y, mu = 0.1, 0.07, 1.0
    n = 3
    feet = {"left": np.tile([0.3, 0.1, 0.0, 0.4], (n, 1)), "right": np.tile([0.0, -0.1, 0.05, 0.0], (n, 1))}
    centres = {"left": np.array([0.01, 0.0]), "right": np.array([0.01, 0.0])}
    c, s = np.cos(0.4), np.sin(0.4)
    centre = np.array([0.3 + c * 0.01, 0.1 + s * 0.01])
    zmp = centre + np.array([[0.02, -0.01], [0.0, 0.0], [-0.03, 0.02]])
    force = np.array([[20.0, -10.0, 800.0], [0.0, 0.0, 800.0], [-40.0, 30.0, 900.0]])
    lo, hi = yaw_capacity(force, zmp, feet, centres, x, y, mu)
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world -> sole
    for k in range(n):
        d = zmp[k] - centre
        tau = np.array([d[1] * force[k, 2], -d[0] * force[k, 2], d[0] * force[k, 1] - d[1] * force[k, 0]])
        l_s, h_s = sole_yaw_bounds((rot @ force[k])[None], (rot @ tau)[None], x, y, mu)
        # n_z(p) = tau_z(centre) - ((p - centre) x f)_z
        assert np.isclose(lo[k], l_s[0] - tau[2]) and np.isclose(hi[k], h_s[0] - tau[2])
    assert np.isclose(hi[1], mu * (x + y) * 800.0) and np.isclose(lo[1], -hi[1])  # CoP at the centre, no shear


def test_double_support_capacities_add(talos):
    """ZMP midway between two parallel soles, no shear: each carries half, and the bounds add."""
    x, y, mu = 0.1, 0.07, 1.0
    feet = {"left": np.array([[0.0, 0.1, 0.0, 0.0]]), "right": np.array([[0.0, -0.1, 0.0, 0.0]])}
    centres = {"left": np.zeros(2), "right": np.zeros(2)}
    lo, hi = yaw_capacity(np.array([[0.0, 0.0, 900.0]]), np.array([[0.0, 0.0]]), feet, centres, x, y, mu)
    assert np.isclose(hi[0], mu * (x + y) * 900.0) and np.isclose(lo[0], -hi[0])


def test_pattern_reports_the_yaw_moment_and_its_ratio(talos, turning_walk):
    p = turning_walk
    moment, capacity = np.array(p.extras["yaw_moment"]), np.array(p.extras["yaw_moment_capacity"])
    assert moment.shape == capacity.shape == (p.n_samples,)
    assert np.all(capacity > 0.0)
    ratio = np.abs(moment) / capacity
    assert np.isclose(p.metrics["yaw_moment_ratio_max"], ratio.max())
    assert np.isclose(p.metrics["yaw_moment_max"], np.abs(moment).max())
    js = p.to_json()
    assert (
        len(js["yaw_moment"]) == p.n_samples
        and js["metrics"]["yaw_moment_ratio_max"] == p.metrics["yaw_moment_ratio_max"]
    )
    # the same figures from the pieces: the multi-body ZMP of the joints, the simulation's friction
    mb = multibody_zmp(talos, p.joints.q, TS)
    from engine.planning.timeline import build_timeline
    from engine.planning.footsteps import FootstepPlan

    plan = FootstepPlan(p.footsteps, Timing(single_support=0.8, double_support=0.2), TS)
    again = yaw_moment(talos, mb, build_timeline(plan, talos.params).feet)
    assert again.friction == servo_parameters(talos).friction
    assert np.allclose(again.moment, moment) and np.isclose(again.ratio_max, ratio.max())
