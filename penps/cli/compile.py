"""``penps compile FILE [--emit ...]``: the AST, the IR, the generated module, the C files,
or the jit cache filled."""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any

from ..codegen.registry import TARGETS
from ..codegen.target import EmitOptions, Target
from .common import _check_out, _Fail, _load, _parse_sets, _write_out, add_number, file_command

#: the targets that do not depend on the number format (the others need --number float)
NUMBERLESS_TARGETS = ("ast", "ir", "expanded")

COMMANDS = ("compile",)


def _count(items: tuple[str, ...]) -> str:
    words = ("no", "one", "two", "three", "four", "five", "six")
    return words[len(items)] if len(items) < len(words) else str(len(items))


def _check_folder(out: str | None, target: Target) -> None:
    """``--emit T -o DIR`` for a target that writes a folder, before any work: DIR a folder
    or missing, its parent a folder."""
    if not out or out == "-":
        raise _Fail(
            f"--emit {target.name} writes {_count(target.files)} files: give the folder with -o DIR"
        )
    if os.path.exists(out) and not os.path.isdir(out):
        raise _Fail(f"{out}: not a folder (--emit {target.name} writes {', '.join(target.files)})")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(out) and not os.path.isdir(parent):
        raise _Fail(f"-o {out}: folder {parent} does not exist")


def cmd_compile(args: argparse.Namespace) -> int:
    target = None if args.emit is None else TARGETS.get(args.emit)
    if args.schedule != "parallel" and (target is None or target.name != "verilog"):
        raise _Fail(f"--schedule {args.schedule} is an option of --emit verilog")
    if target is not None and target.write is not None:
        _check_folder(args.output, target)
    elif target is not None:
        _check_out(args.output, args.force)
    elif args.output is not None:
        raise _Fail("-o/--output needs --emit (without it, compile only fills the jit cache)")
    model = _load(args.file, args.format, _parse_sets(args.set or []))
    if args.number != "float":
        return _compile_fixed(model, args, target)
    if target is not None and target.name == "verilog":
        raise _Fail("--emit verilog generates fixed point: give --number fixed:W.F")
    if target is None:
        from ..codegen import python as codegen
        from ..engines import jit

        t0 = time.perf_counter()
        text = codegen.generate(model.ir, ieee=args.ieee)
        mod = jit.load_module(text)
        dt = time.perf_counter() - t0
        print(f"compiled {model.ir.name} -> {mod.__file__} ({dt:.2f} s)")  # where it was written
        return 0
    options = EmitOptions(args.file, ieee=args.ieee, specialised=not args.no_specialise)
    if target.write is not None:
        files = target.emit(model, options)
        try:
            paths = target.write(files, args.output, args.force)
        except OSError as e:  # the messages of write's own refusals name the file
            raise _Fail(f"{args.output}: {e.strerror}" if e.strerror else str(e)) from None
        print("wrote " + ", ".join(paths), file=sys.stderr)
        return 0
    text = target.emit(model, options)
    _write_out(args.output, text, args.force)
    return 0


def _compile_fixed(model: Any, args: argparse.Namespace, target: Target | None) -> int:
    """``compile --number fixed:W.F``: the model must run in the format (one line if not);
    the jit cache is filled with, or ``--emit python`` prints, the fixed-point module
    (:mod:`penps.codegen.fixed_python`); a target independent of numbers is emitted as usual."""
    from ..codegen import fixed_python
    from ..engines.interp import Interpreter
    from ..fixed import parse_number

    number = parse_number(args.number)
    assert number is not None
    if args.ieee:
        raise _Fail(f"--ieee and --number {args.number}: IEEE semantics are for doubles only")
    Interpreter(model.ir, number=number)  # a refused function or constant
    if target is not None and target.name in NUMBERLESS_TARGETS:
        _write_out(args.output, target.emit(model, EmitOptions(args.file)), args.force)
        return 0
    if target is not None and target.name == "c":
        return _emit_fixed_c(model, args, number, target)
    if target is not None and target.name == "verilog":
        return _compile_verilog(model, args, target)
    if target is not None and target.name != "python":
        raise _Fail(f"--number {args.number}: --emit {target.name} is generated for doubles only")
    why = fixed_python.refusal(model.ir, number)
    if why:
        raise _Fail(f"--number {args.number}: the jit does not compile it: {why}")
    text = fixed_python.generate(model.ir, number)
    if target is not None:
        _write_out(args.output, text, args.force)
        return 0
    from ..engines import jit

    t0 = time.perf_counter()
    mod = jit.load_module(text)
    dt = time.perf_counter() - t0
    print(f"compiled {model.ir.name} ({args.number}) -> {mod.__file__} ({dt:.2f} s)")
    return 0


