"""LQ preview control of a linear model (Kajita's controller, ref [3]; eq. 21-24).

For any discrete linear model X_k = A X_{k-1} + B u_k, p_k = C X_k (the cart-table of
eq. 7, or the augmented linearised quadratic system of eq. 19-20), the input that
minimises sum_k u_k^T R u_k + (p_ref_k - p_k)^T Qe (p_ref_k - p_k) with the reference
previewed N_L samples ahead is (eq. 22)

    u_k = -K X_{k-1} + sum_{i=1}^{N_L} f_i p_ref_{k-1+i},

    K   = (R + B^T P B)^-1 B^T P A,                                   (eq. 23)
    f_i = (R + B^T P B)^-1 B^T ((A - B K)^T)^(i-1) C^T Qe,
    P   = A^T P A + C^T Qe C - A^T P B (R + B^T P B)^-1 B^T P A.      (eq. 24)

Indexing: u_k moves X_{k-1} to X_k, so f_1 weighs p_ref_k, the first output u_k affects.
Past the end of the reference the window repeats its last value.

Beyond the horizon the reference is taken as held at its last previewed value, i.e. f_NL
also carries the tail sum_{i > N_L} f_i = (R + B^T P B)^-1 B^T (A_cl^T)^N_L (I - A_cl^T)^-1 C^T Qe.
Without it the truncated gains weigh a constant reference by sum f_i != K (about 1 % off
for the cart-table at 1.6 s), which leaves a steady offset proportional to the distance
walked; with it, a held reference is tracked without offset and the pattern does not
depend on where in the world the walk takes place.

The gains are computed once per parameter set and cached. :func:`track` runs a whole
reference in one vectorised pass; :class:`PreviewController` runs it sample by sample,
causally, with only the previewed window, and gives the same result.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from engine.control import lti
from engine.control.riccati import solve_dare
from engine.errors import ParameterError

_CACHE: dict[bytes, "PreviewGains"] = {}
_CACHE_MAX = 64


@dataclass(frozen=True)
class PreviewGains:
    """Gains of eq. 23 for one model, weights and horizon.

    Attributes:
        A: (n, n) state matrix.
        B: (n, m) input matrix.
        C: (p, n) output matrix.
        Qe: (p, p) tracking weight.
        R: (m, m) input weight.
        P: (n, n) Riccati solution of eq. 24.
        K: (m, n) state feedback.
        f: (N_L, m, p) preview gains f_1 .. f_NL.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    Qe: np.ndarray
    R: np.ndarray
    P: np.ndarray
    K: np.ndarray
    f: np.ndarray

    @property
    def horizon(self) -> int:
        """N_L [samples]."""
        return int(self.f.shape[0])

    @property
    def closed_loop(self) -> np.ndarray:
        """A - B K."""
        return self.A - self.B @ self.K

    def riccati_residual(self) -> float:
        """Max-abs residual of eq. 24 at P, relative to max |P|."""
        A, B, C, P, R, Q = self.A, self.B, self.C, self.P, self.R, self.Qe
        S = R + B.T @ P @ B
        rhs = A.T @ P @ A + C.T @ Q @ C - A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A)
        return float(np.abs(rhs - P).max() / np.abs(P).max())


def _as_weight(w, size: int, name: str) -> np.ndarray:
    w = np.asarray(w, dtype=float)
    if w.ndim == 0:
        w = w * np.eye(size)
    if w.shape != (size, size) or not np.all(np.isfinite(w)):
        raise ParameterError(
            f"{name} must be a finite scalar or a {size}x{size} matrix, got shape {w.shape}", field=name
        )
    if np.linalg.eigvalsh(0.5 * (w + w.T)).min() <= 0.0:
        raise ParameterError(f"{name} must be positive definite", field=name)
    return w


