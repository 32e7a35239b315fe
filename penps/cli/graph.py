"""``penps graph FILE``: the membrane tree as Graphviz DOT."""

from __future__ import annotations

import argparse
from typing import Any

from .common import _check_out, _Fail, _load, _write_out, file_command

COMMANDS = ("graph",)


def cmd_graph(args: argparse.Namespace) -> int:
    _check_out(args.output, args.force)
    model = _load(args.file, args.format)
    try:
        from ..frontend.graph import to_dot
    except ImportError:
        raise _Fail("penps graph is not available in this installation") from None
    if args.unfold or model.source_ast is None:
        text = to_dot(model.ast)
    else:
        from ..frontend.expand import family_counts

        text = to_dot(model.written, family_counts(model.written, model.fixed))
    _write_out(args.output, text, args.force)
    return 0


def register(sub: Any) -> None:
    """Add `graph` to the subcommands ``sub``."""
    c = file_command(sub, "graph", "the membrane tree as Graphviz DOT")
    c.add_argument(
        "--unfold", action="store_true", help="draw every instance of a family (default: once)"
    )
    c.add_argument("-o", "--output", metavar="OUT", help="write here instead of stdout")
    c.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    c.set_defaults(handler=cmd_graph)
