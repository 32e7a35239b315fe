"""The simulator's registries: inner controllers (penps_sim.control.registry), the loop's one
entry and its plants (run_loop, BACKENDS), one first-class wrapper of the kernel contract
(penps.kernel.first_class), and experiments registered by their module alone."""

from __future__ import annotations

import ast
import json
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import penps_sim
from penps.kernel import FirstClass
from penps.kernel import first_class as contract_first_class
from penps.pipeline import Model
from penps_sim.cli.main import main
from penps_sim.control import kernels, registry
from penps_sim.control.inner import PIDMCEnps, load_pidmc_model, pidmc_sample
from penps_sim.experiments import base
from penps_sim.loops import closed_loop as cl
from penps_sim.tuning import evaluation
from penps_sim.world.trajectories import circle

SIM = Path(penps_sim.__file__).parent


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports, at the top or inside a function."""
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.add(node.module)
    return found


def test_the_controller_path_is_straight() -> None:
    # sim/control is below sim/loops: it imports nothing of it, not even inside a function
    for path in sorted((SIM / "control").glob("*.py")):
        loops = [m for m in _imports(path) if m.startswith("penps_sim.loops")]
        assert loops == [], f"{path.name} imports {loops}"
    # the registry lives in sim/control; the loops take it from there
    for obj in (cl.InnerKernel, cl.make_inner, cl.adapt, cl.inner_names):
        assert obj.__module__ == "penps_sim.control.registry"
    assert registry.DEFAULT_INNER_PARAMS["pidmc"] == {"w_floor": 0.05}


def test_one_run_loop_in_the_simulator() -> None:
    defined = [
        path.relative_to(SIM).as_posix()
        for path in sorted(SIM.rglob("*.py"))
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.FunctionDef) and node.name == "run_loop"
    ]
    assert defined == ["loops/closed_loop.py"]
    assert penps_sim.run_loop is cl.run_loop
    assert set(penps_sim.BACKENDS) == {"equations", "mujoco"}


def test_plants_come_from_the_registry_and_tuning_uses_them(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    calls: list[tuple[str, str, np.ndarray]] = []
    equations = cl.BACKENDS["equations"]

    def spy(p: cl.Prepared) -> cl.LoopRun:
        calls.append((p.inner, str(p.kinematic), p.kparams.copy()))
        return equations(p)

    monkeypatch.setitem(cl.BACKENDS, "equations", spy)
    case = evaluation.Case("circle", inner="pid", T=0.05)
    run = evaluation.run_case(case, {"kinematic.k1": 2.0})
    assert run.ok and run.backend == "equations"
    assert [c[:2] for c in calls] == [("pid", "integrated")]
    assert calls[0][2][0] == 2.0  # the kinematic override reached the plant (k1 is slot 0)
    # a plant is one registration away
    monkeypatch.setitem(cl.BACKENDS, "toy", cl.backend("toy")(spy))
    toy = cl.run_loop(circle(0.05, 1e-3), "pid", backend="toy")
    assert toy.ok and len(calls) == 2
    with pytest.raises(ValueError, match="unknown backend 'nope'"):
        cl.run_loop(circle(0.05, 1e-3), "pid", backend="nope")
    with pytest.raises(ValueError, match="not both"):
        cl.run_loop(circle(0.05, 1e-3), "pid", disturbance="32", dist=np.zeros(12))


def test_one_first_class_wrapper_of_the_kernel_contract() -> None:
    # an inner controller keeps its jitted sample as it is (no wrap to unwrap again) ...
    hand = registry.make_inner("pidmc-hand")
    assert hand.sample is pidmc_sample
    # so the loop gets it compiled in as a direct call (a generated module), not a pointer
    loop = kernels.specialise(cl.simulate, {"sample_v": hand.sample, "sample_w": hand.sample})
    assert type(loop).__name__ == "CPUDispatcher" and loop.__module__.startswith("penps_kernel_")
    # ... and the host loops and the ensemble's drivers wrap a sample with the same function
    f = kernels.first_class(pidmc_sample)
    assert isinstance(f, FirstClass) and f is contract_first_class(pidmc_sample, "sample")
    ens = load_pidmc_model().compile(engine="jit", instances=2)
    one = load_pidmc_model().compile(engine="jit")
    drivers = ens._drivers
    assert isinstance(drivers.sample, FirstClass) and isinstance(drivers.step, FirstClass)
    assert kernels.first_class(one.kernel.sample) is drivers.sample  # one wrapper, shared
    with pytest.raises(TypeError, match="no first-class step function"):
        contract_first_class(f, "step")


def test_inner_membrane_controllers_come_from_model_compile(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    seen: list[dict[str, float]] = []
    compile_ = Model.compile

    def spy(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(dict(kwargs.get("params") or {}))
        return compile_(self, *args, **kwargs)

    monkeypatch.setattr(Model, "compile", spy)
    ctl = PIDMCEnps(K=0.03)
    assert seen == [{"K": 0.03}] and ctl.system.params["K"] == 0.03


def test_tuning_sets_the_membrane_parameters_through_params_update(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from penps.runtime import Params

    updates: list[dict[str, float]] = []
    update = Params.update

    def spy(self, values):  # type: ignore[no-untyped-def]
        updates.append(dict(values))
        update(self, values)

    monkeypatch.setattr(Params, "update", spy)
    monkeypatch.setattr(evaluation, "_LOCAL", type(evaluation._LOCAL)())  # a fresh thread cache
    first = evaluation._configure("pidmc", 0, {"zeta1": 10.0})
    again = evaluation._configure("pidmc", 0, {"zeta1": 11.0})
    assert again is first  # the same controller, reconfigured
    system = first.owner.system
    assert updates and updates[-1]["zeta1"] == 11.0 and system.params["zeta1"] == 11.0
    assert set(updates[-1]) == set(system.params)  # every parameter, defaults included


_TOY = '''
"""A toy experiment: one module, one registration."""

from dataclasses import dataclass

from penps_sim.experiments.base import Command, Experiment, TableResult


@dataclass(frozen=True)
class ToyConfig:
    gain: float = 1.0


def run(config):
    table = {"toy": {"gain": config.gain}}
    return TableResult(table, None, lambda: f"toy gain {config.gain:g}", lambda f, o: [])


def _options(p):
    p.add_argument("--gain", type=float, default=1.0)


EXPERIMENT = Experiment(
    "toy-study", "A toy", ToyConfig, run, order=1.5,
    cli=Command("a toy experiment", "The toy.", _options,
                lambda args, config: config(gain=args.gain)),
)
'''


@pytest.fixture
def toy_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    package = tmp_path / "toy_experiments"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "toy.py").write_text(textwrap.dedent(_TOY))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(base, "PACKAGES", (*base.PACKAGES, "toy_experiments"))
    base._discover.cache_clear()
    yield package
    base._discover.cache_clear()
    for name in [m for m in sys.modules if m.startswith("toy_experiments")]:
        del sys.modules[name]


def test_a_new_experiment_is_one_module_with_one_registration(
    toy_package: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert base.EXPERIMENTS[0] == ("table1", "penps_sim.experiments.table1")
    assert base.EXPERIMENTS[1] == ("toy-study", "toy_experiments.toy")  # by its order
    assert list(base.registry())[:2] == ["table1", "toy-study"]
    assert base.registry()["toy-study"].command == "penps sim toy-study"  # the name, once
    assert main(["toy-study", "--gain", "3", "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == {"toy": {"gain": 3.0}}
    assert main(["toy-study"]) == 0
    assert capsys.readouterr().out.strip() == "toy gain 1"
    assert main(["all", "--help"]) == 0
    assert "  toy-study: A toy" in capsys.readouterr().out
    (toy_package / "twin.py").write_text(textwrap.dedent(_TOY))
    base._discover.cache_clear()
    with pytest.raises(ValueError, match="defined twice: toy-study"):
        base.registry()
