"""Whole-body IK along a synthetic walk, and the multi-body ZMP computed two ways."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import IKError
from engine.robots.registry import load_robot
from engine.geometry import mean_yaw, rot_z, wrap_angle
from engine.wholebody.ik import solve_ik
from engine.wholebody.synthetic import synthetic_walk
from engine.wholebody.zmp import finite_differences, multibody_zmp, multibody_zmp_rnea

REPO_ROOT = Path(__file__).resolve().parents[1]
HRP4C_DIR = REPO_ROOT.parent / "shared" / "robots" / "hrp4c_description"
T = 0.005  # [s]
BOUND = 1e-10  # [m] the IK residual the multi-body ZMP needs


def _robot(name: str):
    if name == "hrp4c" and not HRP4C_DIR.is_dir():
        pytest.skip(f"HRP-4C description not found at {HRP4C_DIR}")
    return load_robot(name)


@pytest.fixture(scope="module", params=["talos", "hrp4c"])
def walk(request):
    """A turning synthetic walk of the robot and its IK solution."""
    robot = _robot(request.param)
    w = synthetic_walk(robot.params, steps=5, stride=0.15, turn=0.12, com_bob=0.01, sampling_period=T)
    result = solve_ik(robot, w.com, w.feet, footstep_index=w.footstep_index)
    return robot, w, result


def _yaw(rot: np.ndarray) -> float:
    return math.atan2(rot[1, 0], rot[0, 0])


def assert_at_targets(robot, data, q: np.ndarray, com: np.ndarray, feet: dict, tol: float) -> None:
    """Forward kinematics of ``q`` (into ``data``) puts the CoM at ``com`` and each sole at the position of its
    ``feet`` target (x, y, z, yaw), each within ``tol`` [m]."""
    model = robot.model
    pin.framesForwardKinematics(model, data, q)
    assert np.linalg.norm(pin.centerOfMass(model, data, q, False) - com) < tol
    for side in ("left", "right"):
        m = data.oMf[model.getFrameId(robot.sole_frames[side])]
        assert np.linalg.norm(m.translation - feet[side][:3]) < tol, side


def test_ik_meets_the_residual_bound(walk):
    robot, w, res = walk
    n = len(w.t)
    assert res.q.shape == (n, robot.model.nq)
    assert res.residual.shape == (n,)
    assert res.residual_max < BOUND
    assert res.residual_max == pytest.approx(res.residual.max())
    # warm-started, Newton needs few steps per sample
    assert res.iterations_mean < 3.0
    assert np.allclose(np.linalg.norm(res.q[:, 3:7], axis=1), 1.0, atol=1e-12)


def test_ik_postures_meet_every_task(walk):
    """Checked on the full model, independently of the solver's reduced one."""
    robot, w, res = walk
    model = robot.model
    data = model.createData()
    ids = {s: model.getFrameId(f) for s, f in robot.sole_frames.items()}
    torso = model.getFrameId(robot.torso_frame)
    leg_idx = [model.idx_qs[model.getJointId(j)] for s in ("left", "right") for j in robot.leg_joints[s]]
    other = np.setdiff1d(np.arange(7, model.nq), leg_idx)
    worst = 0.0
    for i in range(0, len(w.t), 7):
        q = res.q[i]
        pin.framesForwardKinematics(model, data, q)
        com = pin.centerOfMass(model, data, q, False)
        worst = max(worst, np.linalg.norm(com - w.com[i]))
        for side in ("left", "right"):
            m = data.oMf[ids[side]]
            target = w.feet[side][i]
            worst = max(worst, np.linalg.norm(m.translation - target[:3]))
            # flat: the sole's z axis is the world's; heading as asked
            assert np.allclose(m.rotation[:, 2], [0, 0, 1], atol=1e-10)
            assert abs(wrap_angle(_yaw(m.rotation) - target[3])) < 1e-10
        yaw_b = mean_yaw(w.feet["left"][i, 3], w.feet["right"][i, 3])
        for rot in (data.oMi[1].rotation, data.oMf[torso].rotation):
            assert np.allclose(rot[:, 2], [0, 0, 1], atol=1e-10)
            assert abs(wrap_angle(_yaw(rot) - yaw_b)) < 1e-10
        # arms, torso and head stay at rest
        assert np.array_equal(q[other], robot.q_rest[other])
    assert worst < 2 * BOUND
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    assert np.all(res.q[:, 7:] >= lo) and np.all(res.q[:, 7:] <= hi)


