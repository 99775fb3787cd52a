"""The viser scene of a walking pattern.

``ViewerScene(port).start()`` serves a viser page; ``show(pattern, robot)`` puts a pattern (the wire
format of ``engine.pattern.Pattern.to_json()``) in it: the robot's meshes (``viser.extras.ViserUrdf``,
its URDF loaded with yourdfpy, ``package://`` resolved through ``robot.package_dirs``), the footsteps'
sole rectangles coloured by side, the current support polygon, the ZMP reference / model / multi-body
markers, the CoM and its ground projection. ``set_frame(k)`` moves them to sample k: the handles made
by ``show`` are updated, never re-added, inside ``server.atomic()``. A playback thread steps the frames
(GUI: play/pause, time slider, speed; see app.viewer.gui).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

log = logging.getLogger("quadgait.viewer")

LEFT_RGB = (255, 127, 14)
RIGHT_RGB = (23, 190, 207)
REF_RGB = (31, 119, 180)
MODEL_RGB = (214, 39, 40)
MB_RGB = (44, 160, 44)
COM_RGB = (148, 103, 189)
POLY_RGB = (60, 60, 60)
FPS = 60.0


def package_handler(package_dirs: Sequence[Path], urdf_path: Path):
    """A yourdfpy ``filename_handler``: ``package://pkg/rest`` -> the first ``dir/pkg/rest`` that exists.

    Relative file names are taken relative to the URDF's folder, ``file://`` stripped.
    """
    dirs = [Path(d) for d in package_dirs]
    base = Path(urdf_path).parent

    def handler(fname: str) -> str:
        if fname.startswith("package://"):
            rest = fname[len("package://"):]
            for d in dirs:
                p = d / rest
                if p.exists():
                    return str(p)
            # ROS-style: the package folder may be named differently; try the path without the package
            tail = rest.split("/", 1)[1] if "/" in rest else rest
            for d in dirs:
                p = d / tail
                if p.exists():
                    return str(p)
            return str(dirs[0] / rest) if dirs else rest
        if fname.startswith("file://"):
            return fname[len("file://"):]
        return fname if os.path.isabs(fname) else str(base / fname)

    return handler


def load_urdf(urdf_path: Path, package_dirs: Sequence[Path]):
    import yourdfpy

    return yourdfpy.URDF.load(
        str(urdf_path),
        build_scene_graph=True,
        load_meshes=True,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
        filename_handler=package_handler(package_dirs, urdf_path),
    )


def _rect(x: float, y: float, yaw: float, sole: dict, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Centre (3,) and quaternion wxyz (4,) of a footstep's sole rectangle."""
    cy = sole["center_y"] if side == "left" else -sole["center_y"]
    c, s = np.cos(yaw), np.sin(yaw)
    cx = x + c * sole["center_x"] - s * cy
    cyw = y + s * sole["center_x"] + c * cy
    return np.array([cx, cyw, 0.002]), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _polygon_segments(vertices: Sequence[Sequence[float]], z: float = 0.006) -> np.ndarray:
    v = np.asarray(vertices, dtype=float).reshape(-1, 2)
    v3 = np.column_stack([v, np.full(len(v), z)])
    return np.stack([v3, np.roll(v3, -1, axis=0)], axis=1)  # (N, 2, 3)


MAX_POLY = 8  # support polygons have up to 8 vertices here (two rectangles' hull)


