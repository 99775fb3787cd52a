"""The robot registry: TALOS built in, any other robot from a robot file (TOML).

:func:`load_robot` turns a name or a robot-file path into a :class:`Robot`: the pinocchio model
with a free-flyer root, the two sole frames, the rest posture of the upper body and the initial
half-sitting posture ``q_init``, plus the :class:`~engine.robots.params.RobotParameters` that
planning and the cart-table model need, with ``com_height`` and ``foot_spacing`` measured on
the model rather than typed in.

``q_init`` is found by whole-body IK (:mod:`engine.wholebody.ik`), not typed in: from a
reference half-sitting posture (TALOS: the SRDF's ``half_sitting``; a robot file: its
``posture.bend`` angles) the registry measures

    com_height = c_z - (z_left + z_right) / 2        [m]  (CoM above the soles)
    foot_spacing = y_left - y_right                   [m]  (sole frames, in the base frame)

then solves for the posture with both soles flat at z = 0, at (0, +-foot_spacing / 2), and the
CoM at (0, 0, com_height), straight above the feet midpoint.

A robot file (``robots/NAME.toml``; relative paths are relative to the file)::

    name = "hrp4c"                              # optional: the file's stem, which it must equal
    urdf = "../../shared/robots/hrp4c_description/urdf/HRP4Cmain.urdf"
    package_dirs = ["../../shared/robots"]      # folders that hold the package:// packages
    step_height = 0.04                          # optional [m]
    [sole_frames]                               # an existing frame name, or a parent + offset
    left = { parent = "L_ANKLE_R_LINK", offset = [0.0, 0.0, -0.093] }
    right = "r_sole"
    [sole]                                      # left sole rectangle [m], mirrored for the right
    length = 0.16
    width = 0.076
    center_x = 0.02
    center_y = 0.01
    [step_limits]                               # optional, StepLimits fields (TALOS's by default)
    max_forward = 0.25                          # [m]; min_lateral is derived from the sole and
    clearance = 0.01                            # the clearance [m] unless stated (then checked)
    [envelope]                                  # optional, Envelope fields (TALOS's by default)
    min_single_support = 0.6                    # [s]; also min_double_support [s], max_forward_speed,
    max_turn_rate = 0.2                         # max_backward_speed, max_lateral_speed [m/s] [rad/s]
    [envelope.cart_table]                       # optional: one engine's own narrower bounds (the same
    max_swing_speed = 0.75                      # fields, and max_swing_speed [m/s]; EngineEnvelope)
    [posture]
    torso_frame = "CHEST_Y_LINK"                # optional: checked upright in the rest posture
    bend = { L_HIP_P = -0.4, L_KNEE_P = 0.8 }   # reference half-sitting joint angles [rad]
    rest = { L_SHOULDER_R = 0.15 }              # upper-body rest angles [rad]

Joints not named in ``posture`` stay at 0, clamped into their limits.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import math
import sys
import threading
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pinocchio as pin

from engine.engine_names import ENGINE_NAMES
from engine.errors import EngineError, RobotError, UnknownRobotError
from engine.robots.params import (
    ENVELOPE_BOUNDS,
    TALOS,
    EngineEnvelope,
    Envelope,
    RobotParameters,
    SoleRectangle,
    StepLimits,
)
from engine.robots.robot import Robot
from engine.wholebody.ik import LegIK

SIDES = ("left", "right")
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_DATA_DIR = REPO_ROOT / "robots"  # the robot files shipped with the project
BUILTIN = ("talos",)


@dataclass(frozen=True)
class _Spec:
    """What a robot is built from, read off the built-in table or a robot file."""

    name: str
    urdf: Path
    package_dirs: tuple[Path, ...]
    sole_frames: Mapping[str, Any]  # side -> frame name, or (parent frame, SE3 placement)
    sole: SoleRectangle
    limits: StepLimits
    envelope: Envelope
    step_height: float
    bend: Mapping[str, float]
    rest: Mapping[str, float]
    torso_frame: str | None
    srdf: Path | None = None  # reference posture "half_sitting" from an SRDF
    source: str = "builtin"


# the one cache of built robots in a process (the service's catalog and its workers load
# through load_robot): key (kind, name or resolved robot-file path), see _resolve
_CACHE: dict[tuple[str, str], Robot] = {}
_LOCK = threading.Lock()


def robot_names(*, data_dir: str | Path | None = None) -> list[str]:
    """Names that :func:`load_robot` accepts: the built-ins, then the robot files' stems."""
    folder = Path(data_dir) if data_dir is not None else DEFAULT_DATA_DIR
    files = sorted(p.stem for p in folder.glob("*.toml")) if folder.is_dir() else []
    return list(BUILTIN) + [n for n in files if n not in BUILTIN]


