"""The frame that moves with the walk, in which the second block of eq. 9 sees u and X1.

With X1 in world coordinates, u (x) X1 makes the quadratic model's correction depend on
where the robot stands: a walk 1 m further along would get a different ZMP correction. The
second block therefore sees the jerk and the cart-table state expressed in a frame that
moves with the walk, and its output is turned back into the world:

    u~_k  = R(theta_k)^T u_k,
    X1~_k = (R(theta_k)^T (c_k - o_k), R(theta_k)^T c'_k, R(theta_k)^T c''_k),
    p_k   = C1 X1_k + R(theta_k) C2 X2_k,    X2_k = A2 X2_{k-1} + B2 (u~_k (x) X1~_k).

Two frames are known (both follow from the plan alone, ahead of time):

- ``stance_foot`` (the default): o_k is the sole centre of the foot that carries the robot,
  theta_k its yaw. In single support that is the stance foot; in double support the foot
  the ZMP is moving to (so the frame is continuous at lift-off and moves, with the weight,
  at touch-down). X1~ then says where the CoM is *within the step*: behind the stance foot
  early in single support, over it in the middle, ahead of it before touch-down. The
  multi-body residual is mostly the swing leg's momentum, whose waveform is tied to that
  phase, so u~ (x) X1~ can explain it; relative to the ZMP reference (the other frame)
  X1~ carries almost no phase information.
- ``zmp_reference``: o_k the ZMP reference, theta_k the mean yaw of the feet (continuous,
  X1~ small: the state the cart-table is regulated to).

Without a frame (None) the model is exactly the paper's eq. 9 in world coordinates.

The frame also carries the plan's **feet input** s_k, the second block's known input beside
u~ (x) X1~ (see engine.models.quadratic): the feet's accelerations a_f (finite differences
of the swing trajectories, the same differences the multi-body ZMP takes of the motion) and
positions r_f in the frame, summed over both feet,

    s_k = sum_f (a~_fx, a~_fy, a_fz, r~_fx a_fz, r~_fy a_fz)_k      [m/s^2, m^2/s^2],

i.e. the swing leg's horizontal and vertical acceleration and the moment arm of the latter:
what moves the multi-body ZMP and is not the CoM. The stance foot contributes nothing.

Then the **plan's CoM motion** (channels 5-8): the velocity and acceleration of the plan's own
cart-table pattern X1* (the preview control of the plan's ZMP reference from rest,
engine.engines.cart_table's defaults) in the walk frame, (c*'_x, c*''_x, c*'_y, c*''_y)
[m/s, m/s^2]. Why: on TALOS's sideways walks and turns in place at 0.6 s / 0.1 s the
multi-body residual is all centroidal angular momentum, and its largest part (15 of 19 mm
sideways) is the torso and arms' about the roll axis: they ride on the base above the CoM and
follow the CoM's lateral acceleration, a term *linear* in X1 (a sawtooth over each single
support whose sign is the stance side's), which u (x) X1 cannot express and the swing feet do
not carry (docs/results.md, "envelope"). The plan's X1* is known ahead of time like the feet,
so the engines keep treating E2 s_k as a known disturbance; what an engine's own CoM adds to
X1* is left to u (x) X1 (the identification walks' CoM departs from X1* by their excitation).
Velocity and acceleration only, not the position: they are zero at rest, so a walk starts
with X2 = 0 at rest as eq. 9's engines assume.

Then the **legs' velocity products** (channels 9-10): per foot, its sagittal velocity relative
to the plan's CoM, d'_x = v~_fx - c*'_x, squared and times the foot's vertical velocity,
summed over both feet,

    (sum_f d'_x^2, sum_f d'_x v_fz)_k      [m^2/s^2].

Why: a leg's configuration is a function of where its foot is relative to the hip (which
rides with the CoM), d = r_f - c; its angular momentum about the CoM is M(d) d', so its rate is
M(d) d'' + (dM/dd d') d': besides the accelerations above, a term *quadratic* in the relative
velocity (the knee swinging forward and back as the leg folds and unfolds). It grows with the
square of the walking speed, so it is small on the 0.8 s / 0.2 s walks and the largest part
the other channels leave on TALOS's fast forward walks (10 x 0.3 m at 0.6 s / 0.1 s): along
their cart-table pattern the model's largest error falls from 19 to 12 mm with these two
channels (tools/channel_ablation.py, docs/results.md "envelope-model"); the point-mass moment arms
(c~ a_fz, z_f a~_f) raised the sideways errors, and they and the lateral products (d'_y^2,
d'_y v_fz) did not improve the held-out walks beside these two. Zero at
rest too: the stance foot's d'_x is -c*'_x.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from engine.control.preview import preview_gains, track
from engine.errors import ModelError
from engine.geometry import mean_yaw
from engine.models.cart_table import CartTable
from engine.planning.timeline import DOUBLE, Timeline, sole_center
from engine.robots.params import RobotParameters

FRAMES = ("stance_foot", "zmp_reference")
DEFAULT_FRAME = "stance_foot"


@dataclass(frozen=True)
class WalkFrame:
    """A frame that moves with the walk, sample by sample.

    Attributes:
        origin: (N, 2) o_k [m].
        heading: (N,) theta_k [rad].
        feet_input: (N, 5) s_k, or None when not computed.
    """

    origin: np.ndarray
    heading: np.ndarray
    feet_input: np.ndarray | None = None

    def rotations(self) -> tuple[np.ndarray, np.ndarray]:
        return np.cos(self.heading), np.sin(self.heading)

    def to_local_state(self, x1: np.ndarray) -> np.ndarray:
        """X1 (N, 6) in the walk frame: position relative to o_k, vectors turned by -theta_k."""
        x = np.array(x1, dtype=float)
        x[:, 0] -= self.origin[:, 0]
        x[:, 3] -= self.origin[:, 1]
        return self.turn_state(x)

    def turn_state(self, x1: np.ndarray, inverse: bool = False) -> np.ndarray:
        """X1-shaped (N, 6) rows with their (x, y) pairs turned by -theta_k (by +theta_k if ``inverse``)."""
        c, s = self.rotations()
        if inverse:
            s = -s
        out = np.empty_like(x1)
        for d in range(3):
            ax, ay = x1[:, d], x1[:, 3 + d]
            out[:, d] = c * ax + s * ay
            out[:, 3 + d] = -s * ax + c * ay
        return out

    def to_local_vector(self, v: np.ndarray) -> np.ndarray:
        """(N, 2) world vectors turned into the walk frame."""
        c, s = self.rotations()
        return np.column_stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]])

    def to_world_vector(self, v: np.ndarray) -> np.ndarray:
        """(N, 2) walk-frame vectors turned into the world."""
        c, s = self.rotations()
        return np.column_stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1]])

    def __getitem__(self, index) -> "WalkFrame":
        """The frame of some samples (a slice or index array)."""
        return WalkFrame(
            self.origin[index], self.heading[index], None if self.feet_input is None else self.feet_input[index]
        )


N_SWING_INPUT = (
    5  # the swing feet's channels (s_k's first five: a model identified before the plan's CoM has only these)
)
N_PLAN_COM_INPUT = N_SWING_INPUT + 4  # and the plan's CoM velocity and acceleration (X1*'s) in the walk frame
N_FEET_INPUT = N_PLAN_COM_INPUT + 2  # and the legs' velocity products (d'_x^2, d'_x v_fz)
# the widths of models identified before the later channels: taken with zero columns for them
LEGACY_FEET_INPUT = (N_SWING_INPUT, N_PLAN_COM_INPUT)
PLAN_COM_CHANNELS = (1, 2, 4, 5)  # of X1 = (x, x', x'', y, y', y'')


def local_sample(u: np.ndarray, x1: np.ndarray, origin, heading: float) -> tuple[np.ndarray, np.ndarray]:
    """One sample's (u~, X1~): the world jerk (2,) and cart-table state (6,) in a walk frame.

    The on-line engines' per-sample form of ``WalkFrame.to_local_vector``/``to_local_state``
    (scalar arithmetic: a handful of small numpy calls cost more than the maths).
    """
    c, s = math.cos(heading), math.sin(heading)
    px, py = x1[0] - origin[0], x1[3] - origin[1]
    ul = np.array([c * u[0] + s * u[1], -s * u[0] + c * u[1]])
    xl = np.array(
        [
            c * px + s * py,
            c * x1[1] + s * x1[4],
            c * x1[2] + s * x1[5],
            -s * px + c * py,
            -s * x1[1] + c * x1[4],
            -s * x1[2] + c * x1[5],
        ]
    )
    return ul, xl


# the plan's cart-table pattern is the cart-table engine's with its default preview (engine.engines.cart_table's
# PreviewOptions: qe, r, horizon; the engines import the models, so not imported from there: tests/test_feet_input.py
# checks that plan_com is that engine's pattern)
PLAN_PREVIEW_QE = 1.0  # [1/m^2]
PLAN_PREVIEW_R = 1e-6  # [s^6/m^2]
PLAN_PREVIEW_HORIZON = 1.6  # [s]


def plan_com(timeline: Timeline, robot: RobotParameters) -> np.ndarray:
    """X1* (N, 6): the plan's own cart-table pattern, the preview control of its ZMP reference from rest (world)."""
    ts = timeline.plan.sampling_period
    cart = CartTable(robot.com_height, ts)
    gains = preview_gains(
        cart.A1, cart.B1, cart.C1, PLAN_PREVIEW_QE, PLAN_PREVIEW_R, max(1, int(round(PLAN_PREVIEW_HORIZON / ts)))
    )
    ref = timeline.zmp_reference
    c0 = ref[0]
    x1 = np.vstack([np.zeros(6), track(gains, ref[1:] - c0, np.zeros(6)).x])  # from rest at c0
    x1[:, 0] += c0[0]
    x1[:, 3] += c0[1]
    return x1


