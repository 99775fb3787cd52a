"""Identification data: random walks, their cart-table patterns and their multi-body ZMP.

Each plan is drawn from a seed, in turn from the families of the robot's walking envelope
(slow and fast forward, backward, sideways, turning in place, mixed; ``FAMILIES``), turned into a cart-table pattern, walked by the whole-body IK, and the
multi-body ZMP of that motion is computed. What the second block of eq. 9 has to explain is
the residual r_k = p_multibody_k - C1 X1_k, from the inputs u_k, X1_k (and the feet input).

Excitation: in a plain cart-table pattern the jerk u is a fixed function of the gait phase,
so a fit cannot tell an effect of u from an effect of the phase, and a model fitted on such
data alone predicts corrections that change wildly as soon as an engine changes u (seen on
TALOS while this was developed: on-line II's second pass then made the model's ZMP error an
order of magnitude larger instead of smaller). The
walks a fit learns from therefore have their reference perturbed by low-pass noise
(``excitation`` RMS, 2 Hz) and a preview jerk weight drawn in [1e-7, 1e-5]: the CoM then
moves with other jerks over the same footsteps, and the multi-body ZMP of that motion is
still the ground truth. Held-out walks are plain cart-table patterns (what is predicted
in use), and also reported excited.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from engine.engines.cart_table import PreviewOptions, cart_table_gains, track_from_rest
from engine.errors import EngineError, IKError, ParameterError, PlanError
from engine.models.cart_table import CartTable
from engine.models.walk_frame import DEFAULT_FRAME, WalkFrame, walk_frame
from engine.planning.footsteps import FootstepPlan, Timing, plan_walk
from engine.planning.timeline import Timeline, build_timeline
from engine.wholebody.ik import build_ik, solve_ik
from engine.wholebody.pipeline import YAW_COMPENSATION
from engine.wholebody.zmp import multibody_zmp

# samples at each end where the multi-body ZMP rests on one-sided differences
EDGE = 2
EXCITATION_HZ = 2.0  # [Hz] corner of the low-pass filter of the reference perturbation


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
        family: the envelope family the plan was drawn from ("" when not drawn).
    """

    plan: FootstepPlan
    u: np.ndarray
    x1: np.ndarray
    residual: np.ndarray
    frame: WalkFrame
    weight: np.ndarray
    family: str = ""


FAMILIES = ("forward_slow", "forward_fast", "backward", "sideways", "turn_in_place", "mixed")
# the robot-file key that bounds each family's draws (what to narrow when its draws keep failing)
FAMILY_KEYS = {
    "forward_slow": "step_limits.max_forward",
    "forward_fast": "step_limits.max_forward",
    "backward": "step_limits.max_backward",
    "sideways": "step_limits.max_lateral",
    "turn_in_place": "step_limits.max_yaw",
    "mixed": "step_limits",
}
MAX_DRAWS = 100  # draws of one walk before the robot is declared unable to walk its family
# the slowest walks drawn (forward_slow's single and double support ranges [s]) and the widest
# steps (step width over the standing spacing): `robot check` walks that corner too
# (engine.robots.check), so that a file it accepts has few identification draws to redraw
SLOW_PHASES = ((1.0, 1.4), (0.2, 0.4))
WIDTH_RANGE = (1.0, 1.15)


def redraw_summary(redraws: list) -> dict:
    """Counts of refused draws: in all, per family and per reason (the identification report's ``redrawn``)."""
    out: dict = {"count": len(redraws), "by_family": {}, "by_reason": {}}
    for r in redraws:
        out["by_family"][r["family"]] = out["by_family"].get(r["family"], 0) + 1
        key = f"{r['stage']}: {r['reason']}"
        out["by_reason"][key] = out["by_reason"].get(key, 0) + 1
    return out


