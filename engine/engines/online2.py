"""On-line walking pattern generation II (paper III-C, eq. 25-27).

1. Preview control of the cart-table alone (eq. 25): the input u_k, the cart state X1bar_k.
2. The quadratic system (eq. 9) driven by that input gives the ZMP the robot would have; its
   difference from the cart-table's is the second block's correction (eq. 26):
       d_k = (C1 X1_k + C2 X2_k) - C1 X1bar_k = C2 X2_k   (X1 = X1bar: same input, same block 1).
3. A second preview pass on the cart-table (eq. 27) makes the cart-table ZMP of the variation
   Delta u follow **-d** (the paper writes the reference of that pass as Delta p_ref = d;
   following +d would add the correction twice): the quadratic ZMP of u + Delta u is then
   C1 X1(u) + C1 X1(Delta u) + d' ~ p_ref - d + d' ~ p_ref, d' being the correction under the new input.

``passes`` > 1 repeats step 2-3 on the corrected input, u_{j+1} = track(p_ref - d(u_j)), which is
the paper's algorithm for passes = 1 (by the linearity of the tracker) and shrinks the
residual d' - d further when the correction depends strongly on the input.

**The default is two passes, not the paper's one.** The model ZMP of the last pass J is

    C1 X1(u_J) + d(u_J) - p_ref = [C1 X1(u_J) - (p_ref - d(u_{J-1}))] + [d(u_J) - d(u_{J-1})]:

the cart-table's tracking of its reference plus the change of the correction under the
corrected input, which one pass leaves whole. It grows with the walking speed: on the
envelope's fast forward walks (10 x 0.3 m at 0.6 s / 0.1 s, where the correction swings
88 mm) one pass leaves 12.8 mm of it on TALOS and 9.7 mm on HRP-4C, and the multi-body ZMP
errs 16.0 / 17.2 mm, over issue 11's 15 mm; a second pass, the same iteration once more
(the fixed point u = track(p_ref - d(u)) is what the paper's pass approximates), leaves
4.7 / 3.5 mm (multi-body 11.8 / 10.6 mm). It costs one more pass over every sample, a
preview window later (the stepper's look-ahead grows from 3.2 s to 4.8 s with the default
1.6 s horizon): streamed with the session's set-up, 11.3 us/sample of CPU on a 10-step walk,
what one pass cost before the stepper's blocks were made cheaper (docs/results.md,
"envelope-online2"). ``passes = 1`` is the paper's variant, kept as an option.

Look-ahead: a pass needs the previous pass's corrections over its own preview window, so the
engine sees the reference (passes + 1)(N_L - 1) + 1 samples ahead; with the default 1.6 s
preview, 4.8 s (the paper's one correction pass: 3.2 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from engine.control import lti
from engine.control.preview import gain_pairs, window_feedforward
from engine.control.window import SlidingWindow
from engine.engines.base import EngineOutput, OnlineEngine, ProgressCallback, Stepper
from engine.engines.cart_table import PreviewOptions, cart_table_gains, track_from_rest
from engine.engines.options import option
from engine.engines.quadratic_base import FrameRows, SecondBlockStepper, frame_of
from engine.models.quadratic import QuadraticSystem
from engine.models.walk_frame import WalkFrame
from engine.planning.timeline import Timeline
from engine.robots.params import RobotParameters

MAX_PASSES = 5
# the most samples a pass advances in one block: the products of a longer block's rows cross OpenBLAS's
# threshold for threads, which on a loaded machine cost 30 times the product (a (739, 23) by (23, 6) complex
# product: 1.3 ms of CPU against 44 us on one thread; the first block of a stream is (passes + 1)(N_L - 1) long)
BLOCK_MAX = 256
FORGET_EVERY = 32  # samples between two trims of what the passes keep for a rewind (a trim costs a few calls)


@dataclass(frozen=True)
class Online2Options(PreviewOptions):
    """The preview weights and horizon of both passes, and the number of correction passes.

    Attributes:
        passes: correction passes after the first (default 2, within 15 mm at the envelope's fast corner; the paper's: 1).
    """

    # the cart-table's 1e-6 leaves the model ZMP 13 mm off the reference through TALOS's 0.1 s double
    # supports, where the model's correction swings 36 mm (the torso's roll momentum); 1e-7: 3.8 mm (docs/results.md, envelope)
    r: float = option(1e-7, lo=1e-15, hi=1e6, unit="s^6/m^2")

    # two, not the paper's one (module docstring): the paper's pass leaves d(u_1) - d(u_0), 12.8 / 9.7 mm of model-ZMP
    # tracking on TALOS's / HRP-4C's fast forward walks (multi-body 16.0 / 17.2 mm, over issue 11's 15); two 4.7 / 3.5 mm
    # (11.8 / 10.6 mm), the stepping one pass more (docs/results.md, "envelope-online2")
    passes: int = option(2, lo=1, hi=MAX_PASSES, integer=True)

    def lookahead(self, ts: float) -> int:
        """Samples of reference the engine reads at every step."""
        return (self.passes + 1) * (self.horizon_samples(ts) - 1) + 1


class Online2Engine(OnlineEngine):
    """Preview control of the cart-table with the quadratic system's correction cancelled."""

    name = "online2"
    options_type = Online2Options
    needs_model = True

    def _solve(
        self,
        timeline: Timeline,
        robot: RobotParameters,
        options: Online2Options,
        model: QuadraticSystem,
        progress: ProgressCallback | None,
    ) -> EngineOutput:
        ts = timeline.plan.sampling_period
        _, gains = cart_table_gains(robot, ts, options)
        frame = frame_of(model, timeline, robot)
        ref = timeline.zmp_reference
        c0 = ref[0]
        target = ref[1:] - c0
        rms = lambda z: float(np.sqrt(np.mean(np.sum((z - ref) ** 2, axis=1))))  # noqa: E731
        for j in range(options.passes + 1):
            u, x1, _ = track_from_rest(gains, target, c0)
            _, corr = model.correction(u, x1, frame)
            zmp = x1 @ model.cart_table.C1.T + corr
            if j == 0:
                first_error = rms(zmp)
            target = ref[1:] - c0 - corr[1:]
        info = dict(
            passes=options.passes,
            lookahead_seconds=options.lookahead(ts) * ts,
            first_pass_zmp_error_rms=first_error,
            zmp_error_rms_model=rms(zmp),
        )
        return EngineOutput(u=u, x1=x1, zmp=zmp, info=info)

    def _stepper(
        self, robot: RobotParameters, ts: float, options: Online2Options, model: QuadraticSystem
    ) -> "Online2Stepper":
        return Online2Stepper(model, robot, ts, options)


