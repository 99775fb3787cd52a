"""The engines, by name: ``cart_table`` (Kajita's baseline); the paper's engines join here."""

from __future__ import annotations

from engine.engines.cart_table import CartTableEngine
from engine.errors import UnknownEngineError

ENGINES = {"cart_table": CartTableEngine()}


def get_engine(name: str):
    """The engine called ``name``; UnknownEngineError lists the known ones."""
    try:
        return ENGINES[name]
    except (KeyError, TypeError):
        raise UnknownEngineError(str(name), list(ENGINES)) from None
