"""Identification of the second block (A2, B2, C2) of eq. 9 from multi-body data.

The second block is a linear system from w_k = u_k (x) X1_k (12 channels, in the walk
frame; with ``feet``, the 5 channels of the feet input s_k appended) to the residual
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
``scipy.optimize.least_squares`` on that reduced problem, over a subset of the training
walks (``pole_walks``, for speed: the poles are few and shared), and the betas are then
solved on all of them. The number of sections per axis
(n2 = 2 (m_x + m_y)) is chosen by the error on validation walks split off the training
walks; the held-out walks are never used by the fit or the choice.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from engine.identification.dataset import Walk
from engine.models.quadratic import QuadraticSystem, kron_input

START_HZ = (0.6, 1.2, 2.5, 4.0, 0.3, 6.0)  # initial section frequencies [Hz]
START_DAMPING = 0.3
RIDGE = 1e-8  # relative Tikhonov term: keeps the betas finite when two sections coincide


def local_io(walk: Walk, use_frame: bool = True, feet: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(w (N, 12 or 17), r (N, 2)) of a walk, in the walk frame (or the world when not ``use_frame``)."""
    u, x1, r = walk.u, walk.x1, walk.residual
    if use_frame:
        u, x1, r = walk.frame.to_local_vector(u), walk.frame.to_local_state(x1), walk.frame.to_local_vector(r)
    w = kron_input(u, x1)
    if feet:
        if not use_frame:
            raise ValueError("the feet input is defined in a walk frame")
        if walk.frame.feet_input is None:
            raise ValueError("the walk's frame has no feet input (engine.models.walk_frame.walk_frame computes it)")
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


def _regressors(dens: list[np.ndarray], w: np.ndarray) -> np.ndarray:
    """(N, 24 m) responses of each section's state s[0] to unit beta0 / beta1 on each channel."""
    cols = []
    for den in dens:
        y = lfilter([1.0], den, w, axis=0)
        cols.append(y)
        cols.append(np.vstack([np.zeros((1, w.shape[1])), y[:-1]]))  # beta1 acts one sample later
    return np.hstack(cols)


@dataclass
class _Axis:
    theta: np.ndarray
    beta: np.ndarray  # (24 m,) on scaled channels


def _solve_beta(phis: list[np.ndarray], rs: list[np.ndarray], ws: list[np.ndarray]) -> np.ndarray:
    G = sum((p * w[:, None]).T @ p for p, w in zip(phis, ws))
    h = sum((p * w[:, None]).T @ r for p, r, w in zip(phis, rs, ws))
    G = G + RIDGE * np.trace(G) / G.shape[0] * np.eye(G.shape[0])
    return np.linalg.solve(G, h)


def _fit_axis(
    data: list[tuple[np.ndarray, np.ndarray, np.ndarray]], m: int, ts: float, max_nfev: int, tick=None
) -> _Axis:
    """Sections of one axis; data = [(w scaled (N, 12), r axis (N,), weight (N,))].

    ``tick()`` is called at every evaluation (a cancelled job raises from it).
    """

    def residuals(theta: np.ndarray) -> np.ndarray:
        if tick is not None:
            tick()
        dens = _den(theta)
        phis = [_regressors(dens, w) for w, _, _ in data]
        beta = _solve_beta(phis, [r for _, r, _ in data], [wt for _, _, wt in data])
        return np.concatenate([(p @ beta - r) * np.sqrt(wt) for p, (_, r, wt) in zip(phis, data)])

    theta0 = _theta_start(m, ts)
    sol = least_squares(residuals, theta0, method="trf", x_scale=1.0, max_nfev=max_nfev, diff_step=1e-6)
    theta = np.clip(sol.x, -7.0, 7.0)  # tanh(7) = 1 - 1.7e-6: radius stays below 1
    dens = _den(theta)
    beta = _solve_beta([_regressors(dens, w) for w, _, _ in data], [r for _, r, _ in data], [wt for _, _, wt in data])
    return _Axis(theta, beta)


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


def fit_second_block(
    train: list[Walk],
    validation: list[Walk],
    com_height: float,
    sections: tuple[int, ...] = (2, 3, 4),
    frame: str | None = "stance_foot",
    feet: bool = True,
    max_nfev: int = 40,
    pole_walks: int = 8,
    provenance: dict | None = None,
    progress=None,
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
        pole_walks: how many training walks (evenly picked) the pole search runs on.
        progress: called with (fraction, message) during the fit, often (at every
            evaluation of the pole search), so that a cancelled job stops within seconds.
    """
    ts = train[0].plan.sampling_period
    use_frame = frame is not None
    io_train = [local_io(w, use_frame, feet) for w in train]
    io_val = [local_io(w, use_frame, feet) for w in validation]
    scale = np.sqrt(np.mean(np.vstack([w for w, _ in io_train]) ** 2, axis=0))
    scale[scale == 0] = 1.0
    pick = np.unique(np.linspace(0, len(train) - 1, min(pole_walks, len(train))).round().astype(int))
    best_axes: list[tuple[float, int, _Axis]] = []
    val_rms: dict[str, float] = {}
    for axis in range(2):
        data = [(w / scale, r[:, axis], wk.weight) for (w, r), wk in zip(io_train, train)]
        vdata = [(w / scale, r[:, axis], wk.weight) for (w, r), wk in zip(io_val, validation)]
        best: tuple[float, int, _Axis] | None = None
        for i_m, m in enumerate(sections):
            done = (axis * len(sections) + i_m) / (2 * len(sections))
            tick = (
                None
                if progress is None
                else (lambda d=done, a=axis, mm=m: progress(d, f"axis {'xy'[a]}, {mm} sections"))
            )
            ax = _fit_axis([data[i] for i in pick], m, ts, max_nfev, tick)
            dens = _den(ax.theta)
            ax = _Axis(
                ax.theta,
                _solve_beta(
                    [_regressors(dens, w) for w, _, _ in data], [r for _, r, _ in data], [wt for _, _, wt in data]
                ),
            )
            err = np.concatenate([(_regressors(dens, w) @ ax.beta - r)[wt > 0] for w, r, wt in vdata])
            rms = float(np.sqrt(np.mean(err**2)))
            val_rms[f"{'xy'[axis]}{m}"] = rms
            if best is None or rms < best[0] * 0.98:  # a larger model must earn 2 %
                best = (rms, m, ax)
        if best is None:
            raise ValueError("no model size to fit: sections is empty")
        best_axes.append(best)
    model = _build([b[2] for b in best_axes], scale, com_height, ts, frame, dict(provenance or {}))
    return Fit(model, (best_axes[0][1], best_axes[1][1]), val_rms, frame, feet)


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
