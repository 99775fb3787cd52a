"""Why online1's two-term tangent (issue 17) diverges, and how it compares: measured, not argued.

Two measurements on TALOS's 10-step walk (0.8 / 0.2 s, Ts = 5 ms), per shipped model class:

1. **The linearisation map.** With the tangent, u* is set from the last input at every
   linearisation, so u_{k-1} -> u_k is a map through the LQ preview of the linearised system.
   Its Jacobian d u_k / d u* (central differences on a copy of the stepper, the state and the
   window fixed) is printed along the walk with its eigenvalues, with u* = u_{k-1}
   (``u_star_step`` 1, the plain tangent) until the divergence; with the default step s the
   relevant eigenvalue is 1 - s + s lambda. Each linearised system's own LQ is also checked:
   the spectral radius of A - B K and the Riccati residual (eq. 24).
2. **Each linear model's prediction over the preview horizon.** Along online1's own (paper)
   pattern, at every 20th sample k the second block is linearised both ways around
   (u~_{k-1}, X1~_{k-1}) and driven by the pattern's actual inputs over the next N_L samples;
   the error of its ZMP correction C2 X2 against the quadratic block's (eq. 9) is reported at
   1, 20 and N_L samples ahead (max over the linearisation points). The preview plans with
   that model over the whole horizon.

    ./dev run python bench/bench_tangent.py [--classes feet_input,paper_walk_frame,paper] [--every 20]
"""

from __future__ import annotations

import argparse
import copy
import os

import numpy as np
from common import TIMING

from engine.control import lti
from engine.engines.base import Stepper
from engine.engines.quadratic_base import FrameRows
from engine.errors import DivergenceError
from engine.engines import get_engine
from engine.engines.online1 import linearised_system
from engine.generate import make_stepper
from engine.models.quadratic import kron_input
from engine.models.store import MODEL_CLASSES, ModelStore
from engine.models.walk_frame import walk_frame
from engine.planning.footsteps import plan_walk
from engine.planning.timeline import build_timeline
from engine.robots.registry import load_robot
from engine.streaming import OnlineSession

STORE = ModelStore(None)  # the shipped models only


def _clean_copy(st):
    c = type(st).__new__(type(st))
    c.__dict__.update(copy.deepcopy({k: v for k, v in st.__dict__.items() if k not in ("step", "steps", "_linearise")}))
    return c


def divergence_sample(robot, plan, cls: str) -> int | None:
    """The sample at which the plain tangent (u_star_step 1) diverges, or None."""
    opts = {"linearisation": "tangent", "u_star_step": 1.0}
    s = OnlineSession(
        plan,
        robot.params,
        make_stepper("online1", robot.params, plan.sampling_period, opts, models=STORE, model_class=cls),
    )
    try:
        while not s.done:
            s.next_chunk(100)
    except DivergenceError as e:
        return int(e.evidence()["sample"])
    return None


def linearisation_map(robot, plan, cls: str, every: int, late: int) -> list[str]:
    """Table 1: d u_k / d u* along the plain tangent's walk (u_star_step 1), to its divergence."""
    st = make_stepper(
        "online1",
        robot.params,
        plan.sampling_period,
        {"linearisation": "tangent", "u_star_step": 1.0},
        models=STORE,
        model_class=cls,
    )
    kind = type(st)
    rows: list[tuple] = []
    lq: list[tuple[float, float]] = []
    linearise = st._linearise

    def watched(xl, heading):
        linearise(xl, heading)
        g = st._ctl.gains
        lq.append((float(np.abs(np.linalg.eigvals(g.closed_loop)).max()), g.riccati_residual()))

    def u_of(snap, w, f, u_star):
        c = _clean_copy(snap)
        c._u_last, c._star = np.array(u_star, dtype=float), None  # a linearisation at u* now
        return kind.step(c, w, f)[0]

    def step(w, f=None):
        k = st._k + 1
        if k % every == 0 or k >= late:
            snap = _clean_copy(st)
            u0, h = st._u_last.copy(), 1e-3
            S = np.zeros((2, 2))
            for j in range(2):
                d = np.zeros(2)
                d[j] = h
                S[:, j] = (u_of(snap, w, f, u0 + d) - u_of(snap, w, f, u0 - d)) / (2 * h)
            lam = np.linalg.eigvals(S)
            rows.append((k, lam[np.argmax(np.abs(lam))], float(np.linalg.norm(u0))))
        return kind.step(st, w, f)

    st._linearise = watched  # type: ignore[method-assign]
    st.step = step  # type: ignore[method-assign]
    st.steps = lambda r, f, c: Stepper.steps(st, r, f, c)  # type: ignore[method-assign]
    s = OnlineSession(plan, robot.params, st)
    end = "walked to the end"
    try:
        while not s.done:
            s.next_chunk(100)
    except DivergenceError as e:
        end = f"DivergenceError at sample {e.evidence()['sample']}"
    rho = [r[0] for r in lq]
    res = [r[1] for r in lq]
    out = [
        f"\n**{cls}**, u_star_step 1: {end}; {len(lq)} linearisations, each LQ stable: spectral radius of A - B K"
        f" {min(rho):.4f} .. {max(rho):.4f}, Riccati residual at most {max(res):.1e}\n",
        "| sample k | |u_(k-1)| [m/s^3] | largest eigenvalue of d u_k / d u* | its image with u_star_step 0.5 |",
        "|---|---|---|---|",
    ]
    for k, lam, un in rows:
        half = 0.5 + 0.5 * lam
        fmt = lambda z: f"{z.real:.3f}" if abs(z.imag) < 1e-9 else f"{z.real:.3f}{z.imag:+.3f}j"  # noqa: E731
        out.append(f"| {k} | {un:.3g} | {fmt(lam)} (|{abs(lam):.3f}|) | {fmt(half)} (|{abs(half):.3f}|) |")
    return out


