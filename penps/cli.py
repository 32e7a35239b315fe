"""The ``penps`` command line.

    penps check FILE...                       diagnostics only (exit 0 clean/warnings, 1 errors)
    penps compile FILE [--emit ast|ir|python|expanded] [--set NAME=VALUE ...] [-o OUT]
              (no --emit: build the jit cache)
    penps compile FILE --emit c -o DIR [--force]         (DIR/NAME.h, NAME.c, NAME_main.c)
    penps run FILE --steps N [--engine auto|jit|array|interp] [-v] [--seed S]
              [--set NAME=VALUE ...] [--csv OUT [--force]] [--ieee]
    penps bench FILE [--engine auto|jit|array] [--json]
    penps bench-scale [--sizes N,N,...] [--json]   generated models of growing size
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
from collections.abc import Sequence
from importlib import metadata
from typing import IO, Any, NoReturn

from . import __version__
from .benchscale import DEFAULT_SIZES, ns_per_step
from .diagnostics import CompileError, Span, render
from .jit import CompileFailed
from .pipeline import FORMATS, UsageError
from .runtime import AUTO_JIT_MAX_PROGRAMS, ENGINES

PROG = "penps"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(2)


class _Fail(Exception):
    """A usage or file error: print one line, exit 2."""


# ---------------------------------------------------------------- helpers


def _read(path: str) -> str:
    try:
        with open(path, encoding="utf-8") as f:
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


def _write_out(out: str | None, text: str, force: bool) -> None:
    if out is None or out == "-":
        sys.stdout.write(text)
        return
    _refuse_overwrite(out, force)
    try:
        with open(out, "w", encoding="utf-8") as f:
            f.write(text)
    except OSError as e:
        raise _Fail(f"{out}: {e.strerror or e}") from None


def _refuse_overwrite(out: str, force: bool) -> None:
    """A user's existing regular file is only replaced with --force; devices and pipes
    (``/dev/null``, ``/dev/stdout``, a FIFO) are written as asked."""
    if os.path.isfile(out) and not force:
        raise _Fail(f"{out}: exists; not overwriting it (use --force)")


def _parse_sets(items: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise _Fail(f"--set {item!r}: expected NAME=VALUE")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise _Fail(f"--set {item!r}: {value!r} is not a number") from None
    return out


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative")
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


def _table(names: Sequence[str], rows: Any, out: IO[str]) -> None:
    cols = ["step", *names]
    cells = [[str(k)] + [_fmt(v) for v in row] for k, row in enumerate(rows.tolist())]
    widths = [
        max(len(c), *(len(r[i]) for r in cells)) if cells else len(c) for i, c in enumerate(cols)
    ]
    out.write("  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True)) + "\n")
    for r in cells:
        out.write("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) + "\n")


def _csv(names: Sequence[str], rows: Any, out: IO[str]) -> None:
    out.write(",".join(["step", *names]) + "\n")
    for k, row in enumerate(rows.tolist()):
        out.write(",".join([str(k)] + [repr(v) for v in row]) + "\n")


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
    model = _load(args.file, args.format, _parse_sets(args.set or []))
    if args.emit is None:
        from . import codegen, jit

        t0 = time.perf_counter()
        text = codegen.generate(model.ir, ieee=args.ieee)
        jit.load_module(text)
        dt = time.perf_counter() - t0
        print(f"compiled {model.ir.name} -> {jit.module_path(text)} ({dt:.2f} s)")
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


def cmd_run(args: argparse.Namespace) -> int:
    from .interp import PenpsRuntimeError

    if args.csv not in (None, "-"):
        _refuse_overwrite(args.csv, args.force)  # before the run, not after it
    model = _load(args.file, args.format, _parse_sets(args.set or []))
    system = _compile(model, args.engine, args.verbose, seed=args.seed, ieee=args.ieee)
    rows = [system.state.copy()]
    failure: PenpsRuntimeError | None = None
    try:
        for _ in range(args.steps):
            system.step(1)
            rows.append(system.state.copy())
    except PenpsRuntimeError as e:
        failure = e
    import numpy as np

    trace = np.array(rows)
    if args.csv is None:
        _table(system.names, trace, sys.stdout)
    elif args.csv == "-":
        _csv(system.names, trace, sys.stdout)
    else:
        try:
            with open(args.csv, "w", encoding="utf-8") as f:
                _csv(system.names, trace, f)
        except OSError as e:
            raise _Fail(f"{args.csv}: {e.strerror or e}") from None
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
    from .interp import PenpsRuntimeError

    model = _load(args.file, args.format)
    n_progs = len(model.ir.programs)
    if not n_progs:
        raise _Fail(f"{args.file}: the model has no programs, so there is no step to measure")
    fast = _compile(model, args.engine, verbose=not args.json, quiet=args.json)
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
    result = {
        "model": args.file,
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
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"model        {args.file} ({model.ir.name}, {len(model.ir.slots)} slots, "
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
    return 0


def cmd_bench_scale(args: argparse.Namespace) -> int:
    from . import benchscale

    try:
        sizes = [int(x) for x in args.sizes.split(",") if x.strip()]
    except ValueError:
        raise _Fail(f"--sizes {args.sizes!r}: expected numbers separated by commas") from None
    if not sizes or min(sizes) < 1:
        raise _Fail(f"--sizes {args.sizes!r}: every size must be >= 1")
    if not args.json:
        print(benchscale.HEADER, flush=True)

    def show(r: dict[str, Any]) -> None:
        if not args.json:
            print(benchscale.row(r), flush=True)

    results = benchscale.run(sizes, report=show)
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

    c = file_command("compile", "emit the AST, IR, generated Python or C, or build the jit cache")
    c.add_argument(
        "--emit",
        choices=("ast", "ir", "python", "c", "expanded"),
        help="ast: as written; expanded: the model with its families written out (penps)",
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

    c = file_command("run", "run N steps and print the trace")
    c.add_argument("--steps", type=_nonneg_int, required=True, metavar="N")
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
    c.add_argument("--seed", type=int, default=0, metavar="S")
    c.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    c.add_argument("--csv", metavar="OUT", help="write the trace as CSV ('-' for stdout)")
    c.add_argument("--force", action="store_true", help="overwrite the CSV file if it exists")
    c.add_argument("--ieee", action="store_true", help="let inf/nan propagate")
    c.set_defaults(handler=cmd_run)

    c = file_command("bench", "per-step cost of the interpreter and the fast engine")
    c.add_argument(
        "--engine",
        choices=[e for e in ENGINES if e != "interp"],
        default="auto",
        help="the engine measured against the interpreter (default: auto's choice)",
    )
    c.add_argument("--json", action="store_true")
    c.set_defaults(handler=cmd_bench)

    c = sub.add_parser(
        "bench-scale",
        help="compile and run generated models of growing size",
        description="cold and warm `run --steps 10`, peak memory, front-end time and ns per "
        "step of each engine on generated tree models (penps.generate)",
    )
    c.add_argument(
        "--sizes",
        default=",".join(str(n) for n in DEFAULT_SIZES),
        metavar="N,N,...",
        help="program counts (default: %(default)s)",
    )
    c.add_argument("--json", action="store_true")
    c.set_defaults(handler=cmd_bench_scale)

    c = file_command("graph", "the membrane tree as Graphviz DOT")
    c.add_argument(
        "--unfold", action="store_true", help="draw every instance of a family (default: once)"
    )
    c.add_argument("-o", "--output", metavar="OUT")
    c.add_argument("--force", action="store_true")
    c.set_defaults(handler=cmd_graph)

    c = file_command("convert", "convert between .penps and .pep")
    c.add_argument("--to", choices=FORMATS)
    c.add_argument(
        "--expand",
        action="store_true",
        help="write indexed families expanded (x[3] as x_3 in .pep)",
    )
    c.add_argument("-o", "--output", metavar="OUT")
    c.add_argument("--force", action="store_true")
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
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
