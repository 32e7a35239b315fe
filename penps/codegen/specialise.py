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
        if h.finite and (h.lo > 0.0 or h.hi < 0.0 or h.lo == h.hi == 0.0):
            used.update(h.deps)  # decided: the whole sample may rest on it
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


# ---------------------------------------------------------------- the whole sample
#
# The schedule says which programs can apply at each step; :func:`plan` goes further and
# evaluates the whole specialised sample symbolically from the state the guards admit. Each
# slot's value is an *atom*: a constant, the slot's value at the start of the sample (a
# ``Ref`` below ``n_slots``), or a value the sample computed (a ``Ref`` at ``n_slots`` and
# above, a local of the generated code). Productions are reduced on those atoms: guarded
# parameters and exact slots become constants, subexpressions over constants their values
# (computed by the interpreter's own ``evaluate``), and comparisons the intervals decide
# their 1.0 or 0.0. A production left with work to do becomes one local; a value two
# productions of a step share, one local too. Every gate whose enzyme and reads are
# constants is decided here; the rest become flags, and a flag deciding what comes next
# (a fork) becomes the one branch of its outcome. Nothing is written to ``buf`` until the
# end of the sample, where each leaf stores the slots, the workspace and the outputs it
# changed, if no check failed on its way (else nothing was written, and the general steps
# run the whole sample from its start).


@dataclass(frozen=True)
class Scaled:
    """``weight * value`` (a repartition share)."""

    weight: float
    value: ir.IExpr


@dataclass(frozen=True)
class Pick:
    """``a`` where one of the flags holds, else ``b``."""

    flags: tuple[int, ...]
    a: ir.IExpr | Scaled
    b: ir.IExpr | Scaled


@dataclass(frozen=True)
class Workspace(ir.IExpr):
    """The workspace value of program ``index`` as ``buf`` holds it (before the sample)."""

    index: int


@dataclass(frozen=True)
class Let:
    """``var = expr``; its checks count where flag ``mask`` holds (None: always); ``final``:
    a production or halting value, whose finiteness is checked too."""

    var: int
    expr: ir.IExpr
    mask: int | None
    final: bool


@dataclass(frozen=True)
class Check:
    """The finiteness check of a value computed earlier (where flag ``mask`` holds)."""

    value: ir.IExpr
    mask: int | None


@dataclass(frozen=True)
class Gate:
    """``flag = enzyme > min(reads)`` (the minimum a left fold keeping the first of equals)."""

    flag: int
    enzyme: ir.IExpr
    reads: tuple[ir.IExpr, ...]


@dataclass(frozen=True)
class Nonzero:
    """``flag = value != 0.0`` (the halting condition held)."""

    flag: int
    value: ir.IExpr


@dataclass(frozen=True)
class Sum:
    """``var = base + terms[0] + terms[1] ...``, left to right; ``work``: a workspace value
    only (a target without a workspace skips it)."""

    var: int
    base: ir.IExpr | Scaled | Pick
    terms: tuple[ir.IExpr | Scaled | Pick, ...]
    work: bool = False


@dataclass(frozen=True)
class Branch:
    flag: int
    then: tuple[Stmt, ...]
    other: tuple[Stmt, ...]


@dataclass(frozen=True)
class Commit:
    """The end of a specialised path: ``steps`` steps ran; store ``stores`` (slot, value) and
    ``work`` (workspace index, value); ``halted``: the halting condition held, the sample
    ends here with ``outputs``; else the general steps go on from this state."""

    steps: int
    halted: bool
    stores: tuple[tuple[int, ir.IExpr], ...]
    work: tuple[tuple[int, ir.IExpr], ...]
    outputs: tuple[ir.IExpr, ...]


Stmt = Let | Check | Gate | Nonzero | Sum | Branch | Commit


