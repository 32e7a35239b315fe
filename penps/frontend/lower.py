"""Lowering: a checked AST becomes the execution IR.

The IR numbers every variable and enzyme as a slot of one state vector (declaration order:
pre-order walk of the membrane tree, declarations in source order, or ``system.layout``
when a front end fixes it), resolves every name to a slot or a parameter, and computes
once what every step needs: the distinct slots a production function reads (which are
exactly the slots it consumes), the gate slot, and the repartition weights c_i / sum(c).

Lowering assumes :func:`penps.frontend.check.check` found no errors; if a name still cannot be
resolved it raises :class:`CompileError` rather than a bare ``KeyError``.
"""

from __future__ import annotations

import hashlib

from .. import ast, ir
from ..diagnostics import CompileError, Span, error


def source_hash(source_text: str) -> str:
    """The sha256 of the source text, as recorded in the IR and the generated code header."""
    return hashlib.sha256(source_text.encode("utf-8")).hexdigest()


class _Resolver:
    """Maps names to slots and parameters and turns AST expressions into IR expressions."""

    def __init__(self, slots: dict[str, int], params: dict[str, int], sources: dict[str, str]):
        self.slots = slots
        self.params = params
        self.sources = sources

    def fail(self, message: str, span: Span) -> CompileError:
        return CompileError([error("E0101", message, span)], self.sources)

    def expr(self, e: ast.Expr, allow_slots: bool = True) -> ir.IExpr:
        if isinstance(e, ast.Num):
            return ir.Const(float(e.value))
        if isinstance(e, ast.Name):
            if allow_slots and e.name in self.slots:
                return ir.Ref(self.slots[e.name])
            if e.name in self.params:
                return ir.ParamRef(self.params[e.name])
            what = "name" if allow_slots else "parameter"
            raise self.fail(f"undeclared {what} `{e.name}`", e.span)
        if isinstance(e, ast.Unary):
            if e.op != "-":
                raise self.fail(f"a condition (`{e.op}`) where a number is needed", e.span)
            return ir.Neg(self.expr(e.operand, allow_slots))
        if isinstance(e, ast.Binary):
            if e.op in ast.LOGIC_OPS:
                raise self.fail(f"a condition (`{e.op}`) where a number is needed", e.span)
            return ir.Bin(e.op, self.expr(e.left, allow_slots), self.expr(e.right, allow_slots))
        if isinstance(e, ast.Call):
            return ir.Fn(e.func, tuple(self.expr(a, allow_slots) for a in e.args))
        raise TypeError(f"not an expression: {e!r}")

    def condition(self, e: ast.Expr) -> ir.IExpr:
        """A guard as a number every engine computes like any expression: a comparison is
        1.0 or 0.0, ``not c`` is ``c == 0``, ``a and b`` is ``a * b``, ``a or b`` is
        ``a + b > 0`` (exact on 0.0 and 1.0; every operand is evaluated)."""
        if isinstance(e, ast.Unary) and e.op == "not":
            return ir.Bin("==", self.condition(e.operand), ir.Const(0.0))
        if isinstance(e, ast.Binary) and e.op == "and":
            return ir.Bin("*", self.condition(e.left), self.condition(e.right))
        if isinstance(e, ast.Binary) and e.op == "or":
            total = ir.Bin("+", self.condition(e.left), self.condition(e.right))
            return ir.Bin(">", total, ir.Const(0.0))
        if isinstance(e, ast.Binary) and e.op in ast.COMPARISONS:
            return self.expr(e)
        raise self.fail("a number where a condition is needed", e.span)


def reads_of(expr: ir.IExpr) -> tuple[int, ...]:
    """The distinct slots an IR expression reads, in first-appearance order."""
    seen: dict[int, None] = {}

    def walk(e: ir.IExpr) -> None:
        if isinstance(e, ir.Ref):
            seen.setdefault(e.slot, None)
        elif isinstance(e, ir.Neg):
            walk(e.operand)
        elif isinstance(e, ir.Bin):
            walk(e.left)
            walk(e.right)
        elif isinstance(e, ir.Fn):
            for a in e.args:
                walk(a)

    walk(expr)
    return tuple(seen)


