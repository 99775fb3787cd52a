"""What the three engines of the quadratic system share: the model check and its walk frame.

Every quadratic engine is built around an identified :class:`QuadraticSystem` (eq. 9). The
CoM is always the X1 part of that system driven by the engine's input (the paper's last
sentences of III-A and III-B), and the ZMP an engine reports is the quadratic system's,
C1 X1 + C2 X2, simulated in full: that is what the engine claims the robot's ZMP will be.
"""

from __future__ import annotations

import math

import numpy as np

from engine.errors import ModelError, ParameterError
from engine.models.quadratic import QuadraticSystem
from engine.models.store import COM_HEIGHT_TOL
from engine.models.walk_frame import WalkFrame, walk_frame
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters


def check_model(model: QuadraticSystem | None, robot: RobotParameters, ts: float, engine: str) -> QuadraticSystem:
    """The model an engine was given, checked against the robot's CoM height and the plan's Ts."""
    if model is None:
        raise ModelError(f"engine {engine} needs the robot's identified quadratic system", field="engine")
    if abs(model.sampling_period - ts) > 1e-12 or abs(model.com_height - robot.com_height) > COM_HEIGHT_TOL:
        raise ModelError(
            f"the quadratic system was identified for Ts = {model.sampling_period:g} s and zc = {model.com_height:g} m,"
            f" not Ts = {ts:g} s and zc = {robot.com_height:g} m",
            field="sampling_period",
        )
    return model


def frame_of(model: QuadraticSystem, timeline: Timeline, robot: RobotParameters) -> WalkFrame | None:
    """The walk frame the model's second block works in, for every sample (None: the world)."""
    return None if model.frame is None else walk_frame(timeline, robot, model.frame)


class SecondBlockStepper:
    """The second block of eq. 9 stepped by an on-line engine, one sample at a time, in few operations.

    The engines work relative to the start point c0 (X1 = x + c0). In the walk frame of origin o
    and heading theta, u~ = R^T u and X1~ = Rot (X1 - o) (Rot turns both (x, y) pairs by -theta),
    so that, with B2_i the columns of B2 that u~_i multiplies,

        B2 (u~ (x) X1~) = sum_i u~_i B2_i X1~ = sum_m u_m G_m (x - (o - c0)),
        G_m = sum_i (R^T)_{im} B2_i Rot:

    bilinear in (u, x) with matrices that change only when the frame does (the stance-foot frame:
    once per step). One step is then one product,

        X2_k = [A2 | E2 | G_1 | G_2 | -G_1 o' | -G_2 o'] (X2_{k-1}, s_k, u_1 x, u_2 x, u),

    and the correction R C2 X2_k (world). Without a frame (the paper's world form) R = I and
    o = 0. With ``feet`` False the feet input E2 s_k is left out (on-line I simulates that
    part, X2s, on its own).
    """

    def __init__(self, model: QuadraticSystem, c0: np.ndarray, feet: bool = True) -> None:
        self.A2, self.C2 = model.A2, model.C2
        self.E2 = model.E2 if feet else None
        self._B2 = (model.B2[:, :6], model.B2[:, 6:])
        self._c0 = np.asarray(c0, dtype=float).copy()
        self.state = np.zeros(model.n2)
        self._key: tuple | None = None

    def _frame(self, key: tuple) -> None:
        heading, ox, oy = key
        c, s = math.cos(heading), math.sin(heading)
        Rt = np.array([[c, s], [-s, c]])  # world -> frame
        rot = np.kron(Rt, np.eye(3))
        G = [(Rt[0, m] * self._B2[0] + Rt[1, m] * self._B2[1]) @ rot for m in range(2)]  # (n2, 6) each
        self._rot, self._o = rot, np.array([ox - self._c0[0], 0.0, 0.0, oy - self._c0[1], 0.0, 0.0])
        blocks = [self.A2] + ([] if self.E2 is None else [self.E2]) + G + [-(Gm @ self._o)[:, None] for Gm in G]
        self._M = np.hstack(blocks)
        self._RC2 = Rt.T @ self.C2
        self._key = key

    def _at(self, origin, heading: float) -> None:
        """Make the frame (origin, heading) the current one (a new one once per step of the walk)."""
        if origin is None:
            if self._key is not None and self._key[0] == 0.0 and self._key[1] is None:
                return
            self._frame((0.0, 0.0, 0.0))
            self._key = (0.0, None, None)
            return
        key = self._key
        # compared one by one: building a tuple of the origin's numpy scalars costs more at every sample
        if key is None or heading != key[0] or origin[0] != key[1] or origin[1] != key[2]:
            self._frame((heading, origin[0], origin[1]))

    def local_state(self, x: np.ndarray, origin=None, heading: float = 0.0) -> np.ndarray:
        """X1~ of x = X1 - c0 in the walk frame (origin, heading) (the world's X1 without a frame)."""
        self._at(origin, heading)
        return self._rot @ (x - self._o)

    def step(
        self, u: np.ndarray, x: np.ndarray, origin=None, heading: float = 0.0, feet: np.ndarray | None = None
    ) -> np.ndarray:
        """X2_k from X2_{k-1} under u_k and x_k = X1_k - c0; returns the world correction R C2 X2_k [m]."""
        self._at(origin, heading)
        ux = _outer(u, x).ravel()  # (u_1 x, u_2 x)
        if self.E2 is None:
            z = np.concatenate((self.state, ux, u))
        elif feet is None:
            raise ParameterError("a quadratic system with a feet input (E2) needs the feet's state s_k", field="feet")
        else:
            z = np.concatenate((self.state, feet, ux, u))
        self.state = self._M @ z
        return self._RC2 @ self.state


