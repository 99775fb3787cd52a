"""Off-line walking pattern generation (paper III-A, eq. 11-15), in time and memory linear in the walk.

The jerk is a combination of l cubic B-splines per axis (eq. 12-13),

    u_k = (I2 (x) B_k)^T u_B,    B_k = (B_k1 .. B_kl),

and u_B (2 l numbers) minimises the cost of eq. 11/14 under the quadratic dynamics of eq. 9,

    J(u_B) = sum_k  r |u_k|^2 + qe |p_ref_k - p_k|^2,    p_k = C1 X1_k + C2 X2_k,

subject to H(u_B) = 0 (eq. 15): the dynamics X1_k = A1 X1_{k-1} + B1 u_k,
X2_k = A2 X2_{k-1} + B2 (u~_k (x) X1~_k) [+ E2 s_k] and the output, substituted. This is a
nonlinear least-squares problem whose residuals are quadratic in u_B: X1 is linear in u_B,
the second block's input u~ (x) X1~ is quadratic (affine-quadratic with the walk frame's
origin), and X2 is linear in that input. Its Jacobian is therefore exact and cheap to apply:
J v is the second block's response to d(u~ (x) X1~) = du~ (x) X1~ + u~ (x) dX1~, and J^T y the
same recursion's adjoint run backwards in time.

Structure (what keeps it linear in the number of samples N): the B-splines have local support,
but the cart-table integrates the jerk three times, so the CoM state a B-spline leaves behind
would persist to the end of the walk and every response matrix would be a dense (N, l).
The coefficients are therefore taken in the basis of engine.control.bspline: combinations of
four consecutive B-splines that bring the cart back to rest, u_B = (I2 (x) T) phi, the same
space of jerks (T is invertible), whose cart-table responses have local support (seven knot
intervals). Every matrix of the problem is sparse (about 7 N non-zeros), and the cart-table
part's normal matrix is banded: its Cholesky factor (LAPACK's banded pbtrf) costs O(l). No
receding horizon is needed, and none is used: it would change the optimum, while this keeps
the whole walk's exact one.

Constraints: the cart starts at rest at c0 (X1_0 = 0 relative to c0) and ends at rest over
the last reference point (position at p_ref_N, velocity, acceleration and jerk zero at the
last sample). They are linear in phi, touch only the few functions whose support reaches the
last sample, and are eliminated exactly with a null-space basis of that corner
(phi = phi0 + Z z, Z sparse), so the iterations are unconstrained.

Solver: Gauss-Newton from the particular solution phi0, with a Levenberg-Marquardt damping
raised when a step does not lower J. Each step solves (J^T J + mu D) dz = -J^T e by conjugate
gradients on the products J v, J^T y (O(N) each), preconditioned by the banded Cholesky factor
of the cart-table part (the second block is a small part of J: a few CG iterations suffice).
Stop criterion (the paper's "norm of the ZMP error below 1e-4", IV-B, made precise): the RMS
over samples and axes of the change of the model ZMP made by the last step,
sqrt(mean_k |p_k^new - p_k^old|^2), below ``tolerance`` (1e-4 m): the ZMP error norm has stopped
moving by more than 0.1 mm. (The error itself cannot reach 1e-4 m: l splines cannot follow every
corner of the reference.) The iteration bound is ``max_iterations`` (ConvergenceError).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.linalg import cho_solve_banded, cholesky_banded, qr

from engine.control import lti
from engine.control.bspline import local_basis
from engine.engines.base import Engine, EngineOutput, ProgressCallback, to_world
from engine.engines.options import BASIS_SIZE, EngineOptions, option
from engine.engines.quadratic_base import frame_of
from engine.engines.slow_mode import SLOW_KNOTS, SlowModePreconditioner, slow_modes
from engine.errors import ConvergenceError, ParameterError
from engine.models.quadratic import QuadraticSystem, kron_input
from engine.models.walk_frame import WalkFrame
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters

N_END = 4  # end constraints per axis: position, velocity, acceleration, jerk at the last sample


# knots per double support: on TALOS's 0.6 s / 0.1 s sideways walk 20/s (2 knots a double support) left the
# model ZMP 11 mm off the reference where the weight crosses to the other foot, 40/s (4) 3.9 mm (docs/results.md, envelope)
KNOTS_PER_DOUBLE_SUPPORT = 4.0


@dataclass(frozen=True)
class OfflineOptions(EngineOptions):
    """Weights, basis size and stopping rule of the off-line optimisation.

    Attributes:
        qe: weight of the ZMP error [1/m^2].
        r: weight of the jerk (the paper's Qu) [s^6/m^2].
        basis_per_second: B-splines per axis and second of the plan; l = max(8,
            round(basis_per_second * duration)). The paper's 40 for a ~12 s walk (3.33/s,
            knots 0.3 s apart) cannot follow this reference's 0.2 s double-support moves
            (29 mm RMS model error on the 10-step plan); 20/s (knots 0.05 s apart) follows
            them to about 0.6 mm. A floor: the knots are also at most a quarter of the plan's
            double support apart (``KNOTS_PER_DOUBLE_SUPPORT``), 40/s at TALOS's shortest 0.1 s.
        basis_size: l itself when given (overrides basis_per_second).
        tolerance: stop when the last step changed the model ZMP by less (RMS) [m].
        max_iterations: Gauss-Newton iteration bound.
    """

    qe: float = option(1.0, lo=1e-12, hi=1e12, unit="1/m^2")
    r: float = option(1e-8, lo=0.0, hi=1e6, unit="s^6/m^2")
    basis_per_second: float = option(20.0, lo=0.5, hi=100.0, unit="1/s")  # [1/s]
    basis_size: int | None = option(None, lo=8, hi=5000, integer=True, cost=BASIS_SIZE)
    tolerance: float = option(1e-4, lo=1e-9, hi=1.0, unit="m")  # [m]
    max_iterations: int = option(30, lo=1, hi=1000, integer=True)

    def size_for(self, duration: float, double_support: float | None = None) -> int:
        """l for a plan of ``duration`` [s] whose double support lasts ``double_support`` [s] (None: no floor)."""
        if self.basis_size is not None:
            return self.basis_size
        per_second = self.basis_per_second
        if double_support is not None and double_support > 0:
            per_second = max(per_second, KNOTS_PER_DOUBLE_SUPPORT / double_support)
        return max(8, int(round(per_second * duration)))


@dataclass(frozen=True)
class OfflineProblem:
    """The least-squares problem of one plan, built once (eq. 13-14 with the constraints eliminated).

    Samples 1 .. N-1 carry the unknown jerks (sample 0 is the rest). Per axis a the coefficients
    of the local basis (engine.control.bspline) are phi_a = t0_a + Z z_a, Z a sparse orthonormal
    basis of the end constraints' null space and t0 their least-norm solution, so that
    u_a = W phi_a = b0_a + bZ z_a and likewise (x, x', x'')_a with the basis's cart-table
    responses (P, V, A): the problem keeps only the reduced matrices, sparse.

    Attributes:
        model: the quadratic system.
        frame: the walk frame of samples 1 .. N-1 (None: world).
        ref: (N-1, 2) ZMP reference relative to c0 [m].
        c0: (2,) start point [m].
        reduced: (bZ, pZ, vZ, aZ), each sparse (N-1, l - 4): jerk, position, velocity,
            acceleration of the reduced parameters.
        offsets: (b0, p0, v0, a0), each (N-1, 2): the same of the particular solution t0.
        basis_size: l.
        qe, r: weights.
        second: X2_k = A2 X2_{k-1} + B2 dw_k in modal form (J v).
        adjoint: lambda_k = A2^T lambda_{k+1} + C2^T y_k, run on reversed samples (J^T y).
    """

    model: QuadraticSystem
    frame: WalkFrame | None
    ref: np.ndarray
    c0: np.ndarray
    reduced: tuple
    offsets: tuple
    basis_size: int
    qe: float
    r: float
    second: lti.Recursion
    adjoint: lti.Recursion

    @property
    def n_params(self) -> int:
        return 2 * self.reduced[0].shape[1]

    @classmethod
    def build(
        cls, timeline: Timeline, robot: RobotParameters, model: QuadraticSystem, options: OfflineOptions
    ) -> "OfflineProblem":
        n = timeline.n_samples
        if n < 16:
            raise ParameterError(f"the plan has {n} samples; the off-line engine needs at least 16", field="footsteps")
        size = options.size_for(timeline.t[-1], timeline.plan.timing.double_support)
        if size > (n - 1) // 2:
            raise ParameterError(
                f"{size} B-splines for {n - 1} samples: at most {(n - 1) // 2}", field="options.basis_size"
            )
        ct = model.cart_table
        basis = local_basis(n - 1, size, ct.A, ct.B[:, 0])
        mats = (basis.inputs, *basis.states)  # jerk, position, velocity, acceleration of every phi_j
        ref = timeline.zmp_reference
        c0 = ref[0].copy()
        rel = ref[1:] - c0
        # end at rest over the last reference point: x_N = p_ref_N, x'_N = x''_N = u_N = 0; only
        # the functions whose support reaches the last sample enter (the corner from `first` on)
        M = np.vstack([Mat[-1].toarray() for Mat in (mats[1], mats[2], mats[3], mats[0])])
        first = int(np.flatnonzero(np.any(M != 0.0, axis=0)).min())
        corner = size - first
        if corner < N_END:
            raise ParameterError(f"{size} B-splines cannot meet the end constraints", field="options.basis_size")
        Q, R = qr(M[:, first:].T)  # M_c^T = Q R: Q[:, 4:] spans the corner's null space
        R = R[:N_END, :N_END]
        Z = sparse.block_diag([sparse.identity(first, format="csc"), sparse.csc_matrix(Q[:, N_END:])], format="csc")
        t0 = []
        for a in range(2):
            t = np.zeros(size)
            t[first:] = Q[:, :N_END] @ np.linalg.solve(R.T, np.array([rel[-1, a], 0.0, 0.0, 0.0]))
            t0.append(t)
        reduced = tuple((Mat @ Z).tocsr() for Mat in mats)
        offsets = tuple(np.column_stack([Mat @ t0[a] for a in range(2)]) for Mat in mats)
        frame = frame_of(model, timeline, robot)
        frame = None if frame is None else frame[1:]
        second, adjoint = lti.Recursion(model.A2, model.B2), lti.Recursion(model.A2.T, model.C2.T)
        return cls(model, frame, rel, c0, reduced, offsets, size, options.qe, options.r, second, adjoint)

    # -- the pattern of a parameter vector ----------------------------------------------
    def states(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u (N-1, 2), X1 (N-1, 6) relative to c0)."""
        za = z.reshape(2, -1).T  # (m, 2): both axes in one sparse product
        (bZ, pZ, vZ, aZ), (b0, p0, v0, a0) = self.reduced, self.offsets
        u = b0 + bZ @ za
        x1 = np.empty((u.shape[0], 6))
        x1[:, 0::3], x1[:, 1::3], x1[:, 2::3] = p0 + pZ @ za, v0 + vZ @ za, a0 + aZ @ za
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

    def jvp(self, z: np.ndarray, v: np.ndarray, local: tuple | None = None) -> np.ndarray:
        """J(z) v: the change of the residuals along v, exact (the residuals are quadratic in z)."""
        bZ, pZ, vZ, aZ = self.reduced
        ul, xl = local if local is not None else self._local(z)
        sq, sr = math.sqrt(self.qe), math.sqrt(self.r)
        va = v.reshape(2, -1).T
        du = bZ @ va
        dx = np.empty((du.shape[0], 6))
        dx[:, 0::3], dx[:, 1::3], dx[:, 2::3] = pZ @ va, vZ @ va, aZ @ va
        dzmp = dx @ self.model.cart_table.C1.T
        if self.frame is not None:
            dul, dxl = self.frame.to_local_vector(du), self.frame.turn_state(dx)
        else:
            dul, dxl = du, dx
        dw = kron_input(dul, xl) + kron_input(ul, dxl)  # d(u~ (x) X1~)
        dcorr = self.second.output(dw, self.model.C2)  # C2 X2 of the second block's response
        if self.frame is not None:
            dcorr = self.frame.to_world_vector(dcorr)
        return np.concatenate([sq * (dzmp + dcorr).T.ravel(), sr * du.T.ravel()])

    def vjp(self, z: np.ndarray, y: np.ndarray, local: tuple | None = None) -> np.ndarray:
        """J(z)^T y, by the adjoint of the second block (its recursion run backwards in time)."""
        bZ, pZ, vZ, aZ = self.reduced
        ul, xl = local if local is not None else self._local(z)
        zc_g = self.model.com_height / self.model.cart_table.gravity
        sq, sr = math.sqrt(self.qe), math.sqrt(self.r)
        nk = bZ.shape[0]
        yz = y[: 2 * nk].reshape(2, nk).T * sq  # (N-1, 2) on the ZMP
        yu = y[2 * nk :].reshape(2, nk).T * sr  # (N-1, 2) on the jerk
        mdl = self.model
        yl = self.frame.to_local_vector(yz) if self.frame is not None else yz
        g = self.adjoint.output(yl[::-1], mdl.B2.T)[::-1].reshape(nk, 2, 6)  # B2^T lambda_k: d/dw of <y, correction>
        gu = np.einsum("kij,kj->ki", g, xl)  # through du~
        gx = np.einsum("kij,ki->kj", g, ul)  # through dX1~
        if self.frame is not None:
            gu, gx = self.frame.to_world_vector(gu), self.frame.turn_state(gx, inverse=True)
        out = bZ.T @ (yu + gu) + pZ.T @ (yz + gx[:, 0::3]) + vZ.T @ gx[:, 1::3] + aZ.T @ (gx[:, 2::3] - zc_g * yz)
        return out.T.ravel()

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """The whole J(z), column by column (for checks; the solver only takes products)."""
        local = self._local(z)
        return np.column_stack([self.jvp(z, e, local) for e in np.eye(self.n_params)])

    def linear_normal_matrix(self) -> sparse.csr_matrix:
        """J^T J of the cart-table part alone (second block left out), one axis (both are equal).

        Constant over the iterations, block-diagonal over the axes and banded (the responses
        have local support): the preconditioner.
        """
        bZ, pZ, _, aZ = self.reduced
        zc_g = self.model.com_height / self.model.cart_table.gravity
        Zz = pZ - zc_g * aZ
        return (self.qe * (Zz.T @ Zz) + self.r * (bZ.T @ bZ)).tocsr()

    def world_sensitivity(self, gu: np.ndarray, gx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sensitivities to (du~, dX1~) of the frame, (N-1, 2) and (N-1, 6), as sensitivities to (du, dX1) of the world."""
        if self.frame is None:
            return gu, gx
        return self.frame.to_world_vector(gu), self.frame.turn_state(gx, inverse=True)

    def slow_preconditioner(self) -> SlowModePreconditioner | None:
        """The preconditioner with A2's slow modes carried as unknowns (engine.engines.slow_mode), or None
        when A2 has none (every mode forgets within a few knot intervals: the banded cart-table part suffices)."""
        block = max(1, int(round(self.reduced[0].shape[0] / max(1, self.basis_size - 3))))  # samples per knot interval
        modes = slow_modes(self.model.A2, self.model.C2, SLOW_KNOTS * block)
        if modes.count == 0:
            return None
        zc_g = self.model.com_height / self.model.cart_table.gravity
        rot = None if self.frame is None else self.frame.rotations()
        return SlowModePreconditioner(self.reduced, zc_g, self.qe, self.r, modes, self.model.B2, rot, block)

    def linear_gradient(self) -> np.ndarray:
        """(m, 2): the gradient at z = 0 of the cart-table part's cost (second block left out), per axis.

        With the normal matrix H0, z = -H0^-1 g is the cart-table optimum under the end
        constraints: the Gauss-Newton start.
        """
        bZ, pZ, _, aZ = self.reduced
        b0, p0, _, a0 = self.offsets
        zc_g = self.model.com_height / self.model.cart_table.gravity
        return self.qe * ((pZ - zc_g * aZ).T @ (p0 - zc_g * a0 - self.ref)) + self.r * (bZ.T @ b0)


def lower_banded(H: sparse.spmatrix) -> np.ndarray:
    """The lower band of a symmetric sparse matrix in LAPACK's storage: ab[i, j] = H[j + i, j]."""
    L = sparse.tril(H).tocoo()
    ab = np.zeros((int((L.row - L.col).max()) + 1, H.shape[0]))
    ab[L.row - L.col, L.col] = L.data
    return ab


class OfflineEngine(Engine):
    """B-spline jerk optimised on the quadratic system (eq. 11-15)."""

    name = "offline"
    options_type = OfflineOptions
    needs_model = True

    def _solve(
        self,
        timeline: Timeline,
        robot: RobotParameters,
        options: OfflineOptions,
        model: QuadraticSystem,
        progress: ProgressCallback | None,
    ) -> EngineOutput:
        prob = OfflineProblem.build(timeline, robot, model, options)
        z, info = gauss_newton(prob, options, progress)
        u, _ = prob.states(z)
        # the pattern is eq. 9 simulated under the optimal jerk (the local responses agree
        # with it to rounding, which their truncation lets grow with the square of the time)
        u_all = np.vstack([np.zeros(2), u])
        x1_all = np.vstack(
            [to_world(np.zeros((1, 6)), prob.c0), to_world(model.cart_table.simulate(u, np.zeros(6)), prob.c0)]
        )
        n = timeline.n_samples
        _, corr = model.correction(u, x1_all[1:], prob.frame)
        zmp = np.vstack([prob.c0, x1_all[1:] @ model.cart_table.C1.T + corr])
        info.update(basis_size=prob.basis_size, samples=n)
        return EngineOutput(u=u_all, x1=x1_all, zmp=zmp, info=info)


def gauss_newton(
    prob: OfflineProblem, options: OfflineOptions, progress: ProgressCallback | None = None
) -> tuple[np.ndarray, dict]:
    """Minimise |e(z)|^2; returns (z, report). ConvergenceError at the iteration bound.

    The start is the cart-table optimum under the end constraints (the linear part solved
    exactly). Every Gauss-Newton step solves (J^T J + mu D) dz = -J^T e by conjugate gradients
    with products J v and J^T y (exact, see OfflineProblem.jvp/vjp), preconditioned by the
    banded Cholesky factor of the cart-table part's J^T J + mu D (constant over the iterations
    and the same for both axes: the second block is a small part of J, so a few CG iterations
    suffice, as many on a long walk as on a short one). D is that part's diagonal.
    ``progress(fraction, message)`` is called at every iteration (a caller cancels by raising there).
    """
    H0 = lower_banded(prob.linear_normal_matrix())  # (bandwidth + 1, m), the same for both axes
    D = np.tile(H0[0], 2)

    def preconditioner(mu: float):
        ab = H0.copy()
        ab[0] += (mu + 1e-12) * H0[0]
        f = cholesky_banded(ab, lower=True)
        return lambda r: cho_solve_banded((f, True), r.reshape(2, -1).T).T.ravel()

    slow = prob.slow_preconditioner()  # None: no mode of A2 couples the whole walk

    mu = 0.0
    factor = preconditioner(mu)
    # from the cart-table optimum: the second block only corrects it, and its Jacobian is
    # taken where the pattern already follows the reference
    z = -factor(prob.linear_gradient().T.ravel())
    e, p = prob.residuals(z)
    converged = False
    change = math.inf
    it = cg_total = 0
    for it in range(1, options.max_iterations + 1):
        local = prob._local(z)
        g = prob.vjp(z, e, local)
        # the preconditioner at this point: the slow modes' chain depends on (u~, X1~)
        make = preconditioner if slow is None else slow.at(*local, prob.world_sensitivity)
        factor = make(mu)
        while True:
            step, n_cg = _pcg(lambda v: prob.vjp(z, prob.jvp(z, v, local), local) + mu * D * v, -g, factor)
            cg_total += n_cg
            z_new = z + step
            e_new, p_new = prob.residuals(z_new)
            if e_new @ e_new <= e @ e or mu > 1e6:
                break
            mu = max(1e-6, 10.0 * mu)  # a step that does not lower J: damp
            factor = make(mu)
        change = float(np.sqrt(np.mean(np.sum((p_new - p) ** 2, axis=1))))
        z, e, p = z_new, e_new, p_new
        if mu > 0:
            mu = 0.1 * mu if mu > 1e-6 else 0.0
        if progress is not None:
            progress(
                min(0.99, it / options.max_iterations),
                f"iteration {it}: cost {float(e @ e):.3e}, ZMP change {change * 1e3:.3f} mm",
            )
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


def _pcg(apply, b: np.ndarray, precondition, rtol: float = 1e-4, max_iter: int = 200) -> tuple[np.ndarray, int]:
    """Preconditioned conjugate gradients for the SPD system apply(x) = b; returns (x, iterations).

    The default 1e-4 relative residual is an inexact Gauss-Newton step: the outer iterations
    correct what it leaves (on the 10-step walk the optimum moves by 3e-11 m against 1e-6).
    """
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
