"""A walk's footstep plan as a request gives it, built where the walk is computed.

The footstep planner validates every step (sole clearance, reach, turn: engine.planning), about
1.5 ms of CPU for a 10-step walk. On the event loop that is a fifth of what the loop spends on a
``POST /walks``, and with 32 clients the loop's queue is what ``/health`` waits behind
(docs/results.md, service): so ``POST /walks`` sends this spec to its worker, which builds the plan
first (a PlanError comes back as itself, the same 422). Jobs and streams build it at once, since
they need it (or its refusal) before they answer.
"""

from __future__ import annotations

from dataclasses import dataclass

from engine.errors import PlanError
from engine.planning.footsteps import Footstep, FootstepPlan, Timing, make_plan, plan_walk
from engine.robots.params import RobotParameters


@dataclass(frozen=True)
class WalkCommand:
    """A walk command's fields (engine.planning.footsteps.plan_walk) [m, rad]."""

    steps: int
    stride: float
    width: float | None
    turn: float
    lateral: float


@dataclass(frozen=True)
class PlanSpec:
    """What builds a plan: explicit footsteps or a walk command, the timing, Ts, and the service's sample limit.

    Attributes:
        footsteps: the footsteps (the first two where the feet start), or None.
        walk: the walk command, or None (exactly one of the two is given).
        timing: the step timing.
        sampling_period: Ts [s].
        max_samples: the service's limit on the plan's samples (setting max_samples).
    """

    footsteps: tuple[Footstep, ...] | None
    walk: WalkCommand | None
    timing: Timing
    sampling_period: float  # [s]
    max_samples: int

    def build(self, params: RobotParameters, engine: str | None = None) -> FootstepPlan:
        """The validated plan for a robot (and inside ``engine``'s own envelope on it, when given).

        Raises:
            PlanError: an infeasible plan, or one with more samples than ``max_samples``
                (EnvelopeError: outside the robot's envelope or the engine's).
        """
        if self.footsteps is not None:
            plan = make_plan(self.footsteps, params, self.timing, self.sampling_period, engine=engine)
        else:
            w = self.walk
            plan = plan_walk(
                params, w.steps, w.stride, w.width, w.turn, w.lateral, self.timing, self.sampling_period, engine=engine
            )
        check_sample_limit(plan, self.max_samples, by_footsteps=self.footsteps is not None)
        return plan


def check_sample_limit(plan: FootstepPlan, max_samples: int, by_footsteps: bool) -> None:
    """The service's limit on a plan's samples (setting max_samples), for a first plan and for a replan alike.

    Raises:
        PlanError: more samples than ``max_samples``, naming ``footsteps`` or ``walk.steps`` (whichever the plan
            was given by).
    """
    n = plan.n_samples()
    if n > max_samples:
        raise PlanError(
            f"the walk has {n} samples, more than the service's limit of {max_samples}",
            field="footsteps" if by_footsteps else "walk.steps",
        )
