"""Reading a model: its format (from the extension or given), its text, its AST.

:func:`read_source` is the one place a model file is read, whether it is named on the
command line, given to :func:`penps.load` or used by another model (``use "FILE"``);
:func:`parse` turns source text of any format into an AST.

Only a regular file is read (a symbolic link to one is fine). A device (``/dev/zero``,
``/dev/urandom``), a FIFO, a socket or a folder is refused with one line before anything is
read from it: its type is checked first, and the file is opened without blocking, so a
FIFO with no writer cannot hold the reader. At most :data:`MAX_SOURCE_BYTES` are read; a
larger file is refused whole, without reading it.
"""

from __future__ import annotations

import os
from pathlib import Path

from .. import ast
from ..diagnostics import UsageError
from .reader import MAX_SOURCE_BYTES, SourceFileError, read_source

__all__ = [
    "FORMATS",
    "MAX_SOURCE_BYTES",
    "SourceFileError",
    "format_of",
    "parse",
    "read_source",
    "strip_bom",
]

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
