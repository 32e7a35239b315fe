"""What the language server knows about one document: its symbols and every place that
names one, built from the AST as written (families and ``use`` not expanded), so that each
place points at the source the user edits.

Names follow the language's rules (docs/language.md): variables, enzymes and parameters
share one namespace in the whole system; a loop variable is visible in its family's body
only; a name with indices (``x[i + 1]``) names the declaration ``x[i]`` of a family; a
``use`` instance's names are its own file's, reached only through its parameter overrides.

Lines and columns here are the AST's: 1-based, the end column exclusive.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from .. import ast
from ..diagnostics import Span
from ..frontend.printer import penps_expr

VAR, ENZYME, PARAM, MEMBRANE, LOOP, INSTANCE = (
    "var",
    "enzyme",
    "param",
    "membrane",
    "loop variable",
    "instance",
)

READ, WRITE, GATE, DECL, HOST, OVERRIDE, PATH, CALL = (
    "read",
    "write",
    "gate",
    "declaration",
    "host",
    "override",
    "path",
    "call",
)


@dataclass(eq=False)
class Symbol:
    """A declared name: a variable, enzyme, parameter, membrane, loop variable or instance."""

    name: str
    kind: str
    span: Span  # of the name in its declaration
    membrane: str | None = None  # the membrane it is declared in (None: the system's)
    init: ast.Expr | None = None  # a variable's or enzyme's initial value
    value: float | None = None  # a parameter's
    family: str = ""  # the family it is declared in, as written (`for i in 0..N-1`)
    scope: Span | None = None  # a loop variable's family
    indexed: int = 0  # how many indices its declaration has
    use: ast.Use | None = None  # an instance's `use`
    written: Span | None = None  # a variable's or enzyme's declaration (`x[i] = 0`)
    readers: list[Span] = field(default_factory=list)  # spans of programs that read it
    writers: list[Span] = field(default_factory=list)  # that send to it
    refs: list[Occurrence] = field(default_factory=list)  # every place naming it


@dataclass(eq=False)
class Occurrence:
    """One place in the document that names something."""

    line: int
    col: int
    end_col: int
    role: str  # READ, WRITE, GATE, DECL, HOST, OVERRIDE, PATH or CALL
    symbol: Symbol | None = None  # None for a call, a path and an override
    text: str = ""  # the function of a call, the path of a use, the parameter of an override
    use: ast.Use | None = None  # of a path or an override


@dataclass
class MembraneInfo:
    name: str
    span: Span
    name_span: Span
    parent: str | None
    mode: str
    node: ast.Membrane
    children: list[str] = field(default_factory=list)
    members: list[Symbol] = field(default_factory=list)


def name_span(span: Span, name: str) -> Span:
    """The span of ``name`` at the start of ``span`` (a declaration, an indexed name)."""
    return Span(span.file, span.line, span.col, span.line, span.col + len(name))


def resolve_use(use: ast.Use) -> str:
    """The file a ``use`` names, as penps.compose finds it (relative to the using file)."""
    base = os.path.dirname(use.span.file) if use.span.file not in ("", "<string>") else "."
    return os.path.normpath(os.path.join(base, use.path))


class Index:
    """The symbols and occurrences of one parsed document."""

    def __init__(self, system: ast.System, text: str):
        self.system = system
        self.lines = text.splitlines()
        self.symbols: dict[str, Symbol] = {}  # the system's namespace
        self.loops: list[Symbol] = []
        self.membranes: dict[str, MembraneInfo] = {}
        self.instances: list[Symbol] = []
        self.uses: list[ast.Use] = []
        self.by_line: dict[int, list[Occurrence]] = {}
        self.outline: list[Any] | None = None  # the document symbols, once asked for
        self._pending: list[tuple[ast.Name | ast.Target, str, list[Symbol], Span | None]] = []
        for p in system.params:
            sym = Symbol(p.name, PARAM, name_span(p.span, p.name), value=p.value)
            self._declare(sym)
        self._membrane(system.skin, None, [], "")
        if system.host is not None:
            self._host(system.host, [])
        self._resolve()

    # ------------------------------------------------------------ building

    def _declare(self, sym: Symbol) -> None:
        if sym.kind not in (LOOP, MEMBRANE, INSTANCE):
            self.symbols.setdefault(sym.name, sym)
        self._occur(sym.span, sym.name, DECL, sym)

    def _occur(
        self, span: Span, name: str, role: str, sym: Symbol | None, text: str = "",
        use: ast.Use | None = None,
    ) -> Occurrence:  # fmt: skip
        occ = Occurrence(span.line, span.col, span.col + len(name), role, sym, text, use)
        self.by_line.setdefault(span.line, []).append(occ)
        if sym is not None:
            sym.refs.append(occ)
        return occ

    def _membrane(self, m: ast.Membrane, parent: str | None, loops: list[Symbol], fam: str) -> None:
        name = m.name
        if name:  # a membrane (a family's body has no name: it belongs to the enclosing one)
            sym = Symbol(name, MEMBRANE, name_span(m.name_span, name), parent, family=fam)
            sym.indexed = len(m.indices)
            self._occur(sym.span, name, DECL, sym)
            if name not in self.membranes:
                self.membranes[name] = MembraneInfo(name, m.span, sym.span, parent, m.mode, m)
                if parent is not None and parent in self.membranes:
                    self.membranes[parent].children.append(name)
            self._indices(m.indices, loops)
        here = name or parent
        for d in m.decls:
            sym = Symbol(d.name, d.kind, name_span(d.span, d.name), here, d.init, family=fam)
            sym.indexed = len(d.indices)
            sym.written = d.span
            self._declare(sym)
            if here in self.membranes and self.symbols.get(d.name) is sym:
                self.membranes[here].members.append(sym)
            self._indices(d.indices, loops)
            self._expr(d.init, READ, loops, None)
        for p in m.programs:
            self._expr(p.production, READ, loops, p.span)
            if p.guard is not None:
                self._expr(p.guard, READ, loops, p.span)
            if p.enzyme is not None:
                self._name(p.enzyme, GATE, loops, p.span)
            for t in p.targets:
                self._pending.append((t, WRITE, list(loops), p.span))
                self._indices(t.indices, loops)
        for c in m.children:
            self._membrane(c, here, loops, fam)
        for f in m.families:
            self._expr(f.lo, READ, loops, None)
            self._expr(f.hi, READ, loops, None)
            loop = Symbol(f.var, LOOP, f.var_span, here, family=fam, scope=f.span)
            self.loops.append(loop)
            self._occur(f.var_span, f.var, DECL, loop)
            lo = self.text_of(f.lo.span) or penps_expr(f.lo)
            hi = self.text_of(f.hi.span) or penps_expr(f.hi)
            written = f"for {f.var} in {lo}..{hi}"
            self._membrane(
                f.body, here, [*loops, loop], written if not fam else f"{fam}, {written}"
            )
        for u in m.uses:
            self.uses.append(u)
            sym = Symbol(u.name, INSTANCE, name_span(u.name_span, u.name), here, family=fam)
            sym.use = u
            sym.indexed = len(u.indices)
            self.instances.append(sym)
            self._occur(sym.span, u.name, DECL, sym)
            self._indices(u.indices, loops)
            path = u.path_span
            self._occur(path, '"' + u.path + '"', PATH, None, u.path, u)
            for pname, expr, pspan in u.overrides:
                self._occur(name_span(pspan, pname), pname, OVERRIDE, None, pname, u)
                self._expr(expr, READ, loops, None)

    def _host(self, h: ast.Host, loops: list[Symbol]) -> None:
        for n in (*h.inputs, *h.outputs, *h.restore):
            self._name(n, HOST, loops, None)
        if h.until is not None:
            self._expr(h.until, READ, loops, None)
        for f in h.families:
            self._expr(f.lo, READ, loops, None)
            self._expr(f.hi, READ, loops, None)
            loop = Symbol(f.var, LOOP, f.var_span, None, scope=f.span)
            self.loops.append(loop)
            self._occur(f.var_span, f.var, DECL, loop)
            self._host(f.body, [*loops, loop])

    def _indices(self, indices: tuple[ast.Expr, ...], loops: list[Symbol]) -> None:
        for e in indices:
            self._expr(e, READ, loops, None)

    def _expr(self, e: ast.Expr, role: str, loops: list[Symbol], program: Span | None) -> None:
        stack = [e]
        while stack:  # names and calls, left to right
            x = stack.pop()
            if isinstance(x, ast.Name):
                self._name(x, role, loops, program)
            elif isinstance(x, ast.Binary):
                stack += (x.right, x.left)
            elif isinstance(x, ast.Unary):
                stack.append(x.operand)
            elif isinstance(x, ast.Call):
                if x.func_span.line > 0:
                    self._occur(x.func_span, x.func, CALL, None, x.func)
                stack.extend(reversed(x.args))

    def _name(self, n: ast.Name, role: str, loops: list[Symbol], program: Span | None) -> None:
        self._pending.append((n, role, list(loops), program))
        self._indices(n.indices, loops)

    def _resolve(self) -> None:
        """Point every name at its declaration (declarations may come after their uses)."""
        for node, role, loops, program in self._pending:
            name = node.name
            span = node.name_span if isinstance(node, ast.Target) else node.span
            sym = next((lp for lp in reversed(loops) if lp.name == name), None)
            if sym is None:
                sym = self.symbols.get(name)
            if sym is None or span.line <= 0:
                continue
            self._occur(span, name, role, sym)
            if program is not None:  # a program's names come one after another
                if role in (READ, GATE) and (not sym.readers or sym.readers[-1] is not program):
                    sym.readers.append(program)
                elif role == WRITE and (not sym.writers or sym.writers[-1] is not program):
                    sym.writers.append(program)
        self._pending = []
        for occs in self.by_line.values():
            occs.sort(key=lambda o: o.col)

    # ------------------------------------------------------------ queries

    def at(self, line: int, col: int) -> Occurrence | None:
        """The occurrence under (line, col), 1-based; the one just before the cursor too
        (a cursor at the end of a word)."""
        occs = self.by_line.get(line, ())
        for o in occs:
            if o.col <= col < o.end_col:
                return o
        for o in occs:
            if o.end_col == col:
                return o
        return None

    def membrane_at(self, line: int, col: int) -> MembraneInfo | None:
        """The innermost membrane whose block holds (line, col)."""
        best: MembraneInfo | None = None
        for info in self.membranes.values():
            if contains(info.span, line, col):
                if best is None or contains(best.span, info.span.line, info.span.col):
                    best = info
        return best

    def loops_at(self, line: int, col: int) -> list[Symbol]:
        return [lp for lp in self.loops if lp.scope is not None and contains(lp.scope, line, col)]

    def text_of(self, span: Span) -> str:
        """The source text of a span (its lines joined, spaces collapsed)."""
        if span.line <= 0 or span.line > len(self.lines):
            return ""
        if span.line == span.end_line:
            return self.lines[span.line - 1][span.col - 1 : span.end_col - 1]
        parts = [self.lines[span.line - 1][span.col - 1 :]]
        parts += self.lines[span.line : span.end_line - 1]
        if span.end_line <= len(self.lines):
            parts.append(self.lines[span.end_line - 1][: span.end_col - 1])
        return " ".join(p.strip() for p in parts)

    def all_symbols(self) -> Iterator[Symbol]:
        yield from self.symbols.values()
        yield from self.loops
        yield from self.instances
        for info in self.membranes.values():
            occ = self.at(info.name_span.line, info.name_span.col)
            if occ is not None and occ.symbol is not None:
                yield occ.symbol


def contains(span: Span, line: int, col: int) -> bool:
    if span.line <= 0:
        return False
    if line < span.line or line > span.end_line:
        return False
    if line == span.line and col < span.col:
        return False
    return not (line == span.end_line and col > span.end_col)
