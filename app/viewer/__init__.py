"""The 3-D viewer (viser): per browser, a pattern's robot, footsteps, support polygon, ZMP and CoM, played back."""

from app.viewer.scene import ClientScene, prepare
from app.viewer.server import Viewer

__all__ = ["ClientScene", "Viewer", "prepare"]
