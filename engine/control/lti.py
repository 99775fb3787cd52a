"""Simulation of a linear time-invariant recursion without a Python loop per sample.

x_k = F x_{k-1} + G v_k for k = 1 .. N is solved in the modal coordinates of F: with
F = V diag(lambda) V^-1, every mode z = V^-1 x is a first-order recursion
z_k = lambda z_{k-1} + (V^-1 G v_k), which ``scipy.signal.lfilter`` runs in C. Where F is
not safely diagonalisable (ill-conditioned V), a plain loop is used instead.
"""

from __future__ import annotations

import hashlib

import numpy as np

_COND_MAX = 1e6
_BLOCK_CACHE: dict[bytes, "BlockRecursion"] = {}
_BLOCK_CACHE_MAX = 32
SPAN_MIN = 16  # BlockRecursion: a prefix-sum span shorter than this (a very fast mode) scans by doubling
SPAN_MAX = 1024  # BlockRecursion: the longest span (its power table's rows)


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
        if self.modal:
            self._split_modes()

    def _split_modes(self) -> None:
        """Real modes, and one mode of each complex-conjugate pair (a real F's modes come so).

        With real inputs, the other mode of a pair is the conjugate of the one kept, so that
        x = V_r z_r + 2 Re(V_c z_c): half the complex filtering and products.
        """
        lam, V = self.lam, self.V
        keep_real: list[int] = []
        keep_pair: list[int] = []
        used: set[int] = set()
        if self.real:
            for i, li in enumerate(lam):
                if i in used:
                    continue
                if li.imag == 0.0:
                    keep_real.append(i)
                    continue
                j = next(
                    (
                        j
                        for j in range(len(lam))
                        if j != i
                        and j not in used
                        and abs(lam[j] - np.conj(li)) <= 1e-12 * max(1.0, abs(li))
                        and np.allclose(V[:, j], np.conj(V[:, i]), rtol=0, atol=1e-12)
                    ),
                    None,
                )
                if j is None:  # not a clean pair: no shortcut for this system
                    keep_real, keep_pair = [], []
                    break
                used.update((i, j))
                keep_pair.append(i)
        self.pairs_ok = bool(keep_real or keep_pair) and len(keep_real) + 2 * len(keep_pair) == len(lam)
        if self.pairs_ok:
            r, c = np.array(keep_real, dtype=int), np.array(keep_pair, dtype=int)
            self.lam_r, self.lam_c = lam[r].real, lam[c]
            self.V_r, self.V_c = V[:, r].real, V[:, c]
            self.VinvG_r, self.VinvG_c = self.VinvG[r].real, self.VinvG[c]
            self.Vinv_r, self.Vinv_c = self.Vinv[r].real, self.Vinv[c]

    def run(self, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """States x_1 .. x_N for inputs v (N, m) from x_0 (n,)."""
        from scipy.signal import lfilter  # here, not at import: scipy.signal costs every process ~1 s of CPU

        if not self.modal:
            return simulate_loop(self.F, self.G, v, x0)
        if self.pairs_ok and np.isrealobj(v) and np.isrealobj(x0):
            x = np.zeros((v.shape[0], self.F.shape[0]))
            if self.lam_r.size:
                w, z0 = v @ self.VinvG_r.T, self.Vinv_r @ x0
                z = np.empty_like(w)
                for i, li in enumerate(self.lam_r):
                    z[:, i], _ = lfilter([1.0], [1.0, -li], w[:, i], zi=[li * z0[i]])
                x += z @ self.V_r.T
            if self.lam_c.size:
                w, z0 = v @ self.VinvG_c.T, self.Vinv_c @ x0
                z = np.empty_like(w)
                for i, li in enumerate(self.lam_c):
                    z[:, i], _ = lfilter([1.0], [1.0, -li], w[:, i], zi=[li * z0[i]])
                x += 2.0 * (z @ self.V_c.T).real
            return x
        w = v @ self.VinvG.T  # (N, n) modal inputs
        z0 = self.Vinv @ x0
        z = np.empty(w.shape, dtype=complex)
        for i, li in enumerate(self.lam):
            # y_k = w_k + lam y_{k-1} with y_{-1} = z0: lfilter's state zi = lam z0
            z[:, i], _ = lfilter([1.0], [1.0, -li], w[:, i], zi=[li * z0[i]])
        x = z @ self.V.T
        # a real system's state is real only for real inputs (complex ones come here, not to the pairs' shortcut)
        return x.real if self.real and np.isrealobj(v) and np.isrealobj(x0) else x

    def output(self, v: np.ndarray, C: np.ndarray) -> np.ndarray:
        """Outputs C x_1 .. C x_N from x_0 = 0, without forming the states when the modes allow.

        With x = V_r z_r + 2 Re(V_c z_c), C x = (C V_r) z_r + 2 Re((C V_c) z_c): the modal
        filters' outputs go straight to the p outputs instead of the n states.
        """
        from scipy.signal import lfilter  # lazily, as in run

        if not (self.modal and self.pairs_ok and np.isrealobj(v)):
            return self.run(v, np.zeros(self.F.shape[0])) @ C.T
        y = np.zeros((v.shape[0], C.shape[0]))
        for lam, VinvG, V, pair in (
            (self.lam_r, self.VinvG_r, self.V_r, False),
            (self.lam_c, self.VinvG_c, self.V_c, True),
        ):
            if not lam.size:
                continue
            w = v @ VinvG.T
            z = np.empty_like(w)
            for i, li in enumerate(lam):
                z[:, i] = lfilter([1.0], [1.0, -li], w[:, i])
            CV = C @ V
            y += 2.0 * (z @ CV.T).real if pair else z @ CV.T
        return y


def simulate_loop(F: np.ndarray, G: np.ndarray, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
    """Reference implementation of :func:`simulate`, one sample at a time."""
    x = np.empty((v.shape[0], F.shape[0]))
    xk = np.asarray(x0, dtype=float)
    for k in range(v.shape[0]):
        xk = F @ xk + G @ v[k]
        x[k] = xk
    return x


class BlockRecursion:
    """x_k = F x_{k-1} + G v_k over short blocks of samples, in a few whole-array operations.

    An on-line engine's stream advances a few hundred samples at a time: there the Python cost of
    one filter call per mode (:class:`Recursion`) is most of the time. In modal coordinates every
    mode is z_k = lambda z_{k-1} + w_k, and all modes together are one scaled prefix sum:

        z_k = lambda^k sum_{j <= k} lambda^(-j) w_j      (k, j counted from the block's first sample),

    three array operations (scale, cumulative sum, scale back) whatever the block's length. The
    rounding is that of the recursion: the partial sum's error, relative to its largest term
    lambda^(-k) w_k, comes back scaled by lambda^k. Its terms grow as |lambda|^(-k), so a block
    is scanned in spans short enough that the slowest-decaying power stays far inside the
    floating-point range (|lambda|^(-span) <= 1e150, and |lambda|^span for a growing mode; a long block is a few spans, each started
    from the last state of the one before). Where a mode is so fast that a span would be shorter
    than 16 samples, the scan is Hillis and Steele's doubling (weights lambda^d, log2(L) passes of
    two operations, every weight a power of |lambda| < 1). Falls back to :class:`Recursion` where
    the modal form does not apply.
    """

    def __init__(self, F: np.ndarray, G: np.ndarray) -> None:
        self.rec = rec = Recursion(F, G)
        self.fast = rec.modal and rec.pairs_ok
        if not self.fast:
            return
        # real arithmetic when every mode is real (half the work of complex)
        kind = complex if rec.lam_c.size else float
        self.lam = np.concatenate([rec.lam_r.astype(kind), rec.lam_c])
        self.VinvG = np.vstack([rec.VinvG_r.astype(kind), rec.VinvG_c])  # (modes, m)
        self.Vinv = np.vstack([rec.Vinv_r.astype(kind), rec.Vinv_c])  # (modes, n)
        self.Vout = np.hstack([rec.V_r.astype(kind), 2.0 * rec.V_c])  # x = Re(Vout z)
        self.complex = kind is complex
        self._strides: list[tuple[int, np.ndarray]] = []
        # the prefix sum's span: |lambda|^-(span - 1) <= 1e150 for the fastest mode (and |lambda|^(span - 1) for a
        # growing one, an unstable F's: its pattern diverges, the scan must not overflow before the check sees it)
        mag = np.abs(self.lam)
        worst = max(float(-np.log10(mag.min())) if mag.min() > 0.0 else np.inf, float(np.log10(mag.max())))
        self.span = SPAN_MAX if worst <= 0.0 else int(min(SPAN_MAX, 1 + 150.0 / worst))
        self._powers: tuple[np.ndarray, np.ndarray] | None = None  # lambda^-j, lambda^j (span, modes)

    def _weights(self, length: int) -> list[tuple[int, np.ndarray]]:
        """(d, lambda^d) for d = 1, 2, 4, .. below ``length`` (extended as longer blocks come)."""
        st = self._strides
        while (st[-1][0] * 2 if st else 1) < length:
            st.append((st[-1][0] * 2, st[-1][1] ** 2) if st else (1, self.lam.copy()))
        return st

    def _scan(self, z: np.ndarray) -> None:
        """z_k += lambda z_{k-1} down the rows of z (L, modes), in place: the scaled prefix sum span by span."""
        if self._powers is None:
            j = np.arange(self.span)[:, None]
            self._powers = (self.lam[None, :] ** -j, self.lam[None, :] ** j)
        inv, pw = self._powers
        n, span = z.shape[0], self.span
        for a in range(0, n, span):
            seg = z[a : a + span]
            m = seg.shape[0]
            if a:
                seg[0] += self.lam * z[a - 1]
            seg *= inv[:m]
            np.cumsum(seg, axis=0, out=seg)
            seg *= pw[:m]

    def run(self, v: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """States x_1 .. x_L for inputs v (L, m) from x_0 (n,)."""
        if not self.fast or v.dtype.kind == "c" or x0.dtype.kind == "c":  # dtype: np.isrealobj's cost, 4 calls a block
            return self.rec.run(v, x0)
        z = v @ self.VinvG.T  # (L, modes)
        z[0] += self.lam * (self.Vinv @ x0)
        n = z.shape[0]
        if self.span >= SPAN_MIN:
            self._scan(z)
        else:
            for d, w in self._weights(n):
                if d >= n:
                    break
                z[d:] += w * z[:-d]
        x = z @ self.Vout.T
        return x.real if self.complex else x


def block_recursion(F: np.ndarray, G: np.ndarray) -> BlockRecursion:
    """The :class:`BlockRecursion` of (F, G), cached by their values.

    An on-line session's stepper needs the modal form of the same few matrices (the model's
    A2 with B2 and E2, the cart-table's closed loop) at every request: the eigendecomposition
    is made once per process, not once per session (a BlockRecursion is read-only once built).
    """
    F, G = np.asarray(F, dtype=float), np.asarray(G, dtype=float)
    key = hashlib.sha1(F.tobytes() + G.tobytes() + str((F.shape, G.shape)).encode()).digest()
    hit = _BLOCK_CACHE.get(key)
    if hit is None:
        if len(_BLOCK_CACHE) >= _BLOCK_CACHE_MAX:
            _BLOCK_CACHE.pop(next(iter(_BLOCK_CACHE)))
        hit = _BLOCK_CACHE[key] = BlockRecursion(F, G)
    return hit
