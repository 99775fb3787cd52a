"""Every test's service starts without the 3-D viewer unless the test asks for it (``viewer_enabled=True``):
a viser server per app would take ports and threads the test does not use."""

import os

os.environ.setdefault("QUADGAIT_VIEWER_ENABLED", "false")
