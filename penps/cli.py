"""The ``penps`` command line.

    penps check FILE...                       diagnostics only (exit 0 clean/warnings, 1 errors)
    penps compile FILE [--emit ast|ir|python|expanded] [--set NAME=VALUE ...] [-o OUT]
              (no --emit: build the jit cache)
    penps compile FILE --emit c -o DIR [--force]         (DIR/NAME.h, NAME.c, NAME_main.c)
    penps run FILE --steps N [--engine auto|jit|array|interp] [-v] [--seed S]
              [--set NAME=VALUE ...] [--csv OUT [--force]] [--ieee]
              [--instances N [--vary NAME=START:STOP ...]]
    penps bench FILE... [--engine auto|jit|array] [--instances N] [--json]
    penps bench-scale [--sizes N,N,...] [--model FILE] [--engine E] [--json]   generated models
    penps graph FILE [--unfold]
    penps convert FILE [-o OUT] [--to penps|pep] [--expand]
    penps sim ...                             the robot simulator, a plug-in (below)

Every file command takes ``--format penps|pep`` (default: from the extension). A bad
argument or an unreadable file gives one line on stderr and exit 2; a model with errors
gives the rendered diagnostics and exit 1; a model's runtime error, its message and exit 1.
Never a traceback for a user error.

Other packages add commands through the entry-point group ``penps.commands`` (see
:func:`plugins`): the simulator (``penps_sim``) registers ``sim`` there, so this package
never imports it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from importlib import metadata
from typing import IO, Any, NoReturn, TypeVar

from . import __version__
from .benchscale import DEFAULT_SIZES, ns_per_step
from .diagnostics import CompileError, Span, render
from .jit import CompileFailed
from .pipeline import FORMATS, UsageError
from .runtime import AUTO_JIT_MAX_PROGRAMS, ENGINES

PROG = "penps"

T = TypeVar("T")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(2)


class _Fail(Exception):
    """A usage or file error: print one line, exit 2."""


class _Interrupted(KeyboardInterrupt):
    """Ctrl-C, with what it left undone (printed after ``interrupted``)."""


# ---------------------------------------------------------------- helpers


def _read(path: str) -> str:
    try:
        with open(path, encoding="utf-8-sig") as f:  # -sig: a leading BOM is skipped
            return f.read()
    except UnicodeDecodeError:
        raise _Fail(f"{path}: not a UTF-8 text file") from None
    except OSError as e:
        raise _Fail(f"{path}: {e.strerror or e}") from None


def _load(path: str, fmt: str | None, params: dict[str, float] | None = None) -> Any:
    from .pipeline import format_of, load_text

    kind = format_of(path, fmt)
    text = _read(path)
    model = load_text(text, path, params, kind)
    for d in model.warnings:  # on stderr, so that emitted code or CSV on stdout stays clean
        print(render(d, text), file=sys.stderr)
    return model


def _check_out(out: str | None, force: bool, option: str = "-o") -> None:
    """Check an output path before any work (stdout, ``None`` or ``-``, needs none)."""
    if out is None or out == "-":
        return
    from .outputs import check_output

    check_output(out, force, option)


def _write_out(out: str | None, text: str, force: bool, option: str = "-o") -> None:
    if out is None or out == "-":
        sys.stdout.write(text)
        return
    from .outputs import write_atomically

    _check_out(out, force, option)
    try:
        write_atomically(out, text)
    except OSError as e:
        raise _Fail(f"{out}: {e.strerror or e}") from None


def _parse_sets(items: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise _Fail(f"--set {item!r}: expected NAME=VALUE")
        if name in out:
            raise _Fail(f"--set {name} given twice ({_fmt(out[name])} and {value.strip()})")
        try:
            out[name] = float(value)
        except ValueError:
            raise _Fail(f"--set {item!r}: {value!r} is not a number") from None
    return out


def _seed(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v <= 2**64 - 1:
        raise argparse.ArgumentTypeError(f"{text} is outside 0..2^64-1 (18446744073709551615)")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative")
    return v


def _instances(text: str) -> int:
    v = _nonneg_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text}: an ensemble has at least 1 instance")
    return v


def dump_ast(node: Any, indent: int = 0) -> str:
    """A readable, indented dump of an AST (``--emit ast``); spans shown as @line:col."""
    pad = "  " * indent
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        name = type(node).__name__
        if isinstance(node, Span):
            return f"@{node.line}:{node.col}"
        simple = []
        nested = []
        for f in dataclasses.fields(node):
            v = getattr(node, f.name)
            if f.name.endswith("span") or f.name == "comments":
                if f.name == "span":
                    simple.append(f"@{v.line}:{v.col}")
                continue
            if dataclasses.is_dataclass(v) or (
                isinstance(v, tuple) and v and not isinstance(v[0], str | int | float)
            ):
                nested.append((f.name, v))
            elif v is not None and v != () and v != "":
                simple.append(f"{f.name}={v!r}")
        head = f"{pad}{name}({', '.join(simple)})"
        lines = [head]
        for fname, v in nested:
            if isinstance(v, tuple):
                lines.append(f"{pad}  {fname}:")
                lines.extend(dump_ast(item, indent + 2) for item in v)
            else:
                lines.append(f"{pad}  {fname}:")
                lines.append(dump_ast(v, indent + 2))
        return "\n".join(lines)
    return f"{pad}{node!r}"


def _fmt(v: float) -> str:
    return f"{v:.10g}"


#: Rows the table collects before printing, to choose its column widths from them.
TABLE_BLOCK = 2048


class TableTrace:
    """The trace as an aligned table, streamed: the widths come from the first
    :data:`TABLE_BLOCK` rows (all of them for a short run); a wider value later widens its
    column from that row on."""

    def __init__(self, names: Sequence[str], out: IO[str], instances: bool = False):
        self.cols = ["instance"] * instances + ["step", *names]
        self.out = out
        self.pending: list[list[str]] = []
        self.widths: list[int] | None = None

    def row(self, k: int, values: Sequence[float], instance: int | None = None) -> None:
        cells = ([] if instance is None else [str(instance)]) + [str(k)]
        cells += [_fmt(v) for v in values]
        if self.widths is None:
            self.pending.append(cells)
            if len(self.pending) >= TABLE_BLOCK:
                self._flush_pending()
            return
        self._write(cells)

    def _write(self, cells: list[str]) -> None:
        assert self.widths is not None
        for i, c in enumerate(cells):
            if len(c) > self.widths[i]:
                self.widths[i] = len(c)
        self.out.write("  ".join(c.rjust(w) for c, w in zip(cells, self.widths, strict=True)))
        self.out.write("\n")

    def _flush_pending(self) -> None:
        self.widths = [len(c) for c in self.cols]
        for r in self.pending:
            for i, c in enumerate(r):
                self.widths[i] = max(self.widths[i], len(c))
        self._write(self.cols)
        for r in self.pending:
            self._write(r)
        self.pending = []

    def close(self) -> None:
        if self.widths is None:
            self._flush_pending()


class CsvTrace:
    """The trace as CSV (exact values, ``repr``), streamed row by row; an ensemble's rows
    (``instances``) start with the instance."""

    def __init__(self, names: Sequence[str], out: IO[str], instances: bool = False):
        self.out = out
        out.write(",".join(["instance"] * instances + ["step", *names]) + "\n")

    def row(self, k: int, values: Sequence[float], instance: int | None = None) -> None:
        lead = "" if instance is None else f"{instance},"
        self.out.write(f"{lead}{k},{','.join(map(repr, values))}\n")

    def close(self) -> None:
        pass


#: The engines count steps in 64 bits (``ibuf``), and ``step`` takes an int64.
MAX_STEPS = 2**63 - 1


def _min_csv_bytes(steps: int, n_slots: int) -> int:
    """A lower bound on the size of a CSV trace of ``steps`` steps: every value takes at
    least 3 characters (``0.0``) and a separator, every step number its digits."""
    total = (steps + 1) * (4 * n_slots + 1)
    digits, lo = 1, 0
    while lo <= steps:
        hi = min(steps, 10**digits - 1)
        total += (hi - lo + 1) * digits
        lo, digits = hi + 1, digits + 1
    return total


# ---------------------------------------------------------------- commands


def cmd_check(args: argparse.Namespace) -> int:
    from .pipeline import format_of, front

    status = 0
    for path in args.files:
        try:
            kind = format_of(path, args.format)
            text = _read(path)
        except (_Fail, UsageError) as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            status = 2
            continue
        f = front(text, path, kind)
        diags = f.diagnostics
        for d in diags:
            print(render(d, text if d.span.file == path else f.sources.get(d.span.file)))
        n_err = sum(d.is_error for d in diags)
        n_warn = len(diags) - n_err
        # one summary line per file, clean or not, so a silent success is never ambiguous
        print(f"{path}: {n_err} error{'s' * (n_err != 1)}, {n_warn} warning{'s' * (n_warn != 1)}")
        if n_err and status == 0:
            status = 1
    return status


def cmd_compile(args: argparse.Namespace) -> int:
    if args.emit not in (None, "c"):  # --emit c checks its folder itself
        _check_out(args.output, args.force)
    elif args.emit is None and args.output is not None:
        raise _Fail("-o/--output needs --emit (without it, compile only fills the jit cache)")
    model = _load(args.file, args.format, _parse_sets(args.set or []))
    if args.emit is None:
        from . import codegen, jit

        t0 = time.perf_counter()
        text = codegen.generate(model.ir, ieee=args.ieee)
        mod = jit.load_module(text)
        dt = time.perf_counter() - t0
        print(f"compiled {model.ir.name} -> {mod.__file__} ({dt:.2f} s)")  # where it was written
        return 0
    if args.emit == "c":
        from . import cbackend

        if not args.output or args.output == "-":
            raise _Fail("--emit c writes three files: give the folder with -o DIR")
        if os.path.exists(args.output) and not os.path.isdir(args.output):
            raise _Fail(
                f"{args.output}: not a folder (--emit c writes NAME.h, NAME.c, NAME_main.c)"
            )
        files = cbackend.generate(model.ir, ieee=args.ieee, specialised=not args.no_specialise)
        try:
            paths = cbackend.write(files, args.output, args.force)
        except FileExistsError as e:
            raise _Fail(str(e)) from None
        except OSError as e:
            raise _Fail(f"{args.output}: {e.strerror or e}") from None
        print("wrote " + ", ".join(paths), file=sys.stderr)
        return 0
    if args.emit == "ast":
        text = dump_ast(model.written) + "\n"
    elif args.emit == "expanded":
        from .printer import to_penps

        if any("." in sl.name for sl in model.ir.slots):
            raise _Fail(
                f"{args.file}: the model uses other systems, whose names (ctl[0].x) the penps "
                "language cannot write; --emit ir shows the expansion"
            )
        text = to_penps(model.ast)
    elif args.emit == "ir":
        from .lower import format_ir

        text = format_ir(model.ir)
    else:
        from .codegen import generate

        text = generate(model.ir, ieee=args.ieee)
    _write_out(args.output, text, args.force)
    return 0


def _check_steps(steps: int, n_slots: int, csv_path: str | None, instances: int = 1) -> None:
    """Refuse a step count that cannot finish, saying why."""
    if steps > MAX_STEPS:
        raise _Fail(
            f"--steps {steps}: more than the engines' 64-bit step counter holds "
            f"(at most {MAX_STEPS})"
        )
    if csv_path in (None, "-") or not os.path.isdir(os.path.dirname(csv_path) or "."):
        return
    import shutil

    from .outputs import human_bytes

    need = instances * _min_csv_bytes(steps, n_slots)
    if instances > 1:  # the instance column: a digit at least, and a comma
        need += instances * (steps + 1) * 2
    free = shutil.disk_usage(os.path.dirname(csv_path) or ".").free
    if need > free:
        raise _Fail(
            f"--steps {steps}: the CSV trace needs at least {human_bytes(need)} and its folder "
            f"has {human_bytes(free)} free"
        )


def stream_trace(system: Any, steps: int, writer: Any, progress: Any = None) -> Exception | None:
    """Step ``system`` ``steps`` times, handing every state to ``writer``; memory stays
    bounded. Returns the runtime error that stopped the run, if any."""
    from .interp import PenpsRuntimeError

    writer.row(0, system.state.tolist())
    try:
        for k in range(1, steps + 1):
            system.step(1)
            writer.row(k, system.state.tolist())
            if progress is not None:
                progress.update(k)
    except PenpsRuntimeError as e:
        return e
    finally:
        if progress is not None:
            progress.close()
    return None


#: An ensemble's trace is computed this many values (instances x steps x slots) at a time.
ENSEMBLE_CHUNK_VALUES = 1 << 21

#: At most this many instances' runtime errors are printed in full.
ERRORS_SHOWN = 5


def stream_ensemble(ensemble: Any, steps: int, writer: Any, progress: Any = None) -> list[Any]:
    """Step every instance of ``ensemble`` ``steps`` times, handing each state to ``writer``
    (rows by step, then instance; a failed instance's rows stop at its failing step), in
    chunks of :data:`ENSEMBLE_CHUNK_VALUES` values. Returns the instances' runtime errors."""
    import numpy as np

    n, n_slots = ensemble.n, ensemble.n_slots
    for i, values in enumerate(ensemble.state.tolist()):
        writer.row(0, values, i)
    errors = []
    chunk = max(1, min(steps, ENSEMBLE_CHUNK_VALUES // max(1, n * n_slots)))
    done = 0
    try:
        while done < steps:
            k = min(chunk, steps - done)
            trace = np.empty((n, k + 1, n_slots))
            before = ensemble.steps
            failed = ensemble.run_into(trace)
            ran = ensemble.steps - before  # a failed instance: the steps before its failure
            for r in range(1, k + 1):
                for i in np.flatnonzero(ran >= r).tolist():
                    writer.row(done + r, trace[i, r].tolist(), i)
            errors += [ensemble.instance_error(i) for i in failed.tolist()]
            done += k
            if progress is not None:
                progress.update(done)
    finally:
        if progress is not None:
            progress.close()
    return errors


def _parse_vary(items: Sequence[str], n: int, sets: dict[str, float], model: Any) -> dict[str, Any]:
    """``--vary NAME=START:STOP``: per parameter the N evenly spaced values (the ends
    included; START alone for one instance)."""
    import numpy as np

    out: dict[str, Any] = {}
    for item in items:
        name, sep, rest = item.partition("=")
        name = name.strip()
        start, colon, stop = rest.partition(":")
        try:
            lo, hi = float(start), float(stop)
        except ValueError:
            lo = hi = math.nan
        if not sep or not name or not colon or not (math.isfinite(lo) and math.isfinite(hi)):
            raise _Fail(f"--vary {item!r}: expected NAME=START:STOP with two finite numbers")
        if name in out:
            raise _Fail(f"--vary {name} given twice")
        if name in sets:
            raise _Fail(f"--vary {name} and --set {name}: a parameter is varied or set, not both")
        if name in model.fixed:
            raise _Fail(
                f"--vary {name}: `{name}` sizes the model's families, fixed when the model is "
                "expanded; it cannot differ between instances (use --set)"
            )
        out[name] = np.linspace(lo, hi, n)
    return out


def _write_trace(
    csv_path: str | None, make: Callable[[IO[str]], Any], run: Callable[[Any], T]
) -> T:
    """``run(writer)`` with a writer (``make(stream)``) on stdout, or on the CSV file written
    atomically (Ctrl-C or an error leaves no file); returns what ``run`` returns."""
    from .outputs import atomic_file

    if csv_path in (None, "-"):
        writer = make(sys.stdout)
        result = run(writer)
        writer.close()
        return result
    try:
        with atomic_file(csv_path) as f:
            writer = make(f)
            result = run(writer)
            writer.close()
    except KeyboardInterrupt:
        raise _Interrupted(f"{csv_path} not written") from None
    except OSError as e:
        raise _Fail(f"{csv_path}: {e.strerror or e}") from None
    return result


def _run_progress(args: argparse.Namespace) -> Any:
    """The progress line of ``penps run`` (from now: the compile is done), or None on a
    terminal, where the rows themselves show progress."""
    from .progress import Progress, isatty

    if args.csv not in (None, "-") or not isatty(sys.stdout):
        return Progress(args.steps, "steps")
    return None


def _run_ensemble(args: argparse.Namespace, model: Any, make: Any) -> int:
    from .ensemble import check_instances
    from .kernel import IBUF_LEN, Layout

    n = args.instances
    check_instances(n, 8 * (Layout.of(model.ir).buf_len + IBUF_LEN), model.ir.name)
    varied = _parse_vary(args.vary or [], n, _parse_sets(args.set or []), model)
    ens = _compile(model, args.engine, False, seed=args.seed, ieee=args.ieee, instances=n,
                   params=varied)  # fmt: skip
    if args.verbose:
        print(f"engine: {ens.engine} ({ens.engine_reason}); {n} instances on {ens.threads} "
              f"thread{'s' * (ens.threads != 1)}", file=sys.stderr)  # fmt: skip
    progress = _run_progress(args)
    errors = _write_trace(
        args.csv, make(ens.names, instances=True),
        lambda writer: stream_ensemble(ens, args.steps, writer, progress),
    )  # fmt: skip
    if not errors:
        return 0
    for error in errors[:ERRORS_SHOWN]:
        print(str(error), file=sys.stderr)
    shown = f" (the first {ERRORS_SHOWN} shown)" if len(errors) > ERRORS_SHOWN else ""
    print(f"{PROG}: {len(errors)} of {n} instances failed{shown}", file=sys.stderr)
    return 1


def cmd_run(args: argparse.Namespace) -> int:
    if args.vary and args.instances is None:
        raise _Fail("--vary needs --instances N (it spreads a parameter over the instances)")
    _check_out(args.csv, args.force, "--csv")  # before the run, not after it
    sets = _parse_sets(args.set or [])
    model = _load(args.file, args.format, sets)
    _check_steps(args.steps, len(model.ir.slots), args.csv, args.instances or 1)
    kind = TableTrace if args.csv is None else CsvTrace

    def make(names: Sequence[str], instances: bool = False) -> Callable[[IO[str]], Any]:
        return lambda out: kind(names, out, instances)

    if args.instances is not None:
        return _run_ensemble(args, model, make)
    system = _compile(model, args.engine, args.verbose, seed=args.seed, ieee=args.ieee)
    progress = _run_progress(args)
    failure = _write_trace(
        args.csv, make(system.names),
        lambda writer: stream_trace(system, args.steps, writer, progress),
    )  # fmt: skip
    if failure is not None:
        print(str(failure), file=sys.stderr)
        return 1
    return 0


def _compile(model: Any, engine: str, verbose: bool, quiet: bool = False, **options: Any) -> Any:
    """``model.compile`` with the progress line of a long cold compile (unless ``quiet``);
    ``verbose``: say on stderr which engine runs it and why."""
    system = model.compile(engine=engine, progress=not quiet, **options)
    if verbose:
        print(f"engine: {system.engine} ({system.engine_reason})", file=sys.stderr)
    return system


def cmd_bench(args: argparse.Namespace) -> int:
    """Measure each file in turn; with several, ``--json`` prints a list and the text
    reports are separated by a blank line. A file that cannot be measured stops the run."""
    results = []
    for i, path in enumerate(args.files):
        if i and not args.json:
            print()
        results.append(_bench_one(path, args.format, args.engine, args.json, args.instances))
    if args.json:
        print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
    return 0


def _bench_one(
    path: str, fmt: str | None, engine: str, quiet: bool, instances: int | None = None
) -> dict[str, Any]:
    from .interp import PenpsRuntimeError

    model = _load(path, fmt)
    n_progs = len(model.ir.programs)
    if not n_progs:
        raise _Fail(f"{path}: the model has no programs, so there is no step to measure")
    fast = _compile(model, engine, verbose=not quiet, quiet=quiet)
    name = fast.engine
    interp_sys = model.compile(engine="interp")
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
    if not quiet:
        print(
            f"model        {path} ({model.ir.name}, {len(model.ir.slots)} slots, "
            f"{len(model.ir.programs)} programs)"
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


def cmd_graph(args: argparse.Namespace) -> int:
    _check_out(args.output, args.force)
    model = _load(args.file, args.format)
    try:
        from .graph import to_dot
    except ImportError:
        raise _Fail("penps graph is not available in this installation") from None
    if args.unfold or model.source_ast is None:
        text = to_dot(model.ast)
    else:
        from .expand import family_counts

        text = to_dot(model.written, family_counts(model.written, model.fixed))
    _write_out(args.output, text, args.force)
    return 0


def cmd_convert(args: argparse.Namespace) -> int:
    from .pipeline import format_of

    kind = format_of(args.file, args.format)
    _check_out(args.output, args.force)
    model = _load(args.file, kind)
    target = args.to or ("pep" if kind == "penps" else "penps")
    try:
        from . import printer
    except ImportError:
        raise _Fail("penps convert is not available in this installation") from None
    system = model.ast if args.expand else model.written
    if model.source_ast is not None and not args.expand and target == "penps":
        raise _Fail(
            f"{args.file}: the model has indexed families; penps convert writes them "
            "expanded only (add --expand), penps compile --emit expanded prints them"
        )
    if target == "pep" and args.expand:
        from .expand import with_plain_names

        system, clashes = with_plain_names(system)
        if clashes:
            raise CompileError(clashes, {args.file: model.source})
    try:
        text = printer.to_pep(system) if target == "pep" else printer.to_penps(system)
    except CompileError as e:
        from .expand import fold_instances

        raise CompileError(fold_instances(e.diagnostics), e.sources) from None
    _write_out(args.output, text, args.force)
    return 0


# ---------------------------------------------------------------- the parser


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Enzymatic Numerical P systems: check, compile, run.")
    p.add_argument("--version", action="version", version=f"penps {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    def file_command(name: str, help: str) -> argparse.ArgumentParser:
        c = sub.add_parser(name, help=help, description=help)
        c.add_argument("file", metavar="FILE")
        c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
        return c

    c: argparse.ArgumentParser = sub.add_parser(
        "check", help="report diagnostics", description="report diagnostics"
    )
    c.add_argument("files", metavar="FILE", nargs="+")
    c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
    c.set_defaults(handler=cmd_check)

    c = file_command(
        "compile",
        "with --emit, print (or write to -o OUT) the AST, the IR, the generated Python "
        "module or the C back end's files; without it, compile the model with numba and fill "
        "the jit cache ($PENPS_CACHE, default ~/.cache/penps), printing where the module was "
        "written",
    )
    c.add_argument(
        "--emit",
        choices=("ast", "ir", "python", "c", "expanded"),
        help="what to emit (default: none, compile into the jit cache); expanded: the model "
        "with its families written out (penps)",
    )
    c.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    c.add_argument(
        "-o", "--output", metavar="OUT", help="write here instead of stdout (--emit c: a folder)"
    )
    c.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    c.add_argument("--ieee", action="store_true", help="compile for IEEE semantics")
    c.add_argument(
        "--no-specialise",
        action="store_true",
        help="--emit c: no specialised host sample (smaller code, slower samples)",
    )
    c.set_defaults(handler=cmd_compile)

    c = file_command(
        "run", "run N steps and print the trace (rows are streamed; memory does not grow with N)"
    )
    c.add_argument(
        "--steps", type=_nonneg_int, required=True, metavar="N",
        help=f"steps to run after the initial state (0..{MAX_STEPS})",
    )  # fmt: skip
    c.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help=f"auto (default): jit up to {AUTO_JIT_MAX_PROGRAMS} programs, array above; "
        "interp: the reference interpreter",
    )
    c.add_argument(
        "-v", "--verbose", action="store_true", help="say which engine runs and why (stderr)"
    )
    c.add_argument(
        "--seed", type=_seed, default=0, metavar="S",
        help="seed of the random membranes' generator, 0..2^64-1 (default: 0)",
    )  # fmt: skip
    c.add_argument(
        "--set", action="append", metavar="NAME=VALUE",
        help="set a parameter (repeat for several; each name at most once)",
    )  # fmt: skip
    c.add_argument(
        "--csv", metavar="OUT",
        help="write the trace as CSV with exact values ('-' for stdout); a long run shows "
        "progress on stderr",
    )  # fmt: skip
    c.add_argument("--force", action="store_true", help="overwrite the CSV file if it exists")
    c.add_argument(
        "--ieee", action="store_true", help="let inf/nan propagate instead of stopping the run"
    )
    c.add_argument(
        "--instances", type=_instances, metavar="N",
        help="run N instances at once, in parallel (NUMBA_NUM_THREADS threads); instance i "
        "gets the seed S+i; the trace's rows start with the instance",
    )  # fmt: skip
    c.add_argument(
        "--vary", action="append", metavar="NAME=START:STOP",
        help="with --instances N: instance i gets the i-th of N evenly spaced values of the "
        "parameter NAME, START and STOP included (repeat for several parameters)",
    )  # fmt: skip
    c.set_defaults(handler=cmd_run)

    c = sub.add_parser(
        "bench",
        help="per-step cost of the interpreter and the fast engine",
        description="per-step cost of the interpreter and the fast engine, for each FILE in turn",
    )
    c.add_argument("files", metavar="FILE", nargs="+")
    c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
    c.add_argument(
        "--engine",
        choices=[e for e in ENGINES if e != "interp"],
        default="auto",
        help="the engine measured against the interpreter (default: auto's choice)",
    )
    c.add_argument(
        "--instances", type=_instances, metavar="N",
        help="also measure an ensemble of N instances (per instance-step, on all threads and "
        "on one, against one instance)",
    )  # fmt: skip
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

    c = file_command("graph", "the membrane tree as Graphviz DOT")
    c.add_argument(
        "--unfold", action="store_true", help="draw every instance of a family (default: once)"
    )
    c.add_argument("-o", "--output", metavar="OUT", help="write here instead of stdout")
    c.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    c.set_defaults(handler=cmd_graph)

    c = file_command("convert", "convert between .penps and .pep")
    c.add_argument(
        "--to", choices=FORMATS,
        help="the output language (default: the other one: .pep -> penps, .penps -> pep)",
    )  # fmt: skip
    c.add_argument(
        "--expand",
        action="store_true",
        help="write indexed families expanded (x[3] as x_3 in .pep)",
    )
    c.add_argument("-o", "--output", metavar="OUT", help="write here instead of stdout")
    c.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    c.set_defaults(handler=cmd_convert)

    for name, ep in plugins().items():
        where = ep.value.split(":")[0]
        sub.add_parser(name, help=f"a plug-in command ({where}; penps {name} --help)",
                       add_help=False)  # fmt: skip
    return p


#: The commands of this package (a plug-in cannot take their names).
BUILTIN_COMMANDS = ("check", "compile", "run", "bench", "bench-scale", "graph", "convert")

#: The entry-point group of plug-in commands: each entry is ``NAME = "module:function"``, a
#: function taking the arguments after ``penps NAME`` and returning the exit code.
PLUGIN_GROUP = "penps.commands"


def plugins() -> dict[str, metadata.EntryPoint]:
    """The installed plug-in commands by name (the simulator registers ``sim``); a name that
    is a built-in command is ignored. Nothing is imported until a command is run."""
    found: dict[str, metadata.EntryPoint] = {}
    for ep in metadata.entry_points(group=PLUGIN_GROUP):
        if ep.name not in BUILTIN_COMMANDS:
            found.setdefault(ep.name, ep)
    return found


def _silence_stdout() -> None:
    """Point stdout at the null device, so that the interpreter's flush at exit cannot fail
    again on the closed pipe (it would print "Exception ignored ... BrokenPipeError")."""
    try:
        null = os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, sys.stdout.fileno())
    except (OSError, ValueError):  # no real file descriptor (e.g. captured by a test)
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list and args_list[0] not in BUILTIN_COMMANDS:
        ep = plugins().get(args_list[0])
        if ep is not None:
            try:
                command = ep.load()
            except ImportError as e:
                print(f"{PROG}: error: `{ep.name}` is not available ({e})", file=sys.stderr)
                return 2
            return int(command(args_list[1:]) or 0)
    parser = build_parser()
    try:
        args = parser.parse_args(args_list)
    except SystemExit as e:
        return int(e.code or 0)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(handler(args))
    except CompileError as e:
        print(str(e), file=sys.stderr)
        n = sum(d.is_error for d in e.diagnostics)
        print(f"{PROG}: {n} error{'s' * (n != 1)}; stopped", file=sys.stderr)
        return 1
    except (_Fail, UsageError) as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except CompileFailed as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into `head`: stop quietly, as `penps sim` does
        _silence_stdout()
        return 0
    except OSError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except ArithmeticError as e:
        from .interp import PenpsRuntimeError

        if not isinstance(e, PenpsRuntimeError):  # a bug, not the model's fault
            raise
        print(str(e), file=sys.stderr)
        return 1
    except KeyboardInterrupt as e:
        detail = f"; {e}" if isinstance(e, _Interrupted) and str(e) else ""
        print(f"{PROG}: interrupted{detail}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
