"""Fixed-point numbers: the format ``fixed:W.F`` and its exact arithmetic on Python integers.

``docs/semantics.md`` ("Fixed point") is the normative text; this module is the reference
for every fixed-point engine. A value is ``r * 2^-F`` for a raw integer ``r`` of W bits in
two's complement. The buffers of the kernel contract keep values as doubles (exact for
``W <= 53``); inside a step every engine computes on raw integers.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from decimal import ROUND_HALF_EVEN, Decimal, localcontext
from fractions import Fraction
from typing import Any

from . import ir
from .diagnostics import PenpsError, Span

#: the widest format: the kernel contract's doubles hold every raw value of 53 bits exactly
MAX_WIDTH = 53
#: the largest whole exponent of ``^`` in fixed point (repeated products)
MAX_POWER = 64

#: the functions with a fixed-point form: exact ones, and tanh by its table (:func:`tanh`);
#: every other one is refused
EXACT_FUNCTIONS = ("abs", "sgn", "min", "max", "floor", "ceil", "tanh")
#: tanh's table: tanh at the multiples of 2^-TANH_BITS in [0, TANH_END]
TANH_BITS = 6
TANH_END = 8

DIVISION_KIND = 1  # the kernel's kinds (penps.kernel), repeated to keep this module a leaf
OVERFLOW_KIND = 4


class NumberError(PenpsError):
    """A bad ``--number``, or a model that cannot run in the format asked for."""


class Fault(Exception):
    """A runtime fault inside a fixed-point evaluation (kind, detail)."""

    def __init__(self, kind: int, detail: str):
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


@dataclass(frozen=True)
class Format:
    """``fixed:W.F``: W bits in two's complement, F of them after the binary point."""

    width: int
    frac: int

    @property
    def name(self) -> str:
        return f"fixed:{self.width}.{self.frac}"

    @property
    def lo(self) -> int:
        return -(1 << (self.width - 1))

    @property
    def hi(self) -> int:
        return (1 << (self.width - 1)) - 1

    @property
    def one(self) -> int:
        return 1 << self.frac

    def fits(self, r: int) -> bool:
        return self.lo <= r <= self.hi

    def range_text(self) -> str:
        return f"{self.name}: {self.text(self.lo)} .. {self.text(self.hi)}"

    def round(self, v: float) -> int | None:
        """``v`` rounded into the format (nearest, ties to even), None if it does not fit."""
        if not math.isfinite(v):
            return None
        r = round(Fraction(v) * self.one)  # Fraction rounds half to even
        return r if self.fits(r) else None

    def raw(self, v: float) -> int:
        """The raw value of a double that is a value of the format (as the buffers hold)."""
        r = self.round(v)
        if r is None:
            raise Fault(OVERFLOW_KIND, f"{v!r} is outside {self.range_text()}")
        return r

    def value(self, r: int) -> float:
        """The double of raw value ``r`` (exact)."""
        return math.ldexp(float(r), -self.frac)

    def text(self, r: int) -> str:
        """The exact decimal of raw value ``r``: at most F digits after the point, trailing
        zeros dropped, a whole number without a point."""
        sign = "-" if r < 0 else ""
        a = -r if r < 0 else r
        whole, rest = divmod(a, self.one)
        if rest == 0:
            return f"{sign}{whole}"
        digits = str(rest * 5**self.frac).rjust(self.frac, "0").rstrip("0")
        return f"{sign}{whole}.{digits}"

    def check(self, r: int, what: str) -> int:
        if self.lo <= r <= self.hi:
            return r
        raise Fault(OVERFLOW_KIND, f"{what} = {self.text(r)} is outside {self.range_text()}")


_SPEC = re.compile(r"fixed:([0-9]+)\.([0-9]+)")


def parse_number(text: str | None) -> Format | None:
    """``"float"`` (or None) -> None; ``"fixed:W.F"`` -> its Format. Raises NumberError
    (one line) for anything else."""
    if text is None or text == "float":
        return None
    m = _SPEC.fullmatch(text)
    if m is None:
        raise NumberError(f"--number {text}: expected `float` or `fixed:W.F` (e.g. fixed:32.16)")
    w, f = int(m.group(1)), int(m.group(2))
    if not 2 <= w <= MAX_WIDTH:
        raise NumberError(
            f"--number {text}: W = {w} is outside 2..{MAX_WIDTH} (the kernel's doubles hold "
            f"at most {MAX_WIDTH}-bit values exactly)"
        )
    if f >= w:
        raise NumberError(f"--number {text}: F = {f} must be below W = {w}")
    return Format(w, f)


