"""An on-line engine run chunk by chunk, with footstep replanning while it walks.

:class:`OnlineSession` drives an engine's ``stepper`` (see ``engine.engines.base``) over a
plan's timeline and hands the samples out in chunks, as a robot controller (or the
service's WebSocket stream) would consume them. Sample 0 is the initial rest (the cart at
rest at the starting ZMP reference, u_0 = 0), exactly as ``engine.generate.generate``
lays out an engine's ``solve``; every later sample k is one ``step`` with the previewed
window ``zmp_reference[k : k + horizon]``. Without a replan the samples are those of the
engine's ``solve`` for the same plan.

:meth:`OnlineSession.replan` swaps the footsteps that have not begun: the footsteps
already walked, on the ground or in the air (the two starting ones and every footstep
whose lift-off sample is already computed) must be unchanged, the timing and sampling
period stay those of the session, the controller state is kept and the session goes on
from the next sample on the new timeline, so that the CoM and the ZMP do not jump.

Numerics only: no service code is imported here.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Iterator, Sequence

import numpy as np

from engine.engines.base import Stepper
from engine.engines.divergence import check_output, renamed
from engine.errors import CancelledError, DivergenceError, PlanError
from engine.planning.footsteps import (
    Footstep,
    FootstepPlan,
    check_walk_command,
    make_plan,
    walk_centre_line,
    wrap_angle,
)
from engine.planning.timeline import Timeline, build_timeline
from engine.robots.params import RobotParameters

# a footstep of a replan equals the walked one when every coordinate is within this [m, rad]
SAME_FOOTSTEP_TOL = 1e-9
# a replan keeps the ZMP reference of the samples already computed when it moves none by more than this [m]
REFERENCE_TOL = 1e-9


@dataclass(frozen=True)
class Chunk:
    """Samples k0 .. k0 + n - 1 of a session.

    Attributes:
        k0: index of the first sample.
        t: (n,) times [s].
        com: (n, 3) CoM [m].
        zmp: (n, 2) the engine's model ZMP [m].
        zmp_reference: (n, 2) [m].
        jerk: (n, 2) input u_k [m/s^3].
    """

    k0: int
    t: np.ndarray
    com: np.ndarray
    zmp: np.ndarray
    zmp_reference: np.ndarray
    jerk: np.ndarray

    @property
    def n(self) -> int:
        return int(self.t.shape[0])


class OnlineSession:
    """An on-line engine stepped over a plan, chunk by chunk, replannable.

    Args:
        plan: a footstep plan (validated here against ``params``).
        params: the robot's parameters.
        stepper: an engine's :class:`~engine.engines.base.Stepper` built for ``params`` and
            the plan's sampling period (engine.generate.make_stepper).
        engine: the engine's name and ``model`` its model's (engine.engines.divergence.describe_model),
            for the DivergenceError a chunk raises when the model ZMP leaves the bound.
    """

    def __init__(
        self,
        plan: FootstepPlan,
        params: RobotParameters,
        stepper: Stepper,
        *,
        engine: str = "on-line",
        model: str = "of this stepper",
    ) -> None:
        self.params = params
        self.stepper = stepper
        self._names = (engine, model)
        # the engine's own envelope too (a name that is no engine's, the default, checks the robot's only)
        self.plan = make_plan(plan.footsteps, params, plan.timing, plan.sampling_period, engine=engine)
        self.timeline: Timeline = build_timeline(self.plan, params)
        self._frame = self._frame_of(self.timeline)
        self.replans: list[int] = []  # from_k of every replan
        self.compute_seconds = 0.0
        n = self.timeline.n_samples
        self._u = np.zeros((n, 2))
        self._x1 = np.zeros((n, 6))
        self._zmp = np.zeros((n, 2))
        c0 = self.timeline.zmp_reference[0]
        self.stepper.reset(c0)
        self._x1[0, 0], self._x1[0, 3] = c0
        self._zmp[0] = c0
        self.k = 1  # next sample to compute; sample 0 is the rest
        self._emitted = 0  # next sample to hand out

    # ------------------------------------------------------------------ progress
    @property
    def n_samples(self) -> int:
        return self.timeline.n_samples

    @property
    def done(self) -> bool:
        """Every sample has been handed out."""
        return self._emitted >= self.n_samples

    @property
    def emitted(self) -> int:
        """Samples handed out so far (0 .. emitted - 1)."""
        return self._emitted

    def next_chunk(self, size: int) -> Chunk:
        """Compute and hand out the next (up to) ``size`` samples (the first chunk starts at sample 0)."""
        if size < 1:
            raise ValueError("chunk size must be positive")
        start = self._emitted
        stop = min(self.n_samples, start + size)
        t0 = time.perf_counter()
        ref = self.timeline.zmp_reference
        horizon = self.stepper.horizon
        frame = self._frame
        if self.k < stop:  # one block of steps (Stepper.steps: the engine vectorises it)
            k, end = self.k, stop + horizon - 1
            sl = slice(k, stop)
            try:
                self._u[sl], self._x1[sl], self._zmp[sl] = self.stepper.steps(
                    ref[k:end], None if frame is None else frame[k:end], stop - k
                )
            except DivergenceError as exc:
                raise renamed(exc, self._names[1]) from None
        if self.k < stop:  # a diverged stepper ends the session with an error, not samples
            sl = slice(self.k, stop)
            check_output(*self._names[:1], self._u[sl], self._x1[sl], self._zmp[sl], ref[sl], self._names[1], k0=self.k)
        self.k = max(self.k, stop)
        self._emitted = stop
        self.compute_seconds += time.perf_counter() - t0
        return self._chunk(start, stop)

    def chunks(self, size: int, should_stop=None) -> Iterator[Chunk]:
        """Chunks of ``size`` samples to the end; ``should_stop()`` true raises CancelledError."""
        while not self.done:
            if should_stop is not None and should_stop():
                raise CancelledError("the session was stopped by its caller")
            yield self.next_chunk(size)

    def _frame_of(self, timeline: Timeline):
        """The walk frame the stepper's model needs over the timeline (None for the cart-table)."""
        kind = self.stepper.frame_kind
        if kind is None:
            return None
        from engine.models.walk_frame import walk_frame

        return walk_frame(timeline, self.params, kind)

    def _chunk(self, a: int, b: int) -> Chunk:
        x1 = self._x1[a:b]
        com = np.column_stack([x1[:, 0], x1[:, 3], np.full(b - a, self.params.com_height)])
        return Chunk(
            a,
            self.timeline.t[a:b].copy(),
            com,
            self._zmp[a:b].copy(),
            self.timeline.zmp_reference[a:b].copy(),
            self._u[a:b].copy(),
        )

    def outputs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, x1, zmp) of the samples computed so far (0 .. k - 1)."""
        return self._u[: self.k], self._x1[: self.k], self._zmp[: self.k]

    # ------------------------------------------------------------------ replanning
    def locked_footsteps(self) -> int:
        """How many leading footsteps can no longer change: walked, on the ground or in the air.

        A footstep is locked once its foot's lift-off sample has been computed (the swing has
        begun); the two starting footsteps are always locked.
        """
        ts = self.plan.sampling_period
        locked = 2
        for ft in self.timeline.footstep_timing[2:]:
            if int(round(ft.lift_off / ts)) < self.k:
                locked = ft.index + 1
        return locked

    def replan(self, footsteps: Sequence[Footstep]) -> int:
        """Replace the footsteps that have not begun; returns ``from_k``, the first new sample.

        Args:
            footsteps: the whole new footstep list, starting with the footsteps already
                locked (see :meth:`locked_footsteps`), unchanged.

        Raises:
            PlanError: a locked footstep is missing or moved, or the new plan is invalid
                (the session is then unchanged).
        """
        footsteps = tuple(footsteps)
        locked = self.locked_footsteps()
        old = self.plan.footsteps
        if len(footsteps) < locked:
            raise PlanError(
                f"the replan has {len(footsteps)} footsteps but the first {locked} are already walked or in the air",
                field="footsteps",
                footstep=len(footsteps),
            )
        for i in range(locked):
            a, b = old[i], footsteps[i]
            if (
                a.side != b.side
                or max(abs(a.x - b.x), abs(a.y - b.y), abs(float(wrap_angle(a.yaw - b.yaw)))) > SAME_FOOTSTEP_TOL
            ):
                state = "in the air" if i == locked - 1 and i >= 2 and not self._landed(i) else "on the ground"
                raise PlanError(
                    f"footsteps[{i}] would move a foot already {state} (footsteps 0..{locked - 1} are fixed at sample {self.k})",
                    field=f"footsteps[{i}]",
                    footstep=i,
                )
        plan = make_plan(footsteps, self.params, self.plan.timing, self.plan.sampling_period, engine=self._names[0])
        timeline = build_timeline(plan, self.params)
        n = timeline.n_samples
        if n <= self.k:
            raise PlanError(
                f"the new plan ends at sample {n - 1}, before the current sample {self.k}", field="footsteps"
            )
        k = self.k
        # The samples computed so far tracked the old ZMP reference. A plan whose reference
        # differs there rewrites what was walked: e.g. steps added once the old plan's closing
        # phase has begun (the feet side by side, the ZMP on its way to their middle) turn that
        # phase into a step, whose reference is under one foot. The model ZMP, continuous, is
        # then up to half the stance width from the new reference at from_k, and the chunk's
        # divergence check would end the walk; the replan is refused instead, the walk goes on.
        moved = np.abs(timeline.zmp_reference[:k] - self.timeline.zmp_reference[:k]).max(axis=1) > REFERENCE_TOL
        if moved.any():
            first = int(np.argmax(moved))
            raise PlanError(
                f"the replan changes the ZMP reference from sample {first} on, which is already walked (the current"
                f" sample is {k}): the walk's closing phase has begun, too late to add steps to it",
                field="footsteps",
            )
        u, x1, zmp = np.zeros((n, 2)), np.zeros((n, 6)), np.zeros((n, 2))
        u[:k], x1[:k], zmp[:k] = self._u[:k], self._x1[:k], self._zmp[:k]
        self._u, self._x1, self._zmp = u, x1, zmp
        self.plan, self.timeline = plan, timeline
        self._frame = self._frame_of(timeline)
        self.stepper.rewind()  # what it computed ahead was for the old plan
        self.replans.append(k)
        return k

    def _landed(self, i: int) -> bool:
        ts = self.plan.sampling_period
        return int(round(self.timeline.footstep_timing[i].touch_down / ts)) < self.k


def continue_walk(
    params: RobotParameters,
    footsteps: Sequence[Footstep],
    locked: int,
    steps: int,
    stride: float = 0.2,
    width: float | None = None,
    turn: float = 0.0,
    lateral: float = 0.0,
) -> list[Footstep]:
    """The footsteps of a walk command that continues from the first ``locked`` footsteps.

    The same centre-line rule as ``engine.planning.footsteps.plan_walk``: the centre line
    starts between the last two locked footsteps, heading their mean yaw; each step advances
    it by ``stride`` along the heading and ``lateral`` across it and turns it by ``turn``;
    the first step is the foot other than the last locked one, and the last step closes the
    feet side by side. Returns the whole list (locked footsteps first).
    """
    stride, width, turn, lateral = check_walk_command(params, steps, stride, width, turn, lateral)
    kept = list(footsteps[:locked])
    a, b = kept[-2], kept[-1]
    h = float(a.yaw + 0.5 * wrap_angle(b.yaw - a.yaw))
    cx, cy = 0.5 * (a.x + b.x), 0.5 * (a.y + b.y)
    side = "left" if b.side == "right" else "right"
    return kept + walk_centre_line(side, cx, cy, h, steps, stride, width, turn, lateral)


def session_pattern(session: OnlineSession, engine: str, info: dict | None = None, model: dict | None = None):
    """The :class:`~engine.pattern.Pattern` of a finished session (metrics as ``generate``'s; ``model`` names the stepper's model)."""
    from engine.generate import assemble

    if not session.done:
        raise ValueError("the session has not finished")
    u, x1, zmp = session.outputs()
    extra = dict(info or {})
    if session.replans:
        extra["replans"] = list(session.replans)
    return assemble(session.timeline, session.params, engine, u, x1, zmp, extra, session.compute_seconds, model)
