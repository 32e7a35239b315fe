"""E0006, fast: an expression nested too deeply is refused by the fast parser itself (the
same diagnostic the full parser gives), and one of more than MAX_EXPR_OPERATORS operators
before the text is even tokenised (a 12 MB sum of 3M terms used to take minutes)."""

from __future__ import annotations

import time

import pytest

from penps.diagnostics import CompileError
from penps.frontend.fast import _fast_parse
from penps.frontend.grammar import _OPERATOR, MAX_EXPR_DEPTH, MAX_EXPR_OPERATORS
from penps.frontend.syntax import parse, recovering_parse


def _model(expr: str, init: str = "1") -> str:
    return f"system B {{\n  membrane m {{ var x = {init}, y = 0;\n    {expr} -> 1|y;\n  }}\n}}\n"


def _diagnostics(call, text: str) -> list[str]:
    with pytest.raises(CompileError) as e:
        call(text, "b.penps")
    return [f"{d.span} {d.code} {d.message} {d.notes}" for d in e.value.diagnostics]


def _balanced(n: int) -> str:
    """A sum of n terms x, parenthesised as a balanced tree (about log2 n deep)."""
    return "x" if n == 1 else f"({_balanced(n // 2)} + {_balanced(n - n // 2)})"


def test_a_huge_sum_is_refused_in_moments() -> None:
    text = _model(" + ".join(["x"] * 3_000_000))  # 12 MB, 3M terms
    t0 = time.process_time()
    (line,) = _diagnostics(parse, text)
    assert time.process_time() - t0 < 5  # tokenised and parsed: minutes
    assert line.startswith("b.penps:3:5 E0006 this expression has 2999999 operators or more")


@pytest.mark.parametrize(
    "expr, init",
    [
        (" + ".join(["x"] * 400), "1"),
        ("(" + " * ".join(["x"] * 200) + ") + 1", "1"),
        ("-" * 160 + "x", "1"),
        ("x", " + ".join(["2"] * 300)),
        ("min(x, " + " - ".join(["x"] * 170) + ")", "1"),
    ],
    ids=["sum", "parenthesised", "unary", "initial value", "argument"],
)
def test_the_fast_parser_refuses_too_deep_as_the_full_parser_does(expr: str, init: str) -> None:
    text = _model(expr, init)
    fast = _diagnostics(_fast_parse, text)
    assert fast == _diagnostics(recovering_parse, text) == _diagnostics(parse, text)
    assert len(fast) == 1 and " E0006 this expression is nested " in fast[0]


def test_deep_but_few_operators_and_many_but_shallow() -> None:
    ok = _balanced(MAX_EXPR_OPERATORS)  # MAX - 1 operators, 15 deep
    assert parse(_model(ok), "b.penps").skin.programs
    (line,) = _diagnostics(parse, _model(_balanced(MAX_EXPR_OPERATORS + 2)))
    assert f"has {MAX_EXPR_OPERATORS + 1} operators or more" in line
    assert f"nests at most {MAX_EXPR_DEPTH} levels deep" in line


def test_the_operator_count_never_counts_what_is_not_one() -> None:
    assert _OPERATOR.findall("1e-5 + 2E+3 * a -> 1|b") == ["+", "*"]
    assert _OPERATOR.findall("x^2 - y / z % w") == ["^", "-", "/", "%"]
