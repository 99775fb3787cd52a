"""The off-line engine's preconditioner with the second block's slow modes carried as unknowns (eq. 9, 14).

The Gauss-Newton steps of engine.engines.offline are solved by conjugate gradients on J^T J,
preconditioned by the banded normal matrix of the cart-table part. That part has local
support (engine.control.bspline); the second block's response mostly does too, since most of
A2's modes forget an input within a few knot intervals. A mode that does not is global: an
identified A2 can have a real eigenvalue within 1e-4 of one (TALOS's shipped model:
0.999975, a 200 s time constant), whose state

    xi_k = lambda xi_{k-1} + beta^T dw_k,    dw_k = du~_k (x) X1~_k + u~_k (x) dX1~_k,
    beta = B2^T w  (w^T the mode's left eigenvector),

integrates the jerk's every change over the whole walk and adds R_k c xi_k to the ZMP
(c = C2 v, v the right eigenvector). In J^T J that is a sum over a cumulative-sum operator,
whose large singular values grow in number with the walk's length: the banded preconditioner
leaves them all to CG, and the CG iterations grow with the walk (17 at 10 steps, 33 at 200).

The cure keeps the mode's state as unknowns of the preconditioner, sampled once per block of
``s`` samples (one knot interval): Y_i = xi at the end of block i - 1. Inside block i the mode's
state is taken as held, xi_k ~ lambda^(k - i s + 1) Y_i (what an input inside the block adds
until the block's end is local, as the fast modes are: CG corrects it in a few iterations
whatever the walk's length), and the blocks are chained by

    Y_{i+1} = lambda^s Y_i + h_i^T dz,    h_i^T = sum_{k in block i} lambda^(end_i - k) g_k^T,

g_k^T dz = beta^T dw_k (linear in dz through the local basis' sparse responses). The
preconditioner is the least-squares problem in (dz, Y) of the ZMP rows with that slow part,
the jerk rows, and the chain as rows of weight ``rho`` (a penalty: the preconditioner only
needs an SPD operator, and as rho grows it tends to the exact normal matrix of the held-mode
model). Ordered by time (every unknown at the middle of its support), its normal matrix is
banded (a few tens wide): LAPACK's banded Cholesky, O(N), as the cart-table part alone.

Only the ZMP rows' slow part depends on the frame (constant over the iterations); the chain's
h_i depend on the Gauss-Newton point (u~, X1~), so the factor is rebuilt once per iteration
(O(N) too: a few sparse products of bounded width).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy import sparse
from scipy.linalg import cho_solve_banded, cholesky_banded

SLOW_KNOTS = 10.0  # a real mode whose time constant exceeds this many knot intervals is global
PENALTY = 1e10  # weight of the chain rows against the ZMP rows' slow part (their diagonal's scale)


@dataclass(frozen=True)
class SlowModes:
    """The real modes of A2 slow enough to couple the whole walk.

    Attributes:
        lam: (q,) their eigenvalues.
        w: (q, n2) left eigenvectors (xi = w X2).
        c: (q, 2) C2 v: the frame ZMP of a unit xi [m].
    """

    lam: np.ndarray
    w: np.ndarray
    c: np.ndarray

    @property
    def count(self) -> int:
        return int(self.lam.size)


def slow_modes(A2: np.ndarray, C2: np.ndarray, samples: float) -> SlowModes:
    """The real modes of A2 with a time constant 1 / (1 - |lambda|) above ``samples`` samples.

    (A slow complex pair would need a 2-state block; none of the shipped models has one: its
    part stays with CG.)
    """
    lam, V = np.linalg.eig(A2)
    Vinv = np.linalg.inv(V)
    keep = [i for i, li in enumerate(lam) if li.imag == 0.0 and 1.0 - abs(li.real) < 1.0 / samples]
    if not keep:
        n2 = A2.shape[0]
        return SlowModes(np.zeros(0), np.zeros((0, n2)), np.zeros((0, 2)))
    w = np.array([Vinv[i].real for i in keep])
    v = np.array([V[:, i].real for i in keep])  # rows: right eigenvectors, w_i . v_i = 1
    return SlowModes(np.array([lam[i].real for i in keep]), w, v @ C2.T)


def positions(M: sparse.spmatrix) -> np.ndarray:
    """The middle row of every column's non-zeros (a column without any: row 0)."""
    M = sparse.csc_matrix(M)
    M.eliminate_zeros()
    counts = np.diff(M.indptr)
    first = np.zeros(M.shape[1])
    last = np.zeros(M.shape[1])
    has = counts > 0
    first[has] = M.indices[M.indptr[:-1][has]]
    last[has] = M.indices[M.indptr[1:][has] - 1]
    return 0.5 * (first + last)


