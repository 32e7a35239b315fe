"""Specialising a host sample: which programs can apply at each step of a sample.

A controller's ``restore`` puts its phase enzymes back to fixed values at the start of every
sample, so at step k of a sample most gates are decided before the sample runs: ``E_r`` holds
``big`` and opens its programs whatever the data, ``E_11`` holds ``-big`` and closes its. This
stage finds those decisions by interval analysis of the sample's first steps, under
assumptions that the compiled sample checks (guards) at its start:

- each parameter a decision depends on has the value it had when the code was generated;
- each restored slot a decision depends on has that initial value (``x0``);
- each other slot and each input a decision depends on lies within [-BOUND, BOUND].

Starting from those intervals, each step is evaluated on intervals (outward rounded, so the
real values always lie inside), with the semantics of :mod:`penps.engines.interp`: a gate
``E > min(reads)`` is *active* when it holds for every value in the intervals, *idle* when it
fails for every value, else *gated* (decided at run time, as the general step does). In
checked arithmetic a production value is finite (else the step fails), which keeps intervals
finite. The result, a :class:`Schedule`, is what the back ends generate a specialised sample
from: per step only the programs that can apply, no gate for a decided one. When a guard
fails, or a check fails inside the specialised steps, the compiled sample falls back to the
general step from the start of that step, which then runs (and fails) exactly as always.

Only systems without random membranes are specialised (a draw is not an interval question),
and only their first ``steps`` steps (the steps a sample takes from the initial state with
zero inputs, at most :data:`MAX_STEPS`); later steps run the general step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import ir
from ..engines.interp import Interpreter, _Fault, evaluate
from ..kernel import Layout, new_ibuf

#: The bound assumed (and checked) for the data a decision depends on.
BOUND = 1e30
#: At most this many steps of a sample are specialised.
MAX_STEPS = 8
#: At most this many specialised continuations (a fork doubles the code after it).
LEAVES = 8

ACTIVE = "active"
IDLE = "idle"
GATED = "gated"

_MAX = 1.7976931348623157e308


@dataclass(frozen=True)
class Iv:
    """An interval of doubles [lo, hi] and the assumptions it rests on. Infinite bounds mean
    the value may be anything, inf and nan included."""

    lo: float
    hi: float
    deps: frozenset[tuple[str, int]] = frozenset()

    @property
    def finite(self) -> bool:
        return math.isfinite(self.lo) and math.isfinite(self.hi)


TOP = Iv(-math.inf, math.inf)


def _exact(v: float, deps: frozenset[tuple[str, int]] = frozenset()) -> Iv:
    return Iv(v, v, deps) if math.isfinite(v) else TOP


def _out(lo: float, hi: float, deps: frozenset[tuple[str, int]]) -> Iv:
    """[lo, hi] widened by one ulp each way (the real result of a rounded operation)."""
    if math.isnan(lo) or math.isnan(hi):
        return TOP
    lo, hi = math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return Iv(-math.inf, math.inf, deps)
    return Iv(lo, hi, deps)


def _join(a: Iv, b: Iv) -> Iv:
    return Iv(min(a.lo, b.lo), max(a.hi, b.hi), a.deps | b.deps)


def _point(a: Iv, b: Iv) -> bool:
    # two known values: the operation is computed exactly as the compiled code computes it
    return a.finite and b.finite and a.lo == a.hi and b.lo == b.hi


def _add(a: Iv, b: Iv) -> Iv:
    if not (a.finite and b.finite):
        return TOP
    if _point(a, b):
        return _exact(a.lo + b.lo, a.deps | b.deps)
    return _out(a.lo + b.lo, a.hi + b.hi, a.deps | b.deps)


def _neg(a: Iv) -> Iv:
    return Iv(-a.hi, -a.lo, a.deps)


def _mul(a: Iv, b: Iv) -> Iv:
    if not (a.finite and b.finite):
        return TOP
    if _point(a, b):
        return _exact(a.lo * b.lo, a.deps | b.deps)
    ps = [a.lo * b.lo, a.lo * b.hi, a.hi * b.lo, a.hi * b.hi]
    return _out(min(ps), max(ps), a.deps | b.deps)


def _div(a: Iv, b: Iv) -> Iv:
    if not (a.finite and b.finite) or b.lo <= 0.0 <= b.hi:
        return TOP
    if _point(a, b):
        return _exact(a.lo / b.lo, a.deps | b.deps)
    qs = [a.lo / b.lo, a.lo / b.hi, a.hi / b.lo, a.hi / b.hi]
    return _out(min(qs), max(qs), a.deps | b.deps)


def _compare(op: str, a: Iv, b: Iv) -> Iv:
    deps = a.deps | b.deps
    if a.finite and b.finite:
        true = {
            "<": a.hi < b.lo,
            "<=": a.hi <= b.lo,
            ">": a.lo > b.hi,
            ">=": a.lo >= b.hi,
            "==": a.lo == a.hi == b.lo == b.hi,
            "!=": a.hi < b.lo or a.lo > b.hi,
        }[op]
        false = {
            "<": a.lo >= b.hi,
            "<=": a.lo > b.hi,
            ">": a.hi <= b.lo,
            ">=": a.hi < b.lo,
            "==": a.hi < b.lo or a.lo > b.hi,
            "!=": a.lo == a.hi == b.lo == b.hi,
        }[op]
        if true:
            return Iv(1.0, 1.0, deps)
        if false:
            return Iv(0.0, 0.0, deps)
    return Iv(0.0, 1.0, deps)


def _fold(name: str, xs: list[Iv]) -> Iv:
    if not all(x.finite for x in xs):
        return TOP
    deps = frozenset().union(*(x.deps for x in xs))
    if name == "min":
        return Iv(min(x.lo for x in xs), min(x.hi for x in xs), deps)
    return Iv(max(x.lo for x in xs), max(x.hi for x in xs), deps)


def _function(name: str, xs: list[Iv]) -> Iv:
    if name in ("min", "max"):
        return _fold(name, xs)
    x = xs[0]
    unit = Iv(-1.0, 1.0, x.deps)
    if name == "sgn":
        if not x.finite:
            return unit
        sg = [1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0) for v in (x.lo, x.hi)]
        return Iv(sg[0], sg[1], x.deps)
    if name == "abs" and x.finite:
        if x.lo >= 0.0:
            return x
        if x.hi <= 0.0:
            return _neg(x)
        return Iv(0.0, max(-x.lo, x.hi), x.deps)
    if name in ("sin", "cos", "tanh") and x.finite:
        return unit
    return TOP


def interval(e: ir.IExpr, x: list[Iv], p: list[Iv]) -> Iv:
    """The interval of an expression's value (inf/nan possible unless the bounds are finite)."""
    if isinstance(e, ir.Const):
        return _exact(e.value)
    if isinstance(e, ir.Ref):
        return x[e.slot]
    if isinstance(e, ir.ParamRef):
        return p[e.index]
    if isinstance(e, ir.Neg):
        return _neg(interval(e.operand, x, p))
    if isinstance(e, ir.Bin):
        a = interval(e.left, x, p)
        b = interval(e.right, x, p)
        if e.op == "+":
            return _add(a, b)
        if e.op == "-":
            return _add(a, _neg(b))
        if e.op == "*":
            return _mul(a, b)
        if e.op == "/":
            return _div(a, b)
        if e.op == "^":
            return TOP
        return _compare(e.op, a, b)
    if isinstance(e, ir.Fn):
        return _function(e.func, [interval(a, x, p) for a in e.args])
    raise TypeError(f"not an IR expression: {e!r}")