def random_plan(
    rng: np.random.Generator,
    params,
    sampling_period: float = 0.005,
    family: str | None = None,
    redraws: list | None = None,
) -> FootstepPlan:
    """A random walk command of one family of the robot's walking envelope.

    The ranges are fractions of the robot's own step limits and envelope (so that a smaller
    robot's walks are scaled by its legs), timing from the envelope's shortest phases:

    * forward_slow: stride 10-60 % of max_forward, single support 1.0-1.4 s, double 0.2-0.4 s;
    * forward_fast: stride 60-100 % of max_forward, the shortest phases (+0.2 s / +0.1 s);
    * backward: 30-100 % of max_backward;
    * sideways: a sideways step of 30-100 % of the room beside the foot spacing
      (max_lateral - foot spacing), either side;
    * turn_in_place: a turn of 30-100 % of max_yaw a leading step, either side;
    * mixed: any stride, sideways step and turn within those.

    Timing, where not stated, is drawn between the envelope's shortest phases and 1.2 s / 0.3 s;
    width 1.0-1.15 times the foot spacing. Draws again (from the same generator) when a draw
    lies outside the robot's limits or envelope (a PlanError), up to ``MAX_DRAWS`` times.

    Args:
        family: one of FAMILIES; None draws one.
        redraws: a list that gets one ``{"family", "stage": "plan", "reason"}`` per draw refused.

    Raises:
        PlanError: ``MAX_DRAWS`` draws in a row outside the limits or envelope (the last one's reason).
    """
    ts = sampling_period
    q = lambda v: round(round(v / ts) * ts, 9)  # noqa: E731  phase durations on the sample grid
    lim, env = params.limits, params.envelope
    side_room = max(lim.max_lateral - params.foot_spacing - 0.01, 0.0)
    sign = lambda: 1.0 if rng.random() < 0.5 else -1.0  # noqa: E731
    last: PlanError | None = None
    for _ in range(MAX_DRAWS):
        fam = family if family is not None else FAMILIES[int(rng.integers(len(FAMILIES)))]
        ss = q(rng.uniform(env.min_single_support, max(1.2, env.min_single_support)))
        ds = q(rng.uniform(env.min_double_support, max(0.3, env.min_double_support)))
        stride = lateral = turn = 0.0
        if fam == "forward_slow":
            stride = rng.uniform(0.1, 0.6) * lim.max_forward
            ss, ds = q(rng.uniform(*SLOW_PHASES[0])), q(rng.uniform(*SLOW_PHASES[1]))
        elif fam == "forward_fast":
            stride = rng.uniform(0.6, 1.0) * lim.max_forward
            ss = q(rng.uniform(env.min_single_support, env.min_single_support + 0.2))
            ds = q(rng.uniform(env.min_double_support, env.min_double_support + 0.1))
        elif fam == "backward":
            stride = -rng.uniform(0.3, 1.0) * lim.max_backward
        elif fam == "sideways":
            lateral = sign() * rng.uniform(0.3, 1.0) * side_room
        elif fam == "turn_in_place":
            turn = sign() * rng.uniform(0.3, 1.0) * lim.max_yaw
        elif fam == "mixed":
            stride = rng.uniform(-0.5 * lim.max_backward, 0.7 * lim.max_forward)
            lateral = sign() * rng.uniform(0.0, 0.5) * side_room * (rng.random() < 0.5)
            turn = sign() * rng.uniform(0.0, 0.7) * lim.max_yaw
        else:
            raise ValueError(f"unknown family {fam!r}; known: {', '.join(FAMILIES)}")
        width = max(params.foot_spacing * rng.uniform(*WIDTH_RANGE), lim.min_lateral)
        # the leading foot lands width + lateral beside the other: inside max_lateral, whatever the
        # width drawn (a sideways draw beyond it was refused and drawn again: 28 in 300 for the G1)
        room = max(lim.max_lateral - width - 1e-4, 0.0)
        lateral = float(np.clip(lateral, -room, room))
        steps = int(rng.integers(4, 11))
        try:
            return plan_walk(
                params, steps, stride, width, turn, lateral, Timing(single_support=ss, double_support=ds), ts
            )
        except PlanError as exc:
            last = exc
            if redraws is not None:
                redraws.append({"family": fam, "stage": "plan", "reason": _reason(exc)})
            continue
    assert last is not None  # MAX_DRAWS > 0 draws, each returned or refused
    raise PlanError(
        f"no valid {family or 'random'} walk in {MAX_DRAWS} draws inside the robot's step limits and envelope;"
        f" the last: {last.message}",
        field=last.field,
    )


