"""``import engine``: the names a library user needs, each the defining module's object, imported on first use."""

from __future__ import annotations

import importlib
import subprocess
import sys
import types

import pytest

import engine


def test_every_exported_name_is_the_defining_modules_object():
    assert engine.__all__ == sorted(engine._EXPORTS)
    for name, module in engine._EXPORTS.items():
        obj = getattr(engine, name)
        assert not isinstance(obj, types.ModuleType), name
        assert obj is getattr(importlib.import_module(module), name), name
    assert set(engine.__all__) <= set(dir(engine))


@pytest.mark.slow
def test_generate_is_the_function_whatever_was_imported_before():
    """A submodule loaded before the name is read (engine.generate) does not replace the function."""
    code = (
        "import engine.generate, engine.streaming, engine, sys\n"
        "print(engine.generate is sys.modules['engine.generate'].generate, callable(engine.generate))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True).stdout
    assert out.split() == ["True", "True"]


def test_dir_is_the_modules_own_names_and_every_export_sorted():
    """dir(engine): what the module defines (its lazy __getattr__, its submodules) with every exported name,
    imported or not yet, in order."""
    names = dir(engine)
    assert names == sorted(names)
    assert set(engine.__all__) <= set(names)
    assert {"__getattr__", "__dir__", "_EXPORTS", "__name__"} <= set(names)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no_such_thing"):
        engine.no_such_thing  # noqa: B018


def test_the_errors_have_one_root():
    errors = [getattr(engine, n) for n in engine.__all__ if n.endswith("Error")]
    assert len(errors) >= 10 and all(issubclass(e, engine.EngineError) for e in errors)


def test_importing_the_errors_pays_for_no_heavy_library():
    code = "import sys, engine.errors, engine.geometry; print(sorted(m for m in ('pinocchio', 'mujoco', 'scipy.signal', 'engine.generate') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True).stdout
    assert out.strip() == "[]"


def test_the_docstring_example_walks():
    plan = engine.plan_walk(engine.TALOS, steps=2, stride=0.1)
    pattern = engine.generate(plan, engine.TALOS, "cart_table")
    assert isinstance(pattern, engine.Pattern) and pattern.metrics["support_margin_min"] > 0
    with pytest.raises(engine.UnknownEngineError):
        engine.get_engine("warp_drive")