@dataclass(frozen=True)
class Step:
    """One specialised step: each program's status (ACTIVE, IDLE or GATED); the programs
    (all GATED here) whose run-time gates choose the child; the children, indexed by those
    gates' outcomes (bit j: ``forks[j]`` applied), None where the specialisation ends."""

    status: tuple[str, ...]
    forks: tuple[int, ...]
    children: tuple[Step | None, ...]
    start: tuple[Iv, ...] = ()  # the intervals of the slots at the start of the step

    def consumers(self, system: ir.IRSystem) -> dict[int, list[int]]:
        """Slot -> the programs that can apply at this step and read (so consume) it."""
        out: dict[int, list[int]] = {}
        for p in system.programs:
            if self.status[p.index] != IDLE:
                for r in p.reads:
                    out.setdefault(r, []).append(p.index)
        return out

    def consumed_if(self, readers: dict[int, list[int]], slot: int) -> list[int] | None:
        """How ``slot`` starts its new value (``readers``: :meth:`consumers`): None if a
        program that surely applies consumes it (from 0.0); else the gated programs that
        consume it where one applies (from 0.0 then, from its value otherwise; no program:
        from its value)."""
        who = readers.get(slot, [])
        return None if any(self.status[pi] == ACTIVE for pi in who) else who

    def changed(self, system: ir.IRSystem) -> list[int]:
        """The slots this step may change: consumed or sent to by a program that can apply."""
        sent = {
            t for p in system.programs if self.status[p.index] != IDLE for t, _ in p.repartition
        }
        return sorted(set(self.consumers(system)) | sent)

    def nodes(self) -> list[Step]:
        out = [self]
        for c in self.children:
            if c is not None:
                out += c.nodes()
        return out


