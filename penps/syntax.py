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
"""

from __future__ import annotations

import difflib
import importlib.resources
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from . import ast
from .diagnostics import CompileError, Diagnostic, Span, error

__all__ = ["parse", "recovering_parse", "parse_file", "get_parser", "KEYWORDS"]

#: Reserved words of the language (they cannot be used as names; ``max`` is also a function).
KEYWORDS = frozenset(
    "system param membrane var enzyme host input output restore run until max "
    "random parallel global for in use as".split()
)

#: Stop collecting syntax errors after this many (the rest are usually consequences).
MAX_ERRORS = 30

#: Deepest nesting of blocks (the system, then membranes) the later stages accept.
MAX_NESTING = 100

_PARSER: Lark | None = None


def grammar_text(name: str) -> str:
    """A grammar shipped in ``grammar/`` (package ``penps_grammar``), e.g. ``"penps.lark"``."""
    try:
        return importlib.resources.files("penps_grammar").joinpath(name).read_text("utf-8")
    except (ModuleNotFoundError, FileNotFoundError, OSError):
        # running from a source tree that was not installed
        return (Path(__file__).resolve().parent.parent / "grammar" / name).read_text("utf-8")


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


# ---------------------------------------------------------------- token descriptions

_PUNCT = {
    "LBRACE": "{",
    "RBRACE": "}",
    "SEMICOLON": ";",
    "COMMA": ",",
    "EQUAL": "=",
    "LPAR": "(",
    "RPAR": ")",
    "LSQB": "[",
    "RSQB": "]",
    "VBAR": "|",
    "ARROW": "->",
    "PLUS": "+",
    "MINUS": "-",
    "POW": "^",
}
_KEYWORD_TYPES = {k.upper(): k for k in KEYWORDS}
_OPERATORS = {"PLUS", "MINUS", "MUL_OP", "POW", "COMP_OP"}
_EXPR_START = {"NAME", "NUMBER", "LPAR", "MINUS"}


def _describe_token(tok: Token) -> str:
    if tok.type == "$END":
        return "end of file"
    if tok.type == "NAME":
        return f"name `{tok}`"
    if tok.type == "NUMBER":
        return f"number `{tok}`"
    if tok.type in _KEYWORD_TYPES:
        return f"keyword `{tok}`"
    return f"`{tok}`"


def _describe_expected(expected: set[str]) -> str:
    exp = set(expected)
    parts: list[str] = []
    if _EXPR_START <= exp:
        exp -= _EXPR_START
        exp.discard("MAX")
        parts.append("an expression")
    ops = exp & _OPERATORS
    exp -= _OPERATORS
    if {"ARROW", "LSQB"} <= exp:
        exp -= {"ARROW", "LSQB", "LPAR"}  # `(` only if the name were a function
        parts.append("`->` or `[enzyme ->]`")
    if "RBRACE" in exp and exp & {"VAR", "ENZYME", "MEMBRANE"}:
        exp -= {"VAR", "ENZYME", "MEMBRANE", "GLOBAL"}
        if parts and parts[0] == "an expression":
            parts.pop(0)
        parts.append("a declaration, a program")
    for t in sorted(exp):
        if t in _PUNCT:
            parts.append(f"`{_PUNCT[t]}`")
        elif t in _KEYWORD_TYPES:
            parts.append(f"`{_KEYWORD_TYPES[t]}`")
        elif t == "NAME":
            parts.append("a name")
        elif t == "NUMBER":
            parts.append("a number")
        elif t == "$END":
            parts.append("end of file")
    if ops and not parts:
        parts.append("an operator")
    if not parts:
        return "something else"
    if len(parts) == 1:
        return parts[0]
    return ", ".join(parts[:-1]) + " or " + parts[-1]


def _tok_span(file: str, tok: Token) -> Span:
    if tok.type == "$END" or tok.line is None:
        line = tok.line or 1
        col = tok.column or 1
        return Span(file, line, col, line, col + 1)
    line, col = tok.line, tok.column or 1
    return Span(file, line, col, tok.end_line or line, tok.end_column or col)


def _after(file: str, tok: Token | None) -> Span:
    """A one-column span just after ``tok`` (where a forgotten `;` or `}` belongs)."""
    if tok is None:
        return Span(file, 1, 1, 1, 2)
    line = tok.end_line or tok.line or 1
    col = tok.end_column or tok.column or 1
    return Span(file, line, col, line, col + 1)


# ---------------------------------------------------------------- lexing


def _lex(
    text: str, file: str, diags: list[Diagnostic], bad_chars: list[int]
) -> tuple[list[Token], list[Token], bool]:
    """Tokens and comments of ``text``; each unexpected character is reported and skipped.

    Returns (tokens, comments, complete); complete is False when lexing gave up early.
    """
    parser = get_parser()
    chars = text
    reported = 0
    while True:
        tokens: list[Token] = []
        try:
            for tok in parser.lex(chars, dont_ignore=False):
                tokens.append(tok)
            break
        except UnexpectedCharacters as e:
            pos = e.pos_in_stream or 0
            bad_chars.append(pos)
            ch = chars[pos]
            shown = f"`{ch}`" if ch.isprintable() and ch != "`" else f"U+{ord(ch):04X}"
            if ch == "`":
                shown = "'`'"
            notes: list[str] = []
            if ch in "\"'":
                notes.append("the language has no strings")
            diags.append(
                error(
                    "E0001",
                    f"unexpected character {shown}",
                    Span(file, e.line or 1, e.column or 1, e.line or 1, (e.column or 1) + 1),
                    *notes,
                )
            )
            reported += 1
            if reported >= MAX_ERRORS:
                return tokens, [], False
            # blank it out (same length, so every position stays right) and lex again
            chars = chars[:pos] + " " + chars[pos + 1 :]
    comments = _comments(chars, tokens)
    return tokens, comments, True


_COMMENT_RX = re.compile(r"#[^\r\n]*|//[^\r\n]*")


def _comments(text: str, tokens: list[Token]) -> list[Token]:
    """Comments are ignored by the parser; find them in the gaps between tokens.

    A gap holds only whitespace and comments, so a left-to-right regex scan is exact. The
    line of each comment is counted on from the previous one (linear in the text).
    """
    out: list[Token] = []
    starts = [0] + [t.end_pos or 0 for t in tokens]
    ends = [t.start_pos or 0 for t in tokens] + [len(text)]
    line, counted = 1, 0  # the line at position `counted`
    for a, b in zip(starts, ends, strict=True):
        for m in _COMMENT_RX.finditer(text, a, b):
            pos = m.start()
            line += text.count("\n", counted, pos)
            counted = pos
            col = pos - (text.rfind("\n", 0, pos) + 1) + 1
            out.append(Token("COMMENT", m.group(0), pos, line, col, line, col + len(m.group(0))))
    return out


# ---------------------------------------------------------------- recovering parser


@dataclass
class _Block:
    kind: str  # "system", "membrane", "host"
    name: str
    opened: Token  # the keyword that opened it


_STMT_KIND = {
    "VAR": "variable declaration",
    "ENZYME": "enzyme declaration",
    "PARAM": "parameter declaration",
    "INPUT": "`input` list",
    "OUTPUT": "`output` list",
    "RESTORE": "`restore` list",
    "RUN": "`run` line",
}


class _Parser:
    """Feeds tokens to Lark's interactive parser, collecting errors and recovering."""

    def __init__(self, tokens: list[Token], file: str, diags: list[Diagnostic], complete: bool):
        self.tokens = tokens
        self.file = file
        self.diags = diags
        self.complete = complete
        self.blocks: list[_Block] = []
        self.closed: list[tuple[_Block, Token]] = []  # every closed block with its `}`
        self.errors = 0
        self.keyword_noted = False
        self.muted = False
        # where the lexer blanked out a bad character: a parse error in the same statement
        # is a consequence of it and is not reported again
        self.lex_error_pos: list[int] = []

    # -- helpers

    def _eof(self) -> Token:
        last = self.tokens[-1] if self.tokens else None
        if last is None:
            return Token("$END", "", 0, 1, 1, 1, 1)
        return Token.new_borrow_pos("$END", "", last)

    def _tok(self, i: int) -> Token:
        return self.tokens[i] if i < len(self.tokens) else self._eof()

    def _report(self, d: Diagnostic) -> None:
        if self.muted:
            return
        self.errors += 1
        if self.errors <= MAX_ERRORS:
            self.diags.append(d)

    def _try(self, ip: Any, toks: list[Token]) -> bool:
        """Whether ``toks`` can be fed from ``ip`` (on a copy) without an error."""
        c = ip.copy(deepcopy_values=False)
        try:
            for t in toks:
                if t.type == "$END":
                    c.feed_eof(t)
                    return True
                c.feed_token(t)
        except UnexpectedInput:
            return False
        return True

    def _lookahead(self, i: int, n: int = 3) -> list[Token]:
        out = [self._tok(j) for j in range(i, min(i + n, len(self.tokens)))]
        if i + n > len(self.tokens):
            out.append(self._eof())
        return out

    def _update_blocks(self, i: int) -> None:
        tok = self.tokens[i]
        if tok.type == "LBRACE":
            prev = [self.tokens[j] for j in range(max(0, i - 3), i)]
            types = [t.type for t in prev]
            if types[-2:] and types[-1] == "HOST":
                self.blocks.append(_Block("host", "", prev[-1]))
            elif len(types) >= 2 and types[-2] == "SYSTEM":
                self.blocks.append(_Block("system", str(prev[-1]), prev[-2]))
            elif len(types) >= 2 and types[-2] == "MEMBRANE":
                self.blocks.append(_Block("membrane", str(prev[-1]), prev[-2]))
            elif len(types) >= 3 and types[-3] == "MEMBRANE":
                self.blocks.append(_Block("membrane", str(prev[-2]), prev[-3]))
            else:
                self.blocks.append(_Block("block", "", tok))
        elif tok.type == "RBRACE" and self.blocks:
            self.closed.append((self.blocks.pop(), tok))

    def _indentation_hint(self) -> list[str]:
        """A note naming the block whose `}` is probably missing, judged by indentation.

        A `}` that starts its line left of the keyword that opened the block it closed
        most likely was meant for an outer block.
        """
        line_start: dict[int, Token] = {}
        for t in self.tokens:
            if t.line is not None and t.line not in line_start:
                line_start[t.line] = t
        for block, closer in self.closed:
            if line_start.get(closer.line or 0) is not closer or block.opened.line == closer.line:
                continue
            if (closer.column or 0) < (block.opened.column or 0):
                return [
                    f"judging by indentation, {self._block_text(block)} is the one without its"
                    f" `}}`: the `}}` at {closer.line}:{closer.column} lines up with an outer"
                    " block"
                ]
        return []

    @staticmethod
    def _block_text(b: _Block) -> str:
        where = f"{b.opened.line}:{b.opened.column}"
        if b.kind == "host":
            return f"the `host` block (opened at {where})"
        if b.name:
            return f"{b.kind} `{b.name}` (opened at {where})"
        return f"the block opened at {where}"

    # -- main loop

    def run(self) -> Tree | None:
        parser = get_parser()
        ip = parser.parse_interactive()
        snapshot = ip.copy(deepcopy_values=False)
        snap_depth = 0
        stmt_start = 0
        i = 0
        n = len(self.tokens)
        budget = 4 * n + 16  # every pass feeds, repairs or skips; this only guards against bugs
        while budget > 0:
            budget -= 1
            tok = self._tok(i)
            try:
                if tok.type == "$END":
                    return ip.feed_eof(tok)
                ip.feed_token(tok)
            except UnexpectedToken:
                if tok.type == "$END" and not self.complete:
                    return None  # the lexer gave up; the end is not real
                expected = set(ip.accepts())
                lo = self._tok(stmt_start).start_pos or 0
                hi = tok.start_pos if tok.type != "$END" else None
                self.muted = any(lo <= p and (hi is None or p <= hi) for p in self.lex_error_pos)
                action = self._recover(ip, i, expected, stmt_start)
                self.muted = False
                if action is None:
                    if tok.type == "$END" or snap_depth == 0:
                        # at the end, or before `system NAME {`: nothing sensible follows
                        return None
                    # skip to the end of the statement, resume from its start
                    ip = snapshot.copy(deepcopy_values=False)
                    del self.blocks[snap_depth:]
                    i = self._skip(ip, i)
                    if i < 0:
                        return None
                    stmt_start = i
                    continue
                kind, new_ip, new_i = action
                ip = new_ip
                if kind == "done":
                    return ip
                i = new_i
                if kind == "semicolon":  # a repaired `;` ends the statement like a real one
                    snapshot = ip.copy(deepcopy_values=False)
                    snap_depth = len(self.blocks)
                    stmt_start = i
                continue
            self._update_blocks(i)
            if len(self.blocks) > MAX_NESTING:
                self._report(
                    error(
                        "E0007",
                        f"blocks are nested more than {MAX_NESTING} deep here",
                        _tok_span(self.file, tok),
                        "membrane trees that deep are not supported",
                    )
                )
                return None
            i += 1
            if tok.type in ("SEMICOLON", "LBRACE", "RBRACE"):
                snapshot = ip.copy(deepcopy_values=False)
                snap_depth = len(self.blocks)
                stmt_start = i
            if i > n:
                return None
        return None

    def _skip(self, ip: Any, i: int) -> int:
        """Index to resume at after skipping the rest of a bad statement from token ``i``."""
        depth = 0
        j = i
        n = len(self.tokens)
        while j < n:
            t = self.tokens[j]
            if t.type == "LBRACE":
                depth += 1
            elif t.type == "RBRACE":
                if depth == 0:
                    if self._try(ip, [t]):
                        return j
                    j += 1  # a stray `}`: drop it
                    continue
                depth -= 1
                if depth == 0:
                    return j + 1
            elif t.type == "SEMICOLON" and depth == 0:
                return j + 1
            j += 1
        return n

    def _recover(
        self, ip: Any, i: int, expected: set[str], stmt_start: int
    ) -> tuple[str, Any, int] | None:
        """Report the error at token ``i`` and try a one-token repair.

        Returns (kind, parser, next index) when a repair fits, None to skip the statement.
        """
        tok = self._tok(i)
        prev = self.tokens[i - 1] if 0 < i <= len(self.tokens) else None
        file = self.file
        first = self._tok(stmt_start)
        stmt_kind = _STMT_KIND.get(first.type, "program")
        if first.type in ("MEMBRANE", "HOST", "SYSTEM") or stmt_start >= len(self.tokens):
            stmt_kind = "item"

        # a forgotten `}` at the end of the file
        if tok.type == "$END" and "RBRACE" in expected and self.blocks:
            inner = self.blocks[-1]
            unclosed = [f"also unclosed: {self._block_text(b)}" for b in reversed(self.blocks[:-1])]
            unclosed += self._indentation_hint()
            self._report(
                error(
                    "E0003",
                    f"expected `}}` to close {self._block_text(inner)}",
                    _after(file, prev),
                    *unclosed,
                )
            )
            c = ip.copy(deepcopy_values=False)
            try:
                for _ in range(len(self.blocks) + 1):
                    if "RBRACE" not in c.accepts():
                        break
                    c.feed_token(Token.new_borrow_pos("RBRACE", "}", tok))
                return ("done", c.feed_eof(tok), i)
            except UnexpectedInput:
                return ("done", None, i)

        # a forgotten `;`
        if "SEMICOLON" in expected:
            semi = Token.new_borrow_pos("SEMICOLON", ";", prev if prev is not None else tok)
            fits = self._try(ip, [semi, *self._lookahead(i)])
            if fits or (prev is not None and tok.line != prev.end_line):
                self._report(
                    error("E0002", f"expected `;` after the {stmt_kind}", _after(file, prev))
                )
                if fits:
                    c = ip.copy(deepcopy_values=False)
                    c.feed_token(semi)
                    return ("semicolon", c, i)
                return None

        span = _tok_span(file, tok)
        notes: list[str] = []
        block = self.blocks[-1] if self.blocks else None
        in_membrane = block is not None and block.kind == "membrane" and i == stmt_start
        if tok.type == "PARAM" and in_membrane:
            msg = "parameters are declared at system level, not inside a membrane"
        elif tok.type == "HOST" and in_membrane:
            msg = "the `host` block belongs at system level, not inside a membrane"
        elif tok.type in _KEYWORD_TYPES and "NAME" in expected:
            # a keyword where a name belongs: report, then read it as that name
            if not self.keyword_noted:
                notes.append("keywords: " + ", ".join(sorted(KEYWORDS)))
                self.keyword_noted = True
            self._report(
                error("E0004", f"`{tok}` is a keyword and cannot be used as a name", span, *notes)
            )
            as_name = Token.new_borrow_pos("NAME", str(tok), tok)
            if self._try(ip, [as_name, *self._lookahead(i + 1)]):
                c = ip.copy(deepcopy_values=False)
                c.feed_token(as_name)
                return ("resume", c, i + 1)
            return None
        elif tok.type in ("VAR", "ENZYME") and block is not None and block.kind == "system":
            msg = f"`{tok}` declarations belong inside a membrane, not at system level"
        elif tok.type == "SEMICOLON" and prev is not None and prev.type == "SEMICOLON":
            msg = "a stray `;` (an empty statement)"
        elif tok.type == "COMP_OP" and prev is not None:
            msg = "comparisons cannot be chained (`a < b < c`); add parentheses"
        elif tok.type == "$END" and not self.tokens:
            msg = "the file is empty; expected `system NAME { ... }`"
        elif tok.type == "$END":
            msg = f"unexpected end of file; expected {_describe_expected(expected)}"
        elif tok.type == "RBRACE" and not self.blocks:
            msg = "unexpected `}`; there is no open block to close"
        else:
            msg = f"unexpected {_describe_token(tok)}; expected {_describe_expected(expected)}"
            if (
                tok.type == "NAME"
                and prev is not None
                and prev.type == "NUMBER"
                and prev.end_pos == tok.start_pos
            ):
                notes.append(f"to multiply, write `{prev}*{tok}`")
            if tok.type == "EQUAL" and "COMP_OP" in expected:
                notes.append(
                    "there is no assignment: a program is written `F -> 1|x`; "
                    "to compare, write `==`"
                )
            if (
                expected <= {"VBAR", "NUMBER", "MINUS"}
                and prev is not None
                and ("VBAR" in expected or prev.type in ("ARROW", "PLUS", "RSQB"))
            ):
                notes.append("a repartition term is `coefficient|target`, e.g. `1|x`")
            if tok.type == "RSQB" and "ARROW" in expected:
                notes.append("an enzymatic program is written `F [e ->] 1|x`")
            opened = next(
                (self.tokens[j] for j in range(i - 1, max(-1, i - 4), -1)
                 if self.tokens[j].type == "INDEXED"),
                None,
            )  # fmt: skip
            if tok.type == "ARROW" and opened is not None:
                notes.append(
                    f"`{opened}` opens an index (no space before `[`); for an enzyme, write "
                    f"`{str(opened)[:-1]} [e ->]`"
                )
            if not self.blocks and tok.type != "SYSTEM" and i == 0:
                notes.append("a model is written `system NAME { ... }`")
        self._report(error("E0001", msg, span, *notes))
        return None


