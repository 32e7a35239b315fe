"""Read PeP's ``.pep`` files into the same AST the penps language produces.

PeP (Python, 2016-2018) is the simulator most published ENPS robot controllers were
written for. This front end accepts what PeP's own parser accepts (ENPS.md, last section:
commas or spaces in lists, a trailing comma, ``- 2``, ``E`` before ``var``, a missing final
``;``, statements over several lines, the same target twice) and reproduces PeP's meaning:

- names are global: a program may read or send to any membrane's variables; exactly the
  programs that rely on it get ``Program.nonlocal_`` (so a converted model marks only them);
- PeP ranks every operator separately (``+`` < ``-`` < ``*`` < ``/`` < ``^`` < ``~``), so
  ``^`` is left-associative and ``~`` (unary minus) binds tighter than ``^``;
- two-argument functions take juxtaposed bracketed arguments: ``min((a) (b))``;
- a membrane is enzymatic exactly when it declares enzymes (PeP counts them: ``E = {}``
  leaves it plain); missing ``var0``/``E0`` values are 0;
- values are laid out as PeP lays them out and writes its CSV: every block's ``var`` list
  in the order the blocks appear in the file, then every block's ``E`` list in that order.

PeP's bugs are not reproduced: what PeP would silently misread or crash on is reported
as an error (codes E04xx below, and the native codes where the fault is the same).
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from lark import Lark, Token, Tree
from lark.exceptions import UnexpectedCharacters, UnexpectedEOF, UnexpectedInput, UnexpectedToken

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span, error, warning
from ..functions import FUNCTIONS
from .grammar import build_parser
from .pep_vocabulary import PEP_FUNCTIONS, PEP_KEYWORDS, function_prefix
from .reader import read_source

__all__ = ["parse", "parse_file", "PEP_KEYWORDS", "function_prefix"]

# Codes of this front end (E04xx), next to the native ones it reuses.
E_SYNTAX = "E0001"  # as the native parser
E_UNDECLARED = "E0101"  # as the native checker
E_ZERO_SUM = "E0205"  # as the native checker
E_DUP_MEMBRANE = "E0103"  # as the native checker: a membrane defined (or named in H) twice
E_TREE = "E0104"  # as the native checker: a membrane twice in the tree, or inside itself
E_NOT_ENZYME = "E0203"  # as the native checker: a gate that is not an enzyme
E_UNKNOWN_FUNCTION = "E0206"  # as the native checker
E_ARITY = "E0207"  # as the native checker
E_NOT_IN_H = "E0401"  # a membrane block whose name is not in H
E_NO_BLOCK = "E0402"  # a name in H with no block
E_TOO_MANY_INIT = "E0403"  # var0 / E0 longer than var / E
E_STRUCTURE_H = "E0404"  # structure and H disagree
E_FUNC_PREFIX = "E0406"  # a name that starts with (or is) a function name
E_SCI_NUMBER = "E0407"  # 1e3, .5, 2.: PeP does not read these as one number
E_PLAIN_IN_ENZ = "E0408"  # a plain program in a membrane that declares E
E_MINUS = "E0409"  # unary minus written `-` (PeP writes `~`)
E_COMMA_ARGS = "E0410"  # min(a, b) (PeP writes min((a) (b)))
E_COEF = "E0411"  # a coefficient that is not a whole number
E_STMT_TWICE = "E0412"  # H or structure twice
E_MISSING = "E0413"  # no H or no structure
E_GATE_NO_E = "E0414"  # a gated program in a membrane that declares no enzymes
E_DOUBLE_NEGATE = "E0416"  # `~~x`: PeP stops when it runs the program
E_BLOCK_BEFORE_H = "E0417"  # a membrane block before H: PeP stops there
E_EMPTY_STATEMENT = "E0418"  # `;;` with statements after it: PeP ends the block there
W_CHAIN = "W0402"  # comparisons chained without parentheses: PeP's ranks decide
W_STMT_AGAIN = "W0403"  # var, E, var0 or E0 again in a block: PeP adds to, or overwrites, it
W_UNPLACED = "W0404"  # a membrane of H that structure leaves out (PeP runs it)
W_CLOSING = "W0405"  # `[m2 ... ]m3`: PeP does not read the closing label
W_BARE_CALL = "W0406"  # `sin x`: PeP applies a function to the operand right after it
W_SHARED_NAME = "W0401"  # a name declared in several places: PeP uses the first


#: PeP's ranks of the comparisons, loosest first (the arithmetic operators rank above them).
PEP_COMPARISON_RANK = {"==": 0, "!=": 1, "<": 2, "<=": 3, ">": 4, ">=": 5}


# ---------------------------------------------------------------- the parser

_PARSER: Lark | None = None


def _parser() -> Lark:
    """The process-wide parser for ``.pep`` (built on first use; tables cached on disk)."""
    global _PARSER
    if _PARSER is None:
        _PARSER = build_parser("pep.lark", lexer="contextual", maybe_placeholders=False)
    return _PARSER


_TOKEN_TEXT = {
    "LBRACE": "`{`",
    "RBRACE": "`}`",
    "LPAR": "`(`",
    "RPAR": "`)`",
    "LSQB": "`[`",
    "RSQB": "`]`",
    "SEMICOLON": "`;`",
    "COMMA": "`,`",
    "EQUAL": "`=`",
    "VBAR": "`|`",
    "ARROW": "`->`",
    "PLUS": "`+`",
    "MINUS": "`-`",
    "STAR": "`*`",
    "SLASH": "`/`",
    "CARET": "`^`",
    "TILDE": "`~`",
    "COMP_OP": "a comparison",
    "NAME": "a name",
    "NUMBER": "a number",
    "BAD_NUMBER": "a number",
    "$END": "end of file",
}
_EXPR_START = {"NAME", "NUMBER", "BAD_NUMBER", "LPAR", "TILDE", "MINUS"}
_OPERATORS = {"PLUS", "MINUS", "STAR", "SLASH", "CARET", "COMP_OP"}


def _literal(name: str) -> str | None:
    """The text of a keyword terminal of the grammar (``E0`` for terminal ``E0``)."""
    for t in _parser().terminals:
        if t.name == name and t.pattern.type == "str":
            return str(t.pattern.value)
    return None


def _describe_expected(expected: Iterable[str]) -> str:
    exp = set(expected)
    parts: list[str] = []
    if _EXPR_START <= exp:
        exp -= _EXPR_START
        parts.append("an expression")
    if exp & _OPERATORS and ("ARROW" in exp or "RPAR" in exp or "LSQB" in exp):
        exp -= _OPERATORS
        parts.append("an operator")
    for t in sorted(exp):
        if t in _OPERATORS and parts:
            continue
        text = _TOKEN_TEXT.get(t)
        if text is None:
            lit = _literal(t)
            if lit is None:
                continue
            text = f"`{lit}`"
        if text not in parts:
            parts.append(text)
    if not parts:
        return "something else"
    if len(parts) == 1:
        return parts[0]
    return ", ".join(parts[:-1]) + " or " + parts[-1]


def _keyword_text(tok: Token) -> str:
    """Describe a found token for a syntax error."""
    if tok.type == "$END":
        return "end of file"
    if tok.type == "NAME":
        return f"name `{tok}`"
    if tok.type in ("NUMBER", "BAD_NUMBER"):
        return f"number `{tok}`"
    return f"`{tok}`"


def _syntax_error(e: UnexpectedInput, file: str, text: str) -> Diagnostic:
    line = getattr(e, "line", 1) or 1
    col = getattr(e, "column", 1) or 1
    if isinstance(e, UnexpectedCharacters):
        at = e.pos_in_stream or 0
        ch = text[at] if at < len(text) else "?"
        hints = ["to compare, write `!=`"] if ch == "!" else []
        shown = f"`{ch}`" if ch.isprintable() and ch != "`" else f"U+{ord(ch):04X}"
        return error(
            E_SYNTAX,
            f"unexpected character {shown}",
            Span(file, line, col, line, col + 1),
            *hints,
        )
    if isinstance(e, UnexpectedEOF):
        lines = text.splitlines() or [""]
        line, col = len(lines), len(lines[-1]) + 1
        return error(
            E_SYNTAX,
            f"unexpected end of file; expected {_describe_expected(e.expected)}",
            Span(file, line, col, line, col + 1),
        )
    assert isinstance(e, UnexpectedToken)
    tok = e.token
    expected = set(e.expected or ())
    if tok.type == "$END":
        lines = text.splitlines() or [""]
        line, col = len(lines), len(lines[-1]) + 1
        span = Span(file, line, col, line, col + 1)
    else:
        span = _tok_span(file, tok)
    notes: list[str] = []
    if "SEMICOLON" in expected and tok.type == "NAME":
        notes.append("items of a block are separated by `;`")
    if tok.type == "COMMA" and "RPAR" in expected:
        notes.append("PeP writes two-argument functions with juxtaposed arguments: min((a) (b))")
    if tok.type == "NAME" and expected - {"PLUS"} == {"NUMBER", "BAD_NUMBER"}:
        notes.append("a repartition term is written COEFFICIENT|NAME, e.g. 2|x")
    return error(
        E_SYNTAX,
        f"unexpected {_keyword_text(tok)}; expected {_describe_expected(expected)}",
        span,
        *notes,
    )


# ---------------------------------------------------------------- the builder


def _tok_span(file: str, tok: Token) -> Span:
    line = tok.line or 1
    col = tok.column or 1
    return Span(file, line, col, tok.end_line or line, tok.end_column or col)


def _tree_span(file: str, t: Tree) -> Span:
    m = t.meta
    if getattr(m, "empty", True):
        return Span(file, 0, 0, 0, 0)
    return Span(file, m.line, m.column, m.end_line, m.end_column)


def _join(a: Span, b: Span) -> Span:
    return Span(a.file, a.line, a.col, b.end_line, b.end_col)


def _where(s: Span) -> str:
    return f"{s.line}:{s.col}"


@dataclass
class _Block:
    """One ``NAME = { ... }`` membrane block, as written."""

    name: str
    span: Span
    name_span: Span
    order: int  # position among the blocks of the file
    vars: list[tuple[str, Span]] = field(default_factory=list)
    enzymes: list[tuple[str, Span]] = field(default_factory=list)
    declares_e: bool = False  # a non-empty E list: the membrane is enzymatic
    var0: list[tuple[float, Span]] = field(default_factory=list)
    e0: list[tuple[float, Span]] = field(default_factory=list)
    programs: list[Tree] = field(default_factory=list)
    seen: dict[str, Span] = field(default_factory=dict)  # statement kind -> first place
    # the AST names of ``vars`` and ``enzymes`` (a name declared before elsewhere is
    # qualified, ``membrane.name``: see :meth:`_Builder.resolve_names`)
    var_names: list[str] = field(default_factory=list)
    enzyme_names: list[str] = field(default_factory=list)


@dataclass
class _Statements:
    """A file's top-level statements: ``H`` (names and places), ``structure`` and the
    membrane blocks in file order (each name once)."""

    h_items: list[tuple[str, Span]] = field(default_factory=list)
    h_span: Span | None = None
    structure: Tree | None = None
    blocks: list[_Block] = field(default_factory=list)
    block_by_name: dict[str, _Block] = field(default_factory=dict)


class _Builder:
    def __init__(self, file: str):
        self.file = file
        self.diags: list[Diagnostic] = []
        self.warnings: list[Diagnostic] = []

    # -- helpers

    def err(self, code: str, message: str, span: Span, *notes: str) -> None:
        self.diags.append(error(code, message, span, *notes))

    def warn(self, code: str, message: str, span: Span, *notes: str) -> None:
        self.warnings.append(warning(code, message, span, *notes))

    def tspan(self, node: Tree | Token) -> Span:
        if isinstance(node, Token):
            return _tok_span(self.file, node)
        return _tree_span(self.file, node)

    def number(self, t: Tree) -> tuple[float, Span]:
        tok = t.children[0]
        assert isinstance(tok, Token)
        span = self.tspan(tok)
        text = str(tok)
        if tok.type == "BAD_NUMBER":
            self.bad_number(text, span)
            try:
                return float(text), span
            except ValueError:
                return 0.0, span
        return float(text), span

    def bad_number(self, text: str, span: Span) -> None:
        lower = text.lower()
        if "e" in lower:
            mantissa = text[: lower.index("e")] or "0"
            try:
                value = float(text)
                plain = _plain_decimal(value)
                hint = f"write it out: `{plain}`" if len(plain) <= 40 else "write it out"
            except (ValueError, OverflowError):
                hint = "write the number out in full"
            self.err(
                E_SCI_NUMBER,
                f"PeP does not read `{text}` as one number: it reads the number `{mantissa}` "
                f"and then `{text[len(mantissa) :]}` as more tokens",
                span,
                hint,
            )
        elif text.startswith("."):
            self.err(
                E_SCI_NUMBER,
                f"PeP does not read `{text}` as a number",
                span,
                f"write `0{text}`",
            )
        else:
            self.err(
                E_SCI_NUMBER,
                f"PeP does not read `{text}` as a number",
                span,
                f"write `{text}0` or `{text[:-1]}`",
            )

    # -- names PeP's tokenizer would split

    def check_identifiers(self, tree: Tree, call_names: set[int]) -> None:
        """Report every name that is, or starts with, a function name (once per name)."""
        places: dict[str, list[Token]] = {}
        for tok in tree.scan_values(lambda v: isinstance(v, Token) and v.type in ("NAME", "FUNC")):
            if id(tok) in call_names:
                continue
            if function_prefix(str(tok)) is not None:
                places.setdefault(str(tok), []).append(tok)
        for name, toks in places.items():
            f = function_prefix(name)
            assert f is not None
            first = toks[0]
            more: list[str] = []
            if len(toks) > 1:
                at = ", ".join(_where(self.tspan(t)) for t in toks[1:6])
                rest = f" and {len(toks) - 6} more places" if len(toks) > 6 else ""
                more.append(f"also used at {at}{rest}")
            if name == f:
                self.err(
                    E_FUNC_PREFIX,
                    f"`{name}` is a function name; PeP cannot use it as a name",
                    self.tspan(first),
                    "rename it",
                    *more,
                )
            else:
                self.err(
                    E_FUNC_PREFIX,
                    f"`{name}` starts with the function name `{f}`: PeP reads it as `{f}` "
                    f"followed by `{name[len(f) :]}`",
                    self.tspan(first),
                    f"rename it so that it does not start with `{f}`",
                    *more,
                )

    # -- expressions

    def expr(self, t: Tree | Token) -> ast.Expr:
        if isinstance(t, Token):  # every expression rule makes a tree; defensive only
            return ast.Name(self.tspan(t), str(t))
        d = t.data
        span = self.tspan(t)
        if d == "number":
            value, nspan = self.number(t)
            return ast.Num(nspan, value)
        if d == "name":
            return ast.Name(span, str(t.children[0]))
        if d == "neg":
            operand = t.children[1]
            if isinstance(operand, Tree) and operand.data == "neg":
                # PeP's `~` closes a `~` before it, which then has nothing to negate
                self.err(
                    E_DOUBLE_NEGATE,
                    "PeP cannot read `~~`: the first `~` is left with nothing to negate, and "
                    "PeP stops when the program runs",
                    _join(self.tspan(t.children[0]), self.tspan(operand.children[0])),
                    "write `~(~x)`, or leave both out",
                )
            return ast.Unary(span, "-", self.expr(operand))
        if d == "minus_neg":
            minus = t.children[0]
            self.err(
                E_MINUS,
                "PeP has no unary `-`; it writes unary minus as `~`",
                self.tspan(minus),
                "write `~x` for minus x (it binds tighter than `^`: ~2^2 = 4)",
            )
            return ast.Unary(span, "-", self.expr(t.children[1]))
        if d == "binary":
            left, op, right = t.children
            return ast.Binary(span, str(op), self.expr(left), self.expr(right))
        if d == "compare":
            return self.comparison_chain(t)
        if d in ("call", "juxtaposed_call", "comma_call", "empty_call"):
            fname = t.children[0]
            rest = t.children[1:]
            if d == "juxtaposed_call":
                args = tuple(
                    self.expr(g.children[0] if g.data == "group" else g)
                    for g in rest
                    if isinstance(g, Tree)
                )
            else:
                args = tuple(self.expr(a) for a in rest)
            self.check_call(str(fname), self.tspan(fname), len(args), d, span)
            return ast.Call(span, str(fname), args, func_span=self.tspan(fname))
        if d == "bare_call":
            fname, operand = t.children
            arg = self.expr(operand)
            self.check_call(str(fname), self.tspan(fname), 1, d, span)
            self.warn(
                W_BARE_CALL,
                f"`{fname}` without brackets: PeP applies it to the operand right after it, "
                f"`{fname}({_source_text(operand)})`",
                span,
                f"so `{fname} x^2` is ({fname} x)^2 and `{fname} x*y` is ({fname} x)*y; "
                f"write `{fname}(...)`",
            )
            return ast.Call(span, str(fname), (arg,), func_span=self.tspan(fname))
        if d in ("group", "paren"):
            return self.expr(t.children[0])
        raise AssertionError(f"unknown expression node {d}")

    def comparison_chain(self, t: Tree) -> ast.Expr:
        """``a OP b OP c ...`` grouped as PeP groups it, with a warning if there are two.

        PeP ranks each comparison separately, loosest first ``==`` ``!=`` ``<`` ``<=``
        ``>`` ``>=``, and an operator of the same or a lower rank closes the one before
        it: ``1 == t < 2`` is ``1 == (t < 2)``, ``t < 2 == 1`` is ``(t < 2) == 1`` and
        ``a < b < c`` is ``(a < b) < c``.
        """
        parts = t.children
        operands = [self.expr(x) for x in parts[0::2]]
        ops = [(str(op), self.tspan(op)) for op in parts[1::2]]
        values: list[ast.Expr] = [operands[0]]
        pending: list[str] = []

        def reduce() -> None:
            right, left = values.pop(), values.pop()
            values.append(ast.Binary(_join(left.span, right.span), pending.pop(), left, right))

        for (op, _), right in zip(ops, operands[1:], strict=True):
            while pending and PEP_COMPARISON_RANK[pending[-1]] >= PEP_COMPARISON_RANK[op]:
                reduce()
            pending.append(op)
            values.append(right)
        while pending:
            reduce()
        (result,) = values
        if len(ops) > 1:
            from .printer import pep_expr

            self.warn(
                W_CHAIN,
                f"comparisons chained without parentheses; PeP reads this as `{pep_expr(result)}`",
                self.tspan(t),
                "PeP ranks comparisons loosest first == != < <= > >=, and one of the same "
                "rank closes the one before it (a < b < c is (a < b) < c)",
                "write the parentheses to say which comparison comes first",
            )
        return result

    def check_call(self, name: str, fspan: Span, n: int, kind: str, span: Span) -> None:
        arity = PEP_FUNCTIONS.get(name)
        if arity is None:
            close = difflib.get_close_matches(name, list(PEP_FUNCTIONS), n=1)
            notes = [f"did you mean `{close[0]}`?"] if close else []
            if name in FUNCTIONS:
                notes.append(
                    f"`{name}` is a function of the penps language, not of PeP, which reads "
                    "it as a name"
                )
            notes.append("functions: " + ", ".join(PEP_FUNCTIONS))
            self.err(E_UNKNOWN_FUNCTION, f"unknown function `{name}`", fspan, *notes)
            return
        if kind == "comma_call":
            self.err(
                E_COMMA_ARGS,
                f"PeP writes the arguments of `{name}` juxtaposed, each in brackets, "
                "not separated by commas",
                span,
                f"write {name}((a) (b))",
            )
            return
        if n != arity:
            takes = "1 argument" if arity == 1 else f"2 arguments (written {name}((a) (b)))"
            self.err(E_ARITY, f"`{name}` takes {takes}, not {n}", span)

    # -- the file

    def system(self, tree: Tree) -> tuple[ast.System | None, list[Diagnostic]]:
        """The AST of a whole file, or None and the errors (every one of the file)."""
        name_tok = tree.children[0]
        items = tree.children[1]
        self.check_empty_statements(items)
        call_names = {
            id(t.children[0])
            for t in tree.iter_subtrees()
            if t.data in ("call", "juxtaposed_call", "comma_call", "empty_call", "bare_call")
        }
        self.check_identifiers(tree, call_names)
        top = self.statements(items)
        self.check_h(top, name_tok)
        # the membrane tree
        children: dict[str, list[str]] = {}
        parent: dict[str, str | None] = {}
        root: str | None = None
        if top.structure is None:
            self.err(
                E_MISSING,
                "the system has no `structure` (the membrane tree)",
                self.tspan(name_tok),
                "add e.g. `structure = [m1 [m2 ]m2 ]m1;`",
            )
        else:
            root = self.structure(top.structure, top.h_items, children, parent)
        # declarations: PeP's resolution of names declared more than once
        declared, gates = self.resolve_names(top.blocks)
        programs = {
            b.name: self.programs_of(b, top, children, parent, declared, gates) for b in top.blocks
        }
        if self.diags:
            return None, self.diags
        assert root is not None
        layout = [n for b in top.blocks for n in b.var_names]
        layout += [n for b in top.blocks for n in b.enzyme_names]
        skin = self.membrane(root, top, programs, children)
        system = ast.System(
            name=str(name_tok),
            span=self.tspan(tree),
            skin=skin,
            layout=tuple(layout),
            source_format="pep",
        )
        return system, []

    def statements(self, items: Tree) -> _Statements:
        """The file's ``H``, ``structure`` and membrane blocks (each named once)."""
        top = _Statements()
        has_h = any(isinstance(i, Tree) and i.data == "h_decl" for i in items.children)
        for item in items.children:
            if not isinstance(item, Tree):
                continue
            if item.data == "h_decl":
                self.h_decl(item, top)
            elif item.data == "structure":
                if top.structure is not None:
                    self.err(
                        E_STMT_TWICE,
                        "`structure` is given twice",
                        self.tspan(item),
                        f"the first `structure` is at {_where(self.tspan(top.structure))}",
                    )
                    continue
                top.structure = item
            elif item.data == "membrane_block":
                b = self.block(item, len(top.blocks))
                if top.h_span is None and has_h:
                    self.err(
                        E_BLOCK_BEFORE_H,
                        f"membrane block `{b.name}` comes before `H`: PeP reads a block only "
                        "for a name it has seen in `H`, and stops here",
                        b.name_span,
                        "write `H = {...};` first",
                    )
                if b.name in top.block_by_name:
                    self.err(
                        E_DUP_MEMBRANE,
                        f"membrane `{b.name}` is defined twice",
                        b.name_span,
                        f"first defined at {_where(top.block_by_name[b.name].name_span)}",
                    )
                    continue
                top.block_by_name[b.name] = b
                top.blocks.append(b)
        return top

    def h_decl(self, item: Tree, top: _Statements) -> None:
        """``H = {m1, m2};``: the membrane names, each once (a second ``H`` is an error)."""
        if top.h_span is not None:
            self.err(
                E_STMT_TWICE,
                "`H` is given twice",
                self.tspan(item),
                f"the first `H` is at {_where(top.h_span)}",
            )
            return
        top.h_span = self.tspan(item)
        seen: dict[str, Span] = {}
        for tok in item.children[0].children:
            s = self.tspan(tok)
            if str(tok) in seen:
                self.err(
                    E_DUP_MEMBRANE,
                    f"membrane `{tok}` is named twice in `H`",
                    s,
                    f"first named at {_where(seen[str(tok)])}",
                )
                continue
            seen[str(tok)] = s
            top.h_items.append((str(tok), s))

    def check_h(self, top: _Statements, name_tok: Tree | Token) -> None:
        """``H`` is there, names every block, and every name in it has a block."""
        if top.h_span is None:
            self.err(
                E_MISSING,
                "the system has no `H` (the list of membrane names)",
                self.tspan(name_tok),
                "add e.g. `H = {m1, m2};`",
            )
            return
        h_names = {n for n, _ in top.h_items}
        for b in top.blocks:
            if b.name not in h_names:
                close = difflib.get_close_matches(b.name, list(h_names), n=1)
                notes = [f"did you mean `{close[0]}`?"] if close else []
                notes.append("H = {" + ", ".join(n for n, _ in top.h_items) + "}")
                self.err(
                    E_NOT_IN_H,
                    f"membrane block `{b.name}` is not named in `H`",
                    b.name_span,
                    *notes,
                )
        for n, s in top.h_items:
            if n not in top.block_by_name:
                self.err(
                    E_NO_BLOCK,
                    f"membrane `{n}` is named in `H` but has no block",
                    s,
                    f"add `{n} = {{ var = {{...}}; ... }};`",
                )

    def programs_of(
        self,
        b: _Block,
        top: _Statements,
        children: dict[str, list[str]],
        parent: dict[str, str | None],
        declared: dict[str, tuple[str, str, Span]],
        gates: dict[str, str],
    ) -> list[ast.Program]:
        """The programs of block ``b``: what they read and send to is checked against its
        own names and those of its parent and children (``near``)."""
        own = set(b.var_names) | set(b.enzyme_names)
        near = set(own)
        up = parent.get(b.name)
        for nb in [*children.get(b.name, []), *([up] if up else [])]:
            blk = top.block_by_name.get(nb)
            if blk is not None:
                near |= set(blk.var_names) | set(blk.enzyme_names)
        progs = []
        for pt in b.programs:
            prog = self.program(pt, b, declared, gates, own, near)
            if prog is not None:
                progs.append(prog)
        return progs

    def membrane(
        self,
        name: str,
        top: _Statements,
        programs: dict[str, list[ast.Program]],
        children: dict[str, list[str]],
    ) -> ast.Membrane:
        """The AST of membrane ``name`` and those inside it; its declarations in source
        order (a missing ``var0``/``E0`` value is 0)."""
        b = top.block_by_name[name]
        decls: list[ast.VarDecl] = []
        for kind, names, inits, ast_names in (
            (ast.VAR, b.vars, b.var0, b.var_names),
            (ast.ENZYME, b.enzymes, b.e0, b.enzyme_names),
        ):
            for i, ((_, s), n) in enumerate(zip(names, ast_names, strict=True)):
                init = ast.Num(inits[i][1], inits[i][0]) if i < len(inits) else ast.Num(s, 0.0)
                decls.append(ast.VarDecl(n, kind, init, s))
        decls.sort(key=lambda d: (d.span.line, d.span.col))
        return ast.Membrane(
            name=name,
            span=b.span,
            name_span=b.name_span,
            mode=ast.AUTO,
            decls=tuple(decls),
            programs=tuple(programs[name]),
            children=tuple(
                self.membrane(c, top, programs, children) for c in children.get(name, [])
            ),
        )

    def structure(
        self,
        st: Tree,
        h_items: list[tuple[str, Span]],
        children: dict[str, list[str]],
        parent: dict[str, str | None],
    ) -> str | None:
        """Read ``[m1 [m2 ]m2 ]m1`` into ``children``/``parent``; returns the root's name."""
        h_names = {n for n, _ in h_items}
        where: dict[str, Span] = {}
        tree = st.children[0]

        def walk(t: Tree, up: str | None, path: list[str]) -> None:
            open_tok, *subs, close_tok = t.children
            name = str(open_tok)
            s = self.tspan(open_tok)
            if str(close_tok) != name:
                self.warn(
                    W_CLOSING,
                    f"`]{close_tok}` closes `[{name}`: PeP does not read the label after `]`, "
                    "a `]` closes the membrane opened last",
                    self.tspan(close_tok),
                    f"`[{name}` opened at {_where(s)}; write `]{name}`",
                )
            if h_items and name not in h_names:
                self.err(
                    E_STRUCTURE_H,
                    f"`structure` names membrane `{name}`, which is not in `H`",
                    s,
                    "H = {" + ", ".join(n for n, _ in h_items) + "}",
                )
            if name in path:
                self.err(
                    E_TREE,
                    f"membrane `{name}` is placed inside itself in `structure`",
                    s,
                    f"`[{name}` first opened at {_where(where[name])}",
                )
                return
            if name in where:
                self.err(
                    E_TREE,
                    f"membrane `{name}` appears twice in `structure`",
                    s,
                    f"first placed at {_where(where[name])}; a membrane has one place",
                )
                return
            where[name] = s
            parent[name] = up
            children.setdefault(name, [])
            if up is not None:
                children[up].append(name)
            for sub in subs:
                walk(sub, name, path + [name])

        walk(tree, None, [])
        root = str(tree.children[0])
        for extra in st.children[1:]:
            # PeP closes the first tree and opens another; its structure takes no part in a
            # step, so that membrane runs like the others
            name_tok = extra.children[0]
            self.warn(
                W_UNPLACED,
                f"`structure` has a second outermost membrane, `{name_tok}`; PeP runs it all "
                f"the same, and penps places it inside `{root}`",
                self.tspan(name_tok),
                f"one membrane holds all the others: [{root} ... [{name_tok} ]{name_tok} ]{root}",
            )
            if root in where:
                walk(extra, root, [root])
        for n, s in h_items:
            if n not in where and root in where:
                # PeP runs every membrane of H; its structure takes no part in a step
                self.warn(
                    W_UNPLACED,
                    f"membrane `{n}` is in `H` but not in `structure`; PeP runs it all the "
                    f"same, and penps places it inside `{root}`",
                    s,
                    f"place it in the tree, e.g. [{root} [{n} ]{n} ]{root}",
                )
                parent[n] = root
                children[root].append(n)
                children.setdefault(n, [])
        return root

    def resolve_names(
        self, blocks: list[_Block]
    ) -> tuple[dict[str, tuple[str, str, Span]], dict[str, str]]:
        """PeP's meaning of names declared more than once; sets each block's AST names.

        PeP makes one object per declaration and lists them all, every block's ``var``
        list in block order and then every block's ``E`` list. It then resolves each name
        a production or a repartition uses, in any membrane, to the first object of that
        list with the name, and a gate ``[e ->]`` to the first enzyme named ``e``. Every
        other declaration is a separate value that no program reads or writes. That
        declaration keeps its place and its initial value under the qualified name
        ``membrane.name`` (its CSV column), with a warning naming both places.

        Returns the live declaration of each name for reads and targets (kind, membrane,
        place) and, for each enzyme name, the AST name of the enzyme its gates use.
        """
        first: dict[str, tuple[str, _Block, Span]] = {}
        first_enzyme: dict[str, tuple[_Block, Span]] = {}
        for b in blocks:
            for n, s in b.vars:
                first.setdefault(n, (ast.VAR, b, s))
        for b in blocks:
            for n, s in b.enzymes:
                first.setdefault(n, (ast.ENZYME, b, s))
                first_enzyme.setdefault(n, (b, s))
        taken = set(first)
        gates: dict[str, str] = {}
        for b in blocks:
            for kind, names, out in (
                (ast.VAR, b.vars, b.var_names),
                (ast.ENZYME, b.enzymes, b.enzyme_names),
            ):
                for n, s in names:
                    k0, b0, s0 = first[n]
                    if s == s0:
                        out.append(n)
                        if kind == ast.ENZYME:
                            gates[n] = n
                        continue
                    qualified = f"{b.name}.{n}"
                    i = 2
                    while qualified in taken:
                        qualified, i = f"{b.name}.{n}.{i}", i + 1
                    taken.add(qualified)
                    out.append(qualified)
                    what = "variable" if kind == ast.VAR else "enzyme"
                    live_what = "variable" if k0 == ast.VAR else "enzyme"
                    live = f"the {live_what} `{n}` of membrane `{b0.name}` at {_where(s0)}"
                    if kind == ast.ENZYME and first_enzyme[n][1] == s:
                        # the first enzyme of the name: gates use it, nothing else does
                        gates[n] = qualified
                        self.warn(
                            W_SHARED_NAME,
                            f"enzyme `{n}` of membrane `{b.name}` has the name of a variable; "
                            f"PeP reads and writes {live}, and uses this enzyme only as a gate",
                            s,
                            f"wherever `{n}` is read or sent to, in any membrane, PeP uses the "
                            "variable",
                            f"a gate `[{n} ->]` uses this enzyme, which no program changes "
                            f"(CSV column `{qualified}`)",
                            "rename one of them to make the model say what it means",
                        )
                        continue
                    self.warn(
                        W_SHARED_NAME,
                        f"`{n}` is declared again in membrane `{b.name}`; PeP uses the first "
                        f"`{n}`, {live}",
                        s,
                        f"every `{n}` in a program, in any membrane, reads or receives that one",
                        f"this {what} is a separate value that no program reads or writes; "
                        f"it keeps its initial value (CSV column `{qualified}`)",
                        "to share one value, declare it once; to keep two, rename one",
                    )
        declared = {n: (k, b.name, s) for n, (k, b, s) in first.items()}
        return declared, gates

    def check_empty_statements(self, items: Tree) -> None:
        """An empty statement (a `;` right after a `;` or a `{`) ends the block for PeP: the
        rest of the block is read by the enclosing one, and PeP stops at its next statement.
        Only one with no statement after it, up to the block's `}`, is harmless."""
        previous_was_semicolon = True  # the block's `{`
        empty: Token | None = None
        for child in items.children:
            if isinstance(child, Token) and child.type == "SEMICOLON":
                if previous_was_semicolon and empty is None:
                    empty = child
                previous_was_semicolon = True
                continue
            previous_was_semicolon = False
            if empty is not None:
                self.err(
                    E_EMPTY_STATEMENT,
                    "an empty statement: PeP ends the block at this `;` and stops at the "
                    "next statement",
                    self.tspan(empty),
                    "remove the extra `;`",
                )
                return

    def block(self, t: Tree, order: int) -> _Block:
        name_tok, mitems = t.children
        self.check_empty_statements(mitems)
        b = _Block(str(name_tok), self.tspan(t), self.tspan(name_tok), order)
        for item in mitems.children:
            if not isinstance(item, Tree):
                continue
            kind = item.data
            if kind == "program":
                b.programs.append(item)
                continue
            label = {"var_decl": "var", "enzyme_decl": "E", "var0": "var0", "e0": "E0"}[kind]
            s = self.tspan(item)
            again = b.seen.get(label)
            b.seen.setdefault(label, s)
            if kind in ("var_decl", "enzyme_decl"):
                names = [(str(tok), self.tspan(tok)) for tok in item.children[0].children]
                if again is not None:
                    self.warn(
                        W_STMT_AGAIN,
                        f"`{label}` is given again in membrane `{b.name}`; PeP adds these "
                        f"names to those of the `{label}` at {_where(again)}",
                        s,
                        "list them in one statement to make it plain",
                    )
                if kind == "var_decl":
                    b.vars.extend(names)
                else:
                    # PeP decides the mode by the number of enzymes: `E = {}` is plain
                    b.enzymes.extend(names)
                    b.declares_e = bool(b.enzymes)
                continue
            # PeP gives the values, by position, to the names listed so far
            values = [self.signed(sg) for sg in item.children[0].children]
            what = "var" if kind == "var0" else "E"
            names = b.vars if kind == "var0" else b.enzymes
            inits = b.var0 if kind == "var0" else b.e0
            if len(values) > len(names) and what not in b.seen:
                self.err(
                    E_TOO_MANY_INIT,
                    f"`{label}` of membrane `{b.name}` comes before its `{what}`: PeP gives "
                    "values only to the names listed so far, and stops here",
                    s,
                    f"write `{label}` after `{what}`",
                )
                continue
            if len(values) > len(names):
                extra = values[len(names)]
                self.err(
                    E_TOO_MANY_INIT,
                    f"`{label}` of membrane `{b.name}` gives {len(values)} values but "
                    f"`{what}` declares {len(names)}",
                    extra[1],
                    f"values are matched to `{what}` by position; this one has no name to go to",
                )
                continue
            if again is not None:
                self.warn(
                    W_STMT_AGAIN,
                    f"`{label}` is given again in membrane `{b.name}`; PeP sets the first "
                    f"{len(values)} values again, over those of the `{label}` at {_where(again)}",
                    s,
                    "give every value once, in one statement",
                )
            inits[: len(values)] = values
        return b

    def signed(self, t: Tree) -> tuple[float, Span]:
        if len(t.children) == 2:
            minus, num = t.children
            value, s = self.number(num)
            return -value, _join(self.tspan(minus), s)
        return self.number(t.children[0])

    def repartition(self, dist: Tree) -> list[ast.Target]:
        """The targets of a program's repartition ``c|x + ...``, its coefficients checked."""
        targets: list[ast.Target] = []
        total = 0.0
        for term in dist.children:
            if not isinstance(term, Tree):
                continue
            num, name_tok = term.children
            coef, cspan = self.number(num)
            num_tok = num.children[0]
            text = str(num_tok)
            if isinstance(num_tok, Token) and num_tok.type == "NUMBER" and "." in text:
                self.err(
                    E_COEF,
                    f"PeP's coefficients are whole numbers, not `{text}`",
                    cspan,
                    "scale all the coefficients of this program to whole numbers "
                    "(only their ratios matter)",
                )
            total += coef
            targets.append(
                ast.Target(
                    coef=coef,
                    name=str(name_tok),
                    span=self.tspan(term),
                    name_span=self.tspan(name_tok),
                    coef_span=cspan,
                )
            )
        if not targets:
            self.err(
                E_ZERO_SUM,
                "the repartition of this program has no term",
                self.tspan(dist),
                "write at least one COEFFICIENT|NAME, e.g. 1|x",
            )
        if targets and total == 0.0:
            self.err(
                E_ZERO_SUM,
                "the coefficients of this repartition add up to 0",
                self.tspan(dist),
                "each target gets c/(sum of c) of the production; give at least one "
                "coefficient a positive value",
            )
        elif targets and not math.isfinite(total):
            self.err(
                E_ZERO_SUM,
                "the coefficients of this repartition add up to more than the largest float",
                self.tspan(dist),
                "each target gets c/(sum of c) of the production; scale the coefficients "
                "down (only their ratios matter)",
            )
        # PeP accepts a 0 coefficient next to positive ones; its share is 0, so the term
        # is left out (the native language asks for positive coefficients)
        targets = [tg for tg in targets if tg.coef != 0.0] or targets
        return targets

    def program(
        self,
        t: Tree,
        b: _Block,
        declared: dict[str, tuple[str, str, Span]],
        gates: dict[str, str],
        own: set[str],
        near: set[str],
    ) -> ast.Program | None:
        expr_tree, arrow, dist = t.children
        span = self.tspan(t)
        production = self.expr(expr_tree)
        enzyme: ast.Name | None = None
        if arrow.data == "enzyme_arrow":
            etok = arrow.children[0]
            enzyme = ast.Name(self.tspan(etok), str(etok))

        targets = self.repartition(dist)

        # mode: a membrane is enzymatic exactly when it declares E
        if b.declares_e and enzyme is None:
            self.err(
                E_PLAIN_IN_ENZ,
                f"a program without an enzyme in membrane `{b.name}`, which declares `E`",
                span,
                "PeP crashes on this; give it an enzyme, `[e ->]`, or move it to a "
                "membrane without `E`",
            )
        if enzyme is not None and not b.declares_e:
            self.err(
                E_GATE_NO_E,
                f"an enzymatic program in membrane `{b.name}`, which declares no enzymes",
                enzyme.span,
                "PeP makes a membrane enzymatic by declaring `E`; add `E = {...};` to it",
            )

        # names: declared somewhere (PeP's names are global)
        reads = ast.names_in(production)
        for n in reads:
            self.check_declared(n.name, n.span, declared, "name")
        for tg in targets:
            self.check_declared(tg.name, tg.name_span, declared, "target")
        if enzyme is not None and self.check_declared(enzyme.name, enzyme.span, declared, "enzyme"):
            if enzyme.name in gates:
                # PeP resolves a gate to the first enzyme of that name, even where a
                # variable has the name too
                enzyme = ast.Name(enzyme.span, gates[enzyme.name])
            else:
                _, m, _ = declared[enzyme.name]
                self.err(
                    E_NOT_ENZYME,
                    f"`{enzyme.name}` gates this program but is a variable of membrane `{m}`, "
                    "not an enzyme",
                    enzyme.span,
                    "declare it in the `E` list of its membrane",
                )

        # global names: mark exactly the programs that go beyond the native locality
        nonlocal_ = (
            any(n.name not in own for n in reads)
            or any(tg.name not in near for tg in targets)
            or (enzyme is not None and enzyme.name not in own)
        )
        return ast.Program(
            production=production,
            targets=tuple(targets),
            span=span,
            enzyme=enzyme,
            nonlocal_=nonlocal_,
        )

    def check_declared(
        self, name: str, span: Span, declared: dict[str, tuple[str, str, Span]], what: str
    ) -> bool:
        if name in declared:
            return True
        if function_prefix(name) is not None:
            return False  # already reported as a name PeP would split
        close = difflib.get_close_matches(name, list(declared), n=1)
        notes = [f"did you mean `{close[0]}`?"] if close else []
        notes.append("PeP's names are global: declare it in the `var` or `E` list of a membrane")
        self.err(E_UNDECLARED, f"undeclared {what} `{name}`", span, *notes)
        return False


