"""The penps grammar (``grammar/penps.lark``, shipped as package data of ``penps_grammar``),
its reserved words and limits, and the Lark LALR parser built from it once per process,
lazily, from Lark's on-disk grammar cache."""

from __future__ import annotations

import importlib.resources
import re
from pathlib import Path
from typing import Any

from lark import Lark, Token

from ..diagnostics import Diagnostic, Span, error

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


#: Most operators in one expression. Any sum of more than 150 terms is nested too deeply
#: anyway (E0006), so only a carefully parenthesised expression comes near; beyond this
#: many the text is refused (E0006 too) before it is tokenised, in milliseconds.
MAX_EXPR_OPERATORS = 10_000

#: A stretch of text holding nothing an expression cannot hold (statement ends, blocks,
#: lists, targets) and long enough for MAX_EXPR_OPERATORS operators with their operands;
#: it starts only where such a stretch starts (the lookbehind), so the search is linear.
_INSIDE = r"[^;{}\[\],|]"
_LONG_STRETCH = re.compile(f"(?<!{_INSIDE}){_INSIDE}{{{2 * MAX_EXPR_OPERATORS},}}")
#: An operator (a lower bound on their count: a sign in ``1e-5`` and the ``-`` of ``->``
#: are not counted, nor the ``-`` of ``e-x``, an enzyme ``e`` minus ``x``).
_OPERATOR = re.compile(r"(?<![eE])[-+](?!>)|[*/%^]")


def too_many_operators(text: str, file: str) -> list[Diagnostic]:
    """E0006 for each stretch of ``text`` between statement ends or list separators that
    holds more than :data:`MAX_EXPR_OPERATORS` operators (one expression at least that
    long); checked only where a stretch is long enough to hold that many."""
    found: list[Diagnostic] = []
    if len(text) < 2 * MAX_EXPR_OPERATORS:
        return found
    for m in _LONG_STRETCH.finditer(text):
        n = len(_OPERATOR.findall(text, m.start(), m.end()))
        if n <= MAX_EXPR_OPERATORS:
            continue
        pos = m.start() + len(m.group()) - len(m.group().lstrip())
        line = text.count("\n", 0, pos) + 1
        col = pos - (text.rfind("\n", 0, pos) + 1) + 1
        found.append(
            error(
                "E0006",
                f"this expression has {n} operators or more; the limit is {MAX_EXPR_OPERATORS}",
                Span(file, line, col, line, col + 1),
                f"and an expression nests at most {MAX_EXPR_DEPTH} levels deep; "
                "split it over several programs or intermediate variables",
            )
        )
    return found


def too_deep(file: str, line: int, col: int, depth: int) -> Diagnostic:
    """E0006 for an expression starting at ``line:col`` nested ``depth`` levels deep."""
    return error(
        "E0006",
        f"this expression is nested {depth} levels deep; the limit is {MAX_EXPR_DEPTH}",
        Span(file, line, col, line, col + 1),
        "every operator counts one level: a sum of n terms is n levels deep",
        "split it over several programs or intermediate variables",
    )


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