def _reason(exc: EngineError) -> str:
    """A short reason of a refused draw, for counting: the error's class and its field or joint."""
    msg = exc.message
    joint = re.search(r"needs (\S+) = ", msg)
    if joint:
        return f"{type(exc).__name__}: joint limit of {joint.group(1)}"
    if isinstance(exc, IKError):
        return f"{type(exc).__name__}: {msg.split(': ', 1)[-1].split(' (')[0][:80]}"
    field = re.sub(r"\[\d+\]", "[k]", exc.field or "")
    return f"{type(exc).__name__}: {field or msg[:80]}"


def make_walk(
    plan: FootstepPlan,
    robot,
    excitation: float = 0.0,
    rng: np.random.Generator | None = None,
    frame: str = DEFAULT_FRAME,
) -> Walk:
    """The cart-table pattern of ``plan`` walked by the IK, with its multi-body ZMP residual.

    Args:
        excitation: RMS of the low-pass perturbation of the ZMP reference [m] (0: the plain
            cart-table pattern with the default preview weights).
        rng: draws of the perturbation and the jerk weight (needed when excitation > 0).
        frame: the walk frame the walk is expressed in.
    """
    return walk_body(robot, *walk_pattern(plan, robot, excitation, rng), frame)


def walk_pattern(
    plan: FootstepPlan, robot, excitation: float = 0.0, rng: np.random.Generator | None = None
) -> tuple[FootstepPlan, Timeline, np.ndarray, np.ndarray]:
    """(plan, timeline, u, X1) of a walk: its (perturbed) cart-table pattern, every random draw made here."""
    return pattern_of(plan, robot, *draw_excitation(plan, excitation, rng))


def draw_excitation(
    plan: FootstepPlan, excitation: float, rng: np.random.Generator | None
) -> tuple[float | None, np.ndarray | None]:
    """The random part of an excited walk: (preview jerk weight r, (N, 2) reference perturbation [m]); (None, None) plain.

    Drawn in the caller, in walk order, so that a walk computed anywhere (engine.batch's
    executors) is the same; r is log-uniform in [1e-7, 1e-5], the perturbation low-pass noise
    (EXCITATION_HZ) of RMS ``excitation``.
    """
    if excitation <= 0:
        return None, None
    if rng is None:
        raise ParameterError("an excited identification walk needs its random generator (rng)", field="rng")
    from scipy.signal import butter, filtfilt  # here, not at import: scipy.signal costs every process ~1 s of CPU

    r = float(10 ** rng.uniform(-7, -5))
    b, a = butter(2, EXCITATION_HZ * 2 * plan.sampling_period)
    noise = filtfilt(b, a, rng.normal(size=(plan.n_samples(), 2)), axis=0)
    return r, noise * (excitation / noise.std())


def pattern_of(
    plan: FootstepPlan, robot, r: float | None = None, perturbation: np.ndarray | None = None
) -> tuple[FootstepPlan, Timeline, np.ndarray, np.ndarray]:
    """(plan, timeline, u, X1): the cart-table pattern of ``plan`` tracking its ZMP reference plus ``perturbation``
    with preview jerk weight ``r`` (None: PreviewOptions' default), from rest (no random draw here)."""
    params = robot.params
    tl = build_timeline(plan, params)
    ref = tl.zmp_reference
    options = PreviewOptions() if r is None else PreviewOptions(r=r)
    if perturbation is not None:
        ref = ref + perturbation
    c0 = tl.zmp_reference[0]
    u, x1, _ = track_from_rest(cart_table_gains(params, plan.sampling_period, options)[1], ref[1:] - c0, c0)
    return plan, tl, u, x1


def walk_body(
    robot, plan: FootstepPlan, tl: Timeline, u: np.ndarray, x1: np.ndarray, frame: str = DEFAULT_FRAME
) -> Walk:
    """The walk of a cart-table pattern: the whole-body IK, its multi-body ZMP and the residual (the costly part)."""
    params = robot.params
    ts = plan.sampling_period
    com = np.column_stack([x1[:, 0], x1[:, 3], np.full(tl.n_samples, params.com_height)])
    # the whole body as the pipeline moves it (with its yaw compensation): the model predicts that motion's ZMP
    ik = solve_ik(
        robot, com, tl.feet, footstep_index=tl.footstep_index, yaw_compensation=YAW_COMPENSATION, sampling_period=ts
    )
    mb = multibody_zmp(robot, ik.q, ts)
    residual = mb.zmp - x1 @ CartTable(params.com_height, ts).C1.T
    weight = np.ones(tl.n_samples)
    weight[:EDGE] = weight[-EDGE:] = 0.0
    return Walk(plan, u, x1, residual, walk_frame(tl, params, frame), weight)


