"""A pytest plugin for mutmut's stats run: a shared fixture's calls count for every test that uses it.

mutmut runs a mutant only against the tests its stats run saw calling the mutated function: it
gathers the functions hit (its trampolines add their names to ``state()._stats``) and, at each
test's teardown, credits them to that test and clears the set. A module-, class-, package- or
session-scoped fixture is set up once, inside the first test that uses it, so the functions its
set-up calls were credited to that test alone, and the fixture's other users never judged those
mutants (tests/test_simulation.py's ``two_step_walk``, tests/conftest.py's ``g1_derived``).

This plugin keeps, per fixture definition, the functions its set-up hit (in a set of their own
while it runs, then merged back, so the first user is credited as before) and, at each test's
teardown, before mutmut's own collector reads the set, adds those of every non-function-scoped
fixture the test uses, directly or through other fixtures. mutmut's collector then credits them
to the test as it credits the test's own calls (with its node-id prefix stripping; under
pytest-xdist the worker's collector does the same, in the worker).

tools/mutate.py loads it in the stats run only (``pytest_add_cli_args_stats_run = ["-p",
"fixture_attribution"]`` in the scratch copy's [tool.mutmut], the module copied beside the mutants):
the mutant runs and the suite itself never see it.
"""

from __future__ import annotations

from typing import Any

import pytest
from mutmut.state import state


class FixtureAttribution:
    """The functions each shared fixture's set-up hit, credited to every test using the fixture."""

    def __init__(self) -> None:
        self.hits: dict[Any, set[str]] = {}  # FixtureDef -> mangled function names (every execution of it)

    @pytest.hookimpl(wrapper=True)
    def pytest_fixture_setup(self, fixturedef: Any, request: Any) -> Any:
        if fixturedef.scope == "function":
            return (yield)  # set up inside each test that uses it: mutmut credits it already
        outer = state()._stats
        state()._stats = set()  # the trampolines look the set up at each hit: this one gets the set-up's
        try:
            return (yield)
        finally:
            mine = state()._stats
            state()._stats = outer
            outer |= mine
            self.hits.setdefault(fixturedef, set()).update(mine)

    @pytest.hookimpl(tryfirst=True)
    def pytest_runtest_teardown(self, item: Any, nextitem: Any) -> None:
        del nextitem
        for fixturedef in used_fixturedefs(item):
            state()._stats |= self.hits.get(fixturedef, set())


def used_fixturedefs(item: Any) -> list[Any]:
    """The fixture definitions ``item`` uses: for each name of its fixture closure the definition that
    serves it and, where that one requests the name it overrides, the overridden ones too; and any
    requested at run time (``request.getfixturevalue``)."""
    info = getattr(item, "_fixtureinfo", None)
    defs: list[Any] = []
    if info is not None:
        for name in item.fixturenames:
            chain = info.name2fixturedefs.get(name, ())
            i = len(chain) - 1
            while i >= 0:
                defs.append(chain[i])
                if name not in chain[i].argnames:
                    break
                i -= 1
    defs += list(getattr(getattr(item, "_request", None), "_fixture_defs", {}).values())
    return defs


def pytest_configure(config: pytest.Config) -> None:
    config.pluginmanager.register(FixtureAttribution(), "quadgait_fixture_attribution")
