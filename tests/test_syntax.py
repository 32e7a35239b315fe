"""Parser tests: examples, spans, precedence, numbers, comments, syntax-error placement."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from exprshape import bracketed
from hypothesis import given, settings
from hypothesis import strategies as st

from penps import ast
from penps.diagnostics import CompileError, Span
from penps.frontend.syntax import KEYWORDS, get_parser, parse, parse_file
from penps.pipeline import front

EXAMPLES = sorted((Path(__file__).parent.parent / "models" / "examples").glob("*.penps"))


def expr(text: str) -> ast.Expr:
    """The production function of a one-program system."""
    src = f"system S {{ param p = 1; membrane m {{ var a, b, c; {text} -> 1|a; }} }}"
    return parse(src, "e.penps").skin.programs[0].production


def show(e: ast.Expr) -> str:
    """A fully parenthesised rendering, to compare tree shapes."""
    return bracketed(e)


def errors(text: str) -> list[str]:
    with pytest.raises(CompileError) as info:
        parse(text, "t.penps")
    return [f"{d.span.line}:{d.span.col} {d.code} {d.message}" for d in info.value.diagnostics]


# ---------------------------------------------------------------- examples


def test_at_least_four_examples() -> None:
    names = {p.name for p in EXAMPLES}
    assert {
        "plain_nps.penps",
        "pavel_buiu.penps",
        "host_interface.penps",
        "random_choice.penps",
    } <= names


@pytest.mark.parametrize("path", EXAMPLES, ids=lambda p: p.name)
def test_example_parses_and_checks_clean(path: Path) -> None:
    system, text = parse_file(path)
    assert text.startswith("#"), "every example starts with a header comment"
    assert system.comments and system.comments[0].span.line == 1
    # families are expanded before the checks (the 2^16 grid at a small size here; at its
    # full size in test_expand, marked slow)
    small = {"N": 4.0} if path.name == "grid_diffusion.penps" else None
    assert front(text, str(path), "penps", small).diagnostics == []  # (uses are relative)


def test_pavel_buiu_structure() -> None:
    system, _ = parse_file(next(p for p in EXAMPLES if p.name == "pavel_buiu.penps"))
    m1 = system.skin
    assert m1.name == "m1" and [c.name for c in m1.children] == ["m2", "m3"]
    inits = {d.name: d.init for m in ast.membranes(system) for d in m.decls}
    values = {n: e.value for n, e in inits.items() if isinstance(e, ast.Num)}
    assert values == {
        "x_1_1": 2, "x_2_1": 3, "x_3_1": 4, "e_1_1": 4, "e_2_1": 1,
        "x_1_2": 3, "x_2_2": 2, "e_1_2": 5, "x_1_3": 2, "x_2_3": 4, "x_3_3": 1,
    }  # fmt: skip
    assert [d.kind for d in m1.decls] == ["var"] * 3 + ["enzyme"] * 2
    p1 = m1.programs[0]
    assert p1.enzyme is not None and p1.enzyme.name == "e_1_1"
    assert [(t.coef, t.name) for t in p1.targets] == [(1, "x_2_1"), (1, "x_3_1"), (1, "x_1_2")]
    assert m1.children[1].mode == ast.AUTO


# ---------------------------------------------------------------- spans

SPAN_SRC = """\
system S {
    param k = 2;
    membrane m1 {
        var x = 1, y;
        enzyme e = 4;
        k*x + y [e ->] 1|x + 2.5|y;
    }
    host { input x; output y; run until e > 0 max 10; }
}
"""


def test_spans() -> None:
    s = parse(SPAN_SRC, "s.penps")
    f = "s.penps"
    assert s.span == Span(f, 1, 1, 9, 2)
    assert s.params[0].span == Span(f, 2, 11, 2, 16)
    m1 = s.skin
    assert m1.name_span == Span(f, 3, 14, 3, 16)
    assert m1.span == Span(f, 3, 5, 7, 6)
    x, y, e = m1.decls
    assert x.span == Span(f, 4, 13, 4, 18) and x.init.span == Span(f, 4, 17, 4, 18)
    assert y.span == Span(f, 4, 20, 4, 21) and isinstance(y.init, ast.Num) and y.init.value == 0
    assert e.kind == ast.ENZYME
    prog = m1.programs[0]
    assert prog.span == Span(f, 6, 9, 6, 35)
    assert prog.production.span == Span(f, 6, 9, 6, 16)
    assert prog.enzyme == ast.Name(Span(f, 6, 18, 6, 19), "e")
    t1, t2 = prog.targets
    assert t1.span == Span(f, 6, 24, 6, 27)
    assert t2.coef == 2.5 and t2.coef_span == Span(f, 6, 30, 6, 33)
    assert t2.name_span == Span(f, 6, 34, 6, 35)
    host = s.host
    assert host is not None
    assert host.inputs == (ast.Name(Span(f, 8, 18, 8, 19), "x"),)
    assert host.steps == 10 and host.steps_span == Span(f, 8, 51, 8, 53)
    assert host.until is not None and host.until.span == Span(f, 8, 41, 8, 46)


def test_call_span_and_max_as_function() -> None:
    e = expr("max(a, b) + min(a, b, c)")
    assert isinstance(e, ast.Binary) and isinstance(e.left, ast.Call)
    assert e.left.func == "max" and len(e.left.args) == 2
    assert e.left.func_span.end_col - e.left.func_span.col == 3
    assert isinstance(e.right, ast.Call) and len(e.right.args) == 3
    call = expr("sin()")
    assert isinstance(call, ast.Call) and call.args == ()


# ---------------------------------------------------------------- precedence


@pytest.mark.parametrize(
    "src, shape",
    [
        ("2^3^2", "(2.0 ^ (3.0 ^ 2.0))"),
        ("-2^2", "(-(2.0 ^ 2.0))"),
        ("2^-1", "(2.0 ^ (-1.0))"),
        ("a-b-c", "((a - b) - c)"),
        ("a/b/c", "((a / b) / c)"),
        ("a+b*c", "(a + (b * c))"),
        ("(a+b)*c", "((a + b) * c)"),
        ("-a*b", "((-a) * b)"),
        ("a < b + 1", "(a < (b + 1.0))"),
        ("a == b*2", "(a == (b * 2.0))"),
        ("(a < b) < c", "((a < b) < c)"),
        ("--a", "(-(-a))"),
        ("a^b*c", "((a ^ b) * c)"),
        ("p*sin(a)^2", "(p * (sin(a) ^ 2.0))"),
    ],
)
def test_precedence(src: str, shape: str) -> None:
    assert show(expr(src)) == shape


@pytest.mark.parametrize("op", ["<", "<=", ">", ">=", "==", "!="])
def test_comparison_is_not_associative(op: str) -> None:
    msgs = errors(f"system S {{ membrane m {{ var a, b, c; a {op} b {op} c -> 1|a; }} }}")
    assert len(msgs) == 1 and "cannot be chained" in msgs[0]


@pytest.mark.parametrize(
    "src, value",
    [("2", 2.0), ("2.5", 2.5), (".5", 0.5), ("1e-3", 1e-3), ("2.5E+4", 2.5e4), ("3.", 3.0)],
)
def test_numbers(src: str, value: float) -> None:
    e = expr(src)
    assert isinstance(e, ast.Num) and e.value == value and isinstance(e.value, float)


def test_negative_param_and_coefficients() -> None:
    s = parse("system S { param k = -1.5; membrane m { var a; a -> 2|a + .5|a; } }", "n")
    assert s.params[0].value == -1.5
    assert [t.coef for t in s.skin.programs[0].targets] == [2.0, 0.5]


# ---------------------------------------------------------------- structure


def test_modes_global_and_host() -> None:
    s = parse(
        """system S { membrane a parallel { var x; global x -> 1|y;
             membrane b random { var y; y -> 1|y; } }
           host { input x; output y; restore x, y; run 7; } }""",
        "h",
    )
    assert s.skin.mode == ast.PARALLEL and s.skin.children[0].mode == ast.RANDOM
    assert s.skin.programs[0].nonlocal_
    assert s.skin.children[0].programs[0].nonlocal_ is False
    host = s.host
    assert host is not None and host.steps == 7 and host.until is None
    assert [n.name for n in host.restore] == ["x", "y"]


def test_comments_anywhere() -> None:
    src = (
        "# head\nsystem S { // after brace\n membrane m # mid\n { var x # in decl\n"
        " = 1; x // before arrow\n -> 1|x; } } # tail"
    )
    s = parse(src, "c")
    assert [c.text for c in s.comments] == [
        "# head",
        "// after brace",
        "# mid",
        "# in decl",
        "// before arrow",
        "# tail",
    ]
    assert s.comments[1].span == Span("c", 2, 12, 2, 26)
    assert s.skin.decls[0].name == "x"


@pytest.mark.parametrize("kw", sorted(KEYWORDS - {"max"}))
def test_keywords_are_reserved(kw: str) -> None:
    msgs = errors(f"system S {{ membrane m {{ var {kw} = 1; }} }}")
    assert msgs[0].startswith("1:29 E0004") and f"`{kw}`" in msgs[0]


# ---------------------------------------------------------------- syntax errors


def test_missing_brace_at_end_points_after_previous_token() -> None:
    src = "system S {\n    membrane m {\n        var x;\n        x -> 1|x;\n    }\n\n\n"
    msgs = errors(src)
    assert msgs == ["5:6 E0003 expected `}` to close system `S` (opened at 1:1)"]


def test_missing_brace_names_inner_membrane() -> None:
    src = "system S {\n  membrane m1 {\n    membrane m2 {\n      var x;\n      x -> 1|x;\n"
    with pytest.raises(CompileError) as info:
        parse(src, "t")
    (d,) = info.value.diagnostics
    assert (d.span.line, d.span.col) == (5, 16)
    assert d.message == "expected `}` to close membrane `m2` (opened at 3:5)"
    assert d.notes == (
        "also unclosed: membrane `m1` (opened at 2:3)",
        "also unclosed: system `S` (opened at 1:1)",
    )


def test_missing_semicolon_points_after_previous_token() -> None:
    src = "system S {\n  membrane m {\n    var x = 1\n    x -> 1|x\n  }\n}\n"
    assert errors(src) == [
        "3:14 E0002 expected `;` after the variable declaration",
        "4:13 E0002 expected `;` after the program",
    ]


def test_several_syntax_errors_are_all_reported() -> None:
    src = """system S {
    membrane m {
        var x = ;
        var y = 1;
        x + * 2 -> 1|y;
        y -> 1|y;
        var z = 2 @;
    }
}
"""
    msgs = errors(src)
    assert [m.split(" ")[0] for m in msgs] == ["3:17", "5:13", "7:19"]


def test_unexpected_character() -> None:
    assert errors("system S { membrane m { var x = 1 $; } }") == [
        "1:35 E0001 unexpected character `$`"
    ]


def test_empty_and_garbage() -> None:
    assert errors("") == ["1:1 E0001 the file is empty; expected `system NAME { ... }`"]
    assert errors("hello") == ["1:1 E0001 unexpected name `hello`; expected `system`"]
    assert errors("system S { membrane m { } } }")[0].startswith("1:29 E0001 unexpected `}`")


def test_structural_errors_from_parser() -> None:
    assert [m.split(" ")[1] for m in errors("system S { }")] == ["E0105"]
    msgs = errors("system S { membrane a {} host { run 2.5; } }")
    assert msgs == ["1:37 E0303 the step count must be a whole number >= 1, not 2.5"]


def test_parse_file_and_error_sources(tmp_path: Path) -> None:
    p = tmp_path / "bad.penps"
    p.write_text("system S { membrane m { var x = 1 } }")
    with pytest.raises(CompileError) as info:
        parse_file(p)
    assert str(p) in info.value.sources
    assert str(info.value).startswith(f"{p}:1:34: error[E0002]")


def test_parser_is_built_once_and_quickly() -> None:
    t0 = time.perf_counter()
    a = get_parser()
    assert get_parser() is a
    assert time.perf_counter() - t0 < 1.0  # cached tables; the real figure is in the report


@pytest.mark.parametrize(
    "body, where, message, note",
    [
        ("var x; x -> x;", "1:37", "unexpected name `x`; expected a number", "`1|x`"),
        ("var x; enzyme e; x [e] -> 1|x;", "1:46", "unexpected `]`; expected `->`", "[e ->]"),
        ("var x; x -> 1|x;;", "1:41", "a stray `;` (an empty statement)", None),
        ("var x; x = 1;", "1:34", "unexpected `=`; expected `->` or `[enzyme ->]`", "`==`"),
        ("var x; param k = 1;", "1:32", "parameters are declared at system level", None),
    ],
)
def test_curated_messages(body: str, where: str, message: str, note: str | None) -> None:
    with pytest.raises(CompileError) as info:
        parse(f"system S {{ membrane m {{ {body} }} }}", "t")
    d = info.value.diagnostics[0]
    assert f"{d.span.line}:{d.span.col}" == where
    assert d.message.startswith(message)
    if note is not None:
        assert any(note in n for n in d.notes)


def test_declaration_outside_membrane() -> None:
    msgs = errors("system S { var x = 1; membrane m { var y; y -> 1|y; } }")
    assert msgs == ["1:12 E0001 `var` declarations belong inside a membrane, not at system level"]


def test_bom_and_crlf(tmp_path: Path) -> None:
    p = tmp_path / "w.penps"
    p.write_bytes(
        b"\xef\xbb\xbf# bom\r\nsystem S {\r\n membrane m { var x; x -> 1|x; } // c\r\n}\r\n"
    )
    s, _ = parse_file(p)
    assert [c.text for c in s.comments] == ["# bom", "// c"]
    assert (s.skin.decls[0].span.line, s.skin.decls[0].span.col) == (3, 19)


def test_deep_input_gives_diagnostics_not_recursion_errors() -> None:
    deep_sum = " + ".join(["x"] * 3000)
    msgs = errors(f"system S {{ membrane m {{ var x; {deep_sum} -> 1|x; }} }}")
    assert msgs == ["1:32 E0006 this expression is nested 3000 levels deep; the limit is 150"]
    nested = "system S {" + "membrane m {" * 500 + "}" * 501
    assert errors(nested)[0].split(" ")[1] == "E0007"
    parens = "(" * 1000 + "x" + ")" * 1000  # parentheses add no depth
    parse(f"system S {{ membrane m {{ var x; {parens} -> 1|x; }} }}", "p")


# ---------------------------------------------------------------- precedence, generated

_PREC = {"<": 1, "<=": 1, ">": 1, ">=": 1, "==": 1, "!=": 1, "+": 2, "-": 2, "*": 3, "/": 3}
_UNARY, _POW, _ATOM = 4, 5, 6


def _prec(e: ast.Expr) -> int:
    if isinstance(e, ast.Binary):
        return _POW if e.op == "^" else _PREC[e.op]
    if isinstance(e, ast.Unary):
        return _UNARY
    return _ATOM


def _minimal(e: ast.Expr) -> str:
    """Source text with only the parentheses docs/language.md's precedence table needs."""

    def wrap(x: ast.Expr, need: bool) -> str:
        return f"({_minimal(x)})" if need else _minimal(x)

    if isinstance(e, ast.Num):
        return repr(e.value)
    if isinstance(e, ast.Name):
        return e.name
    if isinstance(e, ast.Call):
        return f"{e.func}({', '.join(_minimal(a) for a in e.args)})"
    if isinstance(e, ast.Unary):
        return "-" + wrap(e.operand, _prec(e.operand) < _UNARY)
    assert isinstance(e, ast.Binary)
    p, lp, rp = _prec(e), _prec(e.left), _prec(e.right)
    if e.op == "^":  # right-associative; its left operand is an atom
        return f"{wrap(e.left, lp < _ATOM)}^{wrap(e.right, rp < _UNARY)}"
    if p == 1:  # comparisons do not associate
        return f"{wrap(e.left, lp <= 1)} {e.op} {wrap(e.right, rp <= 1)}"
    return f"{wrap(e.left, lp < p)} {e.op} {wrap(e.right, rp <= p)}"


