"""Which robots the service may load, and loading them (the only door to robot files).

A request names a robot; it never gives a path. The catalog knows the registry's names
(built-in TALOS and the robot files of ``settings.data_dir``) and the robot files listed
in ``settings.robot_files`` (by their stem); anything else is an UnknownRobotError.
"""

from __future__ import annotations

import inspect
import logging
import math
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from engine.errors import ModelNotIdentifiedError, RobotError, UnknownRobotError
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


def identification_period() -> float:
    """Ts [s] engine.identification identifies at: the period its random plans are drawn at."""
    from engine.identification.dataset import random_plan

    return float(inspect.signature(random_plan).parameters["sampling_period"].default)


def model_folder(model_dir: Path | None) -> Path:
    """The model folder of the service: the setting, else the engine's default (QUADGAIT_MODEL_DIR or the cache)."""
    from engine.models.store import default_model_dir

    return Path(model_dir) if model_dir is not None else default_model_dir()


_models: dict[tuple, Any] = {}
_models_lock = threading.Lock()


def find_model(robot_name: str, sampling_period: float, com_height: float, model_dir: Path):
    """engine.models.store.find_model, read again only when a candidate file changes (it is parsed on every walk otherwise)."""
    from engine.models import store

    paths = [d / store.model_filename(robot_name, sampling_period) for d in store.search_dirs(model_dir)]
    stamp = []
    for p in paths:
        try:
            st = p.stat()
            stamp.append((str(p), st.st_mtime_ns, st.st_size))
        except OSError:
            stamp.append((str(p), None, None))
    key = (robot_name, sampling_period, com_height, tuple(stamp))
    with _models_lock:
        if key in _models:
            return _models[key]
    model = store.find_model(robot_name, sampling_period, com_height, model_dir)
    with _models_lock:
        if len(_models) > 64:
            _models.clear()
        _models[key] = model
    return model


def needs_model(engine: str) -> bool:
    from engine.engines import get_engine

    return bool(getattr(get_engine(engine), "needs_model", False))


def model_file(model, robot_name: str, model_dir: Path) -> Path | None:
    """Which of the searched files ``model`` was read from."""
    from engine.models import store
    from engine.models.quadratic import QuadraticSystem

    for d in store.search_dirs(model_dir):
        p = d / store.model_filename(robot_name, model.sampling_period)
        if p.is_file() and QuadraticSystem.load(p).to_dict() == model.to_dict():
            return p
    return None


def quadratic_model_status(robot, model_dir: Path) -> dict:
    """Whether the robot's quadratic system is identified at the identification period, with its fit report.

    ``identified`` is what the engines will find (engine.models.store.find_model for the
    robot's name, that period and its CoM height); ``fit_report`` is the model's provenance
    (the report written by the identification), ``file`` where it was read from.
    """
    from engine.errors import ModelError

    p = robot.params
    ts = identification_period()
    out: dict = {"identified": False, "fit_report": None, "sampling_period": ts, "com_height": p.com_height}
    try:
        model = find_model(p.name, ts, p.com_height, model_dir)
    except ModelError as exc:  # a broken model file must not break GET /robots/{name}
        log.warning("quadratic model of %s: %s", p.name, exc)
        return {**out, "error": exc.message}
    if model is not None:
        f = model_file(model, p.name, model_dir)
        out.update(identified=True, fit_report=model.provenance, n2=model.n2, file=str(f) if f else None)
    return out


class ModelMissing(ModelNotIdentifiedError):
    """ModelNotIdentifiedError with the service's way out: a job (never a synchronous identification: it takes minutes)."""

    def __init__(self, name: str, params: RobotParameters, sampling_period: float) -> None:
        super().__init__(params.name, sampling_period, params.com_height)
        self.catalog_name = name
        self.identifiable = math.isclose(sampling_period, identification_period(), rel_tol=1e-9)
        if self.identifiable:
            self.message += (
                f"; here: POST /api/v1/jobs with {{\"kind\": \"identify\", \"robot\": \"{name}\"}}, or POST /api/v1/jobs with this"
                " same body (a walk job identifies the robot first, then computes the walk)"
            )
        else:
            self.message += f"; this service identifies at Ts = {identification_period():g} s only"

    def evidence(self) -> dict:
        out = super().evidence()
        if self.identifiable:
            out["jobs"] = "/api/v1/jobs"
            out["identify_body"] = {"kind": "identify", "robot": self.catalog_name}
        return out


def missing_model(name: str, engine: str, params: RobotParameters, sampling_period: float, model_dir: Path) -> ModelMissing | None:
    """The error a walk of ``engine`` would meet for want of a model, or None (model found, or none needed)."""
    if not needs_model(engine) or find_model(params.name, sampling_period, params.com_height, model_dir) is not None:
        return None
    return ModelMissing(name, params, sampling_period)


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
