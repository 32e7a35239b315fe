"""The functions of the expression language: names, arities and domains.

One table serves the checker (unknown function, wrong arity), the reference
interpreter (Python implementations) and the code generator (which emits calls to
same-named helpers in the generated module). The degree variants and cot/acot are
PeP's; the penps language accepts them too so that converted models stay readable.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass


class DomainError(ArithmeticError):
    """A value outside a function's domain, or a division by zero."""


@dataclass(frozen=True)
class Function:
    name: str
    min_args: int
    max_args: int | None  # None: any number >= min_args
    impl: Callable[..., float]
    domain: str = ""  # human description of the domain, for error messages

    def accepts(self, n: int) -> bool:
        return n >= self.min_args and (self.max_args is None or n <= self.max_args)

    def arity_text(self) -> str:
        if self.max_args is None:
            return f"{self.min_args} or more arguments"
        if self.min_args == self.max_args:
            return f"{self.min_args} argument{'s' if self.min_args != 1 else ''}"
        return f"{self.min_args} to {self.max_args} arguments"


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


FUNCTIONS: dict[str, Function] = {
    f.name: f
    for f in [
        Function("sin", 1, 1, math.sin),
        Function("cos", 1, 1, math.cos),
        Function("tan", 1, 1, _tan),
        Function("asin", 1, 1, _asin, "[-1, 1]"),
        Function("acos", 1, 1, _acos, "[-1, 1]"),
        Function("atan", 1, 1, math.atan),
        Function("atan2", 2, 2, math.atan2),
        Function("sinh", 1, 1, math.sinh),
        Function("cosh", 1, 1, math.cosh),
        Function("tanh", 1, 1, math.tanh),
        Function("exp", 1, 1, math.exp),
        Function("log", 1, 1, _log, "positive values"),
        Function("log10", 1, 1, _log10, "positive values"),
        Function("log2", 1, 1, _log2, "positive values"),
        Function("sqrt", 1, 1, _sqrt, "non-negative values"),
        Function("abs", 1, 1, abs),
        Function("sgn", 1, 1, _sgn),
        Function("min", 2, None, _min),
        Function("max", 2, None, _max),
        Function("floor", 1, 1, lambda x: float(math.floor(x))),
        Function("ceil", 1, 1, lambda x: float(math.ceil(x))),
        # PeP's extras
        Function("cot", 1, 1, _cot, "not a multiple of pi"),
        Function("acot", 1, 1, _acot),
        Function("sind", 1, 1, lambda x: math.sin(x * _DEG)),
        Function("cosd", 1, 1, lambda x: math.cos(x * _DEG)),
        Function("tand", 1, 1, lambda x: math.tan(x * _DEG)),
        Function("cotd", 1, 1, lambda x: _cot(x * _DEG), "not a multiple of 180"),
        Function("asind", 1, 1, lambda x: _asin(x) / _DEG, "[-1, 1]"),
        Function("acosd", 1, 1, lambda x: _acos(x) / _DEG, "[-1, 1]"),
        Function("atand", 1, 1, lambda x: math.atan(x) / _DEG),
        Function("acotd", 1, 1, lambda x: _acot(x) / _DEG),
        Function("atan2d", 2, 2, lambda y, x: math.atan2(y, x) / _DEG),
    ]
}