def feet_input(timeline: Timeline, frame: WalkFrame, com: np.ndarray | None = None) -> np.ndarray:
    """s_k of every sample (module docstring), (N, N_FEET_INPUT), in ``frame``.

    Args:
        com: X1* (N, 6), the plan's cart-table state (``plan_com``); None leaves its channels zero
            (and the legs' velocities are then taken relative to the ground).
            Its velocity and acceleration are turned into the frame (the origin does not enter).
    """
    ts = timeline.plan.sampling_period
    out = np.zeros((timeline.n_samples, N_FEET_INPUT))
    com_vx = np.zeros(timeline.n_samples)
    if com is not None:
        local = frame.turn_state(com)
        out[:, N_SWING_INPUT:N_PLAN_COM_INPUT] = local[:, PLAN_COM_CHANNELS]
        com_vx = local[:, 1]
    for side in ("left", "right"):
        pos = timeline.feet[side][:, :3]
        vel = np.gradient(pos, ts, axis=0)
        acc = np.gradient(vel, ts, axis=0)
        arm = frame.to_local_vector(pos[:, :2] - frame.origin)
        out[:, :2] += frame.to_local_vector(acc[:, :2])
        out[:, 2] += acc[:, 2]
        out[:, 3:5] += arm * acc[:, 2:3]
        dvx = frame.to_local_vector(vel[:, :2])[:, 0] - com_vx  # d'_x: the foot's velocity relative to the CoM
        out[:, N_PLAN_COM_INPUT] += dvx * dvx
        out[:, N_PLAN_COM_INPUT + 1] += dvx * vel[:, 2]
    return out


def walk_frame(timeline: Timeline, robot: RobotParameters, kind: str = DEFAULT_FRAME) -> WalkFrame:
    """The walk frame ``kind`` (one of FRAMES) of every sample of ``timeline``, with its feet input."""
    frame = _frame(timeline, robot, kind)
    return WalkFrame(frame.origin, frame.heading, feet_input(timeline, frame, plan_com(timeline, robot)))


def _frame(timeline: Timeline, robot: RobotParameters, kind: str) -> WalkFrame:
    if kind == "stance_foot":
        fs = timeline.plan.footsteps
        # single support: the stance foot j - 1; double support: the foot last landed, j,
        # which the ZMP moves to (footstep_index is j in both, see Timeline)
        idx = timeline.footstep_index - (timeline.phase != DOUBLE)
        centres = np.array([sole_center(f, robot) for f in fs])
        yaws = np.array([f.yaw for f in fs])
        return WalkFrame(centres[idx], yaws[idx])
    if kind == "zmp_reference":
        return WalkFrame(
            timeline.zmp_reference.copy(), mean_yaw(timeline.feet["left"][:, 3], timeline.feet["right"][:, 3])
        )
    raise ModelError(f"unknown walk frame {kind!r}; known: {', '.join(FRAMES)}")
