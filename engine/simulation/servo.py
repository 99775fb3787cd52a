"""The joint servos of the simulated robot: PD gains per joint from its own inertia and load.

Every actuated joint i is a PD servo with torque

    tau_i = kp_i (q_ref_i - q_i) + kv_i (v_ref_i - v_i) + tau_ff_i,    |tau_i| <= effort_i

(effort_i: the URDF's effort limit, read by pinocchio: a torque bound only, never a gain), with

    kp_i = min(L_i w_s^2, I_i (w / dt)^2),    kv_i = 2 zeta sqrt(kp_i I_i)

where, in the initial posture q_init,

* I_i = 1 / (M^-1)_ii: the smallest inertia joint i can see, every other degree of freedom of
  the floating robot free (its foot in the air);
* L_i = 1 / (P_s)_ii, largest over the two soles s, P_s = M^-1 - M^-1 J_s^T (J_s M^-1 J_s^T)^-1 J_s M^-1
  the inverse inertia of the robot standing on sole s (J_s its 6-row frame Jacobian): the
  inertia the joint moves under load. A stance ankle carries the whole body (TALOS's ankle roll:
  I = 0.0068 kg m^2 foot free, L = 11 kg m^2 standing), an arm joint the same on either foot (L = I);
* w_s: the loaded servo's natural frequency, the tracking bandwidth of the joint under load [rad/s];
* w / dt: the bound of the integrator on the fastest loop, on the smallest inertia. MuJoCo's
  implicit-fast integrator takes the damping implicitly and the stiffness explicitly; for a
  servo k, c on inertia m at step dt (w = dt sqrt(k / m), zeta = c / (2 sqrt(k m))) that scheme
  is stable for w^2 < 4 + 4 zeta w (zeta = 1: w < 4.83), as long as the torque is not at its
  bound (a clamped torque has no velocity derivative) and nothing else is stiff on that inertia.
  A foot on the ground is: the contact's own stiffness acts on the foot's small inertia beside
  the ankle servo's. w = 1: at w = 1.5 (1 ms steps) TALOS's stance feet chattered and the
  measured CoP's RMS error on the turning walk was 49.7 mm against 3.1 mm, and hung by its base
  with every torque at its bound its ankle pitch kept a limit cycle at w = 2. The ankles' loaded
  stiffness the fast walk needs therefore comes from a shorter step, not a larger w: the
  simulation's default step is 0.5 ms (engine.simulation.run), four times the 1 ms bound's;
* zeta: the damping ratio on the smallest inertia (the swing). Under load the same kv damps
  less; damping on L instead (zeta on the stance) made the fast walk drift (placement errors
  of 28-96 mm on 10 steps of 0.3 m at 0.6 s / 0.1 s, against 6 mm, while the rule was chosen at w = 2).

Why: the joints whose loaded inertia is far above their free one (the ankles: L / I = 120 for
TALOS's pitch, 1600 for its roll, 13000 for the G1's roll) are the ones the integrator bound
caps; the old rule (kp = min(effort / theta, I 1000^2) at 1 ms steps: effort limits as gains)
left TALOS's stance ankle roll at 25 rad/s and its pitch at 89 rad/s, and 10 steps of
0.3 m at 0.6 s / 0.1 s slid the soles (34 mm): the stance foot, soft under the body, let the
swing foot land 60-75 ms early and low while still moving at 0.2 m/s, and the trailing toe drag
after lift-off (impacts of 2.4 kN on a sole planned in the air: bench/bench_servo.py). With this rule at 0.5 ms the loaded loops of those ankles run at 50 and 178 rad/s.

The figures are stated per robot: a robot file's optional table

    [simulation]
    stance_bandwidth = 200.0  # w_s [rad/s]
    step_bandwidth = 1.0      # w = w_max dt [-]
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
        stance_bandwidth: w_s, every servo's natural frequency on the inertia it moves under load [rad/s].
        step_bandwidth: w, bound on every servo's natural frequency on its smallest inertia, times
            the simulator step [-] (below the integrator's stability bound, module docstring).
        damping_ratio: zeta of every servo on its smallest inertia [-].
        friction: Coulomb friction coefficient between the soles and the ground [-].
    """

    stance_bandwidth: float = 200.0  # [rad/s]
    step_bandwidth: float = 1.0  # [-]
    damping_ratio: float = 1.0  # [-]
    friction: float = 1.0  # [-]

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0):
                raise RobotError(
                    f"simulation.{f.name} must be a positive number, got {v!r}", field=f"simulation.{f.name}"
                )
        bound = stability_bound(self.damping_ratio)
        if not self.step_bandwidth < bound:
            raise RobotError(
                f"simulation.step_bandwidth {self.step_bandwidth:g} is not below the integrator's stability bound "
                f"{bound:.3f} at damping ratio {self.damping_ratio:g}",
                field="simulation.step_bandwidth",
            )