_N = Span("gen", 0, 0, 0, 0)
_leaves = st.one_of(
    st.floats(min_value=0, max_value=1e6, allow_nan=False).map(lambda v: ast.Num(_N, v)),
    st.sampled_from(["a", "b", "c", "p"]).map(lambda n: ast.Name(_N, n)),
)
_exprs = st.recursive(
    _leaves,
    lambda sub: st.one_of(
        st.builds(lambda o: ast.Unary(_N, "-", o), sub),
        st.builds(
            lambda op, a, b: ast.Binary(_N, op, a, b),
            st.sampled_from(["+", "-", "*", "/", "^", "<", "==", "!="]),
            sub,
            sub,
        ),
        st.builds(lambda a, b: ast.Call(_N, "max", (a, b)), sub, sub),
    ),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(_exprs)
def test_generated_expressions_parse_with_the_documented_precedence(e: ast.Expr) -> None:
    assert show(expr(_minimal(e))) == show(e)


def test_host_interface_example() -> None:
    system, _ = parse_file(next(p for p in EXAMPLES if p.name == "host_interface.penps"))
    host = system.host
    assert host is not None
    assert [n.name for n in host.inputs] == ["err"]
    assert [n.name for n in host.outputs] == ["u"]
    assert [n.name for n in host.restore] == ["kp", "ki", "u", "done"]
    assert host.steps == 5 and isinstance(host.until, ast.Binary) and host.until.op == ">"


def test_random_choice_example_modes() -> None:
    system, text = parse_file(next(p for p in EXAMPLES if p.name == "random_choice.penps"))
    assert system.skin.mode == ast.RANDOM and len(system.skin.programs) == 3
    assert system.skin.children[0].mode == ast.PARALLEL
    assert "--seed" in text


def test_missing_brace_indentation_hint() -> None:
    src = (
        "system S {\n"
        "    membrane m1 {\n"
        "        var x;\n"
        "        x -> 1|x;\n"
        "        membrane m2 {\n"
        "            var y;\n"
        "            y -> 1|y;\n"
        "    }\n"  # meant for m1, but closes m2
        "}\n"
    )
    with pytest.raises(CompileError) as info:
        parse(src, "t")
    (d,) = info.value.diagnostics
    assert (d.code, d.span.line, d.span.col) == ("E0003", 9, 2)
    assert d.message == "expected `}` to close system `S` (opened at 1:1)"  # as parsed
    assert any("membrane `m2` (opened at 5:9) is the one without its `}`" in n for n in d.notes)
