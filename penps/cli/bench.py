"""``penps bench FILE...`` and ``penps bench-scale``: what a step costs."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from typing import Any

from ..engines import registry as engines
from ..frontend.source import FORMATS
from .benchscale import DEFAULT_SIZES, ns_per_step
from .common import _compile, _Fail, _instances, _load, _parse_sets, add_number

COMMANDS = ("bench", "bench-scale")


def cmd_bench(args: argparse.Namespace) -> int:
    """Measure each file in turn; with several, ``--json`` prints a list and the text
    reports are separated by a blank line. A file that cannot be measured stops the run."""
    results = []
    for i, path in enumerate(args.files):
        if i and not args.json:
            print()
        results.append(
            _bench_one(
                path,
                args.format,
                args.engine,
                args.json,
                args.instances,
                args.number,
                _parse_sets(args.set or []),
            )
        )
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
    return 0


def _bench_one(
    path: str,
    fmt: str | None,
    engine: str,
    quiet: bool,
    instances: int | None = None,
    number: str = "float",
    sets: dict[str, float] | None = None,
) -> dict[str, Any]:
    from ..engines.interp import PenpsRuntimeError

    model = _load(path, fmt, sets)
    n_progs = len(model.ir.programs)
    if not n_progs:
        raise _Fail(f"{path}: the model has no programs, so there is no step to measure")
    fast = _compile(model, engine, verbose=not quiet, quiet=quiet, number=number)
    name = fast.engine
    interp_sys = model.compile(engine="interp", number=number)
    # how long the model runs without a runtime error (values may grow without bound);
    # a large model gets fewer steps (about 10^8 program-steps at most)
    cap = max(10, min(1_000_000, 100_000_000 // n_progs))
    try:
        fast.step(cap)
        clean = cap
    except PenpsRuntimeError:
        clean = fast.steps
        if clean == 0:  # nothing to measure: report the model's error (exit 1)
            raise
    fast.reset()
    slow_chunk = max(1, min(clean, 500, 20_000 // n_progs))
    interp_sys.step(min(clean, 20, slow_chunk))  # warm-up
    interp_sys.reset()
    interp_ns = ns_per_step(interp_sys, slow_chunk, 0.5)
    fast_ns = ns_per_step(fast, min(clean, cap), 0.5)
    result: dict[str, Any] = {
        "model": path,
        "number": number,
        "engine": name,
        "engine_reason": fast.engine_reason,
        "programs": n_progs,
        "interp_ns_per_step": interp_ns,
        f"{name}_ns_per_step": fast_ns,
        f"{name}_ns_per_program_step": fast_ns / n_progs,
        "speedup": interp_ns / fast_ns if fast_ns > 0 else math.inf,
        "steps_per_call": min(clean, cap),
    }
    if model.ir.host is not None:
        per_sample = _sample_cost(fast)
        if per_sample is not None:
            result[f"{name}_ns_per_sample"], result["steps_per_sample"] = per_sample
        if per_sample is not None and number != "float":
            result.update(_against_float(model, engine, fast, quiet))
    if not quiet:
        print(
            f"model        {path} ({model.ir.name}, {len(model.ir.slots)} slots, "
            f"{len(model.ir.programs)} programs; numbers: {number})"
        )
        print(f"interpreter  {interp_ns:12.1f} ns/step")
        print(
            f"{name:<12} {fast_ns:12.2f} ns/step  (inside one jitted call of "
            f"{result['steps_per_call']} steps; {fast_ns / n_progs:.2f} ns per program-step)"
        )
        print(f"speedup      {result['speedup']:12.0f}x")
        if f"{name}_ns_per_sample" in result:
            print(
                f"sample       {result[f'{name}_ns_per_sample']:12.1f} ns/sample (from a jitted "
                f"host loop, {result['steps_per_sample']:.2f} steps per sample)"
            )
        if "fixed_over_float" in result:
            print(
                f"vs float     {result['fixed_ns_per_sample_best']:12.1f} ns/sample in {number}, "
                f"{result['float_ns_per_sample_best']:.1f} in doubles ({result['float_engine']}): "
                f"{result['fixed_over_float']:.2f}x (best of {AGAINST_FLOAT_ROUNDS} each, "
                "alternated)"
            )
        sys.stdout.flush()
    if instances is not None:
        from . import benchensemble

        figures = benchensemble.measure(model, fast, instances, min(clean, cap))
        result.update(figures)
        if not quiet:
            print("\n".join(benchensemble.text(figures, result.get(f"{name}_ns_per_sample"))))
            sys.stdout.flush()
    return result


def cmd_bench_scale(args: argparse.Namespace) -> int:
    from . import benchscale

    given = args.sizes
    if given is None:  # the default sizes, unless model files are what is asked for
        given = "" if args.model else ",".join(str(n) for n in DEFAULT_SIZES)
    try:
        sizes = [int(x) for x in given.split(",") if x.strip()]
    except ValueError:
        raise _Fail(f"--sizes {given!r}: expected numbers separated by commas") from None
    if (not sizes and not args.model) or (sizes and min(sizes) < 1):
        raise _Fail(f"--sizes {given!r}: every size must be >= 1")
    if not args.json:
        print(benchscale.HEADER, flush=True)

    def show(r: dict[str, Any]) -> None:
        if not args.json:
            print(benchscale.row(r), flush=True)

    for m in args.model:
        if not os.path.isfile(m):
            raise _Fail(f"--model {m}: no such file")
    results = benchscale.run(sizes, report=show, models=args.model, engine=args.engine)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


#: fixed point against doubles: each sample loop measured this many times, alternately
AGAINST_FLOAT_ROUNDS = 5


def _against_float(model: Any, engine: str, fixed: Any, quiet: bool) -> dict[str, Any]:
    """The same host loop on the model in doubles, measured alternately with the
    fixed-point one (the best of :data:`AGAINST_FLOAT_ROUNDS` each, so that a shared
    machine's load falls on both alike)."""
    flt = _compile(model, engine, verbose=False, quiet=quiet)
    best_fixed = best_float = math.inf
    for _ in range(AGAINST_FLOAT_ROUNDS):
        a, b = _sample_cost(fixed), _sample_cost(flt)
        if a is None or b is None:
            return {}
        best_fixed, best_float = min(best_fixed, a[0]), min(best_float, b[0])
    return {
        "fixed_ns_per_sample_best": best_fixed,
        "float_ns_per_sample_best": best_float,
        "fixed_over_float": best_fixed / best_float,
        "float_engine": flt.engine,
    }


def _sample_cost(system: Any, n: int = 20000) -> tuple[float, float] | None:
    """ns per host sample and steps per sample, from a jitted loop like a simulator's
    (inputs: a fixed pseudo-random sequence of small values); None if the model fails."""
    import numba
    import numpy as np

    n_out = max(1, len(system.outputs))

    @numba.njit
    def loop(sample: Any, buf: Any, ibuf: Any, inputs: Any, n: int) -> int:
        out = np.zeros(n_out)
        steps = 0
        for k in range(n):
            r = sample(buf, ibuf, inputs[k % inputs.shape[0]], out)
            if r < 0:
                return -1
            steps += r
        return steps

    n_in = len(system.inputs)
    inputs = np.random.default_rng(0).normal(scale=0.1, size=(64, n_in))
    k = system.kernel
    system.reset()
    if loop(k.sample, k.buf, k.ibuf, inputs, 10) < 0:  # compiles the loop, too
        return None
    system.reset()
    t0 = time.perf_counter()
    steps = loop(k.sample, k.buf, k.ibuf, inputs, n)
    dt = time.perf_counter() - t0
    system.reset()
    if steps < 0:
        return None
    return dt / n * 1e9, steps / n


def register(sub: Any) -> None:
    """Add `bench`, `bench-scale` to the subcommands ``sub``."""
    c: argparse.ArgumentParser = sub.add_parser(
        "bench",
        help="per-step cost of the interpreter and the fast engine",
        description="per-step cost of the interpreter and the fast engine, for each FILE in turn",
    )
    c.add_argument("files", metavar="FILE", nargs="+")
    c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
    c.add_argument(
        "--engine",
        choices=[e for e in engines.names() if e != "interp"],
        default="auto",
        help="the engine measured against the interpreter (default: auto's choice)",
    )
    c.add_argument(
        "--instances", type=_instances, metavar="N",
        help="also measure an ensemble of N instances (per instance-step, on all threads and "
        "on one, against one instance)",
    )  # fmt: skip
    add_number(c)
    c.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    c.add_argument(
        "--json", action="store_true", help="print JSON (a list when several files are given)"
    )
    c.set_defaults(handler=cmd_bench)

    c = sub.add_parser(
        "bench-scale",
        help="compile and run generated models of growing size",
        description="cold and warm `run --steps 10`, peak memory, front-end time and ns per "
        "step of each engine on generated tree models (penps.generate)",
    )
    c.add_argument(
        "--sizes",
        default=None,
        metavar="N,N,...",
        help="program counts (default: "
        + ",".join(str(n) for n in DEFAULT_SIZES)
        + ", none when --model is given)",
    )
    c.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="FILE",
        help="also measure this model file (repeatable), e.g. models/examples/grid_diffusion.penps",
    )
    c.add_argument(
        "--engine",
        choices=("auto", "jit", "array"),
        default="auto",
        help="the engine of the runs (default: auto's choice per size)",
    )
    c.add_argument("--json", action="store_true")
    c.set_defaults(handler=cmd_bench_scale)