@dataclass(frozen=True)
class SamplePlan:
    """A whole specialised sample: the guards (as :class:`Schedule`'s, checked on the
    values the sample starts from: restored slots from their initial values, inputs from
    the inputs), the slots it reads at its start, the parameters it still reads, and its
    statements."""

    schedule: Schedule
    loads: tuple[int, ...]
    params: tuple[int, ...]
    body: tuple[Stmt, ...]
    n_slots: int
    #: what ``buf`` must already hold, bit for bit, for the sample to run: (``"slot"``, i,
    #: value) for slot i before restore and inputs, (``"work"``, program, value) for a
    #: workspace value; every leaf would store these same values, so none does
    held: tuple[tuple[str, int, float], ...] = ()


def bits(v: float) -> int:
    """The 64 bits of the double ``v`` as a signed integer (what the guards compare)."""
    return int(np.float64(v).view(np.int64))


def _is_atom(e: object) -> bool:
    return isinstance(e, ir.Const | ir.Ref | Workspace)


def _neg_zero(e: object) -> bool:
    return isinstance(e, ir.Const) and e.value == 0.0 and math.copysign(1.0, e.value) < 0.0


def _const_value(n: ir.IExpr) -> ir.IExpr:
    """A subexpression over constants: its value, unless it fails or is not finite."""
    try:
        v = evaluate(n, (), (), False)
    except (ArithmeticError, _Fault):
        return n
    return ir.Const(v) if math.isfinite(v) else n


def _subterms(e: ir.IExpr) -> list[ir.IExpr]:
    if isinstance(e, ir.Neg):
        return [e.operand]
    if isinstance(e, ir.Bin):
        return [e.left, e.right]
    if isinstance(e, ir.Fn):
        return list(e.args)
    return []


@dataclass
class _Scope:
    """What one path of the sample knows: each slot's atom, each workspace value written so
    far, the values bound to locals (expression -> (local, mask of its checks)), the
    values known finite."""

    state: list[ir.IExpr]
    work: dict[int, ir.IExpr]
    memo: dict[object, tuple[ir.IExpr, int | None]]
    finite: set[ir.IExpr]

    def copy(self) -> _Scope:
        return _Scope(list(self.state), dict(self.work), dict(self.memo), set(self.finite))