@dataclass(frozen=True)
class _Loops:
    """What every pass's block of samples runs: the cart-table's closed loop and the second block (with E2).

    Attributes:
        closed: x_k = (A - B K) x_{k-1} + B v_k.
        second: X2_k = A2 X2_{k-1} + [B2 | E2] (w_k, s_k).
        C2: (2, n2) output of the second block (frame).
        feet: whether the model has a feet input (E2).
    """

    closed: lti.BlockRecursion
    second: lti.BlockRecursion
    C2: np.ndarray
    feet: bool


class _Pass:
    """One preview pass of the stepper: eq. 22 on the cart-table (relative to c0), the quadratic
    simulation of its pattern, the next pass's reference p_ref - d it leaves (``targets``), and
    the states to rewind to.

    Eq. 22 with the window in the world: sum_i f_i (w - c0)_{k-1+i} = F . w - F . c0, F . c0
    computed once; w is p_ref for the first pass, the previous pass's p_ref - d for the others.
    With the cart-table's update, one product gives both:

        (u_k, x_k) = [[F, -K], [B F, A - B K]] (w, x_{k-1}) - (F . c0, B F . c0).

    The states (X1 - c0, X2) of samples ``state_first`` .. ``last`` are kept in one window, a row
    a sample (a block appends its rows at once; forgetting and rewinding move its ends), for a
    rewind to the last output sample.
    """

    def __init__(self, gains, model: QuadraticSystem, capacity: int, c0: np.ndarray) -> None:
        n_l = gains.horizon
        fT = gains.f.transpose(1, 0, 2).reshape(gains.f.shape[1], -1)  # (2, 2 N_L)
        A, B, K = gains.A, gains.B, gains.K
        self.M = np.block([[fT, -K], [B @ fT, A - B @ K]])
        fc0 = fT @ np.tile(c0, n_l)
        self.const = np.concatenate([fc0, B @ fc0])
        self.fT, self.fc0, self.K, self.KT, self.f = fT, fc0, K, K.T, gains.f
        self.pairs = gain_pairs(gains.f)
        self.x = np.zeros(6)  # X1 - c0
        self.block = SecondBlockStepper(model, c0)
        self.c0 = np.asarray(c0, dtype=float).copy()
        self.n2 = model.n2
        self.targets = SlidingWindow(2, capacity)  # p_ref - d of samples first, first + 1, ... (world)
        self.first = 1
        self.last = 0  # last sample computed
        self.last_target = np.zeros(2)
        self.states = SlidingWindow(6 + self.n2, capacity)  # (X1 - c0, X2) of samples state_first .. last
        self.states.push(np.zeros(6 + self.n2))  # sample 0: at rest
        self.state_first = 0

    def advance(
        self, win: np.ndarray, origin, heading: float, feet, ref: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """One sample: u_k (eq. 22 on the window) and the correction d_k; leaves ref - d_k for the next pass."""
        y = self.M @ np.concatenate((win.ravel(), self.x)) - self.const
        u, self.x = y[:2], y[2:]
        corr = self.block.step(u, self.x, origin, heading, feet)
        if ref is not None:
            self.last_target = ref - corr
            self.targets.push(self.last_target)
        self.last += 1
        self.states.push(np.concatenate((self.x, self.block.state)))
        return u, corr

    def hold(self, n: int) -> None:
        """``n`` samples past the plan's end: the batch holds the reference and a pass's last correction."""
        self.targets.push_rows(np.repeat(self.last_target[None, :], n, axis=0))
        self.states.push_rows(np.repeat(self.states.view()[-1:], n, axis=0))
        self.last += n

    def advance_block(
        self,
        src: np.ndarray,
        loops: "_Loops",
        frame: WalkFrame | None,
        ref: np.ndarray | None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``advance`` over S consecutive samples at once: (u (S, 2), X1 - c0 (S, 6), correction (S, 2)).

        ``src`` (S + N_L - 1, 2) are the rows the samples' preview windows read (sample i's window:
        rows i .. i + N_L - 1; engine.control.preview.window_feedforward), ``frame`` their walk frame (None: the world) and ``ref`` their
        reference (None for the last pass). The closed loop x_k = (A - B K) x_{k-1} + B v_k and the
        second block X2_k = A2 X2_{k-1} + B2 (u~_k (x) X1~_k) + E2 s_k are linear recursions once
        the feedforward v, resp. the first block's (u, X1), are known: engine.control.lti runs them
        in C, mode by mode (the batch's own simulation).
        """
        v = window_feedforward(self.f, src, pairs=self.pairs) - self.fc0
        xs = loops.closed.run(v, self.x)
        us = v.copy()  # u_k = v_k - K x_{k-1}
        us[0] -= self.K @ self.x
        us[1:] -= xs[:-1] @ self.KT
        rows = FrameRows(frame, self.c0, xs.shape[0])
        if loops.feet:
            assert frame is not None and frame.feet_input is not None  # a model with E2 has a walk frame
            w = np.empty((xs.shape[0], 12 + frame.feet_input.shape[1]))  # (u~ (x) X1~, s_k): no hstack's dispatch
            w[:, :12] = rows.input(us, xs)
            w[:, 12:] = frame.feet_input
        else:
            w = rows.input(us, xs)
        x2 = loops.second.run(w, self.block.state)
        corr = rows.to_world(x2 @ loops.C2.T)
        if ref is not None:
            targets = ref - corr
            self.targets.push_rows(targets)
            self.last_target = targets[-1]
        self.states.push_columns(xs, x2)
        self.x, self.block.state = xs[-1], x2[-1]
        self.last += xs.shape[0]
        return us, xs, corr

    def forget_before(self, sample: int) -> None:
        """Keep what a rewind to ``sample`` needs: the state of ``sample`` and the later corrections."""
        n = min(sample + 1 - self.first, len(self.targets))
        if n > 0:
            self.targets.drop_first(n)
            self.first += n
        n = min(sample, self.last) - self.state_first
        if n > 0:
            self.states.drop_first(n)
            self.state_first += n

    def rewind(self, sample: int) -> None:
        """Back to the state just after ``sample`` (kept in the states)."""
        if sample >= self.last:
            return
        self.states.drop_last(self.last - sample)
        row = self.states.view()[-1]
        self.x, self.block.state = row[:6].copy(), row[6:].copy()  # copies: the window's rows move
        self.last = sample
        self.targets.drop_last(self.first + len(self.targets) - 1 - sample)


class Online2Stepper(Stepper):
    """The engine run sample by sample, with the reference and walk frame previewed ahead.

    Pass j runs (passes - j)(N_L - 1) samples ahead of the output: a pass's preview window
    needs the corrections of the previous pass's pattern that far ahead. ``reset(c0)`` puts
    the cart at rest at c0; ``step(window, frame)`` takes p_ref_k .. p_ref_{k+H-1} (world,
    H = ``horizon``; shorter near the end of the plan) and the walk frame of the same
    samples, and returns (u_k, X1_k, p_k) of the last pass, p_k the quadratic system's ZMP.
    Past the plan's end, as in the batch, the reference and every pass's correction are
    held at their last values. ``rewind()`` forgets what was computed ahead of the last
    output sample (the plan changed there).
    """

    def __init__(self, model: QuadraticSystem, robot: RobotParameters, ts: float, options: Online2Options) -> None:
        self.model = model
        self.frame_kind = model.frame
        self.passes = options.passes
        self.n_l = options.horizon_samples(ts)
        self.horizon = options.lookahead(ts)
        self._gains = cart_table_gains(robot, ts, options)[1]
        self._C1 = model.cart_table.C1  # the model's zc (within the store's tolerance of the robot's)
        g = self._gains
        E2 = model.E2
        self._loops = _Loops(
            lti.block_recursion(g.closed_loop, g.B),
            lti.block_recursion(model.A2, model.B2 if E2 is None else np.hstack([model.B2, E2])),
            model.C2,
            E2 is not None,
        )
        self.reset(np.zeros(2))

    def reset(self, c0: np.ndarray) -> None:
        self._c0 = np.asarray(c0, dtype=float).copy()
        self._c0_state = np.array([self._c0[0], 0.0, 0.0, self._c0[1], 0.0, 0.0])
        self._passes = [
            _Pass(self._gains, self.model, self.horizon + self.n_l + FORGET_EVERY, self._c0)
            for _ in range(self.passes + 1)
        ]
        self._k = 0  # last output sample

    def rewind(self) -> None:
        for p in self._passes:
            p.rewind(self._k)

    def step(self, window: np.ndarray, frame=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self._k + 1
        ref = np.asarray(window, dtype=float)  # world: each pass takes c0 off its feedforward
        end = k + ref.shape[0] - 1  # last sample of the plan, when the window is cut short
        held = ref.shape[0] < self.horizon
        n_l = self.n_l
        feet_in = None if frame is None else frame.feet_input
        out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        for j, ps in enumerate(self._passes):
            target = k + (self.passes - j) * (n_l - 1)
            prev = self._passes[j - 1] if j > 0 else None
            last_pass = j == self.passes
            while ps.last < target:
                s = ps.last + 1
                if held and s > end:
                    ps.hold(1)
                    continue
                r = s - k
                if prev is None:
                    win = ref[r : r + n_l]
                    if win.shape[0] < n_l:
                        win = np.vstack([win, np.repeat(ref[-1:], n_l - win.shape[0], axis=0)])
                else:
                    i0 = s - prev.first
                    win = prev.targets.view()[i0 : i0 + n_l]
                row = None if last_pass else ref[r]
                if frame is None:
                    u, corr = ps.advance(win, None, 0.0, None, row)
                else:
                    u, corr = ps.advance(
                        win, frame.origin[r], frame.heading[r], None if feet_in is None else feet_in[r], row
                    )
                if last_pass:
                    x1 = ps.x + self._c0_state
                    out = (u, x1, self._C1 @ x1 + corr)  # C1 X1 + R C2 X2 (eq. 9)
        if k % FORGET_EVERY == 0:
            for ps in self._passes:
                ps.forget_before(k)
        self._k = k
        assert out is not None  # the last pass always reaches sample k (its target)
        return out

    def steps(self, reference: np.ndarray, frame=None, count: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``count`` steps at once (Stepper.steps): every pass advances over its block of samples
        in a few vectorised operations (_Pass.advance_block) instead of one call per sample, at most
        BLOCK_MAX samples a block (the stream's first chunk has a pass (passes + 1)(N_L - 1) long).

        The same recursions as ``step``, in the batch's arithmetic (engine.control.lti): the samples
        agree with ``step``'s to rounding.
        """
        k = self._k + 1
        k_end = k + count - 1
        ref = np.asarray(reference, dtype=float)
        end = k + ref.shape[0] - 1  # last sample of the plan, when the reference is cut short
        held = ref.shape[0] < count + self.horizon - 1
        n_l = self.n_l
        out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        for j, ps in enumerate(self._passes):
            target = k_end + (self.passes - j) * (n_l - 1)
            prev = self._passes[j - 1] if j > 0 else None
            last_pass = j == self.passes
            s0, s1 = ps.last + 1, min(target, end) if held else target
            if s1 >= s0:
                r0, r1 = s0 - k, s1 - k  # rows of the reference
                if prev is None:
                    src = ref[r0 : r1 + n_l]
                    if src.shape[0] < r1 - r0 + n_l:  # past the plan's end the window repeats its last row
                        src = np.vstack([src, np.repeat(ref[-1:], r1 - r0 + n_l - src.shape[0], axis=0)])
                else:
                    i0 = s0 - prev.first
                    src = prev.targets.view()[i0 : i0 + r1 - r0 + n_l]
                parts = []
                for a in range(r0, r1 + 1, BLOCK_MAX):  # rows a .. b of the reference
                    b = min(a + BLOCK_MAX - 1, r1)
                    parts.append(
                        ps.advance_block(
                            src[a - r0 : b - r0 + n_l],
                            self._loops,
                            None if frame is None else frame[a : b + 1],
                            None if last_pass else ref[a : b + 1],
                        )
                    )
                if last_pass:
                    us, xs, corr = parts[0] if len(parts) == 1 else (np.concatenate(q) for q in zip(*parts))
                    x1 = xs + self._c0_state
                    out = (us, x1, x1 @ self._C1.T + corr)  # C1 X1 + R C2 X2 (eq. 9)
            if held and target > ps.last:
                ps.hold(target - ps.last)
        for ps in self._passes:
            ps.forget_before(k_end)
        self._k = k_end
        assert out is not None  # the last pass always reaches sample k_end (within the plan)
        return out
