"""MuJoCo simulation of a pattern: the model matches pinocchio's, the CoP is the ZMP, falls are found."""

import re
import types
from pathlib import Path

import mujoco
import numpy as np
import pinocchio as pin
import pytest

from engine.errors import EngineError, ParameterError, RobotError
from engine.generate import generate
from engine.planning.footsteps import Footstep, Timing, plan_walk
from engine.planning.timeline import convex_hull, signed_distance, sole_polygon
from engine.robots.registry import load_robot
from engine.simulation.meshes import readable_mesh
from engine.simulation.model import build_model
from engine.simulation.pipeline import add_simulation
from engine.simulation.run import SimulationOptions, simulate
from engine.simulation.servo import servo_parameters
from engine.wholebody.ik import solve_ik
from engine.wholebody.zmp import multibody_zmp

HRP4C = Path(__file__).resolve().parents[1].parent / "shared" / "robots" / "hrp4c_description"
ROBOTS = ["talos", pytest.param("hrp4c", marks=pytest.mark.skipif(not HRP4C.is_dir(), reason="HRP-4C description not beside the repo"))]
TS = 0.005  # [s] the patterns' sampling period


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


@pytest.fixture(scope="module")
def two_step_walk(talos):
    """A 2-step cart-table walk with its simulation part, through generate (the include flag)."""
    plan = plan_walk(talos.params, steps=2, stride=0.2, timing=Timing(single_support=0.8, double_support=0.2))
    return generate(plan, talos, include={"joints", "simulation"})


def _support_polygon(robot, q):
    """Convex hull of both sole rectangles of configuration q (feet flat on the ground) [m]."""
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, q)
    soles = []
    for side in ("left", "right"):
        m = data.oMf[robot.model.getFrameId(robot.sole_frames[side])]
        yaw = float(np.arctan2(m.rotation[1, 0], m.rotation[0, 0]))
        soles.append(sole_polygon(Footstep(side, float(m.translation[0]), float(m.translation[1]), yaw), robot.params))
    return convex_hull(np.vstack(soles))


@pytest.mark.parametrize("name", ROBOTS)
def test_mujoco_model_is_the_pinocchio_model(name):
    """Same URDF in both: joints matched by name, masses equal, sole sites on the sole frames."""
    robot = load_robot(name)
    sim = build_model(robot)
    m = sim.model
    assert np.isclose(m.body_mass.sum(), robot.mass, rtol=1e-9)
    for i, joint in enumerate(robot.joint_names):
        jid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, joint)
        assert sim.qpos_adr[i] == m.jnt_qposadr[jid]
        assert mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, int(sim.actuator[i])) == joint
    # a posture away from the rest one, inside the joint limits, base moved and turned
    rng = np.random.default_rng(0)
    model = robot.model
    q = pin.randomConfiguration(model, np.maximum(model.lowerPositionLimit, -2.0), np.minimum(model.upperPositionLimit, 2.0))
    q[:3] = rng.uniform(-1.0, 1.0, 3)
    assert np.allclose(sim.q_of(sim.qpos_of(q)), q)
    data = mujoco.MjData(m)
    data.qpos[:] = sim.qpos_of(q)
    mujoco.mj_kinematics(m, data)
    pdata = model.createData()
    pin.framesForwardKinematics(model, pdata, q)
    for side in ("left", "right"):
        frame = pdata.oMf[model.getFrameId(robot.sole_frames[side])]
        site = sim.sole_sites[side]
        assert np.allclose(data.site_xpos[site], frame.translation, atol=1e-9)
        assert np.allclose(data.site_xmat[site].reshape(3, 3), frame.rotation, atol=1e-9)
    # servo torques bounded by the URDF's effort limits
    assert np.allclose(m.actuator_forcerange[sim.actuator, 1], sim.gains.effort)


def test_standing_robot_stays_up_five_seconds_with_its_cop_in_the_support_polygon(talos):
    n = int(round(5.0 / TS)) + 1
    q = np.tile(talos.q_init, (n, 1))
    res = simulate(talos, q, TS)  # after the default settling in q_init
    assert res.walked and res.fall_time is None
    assert res.q.shape == q.shape
    margin = signed_distance(res.cop, _support_polygon(talos, talos.q_init))
    assert np.all(margin > 0.0)
    # standing still: the ground carries the weight
    assert np.allclose(res.contact_force[:, 2], talos.mass * 9.81, rtol=0.02)