def load_robot(name_or_path: str | Path, *, data_dir: str | Path | None = None) -> Robot:
    """The robot of a registry name or of a robot-file path, loaded once and cached.

    Args:
        name_or_path: "talos", the stem of a robot file in ``data_dir`` ("hrp4c"), or the path
            of a robot file (``*.toml``).
        data_dir: folder of robot files; default the project's ``robots/``.

    Raises:
        UnknownRobotError: a name that is neither built in nor a robot file.
        RobotError: a robot file that is broken (missing key, missing URDF, unknown frame...).
    """
    key = _resolve(name_or_path, data_dir)
    with _LOCK:
        robot = _CACHE.get(key)
        if robot is None:
            kind, where = key
            spec = _talos_spec() if kind == "builtin" else _read_robot_file(Path(where))
            robot = _build(spec)
            _CACHE[key] = robot
    return robot


def loaded(name_or_path: str | Path, *, data_dir: str | Path | None = None) -> Robot | None:
    """The robot :func:`load_robot` has built for this name or path, or None (builds nothing).

    Raises:
        UnknownRobotError, RobotError: as :func:`load_robot`, for a name or path that names no robot file.
    """
    with _LOCK:
        return _CACHE.get(_resolve(name_or_path, data_dir))


def robot_file(name_or_path: str | Path, *, data_dir: str | Path | None = None) -> Path | None:
    """The robot file :func:`load_robot` reads for this name or path (resolved), None for a built-in robot.

    Raises:
        UnknownRobotError, RobotError: as :func:`load_robot`, for a name or path that names no robot file.
    """
    kind, where = _resolve(name_or_path, data_dir)
    return Path(where) if kind == "file" else None


def load_robot_file(path: str | Path, *, cache: bool = True) -> Robot:
    """The robot of a robot file; ``cache=False`` builds it afresh and keeps nothing (robot check/init).

    Raises:
        RobotError: a robot file that is missing or broken.
    """
    if cache:
        return load_robot(str(Path(path).resolve()))
    path = Path(path).expanduser()
    if not path.is_file():
        raise RobotError(f"robot file {str(path)!r} does not exist", field="robot")
    return _build(_read_robot_file(path.resolve()))


def _resolve(name_or_path: str | Path, data_dir: str | Path | None) -> tuple[str, str]:
    text = str(name_or_path)
    if text in BUILTIN:
        return ("builtin", text)
    folder = Path(data_dir) if data_dir is not None else DEFAULT_DATA_DIR
    by_name = folder / f"{text}.toml"
    if "/" not in text and "\\" not in text and not text.endswith(".toml"):
        if by_name.is_file():
            return ("file", str(by_name.resolve()))
        raise UnknownRobotError(text, robot_names(data_dir=data_dir))
    path = Path(text).expanduser()
    if not path.is_file():
        raise RobotError(f"robot file {str(path)!r} does not exist", field="robot")
    return ("file", str(path.resolve()))


# ----------------------------------------------------------------------------------------
# built-in TALOS


