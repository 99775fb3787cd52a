"""The engines' names, for the modules below the engines (the planner's envelope, the robot files' reader).

engine.engines imports the planner (timelines); the planner names the engines a robot's envelope does
not narrow, and a robot file's ``[envelope.<engine>]`` table must name an engine: this leaf module,
outside the engines' package (importing anything under it runs engine/engines/__init__.py, which
imports the planner back), keeps both without an import cycle. tests/test_engine_envelope.py checks it against engine.engines.ENGINES.
"""

from __future__ import annotations

ENGINE_NAMES: tuple[str, ...] = ("cart_table", "offline", "online1", "online2")