@dataclass(frozen=True)
class Schedule:
    """The specialised steps of a sample (a tree: a step's gated programs may choose among
    differently specialised continuations) and the guards they rest on: parameters that
    must equal the given values, slots (after restore and inputs) that must equal the given
    values, slots whose magnitude must be <= BOUND."""

    root: Step
    params: tuple[tuple[int, float], ...]
    exact: tuple[tuple[int, float], ...]
    bounded: tuple[int, ...]

    def may_apply(self, program: int) -> bool:
        return any(n.status[program] != IDLE for n in self.root.nodes())


# odd functions that keep the sign (and the zero) of a finite argument and stay finite:
# 0.0 * f(x) == 0.0 * x, bit for bit, for every finite x
_SIGN_KEEPING = frozenset({"tanh", "atan"})


def simplify(e: ir.IExpr, sched: Schedule, x: Sequence[Iv]) -> ir.IExpr:
    """``e`` as the specialised steps may compute it, the same double for every state the
    guards admit: guarded parameters become their values, constant subexpressions their
    values (where they do not fail), ``1.0 * y`` is ``y``, and ``0.0 * f(y)`` is ``0.0 * y``
    for a sign-keeping bounded ``f`` (tanh, atan) when ``y`` is finite in ``x``."""
    params = dict(sched.params)
    guarded = {("param", i) for i in params} | {("slot", i) for i, _ in sched.exact}
    guarded |= {("slot", i) for i in sched.bounded}
    p = [TOP] * (max(params, default=-1) + 1)
    for i, v in params.items():
        p[i] = _exact(v)

    def const(n: ir.IExpr) -> ir.IExpr:
        # a subexpression over constants only: its value, unless it fails
        try:
            v = evaluate(n, (), (), False)
        except (ArithmeticError, _Fault):
            return n
        return ir.Const(v) if math.isfinite(v) else n

    def walk(n: ir.IExpr) -> ir.IExpr:
        if isinstance(n, ir.ParamRef):
            return ir.Const(params[n.index]) if n.index in params else n
        if isinstance(n, ir.Neg):
            o = walk(n.operand)
            return const(ir.Neg(o)) if isinstance(o, ir.Const) else ir.Neg(o)
        if isinstance(n, ir.Fn):
            args = tuple(walk(a) for a in n.args)
            out = ir.Fn(n.func, args)
            return const(out) if all(isinstance(a, ir.Const) for a in args) else out
        if isinstance(n, ir.Bin):
            a, b = walk(n.left), walk(n.right)
            if isinstance(a, ir.Const) and isinstance(b, ir.Const):
                return const(ir.Bin(n.op, a, b))
            if n.op == "*":
                for c, y in ((a, b), (b, a)):
                    if not isinstance(c, ir.Const):
                        continue
                    if c.value == 1.0:
                        return y  # 1.0 * y == y for every double
                    if (
                        c.value == 0.0
                        and isinstance(y, ir.Fn)
                        and y.func in _SIGN_KEEPING
                        and len(y.args) == 1
                    ):
                        arg = interval(y.args[0], list(x), p)
                        if arg.finite and arg.deps <= guarded:
                            return ir.Bin("*", c, y.args[0])
            return ir.Bin(n.op, a, b)
        return n

    return walk(e)


