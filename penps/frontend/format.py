"""``penps fmt``: the canonical layout of a ``.penps`` file.

The formatter works on the token stream (the language's own lexer) with the comments found
in the gaps between tokens, so nothing the parser ignores is lost. What it fixes:

- indentation: four spaces per open block (system, membrane, family, host, ``use { }``); a
  line that continues a statement keeps its offset from the statement's first line, at
  least four spaces (hand-aligned continuations stay aligned);
- the spaces between two tokens of a line: none before ``,`` and ``;``, inside brackets, in
  ``c|v``, ``lo..hi``, ``x[i]``, ``f(x)`` and after a unary minus; one after ``,``, around
  ``=``, comparisons, keywords, braces and the ``+`` between repartition terms; around the
  other arithmetic operators the author's choice of none or one;
- the spaces before an arrow (``->`` or ``[e ->]``) and before a comment at the end of a line
  are the author's (at least one), so that columns of arrows and comments stay aligned;
- blank lines: a group of blank lines becomes one; none at the start or end of a block or of
  the file; trailing spaces go; the file ends with one newline (LF).

Line breaks are the author's: every statement stays on the lines it was written on.

:func:`format_text` refuses a file that does not parse (:class:`CompileError` with its
diagnostics) and checks its own result: the AST of the output equals the AST of the input,
spans aside, or it raises :class:`FormatError` (a bug of the formatter, never a changed model).
"""

from __future__ import annotations

import dataclasses
import re
from dataclasses import dataclass
from typing import Any

from .. import ast
from ..diagnostics import CompileError, Span
from . import syntax

__all__ = ["format_text", "FormatError", "same_ast", "INDENT"]

#: Spaces per block level.
INDENT = 4

# gap kinds between two tokens on one line
_NONE, _ONE, _FREE, _KEEP = "none", "one", "free", "keep"

_OPERAND_END = {"NAME", "NUMBER", "RPAR"}  # (and a `]` that closes an index)
_ARITH = {"PLUS", "MINUS", "MUL_OP", "POW"}


class FormatError(Exception):
    """The formatted text would not mean what the input meant (a formatter bug)."""


@dataclass(slots=True)
class _Item:
    """A token or a comment, with its place in the source."""

    kind: str  # a token type, or "COMMENT"
    text: str
    pos: int
    end: int
    line: int  # 1-based
    col: int  # 0-based, tabs expanded to 4
    role: str = ""  # for `[`, `]`, `-`, `+`: which one (set by _roles)
    enzyme_ref: bool = False  # the `e` of `[e ->]` (set by _roles)


def same_ast(a: Any, b: Any) -> bool:
    """Whether two ASTs are equal but for their spans (what they mean, not where)."""
    if a is b:
        return True
    cls = type(a)
    if cls is not type(b):
        return False
    if cls is Span:
        return True
    if cls is tuple:
        return len(a) == len(b) and all(map(same_ast, a, b))
    names = _FIELDS.get(cls)
    if names is None:
        if not (dataclasses.is_dataclass(a) and not isinstance(a, type)):
            return bool(a == b)
        names = _FIELDS[cls] = tuple(f.name for f in dataclasses.fields(a) if f.compare)
    return all(same_ast(getattr(a, f), getattr(b, f)) for f in names)


_FIELDS: dict[type, tuple[str, ...]] = {}


_TOKEN_RX = re.compile(
    r"(?P<WS>\s+)"
    r"|(?P<COMMENT>#[^\r\n]*|//[^\r\n]*)"
    r"|(?P<NUMBER>(?:\d+\.(?!\.)\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<STRING>\"[^\"\n]*\")"
    r"|(?P<INDEXED>[A-Za-z_][A-Za-z0-9_]*\[)"
    r"|(?P<ONE_PARALLEL>one-parallel)"
    r"|(?P<NAME>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<COMP_OP><=|>=|==|!=|<|>)"
    r"|(?P<ARROW>->)|(?P<RANGE>\.\.)|(?P<PLUS>\+)|(?P<MINUS>-)|(?P<MUL_OP>[*/%])|(?P<POW>\^)"
    r"|(?P<LBRACE>\{)|(?P<RBRACE>\})|(?P<LPAR>\()|(?P<RPAR>\))|(?P<LSQB>\[)|(?P<RSQB>\])"
    r"|(?P<SEMICOLON>;)|(?P<COMMA>,)|(?P<EQUAL>=)|(?P<VBAR>\|)"
)


