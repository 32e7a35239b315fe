"""``penps check FILE...``: the diagnostics of each file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..diagnostics import PenpsError, UsageError, render
from ..frontend.source import FORMATS, format_of
from .common import PROG, _Fail, _parse_sets, _read, add_number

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
        if not n_err and args.number != "float":
            problem = _fixed_problem(text, path, kind, args.number, _parse_sets(args.set or []))
            if problem:
                print(problem)
                n_err += 1
            else:
                try:
                    found = _range_warnings(text, path, kind, args)
                except (_Fail, UsageError) as e:
                    print(f"{PROG}: error: {e}", file=sys.stderr)
                    status = 2
                    continue
                for d in found:
                    print(render(d, text if d.span.file == path else f.sources.get(d.span.file)))
                n_warn += len(found)
        # one summary line per file, clean or not, so a silent success is never ambiguous
        print(f"{path}: {n_err} error{'s' * (n_err != 1)}, {n_warn} warning{'s' * (n_warn != 1)}")
        if n_err and status == 0:
            status = 1
    return status


def _fixed_problem(
    text: str, path: str, kind: str, number: str, sets: dict[str, float]
) -> str | None:
    """Why the model cannot run in the fixed-point format ``number`` (a refused function, a
    constant, a parameter or an initial value that does not fit), or None."""
    from ..engines.interp import Interpreter
    from ..fixed import parse_number
    from ..pipeline import load_text

    try:
        model = load_text(text, path, sets or None, kind)
        interp = Interpreter(model.ir, number=parse_number(number))
        values = {**{p.name: p.default for p in model.ir.params}, **model.params}
        interp.initial_values([values[p.name] for p in model.ir.params])
    except PenpsError as e:
        return str(e)
    return None


def _range_warnings(text: str, path: str, kind: str, args: argparse.Namespace) -> list[Any]:
    """The range analysis's warnings at ``--number fixed:W.F`` (docs/ranges.md): where a
    value can overflow the format or lose all its bits, over ``--horizon``; a host input
    without a range: one warning saying so, and no analysis."""
    from .. import ranges
    from ..diagnostics import warning
    from ..fixed import parse_number
    from ..pipeline import load_text
    from .ranges import input_ranges, parse_inputs

    fmt = parse_number(args.number)
    assert fmt is not None
    model = load_text(text, path, _parse_sets(args.set or []) or None, kind)
    given = parse_inputs(args.input or [])
    inputs = input_ranges(model, given)
    host = model.ir.host
    missing = [model.ir.slots[s] for s in (host.inputs if host else ()) if
               model.ir.slots[s].name not in inputs]  # fmt: skip
    if missing:
        return [
            warning(
                "W0504",
                f"input `{s.name}` has no declared range: no range analysis at {fmt.name}",
                s.span,
                f"declare it in the host block (`input {s.name} in [LO, HI];`) or give "
                f"--input {s.name}=LO:HI",
            )
            for s in missing
        ]
    large = ranges.too_large(model.ir, args.horizon)
    if large:
        span = model.ast.span
        return [warning("W0505", f"no range analysis at {fmt.name}: {large}", span)]
    values = [model.params.get(p.name, p.default) for p in model.ir.params]
    res = ranges.analyse(
        model.ir, model.ast, frac=fmt.frac, horizon=args.horizon, params=values,
        inputs=given, width=fmt.width,
    )  # fmt: skip
    out = ranges.warnings(res, fmt.width)
    if res.unbounded is not None and not any(w.code == "W0501" for w in out):
        out.append(
            warning("W0501", f"no bound can be proved at {fmt.name}: {res.unbounded}",
                    model.ir.slots[0].span if model.ir.slots else model.ast.span)
        )  # fmt: skip
    return out


def register(sub: Any) -> None:
    """Add `check` to the subcommands ``sub``."""
    c: argparse.ArgumentParser = sub.add_parser(
        "check", help="report diagnostics", description="report diagnostics"
    )
    c.add_argument("files", metavar="FILE", nargs="+")
    c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
    add_number(c)
    c.add_argument(
        "--set", action="append", metavar="NAME=VALUE", help="with --number: set a parameter"
    )
    from .ranges import add_range_options

    add_range_options(c, "with --number fixed: steps (samples) of the range analysis")
    c.set_defaults(handler=cmd_check)
