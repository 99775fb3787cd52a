"""The engine's imports, read from the source: no cycle among its modules, and no service code.

Every import counts, at the top of a module, inside a function or under TYPE_CHECKING: a cycle
that only a deferred import keeps from failing is still a cycle.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "engine"
SERVICE_PACKAGES = {"app", "fastapi", "pydantic", "pydantic_settings", "starlette", "uvicorn", "viser"}


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in ENGINE.rglob("*.py")}


@functools.cache
def tree(path: Path) -> ast.Module:
    """The parsed source of ``path``, parsed once: four checks below walk every module of the engine."""
    return ast.parse(path.read_text(), str(path))


def imported(path: Path) -> set[str]:
    """Every module ``path`` imports (absolute names; ``from pkg import sub`` counts ``pkg.sub`` when it is a module)."""
    out: set[str] = set()
    here = module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    for node in ast.walk(tree(path)):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES)
    return out


@functools.cache
def graph() -> dict[str, set[str]]:
    return {m: {i for i in imported(p) if i in MODULES and i != m} for m, p in MODULES.items()}


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(g[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(g):
        if v not in index:
            visit(v)
    return out


def test_the_walker_sees_imports_and_cycles():
    """The checks below cannot pass by seeing nothing: known edges are found, a made-up cycle is one."""
    g = graph()
    assert "engine.wholebody.ik" in g["engine.robots.registry"]
    assert "engine.geometry" in g["engine.planning.footsteps"]
    assert "engine.robots.robot" in g["engine.wholebody.ik"]  # under TYPE_CHECKING
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_no_import_cycle_in_engine():
    assert cycles(graph()) == []


def test_geometry_is_below_planning_models_and_whole_body():
    assert {i for i in imported(MODULES["engine.geometry"]) if i.startswith("engine")} == set()
    for m in (
        "engine.planning.footsteps",
        "engine.planning.timeline",
        "engine.models.walk_frame",
        "engine.wholebody.ik",
    ):
        assert "engine.geometry" in graph()[m], m
    assert "engine.wholebody.ik" not in graph()["engine.models.walk_frame"]


def test_engine_never_imports_the_service():
    bad = {m: sorted(i for i in imported(p) if i.split(".")[0] in SERVICE_PACKAGES) for m, p in MODULES.items()}
    assert {m: v for m, v in bad.items() if v} == {}


def test_one_wrap_angle():
    defining = [
        m
        for m, p in MODULES.items()
        if any(isinstance(n, ast.FunctionDef) and n.name == "wrap_angle" for n in ast.walk(tree(p)))
    ]
    assert defining == ["engine.geometry"]


ENV_NAMES = {"environ", "environb", "getenv", "getenvb", "putenv", "unsetenv"}


def environment_reads(path: Path) -> list[str]:
    """Where ``path`` touches the process environment: ``os.environ``/``os.getenv``... or ``from os import environ``."""
    out = []
    for node in ast.walk(tree(path)):
        if isinstance(node, ast.Attribute) and node.attr in ENV_NAMES:
            out.append(f"{path.name}:{node.lineno} .{node.attr}")
        elif isinstance(node, ast.ImportFrom) and node.module == "os":
            out += [f"{path.name}:{node.lineno} from os import {a.name}" for a in node.names if a.name in ENV_NAMES]
    return out


def test_the_environment_check_sees_reads(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\nfrom os import getenv\nx = os.environ.get('A')\n")
    assert environment_reads(f) == ["m.py:2 from os import getenv", "m.py:3 .environ"]


def test_no_module_of_the_engine_reads_the_environment():
    """Configuration is passed (a ModelStore, a cache folder: app.settings builds them), never looked up."""
    assert [r for p in MODULES.values() for r in environment_reads(p)] == []
