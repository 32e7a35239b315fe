"""The one table of functions: every back end's form agrees with the reference form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from penps.functions import FUNCTIONS, DomainError, Function

# the constants the generated module defines for the templates
_SCOPE = {"math": math, "np": np, "_DEG": math.pi / 180.0, "_HALF_PI": math.pi / 2.0}

_POINTS = [-1.5, -1.0, -0.3, 0.0, 0.25, 0.5, 1.0, 2.0, 90.0, 180.0]


def _numba_value(f: Function, args: tuple[float, ...]) -> tuple[float, bool]:
    """The numba form's value and whether its checked code records a domain error, run as
    plain Python on ``args``."""
    code = f.numba
    names = [f"a{i}" for i in range(len(args))]
    scope = dict(_SCOPE, **dict(zip(names, args, strict=True)))
    if code.fold:
        acc = args[0]
        for v in args[1:]:
            acc = v if eval(f"v {code.fold} acc", {}, {"v": v, "acc": acc}) else acc
        return acc, False
    if not code.reads_operand():
        return float(eval(code.value.format(*names), scope)), False
    scope["t"] = eval(code.operand.format(*names), scope)
    failed = bool(code.error) and bool(eval(code.error.format(t="t"), scope))
    if failed:
        return math.nan, True
    return float(eval(code.value.format(t="t"), scope)), False


def _arg_tuples(f: Function) -> list[tuple[float, ...]]:
    n = f.min_args if f.max_args is not None else 3
    if n == 1:
        return [(x,) for x in _POINTS]
    return [(x, y) + (0.7,) * (n - 2) for x in _POINTS[::2] for y in _POINTS[1::3]]


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_numba_form_agrees_with_python_form(name: str) -> None:
    f = FUNCTIONS[name]
    for args in _arg_tuples(f):
        try:
            expected: float | None = float(f.python(*args))
        except DomainError:
            expected = None
        value, failed = _numba_value(f, args)
        if expected is None:
            assert failed, f"{name}{args}: the compiled check misses a domain error"
        else:
            assert not failed, f"{name}{args}: the compiled check refuses a valid argument"
            assert value == pytest.approx(expected, rel=1e-15, abs=1e-300), (name, args)


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_ieee_form_where_the_python_form_raises(name: str) -> None:
    f = FUNCTIONS[name]
    if f.min_args != 1 or f.max_args != 1:
        return
    for x in (math.inf, -math.inf, math.nan, 1e308 * 10.0):
        try:
            f.python(x)
        except (DomainError, OverflowError, ValueError):
            assert f.ieee is not None, f"{name}({x}) raises and has no IEEE form"
            assert isinstance(f.ieee(x), float)


def test_every_domain_has_a_compiled_check() -> None:
    for f in FUNCTIONS.values():
        if f.domain:
            assert f.numba.error, f"{f.name} has a domain but its compiled form checks nothing"
            assert f.ieee is not None, f"{f.name} has a domain but no IEEE form"
