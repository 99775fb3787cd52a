"""Versions of identified quadratic systems: written beside each other, one active per key, promoted on evidence.

A model serves one key: (robot, sampling period, CoM height, model class). A
:class:`ModelStore` is built from a folder (given explicitly; the service builds it from its
settings, ``app.settings.Settings.model_store``, which the CLI's ``--model-dir`` overrides; the
engine never looks the folder up itself); it holds

- the shipped models (``engine/data/{robot}_ts{Ts in us}[_{class}]_quadratic.json``; no class
  in the name: ``feet_input``), read-only, version ``"shipped:ts{Ts in us}[:{class}]"``: never
  overwritten, the active model of their key until a promotion;
- the written versions, ``{folder}/{robot}/v{n}.json`` (n = 1, 2, ... per robot), each the
  model with its fit report, never changed once written;
- ``{folder}/active.json``: per robot, the promotions in order (what rollback undoes).

The active model of a key is the version of its last promotion, else its shipped model, else
none. An identification only writes a version (:meth:`ModelStore.write`); that version becomes
active only by :meth:`ModelStore.promote`, which requires its held-out fit to beat the active
model's unless forced. One exception, so that a robot can be walked at all: the first version
written for a key that has no model (no promotion, nothing shipped) is promoted by the write.

The model classes (:data:`MODEL_CLASSES`, :func:`model_class`): ``paper`` (eq. 9 as printed,
world frame), ``paper_walk_frame`` (eq. 9's u (x) X1 in the stance-foot walk frame) and
``feet_input`` (that plus quadgait's feet input E2 s_k). A caller names one, or none: then
the active model of the class with the best held-out fit serves (:meth:`ModelStore.active`).

The fit figure compared is the held-out RMS ratio ``ratio_rms`` = RMS(p_multibody - p_model) /
RMS(p_multibody - p_cart-table) on the identification's held-out walks (plain walks as the
engines produce them; lower is better): a ratio, so that identifications with different
held-out seeds compare.

Several processes share a folder (the service's workers write, the service and the CLI
promote): versions are created with an exclusive link (never two with one number) and
``active.json`` is read-modified-written under an ``fcntl`` lock and replaced atomically.
"""

from __future__ import annotations

import fcntl
import json
import math
import os
import re
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from engine.errors import (
    ModelError,
    ModelNameError,
    ModelNotIdentifiedError,
    ParameterError,
    PromotionRefusedError,
    UnknownModelVersionError,
)
from engine.models.quadratic import QuadraticSystem

# [m] a model identified at a CoM height this close serves (the robot file's measured height
# and the built-in parameters round differently); further off, the cart-table block differs
COM_HEIGHT_TOL = 1e-3
SHIPPED_DIR = Path(__file__).resolve().parent.parent / "data"
# the classes identification writes (engine.identification.run.VARIANTS), the paper's first
MODEL_CLASSES = ("paper", "paper_walk_frame", "feet_input")
DEFAULT_SHIPPED_CLASS = "feet_input"  # a shipped file without a class in its name
FORMAT = "quadgait.model_version/1"
STATE_FORMAT = "quadgait.model_store/1"
_ROBOT_RE = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")
_VERSION_RE = re.compile(r"^v([1-9][0-9]{0,8})$")
SCORE = "ratio_rms"  # of the held-out walks; lower is better


def shipped_filename(robot: str, sampling_period: float, cls: str = DEFAULT_SHIPPED_CLASS) -> str:
    tag = "" if cls == DEFAULT_SHIPPED_CLASS else f"_{cls}"
    return f"{robot}_ts{_ts_us(sampling_period)}{tag}_quadratic.json"


