"""Which robots the service may load, and loading them (the only door to robot files).

A request names a robot; it never gives a path. The catalog knows the registry's names
(built-in TALOS and the robot files of ``settings.data_dir``) and the robot files listed
in ``settings.robot_files`` (by their stem); anything else is an UnknownRobotError.

The catalog keeps no robot itself: the registry (:func:`engine.robots.registry.load_robot`)
is the one cache of built robots in a process, and finds the robot files; the catalog only
maps names to the registry's keys and remembers why a robot failed to load.
"""

from __future__ import annotations

import functools
import logging
import os
import re
import threading
from pathlib import Path
from typing import Any

from engine.errors import RobotError, UnknownRobotError
from engine.robots.registry import (
    BUILTIN,
    DEFAULT_DATA_DIR,
    Robot,
    check_robot_file,
    load_robot,
    loaded,
    robot_file,
    robot_names,
)

log = logging.getLogger("quadgait.robots")
NAME_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")


class RobotUnavailable(RobotError):
    """A robot the service is configured with that it cannot load (its files missing or broken).

    The catalog lists it with ``reason``; its routes answer 503 with the reason, which names
    files relative to the robot file (never a server path).

    Attributes:
        robot: the catalog name.
        reason: why it cannot be loaded.
    """

    EVIDENCE = ("robot", "reason")

    def __init__(self, robot: str, reason: str) -> None:
        super().__init__(f"robot {robot!r} is configured but unavailable: {reason}", field="robot")
        self.robot = robot
        self.reason = reason


_ABS_PATH_RE = re.compile(r"(?<![\w.:/])/[^\s'\"]+")


def public_reason(message: str, robot_file: Path) -> str:
    """``message`` with every absolute path written relative to the robot file's folder (as the file names it)."""
    message = message.replace(str(robot_file), robot_file.name)
    return _ABS_PATH_RE.sub(lambda m: os.path.relpath(m.group(0), robot_file.parent), message)


def robot_key(name: str, files: dict[str, Path]) -> str:
    """What ``engine.robots.registry.load_robot`` is called with for a catalog name."""
    return str(files[name]) if name in files else name


class RobotCatalog:
    """The robots of the service: the registry's (TALOS and ``data_dir``'s robot files) and ``robot_files``.

    A robot file whose files are missing or broken stays in the list, unavailable with its
    reason (:meth:`reason`); asking for it is a :class:`RobotUnavailable` (503).
    """

    def __init__(self, robot_files: list[Path], data_dir: Path | None) -> None:
        self.data_dir = Path(data_dir) if data_dir is not None else None
        self.files: dict[str, Path] = {}
        for p in robot_files:
            p = Path(p).expanduser().resolve()
            self.files[p.stem] = p
        self._failed: dict[str, tuple[tuple, str]] = {}  # name -> (robot file stamp, reason) of a failed load
        self._lock = threading.Lock()
        self._names: tuple[tuple, list[str]] | None = None  # (the data folder's stamp, the names then)

    def names(self) -> list[str]:
        """The catalog's names: the registry's (its folder's robot files), then ``robot_files``'.

        Every request asks (the name it gives is checked against them), so the folder is listed
        again only when its stamp changes: adding, removing or renaming a robot file changes the
        folder's mtime, one stat instead of a scan and a stat per file.
        """
        stamp = _stamp(self.data_dir if self.data_dir is not None else DEFAULT_DATA_DIR)
        cached = self._names
        if cached is not None and cached[0] == stamp and stamp[0] is not None:
            return list(cached[1])
        names = robot_names(data_dir=self.data_dir)
        names += [n for n in self.files if n not in names]
        self._names = (stamp, names)
        return list(names)

    def key(self, name: Any) -> str:
        """The load key of a client-given robot name.

        Raises:
            UnknownRobotError: a name not in the catalog (404).
            RobotUnavailable: a robot in the catalog whose files are missing or broken (503).
        """
        known = self.names()
        if not isinstance(name, str) or not NAME_RE.match(name) or name not in known:
            raise UnknownRobotError(str(name)[:80], known)
        why = self.reason(name)
        if why is not None:
            raise RobotUnavailable(name, why)
        return robot_key(name, self.files)

    def source(self, name: str) -> str:
        return "builtin" if name in BUILTIN and name not in self.files else "file"

    def robot_file(self, name: str) -> Path | None:
        """The robot file of a catalog name (None for a built-in robot; the registry's search for ``data_dir``'s).

        Raises:
            RobotError: a name of ``data_dir`` whose robot file is gone.
        """
        if name in self.files:
            return self.files[name]
        if name in BUILTIN:
            return None
        return robot_file(name, data_dir=self.data_dir)

    def _built(self, name: str) -> Robot | None:
        """The registry's robot of a catalog name if it is built (None: not yet, or no such robot)."""
        try:
            return loaded(robot_key(name, self.files), data_dir=self.data_dir)
        except RobotError:
            return None

    def reason(self, name: str) -> str | None:
        """Why robot ``name`` cannot be loaded (its robot file or the files it names are missing
        or broken, or its model failed to build), or None. Reads no URDF: a built robot is cached."""
        if self._built(name) is not None:
            return None
        try:
            path = self.robot_file(name)
        except RobotError as exc:
            return exc.message
        if path is None:
            return None  # the built-in TALOS: a failure to load it is an error at start-up
        stamp = _stamp(path)
        failed = self._failed.get(name)
        if failed is not None and failed[0] == stamp:
            return failed[1]
        try:
            check_robot_file(path)
        except RobotError as exc:
            return public_reason(exc.message, path)
        return None

    def is_loaded(self, name: str) -> bool:
        return self._built(name) is not None

    def get(self, name: str) -> Robot:
        """The loaded robot (slow the first time: call it off the event loop)."""
        key = self.key(name)
        robot = self._built(name)
        if robot is None:
            path = self.robot_file(name)
            try:
                robot = load_robot(key, data_dir=self.data_dir)
            except RobotError as exc:
                if path is None:
                    raise
                why = public_reason(exc.message, path)
                with self._lock:
                    self._failed[name] = (_stamp(path), why)
                raise RobotUnavailable(name, why) from exc
        return robot


