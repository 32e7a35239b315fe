"""Traces of the .pep fixtures against PeP itself, where PeP is available.

PeP is not on the package index, so it is never a dependency: point ``PENPS_PEP`` at a
copy of PeP's ``pep.py`` (or put PeP's module on the path as ``pep``) to run these; they
skip otherwise. PeP's API used here: ``readInputFile(path)`` gives a system whose
``runSimulationStep()`` runs one step and whose ``variables``/``enzymes`` hold objects
with ``name`` and ``value``.
"""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
from pathlib import Path
from types import ModuleType

import pytest
from pep_trace import trace

from penps import ast, pep

FIXTURES = Path(__file__).parent / "fixtures" / "pep"
STEPS = 5


def _load_pep() -> ModuleType | None:
    path = os.environ.get("PENPS_PEP")
    try:
        if path:
            spec = importlib.util.spec_from_file_location("pep_reference", path)
            if spec is None or spec.loader is None:
                return None
            module = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(module)
        else:
            module = importlib.import_module("pep")
    except (ImportError, OSError):
        return None
    return module if hasattr(module, "readInputFile") else None


PEP = _load_pep()
pytestmark = pytest.mark.skipif(PEP is None, reason="PeP is not installed (set PENPS_PEP)")


def deterministic(system: ast.System) -> bool:
    """Every membrane with several programs is enzymatic (no random choice)."""
    return all(
        len(m.programs) <= 1 or any(d.kind == ast.ENZYME for d in m.decls)
        for m in ast.membranes(system)
    )


CASES = [
    p
    for p in sorted(FIXTURES.glob("*.pep"))
    if not p.name.endswith("_invalid.pep") and deterministic(pep.parse(p.read_text(), p.name))
]


@pytest.mark.parametrize("path", CASES, ids=lambda p: p.stem)
def test_trace_equals_peps(path: Path) -> None:
    assert PEP is not None
    text = path.read_text()
    ours = trace(pep.parse(text, path.name), text, STEPS)
    theirs = PEP.readInputFile(str(path))
    objects = list(theirs.variables) + list(theirs.enzymes)
    for step in range(STEPS + 1):
        if step:
            theirs.runSimulationStep()
        for obj in objects:
            want = float(obj.value)
            got = ours[obj.name][step]
            assert math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12), (obj.name, step)
