"""Simulation of a linear time-invariant recursion without a Python loop per sample.

x_k = F x_{k-1} + G v_k for k = 1 .. N is solved in the modal coordinates of F: with
F = V diag(lambda) V^-1, every mode z = V^-1 x is a first-order recursion
z_k = lambda z_{k-1} + (V^-1 G v_k), which ``scipy.signal.lfilter`` runs in C. Where F is
not safely diagonalisable (ill-conditioned V), a plain loop is used instead.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

_COND_MAX = 1e6


def simulate(F: np.ndarray, G: np.ndarray, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """States x_1 .. x_N of x_k = F x_{k-1} + G v_k from x_0.

    Args:
        F: (n, n) state matrix.
        G: (n, m) input matrix.
        v: (N, m) inputs.
        x0: (n,) initial state.

    Returns:
        (N, n) states.
    """
    return Recursion(F, G).run(v, x0)


class Recursion:
    """x_k = F x_{k-1} + G v_k with its modal decomposition computed once, for repeated runs."""

    def __init__(self, F: np.ndarray, G: np.ndarray) -> None:
        self.F, self.G = F, G
        lam, V = np.linalg.eig(F)
        self.modal = np.linalg.cond(V) <= _COND_MAX
        if self.modal:
            self.lam, self.V = lam, V
            self.Vinv = np.linalg.inv(V)
            self.VinvG = self.Vinv @ G
        self.real = np.isrealobj(F)
        # a real F has its complex modes in conjugate pairs (LAPACK lists the one with the
        # positive imaginary part first): with real inputs the second mode of a pair is the
        # conjugate of the first, so only one of the two is filtered
        self.mirror = [False] * len(lam) if not self.modal else self._mirrors(lam, V)

    def _mirrors(self, lam: np.ndarray, V: np.ndarray) -> list[bool]:
        out = [False] * len(lam)
        if not np.isrealobj(self.F):
            return out
        for i in range(1, len(lam)):
            if (not out[i - 1] and lam[i - 1].imag > 0 and abs(lam[i] - np.conj(lam[i - 1])) <= 1e-12 * max(1.0, abs(lam[i]))
                    and np.allclose(V[:, i], np.conj(V[:, i - 1]), rtol=0, atol=1e-12)):
                out[i] = True
        return out

    def run(self, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """States x_1 .. x_N for inputs v (N, m) from x_0 (n,)."""
        if not self.modal:
            return simulate_loop(self.F, self.G, v, x0)
        w = v @ self.VinvG.T  # (N, n) modal inputs
        z0 = self.Vinv @ x0
        z = np.empty(w.shape, dtype=complex)
        real_input = np.isrealobj(v) and np.isrealobj(x0)
        for i, li in enumerate(self.lam):
            if real_input and self.mirror[i]:
                z[:, i] = np.conj(z[:, i - 1])
                continue
            if li.imag == 0 and real_input:
                # a real mode of a real system: real arithmetic, about twice as fast
                z[:, i], _ = lfilter([1.0], [1.0, -li.real], w[:, i].real, zi=[li.real * z0[i].real])
                continue
            # y_k = w_k + lam y_{k-1} with y_{-1} = z0: lfilter's state zi = lam z0
            z[:, i], _ = lfilter([1.0], [1.0, -li], w[:, i], zi=[li * z0[i]])
        x = z @ self.V.T
        return x.real if self.real else x


def simulate_loop(F: np.ndarray, G: np.ndarray, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Reference implementation of :func:`simulate`, one sample at a time."""
    x = np.empty((v.shape[0], F.shape[0]))
    xk = np.asarray(x0, dtype=float)
    for k in range(v.shape[0]):
        xk = F @ xk + G @ v[k]
        x[k] = xk
    return x
