"""What an export reads from a pattern's wire-format dict, each part checked once.

The exports work on the JSON form (``Pattern.to_json()``), the one form the CLI and the service's
job store both hold; a part an export needs and the pattern lacks is an ``ExportError`` naming it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from engine.errors import ExportError

FREE_FLYER = ("x", "y", "z", "qx", "qy", "qz", "qw")  # the base's 7 coordinates, first in every q row


def require(pattern: dict, part: str, fmt: str, hint: str = "") -> Any:
    """``pattern[part]``, or an ExportError saying the pattern has no such part."""
    value = pattern.get(part) if isinstance(pattern, dict) else None
    if value is None:
        what = "" if isinstance(pattern, dict) and "t" in pattern else " (it is not a walking pattern)"
        raise ExportError(
            f"format {fmt!r} needs the pattern's {part!r}, which this result lacks{what}{hint}", format=fmt, part=part
        )
    return value


def samples(pattern: dict, part: str, fmt: str, width: int) -> np.ndarray:
    """``pattern[part]`` as an (N, width) array whose N is the pattern's sample count."""
    t = np.asarray(require(pattern, "t", fmt), dtype=float)
    a = np.asarray(require(pattern, part, fmt), dtype=float)
    if a.ndim != 2 or a.shape != (t.shape[0], width):
        raise ExportError(
            f"the pattern's {part!r} is {a.shape}, expected ({t.shape[0]}, {width})", format=fmt, part=part
        )
    return a


def joints(pattern: dict, fmt: str) -> tuple[list[str], np.ndarray]:
    """(joint names, (N, 7 + len(names)) configurations) of the pattern's whole-body part."""
    j = require(pattern, "joints", fmt, hint=" (computed without the whole body)")
    names = list(j["names"])
    return names, samples({"t": pattern["t"], "q": j["q"]}, "q", fmt, len(FREE_FLYER) + len(names))


def cop(pattern: dict) -> np.ndarray | None:
    """The simulation's measured CoP (M, 2) [m], M <= N (it stops at a fall), or None."""
    sim = pattern.get("simulation")
    if not sim or not sim.get("cop"):
        return None
    return np.asarray(sim["cop"], dtype=float).reshape(-1, 2)
