"""Per-step cost, side by side in one run: TENNCell's simulator (``nnc-sim``'s
``NncSystem``), the Python ``nnc-gen -t python`` writes, and penps's engines, on TENNCell
models (a FIR filter, Lotka-Volterra, an FSM). Prints one table::

    python tests/bench_tenncell.py [--steps N] [MODEL.yaml ...]

Every tool runs the same ``N`` steps (default 20 000) of the same computation: a model
with inputs is given row k of one input table at step k (TENNCell's two steppers:
``step(inputs)``, one call per step; penps's interpreter: ``sample(row)``, one call per
step; penps's jit and array engines: ``samples(rows)``, all the rows in one call); a model
without inputs runs ``step()`` per step in TENNCell and the interpreter, ``step(N)`` in one
call in the jit and array engines. Each figure is the best of ``REPEAT`` runs from the
initial state. Then the results are checked: every tool's outputs after the last step
equal nnc-sim's (1e-12 relative), or the bench stops with the difference.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures" / "tenncell"
MODELS = [FIXTURES / "simple/fir.yaml", FIXTURES / "simple/lotka-voltera.yaml",
          FIXTURES / "fsm/fsm_counter.yaml"]  # fmt: skip
STEPS = 20_000
REPEAT = 3
#: the input table: input j at step k is PATTERN[(k + 3 j) % len(PATTERN)] (crosses the
#: examples' thresholds: start > 0, x > 2, ...)
PATTERN = [0.0, 1.0, 0.0, 3.0, 12.5, 25.0, -1.5, 0.0, 1.0, 21.0, 11.0, 2.5, 0.0, 7.25]


def best(run: Callable[[], Any], fresh: Callable[[], None]) -> tuple[float, Any]:
    """The fastest of REPEAT runs of ``run()`` (each after ``fresh()``), and its result."""
    fastest, result = math.inf, None
    for _ in range(REPEAT):
        fresh()
        t = time.perf_counter()
        result = run()
        fastest = min(fastest, time.perf_counter() - t)
    return fastest, result


def same(a: list[float], b: list[float]) -> bool:
    return len(a) == len(b) and all(
        math.isclose(x, y, rel_tol=1e-12, abs_tol=1e-300) for x, y in zip(a, b, strict=True)
    )


def measure(path: Path, steps: int) -> tuple[dict[str, float], list[str]]:
    from nnc.model.system import NncSystem

    from penps.pipeline import load
    from penps.runtime import System

    model = load(path)
    host = model.ir.host
    assert host is not None
    names = [model.ir.slots[i].name for i in host.inputs]
    outs = [model.ir.slots[i].name for i in host.outputs]
    table = np.array(
        [[PATTERN[(k + 3 * j) % len(PATTERN)] for j in range(len(names))] for k in range(steps)]
    ).reshape(steps, len(names))
    dicts = [dict(zip(names, map(float, row), strict=True)) for row in table]
    seconds: dict[str, float] = {}
    results: dict[str, list[float]] = {}

    box: dict[str, Any] = {}

    def tenncell_loop() -> list[float]:
        step = box["system"].step
        out: dict[str, float] = {}
        if names:
            for d in dicts:
                out = step(d)
        else:
            for _ in range(steps):
                out = step()
        return [float(out[n]) for n in outs]

    def fresh_sim() -> None:
        box["system"] = NncSystem.from_yaml(str(path))

    seconds["nnc-sim"], results["nnc-sim"] = best(tenncell_loop, fresh_sim)

    gen_exe = Path(sys.executable).parent / "nnc-gen"
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run([str(gen_exe), str(path), "-t", "python", "-o", tmp], check=True,
                       capture_output=True)  # fmt: skip
        spec = importlib.util.spec_from_file_location("gen", Path(tmp) / f"{path.stem}.py")
        assert spec is not None and spec.loader is not None
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)

    def fresh_gen() -> None:
        box["system"] = mod.NncSystem()

    seconds["nnc-gen python"], results["nnc-gen python"] = best(tenncell_loop, fresh_gen)

    for engine in ("interp", "jit", "array"):
        s = System(model.ir, engine)

        def penps_loop(s: Any = s, engine: str = engine) -> list[float]:
            if engine == "interp":
                out = np.zeros(len(outs))
                if names:
                    for row in table:
                        out = s.sample(row)
                else:
                    for _ in range(steps):
                        s.step()
                    out = s.state[list(host.outputs)]
                return [float(v) for v in out]
            if names:
                return [float(v) for v in s.samples(table)[-1]]
            s.step(steps)
            return [float(v) for v in s.state[list(host.outputs)]]

        if engine != "interp":  # compiled and warm
            s.samples(table[:10]) if names else s.step(10)
        seconds[f"penps {engine}"], results[f"penps {engine}"] = best(penps_loop, s.reset)

    theirs = results["nnc-sim"]
    for tool, got in results.items():
        if not same(got, theirs):
            raise SystemExit(
                f"{path.name}: {tool}'s outputs {dict(zip(outs, got, strict=True))} after "
                f"{steps} steps are not nnc-sim's {dict(zip(outs, theirs, strict=True))}"
            )
    return {k: v / steps for k, v in seconds.items()}, outs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=STEPS)
    parser.add_argument("models", nargs="*", type=Path)
    args = parser.parse_args()
    print(f"load before: {os.getloadavg()[0]:.2f} (1 min), {os.cpu_count()} cores")
    rows = [(p.name, measure(p, args.steps)[0]) for p in args.models or MODELS]
    head = ["model", "nnc-sim", "nnc-gen python", "penps interp", "penps jit", "penps array",
            "jit vs gen", "jit vs sim"]  # fmt: skip
    print(f"{args.steps:,} steps each, best of {REPEAT}; ns per step")
    print(" | ".join(head))
    for name, f in rows:
        tools = ("nnc-sim", "nnc-gen python", "penps interp", "penps jit", "penps array")
        cells = [name, *(f"{f[t] * 1e9:,.1f}" for t in tools)]
        cells += [f"{f['nnc-gen python'] / f['penps jit']:,.0f}x",
                  f"{f['nnc-sim'] / f['penps jit']:,.0f}x"]  # fmt: skip
        print(" | ".join(cells))
    print(f"checked: every tool's outputs after {args.steps:,} steps equal nnc-sim's (1e-12)")
    print(f"load after: {os.getloadavg()[0]:.2f} (1 min)")


if __name__ == "__main__":
    main()
