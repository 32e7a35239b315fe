"""``penps fmt FILE...``: rewrite ``.penps`` files in the canonical layout
(:mod:`penps.frontend.format`).

    penps fmt FILE...            rewrite the files that are not formatted (atomically)
    penps fmt --check FILE...    change nothing; list the files that would change, exit 1
    penps fmt --diff FILE...     change nothing; print a unified diff of each change
    penps fmt -                  format standard input to standard output

A file that does not parse is refused with its diagnostics and left as it is (exit 1);
an unreadable file or one of another format is one line on stderr (exit 2).
"""

from __future__ import annotations

import argparse
import difflib
import sys
from typing import Any

from ..diagnostics import CompileError, render
from ..pipeline import UsageError, format_of
from .common import PROG, _Fail, _read

COMMANDS = ("fmt",)


def _format(text: str, path: str) -> str:
    from ..frontend.format import FormatError, format_text

    try:
        return format_text(text, path)
    except FormatError as e:  # a formatter bug: the file is left as it is
        raise _Fail(str(e)) from None


def cmd_fmt(args: argparse.Namespace) -> int:
    from ..outputs import write_atomically

    if args.files == ["-"]:
        text = sys.stdin.read()
        try:
            sys.stdout.write(_format(text, "<stdin>"))
        except CompileError as e:
            print(str(e), file=sys.stderr)
            return 1
        return 0
    status = 0
    changed = 0
    for path in args.files:
        try:
            if format_of(path) != "penps":
                raise _Fail(f"{path}: penps fmt formats .penps files (this is PeP's format)")
            text = _read(path)
            out = _format(text, path)
        except (_Fail, UsageError) as e:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            status = 2
            continue
        except CompileError as e:
            for d in e.diagnostics:
                print(render(d, text), file=sys.stderr)
            n = sum(d.is_error for d in e.diagnostics)
            print(f"{path}: {n} error{'s' * (n != 1)}; not formatted", file=sys.stderr)
            status = max(status, 1)
            continue
        if out == text:
            continue
        changed += 1
        if args.diff:
            a, b = f"{path} (before)", f"{path} (formatted)"
            sys.stdout.writelines(
                difflib.unified_diff(text.splitlines(True), out.splitlines(True), a, b)
            )
        if args.check:
            print(path)
            status = max(status, 1)
        elif not args.diff:
            try:
                write_atomically(path, out)
            except OSError as e:
                print(f"{PROG}: error: {path}: {e.strerror or e}", file=sys.stderr)
                status = 2
                continue
            print(f"formatted {path}", file=sys.stderr)
    if args.check and changed:
        print(f"{changed} file{'s' * (changed != 1)} would be reformatted", file=sys.stderr)
    return status


def register(sub: Any) -> None:
    """Add `fmt` to the subcommands ``sub``."""
    text = "rewrite .penps files in the canonical layout (every comment kept)"
    c: argparse.ArgumentParser = sub.add_parser("fmt", help=text, description=text)
    c.add_argument("files", metavar="FILE", nargs="+", help="files, or - for standard input")
    c.add_argument(
        "--check", action="store_true", help="change nothing; list the files that would change"
    )
    c.add_argument("--diff", action="store_true", help="change nothing; print a unified diff")
    c.set_defaults(handler=cmd_fmt)
