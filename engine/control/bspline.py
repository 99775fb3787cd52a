"""Cubic B-spline inputs whose responses through a linear system have local support (eq. 12-13).

The off-line engine's jerk is u_k = B_k^T theta (eq. 12-13): B_k the values at sample k of l
clamped cubic B-splines with uniform knots. Each B-spline has local support (four knot
intervals), but the system it drives need not forget it: the cart-table is a triple
integrator, so the CoM velocity and position a B-spline jerk leaves behind persist to the end
of the walk. The responses of the B-splines are then dense (N, l) matrices, and their normal
matrix a dense (l, l): O(N l) memory and O(N l^2) time, quadratic in the walk's length.

The same space of inputs has a basis whose responses are local. For a system
x_k = A x_{k-1} + b u_k with n states, n + 1 consecutive B-splines

    w_j = b_j + sum_{i=1..n} c_{j,i} b_{j+i}

leave behind the state sum_i c_{j,i} x_e(b_{j+i}) at the last sample e of their joint support:
n equations for the n coefficients c_j. With x_e(w_j) = 0 the system is back at rest after e and
the response of w_j is zero outside the support of w_j (the cart-table: 4 + n = 7 knot intervals).
Where fewer than n B-splines follow, or the joint support reaches the last sample anyway,
w_j = b_j (its response runs to the end, which is near). theta = T phi with T unit lower
triangular of bandwidth n: a change of basis of the same space, so the optimum in phi is the
optimum in theta; but every matrix of the problem is now sparse and its normal matrix banded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from engine.errors import ParameterError

DEGREE = 3  # cubic B-splines: the jerk is C2, the ZMP C4
_COND_MAX = 1e12  # a joint support whose end states are this ill-conditioned keeps the B-spline itself


def design_matrix(n: int, size: int) -> sparse.csc_matrix:
    """(n, size) values B_ki of ``size`` clamped cubic B-splines with uniform knots over samples 0 .. n-1 (eq. 12)."""
    if size < DEGREE + 1:
        raise ParameterError(f"the basis needs at least {DEGREE + 1} functions, got {size}", field="options.basis_size")
    from scipy.interpolate import BSpline  # here, not at import: scipy.interpolate costs every process ~0.5 s of CPU

    interior = np.linspace(0.0, 1.0, size - DEGREE + 1)
    knots = np.concatenate([np.zeros(DEGREE), interior, np.ones(DEGREE)])
    m = BSpline.design_matrix(np.linspace(0.0, 1.0, n), knots, DEGREE).tocsc()
    m.eliminate_zeros()  # values exactly zero on a knot: the support is where the function is not
    return m


@dataclass(frozen=True)
class LocalBasis:
    """B-spline inputs recombined so that their responses have local support (module docstring).

    Attributes:
        change: (l, l) sparse T, theta = T phi (unit lower triangular, bandwidth n).
        inputs: (N, l) sparse u of every function w_j of the new basis (B T).
        states: n sparse (N, l): component i of the state x_k each w_j drives from rest.
    """

    change: sparse.csc_matrix
    inputs: sparse.csc_matrix
    states: tuple


def _support(m: sparse.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
    """First and last row of every column's non-zeros."""
    counts = np.diff(m.indptr)
    if np.any(counts == 0):
        raise ParameterError(
            "a B-spline of the basis has no sample: fewer functions or more samples", field="options.basis_size"
        )
    return m.indices[m.indptr[:-1]], m.indices[m.indptr[1:] - 1]


def _window_responses(m: sparse.csc_matrix, start: np.ndarray, length: int, A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(length, n, l): the state each column of ``m`` drives from rest, rows start_j .. start_j + length - 1."""
    n_cols = m.shape[1]
    vals = np.zeros((length, n_cols))
    cols = np.repeat(np.arange(n_cols), np.diff(m.indptr))
    offs = m.indices - start[cols]
    keep = offs < length
    vals[offs[keep], cols[keep]] = m.data[keep]
    x = np.zeros((A.shape[0], n_cols))
    out = np.empty((length, A.shape[0], n_cols))
    for k in range(length):  # the window is a few knot intervals long: the columns go together
        x = A @ x + np.outer(b, vals[k])
        out[k] = x
    return out


def local_basis(n: int, size: int, A: np.ndarray, b: np.ndarray) -> LocalBasis:
    """The local basis of ``size`` clamped cubic B-splines over samples 0 .. n-1 for x_k = A x_{k-1} + b u_k.

    Args:
        n: samples.
        size: l, number of B-splines.
        A: (ns, ns) state matrix of one input's system (the cart-table axis of eq. 5).
        b: (ns,) its input vector.
    """
    A, b = np.asarray(A, dtype=float), np.asarray(b, dtype=float).ravel()
    ns = A.shape[0]
    Bm = design_matrix(n, size)
    start, stop = _support(Bm)
    # joint support of b_j .. b_{j+ns}, and which j recombine (the rest keep b_j, responses to the end)
    j_all = np.arange(size)
    joint_end = np.full(size, n - 1)
    has_next = j_all + ns < size
    joint_end[has_next] = np.maximum.accumulate(stop)[j_all[has_next] + ns]
    combine = has_next & (joint_end < n - 1)
    length = int(np.max(joint_end - start)) + 1
    X = _window_responses(Bm, start, length, A, b)
    rows, cols, vals = [j_all], [j_all], [np.ones(size)]
    jc = j_all[combine]
    if jc.size:
        # S[j][:, i] = state of b_{j+i} at the joint end e_j
        S = np.stack([X[joint_end[jc] - start[jc + i], :, jc + i] for i in range(ns + 1)], axis=2)  # (m, ns, ns + 1)
        lead, rest = S[:, :, 0], S[:, :, 1:]
        ok = np.linalg.cond(rest) < _COND_MAX
        c = np.zeros((jc.size, ns))
        c[ok] = np.linalg.solve(rest[ok], -lead[ok][:, :, None])[:, :, 0]
        for i in range(ns):
            rows.append(jc + i + 1)
            cols.append(jc)
            vals.append(c[:, i])
        joint_end[jc[~ok]] = n - 1  # kept as b_j: its response runs to the end
    T = sparse.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(size, size))
    W = (Bm @ T).tocsc()
    W.eliminate_zeros()
    Xw = _window_responses(W, start, int(np.max(joint_end - start)) + 1, A, b)
    # column j's response: rows start_j .. joint_end_j (zero after, to rounding)
    span = joint_end - start + 1
    cj = np.repeat(j_all, span)
    off = np.arange(cj.size) - np.repeat(np.cumsum(span) - span, span)
    r = start[cj] + off
    states = tuple(sparse.csc_matrix((Xw[off, i, cj], (r, cj)), shape=(n, size)) for i in range(ns))
    return LocalBasis(change=T, inputs=W, states=states)