def _items(text: str) -> list[_Item]:
    """The tokens and comments of a file that parses (the lexer of grammar/penps.lark)."""
    out: list[_Item] = []
    pos, line, line_start, n = 0, 1, 0, len(text)
    tabs = "\t" in text
    keywords = syntax.KEYWORDS
    match = _TOKEN_RX.match
    while pos < n:
        m = match(text, pos)
        if m is None:  # pragma: no cover - the file parsed, so every character lexes
            raise FormatError(f"cannot read the character at offset {pos}")
        kind = m.lastgroup or ""
        end = m.end()
        if kind == "WS":
            nl = text.count("\n", pos, end)
            if nl:
                line += nl
                line_start = text.rfind("\n", pos, end) + 1
        else:
            word = m.group()
            if kind == "NAME" and word in keywords:
                kind = word.upper()
            elif kind == "COMMENT":
                word = word.rstrip()
            col = pos - line_start
            if tabs and "\t" in text[line_start:pos]:
                col = len(text[line_start:pos].expandtabs(INDENT))
            out.append(_Item(kind, word, pos, end, line, col))
        pos = end
    return out


def _roles(items: list[_Item]) -> None:
    """Tell apart the brackets of an index from those of an enzyme arrow, a unary minus from
    a binary one, and the `+` between repartition terms from the `+` of an expression."""
    brackets: list[str] = []  # "index" or "enzyme", innermost last
    prev: _Item | None = None
    in_terms = False  # after the arrow of a program, until its `;`
    for it in items:
        if it.kind == "COMMENT":
            continue
        k = it.kind
        if k == "INDEXED":
            brackets.append("index")
        elif k == "LSQB":
            brackets.append("enzyme")
            it.role = "enzyme"
        elif k == "RSQB":
            it.role = brackets.pop() if brackets else "index"
            if it.role == "enzyme":
                in_terms = True
        elif k == "ARROW" and brackets and brackets[-1] == "enzyme":
            if prev is not None:
                prev.enzyme_ref = True
        elif k == "ARROW":
            in_terms = True
        elif k in ("SEMICOLON", "LBRACE", "RBRACE"):
            in_terms = False
        elif k == "MINUS":
            operand = prev is not None and (
                prev.kind in _OPERAND_END or (prev.kind == "RSQB" and prev.role == "index")
            )
            it.role = "binary" if operand else "unary"
        elif k == "PLUS" and in_terms and not brackets:
            it.role = "terms"
        prev = it


def _gap(a: _Item, b: _Item) -> str:
    """How many spaces go between two items of one line."""
    ka, kb = a.kind, b.kind
    if kb == "COMMENT":
        return _KEEP
    if kb in ("COMMA", "SEMICOLON") or kb == "RPAR" or ka == "LPAR":
        return _NONE
    if ka == "COMMA":
        return _ONE
    if ka == "INDEXED" or kb == "RSQB" or (ka == "LSQB"):
        return _NONE
    if kb == "LSQB":
        return _KEEP  # the enzyme arrow `[e ->]` of a program
    if ka == "VBAR" or kb == "VBAR":
        return _NONE
    if kb == "LPAR" and ka in ("NAME", "MAX"):
        return _NONE
    if ka == "MINUS" and a.role == "unary":
        return _NONE
    if kb == "ARROW":
        return _ONE if a.enzyme_ref else _KEEP
    if ka == "RANGE" or kb == "RANGE":
        if ka == "NUMBER" and a.text.endswith("."):
            return _ONE  # `1. ..2` must not become `1...2`
        return _NONE
    if kb == "MINUS" and b.role == "unary":
        return _ONE if ka not in _ARITH else _FREE
    if ka in _ARITH and a.role != "terms" or kb in _ARITH and b.role != "terms":
        return _FREE
    return _ONE