def stability_bound(zeta: float) -> float:
    """Largest w = dt sqrt(k / m) of a servo whose damping the integrator takes implicitly: the
    root of w^2 = 4 + 4 zeta w, w = 2 (zeta + sqrt(zeta^2 + 1)) (module docstring) [-]."""
    return 2.0 * (zeta + math.sqrt(zeta * zeta + 1.0))


# w_s = 200 rad/s: TALOS's loaded knee (L = 1.45 kg m^2) at about the stiffness of the old rule's
# effort / theta (6e4 N m/rad); 300 rad/s put the torques at their bounds on 1-1.6 % of the steps of
# the fast walk, which then fell. A dry rubber sole on a hard floor has a friction coefficient of about 1.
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
        inertia: I_i, the smallest inertia of each joint (foot free), shape (nj,) [kg m^2].
        load_inertia: L_i, the inertia each joint moves standing on a sole, shape (nj,) [kg m^2].
    """

    kp: np.ndarray
    kv: np.ndarray
    effort: np.ndarray
    inertia: np.ndarray
    load_inertia: np.ndarray


def joint_inertias(robot: "Robot") -> tuple[np.ndarray, np.ndarray]:
    """(I, L) of every joint of ``robot.joint_names`` in q_init [kg m^2] (module docstring)."""
    model = robot.model
    data = model.createData()
    q = robot.q_init
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T  # pinocchio fills the upper triangle
    inv = np.linalg.inv(mass)
    idx = np.array([model.idx_vs[model.getJointId(n)] for n in robot.joint_names])
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    load = np.zeros(idx.size)
    for side in ("left", "right"):
        jac = pin.getFrameJacobian(model, data, model.getFrameId(robot.sole_frames[side]), pin.ReferenceFrame.LOCAL)
        mj = inv @ jac.T
        standing = inv - mj @ np.linalg.solve(jac @ mj, mj.T)
        load = np.maximum(load, 1.0 / np.diag(standing)[idx])
    return 1.0 / np.diag(inv)[idx], load


def joint_gains(robot: "Robot", params: ServoParameters, timestep: float) -> JointGains:
    """kp = min(L w_s^2, I (w / dt)^2), kv = 2 zeta sqrt(kp I) (module docstring).

    Args:
        timestep: the simulator step dt [s].
    """
    model = robot.model
    idx = np.array([model.idx_vs[model.getJointId(n)] for n in robot.joint_names])
    effort = np.asarray(model.effortLimit, dtype=float)[idx]
    if not np.all(effort > 0.0):
        bad = robot.joint_names[int(np.argmin(effort))]
        raise RobotError(
            f"{robot.name}: joint {bad!r} has no positive effort limit in the URDF; the servo needs one", field="urdf"
        )
    inertia, load = joint_inertias(robot)
    kp = np.minimum(load * params.stance_bandwidth**2, inertia * (params.step_bandwidth / timestep) ** 2)
    kv = 2.0 * params.damping_ratio * np.sqrt(kp * inertia)
    return JointGains(kp=kp, kv=kv, effort=effort, inertia=inertia, load_inertia=load)
