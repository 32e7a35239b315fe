"""Per-step cost, side by side in one run: TENNCell's simulator (``nnc-sim``'s
``NncSystem``), the Python ``nnc-gen -t python`` writes, and penps's engines, on TENNCell
models (a FIR filter, Lotka-Volterra, an FSM, and a 64-tap FIR of 128 rules), and the same
steps written by hand in numba (the floor for exact compiled code). Prints one table::

    python tests/bench_tenncell.py [--steps N] [MODEL.yaml ...]

Every tool runs the same ``N`` steps (default 20 000) of the same computation: a model
with inputs is given row k of one input table at step k (TENNCell's two steppers:
``step(inputs)``, one call per step; penps's interpreter: ``sample(row)``, one call per
step; penps's jit and array engines: ``samples(rows)``, all the rows in one call); a model
without inputs runs ``step()`` per step in TENNCell and the interpreter, ``step(N)`` in one
call in the jit and array engines. Each figure is the best of ``REPEAT`` runs from the
initial state. Then the results are checked: every tool's outputs after the last step
equal nnc-sim's (1e-12 relative), and the hand-written step's equal penps's jit's bit for
bit, or the bench stops with the difference.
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

import numba
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures" / "tenncell"
MODELS = [FIXTURES / "simple/fir.yaml", FIXTURES / "simple/lotka-voltera.yaml",
          FIXTURES / "fsm/fsm_counter.yaml", FIXTURES / "local/fir64.yaml"]  # fmt: skip
STEPS = 20_000
REPEAT = 3
#: the input table: input j at step k is PATTERN[(k + 3 j) % len(PATTERN)] (crosses the
#: examples' thresholds: start > 0, x > 2, ...)
PATTERN = [0.0, 1.0, 0.0, 3.0, 12.5, 25.0, -1.5, 0.0, 1.0, 21.0, 11.0, 2.5, 0.0, 7.25]


# The same computation written by hand in numba, as a person who knows the model would
# write it: the state in local variables across the steps, the same operations in the same
# order as the semantics gives them (so the same bits as penps's engines: checked below), a
# finite check per step on what can become infinite, and nothing else. The fastest exact
# code for the step: its floor is the chain of dependent operations from one step's values
# to the next's. Each returns the outputs after the last step (a model with inputs is given
# one row per step).


@numba.njit(cache=False)
def _hand_fir(inputs: np.ndarray) -> tuple[float, ...]:
    x1 = x2 = y = 0.0
    for k in range(inputs.shape[0]):
        x = inputs[k, 0]
        f2 = 0.2 * x + 0.5 * x1 + 0.3 * x2
        f3, f4, f5 = 0.0 * y, 0.0 * x1, 0.0 * x2
        if f2 - f2 != 0.0 or f3 - f3 != 0.0:
            raise ValueError("not finite")
        x1, x2, y = 0.0 + x + f4, 0.0 + x1 + f5, 0.0 + f2 + f3
    return (y,)


@numba.njit(cache=False)
def _hand_lotka(steps: int) -> tuple[float, ...]:
    t, x, y = 0.0, 40.0, 9.0
    for _ in range(steps):
        cx = x + 0.01 * (1.0 * x - 0.1 * x * y)
        cy = y + 0.01 * (0.075 * x * y - 1.5 * y)
        if cx - cx != 0.0 or cy - cy != 0.0:
            raise ValueError("not finite")
        t = 0.0 + (t + 0.01)
        x, y = 0.0 + (cx if cx > 0.0 else 0.0 * x), 0.0 + (cy if cy > 0.0 else 0.0 * y)
    return (t, x, y)


@numba.njit(cache=False)
def _hand_fsm_counter(inputs: np.ndarray) -> tuple[float, ...]:
    state = counter = done = 0.0
    for k in range(inputs.shape[0]):
        start = inputs[k, 0]
        if state == 0.0:
            if start > 0.0:  # to RUN: counter and done to 0
                state, counter, done = (
                    0.0 + (state * 0.0 + 1.0),
                    0.0 + counter * 0.0,
                    0.0 + done * 0.0,
                )
            else:
                done = 0.0 + done * 0.0
        elif state == 1.0:
            if counter >= 3.0:  # to DONE
                state, done = 0.0 + (state * 0.0 + 2.0), done + 1.0
            else:
                counter = 0.0 + (counter + 1.0)
        elif state == 2.0:
            done = 0.0 + done
        if counter - counter != 0.0 or done - done != 0.0:
            raise ValueError("not finite")
    return (counter, done)


@numba.njit(cache=False)
def _hand_fir64(inputs: np.ndarray) -> tuple[float, ...]:
    line = np.zeros(64)  # a ring: line[(head + i) % 64] is x_i (x_0 = the input)
    y, head = 0.0, 0
    for k in range(inputs.shape[0]):
        head = (head + 63) % 64
        x = inputs[k, 0]
        line[head] = 0.0 + x  # x_1 = 0 + x, as the consumed x_1 gets it
        s = 0.0
        for i in range(64):  # x, x_1, ..., x_63 in the rules' order
            s += 0.015625 * line[(head + i) % 64]
        s += 0.0 * y
        if s - s != 0.0:
            raise ValueError("not finite")
        y = s
    return (y,)


#: model file name -> (hand-written step, takes the input table (else: the step count))
HAND: dict[str, tuple[Callable[..., tuple[float, ...]], bool]] = {
    "fir.yaml": (_hand_fir, True),
    "lotka-voltera.yaml": (_hand_lotka, False),
    "fsm_counter.yaml": (_hand_fsm_counter, True),
    "fir64.yaml": (_hand_fir64, True),
}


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

    if path.name in HAND:
        hand, with_inputs = HAND[path.name]
        arg = table if with_inputs else steps
        hand(table[:10] if with_inputs else 10)  # compiled
        seconds["hand numba"], got = best(lambda: list(hand(arg)), lambda: None)
        if got != results["penps jit"]:  # the same bits, or it is not the same computation
            raise SystemExit(f"{path.name}: hand-written {got} != penps jit {results['penps jit']}")
        results["hand numba"] = got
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
            "hand numba", "jit vs gen", "jit vs sim", "jit vs hand", "hand vs gen"]  # fmt: skip
    print(f"{args.steps:,} steps each, best of {REPEAT}; ns per step")
    print(" | ".join(head))
    for name, f in rows:
        tools = ("nnc-sim", "nnc-gen python", "penps interp", "penps jit", "penps array")
        cells = [name, *(f"{f[t] * 1e9:,.1f}" for t in tools)]
        hand = f.get("hand numba")
        cells.append("-" if hand is None else f"{hand * 1e9:,.1f}")
        cells += [f"{f['nnc-gen python'] / f['penps jit']:,.0f}x",
                  f"{f['nnc-sim'] / f['penps jit']:,.0f}x"]  # fmt: skip
        cells += (
            ["-", "-"]
            if hand is None
            else [f"{f['penps jit'] / hand:,.2f}x", f"{f['nnc-gen python'] / hand:,.0f}x"]
        )
        print(" | ".join(cells))
    print(f"checked: every tool's outputs after {args.steps:,} steps equal nnc-sim's (1e-12)")
    print(f"load after: {os.getloadavg()[0]:.2f} (1 min)")


if __name__ == "__main__":
    main()