def _profile(system: ir.IRSystem, samples: int = 64) -> tuple[list[list[float]], int]:
    """Interpreter samples from the initial state (inputs: a fixed pseudo-random sequence):
    the values of every slot at the start of each sample (after restore and inputs), and
    the most steps a sample took."""
    host = system.host
    assert host is not None
    interp = Interpreter(system)
    lay = Layout.of(system)
    b = np.zeros(lay.buf_len)
    for q in system.params:
        b[lay.param_offset + q.index] = q.default
    interp.init(b)
    b[: lay.n_slots] = b[lay.x0_offset : lay.param_offset]
    ibuf = new_ibuf()
    rng = np.random.default_rng(0)
    starts: list[list[float]] = []
    most = 0
    out = np.zeros(len(host.outputs))
    for _ in range(samples):
        inputs = rng.normal(scale=0.5, size=len(host.inputs))
        start = b[: lay.n_slots].copy()
        for s in host.restore:
            start[s] = b[lay.x0_offset + s]
        for i, s in enumerate(host.inputs):
            start[s] = inputs[i]
        try:
            most = max(most, interp.sample(b, ibuf, inputs, out))
        except ArithmeticError:
            break
        starts.append(start.tolist())
    return starts, most


def _refine(x: list[Iv], prog: ir.IRProgram, active: bool) -> bool:
    """Narrow the interval of a gate's one other read by the gate's outcome (E > r when it
    applied, E <= r when not); False if the outcome is impossible."""
    assert prog.enzyme is not None
    others = [r for r in prog.reads if r != prog.enzyme]
    e = x[prog.enzyme]
    if len(others) != 1 or not e.finite or not x[others[0]].finite:
        return True
    r = x[others[0]]
    if active:  # r < E <= e.hi
        r = Iv(r.lo, min(r.hi, math.nextafter(e.hi, -math.inf)), r.deps | e.deps)
    else:
        r = Iv(max(r.lo, e.lo), r.hi, r.deps | e.deps)
    x[others[0]] = r
    return r.lo <= r.hi


def _enzymes(system: ir.IRSystem) -> set[int]:
    return {p.enzyme for p in system.programs if p.enzyme is not None}


def _next_state(
    progs: Sequence[ir.IRProgram], x: list[Iv], status: list[str], produced: list[Iv | None]
) -> list[Iv]:
    """The state after a step from ``x``: the reads of active programs consumed (of gated
    ones, maybe), then their shares of ``produced`` added (of gated ones, maybe)."""
    new = list(x)
    for prog, st in zip(progs, status, strict=True):
        for r in prog.reads:
            if st == ACTIVE:
                new[r] = Iv(0.0, 0.0)
            elif st == GATED:
                new[r] = _join(new[r], Iv(0.0, 0.0))
    for prog, st, v in zip(progs, status, produced, strict=True):
        if v is None or st == IDLE:
            continue
        for t, w in prog.repartition:
            added = _add(new[t], _mul(_exact(w), v))
            new[t] = added if st == ACTIVE else _join(new[t], added)
    return new


