"""The joint servos of the simulated robot: PD gains per joint from three figures per robot.

Every actuated joint i is a PD servo with torque

    tau_i = kp_i (q_ref_i - q_i) + kv_i (v_ref_i - v_i) + tau_ff_i,    |tau_i| <= effort_i

(effort_i: the URDF's effort limit, read by pinocchio, so that it is not written twice), with

    kp_i = min(effort_i / theta, I_i w_max^2),    kv_i = 2 zeta sqrt(kp_i I_i)

* effort_i / theta: the servo gives its full torque at an error of theta [rad]. A stance
  joint must be stiffer than gravity's destabilising stiffness m g h of the body it carries
  (TALOS's ankle: 90 kg x 9.81 x 1 m = 0.9e3 N m/rad; effort / theta = 2e4 to 3e4 N m/rad);
* I_i w_max^2: no joint's loop faster than w_max [rad/s] on I_i = 1 / (M(q_init)^-1)_ii, the
  smallest inertia joint i can see (every other degree of freedom of the floating robot free
  to move). It bounds the explicit part of the integrator (MuJoCo's implicit-fast integrator
  takes the damping implicitly, not the stiffness): w_max dt must stay below 2; it also keeps
  URDF effort limits that are placeholders (HRP-4C: 100 N m on every joint, hands included)
  from making the light joints' loops unstable;
* zeta: the damping ratio on I_i.

The figures are stated per robot: a robot file's optional table

    [simulation]
    saturation_angle = 0.005  # theta [rad]
    max_bandwidth = 1000.0    # w_max [rad/s]
    damping_ratio = 1.0       # zeta [-]
    friction = 1.0            # sole-ground Coulomb friction coefficient [-]

and :data:`DEFAULT` for a robot without one (TALOS, built in).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from engine.errors import RobotError

if TYPE_CHECKING:
    from engine.robots.registry import Robot


@dataclass(frozen=True)
class ServoParameters:
    """The per-robot figures of the simulation.

    Attributes:
        saturation_angle: theta, joint error at which a servo gives its full effort [rad].
        max_bandwidth: w_max, bound on every servo's natural frequency on its smallest inertia [rad/s].
        damping_ratio: zeta of every servo [-].
        friction: Coulomb friction coefficient between the soles and the ground [-].
    """

    saturation_angle: float = 0.005  # [rad]
    max_bandwidth: float = 1000.0  # [rad/s]
    damping_ratio: float = 1.0  # [-]
    friction: float = 1.0  # [-]

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise RobotError(
                    f"simulation.{f.name} must be a positive number, got {v!r}", field=f"simulation.{f.name}"
                )


# TALOS: w_max dt = 1 at the 1 ms step (below the bound 2). theta = 0.005 rad: on the 10-step
# cart-table walk the measured CoP's RMS error is 18.8 mm against 32.8 mm with 0.01 rad and 75 mm
# with 0.02 rad (the pattern's own multi-body ZMP: 16.4 mm), so the servo adds little of its own
# (bench/bench_simulation.py's servo sweep). A dry rubber sole on a hard floor has a friction coefficient of about 1.
DEFAULT = ServoParameters()


def servo_parameters(robot: "Robot") -> ServoParameters:
    """The ``[simulation]`` table of the robot's file, or :data:`DEFAULT` (built-in robots)."""
    if robot.source == "builtin":
        return DEFAULT
    path = Path(robot.source)
    try:
        with path.open("rb") as fh:
            table = tomllib.load(fh).get("simulation", {})
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise RobotError(f"cannot read robot file {str(path)!r}: {exc}", field="robot") from exc
    if not isinstance(table, dict):
        raise RobotError(f"robot file {str(path)!r}: [simulation] must be a table", field="simulation")
    known = {f.name for f in fields(ServoParameters)}
    unknown = set(table) - known
    if unknown:
        raise RobotError(
            f"robot file {str(path)!r}: unknown simulation keys {sorted(unknown)}; known: {sorted(known)}",
            field="simulation",
        )
    return ServoParameters(**{k: table[k] for k in table})


@dataclass(frozen=True, eq=False)
class JointGains:
    """PD gains and torque bounds of the actuated joints, in ``robot.joint_names`` order.

    Attributes:
        kp: stiffness, shape (nj,) [N m/rad].
        kv: damping, shape (nj,) [N m s/rad].
        effort: torque bound from the URDF, shape (nj,) [N m].
        inertia: I_i the gains were set on, shape (nj,) [kg m^2].
    """

    kp: np.ndarray
    kv: np.ndarray
    effort: np.ndarray
    inertia: np.ndarray


def joint_gains(robot: "Robot", params: ServoParameters) -> JointGains:
    """kp = min(effort / theta, I w_max^2), kv = 2 zeta sqrt(kp I), I = 1 / (M(q_init)^-1)_ii (module docstring)."""
    model = robot.model
    data = model.createData()
    mass = pin.crba(model, data, robot.q_init)
    mass = np.triu(mass) + np.triu(mass, 1).T  # pinocchio fills the upper triangle
    idx = np.array([model.idx_vs[model.getJointId(n)] for n in robot.joint_names])
    inertia = 1.0 / np.diag(np.linalg.inv(mass))[idx]
    effort = np.asarray(model.effortLimit, dtype=float)[idx]
    if not np.all(effort > 0.0):
        bad = robot.joint_names[int(np.argmin(effort))]
        raise RobotError(
            f"{robot.name}: joint {bad!r} has no positive effort limit in the URDF; the servo needs one", field="urdf"
        )
    kp = np.minimum(effort / params.saturation_angle, inertia * params.max_bandwidth**2)
    kv = 2.0 * params.damping_ratio * np.sqrt(kp * inertia)
    return JointGains(kp=kp, kv=kv, effort=effort, inertia=inertia)