def make_dataset(
    robot,
    n_plans: int,
    seed: int,
    excitation: float = 0.0,
    frame: str = DEFAULT_FRAME,
    progress: Callable[[float, str], None] | None = None,
    workers: int | None = None,
    redraws: list | None = None,
    executor=None,
) -> list[Walk]:
    """``n_plans`` random walks of ``robot`` drawn from ``seed``, the families of FAMILIES in turn.

    ``workers``: processes the walks are computed in (the local pool, engine.batch.executor; None:
    one per core, in a process that may have children), or ``executor`` (a LocalExecutor or a
    RayExecutor); the walks do not depend on either.

    The plans depend on ``seed`` only (not on ``excitation``): the same seed gives the same
    footsteps, plain or excited, as long as no draw is refused. Walk i is of family
    FAMILIES[i % len(FAMILIES)], so any six consecutive walks span the envelope.

    A draw the robot cannot walk (outside its step limits or envelope, or a motion the
    whole-body IK cannot follow within the joint limits) is drawn again from the same
    generator, never fatal, and recorded in ``redraws`` (``{"walk", "family", "stage",
    "reason"}``), up to ``MAX_DRAWS`` for one walk.

    Raises:
        PlanError: ``MAX_DRAWS`` draws of one walk in a row refused (the family, its key and the reasons).
    """
    return make_datasets(robot, [(n_plans, seed, excitation, redraws)], frame, progress, workers, executor)[0]


def make_datasets(
    robot,
    sets: list[tuple[int, int, float, list | None]],
    frame: str = DEFAULT_FRAME,
    progress: Callable[[float, str], None] | None = None,
    workers: int | None = None,
    executor=None,
) -> list[list[Walk]]:
    """Several data sets, ``(n_plans, seed, excitation, redraws)`` each, as :func:`make_dataset` makes them.

    Their walks are computed in one run of a batch executor (engine.batch.executor: the local
    pool, or Ray), the longest first, so that the cores do not wait at the end of one set for
    the next: each set is that of its own make_dataset call (its draws, and its redraws in walk
    order, come from its own generators in the same order, made here; a task carries a plan and
    its excitation's draws, and the workers load the robot once, engine.identification.dataset.WalkContext).

    Args:
        workers: processes of the default executor (engine.batch.executor.LocalExecutor; None: one per core).
        executor: the executor the walks run on (None: LocalExecutor(workers), closed at the end).

    Raises:
        PlanError: a walk drawn MAX_DRAWS times, never walked (make_dataset).
        EngineError: a walk whose worker died or raised (not a draw the robot cannot walk: that one is drawn again).
    """
    from engine.batch.executor import LocalExecutor

    build_ik(robot, YAW_COMPENSATION)  # before any fork: the local pool's workers inherit the solver
    draws = [_Draws(robot, n, seed, excitation, redraws) for n, seed, excitation, redraws in sets]
    ctx = WalkContext(robot_reference(robot), frame, local=robot)
    # every first draw in order, here; the walks (whole-body IK and multi-body ZMP) on the executor's processes
    jobs = [WalkJob((k, i), *d.draw(i)) for k, d in enumerate(draws) for i in range(d.n)]
    jobs.sort(key=lambda j: -j.plan.n_samples())  # longest first: no core idles at the end
    total = max(len(jobs), 1)
    first: dict[tuple[int, int], Walk | tuple] = {}
    own = executor is None
    ex = LocalExecutor(workers) if executor is None else executor
    results = ex.run(ctx, jobs)
    try:
        for done, (key, walk) in enumerate(results, 1):
            if isinstance(walk, tuple) and walk[0] == "died":
                raise EngineError(
                    f"identification walk {key[1]} of data set {key[0]}: {walk[1]}: {walk[2]}", field="workers"
                )
            first[key] = walk
            if progress is not None:
                progress(done / total, f"walk {done}/{total}")
    finally:
        close = getattr(results, "close", None)
        if close is not None:
            close()  # a cancelled identification (progress raised) leaves no walk queued
        if own:
            ex.close()
    out = []
    for k, d in enumerate(draws):
        walks = []
        for i in range(d.n):
            walk = first[(k, i)]
            tries = 1
            while isinstance(walk, tuple):
                # drawn again here, in walk order after every first draw: the data set stays a function of the seed
                d.refused.append({"walk": i, "family": d.family(i), "stage": "whole-body IK", "reason": walk[1]})
                if tries >= MAX_DRAWS:
                    family = d.family(i)
                    reasons = sorted({r["reason"] for r in d.refused if r["walk"] == i})
                    raise PlanError(
                        f"walk {i} ({family}): {MAX_DRAWS} draws in a row cannot be walked ({'; '.join(reasons)});"
                        f" narrow the robot file's {FAMILY_KEYS[family]} or its [envelope]",
                        field=FAMILY_KEYS[family],
                    )
                walk = walk_of(robot, WalkJob((k, i), *d.draw(i)), frame)
                tries += 1
            walks.append(replace(walk, family=d.family(i)))
        out.append(walks)
    return out


