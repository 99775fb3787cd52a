"""The pattern as an MCAP recording that Foxglove opens: joint states, base pose, CoM, ZMP, footsteps.

Every channel is JSON with a JSON schema. Where one of Foxglove's well-known schemas fits, its name
and layout are used, so Foxglove's 3-D and plot panels show the messages without set-up:

==================  ======================  ======================================================
topic               schema                  one message
==================  ======================  ======================================================
/joint_states       foxglove.JointStates    per sample: every joint's position [rad]
/tf                 foxglove.FrameTransform per sample: ``world`` -> ``base`` (the free flyer) [m]
/com                foxglove.PoseInFrame    per sample: the CoM [m]
/zmp/reference      foxglove.PoseInFrame    per sample: the ZMP reference on the ground (z = 0) [m]
/zmp/model          foxglove.PoseInFrame    per sample: the engine model's ZMP [m]
/zmp/multibody      foxglove.PoseInFrame    per sample: the multi-body ZMP [m]
/cop                foxglove.PoseInFrame    per simulated sample: the measured CoP [m]
/footsteps          quadgait.Footstep       per footstep, at its touch-down: side, pose, timing [s]
/support_polygon    foxglove.SceneUpdate    per support polygon, at its start: a line loop on the
                                            ground [m] that lasts until its end (the 3-D panel)
==================  ======================  ======================================================

A message's log time is its sample time t_k = k Ts [ns]; the parts a pattern lacks (joints,
multi-body ZMP, simulation) have no channel. The file's ``quadgait`` metadata record names the
robot, the engine and Ts.
"""

from __future__ import annotations

import io
import math

import numpy as np
import orjson
from mcap.writer import Writer

from engine.export.parts import FREE_FLYER, cop, joints, require, samples

FORMAT = "mcap"
WORLD = "world"
BASE = "base"

_TIME = {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}}
_VEC3 = {"type": "object", "properties": {c: {"type": "number"} for c in "xyz"}}
_QUAT = {"type": "object", "properties": {c: {"type": "number"} for c in "xyzw"}}
_POSE = {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}}
_COLOR = {"type": "object", "properties": {c: {"type": "number"} for c in "rgba"}}
_EMPTY = {"type": "array", "items": {"type": "object", "properties": {}}}  # primitives quadgait does not use
_LINE = {
    "type": "object",
    "properties": {
        "type": {"type": "integer", "description": "0 line strip, 1 line loop, 2 line list"},
        "pose": _POSE,
        "thickness": {"type": "number"},
        "scale_invariant": {"type": "boolean"},
        "points": {"type": "array", "items": _VEC3},
        "color": _COLOR,
        "colors": {"type": "array", "items": _COLOR},
        "indices": {"type": "array", "items": {"type": "integer"}},
    },
}
_ENTITY = {
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "id": {"type": "string"},
        "lifetime": _TIME,
        "frame_locked": {"type": "boolean"},
        "metadata": _EMPTY,
        "arrows": _EMPTY,
        "cubes": _EMPTY,
        "spheres": _EMPTY,
        "cylinders": _EMPTY,
        "lines": {"type": "array", "items": _LINE},
        "triangles": _EMPTY,
        "texts": _EMPTY,
        "models": _EMPTY,
    },
}

SCHEMAS = {
    "foxglove.JointStates": {
        "title": "foxglove.JointStates",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "joints": {
                "type": "array",
                "items": {"type": "object", "properties": {"name": {"type": "string"}, "position": {"type": "number"}}},
            },
        },
    },
    "foxglove.FrameTransform": {
        "title": "foxglove.FrameTransform",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    },
    "foxglove.PoseInFrame": {
        "title": "foxglove.PoseInFrame",
        "type": "object",
        "properties": {"timestamp": _TIME, "frame_id": {"type": "string"}, "pose": _POSE},
    },
    "foxglove.SceneUpdate": {
        "title": "foxglove.SceneUpdate",
        "type": "object",
        "properties": {"deletions": _EMPTY, "entities": {"type": "array", "items": _ENTITY}},
    },
    "quadgait.Footstep": {
        "title": "quadgait.Footstep",
        "description": "a footstep of the plan: the sole frame's pose on the ground, its foot's lift-off and touch-down [s]",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "index": {"type": "integer"},
            "side": {"type": "string", "enum": ["left", "right"]},
            "pose": _POSE,
            "yaw": {"type": "number"},
            "lift_off": {"type": "number"},
            "touch_down": {"type": "number"},
        },
    },
}

_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def nanoseconds(t: float) -> int:
    """A sample time [s] as the MCAP log time [ns]."""
    return int(round(t * 1e9))


def _stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose(ns: int, x: float, y: float, z: float, orientation: dict = _IDENTITY) -> dict:
    return {
        "timestamp": _stamp(ns),
        "frame_id": WORLD,
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": orientation},
    }


def _yaw_quaternion(yaw: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2), "w": math.cos(yaw / 2)}


