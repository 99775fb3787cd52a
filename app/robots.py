"""Which robots the service may load, and loading them (the only door to robot files).

A request names a robot; it never gives a path. The catalog knows the registry's names
(built-in TALOS and the robot files of ``settings.data_dir``) and the robot files listed
in ``settings.robot_files`` (by their stem); anything else is an UnknownRobotError.
"""

from __future__ import annotations

import logging
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from engine.errors import RobotError, UnknownRobotError
from engine.robots.params import TALOS, RobotParameters

log = logging.getLogger("quadgait.robots")
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")


@dataclass(frozen=True, eq=False)
class ParamsOnlyRobot:
    """Stand-in for a registry Robot when only RobotParameters are available (no model)."""

    params: RobotParameters
    joint_names: tuple[str, ...] = ()
    mass: float | None = None
    urdf_path: Path | None = None
    package_dirs: tuple[Path, ...] = ()
    source: str = "builtin"
    model: Any = None


def robot_key(name: str, files: dict[str, Path]) -> str:
    """What ``engine.robots.registry.load_robot`` is called with for a catalog name."""
    return str(files[name]) if name in files else name


def load(key: str, data_dir: Path | None):
    """The robot of a catalog key (registry name or configured file), with a TALOS fallback."""
    try:
        from engine.robots.registry import load_robot

        return load_robot(key, data_dir=data_dir)
    except UnknownRobotError:
        raise
    except (ImportError, RobotError, AttributeError, TypeError) as exc:
        if key == "talos":
            log.warning("robot registry unavailable (%s); TALOS from its built-in parameters", exc)
            return ParamsOnlyRobot(TALOS)
        raise


class RobotCatalog:
    def __init__(self, robot_files: list[Path], data_dir: Path | None) -> None:
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.files: dict[str, Path] = {}
        for p in robot_files:
            p = Path(p).expanduser().resolve()
            self.files[p.stem] = p
        self._cache: dict[str, Any] = {}
        self._lock = threading.Lock()

    def names(self) -> list[str]:
        try:
            from engine.robots.registry import robot_names

            names = list(robot_names(data_dir=self.data_dir))
        except Exception as exc:  # registry being rewritten: TALOS is always there
            log.warning("robot registry unavailable (%s)", exc)
            names = ["talos"]
        return names + [n for n in self.files if n not in names]

    def key(self, name: Any) -> str:
        """The load key of a client-given robot name; UnknownRobotError if not in the catalog."""
        known = self.names()
        if not isinstance(name, str) or not NAME_RE.match(name) or name not in known:
            raise UnknownRobotError(str(name)[:80], known)
        return robot_key(name, self.files)

    def source(self, name: str) -> str:
        return "file" if name in self.files else ("builtin" if name == "talos" else "file")

    def is_loaded(self, name: str) -> bool:
        return name in self._cache

    def get(self, name: str):
        """The loaded robot (slow the first time: call it off the event loop)."""
        key = self.key(name)
        with self._lock:
            robot = self._cache.get(name)
        if robot is None:
            robot = load(key, self.data_dir)
            with self._lock:
                self._cache[name] = robot
        return robot


_PACKAGE_RE = re.compile(r"package://([^\"'<>\s]+)")


def rewrite_urdf(text: str, name: str, prefix: str) -> str:
    """The URDF with every ``package://PKG/PATH`` URI replaced by ``{prefix}/robots/{name}/meshes/PKG/PATH``."""
    return _PACKAGE_RE.sub(lambda m: f"{prefix}/robots/{name}/meshes/{m.group(1)}", text)


MESH_SUFFIXES = {".stl", ".dae", ".obj", ".mtl", ".ply", ".glb", ".gltf", ".bin", ".png", ".jpg", ".jpeg", ".tga", ".bmp", ".wrl"}


def mesh_file(robot, rel: str) -> Path | None:
    """The file ``rel`` under one of the robot's package dirs, or None (no traversal, meshes only)."""
    if not rel or "\x00" in rel or rel.startswith(("/", "\\")) or "\\" in rel:
        return None
    parts = Path(rel).parts
    if any(p in ("..", ".") for p in parts):
        return None
    if Path(rel).suffix.lower() not in MESH_SUFFIXES:
        return None
    for base in getattr(robot, "package_dirs", ()) or ():
        base = Path(base).resolve()
        cand = (base / rel).resolve()
        if cand.is_relative_to(base) and cand.is_file():
            return cand
    return None
