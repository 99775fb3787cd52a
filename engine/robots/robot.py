"""A loaded robot (:class:`Robot`): what the registry builds and every layer above reads.

Its own module, below the IK that the registry needs to build one, so that the whole body
(which takes a Robot) and the registry (which makes one with the whole body's IK) do not
import each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Mapping

import numpy as np
import pinocchio as pin

from engine.robots.params import RobotParameters


@dataclass(frozen=True, eq=False)
class Robot:
    """A loaded robot: its multi-body model and what walking needs of it.

    Attributes:
        params: planning / cart-table parameters; com_height and foot_spacing measured on the model.
        model: pinocchio model, free-flyer root (q = x, y, z, qx, qy, qz, qw, joints...).
        urdf_path: the URDF it was built from.
        package_dirs: folders that resolve ``package://`` mesh URIs (viewer, MuJoCo).
        sole_frames: {"left": frame, "right": frame}, frames at the sole point on the ground
            plane, z up, x forward.
        q_init: initial half-sitting posture, feet flat at z = 0 around the origin, CoM above
            their midpoint at com_height, shape (nq,).
        q_rest: the rest posture whose non-leg joints (torso, arms, head) the IK keeps, (nq,).
        joint_names: joint names in pinocchio order, without universe and the root.
        leg_joints: {"left": names, "right": names}, hip to ankle: the joints the IK moves.
        torso_frame: frame kept upright with the base, or None.
        mass: total mass [kg].
        source: "builtin" or the robot file's path.
    """

    params: RobotParameters
    model: pin.Model
    urdf_path: Path
    package_dirs: tuple[Path, ...]
    sole_frames: Mapping[str, str]
    q_init: np.ndarray  # (nq,)
    q_rest: np.ndarray  # (nq,)
    joint_names: tuple[str, ...]
    leg_joints: Mapping[str, tuple[str, ...]]
    torso_frame: str | None
    mass: float  # [kg]
    source: str = "builtin"

    @property
    def name(self) -> str:
        return self.params.name

    @property
    def nq(self) -> int:
        return self.model.nq

    @property
    def nv(self) -> int:
        return self.model.nv
