"""The viewer's GUI panel of one browser: the legend, a walk to generate, its playback, and its metrics.

Each browser has its own panel (made on its ``client.gui`` when it connects): its fields, its
Generate's progress and errors, its time slider are that browser's only. Legend: the colours of the
scene. Walk (when the viewer runs inside the service): robot and engine pickers (the catalog's robots,
the engines registered in ``engine.engines.ENGINES`` when the browser connected), the walk
command (steps, stride, width, turn), the timing (single / double support), whole body and simulation
on or off, and
Generate: the walk runs as a job of the service's worker pool in a thread of its own (app.viewer.walks),
with a progress bar fed by the job's progress; what fails is shown in the panel. Playback: play/pause, a
time slider, the speed, which robots are drawn (planned, simulated), whether the camera follows the
robot and the markers are labelled. Metrics: the pattern's ZMP errors,
support margin and compute time (and the simulation's verdict when the pattern has one).
"""

from __future__ import annotations

import html
import logging
import threading

from engine.planning.footsteps import Timing
from engine.simulation.verdict import describe

log = logging.getLogger("quadgait.viewer")
DEFAULT_TIMING = Timing()
# (metric key, label, scale to the unit shown, unit)
METRICS = (
    ("zmp_error_max", "model ZMP error max", 1e3, "mm"),
    ("zmp_error_rms", "model ZMP error RMS", 1e3, "mm"),
    ("multibody_zmp_error_max", "multi-body ZMP error max", 1e3, "mm"),
    ("multibody_zmp_error_rms", "multi-body ZMP error RMS", 1e3, "mm"),
    ("support_margin_min", "support margin min (model ZMP)", 1e3, "mm"),
    ("multibody_support_margin_min", "support margin min (multi-body ZMP)", 1e3, "mm"),
    ("compute_seconds", "engine compute time", 1e3, "ms"),
    ("ik_seconds", "whole-body IK time", 1e3, "ms"),
    ("multibody_seconds", "multi-body ZMP time", 1e3, "ms"),
)


def legend_html() -> str:
    """The scene's colours, as a swatch and a name per line."""
    from app.viewer.scene import LEGEND

    rows = "".join(
        f'<div style="display:flex;align-items:center;gap:0.5em;margin:0.15em 0">'
        f'<span style="display:inline-block;width:0.9em;height:0.9em;border-radius:50%;background:rgb{rgb}"></span>{html.escape(what)}</div>'
        for what, rgb in LEGEND
    )
    return f'<div style="font-size:0.85em">{rows}</div>'


def metrics_markdown(pattern: dict) -> str:
    """The pattern's figures of merit as a markdown table (only those the pattern has)."""
    m = pattern.get("metrics") or {}
    rows = [
        f"| {label} | {m[key] * scale:.2f} {unit} |"
        for key, label, scale, unit in METRICS
        if isinstance(m.get(key), (int, float))
    ]
    sim = pattern.get("simulation") or {}
    if "walked" in sim:
        rows.append(f"| simulation | {describe(sim)} |")
    for key, label in (("cop_error_max", "measured CoP error max"), ("cop_error_rms", "measured CoP error RMS")):
        if isinstance(sim.get(key), (int, float)):
            rows.append(f"| {label} | {sim[key] * 1e3:.2f} mm |")
    n = len(pattern.get("t", ()))
    head = (
        f"**{pattern.get('robot', '?')}**, engine **{pattern.get('engine', '?')}**: {n} samples, {pattern['t'][-1]:.2f} s"
        if n
        else "empty pattern"
    )
    return head + "\n\n| metric | value |\n|---|---|\n" + "\n".join(rows)


