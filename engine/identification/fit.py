"""Identification of the second block (A2, B2, C2) of eq. 9 from multi-body data.

The second block is a linear system from w_k = u_k (x) X1_k (12 channels, in the walk
frame; with ``feet``, the channels of the feet input s_k appended) to the residual
r_k = p_multibody_k - C1 X1_k (2 axes, in the walk frame). Each axis gets m second-order
sections: in observer canonical form

    s_k = [[-a1, 1], [-a2, 0]] s_{k-1} + [beta0; beta1] w_k,    r_k(axis) += s_k[0],

i.e. r = sum_ch (beta0_ch + beta1_ch z^-1) / (1 + a1 z^-1 + a2 z^-2) w_ch per section,
which has eq. 9's feed-through (X2_k already holds w_k: D = C2 B2) by construction. The
denominators are parameterised by reflection coefficients (a2 = k2, a1 = k1 (1 + k2),
|k1|, |k2| < 1), so every section is stable; the residual resonates at the gait
frequency, so the sections start from lightly damped complex pairs at 0.4 to 4 Hz.

Fit: separable (variable-projection) least squares of the simulation error. For given
poles, the betas are the linear least-squares solution over the training walks (the w
channels scaled to unit RMS first); the poles are adjusted by
``scipy.optimize.least_squares`` on that reduced problem, with its exact Jacobian
(:class:`_Projection`: one more filtering per section, where finite differences needed
1 + 2m evaluations of the residuals per Jacobian), over a subset of the training walks
(``pole_walks``, for speed: the poles are few and shared), and the betas are then solved on
all of them. The searches (one per axis and candidate number of sections) are independent
and run on the machine's cores (engine.identification.parallel). The number of sections per axis
(n2 = 2 (m_x + m_y)) is chosen by the error on validation walks split off the training
walks; the held-out walks are never used by the fit or the choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import least_squares

from engine.identification.dataset import Walk
from engine.identification.parallel import default_workers, forked_map
from engine.models.quadratic import QuadraticSystem, kron_input

START_HZ = (0.6, 1.2, 2.5, 4.0, 0.3, 6.0)  # initial section frequencies [Hz]
START_DAMPING = 0.3
RIDGE = 1e-8  # relative Tikhonov term: keeps the betas finite when two sections coincide


def local_io(walk: Walk, use_frame: bool = True, feet: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(w (N, 12 or 12 + the feet input's channels), r (N, 2)) of a walk, in the walk frame (or the world when not ``use_frame``)."""
    u, x1, r = walk.u, walk.x1, walk.residual
    if use_frame:
        u, x1, r = walk.frame.to_local_vector(u), walk.frame.to_local_state(x1), walk.frame.to_local_vector(r)
    w = kron_input(u, x1)
    if feet:
        if not use_frame:
            raise ValueError("the feet input is defined in a walk frame")
        if walk.frame.feet_input is None:
            raise ValueError("the walk's frame carries no feet input (engine.models.walk_frame.walk_frame computes it)")
        w = np.hstack([w, walk.frame.feet_input])
    return w, r


def _den(theta: np.ndarray) -> list[np.ndarray]:
    k = np.tanh(theta.reshape(-1, 2))
    return [np.array([1.0, kk[0] * (1.0 + kk[1]), kk[1]]) for kk in k]


def _theta_start(m: int, ts: float) -> np.ndarray:
    out = []
    for f in START_HZ[:m]:
        w = 2 * math.pi * f * ts
        rho = math.exp(-START_DAMPING * w)
        a1, a2 = -2 * rho * math.cos(w * math.sqrt(1 - START_DAMPING**2)), rho * rho
        k2 = a2
        k1 = a1 / (1 + k2)
        out += [math.atanh(k1), math.atanh(k2)]
    return np.array(out)


@dataclass
class _Axis:
    theta: np.ndarray
    beta: np.ndarray  # (24 m,) on scaled channels


