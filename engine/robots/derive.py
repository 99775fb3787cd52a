"""A robot file derived from a URDF alone (``quadgait robot init``): every key guessed, with its reason.

What a robot file needs (docs/robots.md) and how each key is guessed, the robot read at its
neutral posture (every joint at 0, clamped into its limits; the base upright):

* **the legs**: for each side (left = +y of the base), the lowest joint of the robot; its chain from
  the root must hold at least 6 one-DOF joints, the 6th of which is the ankle (a toe joint below it
  is carried with the foot);
* **the sole frames**: a frame the URDF names ``*sole*`` on the foot, used as it is; else a frame at
  the lowest point of the foot's geometry, straight below the ankle joint, axes those of the base,
  attached to the ankle link (``{parent, offset, rpy}``). The foot's geometry is its collision
  geometry (boxes, spheres, cylinders, meshes read by trimesh), or its visual geometry when it
  has none;
* **the sole rectangle**: the largest axis-aligned rectangle inside the convex hull of the foot's
  points within ``SOLE_BAND`` of the lowest one (a sphere counts by its centre), the left foot's
  and the mirrored right foot's intersected (the format has one rectangle, mirrored);
* **the bend**: the three pitch joints of each leg (axis along the base's y) bent so that the foot
  stays flat (their rotations about y sum to 0) and the hip comes to ``HIP_DROP`` of the
  straight leg's hip-to-ankle distance, the knee bending forward; less when a joint would come
  within ``LIMIT_MARGIN`` of its limit;
* **the step limits**: TALOS's (engine.robots.params.StepLimits) scaled by the ratio of the leg
  lengths (hip-to-sole at the neutral posture), then each one checked by the whole-body IK on a
  short walk at that limit and shrunk by ``SHRINK`` until the IK follows it (or ``MAX_SHRINKS``);
* **the envelope**: the conservative default timing (0.8 s / 0.2 s, engine.planning.footsteps.Timing)
  and the speeds the step limits give at it (not measured: ``bench/bench_envelope.py`` measures);
* **the simulation's servos**: ``[simulation] stance_bandwidth = DERIVED_STANCE_BANDWIDTH``
  (engine.simulation.servo; why: the constant's comment);
* **the package folders**: for every ``package://NAME/...`` URI, the nearest folder above the
  URDF that holds ``NAME``.

Build and report are separate: :func:`derive_robot` returns a :class:`DerivedRobot` (the values
and a :class:`Guess` per key), :meth:`DerivedRobot.to_toml` writes the commented file.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pinocchio as pin

from engine.errors import EngineError, RobotError
from engine.robots.params import Envelope, SoleRectangle, StepLimits, min_lateral_of

SIDES = ("left", "right")
SOLE_BAND = 0.005  # [m] points this close above the lowest one make the footprint
HIP_DROP = 0.93  # hip-to-ankle distance of the bent leg over the straight one (HRP-4C's bend: 0.93)
LIMIT_MARGIN = 0.1  # [rad] the bend keeps every leg joint this far inside its limits
# the bend's ankle pitch uses at most this share of the ankle's range on its side: Romeo's ankle
# (-0.52 rad) at the 0.93 bend (-0.38 rad) left its walks 0.053 m strides (the swing foot, held
# flat while it lifts, needs more dorsiflexion), at -0.25 rad 0.10 m
ANKLE_PITCH_SHARE = 0.5
# standing spacing over the hip roll joints' distance when the URDF's feet stand wider: the swing
# leg tilts by (step width - hip half-distance) over its length when the CoM is over the stance
# foot, the stance leg by the hip half-distance. Measured on the G1 (ankle roll +-0.262 rad,
# /tmp probe, 4 steps of 0.1 m, widths 1.0 and 1.15 x the spacing, 1.4 s / 0.4 s): peak ankle
# roll 0.249 / IK failure at the URDF's 1.02, 0.231 / 0.252 at 0.86, 0.228 / 0.232 at 0.76
NARROW = 0.75
SHRINK = 0.8  # a step limit the IK cannot follow is multiplied by this
# the servos' loaded bandwidth written into a derived file's [simulation] table (engine.simulation.servo;
# TALOS's built-in default is 200 rad/s, where its torques stay inside their bounds on the fast walk).
# Measured on the G1 (8 steps of 0.15 m at 0.8 s / 0.2 s, online II, MuJoCo): 100 rad/s walked,
# 150 fell, 200 drifted (its narrow soles rock and turn 0.03 rad after the last step), 250 walked
# with 2.3 mm of slip; 300 and 400 walked with every engine, slip 0.4 mm, yaw slip under 1 mrad,
# no torque at its bound
DERIVED_STANCE_BANDWIDTH = 300.0  # [rad/s]
MAX_SHRINKS = 6
REASON_CHARS = 240  # a shrunk limit's reason, as its comment in the written file, is cut to this many characters
# TALOS (talos_reduced.urdf), hip pitch joint to sole frame at the neutral posture, 0.812 m as
# leg_length_of measures it (tests/test_derive.py measures it again against this figure)
TALOS_LEG = 0.812  # [m]
TALOS_STEP_HEIGHT = 0.05  # [m]
TALOS_LATERAL_ROOM = StepLimits().max_lateral - 0.17  # [m] TALOS's sideways step beyond its 0.17 m spacing


@dataclass(frozen=True)
class Guess:
    """One key of the robot file and why it has that value.

    Attributes:
        key: dotted key of the robot file ("sole.length", "step_limits.max_forward"...).
        value: the value written.
        why: the reason, one sentence.
    """

    key: str
    value: Any
    why: str


@dataclass(frozen=True)
class DerivedRobot:
    """A robot file's content derived from a URDF.

    Attributes:
        name: the robot's name (the URDF's robot name, lower case).
        urdf: the URDF [absolute path].
        package_dirs: folders that hold the meshes' packages [absolute paths].
        sole_frames: side -> frame name, or {"name", "parent", "offset" [m], "rpy" [rad]}.
        sole: the left sole rectangle.
        bend: reference half-sitting joint angles [rad].
        rest: upper-body rest angles [rad].
        torso_frame: frame kept upright, or None.
        step_height: swing apex [m].
        limits: step limits.
        envelope: walking envelope.
        leg_length: hip pitch joint to sole at the neutral posture [m].
        guesses: every key with its reason, in the file's order.
    """

    name: str
    urdf: Path
    package_dirs: tuple[Path, ...]
    sole_frames: Mapping[str, Any]
    sole: SoleRectangle
    bend: Mapping[str, float]
    rest: Mapping[str, float]
    torso_frame: str | None
    step_height: float
    limits: StepLimits
    envelope: Envelope
    leg_length: float
    guesses: tuple[Guess, ...]

    def why(self, key: str) -> str:
        """The reason given for ``key`` ("" when none)."""
        return next((g.why for g in self.guesses if g.key == key), "")

    def to_toml(self, out: str | Path | None = None) -> str:
        """The commented robot file; paths relative to ``out``'s folder (absolute without ``out``)."""
        base = Path(out).resolve().parent if out is not None else None

        def path(p: Path) -> str:
            return _toml_str(os.path.relpath(p, base) if base is not None else str(p))

        def comment(key: str) -> str:
            w = self.why(key)
            return f"  # {w}" if w else ""

        lines = [
            f"# {self.name}: robot file written by `quadgait robot init` from {self.urdf.name}.",
            "# Every value below was guessed from the URDF; the comment says how. Check it with",
            "# `quadgait robot check FILE`; the format is docs/robots.md.",
            f"name = {_toml_str(self.name)}",
            f"urdf = {path(self.urdf)}",
            f"package_dirs = [{', '.join(path(p) for p in self.package_dirs)}]{comment('package_dirs')}",
            f"step_height = {self.step_height:.3f}{comment('step_height')}",
            "",
            "[sole_frames]",
        ]
        for side in SIDES:
            entry = self.sole_frames[side]
            if isinstance(entry, str):
                lines.append(f"{side} = {_toml_str(entry)}{comment(f'sole_frames.{side}')}")
            else:
                off = ", ".join(f"{v:.6g}" for v in entry["offset"])
                rpy = ", ".join(f"{v:.6g}" for v in entry["rpy"])
                lines.append(
                    f"{side} = {{ name = {_toml_str(entry['name'])}, parent = {_toml_str(entry['parent'])}, "
                    f"offset = [{off}], rpy = [{rpy}] }}{comment(f'sole_frames.{side}')}"
                )
        s = self.sole
        lines += [
            "",
            f"[sole]{comment('sole')}",
            f"length = {s.length:.4f}  # [m]",
            f"width = {s.width:.4f}  # [m]",
            f"center_x = {s.center_x:.4f}  # [m]",
            f"center_y = {s.center_y:.4f}  # [m] outwards for the left foot; mirrored for the right",
            "",
            "[step_limits]",
        ]
        for f in dataclasses.fields(StepLimits):
            v = getattr(self.limits, f.name)
            if f.name == "min_lateral":
                continue  # derived from the sole and the clearance by the loader
            lines.append(f"{f.name} = {v:.4f}{comment(f'step_limits.{f.name}')}")
        lines += ["", f"[envelope]{comment('envelope')}"]
        for name, v in self.envelope.bounds().items():
            if v is not None:  # an unbounded one (max_swing_speed) is left out: the loader's default
                lines.append(f"{name} = {v:.4f}")
        lines += ["", "[posture]"]
        if self.torso_frame is not None:
            lines.append(f"torso_frame = {_toml_str(self.torso_frame)}{comment('posture.torso_frame')}")
        lines.append(f"bend = {_inline(self.bend)}{comment('posture.bend')}")
        lines.append(f"rest = {_inline(self.rest)}{comment('posture.rest')}")
        lines += ["", f"[simulation]{comment('simulation')}"]
        lines += [f"stance_bandwidth = {DERIVED_STANCE_BANDWIDTH:.1f}  # [rad/s]"]
        return "\n".join(lines) + "\n"


