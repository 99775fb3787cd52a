"""The walking pattern: the one result type every engine returns, and its JSON form.

``Pattern.to_json()`` is the wire format: the CLI writes it and the HTTP API returns it
unchanged. Arrays are stored as numpy arrays and written as nested lists; optional parts
(whole-body joints, multi-body ZMP, simulation) are omitted from the JSON when absent.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from engine.planning.timeline import FootstepTiming, SupportPolygon
from engine.planning.footsteps import Footstep


@dataclass(frozen=True)
class Joints:
    """Whole-body joint trajectory.

    Attributes:
        names: joint names in pinocchio's order (free flyer excluded).
        q: (N, nq) configurations, free flyer first as x, y, z, qx, qy, qz, qw [m, -].
    """

    names: tuple[str, ...]
    q: np.ndarray

    def to_dict(self) -> dict:
        return {"names": list(self.names), "q": self.q.tolist()}


@dataclass(frozen=True)
class Pattern:
    """A walking pattern sampled at t_k = k Ts.

    Attributes:
        robot: robot name.
        engine: engine name.
        sampling_period: Ts [s].
        t: (N,) [s].
        com: (N, 3) CoM [m].
        zmp_reference: (N, 2) [m].
        zmp: (N, 2) the engine's model ZMP [m].
        footsteps: the plan's footsteps.
        footstep_timing: lift-off and touch-down of every footstep [s].
        support_polygons: the support polygons over time.
        metrics: figures of merit (errors [m], margins [m], compute time [s], engine counters).
        jerk: (N, 2) the engine's input u_k [m/s^3] (u_0 = 0).
        zmp_multibody: (N, 2) multi-body ZMP of the whole-body motion [m], or None.
        joints: whole-body joint trajectory, or None.
        extras: engine- or stage-specific JSON-ready parts (e.g. "simulation").
        model: the identified model the engine used (engine.models.store.ModelVersion.to_json:
            robot, version, model class, fit figures), or None (the cart-table alone).
    """

    robot: str
    engine: str
    sampling_period: float
    t: np.ndarray
    com: np.ndarray
    zmp_reference: np.ndarray
    zmp: np.ndarray
    footsteps: tuple[Footstep, ...]
    footstep_timing: tuple[FootstepTiming, ...]
    support_polygons: tuple[SupportPolygon, ...]
    metrics: dict
    jerk: np.ndarray
    zmp_multibody: np.ndarray | None = None
    joints: Joints | None = None
    extras: dict = field(default_factory=dict)
    model: dict | None = None

    @property
    def n_samples(self) -> int:
        return int(self.t.shape[0])

    @property
    def model_class(self) -> str | None:
        """The class of the quadratic system used (engine.models.store.MODEL_CLASSES), None: the cart-table alone."""
        return None if self.model is None else self.model.get("model_class")

    def to_json(self) -> dict:
        """The JSON-ready dict of the wire format."""
        out = {
            "robot": self.robot,
            "engine": self.engine,
            "sampling_period": self.sampling_period,
            "t": self.t.tolist(),
            "com": self.com.tolist(),
            "zmp_reference": self.zmp_reference.tolist(),
            "zmp": self.zmp.tolist(),
            "footsteps": [
                {**f.to_dict(), "lift_off": ft.lift_off, "touch_down": ft.touch_down}
                for f, ft in zip(self.footsteps, self.footstep_timing)
            ],
            "support_polygons": [p.to_dict() for p in self.support_polygons],
            "metrics": {k: _plain(v) for k, v in self.metrics.items()},
            "model": self.model,
            "model_class": self.model_class,
        }
        if self.zmp_multibody is not None:
            out["zmp_multibody"] = self.zmp_multibody.tolist()
        if self.joints is not None:
            out["joints"] = self.joints.to_dict()
        out.update(self.extras)
        return out


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def zmp_error_metrics(zmp: np.ndarray, reference: np.ndarray, prefix: str = "zmp") -> dict:
    """Max and RMS of the ZMP error norm |zmp - reference| [m], also per axis."""
    e = zmp - reference
    n = np.linalg.norm(e, axis=1)
    return {
        f"{prefix}_error_max": float(n.max()),
        f"{prefix}_error_rms": float(np.sqrt(np.mean(n**2))),
        f"{prefix}_error_max_x": float(np.abs(e[:, 0]).max()),
        f"{prefix}_error_max_y": float(np.abs(e[:, 1]).max()),
        f"{prefix}_error_rms_x": float(np.sqrt(np.mean(e[:, 0] ** 2))),
        f"{prefix}_error_rms_y": float(np.sqrt(np.mean(e[:, 1] ** 2))),
    }
