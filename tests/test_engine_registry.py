"""An engine added through the registry alone: the CLI, Model.compile and ensembles use it;
an ``--emit`` target added through its registry alone: ``penps compile --emit`` uses it.

The toy engine wraps the reference interpreter, counting the calls of its functions, so
each test sees both that the toy ran (the counts) and that it gave the interpreter's values.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

import penps
from penps import ir
from penps.cli import main
from penps.codegen.registry import TARGETS
from penps.codegen.target import EmitOptions, Target
from penps.engines import registry
from penps.engines.engine import Engine, Kernels, Options

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CTL = os.path.join(ROOT, "tests", "fixtures", "backend", "controller.penps")
DICE = os.path.join(ROOT, "tests", "fixtures", "backend", "random.penps")

CALLS: dict[str, int] = {}


def _counted(name: str, fn: Any) -> Any:
    def call(*args: Any) -> Any:
        CALLS[name] = CALLS.get(name, 0) + 1
        return fn(*args)

    return call


def _toy_kernels(system: ir.IRSystem, options: Options, interp: Any) -> Kernels:
    return Kernels(
        _counted("step", interp.step),
        _counted("sample", interp.sample),
        _counted("init", interp.init),
    )


@pytest.fixture
def toy() -> Iterator[str]:
    CALLS.clear()
    registry.register(Engine("toy", _toy_kernels, compiled=False))
    try:
        yield "toy"
    finally:
        registry.unregister("toy")


def test_the_registry_names_the_engines_and_refuses_unknown_ones(toy: str) -> None:
    assert registry.names() == ("auto", "jit", "array", "interp", "toy")
    assert registry.get("interp").compiled is False and registry.get("jit").compiled
    with pytest.raises(ValueError, match="unknown engine 'fast'.*interp, toy"):
        registry.get("fast")
    with pytest.raises(ValueError, match="auto"):
        registry.register(Engine("auto", _toy_kernels))


def test_model_compile_runs_the_toy_engine(toy: str) -> None:
    model = penps.load(DICE)
    system = model.compile(engine="toy", seed=7)
    assert (system.engine, system.engine_reason) == ("toy", "as asked")
    trace = system.run(5)
    assert CALLS["step"] == 5 and CALLS["init"] >= 1
    want = model.compile(engine="interp", seed=7).run(5)
    assert np.array_equal(trace, want)


def test_an_ensemble_of_the_toy_engine(toy: str) -> None:
    model = penps.load(DICE)
    ens = model.compile(engine="toy", seed=3, instances=3)
    assert ens.engine == "toy" and ens.threads == 1
    traces = ens.run(4)
    assert CALLS["step"] == 3 * 4
    for i in range(3):
        alone = model.compile(engine="interp", seed=3 + i).run(4)
        assert np.array_equal(traces[i], alone)


def test_penps_run_engine_toy(toy: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", CTL, "--steps", "6", "--engine", "toy", "-v"]) == 0
    toy_out = capsys.readouterr()
    assert "engine: toy (as asked)" in toy_out.err and CALLS["step"] >= 1
    assert main(["run", CTL, "--steps", "6", "--engine", "interp"]) == 0
    assert toy_out.out == capsys.readouterr().out


def test_the_cli_offers_only_registered_engines(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", CTL, "--steps", "1", "--engine", "toy"]) == 2
    assert "invalid choice: 'toy'" in capsys.readouterr().err


def _names(model: Any, options: EmitOptions) -> str:
    return "".join(f"{s.name}\n" for s in model.ir.slots)


def test_an_emit_target_added_through_the_registry(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["compile", CTL, "--emit", "names"]) == 2  # not there yet
    assert "invalid choice: 'names'" in capsys.readouterr().err
    TARGETS.register("names", Target("names", _names))
    try:
        assert TARGETS.names()[-1] == "names"
        assert main(["compile", CTL, "--emit", "names"]) == 0
        out = capsys.readouterr().out
    finally:
        TARGETS.unregister("names")
    assert out.split() == list(penps.load(CTL).compile(engine="interp").names)