# ---------------------------------------------------------------- checking a model


def _walk(e: ir.IExpr) -> list[ir.IExpr]:
    out = [e]
    if isinstance(e, ir.Neg):
        out += _walk(e.operand)
    elif isinstance(e, ir.Bin):  # the exponent of `^` is a count, not a value
        out += _walk(e.left) + ([] if e.op == "^" else _walk(e.right))
    elif isinstance(e, ir.Fn):
        for a in e.args:
            out += _walk(a)
    return out


def _problem(e: ir.IExpr, fmt: Format) -> str | None:
    for n in _walk(e):
        if isinstance(n, ir.Const) and fmt.round(n.value) is None:
            return f"the constant {n.value!r} does not fit {fmt.range_text()}"
        if isinstance(n, ir.Fn) and n.func not in EXACT_FUNCTIONS:
            return (
                f"`{n.func}` cannot be computed exactly in fixed point (refused with "
                f"--number {fmt.name}; exact: {', '.join(EXACT_FUNCTIONS)})"
            )
        if isinstance(n, ir.Bin) and n.op == "^" and power_exponent(n) is None:
            return (
                f"`^` needs a constant whole exponent 0..{MAX_POWER} in fixed point "
                f"(--number {fmt.name})"
            )
    return None


def power_exponent(e: ir.Bin) -> int | None:
    r = e.right
    if isinstance(r, ir.Const) and r.value == int(r.value) and 0 <= r.value <= MAX_POWER:
        return int(r.value)
    return None


def check_system(system: ir.IRSystem, fmt: Format) -> None:
    """Raise NumberError (one line, with its place) if ``system`` cannot run in ``fmt``: a
    refused function or exponent, or a constant out of range."""

    def fail(problem: str, span: Span | None, where: str) -> None:
        place = f"{span}: " if span is not None and span.line > 0 else f"{system.file}: "
        raise NumberError(f"{place}{problem}, in {where}")

    for s, e in zip(system.slots, system.init, strict=True):
        problem = _problem(e, fmt)
        if problem:
            fail(problem, s.span, f"the initial value of `{s.name}`")
    for p in system.programs:
        for e in (p.production,) if p.guard is None else (p.production, p.guard):
            problem = _problem(e, fmt)
            if problem:
                fail(problem, p.span, f"program `{p.label}`")
    if system.host is not None and system.host.until is not None:
        problem = _problem(system.host.until, fmt)
        if problem:
            fail(problem, None, "the halting condition")


# ---------------------------------------------------------------- shares


def coefficient(c: float) -> Fraction:
    """A target's coefficient as the exact rational of its shortest decimal (1.1 -> 11/10)."""
    return Fraction(repr(float(c)))


def share_fractions(coefficients: Sequence[float]) -> tuple[tuple[int, int], ...]:
    """(numerator, denominator) of ``c_i / C`` for every target but the last (reduced)."""
    cs = [coefficient(c) for c in coefficients]
    total = sum(cs, Fraction(0))
    out = []
    for c in cs[:-1]:
        w = c / total
        out.append((w.numerator, w.denominator))
    return tuple(out)


