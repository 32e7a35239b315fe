"""``penps ranges FILE``: interval analysis of a model in fixed point (docs/ranges.md): the
warnings of a format (``--number fixed:W.F``), the smallest format proved not to overflow
over a horizon, or why none can be proved."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from typing import Any

from ..diagnostics import Diagnostic, render
from ..frontend.source import read_source
from .common import _Fail, _fmt, _load, _nonneg_int, _parse_sets, add_number, file_command

COMMANDS = ("ranges",)


def _whole(lo: int, hi: int) -> Callable[[str], int]:
    """An argument type: a whole number in lo..hi (one line otherwise)."""

    def parse(text: str) -> int:
        v = _nonneg_int(text) if lo >= 0 else int(text)
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{text} is outside {lo}..{hi}")
        return v

    return parse


def _precision(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not 0 < v < 1:
        raise argparse.ArgumentTypeError(f"{text} is outside (0, 1)")
    return v


def parse_inputs(items: list[str]) -> dict[str, tuple[float, float]]:
    """``NAME=LO:HI`` items as {name: (lo, hi)}; _Fail (one line) for a bad one."""
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        name, sep, rest = item.partition("=")
        name = name.strip()
        lo_text, colon, hi_text = rest.partition(":")
        if not sep or not name or not colon:
            raise _Fail(f"--input {item!r}: expected NAME=LO:HI (e.g. e=-1:1)")
        try:
            lo, hi = float(lo_text), float(hi_text)
        except ValueError:
            raise _Fail(f"--input {item!r}: LO and HI must be numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise _Fail(f"--input {item!r}: LO and HI must be finite")
        if lo > hi:
            raise _Fail(f"--input {item!r}: LO = {_fmt(lo)} is above HI = {_fmt(hi)}")
        if name in out:
            raise _Fail(f"--input {name} given twice")
        out[name] = (lo, hi)
    return out


def input_ranges(
    model: Any, given: dict[str, tuple[float, float]]
) -> dict[str, tuple[float, float]]:
    """The declared ranges of the model's inputs with those of ``--input`` over them."""
    system = model.ir
    host = system.host
    if given and host is None:
        raise _Fail(f"--input: {system.name} has no host block (no inputs)")
    names = [system.slots[s].name for s in host.inputs] if host is not None else []
    for name in given:
        if name not in names:
            listing = ", ".join(names) or "none"
            raise _Fail(f"--input {name}: not an input of {system.name} (inputs: {listing})")
    out = {system.slots[s].name: (lo, hi) for s, lo, hi in (host.ranges if host else ())}
    out.update(given)
    return out


def cmd_ranges(args: argparse.Namespace) -> int:
    from .. import ranges
    from ..fixed import parse_number

    given = parse_inputs(args.input or [])
    model = _load(args.file, args.format, _parse_sets(args.set or []) or None)
    inputs = input_ranges(model, given)
    large = ranges.too_large(model.ir, args.horizon)
    if large:
        raise _Fail(f"{args.file}: {large}")
    values = _param_values(model)
    fmt = parse_number(args.number)
    warns: list[Diagnostic] = []
    checked = None
    if fmt is not None:
        checked = ranges.analyse(
            model.ir, model.ast, frac=fmt.frac, horizon=args.horizon, params=values,
            inputs=given, width=fmt.width,
        )  # fmt: skip
        warns = ranges.warnings(checked, fmt.width)
    frac = args.frac
    prop = ranges.propose(
        model.ir, model.ast, horizon=args.horizon, params=values, inputs=given, frac=frac,
        precision=args.precision, trace=True,
    )  # fmt: skip
    if fmt is None and prop.result is not None:
        warns = [w for w in ranges.warnings(prop.result, None)]
    report = _report(model, args, fmt, checked, prop, inputs, warns)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
        return 0
    sources = {args.file: model.source}
    for d in warns:
        if d.span.file not in sources:  # a used system's file
            try:
                sources[d.span.file] = read_source(d.span.file)
            except (OSError, UnicodeDecodeError):
                sources[d.span.file] = ""
        print(render(d, sources[d.span.file] or None))
    _print(report)
    return 0


def _param_values(model: Any) -> list[float]:
    return [model.params.get(p.name, p.default) for p in model.ir.params]


def _hulls(model: Any, res: Any) -> dict[str, list[float] | None]:
    """Each slot's interval over the whole horizon (as values; None: unbounded)."""
    out: dict[str, list[float] | None] = {}
    if res is None or not res.states:
        return out
    for s in model.ir.slots:
        ivs = [state[s.index] for state in res.states]
        if any(iv is None for iv in ivs):
            out[s.name] = None
            continue
        lo = min(iv[0] for iv in ivs)
        hi = max(iv[1] for iv in ivs)
        out[s.name] = [lo / res.domain.one, hi / res.domain.one]
    return out