def pattern_mcap(pattern: dict) -> bytes:
    """The MCAP recording of ``pattern`` (its wire-format dict), as bytes."""
    t = np.asarray(require(pattern, "t", FORMAT), dtype=float)
    ns = [nanoseconds(v) for v in t.tolist()]
    series: list[tuple[str, str, list[dict]]] = []  # (topic, schema, one message per sample)

    if pattern.get("joints") is not None:
        names, q = joints(pattern, FORMAT)
        rows = q.tolist()
        series.append(
            (
                "/joint_states",
                "foxglove.JointStates",
                [
                    {
                        "timestamp": _stamp(k),
                        "joints": [{"name": n, "position": v} for n, v in zip(names, r[len(FREE_FLYER) :])],
                    }
                    for k, r in zip(ns, rows)
                ],
            )
        )
        series.append(
            (
                "/tf",
                "foxglove.FrameTransform",
                [
                    {
                        "timestamp": _stamp(k),
                        "parent_frame_id": WORLD,
                        "child_frame_id": BASE,
                        "translation": {"x": r[0], "y": r[1], "z": r[2]},
                        "rotation": {"x": r[3], "y": r[4], "z": r[5], "w": r[6]},
                    }
                    for k, r in zip(ns, rows)
                ],
            )
        )
    com = samples(pattern, "com", FORMAT, 3).tolist()
    series.append(("/com", "foxglove.PoseInFrame", [_pose(k, *c) for k, c in zip(ns, com)]))
    for topic, part in (
        ("/zmp/reference", "zmp_reference"),
        ("/zmp/model", "zmp"),
        ("/zmp/multibody", "zmp_multibody"),
    ):
        if pattern.get(part) is not None:
            series.append(
                (
                    topic,
                    "foxglove.PoseInFrame",
                    [_pose(k, x, y, 0.0) for k, (x, y) in zip(ns, samples(pattern, part, FORMAT, 2).tolist())],
                )
            )
    measured = cop(pattern)
    if measured is not None:
        series.append(
            ("/cop", "foxglove.PoseInFrame", [_pose(k, x, y, 0.0) for k, (x, y) in zip(ns, measured.tolist())])
        )

    buf = io.BytesIO()
    w = Writer(buf)
    w.start(profile="", library="quadgait")
    w.add_metadata(
        "quadgait",
        {
            "robot": str(pattern.get("robot", "")),
            "engine": str(pattern.get("engine", "")),
            "sampling_period": repr(pattern.get("sampling_period")),
        },
    )
    schema_ids = {
        name: w.register_schema(name=name, encoding="jsonschema", data=orjson.dumps(s)) for name, s in SCHEMAS.items()
    }

    def channel(topic: str, schema: str) -> int:
        return w.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[schema])

    messages = []
    for topic, schema, msgs in series:
        cid = channel(topic, schema)
        messages += [(k, cid, m) for k, m in zip(ns, msgs)]
    step_channel = channel("/footsteps", "quadgait.Footstep")
    messages += [(k, step_channel, m) for k, m in _footstep_messages(pattern)]
    if pattern.get("support_polygons"):
        polygon_channel = channel("/support_polygon", "foxglove.SceneUpdate")
        messages += [(k, polygon_channel, m) for k, m in _polygon_messages(pattern["support_polygons"])]
    # in log-time order across channels (stable: a sample's channels keep their order), so a reader streaming the file sees time advance
    messages.sort(key=lambda m: m[0])
    sequence: dict[int, int] = {}
    for stamp, cid, msg in messages:
        sequence[cid] = sequence.get(cid, -1) + 1
        w.add_message(cid, log_time=stamp, publish_time=stamp, data=orjson.dumps(msg), sequence=sequence[cid])
    w.finish()
    return buf.getvalue()


def _footstep_messages(pattern: dict) -> list[tuple[int, dict]]:
    out = []
    for i, f in enumerate(require(pattern, "footsteps", FORMAT)):
        stamp = nanoseconds(float(f.get("touch_down", 0.0)))
        msg = _pose(stamp, float(f["x"]), float(f["y"]), 0.0, _yaw_quaternion(float(f["yaw"])))
        msg.update(
            index=i,
            side=f["side"],
            yaw=float(f["yaw"]),
            lift_off=float(f.get("lift_off", 0.0)),
            touch_down=float(f.get("touch_down", 0.0)),
        )
        out.append((stamp, msg))
    return out


LINE_LOOP = 1  # foxglove.LineType
POLYGON_RGBA = {"r": 0.24, "g": 0.24, "b": 0.24, "a": 1.0}


def _polygon_messages(polygons: list[dict]) -> list[tuple[int, dict]]:
    """One SceneUpdate per support polygon at its t_start, its line loop living until its t_end."""
    out = []
    for i, sp in enumerate(polygons):
        start, end = nanoseconds(float(sp["t_start"])), nanoseconds(float(sp["t_end"]))
        line = {
            "type": LINE_LOOP,
            "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _IDENTITY},
            "thickness": 0.008,
            "scale_invariant": False,
            "points": [{"x": float(x), "y": float(y), "z": 0.0} for x, y in sp["vertices"]],
            "color": POLYGON_RGBA,
            "colors": [],
            "indices": [],
        }
        entity = {
            "timestamp": _stamp(start),
            "frame_id": WORLD,
            "id": "support_polygon",
            "lifetime": _stamp(max(end - start, 0)),
            "frame_locked": False,
            "metadata": [],
            "arrows": [],
            "cubes": [],
            "spheres": [],
            "cylinders": [],
            "lines": [line],
            "triangles": [],
            "texts": [],
            "models": [],
        }
        out.append((start, {"deletions": [], "entities": [entity]}))
    return out