class _Planner:
    def __init__(self, system: ir.IRSystem, sched: Schedule):
        self.system = system
        self.sched = sched
        self.n = len(system.slots)
        self.counter = self.n  # locals: Ref(n), Ref(n + 1), ...
        self.flags = 0
        self.params = dict(sched.params)
        self.guarded: set[tuple[str, int]] = {("param", i) for i in self.params}
        self.guarded |= {("slot", i) for i, _ in sched.exact}
        self.guarded |= {("slot", i) for i in sched.bounded}
        self.p = [TOP] * len(system.params)
        for i, v in self.params.items():
            self.p[i] = _exact(v, frozenset({("param", i)}))

    def local(self) -> ir.Ref:
        r = ir.Ref(self.counter)
        self.counter += 1
        return r

    def flag(self) -> int:
        self.flags += 1
        return self.flags

    # ------------------------------------------------ values

    def reduce(self, e: ir.IExpr, sc: _Scope, x: Sequence[Iv] | None) -> ir.IExpr:
        """``e`` (over the slots at the start of the step, whose intervals are ``x``) on the
        atoms of ``sc``: the same double wherever the guards hold and the checks pass."""
        if x is not None:
            e = simplify(e, self.sched, x)
        xs = list(x) if x is not None else None

        def walk(n: ir.IExpr) -> ir.IExpr:
            if xs is not None and not isinstance(n, ir.Const):
                iv = interval(n, xs, self.p)
                compare = isinstance(n, ir.Bin) and n.op in ("<", "<=", ">", ">=", "==", "!=")
                # a point interval is that double, but a zero could be either zero: only a
                # comparison's 0.0 is surely +0.0
                if (
                    iv.finite
                    and iv.lo == iv.hi
                    and iv.deps <= self.guarded
                    and (iv.lo != 0.0 or compare)
                ):
                    return ir.Const(iv.lo + 0.0 if compare else iv.lo)
            if isinstance(n, ir.Const):
                return n
            if isinstance(n, ir.Ref):
                return sc.state[n.slot]
            if isinstance(n, ir.ParamRef):
                return ir.Const(self.params[n.index]) if n.index in self.params else n
            if isinstance(n, ir.Neg):
                o = walk(n.operand)
                return _const_value(ir.Neg(o)) if isinstance(o, ir.Const) else ir.Neg(o)
            if isinstance(n, ir.Bin):
                a, b = walk(n.left), walk(n.right)
                if isinstance(a, ir.Const) and isinstance(b, ir.Const):
                    return _const_value(ir.Bin(n.op, a, b))
                if n.op == "*":
                    if isinstance(a, ir.Const) and a.value == 1.0:
                        return b  # 1.0 * y == y for every double
                    if isinstance(b, ir.Const) and b.value == 1.0:
                        return a
                return ir.Bin(n.op, a, b)
            if isinstance(n, ir.Fn):
                args = tuple(walk(a) for a in n.args)
                out = ir.Fn(n.func, args)
                return _const_value(out) if all(isinstance(a, ir.Const) for a in args) else out
            raise TypeError(f"not an IR expression: {n!r}")

        return walk(e)

    def bind(
        self, out: list[Stmt], e: ir.IExpr, sc: _Scope, mask: int | None, final: bool
    ) -> ir.IExpr:
        """An atom holding ``e`` (a new local if it is not one already), its checks counted
        where ``mask`` holds."""
        if _is_atom(e):
            if final and e not in sc.finite and not isinstance(e, ir.Const):
                out.append(Check(e, mask))
                if mask is None:
                    sc.finite.add(e)
            return e
        known = sc.memo.get(e)
        if known is not None and (known[1] is None or known[1] == mask):
            atom = known[0]
            if final and atom not in sc.finite:
                out.append(Check(atom, mask))
                if mask is None:
                    sc.finite.add(atom)
            return atom
        atom = self.local()
        out.append(Let(atom.slot, e, mask, final))
        sc.memo[e] = (atom, mask)
        if final and mask is None:
            sc.finite.add(atom)
        return atom

    def hoist(self, out: list[Stmt], es: list[ir.IExpr], sc: _Scope) -> list[ir.IExpr]:
        """``es`` with each subexpression that occurs twice or more among them (or was bound
        before) read from a local."""
        count: dict[ir.IExpr, int] = {}

        def tally(e: ir.IExpr) -> None:
            for s in _subterms(e):
                if not _is_atom(s):
                    count[s] = count.get(s, 0) + 1
                    tally(s)

        for e in es:
            if not _is_atom(e):
                count[e] = count.get(e, 0) + 1
            tally(e)

        def walk(e: ir.IExpr, top: bool) -> ir.IExpr:
            if _is_atom(e):
                return e
            if isinstance(e, ir.Neg):
                r: ir.IExpr = ir.Neg(walk(e.operand, False))
            elif isinstance(e, ir.Bin):
                r = ir.Bin(e.op, walk(e.left, False), walk(e.right, False))
            else:
                assert isinstance(e, ir.Fn)
                r = ir.Fn(e.func, tuple(walk(a, False) for a in e.args))
            known = sc.memo.get(r)
            if known is not None and known[1] is None:
                return known[0]
            if top:
                return r
            if count.get(e, 0) >= 2:
                return self.bind(out, r, sc, None, False)
            return r

        return [walk(e, True) for e in es]

    def total(
        self,
        out: list[Stmt],
        base: ir.IExpr | Pick,
        terms: list[ir.IExpr | Scaled | Pick],
        sc: _Scope,
        work: bool = False,
    ) -> ir.IExpr:
        """An atom holding ``base + terms...`` (left to right): constants added here while
        nothing else came before them, ``-0.0`` terms dropped (``x + -0.0 == x``)."""
        value: ir.IExpr | Scaled | Pick = base
        rest: list[ir.IExpr | Scaled | Pick] = []
        for t in terms:
            if _neg_zero(t):
                continue
            if not rest and isinstance(value, ir.Const) and isinstance(t, ir.Const):
                s = value.value + t.value
                if math.isfinite(s):
                    value = ir.Const(s)
                    continue
            if not rest and _neg_zero(value):
                value = t  # -0.0 + t == t
                continue
            rest.append(t)
        if not rest and _is_atom(value):
            assert isinstance(value, ir.IExpr)
            return value
        key = ("sum", value, tuple(rest))
        known = sc.memo.get(key)
        if known is not None:
            return known[0]
        atom = self.local()
        out.append(Sum(atom.slot, value, tuple(rest), work))
        sc.memo[key] = (atom, None)
        return atom

    # ------------------------------------------------ steps

    def node(self, step: Step, k: int, sc: _Scope) -> list[Stmt]:
        """Step ``k`` (0-based) of the sample, and everything after it on this path."""
        out: list[Stmt] = []
        status = list(step.status)
        flags: dict[int, int] = {}
        for p in self.system.programs:
            if status[p.index] != GATED:
                continue
            assert p.enzyme is not None
            enzyme = sc.state[p.enzyme]
            reads = tuple(sc.state[r] for r in p.reads)
            if isinstance(enzyme, ir.Const) and all(isinstance(r, ir.Const) for r in reads):
                low = reads[0]
                for r in reads[1:]:
                    assert isinstance(r, ir.Const) and isinstance(low, ir.Const)
                    low = r if r.value < low.value else low
                assert isinstance(low, ir.Const)
                status[p.index] = ACTIVE if enzyme.value > low.value else IDLE
                continue
            key = ("gate", enzyme, reads)
            known = sc.memo.get(key)
            if known is None:
                f = self.flag()
                out.append(Gate(f, enzyme, reads))
                sc.memo[key] = (ir.Const(float(f)), None)
            else:
                f = int(known[0].value)  # type: ignore[attr-defined]
            flags[p.index] = f
        out += self.forks(step, k, sc, status, flags, 0, 0, list(step.start))
        return out

    def forks(
        self,
        step: Step,
        k: int,
        sc: _Scope,
        status: list[str],
        flags: dict[int, int],
        j: int,
        bits: int,
        x: list[Iv],
    ) -> list[Stmt]:
        if j == len(step.forks):
            return self.body(step, k, sc, status, flags, bits, x)
        pi = step.forks[j]
        prog = self.system.programs[pi]

        def outcome(active: bool) -> list[Stmt]:
            xs = list(x)
            st = list(status)
            st[pi] = ACTIVE if active else IDLE
            if not _refine(xs, prog, active):
                return []  # impossible: nothing is committed, the general steps run
            return self.forks(step, k, sc.copy(), st, flags, j + 1, bits | active << j, xs)

        if status[pi] != GATED:  # decided on constants
            return outcome(status[pi] == ACTIVE)
        return [Branch(flags[pi], tuple(outcome(True)), tuple(outcome(False)))]

    def body(
        self,
        step: Step,
        k: int,
        sc: _Scope,
        status: list[str],
        flags: dict[int, int],
        bits: int,
        x: list[Iv],
    ) -> list[Stmt]:
        system = self.system
        progs = system.programs
        host = system.host
        assert host is not None
        out: list[Stmt] = []
        on = [p for p in progs if status[p.index] != IDLE]
        reduced = {p.index: self.reduce(p.production, sc, x) for p in on}
        active = [p.index for p in on if status[p.index] == ACTIVE]
        hoisted = self.hoist(out, [reduced[i] for i in active], sc)
        reduced.update(zip(active, hoisted, strict=True))
        value: dict[int, ir.IExpr] = {}
        for p in on:
            mask = None if status[p.index] == ACTIVE else flags[p.index]
            value[p.index] = self.bind(out, reduced[p.index], sc, mask, True)
        readers: dict[int, list[int]] = {}
        for p in on:
            for r in p.reads:
                readers.setdefault(r, []).append(p.index)
        changed = sorted(set(readers) | {t for p in on for t, _ in p.repartition})
        new = list(sc.state)
        for i in changed:
            who = readers.get(i, [])
            base: ir.IExpr | Pick
            if any(status[w] == ACTIVE for w in who):
                base = ir.Const(0.0)
            elif who:
                base = Pick(tuple(dict.fromkeys(flags[w] for w in who)), ir.Const(0.0), sc.state[i])
            else:
                base = sc.state[i]
            terms: list[ir.IExpr | Scaled | Pick] = []
            for p in on:
                for t, w in p.repartition:
                    if t != i:
                        continue
                    f = value[p.index]
                    share: ir.IExpr | Scaled
                    if w == 1.0:
                        share = f
                    elif isinstance(f, ir.Const) and math.isfinite(w * f.value):
                        share = ir.Const(w * f.value)
                    else:
                        share = Scaled(w, f)
                    if status[p.index] == ACTIVE:
                        terms.append(share)
                    else:
                        terms.append(Pick((flags[p.index],), share, ir.Const(-0.0)))
            new[i] = self.total(out, base, terms, sc)
        for p in on:
            if status[p.index] == ACTIVE:
                sc.work[p.index] = value[p.index]
            else:
                before = sc.work.get(p.index, Workspace(p.index))
                pick = Pick((flags[p.index],), value[p.index], before)
                sc.work[p.index] = self.total(out, pick, [], sc, work=True)
        sc.state = new
        child = step.children[bits]
        done = k + 1
        if host.until is None:
            out += self.next(child, done, sc)
            return out
        h = self.reduce(host.until, sc, None if child is None else child.start)
        h = self.bind(out, h, sc, None, True)
        sc.work[len(progs)] = h
        if isinstance(h, ir.Const):
            if h.value != 0.0:
                out.append(self.commit(done, True, sc))
            else:
                out += self.next(child, done, sc)
            return out
        held = self.flag()
        out.append(Nonzero(held, h))
        rest = self.next(child, done, sc.copy())
        out.append(Branch(held, (self.commit(done, True, sc),), tuple(rest)))
        return out

    def next(self, child: Step | None, done: int, sc: _Scope) -> list[Stmt]:
        if child is None:
            return [self.commit(done, False, sc)]
        return self.node(child, done, sc)

    def commit(self, done: int, halted: bool, sc: _Scope) -> Commit:
        host = self.system.host
        assert host is not None
        fixed = set(host.restore) | set(host.inputs)  # not in buf before the commit
        exact = dict(self.sched.exact)

        def kept(i: int, v: ir.IExpr) -> bool:
            # buf still holds the slot's value: it was read there, or guarded to these bits
            if i in fixed:
                return False
            if v == ir.Ref(i):
                return True
            return i in exact and isinstance(v, ir.Const) and bits(v.value) == bits(exact[i])

        stores = tuple((i, v) for i, v in enumerate(sc.state) if not kept(i, v))
        outputs = tuple(sc.state[s] for s in host.outputs) if halted else ()
        return Commit(done, halted, stores, tuple(sorted(sc.work.items())), outputs)


