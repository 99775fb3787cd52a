"""engine.engines.slow_mode judged by its defining equations (docs/results.md "tests", session 10, mut10a1).

The preconditioner is the normal matrix of a least-squares problem the module docstring writes out: the ZMP rows
with the slow modes' held block states, the jerk rows and the chain rows of weight rho. Here that problem is built
densely, row by row, from the docstring's equations on small random sparse responses (no walk, no robot), and the
preconditioner's solve is compared with the dense solve of its normal matrix; its time order must keep that matrix
banded with a width that does not grow with the walk. ``slow_modes`` is checked on an A2 of known eigenvalues.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import sparse

from engine.engines import slow_mode
from engine.engines.slow_mode import SlowModePreconditioner, SlowModes, lower_band, positions, slow_modes

N2 = 4


def _responses(rng, n: int, m: int) -> tuple:
    """(bZ, pZ, vZ, aZ): (n, m) sparse, column j supported on a window of rows moving with j (local support)."""
    out = []
    for _ in range(4):
        M = np.zeros((n, m))
        for j in range(m):
            a = (j * n) // m
            M[a : min(n, a + 9), j] = rng.normal(size=min(n, a + 9) - a)
        out.append(sparse.csr_matrix(M))
    return tuple(out)


def _problem(n: int, rotated: bool, q: int = 2, seed: int = 3):
    rng = np.random.default_rng(seed)
    m = n // 4
    reduced = _responses(rng, n, m)
    lam = np.array([0.9995, -0.998, 0.999][:q])  # |lambda| near 1; a negative one keeps its sign per power
    modes = SlowModes(lam, rng.normal(size=(q, N2)), rng.normal(size=(q, 2)))
    B2 = rng.normal(size=(N2, 12))
    theta = np.linspace(0.0, 1.3, n) if rotated else None
    rot = None if theta is None else (np.cos(theta), np.sin(theta))
    ul, xl = rng.normal(size=(n, 2)), rng.normal(size=(n, 6))
    return reduced, modes, B2, rot, ul, xl


def _to_world(rot):
    """The frame sensitivities (gu (n, 2), gx (n, 6)) turned into the world's: OfflineProblem.world_sensitivity."""

    def turn(gu, gx):
        if rot is None:
            return gu, gx
        c, s = rot
        gx_w = np.empty_like(gx)
        for d in range(3):
            gx_w[:, d], gx_w[:, 3 + d] = c * gx[:, d] - s * gx[:, 3 + d], s * gx[:, d] + c * gx[:, 3 + d]
        return np.column_stack([c * gu[:, 0] - s * gu[:, 1], s * gu[:, 0] + c * gu[:, 1]]), gx_w

    return turn


