"""Shared pytest configuration: the ``--update-golden`` switch for golden-file tests, and
the run's seed for generated models in the report header."""

from __future__ import annotations

import os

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