def _source_text(t: Tree | Token) -> str:
    """A name or a number as written (the operand of ``sin x``)."""
    tok = t if isinstance(t, Token) else next(t.scan_values(lambda v: isinstance(v, Token)))
    return str(tok)


def _plain_decimal(value: float) -> str:
    """A float as PeP can read it: digits, optionally one dot and digits (no exponent)."""
    from decimal import Decimal

    text = format(Decimal(repr(float(value))), "f")
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return text


# ---------------------------------------------------------------- public API


def parse(text: str, filename: str = "<string>") -> ast.System:
    """Parse one ``.pep`` file's text into the AST (``source_format="pep"``).

    Raises :class:`~penps.diagnostics.CompileError` with every error found, sorted by
    place, with ``text`` as the source for rendering. Syntax errors are collected by
    skipping to the end of the bad statement; only a file without them is checked further.
    """
    tree, syntax = _parse_recovering(text, filename)
    if syntax or tree is None:
        raise CompileError(syntax, {filename: text})
    builder = _Builder(filename)
    system, diags = builder.system(tree)
    if diags or system is None:
        raise CompileError(
            sorted(diags, key=lambda d: (d.span.line, d.span.col, d.code)), {filename: text}
        )
    kept = tuple(_comments(text, filename))
    return ast.System(
        name=system.name,
        span=system.span,
        skin=system.skin,
        params=(),
        host=None,
        layout=system.layout,
        source_format="pep",
        comments=kept,
        warnings=tuple(_sorted(builder.warnings)),
    )