def test_measured_cop_is_the_multibody_zmp_of_the_simulated_motion(talos, two_step_walk):
    """CoP of the contact forces = multi-body ZMP (centroidal, pinocchio) of the simulated q.

    Both sides see the same motion: the CoP is of the contact wrench averaged with the
    triangular window that the second difference over Ts applies to MuJoCo's semi-implicit
    steps, so the linear momentum balance holds exactly at the samples. What is left is the
    finite-difference error of the angular momentum and of the CoM, O(Ts^2) times their third
    derivatives (micrometres for a walk), and the servos' implicit damping that MuJoCo applies
    after the contact solve. Tolerance 1 mm: three orders of magnitude below the sole
    (0.21 x 0.138 m) and the CoP errors a pattern is judged by (tens of mm), far above that
    O(Ts^2) remainder. Only while no sole slides (the slip bound held).
    """
    sim = two_step_walk.extras["simulation"]
    assert sim["walked"] and sim["slip_max"] < 0.003
    q = np.array(sim["q"])
    cop = np.array(sim["cop"], dtype=float)
    mb = multibody_zmp(talos, q, TS).zmp
    # the end samples' finite differences are one-sided
    assert np.abs(cop[1:-1] - mb[1:-1]).max() < 1e-3


def test_simulation_part_of_a_walked_pattern(talos, two_step_walk):
    p = two_step_walk
    sim = p.to_json()["simulation"]
    n = p.n_samples
    assert sim["walked"] and sim["fall_time"] is None and sim["fall_reason"] is None
    assert len(sim["q"]) == n and len(sim["q"][0]) == talos.nq and len(sim["cop"]) == n
    cop = np.array(sim["cop"])
    err = np.linalg.norm(cop - p.zmp_reference, axis=1)
    assert np.isclose(sim["cop_error_max"], err.max()) and np.isclose(sim["cop_error_rms"], np.sqrt(np.mean(err**2)))
    final, planned = np.array(sim["final_base"]), np.array(sim["final_base_planned"])
    assert np.isclose(sim["base_drift"], np.linalg.norm(final[:2] - planned[:2]))
    assert np.allclose(planned[:2], p.joints.q[-1, :2])
    # it walked where the plan goes (a drift below the slip bound of the run)
    assert sim["base_drift"] < SimulationOptions().max_slip
    assert sim["simulated_seconds"] > p.t[-1] and sim["sim_seconds"] > 0.0
    assert p.metrics["simulation_walked"] is True


@pytest.fixture(scope="module")
def toppling(talos):
    """The CoM led 0.2 m ahead of the ankles, 0.1 m past the toes: the static ZMP leaves the feet."""
    n = int(round(2.0 / TS))
    s = np.clip(np.arange(n) / int(round(0.6 / TS)), 0.0, 1.0)
    com = np.tile([0.0, 0.0, talos.params.com_height], (n, 1))
    com[:, 0] = 0.2 * s * s * (3.0 - 2.0 * s)
    half = 0.5 * talos.params.foot_spacing
    feet = {"left": np.tile([0.0, half, 0.0, 0.0], (n, 1)), "right": np.tile([0.0, -half, 0.0, 0.0], (n, 1))}
    q = solve_ik(talos, com, feet, q_start=talos.q_init).q
    front = _support_polygon(talos, talos.q_init)[:, 0].max()
    assert com[-1, 0] > front + 0.09  # the pattern really is unstable
    return q


def test_pattern_with_its_zmp_outside_the_feet_is_a_fall(talos, toppling):
    res = simulate(talos, toppling, TS)
    assert not res.walked
    assert 0.0 < res.fall_time < 2.0 and res.fall_reason
    assert res.q.shape[0] == round(res.fall_time / TS)


# Which criterion fired, by the words of its reason (its kind, not its wording)
SLID, TILTED, DROPPED = r"\bsl(id|ip)", r"\btilt", r"\b(dropp|height|below plan)"


def _fell_by(res, kind: str, figure: float, bound: float) -> None:
    """The fall is this criterion's, at the first sample past its bound (5 ms: a few % beyond it)."""
    assert not res.walked and res.fall_reason is not None and re.search(kind, res.fall_reason), res.fall_reason
    assert res.q.shape[0] == round(res.fall_time / TS)
    assert bound < figure < 1.2 * bound, (figure, bound)


def test_a_toppling_robot_trips_the_tilt_criterion(talos, toppling):
    """A tilt bound below the tilt the toppling reaches before any other bound: the tilt fires."""
    opts = SimulationOptions(max_tilt=0.1)
    res = simulate(talos, toppling, TS, opts)
    _fell_by(res, TILTED, res.tilt_max, opts.max_tilt)
    assert res.height_drop_max < opts.max_height_drop and res.slip_max < opts.max_slip
    assert not re.search(SLID, res.fall_reason) and not re.search(DROPPED, res.fall_reason)


def test_a_toppling_robot_trips_the_height_criterion(talos, toppling):
    opts = SimulationOptions(max_tilt=3.0, max_slip=1.0, max_height_drop=0.05)
    res = simulate(talos, toppling, TS, opts)
    _fell_by(res, DROPPED, res.height_drop_max, opts.max_height_drop)
    assert res.tilt_max > 0.1  # it tilted past the bound of the test above: only the height bound judged it


