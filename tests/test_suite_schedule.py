"""The suite's own schedule over xdist's workers (tests/conftest.py): which tests share a
worker because they share a module-scoped fixture, and the longest tests first."""

from __future__ import annotations

from types import SimpleNamespace

import conftest


def _item(nodeid: str, *fixtures: tuple[str, str, str]) -> SimpleNamespace:
    """A stand-in for a collected test: its fixtures as (name, scope, baseid)."""
    defs = {name: [SimpleNamespace(scope=scope, baseid=base)] for name, scope, base in fixtures}
    info = SimpleNamespace(names_closure=list(defs), name2fixturedefs=defs)
    return SimpleNamespace(nodeid=nodeid, _fixtureinfo=info)


def test_tests_sharing_a_module_fixture_of_a_test_module_are_one_group() -> None:
    mod = "tests/test_x.py"
    kitchen = ("kitchen", "module", mod)
    other = ("other", "module", mod)
    items = [
        _item(f"{mod}::a", kitchen),
        _item(f"{mod}::b", ("tmp_path", "function", "")),
        _item(f"{mod}::c", kitchen, other),
        _item(f"{mod}::d", other),  # joined to a through c
        _item(f"{mod}::e", ("cfg", "session", "tests")),  # a conftest's: not grouped
        _item(f"{mod}::f", ("cfg", "session", "tests")),
        _item(f"{mod}::g", ("alone", "module", mod)),  # one test: no group
    ]
    groups = conftest._fixture_groups(items)  # type: ignore[arg-type]
    assert set(groups) == {0, 2, 3}
    assert groups[0] == groups[2] == groups[3] == f"{mod}::kitchen"
    assert "[" not in groups[0] and "@" not in groups[0]  # xdist splits a node id at @


def test_the_longest_tests_rank_first_and_the_rest_keep_their_order() -> None:
    first = conftest.LONG_FIRST[0]
    assert conftest._rank(first) == 0
    assert conftest._rank("tests/test_kernel_cache.py::anything") < len(conftest.LONG_FIRST)
    assert conftest._rank("tests/test_api.py::test_x") == len(conftest.LONG_FIRST)
