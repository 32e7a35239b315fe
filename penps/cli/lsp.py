"""``penps lsp``: the language server over stdio (:mod:`penps.lsp.server`).

    penps lsp                    serve over stdio (what an editor starts)
    penps lsp --bench FILE       start a server, open FILE, time requests on it, print them

Needs the ``lsp`` extra (``pip install 'penps[lsp]'``).
"""

from __future__ import annotations

import argparse
from typing import Any

from .common import _Fail

COMMANDS = ("lsp",)


def cmd_lsp(args: argparse.Namespace) -> int:
    try:
        import lsprotocol  # noqa: F401
        import pygls  # noqa: F401
    except ImportError:
        raise _Fail("penps lsp needs the lsp extra: pip install 'penps[lsp]'") from None
    if args.bench is not None:
        from ..lsp.bench import bench

        return bench(args.bench, args.requests)
    from ..lsp.server import main

    return main()


def register(sub: Any) -> None:
    """Add `lsp` to the subcommands ``sub``."""
    text = "the language server (Language Server Protocol over stdio) for editors"
    c: argparse.ArgumentParser = sub.add_parser("lsp", help=text, description=text)
    c.add_argument("--stdio", action="store_true", help="over stdio (the default; for editors)")
    c.add_argument(
        "--bench", metavar="FILE", help="time requests on FILE after its first parse, print them"
    )
    c.add_argument(
        "--requests", type=int, default=50, metavar="N", help="with --bench: N of each (50)"
    )
    c.set_defaults(handler=cmd_lsp)
