"""The baseline: Kajita's preview control of the cart-table model (ref [3], eq. 21-24)."""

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
    """Preview control of the cart-table (eq. 7, 22-24): the pattern quadgait improves on."""

    name = "cart_table"
    options_type = PreviewOptions

    needs_model = False

    def _solve(
        self,
        timeline: Timeline,
        robot: RobotParameters,
        options: PreviewOptions,
        model: None,
        progress: ProgressCallback | None,
    ) -> EngineOutput:
        _, gains = cart_table_gains(robot, timeline.plan.sampling_period, options)
        ref = timeline.zmp_reference
        u, x1, zmp = track_from_rest(gains, ref[1:] - ref[0], ref[0])
        return EngineOutput(u=u, x1=x1, zmp=zmp, info={})

    def _stepper(self, robot: RobotParameters, ts: float, options: PreviewOptions, model: None) -> "CartTableStepper":
        return CartTableStepper(cart_table_gains(robot, ts, options)[1])


class CartTableStepper(Stepper):
    """The cart-table preview controller run sample by sample.

    ``reset(c0)`` puts the cart at rest at the ground point c0 [m]; ``step(window)`` takes
    the previewed ZMP reference p_ref_k .. p_ref_{k+N_L-1} (world, (<= N_L, 2)) and returns
    (u_k, X1_k, p_k) in the world. The cart-table needs no walk frame (``frame_kind`` None).
    """

    frame_kind = None

    def __init__(self, gains: PreviewGains) -> None:
        self.gains = gains
        self.horizon = gains.horizon
        self._ctl = PreviewController(gains)
        self._c0 = np.zeros(2)

    def reset(self, c0: np.ndarray) -> None:
        self._c0 = np.asarray(c0, dtype=float).copy()
        self._ctl.reset(np.zeros(6))

    def step(self, window: np.ndarray, frame=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        u, x, p = self._ctl.step(np.asarray(window, dtype=float) - self._c0)
        return u, to_world(x, self._c0), p + self._c0

    def rewind(self) -> None:
        """Nothing to forget: the preview controller keeps only the state of the last output sample."""