def schedule(system: ir.IRSystem, ieee: bool = False, leaves: int = LEAVES) -> Schedule | None:
    """The specialised schedule of a sample, or None when nothing is gained (no host block,
    IEEE arithmetic, a random membrane, no decided gate, or a sample that fails at once),
    and for a model with a guard or a zero-reset membrane (not analysed here).

    The assumed start of a sample comes from a short interpreter run (:func:`_profile`): a
    slot that held the same value at the start of every profiled sample (every restored
    one, a zero that programs only consume, a threshold nobody writes) is assumed to hold
    it; every other slot and input is assumed bounded. At most ``leaves`` continuations."""
    host = system.host
    if host is None or ieee:
        return None
    # every program of an ENZYMATIC or PARALLEL membrane is a candidate each step; any other
    # mode (a random draw, ...) is not an interval question
    if any(m.programs and m.mode not in (ir.ENZYMATIC, ir.PARALLEL) for m in system.membranes):
        return None
    if any(p.guard is not None for p in system.programs) or any(m.reset for m in system.membranes):
        return None
    starts, most = _profile(system)
    n_steps = min(most, host.max_steps, MAX_STEPS)
    if not starts or n_steps <= 0:
        return None
    inputs = set(host.inputs)
    exact: dict[int, float] = {}
    x: list[Iv] = []
    for s in system.slots:
        values = {v[s.index] for v in starts}
        deps = frozenset({("slot", s.index)})
        if s.index not in inputs and len(values) == 1 and math.isfinite(starts[0][s.index]):
            exact[s.index] = starts[0][s.index]
            x.append(_exact(exact[s.index], deps))
        else:
            x.append(Iv(-BOUND, BOUND, deps))
    p = [_exact(q.default, frozenset({("param", q.index)})) for q in system.params]
    progs = system.programs
    enzymes = _enzymes(system)
    used: set[tuple[str, int]] = set()

    def decide(x: list[Iv]) -> list[str]:
        status: list[str] = []
        for prog in progs:
            if prog.enzyme is None or not prog.reads:
                status.append(ACTIVE)
                continue
            e = x[prog.enzyme]
            # E > min(reads) with E among the reads is E > min(the others): the min is E
            # itself or below it; E alone never exceeds itself
            others = [r for r in prog.reads if r != prog.enzyme]
            if not others:
                status.append(IDLE)
                continue
            reads = [x[r] for r in others]
            if e.finite and all(r.finite for r in reads):
                low_lo = min(r.lo for r in reads)
                low_hi = min(r.hi for r in reads)
                if e.lo > low_hi or e.hi <= low_lo:
                    status.append(ACTIVE if e.lo > low_hi else IDLE)
                    used.update(e.deps)
                    for r in reads:
                        used.update(r.deps)
                    continue
            status.append(GATED)
        return status

    def halts(x: list[Iv]) -> bool:
        if host.until is None:
            return False
        h = interval(host.until, x, p)
        return h.finite and (h.lo > 0.0 or h.hi < 0.0)

    def produce(x: list[Iv], status: list[str]) -> list[Iv | None]:
        produced: list[Iv | None] = []
        for prog, st in zip(progs, status, strict=True):
            if st == IDLE:
                produced.append(None)
                continue
            v = interval(prog.production, x, p)
            # checked arithmetic: a production value is finite, or the step fails
            lo, hi = max(v.lo, -_MAX), min(v.hi, _MAX)
            produced.append(Iv(lo, hi, v.deps) if lo <= hi else Iv(-_MAX, _MAX, v.deps))
        return produced

    def analyse(x: list[Iv], k: int, budget: int) -> Step:
        status = decide(x)
        # fork on gated programs that send to an enzyme: they decide later gates
        forks: list[int] = []
        if k + 1 < n_steps:
            for prog in progs:
                if status[prog.index] != GATED or 2 ** (len(forks) + 1) > budget:
                    continue
                if any(t in enzymes for t, _ in prog.repartition):
                    forks.append(prog.index)
        children: list[Step | None] = []
        for bits in range(2 ** len(forks)):
            st = list(status)
            start = list(x)
            feasible = True
            for j, pi in enumerate(forks):
                st[pi] = ACTIVE if bits >> j & 1 else IDLE
                feasible &= _refine(start, progs[pi], st[pi] == ACTIVE)
            new = _next_state(progs, start, st, produce(start, st))
            if not feasible or k + 1 >= n_steps or halts(new):
                children.append(None)
            else:
                children.append(analyse(new, k + 1, budget // 2 ** len(forks)))
        return Step(tuple(status), tuple(forks), tuple(children), tuple(x))

    root = analyse(x, 0, leaves)
    gated = [prog.index for prog in progs if prog.enzyme is not None and prog.reads]
    if all(n.status[i] == GATED for n in root.nodes() for i in gated):
        return None  # no gate decided: the general step is as good
    return Schedule(
        root,
        tuple(sorted((i, system.params[i].default) for k, i in used if k == "param")),
        tuple(sorted((i, exact[i]) for k, i in used if k == "slot" and i in exact)),
        tuple(sorted(i for k, i in used if k == "slot" and i not in exact)),
    )