def _walk_values(stmts: Sequence[Stmt]) -> list[object]:
    out: list[object] = []
    for s in stmts:
        if isinstance(s, Branch):
            out += _walk_values(s.then) + _walk_values(s.other)
        elif isinstance(s, Let):
            out.append(s.expr)
        elif isinstance(s, Check | Nonzero):
            out.append(s.value)
        elif isinstance(s, Gate):
            out += [s.enzyme, *s.reads]
        elif isinstance(s, Sum):
            out += [s.base, *s.terms]
        elif isinstance(s, Commit):
            out += [v for _, v in s.stores] + [v for _, v in s.work] + list(s.outputs)
    return out


def _leaves(v: object) -> list[ir.IExpr]:
    if isinstance(v, Scaled):
        return _leaves(v.value)
    if isinstance(v, Pick):
        return _leaves(v.a) + _leaves(v.b)
    if isinstance(v, ir.Ref | ir.ParamRef):
        return [v]
    if isinstance(v, ir.IExpr):
        return [leaf for s in _subterms(v) for leaf in _leaves(s)]
    return []


def plan(system: ir.IRSystem, sched: Schedule) -> SamplePlan:
    """The whole specialised sample of ``sched`` (see the comment above :class:`Scaled`)."""
    n = len(system.slots)
    planner = _Planner(system, sched)
    state: list[ir.IExpr] = [ir.Ref(i) for i in range(n)]
    for i, v in sched.exact:
        state[i] = ir.Const(v)  # the guard checks the value, and the sign of a zero
    finite: set[ir.IExpr] = {ir.Ref(i) for i in sched.bounded}  # |x| <= BOUND
    body = planner.node(sched.root, 0, _Scope(state, {}, {}, finite))
    leaves = [leaf for v in _walk_values(body) for leaf in _leaves(v)]
    loads = {r.slot for r in leaves if isinstance(r, ir.Ref) and r.slot < n}
    loads |= {i for i, _ in sched.exact} | set(sched.bounded)
    params = {r.index for r in leaves if isinstance(r, ir.ParamRef)}
    held = _held(body)
    host = system.host
    assert host is not None
    fixed = set(host.restore) | set(host.inputs)
    for i, _ in sched.exact:  # guarded already, at the start of the sample
        if i not in fixed:
            held.pop(("slot", i), None)
    body = _without(body, held)
    return SamplePlan(
        sched,
        tuple(sorted(loads)),
        tuple(sorted(params)),
        tuple(body),
        n,
        tuple((kind, i, v) for (kind, i), v in sorted(held.items())),
    )