def _report(
    model: Any,
    args: argparse.Namespace,
    fmt: Any,
    checked: Any,
    prop: Any,
    inputs: dict[str, tuple[float, float]],
    warns: list[Diagnostic],
) -> dict[str, Any]:
    res = prop.result
    unit = "samples" if model.ir.host is not None else "steps"
    widest = res.widest() if res is not None else None
    out: dict[str, Any] = {
        "file": args.file,
        "horizon": args.horizon,
        "unit": unit,
        "analysed": res.done if res is not None else 0,
        "stable": bool(res.stable) if res is not None else False,
        "inputs": {k: [lo, hi] for k, (lo, hi) in inputs.items()},
        "frac": prop.frac,
        "frac_rule": prop.frac_rule,
        "proposal": prop.format,
        "reason": prop.reason,
        "widest": None
        if widest is None
        else {
            "what": widest.what,
            "where": widest.where,
            "place": str(widest.span),
            "lo": widest.lo / res.domain.one,
            "hi": widest.hi / res.domain.one,
            "bits": res.domain.bits((widest.lo, widest.hi)),
        },
        "format": fmt.name if fmt is not None else None,
        "overflow_free": None
        if checked is None
        else (not any(w.code == "W0501" for w in warns) and checked.unbounded is None),
        "warnings": [
            {
                "code": w.code,
                "message": w.message,
                "file": w.span.file,
                "line": w.span.line,
                "col": w.span.col,
                "notes": list(w.notes),
            }
            for w in warns
        ],
        "ranges": _hulls(model, res),
    }
    return out


def _print(r: dict[str, Any]) -> None:
    f = r["file"]
    over = (
        f"over every horizon (the intervals reach a fixed point after {r['analysed']} {r['unit']})"
        if r["stable"]
        else f"over {r['horizon']} {r['unit']}"
    )
    if r["inputs"]:
        shown = ", ".join(f"{k} in [{_fmt(lo)}, {_fmt(hi)}]" for k, (lo, hi) in r["inputs"].items())
        print(f"{f}: inputs {shown}")
    if r["format"] is not None:
        if r["overflow_free"]:
            print(f"{f}: {r['format']} cannot overflow {over}")
        else:
            n = sum(w["code"] == "W0501" for w in r["warnings"])
            print(f"{f}: {r['format']} can overflow ({n} place{'s' * (n != 1)} above)")
    print(f"{f}: {r['frac_rule']}")
    if r["proposal"] is not None:
        w = r["widest"]
        why = (
            f"; the widest value: {w['what']} at {w['place']} ({w['where']}), "
            f"[{_fmt(w['lo'])}, {_fmt(w['hi'])}], {w['bits']} bits"
            if w
            else ""
        )
        print(f"{f}: proposes {r['proposal']}: it cannot overflow {over}{why}")
    else:
        print(f"{f}: no format proved: {r['reason']}")
    if r["ranges"]:
        width = max(len(k) for k in r["ranges"])
        for name, iv in r["ranges"].items():
            shown = "unbounded" if iv is None else f"[{_fmt(iv[0])}, {_fmt(iv[1])}]"
            print(f"  {name.ljust(width)}  {shown}")


def add_range_options(c: argparse.ArgumentParser, horizon_help: str) -> None:
    from ..ranges import HORIZON, MAX_HORIZON

    c.add_argument(
        "--horizon", type=_whole(1, MAX_HORIZON), default=HORIZON, metavar="N",
        help=f"{horizon_help} (default {HORIZON})",
    )  # fmt: skip
    c.add_argument(
        "--input", action="append", metavar="NAME=LO:HI",
        help="the range of a host input (over its declared `input NAME in [LO, HI]`)",
    )  # fmt: skip


def register(sub: Any) -> None:
    """Add `ranges` to the subcommands ``sub``."""
    c = file_command(
        sub, "ranges", "interval analysis in fixed point: overflows, the smallest safe format"
    )
    add_number(c)
    add_range_options(c, "steps to analyse (samples, for a host model)")
    c.add_argument(
        "--frac", type=_whole(0, 52), metavar="F",
        help="the F of the proposal (default: the smallest F that holds every constant, "
        "parameter and input bound to --precision)",
    )  # fmt: skip
    c.add_argument(
        "--precision", type=_precision, default=0.01, metavar="P",
        help="the relative precision of the rule that chooses F (default 0.01)",
    )  # fmt: skip
    c.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    c.add_argument("--json", action="store_true", help="the report as JSON")
    c.set_defaults(handler=cmd_ranges)
