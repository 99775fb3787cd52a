"""One browser's viser scene of a walking pattern.

``prepare(pattern, robot)`` checks a pattern (the wire format of ``engine.pattern.Pattern.to_json()``)
and computes what drawing it needs; ``ClientScene(client).show(...)`` draws it on that client only
(viser's per-client ``client.scene`` / ``client.gui``): the robot's meshes (``viser.extras.ViserUrdf``,
its URDF loaded once with yourdfpy for every client, ``package://`` resolved through
``robot.package_dirs``) posed by the pattern's joint trajectory, the footsteps' sole rectangles
coloured by side, the swing-foot paths, the current support polygon, the ZMP reference / model /
multi-body markers with their trails and labels, the CoM and its ground projection. A pattern with a
``simulation`` part (``cop`` [[x, y]] per sample, ``q`` the simulated configurations in pinocchio
order) adds the measured CoP (marker and trail) and a second, tinted robot replaying the simulated
motion over the planned one (panel toggles).

``set_frame(k)`` moves everything to sample k: the handles made by ``show`` are updated, never
re-added, inside ``client.atomic()``; with ``follow`` on, the camera is translated with the CoM.
The markers' labels are drawn without depth test, and each marker stands on a pin as tall as a
sole's ankle (``PIN_HEIGHT``), with a head at its top, so where a ZMP is stays visible when the
planned robot's sole covers its marker on the ground.

A keyed client (the page's embedded view, ``key``) draws each footstep under viser's transform
controls: dragging one and letting go queues a ``drag`` event (``events``) that the page turns into a
re-plan; ``mark_fault(i, message)`` shows what is infeasible on footstep i (red, with the reason). The viewer's playback thread (app.viewer.server) calls
``advance(dt)`` of every client.
"""

from __future__ import annotations

import logging
import os
import threading
import weakref
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from engine.planning.timeline import blend, swing_height

log = logging.getLogger("quadgait.viewer")

LEFT_RGB = (255, 127, 14)
RIGHT_RGB = (23, 190, 207)
REF_RGB = (31, 119, 180)
MODEL_RGB = (214, 39, 40)
MB_RGB = (44, 160, 44)
COM_RGB = (148, 103, 189)
POLY_RGB = (60, 60, 60)
COP_RGB = (140, 86, 75)
SIM_TINT = (0.55, 0.34, 0.29, 0.45)  # the simulated robot: translucent, CoP-coloured
TRAIL_SECONDS = 1.0  # [s] of past positions behind each ZMP marker
TRAIL_POINTS = 80
SWING_POINTS = 25  # per swing-foot path (odd: one point at mid-swing)
FOLLOW_HEIGHT = 0.6  # [m] the height the following camera looks at, above the CoM's ground point
FOLLOW_STEP = 0.005  # [m] CoM travel before the following camera moves (fewer camera messages)
PIN_HEIGHT = 0.25  # [m] a marker's pin: above the robot's ankles, so the head shows over the soles
FAULT_RGB = (220, 0, 0)
GIZMO_SCALE = 0.12  # [m] size of a footstep's drag handles
STORAGE_REFUSED = "Failed to read localStorage"  # viser's error of a client's answer that refused its localStorage


def package_handler(package_dirs: Sequence[Path], urdf_path: Path):
    """A yourdfpy ``filename_handler``: ``package://pkg/rest`` -> the first ``dir/pkg/rest`` that exists.

    Relative file names are taken relative to the URDF's folder, ``file://`` stripped.
    """
    dirs = [Path(d) for d in package_dirs]
    base = Path(urdf_path).parent

    def handler(fname: str) -> str:
        if fname.startswith("package://"):
            rest = fname[len("package://") :]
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
            return fname[len("file://") :]
        return fname if os.path.isabs(fname) else str(base / fname)

    return handler


MIN_MESH_FACES = 64  # a decimated link keeps at least this many faces (or all it has): still its shape


def load_urdf(urdf_path: Path, package_dirs: Sequence[Path], max_faces: int = 0):
    """The URDF with its visual meshes loaded (yourdfpy), decimated in memory to ``max_faces`` in all
    (``decimate_meshes``; 0: the meshes as they are). The mesh files are only read."""
    import yourdfpy

    urdf = yourdfpy.URDF.load(
        str(urdf_path),
        build_scene_graph=True,
        load_meshes=True,
        build_collision_scene_graph=False,
        load_collision_meshes=False,
        filename_handler=package_handler(package_dirs, urdf_path),
    )
    if max_faces > 0 and urdf.scene is not None:
        decimate_meshes(urdf.scene.geometry, max_faces)
    return urdf


def face_budgets(counts: Sequence[int], max_faces: int, floor: int = MIN_MESH_FACES) -> list[int]:
    """Each mesh's face target: proportional to its faces, at least ``min(n, floor)``, in all at most
    ``max_faces`` when the floors allow it (every mesh at its floor otherwise).

    The meshes at their floor (or smaller) are set first; the rest share what is left of the budget in
    proportion to their faces, repeated while the share pushes more of them under their floor.
    """
    n = np.asarray(counts, dtype=float)
    fixed = np.zeros(len(n), dtype=bool)
    out = np.minimum(n, floor)
    while True:
        left = max_faces - out[fixed].sum()
        rest = n[~fixed].sum()
        share = np.floor(n * (left / rest)) if rest > 0 else n
        low = ~fixed & (share <= out)
        if not low.any():
            break
        fixed |= low
    out = np.where(fixed, out, np.minimum(n, share))
    return [int(v) for v in out]


