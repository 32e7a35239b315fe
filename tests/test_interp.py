"""Runtime errors: what they say, where they leave the state, and the ieee option.

Both engines are checked: the interpreter raises the detailed error itself; the compiled
code reports a code in ibuf and the runtime re-runs the step in the interpreter to say
the same thing.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from astbuild import binop, call, enz, membrane, name, num, prog, system, var

from penps import ast
from penps.diagnostics import Span
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.lower import lower
from penps.kernel import (
    DIVISION_KIND,
    DOMAIN_KIND,
    IB_ERROR,
    IB_ERROR_KIND,
    IB_ERROR_STEP,
    NONFINITE_KIND,
    draw_index,
    splitmix64,
)
from penps.runtime import System

ENGINES = ["interp", "jit"]


def one_program(production: ast.Expr, init: dict[str, float], span_line: int = 7) -> ast.System:
    decls = [var(n, v) for n, v in init.items()] + [var("out")]
    p = ast.Program(
        production,
        (ast.Target(1.0, "out", Span("model.penps", span_line, 9, span_line, 20)),),
        Span("model.penps", span_line, 9, span_line, 30),
    )
    m = membrane("cell", decls, [p], mode=ast.PARALLEL)
    return system(m)


def make(s: ast.System, engine: str, ieee: bool = False) -> System:
    return System(lower(s, "", "model.penps"), engine=engine, ieee=ieee)


@pytest.mark.parametrize("engine", ENGINES)
def test_division_by_zero_names_program_place_step_and_values(engine: str) -> None:
    # a counts down 2, 1, 0: the third step divides by zero
    s = system(
        membrane(
            "cell",
            [var("a", 2.0), var("b", 5.0), var("one", 1.0), var("out")],
            [
                ast.Program(
                    binop("/", "b", "a"),
                    (ast.Target(1.0, "out", Span("model.penps", 7, 9, 7, 20)),),
                    Span("model.penps", 7, 9, 7, 30),
                ),
                prog(binop("-", name("a"), num(1.0)), [(1, "a")]),
            ],
            mode=ast.PARALLEL,
        )
    )
    sysm = make(s, engine)
    sysm.step(2)
    assert sysm["a"] == 0.0
    before = sysm.state.copy()
    with pytest.raises(PenpsRuntimeError) as info:
        sysm.step(5)
    e = info.value
    text = str(e)
    assert text.startswith("model.penps:7:9: runtime error: division by zero")
    assert "program `cell program 1`" in text
    assert "at step 3" in text
    assert "b=0.0" in text and "a=0.0" in text
    assert e.kind == DIVISION_KIND and e.step == 3
    # the state is as at the start of the failing step
    np.testing.assert_array_equal(sysm.state, before)
    assert sysm.steps == 2
    assert int(sysm.ibuf[IB_ERROR]) == 1
    assert int(sysm.ibuf[IB_ERROR_STEP]) == 3
    assert int(sysm.ibuf[IB_ERROR_KIND]) == DIVISION_KIND


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize(
    ("func", "value", "kind", "fragment"),
    [
        ("log", -1.0, DOMAIN_KIND, "log of a non-positive value"),
        ("log", 0.0, DOMAIN_KIND, "log of a non-positive value"),
        ("sqrt", -4.0, DOMAIN_KIND, "sqrt of a negative value"),
        ("asin", 1.5, DOMAIN_KIND, "asin of a value outside [-1, 1]"),
        ("acos", -2.0, DOMAIN_KIND, "acos of a value outside [-1, 1]"),
        ("exp", 1000.0, NONFINITE_KIND, "the production value is inf"),
    ],
)
def test_domain_and_nonfinite_errors(
    engine: str, func: str, value: float, kind: int, fragment: str
) -> None:
    sysm = make(one_program(call(func, "x"), {"x": value}), engine)
    with pytest.raises(PenpsRuntimeError) as info:
        sysm.step()
    assert info.value.kind == kind
    assert fragment in str(info.value)
    assert f"x={value!r}" in str(info.value)
    assert sysm["x"] == value and sysm["out"] == 0.0


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize(
    ("a", "b", "kind"),
    [(0.0, -1.0, DIVISION_KIND), (-8.0, 1.0 / 3.0, DOMAIN_KIND), (-2.0, math.nan, DOMAIN_KIND)],
)
def test_power_errors(engine: str, a: float, b: float, kind: int) -> None:
    sysm = make(one_program(binop("^", "a", "b"), {"a": a, "b": 0.0}), engine)
    sysm["b"] = b  # set after reset: a nan initial value is itself an error
    with pytest.raises(PenpsRuntimeError) as info:
        sysm.step()
    assert info.value.kind == kind


@pytest.mark.parametrize("engine", ENGINES)
def test_power_with_integer_exponent_of_negative_base_is_fine(engine: str) -> None:
    sysm = make(one_program(binop("^", "a", "b"), {"a": -2.0, "b": 3.0}), engine)
    sysm.step()
    assert sysm["out"] == -8.0


@pytest.mark.parametrize("engine", ENGINES)
def test_intermediate_overflow_absorbed_is_not_an_error(engine: str) -> None:
    # 1 / exp(1000) = 1 / inf = 0: finite, so not an error (no check on exp itself)
    sysm = make(one_program(binop("/", num(1.0), call("exp", "x")), {"x": 1000.0}), engine)
    sysm.step()
    assert sysm["out"] == 0.0


@pytest.mark.parametrize("engine", ENGINES)
def test_ieee_lets_inf_and_nan_propagate(engine: str) -> None:
    s = one_program(binop("/", "b", "a"), {"a": 0.0, "b": 1.0})
    sysm = make(s, engine, ieee=True)
    sysm.step()
    assert sysm["out"] == math.inf
    s = one_program(call("sqrt", "x"), {"x": -1.0})
    sysm = make(s, engine, ieee=True)
    sysm.step()
    assert math.isnan(sysm["out"])


@pytest.mark.parametrize("engine", ENGINES)
def test_inactive_program_is_not_evaluated(engine: str) -> None:
    # the enzyme never exceeds min(x): the division by zero is never evaluated
    s = system(
        membrane(
            "m",
            [enz("e", 0.0), var("x", 0.0), var("y")],
            [prog(binop("/", num(1.0), "x"), [(1, "y")], "e")],
        )
    )
    sysm = make(s, engine)
    sysm.step(3)
    assert sysm["y"] == 0.0


@pytest.mark.parametrize("engine", ENGINES)
def test_error_restores_rng_state(engine: str) -> None:
    # a random membrane draws before the enzymatic membrane's program fails
    child = membrane(
        "r", [var("c0"), var("c1")], [prog(num(1), [(1, "c0")]), prog(num(1), [(1, "c1")])]
    )
    skin = membrane(
        "s",
        [enz("e", 5.0), var("x", 1.0), var("y")],
        [prog(call("log", binop("-", "x", num(1.0))), [(1, "y")], "e")],
        [child],
    )
    sysm = make(system(skin), engine)
    rng_before = int(sysm.ibuf[0])
    with pytest.raises(PenpsRuntimeError):
        sysm.step()
    assert int(sysm.ibuf[0]) == rng_before


def test_initial_value_error_names_the_declaration() -> None:
    decl = ast.VarDecl("x", ast.VAR, call("log", "k"), Span("model.penps", 3, 5, 3, 15))
    s = system(
        membrane("m", [decl], [prog("x", [(1, "x")])], mode=ast.PARALLEL), params=[("k", -1)]
    )
    for engine in ENGINES:
        with pytest.raises(PenpsRuntimeError) as info:
            make(s, engine)
        text = str(info.value)
        assert text.startswith("model.penps:3:5: runtime error: domain error")
        assert "initial value of `x`" in text and "k=-1.0" in text


def test_splitmix64_reference_values() -> None:
    # the published first outputs of splitmix64 seeded with 1234567
    state = 1234567
    outs = []
    for _ in range(3):
        state, z = splitmix64(state)
        outs.append(z)
    assert outs == [6457827717110365317, 3203168211198807973, 9817491932198370423]
    state, i = draw_index(0, 7)
    assert 0 <= i < 7
