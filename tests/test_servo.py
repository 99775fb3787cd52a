"""The servo rule (engine.simulation.servo) as invariants, on TALOS, HRP-4C and the G1.

kp = min(L w_s^2, I (w / dt)^2), kv = 2 zeta sqrt(kp I): the tests check what the rule is for
(the coupled robot's fastest servo mode inside the integrator's stability bound; every joint's
loaded loop at w_s unless the bound caps it; the stance ankles stiffer than gravity's
destabilising stiffness of the body they carry) and the defining equations of I and L, not the
figures of one robot.
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from engine.errors import RobotError
from engine.robots.registry import example_robot_data_dir, load_robot
from engine.simulation.servo import DEFAULT, ServoParameters, joint_gains, joint_inertias, stability_bound

HRP4C = Path(__file__).resolve().parents[1].parent / "shared" / "robots" / "hrp4c_description"
DT = 0.001  # [s]

# The G1 (example-robot-data g1_description): its soles are the rectangle of the four contact
# spheres of each ankle roll link (x in [-0.05, 0.12], y in [-0.03, 0.03], 0.035 m below the link)
G1_FILE = """
name = "g1"
urdf = "{urdf}"
package_dirs = ["{packages}"]
step_height = 0.04
[sole_frames]
left = {{ name = "l_sole", parent = "left_ankle_roll_link", offset = [0.0, 0.0, -0.035] }}
right = {{ name = "r_sole", parent = "right_ankle_roll_link", offset = [0.0, 0.0, -0.035] }}
[sole]
length = 0.17
width = 0.06
center_x = 0.035
[posture]
bend = {{ left_hip_pitch_joint = -0.3, left_knee_joint = 0.6, left_ankle_pitch_joint = -0.3, right_hip_pitch_joint = -0.3, right_knee_joint = 0.6, right_ankle_pitch_joint = -0.3 }}
"""


def _g1(tmp_path_factory):
    robots = example_robot_data_dir() / "robots"
    urdf = robots / "g1_description" / "urdf" / "g1_29dof_rev_1_0.urdf"
    if not urdf.is_file():
        pytest.skip("example-robot-data has no g1_description")
    path = tmp_path_factory.mktemp("g1") / "g1.toml"
    path.write_text(
        G1_FILE.format(urdf=urdf, packages=example_robot_data_dir().parent)
    )  # package://example-robot-data/...
    return load_robot(str(path))


@pytest.fixture(scope="module", params=["talos", "hrp4c", "g1"])
def robot(request, tmp_path_factory):
    if request.param == "g1":
        return _g1(tmp_path_factory)
    if request.param == "hrp4c" and not HRP4C.is_dir():
        pytest.skip("HRP-4C description not beside the repo")
    return load_robot(request.param)


def _mass_matrix(robot) -> np.ndarray:
    data = robot.model.createData()
    m = pin.crba(robot.model, data, robot.q_init)
    return np.triu(m) + np.triu(m, 1).T


def _joint_v(robot) -> np.ndarray:
    return np.array([robot.model.idx_vs[robot.model.getJointId(n)] for n in robot.joint_names])


def test_inertias_are_the_free_and_the_standing_robot_s(robot):
    """I: the response of joint i's own acceleration to its torque, the floating robot free; L:
    the same standing on a sole (the sole's acceleration zero). Loading adds inertia: L >= I."""
    inertia, load = joint_inertias(robot)
    mass = _mass_matrix(robot)
    jv = _joint_v(robot)
    model, data = robot.model, robot.model.createData()
    pin.computeJointJacobians(model, data, robot.q_init)
    pin.updateFramePlacements(model, data)
    for k in (0, len(jv) // 2, len(jv) - 1):  # a unit torque on joint k, nothing else
        tau = np.zeros(model.nv)
        tau[jv[k]] = 1.0
        assert np.isclose(np.linalg.solve(mass, tau)[jv[k]], 1.0 / inertia[k], rtol=1e-8)
        # standing on each sole: [M J^T; J 0] [a; f] = [tau; 0]
        acc = []
        for side in ("left", "right"):
            jac = pin.getFrameJacobian(model, data, model.getFrameId(robot.sole_frames[side]), pin.LOCAL)
            kkt = np.block([[mass, jac.T], [jac, np.zeros((6, 6))]])
            acc.append(np.linalg.solve(kkt, np.concatenate([tau, np.zeros(6)]))[jv[k]])
        assert np.isclose(1.0 / min(acc), load[k], rtol=1e-6)
    assert np.all(load >= inertia * (1.0 - 1e-9))
    # the stance ankles carry the body: their loaded inertia is far above their own
    assert (load / inertia).max() > 50.0


def test_gains_follow_the_rule_and_the_integrator_bound_holds_on_the_coupled_robot(robot):
    p = DEFAULT
    g = joint_gains(robot, p, DT)
    cap = g.inertia * (p.step_bandwidth / DT) ** 2
    assert np.all(g.kp <= cap * (1.0 + 1e-12))
    assert np.all(g.kp <= g.load_inertia * p.stance_bandwidth**2 * (1.0 + 1e-12))
    # each gain is one of the two bounds: every loaded loop at w_s unless the integrator caps it
    assert np.allclose(np.minimum(cap, g.load_inertia * p.stance_bandwidth**2), g.kp, rtol=1e-12)
    assert np.allclose(g.kv, 2.0 * p.damping_ratio * np.sqrt(g.kp * g.inertia), rtol=1e-12)
    # the fastest mode of the servoed floating robot (M a = -K q): w dt inside the implicit-damping bound
    mass = _mass_matrix(robot)
    stiff = np.zeros_like(mass)
    jv = _joint_v(robot)
    stiff[jv, jv] = g.kp
    w_top = math.sqrt(np.linalg.eigvals(np.linalg.solve(mass, stiff)).real.max())
    assert w_top * DT < stability_bound(p.damping_ratio)
    assert w_top * DT < 1.1 * p.step_bandwidth  # the per-joint bound is the coupled robot's, nearly
    # a halved step raises the cap (the stiffness of capped joints) fourfold, never above w_s on L
    g2 = joint_gains(robot, p, DT / 2)
    assert np.all(g2.kp >= g.kp) and np.allclose(np.minimum(4.0 * cap, g.load_inertia * p.stance_bandwidth**2), g2.kp)


def test_stance_ankles_are_stiffer_than_gravity_s_destabilising_stiffness(robot):
    """The joint that carries the whole body (largest L / I) must hold it up: kp > m g zc."""
    g = joint_gains(robot, DEFAULT, DT)
    ratio = g.load_inertia / g.inertia
    gravity = robot.mass * 9.81 * robot.params.com_height
    for side_pair in np.argsort(-ratio)[:2]:  # the two ankles' most loaded joints
        assert g.kp[side_pair] > gravity


def test_servos_are_stable_in_mujoco_with_the_foot_in_the_air(robot):
    """The robot hung by its base (no contact, every joint free to move): a 0.05 rad step on every
    joint settles, never diverges: the explicit stiffness inside the integrator's bound."""
    from engine.simulation.model import build_model

    sim = build_model(robot, timestep=DT)
    m = sim.model
    m.opt.gravity[:] = 0.0
    data = mujoco.MjData(m)
    data.qpos[:] = sim.qpos_of(robot.q_init)
    target = data.qpos[sim.qpos_adr] + 0.05
    for _ in range(500):
        data.ctrl[sim.actuator] = target
        mujoco.mj_step(m, data)
    assert np.all(np.isfinite(data.qpos)) and data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number == 0
    assert np.abs(data.qvel[sim.dof_adr]).max() < 1.0  # settled, no oscillation left after 0.5 s


def test_a_step_bandwidth_beyond_the_integrator_s_bound_is_refused():
    assert math.isclose(stability_bound(1.0), 2.0 + 2.0 * math.sqrt(2.0))
    # the bound: w^2 = 4 + 4 zeta w
    for zeta in (0.3, 1.0, 2.0):
        w = stability_bound(zeta)
        assert math.isclose(w * w, 4.0 + 4.0 * zeta * w)
    with pytest.raises(RobotError) as e:
        ServoParameters(step_bandwidth=5.0, damping_ratio=1.0)
    assert e.value.field == "simulation.step_bandwidth"