def decimate_meshes(geometry: dict, max_faces: int) -> None:
    """Replace each mesh of a trimesh scene's ``geometry`` by a quadric-decimated copy (trimesh's
    ``simplify_quadric_decimation``, fast-simplification) so that they have at most ``max_faces`` faces in all,
    each in proportion to its own (``face_budgets``). Each keeps its colour: the decimated faces take the mesh's
    main colour (every TALOS visual has one colour), which ViserUrdf's ``add_mesh_trimesh`` shows.

    A mesh of many separate parts stops decimating above its share (each part keeps a few faces): it is held
    at the least it reached and the others share what is left, until the total fits or nothing can give more.

    Why: a browser without a GPU renders the 3-D view in software WebGL, where a frame's cost grows with the
    faces drawn (TALOS: 159k faces, 0.4-1.7 cores of the view's browser, docs/results.md, web).
    """
    names = list(geometry)
    original = {k: geometry[k] for k in names}
    counts = [len(original[k].faces) for k in names]
    if sum(counts) <= max_faces:
        return
    held: dict[int, int] = {}  # mesh index -> the least faces the decimator reached for it
    for _ in range(4):
        free = [i for i in range(len(names)) if i not in held]
        left = max_faces - sum(held.values())
        budgets = face_budgets([counts[i] for i in free], left)
        over = False
        for i, target in zip(free, budgets):
            small = _decimated(original[names[i]], target)
            geometry[names[i]] = small
            if len(small.faces) > target:
                held[i], over = len(small.faces), True
        if not over or sum(len(m.faces) for m in geometry.values()) <= max_faces:
            return


def _decimated(mesh, target: int):
    """``mesh`` decimated to at most ``target`` faces, or to the least the decimator reaches; ``mesh`` itself
    if that is no fewer faces."""
    import trimesh

    if target >= len(mesh.faces):
        return mesh
    # fast-simplification takes writable C-ordered float64 / int64 arrays only (a URDF primitive's are read-only
    # views); merged vertices: an unwelded STL triangle soup has no edge to collapse
    clean = trimesh.Trimesh(
        np.array(mesh.vertices, dtype=np.float64, order="C"),
        np.array(mesh.faces, dtype=np.int64, order="C"),
        process=True,
    )
    # the decimator stops near its target, sometimes above it: aim lower while that helps (a few tries)
    aim, small = target, None
    for _ in range(4):
        if aim < 4 or aim >= len(clean.faces):
            break
        got = clean.simplify_quadric_decimation(face_count=aim)
        if len(got.faces) == 0:
            break
        if small is not None and len(got.faces) >= len(small.faces):
            break  # no better: this mesh's parts are at their least
        small = got
        if len(small.faces) <= target:
            break
        aim = int(aim * target / len(got.faces))
    if small is None or len(small.faces) >= len(mesh.faces):
        return mesh
    visual = mesh.visual
    color = visual.main_color if isinstance(visual, trimesh.visual.ColorVisuals) else visual.to_color().main_color
    small.visual = trimesh.visual.ColorVisuals(small, face_colors=np.tile(color, (len(small.faces), 1)))
    return small


def _rect(x: float, y: float, yaw: float, sole: dict, side: str) -> tuple[np.ndarray, np.ndarray]:
    """Centre (3,) and quaternion wxyz (4,) of a footstep's sole rectangle."""
    cy = sole["center_y"] if side == "left" else -sole["center_y"]
    c, s = np.cos(yaw), np.sin(yaw)
    cx = x + c * sole["center_x"] - s * cy
    cyw = y + s * sole["center_x"] + c * cy
    return np.array([cx, cyw, 0.001]), np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def _polygon_segments(vertices: Sequence[Sequence[float]], z: float = 0.006) -> np.ndarray:
    v = np.asarray(vertices, dtype=float).reshape(-1, 2)
    v3 = np.column_stack([v, np.full(len(v), z)])
    return np.stack([v3, np.roll(v3, -1, axis=0)], axis=1)  # (N, 2, 3)


# marker name -> (pattern series, radius [m], colour, height drawn at [m], label); trails follow the same series
MARKERS = {
    "reference": ("zmp_reference", 0.018, REF_RGB, 0.012, "ZMP ref"),
    "model": ("zmp", 0.014, MODEL_RGB, 0.014, "ZMP model"),
    "multibody": ("zmp_multibody", 0.014, MB_RGB, 0.016, "ZMP multi-body"),
    "cop": ("cop", 0.014, COP_RGB, 0.018, "CoP"),
}
# the labels of markers a few mm apart point four ways, so that they do not cover each other
LABEL_ANCHORS = {"reference": "bottom-right", "model": "bottom-left", "multibody": "top-left", "cop": "top-right"}
# the legend of the panel: (what, colour)
LEGEND = (
    ("ZMP reference (the plan)", REF_RGB),
    ("ZMP of the engine's model", MODEL_RGB),
    ("multi-body ZMP (whole body)", MB_RGB),
    ("measured CoP (simulation)", COP_RGB),
    ("CoM and its ground point", COM_RGB),
    ("support polygon", POLY_RGB),
    ("left foot", LEFT_RGB),
    ("right foot", RIGHT_RGB),
)