def prediction_error(robot, plan, cls: str, every: int) -> list[str]:
    """Table 2: each linearisation's ZMP-correction prediction error over the preview horizon."""
    model = STORE.require(robot.name, plan.sampling_period, robot.params.com_height, cls).model
    tl = build_timeline(plan, robot.params)
    out1 = get_engine("online1").solve(tl, robot.params, {"linearisation": "paper"}, model=model)
    frame = None if model.frame is None else walk_frame(tl, robot.params, model.frame)
    n = tl.n_samples
    u, x1 = out1.u, out1.x1  # world
    rows = FrameRows(frame, np.zeros(2), n)
    ul = u if rows.world else (rows.Rt @ u[:, :, None])[:, :, 0]  # u~
    xl = rows.local_states(x1)  # X1~ (the frame's origin taken off; the world: X1 itself)
    h = 320
    rec = lti.Recursion(model.A2, model.B2)
    worst = {"paper": np.zeros(3), "tangent": np.zeros(3)}
    scale = 0.0
    for k in range(2, n - h, every):
        seg = slice(k, k + h)
        w_true = kron_input(ul[seg], xl[seg])
        star_u, star_x = ul[k - 1], xl[k - 1]
        w_paper = kron_input(ul[seg], np.repeat(star_x[None, :], h, axis=0))
        w_tan = w_paper + kron_input(np.repeat(star_u[None, :], h, axis=0), xl[seg] - star_x)
        for name, w in (("paper", w_paper), ("tangent", w_tan)):
            err = np.linalg.norm(rec.run(w - w_true, np.zeros(model.n2)) @ model.C2.T, axis=1)
            worst[name] = np.maximum(worst[name], [err[0], err[:20].max(), err.max()])
        scale = max(scale, float(np.linalg.norm(rec.run(w_true, np.zeros(model.n2)) @ model.C2.T, axis=1).max()))
    out = [
        f"\n**{cls}**: the input-driven part of the ZMP correction reaches {scale * 1e3:.1f} mm over a horizon;"
        " its prediction error by each linear model, max over the linearisation points [mm]\n",
        "| linearisation | 1 sample ahead | 20 samples (0.1 s) | N_L = 320 samples (1.6 s) |",
        "|---|---|---|---|",
    ]
    for name, w in worst.items():
        out.append(f"| {name} | {w[0] * 1e3:.3f} | {w[1] * 1e3:.3f} | {w[2] * 1e3:.2f} |")
    return out


def stabilisability(robot, cls: str) -> str:
    """The linearised systems' slow modes: how controllable (PBH) each is, paper and tangent alike."""
    model = STORE.require(robot.name, 0.005, robot.params.com_height, cls).model
    x1 = np.array([0.02, 0.1, 0.3, 0.09, 0.05, -0.5])  # a walk-frame state of mid-step [m, m/s, m/s^2]
    parts = []
    for name, u_star in (("paper", None), ("tangent", np.array([2.0, 2.0]))):
        A, B, _ = linearised_system(model, x1, 0.0, u_star)
        worst = np.inf
        for lam in np.linalg.eigvals(A):
            if abs(lam) > 0.995 and abs(lam - 1.0) > 1e-9:  # A2's slow modes (the cart-table's are at 1)
                sv = np.linalg.svd(np.hstack([A - lam * np.eye(A.shape[0]), B]), compute_uv=False)
                worst = min(worst, sv[-1] / sv[0])
        parts.append(f"{name} {worst:.1e}" if np.isfinite(worst) else f"{name}: none")
    rho = np.abs(np.linalg.eigvals(model.A2)).max()
    return (
        f"\n**{cls}**: A2's spectral radius {rho:.6f}; smallest PBH ratio s_min / s_max of [A - lambda I, B] over"
        f" its modes with |lambda| > 0.995 (X1~ mid-step, u* = (2, 2) m/s^3): {', '.join(parts)}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", default=",".join(reversed(MODEL_CLASSES)))
    ap.add_argument("--every", type=int, default=20, help="samples between two Jacobians / linearisation points")
    args = ap.parse_args()
    robot = load_robot("talos")
    plan = plan_walk(robot.params, timing=TIMING, steps=10, stride=0.2)
    out = [
        f"`./dev run python bench/bench_tangent.py --classes {args.classes} --every {args.every}`"
        f" (TALOS, 10-step walk; load average {os.getloadavg()[0]:.1f} at its start)."
    ]
    for cls in args.classes.split(","):
        out.append(stabilisability(robot, cls))
        end = divergence_sample(robot, plan, cls)  # every sample's Jacobian over the last 12 before it
        out += linearisation_map(robot, plan, cls, args.every, late=10**9 if end is None else end - 12)
        out += prediction_error(robot, plan, cls, args.every)
    print("\n".join(out))


if __name__ == "__main__":
    main()