def _dense_normal(reduced, zc_g, qe, r, modes, B2, rot, s, ul, xl):
    """(N, D): the normal matrix of the module docstring's least-squares problem in (z_x, z_y, Y^1 .. Y^q), and the
    damping's diagonal (the cart-table part's, on z only), built row by row."""
    bZ, pZ, vZ, aZ = (M.toarray() for M in reduced)
    n, m = bZ.shape
    q = modes.count
    nb = math.ceil(n / s)
    ny = nb - 1
    dim = 2 * m + q * ny
    Zz = pZ - zc_g * aZ
    sq = math.sqrt(qe)
    rows = []
    zmp = np.zeros((2 * n, dim))
    for a in range(2):
        zmp[a * n : (a + 1) * n, a * m : (a + 1) * m] = sq * Zz
        for j in range(q):
            c = modes.c[j]
            if rot is None:
                d = np.full(n, c[a])
            else:
                cos, sin = rot
                d = cos * c[0] - sin * c[1] if a == 0 else sin * c[0] + cos * c[1]
            for k in range(n):
                i = k // s  # the block of sample k; inside block i >= 1 xi_k = lambda^(k - i s + 1) Y_i
                if i >= 1:
                    zmp[a * n + k, 2 * m + j * ny + i - 1] = sq * d[k] * modes.lam[j] ** (k - i * s + 1)
    jerk = np.zeros((2 * n, dim))
    jerk[:n, :m] = jerk[n:, m : 2 * m] = math.sqrt(r) * bZ
    rows += [zmp, jerk]
    const = zmp.T @ zmp + jerk.T @ jerk
    to_world = _to_world(rot)
    for j in range(q):
        beta = modes.w[j] @ B2  # beta^T dw_k, dw = du~ (x) X1~ + u~ (x) dX1~
        gu = np.column_stack([xl @ beta[:6], xl @ beta[6:]])
        gx = ul[:, :1] * beta[:6] + ul[:, 1:] * beta[6:]
        gu, gx = to_world(gu, gx)
        # g_k^T dz: the row of sample k, through the jerk and the cart's state of each axis
        g = np.zeros((n, dim))
        for a in range(2):
            g[:, a * m : (a + 1) * m] = (
                gu[:, a : a + 1] * bZ + gx[:, 3 * a : 3 * a + 1] * pZ + gx[:, 3 * a + 1 : 3 * a + 2] * vZ
            ) + gx[:, 3 * a + 2 : 3 * a + 3] * aZ
        rho = slow_mode.PENALTY * np.diag(const)[2 * m + j * ny : 2 * m + (j + 1) * ny].mean()
        chain = np.zeros((ny, dim))
        lam = modes.lam[j]
        for i in range(ny):  # Y_{i+1} = lambda^s Y_i + h_i^T dz (Y_0 = 0)
            chain[i, 2 * m + j * ny + i] = 1.0
            if i >= 1:
                chain[i, 2 * m + j * ny + i - 1] = -(lam**s)
            end = min((i + 1) * s, n) - 1
            for k in range(i * s, end + 1):
                chain[i] -= lam ** (end - k) * g[k]
        rows.append(math.sqrt(rho) * chain)
    A = np.vstack(rows)
    H0 = qe * (Zz.T @ Zz) + r * (bZ.T @ bZ)
    return A.T @ A, np.concatenate([np.tile(np.diag(H0), 2), np.zeros(q * ny)])


@pytest.mark.parametrize("rotated", [False, True])
@pytest.mark.parametrize("q", [1, 2])
@pytest.mark.parametrize("n, s", [(40, 6), (36, 6), (12, 1)])  # the last block short, or full; a block a sample
def test_the_preconditioner_solves_the_normal_matrix_of_its_least_squares_problem(monkeypatch, rotated, q, n, s):
    """solve(rhs) = the z part of (N + (mu + 1e-12) diag(D, 0))^-1 (rhs, 0), N the normal matrix of the ZMP rows with
    the held slow modes, the jerk rows and the chain rows, for damping 0 and 0.3. The chain's weight is lowered
    from 1e10 to 1e3 times the diagonal: the equations hold for any weight, and at 1e10 the dense solve's own
    rounding (condition 1e14) is larger than the differences looked for (at 1e3 the two agree to 1e-10)."""
    monkeypatch.setattr(slow_mode, "PENALTY", 1e3)
    reduced, modes, B2, rot, ul, xl = _problem(n, rotated, q)
    zc_g, qe, r = 0.09, 1.3, 0.02
    pre = SlowModePreconditioner(reduced, zc_g, qe, r, modes, B2, rot, s)
    N, D = _dense_normal(reduced, zc_g, qe, r, modes, B2, rot, s, ul, xl)
    m = reduced[0].shape[1]
    assert pre.dim == N.shape[0] and pre.m == m
    factory = pre.at(ul, xl, _to_world(rot))
    rhs = np.random.default_rng(5).normal(size=2 * m)
    for mu in (0.0, 0.3):
        want = np.linalg.solve(N + np.diag((mu + 1e-12) * D), np.concatenate([rhs, np.zeros(N.shape[0] - 2 * m)]))
        got = factory(mu)(rhs)
        assert got.shape == (2 * m,)
        assert np.abs(got - want[: 2 * m]).max() <= 1e-8 * np.abs(want[: 2 * m]).max()


