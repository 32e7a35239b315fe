"""Parse penps source text into the AST (:mod:`penps.ast`).

The grammar is ``grammar/penps.lark`` (shipped as package data of ``penps_grammar``). The
Lark LALR parser is built once per process, lazily, from Lark's on-disk grammar cache.

A valid file is read in one pass by a small recursive-descent parser over the same
grammar (:class:`_FastParser`, about 10x faster than Lark on large files; it builds the very
AST, spans included, that the path below builds). Anything it cannot read, it leaves to
:func:`recovering_parse`, so the diagnostics of a bad file are always that path's.

The recovering parse is driven token by token through Lark's interactive parser so that
one run can report every syntax error it finds: on an error the parser first tries a
one-token repair (a missing ``;``, a missing ``}`` at the end of the file, a keyword used
as a name); if none fits it skips to the end of the current statement (the next ``;``, or
the ``}`` that closes the enclosing block) and resumes from the state at its start.

Before either, :func:`too_many_operators` looks for an expression of more than
:data:`~penps.frontend.grammar.MAX_EXPR_OPERATORS` operators, with regular expressions over
the text alone (E0006 at once: a 12 MB sum would otherwise be tokenised and parsed, by
both paths, before its depth is known).
"""

from __future__ import annotations

from pathlib import Path

from .. import ast
from ..diagnostics import CompileError
from .fast import _fast_parse
from .grammar import KEYWORDS, get_parser, too_many_operators
from .reader import read_source
from .recovering import recovering_parse

__all__ = ["parse", "recovering_parse", "parse_file", "get_parser", "KEYWORDS"]


def parse(text: str, filename: str = "<string>") -> ast.System:
    """Parse one penps system.

    Raises :class:`~penps.diagnostics.CompileError` carrying every syntax error found (and the
    structural errors E0105, E0303 for a non-integral step count, E0304), with ``text`` as the
    source for rendering.
    """
    refused = too_many_operators(text, filename)
    if refused:
        raise CompileError(refused, {filename: text})
    fast = _fast_parse(text, filename)
    return fast if fast is not None else recovering_parse(text, filename)


def parse_file(path: str | Path) -> tuple[ast.System, str]:
    """Read and parse a ``.penps`` file; returns the system and the source text.

    Raises :class:`OSError` / :class:`UnicodeDecodeError` for unreadable files and
    :class:`~penps.diagnostics.CompileError` for a bad model.
    """
    text = read_source(path)  # utf-8-sig: a byte-order mark is not part of the model
    return parse(text, str(path)), text
