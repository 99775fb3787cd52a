"""``import engine``: the names a library user needs, each the defining module's object."""

from __future__ import annotations

import importlib
import subprocess
import sys
import types

import pytest

import engine


def test_every_exported_name_is_the_defining_modules_object():
    for name in engine.__all__:
        obj = getattr(engine, name)
        assert not isinstance(obj, types.ModuleType), name
        home = sys.modules[engine._LAZY[name]] if name in engine._LAZY else None
        if home is None and hasattr(obj, "__module__") and hasattr(obj, "__qualname__"):
            home = importlib.import_module(obj.__module__)
        if home is not None:
            assert getattr(home, name) is obj, name
    assert engine.ENGINES is importlib.import_module("engine.engines").ENGINES
    assert engine.TALOS is importlib.import_module("engine.robots.params").TALOS
    assert set(engine.__all__) <= set(dir(engine)) and len(set(engine.__all__)) == len(engine.__all__)


def test_generate_is_the_function_whatever_was_imported_before():
    """The submodule engine.generate, once loaded, does not replace the function on the package."""
    code = "import engine.generate, engine.streaming, engine; import sys; print(engine.generate is sys.modules['engine.generate'].generate)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True).stdout
    assert out.strip() == "True"
    assert callable(engine.generate) and engine.generate is sys.modules["engine.generate"].generate


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_thing"):
        engine.no_such_thing  # noqa: B018


def test_the_errors_have_one_root():
    errors = [getattr(engine, n) for n in engine.__all__ if n.endswith("Error")]
    assert len(errors) >= 10 and all(issubclass(e, engine.EngineError) for e in errors)


def test_import_engine_loads_no_pinocchio_nor_mujoco_until_a_robot_is_loaded():
    code = (
        "import sys, engine\n"
        "print(sorted(m for m in ('pinocchio', 'mujoco') if m in sys.modules))\n"
        "engine.load_robot\n"
        "print('pinocchio' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True).stdout
    assert out.split() == ["[]", "True"]


def test_the_docstring_example_walks():
    plan = engine.plan_walk(engine.TALOS, steps=2, stride=0.1)
    pattern = engine.generate(plan, engine.TALOS, "cart_table")
    assert isinstance(pattern, engine.Pattern) and pattern.metrics["support_margin_min"] > 0
    with pytest.raises(engine.UnknownEngineError):
        engine.get_engine("warp_drive")