def _layout(items: list[_Item]) -> str:
    _roles(items)
    lines: list[list[_Item]] = []
    for it in items:
        if lines and lines[-1][0].line == it.line:
            lines[-1].append(it)
        else:
            lines.append([it])
    out: list[str] = []
    depth = 0
    stmt_open = False  # inside a statement that began on an earlier line
    stmt_col = 0  # the source column of that statement's first line
    stmt_indent = 0  # and its indentation in the output
    prev_line = 0
    prev_last: _Item | None = None
    for idx, line in enumerate(lines):
        first = line[0]
        code = [it for it in line if it.kind != "COMMENT"]
        # a blank-line group before this line: kept as one blank line, except after `{`
        # or before `}` (the start or end of a block) and at the start of the file
        if out and first.line - prev_line > 1:
            after_open = prev_last is not None and prev_last.kind == "LBRACE"
            before_close = first.kind == "RBRACE" or (
                first.kind == "COMMENT" and not code and _next_code_closes(lines, idx)
            )
            if not after_open and not before_close:
                out.append("")
        opens_with_close = bool(code) and code[0] is first and first.kind == "RBRACE"
        if stmt_open:
            indent = stmt_indent + max(INDENT, first.col - stmt_col)
        else:
            indent = INDENT * max(0, depth - (1 if opens_with_close else 0))
            if not code and _next_code_closes(lines, idx):
                indent = INDENT * depth  # a comment above a `}` belongs inside the block
        parts = [" " * indent, first.text]
        for a, b in zip(line, line[1:], strict=False):
            kind = _gap(a, b)
            written = b.col - (a.col + len(a.text))
            if kind == _NONE:
                n = 0
            elif kind == _ONE:
                n = 1
            elif kind == _FREE:
                n = 1 if written > 0 else 0
            else:
                n = max(1, written)
            parts.append(" " * n + b.text)
        out.append("".join(parts).rstrip())
        if not stmt_open and code:
            stmt_col, stmt_indent = first.col, indent
        for it in code:
            if it.kind == "LBRACE":
                depth += 1
            elif it.kind == "RBRACE":
                depth = max(0, depth - 1)
        if code:
            stmt_open = code[-1].kind not in ("SEMICOLON", "LBRACE", "RBRACE")
            prev_last = code[-1]
        else:
            prev_last = prev_last if stmt_open else line[-1]
        prev_line = line[-1].line
    return "\n".join(out) + "\n" if out else ""


def _next_code_closes(lines: list[list[_Item]], idx: int) -> bool:
    """Whether the next line with code after lines[idx] begins with `}`."""
    for line in lines[idx + 1 :]:
        code = [it for it in line if it.kind != "COMMENT"]
        if code:
            return line[0].kind == "RBRACE"
    return False


def format_text(text: str, filename: str = "<string>") -> str:
    """``text`` in the canonical layout. Raises :class:`CompileError` if it does not parse."""
    if text.startswith("\ufeff"):
        text = text[1:]
    before = syntax.parse(text, filename)  # CompileError with every syntax error
    items = _items(text)
    out = _layout(items)
    try:
        after = syntax.parse(out, filename)
    except CompileError as e:  # pragma: no cover - a formatter bug
        raise FormatError(f"{filename}: the formatted text does not parse: {e}") from None
    if not same_ast(before, after):
        raise FormatError(f"{filename}: formatting would change the model")
    if _comment_texts(before) != _comment_texts(after):
        raise FormatError(f"{filename}: formatting would lose a comment")
    return out


def _comment_texts(system: ast.System) -> list[str]:
    return [c.text.rstrip() for c in system.comments]