def _toml_str(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _inline(d: Mapping[str, float]) -> str:
    return "{ " + ", ".join(f"{k} = {v:.4f}" for k, v in d.items()) + " }" if d else "{}"


# ----------------------------------------------------------------------------------------
# reading the URDF


def _neutral(model: pin.Model) -> np.ndarray:
    q = pin.neutral(model)
    q[7:] = np.clip(q[7:], model.lowerPositionLimit[7:], model.upperPositionLimit[7:])
    return q


def _joint_axis_world(model: pin.Model, data: pin.Data, q: np.ndarray, j: int) -> np.ndarray:
    v = np.zeros(model.nv)
    v[model.idx_vs[j]] = 1.0
    pin.forwardKinematics(model, data, q, v)
    w = data.v[j].angular
    return data.oMi[j].rotation @ (w / max(np.linalg.norm(w), 1e-12))


def _legs(model: pin.Model, data: pin.Data) -> dict[str, list[int]]:
    """side -> the leg's 1-DOF joint ids from the root down (at least 6)."""
    legs = {}
    base = data.oMi[1]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        best, best_key = None, (math.inf, 0)
        for j in range(2, model.njoints):
            p = base.actInv(data.oMi[j].translation)
            # the lowest joint; of joints at one height (TALOS's ankle pitch and roll) the deepest
            key = (round(float(p[2]), 3), -len(model.supports[j]))
            if sign * p[1] > 1e-4 and key < best_key:
                best, best_key = j, key
        if best is None:
            raise RobotError(f"no joint on the {side} side (y {'>' if sign > 0 else '<'} 0) of the base", field="urdf")
        chain = [j for j in model.supports[best] if j > 1]
        if len(chain) < 6 or any(model.nqs[j] != 1 for j in chain[:6]):
            names = [model.names[j] for j in chain]
            raise RobotError(
                f"the {side} leg (root to {model.names[best]!r}: {names}) does not start with 6 one-DOF joints",
                field="urdf",
            )
        legs[side] = chain
    return legs


def package_dirs_of(urdf: Path, root: ET.Element) -> tuple[tuple[Path, ...], list[str]]:
    """The folders holding every ``package://NAME`` of the URDF's meshes, and the NAMEs not found."""
    names = sorted({m.group(1) for m in re.finditer(r"package://([^/]+)/", ET.tostring(root, encoding="unicode"))})
    dirs, missing = [], []
    for name in names:
        for parent in urdf.resolve().parents:
            if (parent / name).is_dir():
                if parent not in dirs:
                    dirs.append(parent)
                break
        else:
            missing.append(name)
    return tuple(dirs), missing


def _resolve_mesh(uri: str, urdf: Path, dirs: tuple[Path, ...]) -> Path | None:
    if uri.startswith("package://"):
        rest = uri[len("package://") :]
        for d in dirs:
            if (d / rest).is_file():
                return d / rest
        return None
    p = Path(uri[len("file://") :] if uri.startswith("file://") else uri)
    p = p if p.is_absolute() else urdf.parent / p
    return p if p.is_file() else None


def _origin(el: ET.Element) -> pin.SE3:
    o = el.find("origin")
    xyz = [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
    rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.array(xyz))


def _required(el: ET.Element, name: str, urdf: Path) -> str:
    """The attribute ``name`` that the URDF requires of a geometry element (a RobotError without it)."""
    value = el.get(name)
    if value is None:
        raise RobotError(f"URDF {str(urdf)!r}: a <{el.tag}> geometry has no {name!r} attribute", field="urdf")
    return value


def _shape_points(geom: ET.Element, urdf: Path, dirs: tuple[Path, ...]) -> tuple[np.ndarray, str] | None:
    """Points of one URDF geometry in its own frame (a sphere: its centre lowered by r, later), and its kind."""
    box, sphere, cyl, mesh = (geom.find(k) for k in ("box", "sphere", "cylinder", "mesh"))
    if box is not None:
        sx, sy, sz = (0.5 * float(v) for v in _required(box, "size", urdf).split())
        pts = np.array([[a, b, c] for a in (-sx, sx) for b in (-sy, sy) for c in (-sz, sz)])
        return pts, "box"
    if sphere is not None:
        return np.array([[0.0, 0.0, 0.0, float(_required(sphere, "radius", urdf))]]), "sphere"
    if cyl is not None:
        r, h = float(_required(cyl, "radius", urdf)), 0.5 * float(_required(cyl, "length", urdf))
        a = np.linspace(0, 2 * math.pi, 24, endpoint=False)
        ring = np.column_stack([r * np.cos(a), r * np.sin(a)])
        pts = np.vstack([np.column_stack([ring, np.full(24, z)]) for z in (-h, h)])
        return pts, "cylinder"
    if mesh is not None:
        path = _resolve_mesh(mesh.get("filename", ""), urdf, dirs)
        if path is None:
            return None
        import trimesh  # only here: loading a mesh is the one place that needs it

        m = trimesh.load_mesh(str(path))  # what trimesh.load(force="mesh") wraps, typed as a Trimesh
        scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
        return np.asarray(m.vertices, dtype=float) * scale, f"mesh {path.name}"
    return None


def _foot_points(
    model: pin.Model, data: pin.Data, root: ET.Element, ankle: int, urdf: Path, dirs: tuple[Path, ...], kind: str
) -> tuple[np.ndarray, list[str]]:
    """World points of the ``kind`` ("collision" / "visual") geometry of the links at or below ``ankle``."""
    links = {el.get("name"): el for el in root.findall("link")}
    pts, kinds = [], []
    for f in model.frames:
        if f.type != pin.FrameType.BODY or f.name not in links:
            continue
        if ankle not in model.supports[f.parentJoint]:
            continue
        o_link = data.oMi[f.parentJoint] * f.placement
        for el in links[f.name].findall(kind):
            g = el.find("geometry")
            got = None if g is None else _shape_points(g, urdf, dirs)
            if got is None:
                continue
            local, what = got
            m = o_link * _origin(el)
            if what == "sphere":
                c = m.act(local[0, :3])
                p = c - np.array([0.0, 0.0, local[0, 3]])  # its lowest point, at its centre's x, y
                pts.append(p[None])
            else:
                pts.append(local @ m.rotation.T + m.translation)
            kinds.append(what)
    return (np.vstack(pts) if pts else np.zeros((0, 3))), kinds


def _hull(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull of 2-D points (monotone chain), shape (K, 2)."""
    p = np.unique(np.round(points, 9), axis=0)
    if len(p) < 3:
        return p

    def half(pts):
        out: list = []
        for q in pts:
            while len(out) >= 2 and _cross(out[-1] - out[-2], q - out[-2]) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _cross(a: np.ndarray, b: np.ndarray) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


def _y_range(hull: np.ndarray, x: float) -> tuple[float, float]:
    ys = []
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        lo, hi = min(a[0], b[0]), max(a[0], b[0])
        if lo - 1e-12 <= x <= hi + 1e-12:
            ys.append(a[1] if hi - lo < 1e-12 else a[1] + (b[1] - a[1]) * (x - a[0]) / (b[0] - a[0]))
            if hi - lo < 1e-12:
                ys.append(b[1])
    return (min(ys), max(ys)) if ys else (0.0, 0.0)


def inscribed_rectangle(points: np.ndarray) -> tuple[float, float, float, float]:
    """The largest axis-aligned rectangle (x0, x1, y0, y1) inside the convex hull of 2-D points [m].

    A rectangle lies in a convex polygon iff its two vertical edges do: for trims of the hull's
    x extent (0-25 % each end), the edges' common y interval, the largest area kept.
    """
    hull = _hull(points)
    if len(hull) < 3:
        raise RobotError(f"the sole's footprint has {len(hull)} distinct points: no area", field="sole")
    xmin, xmax = hull[:, 0].min(), hull[:, 0].max()
    span = xmax - xmin
    best = (0.0, (xmin, xmax, 0.0, 0.0))
    for a in np.linspace(0.0, 0.25, 11):
        for b in np.linspace(0.0, 0.25, 11):
            x0, x1 = xmin + a * span, xmax - b * span
            l0, h0 = _y_range(hull, x0)
            l1, h1 = _y_range(hull, x1)
            y0, y1 = max(l0, l1), min(h0, h1)
            area = (x1 - x0) * (y1 - y0)
            if y1 > y0 and area > best[0] + 1e-12:
                best = (area, (x0, x1, y0, y1))
    return best[1]


# ----------------------------------------------------------------------------------------
# deriving


def leg_length_of(model: pin.Model, legs: Mapping[str, list[int]], sole_z: Mapping[str, float]) -> float:
    """Mean height of the first pitch joint (the hip) above the sole at the neutral posture [m]."""
    data = model.createData()
    q = _neutral(model)
    pin.forwardKinematics(model, data, q)
    out = []
    for side in SIDES:
        pitch = [j for j in legs[side][:6] if abs(_joint_axis_world(model, data, q, j)[1]) > 0.9]
        top = pitch[0] if pitch else legs[side][0]
        out.append(data.oMi[top].translation[2] - sole_z[side])
    return float(np.mean(out))


def derive_robot(urdf: str | Path, *, name: str | None = None, check: bool = True) -> DerivedRobot:
    """Guess every key of a robot file from a URDF (module docstring).

    Args:
        urdf: the URDF file.
        name: the robot's name; default the URDF's robot name, lower case.
        check: check the step limits by the whole-body IK (and shrink them until it follows).

    Raises:
        RobotError: no two legs of 6 joints, no foot geometry, no bend keeping the joints
            inside their limits...
    """
    urdf = Path(urdf).expanduser().resolve()
    if not urdf.is_file():
        raise RobotError(f"URDF {str(urdf)!r} does not exist", field="urdf")
    try:
        root = ET.parse(urdf).getroot()
        model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
    except Exception as exc:  # ElementTree / pinocchio errors on a bad file
        raise RobotError(f"cannot read URDF {str(urdf)!r}: {exc}", field="urdf") from exc
    guesses: list[Guess] = []
    say = lambda key, value, why: guesses.append(Guess(key, value, why))  # noqa: E731
    rname = name or re.sub(r"[^a-z0-9_]+", "_", (root.get("name") or urdf.stem).lower()).strip("_") or urdf.stem
    say(
        "name",
        rname,
        "the URDF's robot name" if name is None else "given (the robot file's stem: its one name everywhere)",
    )
    dirs, missing = package_dirs_of(urdf, root)
    say(
        "package_dirs",
        dirs,
        "folders above the URDF holding its package:// packages"
        + (f"; not found: {', '.join(missing)} (meshes from them are not read)" if missing else ""),
    )

    data = model.createData()
    q0 = _neutral(model)
    pin.framesForwardKinematics(model, data, q0)
    legs = _legs(model, data)

    sole_frames: dict[str, Any] = {}
    rects = {}
    sole_z = {}
    for side in SIDES:
        ankle = legs[side][5]
        # a link first (TALOS: left_sole_link, not the fixed joint leg_left_sole_fix_joint that carries it)
        named = sorted(
            (
                f
                for f in model.frames
                if "sole" in f.name.lower() and ankle in model.supports[f.parentJoint] and f.type != pin.FrameType.JOINT
            ),
            key=lambda f: (f.type != pin.FrameType.BODY, len(f.name)),
        )
        pts, kinds = _foot_points(model, data, root, ankle, urdf, dirs, "collision")
        source = "collision"
        if len(pts) == 0:
            pts, kinds = _foot_points(model, data, root, ankle, urdf, dirs, "visual")
            source = "visual"
        if len(pts) == 0 and not named:
            raise RobotError(
                f"the {side} foot (below joint {model.names[ankle]!r}) has no sole frame and no geometry read "
                "(collision or visual; meshes need their package folder)",
                field=f"sole_frames.{side}",
            )
        ankle_link = next(f for f in model.frames if f.type == pin.FrameType.BODY and f.parentJoint == ankle)
        if named:
            frame = named[0]
            o_sole = data.oMf[model.getFrameId(frame.name)]
            sole_frames[side] = frame.name
            say(f"sole_frames.{side}", frame.name, "a sole frame the URDF names, on the foot")
        else:
            z = float(pts[:, 2].min())
            p_ankle = data.oMi[ankle].translation
            o_sole = pin.SE3(data.oMi[1].rotation, np.array([p_ankle[0], p_ankle[1], z]))
            rel = data.oMf[model.getFrameId(ankle_link.name)].actInv(o_sole)
            sole_frames[side] = {
                "name": f"{side}_sole",
                "parent": ankle_link.name,
                "offset": [float(v) + 0.0 for v in np.round(rel.translation, 9)],
                "rpy": [float(v) + 0.0 for v in np.round(pin.rpy.matrixToRpy(rel.rotation), 12)],
            }
            kinds_s = ", ".join(sorted(set(k.split(" ")[0] for k in kinds)))
            say(
                f"sole_frames.{side}",
                sole_frames[side],
                f"straight below joint {model.names[ankle]!r} at the lowest point of its {source} geometry "
                f"({kinds_s}), {-(rel.translation[2]):.4f} m below {ankle_link.name!r}",
            )
        sole_z[side] = float(o_sole.translation[2])
        if len(pts):
            local = (pts - o_sole.translation) @ o_sole.rotation
            band = local[local[:, 2] < local[:, 2].min() + SOLE_BAND]
            rects[side] = (inscribed_rectangle(band[:, :2]), source, len(band))
    if len(rects) < 2:
        raise RobotError("cannot derive the sole rectangle: a foot has no geometry", field="sole")
    (lx0, lx1, ly0, ly1), source, n_pts = rects["left"]
    (rx0, rx1, ry0, ry1), _, _ = rects["right"]
    x0, x1 = max(lx0, rx0), min(lx1, rx1)
    y0, y1 = max(ly0, -ry1), min(ly1, -ry0)  # the right foot mirrored onto the left
    sole = SoleRectangle(length=x1 - x0, width=y1 - y0, center_x=0.5 * (x0 + x1), center_y=0.5 * (y0 + y1))
    say(
        "sole",
        sole,
        f"the largest rectangle inside the {source} footprint ({n_pts} points within {SOLE_BAND * 1e3:.0f} mm"
        f" of the lowest), left and mirrored right feet intersected: x {x0:+.3f}..{x1:+.3f}, y {y0:+.3f}..{y1:+.3f} m",
    )

    leg_length = leg_length_of(model, legs, sole_z)
    scale = leg_length / TALOS_LEG
    step_height = round(TALOS_STEP_HEIGHT * min(scale, 1.0), 3)
    say("step_height", step_height, f"TALOS's {TALOS_STEP_HEIGHT} m x the leg ratio {scale:.2f} (at most 1)")

    bend, bend_why = _bend(model, legs, q0)
    say("posture.bend", bend, bend_why)
    torso = _torso_frame(model, legs)
    if torso is not None:
        say("posture.torso_frame", torso, "a frame named torso/chest/trunk above the legs, kept upright")
    say("posture.rest", {}, "every other joint at 0 (or its nearest limit): set the arms' rest here")

    # TALOS's limits scaled by the legs; lateral: the room beside the standing spacing scaled
    q_bent = q0.copy()
    for jname, v in bend.items():
        q_bent[model.idx_qs[model.getJointId(jname)]] = v
    spacing = _spacing(model, sole_frames, sole_z, q_bent)  # the bend's (what the registry measures)
    talos = StepLimits()
    limits = StepLimits(
        max_forward=round(talos.max_forward * scale, 3),
        max_backward=round(talos.max_backward * scale, 3),
        max_lateral=round(max(spacing, min_lateral_of(sole, talos.clearance)) + TALOS_LATERAL_ROOM * scale, 3),
        max_yaw=talos.max_yaw,
        clearance=talos.clearance,
    )
    envelope = _envelope(limits, spacing)
    derived = DerivedRobot(
        name=rname,
        urdf=urdf,
        package_dirs=dirs,
        sole_frames=sole_frames,
        sole=sole,
        bend=bend,
        rest={},
        torso_frame=torso,
        step_height=step_height,
        limits=limits,
        envelope=envelope,
        leg_length=leg_length,
        guesses=tuple(guesses),
    )
    why = {
        "max_forward": f"TALOS's {talos.max_forward} m x the leg ratio {scale:.2f} ({leg_length:.3f} m / {TALOS_LEG} m)",
        "max_backward": f"TALOS's {talos.max_backward} m x the leg ratio {scale:.2f}",
        "max_lateral": f"the standing spacing {spacing:.3f} m + TALOS's {TALOS_LATERAL_ROOM:.2f} m sideways step x {scale:.2f}",
        "max_yaw": "TALOS's",
        "clearance": "TALOS's",
    }
    if check:
        derived, why = _fit_limits(derived, why, spacing)
    extra = [Guess(f"step_limits.{k}", getattr(derived.limits, k), w) for k, w in why.items()]
    extra.append(
        Guess(
            "simulation",
            {"stance_bandwidth": DERIVED_STANCE_BANDWIDTH},
            f"the MuJoCo servos' loaded bandwidth {DERIVED_STANCE_BANDWIDTH:.0f} rad/s (engine.simulation.servo):"
            " measured on the G1, whose narrow soles rock at TALOS's 200 rad/s (engine.robots.derive)",
        )
    )
    extra.append(
        Guess(
            "envelope",
            derived.envelope,
            "the default timing 0.8 s / 0.2 s and the speeds the step limits give at it; not measured "
            "(bench/bench_envelope.py measures a robot's envelope)",
        )
    )
    return dataclasses.replace(derived, guesses=derived.guesses + tuple(extra))


def _envelope(limits: StepLimits, spacing: float) -> Envelope:
    period = 1.0  # [s] 0.8 s single + 0.2 s double support
    up = lambda v: math.ceil(v * 1e4 - 1e-6) / 1e4  # noqa: E731  written with 4 decimals, never below the limit's speed
    return Envelope(
        min_single_support=0.8,
        min_double_support=0.2,
        max_forward_speed=up(limits.max_forward / period),
        max_backward_speed=up(limits.max_backward / period),
        # a sideways walk moves its leading foot out by the room beside the spacing every two steps
        max_lateral_speed=up(max(limits.max_lateral - spacing, 0.002) / (2 * period)),
        # a turning walk turns its leading foot by max_yaw every two steps (engine.planning.feasibility)
        max_turn_rate=up(limits.max_yaw / (2 * period)),
    )


def _spacing(model: pin.Model, sole_frames: Mapping[str, Any], sole_z, q0: np.ndarray) -> float:
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    ys = {}
    for side in SIDES:
        e = sole_frames[side]
        if isinstance(e, str):
            ys[side] = data.oMf[model.getFrameId(e)].translation[1]
        else:
            m = data.oMf[model.getFrameId(e["parent"])] * pin.SE3(pin.rpy.rpyToMatrix(*e["rpy"]), np.array(e["offset"]))
            ys[side] = m.translation[1]
    return float(ys["left"] - ys["right"])


def _bend(model: pin.Model, legs: Mapping[str, list[int]], q0: np.ndarray) -> tuple[dict[str, float], str]:
    """The half-sitting bend: pitch (knee forward, foot flat) and roll (feet brought in, foot flat).

    Pitch: hip, knee and ankle pitch lower the hip to HIP_DROP of the straight leg, less when a
    joint would come within LIMIT_MARGIN of its limit or the ankle would use more than
    ANKLE_PITCH_SHARE of its range on the bend's side (the swing foot's lift and the rear foot's
    push need the rest: Romeo's ankle stops at -0.52 rad).

    Roll: when the soles stand wider than NARROW x the hip roll joints' distance, the hip rolls
    the leg inwards and the ankle rolls the foot back flat by the same angle, so that the
    standing spacing is that (module constant NARROW: why).
    """
    data = model.createData()
    pin.forwardKinematics(model, data, q0)
    per_side = {}
    for side in SIDES:
        chain = legs[side][:6]
        axes = {j: _joint_axis_world(model, data, q0, j) for j in chain}
        pitch = [j for j in chain if abs(axes[j][1]) > 0.9]
        if len(pitch) != 3:
            raise RobotError(
                f"the {side} leg has {len(pitch)} pitch joints (axis along y), not 3 (hip, knee, ankle): "
                "write posture.bend by hand",
                field="posture.bend",
            )
        hip, knee, ankle = pitch
        a = float(np.linalg.norm(data.oMi[knee].translation - data.oMi[hip].translation))
        b = float(np.linalg.norm(data.oMi[ankle].translation - data.oMi[knee].translation))
        # |hip - ankle|^2 = a^2 + b^2 + 2 a b cos(phi): phi the knee flexion for the wanted distance
        d = HIP_DROP * (a + b)
        phi = math.acos(max(-1.0, min(1.0, (d * d - a * a - b * b) / (2 * a * b))))
        per_side[side] = (hip, knee, ankle, axes, phi)
    phi = min(p[4] for p in per_side.values())
    roll, roll_why = _roll_bend(model, data, legs)
    for _ in range(20):
        bend, worst, ankle_share = {}, math.inf, 0.0
        for side, (hip, knee, ankle, axes, _p) in per_side.items():
            # a positive rotation about +y swings the shank's lower end backwards: the knee bends
            # forward; hip and ankle each take half of it back so that the foot stays flat
            for j, world in ((hip, -0.5 * phi), (knee, phi), (ankle, -0.5 * phi)):
                v = world / math.copysign(1.0, axes[j][1])
                i = model.idx_qs[j]
                lo, hi = model.lowerPositionLimit[i], model.upperPositionLimit[i]
                worst = min(worst, v - lo, hi - v)
                if j == ankle:
                    ankle_share = max(ankle_share, v / (lo if v < 0 else hi))
                bend[model.names[j]] = round(v, 4)
        if worst >= LIMIT_MARGIN and ankle_share <= ANKLE_PITCH_SHARE:
            for name, v in roll.items():
                i = model.idx_qs[model.getJointId(name)]
                worst = min(worst, v - model.lowerPositionLimit[i], model.upperPositionLimit[i] - v)
            bend.update(roll)
            return bend, (
                f"hip, knee and ankle pitch bent by {phi:.3f} rad at the knee (hip-to-ankle at most {HIP_DROP:.2f} of"
                f" the straight leg, foot flat, the ankle using {ankle_share:.0%} of its range on that side);"
                f" {roll_why}; every bent joint at least {worst:.2f} rad inside its limits"
            )
        phi *= 0.8
    raise RobotError(
        f"no knee bend keeps the leg joints {LIMIT_MARGIN} rad inside their limits: write posture.bend by hand",
        field="posture.bend",
    )


def _roll_bend(model: pin.Model, data: pin.Data, legs: Mapping[str, list[int]]) -> tuple[dict[str, float], str]:
    """Hip and ankle roll angles bringing the feet in to NARROW x the hip roll joints' distance."""
    ys, hips, feet, rolls = {}, {}, {}, {}
    for side in SIDES:
        chain = legs[side][:6]
        axes = {j: _joint_axis_world(model, data, _neutral(model), j) for j in chain}
        roll = [j for j in chain if abs(axes[j][0]) > 0.9]
        if len(roll) < 2:
            return {}, "no hip and ankle roll joints: the feet stand as the URDF has them"
        hip, ankle = roll[0], roll[-1]
        hips[side], feet[side] = data.oMi[hip].translation, data.oMi[ankle].translation
        rolls[side] = (hip, ankle, axes)
        ys[side] = float(feet[side][1])
    hip_distance = float(hips["left"][1] - hips["right"][1])
    spacing = ys["left"] - ys["right"]
    target = NARROW * hip_distance
    if spacing <= target:
        return {}, f"the feet stand {spacing:.3f} m apart, within {NARROW} x the hips' {hip_distance:.3f} m: not rolled"
    bend = {}
    for side, sign in (("left", 1.0), ("right", -1.0)):
        hip, ankle, axes = rolls[side]
        length = float(hips[side][2] - feet[side][2])
        beta = math.asin(min(1.0, 0.5 * (spacing - target) / length))
        # a rotation about +x moves a point below the hip towards +y: the left leg rolls by -beta
        for j, world in ((hip, -sign * beta), (ankle, sign * beta)):
            bend[model.names[j]] = round(world / math.copysign(1.0, axes[j][0]), 4)
    return bend, (
        f"hip and ankle roll by {beta:.3f} rad, feet in from {spacing:.3f} m towards {NARROW} x the hips'"
        f" {hip_distance:.3f} m (room in the ankle roll for the swing leg over a wide step)"
    )


def _torso_frame(model: pin.Model, legs: Mapping[str, list[int]]) -> str | None:
    leg_joints = {j for c in legs.values() for j in c}
    found = [
        f.name
        for f in model.frames
        if f.type == pin.FrameType.BODY
        and re.search(r"torso|chest|trunk", f.name.lower())
        and f.parentJoint not in leg_joints
    ]
    # the plainest name: "torso_link" before "ImuTorsoAccelerometer_frame"
    return min(found, key=lambda n: (not re.fullmatch(r"(torso|chest|trunk)(_link)?", n.lower()), len(n)), default=None)


# ----------------------------------------------------------------------------------------
# checking the step limits by IK


def _fit_limits(derived: DerivedRobot, why: dict[str, str], spacing: float) -> tuple[DerivedRobot, dict[str, str]]:
    """Shrink each step limit until the IK follows a short walk at it (engine.robots.check)."""
    from engine.robots.check import family_problems  # below derive: the check loads a written file

    for _ in range(MAX_SHRINKS + 1):
        problems = family_problems(_load(derived))
        keys = sorted({p.key for p in problems if p.key.startswith("step_limits.")})
        if not keys:
            return derived, why
        new = {}
        for k in keys:
            f = k.split(".", 1)[1]
            v = getattr(derived.limits, f)
            if f == "max_lateral":
                nv = round(spacing + (v - spacing) * SHRINK, 4) if v > spacing + 0.005 else v
            else:
                nv = round(v * SHRINK, 4)
            new[f] = nv
            why[f] = why[f].split("; ")[0] + f"; shrunk to what the IK follows ({_reason(problems, k)})"
        if all(new[f] == getattr(derived.limits, f) for f in new):
            break
        limits = dataclasses.replace(derived.limits, **new)
        derived = dataclasses.replace(derived, limits=limits, envelope=_envelope(limits, spacing))
    return derived, why


def _reason(problems, key: str) -> str:
    p = next(p for p in problems if p.key == key)
    return p.message.split(": ", 1)[-1][:REASON_CHARS]


def _load(derived: DerivedRobot):
    """The robot of a derived file, loaded from a temporary file (nothing cached)."""
    from engine.robots.registry import load_robot_file

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"{derived.name}.toml"
        path.write_text(derived.to_toml())
        try:
            return load_robot_file(path, cache=False)
        except EngineError as exc:
            raise RobotError(f"the derived robot file does not load: {exc.message}", field=exc.field) from exc