def _mode(m: ast.Membrane) -> str:
    if any(d.kind == ast.ENZYME for d in m.decls):
        if m.mode == ast.SEQUENTIAL:
            return ir.SEQUENTIAL
        if m.mode == ast.ONE_PARALLEL:
            return ir.ONE_PARALLEL
        return ir.ENZYMATIC
    if m.mode == ast.PARALLEL:
        return ir.PARALLEL
    return ir.RANDOM


def _repartition(res: _Resolver, p: ast.Program) -> tuple[tuple[int, float], ...]:
    """(target slot, c_i / sum c) of each target, the sum taken left to right (so that the
    weights are reproducible)."""
    total = 0.0
    for t in p.targets:
        total += float(t.coef)
    repartition: list[tuple[int, float]] = []
    for t in p.targets:
        if t.name not in res.slots:
            raise res.fail(f"undeclared target `{t.name}`", t.name_span or t.span)
        repartition.append((res.slots[t.name], float(t.coef) / total))
    return tuple(repartition)


def lower(system: ast.System, source_text: str, filename: str | None = None) -> ir.IRSystem:
    """Lower a checked AST to the execution IR."""
    file = filename if filename is not None else system.span.file
    sources = {file: source_text}
    mems = ast.membranes(system)

    # Declarations with their membrane index, in pre-order/source order.
    decls: list[tuple[ast.VarDecl, int]] = []
    for mi, m in enumerate(mems):
        for d in m.decls:
            decls.append((d, mi))
    by_name = {d.name: (d, mi) for d, mi in decls}
    if system.layout is not None:
        missing = [n for n in system.layout if n not in by_name]
        if missing or len(set(system.layout)) != len(by_name):
            raise CompileError(
                [error("E0102", "the slot layout does not match the declarations", system.span)],
                sources,
            )
        ordered = [by_name[n] for n in system.layout]
    else:
        ordered = decls

    slots = tuple(
        ir.Slot(index=i, name=d.name, kind=d.kind, membrane=mi, span=d.span)
        for i, (d, mi) in enumerate(ordered)
    )
    params = tuple(
        ir.Parameter(index=i, name=p.name, default=float(p.value), span=p.span)
        for i, p in enumerate(system.params)
    )
    res = _Resolver({s.name: s.index for s in slots}, {p.name: p.index for p in params}, sources)
    # Initial values are expressions over parameters only.
    init = tuple(res.expr(d.init, allow_slots=False) for d, _ in ordered)

    programs: list[ir.IRProgram] = []
    membranes: list[ir.IRMembrane] = []
    inputs = {n.name for n in system.host.inputs} if system.host is not None else set()
    index_of = {id(m): i for i, m in enumerate(mems)}
    parent: dict[int, int | None] = {0: None}
    for mi, m in enumerate(mems):
        for c in m.children:
            parent[index_of[id(c)]] = mi
    for mi, m in enumerate(mems):
        mine: list[int] = []
        for k, p in enumerate(m.programs, start=1):
            production = res.expr(p.production)
            gate: int | None = None
            if p.enzyme is not None:
                if p.enzyme.name not in res.slots:
                    raise res.fail(f"undeclared enzyme `{p.enzyme.name}`", p.enzyme.span)
                gate = res.slots[p.enzyme.name]
            repartition = _repartition(res, p)
            index = len(programs)
            programs.append(
                ir.IRProgram(
                    index=index,
                    membrane=mi,
                    production=production,
                    reads=reads_of(production),
                    enzyme=gate,
                    repartition=repartition,
                    coefficients=tuple(float(t.coef) for t in p.targets),  # fixed point's
                    span=p.span,
                    label=f"{m.name} program {k}",
                    guard=None if p.guard is None else res.condition(p.guard),
                )
            )
            mine.append(index)
        reset: tuple[int, ...] = ()
        if m.zero_reset:
            reset = tuple(s.index for s in slots if s.membrane == mi and s.name not in inputs)
        membranes.append(
            ir.IRMembrane(
                index=mi,
                name=m.name,
                mode=_mode(m),
                parent=parent.get(mi),
                programs=tuple(mine),
                reset=reset,
            )
        )

    host: ir.IRHost | None = None
    if system.host is not None:
        h = system.host

        def slot_list(names: tuple[ast.Name, ...]) -> tuple[int, ...]:
            out = []
            for n in names:
                if n.name not in res.slots:
                    raise res.fail(f"`{n.name}` is not a variable", n.span)
                out.append(res.slots[n.name])
            return tuple(out)

        host = ir.IRHost(
            inputs=slot_list(h.inputs),
            outputs=slot_list(h.outputs),
            restore=slot_list(h.restore),
            max_steps=int(h.steps),
            until=res.expr(h.until) if h.until is not None else None,
            ranges=tuple(
                (s, r.lo, r.hi)
                for r, s in zip(h.ranges, slot_list(tuple(r.name for r in h.ranges)), strict=True)
            ),
        )

    return ir.IRSystem(
        name=system.name,
        file=file,
        source_hash=source_hash(source_text),
        slots=slots,
        params=params,
        init=init,
        membranes=tuple(membranes),
        programs=tuple(programs),
        host=host,
    )


