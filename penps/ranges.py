"""Range analysis: which fixed-point formats a model cannot overflow, over a horizon.

``docs/ranges.md`` is the user's text. The analysis runs the model's steps (and, for a host
model, its samples) on intervals, from the initial values and from the declared ranges of
the host's inputs, with the semantics of :mod:`penps.engines.interp`:

- in the *fixed* domain an interval is a pair of raw integers at F fraction bits, computed
  exactly as :mod:`penps.fixed` computes (floors included) but without the width's limit:
  every operation's exact result over every value of its operands lies in its interval. A
  run at ``fixed:W.F`` computes the same values as the unlimited one as long as no value
  leaves W bits, so if no interval of any operation (and share, and sum of shares) leaves
  W bits over the horizon, the run cannot overflow there;
- in the *float* domain an interval is a pair of doubles widened outward by an ulp after
  each rounded operation (the machinery of :mod:`penps.codegen.specialise`), so the values
  of a run in doubles lie inside.

A gate or guard that may hold or not makes its program *maybe applied*: the state after the
step joins both outcomes (for every such program independently, which covers every choice
a random, sequential or one-parallel membrane can make). A program of a random membrane,
or of a sequential or one-parallel one, is always maybe applied (unless its gate is surely
closed). A halting condition that may hold or not joins both the ended and the continued
sample.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Any

from . import ast, fixed, ir
from .codegen import specialise as sp
from .diagnostics import Diagnostic, Span, warning

ACTIVE, IDLE, GATED = sp.ACTIVE, sp.IDLE, sp.GATED

#: a raw bound past this many bits is taken as unbounded (the analysis has diverged)
CAP_BITS = 1024
#: the default horizon: steps of a model without a host block, samples of a host model
HORIZON = 100
#: the longest horizon the command line takes
MAX_HORIZON = 100_000
#: the most program evaluations (programs x steps) one analysis makes (about a minute)
MAX_WORK = 3_000_000


def too_large(system: ir.IRSystem, horizon: int) -> str | None:
    """Why an analysis over ``horizon`` would take too long, or None."""
    per = system.host.max_steps if system.host is not None else 1
    work = len(system.programs) * per * horizon
    if work <= MAX_WORK:
        return None
    unit = "samples" if system.host is not None else "steps"
    return (
        f"{len(system.programs)} programs x {per * horizon} steps ({horizon} {unit}) is "
        f"more than the range analysis's {MAX_WORK:,} program evaluations; give a shorter "
        "--horizon"
    )


#: the default relative precision of the rule that chooses F
PRECISION = 0.01

# an interval: (lo, hi) raw integers (fixed) or an Iv of doubles (float); None: unbounded
Interval = Any


# ---------------------------------------------------------------- the fixed domain


class Fixed:
    """Intervals of raw values ``(lo, hi)`` at ``frac`` fraction bits, exact, unbounded
    width (None: beyond :data:`CAP_BITS`)."""

    exact = True

    def __init__(self, frac: int):
        self.frac = frac
        self.one = 1 << frac
        self.fmt = fixed.Format(CAP_BITS + 2, frac)
        self.zero = (0, 0)

    def _cap(self, lo: int, hi: int) -> Interval:
        if max(lo.bit_length(), hi.bit_length()) > CAP_BITS:
            return None
        return (lo, hi)

    def const(self, v: float) -> Interval:
        if not math.isfinite(v):
            return None
        r = round(Fraction(v) * self.one)
        return self._cap(r, r)

    def point(self, v: float) -> Interval:
        return self.const(v)

    def range(self, lo: float, hi: float) -> Interval:
        a, b = self.const(lo), self.const(hi)
        return None if a is None or b is None else (a[0], b[1])

    def join(self, a: Interval, b: Interval) -> Interval:
        if a is None or b is None:
            return None
        return (min(a[0], b[0]), max(a[1], b[1]))

    def neg(self, a: Interval) -> Interval:
        return None if a is None else (-a[1], -a[0])

    def add(self, a: Interval, b: Interval) -> Interval:
        return None if a is None or b is None else self._cap(a[0] + b[0], a[1] + b[1])

    def sub(self, a: Interval, b: Interval) -> Interval:
        return self.add(a, self.neg(b))

    def mul(self, a: Interval, b: Interval) -> Interval:
        if a is None or b is None:
            return None
        ps = [a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]]
        # floor(p / 2^F) is monotone: the corners bound it
        return self._cap(min(ps) >> self.frac, max(ps) >> self.frac)

    def div(self, a: Interval, b: Interval) -> tuple[Interval, bool]:
        """The quotient over the nonzero divisors (0 is a division error, not a value) and
        whether the divisor can be 0."""
        if b is None:
            return None, True
        zero = b[0] <= 0 <= b[1]
        if a is None:
            return None, zero
        parts = []
        if b[0] <= -1:
            parts.append((b[0], min(b[1], -1)))
        if b[1] >= 1:
            parts.append((max(b[0], 1), b[1]))
        if not parts:
            return self.zero, True  # always a division by zero: the run stops there
        lo = hi = None
        for d0, d1 in parts:
            # floor(a * 2^F / d) is monotone in a and, on one sign of d, in d
            qs = [(n << self.frac) // d for n in a for d in (d0, d1)]
            lo = min(qs) if lo is None else min(lo, *qs)
            hi = max(qs) if hi is None else max(hi, *qs)
        assert lo is not None and hi is not None
        return self._cap(lo, hi), zero

    def compare(self, op: str, a: Interval, b: Interval) -> Interval:
        t = _truth_of(op, a, b)
        return (0, self.one) if t is None else ((self.one, self.one) if t else (0, 0))

    def minmax(self, name: str, xs: list[Interval]) -> Interval:
        if any(x is None for x in xs):
            return None
        f = min if name == "min" else max
        return (f(x[0] for x in xs), f(x[1] for x in xs))

    def function(self, name: str, a: Interval) -> Interval:
        if a is None:
            if name == "sgn":
                return (-self.one, self.one)
            if name == "tanh":
                end = fixed.tanh_table(self.frac)[-1]
                return (-end, end)
            return None
        lo, hi = a
        if name == "abs":
            if lo >= 0:
                return a
            if hi <= 0:
                return (-hi, -lo)
            return (0, max(-lo, hi))
        if name == "sgn":
            s = [self.one if v > 0 else (-self.one if v < 0 else 0) for v in a]
            return (s[0], s[1])
        if name == "floor":  # monotone
            return ((lo >> self.frac) << self.frac, (hi >> self.frac) << self.frac)
        if name == "ceil":
            f = self.frac
            return (((lo + self.one - 1) >> f) << f, ((hi + self.one - 1) >> f) << f)
        if name == "tanh":  # the table's interpolation is monotone and odd
            return (fixed.tanh(lo, self.fmt), fixed.tanh(hi, self.fmt))
        raise ValueError(f"`{name}` has no fixed-point form")

    def power(self, a: Interval, n: int) -> list[Interval]:
        """The intervals of ``a^n`` as the format computes it: ``1`` for n = 0, else the
        products ``a*a``, ``(a*a)*a``, ... (each one a site of its own)."""
        if n == 0:
            return [(self.one, self.one)]
        out: list[Interval] = []
        acc = a
        for _ in range(n - 1):
            acc = self.mul(acc, a)
            out.append(acc)
        return out or [a]

    def shares(self, v: Interval, prog: ir.IRProgram, fractions: Sequence[tuple[int, int]]):
        """The interval of each target's share of a production in ``v``."""
        if v is None:
            return [None] * len(prog.repartition)
        if not fractions:
            return [v]
        out = []
        rest = Fraction(1)
        for num, den in fractions:
            q = [(x * num) // den for x in v]  # floor is monotone; num/den of either sign
            out.append((min(q), max(q)))
            rest -= Fraction(num, den)
        # the last: v - sum(floor(v w_i)), in [v*rest, v*rest + (n - 1)] (each floor drops
        # less than 1)
        ends = [x * rest for x in v]
        n = len(fractions)
        out.append((math.ceil(min(ends)), math.floor(max(ends)) + n))
        return out

    def gate(self, e: Interval, reads: list[Interval]) -> str:
        if e is None or any(r is None for r in reads):
            return GATED
        if e[0] > min(r[1] for r in reads):
            return ACTIVE
        if e[1] <= min(r[0] for r in reads):
            return IDLE
        return GATED

    def truth(self, a: Interval) -> bool | None:
        """Surely not 0 (True), surely 0 (False), or either (None)."""
        if a is None:
            return None
        if a[0] > 0 or a[1] < 0:
            return True
        if a == (0, 0):
            return False
        return None

    def bits(self, a: Interval) -> int | None:
        """The fewest bits W that hold every raw value in ``a`` (None: unbounded)."""
        if a is None:
            return None
        lo, hi = a
        need = max(hi.bit_length() if hi > 0 else 0, (-lo - 1).bit_length() if lo < 0 else 0)
        return need + 1

    def value(self, r: int) -> float | Fraction:
        return Fraction(r, self.one)

    def real(self, a: Interval) -> tuple[float, float] | None:
        if a is None:
            return None
        return (a[0] / self.one, a[1] / self.one)


def _truth_of(op: str, a: Interval, b: Interval) -> bool | None:
    if a is None or b is None:
        return None
    (alo, ahi), (blo, bhi) = a, b
    true = {
        "<": ahi < blo,
        "<=": ahi <= blo,
        ">": alo > bhi,
        ">=": alo >= bhi,
        "==": alo == ahi == blo == bhi,
        "!=": ahi < blo or alo > bhi,
    }[op]
    false = {
        "<": alo >= bhi,
        "<=": alo > bhi,
        ">": ahi <= blo,
        ">=": ahi < blo,
        "==": ahi < blo or alo > bhi,
        "!=": alo == ahi == blo == bhi,
    }[op]
    return True if true else (False if false else None)


# ---------------------------------------------------------------- the float domain


class Float:
    """Intervals of doubles, outward rounded (:class:`penps.codegen.specialise.Iv`); an
    interval that is not finite stands for any value, inf and nan included."""

    exact = False

    def __init__(self) -> None:
        self.zero = sp.Iv(0.0, 0.0)

    def const(self, v: float) -> Interval:
        return sp._exact(v)

    def point(self, v: float) -> Interval:
        return sp._exact(v)

    def range(self, lo: float, hi: float) -> Interval:
        return sp.Iv(lo, hi)

    def join(self, a: Interval, b: Interval) -> Interval:
        return sp._join(a, b)

    def neg(self, a: Interval) -> Interval:
        return sp._neg(a)

    def add(self, a: Interval, b: Interval) -> Interval:
        return sp._add(a, b)

    def sub(self, a: Interval, b: Interval) -> Interval:
        return sp._add(a, sp._neg(b))

    def mul(self, a: Interval, b: Interval) -> Interval:
        return sp._mul(a, b)

    def div(self, a: Interval, b: Interval) -> tuple[Interval, bool]:
        zero = not b.finite or b.lo <= 0.0 <= b.hi
        return sp._div(a, b), zero

    def compare(self, op: str, a: Interval, b: Interval) -> Interval:
        return sp._compare(op, a, b)

    def minmax(self, name: str, xs: list[Interval]) -> Interval:
        return sp._fold(name, xs)

    def function(self, name: str, a: Interval) -> Interval:
        if name in ("floor", "ceil"):
            if not a.finite:
                return sp.TOP
            f = math.floor if name == "floor" else math.ceil
            return sp.Iv(float(f(a.lo)), float(f(a.hi)))
        return sp._function(name, [a])

    def power(self, a: Interval, n: int) -> list[Interval]:
        if n == 0:
            return [sp.Iv(1.0, 1.0)]
        if not a.finite:
            return [sp.TOP]
        try:
            ends = [a.lo**n, a.hi**n]
        except OverflowError:
            return [sp.TOP]
        if not all(math.isfinite(v) for v in ends):
            return [sp.TOP]
        lo, hi = min(ends), max(ends)
        if n % 2 == 0 and a.lo < 0.0 < a.hi:
            lo = 0.0
        # pow is within an ulp or so: widen by a relative margin of n + 2 ulps
        margin = (n + 2) * 2.0**-52
        lo = lo - abs(lo) * margin - 5e-324
        hi = hi + abs(hi) * margin + 5e-324
        return [sp.Iv(lo, hi) if math.isfinite(lo) and math.isfinite(hi) else sp.TOP]

    def shares(self, v: Interval, prog: ir.IRProgram, fractions: Sequence[tuple[int, int]]):
        return [sp._mul(sp._exact(w), v) for _, w in prog.repartition]

    def gate(self, e: Interval, reads: list[Interval]) -> str:
        if not e.finite or not all(r.finite for r in reads):
            return GATED
        if e.lo > min(r.hi for r in reads):
            return ACTIVE
        if e.hi <= min(r.lo for r in reads):
            return IDLE
        return GATED

    def truth(self, a: Interval) -> bool | None:
        if not a.finite:
            return None
        if a.lo > 0.0 or a.hi < 0.0:
            return True
        if a.lo == a.hi == 0.0:
            return False
        return None

    def bits(self, a: Interval) -> int | None:
        return None

    def real(self, a: Interval) -> tuple[float, float] | None:
        return (a.lo, a.hi) if a.finite else None


# ---------------------------------------------------------------- sites


@dataclass
class Site:
    """One place whose value the format must hold: an operation, a constant, a parameter,
    an input, a share or a sum of shares; the hull of its intervals over the horizon."""

    kind: str  # "op", "const", "param", "input", "share", "init", "halt"
    what: str  # e.g. "the product", "the share of `x`"
    span: Span
    where: str  # e.g. "program `m program 1`"
    lo: int | None = None
    hi: int | None = None
    unbounded: str | None = None  # when it first became unbounded (e.g. "step 7")
    grew: str = ""  # when its hull last grew
    first_out: str | None = None  # when it first left the width asked for
    op: str = ""  # "*" or "/" for a product or quotient
    nonzero_operands: bool = False  # some evaluation had operands not both identically 0
    significant: bool = False  # some evaluation's result was not within [-1, 0] raw
    zero_divisor: str | None = None  # a quotient whose divisor can be 0: when first
    const: float | None = None  # a constant's value as written

    def merge(self, iv: Interval, when: str, width: int | None) -> None:
        if iv is None:
            if self.unbounded is None:
                self.unbounded = when
            return
        lo, hi = iv
        if self.lo is None or self.hi is None:
            self.lo, self.hi, self.grew = lo, hi, when
        elif lo < self.lo or hi > self.hi:
            self.lo, self.hi, self.grew = min(lo, self.lo), max(hi, self.hi), when
        if width is not None and self.first_out is None:
            if lo < -(1 << (width - 1)) or hi > (1 << (width - 1)) - 1:
                self.first_out = when


# ---------------------------------------------------------------- source places


def _ast_programs(system: ast.System | None, n: int) -> list[ast.Program | None]:
    if system is None:
        return [None] * n
    progs = [p for m in ast.membranes(system) for p in m.programs]
    return list(progs) if len(progs) == n else [None] * n


def _pair(e: ir.IExpr, a: ast.Expr | None) -> list[ast.Expr | None]:
    """The AST nodes of ``e``'s operands, where ``a`` (the AST of ``e``) has the same shape."""
    if isinstance(e, ir.Bin):
        if isinstance(a, ast.Binary) and (a.op == e.op or (a.op == "and" and e.op == "*")):
            return [a.left, a.right]
        return [None, None]
    if isinstance(e, ir.Neg):
        return [a.operand if isinstance(a, ast.Unary) and a.op == "-" else None]
    if isinstance(e, ir.Fn):
        if isinstance(a, ast.Call) and len(a.args) == len(e.args):
            return list(a.args)
        return [None] * len(e.args)
    return []


_OP_WORDS = {
    "+": "the sum",
    "-": "the difference",
    "*": "the product",
    "/": "the quotient",
    "^": "the power",
}


def _describe(e: ir.IExpr) -> str:
    if isinstance(e, ir.Const):
        return f"the constant {e.value!r}"
    if isinstance(e, ir.Neg):
        return "the negation"
    if isinstance(e, ir.Bin):
        return _OP_WORDS.get(e.op, f"the comparison `{e.op}`")
    if isinstance(e, ir.Fn):
        return f"`{e.func}(...)`"
    return "the value"


# ---------------------------------------------------------------- the analysis


@dataclass
class Result:
    """What an analysis found."""

    domain: Any
    horizon: int
    host: bool
    done: int  # steps (or samples) analysed: < horizon when a fixed point was reached
    stable: bool  # a fixed point: the intervals hold for every horizon
    sites: list[Site]
    states: list[list[Interval]]  # the state after each step (sample), [0] the start
    unbounded: str | None = None  # why a value became unbounded, or None
    width: int | None = None  # the width the warnings are about
    last: str = ""  # the last step analysed (e.g. "sample 100, step 4")

    def state_at(self, k: int) -> list[Interval]:
        """The intervals after step (sample) k, also past a fixed point; past the last
        step analysed otherwise (a value became unbounded), every value unbounded."""
        if k < len(self.states):
            return self.states[k]
        if self.stable:
            return self.states[-1]
        top = None if self.domain.exact else sp.TOP
        return [top] * len(self.states[-1])

    def needed_width(self) -> int | None:
        """The fewest bits W that hold every site's hull (None: some site is unbounded)."""
        need = 2
        for s in self.sites:
            if s.unbounded is not None or s.lo is None or s.hi is None:
                if s.unbounded is not None:
                    return None
                continue
            b = self.domain.bits((s.lo, s.hi))
            assert b is not None
            need = max(need, b)
        return max(need, self.domain.frac + 1)

    def widest(self) -> Site | None:
        best: Site | None = None
        best_bits = -1
        for s in self.sites:
            if s.lo is None or s.hi is None:
                continue
            b = self.domain.bits((s.lo, s.hi))
            if b is not None and b > best_bits:
                best, best_bits = s, b
        return best


class _Analyser:
    def __init__(
        self,
        system: ir.IRSystem,
        tree: ast.System | None,
        domain: Any,
        params: Sequence[float],
        inputs: dict[int, tuple[float, float]],
        width: int | None,
    ):
        self.system = system
        self.d = domain
        self.width = width
        self.sites: dict[tuple[Any, ...], Site] = {}
        self.ast_programs = _ast_programs(tree, len(system.programs))
        self.params = [domain.const(v) for v in params]
        self.inputs = inputs
        self.fractions = [fixed.share_fractions(p.coefficients) for p in system.programs]
        self.when = ""
        self.unbounded: str | None = None
        self.guard_out = False
        self.excluded = _exclusions(system)
        until = tree.host.until if tree is not None and tree.host is not None else None
        self.until_ast: ast.Expr | None = until
        self.until_span = until.span if until is not None else _NO_SPAN

    # -- sites

    def site(self, key: tuple[Any, ...], make: Callable[[], Site]) -> Site | None:
        if not self.d.exact:
            return None
        s = self.sites.get(key)
        if s is None:
            s = self.sites[key] = make()
        return s

    def note(self, key: tuple[Any, ...], make: Callable[[], Site], iv: Interval) -> None:
        s = self.site(key, make)
        if s is None:
            return
        s.merge(iv, self.when, self.width)
        if iv is None and self.unbounded is None:
            self.unbounded = (
                f"the intervals diverge: {s.what} at {s.span} ({s.where}) passes "
                f"2^{CAP_BITS - self.d.frac} by {self.when}"
            )
        if self.width is not None and iv is not None:
            lo, hi = iv
            if lo < -(1 << (self.width - 1)) or hi > (1 << (self.width - 1)) - 1:
                self.guard_out = True

    # -- expressions

    def expr(
        self, e: ir.IExpr, a: ast.Expr | None, span: Span, where: str, x: list[Interval]
    ) -> Interval:
        d = self.d
        here = a.span if a is not None and a.span.line > 0 else span
        if isinstance(e, ir.Ref):
            return x[e.slot]
        if isinstance(e, ir.ParamRef):
            return self.params[e.index]
        key = (where, id(e))

        def make(op: str = "") -> Callable[[], Site]:
            return lambda: Site("op", _describe(e), here, where, op=op)

        if isinstance(e, ir.Const):
            iv = d.const(e.value)
            self.note(key, lambda: Site("const", _describe(e), here, where, const=e.value), iv)
            return iv
        subs = _pair(e, a)
        if isinstance(e, ir.Neg):
            iv = d.neg(self.expr(e.operand, subs[0], here, where, x))
        elif isinstance(e, ir.Bin) and e.op == "^":
            n = fixed.power_exponent(e)
            base = self.expr(e.left, subs[0], here, where, x)
            if n is None:
                return None if d.exact else sp.TOP
            parts = d.power(base, n)
            for j, part in enumerate(parts[:-1]):
                self.note((where, id(e), j), make("*"), part)
            iv = parts[-1]
        elif isinstance(e, ir.Bin):
            left = self.expr(e.left, subs[0], here, where, x)
            right = self.expr(e.right, subs[1], here, where, x)
            if e.op == "+":
                iv = d.add(left, right)
            elif e.op == "-":
                iv = d.sub(left, right)
            elif e.op == "*":
                iv = d.mul(left, right)
                self._loss(key, make("*"), left, right, iv)
            elif e.op == "/":
                iv, zero = d.div(left, right)
                self._loss(key, make("/"), left, right, iv)
                s = self.site(key, make("/"))
                if zero and s is not None and s.zero_divisor is None:
                    s.zero_divisor = self.when
                self.guard_out |= zero
            else:
                iv = d.compare(e.op, left, right)
        elif isinstance(e, ir.Fn):
            args = [self.expr(g, subs[i], here, where, x) for i, g in enumerate(e.args)]
            if e.func in ("min", "max"):
                iv = d.minmax(e.func, args)
            elif e.func in fixed.EXACT_FUNCTIONS or not d.exact:
                iv = d.function(e.func, args[0])
            else:
                iv = None
                if self.unbounded is None:
                    self.unbounded = (
                        f"`{e.func}` at {here} ({where}) has no fixed-point form (refused "
                        "with --number fixed)"
                    )
        else:
            raise TypeError(f"not an IR expression: {e!r}")
        self.note(key, make(), iv)
        return iv

    def _loss(
        self,
        key: tuple[Any, ...],
        make: Callable[[], Site],
        left: Interval,
        right: Interval,
        iv: Interval,
    ) -> None:
        s = self.site(key, make)
        if s is None or left is None or right is None:
            if s is not None:
                s.significant = True
            return
        if left != (0, 0) and (s.op == "/" or right != (0, 0)):
            s.nonzero_operands = True
            if iv is None or not (-1 <= iv[0] and iv[1] <= 0):
                s.significant = True

    # -- steps

    def initial(self) -> list[Interval]:
        out = []
        for slot, e in zip(self.system.slots, self.system.init, strict=True):
            where = f"the initial value of `{slot.name}`"
            self.when = "reset"
            out.append(self.expr(e, None, slot.span, where, []))
        return out

    def note_params(self, values: Sequence[float]) -> None:
        for prm, v, iv in zip(self.system.params, values, self.params, strict=True):
            self.when = "reset"
            self.note(
                ("param", prm.index),
                functools.partial(
                    Site, "param", f"the parameter `{prm.name}`", prm.span, "its value", const=v
                ),
                iv,
            )

    def program_where(self, prog: ir.IRProgram) -> str:
        return f"program `{prog.label}`"

    def holds(self, prog: ir.IRProgram, x: list[Interval]) -> bool | None:
        if prog.guard is None:
            return True
        a = self.ast_programs[prog.index]
        self.guard_out = False
        g = self.expr(
            prog.guard,
            a.guard if a is not None else None,
            prog.span,
            f"the guard of program `{prog.label}`",
            x,
        )
        t = self.d.truth(g)
        # an operation that fails in a guard (out of the width, a division by 0) makes the
        # guard not hold
        if t and self.guard_out:
            return None
        return t

    def decide(self, x: list[Interval]) -> list[str]:
        status = [IDLE] * len(self.system.programs)
        for m in self.system.membranes:
            if not m.programs:
                continue
            # a random membrane of one program draws it every step
            chosen = m.mode in (ir.ENZYMATIC, ir.PARALLEL) or (
                m.mode == ir.RANDOM and len(m.programs) == 1
            )
            for pi in m.programs:
                prog = self.system.programs[pi]
                if prog.enzyme is None or not prog.reads:
                    st = ACTIVE
                else:
                    others = [x[r] for r in prog.reads if r != prog.enzyme]
                    st = self.d.gate(x[prog.enzyme], others) if others else IDLE
                if st != IDLE:
                    h = self.holds(prog, x)
                    if h is False:
                        st = IDLE
                    elif h is None:
                        st = GATED
                if st == ACTIVE and not chosen:
                    st = GATED
                status[pi] = st
        return status

    def step(self, x: list[Interval]) -> list[Interval]:
        d = self.d
        progs = self.system.programs
        status = self.decide(x)
        produced: list[Interval] = []
        for prog in progs:
            if status[prog.index] == IDLE:
                produced.append(None)
                continue
            a = self.ast_programs[prog.index]
            v = self.expr(
                prog.production,
                a.production if a is not None else None,
                prog.span,
                self.program_where(prog),
                x,
            )
            if not d.exact:  # checked doubles: a production value is finite, or it fails
                v = sp.Iv(max(v.lo, -sp._MAX), min(v.hi, sp._MAX)) if v.lo <= v.hi else v
            produced.append(v)
        consumers: dict[int, list[int]] = {}
        for prog in progs:
            if status[prog.index] != IDLE:
                for r in prog.reads:
                    consumers.setdefault(r, []).append(prog.index)
        reset = {r for m in self.system.membranes for r in m.reset}
        # each target's contributions in program order: (program, term, share)
        sent: dict[int, list[tuple[int, int, Interval]]] = {}
        for prog in progs:
            if status[prog.index] == IDLE:
                continue
            a = self.ast_programs[prog.index]
            parts = d.shares(produced[prog.index], prog, self.fractions[prog.index])
            where = self.program_where(prog)
            for j, ((t, _), share) in enumerate(zip(prog.repartition, parts, strict=True)):
                name = self.system.slots[t].name
                tspan = a.targets[j].span if a is not None else prog.span
                self.note(
                    (where, "share", j),
                    functools.partial(Site, "share", f"the share of `{name}`", tspan, where),
                    share,
                )
                sent.setdefault(t, []).append((prog.index, j, share))
        new = list(x)
        for t in range(len(x)):
            who = consumers.get(t, [])
            into = sent.get(t, [])
            if t in reset or any(status[pi] == ACTIVE for pi in who):
                new[t] = self.fold(d.zero, into, status, None)
            elif not who:
                new[t] = self.fold(x[t], into, status, None)
            else:
                # maybe consumed: either no consumer applies (the value stays, their shares
                # do not come), or consumer P does (from 0, P's share surely, none of a
                # program that cannot apply with P)
                acc = self.fold(x[t], into, status, set(who))
                for pi in who:
                    acc = d.join(acc, self.fold(d.zero, into, status, self.excluded[pi], pi))
                new[t] = acc
        return new

    def fold(
        self,
        base: Interval,
        into: list[tuple[int, int, Interval]],
        status: list[str],
        without: set[int] | None,
        surely: int | None = None,
    ) -> Interval:
        """``base`` with the shares ``into`` added in order (those of ``without`` left out;
        a maybe applied program's share maybe added, ``surely``'s surely), each partial sum
        noted as a site."""
        d = self.d
        acc = base
        for pi, j, share in into:
            if without is not None and pi in without:
                continue
            prog = self.system.programs[pi]
            added = d.add(acc, share)
            a = self.ast_programs[pi]
            t = prog.repartition[j][0]
            name = self.system.slots[t].name
            tspan = a.targets[j].span if a is not None else prog.span
            where = self.program_where(prog)
            self.note(
                (where, "sum", j),
                functools.partial(Site, "share", f"`{name}` with this share added", tspan, where),
                added,
            )
            acc = added if status[pi] == ACTIVE or pi == surely else d.join(acc, added)
        return acc


def _exclusions(system: ir.IRSystem) -> list[set[int]]:
    """For each program, the programs that never apply in the same step as it: the others
    of its random or sequential membrane (one program a step), and those of its one-parallel
    membrane that share a read with it (the applied set has disjoint reads)."""
    out: list[set[int]] = [set() for _ in system.programs]
    for m in system.membranes:
        if m.mode in (ir.RANDOM, ir.SEQUENTIAL):
            for pi in m.programs:
                out[pi] = set(m.programs) - {pi}
        elif m.mode == ir.ONE_PARALLEL:
            for pi in m.programs:
                reads = set(system.programs[pi].reads)
                out[pi] = {
                    q for q in m.programs if q != pi and reads & set(system.programs[q].reads)
                }
    return out


def _unbounded_state(x: list[Interval], domain: Any) -> bool:
    if domain.exact:
        return any(v is None for v in x)
    return any(not v.finite for v in x)


def analyse(
    system: ir.IRSystem,
    tree: ast.System | None = None,
    *,
    frac: int | None = None,
    horizon: int = HORIZON,
    params: Sequence[float] | None = None,
    inputs: dict[str, tuple[float, float]] | None = None,
    width: int | None = None,
    trace: bool = False,
) -> Result:
    """Analyse ``system`` over ``horizon`` steps (samples, for a host model): in the fixed
    domain at ``frac`` fraction bits, or in doubles when ``frac`` is None. ``tree``: the
    expanded AST, for the places of sub-expressions; ``params``: the parameter values
    (default: the declared ones); ``inputs``: the range of each host input by name, over its
    declared one (an input with neither is unbounded); ``width``: the W whose overflows the
    sites record."""
    domain: Any = Fixed(frac) if frac is not None else Float()
    values = [p.default for p in system.params] if params is None else list(params)
    host = system.host
    by_slot: dict[int, tuple[float, float]] = {
        s: (lo, hi) for s, lo, hi in (host.ranges if host is not None else ())
    }
    given = set()
    for name, rng in (inputs or {}).items():
        by_slot[system.slot(name).index] = rng
        given.add(system.slot(name).index)
    an = _Analyser(system, tree, domain, values, by_slot, width)
    an.note_params(values)
    x0 = an.initial()
    x = list(x0)
    states = [list(x)] if trace else []
    done = 0
    stable = False
    input_iv: dict[int, Interval] = {}
    declared = {r.name.name: r.span for r in (tree.host.ranges if tree and tree.host else ())}
    if host is not None:
        for s in host.inputs:
            name = system.slots[s].name
            declared_rng = by_slot.get(s)
            iv = (
                domain.range(*declared_rng)
                if declared_rng is not None
                else (None if domain.exact else sp.TOP)
            )
            input_iv[s] = iv
            an.when = "sample 1"
            if iv is None and an.unbounded is None:
                an.unbounded = (
                    f"the input `{name}` has no declared range (declare `input {name} in "
                    f"[LO, HI]` in the host block, or give --input {name}=LO:HI)"
                )
            an.note(
                ("input", s),
                functools.partial(
                    Site,
                    "input",
                    f"the input `{name}`",
                    declared.get(name, system.slots[s].span)
                    if s not in given
                    else system.slots[s].span,
                    "the host's inputs",
                ),
                iv,
            )
    for k in range(1, horizon + 1):
        before = x
        if host is None:
            an.when = f"step {k}"
            x = an.step(x)
        else:
            x = _sample(an, x, x0, input_iv, k)
        done = k
        if trace:
            states.append(list(x))
        if _unbounded_state(x, domain):
            if an.unbounded is None:
                an.unbounded = f"a value is unbounded by {an.when}"
            break
        if x == before:
            stable = True
            break
    return Result(
        domain,
        horizon,
        host is not None,
        done,
        stable,
        list(an.sites.values()),
        states,
        an.unbounded,
        width,
        an.when,
    )


def _sample(
    an: _Analyser, x: list[Interval], x0: list[Interval], inputs: dict[int, Interval], k: int
) -> list[Interval]:
    host = an.system.host
    assert host is not None
    d = an.d
    x = list(x)
    for s in host.restore:
        x[s] = x0[s]
    for s, iv in inputs.items():
        x[s] = iv
    ended: list[Interval] | None = None
    running: list[Interval] | None = x
    for j in range(1, host.max_steps + 1):
        assert running is not None
        an.when = f"sample {k}, step {j}"
        running = an.step(running)
        if host.until is None:
            continue
        h = an.expr(host.until, an.until_ast, an.until_span, "the halting condition", running)
        t = d.truth(h)
        if t is False:
            continue
        ended = (
            running
            if ended is None
            else [d.join(a, b) for a, b in zip(ended, running, strict=True)]
        )
        if t:
            running = None
            break
    if running is not None:
        ended = (
            running
            if ended is None
            else [d.join(a, b) for a, b in zip(ended, running, strict=True)]
        )
    assert ended is not None
    return ended


_NO_SPAN = Span("<halting condition>", 0, 0, 0, 0)


# ---------------------------------------------------------------- choosing F and W


def constants(system: ir.IRSystem, params: Sequence[float]) -> list[float]:
    """Every constant of the model's expressions and every parameter value."""
    out: list[float] = list(params)
    exprs: list[ir.IExpr] = list(system.init)
    for p in system.programs:
        exprs.append(p.production)
        if p.guard is not None:
            exprs.append(p.guard)
    if system.host is not None and system.host.until is not None:
        exprs.append(system.host.until)
    for e in exprs:
        for n in fixed._walk(e):
            if isinstance(n, ir.Const):
                out.append(n.value)
    return out


def smallest_frac(
    values: Sequence[float], precision: float = PRECISION
) -> tuple[int, float | None]:
    """The smallest F (0..52) at which every nonzero value rounds (nearest) to within
    ``precision`` of itself, relatively, and the value that needs it (None if every value
    is whole, or there is none); (-1, v) if no F up to 52 does for v."""
    worst: tuple[int, float | None] = (0, None)
    for v in {abs(v) for v in values if v != 0 and math.isfinite(v)}:
        for f in range(0, 53):
            r = round(Fraction(v) * (1 << f))
            if abs(Fraction(r, 1 << f) - Fraction(v)) <= Fraction(precision) * Fraction(v):
                break
        else:
            return (-1, v)
        if f > worst[0]:
            worst = (f, v)
    return worst


@dataclass
class Proposal:
    """The smallest format the analysis proves cannot overflow over the horizon, or why
    none can be proved."""

    frac: int | None
    frac_rule: str
    width: int | None
    reason: str | None
    result: Result | None = field(default=None, repr=False)

    @property
    def format(self) -> str | None:
        if self.width is None or self.frac is None:
            return None
        return f"fixed:{self.width}.{self.frac}"


def propose(
    system: ir.IRSystem,
    tree: ast.System | None = None,
    *,
    horizon: int = HORIZON,
    params: Sequence[float] | None = None,
    inputs: dict[str, tuple[float, float]] | None = None,
    frac: int | None = None,
    precision: float = PRECISION,
    trace: bool = False,
) -> Proposal:
    """The smallest format that cannot overflow over ``horizon``: F by the rule (or
    ``frac``), W the fewest bits that hold every site's interval at that F."""
    values = [p.default for p in system.params] if params is None else list(params)
    if frac is None:
        bounds = [b for _, lo, hi in (system.host.ranges if system.host else ()) for b in (lo, hi)]
        bounds += [b for r in (inputs or {}).values() for b in r]
        vals = constants(system, values) + bounds
        f, need = smallest_frac(vals, precision)
        if f < 0:
            return Proposal(
                None,
                f"no F up to 52 holds {need!r} to {precision:g}",
                None,
                f"no F up to 52 holds the value {need!r} to within {precision:g} relatively",
            )
        rule = (
            f"F = {f}: the smallest F at which every constant, parameter and input bound "
            f"rounds to within {precision * 100:g} %"
            + (f" (the one needing it: {need!r})" if need is not None else "")
        )
    else:
        f, rule = frac, f"F = {frac}: given"
    res = analyse(system, tree, frac=f, horizon=horizon, params=values, inputs=inputs, trace=trace)
    span = (
        "over every horizon"
        if res.stable
        else f"over {horizon} {'samples' if res.host else 'steps'}"
    )
    if res.unbounded is not None:
        return Proposal(f, rule, None, f"no bound can be proved: {res.unbounded}", res)
    w = res.needed_width()
    assert w is not None
    if w > fixed.MAX_WIDTH:
        s = res.widest()
        where = f"{s.what} at {s.span} ({s.where}) needs {w} bits by {s.grew}" if s else ""
        grow = (
            ", and still grows at the horizon's end"
            if s and s.grew.split(",")[0] == res.last.split(",")[0]
            else ""
        )
        return Proposal(
            f,
            rule,
            None,
            f"no format of at most {fixed.MAX_WIDTH} bits can be proved {span}: {where}{grow}",
            res,
        )
    return Proposal(f, rule, w, None, res)


# ---------------------------------------------------------------- warnings


def warnings(res: Result, width: int | None) -> list[Diagnostic]:
    """The diagnostics of an analysis in the fixed domain: a site that can leave ``width``
    bits (when given), a product or quotient that always floors to 0 (or -2^-F), a
    constant that rounds to 0, a quotient whose divisor can be 0."""
    d = res.domain
    assert d.exact
    fmt = fixed.Format(width, d.frac) if width is not None else None
    out = []
    unit = "sample" if res.host else "step"
    for s in res.sites:
        if fmt is not None and (s.first_out is not None or s.unbounded is not None):
            when = s.first_out or s.unbounded
            if s.lo is None or s.hi is None:
                shown = "an unbounded interval"
            else:
                shown = f"[{_text(d, s.lo)}, {_text(d, s.hi)}]"
            guard = " (the guard then does not hold)" if s.where.startswith("the guard") else ""
            out.append(
                warning(
                    "W0501",
                    f"{s.what} can overflow {fmt.name}{guard}: it can reach {shown} "
                    f"(first out of range at {when})",
                    s.span,
                    f"in {s.where}; {fmt.range_text()}",
                )
            )
        if s.kind == "op" and s.op in ("*", "/") and s.nonzero_operands and not s.significant:
            out.append(
                warning(
                    "W0502",
                    f"{s.what} always floors to 0 or -2^-{d.frac} at F = {d.frac}: "
                    "it loses all its bits",
                    s.span,
                    f"in {s.where}; its magnitude stays below 2^-{d.frac} = "
                    f"{fixed.Format(d.frac + 2, d.frac).text(1)}",
                )
            )
        if s.kind in ("const", "param") and s.const and s.lo == s.hi == 0:
            out.append(
                warning(
                    "W0502",
                    f"{s.what} ({s.const!r}) rounds to 0 at F = {d.frac}: it loses all its bits",
                    s.span,
                    f"in {s.where}",
                )
            )
        if s.zero_divisor is not None and not s.where.startswith("the guard"):
            out.append(
                warning(
                    "W0503",
                    f"the divisor can be 0 (first at {s.zero_divisor}): a runtime error, "
                    "not an overflow",
                    s.span,
                    f"in {s.where}; the ranges are those of the runs that do not stop there",
                )
            )
    _ = unit
    # the instances of a composed model share their places: one warning each
    seen: dict[tuple[Span, str, str], Diagnostic] = {}
    for g in out:
        seen.setdefault((g.span, g.code, g.message), g)
    return sorted(seen.values(), key=lambda g: (g.span.file, g.span.line, g.span.col, g.code))


def _text(d: Fixed, r: int) -> str:
    return fixed.Format(max(r.bit_length(), (-r).bit_length()) + 2 + d.frac, d.frac).text(r)
