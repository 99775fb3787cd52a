"""The pattern as CSV: the CoM and ZMP over time, and the joint trajectory.

One row per sample t_k = k Ts; each header cell names the column and its unit in brackets
(``com_x [m]``) so a spreadsheet or ``pandas.read_csv`` keeps them. Floats are written in
Python's shortest round-trip form: reading the file back gives the pattern's values exactly.
"""

from __future__ import annotations

import csv
import io

import numpy as np

from engine.export.parts import FREE_FLYER, cop, joints, require, samples


def trajectory_csv(pattern: dict) -> bytes:
    """t, CoM, ZMP reference, model ZMP (the output of the engine's model: eq. 8 for the cart-table, eq. 9 for the quadratic system), multi-body ZMP and measured CoP.

    Columns: ``t [s]``, ``com_x/y/z [m]``, ``zmp_reference_x/y [m]``, ``zmp_x/y [m]``, then, when the
    pattern has them, ``zmp_multibody_x/y [m]`` and ``cop_x/y [m]`` (the simulation's measured CoP,
    empty after a fall).
    """
    fmt = "csv"
    t = np.asarray(require(pattern, "t", fmt), dtype=float)
    header = ["t [s]", "com_x [m]", "com_y [m]", "com_z [m]"]
    cols = [t[:, None], samples(pattern, "com", fmt, 3)]
    for part in ("zmp_reference", "zmp", "zmp_multibody"):
        if part == "zmp_multibody" and pattern.get(part) is None:
            continue
        header += [f"{part}_x [m]", f"{part}_y [m]"]
        cols.append(samples(pattern, part, fmt, 2))
    table = np.hstack(cols).tolist()
    measured = cop(pattern)
    if measured is not None:
        header += ["cop_x [m]", "cop_y [m]"]
        m = measured.tolist()
        for k, row in enumerate(table):
            row.extend(m[k] if k < len(m) else ["", ""])
    return _write(header, table)


def joints_csv(pattern: dict) -> bytes:
    """The whole-body joint trajectory q(t): the free-flyer base, then every joint in pinocchio's order.

    Columns: ``t [s]``, ``base_x/y/z [m]``, ``base_qx/qy/qz/qw [-]`` (the base orientation's unit
    quaternion), then one ``<joint name> [rad]`` per joint (the robots' joints are revolute).
    """
    names, q = joints(pattern, "joints.csv")
    t = np.asarray(pattern["t"], dtype=float)
    header = (
        ["t [s]"]
        + [f"base_{c} [{'m' if c in ('x', 'y', 'z') else '-'}]" for c in FREE_FLYER]
        + [f"{n} [rad]" for n in names]
    )
    return _write(header, np.hstack([t[:, None], q]).tolist())


def _write(header: list[str], rows: list[list]) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return buf.getvalue().encode()