def shares(value: int, fractions: Sequence[tuple[int, int]]) -> list[int]:
    """The raw shares of a production ``value`` among n = len(fractions) + 1 targets: floor
    of ``value * c_i / C`` for the first n - 1, the rest to the last (they add up exactly)."""
    out = [(value * num) // den for num, den in fractions]
    out.append(value - sum(out))
    return out


# ---------------------------------------------------------------- evaluation


@functools.lru_cache(maxsize=64)
def tanh_table(frac: int) -> tuple[int, ...]:
    """``T[i]``: tanh(i / 2^TANH_BITS) * 2^frac rounded to the nearest integer (ties cannot
    occur), for i = 0 .. TANH_END * 2^TANH_BITS; computed in 60-digit decimal arithmetic, so
    the table is the same everywhere (no C library involved)."""
    out = []
    with localcontext() as ctx:
        ctx.prec = 60
        scale = Decimal(2) ** frac
        for i in range(TANH_END * (1 << TANH_BITS) + 1):
            e = (Decimal(2 * i) / Decimal(1 << TANH_BITS)).exp()
            t = (e - 1) / (e + 1) * scale
            out.append(int(t.quantize(Decimal(1), rounding=ROUND_HALF_EVEN)))
    return tuple(out)


def tanh(a: int, fmt: Format) -> int:
    """Fixed-point tanh of raw ``a``: the table at ``|a|``'s cell, linearly interpolated with
    the product rounded down, the sign of ``a``; ``tanh(TANH_END)`` beyond the table."""
    table = tanh_table(fmt.frac)
    m = -a if a < 0 else a
    t = m << TANH_BITS
    i = t >> fmt.frac
    if i >= len(table) - 1:
        y = table[-1]
    else:
        y = table[i] + (((table[i + 1] - table[i]) * (t - (i << fmt.frac))) >> fmt.frac)
    return fmt.check(-y if a < 0 else y, f"tanh({fmt.text(a)})")


def multiply(a: int, b: int, fmt: Format) -> int:
    return fmt.check((a * b) >> fmt.frac, f"{fmt.text(a)} * {fmt.text(b)}")


def divide(a: int, b: int, fmt: Format) -> int:
    if b == 0:
        raise Fault(DIVISION_KIND, f"division by zero ({fmt.text(a)} / 0)")
    return fmt.check((a << fmt.frac) // b, f"{fmt.text(a)} / {fmt.text(b)}")


def evaluate(e: ir.IExpr, x: Sequence[int], p: Sequence[int], fmt: Format) -> int:
    """An IR expression on raw values: state ``x``, parameters ``p``; raises Fault."""
    if isinstance(e, ir.Const):
        r = fmt.round(e.value)
        if r is None:  # check_system refuses it first
            raise Fault(OVERFLOW_KIND, f"the constant {e.value!r} is outside {fmt.range_text()}")
        return r
    if isinstance(e, ir.Ref):
        return x[e.slot]
    if isinstance(e, ir.ParamRef):
        return p[e.index]
    if isinstance(e, ir.Neg):
        a = evaluate(e.operand, x, p, fmt)
        return fmt.check(-a, f"-({fmt.text(a)})")
    if isinstance(e, ir.Bin):
        if e.op == "^":
            n = power_exponent(e)
            if n is None:
                raise ValueError("a fixed-point `^` with a non-constant exponent")
            a = evaluate(e.left, x, p, fmt)
            if n == 0:
                return fmt.check(fmt.one, f"{fmt.text(a)} ^ 0")
            acc = a
            for _ in range(n - 1):
                acc = multiply(acc, a, fmt)
            return acc
        a = evaluate(e.left, x, p, fmt)
        b = evaluate(e.right, x, p, fmt)
        op = e.op
        if op == "+":
            return fmt.check(a + b, f"{fmt.text(a)} + {fmt.text(b)}")
        if op == "-":
            return fmt.check(a - b, f"{fmt.text(a)} - {fmt.text(b)}")
        if op == "*":
            return multiply(a, b, fmt)
        if op == "/":
            return divide(a, b, fmt)
        truth = {
            "<": a < b,
            "<=": a <= b,
            ">": a > b,
            ">=": a >= b,
            "==": a == b,
            "!=": a != b,
        }[op]
        return fmt.check(fmt.one, "a true comparison (1)") if truth else 0
    if isinstance(e, ir.Fn):
        args = [evaluate(a, x, p, fmt) for a in e.args]
        f = e.func
        if f == "min":
            acc = args[0]
            for v in args[1:]:
                acc = v if v < acc else acc
            return acc
        if f == "max":
            acc = args[0]
            for v in args[1:]:
                acc = v if v > acc else acc
            return acc
        a = args[0]
        if f == "abs":
            return fmt.check(abs(a), f"abs({fmt.text(a)})")
        if f == "sgn":
            return (
                fmt.check(fmt.one, f"sgn({fmt.text(a)})") if a > 0 else (-fmt.one if a < 0 else 0)
            )
        if f == "floor":
            return (a >> fmt.frac) << fmt.frac
        if f == "ceil":
            return fmt.check(((a + fmt.one - 1) >> fmt.frac) << fmt.frac, f"ceil({fmt.text(a)})")
        if f == "tanh":
            return tanh(a, fmt)
        raise ValueError(f"`{f}` has no fixed-point form")
    raise TypeError(f"not an IR expression: {e!r}")


def guard(e: ir.IExpr, x: Sequence[Any], p: Sequence[Any], fmt: Format) -> bool:
    """Whether a guard holds: its value is not 0; a fault in it makes it not hold."""
    try:
        return evaluate(e, x, p, fmt) != 0
    except Fault:
        return False
