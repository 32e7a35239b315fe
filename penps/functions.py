"""The functions of the expression language: one table that every back end reads.

Each :class:`Function` carries everything about one function: its name, arity and domain
(for the checker's messages), and one form per back end:

- ``python``: the reference implementation (the interpreter, constant folding), raising
  :class:`DomainError` outside the domain;
- ``ieee``: the IEEE result where ``python`` raises (overflow, inf/nan arguments, or an
  out-of-domain value in ieee mode), a numpy expression;
- ``numba``: a :class:`Code`, how the code generator writes it in the generated module;
- ``c``: a :class:`Code`, how the C back end (:mod:`penps.codegen.c`) writes it.

Adding a function is one entry of :data:`FUNCTIONS`; a new back end adds one field (a
:class:`Code` of its own) and reads it as the code generator reads ``numba``. The degree
variants and cot/acot are PeP's; the penps language accepts them too so that converted
models stay readable.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .diagnostics import PenpsError


class DomainError(PenpsError, ArithmeticError):
    """A value outside a function's domain, or a division by zero."""


@dataclass(frozen=True)
class Code:
    """How a generated back end writes one call, as templates over argument texts.

    Without ``error``, ``value`` is the call over ``{0}``, ``{1}``, ... (the argument
    expressions). With ``error`` (a function with a domain), the checked code binds
    ``operand`` (over the arguments) to a temporary ``{t}``, records a domain error where
    ``error`` (over ``{t}``) holds, and ``value`` (over ``{t}``) is the result; unchecked
    code writes ``value`` with ``operand`` in place of ``{t}``. ``temp``: bind ``operand`` to
    a temporary always (it is read more than once). ``fold``: an n-ary function written as a
    left fold of selects with this comparison (``acc = v if v <cmp> acc else acc``).
    Templates may use the generated module's constants ``_DEG`` and ``_HALF_PI``.
    """

    value: str = ""
    error: str = ""
    operand: str = "{0}"
    temp: bool = False
    fold: str = ""

    def reads_operand(self) -> bool:
        """Whether ``value`` is written over the temporary ``{t}`` rather than the arguments."""
        return bool(self.error) or self.temp


@dataclass(frozen=True)
class Function:
    name: str
    min_args: int
    max_args: int | None  # None: any number >= min_args
    python: Callable[..., float]
    numba: Code
    ieee: Callable[..., float] | None = None  # None: ``python`` never raises
    domain: str = ""  # human description of the domain, for error messages
    cheap: bool = False  # cheap enough to evaluate whether or not its program applies
    c: Code = Code()  # the C form (penps.codegen.c), over <math.h> and PENPS_DEG, PENPS_HALF_PI

    def accepts(self, n: int) -> bool:
        return n >= self.min_args and (self.max_args is None or n <= self.max_args)

    def arity_text(self) -> str:
        if self.max_args is None:
            return f"{self.min_args} or more arguments"
        if self.min_args == self.max_args:
            return f"{self.min_args} argument{'s' if self.min_args != 1 else ''}"
        return f"{self.min_args} to {self.max_args} arguments"


def _np(f: Callable[..., Any]) -> Callable[..., float]:
    """A numpy expression as an IEEE form: float64 arguments, no warnings."""

    def g(*xs: float) -> float:
        with np.errstate(all="ignore"):
            return float(f(*(np.float64(v) for v in xs)))

    return g


_DEG = math.pi / 180.0


def _log(x: float) -> float:
    if x <= 0.0:
        raise DomainError(f"log of a non-positive value ({x!r})")
    return math.log(x)


def _log10(x: float) -> float:
    if x <= 0.0:
        raise DomainError(f"log10 of a non-positive value ({x!r})")
    return math.log10(x)


def _log2(x: float) -> float:
    if x <= 0.0:
        raise DomainError(f"log2 of a non-positive value ({x!r})")
    return math.log2(x)


def _sqrt(x: float) -> float:
    if x < 0.0:
        raise DomainError(f"sqrt of a negative value ({x!r})")
    return math.sqrt(x)


def _asin(x: float) -> float:
    if not -1.0 <= x <= 1.0:
        raise DomainError(f"asin of a value outside [-1, 1] ({x!r})")
    return math.asin(x)


def _acos(x: float) -> float:
    if not -1.0 <= x <= 1.0:
        raise DomainError(f"acos of a value outside [-1, 1] ({x!r})")
    return math.acos(x)


