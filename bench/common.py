"""What the benchmarks share: the plans they run, where HRP-4C is, and their results file.

Every bench writes its own section of docs/results.md, between ``<!-- NAME:begin -->`` and
``<!-- NAME:end -->``, and leaves the rest of the file alone.
"""

from __future__ import annotations

import re
from pathlib import Path

from engine.planning.footsteps import Timing

REPO_ROOT = Path(__file__).resolve().parents[1]
HRP4C_DIR = REPO_ROOT.parent / "shared" / "robots" / "hrp4c_description"
RESULTS = REPO_ROOT / "docs" / "results.md"
TIMING = Timing(single_support=0.8, double_support=0.2)
PLANS = {
    "10-step": dict(steps=10, stride=0.2),
    "turning": dict(steps=10, stride=0.15, turn=0.1),
}


def markers(name: str) -> tuple[str, str]:
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def write_section(name: str, text: str) -> None:
    """Put ``text`` between the section's markers in docs/results.md (appended when absent)."""
    begin, end = markers(name)
    block = f"{begin}\n{text}\n{end}"
    if RESULTS.is_file():
        doc = RESULTS.read_text()
        if begin in doc and end in doc:
            doc = re.sub(re.escape(begin) + r".*?" + re.escape(end), lambda _: block, doc, count=1, flags=re.S)
        else:
            doc = doc.rstrip("\n") + "\n\n" + block + "\n"
    else:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        doc = "# Results\n\n" + block + "\n"
    RESULTS.write_text(doc)


def bench_robot(name: str):
    """A bench robot by name: the registry's as they are; "g1", the Unitree G1, from the robot file
    `robot init` writes from the installed example-robot-data package (into a temporary folder,
    never the project), unedited."""
    import tempfile

    from engine.robots.registry import example_robot_data_dir, load_robot

    if name != "g1":
        return load_robot(name)
    from engine.robots.derive import derive_robot

    urdf = example_robot_data_dir() / "robots" / "g1_description" / "urdf" / "g1_29dof_rev_1_0.urdf"
    out = Path(tempfile.gettempdir()) / "quadgait-bench-g1" / generator_key(urdf) / "g1.toml"
    if not out.is_file():
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(derive_robot(urdf, name="g1").to_toml(out))
    return load_robot(str(out))


def generator_key(urdf: Path) -> str:
    """A digest of what `robot init` reads to write a file: the URDF, and the source of the generator
    and of what it checks the step limits with (engine/robots/*, the IK, the planner), so that a cached
    robot file is derived again whenever any of them changes."""
    import hashlib

    h = hashlib.sha256(Path(urdf).resolve().read_bytes())
    engine = REPO_ROOT / "engine"
    for part in ("robots", "wholebody", "planning"):
        for f in sorted((engine / part).glob("*.py")):
            h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]