def _commits(stmts: Sequence[Stmt]) -> list[Commit]:
    out: list[Commit] = []
    for st in stmts:
        if isinstance(st, Branch):
            out += _commits(st.then) + _commits(st.other)
        elif isinstance(st, Commit):
            out.append(st)
    return out


def _held(body: Sequence[Stmt]) -> dict[tuple[str, int], float]:
    """The stores every leaf makes with the same constant (bit for bit): once ``buf`` holds
    those values (a guard checks it), no leaf needs to write them. Every leaf must write it:
    then any sample that ends as one of them (the general steps' too, after a reset or a
    change) leaves ``buf`` so."""
    commits = _commits(body)
    seen: dict[tuple[str, int], list[int | None]] = {}
    value: dict[tuple[str, int], float] = {}
    for c in commits:
        for kind, pairs in (("slot", c.stores), ("work", c.work)):
            for i, v in pairs:
                key = (kind, i)
                if isinstance(v, ir.Const):
                    seen.setdefault(key, []).append(bits(v.value))
                    value[key] = v.value
                else:
                    seen.setdefault(key, []).append(None)
    return {
        k: value[k]
        for k, b in seen.items()
        if len(b) == len(commits) and len(set(b)) == 1 and None not in b
    }


def _without(stmts: Sequence[Stmt], held: dict[tuple[str, int], float]) -> list[Stmt]:
    out: list[Stmt] = []
    for st in stmts:
        if isinstance(st, Branch):
            st = Branch(st.flag, tuple(_without(st.then, held)), tuple(_without(st.other, held)))
        elif isinstance(st, Commit):
            stores = tuple((i, v) for i, v in st.stores if ("slot", i) not in held)
            work = tuple((p, v) for p, v in st.work if ("work", p) not in held)
            st = Commit(st.steps, st.halted, stores, work, st.outputs)
        out.append(st)
    return out
