"""The engines, by name: ``cart_table`` (Kajita's baseline) and the paper's three.

``offline`` (III-A), ``online1`` (III-B) and ``online2`` (III-C) need the robot's identified
quadratic system (``needs_model``); ``engine.generate`` finds it in the model store.
"""

from __future__ import annotations

from engine.engines.base import Engine
from engine.engines.cart_table import CartTableEngine
from engine.engines.offline import OfflineEngine
from engine.engines.online1 import Online1Engine
from engine.engines.online2 import Online2Engine
from engine.errors import UnknownEngineError

DEFAULT_ENGINE = "online1"  # the paper's first on-line engine (III-B): `quadgait walk`'s and a request's default
ENGINES: dict[str, Engine] = {e.name: e for e in (CartTableEngine(), OfflineEngine(), Online1Engine(), Online2Engine())}


def get_engine(name: str) -> Engine:
    """The engine called ``name``; UnknownEngineError lists the known ones."""
    try:
        return ENGINES[name]
    except (KeyError, TypeError):
        raise UnknownEngineError(str(name), list(ENGINES)) from None
