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
    lam, V = np.linalg.eig(F)
    if np.linalg.cond(V) > _COND_MAX:
        return simulate_loop(F, G, v, x0)
    Vinv = np.linalg.inv(V)
    w = v @ (Vinv @ G).T  # (N, n) modal inputs
    z0 = Vinv @ x0
    z = np.empty(w.shape, dtype=complex)
    for i, li in enumerate(lam):
        # y_k = w_k + lam y_{k-1} with y_{-1} = z0: lfilter's state zi = lam z0
        z[:, i], _ = lfilter([1.0], [1.0, -li], w[:, i], zi=[li * z0[i]])
    x = z @ V.T
    return x.real if np.isrealobj(F) else x


def simulate_loop(F: np.ndarray, G: np.ndarray, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Reference implementation of :func:`simulate`, one sample at a time."""
    x = np.empty((v.shape[0], F.shape[0]))
    xk = np.asarray(x0, dtype=float)
    for k in range(v.shape[0]):
        xk = F @ xk + G @ v[k]
        x[k] = xk
    return x
