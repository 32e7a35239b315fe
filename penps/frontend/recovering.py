"""The recovering parse: Lark's interactive parser driven token by token, so that one run
reports every syntax error it finds. On an error the parser first tries a one-token repair
(a missing ``;``, a missing ``}`` at the end of the file, a keyword used as a name); if none
fits it skips to the end of the current statement (the next ``;``, or the ``}`` that closes
the enclosing block) and resumes from the state at its start. A file it reads whole goes to
:mod:`penps.frontend.builder` for its AST."""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any

from lark import Token, Tree
from lark.exceptions import UnexpectedCharacters, UnexpectedInput, UnexpectedToken

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span, error
from .builder import _Builder
from .grammar import KEYWORDS, MAX_NESTING, _tok_span, get_parser

#: Stop collecting syntax errors after this many (the rest are usually consequences).
MAX_ERRORS = 30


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


_OPERATORS = {"PLUS", "MINUS", "MUL_OP", "POW", "COMP_OP", "AND", "OR"}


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
        exp.discard("NOT")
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


def _after(file: str, tok: Token | None) -> Span:
    """A one-column span just after ``tok`` (where a forgotten `;` or `}` belongs)."""
    if tok is None:
        return Span(file, 1, 1, 1, 2)
    line = tok.end_line or tok.line or 1
    col = tok.end_column or tok.column or 1
    return Span(file, line, col, line, col + 1)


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

    def _unexpected_notes(
        self, tok: Token, prev: Token | None, expected: set[str], i: int
    ) -> list[str]:
        """Hints for an unexpected token ``tok`` (at index ``i``, after ``prev``)."""
        notes: list[str] = []
        if (
            tok.type == "NAME"
            and prev is not None
            and prev.type == "NUMBER"
            and prev.end_pos == tok.start_pos
        ):
            notes.append(f"to multiply, write `{prev}*{tok}`")
        if tok.type == "EQUAL" and "COMP_OP" in expected:
            notes.append(
                "there is no assignment: a program is written `F -> 1|x`; to compare, write `==`"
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
        return notes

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
            notes.extend(self._unexpected_notes(tok, prev, expected, i))
        self._report(error("E0001", msg, span, *notes))
        return None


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
