"""Traces of .pep models against PeP itself, where PeP is available.

PeP is not on the package index, so it is never a dependency: point ``PENPS_PEP`` at a
copy of PeP's ``pep.py`` (or put PeP's module on the path as ``pep``) to run these; they
skip otherwise. ``PENPS_PEP_CORPUS`` adds PeP models from elsewhere: one or more folders
(separated by ``os.pathsep``), every ``*.pep`` file under them, e.g. PeP's own
``input_files/`` and the robot controllers of pep_controller's ``src/pep_input/``.

PeP's API used here: ``readInputFile(path)`` gives a system whose ``runSimulationStep()``
runs one step and whose ``variables`` and ``enzymes`` list one object per declaration,
with ``name`` and ``value``, in the order penps lays out the model's values.

Agreement, model by model:
- PeP cannot load the file: penps reports errors for it;
- PeP loads it: penps loads it (no errors), and step by step every value equals PeP's,
  until the step at which PeP raises (a ZeroDivisionError, an OverflowError, ...), where
  penps must report a runtime error at the same step. PeP carries a value that overflows
  to inf (or becomes nan) on, where penps stops with a runtime error: a penps fault at the
  first step at which one of PeP's values is not finite is agreement too.
Models with a random choice (a membrane without enzymes and several programs) are left
out: PeP draws from Python's ``random``, penps from its own seeded generator.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

import pytest

from penps import ast, pipeline
from penps.diagnostics import CompileError
from penps.engines import interp
from penps.frontend import pep

FIXTURES = Path(__file__).parent / "fixtures" / "pep"
STEPS = 20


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


def _random(path: Path) -> bool:
    """A model penps reads that makes a random choice (it cannot be compared)."""
    try:
        return not deterministic(pep.parse(path.read_text(encoding="utf-8"), path.name))
    except (CompileError, OSError, UnicodeDecodeError):
        return False


def _corpus() -> list[Path]:
    folders = [f for f in os.environ.get("PENPS_PEP_CORPUS", "").split(os.pathsep) if f]
    return sorted(p for f in folders for p in Path(f).rglob("*.pep"))


FIXTURE_CASES = [p for p in sorted(FIXTURES.glob("*.pep")) if not p.name.endswith("_invalid.pep")]
CORPUS = _corpus()


@dataclass
class Run:
    """A model run for ``STEPS`` steps: the values by step (names as laid out), or where
    it stopped: ``loaded`` False if it did not load, ``fault_step`` the failing step."""

    names: list[str]
    rows: list[list[float]]
    loaded: bool = True
    fault_step: int | None = None
    why: str = ""


def run_pep(path: Path, start: bool = False) -> Run:
    """PeP's run; ``start``: every value first set to :func:`start_value` of its place."""
    assert PEP is not None
    logging.disable(logging.CRITICAL)  # PeP logs every step at INFO
    try:
        try:
            system = PEP.readInputFile(str(path))
        except Exception as e:  # PeP raises whatever its parser runs into
            return Run([], [], loaded=False, why=f"{type(e).__name__}: {e}")
        objects = list(system.variables) + list(system.enzymes)
        names = [o.name for o in objects]
        if start:
            for i, o in enumerate(objects):
                o.value = start_value(i)
        rows = [[float(o.value) for o in objects]]
        for step in range(1, STEPS + 1):
            try:
                system.runSimulationStep()
            except Exception as e:
                return Run(names, rows, fault_step=step, why=f"{type(e).__name__}: {e}")
            rows.append([float(o.value) for o in objects])
        return Run(names, rows)
    finally:
        logging.disable(logging.NOTSET)


def start_value(i: int) -> float:
    """Distinct non-zero values to start from (robot controllers start at 0 everywhere;
    their inputs come from the robot): 1.5, 2.25, 3.0, ..."""
    return 1.5 + 0.75 * i


