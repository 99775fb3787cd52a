"""The discrete algebraic Riccati equation of the preview controller (eq. 24).

    P = A^T P A + Q - A^T P B (R + B^T P B)^-1 B^T P A

solved by the structure-preserving doubling algorithm (SDA; Chu, Fan, Lin, Wang 2004):

    W_k     = I + G_k H_k
    A_{k+1} = A_k W_k^-1 A_k
    G_{k+1} = G_k + A_k W_k^-1 G_k A_k^T
    H_{k+1} = H_k + A_k^T H_k W_k^-1 A_k,     A_0 = A, G_0 = B R^-1 B^T, H_0 = Q,

H_k -> P with the closed loop's spectral radius squared at every step (rho^(2^k)). The
linearised quadratic system of on-line I has lightly damped second-block modes that its
input barely reaches (TALOS's A2: spectral radius 0.998 at 5 ms), for which SciPy's QZ-based
solver took 19 ms here and refused one linearisation ("eigenvalues too close to the unit
circle"); the doubling took 13 doublings, 0.5 ms, and is what lets on-line I linearise again
at run time.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_are

from engine.errors import ConvergenceError

MAX_DOUBLINGS = 60
TOL = 1e-13  # relative change of H between doublings


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """P of eq. 24 (stabilising solution) by doubling; SciPy's solver if doubling does not converge.

    Raises:
        ConvergenceError: neither converged (the model is not stabilisable/detectable).
    """
    n = A.shape[0]
    Ak = A.copy()
    Gk = B @ np.linalg.solve(R, B.T)
    Hk = Q.copy()
    eye = np.eye(n)
    for _ in range(MAX_DOUBLINGS):
        W = eye + Gk @ Hk
        WiA = np.linalg.solve(W, Ak)  # W^-1 A_k
        WiG = np.linalg.solve(W, Gk)  # W^-1 G_k
        H_new = Hk + Ak.T @ Hk @ WiA
        Gk = Gk + Ak @ WiG @ Ak.T
        Ak = Ak @ WiA
        delta = np.abs(H_new - Hk).max()
        Hk = H_new
        if not np.all(np.isfinite(Hk)):  # an unstable mode the input cannot reach: H overflows (inf "converges")
            break
        if delta <= TOL * max(1.0, np.abs(Hk).max()):
            return 0.5 * (Hk + Hk.T)
    try:
        return solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConvergenceError(f"the Riccati equation (eq. 24) has no stabilising solution: {exc}", residual=float(delta), iterations=MAX_DOUBLINGS) from None