class ViewerScene:
    """One viser server and the scene of the pattern shown last."""

    def __init__(self, port: int = 8080, host: str = "127.0.0.1", *, playback: bool = True) -> None:
        self.host, self.port = host, port
        self.server = None
        self._lock = threading.RLock()
        self._urdfs: dict[str, Any] = {}  # robot name -> yourdfpy.URDF
        self._robot_view = None  # (robot name, ViserUrdf)
        self._h: dict[str, Any] = {}
        self._pattern: dict | None = None
        self._arrays: dict[str, np.ndarray] = {}
        self.k = 0
        self.playing = False
        self.speed = 1.0
        self._t = 0.0
        self._playback = playback
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.gui = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> "ViewerScene":
        import viser

        from app.viewer.gui import PlaybackGui

        self.server = viser.ViserServer(host=self.host, port=self.port, label="quadgait", verbose=False)
        self.port = self.server.get_port()
        self.server.scene.set_up_direction("+z")
        self.server.scene.add_grid("/ground", width=6.0, height=6.0, plane="xy", cell_size=0.1, section_size=1.0)
        self.server.initial_camera.position = (1.6, -2.6, 1.5)
        self.server.initial_camera.look_at = (0.3, 0.0, 0.6)
        self.gui = PlaybackGui(self)
        if self._playback:
            self._thread = threading.Thread(target=self._run, name="quadgait-viewer", daemon=True)
            self._thread.start()
        log.info("viewer on http://%s:%d/", self.host, self.port)
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self.server is not None:
            self.server.stop()
            self.server = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/"

    # ------------------------------------------------------------------ the pattern

    def show(self, pattern: dict, robot: Any = None, sole: dict | None = None) -> dict:
        """Put a pattern in the scene (replacing the last one) at its first sample; returns a summary."""
        p = pattern
        t = np.asarray(p["t"], dtype=float)
        n = len(t)
        a = {
            "t": t,
            "com": np.asarray(p["com"], dtype=float).reshape(n, 3),
            "zmp_reference": np.asarray(p["zmp_reference"], dtype=float).reshape(n, 2),
            "zmp": np.asarray(p["zmp"], dtype=float).reshape(n, 2),
        }
        if p.get("zmp_multibody") is not None:
            a["zmp_multibody"] = np.asarray(p["zmp_multibody"], dtype=float).reshape(n, 2)
        joints = p.get("joints")
        if sole is None:
            sole = _sole_of(robot)
        polys = p.get("support_polygons") or []
        a["poly_start"] = np.array([sp["t_start"] for sp in polys], dtype=float)
        a["poly_segments"] = [_polygon_segments(sp["vertices"]) for sp in polys]
        sc = self.server.scene
        with self._lock, self.server.atomic():
            for name in list(self._h):
                if name.startswith("/footsteps/"):
                    self._h.pop(name).remove()
            for i, f in enumerate(p.get("footsteps", [])):
                pos, wxyz = _rect(f["x"], f["y"], f.get("yaw", 0.0), sole, f["side"])
                name = f"/footsteps/{i:03d}"
                self._h[name] = sc.add_box(name, color=LEFT_RGB if f["side"] == "left" else RIGHT_RGB,
                                           dimensions=(sole["length"], sole["width"], 0.004), position=pos, wxyz=wxyz, opacity=0.85)
            self._marker("/zmp/reference", 0.018, REF_RGB)
            self._marker("/zmp/model", 0.014, MODEL_RGB)
            self._marker("/zmp/multibody", 0.014, MB_RGB).visible = "zmp_multibody" in a
            self._marker("/com/point", 0.03, COM_RGB)
            self._marker("/com/ground", 0.012, COM_RGB)
            if "/com/drop" not in self._h:
                self._h["/com/drop"] = sc.add_line_segments("/com/drop", np.zeros((1, 2, 3)), COM_RGB, thickness=0.004)
            if "/support" not in self._h:
                self._h["/support"] = sc.add_line_segments("/support", np.zeros((MAX_POLY, 2, 3)), POLY_RGB, thickness=0.008)
            a["robot"] = None
            if joints and robot is not None and getattr(robot, "urdf_path", None):
                view = self._robot_view_of(robot)
                names = list(view.get_actuated_joint_names())
                q = np.asarray(joints["q"], dtype=float).reshape(n, -1)
                idx = {nm: 7 + i for i, nm in enumerate(joints["names"])}
                cols = np.array([idx.get(nm, -1) for nm in names])
                cfg = np.zeros((n, len(names)))
                ok = cols >= 0
                cfg[:, ok] = q[:, cols[ok]]
                a["robot"] = view
                a["cfg"] = cfg
                a["fast"] = _joint_poses(view, names, cfg)
                a["last_q"] = None
                view.update_cfg(cfg[0])  # every frame once (the fixed joints' too); then only the moving ones
                a["base_pos"] = q[:, :3].copy()
                a["base_wxyz"] = q[:, [6, 3, 4, 5]].copy()  # pinocchio xyzw -> viser wxyz
                self._h["/robot"].visible = True
            elif "/robot" in self._h:
                self._h["/robot"].visible = False
            self._pattern, self._arrays = p, a
        if self.gui is not None:
            self.gui.pattern_changed(float(t[-1]) if n else 0.0, float(p.get("sampling_period", 0.005)))
        self._t = 0.0
        self.set_frame(0)
        return {"samples": n, "duration": float(t[-1]) if n else 0.0, "robot": a["robot"] is not None, "footsteps": len(p.get("footsteps", []))}

    def _marker(self, name: str, radius: float, rgb):
        h = self._h.get(name)
        if h is None:
            h = self._h[name] = self.server.scene.add_icosphere(name, radius=radius, color=rgb, subdivisions=2)
        return h

    def _robot_view_of(self, robot):
        from viser.extras import ViserUrdf

        name = getattr(robot, "name", "robot")
        if self._robot_view is not None and self._robot_view[0] == name:
            return self._robot_view[1]
        if self._robot_view is not None:
            self._robot_view[1].remove()
        urdf = self._urdfs.get(name)
        if urdf is None:
            urdf = self._urdfs[name] = load_urdf(Path(robot.urdf_path), robot.package_dirs)
        if "/robot" not in self._h:
            self._h["/robot"] = self.server.scene.add_frame("/robot", show_axes=False)
        view = ViserUrdf(self.server, urdf, root_node_name="/robot")
        self._robot_view = (name, view)
        return view

    # ------------------------------------------------------------------ frames

    @property
    def n_samples(self) -> int:
        return len(self._arrays.get("t", ()))

    def set_frame(self, k: int) -> None:
        """Move every handle to sample k (clamped), in one atomic update."""
        a = self._arrays
        if not a or self.server is None:
            return
        n = len(a["t"])
        k = int(min(max(k, 0), n - 1))
        with self._lock, self.server.atomic():
            self.k = k
            h = self._h
            ref, z, com = a["zmp_reference"][k], a["zmp"][k], a["com"][k]
            h["/zmp/reference"].position = (ref[0], ref[1], 0.012)
            h["/zmp/model"].position = (z[0], z[1], 0.014)
            if "zmp_multibody" in a:
                m = a["zmp_multibody"][k]
                h["/zmp/multibody"].position = (m[0], m[1], 0.016)
            h["/com/point"].position = tuple(com)
            h["/com/ground"].position = (com[0], com[1], 0.004)
            h["/com/drop"].points = np.array([[[com[0], com[1], com[2]], [com[0], com[1], 0.004]]])
            starts = a["poly_start"]
            if len(starts):
                i = max(0, int(np.searchsorted(starts, a["t"][k], side="right")) - 1)
                seg = a["poly_segments"][i]
                pts = np.repeat(seg[-1:], MAX_POLY, axis=0)  # pad with the last edge: a fixed-size array
                pts[: min(len(seg), MAX_POLY)] = seg[:MAX_POLY]
                h["/support"].points = pts
            if a.get("robot") is not None:
                h["/robot"].position = tuple(a["base_pos"][k])
                h["/robot"].wxyz = tuple(a["base_wxyz"][k])
                fast = a.get("fast")
                if fast is None:
                    a["robot"].update_cfg(a["cfg"][k])
                else:  # only the moving joints' frames, only when their angle changed
                    qk, last = a["cfg"][k], a["last_q"]
                    for frame, col, wxyz, pos in fast:
                        if last is None or qk[col] != last[col]:
                            frame.wxyz = wxyz[k]
                            if pos is not None:
                                frame.position = pos[k]
                    a["last_q"] = qk
        if self.gui is not None:
            self.gui.frame_changed(float(a["t"][k]))

    def seek(self, t: float) -> None:
        a = self._arrays
        if not a:
            return
        self._t = float(t)
        self.set_frame(int(np.searchsorted(a["t"], t)))

    def _run(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(1.0 / FPS):
            now = time.monotonic()
            dt, last = now - last, now
            if not self.playing or not self._arrays:
                continue
            t = self._arrays["t"]
            self._t += dt * self.speed
            if self._t > t[-1]:
                self._t = 0.0
            try:
                self.set_frame(int(np.searchsorted(t, self._t)))
            except Exception:  # a client gone mid-update must not kill playback
                log.exception("viewer frame")


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions, broadcast over leading axes."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def _joint_poses(view, names: list[str], cfg: np.ndarray):
    """Per moving joint: (its ViserUrdf frame, cfg column, wxyz (n, 4), position (n, 3) or None), computed
    for every sample at once; the fixed joints' frames were placed by ViserUrdf and never move.

    ViserUrdf.update_cfg recomputes and re-sends every joint frame through yourdfpy's scene graph
    (~10 ms a frame for TALOS); this is its per-joint ``T_parent_child = origin @ motion(q)`` vectorized.
    None (use update_cfg) for what it does not handle: mimic joints, planar/floating joints, a ViserUrdf
    without the private joint lists.
    """
    import viser.transforms as tf

    joints = getattr(view, "_joint_map_values", None)
    frames = getattr(view, "_joint_frames", None)
    if joints is None or frames is None or len(joints) != len(frames):
        return None
    col = {nm: i for i, nm in enumerate(names)}
    out = []
    for joint, frame in zip(joints, frames):
        if joint.type == "fixed":
            continue
        if joint.type not in ("revolute", "continuous", "prismatic") or joint.mimic is not None or joint.name not in col:
            return None
        origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
        axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
        axis = axis / np.linalg.norm(axis)
        q = cfg[:, col[joint.name]]
        w0 = tf.SO3.from_matrix(origin[:3, :3]).wxyz
        if joint.type == "prismatic":
            wxyz = np.repeat(w0[None], len(q), axis=0)
            pos = origin[:3, 3] + (q[:, None] * axis) @ origin[:3, :3].T
        else:
            half = q[:, None] / 2
            wxyz = _qmul(w0[None], np.hstack([np.cos(half), np.sin(half) * axis]))
            pos = None
        out.append((frame, col[joint.name], wxyz, pos))
    return out


def _sole_of(robot) -> dict:
    params = getattr(robot, "params", None)
    sole = getattr(params, "sole", None)
    if sole is not None:
        return {"length": sole.length, "width": sole.width, "center_x": sole.center_x, "center_y": sole.center_y}
    return {"length": 0.21, "width": 0.138, "center_x": -0.005, "center_y": 0.0}
