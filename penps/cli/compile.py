"""``penps compile FILE [--emit ...]``: the AST, the IR, the generated module, the C files,
or the jit cache filled."""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from typing import Any

from ..diagnostics import Span
from .common import _check_out, _Fail, _load, _parse_sets, _write_out, file_command

COMMANDS = ("compile",)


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


def _check_c_folder(out: str | None) -> None:
    """``--emit c -o DIR``, before any work: DIR a folder or missing, its parent a folder."""
    if not out or out == "-":
        raise _Fail("--emit c writes three files: give the folder with -o DIR")
    if os.path.exists(out) and not os.path.isdir(out):
        raise _Fail(f"{out}: not a folder (--emit c writes NAME.h, NAME.c, NAME_main.c)")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(out) and not os.path.isdir(parent):
        raise _Fail(f"-o {out}: folder {parent} does not exist")


def cmd_compile(args: argparse.Namespace) -> int:
    if args.emit == "c":
        _check_c_folder(args.output)
    elif args.emit is not None:
        _check_out(args.output, args.force)
    elif args.output is not None:
        raise _Fail("-o/--output needs --emit (without it, compile only fills the jit cache)")
    model = _load(args.file, args.format, _parse_sets(args.set or []))
    if args.emit is None:
        from ..codegen import python as codegen
        from ..engines import jit

        t0 = time.perf_counter()
        text = codegen.generate(model.ir, ieee=args.ieee)
        mod = jit.load_module(text)
        dt = time.perf_counter() - t0
        print(f"compiled {model.ir.name} -> {mod.__file__} ({dt:.2f} s)")  # where it was written
        return 0
    if args.emit == "c":
        from ..codegen import c as cbackend

        files = cbackend.generate(
            model.ir, ieee=args.ieee, specialised=not args.no_specialise, params=model.params
        )  # the --set values of plain parameters become the defaults
        try:
            paths = cbackend.write(files, args.output, args.force)
        except OSError as e:  # the messages of write's own refusals name the file
            raise _Fail(f"{args.output}: {e.strerror}" if e.strerror else str(e)) from None
        print("wrote " + ", ".join(paths), file=sys.stderr)
        return 0
    if args.emit == "ast":
        text = dump_ast(model.written) + "\n"
    elif args.emit == "expanded":
        from ..frontend.printer import to_penps

        if any("." in sl.name for sl in model.ir.slots):
            raise _Fail(
                f"{args.file}: the model uses other systems, whose names (ctl[0].x) the penps "
                "language cannot write; --emit ir shows the expansion"
            )
        text = to_penps(model.ast)
    elif args.emit == "ir":
        from ..frontend.lower import format_ir

        text = format_ir(model.ir)
    else:
        from ..codegen.python import generate

        text = generate(model.ir, ieee=args.ieee)
    _write_out(args.output, text, args.force)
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
