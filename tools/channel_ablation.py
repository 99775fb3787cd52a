"""Which extra feet-input channels the fast forward walks need: candidate channels fitted and judged on held-out walks.

    nice ./dev run python tools/channel_ablation.py [--robot talos] [--plans 36] [--variants none pm vvx ...]

One data set (``--plans`` excited fit walks of seed 0, a quarter as many plain held-out walks of
the held-out seed, engine.identification.run's; and bench/bench_envelope.py's seven 10-step plans
as plain cart-table walks), then per variant the feet_input class is fitted on the fit walks
with the candidate channels appended to the shipped feet input *without* the legs' velocity
products (channels 0-8: the swing feet and the plan's CoM), and reported: the held-out RMS ratio
overall and per family, and the largest error along each bench plan's cart-table pattern beside
the cart-table's (what bench_envelope's model_check measures).

Candidates, per foot in the walk frame and summed over both feet (d = r_f - c*, the foot
relative to the plan's cart-table CoM; z_f the foot's height above its lowest):

* ``pm``: the point-mass moment arms left out of s_k: z_f a~_fx, z_f a~_fy, c~*_x a_fz, c~*_y a_fz,
  c*'_x v_fz, c*'_y v_fz;
* ``vvx``: d'_x^2 and d'_x v_fz (the shipped channels 9-10);
* ``vvy``: d'_y^2 and d'_y v_fz;
* ``vvz``: v_fz^2.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from bench_envelope import families  # noqa: E402
from common import bench_robot  # noqa: E402

import engine.models.quadratic as quadratic  # noqa: E402
from engine.identification.dataset import make_dataset, make_walk  # noqa: E402
from engine.identification.fit import evaluate, fit_second_block  # noqa: E402
from engine.identification.run import EXCITATION, HELD_OUT_SEED_OFFSET  # noqa: E402
from engine.models.walk_frame import N_PLAN_COM_INPUT, WalkFrame, feet_input, plan_com  # noqa: E402
from engine.planning.footsteps import plan_walk  # noqa: E402
from engine.planning.timeline import build_timeline  # noqa: E402


def candidates(walk, params) -> dict[str, list[np.ndarray]]:
    """Every candidate channel of ``walk`` (module docstring), by name."""
    tl = build_timeline(walk.plan, params)
    fr, ts = walk.frame, walk.plan.sampling_period
    cl = fr.to_local_state(plan_com(tl, params))  # (x, x', x'', y, y', y'') relative to the frame's origin
    out: dict[str, list[np.ndarray]] = {"pm": [], "vvx": [], "vvy": [], "vvz": []}
    for side in ("left", "right"):
        pos = tl.feet[side][:, :3]
        vel = np.gradient(pos, ts, axis=0)
        acc = np.gradient(vel, ts, axis=0)
        vl, al = fr.to_local_vector(vel[:, :2]), fr.to_local_vector(acc[:, :2])
        z, vz, az = pos[:, 2] - pos[:, 2].min(), vel[:, 2], acc[:, 2]
        dvx, dvy = vl[:, 0] - cl[:, 1], vl[:, 1] - cl[:, 4]
        new = {
            "pm": [z * al[:, 0], z * al[:, 1], cl[:, 0] * az, cl[:, 3] * az, cl[:, 1] * vz, cl[:, 4] * vz],
            "vvx": [dvx * dvx, dvx * vz],
            "vvy": [dvy * dvy, dvy * vz],
            "vvz": [vz * vz],
        }
        for k, cols in new.items():
            if out[k]:
                out[k] = [a + b for a, b in zip(out[k], cols)]
            else:
                out[k] = cols
    return out


def with_channels(walks, params, names: list[str]):
    """The walks with their feet input = channels 0-8 and the named candidates."""
    done = []
    for w in walks:
        tl = build_timeline(w.plan, params)
        base = feet_input(tl, w.frame, plan_com(tl, params))[:, :N_PLAN_COM_INPUT]
        cand = candidates(w, params)
        extra = [c for n in names for c in cand[n]]
        s = np.column_stack([base, *extra]) if extra else base
        done.append(replace(w, frame=WalkFrame(w.frame.origin, w.frame.heading, s)))
    return done


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="talos")
    ap.add_argument("--plans", type=int, default=36)
    ap.add_argument("--variants", nargs="*", default=["none", "pm", "vvx", "vvx+vvy", "vvx+pm", "vvz"])
    args = ap.parse_args()
    robot = bench_robot(args.robot)
    params = robot.params
    t0 = time.perf_counter()
    fit = make_dataset(robot, args.plans, 0, EXCITATION, workers=1)
    held = make_dataset(robot, max(12, args.plans // 4), HELD_OUT_SEED_OFFSET, 0.0, workers=1)
    bench = {
        fam: make_walk(plan_walk(params, timing=timing, **cmd), robot)
        for fam, (cmd, timing) in families(params).items()
    }
    print(f"data: {len(fit)} fit walks, {len(held)} held-out, {time.perf_counter() - t0:.0f} s", flush=True)
    for variant in args.variants:
        names = [] if variant == "none" else variant.split("+")
        fw = with_channels(fit, params, names)
        width = fw[0].frame.feet_input.shape[1]
        quadratic.N_FEET_INPUT = width  # the model class's width, for this experiment only (this process)
        f = fit_second_block([w for i, w in enumerate(fw) if i % 5], fw[::5], params.com_height, workers=1)
        hw = with_channels(held, params, names)
        by_fam = {
            fam: evaluate(f.model, [w for w in hw if w.family == fam])["ratio_rms"]
            for fam in sorted({w.family for w in hw})
        }
        line = []
        for fam, w in bench.items():
            (w2,) = with_channels([w], params, names)
            _, corr = f.model.correction(w2.u, w2.x1, w2.frame)
            sel = w2.weight > 0
            e = np.linalg.norm((w2.residual - corr)[sel], axis=1).max()
            line.append(f"{fam} {e * 1e3:.1f} / {np.linalg.norm(w2.residual[sel], axis=1).max() * 1e3:.1f}")
        print(
            f"{variant} ({width} channels, sections {f.sections}): held-out RMS ratio {evaluate(f.model, hw)['ratio_rms']:.3f} "
            f"({', '.join(f'{k} {v:.2f}' for k, v in by_fam.items())})\n  along the bench plans' cart-table pattern, max model / "
            f"cart-table [mm]: {', '.join(line)}",
            flush=True,
        )


if __name__ == "__main__":
    main()