def test_ik_postures_are_smooth(walk):
    robot, w, res = walk
    _, a = finite_differences(robot.model, res.q, T)
    # a smooth (C2) motion gives bounded joint accelerations, not 1/T^2 spikes
    assert np.abs(a).max() < 200.0


def test_ik_across_the_yaw_cut():
    """Feet yaws either side of +-pi: the base must face pi, not 0."""
    robot = load_robot("talos")
    w = synthetic_walk(robot.params, steps=3, stride=0.1, turn=0.15, sampling_period=T)
    turn = math.pi - 0.2  # the whole walk turned about z, so that its yaws cross +-pi
    rot = np.array([[math.cos(turn), -math.sin(turn)], [math.sin(turn), math.cos(turn)]])
    feet = {}
    for side, f in w.feet.items():
        g = f.copy()
        g[:, :2] = f[:, :2] @ rot.T
        g[:, 3] = wrap_angle(f[:, 3] + turn)
        feet[side] = g
    com = w.com.copy()
    com[:, :2] = w.com[:, :2] @ rot.T
    assert np.any(np.sign(feet["left"][:, 3]) != np.sign(feet["right"][:, 3]))
    res = solve_ik(robot, com, feet)
    assert res.residual_max < BOUND
    for q in res.q[::20]:
        yaw_b = _yaw(pin.Quaternion(q[3:7]).matrix())
        assert abs(abs(yaw_b) - math.pi) < 0.3


def test_mean_yaw_takes_the_short_arc():
    assert mean_yaw(0.2, 0.4) == pytest.approx(0.3)
    assert abs(wrap_angle(mean_yaw(math.pi - 0.1, -math.pi + 0.1) - math.pi)) < 1e-12
    assert mean_yaw(-0.1, 0.1) == pytest.approx(0.0)