def model_class(model: QuadraticSystem) -> str:
    """The class of a quadratic system (one of :data:`MODEL_CLASSES` for the frames identification uses).

    ``paper``: no walk frame, no feet input (eq. 9 exactly); ``paper_walk_frame``: the
    stance-foot frame, no feet input; ``feet_input``: the stance-foot frame with E2 s_k. A
    model in another walk frame is named by its frame (``+feet`` with the feet input).
    """
    feet = model.E2 is not None
    if model.frame is None:
        return "paper"
    if model.frame == "stance_foot":
        return "feet_input" if feet else "paper_walk_frame"
    return model.frame + ("+feet" if feet else "")


def check_model_class(cls: str | None) -> str | None:
    """``cls`` if it is a known class or None (the best by held-out fit); else a ParameterError naming the known ones."""
    if cls is None or cls in MODEL_CLASSES:
        return cls
    raise ParameterError(
        f"unknown model class {str(cls)[:64]!r}; known: {', '.join(MODEL_CLASSES)} (or none: the best by held-out fit)",
        field="model_class",
    )


def fit_figures(report: dict, model: QuadraticSystem) -> dict:
    """The held-out figures of ``model`` in an identification report ({} when the report has none).

    The report (engine.identification.run) holds one entry per model class fitted; the one
    of ``model`` is the entry of its frame, feet input and n2.
    """
    for entry in (report or {}).values():
        if not (isinstance(entry, dict) and isinstance(entry.get("held_out"), dict)):
            continue
        if (
            entry.get("frame") == model.frame
            and bool(entry.get("feet_input")) == (model.E2 is not None)
            and entry.get("n2", model.n2) == model.n2
        ):
            h, hx = entry["held_out"], entry.get("held_out_excited") or {}
            out = {
                "held_out_ratio_rms": h.get(SCORE),
                "held_out_rms": h.get("quadratic_rms"),
                "held_out_cart_table_rms": h.get("cart_table_rms"),
                "held_out_variance_explained": h.get("variance_explained"),
                "held_out_excited_ratio_rms": hx.get(SCORE),
                "held_out_walks": (report.get("dataset") or {}).get("held_out"),
                "plans": (report.get("dataset") or {}).get("plans"),
                "seed": (report.get("dataset") or {}).get("seed"),
            }
            return {k: v for k, v in out.items() if v is not None}
    return {}


def _ts_us(sampling_period: float) -> int:
    return int(round(sampling_period * 1e6))


def _check_robot(robot: str) -> str:
    if not isinstance(robot, str) or not _ROBOT_RE.match(robot):
        raise ModelNameError(
            f"robot name {str(robot)[:64]!r} cannot name a model folder (letters, digits, '_', '.', '-')"
        )
    return robot


@dataclass(frozen=True)
class ModelVersion:
    """What names a model: its key, its version and its fit figures.

    Attributes:
        robot: the robot's model name (its parameters' name).
        version: ``"v{n}"`` (written) or ``"shipped:ts{us}"`` (shipped, read-only).
        sampling_period: Ts [s].
        com_height: zc of its cart-table block [m].
        model_class: see :func:`model_class`.
        n2: dimension of its second block.
        fit: held-out figures (:func:`fit_figures`); ``held_out_ratio_rms`` is the one promotions compare.
        created: when it was written [s since the epoch], None for a shipped one.
    """

    robot: str
    version: str
    sampling_period: float  # [s]
    com_height: float  # [m]
    model_class: str
    n2: int
    fit: dict = field(default_factory=dict)
    created: float | None = None

    @property
    def shipped(self) -> bool:
        return self.version.startswith("shipped")

    @property
    def score(self) -> float | None:
        s = self.fit.get("held_out_ratio_rms")
        return float(s) if isinstance(s, (int, float)) and math.isfinite(s) else None

    def serves(self, robot: str, sampling_period: float, com_height: float, model_class: str) -> bool:
        return (
            self.robot == robot
            and _ts_us(self.sampling_period) == _ts_us(sampling_period)
            and self.model_class == model_class
            and abs(self.com_height - com_height) <= COM_HEIGHT_TOL
        )

    def same_key(self, other: "ModelVersion") -> bool:
        return other.serves(self.robot, self.sampling_period, self.com_height, self.model_class)

    def to_json(self) -> dict:
        return {
            "robot": self.robot,
            "version": self.version,
            "shipped": self.shipped,
            "model_class": self.model_class,
            "sampling_period": self.sampling_period,
            "com_height": self.com_height,
            "n2": self.n2,
            "fit": dict(self.fit),
            "created": self.created,
        }