_outer = np.multiply.outer  # one ufunc call: u[0] * x, u[1] * x cost two each


class FrameRows:
    """The walk frame of a block of samples, as the on-line engines' block steps use it (second block's input).

    u~ = R^T u and X1~ = Rot (X1 - o) for every sample with one batched product each (the
    rotations (n, 2, 2) and origins built once per block: the block's fixed-point sweeps
    reuse them), and the second block's input u~ (x) X1~ (eq. 9).

    Args:
        frame: the samples' walk frame, or None (the world: R = I, o = 0).
        c0: (2,) the engines' start point: the states given are X1 - c0 [m].
        n: the number of samples (when ``frame`` is None).
    """

    def __init__(self, frame: WalkFrame | None, c0: np.ndarray, n: int) -> None:
        self.world = frame is None
        self.O = np.zeros((n, 2, 3))  # o - c0 as (x, y) positions of X1's (n, 2, 3) layout
        if frame is None:
            self.O[:, :, 0] = -np.asarray(c0, dtype=float)
            return
        c, s = frame.rotations()
        self.Rt = np.empty((n, 2, 2))  # world -> frame
        self.Rt[:, 0, 0], self.Rt[:, 0, 1], self.Rt[:, 1, 0], self.Rt[:, 1, 1] = c, s, -s, c
        self.R = self.Rt.transpose(0, 2, 1)
        self.O[:, :, 0] = np.asarray(frame.origin, dtype=float) - c0

    def rows(self, start: int, stop: int) -> "FrameRows":
        """The frame of samples start .. stop - 1 of these (views: no rotation computed again)."""
        out = object.__new__(type(self))
        out.world, out.O = self.world, self.O[start:stop]
        if not self.world:
            out.Rt, out.R = self.Rt[start:stop], self.R[start:stop]
        return out

    def input(self, u: np.ndarray, x: np.ndarray) -> np.ndarray:
        """(n, 12) u~_k (x) X1~_k from the world's u (n, 2) and x = X1 - c0 (n, 6)."""
        n = u.shape[0]
        xl = x.reshape(n, 2, 3) - self.O
        if not self.world:
            u = (self.Rt @ u[:, :, None])[:, :, 0]
            xl = self.Rt @ xl
        return (u[:, :, None] * xl.reshape(n, 1, 6)).reshape(n, 12)

    def local_states(self, x: np.ndarray) -> np.ndarray:
        """(n, 6) X1~ of x = X1 - c0 (n, 6)."""
        n = x.shape[0]
        xl = x.reshape(n, 2, 3) - self.O
        return (xl if self.world else self.Rt @ xl).reshape(n, 6)

    def to_world(self, v: np.ndarray) -> np.ndarray:
        """(n, 2) frame vectors in the world."""
        return v if self.world else (self.R @ v[:, :, None])[:, :, 0]
