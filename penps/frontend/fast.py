"""The fast path: a small recursive-descent parser over the same grammar, about 10x faster
than Lark on large files, that builds the very AST, spans included, that the recovering
path builds. Anything it cannot read it gives up on (``None``), and the recovering parse
looks at the file, so the diagnostics of a bad file are always that path's."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from typing import TypeVar

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span
from .grammar import KEYWORDS, MAX_EXPR_DEPTH, MAX_NESTING, too_deep

_FAST_TOKEN = re.compile(
    r"(?P<ws>[ \t\f\r]+)"
    r"|(?P<nl>\n)"
    r"|(?P<comment>#[^\r\n]*|//[^\r\n]*)"
    r"|(?P<NUMBER>(?:\d+\.(?!\.)\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<STRING>\"[^\"\n]*\")"
    r"|(?P<INDEXED>[A-Za-z_][A-Za-z0-9_]*\[)"  # a name and the `[` right after it
    r"|(?P<ONE_PARALLEL>one-parallel)"
    r"|(?P<ZERO_RESET>zero-reset)"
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
        #: E0006 for each expression nested too deeply: a file valid but for these is
        #: refused here, without the full parser's much slower pass over it
        self.too_deep: list[Diagnostic] = []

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
        if r[1] > MAX_EXPR_DEPTH:  # E0006, as the full parser says it (and 0 in its place)
            self.too_deep.append(too_deep(self.file, r[2], r[3], r[1]))
            span = Span(self.file, r[2], r[3], r[4], r[5])
            return ast.Num(span, 0.0), 1, r[2], r[3], r[4], r[5]
        return r

    def _binary(self, op: str, a: _Res, b: _Res) -> _Res:
        span = Span(self.file, a[2], a[3], b[4], b[5])
        depth = 1 + (a[1] if a[1] > b[1] else b[1])
        return ast.Binary(span, op, a[0], b[0]), depth, a[2], a[3], b[4], b[5]

    def expr(self) -> _Res:
        """``or`` < ``and`` < ``not`` < a comparison (the grammar's ``expr``)."""
        left = self.conjunction()
        while self.kinds[self.i] == "or":
            self.i += 1
            left = self._binary("or", left, self.conjunction())
        return left

    def conjunction(self) -> _Res:
        left = self.negation()
        while self.kinds[self.i] == "and":
            self.i += 1
            left = self._binary("and", left, self.negation())
        return left

    def _prefix(self, op: str, operand: Callable[[], _Res]) -> _Res:
        """A prefix operator at the current token (``-`` or ``not``) and its operand."""
        i = self.i
        self.i = i + 1
        r = operand()
        span = Span(self.file, self.lines[i], self.cols[i], r[4], r[5])
        return ast.Unary(span, op, r[0]), r[1] + 1, self.lines[i], self.cols[i], r[4], r[5]

    def negation(self) -> _Res:
        if self.kinds[self.i] == "not":
            return self._prefix("not", self.negation)
        return self.comparison()

    def comparison(self) -> _Res:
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
        if self.kinds[self.i] == "-":
            return self._prefix("-", self.unary)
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
        zero_reset = self.kinds[self.i] == "ZERO_RESET"
        if zero_reset:
            self.i += 1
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
            zero_reset=zero_reset,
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
        end_line, end_col = targets[-1].span.end_line, targets[-1].span.end_col
        guard = None
        if kinds[self.i] == "when":
            self.i += 1
            g = self.top_expr()
            guard, end_line, end_col = g[0], g[4], g[5]
        return ast.Program(
            production=r[0],
            targets=tuple(targets),
            span=Span(self.file, start_line, start_col, end_line, end_col),
            enzyme=enzyme,
            nonlocal_=nonlocal_,
            guard=guard,
        )

    def host(self) -> ast.Host:
        start = self.expect("host")
        self.expect("{")
        return self.host_items(start, in_family=False)

    def host_items(self, start: int, in_family: bool) -> ast.Host:
        lists: dict[str, list[ast.Name]] = {"input": [], "output": [], "restore": []}
        families: list[ast.HostFamily] = []
        ranges: list[ast.InputRange] = []
        steps = 1
        until: ast.Expr | None = None
        steps_span = ast.NOWHERE
        ran = False
        while True:
            kind = self.kinds[self.i]
            if kind == "input":
                self.i += 1
                for n, rng in self.statement(self.input_name):
                    lists["input"].append(n)
                    if rng is not None:
                        ranges.append(rng)
            elif kind in lists:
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
            ranges=tuple(ranges),
        )

    def input_name(self) -> tuple[ast.Name, ast.InputRange | None]:
        """``x`` or ``x in [lo, hi]``"""
        n = self.name()
        if self.kinds[self.i] != "in":
            return n, None
        self.i += 1
        self.expect("[")
        lo, _, _ = self.signed()
        self.expect(",")
        hi, _, _ = self.signed()
        close = self.expect("]")
        if not lo <= hi:
            raise _GiveUp  # E0306
        end = self.between(close, close)
        span = Span(self.file, n.span.line, n.span.col, end.end_line, end.end_col)
        return n, ast.InputRange(n, lo, hi, span)


def _fast_parse(text: str, filename: str) -> ast.System | None:
    """The AST of a valid file in one pass, or None if the full parser must look at it.
    A file valid but for expressions nested too deeply: CompileError with their E0006s."""
    try:
        parser = _FastParser(text, filename)
        system = parser.system()
    except (_GiveUp, RecursionError):
        return None
    if parser.too_deep:
        raise CompileError(parser.too_deep, {filename: text})
    return system
