"""The baseline: preview control of the cart-table model, in two forms.

- ``form: "eq21"`` (the default): the paper's cost eq. 21 on the cart-table (eq. 7),
  solved by eq. 22-24: sum u_k^T R u_k + (p_ref_k - p_k)^T Qe (p_ref_k - p_k), u the jerk.
  It is the linear part the paper's on-line II controls and the controller the
  identification's walks are made with (engine.identification.dataset).
- ``form: "kajita2003"``: ref [3]'s preview *servo* (Kajita et al. 2003, after Katayama):
  the incremental system of the jerk increment du_k = u_k - u_{k-1},

      [q_k; dX_k] = [[I2, C1 A1], [0, A1]] [q_{k-1}; dX_{k-1}] + [C1 B1; B1] du_k,
      q_k = p_k,   dX_k = X1_k - X1_{k-1},

  with J = sum Qe (p_ref_k - p_k)^2 + R du_k^2 (ref [3]'s weights: Qe = 1, R = 1e-6, no
  weight on dX, N_L = 1.6 s at Ts = 5 ms: the defaults of :class:`CartTableOptions`).
  Summed over time its control law is ref [3]'s u_k = -G_I sum_{j<=k} e_j - G_x X1_k -
  sum_j G_p(j) p_ref_{k+j}: integral action on the ZMP error, the weight on the jerk's
  change rather than on the jerk.

Which one tracks better is measured by bench/bench_paper.py (docs/results.md, "Against the
paper").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.control.preview import PreviewController, PreviewGains, preview_gains, track
from engine.engines.base import EngineOutput, OnlineEngine, ProgressCallback, Stepper, to_world
from engine.engines.options import PREVIEW_SECONDS, EngineOptions, option
from engine.models.cart_table import CartTable
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters


@dataclass(frozen=True)
class PreviewOptions(EngineOptions):
    """Weights and horizon of the preview controller.

    Attributes:
        qe: Qe, weight of the ZMP error [1/m^2].
        r: R (the paper's Qu), weight of the jerk [s^6/m^2].
        preview_horizon: N_L Ts, how far the reference is previewed [s].
    """

    qe: float = option(1.0, lo=1e-12, hi=1e12, unit="1/m^2")
    r: float = option(1e-6, lo=1e-15, hi=1e6, unit="s^6/m^2")
    preview_horizon: float = option(1.6, lo=0.05, hi=5.0, unit="s", cost=PREVIEW_SECONDS)  # [s]

    def horizon_samples(self, ts: float) -> int:
        return max(1, int(round(self.preview_horizon / ts)))


FORMS = ("eq21", "kajita2003")


@dataclass(frozen=True)
class CartTableOptions(PreviewOptions):
    """The cart-table engine's options: the preview's, and its form.

    Attributes:
        form: ``"eq21"`` (eq. 21-24 on the jerk) or ``"kajita2003"`` (ref [3]'s incremental
            servo, R then weighs the jerk's increment); see the module docstring.
    """

    form: str = option("eq21", choices=FORMS)


def servo_gains(robot: RobotParameters, ts: float, options: PreviewOptions) -> PreviewGains:
    """Preview gains of ref [3]'s incremental system (module docstring), input du, state (q, dX1)."""
    ct = CartTable(robot.com_height, ts)
    A1, B1, C1 = ct.A1, ct.B1, ct.C1
    A = np.block([[np.eye(2), C1 @ A1], [np.zeros((6, 2)), A1]])
    B = np.vstack([C1 @ B1, B1])
    C = np.hstack([np.eye(2), np.zeros((2, 6))])
    what = f"ref [3]'s preview servo of the cart-table (zc = {robot.com_height:g} m, Ts = {ts:g} s)"
    return preview_gains(A, B, C, options.qe, options.r, options.horizon_samples(ts), what)


def servo_from_rest(stepper: "CartTableStepper", reference: np.ndarray):
    """Ref [3]'s servo from the cart at rest at reference[0] (sample 0), run sample by sample.

    Returns (u, X1, p) of samples 0 .. N-1 in the world. The servo's closed loop holds an
    integrator (q), through which the vectorised closed-loop simulation's rounding (1e-8 on
    dX1) summed to 16 um of CoM on a 10-step walk; the stepper's recursion is exact and
    costs about 10 us a sample.
    """
    n, h = reference.shape[0], stepper.horizon
    u, x1, zmp = np.zeros((n, 2)), np.zeros((n, 6)), np.zeros((n, 2))
    stepper.reset(reference[0])
    x1[0] = to_world(np.zeros(6), reference[0])
    zmp[0] = reference[0]
    for k in range(1, n):
        u[k], x1[k], zmp[k] = stepper.step(reference[k : k + h])
    return u, x1, zmp


def cart_table_gains(robot: RobotParameters, ts: float, options: PreviewOptions) -> tuple[CartTable, PreviewGains]:
    """The cart-table model and its preview gains (cached in ``preview_gains``)."""
    model = CartTable(robot.com_height, ts)
    return model, preview_gains(model.A1, model.B1, model.C1, options.qe, options.r, options.horizon_samples(ts))


def track_from_rest(
    gains: PreviewGains, target: np.ndarray, c0: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Preview control of the cart at rest at c0 (sample 0) over ``target`` (samples 1 .. N-1, relative to c0).

    The cart at rest at c0 is the zero state (engine.engines.base). Returns (u, X1, p) of samples
    0 .. N-1 in the world, p the cart-table ZMP (eq. 7).
    """
    res = track(gains, target, np.zeros(6))
    u = np.vstack([np.zeros(2), res.u])
    x1 = to_world(np.vstack([np.zeros(6), res.x]), c0)
    zmp = np.vstack([np.zeros(2), res.p]) + c0
    return u, x1, zmp


class CartTableEngine(OnlineEngine):
    """Preview control of the cart-table (eq. 7, 22-24, or ref [3]'s servo): the pattern quadgait improves on."""

    name = "cart_table"
    options_type = CartTableOptions

    needs_model = False

    def _solve(
        self,
        timeline: Timeline,
        robot: RobotParameters,
        options: PreviewOptions,
        model: None,
        progress: ProgressCallback | None,
    ) -> EngineOutput:
        ts = timeline.plan.sampling_period
        ref = timeline.zmp_reference
        form = getattr(options, "form", "eq21")  # bare PreviewOptions: eq. 21
        if form == "kajita2003":
            u, x1, zmp = servo_from_rest(self.stepper(robot, ts, options), ref)
        else:
            u, x1, zmp = track_from_rest(cart_table_gains(robot, ts, options)[1], ref[1:] - ref[0], ref[0])
        return EngineOutput(u=u, x1=x1, zmp=zmp, info={"form": form})

    def _stepper(self, robot: RobotParameters, ts: float, options: PreviewOptions, model: None) -> "CartTableStepper":
        if getattr(options, "form", "eq21") == "kajita2003":
            return CartTableStepper(servo_gains(robot, ts, options), servo=True, cart=CartTable(robot.com_height, ts))
        return CartTableStepper(cart_table_gains(robot, ts, options)[1])


class CartTableStepper(Stepper):
    """The cart-table preview controller run sample by sample.

    ``reset(c0)`` puts the cart at rest at the ground point c0 [m]; ``step(window)`` takes
    the previewed ZMP reference p_ref_k .. p_ref_{k+N_L-1} (world, (<= N_L, 2)) and returns
    (u_k, X1_k, p_k) in the world. The cart-table needs no walk frame (``frame_kind`` None).
    With ``servo`` the gains are ref [3]'s incremental system's (:func:`servo_gains`): the
    controller's input is du and its state (q, dX1), summed here into u and X1.
    """

    frame_kind = None

    def __init__(self, gains: PreviewGains, servo: bool = False, cart: CartTable | None = None) -> None:
        self.gains = gains
        self.horizon = gains.horizon
        self._ctl = PreviewController(gains)
        self._c0 = np.zeros(2)
        self._servo = servo
        if servo:
            self._A1, self._B1, self._C1 = cart.A1, cart.B1, cart.C1
        self._u, self._x1 = np.zeros(2), np.zeros(6)

    def reset(self, c0: np.ndarray) -> None:
        self._c0 = np.asarray(c0, dtype=float).copy()
        self._ctl.reset(np.zeros(8 if self._servo else 6))
        self._u, self._x1 = np.zeros(2), np.zeros(6)

    def step(self, window: np.ndarray, frame=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u, x, p = self._ctl.step(np.asarray(window, dtype=float) - self._c0)
        if self._servo:  # du and (q, dX1): the jerk is the sum of du, X1 the cart-table driven by it
            self._u = self._u + u
            self._x1 = self._A1 @ self._x1 + self._B1 @ self._u
            u, x, p = self._u.copy(), self._x1.copy(), self._C1 @ self._x1
        return u, to_world(x, self._c0), p + self._c0

    def rewind(self) -> None:
        """Nothing to forget: the preview controller keeps only the state of the last output sample."""