class ViewerGui:
    """The panel of one client scene (``scene``), on that client's GUI API (``gui``, viser's ``client.gui``)."""

    def __init__(self, scene, gui, walks=None, *, embedded: bool = False) -> None:
        self.scene = scene
        self.embedded = embedded  # the page's view: its play/pause, time and metrics are on the page
        self.walks = walks
        self._updating = False
        self._busy = threading.Lock()
        self.generate_thread: threading.Thread | None = None
        if embedded:
            # the page's view: its controls are on the page (play, time, speed, camera, robots, labels), so
            # viser's panel starts minimized to a bar the user can open, leaving the view uncovered (viser's
            # phone layout, a bottom sheet that viser always opens, is avoided by the page: static/app.js)
            gui.main_panel.minimize()
        with gui.add_folder("Legend", expand_by_default=not embedded):  # the page has its legend under the view
            self.legend = gui.add_html(legend_html())
        if walks is not None:
            with gui.add_folder("Walk"):
                robots = walks.robot_names()
                self.robot = gui.add_dropdown(
                    "robot", robots, initial_value="talos" if "talos" in robots else robots[0]
                )
                engines = walks.engine_names()
                self.engine = gui.add_dropdown(
                    "engine",
                    engines,
                    initial_value=walks.default_engine() if walks.default_engine() in engines else engines[0],
                )
                self.steps = gui.add_number("steps", 6, min=1, step=1)
                self.stride = gui.add_number("stride [m]", 0.2, step=0.01)
                self.width = gui.add_number("width [m]", 0.0, min=0.0, step=0.01, hint="0: the robot's foot spacing")
                self.turn = gui.add_number("turn [rad]", 0.0, step=0.01)
                self.single = gui.add_number("single support [s]", DEFAULT_TIMING.single_support, min=0.0, step=0.005)
                self.double = gui.add_number("double support [s]", DEFAULT_TIMING.double_support, min=0.0, step=0.005)
                self.wholebody = gui.add_checkbox(
                    "whole body", True, hint="joint trajectory and multi-body ZMP (the robot moves)"
                )
                self.simulate = gui.add_checkbox(
                    "simulate (MuJoCo)", False, hint="walk it in MuJoCo: measured CoP, simulated robot"
                )
                self.generate = gui.add_button("Generate")
                self.progress = gui.add_progress_bar(0.0, visible=False, animated=True)
                self.status = gui.add_markdown("")

            @self.generate.on_click
            def _(_event) -> None:
                self.start_generate()

        with gui.add_folder("View" if embedded else "Playback", expand_by_default=not embedded):
            # the page's view: one play/pause and time control, the page's (these stay, hidden, in sync)
            self.play = gui.add_button("Play / pause", visible=not embedded)
            self.time = gui.add_slider(
                "time [s]", min=0.0, max=1.0, step=0.005, initial_value=0.0, visible=not embedded
            )
            self.speed = gui.add_slider("speed", min=0.1, max=4.0, step=0.1, initial_value=1.0, visible=not embedded)
            self.planned = gui.add_checkbox("planned robot", True)
            self.simulated = gui.add_checkbox(
                "simulated robot", True, visible=False, hint="the pattern's simulation part, tinted"
            )
            self.follow = gui.add_checkbox(
                "camera follows the robot",
                scene.follow,
                hint="the camera moves with the CoM, keeping its angle and distance",
            )
            self.labels = gui.add_checkbox(
                "marker labels", scene.labels, hint="the ZMP, CoP and CoM markers named, drawn over the robot"
            )
        with gui.add_folder("Metrics", visible=not embedded):
            self.info = gui.add_markdown("no pattern yet: Generate, or `POST /api/v1/viewer/show`")

        @self.play.on_click
        def _(_event) -> None:
            scene.playing = not scene.playing

        @self.time.on_update
        def _(_event) -> None:
            if not self._updating:
                scene.seek(float(self.time.value))

        @self.speed.on_update
        def _(_event) -> None:
            scene.speed = float(self.speed.value)

        @self.planned.on_update
        def _(_event) -> None:
            scene.set_robot_visible("/robot", bool(self.planned.value))

        @self.simulated.on_update
        def _(_event) -> None:
            scene.set_robot_visible("/sim_robot", bool(self.simulated.value))

        @self.follow.on_update
        def _(_event) -> None:
            scene.follow = bool(self.follow.value)

        @self.labels.on_update
        def _(_event) -> None:
            scene.set_labels_visible(bool(self.labels.value))

    # ------------------------------------------------------------------ Generate

    def request_body(self) -> dict:
        """The walk request of the panel's fields (validated by the service, as POST /jobs does)."""
        walk = {"steps": int(self.steps.value), "stride": float(self.stride.value), "turn": float(self.turn.value)}
        if float(self.width.value) > 0.0:
            walk["width"] = float(self.width.value)
        whole = bool(self.wholebody.value)
        include = {"joints": whole, "multibody": whole}
        if self.simulate.value:  # only when asked: builds without the simulation part still generate
            include["simulation"] = True
        return {
            "robot": self.robot.value,
            "engine": self.engine.value,
            "walk": walk,
            "timing": {"single_support": float(self.single.value), "double_support": float(self.double.value)},
            "include": include,
        }

    def start_generate(self) -> threading.Thread | None:
        """Generate in a thread of its own (None when one is running already)."""
        if not self._busy.acquire(blocking=False):
            return None
        self.generate.disabled = True
        self.progress.value = 0.0
        self.progress.visible = True
        self.status.content = "computing…"
        self.generate_thread = threading.Thread(
            target=self._generate, args=(self.request_body(),), name="quadgait-viewer-generate", daemon=True
        )
        self.generate_thread.start()
        return self.generate_thread

    def _generate(self, body: dict) -> None:
        from app.viewer.walks import GenerateError

        def progress(fraction: float, message: str) -> None:
            self.progress.value = round(100.0 * fraction, 1)
            self.status.content = f"computing… {100.0 * fraction:.0f} %" + (f" ({message})" if message else "")

        try:
            pattern, robot, job_id = self.walks.generate(body, progress)
            summary = self.scene.show(pattern, robot)
            self.status.content = f"job `{job_id}`: {summary['samples']} samples, {summary['duration']:.2f} s"
        except GenerateError as exc:
            self.status.content = "**Generate failed**\n\n```\n" + str(exc) + "\n```"
        except Exception as exc:  # the viewer stays up whatever happens; the traceback goes to the log
            log.exception("viewer Generate")
            self.status.content = f"**Generate failed** (internal error: {type(exc).__name__}, logged)"
        finally:
            self.progress.visible = False
            self.generate.disabled = False
            self._busy.release()

    # ------------------------------------------------------------------ the scene's news

    def pattern_changed(self, pattern: dict, duration: float, step: float) -> None:
        self._updating = True
        try:
            self.time.max = max(duration, step)
            self.time.step = step
            self.time.value = 0.0
        finally:
            self._updating = False
        self.simulated.visible = bool((pattern.get("simulation") or {}).get("q"))
        self.info.content = metrics_markdown(pattern)

    def frame_changed(self, t: float) -> None:
        self._updating = True
        try:
            self.time.value = round(t, 6)
        finally:
            self._updating = False
