"""Where the multi-body ZMP residual of an envelope family comes from, and which model class holds it.

    ./dev run python tools/envelope_diagnosis.py [--steps 4] [--families sideways "turn in place"] [--models DIR] [--plot DIR]

For each family (bench/bench_envelope.py's plans, ``--steps`` steps) the plan's cart-table
pattern is walked by the whole-body IK and:

1. the residual r = p_multibody - C1 X1 is split into the CoM's (IK) offset, the CoM's height and
   vertical acceleration, and the centroidal angular momentum rate L' (eq.: p = c - (c_z c'' +
   (-L'_y, L'_x) / m) / (c''_z + g)), and L' into the body groups' (legs, torso and head, arms,
   base) momentum about the CoM: which bodies the model has to explain;
2. every model class (the shipped ones, or those of ``--models``: files named as
   engine/data's) is run along the same motion: its largest error, in double and in single
   support, beside the cart-table's.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))

from bench_envelope import families  # noqa: E402

from engine.identification.dataset import walk_pattern  # noqa: E402
from engine.models.cart_table import CartTable  # noqa: E402
from engine.models.quadratic import QuadraticSystem  # noqa: E402
from engine.models.store import MODEL_CLASSES, SHIPPED_DIR, shipped_filename  # noqa: E402
from engine.models.walk_frame import walk_frame  # noqa: E402
from engine.planning.footsteps import plan_walk  # noqa: E402
from engine.planning.timeline import DOUBLE  # noqa: E402
from engine.robots.registry import load_robot  # noqa: E402
from engine.wholebody.ik import solve_ik  # noqa: E402
from engine.wholebody.pipeline import YAW_COMPENSATION  # noqa: E402
from engine.wholebody.zmp import finite_differences, multibody_zmp  # noqa: E402


def group_of(name: str) -> str:
    if name.startswith("leg_"):
        return "legs"
    if "arm" in name or "gripper" in name:
        return "arms"
    if "torso" in name or "head" in name:
        return "torso and head"
    return "base"


def body_momentum_rates(robot, q: np.ndarray, ts: float) -> dict[str, np.ndarray]:
    """Per body group, the rate of its angular momentum about the whole-body CoM (N, 3) [N m]."""
    model = robot.model
    data = model.createData()
    v, _ = finite_differences(model, q, ts)
    groups: dict[str, list[int]] = {}
    for j in range(1, model.njoints):
        groups.setdefault(group_of(model.names[j]), []).append(j)
    mom = {g: np.zeros((q.shape[0], 3)) for g in groups}
    for k in range(q.shape[0]):
        pin.forwardKinematics(model, data, q[k], v[k])
        c = pin.centerOfMass(model, data, q[k], v[k])
        for g, joints in groups.items():
            for j in joints:
                h = data.oMi[j].act(model.inertias[j] * data.v[j])  # world frame, about the origin
                mom[g][k] += h.angular - np.cross(c, h.linear)
    return {g: np.gradient(m, ts, axis=0) for g, m in mom.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="talos")
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--families", nargs="*", default=["sideways", "turn in place", "forward fast"])
    ap.add_argument("--models", type=Path, default=SHIPPED_DIR, help="folder of model files named as engine/data's")
    args = ap.parse_args()
    robot = load_robot(args.robot)
    params = robot.params
    ts = 0.005
    models = {}
    for cls in MODEL_CLASSES:
        path = args.models / shipped_filename(args.robot, ts, cls)
        if path.is_file():
            models[cls] = QuadraticSystem.load(path)
    fams = families(params)
    for fam in args.families:
        cmd, timing = fams[fam]
        plan = plan_walk(params, timing=timing, **dict(cmd, steps=args.steps))
        _, tl, u, x1 = walk_pattern(plan, robot)
        com = np.column_stack([x1[:, 0], x1[:, 3], np.full(tl.n_samples, params.com_height)])
        ik = solve_ik(
            robot, com, tl.feet, footstep_index=tl.footstep_index, yaw_compensation=YAW_COMPENSATION, sampling_period=ts
        )
        mb = multibody_zmp(robot, ik.q, ts)
        r = mb.zmp - x1 @ CartTable(params.com_height, ts).C1.T
        g = 9.81  # [m/s^2] the models' gravity (engine.models.cart_table)
        fz = mb.com_acceleration[:, 2] + g
        part_com = mb.com[:, :2] - com[:, :2]
        part_acc = -(mb.com[:, 2:3] * mb.com_acceleration[:, :2]) / fz[:, None] + params.com_height * x1[:, [2, 5]] / g
        part_l = r - part_com - part_acc
        inner = slice(3, -3)
        mg = mb.mass * g
        print(f"## {args.robot}, {fam} ({args.steps} steps, {timing.single_support:g} / {timing.double_support:g} s)")
        print(
            "residual p_multibody - C1 X1, max |x| / |y| [mm]: "
            f"{np.abs(r[inner]).max(0)[0] * 1e3:.1f} / {np.abs(r[inner]).max(0)[1] * 1e3:.1f}; of which CoM offset "
            f"{np.abs(part_com[inner]).max() * 1e3:.2f}, CoM height/vertical acceleration {np.abs(part_acc[inner]).max() * 1e3:.2f}, "
            f"angular momentum rate {np.abs(part_l[inner]).max(0)[0] * 1e3:.1f} / {np.abs(part_l[inner]).max(0)[1] * 1e3:.1f}"
        )
        for g, dl in body_momentum_rates(robot, ik.q, ts).items():
            # p_y += L'_x / (m g), p_x -= L'_y / (m g)
            print(
                f"  {g:15s} its momentum rate moves the ZMP by up to {np.abs(dl[inner, 1]).max() / mg * 1e3:5.1f} mm in x, "
                f"{np.abs(dl[inner, 0]).max() / mg * 1e3:5.1f} mm in y (RMS {np.sqrt(np.mean(dl[inner, 1] ** 2)) / mg * 1e3:.1f} / "
                f"{np.sqrt(np.mean(dl[inner, 0] ** 2)) / mg * 1e3:.1f})"
            )
        ds = tl.phase == DOUBLE
        sel = np.zeros(tl.n_samples, bool)
        sel[inner] = True
        en = np.linalg.norm(r, axis=1)
        print(
            f"  cart-table: error max {en[sel].max() * 1e3:.1f} mm (double support {en[sel & ds].max() * 1e3:.1f}, "
            f"single {en[sel & ~ds].max() * 1e3:.1f}), RMS {np.sqrt(np.mean(en[sel] ** 2)) * 1e3:.1f} mm"
        )
        for cls, m in models.items():
            fr = walk_frame(tl, params, m.frame) if m.frame else None
            _, corr = m.correction(u, x1, fr)
            e = np.linalg.norm(r - corr, axis=1)
            print(
                f"  {cls:16s}: error max {e[sel].max() * 1e3:.1f} mm (double support {e[sel & ds].max() * 1e3:.1f}, single "
                f"{e[sel & ~ds].max() * 1e3:.1f}), RMS {np.sqrt(np.mean(e[sel] ** 2)) * 1e3:.1f} mm; max ratio to the cart-table "
                f"{e[sel].max() / en[sel].max():.2f}"
            )


if __name__ == "__main__":
    main()