# ---------------------------------------------------------------- tree -> AST

#: Deepest expression accepted (operators and calls on the longest path). Later stages
#: walk expressions recursively and generated code nests one pair of parentheses per
#: level (Python allows 200), so a limit here keeps every stage safe.
MAX_EXPR_DEPTH = 150


def _tree_depth(t: Tree | Token) -> int:
    """Nesting depth of a parse tree, computed without recursion."""
    best = 0
    stack: list[tuple[Any, int]] = [(t, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, Tree):
            best = max(best, d)
            stack.extend((c, d + 1) for c in node.children)
    return best


def _meta_span(file: str, tree: Tree) -> Span:
    m = tree.meta
    if getattr(m, "empty", True):
        return Span(file, 0, 0, 0, 0)
    return Span(file, m.line, m.column, m.end_line, m.end_column)


class _Builder:
    """Turns Lark's parse tree into AST nodes; reports E0105/E0303/E0304 while at it."""

    def __init__(self, file: str, diags: list[Diagnostic]):
        self.file = file
        self.diags = diags

    def span(self, node: Tree | Token) -> Span:
        if isinstance(node, Token):
            return _tok_span(self.file, node)
        return _meta_span(self.file, node)

    # -- expressions

    def top_expr(self, t: Tree | Token) -> ast.Expr:
        """A whole expression, refused (E0006) if nested deeper than MAX_EXPR_DEPTH."""
        depth = _tree_depth(t)
        if depth > MAX_EXPR_DEPTH:
            span = self.span(t)
            self.diags.append(
                error(
                    "E0006",
                    f"this expression is nested {depth} levels deep; the limit is {MAX_EXPR_DEPTH}",
                    Span(span.file, span.line, span.col, span.line, span.col + 1),
                    "every operator counts one level: a sum of n terms is n levels deep",
                    "split it over several programs or intermediate variables",
                )
            )
            return ast.Num(span, 0.0)
        return self.expr(t)

    def expr(self, t: Tree | Token) -> ast.Expr:
        if isinstance(t, Token):  # only via inlined rules; never expected
            return (
                ast.Num(self.span(t), float(t))
                if t.type == "NUMBER"
                else ast.Name(self.span(t), str(t))
            )
        d = t.data
        span = self.span(t)
        if d == "number":
            return ast.Num(span, self.number(t.children[0]))
        if d == "name":
            return ast.Name(span, str(t.children[0]))
        if d == "iname":
            base, indices, _ = self.ref(t.children[0])
            return ast.Name(span, base, indices)
        if d == "neg":
            return ast.Unary(span, "-", self.expr(t.children[1]))
        if d in ("binary", "compare"):
            left, op, right = t.children
            return ast.Binary(span, str(op), self.expr(left), self.expr(right))
        if d == "call":
            fname = t.children[0]
            args = tuple(self.expr(a) for a in t.children[1:] if a is not None)
            return ast.Call(span, str(fname), args, func_span=self.span(fname))
        raise AssertionError(f"unknown expression node {d}")

    def number(self, tok: Any) -> float:
        value = float(str(tok))
        if not math.isfinite(value):
            self.diags.append(
                error(
                    "E0005",
                    f"the number `{tok}` is too large for double precision",
                    self.span(tok),
                    "the largest double is about 1.8e308",
                )
            )
            return 0.0
        return value

    def signed(self, t: Tree) -> float:
        toks = t.children
        value = self.number(toks[-1])
        return -value if len(toks) == 2 else value

    # -- structure

    def system(self, t: Tree) -> ast.System:
        name_tok = t.children[0]
        params: list[ast.Param] = []
        skins: list[ast.Membrane] = []
        hosts: list[tuple[Tree, ast.Host]] = []
        for item in t.children[1:]:
            if not isinstance(item, Tree):
                continue
            if item.data == "param_decl":
                for pd in item.children:
                    if isinstance(pd, Tree):
                        params.append(
                            ast.Param(
                                str(pd.children[0]), self.signed(pd.children[1]), self.span(pd)
                            )
                        )
            elif item.data == "membrane":
                skins.append(self.membrane(item))
            elif item.data == "host":
                host = self.host(item)
                if hosts:
                    first = hosts[0][0]
                    self.diags.append(
                        error(
                            "E0304",
                            "a second `host` block; a system has at most one",
                            Span(
                                self.file,
                                item.meta.line,
                                item.meta.column,
                                item.meta.line,
                                item.meta.column + 4,
                            ),
                            f"the first `host` block is at {first.meta.line}:{first.meta.column}",
                        )
                    )
                else:
                    hosts.append((item, host))
        span = self.span(t)
        if not skins:
            self.diags.append(
                error(
                    "E0105",
                    f"system `{name_tok}` has no membrane; it needs exactly one top-level "
                    "membrane (the skin)",
                    self.span(name_tok),
                )
            )
            skin = ast.Membrane("", span, span)
        else:
            skin = skins[0]
            for extra in skins[1:]:
                self.diags.append(
                    error(
                        "E0105",
                        f"a second top-level membrane `{extra.name}`; a system has exactly one "
                        "skin membrane",
                        extra.name_span,
                        f"the skin is `{skin.name}` ({skin.name_span.line}:{skin.name_span.col});"
                        " nest the other membranes inside it",
                    )
                )
        return ast.System(
            name=str(name_tok),
            span=span,
            skin=skin,
            params=tuple(params),
            host=hosts[0][1] if hosts else None,
        )

    def ref(self, node: Tree | Token) -> tuple[str, tuple[ast.Expr, ...], Span]:
        """A name or an indexed name ``x[i, j]``: (base name, index expressions, span)."""
        if isinstance(node, Token):
            return str(node), (), self.span(node)
        head = node.children[0]
        indices = tuple(self.top_expr(c) for c in node.children[1:] if c is not None)
        return str(head)[:-1], indices, self.span(node)

    def family(self, t: Tree) -> tuple[str, Span, ast.Expr, ast.Expr]:
        """The head ``for NAME in lo..hi`` of a family: (variable, its span, lo, hi)."""
        var_tok, lo, hi = t.children[1], t.children[2], t.children[3]
        return str(var_tok), self.span(var_tok), self.top_expr(lo), self.top_expr(hi)

    def membrane(self, t: Tree) -> ast.Membrane:
        name, indices, name_span = self.ref(t.children[0])
        mode = ast.AUTO
        mode_span = ast.NOWHERE
        decls: list[ast.VarDecl] = []
        programs: list[ast.Program] = []
        children: list[ast.Membrane] = []
        families: list[ast.Family] = []
        uses: list[ast.Use] = []
        items = t.children[1:]
        if t.data == "family":
            items = t.children[4:]
        for item in items:
            if not isinstance(item, Tree):
                continue
            if item.data == "family":
                var, var_span, lo, hi = self.family(item)
                body = self.membrane(item)
                at = (len(decls), len(programs), len(children))
                families.append(ast.Family(var, var_span, lo, hi, self.span(item), body, at))
            elif item.data == "use":
                uses.append(self.use(item, (len(decls), len(programs), len(children))))
            elif item.data == "mode":
                mtok = item.children[0]
                assert isinstance(mtok, Token)
                mode_span = self.span(mtok)
                mode = self.mode(mtok, mode_span)
            elif item.data in ("var_decl", "enzyme_decl"):
                kind = ast.VAR if item.data == "var_decl" else ast.ENZYME
                for d in item.children:
                    if isinstance(d, Tree):
                        decls.append(self.decl(d, kind))
            elif item.data == "program":
                programs.append(self.program(item))
            elif item.data == "membrane":
                children.append(self.membrane(item))
        return ast.Membrane(
            name="" if t.data == "family" else name,
            span=self.span(t),
            name_span=name_span,
            mode=mode,
            mode_span=mode_span,
            decls=tuple(decls),
            programs=tuple(programs),
            children=tuple(children),
            indices=() if t.data == "family" else indices,
            families=tuple(families),
            uses=tuple(uses),
        )

    def use(self, t: Tree, at: tuple[int, int, int]) -> ast.Use:
        path_tok = t.children[1]
        name, indices, name_span = self.ref(t.children[2])
        mode, mode_span = ast.AUTO, ast.NOWHERE
        overrides: list[tuple[str, ast.Expr, Span]] = []
        for item in t.children[3:]:
            if isinstance(item, Tree) and item.data == "mode":
                mtok = item.children[0]
                assert isinstance(mtok, Token)
                mode_span = self.span(mtok)
                mode = self.mode(mtok, mode_span)
            elif isinstance(item, Tree) and item.data == "use_set":
                ptok = item.children[0]
                overrides.append((str(ptok), self.top_expr(item.children[1]), self.span(ptok)))
        return ast.Use(
            path=str(path_tok)[1:-1],
            path_span=self.span(path_tok),
            name=name,
            indices=indices,
            name_span=name_span,
            span=self.span(t),
            mode=mode,
            mode_span=mode_span,
            overrides=tuple(overrides),
            at=at,
        )

    def mode(self, tok: Token, span: Span) -> str:
        """The derivation mode a mode word names (``all`` and ``sequential`` are not
        reserved words, so any name parses here and is judged now: E0008)."""
        word = str(tok)
        if word in ast.PLAIN_MODES or word in ast.ENZYMATIC_MODES:
            return word
        known = (*ast.ENZYMATIC_MODES, *ast.PLAIN_MODES)
        near = difflib.get_close_matches(word, known, n=1, cutoff=0.6)
        notes = [f"did you mean `{near[0]}`?"] if near else []
        notes.append("the modes are " + ", ".join(f"`{m}`" for m in known))
        self.diags.append(error("E0008", f"unknown derivation mode `{word}`", span, *notes))
        return ast.AUTO

    def decl(self, t: Tree, kind: str) -> ast.VarDecl:
        name, indices, name_span = self.ref(t.children[0])
        init_tree = t.children[1] if len(t.children) > 1 else None
        if init_tree is None:
            init: ast.Expr = ast.Num(name_span, 0.0)
        else:
            init = self.top_expr(init_tree)
        return ast.VarDecl(name, kind, init, self.span(t), indices)

    def program(self, t: Tree) -> ast.Program:
        children = list(t.children)
        nonlocal_ = False
        if isinstance(children[0], Token) and children[0].type == "GLOBAL":
            nonlocal_ = True
            children = children[1:]
        production = self.top_expr(children[0])
        arrow = children[1]
        enzyme = None
        if arrow.data == "enzyme_arrow":
            ename, eindices, espan = self.ref(arrow.children[0])
            enzyme = ast.Name(espan, ename, eindices)
        targets = []
        for term in children[2:]:
            if isinstance(term, Tree) and term.data == "term":
                coef_tree, name_node = term.children
                tname, tindices, tspan = self.ref(name_node)
                targets.append(
                    ast.Target(
                        coef=self.signed(coef_tree),
                        name=tname,
                        span=self.span(term),
                        name_span=tspan,
                        coef_span=self.span(coef_tree),
                        indices=tindices,
                    )
                )
        return ast.Program(
            production=production,
            targets=tuple(targets),
            span=self.span(t),
            enzyme=enzyme,
            nonlocal_=nonlocal_,
        )

    def host(self, t: Tree) -> ast.Host:
        inputs: list[ast.Name] = []
        outputs: list[ast.Name] = []
        restore: list[ast.Name] = []
        steps = 1
        until: ast.Expr | None = None
        steps_span = ast.NOWHERE
        first_run: Token | None = None
        families: list[ast.HostFamily] = []
        lists = {"host_input": inputs, "host_output": outputs, "host_restore": restore}
        items = t.children[4:] if t.data == "host_family" else t.children
        for item in items:
            if not isinstance(item, Tree):
                continue
            if item.data in lists:
                names = item.children[0]
                for node in names.children:
                    if node is not None:
                        name, indices, span = self.ref(node)
                        lists[item.data].append(ast.Name(span, name, indices))
                continue
            if item.data == "host_family":
                var, var_span, lo, hi = self.family(item)
                at = (len(inputs), len(outputs), len(restore))
                body = self.host(item)
                families.append(ast.HostFamily(var, var_span, lo, hi, self.span(item), body, at))
                continue
            run_tok = item.children[0]
            if t.data == "host_family":
                self.diags.append(
                    error(
                        "E0607",
                        "a `run` line inside a family; a host block has one, outside families",
                        self.span(run_tok),
                    )
                )
                continue
            if first_run is not None:
                self.diags.append(
                    error(
                        "E0304",
                        "a second `run` line; a host block has exactly one",
                        self.span(run_tok),
                        f"the first `run` is at {first_run.line}:{first_run.column}",
                    )
                )
                continue
            assert isinstance(run_tok, Token)
            first_run = run_tok
            if item.data == "host_run":
                count_tree = item.children[1]
            else:
                until = self.top_expr(item.children[1])
                count_tree = item.children[-1]
            steps_span = self.span(count_tree)
            value = self.signed(count_tree)
            if value != int(value) or abs(value) >= 2**62:
                self.diags.append(
                    error(
                        "E0303",
                        "the step count must be a whole number >= 1, not "
                        f"{count_tree.children[-1]}",
                        steps_span,
                    )
                )
                steps = 1
            else:
                steps = int(value)
        return ast.Host(
            span=self.span(t),
            inputs=tuple(inputs),
            outputs=tuple(outputs),
            restore=tuple(restore),
            steps=steps,
            until=until,
            steps_span=steps_span,
            families=tuple(families),
        )


# ---------------------------------------------------------------- the fast path

# One pass over a valid file, straight to the AST. It accepts exactly the grammar's
# language with the grammar's spans (a parenthesised expression's own span excludes its
# parentheses, the node around it includes them, as Lark's propagated positions do); on
# anything else (a syntax error, a value the builder reports, a nesting beyond the limits)
# it gives up and :func:`parse` runs the error-recovering parser for the diagnostics.

_FAST_TOKEN = re.compile(
    r"(?P<ws>[ \t\f\r]+)"
    r"|(?P<nl>\n)"
    r"|(?P<comment>#[^\r\n]*|//[^\r\n]*)"
    r"|(?P<NUMBER>(?:\d+\.(?!\.)\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<STRING>\"[^\"\n]*\")"
    r"|(?P<INDEXED>[A-Za-z_][A-Za-z0-9_]*\[)"  # a name and the `[` right after it
    r"|(?P<ONE_PARALLEL>one-parallel)"
    r"|(?P<NAME>[A-Za-z_][A-Za-z0-9_]*)"
    r"|(?P<COMP><=|>=|==|!=|<|>)"
    r"|(?P<op>->|\.\.|[-+*/%^{}();,=\[\]|])"
)
_MUL = {"*": "MUL", "/": "MUL", "%": "MUL"}


#: An expression as the fast path builds it: (node, depth, then the start line and column
#: and the end line and column of its container: with its parentheses, if it has them).
_Res = tuple[ast.Expr, int, int, int, int, int]
_T = TypeVar("_T")


class _GiveUp(Exception):
    """The fast path met something only the full parser reports properly."""


class _FastParser:
    """Recursive descent over the grammar of ``grammar/penps.lark`` for valid files."""

    def __init__(self, text: str, file: str):
        self.file = file
        kinds: list[str] = []
        texts: list[str] = []
        lines: list[int] = []
        cols: list[int] = []
        self.comments: list[ast.Comment] = []
        pos, line, line_start, n = 0, 1, 0, len(text)
        match = _FAST_TOKEN.match
        while pos < n:
            m = match(text, pos)
            if m is None:
                raise _GiveUp
            kind = m.lastgroup or ""
            end = m.end()
            if kind == "nl":
                line += 1
                line_start = end
            elif kind != "ws":
                word = m.group()
                col = pos - line_start + 1
                if kind == "comment":
                    span = Span(file, line, col, line, col + len(word))
                    self.comments.append(ast.Comment(word, span))
                else:
                    if kind == "NAME":
                        if word in KEYWORDS:
                            kind = word
                    elif kind == "op":
                        kind = _MUL.get(word, word)
                    kinds.append(kind)
                    texts.append(word)
                    lines.append(line)
                    cols.append(col)
            pos = end
        kinds.append("$END")
        texts.append("")
        lines.append(line)
        cols.append(pos - line_start + 1)
        self.kinds, self.texts, self.lines, self.cols = kinds, texts, lines, cols
        self.i = 0

    # -- tokens

    def expect(self, kind: str) -> int:
        i = self.i
        if self.kinds[i] != kind:
            raise _GiveUp
        self.i = i + 1
        return i

    def tspan(self, i: int) -> Span:
        line, col = self.lines[i], self.cols[i]
        return Span(self.file, line, col, line, col + len(self.texts[i]))

    def between(self, i: int, j: int) -> Span:
        """From the start of token i to the end of token j."""
        return Span(
            self.file, self.lines[i], self.cols[i], self.lines[j], self.cols[j] + len(self.texts[j])
        )

    def number(self, i: int) -> float:
        value = float(self.texts[i])
        if not math.isfinite(value):
            raise _GiveUp  # E0005
        return value

    def signed(self) -> tuple[float, int, int]:
        """A signed number: (value, first token, last token)."""
        first = self.i
        negative = self.kinds[first] == "-"
        if negative:
            self.i += 1
        last = self.expect("NUMBER")
        value = self.number(last)
        return (-value if negative else value), first, last

    # -- expressions

    def top_expr(self) -> _Res:
        r = self.expr()
        if r[1] > MAX_EXPR_DEPTH:
            raise _GiveUp  # E0006
        return r

    def _binary(self, op: str, a: _Res, b: _Res) -> _Res:
        span = Span(self.file, a[2], a[3], b[4], b[5])
        depth = 1 + (a[1] if a[1] > b[1] else b[1])
        return ast.Binary(span, op, a[0], b[0]), depth, a[2], a[3], b[4], b[5]

    def expr(self) -> _Res:
        left = self.sum()
        if self.kinds[self.i] == "COMP":
            op = self.texts[self.i]
            self.i += 1
            left = self._binary(op, left, self.sum())
            if self.kinds[self.i] == "COMP":
                raise _GiveUp  # chained comparison
        return left

    def sum(self) -> _Res:
        left = self.product()
        kinds = self.kinds
        while kinds[self.i] in ("+", "-"):
            op = self.texts[self.i]
            self.i += 1
            left = self._binary(op, left, self.product())
        return left

    def product(self) -> _Res:
        left = self.unary()
        kinds = self.kinds
        while kinds[self.i] == "MUL":
            op = self.texts[self.i]
            self.i += 1
            left = self._binary(op, left, self.unary())
        return left

    def unary(self) -> _Res:
        i = self.i
        if self.kinds[i] == "-":
            self.i = i + 1
            r = self.unary()
            span = Span(self.file, self.lines[i], self.cols[i], r[4], r[5])
            return ast.Unary(span, "-", r[0]), r[1] + 1, self.lines[i], self.cols[i], r[4], r[5]
        base = self.atom()
        if self.kinds[self.i] == "^":
            self.i += 1
            return self._binary("^", base, self.unary())
        return base

    def atom(self) -> _Res:
        i = self.i
        kind = self.kinds[i]
        if kind == "NUMBER":
            self.i = i + 1
            s = self.tspan(i)
            return ast.Num(s, self.number(i)), 1, s.line, s.col, s.end_line, s.end_col
        if kind == "NAME" or kind == "max":
            if self.kinds[i + 1] != "(":
                if kind == "max":
                    raise _GiveUp
                self.i = i + 1
                s = self.tspan(i)
                return ast.Name(s, self.texts[i]), 1, s.line, s.col, s.end_line, s.end_col
            self.i = i + 2
            args: list[ast.Expr] = []
            depth = 0
            if self.kinds[self.i] != ")":
                args, depth = self.expr_list(self.expr)
            close = self.expect(")")
            s = self.between(i, close)
            call = ast.Call(s, self.texts[i], tuple(args), func_span=self.tspan(i))
            return call, depth + 1, s.line, s.col, s.end_line, s.end_col
        if kind == "(":
            self.i = i + 1
            r = self.expr()
            close = self.expect(")")
            end = self.cols[close] + 1
            return r[0], r[1], self.lines[i], self.cols[i], self.lines[close], end
        if kind == "INDEXED":
            name, indices, s, depth = self.indexed()
            # the grammar's tree: iname > indexed > the index expressions
            return ast.Name(s, name, indices), depth + 2, s.line, s.col, s.end_line, s.end_col
        raise _GiveUp

    def indexed(self) -> tuple[str, tuple[ast.Expr, ...], Span, int]:
        """``x[e, ...]``: (base name, indices, span, deepest index)."""
        first = self.expect("INDEXED")
        indices, depth = self.expr_list(self.top_expr)
        close = self.expect("]")
        return self.texts[first][:-1], tuple(indices), self.between(first, close), depth

    def expr_list(self, item: Callable[[], _Res]) -> tuple[list[ast.Expr], int]:
        """``e ("," e)*``: the expressions and the deepest one's depth."""
        out: list[ast.Expr] = []
        depth = 0
        while True:
            r = item()
            out.append(r[0])
            depth = r[1] if r[1] > depth else depth
            if self.kinds[self.i] != ",":
                return out, depth
            self.i += 1

    def ref(self) -> tuple[str, tuple[ast.Expr, ...], Span]:
        """A name or an indexed name: (base name, indices, span)."""
        if self.kinds[self.i] == "INDEXED":
            name, indices, span, _ = self.indexed()
            return name, indices, span
        n = self.expect("NAME")
        return self.texts[n], (), self.tspan(n)

    def family_head(self) -> tuple[int, str, Span, ast.Expr, ast.Expr]:
        """``for NAME in lo..hi {``: (first token, variable, its span, lo, hi)."""
        first = self.expect("for")
        var = self.expect("NAME")
        self.expect("in")
        lo = self.top_expr()[0]
        self.expect("..")
        hi = self.top_expr()[0]
        self.expect("{")
        return first, self.texts[var], self.tspan(var), lo, hi

    # -- structure

    def statement(self, item: Callable[[], _T]) -> list[_T]:
        """``item ("," item)* ";"``"""
        out = [item()]
        while self.kinds[self.i] == ",":
            self.i += 1
            out.append(item())
        self.expect(";")
        return out

    def param(self) -> ast.Param:
        name = self.expect("NAME")
        self.expect("=")
        value, _, last = self.signed()
        return ast.Param(self.texts[name], value, self.between(name, last))

    def decl(self, kind: str) -> ast.VarDecl:
        name, indices, nspan = self.ref()
        if self.kinds[self.i] == "=":
            self.i += 1
            r = self.top_expr()
            span = Span(self.file, nspan.line, nspan.col, r[4], r[5])
            return ast.VarDecl(name, kind, r[0], span, indices)
        return ast.VarDecl(name, kind, ast.Num(nspan, 0.0), nspan, indices)

    def var_decl(self) -> ast.VarDecl:
        return self.decl(ast.VAR)

    def enzyme_decl(self) -> ast.VarDecl:
        return self.decl(ast.ENZYME)

    def name(self) -> ast.Name:
        name, indices, span = self.ref()
        return ast.Name(span, name, indices)

    def system(self) -> ast.System:
        start = self.expect("system")
        name = self.expect("NAME")
        self.expect("{")
        params: list[ast.Param] = []
        skins: list[ast.Membrane] = []
        host: ast.Host | None = None
        depth = 1
        while True:
            kind = self.kinds[self.i]
            if kind == "param":
                self.i += 1
                params += self.statement(self.param)
            elif kind == "membrane":
                skins.append(self.membrane(depth + 1))
            elif kind == "host":
                if host is not None:
                    raise _GiveUp  # E0304
                host = self.host()
            else:
                break
        close = self.expect("}")
        self.expect("$END")
        if len(skins) != 1:
            raise _GiveUp  # E0105
        return ast.System(
            name=self.texts[name],
            span=self.between(start, close),
            skin=skins[0],
            params=tuple(params),
            host=host,
            comments=tuple(self.comments),
        )

    def membrane(self, depth: int) -> ast.Membrane:
        if depth > MAX_NESTING:
            raise _GiveUp  # E0007
        start = self.expect("membrane")
        name, indices, name_span = self.ref()
        mode, mode_span = self.mode()
        self.expect("{")
        decls, programs, children, families, uses, close = self.body(depth)
        return ast.Membrane(
            name=name,
            span=self.between(start, close),
            name_span=name_span,
            mode=mode,
            mode_span=mode_span,
            decls=tuple(decls),
            programs=tuple(programs),
            children=tuple(children),
            indices=indices,
            families=tuple(families),
            uses=tuple(uses),
        )

    def body(
        self, depth: int
    ) -> tuple[
        list[ast.VarDecl],
        list[ast.Program],
        list[ast.Membrane],
        list[ast.Family],
        list[ast.Use],
        int,
    ]:
        """The items of a membrane or a family up to its ``}`` (the index of the ``}``)."""
        decls: list[ast.VarDecl] = []
        programs: list[ast.Program] = []
        children: list[ast.Membrane] = []
        families: list[ast.Family] = []
        uses: list[ast.Use] = []
        kinds = self.kinds
        while True:
            kind = kinds[self.i]
            if kind == "use":
                uses.append(self.use((len(decls), len(programs), len(children))))
            elif kind == "var" or kind == "enzyme":
                self.i += 1
                decls += self.statement(self.var_decl if kind == "var" else self.enzyme_decl)
            elif kind == "membrane":
                children.append(self.membrane(depth + 1))
            elif kind == "for":
                if depth + 1 > MAX_NESTING:
                    raise _GiveUp  # E0007
                at = (len(decls), len(programs), len(children))
                first, var, var_span, lo, hi = self.family_head()
                d, p, c, f, u, close = self.body(depth + 1)
                span = self.between(first, close)
                inner = ast.Membrane(
                    name="",
                    span=span,
                    name_span=self.tspan(first),
                    decls=tuple(d),
                    programs=tuple(p),
                    children=tuple(c),
                    families=tuple(f),
                    uses=tuple(u),
                )
                families.append(ast.Family(var, var_span, lo, hi, span, inner, at))
            elif kind == "}":
                break
            else:
                programs.append(self.program())
                self.expect(";")
        return decls, programs, children, families, uses, self.expect("}")

    def use(self, at: tuple[int, int, int]) -> ast.Use:
        start = self.expect("use")
        path = self.expect("STRING")
        self.expect("as")
        name, indices, name_span = self.ref()
        mode, mode_span = self.mode()
        overrides: list[tuple[str, ast.Expr, Span]] = []
        if self.kinds[self.i] == ";":
            close = self.expect(";")
        else:
            self.expect("{")
            while self.kinds[self.i] == "NAME":
                p = self.expect("NAME")
                self.expect("=")
                overrides.append((self.texts[p], self.top_expr()[0], self.tspan(p)))
                self.expect(";")
            close = self.expect("}")
        return ast.Use(
            path=self.texts[path][1:-1],
            path_span=self.tspan(path),
            name=name,
            indices=indices,
            name_span=name_span,
            span=self.between(start, close),
            mode=mode,
            mode_span=mode_span,
            overrides=tuple(overrides),
            at=at,
        )

    def mode(self) -> tuple[str, Span]:
        """An optional mode word after a membrane's (or an instance's) name."""
        if self.kinds[self.i] not in ("random", "parallel", "ONE_PARALLEL", "NAME"):
            return ast.AUTO, ast.NOWHERE
        mode = self.texts[self.i]
        if mode not in ast.PLAIN_MODES and mode not in ast.ENZYMATIC_MODES:
            raise _GiveUp  # E0008
        self.i += 1
        return mode, self.tspan(self.i - 1)

    def program(self) -> ast.Program:
        kinds = self.kinds
        nonlocal_ = kinds[self.i] == "global"
        first = self.i
        if nonlocal_:
            self.i += 1
        r = self.top_expr()
        start_line, start_col = (self.lines[first], self.cols[first]) if nonlocal_ else r[2:4]
        enzyme = None
        if kinds[self.i] == "[":
            self.i += 1
            ename, eindices, espan = self.ref()
            enzyme = ast.Name(espan, ename, eindices)
            self.expect("->")
            self.expect("]")
        else:
            self.expect("->")
        targets: list[ast.Target] = []
        while True:
            value, c0, c1 = self.signed()
            self.expect("|")
            tname, tindices, tspan = self.ref()
            targets.append(
                ast.Target(
                    coef=value,
                    name=tname,
                    span=Span(
                        self.file, self.lines[c0], self.cols[c0], tspan.end_line, tspan.end_col
                    ),
                    name_span=tspan,
                    coef_span=self.between(c0, c1),
                    indices=tindices,
                )
            )
            if kinds[self.i] != "+":
                break
            self.i += 1
        last = targets[-1].span
        return ast.Program(
            production=r[0],
            targets=tuple(targets),
            span=Span(self.file, start_line, start_col, last.end_line, last.end_col),
            enzyme=enzyme,
            nonlocal_=nonlocal_,
        )

    def host(self) -> ast.Host:
        start = self.expect("host")
        self.expect("{")
        return self.host_items(start, in_family=False)

    def host_items(self, start: int, in_family: bool) -> ast.Host:
        lists: dict[str, list[ast.Name]] = {"input": [], "output": [], "restore": []}
        families: list[ast.HostFamily] = []
        steps = 1
        until: ast.Expr | None = None
        steps_span = ast.NOWHERE
        ran = False
        while True:
            kind = self.kinds[self.i]
            if kind in lists:
                self.i += 1
                lists[kind] += self.statement(self.name)
            elif kind == "for":
                at = (len(lists["input"]), len(lists["output"]), len(lists["restore"]))
                first, var, var_span, lo, hi = self.family_head()
                body = self.host_items(first, in_family=True)
                families.append(ast.HostFamily(var, var_span, lo, hi, body.span, body, at))
            elif kind == "run":
                if ran or in_family:
                    raise _GiveUp  # E0304, E0607
                ran = True
                self.i += 1
                if self.kinds[self.i] == "until":
                    self.i += 1
                    until = self.top_expr()[0]
                    self.expect("max")
                value, c0, c1 = self.signed()
                self.expect(";")
                if value != int(value) or abs(value) >= 2**62:
                    raise _GiveUp  # E0303
                steps, steps_span = int(value), self.between(c0, c1)
            else:
                break
        close = self.expect("}")
        return ast.Host(
            span=self.between(start, close),
            inputs=tuple(lists["input"]),
            outputs=tuple(lists["output"]),
            restore=tuple(lists["restore"]),
            steps=steps,
            until=until,
            steps_span=steps_span,
            families=tuple(families),
        )


def _fast_parse(text: str, filename: str) -> ast.System | None:
    """The AST of a valid file in one pass, or None if the full parser must look at it."""
    try:
        return _FastParser(text, filename).system()
    except (_GiveUp, RecursionError):
        return None


# ---------------------------------------------------------------- public API


def parse(text: str, filename: str = "<string>") -> ast.System:
    """Parse one penps system.

    Raises :class:`~penps.diagnostics.CompileError` carrying every syntax error found (and the
    structural errors E0105, E0303 for a non-integral step count, E0304), with ``text`` as the
    source for rendering.
    """
    fast = _fast_parse(text, filename)
    return fast if fast is not None else recovering_parse(text, filename)


def recovering_parse(text: str, filename: str = "<string>") -> ast.System:
    """:func:`parse` by Lark's parser, token by token, recovering from each syntax error.

    The same AST as :func:`parse` for a valid file; for an invalid one, every diagnostic.
    """
    diags: list[Diagnostic] = []
    bad_chars: list[int] = []
    tokens, comments, complete = _lex(text, filename, diags, bad_chars)
    p = _Parser(tokens, filename, diags, complete)
    p.lex_error_pos = bad_chars
    tree = p.run()
    system: ast.System | None = None
    if not diags and isinstance(tree, Tree):
        system = _Builder(filename, diags).system(tree)
    if diags or system is None:
        if not diags:  # defensive: a failed parse always reports something
            diags.append(error("E0001", "could not parse the file", Span(filename, 1, 1, 1, 2)))
        raise CompileError(sorted(diags, key=_key), {filename: text})
    kept = tuple(ast.Comment(str(c), _tok_span(filename, c)) for c in comments)
    return ast.System(
        name=system.name,
        span=system.span,
        skin=system.skin,
        params=system.params,
        host=system.host,
        comments=kept,
    )


def _key(d: Diagnostic) -> tuple[int, int, str]:
    return (d.span.line, d.span.col, d.code)


def parse_file(path: str | Path) -> tuple[ast.System, str]:
    """Read and parse a ``.penps`` file; returns the system and the source text.

    Raises :class:`OSError` / :class:`UnicodeDecodeError` for unreadable files and
    :class:`~penps.diagnostics.CompileError` for a bad model.
    """
    p = Path(path)
    text = p.read_text(encoding="utf-8-sig")  # a byte-order mark is not part of the model
    return parse(text, str(path)), text