def _sgn(x: float) -> float:
    return 1.0 if x > 0.0 else (-1.0 if x < 0.0 else 0.0)


def _tan(x: float) -> float:
    return math.tan(x)


def _cot(x: float) -> float:
    t = math.tan(x)
    if t == 0.0:
        raise DomainError(f"cot of a multiple of pi ({x!r})")
    return 1.0 / t


def _acot(x: float) -> float:
    # continuous branch, acot(0) = pi/2
    return math.pi / 2.0 - math.atan(x)


def _min(*xs: float) -> float:
    m = xs[0]
    for v in xs[1:]:
        if v < m:
            m = v
    return m


def _max(*xs: float) -> float:
    m = xs[0]
    for v in xs[1:]:
        if v > m:
            m = v
    return m


def _floor(x: float) -> float:
    # math.floor gives an int, which has no -0: the result keeps the sign of x, as IEEE's
    # floor does (floor(-0.0) = -0.0)
    return math.copysign(float(math.floor(x)), x)


def _ceil(x: float) -> float:
    return math.copysign(float(math.ceil(x)), x)  # ceil(-0.5) = -0.0, as IEEE says


_IN_UNIT = "not ({t} >= -1.0 and {t} <= 1.0)"
_IN_UNIT_C = "!({t} >= -1.0 && {t} <= 1.0)"