def lower_band(H: sparse.spmatrix) -> np.ndarray:
    """The lower band of a symmetric sparse matrix in LAPACK's storage: ab[i, j] = H[j + i, j]."""
    L = sparse.tril(H).tocoo()
    ab = np.zeros((int((L.row - L.col).max()) + 1, H.shape[0]))
    np.add.at(ab, (L.row - L.col, L.col), L.data)
    return ab


class SlowModePreconditioner:
    """The banded preconditioner of (J^T J + mu D) with the slow modes' block states as unknowns.

    Built once per problem from the cart-table part's sparse responses and the frame; ``at``
    takes the Gauss-Newton point's (u~, X1~) and returns a factory of the damped factor.

    Args:
        reduced: (bZ, pZ, vZ, aZ), sparse (N-1, m): jerk, position, velocity, acceleration of
            the reduced parameters of one axis (engine.engines.offline.OfflineProblem).
        zc_g: z_c / g [s^2].
        qe, r: the cost's weights.
        modes: the slow modes.
        rot: (cos, sin) of the walk frame's heading per sample, or None (the world).
        block: s, samples per block.
    """

    def __init__(
        self,
        reduced: tuple,
        zc_g: float,
        qe: float,
        r: float,
        modes: SlowModes,
        B2: np.ndarray,
        rot: tuple[np.ndarray, np.ndarray] | None,
        block: int,
    ) -> None:
        bZ, pZ, vZ, aZ = (sparse.csr_matrix(M) for M in reduced)
        self.mats = (bZ, pZ, vZ, aZ)
        n, m = bZ.shape
        self.n, self.m, self.modes, self.rot = n, m, modes, rot
        self.beta = modes.w @ B2  # (q, 12): beta^T = w^T B2
        q = modes.count
        s = max(1, int(block))
        nb = -(-n // s)  # blocks; Y_1 .. Y_{nb-1} per mode (Y_0 = 0: the start at rest)
        self.s, self.nb = s, nb
        ny = nb - 1
        k = np.arange(n)
        blk = k // s
        Zz = (pZ - zc_g * aZ).tocsr()
        self.H0 = (qe * (Zz.T @ Zz) + r * (bZ.T @ bZ)).tocsr()  # one axis' cart-table part (both equal)
        # the ZMP rows' slow part: sqrt(qe) R_k c xi_k with xi_k ~ lambda^(k - i s + 1) Y_i (block i >= 1)
        sq = math.sqrt(qe)
        inside = blk >= 1
        rows, cols = k[inside], blk[inside] - 1
        zmp_blocks = []  # per axis: (Zz in that axis' columns | slow part)
        for a in range(2):
            parts = []
            for j in range(q):
                d = np.full(n, modes.c[j, a]) if rot is None else self._world(modes.c[j], a)
                decay = modes.lam[j] ** (k - blk * s + 1)
                parts.append(sparse.csr_matrix((sq * d[inside] * decay[inside], (rows, cols)), shape=(n, ny)))
            zmp_blocks.append(parts)
        # the constant part of the augmented normal matrix: unknowns (z_x, z_y, Y^1, .., Y^q)
        dim = 2 * m + q * ny
        self.dim, self.ny = dim, ny
        Hx = sparse.block_diag([self.H0, self.H0])
        blocks: list[list] = [[Hx] + [None] * q] + [[None] * (q + 1) for _ in range(q)]
        zero = sparse.csr_matrix((m, ny))
        for a in range(2):
            for j in range(q):
                S = zmp_blocks[a][j]
                cross = (sq * Zz.T @ S).tocsr()  # (m, ny): ZMP rows of axis a, its columns against Y^j
                full = sparse.vstack([cross, zero] if a == 0 else [zero, cross]).tocsr()
                blocks[0][1 + j] = full if blocks[0][1 + j] is None else blocks[0][1 + j] + full
                blocks[1 + j][0] = full.T if blocks[1 + j][0] is None else blocks[1 + j][0] + full.T
                for i in range(q):
                    SS = (zmp_blocks[a][i].T @ S).tocsr()
                    blocks[1 + i][1 + j] = SS if blocks[1 + i][1 + j] is None else blocks[1 + i][1 + j] + SS
        self.const = sparse.bmat(blocks, format="csr") if q else Hx.tocsr()
        # the chain rows: Y_{i+1} - lambda^s Y_i - h_i^T dz, i = 0 .. nb - 2 (Y_0 = 0 dropped)
        self.sum_rows = []  # per mode: (ny, n) sparse S_i,k = lambda^(end_i - k), k in block i
        self.chain_y = []
        ends = np.minimum((np.arange(nb) + 1) * s, n) - 1
        for j in range(q):
            lam = modes.lam[j]
            S = sparse.csr_matrix((lam ** (ends[blk] - k)[blk < ny], (blk[blk < ny], k[blk < ny])), shape=(ny, n))
            self.sum_rows.append(S)
            C = sparse.identity(ny, format="csr") - sparse.eye(ny, k=-1, format="csr") * lam**s
            self.chain_y.append(C)
        diag_y = np.array([self.const.diagonal()[2 * m + j * ny : 2 * m + (j + 1) * ny].mean() for j in range(q)])
        self.rho = PENALTY * np.maximum(diag_y, 1e-300)
        # time order: every unknown at the middle of its support (Y_i at the start of block i)
        pos_x = positions(Zz)
        pos = np.concatenate([pos_x, pos_x] + [(np.arange(ny) + 1) * s - 0.5 for _ in range(q)])
        self.perm = np.argsort(pos, kind="stable")
        self.D = np.tile(self.H0.diagonal(), 2)

    def _world(self, c: np.ndarray, a: int) -> np.ndarray:
        """Axis a of R_k c for every sample."""
        assert self.rot is not None
        cos, sin = self.rot
        return cos * c[0] - sin * c[1] if a == 0 else sin * c[0] + cos * c[1]

    def chain(self, gu: np.ndarray, gx: np.ndarray) -> sparse.csr_matrix:
        """The chain rows' sparse (q ny, dim) block for the world sensitivities of beta^T dw_k.

        Args:
            gu: (q, N-1, 2) d(beta^T dw_k)/du_k (world).
            gx: (q, N-1, 6) d(beta^T dw_k)/dX1_k (world).
        """
        bZ, pZ, vZ, aZ = self.mats
        q, m, ny = self.modes.count, self.m, self.ny
        rows = []
        for j in range(q):
            G = []
            for a in range(2):
                Ga = (
                    sparse.diags(gu[j, :, a]) @ bZ
                    + sparse.diags(gx[j, :, 3 * a]) @ pZ
                    + sparse.diags(gx[j, :, 3 * a + 1]) @ vZ
                    + sparse.diags(gx[j, :, 3 * a + 2]) @ aZ
                )
                G.append(self.sum_rows[j] @ Ga)
            w = math.sqrt(self.rho[j])
            ys = [sparse.csr_matrix((ny, ny)) if i != j else w * self.chain_y[j] for i in range(q)]
            rows.append(sparse.hstack([-w * G[0], -w * G[1], *ys]))
        return sparse.vstack(rows, format="csr") if rows else sparse.csr_matrix((0, 2 * m))

    def at(self, ul: np.ndarray, xl: np.ndarray, to_world) -> Callable[[float], Callable[[np.ndarray], np.ndarray]]:
        """The factory mu -> preconditioner at the Gauss-Newton point (u~, X1~) (frame-local, (N-1, 2), (N-1, 6)).

        ``to_world(gu, gx)`` turns the frame sensitivities into the world's (the frame's rotations).
        """
        q = self.modes.count
        gu = np.empty((q, self.n, 2))
        gx = np.empty((q, self.n, 6))
        for j in range(q):
            b0, b1 = self.beta[j, :6], self.beta[j, 6:]
            lu = np.column_stack([xl @ b0, xl @ b1])  # through du~
            lx = ul[:, :1] * b0 + ul[:, 1:] * b1  # through dX1~
            gu[j], gx[j] = to_world(lu, lx)
        P = self.chain(gu, gx)
        N = (self.const + P.T @ P).tocsr()
        Np = N[self.perm][:, self.perm]
        band = lower_band(Np)
        dx = np.zeros(self.dim)
        dx[: 2 * self.m] = self.D
        dperm = dx[self.perm]
        inv = np.empty_like(self.perm)
        inv[self.perm] = np.arange(self.perm.size)
        m2 = 2 * self.m

        def factory(mu: float) -> Callable[[np.ndarray], np.ndarray]:
            ab = band.copy()
            ab[0] += (mu + 1e-12) * dperm
            f = cholesky_banded(ab, lower=True)

            def solve(rhs: np.ndarray) -> np.ndarray:
                full = np.zeros(self.dim)
                full[:m2] = rhs
                return cho_solve_banded((f, True), full[self.perm])[inv[:m2]]

            return solve

        return factory