def example_robot_data_dir() -> Path:
    """``share/example-robot-data`` of the installed example-robot-data package.

    example-robot-data >= 6 is a cmeel wheel with no Python module: its files live under
    ``<site-packages>/cmeel.prefix/share/example-robot-data``. The distribution's file list
    (importlib.metadata) finds them wherever pip put them; the sys.path scan is a fallback
    for installs without a RECORD.
    """
    marker = "example-robot-data/robots/talos_data/robots/talos_reduced.urdf"
    try:
        dist = importlib.metadata.distribution("example-robot-data")
        for f in dist.files or ():
            if str(f).replace("\\", "/").endswith(marker):
                return Path(str(dist.locate_file(f))).resolve().parents[3]
    except importlib.metadata.PackageNotFoundError:
        pass
    for entry in sys.path:
        candidate = Path(entry) / "cmeel.prefix" / "share" / "example-robot-data"
        if (candidate / "robots" / "talos_data" / "robots" / "talos_reduced.urdf").is_file():
            return candidate
    raise RobotError("TALOS needs the example-robot-data package (pip install example-robot-data)", field="robot")


def _talos_spec() -> _Spec:
    erd = example_robot_data_dir()
    talos = erd / "robots" / "talos_data"
    return _Spec(
        name="talos",
        urdf=talos / "robots" / "talos_reduced.urdf",
        # mesh URIs are package://example-robot-data/robots/talos_data/meshes/...
        package_dirs=(erd.parent,),
        sole_frames={"left": "left_sole_link", "right": "right_sole_link"},
        sole=TALOS.sole,
        limits=TALOS.limits,
        envelope=TALOS.envelope,
        step_height=TALOS.step_height,
        bend={},
        # half_sitting pitches the chest by 0.0068 rad; zero torso joints keep it upright
        rest={"torso_1_joint": 0.0, "torso_2_joint": 0.0},
        torso_frame="torso_2_link",
        srdf=talos / "srdf" / "talos.srdf",
    )


# ----------------------------------------------------------------------------------------
# robot files


def check_robot_file(path: str | Path) -> None:
    """Read a robot file and check that the files it names exist, building no model.

    Raises:
        RobotError: the file is missing or broken, or its URDF or a package dir is missing.
    """
    _read_robot_file(Path(path))