FUNCTIONS: dict[str, Function] = {
    f.name: f
    for f in [
        Function("sin", 1, 1, math.sin, Code("math.sin({0})"), _np(np.sin), c=Code("sin({0})")),
        Function("cos", 1, 1, math.cos, Code("math.cos({0})"), _np(np.cos), c=Code("cos({0})")),
        Function("tan", 1, 1, _tan, Code("math.tan({0})"), _np(np.tan), c=Code("tan({0})")),
        Function(
            "asin",
            1,
            1,
            _asin,
            Code("math.asin({t})", _IN_UNIT),
            _np(np.arcsin),
            "[-1, 1]",
            c=Code("asin({t})", _IN_UNIT_C),
        ),
        Function(
            "acos",
            1,
            1,
            _acos,
            Code("math.acos({t})", _IN_UNIT),
            _np(np.arccos),
            "[-1, 1]",
            c=Code("acos({t})", _IN_UNIT_C),
        ),
        Function(
            "atan", 1, 1, math.atan, Code("math.atan({0})"), _np(np.arctan), c=Code("atan({0})")
        ),
        Function(
            "atan2",
            2,
            2,
            math.atan2,
            Code("math.atan2({0}, {1})"),
            _np(np.arctan2),
            c=Code("atan2({0}, {1})"),
        ),
        Function(
            "sinh", 1, 1, math.sinh, Code("math.sinh({0})"), _np(np.sinh), c=Code("sinh({0})")
        ),
        Function(
            "cosh", 1, 1, math.cosh, Code("math.cosh({0})"), _np(np.cosh), c=Code("cosh({0})")
        ),
        Function(
            "tanh", 1, 1, math.tanh, Code("math.tanh({0})"), _np(np.tanh), c=Code("tanh({0})")
        ),
        Function("exp", 1, 1, math.exp, Code("math.exp({0})"), _np(np.exp), c=Code("exp({0})")),
        Function(
            "log",
            1,
            1,
            _log,
            Code("math.log({t})", "{t} <= 0.0"),
            _np(np.log),
            "positive values",
            c=Code("log({t})", "{t} <= 0.0"),
        ),
        Function(
            "log10",
            1,
            1,
            _log10,
            Code("math.log10({t})", "{t} <= 0.0"),
            _np(np.log10),
            "positive values",
            c=Code("log10({t})", "{t} <= 0.0"),
        ),
        Function(
            "log2",
            1,
            1,
            _log2,
            Code("math.log2({t})", "{t} <= 0.0"),
            _np(np.log2),
            "positive values",
            c=Code("log2({t})", "{t} <= 0.0"),
        ),
        Function(
            "sqrt",
            1,
            1,
            _sqrt,
            Code("math.sqrt({t})", "{t} < 0.0"),
            _np(np.sqrt),
            "non-negative values",
            c=Code("sqrt({t})", "{t} < 0.0"),
        ),
        Function("abs", 1, 1, abs, Code("abs({0})"), _np(np.abs), cheap=True, c=Code("fabs({0})")),
        Function(
            "sgn",
            1,
            1,
            _sgn,
            Code("(np.float64({t} > 0.0) - np.float64({t} < 0.0))", temp=True),
            cheap=True,
            c=Code("({t} > 0.0 ? 1.0 : ({t} < 0.0 ? -1.0 : 0.0))", temp=True),
        ),
        Function("min", 2, None, _min, Code(fold="<"), cheap=True, c=Code(fold="<")),
        Function("max", 2, None, _max, Code(fold=">"), cheap=True, c=Code(fold=">")),
        Function(
            "floor",
            1,
            1,
            _floor,
            Code("np.floor({0})"),
            _np(np.floor),
            cheap=True,
            c=Code("floor({0})"),
        ),
        Function(
            "ceil", 1, 1, _ceil, Code("np.ceil({0})"), _np(np.ceil), cheap=True, c=Code("ceil({0})")
        ),
        # PeP's extras
        Function(
            "cot",
            1,
            1,
            _cot,
            Code("(1.0 / {t})", "{t} == 0.0", "math.tan({0})"),
            _np(lambda x: 1.0 / np.tan(x)),
            "not a multiple of pi",
            c=Code("(1.0 / {t})", "{t} == 0.0", "tan({0})"),
        ),
        Function(
            "acot",
            1,
            1,
            _acot,
            Code("(_HALF_PI - math.atan({0}))"),
            _np(lambda x: math.pi / 2.0 - np.arctan(x)),
            c=Code("(PENPS_HALF_PI - atan({0}))"),
        ),
        Function(
            "sind",
            1,
            1,
            lambda x: math.sin(x * _DEG),
            Code("math.sin(({0}) * _DEG)"),
            _np(lambda x: np.sin(x * _DEG)),
            c=Code("sin(({0}) * PENPS_DEG)"),
        ),
        Function(
            "cosd",
            1,
            1,
            lambda x: math.cos(x * _DEG),
            Code("math.cos(({0}) * _DEG)"),
            _np(lambda x: np.cos(x * _DEG)),
            c=Code("cos(({0}) * PENPS_DEG)"),
        ),
        Function(
            "tand",
            1,
            1,
            lambda x: math.tan(x * _DEG),
            Code("math.tan(({0}) * _DEG)"),
            _np(lambda x: np.tan(x * _DEG)),
            c=Code("tan(({0}) * PENPS_DEG)"),
        ),
        Function(
            "cotd",
            1,
            1,
            lambda x: _cot(x * _DEG),
            Code("(1.0 / {t})", "{t} == 0.0", "math.tan(({0}) * _DEG)"),
            _np(lambda x: 1.0 / np.tan(x * _DEG)),
            "not a multiple of 180",
            c=Code("(1.0 / {t})", "{t} == 0.0", "tan(({0}) * PENPS_DEG)"),
        ),
        Function(
            "asind",
            1,
            1,
            lambda x: _asin(x) / _DEG,
            Code("(math.asin({t}) / _DEG)", _IN_UNIT),
            _np(lambda x: np.arcsin(x) / _DEG),
            "[-1, 1]",
            c=Code("(asin({t}) / PENPS_DEG)", _IN_UNIT_C),
        ),
        Function(
            "acosd",
            1,
            1,
            lambda x: _acos(x) / _DEG,
            Code("(math.acos({t}) / _DEG)", _IN_UNIT),
            _np(lambda x: np.arccos(x) / _DEG),
            "[-1, 1]",
            c=Code("(acos({t}) / PENPS_DEG)", _IN_UNIT_C),
        ),
        Function(
            "atand",
            1,
            1,
            lambda x: math.atan(x) / _DEG,
            Code("(math.atan({0}) / _DEG)"),
            _np(lambda x: np.arctan(x) / _DEG),
            c=Code("(atan({0}) / PENPS_DEG)"),
        ),
        Function(
            "acotd",
            1,
            1,
            lambda x: _acot(x) / _DEG,
            Code("((_HALF_PI - math.atan({0})) / _DEG)"),
            _np(lambda x: (math.pi / 2.0 - np.arctan(x)) / _DEG),
            c=Code("((PENPS_HALF_PI - atan({0})) / PENPS_DEG)"),
        ),
        Function(
            "atan2d",
            2,
            2,
            lambda y, x: math.atan2(y, x) / _DEG,
            Code("(math.atan2({0}, {1}) / _DEG)"),
            _np(lambda y, x: np.arctan2(y, x) / _DEG),
            c=Code("(atan2({0}, {1}) / PENPS_DEG)"),
        ),
    ]
}
