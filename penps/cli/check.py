"""``penps check FILE...``: the diagnostics of each file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..diagnostics import UsageError, render
from ..frontend.source import FORMATS, format_of
from .common import PROG, _Fail, _read

COMMANDS = ("check",)


def cmd_check(args: argparse.Namespace) -> int:
    from ..frontend.front import front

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


def register(sub: Any) -> None:
    """Add `check` to the subcommands ``sub``."""
    c: argparse.ArgumentParser = sub.add_parser(
        "check", help="report diagnostics", description="report diagnostics"
    )
    c.add_argument("files", metavar="FILE", nargs="+")
    c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
    c.set_defaults(handler=cmd_check)