@dataclass(frozen=True)
class WalkJob:
    """One identification walk as an executor's task: its plan and its excitation's draws, never its pattern.

    Attributes:
        key: (data set, walk) of make_datasets.
        plan: the footstep plan.
        r: the preview jerk weight (None: the default, a plain walk).
        perturbation: (N, 2) the ZMP reference's perturbation [m], or None.
    """

    key: tuple[int, int]
    plan: FootstepPlan
    r: float | None = None
    perturbation: np.ndarray | None = None


def walk_of(robot, job: WalkJob, frame: str = DEFAULT_FRAME) -> Walk | tuple:
    """The walk of ``job``, or ``("refused", reason)`` when the robot cannot walk it (a plain tuple crosses processes)."""
    try:
        return walk_body(robot, *pattern_of(job.plan, robot, job.r, job.perturbation), frame)
    except (IKError, PlanError) as exc:
        return ("refused", _reason(exc))


def robot_reference(robot) -> str:
    """What loads ``robot`` again in another process: its name if built in, else its robot file's path."""
    source = getattr(robot, "source", "builtin")
    return str(getattr(robot, "name", "")) if source == "builtin" else str(source)


@dataclass(frozen=True)
class WalkContext:
    """The identification's context of an executor (engine.batch.executor.WorkContext), sent once per worker.

    Attributes:
        robot: the robot's name or robot file (robot_reference), loaded once by each worker.
        frame: the walk frame the walks are expressed in.
        local: the caller's robot, used by workers forked from it or running in it (never pickled: a
            Ray actor loads ``robot``).
    """

    robot: str
    frame: str = DEFAULT_FRAME
    local: Any = field(default=None, compare=False)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "local": None}

    def worker(self) -> "WalkWorker":
        return WalkWorker(self)

    def failed(self, job: WalkJob, error: tuple) -> tuple:
        return job.key, ("died", error[0], error[1])


class WalkWorker:
    """Computes identification walks in one process: the robot and its IK solver loaded once."""

    def __init__(self, ctx: WalkContext) -> None:
        from engine.robots.registry import load_robot

        self.frame = ctx.frame
        self.robot = ctx.local if ctx.local is not None else load_robot(ctx.robot)
        build_ik(self.robot, YAW_COMPENSATION)

    def run(self, job: WalkJob) -> tuple[tuple[int, int], Walk | tuple]:
        return job.key, walk_of(self.robot, job, self.frame)


class _Draws:
    """The random draws of one data set: its plans' and its noise's generators, drawn from in order."""

    def __init__(self, robot, n: int, seed: int, excitation: float, redraws: list | None) -> None:
        self.robot, self.n, self.excitation = robot, n, excitation
        self.plans = np.random.default_rng([seed, 0])
        self.noise = np.random.default_rng([seed, 1])
        self.refused = redraws if redraws is not None else []

    @staticmethod
    def family(i: int) -> str:
        return FAMILIES[i % len(FAMILIES)]

    def draw(self, i: int) -> tuple[FootstepPlan, float | None, np.ndarray | None]:
        """Walk i's next draw: (plan, r, perturbation) (its refused plans recorded)."""
        mark = len(self.refused)
        plan = random_plan(self.plans, self.robot.params, family=self.family(i), redraws=self.refused)
        for r in self.refused[mark:]:
            r["walk"] = i
        return (plan, *draw_excitation(plan, self.excitation, self.noise))