def _number(value, dotted: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise RobotError(f"robot file {where!r}: {dotted!r} must be a number, got {value!r}", field=dotted)
    return float(value)


def _envelope(doc: Mapping, where: str) -> Envelope:
    """The [envelope] table: the robot's bounds, and a sub-table per engine that narrows them ([envelope.cart_table])."""
    known = set(ENVELOPE_BOUNDS)
    own = {k: v for k, v in doc.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in doc.items() if isinstance(v, dict)}
    unknown = set(own) - known
    if unknown:
        raise RobotError(f"robot file {where!r}: unknown envelope keys {sorted(unknown)}", field="envelope")
    engines = []
    for name, table in tables.items():
        if name not in ENGINE_NAMES:
            raise RobotError(
                f"robot file {where!r}: [envelope.{name}] names no engine (known: {', '.join(ENGINE_NAMES)})",
                field=f"envelope.{name}",
            )
        bad = set(table) - known
        if bad:
            raise RobotError(
                f"robot file {where!r}: unknown envelope.{name} keys {sorted(bad)}", field=f"envelope.{name}"
            )
        engines.append(EngineEnvelope(name, **{k: _number(v, f"envelope.{name}.{k}", where) for k, v in table.items()}))
    return Envelope(**{k: _number(v, f"envelope.{k}", where) for k, v in own.items()}, engines=tuple(engines))


def _read_robot_file(path: Path) -> _Spec:
    try:
        with path.open("rb") as fh:
            doc = tomllib.load(fh)
    except OSError as exc:
        raise RobotError(f"cannot read robot file {str(path)!r}: {exc}", field="robot") from exc
    except tomllib.TOMLDecodeError as exc:
        raise RobotError(f"robot file {str(path)!r} is not valid TOML: {exc}", field="robot") from exc
    base = path.parent
    where = str(path)

    def need(table: Mapping, key: str, kind: type | tuple, dotted: str):
        if key not in table:
            raise RobotError(f"robot file {where!r}: missing key {dotted!r}", field=dotted)
        value = table[key]
        if not isinstance(value, kind) or isinstance(value, bool):
            raise RobotError(
                f"robot file {where!r}: {dotted!r} has the wrong type ({type(value).__name__})", field=dotted
            )
        return value

    def table(key: str, required: bool) -> Mapping:
        if key not in doc:
            if required:
                raise RobotError(f"robot file {where!r}: missing table [{key}]", field=key)
            return {}
        return need(doc, key, dict, key)

    # one name per robot: the file's stem, which the service's catalog, the CLI and the model store all use
    name = need(doc, "name", str, "name") if "name" in doc else path.stem
    if name != path.stem:
        raise RobotError(
            f"robot file {where!r}: name {name!r} differs from the file's name {path.stem!r}; a robot has one name"
            f" (the file's stem) in the command line, the service and the model store: rename the file or set"
            f" name = {path.stem!r}",
            field="name",
        )
    urdf = (base / need(doc, "urdf", str, "urdf")).resolve()
    if not urdf.is_file():
        raise RobotError(f"robot file {where!r}: urdf {str(urdf)!r} does not exist", field="urdf")
    dirs = []
    for k, d in enumerate(doc.get("package_dirs", [])):
        if not isinstance(d, str):
            raise RobotError(f"robot file {where!r}: 'package_dirs[{k}]' must be a path", field=f"package_dirs[{k}]")
        p = (base / d).resolve()
        if not p.is_dir():
            raise RobotError(f"robot file {where!r}: package dir {str(p)!r} does not exist", field=f"package_dirs[{k}]")
        dirs.append(p)

    soles_doc = table("sole_frames", True)
    soles: dict[str, Any] = {}
    for side in SIDES:
        key = f"sole_frames.{side}"
        entry = need(soles_doc, side, (str, dict), key)
        if isinstance(entry, str):
            soles[side] = entry
            continue
        parent = need(entry, "parent", str, f"{key}.parent")
        offset = need(entry, "offset", list, f"{key}.offset")
        rpy = entry.get("rpy", [0.0, 0.0, 0.0])
        if len(offset) != 3 or len(rpy) != 3 or not all(isinstance(v, (int, float)) for v in [*offset, *rpy]):
            raise RobotError(f"robot file {where!r}: {key}.offset and .rpy must be 3 numbers [m, rad]", field=key)
        placement = pin.SE3(pin.rpy.rpyToMatrix(*map(float, rpy)), np.array(offset, dtype=float))
        soles[side] = (str(entry.get("name", f"{side}_sole")), parent, placement)

    sole_doc = table("sole", True)
    try:
        sole = SoleRectangle(
            length=float(need(sole_doc, "length", (int, float), "sole.length")),
            width=float(need(sole_doc, "width", (int, float), "sole.width")),
            center_x=float(sole_doc.get("center_x", 0.0)),
            center_y=float(sole_doc.get("center_y", 0.0)),
        )
    except EngineError as exc:
        raise RobotError(f"robot file {where!r}: {exc.message}", field=exc.field) from exc

    limits_doc = table("step_limits", False)
    known = {f.name for f in dataclasses.fields(StepLimits)}
    unknown = set(limits_doc) - known
    if unknown:
        raise RobotError(f"robot file {where!r}: unknown step_limits keys {sorted(unknown)}", field="step_limits")
    envelope_doc = table("envelope", False)
    try:
        limits = StepLimits(**{k: _number(v, f"step_limits.{k}", where) for k, v in limits_doc.items()})
        envelope = _envelope(envelope_doc, where)
    except RobotError:
        raise
    except EngineError as exc:
        raise RobotError(f"robot file {where!r}: {exc.message}", field=exc.field) from exc

    posture = table("posture", False)
    angles = {}
    for group in ("bend", "rest"):
        g = posture.get(group, {})
        if not isinstance(g, dict) or not all(isinstance(v, (int, float)) for v in g.values()):
            raise RobotError(
                f"robot file {where!r}: posture.{group} must map joint names to angles [rad]", field=f"posture.{group}"
            )
        angles[group] = {k: float(v) for k, v in g.items()}
    torso = posture.get("torso_frame")
    if torso is not None and not isinstance(torso, str):
        raise RobotError(f"robot file {where!r}: posture.torso_frame must be a frame name", field="posture.torso_frame")

    return _Spec(
        name=name,
        urdf=urdf,
        package_dirs=tuple(dirs),
        sole_frames=soles,
        sole=sole,
        limits=limits,
        envelope=envelope,
        step_height=float(doc.get("step_height", 0.05)),
        bend=angles["bend"],
        rest=angles["rest"],
        torso_frame=torso,
        source=where,
    )


# ----------------------------------------------------------------------------------------
# building


def _build(spec: _Spec) -> Robot:
    try:
        model = pin.buildModelFromUrdf(str(spec.urdf), pin.JointModelFreeFlyer())
    except Exception as exc:  # pinocchio raises ValueError / RuntimeError on a bad URDF
        raise RobotError(f"{spec.name}: cannot build a model from {str(spec.urdf)!r}: {exc}", field="urdf") from exc

    sole_frames = {}
    for side in SIDES:
        entry = spec.sole_frames[side]
        if isinstance(entry, str):
            if not model.existFrame(entry):
                raise RobotError(f"{spec.name}: sole frame {entry!r} is not in the model", field=f"sole_frames.{side}")
            sole_frames[side] = entry
            continue
        name, parent, placement = entry
        if not model.existFrame(parent):
            raise RobotError(
                f"{spec.name}: frame {parent!r} (parent of the {side} sole) is not in the model",
                field=f"sole_frames.{side}.parent",
            )
        if model.existFrame(name):
            raise RobotError(
                f"{spec.name}: sole frame name {name!r} is already in the model", field=f"sole_frames.{side}.name"
            )
        pf = model.frames[model.getFrameId(parent)]
        model.addFrame(
            pin.Frame(name, pf.parentJoint, model.getFrameId(parent), pf.placement * placement, pin.FrameType.OP_FRAME)
        )
        sole_frames[side] = name
    if spec.torso_frame is not None and not model.existFrame(spec.torso_frame):
        raise RobotError(
            f"{spec.name}: torso frame {spec.torso_frame!r} is not in the model", field="posture.torso_frame"
        )

    q_ref = _reference_posture(model, spec)
    q_rest = q_ref.copy()
    _set_joints(model, q_rest, spec.rest, spec, "posture.rest")
    q_rest = _clamp(model, q_rest)

    try:
        ik = LegIK(model, sole_frames, q_rest)
    except RobotError as exc:
        raise RobotError(f"{spec.name}: {exc.message}", field=exc.field) from exc
    _check_torso_upright(model, q_rest, spec)

    # measure the reference legs with the upper body at rest, base at the origin
    q_ref = q_rest
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_ref)
    p_l = data.oMf[model.getFrameId(sole_frames["left"])].translation.copy()
    p_r = data.oMf[model.getFrameId(sole_frames["right"])].translation.copy()
    com = pin.centerOfMass(model, data, q_ref)
    base = data.oMi[1]
    com_height = float(com[2] - 0.5 * (p_l[2] + p_r[2]))
    foot_spacing = float((base.rotation.T @ (p_l - p_r))[1])
    if not foot_spacing > 0.0:
        raise RobotError(
            f"{spec.name}: the left sole is not left of the right one (spacing {foot_spacing:.3f} m)",
            field="sole_frames",
        )

    q_start = q_ref.copy()
    q_start[:2] -= 0.5 * (p_l[:2] + p_r[:2])
    q_start[2] -= 0.5 * (p_l[2] + p_r[2])
    half = 0.5 * foot_spacing
    try:
        q_init = ik.solve(
            np.array([[0.0, 0.0, com_height]]),
            {"left": np.array([[0.0, half, 0.0, 0.0]]), "right": np.array([[0.0, -half, 0.0, 0.0]])},
            q_start=q_start,
        ).q[0]
    except EngineError as exc:
        raise RobotError(
            f"{spec.name}: no half-sitting posture with the CoM {com_height:.3f} m over the feet: {exc.message}",
            field="posture",
        ) from exc

    try:
        params = RobotParameters(
            name=spec.name,
            com_height=com_height,
            sole=spec.sole,
            foot_spacing=foot_spacing,
            step_height=spec.step_height,
            limits=spec.limits,
            envelope=spec.envelope,
        )
    except EngineError as exc:
        raise RobotError(f"{spec.name}: {exc.message}", field=exc.field) from exc

    for a in (q_init, q_rest):
        a.setflags(write=False)
    return Robot(
        params=params,
        model=model,
        urdf_path=spec.urdf,
        package_dirs=spec.package_dirs,
        sole_frames=dict(sole_frames),
        q_init=q_init,
        q_rest=q_rest,
        joint_names=tuple(model.names[2:]),
        leg_joints=dict(ik.leg_joints),
        torso_frame=spec.torso_frame,
        mass=float(pin.computeTotalMass(model)),
        source=spec.source,
    )