def run_penps(path: Path, start: bool = False) -> Run:
    try:
        model = pipeline.load(path)
    except CompileError as e:
        return Run([], [], loaded=False, why=str(e).splitlines()[0])
    names = [s.name for s in model.ir.slots]
    it = interp.Interpreter(model.ir)
    params = [p.default for p in model.ir.params]
    x = it.initial_values(params)
    if start:
        x = [start_value(i) for i in range(len(x))]
    rows = [list(x)]
    rng = 12345
    for step in range(1, STEPS + 1):
        try:
            x, rng, _ = it.step_values(x, params, rng, step)
        except interp.PenpsRuntimeError as e:
            return Run(names, rows, fault_step=e.step, why=str(e).splitlines()[0])
        rows.append(list(x))
    return Run(names, rows)


def _pep_name(name: str) -> str:
    """The name PeP gives a value: ``gyro_z`` for penps's ``angular.gyro_z`` (a second
    declaration of ``gyro_z``, in membrane ``angular``)."""
    return name.split(".")[1] if "." in name else name


def _same(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def assert_agree(path: Path, start: bool = False) -> None:
    theirs = run_pep(path, start)
    ours = run_penps(path, start)
    if not theirs.loaded:
        assert not ours.loaded, f"PeP cannot load it ({theirs.why}) but penps runs it"
        return
    assert ours.loaded, f"PeP runs it but penps refuses it: {ours.why}"
    # one value per declaration, in the same order: PeP's variables, then its enzymes
    assert [_pep_name(n) for n in ours.names] == theirs.names
    stop = ours.fault_step
    if (
        stop is not None
        and stop < len(theirs.rows)
        and not all(map(math.isfinite, theirs.rows[stop]))
    ):
        # PeP carries an overflow to inf (or nan) on, and raises only later, if at all;
        # penps stops at the first non-finite value: the traces agree up to there
        theirs = Run(theirs.names, theirs.rows[:stop], fault_step=stop, why=theirs.why)
    assert ours.fault_step == theirs.fault_step, (
        f"PeP: {theirs.why or 'no fault'} at step {theirs.fault_step}; "
        f"penps: {ours.why or 'no fault'} at step {ours.fault_step}"
    )
    assert len(ours.rows) == len(theirs.rows)
    for step, (mine, want) in enumerate(zip(ours.rows, theirs.rows, strict=True)):
        for name, a, b in zip(ours.names, mine, want, strict=True):
            assert _same(a, b), f"{name} at step {step}: penps {a!r}, PeP {b!r}"


@pytest.mark.parametrize("path", [p for p in FIXTURE_CASES if not _random(p)], ids=lambda p: p.stem)
def test_trace_equals_peps(path: Path) -> None:
    assert_agree(path)


@pytest.mark.skipif(not CORPUS, reason="no PeP models (set PENPS_PEP_CORPUS)")
@pytest.mark.parametrize(
    "path", [p for p in CORPUS if not _random(p)], ids=lambda p: f"{p.parent.name}/{p.stem}"
)
def test_corpus_model_agrees_with_pep(path: Path) -> None:
    assert_agree(path)


@pytest.mark.skipif(not CORPUS, reason="no PeP models (set PENPS_PEP_CORPUS)")
@pytest.mark.parametrize(
    "path", [p for p in CORPUS if not _random(p)], ids=lambda p: f"{p.parent.name}/{p.stem}"
)
def test_corpus_model_agrees_with_pep_from_other_values(path: Path) -> None:
    """The same from distinct non-zero values, so that every production computes."""
    assert_agree(path, start=True)


def test_a_fault_at_the_same_step_is_agreement() -> None:
    """divzero.pep: PeP raises ZeroDivisionError at step 2, penps a runtime error there."""
    path = FIXTURES / "divzero.pep"
    theirs, ours = run_pep(path), run_penps(path)
    assert theirs.fault_step == ours.fault_step == 2
    assert_agree(path)
