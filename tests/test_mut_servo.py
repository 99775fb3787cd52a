"""engine.simulation.servo's refusals and its robot-file table (issue 18): each figure of ServoParameters
must be a positive finite number below the integrator's bound, the [simulation] table is read from the
robot's file with its unknown keys named, and a joint without an effort limit is named. No simulation."""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from engine.errors import RobotError
from engine.simulation.servo import DEFAULT, ServoParameters, joint_gains, servo_parameters, stability_bound

FIELDS = ("stance_bandwidth", "step_bandwidth", "damping_ratio", "friction")


@pytest.mark.parametrize("name", FIELDS)
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan"), float("inf"), "1", None])
def test_each_servo_figure_must_be_a_positive_number_and_names_its_key(name, value):
    with pytest.raises(RobotError) as e:
        ServoParameters(**{name: value})
    assert e.value.field == f"simulation.{name}"
    assert e.value.message == f"simulation.{name} must be a positive number, got {value!r}"


def test_the_step_bandwidth_must_be_strictly_below_the_bound_at_its_damping():
    for zeta in (0.5, 1.0, 3.0):
        bound = stability_bound(zeta)
        assert ServoParameters(step_bandwidth=bound * 0.999, damping_ratio=zeta).step_bandwidth < bound
        with pytest.raises(RobotError) as e:
            ServoParameters(step_bandwidth=bound, damping_ratio=zeta)
        assert e.value.field == "simulation.step_bandwidth"
        assert e.value.message == (
            f"simulation.step_bandwidth {bound:g} is not below the integrator's stability bound "
            f"{bound:.3f} at damping ratio {zeta:g}"
        )
    assert ServoParameters(stance_bandwidth=3, step_bandwidth=1, damping_ratio=2, friction=1).stance_bandwidth == 3


def test_a_built_in_robot_has_the_default_servos():
    assert servo_parameters(SimpleNamespace(source="builtin")) is DEFAULT


def _robot_file(tmp_path, text):
    path = tmp_path / "r.toml"
    path.write_text(text)
    return SimpleNamespace(source=str(path)), path


def test_the_robot_file_s_simulation_table_sets_its_figures_and_the_rest_stay_default(tmp_path):
    robot, _ = _robot_file(tmp_path, 'name = "r"\n[simulation]\nfriction = 0.4\nstance_bandwidth = 150.0\n')
    assert servo_parameters(robot) == dataclasses.replace(DEFAULT, friction=0.4, stance_bandwidth=150.0)
    robot, _ = _robot_file(tmp_path, 'name = "r"\n')
    assert servo_parameters(robot) == DEFAULT


@pytest.mark.parametrize(
    "text, words",
    [
        ("[simulation]\nfriction = 0.4\nspeed = 2\ngain = 1\n", "unknown simulation keys ['gain', 'speed']; known: "),
        ("[simulation\n", "cannot read robot file"),
        ("simulation = 3\n", "[simulation] must be a table"),
    ],
)
def test_a_robot_file_s_bad_simulation_table_is_refused_naming_the_file(tmp_path, text, words):
    robot, path = _robot_file(tmp_path, text)
    with pytest.raises(RobotError) as e:
        servo_parameters(robot)
    assert str(path) in e.value.message and words in e.value.message
    assert e.value.field == ("robot" if "cannot read" in words else "simulation")
    if "unknown" in words:
        assert e.value.message.endswith(str(sorted(f.name for f in dataclasses.fields(ServoParameters))))


def test_a_missing_robot_file_is_refused_naming_it(tmp_path):
    with pytest.raises(RobotError) as e:
        servo_parameters(SimpleNamespace(source=str(tmp_path / "gone.toml")))
    assert e.value.field == "robot" and e.value.message.startswith(
        f"cannot read robot file {str(tmp_path / 'gone.toml')!r}: "
    )


def test_a_joint_without_an_effort_limit_is_named(talos):
    model = pin.Model(talos.model)
    names = list(talos.joint_names)
    effort = np.array(model.effortLimit)
    effort[model.idx_vs[model.getJointId(names[5])]] = 0.0
    model.effortLimit = effort
    robot = SimpleNamespace(model=model, joint_names=talos.joint_names, name="mybot")
    with pytest.raises(RobotError) as e:
        joint_gains(robot, DEFAULT, 0.001)
    assert e.value.field == "urdf"
    assert e.value.message == f"mybot: joint {names[5]!r} has no positive effort limit in the URDF; the servo needs one"
    # the gains' torque bound is the URDF's effort of each joint, in joint_names order
    gains = joint_gains(talos, DEFAULT, 0.001)
    idx = [talos.model.idx_vs[talos.model.getJointId(n)] for n in names]
    assert np.array_equal(gains.effort, np.asarray(talos.model.effortLimit)[idx])
