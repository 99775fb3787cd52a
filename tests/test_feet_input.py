"""The feet input s_k (engine.models.walk_frame): the swing feet, the plan's CoM motion, the legs' velocity products."""

from __future__ import annotations

import numpy as np
import pytest

from engine.engines.cart_table import CartTableEngine, PreviewOptions
from engine.models.quadratic import QuadraticSystem
from engine.models.walk_frame import N_FEET_INPUT, N_PLAN_COM_INPUT, N_SWING_INPUT, plan_com, walk_frame
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.params import TALOS

TS = 0.005  # [s]


def _turning_sideways():
    return build_timeline(plan_walk(TALOS, 4, 0.1, turn=0.2, lateral=0.05), TALOS)


def test_the_plan_com_channels_are_the_cart_table_patterns_velocity_and_acceleration_in_the_frame():
    tl = _turning_sideways()
    frame = walk_frame(tl, TALOS)
    x1 = CartTableEngine().solve(tl, TALOS, PreviewOptions()).x1  # the plan's own cart-table pattern
    assert np.abs(plan_com(tl, TALOS) - x1).max() < 1e-12
    c, s = np.cos(frame.heading), np.sin(frame.heading)
    got = frame.feet_input[:, N_SWING_INPUT:N_PLAN_COM_INPUT]
    for i, (vx, vy) in enumerate(((x1[:, 1], x1[:, 4]), (x1[:, 2], x1[:, 5]))):
        # R(theta)^T (vx, vy): the (x', x'', y', y'') layout of X1's velocity and acceleration
        assert np.allclose(got[:, i], c * vx + s * vy, atol=1e-12)
        assert np.allclose(got[:, 2 + i], -s * vx + c * vy, atol=1e-12)
    # at rest at the start the whole feet input is zero: eq. 9's X2 = 0 at rest holds
    assert np.abs(frame.feet_input[0]).max() < 1e-9 and np.abs(got).max() > 0.1


def test_the_legs_velocity_channels_are_the_feet_velocities_relative_to_the_plan_com():
    """Channels 9-10: sum over the feet of d'_x^2 and d'_x v_fz, d'_x = (R^T v_f)_x - (R^T c*')_x."""
    tl = _turning_sideways()
    frame = walk_frame(tl, TALOS)
    com = plan_com(tl, TALOS)
    c, s = np.cos(frame.heading), np.sin(frame.heading)
    com_vx = c * com[:, 1] + s * com[:, 4]
    want = np.zeros((tl.n_samples, 2))
    for side in ("left", "right"):
        v = np.gradient(tl.feet[side][:, :3], TS, axis=0)
        dvx = c * v[:, 0] + s * v[:, 1] - com_vx
        want += np.column_stack([dvx**2, dvx * v[:, 2]])
    got = frame.feet_input[:, N_PLAN_COM_INPUT:]
    assert got.shape[1] == N_FEET_INPUT - N_PLAN_COM_INPUT == 2
    assert np.allclose(got, want, atol=1e-12)
    # zero at rest (both feet and the CoM still), and not zero while walking
    assert np.abs(got[0]).max() < 1e-9 and np.abs(got[:, 0]).max() > 0.1
    # a sum of squares: never negative
    assert np.all(got[:, 0] >= 0.0)


@pytest.mark.parametrize("width", [N_SWING_INPUT, N_PLAN_COM_INPUT])
def test_a_model_identified_before_the_later_channels_is_that_model(width):
    """A (n2, 5) or (n2, 9) E2 gets zero columns for the later channels: its correction ignores them."""
    rng = np.random.default_rng(3)
    n2 = 4
    A2 = np.diag([0.9, 0.8, 0.7, 0.5])
    B2, C2, E2 = 1e-3 * rng.normal(size=(n2, 12)), rng.normal(size=(2, n2)), 1e-3 * rng.normal(size=(n2, width))
    old = QuadraticSystem(TALOS.com_height, TS, A2, B2, C2, E2=E2)
    assert old.E2.shape == (n2, N_FEET_INPUT) and np.all(old.E2[:, width:] == 0)
    tl = _turning_sideways()
    frame = walk_frame(tl, TALOS)
    out = CartTableEngine().solve(tl, TALOS, PreviewOptions())
    _, corr = old.correction(out.u, out.x1, frame)
    # the same model run by hand on the swing channels alone
    w = np.hstack(
        [
            (frame.to_local_vector(out.u)[:, :, None] * frame.to_local_state(out.x1)[:, None, :]).reshape(-1, 12),
            frame.feet_input[:, :width],
        ]
    )
    x2, want = np.zeros(n2), []
    B = np.hstack([B2, E2])
    for wk in w:
        x2 = A2 @ x2 + B @ wk
        want.append(C2 @ x2)
    assert np.allclose(corr, frame.to_world_vector(np.array(want)), atol=1e-12)