class _Regressors:
    """Phi^T (p, N) of one walk for given denominators, and what the Jacobian needs of it.

    Rows: per section i, the state y_i = w / den_i(z) on every channel (beta0's columns),
    then z^-1 y_i (beta1 acts one sample later); channels along the rows so that every
    filter runs along contiguous memory. ``y2`` (with ``second``): y_i / den_i(z), the
    derivative's filter.
    """

    def __init__(self, dens: list[np.ndarray], wT: np.ndarray, second: bool = False) -> None:
        from scipy.signal import lfilter  # here, not at import: scipy.signal costs every process ~1 s of CPU

        c, n = wT.shape
        self.phi = np.empty((2 * c * len(dens), n))
        self.y2 = []
        for i, den in enumerate(dens):
            y = lfilter([1.0], den, wT, axis=-1)
            self.phi[2 * i * c : (2 * i + 1) * c] = y
            z = self.phi[(2 * i + 1) * c : (2 * i + 2) * c]
            z[:, 0] = 0.0
            z[:, 1:] = y[:, :-1]
            if second:
                self.y2.append(lfilter([1.0], den, y, axis=-1))


def _gram(regs: list[_Regressors], rs: list[np.ndarray], sws: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """(sum Phi^T W Phi, sum Phi^T W r) over walks; W = sw^2 (0/1 weights: sw = W exactly)."""
    if not regs:
        raise ValueError("no walk to fit on")
    p = regs[0].phi.shape[0]
    G, h = np.zeros((p, p)), np.zeros(p)
    for reg, r, sw in zip(regs, rs, sws):
        ps = reg.phi * sw
        G = G + ps @ ps.T  # one operand and its transpose: a symmetric rank-k update
        h = h + ps @ (r * sw)
    return G, h


def _ridge_solve(G0: np.ndarray, h: np.ndarray) -> tuple[tuple, np.ndarray, float]:
    lam = RIDGE * np.trace(G0) / G0.shape[0]
    cho = cho_factor(G0 + lam * np.eye(G0.shape[0]))
    return cho, cho_solve(cho, h), lam


def _solve_beta_on(theta: np.ndarray, data: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
    """The ridge least-squares betas of poles ``theta`` on data = [(w^T scaled (c, N), r, sqrt weight)]."""
    dens = _den(theta)
    G0, h = _gram([_Regressors(dens, wT) for wT, _, _ in data], [r for _, r, _ in data], [sw for _, _, sw in data])
    return _ridge_solve(G0, h)[1]


def _delay(x: np.ndarray, d: int) -> np.ndarray:
    """x delayed by d samples along its last axis, zeros first (z^-d with a zero initial state)."""
    out = np.zeros_like(x)
    out[..., d:] = x[..., : x.shape[-1] - d]
    return out


class _Projection:
    """The reduced (variable-projection) problem of one axis and its exact Jacobian.

    For poles theta the betas minimise sum_d |W_d^1/2 (Phi_d beta - r_d)|^2 + lam(theta) |beta|^2
    (lam = RIDGE tr(G) / p); the residual is e_d = W_d^1/2 (Phi_d beta(theta) - r_d). Its
    Jacobian is exact (Golub and Pereyra 1973): with Psi_j = dPhi/dtheta_j,

        de_d/dtheta_j = W_d^1/2 (Psi_j,d beta + Phi_d dbeta/dtheta_j),
        G dbeta/dtheta_j = sum_d Psi_j,d^T W_d (r_d - Phi_d beta) - sum_d Phi_d^T W_d Psi_j,d beta - dlam_j beta,

    and Psi_j needs one more filtering per section: a section's state y = w / den(z), so
    dy/da1 = -z^-1 y2 and dy/da2 = -z^-2 y2 with y2 = y / den(z) (a1, a2 the denominator's
    coefficients, functions of theta through the reflection coefficients). One evaluation
    costs about what one residual evaluation did, instead of 1 + 2 m of them for finite
    differences.

    data = [(w^T scaled (c, N), r axis (N,), sqrt weight (N,))].
    """

    def __init__(self, data: list[tuple[np.ndarray, np.ndarray, np.ndarray]], tick=None) -> None:
        self.data = data
        self.tick = tick
        self._theta: np.ndarray | None = None

    def _update(self, theta: np.ndarray) -> None:
        if self._theta is not None and np.array_equal(theta, self._theta):
            return
        if self.tick is not None:
            self.tick()
        dens = _den(theta)
        regs = [_Regressors(dens, wT, second=True) for wT, _, _ in self.data]
        G0, h = _gram(regs, [r for _, r, _ in self.data], [sw for _, _, sw in self.data])
        self.cho, self.beta, _ = _ridge_solve(G0, h)
        self._theta = theta.copy()
        self.regs = regs
        self.fits = [self.beta @ reg.phi - r for reg, (_, r, _) in zip(regs, self.data)]  # Phi beta - r

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        self._update(theta)
        return np.concatenate([e * sw for e, (_, _, sw) in zip(self.fits, self.data)])

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        self._update(theta)
        c = self.data[0][0].shape[0]
        m = theta.size // 2
        npar = self.beta.size
        k = np.tanh(theta.reshape(-1, 2))
        a = np.zeros((npar, 2 * m))  # right-hand sides of G dbeta/dtheta_j
        dlam = np.zeros(2 * m)
        vs = []  # per walk, (2 m, N): Psi_j beta
        dot = lambda x, y: float(np.einsum("ij,ij->", x, y))  # noqa: E731
        for reg, e, (_, _, sw) in zip(self.regs, self.fits, self.data):
            wt = sw * sw
            res = e * wt  # W (Phi beta - r)
            phiw = reg.phi * wt
            v = np.empty((2 * m, e.size))
            for i in range(m):
                k1, k2 = k[i]
                # chain rule through a1 = k1 (1 + k2), a2 = k2, k = tanh(theta)
                da1 = ((1 - k1 * k1) * (1 + k2), k1 * (1 - k2 * k2))
                da2 = (0.0, 1 - k2 * k2)
                r0, r1 = slice(2 * i * c, (2 * i + 1) * c), slice((2 * i + 1) * c, (2 * i + 2) * c)
                y2 = reg.y2[i]
                s = _delay(self.beta[r1] @ y2, 1) + self.beta[r0] @ y2
                # the section's rows [y, z^-1 y] differentiated: a1 -> -[z^-1 y2, z^-2 y2], a2 -> -[z^-2 y2, z^-3 y2]
                v_a1, v_a2 = -_delay(s, 1), -_delay(s, 2)
                g1, g2, g3 = (y2[:, :-d] @ res[d:] for d in (1, 2, 3))  # (z^-d y2)^T W (Phi beta - r)
                p0, p1 = phiw[r0], phiw[r1]
                tr_a1 = -(dot(y2[:, :-1], p0[:, 1:]) + dot(y2[:, :-2], p1[:, 2:]))  # tr(Psi_a1^T W Phi)
                tr_a2 = -(dot(y2[:, :-2], p0[:, 2:]) + dot(y2[:, :-3], p1[:, 3:]))
                for j in range(2):
                    col = 2 * i + j
                    f1, f2 = da1[j], da2[j]
                    v[col] = f1 * v_a1 + f2 * v_a2
                    a[r0, col] += f1 * g1 + f2 * g2  # Psi^T W (r - Phi beta) = -Psi^T res
                    a[r1, col] += f1 * g2 + f2 * g3
                    dlam[col] += 2.0 * (f1 * tr_a1 + f2 * tr_a2)
            a -= phiw @ v.T
            vs.append(v)
        a -= np.outer(self.beta, dlam * RIDGE / npar)
        g = cho_solve(self.cho, a)  # (npar, 2 m): dbeta/dtheta
        return np.vstack([((v + g.T @ reg.phi) * sw).T for v, reg, (_, _, sw) in zip(vs, self.regs, self.data)])


def _fit_axis(
    data: list[tuple[np.ndarray, np.ndarray, np.ndarray]], m: int, ts: float, max_nfev: int, tick=None
) -> np.ndarray:
    """The poles theta of one axis's m sections; data = [(w^T scaled (c, N), r axis (N,), sqrt weight (N,))].

    ``tick()`` is called at every evaluation (a cancelled job raises from it).
    """
    problem = _Projection(data, tick)
    sol = least_squares(
        problem.residuals, _theta_start(m, ts), jac=problem.jacobian, method="trf", x_scale=1.0, max_nfev=max_nfev
    )
    return np.clip(sol.x, -7.0, 7.0)  # tanh(7) = 1 - 1.7e-6: radius stays below 1


@dataclass(frozen=True)
class Fit:
    """An identified second block and how it was chosen.

    Attributes:
        model: the quadratic system.
        sections: (m_x, m_y) second-order sections per axis.
        validation_rms: {m: validation RMS error [m]} for every m tried.
        frame: the walk frame the block works in (None: the world).
        feet: whether the block has the feet input.
    """

    model: QuadraticSystem
    sections: tuple[int, int]
    validation_rms: dict
    frame: str | None
    feet: bool


def _build(
    axes: list[_Axis], scale: np.ndarray, com_height: float, ts: float, frame: str | None, provenance: dict
) -> QuadraticSystem:
    blocks, brows, crows = [], [], []
    nw = scale.size
    for axis, ax in enumerate(axes):
        m = ax.theta.size // 2
        beta = ax.beta.reshape(m, 2, nw) / scale  # back to unscaled w channels
        for i, den in enumerate(_den(ax.theta)):
            blocks.append(np.array([[-den[1], 1.0], [-den[2], 0.0]]))
            brows += [beta[i, 0], beta[i, 1]]
            c = np.zeros((2, 2))
            c[axis, 0] = 1.0
            crows.append(c)
    n2 = 2 * len(blocks)
    A2 = np.zeros((n2, n2))
    for i, b in enumerate(blocks):
        A2[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = b
    B = np.array(brows)
    E2 = B[:, 12:] if nw > 12 else None
    return QuadraticSystem(com_height, ts, A2, B[:, :12], np.hstack(crows), E2=E2, frame=frame, provenance=provenance)


MAX_NFEV = 15  # pole-search evaluations per axis and candidate (see fit_second_block's max_nfev)


def fit_second_block(
    train: list[Walk],
    validation: list[Walk],
    com_height: float,
    sections: tuple[int, ...] = (2, 3, 4),
    frame: str | None = "stance_foot",
    feet: bool = True,
    max_nfev: int = MAX_NFEV,
    pole_walks: int = 8,
    provenance: dict | None = None,
    progress=None,
    workers: int | None = None,
) -> Fit:
    """Identify (A2, B2, C2[, E2]), choosing the number of sections per axis on ``validation``.

    Args:
        train: walks the betas and poles are fitted on (their frame is ``frame``'s).
        validation: walks the number of sections is chosen on (not the held-out set).
        com_height: zc of the cart-table block [m].
        sections: candidate numbers of sections per axis.
        frame: the walk frame the walks are expressed in, or None for the world (the paper's form).
        feet: give the block the feet input s_k (needs a frame).
        max_nfev: bound on residual evaluations of the pole search per axis and candidate.
            15 by default: on TALOS's 40-plan fit the held-out ratios at 15 are at or below those
            at 40 for every class, and within 0.001 of those at 20 (feet_input 0.0954 / 0.0967 / 0.0988 at 15 / 20 / 40,
            paper_walk_frame 0.7050 / 0.7085 / 0.7090, paper 0.7501 / 0.7492 / 0.7512: the later
            steps fit the 8 pole walks more closely, not the held-out ones), at 0.4 of the cost.
        pole_walks: how many training walks (evenly picked) the pole search runs on.
        provenance: the model's provenance.
        progress: called with (fraction, message) during the fit, often (at every
            evaluation of the pole search, or at the end of every search when they run on
            several workers), so that a cancelled job stops within seconds.
        workers: processes the pole searches (one per axis and number of sections) run on
            (engine.identification.parallel; None: one per core where the caller may have
            children); the fit does not depend on it.
    """
    return fit_second_blocks(
        train,
        validation,
        com_height,
        ((frame, feet),),
        sections,
        max_nfev,
        pole_walks,
        provenance,
        progress,
        workers,
    )[0]


def fit_second_blocks(
    train: list[Walk],
    validation: list[Walk],
    com_height: float,
    classes: tuple[tuple[str | None, bool], ...],
    sections: tuple[int, ...] = (2, 3, 4),
    max_nfev: int = MAX_NFEV,
    pole_walks: int = 8,
    provenance: dict | None = None,
    progress=None,
    workers: int | None = None,
) -> list[Fit]:
    """:func:`fit_second_block` for several model classes ((frame, feet) each) on the same walks, one Fit each.

    Every class's pole searches (one per axis and number of sections) are independent: they
    run in one pool, the costliest first (more channels and sections: a search's cost grows
    with both), so that no core waits at the end of one class for the next (the Fits are
    those of one fit_second_block call per class).
    """
    ts = train[0].plan.sampling_period
    pick = np.unique(np.linspace(0, len(train) - 1, min(pole_walks, len(train))).round().astype(int))
    prepared = []  # per class: (scale, per-axis training data, per-axis validation data)
    for frame, feet in classes:
        use_frame = frame is not None
        io_train = [local_io(w, use_frame, feet) for w in train]
        io_val = [local_io(w, use_frame, feet) for w in validation]
        scale = np.sqrt(np.mean(np.vstack([w for w, _ in io_train]) ** 2, axis=0))
        scale[scale == 0] = 1.0
        # the scaled inputs, shared by both axes (400 plans' hold a few hundred MB per class)
        wt_train = [np.ascontiguousarray((w / scale).T) for w, _ in io_train]
        wt_val = [np.ascontiguousarray((w / scale).T) for w, _ in io_val]
        data = [
            [(wt, r[:, axis], np.sqrt(wk.weight)) for wt, (_, r), wk in zip(wt_train, io_train, train)]
            for axis in range(2)
        ]
        vdata = [
            [(wt, r[:, axis], wk.weight) for wt, (_, r), wk in zip(wt_val, io_val, validation)] for axis in range(2)
        ]
        prepared.append((scale, data, vdata))
    tasks = [(c, axis, m) for c in range(len(classes)) for axis in range(2) for m in sections]
    tasks.sort(key=lambda t: -prepared[t[0]][0].size * t[2])  # channels x sections: costliest first
    n_workers = default_workers() if workers is None else workers
    say = progress or (lambda f, msg: None)

    def name(c: int, axis: int, m: int) -> str:
        return f"{classes[c][0] or 'world'}{' + feet' if classes[c][1] else ''}, axis {'xy'[axis]}, {m} sections"

    def candidate(c: int, axis: int, m: int) -> tuple[float, _Axis]:
        """The poles and betas of m sections on one axis, and their validation RMS error [m]."""
        # in a worker the progress goes through the parent (below), not from here
        _, data, vdata = prepared[c]
        tick = (
            None
            if progress is None or n_workers > 1
            else (lambda: say(tasks.index((c, axis, m)) / len(tasks), name(c, axis, m)))
        )
        theta = _fit_axis([data[axis][i] for i in pick], m, ts, max_nfev, tick)
        ax = _Axis(theta, _solve_beta_on(theta, data[axis]))
        dens = _den(theta)
        err = np.concatenate([(ax.beta @ _Regressors(dens, wT).phi - r)[wt > 0] for wT, r, wt in vdata[axis]])
        return float(np.sqrt(np.mean(err**2))), ax

    results = {}
    for i, (task, out) in enumerate(zip(tasks, forked_map(candidate, tasks, n_workers))):
        say((i + 1) / len(tasks), name(*task))
        results[task] = out
    fits = []
    for c, (frame, feet) in enumerate(classes):
        best_axes: list[tuple[float, int, _Axis] | None] = [None, None]
        val_rms = {}
        for axis in range(2):
            for m in sections:  # in the order given: a larger model must earn 2 %
                rms, ax = results[(c, axis, m)]
                val_rms[f"{'xy'[axis]}{m}"] = rms
                best = best_axes[axis]
                if best is None or rms < best[0] * 0.98:
                    best_axes[axis] = (rms, m, ax)
        bx, by = best_axes
        if bx is None or by is None:  # no task ran on that axis
            raise ValueError("no candidate number of sections to choose from (sections is empty)")
        model = _build([bx[2], by[2]], prepared[c][0], com_height, ts, frame, dict(provenance or {}))
        fits.append(Fit(model, (bx[1], by[1]), val_rms, frame, feet))
    return fits


def evaluate(model: QuadraticSystem, walks: list[Walk]) -> dict:
    """RMS and max of p_multibody - p_model per axis (world), cart-table alone and quadratic [m].

    Also the share of the residual's variance that the second block accounts for.
    """
    r_all, e_all = [], []
    for w in walks:
        _, corr = model.correction(w.u, w.x1, w.frame if model.frame is not None else None)
        sel = w.weight > 0
        r_all.append(w.residual[sel])
        e_all.append((w.residual - corr)[sel])
    r, e = np.vstack(r_all), np.vstack(e_all)
    out = {}
    for name, v in (("cart_table", r), ("quadratic", e)):
        for i, ax in enumerate("xy"):
            out[f"{name}_rms_{ax}"] = float(np.sqrt(np.mean(v[:, i] ** 2)))
            out[f"{name}_max_{ax}"] = float(np.abs(v[:, i]).max())
        out[f"{name}_rms"] = float(np.sqrt(np.mean(np.sum(v**2, axis=1))))
    out["ratio_rms"] = out["quadratic_rms"] / out["cart_table_rms"]
    out["variance_explained"] = float(1.0 - np.sum((e - e.mean(0)) ** 2) / np.sum((r - r.mean(0)) ** 2))
    out["samples"] = int(r.shape[0])
    return out