@dataclass(frozen=True)
class StoredModel:
    """A model and the version that names it."""

    info: ModelVersion
    model: QuadraticSystem


class ModelStore:
    """The model versions of one folder (and the shipped ones).

    Args:
        root: the folder versions are written to and the promotions kept in; None for a
            read-only store of the shipped models only.
        shipped_dir: the shipped models' folder (default engine/data).
    """

    def __init__(self, root: str | Path | None, shipped_dir: str | Path | None = None) -> None:
        self.root = Path(root) if root is not None else None
        self.shipped_dir = Path(shipped_dir) if shipped_dir is not None else SHIPPED_DIR
        self._cache: dict[str, tuple[tuple, StoredModel]] = {}

    def __repr__(self) -> str:
        return f"ModelStore({str(self.root) if self.root else None!r})"

    # ------------------------------------------------------------------ reading
    def _load(self, path: Path, robot: str | None, version: str | None) -> StoredModel:
        """A version file (or a shipped model file), parsed once per change of the file."""
        try:
            st = path.stat()
        except OSError as e:
            raise UnknownModelVersionError(robot or "?", version or path.name) from e
        stamp = (st.st_mtime_ns, st.st_size)
        hit = self._cache.get(str(path))
        if hit is not None and hit[0] == stamp:
            return hit[1]
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"cannot read model file {path.name}: {e}") from None
        if isinstance(data, dict) and data.get("format") == FORMAT:
            model = QuadraticSystem.from_dict(data.get("model"))
            info = ModelVersion(
                data["robot"],
                data["version"],
                model.sampling_period,
                model.com_height,
                model_class(model),
                model.n2,
                dict(data.get("fit") or {}),
                data.get("created"),
            )
        else:  # a shipped model: the bare quadratic-system file with its report as provenance
            model = QuadraticSystem.from_dict(data)
            name = robot or str(model.provenance.get("robot", path.name.split("_ts")[0]))
            cls = model_class(model)
            tag = "" if path.name == shipped_filename(name, model.sampling_period) else f":{cls}"
            info = ModelVersion(
                name,
                f"shipped:ts{_ts_us(model.sampling_period)}{tag}",
                model.sampling_period,
                model.com_height,
                model_class(model),
                model.n2,
                fit_figures(model.provenance, model),
            )
        out = StoredModel(info, model)
        self._cache[str(path)] = (stamp, out)
        return out

    def _shipped(self, robot: str | None = None) -> list[StoredModel]:
        pattern = f"{robot}_ts*_quadratic.json" if robot else "*_ts*_quadratic.json"
        out = []
        for p in sorted(self.shipped_dir.glob(pattern)) if self.shipped_dir.is_dir() else ():
            try:
                out.append(self._load(p, p.name.split("_ts")[0], None))
            except ModelError:
                continue  # a broken file is no model; tests/test_quadratic.py checks the shipped ones
        return out

    def _version_path(self, robot: str, version: str) -> Path:
        if self.root is None:
            raise UnknownModelVersionError(robot, version)
        return self.root / _check_robot(robot) / f"{version}.json"

    def _written(self, robot: str | None = None) -> list[StoredModel]:
        if self.root is None or not self.root.is_dir():
            return []
        dirs = (
            [self.root / _check_robot(robot)]
            if robot
            else [d for d in sorted(self.root.iterdir()) if d.is_dir() and _ROBOT_RE.match(d.name)]
        )
        out = []
        for d in dirs:
            files = (
                [(int(m.group(1)), p) for p in d.glob("v*.json") if (m := _VERSION_RE.match(p.stem))]
                if d.is_dir()
                else []
            )
            for _, p in sorted(files):
                try:
                    out.append(self._load(p, d.name, p.stem))
                except ModelError:
                    continue
        return out

    def versions(self, robot: str | None = None) -> list[ModelVersion]:
        """Every version (shipped first, then written in order), of one robot or all."""
        return [s.info for s in self._shipped(robot) + self._written(robot)]

    def get(self, robot: str, version: str) -> StoredModel:
        """One version; UnknownModelVersionError when the store has none of that name."""
        _check_robot(robot)
        if isinstance(version, str) and version.startswith("shipped:ts"):
            for s in self._shipped(robot):
                if s.info.version == version:
                    return s
            raise UnknownModelVersionError(robot, version)
        if not isinstance(version, str) or not _VERSION_RE.match(version):
            raise UnknownModelVersionError(robot, str(version)[:64])
        return self._load(self._version_path(robot, version), robot, version)

    def _state(self) -> dict:
        if self.root is None:
            return {"format": STATE_FORMAT, "robots": {}}
        try:
            data = json.loads((self.root / "active.json").read_text())
        except FileNotFoundError:
            return {"format": STATE_FORMAT, "robots": {}}
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"cannot read the model store's active.json: {e}") from None
        if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
            raise ModelError("the model store's active.json is not a quadgait model store state")
        return data

    def history(self, robot: str) -> list[dict]:
        """The promotions of ``robot``, oldest first: {version, previous, forced, reason, at}."""
        return list(self._state()["robots"].get(_check_robot(robot), []))

    def _active_in(
        self, state: dict, robot: str, sampling_period: float, com_height: float, cls: str
    ) -> StoredModel | None:
        for entry in reversed(state["robots"].get(robot, [])):
            if entry.get("version") is None:
                continue
            try:
                s = self.get(robot, entry["version"])
            except (UnknownModelVersionError, ModelError):
                continue  # a version file removed by hand: the promotion before it serves
            if s.info.serves(robot, sampling_period, com_height, cls):
                return s
        for s in self._shipped(robot):
            if s.info.serves(robot, sampling_period, com_height, cls):
                return s
        return None

    def active(
        self, robot: str, sampling_period: float, com_height: float, model_class: str | None = None
    ) -> StoredModel | None:
        """The model the engines use for this key, or None.

        ``model_class`` None: of the classes of :data:`MODEL_CLASSES` that have an active
        model, the one whose held-out ratio is lowest (a model without fit figures last).
        """
        _check_robot(robot)
        state = self._state()
        if model_class is not None:
            return self._active_in(state, robot, sampling_period, com_height, model_class)
        per_class = [self._active_in(state, robot, sampling_period, com_height, c) for c in MODEL_CLASSES]
        found = [s for s in per_class if s is not None]
        if not found:
            return None
        return min(found, key=lambda s: (s.info.score is None, s.info.score or 0.0))

    def require(
        self, robot: str, sampling_period: float, com_height: float, model_class: str | None = None
    ) -> StoredModel:
        """:meth:`active`, or a ModelNotIdentifiedError that says how to get one."""
        s = self.active(robot, sampling_period, com_height, model_class)
        if s is None:
            raise ModelNotIdentifiedError(robot, sampling_period, com_height, model_class)
        return s

    # ------------------------------------------------------------------ writing
    def _writable(self) -> Path:
        if self.root is None:
            raise ModelError("this model store has no folder: it holds the shipped models only, read-only")
        self.root.mkdir(parents=True, exist_ok=True)
        return self.root

    @contextmanager
    def _locked(self):
        root = self._writable()
        with open(root / ".lock", "a+") as f:
            fcntl.flock(f, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    def _save_state(self, state: dict) -> None:
        root = self._writable()
        fd, tmp = tempfile.mkstemp(dir=root, prefix=".active.", suffix=".json")
        with os.fdopen(fd, "w") as f:
            json.dump(state, f, indent=1)
        os.replace(tmp, root / "active.json")

    def write(
        self, model: QuadraticSystem, report: dict, robot: str | None = None, *, promote_first: bool = True
    ) -> ModelVersion:
        """Write ``model`` (its fit ``report`` kept with it) as a new version beside the others.

        The version does not become active, except (``promote_first``) when its key has no model
        at all: then it is promoted (reason ``"first"``), so that a robot can be walked after
        its first identification.

        Args:
            model: the identified quadratic system.
            report: the identification's fit report (engine.identification.run.identify).
            robot: the robot's model name (default: the report's ``robot``).
        """
        robot = _check_robot(robot if robot is not None else str(report.get("robot", "")))
        d = self._writable() / robot
        d.mkdir(parents=True, exist_ok=True)
        fit = fit_figures(report, model)
        model = QuadraticSystem(
            model.com_height,
            model.sampling_period,
            model.A2,
            model.B2,
            model.C2,
            E2=model.E2,
            frame=model.frame,
            provenance=report,
        )
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".new.", suffix=".json")
        try:
            with os.fdopen(fd, "w") as f, self._locked():
                n = 1 + max((int(m.group(1)) for p in d.glob("v*.json") if (m := _VERSION_RE.match(p.stem))), default=0)
                version = f"v{n}"
                created = time.time()
                json.dump(
                    {
                        "format": FORMAT,
                        "robot": robot,
                        "version": version,
                        "created": created,
                        "fit": fit,
                        "model": model.to_dict(),
                    },
                    f,
                    indent=1,
                )
                f.flush()
                os.link(tmp, d / f"{version}.json")  # exclusive: fails rather than overwrite
                info = self.get(robot, version).info
                if promote_first:
                    state = self._state()
                    if self._active_in(state, robot, info.sampling_period, info.com_height, info.model_class) is None:
                        state["robots"].setdefault(robot, []).append(
                            {"version": version, "previous": None, "forced": False, "reason": "first", "at": created}
                        )
                        self._save_state(state)
        finally:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass
        return info

    def promote(self, robot: str, version: str, *, force: bool = False) -> ModelVersion:
        """Make ``version`` the active model of its key.

        Refused (PromotionRefusedError) unless its held-out ratio is below the active model's
        (or the key has none), or ``force``. Promoting the active version again is a no-op.
        """
        with self._locked():
            cand = self.get(robot, version).info
            state = self._state()
            current = self._active_in(state, robot, cand.sampling_period, cand.com_height, cand.model_class)
            if current is not None and current.info.version == cand.version:
                return cand
            if current is not None and not force:
                new, old = cand.score, current.info.score
                if new is None or old is None or not new < old:
                    raise PromotionRefusedError(robot, cand.version, current.info.version, new, old)
            state["robots"].setdefault(robot, []).append(
                {
                    "version": cand.version,
                    "previous": current.info.version if current else None,
                    "forced": bool(force),
                    "reason": "promote",
                    "at": time.time(),
                }
            )
            self._save_state(state)
        return cand

    def rollback(self, robot: str) -> ModelVersion | None:
        """Undo ``robot``'s last promotion; returns the model now active for that key (None: it has none)."""
        with self._locked():
            state = self._state()
            entries = state["robots"].get(_check_robot(robot), [])
            if not entries:
                raise PromotionRefusedError(
                    robot, None, None, None, None, reason=f"robot {robot!r} has no promotion to roll back"
                )
            undone = entries.pop()
            self._save_state(state)
            try:
                key = self.get(robot, undone["version"]).info
            except (UnknownModelVersionError, ModelError):
                return None
            now = self._active_in(state, robot, key.sampling_period, key.com_height, key.model_class)
        return now.info if now else None