def test_the_time_order_keeps_the_normal_matrix_banded_as_the_walk_grows():
    """Every unknown at the middle of its support: the permuted normal matrix's band does not grow with the walk
    (the O(N) banded Cholesky the docstring claims), while the unpermuted one's does."""
    widths, raw = [], []
    for n in (48, 96):
        reduced, modes, B2, rot, ul, xl = _problem(n, True)
        pre = SlowModePreconditioner(reduced, 0.09, 1.0, 0.01, modes, B2, rot, 6)
        N, _ = _dense_normal(reduced, 0.09, 1.0, 0.01, modes, B2, rot, 6, ul, xl)
        assert sorted(pre.perm.tolist()) == list(range(N.shape[0]))
        Np = N[np.ix_(pre.perm, pre.perm)]
        i, j = np.nonzero(np.abs(Np) > 1e-12 * np.abs(Np).max())
        widths.append(int(np.abs(i - j).max()))
        i, j = np.nonzero(np.abs(N) > 1e-12 * np.abs(N).max())
        raw.append(int(np.abs(i - j).max()))
    assert widths[1] == widths[0] and widths[0] < 30
    assert raw[1] > raw[0]


def test_an_empty_chain_has_the_shape_of_the_parameters():
    reduced, _, B2, _, _, _ = _problem(40, False)
    none = SlowModes(np.zeros(0), np.zeros((0, N2)), np.zeros((0, 2)))
    pre = SlowModePreconditioner(reduced, 0.09, 1.0, 0.01, none, B2, None, 6)
    m = reduced[0].shape[1]
    assert pre.chain(np.zeros((0, 40, 2)), np.zeros((0, 40, 6))).shape == (0, 2 * m)


def test_positions_and_lower_band():
    M = sparse.csc_matrix(np.array([[1.0, 0, 0], [2.0, 0, 3.0], [0, 0, 4.0], [5.0, 0, 0.0]]))
    assert positions(M).tolist() == [1.5, 0.0, 1.5]  # rows 0..3, none (row 0), rows 1..2
    M = M.copy()
    M[3, 0] = 0.0  # an explicit zero is no support
    assert positions(M).tolist() == [0.5, 0.0, 1.5]
    H = sparse.coo_matrix(([1.0, 2.0, 3.0, 3.0, 4.0], ([0, 1, 2, 0, 2], [0, 1, 0, 2, 2])), shape=(3, 3))
    ab = lower_band(H)
    assert ab.tolist() == [[1.0, 2.0, 4.0], [0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]
    dup = sparse.coo_matrix(([1.0, 2.0], ([1, 1], [0, 0])), shape=(2, 2))  # duplicates add up
    assert lower_band(dup).tolist() == [[0.0, 0.0], [3.0, 0.0]]


def test_slow_modes_are_the_real_modes_slower_than_the_samples():
    """Of lambda = 0.9999, -0.9999, 0.999 e^(+-0.01 i) (a complex pair), 0.5, 0.98 and 0.993 (a time constant of
    143 samples) at 200 samples: the two real ones with 1 - |lambda| < 1 / 200, each with its left eigenvector
    (w v = 1) and C2 v."""
    rng = np.random.default_rng(2)
    lam = np.array([0.9999, 0.5, -0.9999, 0.98, 0.999 * np.exp(0.01j), 0.999 * np.exp(-0.01j), 0.993])
    V = rng.normal(size=(7, 7)) + 0j
    V[:, 4] = rng.normal(size=7) + 1j * rng.normal(size=7)
    V[:, 5] = V[:, 4].conj()
    A2 = (V @ np.diag(lam) @ np.linalg.inv(V)).real
    C2 = rng.normal(size=(2, 7))
    modes = slow_modes(A2, C2, 200.0)
    assert modes.count == 2
    order = np.argsort(modes.lam)
    assert np.allclose(modes.lam[order], [-0.9999, 0.9999], atol=1e-9)
    for j in range(2):
        w = modes.w[j]
        assert np.allclose(w @ A2, modes.lam[j] * w, atol=1e-9)
        v = np.real(V[:, np.argmin(np.abs(lam - modes.lam[j]))])
        v = v / (w @ v)  # w_i . v_i = 1: xi = w X2 is the mode's own coordinate
        assert np.allclose(modes.c[j], C2 @ v, atol=1e-8)
    assert modes.w.shape == (2, 7) and modes.c.shape == (2, 2)
    none = slow_modes(A2, C2, 5.0)  # at 5 samples 0.98 is slow too (1 - 0.98 < 1 / 5), 0.5 is not
    assert none.count == 4
    empty = slow_modes(0.3 * np.eye(3), C2[:, :3], 200.0)
    assert empty.count == 0 and empty.w.shape == (0, 3) and empty.c.shape == (0, 2) and empty.lam.shape == (0,)
