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


def solve_dare(A: np.ndarray, B: np.ndarray, Q: np.ndarray, R: np.ndarray, model: str = "the model") -> np.ndarray:
    """P of eq. 24 (stabilising solution): doubling, then SciPy's QZ solver, then a ConvergenceError.

    The doubling fails when a W_k is singular or its iterates overflow (a model that is not
    stabilisable/detectable, or weights that are not positive); it stops without converging at
    MAX_DOUBLINGS. Either way SciPy's QZ-based solver is tried, and its failure too is reported
    as the engine's error, never as a raw numerical one.

    Args:
        model: what A, B describe, for the error message ("online1's linearisation of talos ...").

    Raises:
        ConvergenceError: neither converged; names ``model`` and both failures.
    """
    n = A.shape[0]
    delta, doublings, why = np.inf, 0, f"did not converge in {MAX_DOUBLINGS} doublings"
    try:
        with np.errstate(over="ignore", invalid="ignore"):
            Ak = A.copy()
            Gk = B @ np.linalg.solve(R, B.T)
            Hk = Q.copy()
            eye = np.eye(n)
            for doublings in range(1, MAX_DOUBLINGS + 1):
                W = eye + Gk @ Hk
                WiA = np.linalg.solve(W, Ak)  # W^-1 A_k
                WiG = np.linalg.solve(W, Gk)  # W^-1 G_k
                H_new = Hk + Ak.T @ Hk @ WiA
                Gk = Gk + Ak @ WiG @ Ak.T
                Ak = Ak @ WiA
                delta = float(np.abs(H_new - Hk).max())
                Hk = H_new
                if not np.all(np.isfinite(Hk)):
                    why = f"overflowed at doubling {doublings}"
                    break
                if delta <= TOL * max(1.0, np.abs(Hk).max()):
                    return 0.5 * (Hk + Hk.T)
    except np.linalg.LinAlgError as exc:
        why = f"failed at doubling {doublings} ({exc})"
    try:
        P = solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConvergenceError(
            f"the Riccati equation (eq. 24) of {model} has no stabilising solution: the doubling {why}, SciPy's QZ solver: {exc}",
            residual=float(delta),
            iterations=doublings,
        ) from None
    if not np.all(np.isfinite(P)):
        raise ConvergenceError(
            f"the Riccati equation (eq. 24) of {model}: SciPy's QZ solver returned non-finite values",
            residual=float(delta),
            iterations=doublings,
        )
    return P
