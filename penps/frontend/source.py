"""Reading a model: its format (from the extension or given), its text, its AST.

:func:`read_source` is the one place a model file is read, whether it is named on the
command line, given to :func:`penps.load` or used by another model (``use "FILE"``);
:func:`parse` turns source text of either format into an AST.
"""

from __future__ import annotations

import os
from pathlib import Path

from .. import ast
from ..diagnostics import UsageError

__all__ = ["FORMATS", "format_of", "parse", "read_source", "strip_bom"]

FORMATS = ("penps", "pep", "yaml")  # yaml: a TENNCell model (penps.frontend.tenncell)


def _unknown(format: str) -> UsageError:
    return UsageError(f"unknown format `{format}` (choose from {', '.join(FORMATS)})")


def format_of(path: str | os.PathLike[str], format: str | None = None) -> str:
    """The input format: explicit, or from the file extension (.penps / .pep / .yaml)."""
    if format is not None:
        if format not in FORMATS:
            raise _unknown(format)
        return format
    ext = Path(path).suffix.lower()
    if ext == ".pep":
        return "pep"
    if ext == ".penps":
        return "penps"
    if ext in (".yaml", ".yml"):
        return "yaml"
    raise UsageError(
        f"{os.fspath(path)}: cannot tell the format from the extension `{ext or '(none)'}`; "
        "use .penps, .pep or .yaml, or pass --format"
    )


def strip_bom(text: str) -> str:
    """``text`` without a leading byte-order mark (columns then count as an editor shows)."""
    return text[1:] if text.startswith("\ufeff") else text


def read_source(path: str | os.PathLike[str]) -> str:
    """The text of a model file, a leading byte-order mark skipped. Raises OSError if it
    cannot be read, UnicodeDecodeError if it is not UTF-8 text."""
    with open(path, encoding="utf-8-sig") as f:  # -sig: a leading BOM is skipped
        return f.read()


def parse(text: str, filename: str, format: str = "penps") -> ast.System:
    """Parse source text of the given format to an AST (raises CompileError). A leading
    UTF-8 byte-order mark (U+FEFF, which some editors write) is skipped."""
    text = strip_bom(text)
    # each reader imported on first use: lark and the grammar only for the format read
    if format == "pep":
        from . import pep

        return pep.parse(text, filename)
    if format == "penps":
        from . import syntax

        return syntax.parse(text, filename)
    if format == "yaml":
        from . import tenncell

        return tenncell.parse(text, filename)
    raise _unknown(format)
