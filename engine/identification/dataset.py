"""Identification data: random walks, their cart-table patterns and their multi-body ZMP.

Each plan is drawn from a seed (forward, backward, sideways and turning walks within the
robot's limits), turned into a cart-table pattern, walked by the whole-body IK, and the
multi-body ZMP of that motion is computed. What the second block of eq. 9 has to explain is
the residual r_k = p_multibody_k - C1 X1_k, from the inputs u_k and X1_k.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from engine.engines.cart_table import CartTableEngine, PreviewOptions
from engine.errors import PlanError
from engine.models.cart_table import CartTable
from engine.models.quadratic import WalkFrame
from engine.planning.footsteps import FootstepPlan, Timing, plan_walk
from engine.planning.timeline import Timeline, build_timeline
from engine.wholebody.ik import mean_yaw, solve_ik
from engine.wholebody.zmp import multibody_zmp

# samples at each end where the multi-body ZMP rests on one-sided differences
EDGE = 2


@dataclass(frozen=True)
class Walk:
    """One identification walk.

    Attributes:
        plan: the footstep plan.
        u: (N, 2) jerk [m/s^3] (u_0 = 0).
        x1: (N, 6) cart-table state.
        residual: (N, 2) p_multibody - C1 X1 [m].
        frame: the walk frame of every sample.
        weight: (N,) 1 where the sample counts in fits and figures, 0 at the edges.
    """

    plan: FootstepPlan
    u: np.ndarray
    x1: np.ndarray
    residual: np.ndarray
    frame: WalkFrame
    weight: np.ndarray


def walk_frame(timeline: Timeline) -> WalkFrame:
    """The walk frame of a timeline: origin at the ZMP reference, heading the feet's mean yaw."""
    return WalkFrame(timeline.zmp_reference.copy(), mean_yaw(timeline.feet["left"][:, 3], timeline.feet["right"][:, 3]))


def random_plan(rng: np.random.Generator, params, sampling_period: float = 0.005) -> FootstepPlan:
    """A random walk command within the ranges of the identification data set.

    Stride in [-0.15, 0.3] m (a third of the walks backward or in place), sideways
    advance up to 0.05 m a step in a third of them, turning up to +-0.3 rad a step,
    width around the robot's spacing, single support 0.6-1.2 s, double support 0.1-0.3 s.
    Draws again (from the same generator) when a draw breaks the robot's step limits.
    """
    ts = sampling_period
    q = lambda v: round(v / ts) * ts  # noqa: E731  phase durations on the sample grid
    for _ in range(100):
        kind = rng.integers(3)
        stride = rng.uniform(0.0, 0.3) if kind == 0 else rng.uniform(-0.15, 0.15)
        lateral = rng.uniform(-0.05, 0.05) if kind == 2 else 0.0
        turn = rng.uniform(-0.3, 0.3) * (rng.random() < 0.6)
        width = params.foot_spacing * rng.uniform(0.9, 1.25)
        timing = Timing(single_support=q(rng.uniform(0.6, 1.2)), double_support=q(rng.uniform(0.1, 0.3)))
        steps = int(rng.integers(4, 11))
        try:
            return plan_walk(params, steps, stride, width, turn, lateral, timing, ts)
        except PlanError:
            continue
    raise RuntimeError("could not draw a valid random plan in 100 tries")


def make_walk(plan: FootstepPlan, robot, options: PreviewOptions | None = None) -> Walk:
    """The cart-table pattern of ``plan``, walked by the IK, with its multi-body ZMP residual."""
    params = robot.params
    tl = build_timeline(plan, params)
    out = CartTableEngine().solve(tl, params, options or PreviewOptions())
    com = np.column_stack([out.x1[:, 0], out.x1[:, 3], np.full(tl.n_samples, params.com_height)])
    ik = solve_ik(robot, com, tl.feet, footstep_index=tl.footstep_index)
    mb = multibody_zmp(robot, ik.q, plan.sampling_period)
    c1 = CartTable(params.com_height, plan.sampling_period).C1
    residual = mb.zmp - out.x1 @ c1.T
    weight = np.ones(tl.n_samples)
    weight[:EDGE] = weight[-EDGE:] = 0.0
    return Walk(plan, out.u, out.x1, residual, walk_frame(tl), weight)


def make_dataset(robot, n_plans: int, seed: int, progress: Callable[[float, str], None] | None = None) -> list[Walk]:
    """``n_plans`` random walks of ``robot`` drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    walks = []
    for i in range(n_plans):
        walks.append(make_walk(random_plan(rng, robot.params), robot))
        if progress is not None:
            progress((i + 1) / n_plans, f"walk {i + 1}/{n_plans}")
    return walks