def test_unreachable_step_names_its_sample_and_footstep():
    robot = load_robot("talos")
    w = synthetic_walk(robot.params, steps=4, stride=0.15, sampling_period=T)
    feet = {s: f.copy() for s, f in w.feet.items()}
    # the third footstep lands 2 m ahead
    k = 3
    mover = "right" if k % 2 == 1 else "left"
    moving = np.flatnonzero(w.footstep_index == k)
    bad = moving[len(moving) // 2]
    feet[mover][bad:, 0] += 2.0
    with pytest.raises(IKError) as info:
        solve_ik(robot, w.com, feet, footstep_index=w.footstep_index)
    err = info.value
    assert err.sample == bad
    assert err.footstep == k
    assert err.residual > BOUND
    assert f"sample {bad}" in err.message and f"footstep {k}" in err.message
    assert err.evidence()["footstep"] == k


def test_a_joint_limit_in_the_way_is_respected_with_the_tasks_exact():
    """The left foot turned inwards past its hip yaw limit relative to the base (whose yaw is the
    mean of the feet yaws): the base yields, the hip yaw stops at its limit, the soles and the CoM
    stay exact."""
    robot = load_robot("talos")
    model = robot.model
    hip_yaw = robot.leg_joints["left"][0]
    i_hip = model.idx_qs[model.getJointId(hip_yaw)]
    lower = model.lowerPositionLimit[i_hip]
    yaw = 2.0 * lower - 0.1
    half = 0.5 * robot.params.foot_spacing
    n = 3
    com = np.tile([0.0, 0.0, robot.params.com_height - 0.02], (n, 1))
    feet = {"left": np.tile([0.0, half + 0.02, 0.0, yaw], (n, 1)), "right": np.tile([0.0, -half, 0.0, 0.0], (n, 1))}
    res = solve_ik(robot, com, feet, footstep_index=np.array([5, 5, 5]))
    assert res.limited.all()
    assert res.residual_max < BOUND
    lo, hi = model.lowerPositionLimit[7:], model.upperPositionLimit[7:]
    assert np.all(res.q[:, 7:] >= lo) and np.all(res.q[:, 7:] <= hi)
    assert res.q[:, i_hip] == pytest.approx(lower, abs=1e-12)  # at its stop, not through it
    data = model.createData()
    for q in res.q:
        assert_at_targets(robot, data, q, com[0], {side: f[0] for side, f in feet.items()}, 2 * BOUND)
        for side in ("left", "right"):
            m = data.oMf[model.getFrameId(robot.sole_frames[side])]
            assert abs(wrap_angle(_yaw(m.rotation) - feet[side][0, 3])) < 1e-10
        # the base yielded: it is no longer upright with the mean yaw (both hip yaws are at a stop:
        # yawing the base alone cannot give the left foot its turn)
        r = data.oMi[1].rotation
        assert np.linalg.norm(pin.log3(rot_z([mean_yaw(yaw, 0.0)])[0].T @ r)) > 1e-3


def test_no_motion_within_the_limits_is_an_ik_error():
    """Both feet turned inwards by more than the two hip yaws' ranges allow with any base yaw."""
    robot = load_robot("talos")
    model = robot.model
    lo_l = model.lowerPositionLimit[model.idx_qs[model.getJointId(robot.leg_joints["left"][0])]]
    hi_r = model.upperPositionLimit[model.idx_qs[model.getJointId(robot.leg_joints["right"][0])]]
    # left yaw - base yaw >= lo_l and right yaw - base yaw <= hi_r need 2 a <= hi_r - lo_l
    a = 0.5 * (hi_r - lo_l) + 0.3
    half = 0.5 * robot.params.foot_spacing + 0.05
    n = 2
    com = np.tile([0.0, 0.0, robot.params.com_height - 0.02], (n, 1))
    feet = {"left": np.tile([0.0, half, 0.0, -a], (n, 1)), "right": np.tile([0.0, -half, 0.0, a], (n, 1))}
    with pytest.raises(IKError) as info:
        solve_ik(robot, com, feet, footstep_index=np.array([5, 5]))
    assert "no motion within the joint limits" in info.value.message
    assert info.value.footstep == 5 and info.value.residual > BOUND


def test_no_limit_is_active_on_a_plain_walk(walk):
    _, _, res = walk
    assert not res.limited.any()  # the square system's postures, to the 1e-10 m bound


def test_ik_rejects_bad_shapes():
    robot = load_robot("talos")
    with pytest.raises(ValueError):
        solve_ik(robot, np.zeros((3, 2)), {"left": np.zeros((3, 4)), "right": np.zeros((3, 4))})
    with pytest.raises(ValueError):
        solve_ik(robot, np.zeros((3, 3)), {"left": np.zeros((3, 4)), "right": np.zeros((2, 4))})


# ---------------------------------------------------------------------------------------
# multi-body ZMP


def test_two_zmp_computations_agree_on_a_walk(walk):
    robot, w, res = walk
    a = multibody_zmp(robot, res.q, T)
    b = multibody_zmp_rnea(robot, res.q, T)
    assert a.zmp.shape == (len(w.t), 2)
    assert np.abs(a.zmp - b.zmp).max() < 1e-8
    assert np.abs(a.angular_momentum_rate - b.angular_momentum_rate).max() < 1e-6
    assert np.abs(a.com_acceleration - b.com_acceleration).max() < 1e-8
    # the CoM it sees is the one the IK was asked for
    assert np.abs(a.com - w.com).max() < 2 * BOUND
    # the walk moves: the ZMP leaves the CoM's projection
    assert np.abs(a.zmp - a.com[:, :2]).max() > 0.01
    assert a.mass == pytest.approx(robot.mass)


def test_zmp_is_near_the_cart_table_zmp(walk):
    """The multi-body ZMP differs from p = c - zc / g c'' by the limbs' momentum: centimetres."""
    robot, w, res = walk
    z = multibody_zmp(robot, res.q, T)
    c = w.com
    ddc = np.zeros_like(c)
    ddc[1:-1] = (c[2:] - 2 * c[1:-1] + c[:-2]) / T**2
    cart = c[:, :2] - c[:, 2:3] / 9.81 * ddc[:, :2]
    gap = np.abs(z.zmp - cart)
    assert gap.max() < 0.1  # [m] same order as the sole, not a wrong sign or scale


@pytest.mark.parametrize("name", ["talos", "hrp4c"])
def test_static_pose_zmp_is_the_com_projection(name):
    robot = _robot(name)
    q = np.array(robot.q_init)
    # moved and turned on the ground, arms elsewhere: still static
    q[:2] += [0.3, -0.2]
    q[3:7] = pin.Quaternion(pin.rpy.rpyToMatrix(0.0, 0.0, 0.7)).coeffs()
    q[-1] = 0.5 * (robot.model.lowerPositionLimit[-1] + robot.model.upperPositionLimit[-1])
    qs = np.tile(q, (4, 1))
    for fn in (multibody_zmp, multibody_zmp_rnea):
        z = fn(robot, qs, T)
        assert np.allclose(z.zmp, z.com[:, :2], atol=1e-9)
        assert np.allclose(z.contact_force, [[0.0, 0.0, robot.mass * 9.81]] * 4, rtol=1e-3)
    one = multibody_zmp(robot, q[None, :], T)
    assert np.allclose(one.zmp[0], one.com[0, :2], atol=1e-9)


def test_finite_differences_are_exact_for_a_quadratic_motion():
    robot = load_robot("talos")
    model = robot.model
    n = 9
    t = np.arange(n) * T
    acc_j = np.linspace(-1.0, 1.0, model.nv - 6)  # [rad/s^2]
    acc_b = np.array([0.3, -0.2, 0.1])  # [m/s^2] base translation, no rotation
    q = np.tile(robot.q_init, (n, 1))
    q[:, :3] += 0.5 * acc_b * t[:, None] ** 2
    q[:, 7:] += 0.5 * acc_j * t[:, None] ** 2
    v, a = finite_differences(model, q, T)
    assert np.allclose(a[:, :3], acc_b, atol=1e-8)
    assert np.allclose(a[:, 6:], acc_j, atol=1e-8)
    assert np.allclose(v[1:-1, 6:], acc_j * t[1:-1, None], atol=1e-10)
    # ends: one-sided velocity, repeated acceleration
    assert np.allclose(v[0, 6:], acc_j * T / 2, atol=1e-10)
    assert np.array_equal(a[0], a[1]) and np.array_equal(a[-1], a[-2])
    # the free-flyer shortcut equals pin.difference on the whole model
    d = pin.difference(model, q[3], q[4])
    assert np.allclose(v[3] + 0.5 * T * a[3], d / T, atol=1e-10)


@pytest.fixture(scope="module", params=["talos", "hrp4c"])
def compensated(request):
    """The synthetic walk solved with and without the upper body's yaw compensation."""
    robot = _robot(request.param)
    w = synthetic_walk(robot.params, steps=5, stride=0.15, turn=0.12, com_bob=0.01, sampling_period=T)
    plain = solve_ik(robot, w.com, w.feet, footstep_index=w.footstep_index)
    comp = solve_ik(robot, w.com, w.feet, footstep_index=w.footstep_index, yaw_compensation=True, sampling_period=T)
    return robot, w, plain, comp


def test_yaw_compensation_keeps_com_and_soles_and_meets_its_momentum_equation(compensated):
    """CoM and soles to the bound as without it; A_z v_i = I_zz w_b - I_up theta_{i-1} / tau at every sample."""
    from engine.wholebody.ik import YAW_RETURN_TIME, build_ik

    robot, w, plain, comp = compensated
    assert comp.residual_max < BOUND
    model = robot.model
    data = model.createData()
    ik = build_ik(robot, True)
    jq = model.idx_qs[model.getJointId(ik.yaw_joint)]
    theta = comp.q[:, jq] - robot.q_rest[jq]
    assert np.abs(theta).max() > 1e-3  # the upper body did move
    yaw_b = mean_yaw(w.feet["left"][:, 3], w.feet["right"][:, 3])
    worst = 0.0
    for i in range(1, comp.q.shape[0]):
        pin.centerOfMass(model, data, comp.q[i])
        v = pin.difference(model, comp.q[i - 1], comp.q[i]) / T
        ag = pin.ccrba(model, data, comp.q[i], v)
        target = (
            data.Ig.inertia[2, 2] * wrap_angle(yaw_b[i] - yaw_b[i - 1]) / T
            - ik.upper_inertia * theta[i - 1] / YAW_RETURN_TIME
        )
        worst = max(worst, abs(ag[5] @ v - target) * T / ik.upper_inertia)
        # the CoM (whole robot, upper body turned) and the soles where the walk puts them
        assert np.allclose(data.com[0], w.com[i], atol=1e-9)
    assert worst < BOUND
    pin.framesForwardKinematics(model, data, comp.q[-1])
    for side in ("left", "right"):
        assert np.allclose(
            data.oMf[model.getFrameId(robot.sole_frames[side])].translation, w.feet[side][-1, :3], atol=1e-9
        )
    assert theta[0] == 0.0


@pytest.mark.parametrize("name", ["talos", "hrp4c"])
def test_yaw_compensation_cancels_the_swing_legs_yaw_moment(name):
    """A straight cart-table walk (0.2 m steps, 0.8 s / 0.2 s, inside both robots' envelopes): its CoM keeps (c - p) along c''
    (the cart-table), so the needed yaw moment is L'_z, the swing legs'; the upper body takes most
    of it up (a turning walk keeps the base's own turning moment)."""
    from engine.generate import generate
    from engine.planning.footsteps import Timing, plan_walk
    from engine.planning.timeline import build_timeline
    from engine.wholebody.yaw_moment import needed_yaw_moment

    robot = _robot(name)
    plan = plan_walk(robot.params, steps=4, stride=0.2, timing=Timing(single_support=0.8, double_support=0.2))
    com, feet = generate(plan, robot).com, build_timeline(plan, robot.params).feet
    plain = solve_ik(robot, com, feet)
    comp = solve_ik(robot, com, feet, yaw_compensation=True, sampling_period=T)
    mb_plain, mb_comp = multibody_zmp(robot, plain.q, T), multibody_zmp(robot, comp.q, T)
    assert np.abs(needed_yaw_moment(mb_comp)).max() < 0.5 * np.abs(needed_yaw_moment(mb_plain)).max()
    # the ZMP (horizontal moments) moves by far less than the errors patterns are judged by
    assert np.abs(mb_comp.zmp - mb_plain.zmp).max() < 5e-3


def test_yaw_compensation_needs_the_sampling_period(compensated):
    robot, w, *_ = compensated
    with pytest.raises(ValueError):
        solve_ik(robot, w.com, w.feet, yaw_compensation=True)


def test_the_warm_start_extrapolates_polynomials_of_its_degree_exactly():
    """EXTRAPOLATION[m - 1] applied to the last m differences predicts the next sample of any polynomial
    of degree m exactly (and so is O(T^(m+1)) off on a smooth motion)."""
    from engine.wholebody.ik import EXTRAPOLATION

    rng = np.random.default_rng(3)
    t = np.arange(8) * T
    for m, coef in enumerate(EXTRAPOLATION, start=1):
        x = np.polyval(rng.normal(size=m + 1), t)
        d = np.diff(x)[::-1]  # newest first: x_i - x_i-1, x_i-1 - x_i-2, ...
        i = len(t) - 2  # predict x[-1] from x[:-1]
        guess = x[i] + sum(c * dk for c, dk in zip(coef, d[1 : m + 1]))
        assert guess == pytest.approx(x[-1], abs=1e-12)
        # and not a polynomial one degree higher (the order is what it says)
        y = x + t ** (m + 1)
        dy = np.diff(y)[::-1]
        assert abs(y[i] + sum(c * dk for c, dk in zip(coef, dy[1 : m + 1])) - y[-1]) > 1e-14


def test_with_yaw_compensation_one_newton_step_per_sample_meets_the_bound(compensated):
    """The warm start is what makes the whole body fast enough for the workspace (issue 13): the yaw
    equation's Newton step converges only linearly, so the guess must be close enough that one step
    reaches the bound on almost every sample, and the bound is still met on every one."""
    _robot_, _w, plain, comp = compensated
    assert comp.residual_max < BOUND and plain.residual_max < BOUND
    assert comp.iterations_mean < 1.2  # 1.76 with the quadratic guess on TALOS's 10-step walk