#: Stop collecting syntax errors after this many (the rest are usually consequences).
MAX_SYNTAX_ERRORS = 20


def _parse_recovering(text: str, file: str) -> tuple[Tree | None, list[Diagnostic]]:
    """The parse tree, or None and every syntax error found.

    After each error the statement that holds it is blanked out (spaces, newlines kept,
    so every position stays right) and the file is parsed again; a stray character is
    blanked alone. So each bad statement is reported once, with no cascade after it.
    """
    diags: list[Diagnostic] = []
    chars = text
    for _ in range(MAX_SYNTAX_ERRORS):
        try:
            tree = _parser().parse(chars)
        except UnexpectedInput as e:
            diags.append(_syntax_error(e, file, chars))
            if isinstance(e, UnexpectedCharacters):
                lo = e.pos_in_stream or 0
                hi = lo + 1
            else:
                token = getattr(e, "token", None)
                pos = getattr(token, "start_pos", None)
                if token is None or pos is None or token.type == "$END":
                    break  # the end of the file: nothing after it to recover into
                if token.type == "RBRACE":
                    lo, hi = pos, pos + 1  # a stray `}`: drop it alone
                else:
                    lo, hi = _statement_around(chars, pos)
            if not chars[lo:hi].strip():
                break  # nothing left to blank: stop rather than report it again
            chars = chars[:lo] + "".join(c if c == "\n" else " " for c in chars[lo:hi]) + chars[hi:]
            continue
        return (tree, []) if not diags else (None, _sorted(diags))
    return None, _sorted(diags)