def swing_paths(
    footsteps: Sequence[dict], step_height: float, points: int = SWING_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Line segments (M, 2, 3) [m] and their colours (M, 2, 3) of every swing of the sole frames.

    The timeline's swing (engine.planning.timeline): from the side's previous footstep a to footstep b,
    (x, y) = a + s(tau) (b - a) with the quintic blend s, z = h 64 tau^3 (1 - tau)^3, tau in [0, 1].
    """
    last: dict[str, dict] = {}
    segs, cols = [], []
    for i, f in enumerate(footsteps):
        a = last.get(f["side"])
        last[f["side"]] = f
        if i < 2 or a is None:
            continue  # the two starting feet do not swing
        tau = np.linspace(0.0, 1.0, points)
        s = blend(tau)
        p = np.column_stack(
            [a["x"] + s * (f["x"] - a["x"]), a["y"] + s * (f["y"] - a["y"]), swing_height(tau, step_height)]
        )
        segs.append(np.stack([p[:-1], p[1:]], axis=1))
        cols.append(np.full((points - 1, 2, 3), LEFT_RGB if f["side"] == "left" else RIGHT_RGB, dtype=np.uint8))
    if not segs:
        return np.zeros((0, 2, 3)), np.zeros((0, 2, 3), dtype=np.uint8)
    return np.concatenate(segs), np.concatenate(cols)


class _Motion:
    """One robot of the scene posed along a configuration trajectory (planned or simulated)."""

    def __init__(self, frame, view, joint_names: Sequence[str], q: np.ndarray) -> None:
        names = list(view.get_actuated_joint_names())
        idx = {nm: 7 + i for i, nm in enumerate(joint_names)}  # pinocchio q: free flyer (7), then 1 per joint
        cols = np.array([idx.get(nm, -1) for nm in names])
        cfg = np.zeros((len(q), len(names)))
        ok = cols >= 0
        cfg[:, ok] = q[:, cols[ok]]
        self.frame, self.view, self.cfg = frame, view, cfg
        self.base_pos = q[:, :3].copy()
        self.base_wxyz = q[:, [6, 3, 4, 5]].copy()  # pinocchio xyzw -> viser wxyz
        self.fast = _joint_poses(view, names, cfg)
        self.last: np.ndarray | None = None
        if self.fast is None or view not in _PLACED:
            # every frame once: ViserUrdf makes them at the identity, and the fixed joints' (and the revolute
            # joints' positions) never move after; then apply() sends only the moving joints' rotations (an
            # update_cfg per show re-sent all of them, the costliest part of a show)
            view.update_cfg(cfg[0])
            _PLACED.add(view)

    def apply(self, k: int) -> None:
        k = min(k, len(self.cfg) - 1)  # a simulation that fell stops early: hold its last pose
        self.frame.position = tuple(self.base_pos[k])
        self.frame.wxyz = tuple(self.base_wxyz[k])
        qk = self.cfg[k]
        if self.fast is None:
            self.view.update_cfg(qk)
        else:  # only the moving joints' frames, only when their angle changed
            for frame, col, wxyz, pos in self.fast:
                if self.last is None or qk[col] != self.last[col]:
                    frame.wxyz = wxyz[k]
                    if pos is not None:
                        frame.position = pos[k]
        self.last = qk


class Shown:
    """A pattern made ready to draw (``prepare``): its arrays, footstep rectangles, swing paths and joint trajectories.

    Built once per pattern and drawn by as many client scenes as show it.
    """

    def __init__(
        self, pattern: dict, robot: Any, arrays: dict, rects: list, swing: tuple, trajectories: dict, step: float
    ) -> None:
        self.pattern, self.robot, self.arrays = pattern, robot, arrays
        self.rects, self.swing, self.trajectories, self.step = rects, swing, trajectories, step
        self.job: str | None = None  # the job whose pattern this is, when known

    @property
    def n_samples(self) -> int:
        return len(self.arrays["t"])

    @property
    def duration(self) -> float:
        t = self.arrays["t"]
        return float(t[-1]) if len(t) else 0.0

    def summary(self) -> dict:
        return {
            "samples": self.n_samples,
            "duration": self.duration,
            "robot": "/robot" in self.trajectories,
            "simulated_robot": "/sim_robot" in self.trajectories,
            "footsteps": len(self.rects),
        }


def prepare(pattern: dict, robot: Any = None, sole: dict | None = None) -> Shown:
    """Check a pattern (the wire format) and compute what drawing it needs, touching no scene.

    Raises KeyError / ValueError / TypeError / IndexError for what is not a pattern.
    """
    p = pattern
    t = np.asarray(p["t"], dtype=float)
    n = len(t)
    a: dict[str, Any] = {"t": t, "com": np.asarray(p["com"], dtype=float).reshape(n, 3)}
    for name in ("zmp_reference", "zmp", "zmp_multibody"):
        if p.get(name) is not None:
            a[name] = np.asarray(p[name], dtype=float).reshape(n, 2)
    sim = p.get("simulation") or None
    if sim is not None and sim.get("cop"):
        cop = np.asarray(sim["cop"], dtype=float).reshape(-1, 2)  # null (no foot touching) -> nan
        if len(cop) > n:
            raise ValueError(f"simulation.cop has {len(cop)} samples, the pattern {n}")
        a["cop_contact"] = np.isfinite(cop).all(axis=1)
        if a["cop_contact"].any():  # the marker hides where there is no CoP; its trail holds the last one
            last = np.maximum.accumulate(np.where(a["cop_contact"], np.arange(len(cop)), -1))
            a["cop"] = cop[np.where(last >= 0, last, int(np.argmax(a["cop_contact"])))]
    if sole is None:
        sole = _sole_of(robot)
    polys = p.get("support_polygons") or []
    a["poly_start"] = np.array([sp["t_start"] for sp in polys], dtype=float)
    a["poly_segments"] = [_polygon_segments(sp["vertices"]) for sp in polys]
    ts = float(p.get("sampling_period", t[1] - t[0] if n > 1 else 0.005))
    a["trail_offsets"] = np.round(np.linspace(TRAIL_SECONDS / ts, 0.0, TRAIL_POINTS)).astype(
        int
    )  # samples back, oldest first
    for name, (series, _r, _c, z, _label) in MARKERS.items():
        if series in a:
            xy = a[series]
            a["xyz/" + name] = np.column_stack([xy, np.full(len(xy), z)])
    footsteps = p.get("footsteps", [])
    for i, f in enumerate(footsteps):
        if f.get("side") not in ("left", "right"):
            raise ValueError(f"footsteps[{i}].side must be 'left' or 'right', got {f.get('side')!r}")
    rects = [(_rect(f["x"], f["y"], f.get("yaw", 0.0), sole, f["side"]), f["side"], sole) for f in footsteps]
    swing = swing_paths(footsteps, _step_height_of(robot))
    joints = p.get("joints")
    with_model = robot is not None and getattr(robot, "urdf_path", None)
    trajectories = {}  # scene root -> (joint names, configurations (N, nq))
    if joints and with_model:
        trajectories["/robot"] = (
            joints["names"],
            _configurations(joints["q"], n, joints["names"], "joints.q", exact=True),
        )
    if sim is not None and sim.get("q") and with_model:
        names = joints["names"] if joints else list(getattr(robot, "joint_names", ()))
        trajectories["/sim_robot"] = (names, _configurations(sim["q"], n, names, "simulation.q", exact=False))
    return Shown(p, robot, a, rects, swing, trajectories, ts)


class UrdfCache:
    """The robots' URDFs (yourdfpy, meshes loaded) by robot name, loaded once for every client.

    Args:
        max_faces: the most faces of a robot's visual meshes in all (settings.viewer_mesh_faces); they are
            decimated once here, in memory, for every client. 0: the meshes as they are.
    """

    def __init__(self, max_faces: int = 0) -> None:
        self._lock = threading.Lock()
        self._urdfs: dict[str, Any] = {}
        self.max_faces = max_faces

    def get(self, robot) -> Any:
        name = getattr(robot, "name", "robot")
        with self._lock:
            if name not in self._urdfs:
                self._urdfs[name] = load_urdf(Path(robot.urdf_path), robot.package_dirs, self.max_faces)
            return self._urdfs[name]


class ClientScene:
    """One browser's scene, panel and playback: what it shows is what it was shown or computed, no other's.

    Every handle is made on the client's own ``client.scene`` / ``client.gui`` (viser's per-client
    API), so a Generate, an error, the time slider or a toggle of one browser never reaches another.

    Args:
        client: the viser ClientHandle (``.scene``, ``.gui``, ``.camera``, ``.atomic()``).
        urdfs: the viewer's URDF cache.
        walks: the service's robots, engines and job path (app.viewer.walks) for the panel's Generate;
            None: the panel shows patterns only.
    """

    def __init__(self, client, urdfs: UrdfCache | None = None, walks=None, *, key: str | None = None) -> None:
        from collections import deque

        from app.viewer.gui import ViewerGui

        self.client = client
        self.key = key  # the page's session key: footsteps draggable, playback driven by the page
        self.events: deque = deque(maxlen=256)  # drag events for the page (app.api.viewer's websocket)
        self.fault: dict | None = None  # {"footstep": i, "message": ...} shown on footstep i
        self.job: str | None = None
        self.version = 0  # bumped by every show: the page's websocket tells it a new pattern is up
        self.urdfs = urdfs or UrdfCache()
        self._lock = threading.RLock()
        self._views: dict[str, tuple[str, Any]] = {}  # "/robot" | "/sim_robot" -> (robot name, ViserUrdf)
        self._h: dict[str, Any] = {}
        self._pattern: dict | None = None
        self._arrays: dict[str, Any] = {}
        self._footstep_layout: list | None = None  # (side, sole size) per draggable footstep drawn
        self.footsteps_made = False  # the last show made the footsteps' handles (False: moved the old ones)
        self.k = 0
        self.playing = False
        self.speed = 1.0
        self.follow = True  # the camera follows the CoM (the panel's toggle)
        self._followed: np.ndarray | None = None  # the CoM (x, y) the camera was last moved to [m]
        self.labels = True  # the markers' labels, drawn over everything
        self.frames_played = 0
        self.wanted = {"/robot": True, "/sim_robot": True}  # the panel's robot toggles
        self._t = 0.0
        self.gui = ViewerGui(self, client.gui, walks, embedded=key is not None)

    @property
    def client_id(self) -> int:
        return self.client.client_id

    # ------------------------------------------------------------------ the pattern

    def show(self, pattern: dict | Shown, robot: Any = None, sole: dict | None = None) -> dict:
        """Put a pattern (or a prepared one) in this client's scene at its first sample; returns a summary.

        A pattern that is not one raises (see ``prepare``) before any handle changes.
        """
        shown = pattern if isinstance(pattern, Shown) else prepare(pattern, robot, sole)
        a = dict(shown.arrays)
        robot = shown.robot
        sc = self.client.scene
        with self._lock, self.client.atomic():
            self.clear_fault()
            footsteps = shown.pattern.get("footsteps", [])
            layout = [(f["side"], rect[2]["length"], rect[2]["width"]) for f, rect in zip(footsteps, shown.rects)]
            if self.key is not None and layout == self._footstep_layout:
                # the same footsteps, moved (a re-plan, a drag): the handles are moved, not made again (making
                # a transform control is the costliest part of a show for the browser's viser client)
                for i, f in enumerate(footsteps):
                    ctl = self._h[f"/footsteps/{i:03d}"]
                    ctl.position = (float(f["x"]), float(f["y"]), 0.0)
                    ctl.wxyz = _yaw_wxyz(float(f.get("yaw", 0.0)))
                self.footsteps_made = False
            else:
                self._make_footsteps(shown)
                self._footstep_layout = layout if self.key is not None else None
                self.footsteps_made = True
            self._show_rest(shown, a, robot, sc)
        self.gui.pattern_changed(shown.pattern, shown.duration, shown.step)
        self.set_frame(0)
        return shown.summary()

    def _make_footsteps(self, shown: Shown) -> None:
        """The footsteps' handles made anew (the old ones removed)."""
        sc = self.client.scene
        for name in reversed(list(self._h)):  # children before their parents
            if name.startswith("/footsteps/"):
                self._h.pop(name).remove()
        if self.key is None:
            for i, ((pos, wxyz), side, sl) in enumerate(shown.rects):
                name = f"/footsteps/{i:03d}"
                self._h[name] = sc.add_box(
                    name,
                    color=LEFT_RGB if side == "left" else RIGHT_RGB,
                    dimensions=(sl["length"], sl["width"], 0.002),
                    position=pos,
                    wxyz=wxyz,
                    opacity=0.85,
                )
        else:
            for i, f in enumerate(shown.pattern.get("footsteps", [])):
                self._draggable_footstep(i, f, shown.rects[i][2])

    def _show_rest(self, shown: Shown, a: dict, robot, sc) -> None:
        """Everything of a show but the footsteps (under the lock, in the show's atomic update)."""
        if "/feet/swing" in self._h:
            self._h.pop("/feet/swing").remove()
        swing, swing_rgb = shown.swing
        if len(swing):
            self._h["/feet/swing"] = sc.add_line_segments("/feet/swing", swing, swing_rgb, thickness=0.006)
        for name, (series, radius, rgb, _z, label) in MARKERS.items():
            shown_here = "xyz/" + name in a
            self._marker(f"/zmp/{name}", radius, rgb, label, LABEL_ANCHORS[name]).visible = shown_here
            self._trail(f"/trails/{name}", rgb).visible = shown_here
        if "/zmp/pins" not in self._h:
            self._h["/zmp/pins"] = sc.add_line_segments(
                "/zmp/pins", np.zeros((len(MARKERS), 2, 3)), (0, 0, 0), thickness=0.004
            )
        self._marker("/com/point", 0.03, COM_RGB, "CoM", "bottom-left")
        self._marker("/com/ground", 0.012, COM_RGB)
        if "/com/drop" not in self._h:
            self._h["/com/drop"] = sc.add_line_segments("/com/drop", np.zeros((1, 2, 3)), COM_RGB, thickness=0.004)
        # one edge array as long as the pattern's largest polygon: shorter ones repeat their last edge
        edges = max((len(seg) for seg in a["poly_segments"]), default=1)
        if "/support" in self._h and len(self._h["/support"].points) != edges:
            self._h.pop("/support").remove()
        if "/support" not in self._h:
            self._h["/support"] = sc.add_line_segments("/support", np.zeros((edges, 2, 3)), POLY_RGB, thickness=0.008)
        a["motions"] = {}
        for root, (names, q) in shown.trajectories.items():
            view = self._view_of(root, robot, SIM_TINT if root == "/sim_robot" else None)
            a["motions"][root] = _Motion(self._frame(root), view, names, q)
        for name in ("/robot", "/sim_robot"):
            if name in self._h:
                self._h[name].visible = self.wanted[name] and name in a["motions"]
        names = [nm for nm in MARKERS if "xyz/" + nm in a]
        a["pin_names"] = names
        padded = names + names[-1:] * (len(MARKERS) - len(names))
        a["pin_colors"] = np.array([[MARKERS[nm][2]] * 2 for nm in padded], dtype=np.uint8).reshape(-1, 2, 3)
        for nm in MARKERS:
            self._pin_head(nm).visible = nm in names
        self._pattern, self._arrays = shown.pattern, a
        self.job = shown.job
        self.version += 1
        self._t = 0.0
        self._followed = None  # the camera goes to the new pattern's start

    def sync(self, timeout: float) -> bool:
        """Whether the browser's viser client has received every message sent to it so far, within
        ``timeout`` [s]: a request queued behind them on the client's own websocket (viser's public
        ``client.local_storage.get_item``, answered in the order the messages came) and its answer.

        A browser that refuses the view its localStorage (the view embedded from another site than the
        page's, a third-party frame) answers with that refusal: an answer all the same, after the scene."""
        try:
            self.client.local_storage.get_item("quadgait-sync", timeout=timeout)
            return True
        except TimeoutError:  # slow, or gone
            return False
        except RuntimeError as exc:  # gone (no answer), or the answer is the refusal
            return str(exc).startswith(STORAGE_REFUSED)

    def set_robot_visible(self, name: str, visible: bool) -> None:
        """Show or hide "/robot" (planned) or "/sim_robot" (simulated); hidden ones are not updated."""
        with self._lock:
            self.wanted[name] = visible
            if name in self._h:
                self._h[name].visible = visible and name in self._arrays.get("motions", {})
        self.set_frame(self.k)

    def set_labels_visible(self, visible: bool) -> None:
        with self._lock:
            self.labels = visible
            for name, h in self._h.items():
                if name.endswith("/label"):
                    h.visible = visible

    def _marker(self, name: str, radius: float, rgb, label: str | None = None, anchor: str = "bottom-left"):
        h = self._h.get(name)
        if h is None:
            h = self._h[name] = self.client.scene.add_icosphere(name, radius=radius, color=rgb, subdivisions=2)
            if label is not None:
                # drawn over everything (no depth test): the marker's place stays visible under the robot's soles
                self._h[name + "/label"] = self.client.scene.add_label(
                    name + "/label", label, anchor=anchor, font_screen_scale=0.7, depth_test=False, visible=self.labels
                )
        return h

    def _pin_head(self, name: str):
        """The head of a marker's pin (``PIN_HEIGHT`` above its ground point), in the marker's colour."""
        key = f"/zmp/heads/{name}"
        h = self._h.get(key)
        if h is None:
            h = self._h[key] = self.client.scene.add_icosphere(
                key, radius=0.012, color=MARKERS[name][2], subdivisions=2
            )
        return h

    def _draggable_footstep(self, i: int, f: dict, sole: dict) -> None:
        """Footstep i as transform controls at its sole frame (x, y) (translation in the ground plane) with
        its sole drawn as a child: dragging and letting go queues a ``drag`` event."""

        name = f"/footsteps/{i:03d}"
        ctl = self.client.scene.add_transform_controls(
            name,
            scale=GIZMO_SCALE,
            active_axes=(True, True, False),
            disable_rotations=True,
            disable_sliders=False,
            position=(float(f["x"]), float(f["y"]), 0.0),
            wxyz=_yaw_wxyz(float(f.get("yaw", 0.0))),
        )
        cy = sole["center_y"] if f["side"] == "left" else -sole["center_y"]
        self._h[name] = ctl
        self._h[name + "/sole"] = self.client.scene.add_box(
            name + "/sole",
            color=LEFT_RGB if f["side"] == "left" else RIGHT_RGB,
            dimensions=(sole["length"], sole["width"], 0.002),
            position=(sole["center_x"], cy, 0.001),
            opacity=0.85,
        )

        @ctl.on_update
        def _(event) -> None:
            if getattr(event, "phase", "end") == "end":
                self.drag_footstep(i, ctl.position, ctl.wxyz)

    def drag_footstep(self, i: int, position, wxyz=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Footstep i was dragged to ``position`` (x, y [m]) with orientation ``wxyz``: a drag event for the page."""
        import viser.transforms as tf

        yaw = float(tf.SO3(np.asarray(wxyz, dtype=float)).compute_yaw_radians())
        self.events.append(
            {"type": "drag", "index": int(i), "x": float(position[0]), "y": float(position[1]), "yaw": yaw}
        )

    def mark_fault(self, i: int | None, message: str, footstep: dict | None = None) -> None:
        """Show on footstep i (moved to ``footstep``'s x, y when given) that the plan is infeasible there."""
        with self._lock, self.client.atomic():
            self.clear_fault()
            self.fault = {"footstep": i, "message": message}
            name = f"/footsteps/{i:03d}" if i is not None else None
            if name is None or name not in self._h:
                return
            if footstep is not None and self.key is not None:
                self._h[name].position = (float(footstep["x"]), float(footstep["y"]), 0.0)
            sole = self._h.get(name + "/sole", self._h[name])
            sole.color = FAULT_RGB
            self._h[name + "/fault"] = self.client.scene.add_label(
                name + "/fault", f"footstep {i}: {message}", anchor="top-left", font_screen_scale=0.7, depth_test=False
            )

    def clear_fault(self) -> None:
        with self._lock:
            self.fault = None
            for name in [n for n in self._h if n.endswith("/fault")]:
                self._h.pop(name).remove()
                base = name[: -len("/fault")]
                sole = self._h.get(base + "/sole", self._h.get(base))
                i = int(base.rsplit("/", 1)[1])
                fs = (self._pattern or {}).get("footsteps", [])
                if sole is not None and i < len(fs):
                    sole.color = LEFT_RGB if fs[i]["side"] == "left" else RIGHT_RGB

    def state(self) -> dict:
        """What the page's view shows: the job, the time, the playback (GET /viewer/sessions/{key})."""
        with self._lock:
            a = self._arrays
            t = float(a["t"][self.k]) if a else 0.0
            return {
                "key": self.key,
                "job": self.job,
                "version": self.version,
                "samples": self.n_samples,
                "duration": float(a["t"][-1]) if a else 0.0,
                "t": t,
                "k": self.k,
                "playing": self.playing,
                "speed": self.speed,
                "follow": self.follow,
                "footsteps": len((self._pattern or {}).get("footsteps", [])),
                "fault": self.fault,
            }

    def _trail(self, name: str, rgb):
        h = self._h.get(name)
        if h is None:
            h = self._h[name] = self.client.scene.add_line_segments(
                name, np.zeros((TRAIL_POINTS - 1, 2, 3)), rgb, thickness=0.01
            )
        return h

    def _frame(self, name: str):
        if name not in self._h:
            self._h[name] = self.client.scene.add_frame(name, show_axes=False)
        return self._h[name]

    def _view_of(self, root: str, robot, tint=None):
        from viser.extras import ViserUrdf

        name = getattr(robot, "name", "robot")
        cached = self._views.get(root)
        if cached is not None and cached[0] == name:
            return cached[1]
        if cached is not None:
            cached[1].remove()
        view = ViserUrdf(self.client, self.urdfs.get(robot), root_node_name=root, mesh_color_override=tint)
        self._views[root] = (name, view)
        return view

    # ------------------------------------------------------------------ frames

    @property
    def n_samples(self) -> int:
        return len(self._arrays.get("t", ()))

    def set_frame(self, k: int) -> None:
        """Move every handle to sample k (clamped), in one atomic update; the camera follows the CoM when asked."""
        a = self._arrays
        if not a:
            return
        n = len(a["t"])
        k = int(min(max(k, 0), n - 1))
        with self._lock, self.client.atomic():
            self.k = k
            h = self._h
            for name in MARKERS:
                xyz = a.get("xyz/" + name)
                if xyz is None:
                    continue
                kk = min(k, len(xyz) - 1)
                h[f"/zmp/{name}"].position = tuple(xyz[kk])
                if name == "cop":
                    h["/zmp/cop"].visible = bool(a["cop_contact"][kk])
                pts = xyz[np.maximum(kk - a["trail_offsets"], 0)]
                h[f"/trails/{name}"].points = np.stack([pts[:-1], pts[1:]], axis=1)
                h[f"/zmp/heads/{name}"].position = (xyz[kk][0], xyz[kk][1], PIN_HEIGHT)
            if a["pin_names"]:  # as many pins as MARKERS: the missing ones repeat the last (one segment array)
                names = a["pin_names"] + a["pin_names"][-1:] * (len(MARKERS) - len(a["pin_names"]))
                ground = np.array([a["xyz/" + nm][min(k, len(a["xyz/" + nm]) - 1)] for nm in names])
                top = ground.copy()
                ground[:, 2], top[:, 2] = 0.0, PIN_HEIGHT
                h["/zmp/pins"].points = np.stack([ground, top], axis=1)
                h["/zmp/pins"].colors = a["pin_colors"]
            com = a["com"][k]
            h["/com/point"].position = tuple(com)
            h["/com/ground"].position = (com[0], com[1], 0.004)
            h["/com/drop"].points = np.array([[[com[0], com[1], com[2]], [com[0], com[1], 0.004]]])
            starts = a["poly_start"]
            if len(starts):
                i = max(0, int(np.searchsorted(starts, a["t"][k], side="right")) - 1)
                seg = a["poly_segments"][i]
                pts = np.repeat(seg[-1:], len(h["/support"].points), axis=0)  # padded with the last edge
                pts[: len(seg)] = seg
                h["/support"].points = pts
            for name, motion in a["motions"].items():
                if h[name].visible:
                    motion.apply(k)
            if self.follow:
                self._follow(com)
        self.gui.frame_changed(float(a["t"][k]))

    def _follow(self, com: np.ndarray) -> None:
        """The camera translated with the CoM's ground point: the user's orbit (angle, distance) is kept."""
        cam = self.client.camera
        try:
            if self._followed is None:  # a new pattern: look at its start from the camera's current offset
                target = np.array([com[0], com[1], FOLLOW_HEIGHT])
                # viser moves look_at with the position (the offset kept); look_at after it fixes rounding
                cam.position = tuple(target + np.asarray(cam.position) - np.asarray(cam.look_at))
                cam.look_at = tuple(target)
                self._followed = com[:2].copy()
                return
            d = com[:2] - self._followed
            if float(np.hypot(*d)) >= FOLLOW_STEP:
                cam.position = tuple(np.asarray(cam.position) + [d[0], d[1], 0.0])  # viser moves look_at with it
                self._followed = com[:2].copy()
        except (AssertionError, ValueError):  # no camera state from the browser yet
            pass

    def seek(self, t: float) -> None:
        with self._lock:
            a = self._arrays
            if not a:
                return
            self._t = float(t)
            k = int(np.searchsorted(a["t"], t))
        self.set_frame(k)

    def advance(self, dt: float) -> None:
        """One playback step of ``dt`` [s] of wall time (the viewer's playback thread calls it)."""
        with self._lock:  # checked under the lock: once paused (or a new pattern shown), no stale frame follows
            if not self.playing or not self._arrays:
                return
            t = self._arrays["t"]
            self._t += dt * self.speed
            if self._t > t[-1]:
                self._t = 0.0
            self.set_frame(int(np.searchsorted(t, self._t)))
            self.frames_played += 1


def _configurations(q, n: int, names: Sequence[str], where: str, *, exact: bool) -> np.ndarray:
    """(M, nq) configurations of a pattern part: M = n (joints) or 1 <= M <= n (a simulation may stop early)."""
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] < 7 + len(names) or not (len(q) == n if exact else 1 <= len(q) <= n):
        raise ValueError(
            f"{where} must be {'' if exact else 'at most '}{n} configurations of {7 + len(names)} values, got shape {q.shape}"
        )
    return q


def _yaw_wxyz(yaw: float) -> tuple[float, float, float, float]:
    """The wxyz quaternion of a rotation by ``yaw`` [rad] about z."""
    return (float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2)))


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions, broadcast over leading axes."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _joint_poses(view, names: list[str], cfg: np.ndarray):
    """Per moving joint: (its ViserUrdf frame, cfg column, wxyz (n, 4), position (n, 3) or None), computed
    for every sample at once; the fixed joints' frames were placed by ViserUrdf and never move.

    ViserUrdf.update_cfg recomputes and re-sends every joint frame through yourdfpy's scene graph
    (~10 ms a frame for TALOS); this is its per-joint ``T_parent_child = origin @ motion(q)`` vectorized.
    None (use update_cfg) for what it does not handle: mimic joints, planar/floating joints, a ViserUrdf
    without the private joint lists.
    """
    moving = _moving_joints(view)
    if moving is None:
        return None
    col = {nm: i for i, nm in enumerate(names)}
    if any(name not in col for _frame, name, *_rest in moving):
        return None
    out = []
    for frame, name, kind, w0, origin, axis in moving:
        q = cfg[:, col[name]]
        if kind == "prismatic":
            wxyz = np.repeat(w0[None], len(q), axis=0)
            pos = origin[:3, 3] + (q[:, None] * axis) @ origin[:3, :3].T
        else:
            half = q[:, None] / 2
            wxyz = _qmul(w0[None], np.hstack([np.cos(half), np.sin(half) * axis]))
            pos = None
        out.append((frame, col[name], wxyz, pos))
    return out


