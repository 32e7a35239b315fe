"""What the commands share: one-line errors, reading and loading a model, checked outputs,
argument types."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any, NoReturn, TypeVar

from ..diagnostics import PenpsError, render
from ..frontend.source import FORMATS, format_of, read_source

PROG = "penps"


T = TypeVar("T")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> NoReturn:
        print(f"{self.prog}: error: {message} (see `{self.prog} --help`)", file=sys.stderr)
        raise SystemExit(2)


class _Fail(PenpsError):
    """A usage or file error: print one line, exit 2."""

    exit_code = 2


class _Interrupted(KeyboardInterrupt):
    """Ctrl-C, with what it left undone (printed after ``interrupted``)."""


def _read(path: str) -> str:
    try:
        return read_source(path)
    except UnicodeDecodeError:
        raise _Fail(f"{path}: not a UTF-8 text file") from None
    except OSError as e:
        raise _Fail(f"{path}: {e.strerror or e}") from None


def _load(path: str, fmt: str | None, params: dict[str, float] | None = None) -> Any:
    from ..pipeline import load_text

    kind = format_of(path, fmt)
    text = _read(path)
    model = load_text(text, path, params, kind)
    for d in model.warnings:  # on stderr, so that emitted code or CSV on stdout stays clean
        print(render(d, text), file=sys.stderr)
    return model


def _check_out(out: str | None, force: bool, option: str = "-o") -> None:
    """Check an output path before any work (stdout, ``None`` or ``-``, needs none)."""
    if out is None or out == "-":
        return
    from ..outputs import check_output

    check_output(out, force, option)


def _write_out(out: str | None, text: str, force: bool, option: str = "-o") -> None:
    if out is None or out == "-":
        sys.stdout.write(text)
        return
    from ..outputs import write_atomically

    _check_out(out, force, option)
    try:
        write_atomically(out, text)
    except OSError as e:
        raise _Fail(f"{out}: {e.strerror or e}") from None


def _parse_sets(items: Sequence[str]) -> dict[str, float]:
    out: dict[str, float] = {}
    for item in items:
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise _Fail(f"--set {item!r}: expected NAME=VALUE")
        if name in out:
            raise _Fail(f"--set {name} given twice ({_fmt(out[name])} and {value.strip()})")
        try:
            out[name] = float(value)
        except ValueError:
            raise _Fail(f"--set {item!r}: {value!r} is not a number") from None
    return out


def _seed(text: str) -> int:
    try:
        v = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if not 0 <= v <= 2**64 - 1:
        raise argparse.ArgumentTypeError(f"{text} is outside 0..2^64-1 (18446744073709551615)")
    return v


def _nonneg_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} is negative")
    return v


def _instances(text: str) -> int:
    v = _nonneg_int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text}: an ensemble has at least 1 instance")
    return v


def _number(text: str) -> str:
    """``--number float`` or ``fixed:W.F`` (checked here: one line for a bad one)."""
    from ..fixed import NumberError, parse_number

    try:
        parse_number(text)
    except NumberError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix(f"--number {text}: ")) from None
    return text


def add_number(c: argparse.ArgumentParser) -> None:
    """The ``--number`` option (docs/semantics.md, "Fixed point")."""
    c.add_argument(
        "--number", type=_number, default="float", metavar="float|fixed:W.F",
        help="float: IEEE doubles (default); fixed:W.F: exact W-bit two's-complement fixed "
        "point with F fraction bits (2 <= W <= 53, F < W)",
    )  # fmt: skip


def _fmt(v: float) -> str:
    return f"{v:.10g}"


def _compile(model: Any, engine: str, verbose: bool, quiet: bool = False, **options: Any) -> Any:
    """``model.compile`` with the progress line of a long cold compile (unless ``quiet``);
    ``verbose``: say on stderr which engine runs it and why."""
    system = model.compile(engine=engine, progress=not quiet, **options)
    if verbose:
        print(f"engine: {system.engine} ({system.engine_reason})", file=sys.stderr)
    return system


def file_command(sub: Any, name: str, help: str) -> argparse.ArgumentParser:
    """A subcommand that reads one model file (``FILE`` and ``--format``)."""
    c: argparse.ArgumentParser = sub.add_parser(name, help=help, description=help)
    c.add_argument("file", metavar="FILE")
    c.add_argument("--format", choices=FORMATS, help="input format (default: from extension)")
    return c