def _reference_posture(model: pin.Model, spec: _Spec) -> np.ndarray:
    """The reference half-sitting q: the SRDF's half_sitting, or neutral + posture.bend + rest."""
    if spec.srdf is not None:
        try:
            pin.loadReferenceConfigurations(model, str(spec.srdf), False)
            q = np.array(model.referenceConfigurations["half_sitting"], dtype=float)
        except Exception as exc:
            raise RobotError(
                f"{spec.name}: no half_sitting posture in {str(spec.srdf)!r}: {exc}", field="srdf"
            ) from exc
        q[:7] = [0, 0, 0, 0, 0, 0, 1]
        return q
    q = pin.neutral(model)
    _set_joints(model, q, spec.bend, spec, "posture.bend")
    _set_joints(model, q, spec.rest, spec, "posture.rest")
    return _clamp(model, q)


def _set_joints(model: pin.Model, q: np.ndarray, angles: Mapping[str, float], spec: _Spec, field: str) -> None:
    for joint, value in angles.items():
        if not model.existJointName(joint):
            raise RobotError(f"{spec.name}: joint {joint!r} in {field} is not in the model", field=f"{field}.{joint}")
        jid = model.getJointId(joint)
        if model.nqs[jid] != 1:
            raise RobotError(f"{spec.name}: joint {joint!r} in {field} is not a 1-DOF joint", field=f"{field}.{joint}")
        lo, hi = model.lowerPositionLimit[model.idx_qs[jid]], model.upperPositionLimit[model.idx_qs[jid]]
        if not lo <= value <= hi:
            raise RobotError(
                f"{spec.name}: {field}.{joint} = {value} rad is outside [{lo:.4f}, {hi:.4f}]", field=f"{field}.{joint}"
            )
        q[model.idx_qs[jid]] = value


def _clamp(model: pin.Model, q: np.ndarray) -> np.ndarray:
    # some joints have 0 outside their range (HRP-4C's knees start at 0.0124 rad)
    out = q.copy()
    out[7:] = np.clip(q[7:], model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    return out


def _check_torso_upright(model: pin.Model, q_rest: np.ndarray, spec: _Spec) -> None:
    if spec.torso_frame is None:
        return
    data = model.createData()
    pin.framesForwardKinematics(model, data, q_rest)
    rel = data.oMi[1].rotation.T @ data.oMf[model.getFrameId(spec.torso_frame)].rotation
    tilt = math.acos(max(-1.0, min(1.0, rel[2, 2])))  # angle between the two z axes
    if tilt > 1e-9:
        raise RobotError(
            f"{spec.name}: the rest posture tilts {spec.torso_frame!r} by {tilt:.3g} rad from the base; "
            "set the torso joints in posture.rest so that the chest is upright",
            field="posture.rest",
        )
