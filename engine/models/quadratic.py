"""The quadratic system model (eq. 9-10): the cart-table plus a block driven by u (x) X1.

    X1_k = A1 X1_{k-1} + B1 u_k
    X2_k = A2 X2_{k-1} + B2 (u_k (x) X1_k) [+ E2 s_k]                       (eq. 9)
    p_k  = C1 X1_k + C2 X2_k

The bracketed term is quadgait's addition to eq. 9, used when ``E2`` is given: s_k is the
plan's feet input (engine.models.walk_frame.feet_input: the swing foot's accelerations and
moment arm, the plan's own cart-table CoM velocity and acceleration, and the legs' velocity
products), known ahead of time
and independent of u. On TALOS, identified on walks of every family of its 0.6 s / 0.1 s
envelope, the paper's u (x) X1 alone leaves 0.67-0.72 of the cart-table's held-out RMS error
and is worse than the cart-table alone on slow, backward, sideways and turning walks (the
residual is mostly the swing leg's and the upper body's angular momentum, which u (x) X1 sees
only through its correlation with the gait phase, and that correlation breaks as soon as an
engine changes u); with s_k the held-out RMS error falls to 0.11 of the cart-table's, 0.08-0.16
per family (engine/data/talos_ts5000_fit_report.json, tools/ship_models.py). For the engines
E2 s_k is a known ZMP disturbance; u enters the model exactly as in the paper.

The second block captures what the cart-table misses of the multi-body ZMP. Its input is
taken in a *walk frame* (engine.models.walk_frame, named by the model's ``frame``): with X1
in world coordinates, u (x) X1 would make the correction depend on where the robot stands,
so the block sees the jerk and the cart-table state expressed relative to a frame that
moves with the walk, and its output is turned back into the world. Without a frame
(``frame`` None), the model is exactly the paper's eq. 9.

The input-output form (eq. 10, zero initial state, frame = identity):

    p_k = sum_{i<=k} Phi1(k, i) u_i + sum_{i<=k} sum_{j<=i} Phi2(k, i, j) (u_i (x) u_j),
    Phi1(k, i)    = C1 A1^(k-i) B1,
    Phi2(k, i, j) = C2 A2^(k-i) B2 [I2 (x) A1^(i-j) B1].
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from engine.control import lti
from engine.errors import ModelError
from engine.models.cart_table import CartTable
from engine.models.walk_frame import FRAMES, LEGACY_FEET_INPUT, N_FEET_INPUT, WalkFrame, local_sample

N1 = 6  # dimension of X1


def kron_input(u: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """w_k = u_k (x) X1_k for every k: (N, 2) x (N, 6) -> (N, 12)."""
    return (u[:, :, None] * x1[:, None, :]).reshape(u.shape[0], 2 * x1.shape[1])


def _check(name: str, M: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    M = np.asarray(M, dtype=float)
    if M.shape != shape:
        raise ModelError(f"{name} must be {shape[0]}x{shape[1]}, got {M.shape}")
    if not np.all(np.isfinite(M)):
        raise ModelError(f"{name} has non-finite entries")
    return M


@dataclass(frozen=True)
class QuadraticSystem:
    """The quadratic system of eq. 9 for one robot, period and CoM height.

    Attributes:
        com_height: zc of the cart-table block [m].
        sampling_period: Ts [s].
        A2: (n2, n2) state matrix of the second block (spectral radius < 1).
        B2: (n2, 12) input matrix of the second block, acting on u (x) X1.
        C2: (2, n2) output matrix of the second block.
        E2: (n2, 11) input matrix of the feet input (the swing feet's 5 channels, the plan's CoM
            velocity and acceleration, the legs' velocity products: engine.models.walk_frame), or None (the
            paper's eq. 9). A (n2, 5) or (n2, 9) matrix (a model identified before the later channels) is
            taken with zero columns for them.
        frame: the walk frame the block's input and output are expressed in (one of
            engine.models.walk_frame.FRAMES), or None for the world (the paper's form).
        provenance: where the model comes from (robot, dataset, fit figures, code version).
    """

    com_height: float  # [m]
    sampling_period: float  # [s]
    A2: np.ndarray
    B2: np.ndarray
    C2: np.ndarray
    E2: np.ndarray | None = None
    frame: str | None = "stance_foot"
    provenance: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        n2 = np.asarray(self.A2).shape[0] if np.ndim(self.A2) == 2 else -1
        if n2 < 1:
            raise ModelError(f"A2 must be a square matrix, got shape {np.shape(self.A2)}")
        object.__setattr__(self, "A2", _check("A2", self.A2, (n2, n2)))
        object.__setattr__(self, "B2", _check("B2", self.B2, (n2, 2 * N1)))
        object.__setattr__(self, "C2", _check("C2", self.C2, (2, n2)))
        if self.E2 is not None:
            e2 = np.asarray(self.E2, dtype=float)
            if e2.ndim == 2 and e2.shape[0] == n2 and e2.shape[1] in LEGACY_FEET_INPUT:
                # a model identified before the later channels joined the feet input: exactly that model, their columns zero
                e2 = np.hstack([e2, np.zeros((n2, N_FEET_INPUT - e2.shape[1]))])
            object.__setattr__(self, "E2", _check("E2", e2, (n2, N_FEET_INPUT)))
            if self.frame is None:
                raise ModelError("a model with a feet input (E2) needs a walk frame")
        if self.frame is not None and self.frame not in FRAMES:
            raise ModelError(f"unknown walk frame {self.frame!r}; known: {', '.join(FRAMES)} or none")
        rho = float(np.abs(np.linalg.eigvals(self.A2)).max())
        if rho >= 1.0:
            raise ModelError(f"A2 is not stable: spectral radius {rho:.6f} >= 1")

    @property
    def n2(self) -> int:
        return int(self.A2.shape[0])

    @property
    def cart_table(self) -> CartTable:
        return CartTable(self.com_height, self.sampling_period)

    def correction(
        self, u: np.ndarray, x1: np.ndarray, frame: WalkFrame | None = None, x2_0: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """The second block's states X2_k and its ZMP correction C2 X2_k (world) for k = 1 .. N.

        Args:
            u: (N, 2) jerks u_1 .. u_N (world) [m/s^3].
            x1: (N, 6) cart-table states X1_1 .. X1_N (world).
            frame: the walk frame of those samples (with the feet input when E2 is set),
                or None for the paper's world frame.
            x2_0: (n2,) X2_0, default zero.

        Returns:
            (X2 (N, n2), correction (N, 2) [m]).
        """
        if frame is not None:
            u, x1 = frame.to_local_vector(u), frame.to_local_state(x1)
        w = kron_input(u, x1)
        B = self.B2
        if self.E2 is not None:
            if frame is None or frame.feet_input is None:
                raise ModelError("this quadratic system needs the walk frame's feet input")
            w = np.hstack([w, frame.feet_input])
            B = np.hstack([B, self.E2])
        x2 = lti.simulate(self.A2, B, w, np.zeros(self.n2) if x2_0 is None else x2_0)
        corr = x2 @ self.C2.T
        if frame is not None:
            corr = frame.to_world_vector(corr)
        return x2, corr

    def simulate(self, u: np.ndarray, x1_0: np.ndarray, frame: WalkFrame | None = None, x2_0: np.ndarray | None = None):
        """Eq. 9 in state space for k = 1 .. N from (X1_0, X2_0).

        Returns:
            (X1 (N, 6), X2 (N, n2), p (N, 2)).
        """
        ct = self.cart_table
        x1 = ct.simulate(u, x1_0)
        x2, corr = self.correction(u, x1, frame, x2_0)
        return x1, x2, x1 @ ct.C1.T + corr

    def stepper(self) -> "QuadraticStepper":
        """The second block run one sample at a time (on-line engines)."""
        return QuadraticStepper(self)

    def volterra_output(self, u: np.ndarray) -> np.ndarray:
        """p_k of eq. 10 (zero initial state, world frame) by summing the kernels; O(N^3), for checks."""
        ct = self.cart_table
        A1, B1, C1 = ct.A1, ct.B1, ct.C1
        n = u.shape[0]
        A1p = [np.eye(N1)]
        A2p = [np.eye(self.n2)]
        for _ in range(n):
            A1p.append(A1p[-1] @ A1)
            A2p.append(A2p[-1] @ self.A2)
        out = np.zeros((n, 2))
        for k in range(n):
            for i in range(k + 1):
                out[k] += C1 @ A1p[k - i] @ B1 @ u[i]  # Phi1(k, i) u_i
                head = self.C2 @ A2p[k - i] @ self.B2
                for j in range(i + 1):
                    phi2 = head @ np.kron(np.eye(2), A1p[i - j] @ B1)  # Phi2(k, i, j), (2, 4)
                    out[k] += phi2 @ np.kron(u[i], u[j])
        return out

    # -- data file --------------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {
            "format": "quadgait.quadratic_system/1",
            "com_height": self.com_height,
            "sampling_period": self.sampling_period,
            "A2": self.A2.tolist(),
            "B2": self.B2.tolist(),
            "C2": self.C2.tolist(),
            "E2": None if self.E2 is None else self.E2.tolist(),
            "frame": self.frame,
            "provenance": self.provenance,
        }

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=1))

    @classmethod
    def from_dict(cls, d: object) -> "QuadraticSystem":
        if not isinstance(d, dict) or d.get("format") != "quadgait.quadratic_system/1":
            raise ModelError("not a quadgait quadratic-system file (format quadgait.quadratic_system/1)")
        try:
            return cls(
                float(d["com_height"]),
                float(d["sampling_period"]),
                np.array(d["A2"]),
                np.array(d["B2"]),
                np.array(d["C2"]),
                None if d.get("E2") is None else np.array(d["E2"]),
                d["frame"],
                d.get("provenance", {}),
            )
        except KeyError as e:
            raise ModelError(f"quadratic-system file lacks {e.args[0]!r}") from None

    @classmethod
    def load(cls, path: str | Path) -> "QuadraticSystem":
        try:
            return cls.from_dict(json.loads(Path(path).read_text()))
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"cannot read quadratic-system file {path}: {e}") from None


class QuadraticStepper:
    """The second block of eq. 9 advanced one sample at a time, in a walk frame.

    ``step(u_k, X1_k, origin_k, heading_k, s_k)`` takes the world jerk and cart-table state of
    sample k, that sample's walk frame (origin None: the world) and feet input, and returns the world
    ZMP correction C2 X2_k (rotated back) and the ZMP C1 X1_k + correction; ``state`` is
    X2_k, settable to rewind.
    """

    def __init__(self, model: QuadraticSystem) -> None:
        self.model = model
        self.C1 = model.cart_table.C1  # built once: the property makes a Kronecker product
        self.state = np.zeros(model.n2)

    def step(
        self,
        u: np.ndarray,
        x1: np.ndarray,
        origin: np.ndarray | None = None,
        heading: float = 0.0,
        feet: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        m = self.model
        ul, xl = (u, x1) if origin is None else local_sample(u, x1, origin, heading)
        x2 = m.A2 @ self.state + m.B2 @ np.outer(ul, xl).ravel()  # u~ (x) X1~
        if m.E2 is not None:
            x2 += m.E2 @ feet
        self.state = x2
        cx, cy = m.C2 @ x2
        if origin is not None:
            c, s = math.cos(heading), math.sin(heading)
            cx, cy = c * cx - s * cy, s * cx + c * cy
        corr = np.array([cx, cy])
        return corr, self.C1 @ x1 + corr
