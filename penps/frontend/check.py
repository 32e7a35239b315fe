"""Static checks of a parsed system: names, locality, coefficients, host interface.

:func:`check` returns every error and warning of a model, sorted by place; it never raises
for a bad model. Both front ends (``.penps`` and ``.pep``) build the same AST and call it.

Codes (stable; see docs/language.md):

========  ===========================================================================
E0101     undeclared name                      E0102  duplicate name
E0103     duplicate membrane name              E0104  cycle / second parent in the tree
E0105     not exactly one top-level membrane
E0201     production reads another membrane    E0202  target outside own/parent/children
E0203     gate is not an enzyme of the membrane
E0204     non-positive coefficient             E0205  coefficients sum to zero or overflow
E0206     unknown function                     E0207  wrong number of arguments
E0208     parameter used as target or gate     E0209  initial value reads a variable
E0210     plain mode on an enzymatic membrane  E0211  expression nested too deeply
E0212     enzymatic mode on a plain membrane   E0213  a number where a condition is needed
E0214     a condition where a number is needed
E0301     host name is not a variable/enzyme   E0302  halting condition never changes
E0303     step count / bound not >= 1          E0305  name listed twice in a host list
W0101     unused variable or enzyme            W0102  program that can never fire
W0103     unused parameter                     W0104  output that never changes
W0215     a guard that can never hold
========  ===========================================================================
(E0304, a second ``host`` block or ``run`` line, is reported by the parser.)
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from .. import ast
from ..diagnostics import Diagnostic, Span, error, sort_key, warning
from ..functions import FUNCTIONS, DomainError
from .expand import has_families

__all__ = ["check", "check_membrane_tree", "errors_of"]

PARAM = "param"


@dataclass(frozen=True)
class _Symbol:
    name: str
    kind: str  # ast.VAR, ast.ENZYME or PARAM
    membrane: str | None  # None for a parameter
    span: Span

    def describe(self) -> str:
        if self.kind == PARAM:
            return "a parameter"
        what = "a variable" if self.kind == ast.VAR else "an enzyme"
        return f"{what} of membrane `{self.membrane}`"


def _at(span: Span) -> str:
    return f"{span.line}:{span.col}"


def _name_span(decl: ast.VarDecl) -> Span:
    """The span of a declaration's name (a declaration starts with its name)."""
    s = decl.span
    if s.line <= 0:
        return s
    return Span(s.file, s.line, s.col, s.line, s.col + len(decl.name), s.context)


def _param_name_span(p: ast.Param) -> Span:
    s = p.span
    if s.line <= 0:
        return s
    return Span(s.file, s.line, s.col, s.line, s.col + len(p.name), s.context)


def errors_of(diagnostics: Iterable[Diagnostic]) -> list[Diagnostic]:
    """Only the errors of a list of diagnostics."""
    return [d for d in diagnostics if d.is_error]


def _near(name: str, candidates: Iterable[str]) -> list[str]:
    return difflib.get_close_matches(name, sorted(set(candidates)), n=3, cutoff=0.6)


def _quote_list(names: Sequence[str], limit: int = 12) -> str:
    shown = ", ".join(f"`{n}`" for n in names[:limit])
    if len(names) > limit:
        shown += f", ... ({len(names) - limit} more)"
    return shown