def _check_shapes(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    n = A.shape[0]
    for name, M, rows in (("A", A, n), ("B", B, n)):
        if M.ndim != 2 or M.shape[0] != rows:
            raise ParameterError(f"{name} must have {rows} rows, got shape {M.shape}", field=name)
    if A.shape != (n, n):
        raise ParameterError(f"A must be square, got shape {A.shape}", field="A")
    if C.ndim != 2 or C.shape[1] != n:
        raise ParameterError(f"C must have {n} columns, got shape {C.shape}", field="C")


def _powers_times(F: np.ndarray, M0: np.ndarray, count: int, block: int = 16) -> np.ndarray:
    """F^i M0 for i = 0 .. count, (count + 1, n, p), ``block`` powers per matrix product.

    The horizon's few hundred small products are the bulk of a gain computation (on-line I
    recomputes gains at run time); stacking F^1 .. F^block turns them into count / block
    batched products.
    """
    n, p = M0.shape
    powers = np.empty((block, n, n))
    powers[0] = F
    for i in range(1, block):
        powers[i] = F @ powers[i - 1]
    out = np.empty((count + 1, n, p))
    out[0] = M0
    i = 0
    while i < count:
        m = min(block, count - i)
        out[i + 1 : i + 1 + m] = powers[:m] @ out[i]
        i += m
    return out


def preview_gains(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, Qe, R, horizon: int, model: str = "the model"
) -> PreviewGains:
    """Gains of eq. 23-24 (cached per model, weights and horizon).

    Args:
        A, B, C: the linear model (eq. 7 or eq. 19-20).
        Qe: tracking weight, scalar or (p, p).
        R: input weight, scalar or (m, m) (the paper's Qu).
        horizon: N_L, number of previewed samples (>= 1).
        model: what (A, B, C) describe, named by the ConvergenceError of eq. 24.
    """
    A, B, C = (np.atleast_2d(np.asarray(M, dtype=float)) for M in (A, B, C))
    _check_shapes(A, B, C)
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ParameterError(
            f"preview horizon must be a positive number of samples, got {horizon}", field="preview_horizon"
        )
    Q = _as_weight(Qe, C.shape[0], "Qe")
    Rm = _as_weight(R, B.shape[1], "R")
    key = hashlib.sha1(
        b"".join(M.tobytes() + str(M.shape).encode() for M in (A, B, C, Q, Rm)) + str(horizon).encode()
    ).digest()
    hit = _CACHE.get(key)
    if hit is not None:
        return hit
    P = solve_dare(A, B, C.T @ Q @ C, Rm, model)
    S = Rm + B.T @ P @ B
    K = np.linalg.solve(S, B.T @ P @ A)
    Acl_T = (A - B @ K).T
    SinvBT = np.linalg.solve(S, B.T)
    M = _powers_times(Acl_T, C.T @ Q, horizon)  # (N_L + 1, n, p): (A_cl^T)^i C^T Qe
    f = np.einsum("mn,inp->imp", SinvBT, M[:-1])
    M = M[-1]
    # the tail: sum over i > N_L of f_i, with M = (A_cl^T)^N_L C^T Qe here
    f[-1] += SinvBT @ np.linalg.solve(np.eye(A.shape[0]) - Acl_T, M)
    g = PreviewGains(A=A, B=B, C=C, Qe=Q, R=Rm, P=P, K=K, f=f)
    for arr in (A, B, C, Q, Rm, P, K, f):
        arr.setflags(write=False)
    if len(_CACHE) >= _CACHE_MAX:
        _CACHE.pop(next(iter(_CACHE)))
    _CACHE[key] = g
    return g


@dataclass(frozen=True)
class Tracking:
    """Result of :func:`track`.

    Attributes:
        u: (N, m) inputs u_1 .. u_N.
        x: (N, n) states X_1 .. X_N.
        p: (N, p) outputs p_1 .. p_N.
    """

    u: np.ndarray
    x: np.ndarray
    p: np.ndarray


def feedforward(gains: PreviewGains, reference: np.ndarray) -> np.ndarray:
    """sum_i f_i p_ref_{k-1+i} for every k = 1 .. N, the reference padded with its last value.

    Args:
        reference: (N, p) p_ref_1 .. p_ref_N.

    Returns:
        (N, m).
    """
    n_l = gains.horizon
    pad = np.vstack([reference, np.repeat(reference[-1:], n_l - 1, axis=0)])
    return window_feedforward(gains.f, pad, fft=True)


def gain_pairs(f: np.ndarray) -> tuple[tuple[int, int, np.ndarray], ...]:
    """The (output a, input b, f[:, a, b]) gain sequences of ``f`` that are not all zero (window_feedforward's
    work list; a stepper whose gains are fixed finds them once: the cart-table's x and y are decoupled, 2 of 4)."""
    return tuple(
        (a, b, np.ascontiguousarray(f[:, a, b]))
        for a in range(f.shape[1])
        for b in range(f.shape[2])
        if f[:, a, b].any()
    )


def window_feedforward(
    f: np.ndarray,
    src: np.ndarray,
    *,
    fft: bool = False,
    pairs: tuple[tuple[int, int, np.ndarray], ...] | None = None,
) -> np.ndarray:
    """Eq. 22's feedforward of consecutive samples from the rows their windows share (an on-line block).

    Row i is sum_l f_l src_{i+l} (l = 0 .. N_L - 1): the feedforward of the sample whose window is
    src_i .. src_{i+N_L-1}. A block of S samples reads S + N_L - 1 rows; correlating each
    column of the reference with each non-zero gain sequence (numpy's direct correlation, in C)
    costs S N_L products per pair, without the (S, N_L p) copy of every window.

    Args:
        f: (N_L, m, p) preview gains (PreviewGains.f).
        src: (S + N_L - 1, p) the reference rows [m].
        fft: correlate through FFTs (a convolution with f reversed), cheaper for a whole walk's
            reference (:func:`feedforward`); direct correlation for a block's few samples.
        pairs: :func:`gain_pairs` of ``f``, when the caller keeps them (else found here).

    Returns:
        (S, m).
    """
    from scipy.signal import fftconvolve  # here, not at import: scipy.signal costs every process ~1 s of CPU

    n_l, m, _ = f.shape
    out = np.zeros((src.shape[0] - n_l + 1, m))
    for a, b, fab in gain_pairs(f) if pairs is None else pairs:
        if fft:
            out[:, a] += fftconvolve(src[:, b], fab[::-1], mode="valid")
        else:
            out[:, a] += np.correlate(src[:, b], fab, "valid")
    return out


def track(gains: PreviewGains, reference: np.ndarray, x0: np.ndarray) -> Tracking:
    """Preview control over a whole reference, vectorised (eq. 22 in closed loop).

    With v_k the feedforward of eq. 22, the closed loop is X_k = (A - B K) X_{k-1} + B v_k.

    Args:
        gains: from :func:`preview_gains`.
        reference: (N, p) p_ref_1 .. p_ref_N [m].
        x0: (n,) X_0.
    """
    v = feedforward(gains, np.asarray(reference, dtype=float))
    x = lti.simulate(gains.closed_loop, gains.B, v, np.asarray(x0, dtype=float))
    x_prev = np.vstack([x0[None, :], x[:-1]])
    u = v - x_prev @ gains.K.T
    return Tracking(u=u, x=x, p=x @ gains.C.T)


class PreviewController:
    """Eq. 22 run sample by sample: the causal form an on-line engine uses.

    ``reset(x0)`` sets X_0; every ``step(window)`` takes the previewed reference
    p_ref_k .. p_ref_{k+N_L-1} (shorter windows near the end are padded with their last
    value) and returns (u_k, X_k, p_k).
    """

    def __init__(self, gains: PreviewGains) -> None:
        self.gains = gains
        self._x: np.ndarray | None = None
        self._fT = np.ascontiguousarray(gains.f.transpose(1, 0, 2).reshape(gains.f.shape[1], -1))

    def reset(self, x0: np.ndarray) -> None:
        self._x = np.array(x0, dtype=float)

    @property
    def state(self) -> np.ndarray:
        if self._x is None:
            raise RuntimeError("PreviewController.step before reset")
        return self._x

    def set_state(self, x: np.ndarray) -> None:
        """Overwrite X_{k-1} (an on-line engine feeds back a state simulated elsewhere)."""
        self._x = np.array(x, dtype=float)

    def input(self, window: np.ndarray) -> np.ndarray:
        """u_k of eq. 22 from the current state and the window, without advancing."""
        g = self.gains
        window = np.asarray(window, dtype=float)
        if window.shape[0] < g.horizon:
            window = np.vstack([window, np.repeat(window[-1:], g.horizon - window.shape[0], axis=0)])
        return self._fT @ window[: g.horizon].reshape(-1) - g.K @ self.state

    def step(self, window: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u = self.input(window)
        g = self.gains
        self._x = g.A @ self.state + g.B @ u
        return u, self._x, g.C @ self._x
