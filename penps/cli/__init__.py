"""The ``penps`` command line.

    penps check FILE...                       diagnostics only (exit 0 clean/warnings, 1 errors)
    penps compile FILE [--emit ast|ir|python|expanded] [--set NAME=VALUE ...] [-o OUT]
              (no --emit: build the jit cache)
    penps compile FILE --emit c -o DIR [--force]         (DIR/NAME.h, NAME.c, NAME_main.c)
    penps run FILE --steps N [--engine auto|jit|array|interp] [-v] [--seed S]
              [--set NAME=VALUE ...] [--csv OUT [--force]] [--ieee]
              [--instances N [--vary NAME=START:STOP ...]]
    penps bench FILE... [--engine auto|jit|array] [--instances N] [--json]
    penps run|bench|check|compile FILE ... --number fixed:W.F    exact fixed point (not doubles)
    penps ranges FILE [--number fixed:W.F] [--horizon N] [--input NAME=LO:HI ...] [--json]
              interval analysis: overflows, the smallest format proved not to overflow
    penps bench-scale [--sizes N,N,...] [--model FILE] [--engine E] [--json]   generated models
    penps graph FILE [--unfold]
    penps convert FILE [-o OUT] [--to penps|pep] [--expand]
    penps fmt FILE... [--check] [--diff]      the canonical layout (`-`: stdin to stdout)
    penps lsp [--bench FILE]                  the language server, over stdio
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
import errno
import io
import os
import sys
from collections.abc import Sequence
from importlib import metadata

from ..diagnostics import CompileError, PenpsError
from ..engines.interp import PenpsRuntimeError
from ..version import __version__
from . import bench, bench_hw, check, compile, convert, fmt, graph, lsp, ranges, run
from .common import PROG, _Interrupted, _Parser
from .run import CsvTrace, stream_trace

__all__ = [
    "BUILTIN_COMMANDS",
    "PLUGIN_GROUP",
    "CsvTrace",
    "build_parser",
    "main",
    "plugins",
    "stream_trace",
]

#: The command modules, in ``--help`` order: each names its ``COMMANDS`` and adds them with
#: ``register(subparsers)``. A new command is a module here and one entry in this tuple.
COMMAND_MODULES = (check, compile, run, bench, bench_hw, graph, convert, fmt, lsp, ranges)


def build_parser() -> argparse.ArgumentParser:
    """The ``penps`` parser: every command module's subcommands, then the plug-ins."""
    p = _Parser(prog=PROG, description="Enzymatic Numerical P systems: check, compile, run.")
    p.add_argument("--version", action="version", version=f"penps {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for module in COMMAND_MODULES:
        module.register(sub)
    for name, ep in plugins().items():
        where = ep.value.split(":")[0]
        sub.add_parser(name, help=f"a plug-in command ({where}; penps {name} --help)",
                       add_help=False)  # fmt: skip
    return p


#: The commands of this package (a plug-in cannot take their names).
BUILTIN_COMMANDS = tuple(name for module in COMMAND_MODULES for name in module.COMMANDS)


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


class _ClosedOutput(io.TextIOBase):
    """``sys.stdout`` when the process was started with it closed (``>&-``): Python leaves
    None there. Writing to it fails as an output error does (one line, exit code 2)."""

    def writable(self) -> bool:
        return True

    def write(self, s: str) -> int:
        raise OSError(errno.EBADF, "standard output is closed")


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    if sys.stdout is None:  # started with stdout closed
        sys.stdout = _ClosedOutput()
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
    except PenpsRuntimeError as e:  # the message names the program, the step, the values
        print(str(e), file=sys.stderr)
        return 1
    except PenpsError as e:  # a usage error (2), a compile that failed (1), ...
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return e.exit_code
    except BrokenPipeError:  # output piped into `head`: stop quietly, as `penps sim` does
        _silence_stdout()
        return 0
    except OSError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:
        detail = f"; {e}" if isinstance(e, _Interrupted) and str(e) else ""
        print(f"{PROG}: interrupted{detail}", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