def _const_value(expr: ast.Expr) -> float | None:
    """The value of an expression that reads no name, or None (names, errors, non-finite)."""

    def ev(e: ast.Expr) -> float:
        if isinstance(e, ast.Num):
            return e.value
        if isinstance(e, ast.Unary):
            return float(ev(e.operand) == 0.0) if e.op == "not" else -ev(e.operand)
        if isinstance(e, ast.Binary):
            a, b = ev(e.left), ev(e.right)
            op = e.op
            if op == "and":
                return float(a != 0.0 and b != 0.0)
            if op == "or":
                return float(a != 0.0 or b != 0.0)
            if op == "+":
                return a + b
            if op == "-":
                return a - b
            if op == "*":
                return a * b
            if op == "/":
                return a / b
            if op == "^":
                return float(a**b)
            return float(
                {"<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b, "==": a == b, "!=": a != b}[op]
            )
        if isinstance(e, ast.Call):
            f = FUNCTIONS[e.func]
            return float(f.python(*[ev(a) for a in e.args]))
        raise LookupError  # a name: not a constant

    try:
        v = ev(expr)
    except (LookupError, ArithmeticError, DomainError, ValueError, TypeError):
        return None
    return v if isinstance(v, float) and math.isfinite(v) else None


# ---------------------------------------------------------------- membrane tree


def check_membrane_tree(
    membranes: Sequence[tuple[str, Span]], edges: Sequence[tuple[str, str, Span]]
) -> list[Diagnostic]:
    """Check a membrane tree given as declared membranes and (parent, child, span) edges.

    For front ends that build the tree from a separate structure description (the
    ``.pep`` importer): reports E0103 (a membrane declared twice), E0101 (an edge naming an
    undeclared membrane), E0104 (a membrane with two parents, or inside itself) and E0105
    (not exactly one top-level membrane). ``check`` covers the same rules for an AST.
    """
    diags: list[Diagnostic] = []
    first: dict[str, Span] = {}
    for name, span in membranes:
        if name in first:
            diags.append(
                error(
                    "E0103",
                    f"duplicate membrane name `{name}`",
                    span,
                    f"`{name}` is first declared at {_at(first[name])}",
                )
            )
        else:
            first[name] = span
    parent: dict[str, str] = {}
    for p, c, span in edges:
        bad = False
        for n in (p, c):
            if n not in first:
                near = _near(n, first)
                notes = [f"did you mean `{near[0]}`?"] if near else []
                diags.append(error("E0101", f"undeclared membrane `{n}`", span, *notes))
                bad = True
        if bad:
            continue
        if c in parent and parent[c] != p:
            diags.append(
                error(
                    "E0104",
                    f"membrane `{c}` has two parents, `{parent[c]}` and `{p}`",
                    span,
                    "membranes form a tree: each one sits inside exactly one other",
                )
            )
            continue
        if c == p:
            diags.append(error("E0104", f"membrane `{c}` is placed inside itself", span))
            continue
        parent[c] = p
    # cycles: follow parents; a walk that comes back to its start is a cycle
    in_cycle: set[str] = set()
    reported: set[frozenset[str]] = set()
    for start in parent:
        path = [start]
        seen = {start}
        cur = start
        while cur in parent:
            cur = parent[cur]
            if cur in seen:
                if cur == start:
                    ring = frozenset(path)
                    in_cycle |= ring
                    if ring not in reported:
                        reported.add(ring)
                        chain = " inside ".join(f"`{n}`" for n in [*path, start])
                        diags.append(
                            error(
                                "E0104",
                                f"cycle in the membrane tree: {chain}",
                                first[start],
                            )
                        )
                break
            seen.add(cur)
            path.append(cur)
    roots = [n for n in first if n not in parent and n not in in_cycle]
    if len(roots) != 1:
        if not roots:
            anchor = membranes[0][1] if membranes else Span("<generated>", 0, 0, 0, 0)
            diags.append(
                error("E0105", "no top-level membrane (the skin); the tree has no root", anchor)
            )
        else:
            for r in roots[1:]:
                diags.append(
                    error(
                        "E0105",
                        f"a second top-level membrane `{r}`; a system has exactly one skin",
                        first[r],
                        f"the skin is `{roots[0]}`",
                    )
                )
    return sorted(diags, key=sort_key)


# ---------------------------------------------------------------- the checker


class _Checker:
    def __init__(self, system: ast.System):
        self.system = system
        self.diags: list[Diagnostic] = []
        self.symbols: dict[str, _Symbol] = {}
        self.parent: dict[str, str | None] = {}
        self.children: dict[str, list[str]] = {}  # membrane -> its child membranes
        self.decls: dict[str, ast.VarDecl] = {}  # name -> its first declaration
        self._near: dict[str, set[str]] = {}
        self._visible: dict[str, list[str]] = {}
        self.members: dict[str, list[str]] = {}  # membrane -> its slot names
        self.has_enzymes: dict[str, bool] = {}
        # usage
        self.read: set[str] = set()  # read by a production (hence consumed when applied)
        self.guard_read: set[str] = set()  # read by a guard (never consumed by it)
        self.targeted: set[str] = set()
        self.gates: set[str] = set()
        self.host_used: set[str] = set()
        self.params_used: set[str] = set()
        # names declared twice: already an E0102, so no further judgement on their uses
        self.ambiguous: set[str] = set()
        self._may_neg: set[str] | None = None

    def err(self, code: str, msg: str, span: Span, *notes: str) -> None:
        self.diags.append(error(code, msg, span, *notes))

    def warn(self, code: str, msg: str, span: Span, *notes: str) -> None:
        self.diags.append(warning(code, msg, span, *notes))

    # -- declarations

    def collect(self) -> None:
        for p in self.system.params:
            self.declare(_Symbol(p.name, PARAM, None, _param_name_span(p)))
        seen_membranes: dict[str, Span] = {}

        def walk(m: ast.Membrane, parent: str | None) -> None:
            if m.name in seen_membranes:
                self.err(
                    "E0103",
                    f"duplicate membrane name `{m.name}`",
                    m.name_span,
                    f"`{m.name}` is first declared at {_at(seen_membranes[m.name])}",
                )
            else:
                seen_membranes[m.name] = m.name_span
                self.parent[m.name] = parent
                if parent is not None:
                    self.children.setdefault(parent, []).append(m.name)
                self.members[m.name] = []
                self.has_enzymes[m.name] = False
            for d in m.decls:
                self.decls.setdefault(d.name, d)
                sym = _Symbol(d.name, d.kind, m.name, _name_span(d))
                if self.declare(sym) and m.name in self.members:
                    self.members[m.name].append(d.name)
                if d.kind == ast.ENZYME:
                    self.has_enzymes[m.name] = True
            for c in m.children:
                walk(c, m.name)

        walk(self.system.skin, None)

    def declare(self, sym: _Symbol) -> bool:
        prev = self.symbols.get(sym.name)
        if prev is not None:
            self.ambiguous.add(sym.name)
            self.err(
                "E0102",
                f"duplicate name `{sym.name}`",
                sym.span,
                f"`{sym.name}` is first declared at {_at(prev.span)} as {prev.describe()}",
                "variables, enzymes and parameters share one namespace in the whole system",
            )
            return False
        self.symbols[sym.name] = sym
        return True

    # -- names

    def undeclared(self, name: ast.Name, visible: Sequence[str], where: str) -> None:
        if name.name in FUNCTIONS:
            self.err(
                "E0101",
                f"undeclared name `{name.name}`",
                name.span,
                f"`{name.name}` is a function; call it as `{name.name}(...)`",
            )
            return
        near = _near(name.name, visible) or _near(name.name, self.symbols)
        if near:
            note = "did you mean " + " or ".join(f"`{n}`" for n in near) + "?"
        elif visible:
            note = f"names declared {where}: {_quote_list(list(visible))}"
        else:
            note = f"no names are declared {where}"
        self.err("E0101", f"undeclared name `{name.name}`", name.span, note)

    def functions(self, expr: ast.Expr) -> None:
        for call in ast.calls_in(expr):
            span = call.func_span if call.func_span.line > 0 else call.span
            f = FUNCTIONS.get(call.func)
            if f is None:
                near = _near(call.func, FUNCTIONS)
                notes = (
                    ["did you mean " + " or ".join(f"`{n}`" for n in near) + "?"] if near else []
                )
                if call.func in self.symbols:
                    notes.append(f"`{call.func}` is {self.symbols[call.func].describe()}")
                self.err("E0206", f"unknown function `{call.func}`", span, *notes)
            elif not f.accepts(len(call.args)):
                n = len(call.args)
                self.err("E0207", f"`{call.func}` takes {f.arity_text()}, but is given {n}", span)

    def visible_in(self, membrane: str) -> list[str]:
        """The names a program of ``membrane`` may read (computed once per membrane: a
        membrane of a large family may hold many thousands)."""
        if membrane not in self._visible:
            params = (p.name for p in self.system.params)
            self._visible[membrane] = [*self.members.get(membrane, []), *params]
        return self._visible[membrane]

    def init(self, decl: ast.VarDecl, membrane: str) -> None:
        self.functions(decl.init)
        self.numeric(decl.init)
        for n in ast.names_in(decl.init):
            sym = self.symbols.get(n.name)
            if sym is None:
                self.undeclared(n, [p.name for p in self.system.params], "as parameters")
            elif n.name in self.ambiguous:
                self.params_used.add(n.name)
            elif sym.kind != PARAM:
                self.err(
                    "E0209",
                    f"the initial value of `{decl.name}` reads `{n.name}`, {sym.describe()}",
                    n.span,
                    "initial values are expressions over parameters and numbers only",
                )
            else:
                self.params_used.add(n.name)

    # -- programs

    def neighbourhood(self, m: str) -> set[str]:
        near = self._near.get(m)
        if near is None:
            near = {m, *self.children.get(m, ())}
            p = self.parent.get(m)
            if p is not None:
                near.add(p)
            self._near[m] = near
        return near

    def program(self, prog: ast.Program, m: ast.Membrane) -> None:
        mname = m.name
        self.functions(prog.production)
        self.numeric(prog.production)
        if prog.guard is not None:
            self.guard(prog, mname)
        self.reads(prog.production, prog, mname, "the production function", self.read)

        if prog.enzyme is not None:
            self.gate(prog, prog.enzyme, mname)

        total = 0.0
        for t in prog.targets:
            total += t.coef
            cspan = t.coef_span if t.coef_span.line > 0 else t.span
            if not (t.coef > 0.0) or not math.isfinite(t.coef):
                self.err(
                    "E0204",
                    f"the coefficient of `{t.name}` must be a positive number, not {t.coef:g}",
                    cspan,
                )
            nspan = t.name_span if t.name_span.line > 0 else t.span
            sym = self.symbols.get(t.name)
            if sym is None:
                near = sorted(self.neighbourhood(mname))
                names = [v for mm in near for v in self.members.get(mm, [])]
                self.undeclared(
                    ast.Name(nspan, t.name), names, f"in `{mname}`, its parent and its children"
                )
                continue
            if t.name in self.ambiguous:
                self.targeted.add(t.name)
                continue
            if sym.kind == PARAM:
                self.params_used.add(t.name)
                self.err(
                    "E0208",
                    f"the target `{t.name}` is a parameter; parameters cannot be targets",
                    nspan,
                    "declare it with `var` in a membrane if programs should send to it",
                )
                continue
            self.targeted.add(t.name)
            if not prog.nonlocal_ and sym.membrane not in self.neighbourhood(mname):
                self.err(
                    "E0202",
                    f"the target `{t.name}` is in membrane `{sym.membrane}`, which is not "
                    f"`{mname}`, its parent or one of its children",
                    nspan,
                    f"`{t.name}` is declared at {_at(sym.span)}; write `global` before the "
                    "program to lift this rule",
                )
        # one bad coefficient is already an E0204; a sum that cancels or overflows is news
        if len(prog.targets) > 1 and (total == 0.0 or not math.isfinite(total)):
            first, last = prog.targets[0].span, prog.targets[-1].span
            span = Span(first.file, first.line, first.col, last.end_line, last.end_col)
            what = "sum to zero" if total == 0.0 else "sum to more than the largest float"
            note = "each target receives coefficient / sum of the production value"
            if total != 0.0:
                note += "; scale the coefficients down (only their ratios matter)"
            self.err("E0205", f"the coefficients of the repartition {what}", span, note)

    def gate(self, prog: ast.Program, e: ast.Name, mname: str) -> None:
        sym = self.symbols.get(e.name)
        if sym is None:
            enzymes = [v for v in self.members.get(mname, []) if self.is_enzyme(v)]
            self.undeclared(e, enzymes, f"as enzymes of membrane `{mname}`")
            return
        self.gates.add(e.name)
        if e.name in self.ambiguous:
            return
        if sym.kind == PARAM:
            self.params_used.add(e.name)
            self.err(
                "E0208",
                f"the gate `{e.name}` is a parameter; a program is gated by an enzyme",
                e.span,
                f"declare `{e.name}` with `enzyme` in membrane `{mname}`",
            )
        elif sym.kind != ast.ENZYME:
            self.err(
                "E0203",
                f"the gate `{e.name}` is {sym.describe()}, not an enzyme",
                e.span,
                f"declare it with `enzyme` in membrane `{mname}`",
            )
        elif sym.membrane != mname and not prog.nonlocal_:
            self.err(
                "E0203",
                f"the gate `{e.name}` is {sym.describe()}, not of `{mname}`",
                e.span,
                "a program is gated by an enzyme of its own membrane",
            )

    def reads(self, e: ast.Expr, prog: ast.Program, mname: str, what: str, into: set[str]) -> None:
        """The names ``e`` (a production or a guard of ``prog``) reads: declared (E0101),
        of the program's own membrane unless it is `global` (E0201); each variable and
        enzyme read is added to ``into``."""
        for n in ast.names_in(e):
            sym = self.symbols.get(n.name)
            if sym is None:
                visible = self.visible_in(mname)
                self.undeclared(n, visible, f"in membrane `{mname}` and as parameters")
                continue
            if sym.kind == PARAM:
                self.params_used.add(n.name)
                continue
            into.add(n.name)
            if sym.membrane != mname and not prog.nonlocal_ and n.name not in self.ambiguous:
                self.err(
                    "E0201",
                    f"{what} reads `{n.name}`, {sym.describe()}",
                    n.span,
                    f"a program of membrane `{mname}` reads only its own membrane's variables"
                    " and enzymes, and parameters",
                    f"`{n.name}` is declared at {_at(sym.span)}; write `global` before the "
                    "program to lift this rule",
                )

    # -- guards

    def guard(self, prog: ast.Program, mname: str) -> None:
        """A guard: its names as a production's (but never consumed), a condition (E0213),
        and a warning if it can never hold (W0215)."""
        guard = prog.guard
        assert guard is not None
        self.functions(guard)
        self.reads(guard, prog, mname, "the guard", self.guard_read)
        before = len(self.diags)
        self.condition(guard)
        why = _never_holds(guard) if len(self.diags) == before else None
        if why is not None:
            self.warn(
                "W0215", "this guard can never hold", guard.span, why, "the program never applies"
            )

    def condition(self, e: ast.Expr) -> None:
        """E0213 where a guard, or an operand of `and`, `or`, `not`, is a number."""
        if _is_logic(e):
            for operand in _logic_operands(e):
                self.condition(operand)
        elif isinstance(e, ast.Binary) and e.op in ast.COMPARISONS:
            self.numeric(e.left)
            self.numeric(e.right)
        else:
            self.err(
                "E0213",
                "a number where a condition is needed",
                e.span,
                "a guard is a comparison (`< <= > >= == !=`), or conditions joined by `and`, "
                "`or` and `not`",
                "for a number x, write `x != 0`",
            )
            self.numeric(e)

    def numeric(self, e: ast.Expr) -> None:
        """E0214 for each outermost `and`, `or` or `not` in an expression that must be a
        number (a production, an initial value, an operand of arithmetic, a comparison or a
        function, the halting condition)."""
        stack = [e]
        while stack:
            x = stack.pop()
            if isinstance(x, ast.Unary | ast.Binary) and _is_logic(x):
                self.err(
                    "E0214",
                    f"a condition (`{x.op}`) where a number is needed",
                    x.span,
                    "`and`, `or` and `not` may only stand in a guard (`F -> 1|y when C;`)",
                    "a comparison alone gives 1.0 or 0.0 and may stand anywhere",
                )
            elif isinstance(x, ast.Unary):
                stack.append(x.operand)
            elif isinstance(x, ast.Binary):
                stack += [x.right, x.left]
            elif isinstance(x, ast.Call):
                stack += reversed(x.args)

    def is_enzyme(self, name: str) -> bool:
        s = self.symbols.get(name)
        return s is not None and s.kind == ast.ENZYME

    # -- host

    def host(self, host: ast.Host) -> None:
        lists = (("input", host.inputs), ("output", host.outputs), ("restore", host.restore))
        for label, names in lists:
            seen: dict[str, Span] = {}
            for n in names:
                if n.name in seen:
                    self.err(
                        "E0305",
                        f"`{n.name}` is listed twice in `{label}`",
                        n.span,
                        f"first listed at {_at(seen[n.name])}",
                    )
                    continue
                seen[n.name] = n.span
                sym = self.symbols.get(n.name)
                if n.name in self.ambiguous:
                    self.host_used.add(n.name)
                elif sym is None:
                    slots = [s for s, v in self.symbols.items() if v.kind != PARAM]
                    self.undeclared(n, slots, "as variables or enzymes")
                elif sym.kind == PARAM:
                    self.params_used.add(n.name)
                    extra = (
                        "parameters never change, so they need no restoring"
                        if label == "restore"
                        else "set parameters at load time (--set NAME=VALUE)"
                    )
                    self.err(
                        "E0301",
                        f"`{label}` lists `{n.name}`, a parameter; it takes variables and enzymes",
                        n.span,
                        extra,
                    )
                else:
                    self.host_used.add(n.name)
        if host.steps < 1:
            span = host.steps_span if host.steps_span.line > 0 else host.span
            what = "the step bound after `max`" if host.until is not None else "the step count"
            self.err("E0303", f"{what} must be >= 1, not {host.steps}", span)
        if host.until is not None:
            self.functions(host.until)
            self.numeric(host.until)
            for n in ast.names_in(host.until):
                sym = self.symbols.get(n.name)
                if sym is None:
                    self.undeclared(n, list(self.symbols), "in the system")
                elif sym.kind == PARAM:
                    self.params_used.add(n.name)
                else:
                    self.host_used.add(n.name)

    def halting(self, host: ast.Host) -> None:
        """E0302, once every program has been seen (it needs the written-to sets)."""
        if host.until is None:
            return
        names = ast.names_in(host.until)
        if any(n.name not in self.symbols for n in names):
            return  # already an E0101
        changing = self.read | self.targeted | {n.name for n in host.inputs}
        slots = [n.name for n in names if self.symbols[n.name].kind != PARAM]
        if not any(s in changing for s in slots):
            if slots:
                reason = (
                    "no program targets or consumes "
                    + _quote_list(sorted(set(slots)))
                    + ", and none is an input"
                )
            else:
                reason = "it reads no variable or enzyme"
            self.err(
                "E0302",
                "the halting condition can never change during a sample",
                host.until.span,
                reason,
                "a sample would always stop after one step, or always run to the bound",
            )

    # -- warnings

    def warnings(self) -> None:
        host = self.system.host
        # declarations the front end has already warned about (a .pep name declared twice)
        told = {(w.span.file, w.span.line, w.span.col) for w in self.system.warnings}
        # once, not per program: 1000 PIDMC instances have 3000 inputs and 27 000 programs
        inputs = {n.name for n in host.inputs} if host is not None else set()
        for m in ast.membranes(self.system):
            for d in m.decls:
                sym = self.symbols.get(d.name)
                if sym is None or sym.span != _name_span(d):
                    continue  # a duplicate, already an error
                if (d.span.file, d.span.line, d.span.col) in told:
                    continue
                used = d.name in self.read or d.name in self.targeted or d.name in self.gates
                used = used or d.name in self.guard_read
                if not used and d.name not in self.host_used:
                    what = "variable" if d.kind == ast.VAR else "enzyme"
                    self.warn(
                        "W0101",
                        f"unused {what} `{d.name}`",
                        _name_span(d),
                        "no program reads or targets it and the host does not use it",
                    )
            for prog in m.programs:
                self.never_fires(prog, host, inputs)
        for p in self.system.params:
            if p.name not in self.params_used and p.name not in self.ambiguous:
                self.warn("W0103", f"unused parameter `{p.name}`", _param_name_span(p))
        if host is not None:
            inputs = {n.name for n in host.inputs}
            for n in host.outputs:
                sym = self.symbols.get(n.name)
                if sym is None or sym.kind == PARAM:
                    continue
                if n.name not in self.targeted and n.name not in inputs:
                    if n.name in self.read:
                        fate = "it only ever keeps its value or is consumed to 0"
                    else:
                        fate = "it always reads its initial value"
                    self.warn(
                        "W0104",
                        f"the output `{n.name}` is never the target of a program",
                        n.span,
                        fate,
                    )

    def never_fires(self, prog: ast.Program, host: ast.Host | None, inputs: set[str]) -> None:
        """W0102: a gate that is a constant c <= 0 while everything F reads stays >= 0.

        The program is active only when its enzyme exceeds the minimum of the values its
        production reads; with a constant enzyme c <= 0 that needs a value below c, hence
        a negative one. The sign analysis (:meth:`may_go_negative`) is conservative, so
        the warning is given only when the program provably never fires.
        """
        if prog.enzyme is None:
            return
        e = prog.enzyme.name
        sym = self.symbols.get(e)
        if sym is None or sym.kind != ast.ENZYME or e in self.ambiguous:
            return
        if e in self.targeted or e in inputs or e in self.read:
            return  # its value can change
        decl = self.decl_of(e)
        if decl is None:
            return
        start = _const_value(decl.init)
        if start is None or start > 0.0:
            return
        reads = sorted(
            {
                n.name
                for n in ast.names_in(prog.production)
                if n.name in self.symbols and self.symbols[n.name].kind != PARAM
            }
        )
        if not reads:
            return  # F reads no variable: always active
        negative = self.may_go_negative(host)
        if any(r in negative for r in reads):
            return  # it fires when one of them goes below the threshold: a gate idiom
        self.warn(
            "W0102",
            f"this program can never fire: its enzyme `{e}` is always {start:g}",
            prog.enzyme.span,
            f"it fires only when the smallest of {_quote_list(reads)} is below {start:g}, but "
            "they start >= 0 and only ever receive non-negative values",
            f"no program writes `{e}` and the host does not input it",
        )

    def may_go_negative(self, host: ast.Host | None) -> set[str]:
        """Variables and enzymes that might ever hold a negative value (over-approximated).

        A slot may be negative if it starts negative (or from an expression over
        parameters, which a user may override), if the host writes it, or if a program
        whose production might be negative sends to it. Consumption sets values to 0 and
        shares have the sign of the production, so everything else stays >= 0.
        """
        if self._may_neg is not None:
            return self._may_neg
        neg: set[str] = {n.name for n in host.inputs} if host is not None else set()
        for m in ast.membranes(self.system):
            for d in m.decls:
                v = _const_value(d.init)
                if v is None or v < 0.0:
                    neg.add(d.name)
        # a worklist: a program is looked at again only when a name it reads joins `neg`
        programs = [p for m in ast.membranes(self.system) for p in m.programs]
        readers: dict[str, list[int]] = {}
        for i, prog in enumerate(programs):
            for name in {n.name for n in ast.names_in(prog.production)}:
                readers.setdefault(name, []).append(i)
        pending = list(range(len(programs)))
        queued = set(pending)
        while pending:
            i = pending.pop()
            queued.discard(i)
            prog = programs[i]
            if self.nonnegative(prog.production, neg):
                continue
            for t in prog.targets:
                if t.name not in neg:
                    neg.add(t.name)
                    for j in readers.get(t.name, ()):
                        if j not in queued:
                            queued.add(j)
                            pending.append(j)
        self._may_neg = neg
        return neg

    def nonnegative(self, e: ast.Expr, neg: set[str]) -> bool:
        """Whether ``e`` is surely >= 0 when no slot outside ``neg`` is negative."""
        if isinstance(e, ast.Num):
            return e.value >= 0.0
        if isinstance(e, ast.Name):
            sym = self.symbols.get(e.name)
            return sym is not None and sym.kind != PARAM and e.name not in neg
        if isinstance(e, ast.Unary):
            return isinstance(e.operand, ast.Num) and e.operand.value <= 0.0
        if isinstance(e, ast.Binary):
            if e.op in ast.COMPARISONS:
                return True
            left = self.nonnegative(e.left, neg)
            if e.op == "^":
                even = isinstance(e.right, ast.Num) and e.right.value % 2 == 0
                return left or even
            if e.op == "-":
                return left and isinstance(e.right, ast.Num) and e.right.value <= 0.0
            return left and self.nonnegative(e.right, neg)  # + * /
        if isinstance(e, ast.Call):
            if e.func in ("abs", "sqrt", "exp", "cosh", "acos", "acosd", "acot", "acotd"):
                return True
            args = [self.nonnegative(a, neg) for a in e.args]
            if e.func in ("min", "floor", "ceil", "sinh", "tanh", "atan", "asin", "sgn"):
                return bool(args) and all(args)
            if e.func == "max":
                return any(args)
        return False

    def decl_of(self, name: str) -> ast.VarDecl | None:
        return self.decls.get(name)

    # -- derivation modes

    def mode(self, m: ast.Membrane) -> None:
        """E0210/E0212: plain modes for plain membranes, enzymatic modes for the others."""
        if m.mode == ast.AUTO:
            return
        span = m.mode_span if m.mode_span.line > 0 else m.name_span
        enzymatic = self.has_enzymes.get(m.name, False)
        if enzymatic and m.mode in ast.PLAIN_MODES:
            self.err(
                "E0210",
                f"membrane `{m.name}` declares enzymes, so it cannot be `{m.mode}`",
                span,
                "a membrane with enzymes is `all` (the default), `sequential` or `one-parallel`;"
                " `random` and `parallel` are for plain membranes",
            )
        elif not enzymatic and m.mode in ast.ENZYMATIC_MODES:
            like = "`random`" if m.mode == ast.SEQUENTIAL else "`parallel`"
            self.err(
                "E0212",
                f"membrane `{m.name}` declares no enzyme, so it cannot be `{m.mode}`",
                span,
                "a plain membrane is `random` (the default) or `parallel`"
                + ("" if m.mode == ast.ONE_PARALLEL else f"; for it, `{m.mode}` is {like}"),
            )

    # -- driver

    def run(self) -> list[Diagnostic]:
        self.collect()
        for m in ast.membranes(self.system):
            self.mode(m)
            for d in m.decls:
                self.init(d, m.name)
            for prog in m.programs:
                self.program(prog, m)
        if self.system.host is not None:
            self.host(self.system.host)
            self.halting(self.system.host)
        self.warnings()
        return sorted(self.diags, key=sort_key)


def _is_logic(e: ast.Expr) -> bool:
    return (isinstance(e, ast.Binary) and e.op in ast.LOGIC_OPS) or (
        isinstance(e, ast.Unary) and e.op == "not"
    )


def _logic_operands(e: ast.Expr) -> tuple[ast.Expr, ...]:
    if isinstance(e, ast.Unary):
        return (e.operand,)
    assert isinstance(e, ast.Binary)
    return (e.left, e.right)


#: (lowest, lowest excluded, highest, highest excluded): the values a comparison allows
_Interval = tuple[float, bool, float, bool]
_FLIP = {"<": ">", "<=": ">=", ">": "<", ">=": "<=", "==": "==", "!=": "!="}


def _bound(e: ast.Expr) -> tuple[str, _Interval] | None:
    """``name op number`` (either way round) as the interval of the name it allows."""
    if not (isinstance(e, ast.Binary) and e.op in ast.COMPARISONS and e.op != "!="):
        return None
    op, left, right = e.op, e.left, e.right
    if not isinstance(left, ast.Name) or left.indices:
        op, left, right = _FLIP[op], right, left
    if not isinstance(left, ast.Name) or left.indices:
        return None
    c = _const_value(right)
    if c is None:
        return None
    inf = math.inf
    return left.name, {
        "<": (-inf, False, c, True),
        "<=": (-inf, False, c, False),
        ">": (c, True, inf, False),
        ">=": (c, False, inf, False),
        "==": (c, False, c, False),
    }[op]


def _never_holds(e: ast.Expr) -> str | None:
    """Why a condition can never hold, where that can be seen without running it: it
    compares numbers only, or the comparisons of one name with numbers that it needs all
    together leave no value (a nan fails every comparison, so it does not help). None if
    it might hold."""
    if isinstance(e, ast.Binary) and e.op == "or":
        left, right = _never_holds(e.left), _never_holds(e.right)
        return f"{left}; {right}" if left and right else None
    if isinstance(e, ast.Binary) and e.op == "and":
        conjuncts: list[ast.Expr] = []
        stack: list[ast.Expr] = [e]
        while stack:
            x = stack.pop()
            if isinstance(x, ast.Binary) and x.op == "and":
                stack += [x.right, x.left]
            else:
                conjuncts.append(x)
        for c in conjuncts:
            why = _never_holds(c)
            if why:
                return why
        allowed: dict[str, _Interval] = {}
        for c in conjuncts:
            b = _bound(c)
            if b is None:
                continue
            name, (lo, lo_x, hi, hi_x) = b
            if name in allowed:
                lo0, lo0_x, hi0, hi0_x = allowed[name]
                if lo0 > lo or (lo0 == lo and lo0_x):
                    lo, lo_x = lo0, lo0_x
                if hi0 < hi or (hi0 == hi and hi0_x):
                    hi, hi_x = hi0, hi0_x
            allowed[name] = (lo, lo_x, hi, hi_x)
            if lo > hi or (lo == hi and (lo_x or hi_x)):
                return f"no value of `{name}` meets all its comparisons"
        return None
    if not ast.names_in(e) and _const_value(e) == 0.0:
        return "it compares numbers only, and is false"
    return None


#: The deepest expression the later stages accept (the same limit as the parser's).
MAX_EXPR_DEPTH = 150


def _depth(expr: ast.Expr) -> int:
    """Nesting depth of an expression, computed without recursion (it may be huge)."""
    best = 0
    stack: list[tuple[ast.Expr, int]] = [(expr, 1)]
    while stack:
        e, d = stack.pop()
        best = max(best, d)
        if isinstance(e, ast.Unary):
            stack.append((e.operand, d + 1))
        elif isinstance(e, ast.Binary):
            stack.append((e.left, d + 1))
            stack.append((e.right, d + 1))
        elif isinstance(e, ast.Call):
            stack.extend((a, d + 1) for a in e.args)
    return best


def _too_deep(system: ast.System) -> list[Diagnostic]:
    """E0211 for every expression nested beyond MAX_EXPR_DEPTH (front ends other than
    :mod:`penps.frontend.syntax` may build them); the other checks walk expressions recursively."""
    exprs: list[ast.Expr] = []
    for m in ast.membranes(system):
        exprs.extend(d.init for d in m.decls)
        exprs.extend(e for p in m.programs for e in ast.program_exprs(p))
    if system.host is not None and system.host.until is not None:
        exprs.append(system.host.until)
    out = []
    for e in exprs:
        depth = _depth(e)
        if depth > MAX_EXPR_DEPTH:
            out.append(
                error(
                    "E0211",
                    f"this expression is nested {depth} levels deep; the limit is {MAX_EXPR_DEPTH}",
                    e.span,
                    "split it over several programs or intermediate variables",
                )
            )
    return out


def check(system: ast.System) -> list[Diagnostic]:
    """Every error and warning of ``system``, a system without indexed families (their
    expansion: :func:`penps.frontend.front.check` checks any system), sorted by place
    (file, line, column, code)."""
    if has_families(system):
        raise ValueError(
            f"system `{system.name}` has indexed families: check their expansion "
            "(penps.frontend.front.check)"
        )
    deep = _too_deep(system)
    if deep:
        return sorted(deep, key=sort_key)
    return _Checker(system).run()