# ---------------------------------------------------------------- a readable dump

_IR_PREC = {"<": 1, "<=": 1, ">": 1, ">=": 1, "==": 1, "!=": 1, "+": 2, "-": 2, "*": 3, "/": 3}


def expr_text(e: ir.IExpr, system: ir.IRSystem, parent: int = 0) -> str:
    """An IR expression as infix text with slot and parameter names (fully faithful)."""
    if isinstance(e, ir.Const):
        return repr(e.value)
    if isinstance(e, ir.Ref):
        return system.slots[e.slot].name
    if isinstance(e, ir.ParamRef):
        return system.params[e.index].name
    if isinstance(e, ir.Neg):
        text = "-" + expr_text(e.operand, system, 4)
        return f"({text})" if parent > 4 else text
    if isinstance(e, ir.Bin):
        if e.op == "^":
            text = f"{expr_text(e.left, system, 6)}^{expr_text(e.right, system, 5)}"
            return f"({text})" if parent > 5 else text
        if e.op not in _IR_PREC:
            raise ValueError(f"unknown operator {e.op!r}")
        p = _IR_PREC[e.op]
        text = f"{expr_text(e.left, system, p)} {e.op} {expr_text(e.right, system, p + 1)}"
        return f"({text})" if p < parent else text
    if isinstance(e, ir.Fn):
        return f"{e.func}({', '.join(expr_text(a, system) for a in e.args)})"
    raise TypeError(f"not an IR expression: {e!r}")


def format_ir(system: ir.IRSystem) -> str:
    """The IR as text (``penps compile --emit ir``): slots, parameters, membranes, programs."""
    out = [f"system {system.name}  # {system.file} sha256={system.source_hash}"]
    out.append(f"slots ({len(system.slots)}):")
    for s, init in zip(system.slots, system.init, strict=True):
        where = system.membranes[s.membrane].name
        out.append(f"  [{s.index}] {s.kind} {s.name} in {where} = {expr_text(init, system)}")
    out.append(f"params ({len(system.params)}):")
    for par in system.params:
        out.append(f"  [{par.index}] {par.name} = {par.default!r}")
    out.append("membranes:")
    for m in system.membranes:
        up = "-" if m.parent is None else system.membranes[m.parent].name
        progs = ", ".join(str(i) for i in m.programs) or "-"
        reset = " zero-reset" if m.reset else ""
        out.append(f"  [{m.index}] {m.name} mode={m.mode}{reset} parent={up} programs={progs}")
    out.append("programs:")
    for p in system.programs:
        gate = "" if p.enzyme is None else f" gate={system.slots[p.enzyme].name}"
        reads = ", ".join(system.slots[r].name for r in p.reads) or "-"
        rep = " + ".join(f"{w!r}|{system.slots[s].name}" for s, w in p.repartition)
        out.append(f"  [{p.index}] {p.label} at {p.span}{gate}")
        out.append(f"      F = {expr_text(p.production, system)}")
        if p.guard is not None:
            out.append(f"      guard = {expr_text(p.guard, system)}")
        out.append(f"      reads/consumes: {reads}")
        out.append(f"      repartition: {rep or '-'}")
    if system.host is not None:
        h = system.host

        def names(slots: tuple[int, ...]) -> str:
            return ", ".join(system.slots[i].name for i in slots) or "-"

        out.append("host:")
        out.append(f"  inputs: {names(h.inputs)}")
        out.append(f"  outputs: {names(h.outputs)}")
        out.append(f"  restore: {names(h.restore)}")
        if h.until is None:
            out.append(f"  run {h.max_steps}")
        else:
            out.append(f"  run until {expr_text(h.until, system)} max {h.max_steps}")
    return "\n".join(out) + "\n"