def _emit_fixed_c(model: Any, args: argparse.Namespace, number: Any, target: Target) -> int:
    """``--emit c --number fixed:W.F -o DIR``: the integer-only C files
    (:mod:`penps.codegen.c_fixed`; the host sample is the general one)."""
    from ..codegen import c_fixed

    assert target.write is not None
    try:
        files = c_fixed.generate(model.ir, number, params=model.params)
    except c_fixed.Refused as e:
        raise _Fail(f"--number {args.number}: --emit c does not compile it: {e}") from None
    _write_files(target, files, args)
    return 0


def _write_files(target: Target, files: Any, args: argparse.Namespace) -> None:
    """Write a target's files into the folder ``-o DIR`` (atomically, ``--force`` to replace
    it) and name them on stderr."""
    assert target.write is not None
    try:
        paths = target.write(files, args.output, args.force)
    except OSError as e:  # the messages of write's own refusals name the file
        raise _Fail(f"{args.output}: {e.strerror}" if e.strerror else str(e)) from None
    print("wrote " + ", ".join(paths), file=sys.stderr)


def _compile_verilog(model: Any, args: argparse.Namespace, target: Target) -> int:
    """``--emit verilog --number fixed:W.F -o DIR``: the module, its testbench and a README
    (:mod:`penps.codegen.verilog`); the cycles per step and per sample on stderr."""
    from ..codegen.verilog import Unsupported

    assert target.write is not None
    try:
        if args.schedule == "serial":
            from ..codegen import verilog_serial
            from ..fixed import parse_number

            number = parse_number(args.number)
            assert number is not None
            files = verilog_serial.generate_files(model.ir, number, params=model.params)
        else:
            files = target.emit(model, EmitOptions(args.file, number=args.number))
    except Unsupported as e:
        raise _Fail(str(e)) from None
    _write_files(target, files, args)
    print(files.schedule.text(files.name), file=sys.stderr)
    return 0


def register(sub: Any) -> None:
    """Add `compile` to the subcommands ``sub``."""
    c = file_command(
        sub,
        "compile",
        "with --emit, print (or write to -o OUT) the AST, the IR, the generated Python "
        "module or the C back end's files; without it, compile the model with numba and fill "
        "the jit cache ($PENPS_CACHE, default ~/.cache/penps), printing where the module was "
        "written",
    )
    c.add_argument(
        "--emit",
        choices=TARGETS.names(),
        help="what to emit (default: none, compile into the jit cache); expanded: the model "
        "with its families written out (penps)",
    )
    c.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    c.add_argument(
        "-o", "--output", metavar="OUT", help="write here instead of stdout (--emit c: a folder)"
    )
    c.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    c.add_argument("--ieee", action="store_true", help="compile for IEEE semantics")
    add_number(c)
    c.add_argument(
        "--no-specialise",
        action="store_true",
        help="--emit c: no specialised host sample (smaller code, slower samples)",
    )
    c.add_argument(
        "--schedule",
        choices=("parallel", "serial"),
        default="parallel",
        help="--emit verilog: every operation of a step side by side (parallel, the default) "
        "or one shared datapath run by a micro-program (serial: much smaller, more cycles)",
    )
    c.set_defaults(handler=cmd_compile)
