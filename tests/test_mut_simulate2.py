"""engine.simulation.run.simulate judged whole again (issue 18, session 11): what simulate hands the model
builder, the settling's reference, and a trajectory of integers. Each test runs a few samples of MuJoCo in
its own body (the model built once per process by engine.simulation.run.sim_model)."""

from __future__ import annotations

import numpy as np

from engine.simulation import run
from engine.simulation.run import SimulationOptions, simulate

TS = 0.005  # [s]


def _rows(robot):
    model = robot.model
    return np.array([model.idx_qs[model.getJointId(name)] for name in robot.joint_names])


def test_the_mesh_folder_and_the_options_reach_the_model_builder(monkeypatch, talos, tmp_path):
    """simulate takes its model from sim_model with the options' timestep and servos and the caller's
    mesh folder (where meshes MuJoCo cannot read are converted)."""
    seen = []
    real = run.sim_model

    def sim_model(robot, timestep, servo=None, cache_dir=None):
        seen.append((robot, timestep, servo, cache_dir))
        return real(robot, timestep, servo, cache_dir)

    monkeypatch.setattr(run, "sim_model", sim_model)
    simulate(talos, np.tile(talos.q_init, (2, 1)), TS, SimulationOptions(settle=0.0), cache_dir=tmp_path)
    assert seen == [(talos, 0.0005, None, tmp_path)]


def test_the_settling_holds_the_first_sample_s_posture(talos):
    """While it settles the robot holds q_0 (not the next sample's posture): at sample 0 the elbow is
    at q_0 within the servos' sag, although sample 1 bends it 0.1 rad further."""
    q = np.tile(talos.q_init, (2, 1))
    rows = _rows(talos)
    elbow = rows[talos.joint_names.index("arm_left_4_joint")]
    q[1, elbow] += 0.1
    res = simulate(talos, q, TS, SimulationOptions(settle=0.1))
    assert res.q.shape[0] >= 1
    assert abs(res.q[0, elbow] - q[0, elbow]) < 0.02 < abs(res.q[0, elbow] - q[1, elbow])


def test_a_trajectory_of_integers_is_simulated_as_numbers(talos):
    """A trajectory read back from JSON may hold integers: the run is the one of the same floats, and
    the simulated configurations are floats (not truncated to the input's integer type)."""
    q = np.zeros((2, talos.nq), dtype=int)
    q[:, 2] = 1  # the base 1 m up, legs straight: no sample is judged before the first is recorded
    q[:, 6] = 1  # identity quaternion
    ints = simulate(talos, q, TS, SimulationOptions(settle=0.0))
    floats = simulate(talos, q.astype(float), TS, SimulationOptions(settle=0.0))
    assert ints.q.dtype == np.float64 and ints.q.shape == floats.q.shape and ints.q.shape[0] >= 1
    assert np.array_equal(ints.q, floats.q) and np.array_equal(ints.cop, floats.cop, equal_nan=True)
    assert not np.array_equal(ints.q[-1], np.round(ints.q[-1]))  # the state is not whole numbers
