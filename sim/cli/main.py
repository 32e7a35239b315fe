"""The ``penps sim`` command line: a thin layer over the library.

Each module named in :data:`SUBCOMMANDS` exposes ``register(subparsers)``, which adds its
parsers and sets ``handler`` (a function ``(args) -> int``) with ``set_defaults``: the
experiments' subcommands come from their registrations (:mod:`penps_sim.cli.experiments`),
``track`` from :mod:`penps_sim.cli.track`, ``bench`` and ``bench-kinematic`` from
:mod:`penps_sim.cli.bench`. A handler
reports bad input by raising :class:`CliError`; :func:`main` prints it as one line and
returns exit code 2, as it does for usage errors. An ``OSError`` or ``ValueError`` escaping
a handler is treated the same way (bad file or value, exit 2), a ``RuntimeError`` or
``ArithmeticError`` as a failed run (exit 1); Ctrl-C as one line and exit code 130 (every
output is written to a temporary file and renamed, so none is left half-written); never a
traceback. A damaged file in numba's cache of the simulator's own kernels is removed and
rebuilt with one line (the package installs
:func:`penps.engines.jit.own_numba_cache`). A module whose
``register()`` fails is skipped with a one-line warning, so the other subcommands keep
working. ``python -m penps_sim ARGS`` and ``penps sim ARGS`` both end up in :func:`main`.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Any, NoReturn

#: Modules that provide subcommands, in the order ``--help`` lists them.
SUBCOMMANDS: list[str] = [
    "penps_sim.cli.experiments",  # every registered experiment (table1, ...), all
    "penps_sim.cli.track",  # one run: kinematic only or the full loop
    "penps_sim.cli.bench",  # bench-kinematic, bench
    "penps_sim.tuning.tune",  # evolutionary tuning of full-loop runs
    "penps_sim.tuning.campaign",  # Monte Carlo robustness of inner controllers
    "penps_sim.bench.tune",  # evaluations/s of the tuning executors
]

PROG = "penps sim"


class CliError(Exception):
    """Bad command-line input (or an unreadable file): one line, exit code 2."""


class HelpFormatter(argparse.HelpFormatter):
    """The help of every ``penps sim`` command: an option's default is shown after its help
    (unless the help already gives it, or there is none: ``None``, off, empty); a description
    keeps its line breaks (each line is wrapped alone, an indented one under its indent)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        d = action.default
        none = d is None or d is False or d is argparse.SUPPRESS or d == [] or d == ()
        if none or not action.option_strings or "default" in text or "%(default)" in text:
            return action.help
        return f"{text} (default %(default)s)" if text else "default %(default)s"

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        import textwrap

        lines = []
        for line in text.splitlines():
            body = line.lstrip()
            pad = indent + line[: len(line) - len(body)]
            lines.append(
                textwrap.fill(
                    " ".join(body.split()),
                    width,
                    initial_indent=pad,
                    subsequent_indent=pad + ("  " if pad != indent else ""),
                )  # fmt: skip
            )
        return "\n".join(lines)


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors become :class:`CliError` (one line, no usage dump),
    with :class:`HelpFormatter`."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        raise CliError(f"{self.prog}: error: {message}")


def build_parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The top-level parser with every registered subcommand."""
    parser = _Parser(
        prog=prog, description="Wheeled-mobile-robot simulator and the paper's experiments."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(name)
        except Exception as exc:  # noqa: BLE001 - any broken module, not only a missing one
            # A subcommand whose optional dependency is missing must not take the others down.
            print(f"{prog}: warning: commands of {name} unavailable: {_one_line(exc)}",
                  file=sys.stderr)  # fmt: skip
            continue
        before = set(sub.choices)
        n_actions = len(sub._choices_actions)
        try:
            module.register(sub)
        except Exception as exc:  # noqa: BLE001
            # Drop what the failed register() half-added, so no subcommand lacks its handler.
            for added in set(sub.choices) - before:
                del sub.choices[added]
            del sub._choices_actions[n_actions:]
            print(f"{prog}: warning: commands of {name} unavailable: {_one_line(exc)}",
                  file=sys.stderr)  # fmt: skip
    return parser


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if str(exc) else type(exc).__name__


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Run a ``penps sim`` command line; returns the exit code (0 ok, 1 failed run, 2 usage or
    input error)."""
    args_list = sys.argv[1:] if argv is None else list(argv)
    try:
        parser = build_parser(prog)
        args = parser.parse_args(args_list)
        handler = getattr(args, "handler", None)
        if handler is None:
            parser.print_usage(sys.stderr)
            print(f"{prog}: error: a command is required", file=sys.stderr)
            return 2
        return int(handler(args))
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except CliError as exc:
        msg = str(exc)
        print(msg if msg.startswith(prog) else f"{prog}: error: {msg}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help and --version exit through argparse
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 2)
    except BrokenPipeError:  # output piped into `head`
        return 0
    except OSError as exc:  # a file or folder the handler could not use
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"{prog}: error: {where}{exc.strerror or _one_line(exc)}", file=sys.stderr)
        return 2
    except ValueError as exc:  # a bad value that a handler did not check itself
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except (RuntimeError, ArithmeticError) as exc:  # the run itself failed
        print(f"{prog}: error: run failed: {_one_line(exc)}", file=sys.stderr)
        return 1
