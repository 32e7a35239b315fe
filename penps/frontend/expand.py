"""Expansion: indexed families become plain declarations, programs and membranes.

A family ``for i in lo..hi { ... }`` repeats its body once for each whole value of ``i``
from ``lo`` to ``hi`` (none if ``hi < lo``); an indexed name ``x[i+1]`` becomes the name of
one instance, ``x[5]``. Bounds and indices are *compile-time* expressions: numbers, loop
variables and parameters, with ``+ - * / % ^``, ``min max abs floor ceil``, computed
exactly (rationals) and required to be whole. The parameters they read are *fixed* by the
expansion: their values (defaults, or the overrides given to :func:`expand`) are written
into every expression that reads them and they leave the parameter list, so they cannot
change at run time without a new expansion (``penps run --set N=8`` expands again).

The result is an ordinary AST (no family, no index left) that :mod:`penps.frontend.check` and
:mod:`penps.frontend.lower` take as if it had been written out by hand, so every back end runs it
unchanged. Each expanded node keeps the span of the family source it comes from, with the
instance (``for i in 0..N-1 at 5:9, with i = 7``) as the span's ``context``;
:func:`fold_instances` turns that into a note and folds the same error of many instances
into one.

Expansion is bounded: more than :data:`MAX_ITEMS` declarations, programs, membranes,
host names and family instances in all is an error (E0602), found before anything that
large is built, so no model makes the compiler allocate without bound.

Codes: E0601 a bound or index that is not a whole compile-time number; E0602 an expansion
too large; E0603 an index out of range; E0604 an index on a name declared without one
(or the wrong number of them); E0605 a loop variable that hides another name; E0606 ``%``
outside compile-time arithmetic; E0607 a ``run`` line inside a host family (parser).
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, TypeVar

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span, error

__all__ = ["MAX_ITEMS", "Expansion", "expand", "fold_instances", "has_families"]

#: The most declarations, programs, membranes, host names and instances one model may
#: expand to (a 2^16-membrane family with a dozen items per instance fits well).
MAX_ITEMS = 2**21

#: Compile-time values stay below this in magnitude (numerator and denominator).
_MAX_VALUE = 2**62

_FUNCTIONS = ("min", "max", "abs", "floor", "ceil")

#: the name of one instance of an indexed declaration: ``x[3,-1]``
_INSTANCE = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)\[(-?[0-9]+(?:,-?[0-9]+)*)\]")


_T = TypeVar("_T")
_U = TypeVar("_U")


Number = int | Fraction


def _normal(v: Fraction) -> Number:
    """A whole value as an int (the fast common case), else the fraction."""
    return v.numerator if v.denominator == 1 else v


def _bounded(v: Number, span: Span) -> Number:
    if isinstance(v, Fraction):
        v = _normal(v)
    if isinstance(v, int):
        if -_MAX_VALUE < v < _MAX_VALUE:
            return v
    elif abs(v.numerator) < _MAX_VALUE and v.denominator < _MAX_VALUE:
        return v
    raise _Bad("E0601", f"a compile-time value beyond 2^62 ({float(v):.3g})", span)


class _Bad(Exception):
    def __init__(self, code: str, message: str, span: Span, *notes: str):
        super().__init__(message)
        self.diagnostic = error(code, message, span, *notes)


class _TooBig(Exception):
    pass


@dataclass(frozen=True)
class Expansion:
    """The expanded system, the expansion's own diagnostics (errors mean ``system`` is
    not to be checked further), and the parameters it fixed with their values."""

    system: ast.System
    diagnostics: tuple[Diagnostic, ...]
    fixed: dict[str, float]
    expanded: bool  # whether the source had any family, indexed name or instance
    sources: dict[str, str] = dataclasses.field(default_factory=dict)  # of used files


# ---------------------------------------------------------------- walking the source


def _exprs_of(m: ast.Membrane) -> Iterator[ast.Expr]:
    yield from m.indices
    for d in m.decls:
        yield from d.indices
        yield d.init
    for p in m.programs:
        yield from ast.program_exprs(p)
        if p.enzyme is not None:
            yield p.enzyme
        for t in p.targets:
            yield from t.indices
    for c in m.children:
        yield from _exprs_of(c)
    for f in m.families:
        yield f.lo
        yield f.hi
        yield from _exprs_of(f.body)


def _host_names(h: ast.Host) -> Iterator[ast.Name]:
    yield from h.inputs
    yield from h.outputs
    yield from h.restore
    for f in h.families:
        yield from _host_names(f.body)


def _all_exprs(system: ast.System) -> Iterator[ast.Expr]:
    yield from _exprs_of(system.skin)
    if system.host is not None:
        yield from _host_names(system.host)
        if system.host.until is not None:
            yield system.host.until
        for f in _host_families(system.host):
            yield f.lo
            yield f.hi


def _host_families(h: ast.Host) -> Iterator[ast.HostFamily]:
    for f in h.families:
        yield f
        yield from _host_families(f.body)


def _walk(e: ast.Expr) -> Iterator[ast.Expr]:
    stack = [e]
    while stack:
        x = stack.pop()
        yield x
        if isinstance(x, ast.Name):
            stack.extend(x.indices)
        elif isinstance(x, ast.Unary):
            stack.append(x.operand)
        elif isinstance(x, ast.Binary):
            stack.extend((x.left, x.right))
        elif isinstance(x, ast.Call):
            stack.extend(x.args)


def _families(m: ast.Membrane) -> Iterator[ast.Family]:
    for f in m.families:
        yield f
        yield from _families(f.body)
    for c in m.children:
        yield from _families(c)


def has_families(system: ast.System) -> bool:
    """Whether the system has a family, an indexed name or a ``%`` (anything to expand)."""
    for e in _all_exprs(system):
        for x in _walk(e):
            if (isinstance(x, ast.Name) and x.indices) or (
                isinstance(x, ast.Binary) and x.op == "%"
            ):
                return True
    return _has_indexed_decl(system.skin)


def _has_indexed_decl(m: ast.Membrane) -> bool:
    if m.indices or m.families or m.uses or any(d.indices for d in m.decls):
        return True
    if any(t.indices for p in m.programs for t in p.targets):
        return True
    return any(_has_indexed_decl(c) for c in m.children)


def _compile_time_names(system: ast.System) -> set[str]:
    """Names read where a compile-time value is needed: bounds and indices."""
    roots: list[ast.Expr] = []
    for f in _families(system.skin):
        roots += [f.lo, f.hi]
    for u in _uses(system.skin):
        roots += [e for _, e, _ in u.overrides]
    if system.host is not None:
        for hf in _host_families(system.host):
            roots += [hf.lo, hf.hi]
    for e in _all_exprs(system):
        for x in _walk(e):
            if isinstance(x, ast.Name):
                roots.extend(x.indices)
    roots += [ix for m in _membranes_all(system.skin) for ix in _decl_indices(m)]
    out: set[str] = set()
    for r in roots:
        out.update(x.name for x in _walk(r) if isinstance(x, ast.Name))
    return out


def _uses(m: ast.Membrane) -> Iterator[ast.Use]:
    yield from m.uses
    for c in m.children:
        yield from _uses(c)
    for f in m.families:
        yield from _uses(f.body)


def _membranes_all(m: ast.Membrane) -> Iterator[ast.Membrane]:
    yield m
    for c in m.children:
        yield from _membranes_all(c)
    for f in m.families:
        yield from _membranes_all(f.body)


def _decl_indices(m: ast.Membrane) -> Iterator[ast.Expr]:
    yield from m.indices
    for d in m.decls:
        yield from d.indices
    for p in m.programs:
        for t in p.targets:
            yield from t.indices


def _declared_names(system: ast.System) -> set[str]:
    return {d.name for m in _membranes_all(system.skin) for d in m.decls}


# ---------------------------------------------------------------- the expander


@dataclass(frozen=True)
class _Frame:
    var: str
    value: int
    head: str  # `for i in 0..N-1`
    span: Span


class _Expander:
    def __init__(
        self,
        system: ast.System,
        params: dict[str, float],
        limit: int,
        using: tuple[str, ...] = (),
        shared: dict[Any, Any] | None = None,
    ):
        self.system = system
        self.using = using
        # what one expansion and the expansions of the files it uses share: each used file's
        # size and expansion (per overrides), computed once for all its instances
        self.shared: dict[Any, Any] = {} if shared is None else shared
        self.used: list[tuple[ast.Use, str, ast.Host]] = []
        self.sources: dict[str, str] = {}
        self.limit = limit
        self.count = 0
        self.diags: list[Diagnostic] = []
        self.values = {p.name: params.get(p.name, p.value) for p in system.params}
        self.fixed = {n for n in _compile_time_names(system) if n in self.values}
        self.declared_bases = _declared_names(system)
        self.env: dict[str, int] = {}
        self.frames: list[_Frame] = []
        self.context = ""
        # indexed references as written: (instance, base, span) for the range check
        self.refs: list[tuple[str, str, Span]] = []
        self.reported: set[tuple[int, int, str]] = set()
        self._compiled: dict[int, Callable[[], Number]] = {}
        # where the limit was passed, the family's or use's context, and how many items
        # it would have made (0: not known)
        # and the `use` that would have made them ("" for a family)
        self.overflow: tuple[Span, str, int, str] | None = None
        self.held: list[str] = []  # the uses in the family that passed the limit

    # -- bookkeeping

    def tick(self, n: int = 1) -> None:
        self.count += n
        if self.count > self.limit:
            if self.frames:  # where it overflowed (the frames unwind with the exception)
                self.overflow = (self.frames[-1].span, self.context, 0, "")
            raise _TooBig

    def at(self, span: Span) -> Span:
        if not self.frames or span.line <= 0:
            return span
        return Span(span.file, span.line, span.col, span.end_line, span.end_col, self.context)

    def report(self, bad: _Bad) -> None:
        d = bad.diagnostic
        if self.frames:
            d = dataclasses.replace(d, span=self.at(d.span))
        key = (d.span.line, d.span.col, d.code)
        if key not in self.reported:  # one per place: the first instance that fails
            self.reported.add(key)
            self.diags.append(d)

    # -- compile-time values

    def value(self, e: ast.Expr, what: str) -> int:
        v = self.exact(e, what)
        if not isinstance(v, int):
            raise _Bad("E0601", f"{what} is {v}, not a whole number", e.span, *self.where())
        return v

    def where(self) -> list[str]:
        return [f"in {self.context}"] if self.frames else []

    def exact(self, e: ast.Expr, what: str) -> Number:
        """The exact value of a compile-time expression (an int when whole).

        Each expression of the source is translated once into a closure over the loop
        variables (the same names are in scope wherever it is evaluated), then called
        for every instance.
        """
        fn = self._compiled.get(id(e))
        if fn is None:
            fn = self._compile(e, what)
            self._compiled[id(e)] = fn
        return fn()

    def _compile(self, e: ast.Expr, what: str) -> Callable[[], Number]:
        env = self.env
        if isinstance(e, ast.Num):
            if not math.isfinite(e.value):
                raise _Bad("E0601", f"{what} is not finite", e.span)
            c = _bounded(Fraction(e.value), e.span)
            return lambda: c
        if isinstance(e, ast.Name):
            name = e.name
            if e.indices:
                raise _Bad(
                    "E0601",
                    f"{what} reads `{name}[...]`, an indexed name",
                    e.span,
                    "bounds and indices are computed at compile time from numbers, loop "
                    "variables and parameters",
                )
            if name in env:
                return lambda: env[name]
            if name in self.values:
                v = self.values[name]
                if not math.isfinite(v):
                    raise _Bad("E0601", f"parameter `{name}` is {v!r}", e.span)
                c = _bounded(Fraction(v), e.span)
                return lambda: c
            loops = ", ".join(f"`{f.var}`" for f in self.frames) or "none here"
            raise _Bad(
                "E0601",
                f"{what} reads `{name}`, which is not a loop variable or a parameter",
                e.span,
                "bounds and indices are computed at compile time from numbers, loop "
                f"variables (in scope: {loops}) and parameters",
            )
        if isinstance(e, ast.Unary):
            if e.op != "-":
                raise _Bad(
                    "E0601", f"{what} uses `{e.op}`, which is not compile-time arithmetic", e.span
                )
            inner = self._compile(e.operand, what)
            return lambda: _bounded(-inner(), e.span)
        if isinstance(e, ast.Binary):
            return self._binary(e, what)
        if isinstance(e, ast.Call):
            return self._call(e, what)
        raise _Bad("E0601", f"{what} is not a compile-time expression", e.span)

    def _binary(self, e: ast.Binary, what: str) -> Callable[[], Number]:
        left = self._compile(e.left, what)
        right = self._compile(e.right, what)
        op, span = e.op, e.span
        if op == "+":
            return lambda: _bounded(left() + right(), span)
        if op == "-":
            return lambda: _bounded(left() - right(), span)
        if op == "*":
            return lambda: _bounded(left() * right(), span)
        if op in ("/", "%"):

            def divide() -> Number:
                a, b = left(), right()
                if b == 0:
                    raise _Bad("E0601", f"{what} divides by zero (`{op}` by 0)", span)
                if op == "%":
                    return _bounded(a % b, span)
                return _bounded(Fraction(a) / Fraction(b), span)

            return divide
        if op == "^":

            def power() -> Number:
                a, b = left(), right()
                if not isinstance(b, int) or abs(b) > 64:
                    raise _Bad(
                        "E0601",
                        f"{what} raises to the power {b}: use a whole power up to 64",
                        span,
                    )
                if a == 0 and b < 0:
                    raise _Bad("E0601", f"{what} divides by zero (0 ^ {b})", span)
                return _bounded(_normal(Fraction(a) ** b), span)

            return power
        raise _Bad("E0601", f"{what} uses `{op}`, which is not compile-time arithmetic", span)

    def _call(self, e: ast.Call, what: str) -> Callable[[], Number]:
        if e.func not in _FUNCTIONS or not e.args:
            allowed = ", ".join(_FUNCTIONS)
            raise _Bad(
                "E0601", f"{what} calls `{e.func}`; compile-time arithmetic has {allowed}", e.span
            )
        args = [self._compile(a, what) for a in e.args]
        if e.func in ("min", "max"):
            pick = min if e.func == "min" else max
            return lambda: pick(a() for a in args)
        if len(args) != 1:
            raise _Bad("E0601", f"`{e.func}` takes 1 argument, not {len(args)}", e.span)
        arg = args[0]
        if e.func == "abs":

            def magnitude() -> Number:
                v = arg()
                return -v if v < 0 else v

            return magnitude
        rnd = math.floor if e.func == "floor" else math.ceil
        return lambda: int(rnd(arg()))

    def instance(self, name: str, indices: tuple[ast.Expr, ...], what: str) -> str:
        if not indices:
            return name
        vals = [self.value(ix, f"the index of `{name}`") for ix in indices]
        return f"{name}[{','.join(str(v) for v in vals)}]"

    # -- expressions

    def expr(self, e: ast.Expr) -> ast.Expr:
        span = self.at(e.span)
        if isinstance(e, ast.Num):
            return ast.Num(span, e.value) if span is not e.span else e
        if isinstance(e, ast.Name):
            if e.indices:
                inst = self.instance(e.name, e.indices, "name")
                self.refs.append((inst, e.name, span))
                return ast.Name(span, inst)
            if e.name in self.env:
                return ast.Num(span, float(self.env[e.name]))
            if e.name in self.fixed:
                return ast.Num(span, float(self.values[e.name]))
            return ast.Name(span, e.name) if span is not e.span else e
        if isinstance(e, ast.Unary):
            return ast.Unary(span, e.op, self.expr(e.operand))
        if isinstance(e, ast.Binary):
            if e.op == "%":
                try:
                    return ast.Num(span, float(self.exact(e, "`%`")))
                except _Bad as bad:
                    raise _Bad(
                        "E0606",
                        "`%` works only on compile-time values (numbers, loop variables, "
                        "parameters)",
                        e.span,
                        bad.diagnostic.message,
                    ) from None
            return ast.Binary(span, e.op, self.expr(e.left), self.expr(e.right))
        if isinstance(e, ast.Call):
            return ast.Call(
                span, e.func, tuple(self.expr(a) for a in e.args), func_span=self.at(e.func_span)
            )
        raise TypeError(f"not an expression: {e!r}")

    # -- structure

    def membrane(self, m: ast.Membrane) -> ast.Membrane | None:
        self.tick()
        try:
            name = self.instance(m.name, m.indices, "membrane")
        except _Bad as bad:
            self.report(bad)
            return None
        decls: list[ast.VarDecl] = []
        programs: list[ast.Program] = []
        children: list[ast.Membrane] = []
        self.body(m, decls, programs, children)
        return ast.Membrane(
            name=name,
            span=self.at(m.span),
            name_span=self.at(m.name_span),
            mode=m.mode,
            mode_span=self.at(m.mode_span),
            decls=tuple(decls),
            programs=tuple(programs),
            children=tuple(children),
            zero_reset=m.zero_reset,
        )

    def body(
        self,
        m: ast.Membrane,
        decls: list[ast.VarDecl],
        programs: list[ast.Program],
        children: list[ast.Membrane],
    ) -> None:
        done = (0, 0, 0)
        inserts: list[ast.Family | ast.Use] = [*m.families, *m.uses]
        inserts.sort(key=lambda x: (x.span.line, x.span.col))
        for f in (*inserts, None):
            upto = f.at if f is not None else (len(m.decls), len(m.programs), len(m.children))
            for d in m.decls[done[0] : upto[0]]:
                self.item(self.decl, d, decls)
            for p in m.programs[done[1] : upto[1]]:
                self.item(self.program, p, programs)
            for c in m.children[done[2] : upto[2]]:
                child = self.membrane(c)
                if child is not None:
                    children.append(child)
            done = upto
            if isinstance(f, ast.Use):
                child = self.use(f)
                if child is not None:
                    children.append(child)
            elif f is not None:
                for _ in self.instances(f.var, f.var_span, f.lo, f.hi, f.span, f.body):
                    self.body(f.body, decls, programs, children)

    def use(self, u: ast.Use) -> ast.Membrane | None:
        """An instance of another system (:mod:`penps.frontend.compose`)."""
        from .compose import instantiate

        self.tick()
        try:
            name = self.instance(u.name, u.indices, "instance")
            values = {k: float(self.exact(e, f"the value of `{k}`")) for k, e, _ in u.overrides}
        except _Bad as bad:
            self.report(bad)
            return None
        estimate = self.use_size(u) - 1  # counted before it is expanded, as a family is
        if self.count + estimate > self.limit:
            self.overflow = (self.at(u.span), self.context, self.count + estimate, u.path)
            raise _TooBig
        left = self.limit - self.count
        inst = instantiate(u, name, values, self.using, self.at, expand, left, self.shared)
        self.sources.update(inst.sources)
        for d in inst.diagnostics:
            key = (d.span.line, d.span.col, d.code)
            if d.span.file != u.span.file or key not in self.reported:
                self.reported.add(key)
                self.diags.append(d)
        if inst.membrane is None:
            return None
        self.tick(_size(inst.membrane))
        if inst.host is not None:
            self.used.append((u, name, inst.host))
        return inst.membrane

    def item(self, build: Callable[[_T], _U], node: _T, out: list[_U]) -> None:
        self.tick()
        try:
            out.append(build(node))
        except _Bad as bad:
            self.report(bad)

    def decl(self, d: ast.VarDecl) -> ast.VarDecl:
        name = self.instance(d.name, d.indices, "declaration")
        return ast.VarDecl(name, d.kind, self.expr(d.init), self.at(d.span))

    def program(self, p: ast.Program) -> ast.Program:
        targets = tuple(
            ast.Target(
                coef=t.coef,
                name=self.target(t),
                span=self.at(t.span),
                name_span=self.at(t.name_span),
                coef_span=self.at(t.coef_span),
            )
            for t in p.targets
        )
        enzyme: ast.Name | None = None
        if p.enzyme is not None:
            gate = self.expr(p.enzyme)
            assert isinstance(gate, ast.Name)
            enzyme = gate
        guard = self.expr(p.guard) if p.guard is not None else None
        return ast.Program(
            self.expr(p.production), targets, self.at(p.span), enzyme, p.nonlocal_, guard
        )

    def target(self, t: ast.Target) -> str:
        name = self.instance(t.name, t.indices, "target")
        if t.indices:
            self.refs.append((name, t.name, self.at(t.name_span)))
        return name

    def instances(
        self,
        var: str,
        var_span: Span,
        lo_e: ast.Expr,
        hi_e: ast.Expr,
        span: Span,
        body: ast.Membrane | ast.Host,
    ) -> Iterator[int]:
        """Bind ``var`` to each value lo..hi in turn (the caller expands the body).

        Before the first instance, the whole family's size is estimated (its first
        instance's size times the count) so that a family far beyond the limit is refused
        at once; the running count in :meth:`tick` is what guarantees the limit."""
        try:
            lo = self.value(lo_e, "the lower bound")
            hi = self.value(hi_e, "the upper bound")
            clash = self.hides(var)
            if clash:
                raise _Bad("E0605", f"the loop variable `{var}` hides {clash}", var_span)
        except _Bad as bad:
            self.report(bad)
            return
        n = max(0, hi - lo + 1)
        if n:
            estimate = n * (1 + max(self.size_at(body, var, lo), self.size_at(body, var, hi)))
            if self.count + estimate > self.limit:
                self.overflow = (span, self.context, self.count + estimate, "")
                uses = _uses(body) if isinstance(body, ast.Membrane) else iter(())
                self.held = sorted({f'`use "{u.path}"`' for u in uses})
                raise _TooBig
        from .printer import penps_expr

        head = f"`for {var} in {penps_expr(lo_e)}..{penps_expr(hi_e)}` at {span.line}:{span.col}"
        outer = self.context
        for v in range(lo, hi + 1):
            self.tick()
            self.env[var] = v
            self.frames.append(_Frame(var, v, head, span))
            self.context = self.describe()
            try:
                yield v
            finally:
                self.frames.pop()
                del self.env[var]
                self.context = outer

    def size_at(self, body: ast.Membrane | ast.Host, var: str, value: int) -> int:
        self.env[var] = value
        try:
            return self.size(body)
        finally:
            del self.env[var]

    def size(self, body: ast.Membrane | ast.Host) -> int:
        """Items one instance of ``body`` expands to, nested families counted by their
        first or last instance, the larger (bounds that do not evaluate count as empty:
        they are reported when expanded)."""
        if isinstance(body, ast.Host):
            total = len(body.inputs) + len(body.outputs) + len(body.restore)
            fams: tuple[ast.Family | ast.HostFamily, ...] = body.families
        else:
            total = len(body.decls) + len(body.programs)
            total += sum(1 + self.size(c) for c in body.children)
            total += sum(self.use_size(u) for u in body.uses)
            fams = body.families
        for f in fams:
            if total > self.limit:
                break
            try:
                lo = self.value(f.lo, "the lower bound")
                hi = self.value(f.hi, "the upper bound")
            except _Bad:
                continue
            if hi < lo or f.var in self.env:
                continue
            one = max(self.size_at(f.body, f.var, lo), self.size_at(f.body, f.var, hi))
            total += (hi - lo + 1) * (1 + one)
        return total

    def use_size(self, u: ast.Use) -> int:
        """The items ``u`` adds (its instance, and what its file expands to), counted
        before anything is read twice or expanded (:func:`used_size`); overrides that do
        not evaluate count as none (they are reported when expanded)."""
        try:
            values = {k: float(self.exact(e, f"the value of `{k}`")) for k, e, _ in u.overrides}
        except _Bad:
            return 1
        return 1 + used_size(u, values, self.using, self.shared)

    def hides(self, var: str) -> str:
        if var in self.env:
            return "the loop variable of an enclosing family"
        if var in self.values:
            return "a parameter"
        if var in self.declared_bases:
            return "a declared variable or enzyme"
        return ""

    def describe(self) -> str:
        inner = self.frames[-1]
        text = inner.head
        for f in reversed(self.frames[:-1]):
            text += f" inside {f.head}"
        binds = ", ".join(f"{f.var} = {f.value}" for f in self.frames)
        return f"{text}, with {binds}"

    # -- host

    def host(self, h: ast.Host) -> ast.Host:
        lists: tuple[list[ast.Name], list[ast.Name], list[ast.Name]] = ([], [], [])
        ranges: list[ast.InputRange] = []
        self.host_body(h, lists, ranges)
        until = self.expr(h.until) if h.until is not None else None
        return ast.Host(
            span=h.span,
            inputs=tuple(lists[0]),
            outputs=tuple(lists[1]),
            restore=tuple(lists[2]),
            steps=h.steps,
            until=until,
            steps_span=h.steps_span,
            ranges=tuple(ranges),
        )

    def host_body(
        self,
        h: ast.Host,
        lists: tuple[list[ast.Name], list[ast.Name], list[ast.Name]],
        ranges: list[ast.InputRange],
    ) -> None:
        for r in h.ranges:  # each instance's own names
            try:
                e = self.expr(r.name)
            except _Bad:
                continue  # reported with the input itself
            assert isinstance(e, ast.Name)
            ranges.append(dataclasses.replace(r, name=e))
        done = (0, 0, 0)
        own = (h.inputs, h.outputs, h.restore)
        for f in (*h.families, None):
            upto = f.at if f is not None else tuple(len(x) for x in own)
            for k in range(3):
                for n in own[k][done[k] : upto[k]]:
                    self.tick()
                    try:
                        e = self.expr(n)
                    except _Bad as bad:
                        self.report(bad)
                        continue
                    assert isinstance(e, ast.Name)
                    lists[k].append(e)
            done = (upto[0], upto[1], upto[2])
            if f is not None:
                for _ in self.instances(f.var, f.var_span, f.lo, f.hi, f.span, f.body):
                    self.host_body(f.body, lists, ranges)

    # -- after expansion

    def check_refs(self, system: ast.System) -> None:
        """E0603/E0604: an indexed name that names no instance of a declared family."""
        declared: dict[str, list[tuple[int, ...]]] = {}
        plain: set[str] = set()
        for m in ast.membranes(system):
            for d in m.decls:
                match = _INSTANCE.fullmatch(d.name)
                if match:
                    declared.setdefault(match.group(1), []).append(
                        tuple(int(v) for v in match.group(2).split(","))
                    )
                elif "[" not in d.name:
                    plain.add(d.name)
        names = {d.name for m in ast.membranes(system) for d in m.decls}
        for inst, base, span in self.refs:
            if inst in names:
                continue
            key = (span.line, span.col, "E0603")
            if key in self.reported:
                continue
            where = [f"in {span.context}"] if span.context else []
            got = tuple(int(v) for v in inst[len(base) + 1 : -1].split(","))
            if base in declared:
                have = declared[base]
                dims = {len(x) for x in have}
                if len(got) not in dims:
                    want = " or ".join(str(d) for d in sorted(dims))
                    code, msg = "E0604", f"`{inst}` has {len(got)} index(es); `{base}` has {want}"
                else:
                    same = [x for x in have if len(x) == len(got)]
                    ranges = ", ".join(
                        f"{min(x[k] for x in same)}..{max(x[k] for x in same)}"
                        for k in range(len(got))
                    )
                    code = "E0603"
                    msg = f"`{inst}` is out of range: `{base}` is declared for [{ranges}]"
                    if len(same) < math.prod(
                        max(x[k] for x in same) - min(x[k] for x in same) + 1
                        for k in range(len(got))
                    ):
                        msg += " (not every index in between)"
            elif base in plain:
                code, msg = (
                    "E0604",
                    f"`{base}` is declared without an index, so `{inst}` names nothing",
                )
            else:
                continue  # undeclared altogether: the checker's E0101
            self.reported.add(key)
            self.diags.append(error(code, msg, span, *where))


def _size(m: ast.Membrane) -> int:
    return 1 + len(m.decls) + len(m.programs) + sum(_size(c) for c in m.children)


def expand(
    system: ast.System,
    params: dict[str, float] | None = None,
    limit: int = MAX_ITEMS,
    using: tuple[str, ...] = (),
    shared: dict[Any, Any] | None = None,
) -> Expansion:
    """Expand every family and instance of ``system`` (parameter values: defaults, then
    ``params``); ``using`` lists the files whose expansion led here (cycles), ``shared``
    what the expansion that uses this one has computed of used files."""
    if not has_families(system):
        return Expansion(system, (), {}, False)
    if system.span.file not in ("", "<string>"):
        using = (*using, os.path.abspath(system.span.file)) if not using else using
    ex = _Expander(system, dict(params or {}), limit, using, shared)
    try:
        skin = ex.membrane(system.skin)
        host = ex.host(system.host) if system.host is not None else None
    except _TooBig:
        span, context, total, used = ex.overflow or (system.span, "", 0, "")
        items = "declarations, programs, membranes and instances"
        if used:
            what = (
                f'`use "{used}"` would make `{system.name}` expand to about {total} {items}, '
                f"more than {limit}"
            )
        else:
            count = f" (about {total})" if total else ""
            what = f"the families of `{system.name}` expand to more than {limit} {items}{count}"
        too_big = error(
            "E0602",
            what,
            span,
            *([f"in {context}"] if context else []),
            *([f"each of its instances holds {', '.join(ex.held)}"] if ex.held else []),
            "that is the limit; check the bounds (and the parameters they read, and the "
            "files `use` names)",
        )
        return Expansion(system, (too_big,), {}, True)
    if skin is None:
        skin = ast.Membrane("", system.skin.span, system.skin.name_span)
    fixed = {n: ex.values[n] for n in sorted(ex.fixed)}
    if ex.used:
        from .compose import merge_hosts

        host, merged = merge_hosts(host, ex.used, system.span)
        ex.diags.extend(merged)
    out = ast.System(
        name=system.name,
        span=system.span,
        skin=skin,
        params=tuple(p for p in system.params if p.name not in ex.fixed),
        host=host,
        layout=system.layout,
        source_format=system.source_format,
        comments=system.comments,
    )
    ex.check_refs(out)
    return Expansion(out, tuple(ex.diags), fixed, True, ex.sources)


def fold_instances(diagnostics: Iterable[Diagnostic]) -> list[Diagnostic]:
    """Diagnostics of a model with families: of those with the same code at the same
    place (the same source, so the instances of one family), the first instance's, with
    a note naming it (``in `for i in 0..N-1` at 5:9, with i = 7``); the others are
    counted, not repeated."""
    out: list[Diagnostic] = []
    first: dict[tuple[str, str, int, int], int] = {}
    more: dict[int, int] = {}
    for d in diagnostics:
        key = (d.code, d.span.file, d.span.line, d.span.col)
        if key in first:
            more[first[key]] = more.get(first[key], 0) + 1
            continue
        first[key] = len(out)
        note = f"in {d.span.context}"
        if not d.span.context or note in d.notes:
            out.append(d)
        else:
            out.append(dataclasses.replace(d, notes=(*d.notes, note)))
    for i, k in more.items():
        d = out[i]
        out[i] = dataclasses.replace(
            d, notes=(*d.notes, f"the same in {k} more instance{'s' if k > 1 else ''}")
        )
    return out


# ---------------------------------------------------------------- plain names


def plain_name(name: str) -> str:
    """An instance name with its brackets spelled out: ``x[3,4]`` -> ``x_3_4`` (``-`` as
    ``m``), for formats whose names are identifiers."""
    base, sep, rest = name.partition("[")
    if not sep:
        return name
    parts = [v.replace("-", "m") for v in rest[:-1].split(",")]
    return "_".join([base, *parts])


def with_plain_names(system: ast.System) -> tuple[ast.System, list[Diagnostic]]:
    """The expanded system with every instance name made plain (:func:`plain_name`), and
    an error for each plain name that another name already has."""
    owner: dict[str, str] = {}
    diags: list[Diagnostic] = []
    names = [(d.name, d.span) for m in ast.membranes(system) for d in m.decls]
    names += [(m.name, m.name_span) for m in ast.membranes(system)]
    plain = {n for n, _ in names if "[" not in n}
    for n, span in names:
        p = plain_name(n)
        if p != n and (p in plain or owner.get(p, n) != n):
            other = owner.get(p, p)
            diags.append(
                error("E0420", f"`{n}` would be written `{p}`, which is `{other}`'s name", span)
            )
        owner.setdefault(p, n)

    def name(e: ast.Name) -> ast.Name:
        return dataclasses.replace(e, name=plain_name(e.name))

    def expr(e: ast.Expr) -> ast.Expr:
        if isinstance(e, ast.Name):
            return name(e)
        if isinstance(e, ast.Unary):
            return dataclasses.replace(e, operand=expr(e.operand))
        if isinstance(e, ast.Binary):
            return dataclasses.replace(e, left=expr(e.left), right=expr(e.right))
        if isinstance(e, ast.Call):
            return dataclasses.replace(e, args=tuple(expr(a) for a in e.args))
        return e

    def membrane(m: ast.Membrane) -> ast.Membrane:
        return dataclasses.replace(
            m,
            name=plain_name(m.name),
            decls=tuple(
                dataclasses.replace(d, name=plain_name(d.name), init=expr(d.init)) for d in m.decls
            ),
            programs=tuple(
                dataclasses.replace(
                    p,
                    production=expr(p.production),
                    guard=expr(p.guard) if p.guard is not None else None,
                    enzyme=name(p.enzyme) if p.enzyme is not None else None,
                    targets=tuple(
                        dataclasses.replace(t, name=plain_name(t.name)) for t in p.targets
                    ),
                )
                for p in m.programs
            ),
            children=tuple(membrane(c) for c in m.children),
        )

    host = system.host
    if host is not None:
        host = dataclasses.replace(
            host,
            inputs=tuple(name(n) for n in host.inputs),
            outputs=tuple(name(n) for n in host.outputs),
            restore=tuple(name(n) for n in host.restore),
            until=expr(host.until) if host.until is not None else None,
            ranges=tuple(dataclasses.replace(r, name=name(r.name)) for r in host.ranges),
        )
    return dataclasses.replace(system, skin=membrane(system.skin), host=host), diags


def family_counts(system: ast.System, params: dict[str, float] | None = None) -> dict[int, int]:
    """The instance count of each family (by ``id``) whose bounds do not depend on an
    enclosing loop variable (for drawings of the folded model)."""
    ex = _Expander(system, dict(params or {}), MAX_ITEMS)
    out: dict[int, int] = {}
    for f in _families(system.skin):
        try:
            out[id(f)] = max(0, ex.value(f.hi, "") - ex.value(f.lo, "") + 1)
        except _Bad:
            continue
    return out


def used_size(
    use: ast.Use,
    overrides: dict[str, float],
    using: tuple[str, ...],
    shared: dict[Any, Any],
) -> int:
    """How many items (declarations, programs, membranes, instances) ``use`` adds, counted
    from its file's syntax tree without expanding it (its own families and uses estimated
    as :meth:`penps.frontend.expand._Expander.size` does); 0 for a file that cannot be
    read or has errors (reported when it is expanded). Memoised in ``shared``."""
    from .compose import _resolve, parsed

    path = _resolve(use)
    real = os.path.abspath(path)
    if real in using:
        return 0
    key = ("size", real, tuple(sorted(overrides.items())))
    if key not in shared:
        try:
            _, system = parsed(path)
        except (OSError, UnicodeDecodeError, ValueError, CompileError):
            shared[key] = 0
        else:
            ex = _Expander(system, overrides, MAX_ITEMS, (*using, real), shared)
            host = system.host
            shared[key] = 1 + ex.size(system.skin) + (ex.size(host) if host is not None else 0)
    return int(shared[key])
