"""``penps convert FILE``: between ``.penps``, ``.pep`` and TENNCell's YAML."""

from __future__ import annotations

import argparse
from typing import Any

from ..diagnostics import CompileError
from ..frontend.source import FORMATS, format_of
from .common import _check_out, _Fail, _load, _write_out, file_command

COMMANDS = ("convert",)


def cmd_convert(args: argparse.Namespace) -> int:
    kind = format_of(args.file, args.format)
    _check_out(args.output, args.force)
    model = _load(args.file, kind)
    target = args.to or ("pep" if kind == "penps" else "penps")
    try:
        from ..frontend import printer
    except ImportError:
        raise _Fail("penps convert is not available in this installation") from None
    from .run import composed_steps

    if composed_steps(model):
        raise _Fail(
            f"{args.file}: a TENNCell model with imports converts to neither penps nor YAML "
            "(its instances' names, `alias.x`, and its step of several penps steps have no "
            "form there); run it from the YAML"
        )
    system = model.ast if args.expand else model.written
    if model.source_ast is not None and not args.expand and target == "penps":
        raise _Fail(
            f"{args.file}: the model has indexed families; penps convert writes them "
            "expanded only (add --expand), penps compile --emit expanded prints them"
        )
    if target == "pep" and args.expand:
        from ..frontend.expand import with_plain_names

        system, clashes = with_plain_names(system)
        if clashes:
            raise CompileError(clashes, {args.file: model.source})
    try:
        write = {"pep": printer.to_pep, "yaml": printer.to_tenncell, "penps": printer.to_penps}
        text = write[target](system)
    except CompileError as e:
        from ..frontend.expand import fold_instances

        raise CompileError(fold_instances(e.diagnostics), e.sources) from None
    _write_out(args.output, text, args.force)
    return 0


def register(sub: Any) -> None:
    """Add `convert` to the subcommands ``sub``."""
    c = file_command(sub, "convert", "convert between .penps, .pep and TENNCell's .yaml")
    c.add_argument(
        "--to", choices=FORMATS,
        help="the output language (default: .pep and .yaml -> penps, .penps -> pep); yaml: "
        "a TENNCell model",
    )  # fmt: skip
    c.add_argument(
        "--expand",
        action="store_true",
        help="write indexed families expanded (x[3] as x_3 in .pep)",
    )
    c.add_argument("-o", "--output", metavar="OUT", help="write here instead of stdout")
    c.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    c.set_defaults(handler=cmd_convert)
