"""Shared pytest configuration: the ``--update-golden`` switch for golden-file tests, and
the run's seed for generated models in the report header."""

from __future__ import annotations

import os
from typing import Any

import pytest
from runseed import reproduce_line

# a run on a cold cache starts no background compile of the array engine's kernels while
# the suite runs (tests/test_first_run.py turns it on where it tests it)
os.environ.setdefault("PENPS_BACKGROUND_COMPILE", "0")


def pytest_report_header(config: pytest.Config) -> str:
    return reproduce_line()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--update-golden",
        action="store_true",
        default=False,
        help="rewrite the golden files under tests/golden/ instead of comparing with them",
    )


@pytest.fixture
def update_golden(request: pytest.FixtureRequest) -> bool:
    """True when the run was asked to refresh golden files."""
    return bool(request.config.getoption("--update-golden"))


# Scheduling over pytest-xdist's workers (`-n auto`). Each worker builds a module-scoped
# fixture for itself: a Verilator binary, a C harness, a Dask cluster or a simulated swarm
# shared by tests that land on both workers is built twice. So, when `-n` is given without a
# `--dist` of its own, the tests are handed out as with `--dist loadgroup`: the tests that
# share such a fixture form one group, run by one worker, and every other test is a unit of
# its own. Units are handed out in collection order, and the longest tests (on a cold cache:
# a compile of their own, Verilator builds, fresh processes) come first, so that no worker
# is left alone with a long test at the end.

#: node-id prefixes of the longest tests, longest first (measured on a cold cache)
LONG_FIRST = (
    "tests/test_fixed.py::test_pidmc_in_fixed_point_jit_equals_interp_and_tracks_float",
    "tests/test_sim_quantise.py::test_command_line",
    "tests/test_verilog.py::test_pidmc",
    "tests/test_verilog.py::test_kitchen",
    "tests/test_engines.py::test_generated_",
    "tests/test_compose.py::test_a_swarm_samples_as_its_controllers_do_alone",
    "tests/test_fixed_engines.py::test_random_",
    "tests/test_sim_faults.py::test_damaged_kernel_cache_of_the_simulator_is_rebuilt",
    "tests/test_tape.py::test_generated_host_samples",
    "tests/test_kernel_cache.py::",
    "tests/test_jit.py::test_damaged_numba_cache_is_rebuilt_with_one_line",
    "tests/test_tune.py::test_resume_after_ctrl_c_equals_an_uninterrupted_search",
    "tests/test_jit.py::test_second_process_loads_machine_code_from_cache",
    "tests/test_ensemble.py::test_generated_",
    "tests/test_sim_hardening.py::test_failed_full_loop_track_exits_1",
    "tests/test_swarm.py::",
    "tests/test_sim_faults.py::test_disabled_jit_runs_the_same_numbers_in_python",
    "tests/test_table1.py::",
    "tests/test_ranges.py::test_fixed_",
    "tests/test_tenncell.py::test_the_",
    "tests/test_dask.py::",
)


def _dist_given(config: pytest.Config) -> bool:
    args = config.invocation_params.args
    return any(a == "-d" or a == "--dist" or a.startswith("--dist=") for a in args)


GROUPS = "penps_fixture_groups"  # a key of xdist's workerinput


def pytest_configure(config: pytest.Config) -> None:
    workerinput = getattr(config, "workerinput", None)
    if workerinput is not None:  # an xdist worker: group its items as the controller asked
        if workerinput.get(GROUPS):
            config.option.loadgroup = True
    elif getattr(config.option, "dist", "no") == "load" and not _dist_given(config):
        config.option.dist = "loadgroup"
        config.option.loadscopereorder = False  # keep the order below


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node: Any) -> None:
    """(xdist's hook, on the controller) a worker reads its options from the command line,
    so it is told here that the run groups by fixture."""
    node.workerinput[GROUPS] = node.config.option.dist == "loadgroup"


def _rank(nodeid: str) -> int:
    for k, prefix in enumerate(LONG_FIRST):
        if nodeid.startswith(prefix):
            return k
    return len(LONG_FIRST)


def _fixture_groups(items: list[pytest.Item]) -> dict[int, str]:
    """Item index -> group name (a fixture's ``path::name``), for the items that share a
    module- or wider-scoped fixture defined in a test module (connected through any such
    fixture)."""
    parent = list(range(len(items)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    first: dict[str, int] = {}
    names: dict[int, str] = {}  # item index -> a fixture's key (no brackets, no @)
    for i, item in enumerate(items):
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        for name in info.names_closure:
            defs = info.name2fixturedefs.get(name)
            if not defs:
                continue
            d = defs[-1]
            if d.scope == "function" or ".py" not in d.baseid:
                continue  # per test, or pytest's own / a conftest's
            key = f"{d.baseid}::{name}"
            j = first.setdefault(key, i)
            names.setdefault(j, key)
            parent[find(i)] = find(j)
    members: dict[int, list[int]] = {}
    for i in range(len(items)):
        members.setdefault(find(i), []).append(i)
    groups: dict[int, str] = {}
    for idx in members.values():
        if len(idx) > 1:
            name = min(names[i] for i in idx if i in names)
            for i in idx:
                groups[i] = name
    return groups


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    items.sort(key=lambda item: _rank(item.nodeid))  # stable: otherwise collection order
    if getattr(config.option, "loadgroup", False):
        for i, name in _fixture_groups(items).items():
            items[i].add_marker(pytest.mark.xdist_group(name))
