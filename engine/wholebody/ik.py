"""Whole-body inverse kinematics along a walking pattern: CoM + soles -> q(t).

For every sample the posture satisfies, exactly (to ``tolerance``, 1e-10 by default):

* each sole frame at its 6-D pose: position (x, y, z) and rotation Rz(yaw) (roll = pitch = 0),
* the CoM at its 3-D target c,
* the base (pelvis) upright with yaw = the mean of the two feet yaws; the torso and the arms
  are frozen at the robot's rest posture (chest upright relative to the base),

with the legs and the free flyer as the only unknowns: 12 leg joints + 6 base DOF = 18
unknowns against 2 x 6 (soles) + 3 (CoM) + 3 (base orientation) = 18 equations. The square
system e(q) = 0 is solved by Newton's method on the Lie group of configurations,

    J(q_k) dq = -e(q_k),    q_{k+1} = q_k (+) dq        (pin.integrate)

with the exact Jacobian of the errors (including Jlog of the SE(3)/SO(3) errors), so that it
converges quadratically. Each sample starts from the previous solutions extrapolated to
fourth order (O(T^5) off where the motion is smooth, ``EXTRAPOLATION``), so that one Newton step
usually reaches the bound (about 1.0 step and 2 evaluations of e per sample on a 5 ms walk, with yaw
compensation too). The multi-body ZMP takes second
differences of q, which is why the residual must be so small (an error e in q shows up as
~ 4 e / T^2 in an acceleration).

Yaw compensation (option ``yaw_compensation``; resolved momentum control, Kajita et al. 2003,
for the vertical axis only): the upper body's yaw joint (the joint between the base and the
torso frame whose axis is vertical, with the arms and head carried) becomes a 19th unknown, and
a 19th equation sets the whole body's angular momentum about the vertical through the CoM,

    A_z(q_i) v_i = I_zz(q_i) w_b,i - I_up theta_i-1 / YAW_RETURN_TIME                  [N m s]

(A_z the vertical row of the centroidal momentum matrix, v_i = (q_i (-) q_i-1) / T the backward
difference, I_zz the whole body's locked inertia about the vertical through the CoM, w_b the
planned base yaw rate, I_up the upper body's inertia about its yaw axis, theta its yaw off the rest
posture): the body turns as one rigid body with the base, the upper body taking up the legs'
own momentum about the vertical (the swing leg's), and coming back to rest with the time constant
YAW_RETURN_TIME so that it cannot wind up over a long walk. The equation is scaled by T / I_up
(a yaw angle [rad]) and held to the same tolerance; its Jacobian A_z dDifference / I_up leaves out
the derivative of A_z and I_zz in q (of relative size w T), so the last Newton steps converge
linearly at that rate instead of quadratically. The CoM and the soles are held exactly as without it.
Sample 0 keeps the rest posture's upper body.

Joint limits: a sample whose Newton solution leaves a leg joint's limits (or that Newton does
not solve) is solved again with the limits as bounds (:meth:`LegIK._solve_limited`, one QP per
Gauss-Newton step through qpsolvers / daqp): the soles and the CoM stay hard (to ``tolerance``),
the base orientation (and the yaw equation) becomes the soft task that yields, so that the
pelvis tilts a little rather than a joint going through its stop. Where no limit is active the
posture is the square system's, to the same 1e-10 bound; an IKError is raised only when no
motion within the limits puts the CoM and the soles on their targets. ``IKResult.limited`` marks
the samples where a limit was active.

Build and solve are separate: :class:`LegIK` is built once per robot (a pinocchio model
reduced to the legs, with the locked joints at the rest posture; it keeps the full model's
masses, so the CoM is the whole robot's), then :meth:`LegIK.solve` runs along a pattern.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING, Mapping

import numpy as np
import pinocchio as pin
from scipy.linalg.lapack import dgesv as gesv

from engine.errors import IKError, RobotError
from engine.geometry import mean_yaw, rot_z, wrap_angle

if TYPE_CHECKING:
    from engine.robots.robot import Robot

SIDES = ("left", "right")
YAW_RETURN_TIME = 1.0  # [s] time constant of the compensating upper body's return to its rest yaw
PROGRESS_EVERY = 100  # samples between progress reports (a cancelled caller stops there)
LM_DAMPING = 1e-8  # damping of the limited solve's steps: makes its QP strictly convex, vanishes with the step
YAW_YIELD = 0.1  # weight of the base's yaw error against its tilt in the limited solve's soft task
HARD_WEIGHT = 1e6  # weight of the soles and CoM when the limited solve's step cannot impose them
LIMITED_MAX_STEP = 0.2  # [rad or m] cap on one limited step: the bounds are linearised too
# the next sample's guess q_i (+) sum_k c_k d_k from the last differences d_k = q_i-k (-) q_i-k-1 (newest
# first): polynomial extrapolation of degree 1 to 4 as 2 to 5 solutions are known (the binomial
# coefficients of the backward differences: the next one of degree + 1 is zero). Quartic rather than
# quadratic: with yaw compensation the Newton step converges linearly (its Jacobian leaves out a term of
# relative size w T), so that from a guess O(T^3) off 75 % of the samples of a 10-step TALOS walk needed a
# second step, from one O(T^5) off 3 % (1.76 -> 0.99 steps per sample, 0.69 -> 0.43 s of CPU for 2601 samples)
EXTRAPOLATION = ((1.0,), (2.0, -1.0), (3.0, -3.0, 1.0), (4.0, -6.0, 4.0, -1.0))
LIMITED_STEP_TOL = 1e-9  # [rad or m] the limited solve stops once its step is this small (the soft task settled)


@dataclass(frozen=True, eq=False)
class IKResult:
    """Joint trajectory from :func:`solve_ik`.

    Attributes:
        q: configurations, shape (N, nq), pinocchio order: free flyer x, y, z, qx, qy, qz, qw,
            then the joints in ``robot.joint_names`` order [m, -, rad].
        residual_max: max over samples of the task residual norm |e| (positions [m],
            orientations [rad], stacked) [m].
        iterations_mean: Newton steps per sample, averaged over the samples.
        residual: per-sample task residual norm, shape (N,) [m].
        iterations: per-sample Newton steps, shape (N,).
        limited: per sample, whether a joint limit was active there, so that the base
            orientation (the soft task) yielded to keep the CoM and the soles exact, shape (N,).
    """

    q: np.ndarray  # (N, nq)
    residual_max: float  # [m]
    iterations_mean: float
    residual: np.ndarray  # (N,) [m]
    iterations: np.ndarray  # (N,)
    limited: np.ndarray | None = None  # (N,) bool: a joint limit was active (the base orientation yielded)


class LegIK:
    """The 18 x 18 Newton solver of one robot (legs + free flyer), built once.

    Attributes:
        model: the full pinocchio model (free-flyer root).
        reduced: the model reduced to root + the two legs, other joints locked at ``q_rest``.
        q_rest: full configuration whose non-leg joints are the rest posture, shape (nq,).
        leg_joints: {"left": names, "right": names}, hip to ankle.
        q_index: indices in the full q of the reduced q's coordinates, shape (reduced.nq,).
    """

    def __init__(
        self,
        model: pin.Model,
        sole_frames: Mapping[str, str],
        q_rest: np.ndarray,
        *,
        torso_frame: str | None = None,
        yaw_compensation: bool = False,
    ) -> None:
        self.model = model
        self.q_rest = np.array(q_rest, dtype=float)
        if self.q_rest.shape != (model.nq,):
            raise RobotError(f"rest posture has {self.q_rest.shape} coordinates, the model {model.nq}")
        legs: dict[str, tuple[str, ...]] = {}
        leg_ids: list[int] = []
        for side in SIDES:
            name = sole_frames[side]
            if not model.existFrame(name):
                raise RobotError(f"sole frame {name!r} is not in the model", field=f"sole_frames.{side}")
            parent = model.frames[model.getFrameId(name)].parentJoint
            # the leg is the chain of joints that carries the sole, minus universe and the root
            chain = [j for j in model.supports[parent] if j > 1]
            legs[side] = tuple(model.names[j] for j in chain)
            leg_ids.extend(chain)
        if len(set(leg_ids)) != len(leg_ids) or any(model.nqs[j] != 1 for j in leg_ids):
            raise RobotError("the legs must be two disjoint chains of 1-DOF joints below the root")
        if len(leg_ids) != 12:
            # 12 leg joints make the system square; other counts would need a least-squares
            # or redundancy scheme that this solver does not implement
            raise RobotError(f"the legs must have 6 joints each (2 x 6 = 12), found {len(leg_ids)}: {legs}")
        self.leg_joints = legs
        self.yaw_joint = _upper_yaw_joint(model, self.q_rest, torso_frame) if yaw_compensation else None
        free = leg_ids + ([model.getJointId(self.yaw_joint)] if self.yaw_joint else [])
        lock = [j for j in range(2, model.njoints) if j not in free]
        self.reduced = pin.buildReducedModel(model, lock, self.q_rest)
        # reduced joints keep the full model's order; map reduced coordinates into the full q
        idx = list(range(7))
        for j in range(2, self.reduced.njoints):
            idx.append(model.idx_qs[model.getJointId(self.reduced.names[j])])
        self.q_index = np.array(idx)
        self.sole_ids = {side: self.reduced.getFrameId(sole_frames[side]) for side in SIDES}
        self.lower = self.reduced.lowerPositionLimit[7:].copy()
        self.upper = self.reduced.upperPositionLimit[7:].copy()
        self.leg_names = tuple(self.reduced.names[2:])
        if self.yaw_joint is not None:
            red = self.reduced
            jy = red.getJointId(self.yaw_joint)
            self.yaw_v = int(red.idx_vs[jy])
            self.yaw_q = int(red.idx_qs[jy])
            q0 = self.to_reduced(self.q_rest)
            # the upper body's inertia about its yaw axis: the momentum per unit yaw rate
            self.upper_inertia = float(pin.computeCentroidalMap(red, red.createData(), q0)[5, self.yaw_v])

    def to_reduced(self, q_full: np.ndarray) -> np.ndarray:
        """Reduced configuration(s) from full one(s), shape (..., reduced.nq)."""
        return np.asarray(q_full)[..., self.q_index]

    def to_full(self, q_red: np.ndarray) -> np.ndarray:
        """Full configurations from reduced ones, non-leg joints at the rest posture, (N, nq)."""
        q_red = np.atleast_2d(q_red)
        out = np.tile(self.q_rest, (q_red.shape[0], 1))
        out[:, self.q_index] = q_red
        return out

    def solve(
        self,
        com: np.ndarray,
        feet: Mapping[str, np.ndarray],
        *,
        q_start: np.ndarray | None = None,
        footstep_index: np.ndarray | None = None,
        tolerance: float = 1e-10,
        max_iterations: int = 50,
        max_step: float = 0.5,
        sampling_period: float | None = None,
        progress=None,
    ) -> IKResult:
        """Newton's method sample after sample; see :func:`solve_ik` for the arguments.

        Args:
            max_step: cap on the norm of one Newton step [rad or m]; it only acts far from the
                solution (a cold start), where a full step could fold a knee backwards.
            sampling_period: T [s] between the samples; needed (only) with yaw compensation.
        """
        com = np.asarray(com, dtype=float)
        if com.ndim != 2 or com.shape[1] != 3:
            raise ValueError(f"com must have shape (N, 3), got {com.shape}")
        n = com.shape[0]
        targets = {}
        for side in SIDES:
            f = np.asarray(feet[side], dtype=float)
            if f.shape != (n, 4):
                raise ValueError(f"feet[{side!r}] must have shape ({n}, 4), got {f.shape}")
            targets[side] = f
        if not (np.all(np.isfinite(com)) and all(np.all(np.isfinite(f)) for f in targets.values())):
            raise ValueError("com and feet must be finite")
        if footstep_index is not None:
            footstep_index = np.asarray(footstep_index)
            if footstep_index.shape != (n,):
                raise ValueError(f"footstep_index must have shape ({n},), got {footstep_index.shape}")
        if n == 0:
            return IKResult(np.zeros((0, self.model.nq)), 0.0, 0.0, np.zeros(0), np.zeros(0, dtype=int))

        yaw_comp = self.yaw_joint is not None
        if yaw_comp and not (sampling_period is not None and math.isfinite(sampling_period) and sampling_period > 0.0):
            raise ValueError(f"yaw compensation needs the sampling period, got {sampling_period!r}")
        red = self.reduced
        data = red.createData()  # per call: a Data is not safe to share between threads
        lid, rid = self.sole_ids["left"], self.sole_ids["right"]
        rot_l = rot_z(targets["left"][:, 3])
        rot_r = rot_z(targets["right"][:, 3])
        rot_b = rot_z(mean_yaw(targets["left"][:, 3], targets["right"][:, 3]))
        pos_l = targets["left"][:, :3]
        pos_r = targets["right"][:, :3]

        if q_start is None:
            q = self._default_start(pos_l[0], pos_r[0], rot_b[0])
        else:
            q_start = np.asarray(q_start, dtype=float)
            if q_start.shape != (self.model.nq,):
                raise ValueError(f"q_start must have shape ({self.model.nq},), got {q_start.shape}")
            q = self.to_reduced(q_start).copy()

        # bind once: attribute look-ups dominate at a few microseconds per pinocchio call
        ufp, fjac = pin.updateFramePlacement, pin.getFrameJacobian  # the two soles only: over a hundred frames
        log6, jlog6, jlog3 = pin.log6, pin.Jlog6, pin.Jlog3
        integrate, difference = pin.integrate, pin.difference
        local = pin.ReferenceFrame.LOCAL
        SE3 = pin.SE3
        oMi, com0 = data.oMi, data.com
        nv = red.nv
        n_eq = 19 if yaw_comp else 18
        jac = np.zeros((n_eq, nv), order="F")  # LAPACK's order: factorised in place, no copy per step
        err = np.zeros(n_eq)
        if yaw_comp:
            ccrba, ddiff, arg1 = pin.ccrba, pin.dDifference, pin.ArgumentPosition.ARG1
            yaw_b = mean_yaw(targets["left"][:, 3], targets["right"][:, 3])
            rate_b = np.r_[0.0, wrap_angle(np.diff(yaw_b))] / sampling_period
            i_up, yv, yq = self.upper_inertia, self.yaw_v, self.yaw_q
            theta_rest = self.to_reduced(self.q_rest)[yq]
            zero_v = np.zeros(nv)
            mass = float(pin.computeTotalMass(red))  # A_g's linear rows are m J_com
        else:
            fk, com_of, position = pin.forwardKinematics, pin.centerOfMass, pin.KinematicLevel.POSITION
            jjac, jcom = pin.computeJointJacobians, pin.jacobianCenterOfMass
        tol2 = tolerance * tolerance
        out = np.empty((n, red.nq))
        residual = np.empty(n)
        iterations = np.empty(n, dtype=int)
        q_prev: np.ndarray | None = None
        # the last solutions' differences, newest first (``known`` of them so far), and each degree's coefficients
        hist = np.zeros((len(EXTRAPOLATION), nv))
        known = 0
        coef = np.array([c + (0.0,) * (len(EXTRAPOLATION) - len(c)) for c in EXTRAPOLATION])
        e_l, e_r, e_c, e_b = err[0:6], err[6:12], err[12:15], err[15:18]  # views: no slice made per evaluation
        zero3 = np.zeros(3)
        lower, upper = self.lower, self.upper
        limited = np.zeros(n, dtype=bool)

        for i in range(n):
            if progress is not None and i % PROGRESS_EVERY == 0:
                progress(i / n, "whole-body IK")  # raises CancelledError once the caller gave up
            t_l = SE3(rot_l[i], pos_l[i])
            t_r = SE3(rot_r[i], pos_r[i])
            rb_t = rot_b[i].T
            t_b = SE3(rot_b[i], zero3)  # the base's target orientation (its position is free)
            c_t = com[i]
            if q_prev is not None:
                # extrapolate the last solutions (a quartic once five are known): the guess is then
                # O(T^5) off, not O(T), and one Newton step is enough on almost every sample
                hist[1:] = hist[:-1]
                hist[0] = difference(red, q_prev, q)
                known = min(known + 1, len(EXTRAPOLATION))
                q = integrate(red, q, coef[known - 1] @ hist)
            k = 0
            while True:
                # e(q): with yaw compensation one ccrba gives the placements, the CoM, the joint Jacobians
                # (data.J) and A_g; without it, the placements and the CoM alone (the Jacobians when a step needs them)
                if yaw_comp:
                    ag = ccrba(red, data, q, zero_v)
                else:
                    fk(red, data, q)
                    com_of(red, data, position, False)
                m_l = t_l.actInv(ufp(red, data, lid))
                m_r = t_r.actInv(ufp(red, data, rid))
                m_b = t_b.actInv(oMi[1])
                e_l[:] = log6(m_l).vector
                e_r[:] = log6(m_r).vector
                np.subtract(com0[0], c_t, out=e_c)
                e_b[:] = log6(m_b).angular  # log3 of its rotation (log6 computes it first), without a 3 x 3 product
                if yaw_comp:
                    if i == 0:
                        err[18] = q[yq] - theta_rest
                    else:
                        target = (
                            data.Ig.inertia[2, 2] * rate_b[i] - i_up * (out[i - 1][yq] - theta_rest) / YAW_RETURN_TIME
                        )
                        err[18] = (ag[5] @ difference(red, out[i - 1], q) - target * sampling_period) / i_up
                e2 = err.dot(err)
                if e2 < tol2 or k >= max_iterations or not math.isfinite(e2):
                    break
                if yaw_comp:
                    jc = ag[:3] / mass
                else:
                    jjac(red, data, q)
                    jc = jcom(red, data, True)
                jac[0:6] = jlog6(m_l) @ fjac(red, data, lid, local)
                jac[6:12] = jlog6(m_r) @ fjac(red, data, rid, local)
                jac[12:15] = jc
                # the root's velocity is (linear, angular) in the base frame: the base rotation
                # depends on v[3:6] only
                jac[15:18, :] = 0.0
                jac[15:18, 3:6] = jlog3(m_b.rotation)
                if yaw_comp:
                    if i == 0:
                        jac[18] = 0.0
                        jac[18, yv] = 1.0
                    else:
                        jac[18] = ag[5] @ ddiff(red, out[i - 1], q, arg1) / i_up
                # LAPACK directly (numpy.linalg.solve's checks cost more than the 19 x 19 solve), on jac's own
                # memory (column-major, every row rewritten before the next solve)
                dq, info = gesv(jac, err, overwrite_a=True)[2:]
                if info != 0:  # singular: a stretched knee or a degenerate target
                    e2 = math.inf
                    break
                dq = -dq
                step = math.sqrt(dq @ dq)
                if step > max_step:
                    dq *= max_step / step
                q = integrate(red, q, dq)
                k += 1
            res = math.sqrt(e2)
            joints = q[7:]
            if not (res < tolerance and ((joints >= lower) & (joints <= upper)).all()):
                # a joint limit in the way (or a target the square system misses): the limited solve,
                # in which the base orientation yields and the CoM and the soles stay exact
                prev = out[i - 1] if i > 0 else None
                q, res, k2 = self._solve_limited(
                    q,
                    (t_l, t_r, rb_t, c_t),
                    i,
                    prev,
                    (rate_b, theta_rest) if yaw_comp else None,
                    tolerance,
                    max_iterations,
                    footstep_index,
                    sampling_period,
                )
                k += k2
                limited[i] = True
            out[i] = q
            residual[i] = res
            iterations[i] = k
            q_prev = out[i - 1] if i > 0 else None
        self._check_limits(out, residual, footstep_index)
        return IKResult(
            q=self.to_full(out),
            residual_max=float(residual.max()),
            iterations_mean=float(iterations.mean()),
            residual=residual,
            iterations=iterations,
            limited=limited,
        )

    def _solve_limited(
        self,
        q: np.ndarray,
        targets: tuple,
        i: int,
        q_before: np.ndarray | None,
        yaw_targets: tuple | None,
        tolerance: float,
        max_iterations: int,
        footstep_index: np.ndarray | None,
        sampling_period: float | None,
    ) -> tuple[np.ndarray, float, int]:
        """One sample's posture within the joint limits: a QP per Gauss-Newton step.

        The soles (12 equations) and the CoM (3) are hard, the base orientation (3; and the yaw
        equation with yaw compensation) soft, the joints bounded:

            min |W (J_s dq + e_s)|^2 + LM_DAMPING |dq|^2   s.t.   J_h dq = -e_h,   lower <= q_j + dq_j <= upper

        (W weighs the base's yaw by YAW_YIELD against its tilt, so that the pelvis turns before it tilts)

        (daqp through qpsolvers: a dual active-set method, exact on the equality). The damping
        vanishes with dq, so it does not move the solution. Starts from the joints clamped into
        their limits.

        Returns:
            (reduced q, hard-task residual [m], Gauss-Newton steps).

        Raises:
            IKError: no motion within the joint limits puts the CoM and the soles on their targets.
        """
        import qpsolvers  # only here: most walks never reach a limit

        t_l, t_r, rb_t, c_t = targets
        red = self.reduced
        data = red.createData()
        lid, rid = self.sole_ids["left"], self.sole_ids["right"]
        nv = red.nv
        yaw_comp = self.yaw_joint is not None
        n_soft = 4 if yaw_comp else 3
        q = q.copy()
        q[7:] = np.clip(q[7:], self.lower, self.upper)
        local = pin.ReferenceFrame.LOCAL
        jac = np.zeros((15 + n_soft, nv))
        err = np.zeros(15 + n_soft)
        lb = np.full(nv, -np.inf)
        ub = np.full(nv, np.inf)
        damping = LM_DAMPING * np.eye(nv)
        # the base turns about the vertical before it tilts: an upright pelvis is what the
        # multi-body model of the paper's walks keeps (rows: roll, pitch, yaw of the target frame)
        soft_weight = np.array([1.0, 1.0, YAW_YIELD] + ([1.0] if yaw_comp else []))
        res, step = math.inf, math.inf
        for k in range(max_iterations + 1):
            pin.computeJointJacobians(red, data, q)
            pin.updateFramePlacements(red, data)
            jc = pin.jacobianCenterOfMass(red, data, True)
            m_l = t_l.actInv(data.oMf[lid])
            m_r = t_r.actInv(data.oMf[rid])
            r_b = rb_t @ data.oMi[1].rotation
            err[0:6] = pin.log6(m_l).vector
            err[6:12] = pin.log6(m_r).vector
            err[12:15] = data.com[0] - c_t
            err[15:18] = pin.log3(r_b)
            jac[0:6] = pin.Jlog6(m_l) @ pin.getFrameJacobian(red, data, lid, local)
            jac[6:12] = pin.Jlog6(m_r) @ pin.getFrameJacobian(red, data, rid, local)
            jac[12:15] = jc
            jac[15:18, :] = 0.0
            jac[15:18, 3:6] = pin.Jlog3(r_b)
            if yaw_comp:
                assert yaw_targets is not None  # given with yaw compensation (the caller's yaw_comp)
                rate_b, theta_rest = yaw_targets
                yv, yq, i_up = self.yaw_v, self.yaw_q, self.upper_inertia
                if q_before is None:
                    err[18] = q[yq] - theta_rest
                    jac[18] = 0.0
                    jac[18, yv] = 1.0
                else:
                    ag = pin.ccrba(red, data, q, np.zeros(nv))
                    target = data.Ig.inertia[2, 2] * rate_b[i] - i_up * (q_before[yq] - theta_rest) / YAW_RETURN_TIME
                    err[18] = (ag[5] @ pin.difference(red, q_before, q) - target * sampling_period) / i_up
                    jac[18] = ag[5] @ pin.dDifference(red, q_before, q, pin.ArgumentPosition.ARG1) / i_up
            res = float(np.linalg.norm(err[:15]))
            if res < tolerance and step < LIMITED_STEP_TOL:
                return q, res, k
            if k == max_iterations:
                break
            lb[6:] = self.lower - q[7:]
            ub[6:] = self.upper - q[7:]
            js, es = soft_weight[:, None] * jac[15:], soft_weight * err[15:]
            p_soft, c_soft = js.T @ js + damping, js.T @ es
            dq = qpsolvers.solve_qp(p_soft, c_soft, None, None, jac[:15], -err[:15], lb, ub, solver="daqp")
            if dq is None:
                # far from the targets the linearised tasks may have no step within the bounds:
                # the hard tasks weighted instead of imposed (always feasible) until they have one
                jh, eh = jac[:15], err[:15]
                dq = qpsolvers.solve_qp(
                    HARD_WEIGHT * (jh.T @ jh) + p_soft, HARD_WEIGHT * (jh.T @ eh) + c_soft, lb=lb, ub=ub, solver="daqp"
                )
                if dq is None:
                    break
            step = float(np.linalg.norm(dq))
            if step > LIMITED_MAX_STEP:
                dq *= LIMITED_MAX_STEP / step
            q = pin.integrate(red, q, dq)
            q[7:] = np.clip(q[7:], self.lower, self.upper)  # rounding only: the QP kept them inside
        if res < tolerance:
            return q, res, k  # the hard tasks are met; the soft one has not quite settled
        at = np.flatnonzero((q[7:] <= self.lower + 1e-9) | (q[7:] >= self.upper - 1e-9))
        names = ", ".join(f"{self.leg_names[j]} = {q[7 + j]:.4f} rad" for j in at) or "none"
        fs = None if footstep_index is None else int(footstep_index[i])
        where = f"sample {i}" + ("" if fs is None else f" (footstep {fs})")
        raise IKError(
            f"whole-body IK at {where}: no motion within the joint limits puts the CoM and the soles on their"
            f" targets (residual {res:.3g} m after {k} steps, bound {tolerance:g} m; joints at a limit: {names}):"
            " out of the legs' reach within their limits",
            sample=i,
            residual=res,
            footstep=fs,
        )

    def _default_start(self, p_left: np.ndarray, p_right: np.ndarray, rot_base: np.ndarray) -> np.ndarray:
        """The rest posture's legs, its base placed above the first feet midpoint, reduced q."""
        q = self.to_reduced(self.q_rest).copy()
        data = self.reduced.createData()
        pin.framesForwardKinematics(self.reduced, data, q)
        mid0 = 0.5 * (data.oMf[self.sole_ids["left"]].translation + data.oMf[self.sole_ids["right"]].translation)
        base0 = data.oMi[1]
        # planar move of the whole posture: rotate about the feet midpoint, then translate it onto the
        # targets' midpoint (the base's height above the feet is already in the rotated offset)
        mid = 0.5 * (p_left + p_right)
        pos = rot_base @ (base0.translation - mid0) + mid
        rot = rot_base @ base0.rotation
        q[:3] = pos
        q[3:7] = pin.Quaternion(rot).coeffs()
        return q

    def _check_limits(self, q_red: np.ndarray, residual: np.ndarray, footstep_index: np.ndarray | None) -> None:
        joints = q_red[:, 7:]
        bad = (joints < self.lower) | (joints > self.upper)
        if not bad.any():
            return
        i = int(np.argmax(bad.any(axis=1)))
        j = int(np.argmax(bad[i]))
        fs = None if footstep_index is None else int(footstep_index[i])
        where = f"sample {i}" + ("" if fs is None else f" (footstep {fs})")
        raise IKError(
            f"whole-body IK at {where} needs {self.leg_names[j]} = {joints[i, j]:.4f} rad, "
            f"outside its limits [{self.lower[j]:.4f}, {self.upper[j]:.4f}] rad",
            sample=i,
            residual=float(residual[i]),
            footstep=fs,
        )


_SOLVERS: "weakref.WeakKeyDictionary[Robot, dict]" = weakref.WeakKeyDictionary()


def build_ik(robot: "Robot", yaw_compensation: bool = False) -> LegIK:
    """The :class:`LegIK` of ``robot`` (with or without yaw compensation), built on first use and
    kept while the robot lives."""
    per_robot = _SOLVERS.setdefault(robot, {})
    solver = per_robot.get(bool(yaw_compensation))
    if solver is None:
        solver = LegIK(
            robot.model,
            robot.sole_frames,
            robot.q_rest,
            torso_frame=robot.torso_frame,
            yaw_compensation=bool(yaw_compensation),
        )
        per_robot[bool(yaw_compensation)] = solver
    return solver


def _upper_yaw_joint(model: pin.Model, q_rest: np.ndarray, torso_frame: str | None) -> str:
    """The joint between the base and the torso frame whose axis is vertical at the rest posture."""
    if torso_frame is None or not model.existFrame(torso_frame):
        raise RobotError(
            "yaw compensation needs the robot's torso frame (posture.torso_frame)", field="posture.torso_frame"
        )
    data = model.createData()
    pin.forwardKinematics(model, data, q_rest)
    for j in model.supports[model.frames[model.getFrameId(torso_frame)].parentJoint]:
        if j <= 1 or model.nvs[j] != 1:
            continue
        axis = data.oMi[j].rotation @ _joint_axis(model, j)
        if abs(axis[2]) > 0.99:
            return model.names[j]
    raise RobotError(
        f"no joint with a vertical axis between the base and the torso frame {torso_frame!r}: yaw compensation needs one",
        field="posture.torso_frame",
    )


def _joint_axis(model: pin.Model, j: int) -> np.ndarray:
    """Unit rotation axis of 1-DOF revolute joint j in its own frame."""
    data = model.createData()
    q = pin.neutral(model)
    v = np.zeros(model.nv)
    v[model.idx_vs[j]] = 1.0
    pin.forwardKinematics(model, data, q, v)
    w = data.v[j].angular
    return w / max(np.linalg.norm(w), 1e-12)


def solve_ik(
    robot: "Robot",
    com: np.ndarray,
    feet: Mapping[str, np.ndarray],
    *,
    q_start: np.ndarray | None = None,
    footstep_index: np.ndarray | None = None,
    tolerance: float = 1e-10,
    max_iterations: int = 50,
    yaw_compensation: bool = False,
    sampling_period: float | None = None,
    progress=None,
) -> IKResult:
    """Whole-body postures that put the CoM and the soles where a pattern says.

    Per sample i, solves e(q_i) = 0 (18 equations, 18 unknowns) with
    e = [log6(T_left^-1 oMf_left), log6(T_right^-1 oMf_right), c(q) - com_i, log3(Rz(yaw_b)^T R_base)],
    T_side = (Rz(yaw_side), (x, y, z)_side), yaw_b = yaw_r + wrap(yaw_l - yaw_r) / 2.

    Args:
        robot: a robot from :func:`engine.robots.registry.load_robot`.
        com: CoM targets, shape (N, 3) [m].
        feet: {"left": (N, 4), "right": (N, 4)}, columns x, y, z, yaw of each sole frame [m, rad].
        q_start: first guess for sample 0, shape (nq,); default: the rest posture placed over
            the first feet midpoint. Later samples are warm-started from the previous ones.
        footstep_index: footstep walked at each sample, shape (N,), reported in an IKError.
        tolerance: bound on the task residual norm of every sample [m].
        max_iterations: cap on Newton steps per sample.
        yaw_compensation: also move the upper body's yaw so that the whole body's angular
            momentum about the vertical is that of the base turning (module docstring).
        sampling_period: T [s]; needed with ``yaw_compensation``.
        progress: called with (fraction, "whole-body IK") every PROGRESS_EVERY samples; a
            cancelled caller's callback raises (engine.errors.CancelledError) and the IK stops.

    Returns:
        IKResult with q (N, nq), residual_max [m], iterations_mean.

    Raises:
        IKError: a sample where no posture within the joint limits puts the CoM and the soles on
            their targets to ``tolerance`` (out of reach); it names the sample, the footstep (from
            ``footstep_index``), the residual and the joints at a limit.
    """
    return build_ik(robot, yaw_compensation).solve(
        com,
        feet,
        q_start=q_start,
        footstep_index=footstep_index,
        tolerance=tolerance,
        max_iterations=max_iterations,
        sampling_period=sampling_period,
        progress=progress,
    )