def test_a_walk_on_a_slippery_floor_trips_the_slip_criterion(talos, two_step_walk):
    """Friction 0.05: the stance sole cannot carry the walk's horizontal force (about 0.1 of the weight)."""
    import dataclasses

    from engine.simulation.servo import DEFAULT

    assert two_step_walk.extras["simulation"]["slip_max"] < 0.003  # on the robot's own floor it does not slide
    opts = SimulationOptions(max_tilt=3.0, max_height_drop=1.0, max_slip=0.01, servo=dataclasses.replace(DEFAULT, friction=0.05))
    res = simulate(talos, two_step_walk.joints.q, TS, opts)
    _fell_by(res, SLID, res.slip_max, opts.max_slip)
    assert res.tilt_max < 0.1 and res.height_drop_max < 0.01


def test_bad_input_is_a_clear_engine_error(talos, two_step_walk):
    q = np.tile(talos.q_init, (10, 1))
    with pytest.raises(ParameterError) as e:
        simulate(talos, q[:, :-1], TS)
    assert e.value.field == "joints.q"
    bad = q.copy()
    bad[3, 9] = np.nan
    with pytest.raises(ParameterError):
        simulate(talos, bad, TS)
    with pytest.raises(ParameterError):
        simulate(talos, q[:1], TS)
    with pytest.raises(ParameterError) as e:
        simulate(talos, q, 0.0025)  # 2.5 ms is not a whole number of 1 ms steps
    assert e.value.field == "simulation.timestep"
    with pytest.raises(ParameterError) as e:
        SimulationOptions(max_tilt=-1.0)
    assert e.value.field == "simulation.max_tilt"
    from dataclasses import replace

    with pytest.raises(ParameterError) as e:
        add_simulation(replace(two_step_walk, joints=None), talos)
    assert e.value.field == "include"
    with pytest.raises(ParameterError):
        generate(plan_walk(talos.params, steps=2), talos, include={"simulate"})


def test_robot_file_simulation_table_is_checked(tmp_path):
    path = tmp_path / "bot.toml"
    path.write_text("[simulation]\nsaturation_angle = 0.02\ndamping_ratio = 0.7\n")
    p = servo_parameters(types.SimpleNamespace(source=str(path)))
    assert (p.saturation_angle, p.damping_ratio) == (0.02, 0.7)
    path.write_text("[simulation]\nstiffness = 3.0\n")
    with pytest.raises(RobotError) as e:
        servo_parameters(types.SimpleNamespace(source=str(path)))
    assert "stiffness" in e.value.message
    path.write_text("[simulation]\nfriction = -1.0\n")
    with pytest.raises(RobotError):
        servo_parameters(types.SimpleNamespace(source=str(path)))


def test_meshes_mujoco_cannot_read_are_converted_once(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    pytest.importorskip("collada")
    src = tmp_path / "box.dae"
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(str(src))
    cache = tmp_path / "cache"
    out = readable_mesh(src, cache)
    assert out.suffix == ".stl" and out.parent == cache
    assert np.allclose(trimesh.load(str(out)).extents, (0.1, 0.2, 0.3))
    stamp = out.stat().st_mtime_ns
    assert readable_mesh(src, cache) == out and out.stat().st_mtime_ns == stamp
    stl = tmp_path / "box.stl"
    trimesh.creation.box().export(str(stl))
    assert readable_mesh(stl, cache) == stl  # MuJoCo reads STL as it is
    with pytest.raises(EngineError):
        readable_mesh(tmp_path / "missing.dae", cache)


def test_walks_endpoint_and_cli_take_the_simulation_flag(tmp_path):
    from fastapi.testclient import TestClient

    from app.cli import main
    from app.main import create_app
    from app.settings import Settings

    with TestClient(create_app(Settings(pool="thread", workers=1)), raise_server_exceptions=False) as client:
        walk = {"engine": "cart_table", "walk": {"steps": 1, "stride": 0.1}, "include": {"simulation": True}}
        r = client.post("/api/v1/walks", json=walk)
        assert r.status_code == 200, r.text
        p = r.json()
        assert p["simulation"]["walked"] is True
        assert len(p["simulation"]["q"]) == len(p["t"]) == len(p["simulation"]["cop"])
        assert "joints" in p  # the simulation implies the IK
        r = client.post("/api/v1/walks", json={**walk, "include": {"simulation": "yes"}})
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "include", "simulation"]
    out = tmp_path / "w.json"
    assert main(["walk", "--steps", "1", "--stride", "0.1", "--simulate", "--out", str(out)]) == 0
    assert "simulation" in out.read_text()
