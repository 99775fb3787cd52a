"""The viewer's GUI panel: play/pause, time slider, speed."""

from __future__ import annotations


class PlaybackGui:
    def __init__(self, scene) -> None:
        self.scene = scene
        gui = scene.server.gui
        self._updating = False
        self.play = gui.add_button("Play / pause")
        self.time = gui.add_slider("time [s]", min=0.0, max=1.0, step=0.005, initial_value=0.0)
        self.speed = gui.add_slider("speed", min=0.1, max=4.0, step=0.1, initial_value=1.0)
        self.info = gui.add_markdown("no pattern yet: `POST /api/v1/viewer/show`")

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

    def pattern_changed(self, duration: float, step: float) -> None:
        self._updating = True
        try:
            self.time.max = max(duration, step)
            self.time.step = step
            self.time.value = 0.0
        finally:
            self._updating = False
        self.info.content = f"pattern: {duration:.2f} s"

    def frame_changed(self, t: float) -> None:
        self._updating = True
        try:
            self.time.value = round(t, 6)
        finally:
            self._updating = False
