"""``penps bench-scale``: the compiler and the engines on generated models of growing size.

For each size it writes :func:`penps.generate.tree_model` to a temporary folder (and for
each model file given, takes that file) and measures, in fresh processes (so that nothing
is warm that a user's first run would not have warm): the end-to-end time (wall and CPU)
of ``penps run FILE --steps 10`` with an empty model cache (cold) and again with that
cache (warm), with the peak memory of each; then, in this process, the front end (parse,
check, lower, CPU time) and the per-step cost of the array engine and, for models auto
gives it, the jit. The array engine's kernels are compiled once per installation, before
the first size, so "cold" means a model never seen before.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from ..frontend.source import read_source

DEFAULT_SIZES = (100, 1_000, 10_000)


def _child(args: list[str], cache: Path) -> tuple[float, float, int, int]:
    """(wall seconds, CPU seconds, peak resident MB, exit code) of ``python -m penps.cli
    ARGS``; the CPU time is the figure to compare on a shared machine. A cold ``cache`` gets
    a copy of penps's own kernels' code (the array engine's, compiled once per installation)
    from this process's cache folder, so that "cold" is the model's own compile."""
    from ..engines import jit

    own = jit._folder() / jit.NUMBA_FOLDER
    if own.is_dir() and not (cache / jit.NUMBA_FOLDER).exists():
        cache.mkdir(mode=0o700, parents=True, exist_ok=True)
        shutil.copytree(own, cache / jit.NUMBA_FOLDER)
    env = dict(os.environ, PENPS_CACHE=str(cache))
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [sys.executable, "-m", "penps.cli", *args],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    cpu = usage.ru_utime + usage.ru_stime
    return time.perf_counter() - t0, cpu, usage.ru_maxrss // 1024, proc.returncode


def ns_per_step(
    system: Any, chunk: int, budget: float, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Time ``system.step(chunk)`` repeatedly for about ``budget`` seconds of ``clock``,
    resetting the state to its initial values between chunks (not timed) so a growing model
    never fails."""
    total_steps = 0
    total_time = 0.0
    while total_time < budget:
        system.state[:] = system.initial
        t0 = clock()
        system.step(chunk)
        total_time += clock() - t0
        total_steps += chunk
    return total_time / total_steps * 1e9


def _cpu_ns_per_step(system: Any, n_programs: int) -> float:
    """CPU time per step (process time: the machine may be shared), about 0.3 s of it."""
    system.step(1)
    chunk = max(3, min(100_000, 3_000_000 // max(1, n_programs)))
    return ns_per_step(system, chunk, 0.3, time.process_time)


def measure(size: int, folder: Path, steps: int = 10, engine: str = "auto") -> dict[str, Any]:
    """Every figure for one generated model of ``size`` programs, ``run`` with ``engine``."""
    from ..generate import tree_model

    path = folder / f"tree{size}.penps"
    path.write_text(tree_model(size), encoding="utf-8")
    return measure_file(path, folder, steps, engine)


def measure_file(path: Path, folder: Path, steps: int = 10, engine: str = "auto") -> dict[str, Any]:
    """Every figure for the model in ``path`` (its numba cache in ``folder``), ``run`` with
    ``engine``."""
    from ..engines.registry import AUTO_JIT_MAX_PROGRAMS, choose_engine
    from ..pipeline import load_text

    text = read_source(path)
    cache = folder / f"cache-{path.stem}"
    run = ["run", str(path), "--steps", str(steps), "--csv", os.devnull, "--force"]
    run += ["--engine", engine]
    cold, cold_cpu, cold_mb, rc = _child(run, cache)
    warm, warm_cpu, warm_mb, rc2 = _child(run, cache)
    c0 = time.process_time()
    model = load_text(text, str(path))
    front = time.process_time() - c0
    c0 = time.process_time()
    array = model.compile("array")
    build = time.process_time() - c0
    size = len(model.ir.programs)
    out: dict[str, Any] = {
        "model": path.name,
        "programs": size,
        "bytes": len(text.encode()),
        "engine": choose_engine(model.ir)[0] if engine == "auto" else engine,
        "cold_run_s": cold,
        "cold_run_cpu_s": cold_cpu,
        "cold_peak_mb": cold_mb,
        "warm_run_s": warm,
        "warm_run_cpu_s": warm_cpu,
        "warm_peak_mb": warm_mb,
        "exit": max(rc, rc2),
        "front_end_cpu_s": front,
        "array_build_cpu_s": build,
    }
    ns = _cpu_ns_per_step(array, size)
    out["array_ns_per_step"] = ns
    out["array_ns_per_program_step"] = ns / size
    if (engine == "jit" and rc == 0) or (engine == "auto" and size <= AUTO_JIT_MAX_PROGRAMS):
        with _cache(cache):  # compiled by the runs above
            jit = model.compile("jit")
        ns = _cpu_ns_per_step(jit, size)
        out["jit_ns_per_step"] = ns
        out["jit_ns_per_program_step"] = ns / size
    return out


@contextmanager
def _cache(folder: Path) -> Iterator[None]:
    """The jit's cache folder is ``folder`` meanwhile."""
    old = os.environ.get("PENPS_CACHE")
    os.environ["PENPS_CACHE"] = str(folder)
    try:
        yield
    finally:
        if old is None:
            del os.environ["PENPS_CACHE"]
        else:
            os.environ["PENPS_CACHE"] = old


def run(
    sizes: Sequence[int] = DEFAULT_SIZES,
    steps: int = 10,
    report: Callable[[dict[str, Any]], None] | None = None,
    models: Sequence[str | Path] = (),
    engine: str = "auto",
) -> list[dict[str, Any]]:
    """Measure every size in order, then every model file (``report`` gets each result as
    it is ready); the runs use ``engine`` (auto, jit or array)."""
    from ..engines import tape

    tape.kernels()  # compiled once per installation, not part of any model's cold start
    results = []
    with tempfile.TemporaryDirectory(prefix="penps-bench-scale-") as tmp:
        folder = Path(tmp)
        jobs: list[tuple[int, Path | None]] = [(n, None) for n in sizes]
        jobs += [(0, Path(m)) for m in models]
        for size, path in jobs:
            r = (
                measure(size, folder, steps, engine)
                if path is None
                else measure_file(path, folder, steps, engine)
            )
            results.append(r)
            if report is not None:
                report(r)
    return results


#: The array engine's target per program-step at 10^5 programs (README, Speed): each row
#: prints its figure as a ratio to it.
TARGET_NS_PER_PROGRAM_STEP = 10.0
HEADER = (
    f"{'programs':>9} {'engine':>6} {'cold run (CPU)':>16} {'warm run (CPU)':>16} {'peak MB':>8} "
    f"{'front end':>10} {'array ns/step':>14} {'ns/prog-step':>13} {'vs 10 ns':>9} "
    f"{'jit ns/prog-step':>17}"
)


def row(r: dict[str, Any]) -> str:
    """One result as a line of the table under :data:`HEADER`."""
    jit = r.get("jit_ns_per_program_step")
    return (
        f"{r['programs']:>9} {r['engine']:>6} "
        f"{r['cold_run_s']:>7.1f}s ({r['cold_run_cpu_s']:>5.1f}s) "
        f"{r['warm_run_s']:>7.1f}s ({r['warm_run_cpu_s']:>5.1f}s) "
        f"{max(r['cold_peak_mb'], r['warm_peak_mb']):>8} {r['front_end_cpu_s']:>9.2f}s "
        f"{r['array_ns_per_step']:>14.0f} {r['array_ns_per_program_step']:>13.1f} "
        f"{r['array_ns_per_program_step'] / TARGET_NS_PER_PROGRAM_STEP:>8.2f}x "
        f"{'-' if jit is None else f'{jit:.2f}':>17}"
        + ("" if r["model"].startswith("tree") else f"  {r['model']}")
    )
