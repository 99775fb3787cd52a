"""Exports of a walking pattern in the formats robotics tools load: JSON, CSV, MCAP.

Each format is named as the API's ``?format=`` and the CLI's file suffix name it; ``export``
turns a pattern's wire-format dict (``Pattern.to_json()``) into the file's bytes.

==============  ============  ==========================  ===============================================
format          suffix        media type                  content
==============  ============  ==========================  ===============================================
``json``        .json         application/json            the pattern itself (the wire format)
``csv``         .csv          text/csv                    t, CoM, ZMP reference / model / multi-body [s, m]
``joints.csv``  .joints.csv   text/csv                    t, the base pose and every joint angle [s, m, rad]
``mcap``        .mcap         application/x-mcap          joint states, base, CoM, ZMP, footsteps for Foxglove
==============  ============  ==========================  ===============================================
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import orjson

from engine.errors import ExportError
from engine.export.csv import joints_csv, trajectory_csv
from engine.export.mcap import pattern_mcap


@dataclass(frozen=True)
class Format:
    """One export format: its file suffix, media type and writer."""

    name: str
    suffix: str
    media_type: str
    write: Callable[[dict], bytes]


def _json(pattern: dict) -> bytes:
    return orjson.dumps(pattern, option=orjson.OPT_SERIALIZE_NUMPY)


FORMATS: dict[str, Format] = {
    f.name: f
    for f in (
        Format("json", ".json", "application/json", _json),
        Format("csv", ".csv", "text/csv", trajectory_csv),
        Format("joints.csv", ".joints.csv", "text/csv", joints_csv),
        Format("mcap", ".mcap", "application/x-mcap", pattern_mcap),
    )
}


def format_named(name: str) -> Format:
    """The format called ``name``, or an ExportError listing the known ones."""
    try:
        return FORMATS[name]
    except KeyError:
        raise ExportError(f"unknown export format {name!r}; known formats: {', '.join(FORMATS)}", format=name) from None


def format_of_path(path: str | Path) -> Format:
    """The format a file name asks for by its suffix (the longest that matches: ``w.joints.csv`` is joints.csv)."""
    name = Path(path).name.lower()
    matches = [f for f in FORMATS.values() if name.endswith(f.suffix)]
    if not matches:
        raise ExportError(
            f"cannot tell the export format of {str(path)!r} from its suffix; known suffixes: {', '.join(f.suffix for f in FORMATS.values())}",
            format=Path(path).suffix,
        )
    return max(matches, key=lambda f: len(f.suffix))


def export(pattern: dict, name: str) -> bytes:
    """The bytes of ``pattern`` (its wire-format dict) in the format called ``name``."""
    return format_named(name).write(pattern)


__all__ = [
    "FORMATS",
    "Format",
    "export",
    "format_named",
    "format_of_path",
    "joints_csv",
    "pattern_mcap",
    "trajectory_csv",
]
