"""Off-line walking pattern generation (paper III-A, eq. 11-15).

The jerk is a combination of l cubic B-splines per axis (eq. 12-13),

    u_k = (I2 (x) B_k)^T u_B,    B_k = (B_k1 .. B_kl),

and u_B (2 l numbers) minimises the cost of eq. 11/14 under the quadratic dynamics of eq. 9,

    J(u_B) = sum_k  r |u_k|^2 + qe |p_ref_k - p_k|^2,    p_k = C1 X1_k + C2 X2_k,

a nonlinear least-squares problem whose residuals are quadratic in u_B: X1 is linear in
u_B, the second block's input u~ (x) X1~ is quadratic (affine-quadratic with the walk
frame's origin), and X2 is linear in that input. Its Jacobian is therefore exact and
cheap to apply: J v is the second block's response to d(u~ (x) X1~) = du~ (x) X1~ + u~ (x) dX1~,
and J^T y the same recursion's adjoint run backwards in time.

Constraints (eq. 15's H = 0 are the dynamics, substituted): the cart starts at rest at c0
(X1_0 = 0 relative to c0) and ends at rest over the last reference point (position at
p_ref_N, velocity, acceleration and jerk zero at the last sample). They are linear in u_B
and are eliminated exactly with a null-space basis, so the iterations are unconstrained.

Solver: Gauss-Newton from the particular solution of the constraints (its first step solves
the cart-table part exactly and the second block linearised), with a Levenberg-Marquardt
damping raised when a step does not lower J. Stop criterion (the paper's "norm of the ZMP error below 1e-4", IV-B, made
precise): the RMS over samples and axes of the change of the model ZMP made by the last
step, sqrt(mean_k |p_k^new - p_k^old|^2), below ``tolerance`` (1e-4 m): the ZMP error norm
has stopped moving by more than 0.1 mm. (The error itself cannot reach 1e-4 m: l splines
cannot follow every corner of the reference.) The iteration bound is ``max_iterations``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import BSpline
from scipy.linalg import cho_factor, cho_solve, qr

from engine.control import lti
from engine.engines.base import EngineOutput, ProgressCallback, to_world
from engine.engines.quadratic_base import check_model, frame_of
from engine.errors import ConvergenceError, ParameterError
from engine.models.quadratic import QuadraticSystem, kron_input
from engine.models.walk_frame import WalkFrame
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters

DEGREE = 3  # cubic B-splines: the jerk is C2, the ZMP C4
# bound on l x N: the problem holds eight (N, l) arrays (twelve while it is built), 0.6 GB at this bound
MAX_BASIS_SAMPLES = 10_000_000


@dataclass(frozen=True)
class OfflineOptions:
    """Weights, basis size and stopping rule of the off-line optimisation.

    Attributes:
        qe: weight of the ZMP error [1/m^2].
        r: weight of the jerk (the paper's Qu) [s^6/m^2].
        basis_per_second: B-splines per axis and second of the plan; l = max(8,
            round(basis_per_second * duration)). The paper's 40 for a ~12 s walk (3.33/s,
            knots 0.3 s apart) cannot follow this reference's 0.2 s double-support moves
            (29 mm RMS model error on the 10-step plan); 20/s (knots 0.05 s apart) follows
            them to about 0.6 mm.
        basis_size: l itself when given (overrides basis_per_second).
        tolerance: stop when the last step changed the model ZMP by less (RMS) [m].
        max_iterations: Gauss-Newton iteration bound.
    """

    qe: float = 1.0
    r: float = 1e-8
    basis_per_second: float = 20.0  # [1/s]
    basis_size: int | None = None
    tolerance: float = 1e-4  # [m]
    max_iterations: int = 30

    def __post_init__(self) -> None:
        for name, lo, hi in (("qe", 1e-12, 1e12), ("r", 0.0, 1e6), ("basis_per_second", 0.5, 100.0), ("tolerance", 1e-9, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
                raise ParameterError(f"option {name} must be a number in [{lo:g}, {hi:g}], got {v!r}", field=f"options.{name}")
        for name, lo, hi in (("basis_size", 8, 5000), ("max_iterations", 1, 1000)):
            v = getattr(self, name)
            if v is None and name == "basis_size":
                continue
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ParameterError(f"option {name} must be an integer in [{lo}, {hi}], got {v!r}", field=f"options.{name}")

    def size_for(self, duration: float) -> int:
        """l for a plan of ``duration`` [s]."""
        return self.basis_size if self.basis_size is not None else max(8, int(round(self.basis_per_second * duration)))


def bspline_basis(n: int, size: int) -> np.ndarray:
    """(n, size) values of ``size`` clamped cubic B-splines with uniform knots over samples 0 .. n-1."""
    if size < DEGREE + 1:
        raise ParameterError(f"the basis needs at least {DEGREE + 1} functions, got {size}", field="options.basis_size")
    interior = np.linspace(0.0, 1.0, size - DEGREE + 1)
    knots = np.concatenate([np.zeros(DEGREE), interior, np.ones(DEGREE)])
    x = np.linspace(0.0, 1.0, n)
    return BSpline.design_matrix(x, knots, DEGREE).toarray()


@dataclass(frozen=True)
class OfflineProblem:
    """The least-squares problem of one plan, built once (eq. 13-14 with the constraints eliminated).

    Samples 1 .. N-1 carry the unknown jerks (sample 0 is the rest). Per axis a the B-spline
    coefficients are theta_a = t0_a + Z z_a, Z an orthonormal basis of the end constraints'
    null space and t0 their least-norm solution, so that
    u_a = Bm theta_a = b0_a + bZ z_a and likewise (x, x', x'')_a with (Pm, Vm, Am): the
    problem keeps only the reduced matrices (and their transposes, C-ordered for the
    adjoint products).

    Attributes:
        model: the quadratic system.
        frame: the walk frame of samples 1 .. N-1 (None: world).
        ref: (N-1, 2) ZMP reference relative to c0 [m].
        c0: (2,) start point [m].
        reduced: (bZ, pZ, vZ, aZ), each (N-1, l - 4): jerk, position, velocity, acceleration
            of the reduced parameters.
        reduced_t: their transposes.
        offsets: (b0, p0, v0, a0), each (N-1, 2): the same of the particular solution t0.
        basis_size: l.
        qe, r: weights.
    """

    model: QuadraticSystem
    frame: WalkFrame | None
    ref: np.ndarray
    c0: np.ndarray
    reduced: tuple
    reduced_t: tuple
    offsets: tuple
    basis_size: int
    qe: float
    r: float

    @property
    def n_params(self) -> int:
        return 2 * self.reduced[0].shape[1]

    @classmethod
    def build(cls, timeline: Timeline, robot: RobotParameters, model: QuadraticSystem, options: OfflineOptions) -> "OfflineProblem":
        n = timeline.n_samples
        if n < 16:
            raise ParameterError(f"the plan has {n} samples; the off-line engine needs at least 16", field="footsteps")
        size = options.size_for(timeline.t[-1])
        if size > (n - 1) // 2:
            raise ParameterError(f"{size} B-splines for {n - 1} samples: at most {(n - 1) // 2}", field="options.basis_size")
        if size * n > MAX_BASIS_SAMPLES:
            raise ParameterError(
                f"{size} B-splines over {n} samples is more than the off-line problem's bound ({MAX_BASIS_SAMPLES:.0e} basis values);"
                " lower basis_per_second or basis_size",
                field="options.basis_size",
            )
        Bm = bspline_basis(n - 1, size)
        Pm, Vm, Am = model.cart_table.axis_states(Bm)
        ref = timeline.zmp_reference
        c0 = ref[0].copy()
        rel = ref[1:] - c0
        # end at rest over the last reference point: x_N = p_ref_N, x'_N = x''_N = u_N = 0
        M = np.vstack([Pm[-1], Vm[-1], Am[-1], Bm[-1]])
        # M^T = Q R with four Householder reflectors: Z = Q[:, 4:] is an orthonormal basis of
        # the null space, t0 = Q[:, :4] R^-T d the least-norm particular solution. Q is never
        # formed: X Z is X with the four reflections applied, 4 x 2 N l operations instead of
        # the N l^2 of a dense Z
        (packed, tau), rr = qr(M.T, mode="raw")
        R = rr[:4, :4]
        reflectors = []
        for i in range(4):
            v = np.zeros(size)
            v[i] = 1.0
            v[i + 1 :] = packed[i + 1 :, i]
            reflectors.append((v, tau[i]))

        def times_q(X: np.ndarray) -> np.ndarray:
            X = np.array(X, dtype=float)
            for v, t in reflectors:
                X -= t * np.outer(X @ v, v)
            return X

        def q_times(y: np.ndarray) -> np.ndarray:  # Q y = H_0 H_1 H_2 H_3 y
            y = np.array(y, dtype=float)
            for v, t in reversed(reflectors):
                y -= t * (v @ y) * v
            return y

        t0 = [q_times(np.concatenate([np.linalg.solve(R.T, np.array([rel[-1, a], 0.0, 0.0, 0.0])), np.zeros(size - 4)])) for a in range(2)]
        reduced, offsets = [], []
        for Mat in (Bm, Pm, Vm, Am):
            reduced.append(np.ascontiguousarray(times_q(Mat)[:, 4:]))
            offsets.append(np.column_stack([Mat @ t0[a] for a in range(2)]))
        del Bm, Pm, Vm, Am  # only the reduced matrices are kept
        # transposed copies in C order: a transposed view takes a BLAS path that was ~10x
        # slower with two threads on this loaded 2-core machine
        reduced_t = tuple(np.ascontiguousarray(Mr.T) for Mr in reduced)
        frame = frame_of(model, timeline, robot)
        frame = None if frame is None else frame[1:]
        return cls(model, frame, rel, c0, tuple(reduced), reduced_t, tuple(offsets), size, options.qe, options.r)

    # -- the pattern of a parameter vector ----------------------------------------------
    def states(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u (N-1, 2), X1 (N-1, 6) relative to c0)."""
        za = z.reshape(2, -1)
        (bZ, pZ, vZ, aZ), (b0, p0, v0, a0) = self.reduced, self.offsets
        u = b0 + np.column_stack([bZ @ za[0], bZ @ za[1]])
        x1 = np.empty((u.shape[0], 6))
        for a in range(2):
            x1[:, 3 * a] = p0[:, a] + pZ @ za[a]
            x1[:, 3 * a + 1] = v0[:, a] + vZ @ za[a]
            x1[:, 3 * a + 2] = a0[:, a] + aZ @ za[a]
        return u, x1

    def zmp(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, X1 world, p) of the quadratic system (eq. 9) under the jerks of z."""
        u, x1 = self.states(z)
        x1w = to_world(x1, self.c0)
        _, corr = self.model.correction(u, x1w, self.frame)
        return u, x1w, x1 @ self.model.cart_table.C1.T + corr

    def residuals(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(e, p): e = [sqrt(qe) (p - p_ref); sqrt(r) u] stacked by axis; p relative to c0."""
        u, _, p = self.zmp(z)
        return np.concatenate([math.sqrt(self.qe) * (p - self.ref).T.ravel(), math.sqrt(self.r) * u.T.ravel()]), p

    # -- exact Jacobian, as products ------------------------------------------------------
    def _local(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u~, X1~): the input and state the second block sees at z."""
        u, x1 = self.states(z)
        x1w = to_world(x1, self.c0)
        if self.frame is None:
            return u, x1w
        return self.frame.to_local_vector(u), self.frame.to_local_state(x1w)

    def _split(self, v: np.ndarray) -> list[np.ndarray]:
        m = self.reduced[0].shape[1]
        return [v[:m], v[m:]]

    def jvp(self, z: np.ndarray, v: np.ndarray, local: tuple | None = None) -> np.ndarray:
        """J(z) v: the change of the residuals along v, exact (the residuals are quadratic in z)."""
        bZ, pZ, vZ, aZ = self.reduced
        ul, xl = local if local is not None else self._local(z)
        sq, sr = math.sqrt(self.qe), math.sqrt(self.r)
        va = self._split(v)
        du = np.column_stack([bZ @ va[0], bZ @ va[1]])
        dx = np.empty((du.shape[0], 6))
        for a in range(2):
            dx[:, 3 * a], dx[:, 3 * a + 1], dx[:, 3 * a + 2] = pZ @ va[a], vZ @ va[a], aZ @ va[a]
        dzmp = dx @ self.model.cart_table.C1.T
        if self.frame is not None:
            dul, dxl = self.frame.to_local_vector(du), self.frame.turn_state(dx)
        else:
            dul, dxl = du, dx
        dw = kron_input(dul, xl) + kron_input(ul, dxl)  # d(u~ (x) X1~)
        x2 = lti.simulate(self.model.A2, self.model.B2, dw, np.zeros(self.model.n2))
        dcorr = x2 @ self.model.C2.T
        if self.frame is not None:
            dcorr = self.frame.to_world_vector(dcorr)
        return np.concatenate([sq * (dzmp + dcorr).T.ravel(), sr * du.T.ravel()])

    def vjp(self, z: np.ndarray, y: np.ndarray, local: tuple | None = None) -> np.ndarray:
        """J(z)^T y, by the adjoint of the second block (its recursion run backwards in time)."""
        bZt, pZt, vZt, aZt = self.reduced_t
        ul, xl = local if local is not None else self._local(z)
        zc_g = self.model.com_height / self.model.cart_table.gravity
        sq, sr = math.sqrt(self.qe), math.sqrt(self.r)
        nk = bZt.shape[1]
        yz = y[: 2 * nk].reshape(2, nk).T * sq  # (N-1, 2) on the ZMP
        yu = y[2 * nk :].reshape(2, nk).T * sr  # (N-1, 2) on the jerk
        mdl = self.model
        yl = self.frame.to_local_vector(yz) if self.frame is not None else yz
        lam = lti.simulate(mdl.A2.T, mdl.C2.T, yl[::-1], np.zeros(mdl.n2))[::-1]
        g = (lam @ mdl.B2).reshape(nk, 2, 6)  # d/dw of <y, correction>
        gu = np.einsum("kij,kj->ki", g, xl)  # through du~
        gx = np.einsum("kij,ki->kj", g, ul)  # through dX1~
        if self.frame is not None:
            gu, gx = self.frame.to_world_vector(gu), self.frame.turn_state(gx, inverse=True)
        out = []
        for a in range(2):
            pos = yz[:, a] + gx[:, 3 * a]
            out.append(bZt @ (yu[:, a] + gu[:, a]) + pZt @ pos + vZt @ gx[:, 3 * a + 1] + aZt @ (gx[:, 3 * a + 2] - zc_g * yz[:, a]))
        return np.concatenate(out)

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """The whole J(z), column by column (for checks; the solver only takes products)."""
        local = self._local(z)
        return np.column_stack([self.jvp(z, e, local) for e in np.eye(self.n_params)])

    def linear_normal_matrix(self) -> np.ndarray:
        """J^T J of the cart-table part alone (second block left out), one axis (both are equal).

        Constant over the iterations and block-diagonal over the axes: the preconditioner.
        """
        bZ, pZ, _, aZ = self.reduced
        zc_g = self.model.com_height / self.model.cart_table.gravity
        Zz = pZ - zc_g * aZ
        return self.qe * Zz.T @ Zz + self.r * bZ.T @ bZ


class OfflineEngine:
    """B-spline jerk optimised on the quadratic system (eq. 11-15)."""

    name = "offline"
    options_type = OfflineOptions
    needs_model = True

    def solve(
        self,
        timeline: Timeline,
        robot: RobotParameters,
        options: OfflineOptions,
        progress: ProgressCallback | None = None,
        model: QuadraticSystem | None = None,
    ) -> EngineOutput:
        ts = timeline.plan.sampling_period
        model = check_model(model, robot, ts, self.name)
        prob = OfflineProblem.build(timeline, robot, model, options)
        z, info = gauss_newton(prob, options, progress)
        u, x1, p = prob.zmp(z)
        n = timeline.n_samples
        u_all = np.vstack([np.zeros(2), u])
        x1_all = np.vstack([to_world(np.zeros((1, 6)), prob.c0), x1])
        zmp = np.vstack([prob.c0, p + prob.c0])
        info.update(basis_size=prob.basis_size, samples=n)
        return EngineOutput(u=u_all, x1=x1_all, zmp=zmp, info=info)


def gauss_newton(prob: OfflineProblem, options: OfflineOptions, progress: ProgressCallback | None = None) -> tuple[np.ndarray, dict]:
    """Minimise |e(z)|^2; returns (z, report). ConvergenceError at the iteration bound.

    Every Gauss-Newton step solves (J^T J + mu D) dz = -J^T e by conjugate gradients with
    products J v and J^T y (exact, see OfflineProblem.jvp/vjp), preconditioned by the
    Cholesky factor of the cart-table part's J^T J + mu D (constant over the iterations and
    the same for both axes: the second block is a small part of J, so a few CG iterations
    suffice).
    """
    npar = prob.n_params
    H0 = prob.linear_normal_matrix()  # (m, m), the same for both axes
    D = np.tile(np.diag(H0), 2)

    def preconditioner(mu: float):
        f = cho_factor(H0 + (mu + 1e-12) * np.diag(np.diag(H0)))
        return lambda r: cho_solve(f, r.reshape(2, -1).T).T.ravel()

    z = np.zeros(npar)  # the particular solution of the end constraints
    e, p = prob.residuals(z)
    mu = 0.0
    factor = preconditioner(mu)
    converged = False
    change = math.inf
    it = cg_total = 0
    for it in range(1, options.max_iterations + 1):
        local = prob._local(z)
        g = prob.vjp(z, e, local)
        while True:
            step, n_cg = _pcg(lambda v: prob.vjp(z, prob.jvp(z, v, local), local) + mu * D * v, -g, factor)
            cg_total += n_cg
            z_new = z + step
            e_new, p_new = prob.residuals(z_new)
            if e_new @ e_new <= e @ e or mu > 1e6:
                break
            mu = max(1e-6, 10.0 * mu)  # a step that does not lower J: damp
            factor = preconditioner(mu)
        change = float(np.sqrt(np.mean(np.sum((p_new - p) ** 2, axis=1))))
        z, e, p = z_new, e_new, p_new
        if mu > 0:
            mu = 0.1 * mu if mu > 1e-6 else 0.0
            factor = preconditioner(mu)
        if progress is not None:
            progress(min(0.99, it / options.max_iterations), f"iteration {it}: cost {float(e @ e):.3e}, ZMP change {change * 1e3:.3f} mm")
        if change < options.tolerance:
            converged = True
            break
    err = p - prob.ref
    report = {
        "iterations": it,
        "cg_iterations": cg_total,
        "converged": converged,
        "cost": float(e @ e),
        "zmp_change_rms": change,
        "zmp_error_rms_model": float(np.sqrt(np.mean(np.sum(err**2, axis=1)))),
        "tolerance": options.tolerance,
    }
    if not converged:
        raise ConvergenceError(
            f"the off-line optimisation did not converge in {it} iterations: the last step changed the ZMP by {change * 1e3:.3f} mm RMS"
            f" (tolerance {options.tolerance * 1e3:.3f} mm)",
            residual=change,
            iterations=it,
        )
    return z, report


def _pcg(apply, b: np.ndarray, precondition, rtol: float = 1e-6, max_iter: int = 200) -> tuple[np.ndarray, int]:
    """Preconditioned conjugate gradients for the SPD system apply(x) = b; returns (x, iterations)."""
    x = np.zeros_like(b)
    r = b.copy()
    zv = precondition(r)
    d = zv.copy()
    rz = r @ zv
    bnorm = np.linalg.norm(b)
    if bnorm == 0:
        return x, 0
    for i in range(1, max_iter + 1):
        Ad = apply(d)
        alpha = rz / (d @ Ad)
        x += alpha * d
        r -= alpha * Ad
        if np.linalg.norm(r) <= rtol * bnorm:
            return x, i
        zv = precondition(r)
        rz_new = r @ zv
        d = zv + (rz_new / rz) * d
        rz = rz_new
    return x, max_iter
