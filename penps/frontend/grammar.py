"""The penps grammar (``grammar/penps.lark``, shipped as package data of ``penps_grammar``),
its reserved words and limits, and the Lark LALR parser built from it once per process,
lazily, from Lark's on-disk grammar cache."""

from __future__ import annotations

import importlib.resources
from pathlib import Path
from typing import Any

from lark import Lark, Token

from ..diagnostics import Span

#: Reserved words of the language (they cannot be used as names; ``max`` is also a function).
KEYWORDS = frozenset(
    "system param membrane var enzyme host input output restore run until max "
    "random parallel global for in use as when and or not".split()
)


#: Deepest nesting of blocks (the system, then membranes) the later stages accept.
MAX_NESTING = 100


#: Deepest expression accepted (operators and calls on the longest path). Later stages
#: walk expressions recursively and generated code nests one pair of parentheses per
#: level (Python allows 200), so a limit here keeps every stage safe.
MAX_EXPR_DEPTH = 150


_PARSER: Lark | None = None


def grammar_text(name: str) -> str:
    """A grammar shipped in ``grammar/`` (package ``penps_grammar``), e.g. ``"penps.lark"``."""
    try:
        return importlib.resources.files("penps_grammar").joinpath(name).read_text("utf-8")
    except (ModuleNotFoundError, FileNotFoundError, OSError):
        # running from a source tree that was not installed
        return (Path(__file__).resolve().parents[2] / "grammar" / name).read_text("utf-8")


def build_parser(name: str, **options: Any) -> Lark:
    """An LALR parser with positions for a shipped grammar; Lark caches its tables on disk."""
    text = grammar_text(name)
    kwargs: dict[str, Any] = dict(parser="lalr", propagate_positions=True, **options)
    try:
        return Lark(text, cache=True, **kwargs)
    except OSError:
        # no writable temp directory: build without the cache
        return Lark(text, **kwargs)


def get_parser() -> Lark:
    """The process-wide Lark parser (built on first use)."""
    global _PARSER
    if _PARSER is None:
        _PARSER = build_parser("penps.lark", lexer="basic", maybe_placeholders=True)
    return _PARSER


def _tok_span(file: str, tok: Token) -> Span:
    if tok.type == "$END" or tok.line is None:
        line = tok.line or 1
        col = tok.column or 1
        return Span(file, line, col, line, col + 1)
    line, col = tok.line, tok.column or 1
    return Span(file, line, col, tok.end_line or line, tok.end_column or col)
