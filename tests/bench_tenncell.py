"""Per-step cost, side by side in one run: TENNCell's simulator (``nnc-sim``'s
``NncSystem``), the Python ``nnc-gen -t python`` writes, and penps's engines, on TENNCell
models (a FIR filter, Lotka-Volterra, an FSM). Prints one table::

    python tests/bench_tenncell.py [MODEL.yaml ...]

TENNCell's two steppers and penps's interpreter run ``STEPS_SLOW`` steps from Python, one
call per step (inputs given each step); penps's jit and array engines run ``STEPS_FAST``
steps in one call (``System.step(n)``, the inputs held), which is how a host runs them.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
FIXTURES = ROOT / "tests" / "fixtures" / "tenncell"
MODELS = [FIXTURES / "simple/fir.yaml", FIXTURES / "simple/lotka-voltera.yaml",
          FIXTURES / "fsm/fsm_counter.yaml"]  # fmt: skip
STEPS_SLOW = 20_000
STEPS_FAST = 2_000_000


def per_call(step, args: tuple, steps: int) -> float:
    """Seconds per call of ``step(*args)``, one call per step."""
    t = time.perf_counter()
    for _ in range(steps):
        step(*args)
    return (time.perf_counter() - t) / steps


def per_step(run, steps: int) -> float:
    """Seconds per step of ``run(steps)``, all the steps in one call."""
    t = time.perf_counter()
    run(steps)
    return (time.perf_counter() - t) / steps


def main(paths: list[Path]) -> None:
    from nnc.model.system import NncSystem

    from penps.pipeline import load
    from penps.runtime import System

    gen_exe = Path(sys.executable).parent / "nnc-gen"
    rows = []
    for path in paths:
        model = load(path)
        host = model.ir.host
        names = [model.ir.slots[i].name for i in host.inputs] if host else []
        inputs = {n: 1.0 for n in names}

        sim = NncSystem.from_yaml(str(path))
        t_sim = per_call(sim.step, (inputs if names else None,), STEPS_SLOW)
        with tempfile.TemporaryDirectory() as tmp:
            subprocess.run([str(gen_exe), str(path), "-t", "python", "-o", tmp], check=True,
                           capture_output=True)  # fmt: skip
            spec = importlib.util.spec_from_file_location("gen", Path(tmp) / f"{path.stem}.py")
            assert spec is not None and spec.loader is not None
            mod = importlib.util.module_from_spec(spec)
            spec.loader.exec_module(mod)
        gen = mod.NncSystem()
        t_gen = per_call(gen.step, (inputs,) if names else (), STEPS_SLOW)

        figures = {}
        for engine in ("interp", "jit", "array"):
            s = System(model.ir, engine)
            for name in names:
                s[name] = 1.0
            if engine == "interp":
                figures[engine] = per_call(s.step, (), STEPS_SLOW)
            else:
                s.step(1000)  # compiled and warm
                s.reset()
                for name in names:
                    s[name] = 1.0
                figures[engine] = per_step(s.step, STEPS_FAST)
        rows.append((path.name, t_sim, t_gen, figures))

    head = ["model", "nnc-sim", "nnc-gen python", "penps interp", "penps jit", "penps array",
            "jit vs gen", "jit vs sim"]  # fmt: skip
    print(" | ".join(head))
    for name, t_sim, t_gen, f in rows:
        cells = [name, *(f"{v * 1e9:,.0f} ns" for v in (t_sim, t_gen, f["interp"], f["jit"],
                                                          f["array"]))]  # fmt: skip
        cells += [f"{t_gen / f['jit']:,.0f}x", f"{t_sim / f['jit']:,.0f}x"]
        print(" | ".join(cells))


if __name__ == "__main__":
    main([Path(a) for a in sys.argv[1:]] or MODELS)
