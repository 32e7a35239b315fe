"""The extras of ``pyproject.toml`` against the suite: ``pip install -e '.[test]'`` (the
README's second command) installs everything the tests need unskipped; what it leaves out
(mujoco, Dask's distributed) only ever makes tests skip, with a reason."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _extras() -> dict[str, list[str]]:
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    return dict(doc["project"]["optional-dependencies"])


def _packages(extras: dict[str, list[str]], name: str) -> set[str]:
    """The distributions extra ``name`` installs, through its ``penps[...]`` references."""
    out: set[str] = set()
    for req in extras[name]:
        m = re.match(r"\s*([A-Za-z0-9_.-]+)\s*(?:\[([^\]]*)\])?", req)
        assert m, req
        if m.group(1).lower() == "penps":
            for inner in (m.group(2) or "").split(","):
                out |= _packages(extras, inner.strip())
        else:
            out.add(m.group(1).lower())
    return out


def test_the_test_extra_installs_what_the_figure_tests_need() -> None:
    extras = _extras()
    test = _packages(extras, "test")
    # about 20 tests draw figures (--plot, --animate, the report of `sim all`)
    assert _packages(extras, "plots") <= test, "the test extra lacks the plots extra"
    assert {"pytest", "hypothesis", "pytest-xdist", "matplotlib", "pillow"} <= test


@pytest.mark.parametrize(
    ("extra", "module"), [("mujoco", "mujoco"), ("dask", "distributed"), ("lsp", "pygls")]
)
def test_what_the_test_extra_leaves_out_is_skipped_without_it(extra: str, module: str) -> None:
    extras = _extras()
    assert not _packages(extras, extra) <= _packages(extras, "test")
    uses = re.compile(rf"^\s*(import|from) {module}\b", re.MULTILINE)
    for path in sorted((ROOT / "tests").glob("test_*.py")):
        text = path.read_text(encoding="utf-8")
        if uses.search(text):
            assert f'importorskip("{module}")' in text, f"{path.name} imports {module} unguarded"
