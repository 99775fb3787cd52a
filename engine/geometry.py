"""Planar geometry of footsteps and headings: angle wrapping, yaw averaging, rotations about z.

Below planning, the models and whole body (it imports numpy only), so that each of them uses
the one definition without importing another layer.
"""

from __future__ import annotations

import math
from typing import overload

import numpy as np

TWO_PI = 2.0 * math.pi


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi) [rad]: a - 2 pi k for the integer k that puts it there.

    Args:
        a: angle(s) [rad], a Python number (answered as a float) or an array (answered as an
            array of its shape).
    """
    if isinstance(a, (int, float)) and not isinstance(a, bool):
        return (a + math.pi) % TWO_PI - math.pi
    return (np.asarray(a, dtype=float) + math.pi) % TWO_PI - math.pi


def mean_yaw(yaw_left, yaw_right):
    """Mean of two yaws along the short arc: yaw_r + wrap(yaw_l - yaw_r) / 2 [rad].

    The plain mean is wrong across the +-pi cut (pi - 0.1 and -pi + 0.1 average to 0, not pi).
    The answer is not wrapped: it stays continuous along a trajectory that turns past pi.

    Args:
        yaw_left, yaw_right: yaws [rad], numbers or arrays of one shape.
    """
    yaw_left = np.asarray(yaw_left, dtype=float)
    yaw_right = np.asarray(yaw_right, dtype=float)
    return yaw_right + 0.5 * wrap_angle(yaw_left - yaw_right)


def rot_z(yaw: np.ndarray) -> np.ndarray:
    """Rotation matrices Rz(yaw) about the vertical, shape (N, 3, 3), for yaws of shape (N,) [rad]."""
    yaw = np.asarray(yaw, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros((yaw.shape[0], 3, 3))
    out[:, 0, 0] = c
    out[:, 0, 1] = -s
    out[:, 1, 0] = s
    out[:, 1, 1] = c
    out[:, 2, 2] = 1.0
    return out