_BLOCK_HEAD = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)\s*=\s*$")


def _statement_around(text: str, pos: int) -> tuple[int, int]:
    """The extent [lo, hi) of the statement of a system or membrane block holding ``pos``.

    A block brace is the ``{`` of ``NAME = {`` where NAME is not one of PeP's statement
    keywords; the statement runs from just after the previous `;` (or the block's `{`) to
    its own `;` (or just before the block's `}`). Comments count as text here, which is
    harmless: blanking a comment changes nothing.
    """
    depth = 0
    lo = 0
    i = pos - 1
    while i >= 0:
        c = text[i]
        if c == "}":
            depth += 1
        elif c == "{":
            if depth == 0:
                head = _BLOCK_HEAD.search(text, 0, i)
                if head is not None and head.group(1) not in PEP_KEYWORDS:
                    lo = i + 1
                    break
            else:
                depth -= 1
        elif c == ";" and depth == 0:
            lo = i + 1
            break
        i -= 1
    # braces opened inside the statement before ``pos`` are closed inside it too
    depth = 0
    for c in text[lo:pos]:
        if c == "{":
            depth += 1
        elif c == "}" and depth > 0:
            depth -= 1
    j = pos
    while j < len(text):
        c = text[j]
        if c == "{":
            depth += 1
        elif c == "}":
            if depth == 0:
                return lo, j
            depth -= 1
        elif c == ";" and depth == 0:
            return lo, j + 1
        j += 1
    return lo, len(text)


def _sorted(diags: list[Diagnostic]) -> list[Diagnostic]:
    return sorted(diags, key=lambda d: (d.span.line, d.span.col, d.code))


_COMMENT_RX = re.compile(r"#[^\n]*")


def _comments(text: str, file: str) -> list[ast.Comment]:
    """Every comment of the file (the grammar skips them; converters carry them over).

    The format has no strings, so every `#` starts a comment and a plain scan is exact.
    """
    out = []
    for m in _COMMENT_RX.finditer(text):
        pos = m.start()
        line = text.count("\n", 0, pos) + 1
        col = pos - (text.rfind("\n", 0, pos) + 1) + 1
        out.append(ast.Comment(m.group(0), Span(file, line, col, line, col + len(m.group(0)))))
    return out


def parse_file(path: str | Path) -> tuple[ast.System, str]:
    """Read and parse a ``.pep`` file; returns the system and the source text.

    Raises :class:`OSError` / :class:`UnicodeDecodeError` for unreadable files and
    :class:`~penps.diagnostics.CompileError` for a bad model.
    """
    text = read_source(path, encoding="utf-8")
    return parse(text, str(path)), text
