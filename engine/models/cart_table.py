"""The cart-table model (eq. 1-8): the CoM at constant height driven by its jerk.

For one axis, with the CoM position x, the ZMP is p = x - (zc / g) x'' (eq. 2). With the
jerk u = x''' as input (eq. 3-4) and the sampling period Ts, the exact discretisation is
(eq. 5-6)

    z_k = A z_{k-1} + B u_k,     p_k = C z_k,     z_k = (x, x', x'')(k Ts),

    A = [[1, Ts, Ts^2/2], [0, 1, Ts], [0, 0, 1]],  B = [Ts^3/6, Ts^2/2, Ts]^T,  C = [1, 0, -zc/g].

Both horizontal axes together (eq. 7-8): X1_k = (x, x', x'', y, y', y''), u_k = (u_x, u_y),
A1 = I2 (x) A, B1 = I2 (x) B, C1 = I2 (x) C.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from engine.errors import ParameterError

GRAVITY = 9.81  # [m/s^2]


@dataclass(frozen=True)
class CartTable:
    """Cart-table model of eq. 5-8.

    Attributes:
        com_height: zc, the constant CoM height [m].
        sampling_period: Ts [s].
        gravity: g [m/s^2].
    """

    com_height: float  # [m]
    sampling_period: float  # [s]
    gravity: float = GRAVITY  # [m/s^2]
    A: np.ndarray = field(init=False, repr=False)
    B: np.ndarray = field(init=False, repr=False)
    C: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        zc, ts, g = self.com_height, self.sampling_period, self.gravity
        if not (math.isfinite(zc) and zc > 0):
            raise ParameterError(f"com_height must be positive, got {zc}", field="com_height")
        if not (math.isfinite(ts) and ts > 0):
            raise ParameterError(f"sampling_period must be positive, got {ts}", field="sampling_period")
        object.__setattr__(self, "A", np.array([[1.0, ts, ts * ts / 2.0], [0.0, 1.0, ts], [0.0, 0.0, 1.0]]))
        object.__setattr__(self, "B", np.array([[ts**3 / 6.0], [ts * ts / 2.0], [ts]]))
        object.__setattr__(self, "C", np.array([[1.0, 0.0, -zc / g]]))

    @property
    def A1(self) -> np.ndarray:
        """I2 (x) A, (6, 6)."""
        return np.kron(np.eye(2), self.A)

    @property
    def B1(self) -> np.ndarray:
        """I2 (x) B, (6, 2)."""
        return np.kron(np.eye(2), self.B)

    @property
    def C1(self) -> np.ndarray:
        """I2 (x) C, (2, 6)."""
        return np.kron(np.eye(2), self.C)

    def rest_state(self, xy: np.ndarray) -> np.ndarray:
        """X1 of the cart at rest at (x, y) [m]: (x, 0, 0, y, 0, 0)."""
        return np.array([xy[0], 0.0, 0.0, xy[1], 0.0, 0.0])

    def axis_states(
        self, jerk: np.ndarray, x0: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x, x', x'') at k = 1 .. N of one axis under jerks (N, ...) from (x, x', x'')_0 (eq. 5).

        Every column of ``jerk`` is an independent input sequence. Each axis is a triple
        integrator, so the states are cumulative sums (no Python loop):
        a_k = a_{k-1} + Ts u_k, v_k = v_{k-1} + Ts a_{k-1} + Ts^2/2 u_k,
        x_k = x_{k-1} + Ts v_{k-1} + Ts^2/2 a_{k-1} + Ts^3/6 u_k.
        """
        ts = self.sampling_period
        p0, v0, a0 = x0
        j = np.asarray(jerk, dtype=float)
        acc = a0 + ts * np.cumsum(j, axis=0)
        acc_prev = np.concatenate([np.full((1,) + j.shape[1:], a0), acc[:-1]])
        vel = v0 + np.cumsum(ts * acc_prev + ts * ts / 2.0 * j, axis=0)
        vel_prev = np.concatenate([np.full((1,) + j.shape[1:], v0), vel[:-1]])
        pos = p0 + np.cumsum(ts * vel_prev + ts * ts / 2.0 * acc_prev + ts**3 / 6.0 * j, axis=0)
        return pos, vel, acc

    def simulate(self, u: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """X1_k for k = 1 .. N under jerks u (N, 2) from X1_0 = x0 (eq. 7); returns (N, 6)."""
        out = np.empty((u.shape[0], 6))
        for axis in range(2):
            pos, vel, acc = self.axis_states(u[:, axis], tuple(x0[3 * axis : 3 * axis + 3]))
            out[:, 3 * axis] = pos
            out[:, 3 * axis + 1] = vel
            out[:, 3 * axis + 2] = acc
        return out