def _stamp(path: Path) -> tuple:
    try:
        st = path.stat()
        return (st.st_mtime_ns, st.st_size)
    except OSError:
        return (None, None)


_PACKAGE_RE = re.compile(r"package://([^\"'<>\s]+)")


def rewrite_urdf(text: str, name: str, prefix: str) -> str:
    """The URDF with every ``package://PKG/PATH`` URI replaced by ``{prefix}/robots/{name}/meshes/PKG/PATH``."""
    return _PACKAGE_RE.sub(lambda m: f"{prefix}/robots/{name}/meshes/{m.group(1)}", text)


MESH_SUFFIXES = {
    ".stl",
    ".dae",
    ".obj",
    ".mtl",
    ".ply",
    ".glb",
    ".gltf",
    ".bin",
    ".png",
    ".jpg",
    ".jpeg",
    ".tga",
    ".bmp",
    ".wrl",
}


def referenced_files(urdf_path: Path) -> frozenset[str]:
    """``PKG/PATH`` of every ``package://`` URI of the URDF: the files :func:`rewrite_urdf` links to."""
    st = Path(urdf_path).stat()
    return _referenced(str(urdf_path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=16)
def _referenced(urdf_path: str, mtime_ns: int, size: int) -> frozenset[str]:
    return frozenset(_PACKAGE_RE.findall(Path(urdf_path).read_text()))


def mesh_file(robot: Robot, rel: str) -> Path | None:
    """The file ``rel`` (``PKG/PATH``) if the robot's URDF references it, under one of its package
    dirs; else None (no other robot's meshes, no documentation images, no traversal)."""
    if not rel or "\x00" in rel or rel.startswith(("/", "\\")) or "\\" in rel:
        return None
    parts = Path(rel).parts
    if any(p in ("..", ".") for p in parts):
        return None
    if Path(rel).suffix.lower() not in MESH_SUFFIXES or rel not in referenced_files(robot.urdf_path):
        return None
    for base in robot.package_dirs:
        base = Path(base).resolve()
        cand = (base / rel).resolve()
        if cand.is_relative_to(base) and cand.is_file():
            return cand
    return None