_MOVING: "weakref.WeakKeyDictionary[Any, list | None]" = weakref.WeakKeyDictionary()
_PLACED: "weakref.WeakSet[Any]" = weakref.WeakSet()  # the ViserUrdf views whose every frame update_cfg placed once


def _moving_joints(view) -> list | None:
    """Per moving joint of a ViserUrdf: (its frame, name, type, origin wxyz (4,), origin (4, 4), unit axis (3,)),
    made once per view (a show reuses its robot's view); None for what ``_joint_poses`` does not handle."""
    if view in _MOVING:
        return _MOVING[view]
    import viser.transforms as tf

    joints = getattr(view, "_joint_map_values", None)
    frames = getattr(view, "_joint_frames", None)
    out: list | None = []
    if joints is None or frames is None or len(joints) != len(frames):
        out = None
    else:
        for joint, frame in zip(joints, frames):
            if joint.type == "fixed":
                continue
            if joint.type not in ("revolute", "continuous", "prismatic") or joint.mimic is not None:
                out = None
                break
            origin = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            axis = np.asarray(joint.axis if joint.axis is not None else (1.0, 0.0, 0.0), dtype=float)
            w0 = tf.SO3.from_matrix(origin[:3, :3]).wxyz
            assert out is not None
            out.append((frame, joint.name, joint.type, w0, origin, axis / np.linalg.norm(axis)))
    _MOVING[view] = out
    return out


def _params_of(robot):
    from engine.robots.params import TALOS

    return getattr(robot, "params", None) or TALOS  # no robot given: the default robot's soles


def _sole_of(robot) -> dict:
    sole = _params_of(robot).sole
    return {"length": sole.length, "width": sole.width, "center_x": sole.center_x, "center_y": sole.center_y}


def _step_height_of(robot) -> float:
    return float(_params_of(robot).step_height)
