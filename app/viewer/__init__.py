"""The 3-D viewer (viser): a pattern's robot, footsteps, support polygon, ZMP and CoM, played back."""

from app.viewer.scene import ViewerScene

__all__ = ["ViewerScene"]
