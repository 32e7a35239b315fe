"""The .pep front end: fixtures (valid/invalid pairs per diagnostic), PeP's leniencies and
semantic differences at AST level, hand-checked traces, and fuzzed input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from exprshape import bracketed
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pep_trace import trace

from penps import ast, pipeline
from penps.diagnostics import CompileError
from penps.frontend import lower, pep

FIXTURES = Path(__file__).parent / "fixtures" / "pep"
INVALID = sorted(FIXTURES.glob("*_invalid.pep"))
VALID = sorted(p for p in FIXTURES.glob("*.pep") if not p.name.endswith("_invalid.pep"))


def load(name: str) -> tuple[ast.System, str]:
    text = (FIXTURES / name).read_text()
    return pep.parse(text, name), text


def walk_exprs(system: ast.System) -> list[ast.Program]:
    return [p for m in ast.membranes(system) for p in m.programs]


# ---------------------------------------------------------------- fixtures


def test_every_code_has_a_fixture_pair() -> None:
    codes = {p.name.split("_")[0] for p in INVALID}
    native = {"E0101", "E0103", "E0104", "E0203", "E0205", "E0206", "E0207"}
    # E0405 (a closing label) and E0415 (chained comparisons) are warnings now: PeP runs both
    required = native | {f"E04{n:02d}" for n in range(1, 19) if n not in (5, 15)}
    assert required <= codes
    for code in codes:
        assert (FIXTURES / f"{code}_valid.pep").exists(), code
        assert (FIXTURES / f"{code}_invalid.expected").exists(), code


@pytest.mark.parametrize("path", INVALID, ids=lambda p: p.stem)
def test_invalid_fixture_gives_expected_diagnostics(path: Path) -> None:
    text = path.read_text()
    with pytest.raises(CompileError) as info:
        pep.parse(text, path.name)
    expected = path.with_suffix(".expected").read_text()
    assert str(info.value) + "\n" == expected
    code = path.name.split("_")[0]
    assert all(d.code == code for d in info.value.diagnostics)
    assert all(d.span.file == path.name and d.span.line >= 1 for d in info.value.diagnostics)


# Positions counted by hand from the fixture text, not from the code's output: (fixture,
# line, column, the text that starts there, a phrase of the message). Columns count from
# 1; the pr lines open with 8 spaces and `pr = {`, so their first expression is at 15.
HAND_CHECKED = [
    # `pr = {x_1 + x_3 -> 1|x_1 + 1|y_2};`: x_3 at 15+6, the target name y_2 at 38
    ("E0101", 7, 21, "x_3", "undeclared name `x_3`"),
    ("E0101", 7, 38, "y_2", "undeclared target `y_2`"),
    # `pr = {x [y -> ] 1|x};`: the gate y after `x [`
    ("E0203", 8, 18, "y -> ]", "`y` gates this program but is a variable"),
    # the block `m3 = {` at 4 spaces
    ("E0401", 14, 5, "m3 = {", "`m3` is not named in `H`"),
    # `        var = {cost, absx, y};`: `{` at 15, cost at 16, absx after `cost, `
    ("E0406", 6, 16, "cost,", "`cost` starts with the function name `cos`"),
    ("E0406", 6, 22, "absx", "`absx` starts with the function name `abs`"),
    # `pr = {~~x + y -> 1|y};`: the first `~` opens the expression at 15
    ("E0416", 7, 15, "~~x", "PeP cannot read `~~`"),
    # `pr = {min(x, y) + atan2(y, x) ...`: min at 15, atan2 after `min(x, y) + `
    ("E0410", 7, 15, "min(x, y)", "arguments of `min` juxtaposed"),
    ("E0410", 7, 27, "atan2(y, x)", "arguments of `atan2` juxtaposed"),
    # no H: the system itself, `ps = {` on line 2
    ("E0413", 2, 1, "ps = {", "no `H`"),
]


@pytest.mark.parametrize("code,line,col,text,phrase", HAND_CHECKED)
def test_diagnostic_positions_checked_by_hand(
    code: str, line: int, col: int, text: str, phrase: str
) -> None:
    name = f"{code}_invalid.pep"
    source = (FIXTURES / name).read_text()
    assert source.splitlines()[line - 1][col - 1 :].startswith(text)  # the table itself
    with pytest.raises(CompileError) as info:
        pep.parse(source, name)
    at = [d for d in info.value.diagnostics if (d.span.line, d.span.col) == (line, col)]
    assert at and {d.code for d in at} == {code}, [str(d.span) for d in info.value.diagnostics]
    assert any(phrase in d.message for d in at)


@pytest.mark.parametrize("path", VALID, ids=lambda p: p.stem)
def test_valid_fixture_parses_and_lowers(path: Path) -> None:
    text = path.read_text()
    system = pep.parse(text, path.name)
    assert system.source_format == "pep"
    assert system.host is None and system.params == ()
    assert system.layout is not None
    declared = [d.name for m in ast.membranes(system) for d in m.decls]
    assert sorted(system.layout) == sorted(declared)
    trace(system, text, 1)  # lowers and runs one step without error


def test_all_errors_are_collected_in_one_run() -> None:
    text = """ps = {
        H = {m1};
        structure = [m1 ]m1;
        m1 = { var = {cost, x}; pr = {x + y -> 0|x}; var0 = (1, 2, 3); };
        m9 = {};
    }"""
    with pytest.raises(CompileError) as info:
        pep.parse(text, "many.pep")
    codes = [d.code for d in info.value.diagnostics]
    assert sorted(codes) == sorted(["E0406", "E0101", "E0205", "E0403", "E0401"])
    lines = [d.span.line for d in info.value.diagnostics]
    assert lines == sorted(lines)


def test_syntax_errors_are_collected_statement_by_statement() -> None:
    text = """ps = {
        H = {m1};
        structure = [m1 ]m1;
        m1 = {
            var = {x y};
            pr = {x -> x};
            pr = {x + -> 1|x};
            var0 = (1 $ 2);
            pr = {x -> 1|x}
        };
    }"""
    with pytest.raises(CompileError) as info:
        pep.parse(text, "syn.pep")
    got = [(d.code, d.span.line, d.span.col) for d in info.value.diagnostics]
    assert got == [("E0001", 6, 24), ("E0001", 7, 24), ("E0001", 8, 23)]
    assert "unexpected character `$`" in info.value.diagnostics[2].message


# ---------------------------------------------------------------- leniencies


def test_leniencies_of_peps_parser() -> None:
    system, _ = load("features.pep")
    m1 = system.skin
    (m2,) = m1.children
    assert m1.name == "m1" and m2.name == "m2"
    # spaces or commas in lists, trailing comma, `- 1`, braces for var0
    assert [(d.name, d.kind, d.init.value) for d in m2.decls] == [
        ("p", ast.VAR, 3.0),
        ("q", ast.VAR, -1.0),
        ("g", ast.ENZYME, 0.0),  # E0 missing: 0
    ]
    # E before var: declarations keep the file's order
    assert [d.name for d in m1.decls] == ["e", "a", "b", "c"]
    # a statement over two lines; the same target twice; the final `;` left out
    p1, p2 = m1.programs
    assert [(t.coef, t.name) for t in p1.targets] == [(1.0, "a"), (1.0, "a"), (2.0, "q")]
    assert p1.span.line == 20 and p1.span.end_line == 21
    assert p2.enzyme is not None and p2.enzyme.name == "e"


def test_layout_is_blocks_in_file_order_vars_then_enzymes() -> None:
    system, _ = load("features.pep")
    assert system.layout == ("p", "q", "a", "b", "c", "g", "e")


def test_extra_semicolons_at_the_end_of_a_block_and_empty_lists() -> None:
    # an extra `;` ends the block for PeP: harmless with nothing after it (E0418 otherwise)
    text = "ps = { H = {m1}; structure = [m1 ]m1; m1 = { var = {}; var0 = (); E0 = {};; };; };;"
    system = pep.parse(text, "x.pep")
    assert system.skin.decls == () and system.skin.programs == ()


def test_comments_are_kept() -> None:
    system, text = load("pavel_buiu.pep")
    texts = [c.text for c in system.comments]
    assert texts[0].startswith("# Pavel & Buiu")
    assert "# membrane 2" in texts
    for c in system.comments:
        line = text.splitlines()[c.span.line - 1]
        assert line[c.span.col - 1 : c.span.end_col - 1] == c.text


# ---------------------------------------------------------------- semantic differences


def expr_of(src: str) -> ast.Expr:
    text = (
        "ps = { H = {m1}; structure = [m1 ]m1; "
        f"m1 = {{ var = {{a, b, c, d}}; pr = {{{src} -> 1|a}}; }}; }}"
    )
    return pep.parse(text, "e.pep").skin.programs[0].production


def shape(e: ast.Expr) -> str:
    """A fully bracketed rendering of the tree (calls as ``f[...]``), to test grouping."""
    return bracketed(e, "[]")


@pytest.mark.parametrize(
    ("src", "tree"),
    [
        ("a^b^c", "((a ^ b) ^ c)"),  # left-associative ^
        ("~a^b", "((-a) ^ b)"),  # ~ binds tighter than ^
        ("a^~b", "(a ^ (-b))"),
        ("~(~a)", "(-(-a))"),  # `~~a` is E0416: PeP stops on it
        ("sin a^2", "(sin[a] ^ 2.0)"),  # a function takes the operand right after it
        ("2 * sqrt a * b", "((2.0 * sqrt[a]) * b)"),
        ("min(a b) + max((a) 2)", "(min[a, b] + max[a, 2.0])"),
        ("1 == a < 2", "(1.0 == (a < 2.0))"),  # comparisons by PeP's ranks
        ("a < b < c", "((a < b) < c)"),
        ("a <= b < c", "((a <= b) < c)"),
        ("a != b == c", "((a != b) == c)"),
        ("a == b != c", "(a == (b != c))"),
        ("a - b - c", "((a - b) - c)"),
        ("a - b + c", "((a - b) + c)"),
        ("a + b - c", "(a + (b - c))"),  # PeP ranks - above +
        ("a + b - c - d", "(a + ((b - c) - d))"),
        ("a / b / c", "((a / b) / c)"),
        ("a / b * c", "((a / b) * c)"),
        ("a * b / c", "(a * (b / c))"),  # PeP ranks / above *
        ("a - b * c + d", "((a - (b * c)) + d)"),
        ("a + b < c * d", "((a + b) < (c * d))"),
        ("min((a) (b))", "min[a, b]"),
        ("atan2((a + 1) (~b))", "atan2[(a + 1.0), (-b)]"),
        ("sin((a))", "sin[a]"),
        ("sind(a)^2", "(sind[a] ^ 2.0)"),
        ("max((min((a) (b))) (c))", "max[min[a, b], c]"),
        ("2.5 * a", "(2.5 * a)"),
    ],
)
def test_expression_grouping_is_peps(src: str, tree: str) -> None:
    assert shape(expr_of(src)) == tree


def test_degree_functions_are_available() -> None:
    e = expr_of("sind(a) + cosd(a) + tand(a) + cotd(a) + asind(a) + acosd(a) + atand(a)")
    assert {c.func for c in _calls(e)} == {
        "sind",
        "cosd",
        "tand",
        "cotd",
        "asind",
        "acosd",
        "atand",
    }
    e = expr_of("atan2d((a) (b)) + acotd(a) + cot(a) + acot(a)")
    assert {c.func for c in _calls(e)} == {"atan2d", "acotd", "cot", "acot"}


def _calls(e: ast.Expr) -> list[ast.Call]:
    out = []
    if isinstance(e, ast.Call):
        out.append(e)
        for a in e.args:
            out.extend(_calls(a))
    elif isinstance(e, ast.Binary):
        out.extend(_calls(e.left) + _calls(e.right))
    elif isinstance(e, ast.Unary):
        out.extend(_calls(e.operand))
    return out


def test_nonlocal_marks_exactly_the_programs_beyond_locality() -> None:
    system, _ = load("global_names.pep")
    flags = {m.name: [p.nonlocal_ for p in m.programs] for m in ast.membranes(system)}
    assert flags == {"skin": [True], "mid": [False], "leaf": [], "side": [True]}
    # the worked example reads and sends only within the native locality
    system, _ = load("pavel_buiu.pep")
    assert not any(p.nonlocal_ for p in walk_exprs(system))


def test_foreign_gate_is_nonlocal() -> None:
    text = """g = { H = {m1, m2}; structure = [m1 [m2 ]m2 ]m1;
      m1 = { var = {x}; E = {e}; E0 = (9); var0 = (1); };
      m2 = { var = {y}; E = {f}; var0 = (2); pr = {y [e -> ] 1|y}; }; }"""
    (prog,) = pep.parse(text, "g.pep").skin.children[0].programs
    assert prog.nonlocal_


def test_mode_follows_declaring_e() -> None:
    system, _ = load("features.pep")
    for m in ast.membranes(system):
        assert m.mode == ast.AUTO
    assert any(d.kind == ast.ENZYME for d in system.skin.decls)


def test_empty_e_list_leaves_the_membrane_plain() -> None:
    # PeP picks the mode by counting enzymes, so `E = {}` with a plain program is fine
    text = "ps = { H = {m1}; structure = [m1 ]m1; m1 = { var = {x}; E = {}; pr = {x -> 1|x}; }; }"
    (prog,) = pep.parse(text, "x.pep").skin.programs
    assert prog.enzyme is None
    gated = text.replace("{x -> 1|x}", "{x [x -> ] 1|x}")
    with pytest.raises(CompileError) as info:
        pep.parse(gated, "x.pep")
    assert sorted(d.code for d in info.value.diagnostics) == ["E0203", "E0414"]


def test_function_prefix() -> None:
    assert pep.function_prefix("cost") == "cos"
    assert pep.function_prefix("sinder") == "sind"
    assert pep.function_prefix("log10x") == "log10"
    assert pep.function_prefix("abs") == "abs"
    assert pep.function_prefix("x_cos") is None
    assert pep.function_prefix("e_1_1") is None


# ---------------------------------------------------------------- hand-checked traces

_TRACE_LINE = re.compile(r"^#\s*trace\s+(\S+)\s*=\s*(.+)$", re.M)
_WARNING_LINE = re.compile(r"^#\s*warning\s+(W\d{4})\s+at\s+(\d+):(\d+)\s*$", re.M)
HAND_TRACED = [p for p in VALID if _TRACE_LINE.search(p.read_text())]


def _value(text: str) -> float:
    num, _, den = text.partition("/")
    return float(num) / float(den) if den else float(num)


@pytest.mark.parametrize("path", HAND_TRACED, ids=lambda p: p.stem)
def test_fixture_gives_its_hand_computed_trace_and_warnings(path: Path) -> None:
    """Fixtures that carry ``# trace NAME = v0 v1 ...`` lines (the arithmetic is in the
    comments above them) and ``# warning CODE at LINE:COL`` lines for what must be said."""
    text = path.read_text()
    expected = {m[1]: [_value(v) for v in m[2].split()] for m in _TRACE_LINE.finditer(text)}
    steps = len(next(iter(expected.values()))) - 1
    system = pep.parse(text, path.name)
    got = trace(system, text, steps)
    assert set(got) == set(expected)  # every value is hand-traced, by its CSV name
    for name, want in expected.items():
        for step, (g, w) in enumerate(zip(got[name], want, strict=True)):
            assert math.isclose(g, w, rel_tol=1e-12, abs_tol=1e-15), (name, step, g, w)
    warned = sorted((w.code, w.span.line, w.span.col) for w in system.warnings)
    said = sorted((m[1], int(m[2]), int(m[3])) for m in _WARNING_LINE.finditer(text))
    assert warned == said


def test_hand_trace_worked_example() -> None:
    # ENPS.md, "A worked example": the values after steps 1 and 2, computed there by hand
    system, text = load("pavel_buiu.pep")
    t = trace(system, text, 2)
    order = ["x_1_1", "x_2_1", "x_3_1", "x_1_2", "x_2_2", "x_1_3", "x_2_3", "x_3_3"]
    expected = [
        [2, 3, 4, 3, 2, 2, 4, 1],
        [0, 9, 7 / 3, 14, 5 / 3, 7 / 3, 7 / 3, 7 / 3],
        [28 / 9, 178 / 9, 3, 170 / 9, 47 / 9, 7 / 3, 7 / 3, 7 / 3],
    ]
    for step, row in enumerate(expected):
        for name, want in zip(order, row, strict=True):
            assert math.isclose(t[name][step], want, rel_tol=1e-12), (step, name)
    assert t["e_1_1"] == [4, 4, 4] and t["e_2_1"] == [1, 1, 1] and t["e_1_2"] == [5, 5, 5]


def test_hand_trace_features() -> None:
    system, text = load("features.pep")
    t = trace(system, text, 3)
    # step 1: in m1, e = 100 > min(a, b, c) = 2, both programs apply.
    #   F1 = a^b^2 - ~c = (2^3)^2 + 4 = 68, shared 1:1:2 -> a gets 17 + 17, q gets 34
    #   F2 = min(b, c) + sind(30) = 3 + 0.5 = 3.5 -> c
    #   a, b, c are consumed; q = -1 + 34 = 33 (not read, so it accumulates)
    #   in m2, g = 0 (E0 missing) is not > min(p) = 3: the program does not apply, p stays 3
    # step 2: F1 = (34^0)^2 + 3.5 = 4.5 -> a = 2.25, q = 33 + 2.25 = 35.25
    #         F2 = min(0, 3.5) + 0.5 = 0.5 -> c = 0.5
    # step 3: F1 = (2.25^0)^2 + 0.5 = 1.5 -> a = 0.75, q = 36;  F2 = min(0, 0.5) + 0.5 -> c = 0.5
    expected = {
        "a": [2, 34, 2.25, 0.75],
        "b": [3, 0, 0, 0],
        "c": [4, 3.5, 0.5, 0.5],
        "q": [-1, 33, 35.25, 36],
        "p": [3, 3, 3, 3],
        "g": [0, 0, 0, 0],
        "e": [100, 100, 100, 100],
    }
    for name, want in expected.items():
        for step, (got, w) in enumerate(zip(t[name], want, strict=True)):
            assert math.isclose(got, w, rel_tol=1e-12, abs_tol=1e-15), (name, step, got)


def test_hand_trace_global_names() -> None:
    system, text = load("global_names.pep")
    t = trace(system, text, 2)
    # step 1: skin F = s + l = 1 + 3 = 4 -> s 2, l 2;  mid F = 2*m = 10 -> m 5, s 5;
    #         side F = d = 7 -> l 7;  s, l, m, d consumed:  s = 7, l = 9, m = 5, d = 0
    # step 2: skin F = 7 + 9 = 16 -> s 8, l 8;  mid F = 10 -> m 5, s 5;  side F = 0
    #         s = 13, l = 8, m = 5, d = 0
    assert t == {
        "s": [1, 7, 13],
        "m": [5, 5, 5],
        "l": [3, 9, 8],
        "d": [7, 0, 0],
    }


def test_hand_trace_operators() -> None:
    system, text = load("operators.pep")
    t = trace(system, text, 1)
    after = {k: v[1] for k, v in t.items()}
    assert after["r1"] == 64  # (2^3)^2
    assert after["r2"] == 2.5  # (~2)^2 + ~1.5 = 4 - 1.5
    assert after["r3"] == -0.5  # 1.5 + (2 - 3 * (2 / 1.5)) = 1.5 - 2
    assert math.isclose(after["r4"], 90, rel_tol=1e-12)  # max(1.5, 2) * atan2d(1, 1) = 2 * 45
    assert after["r5"] == 2  # (1.5 < 2) + (2 >= 3) + (3 == 3)
    assert math.isclose(after["r6"], 9.5, rel_tol=1e-12)  # sqrt(16) + 3 + 2 + cosd(60)
    # cot(atan(2)) = 1/2, acot(1) = pi/4, acotd(1) = 45
    assert math.isclose(after["r7"], 0.5 + math.pi / 4 - 45 + 0.25, rel_tol=1e-12)
    # consumed, then given back by the programs that read nothing
    assert (after["a"], after["b"], after["c"]) == (1.5, 2, 3)


# ---------------------------------------------------------------- fuzzing

_SEEDS = [p.read_text() for p in VALID] + [p.read_text() for p in INVALID]
_PIECES = list("{}()[];,=|+-*/^~<>#.\n ") + [
    "->",
    "[e -> ]",
    "pr = {",
    "var = {",
    "E = {",
    "var0 = (",
    "1e3",
    "cost",
    "min((a) (b))",
    "]m1",
    "H = {",
    "structure =",
    "0|x",
    "var = (a1, a2,);",
    "E = [e] ;",
    "var0 = 1 2;",
    "1 == x < 2",
    "sin x",
    "min(a b)",
    " 2|x",
    "+ +",
    "]m2",
    "x, x",
]


@st.composite
def mutated(draw: st.DrawFn) -> str:
    text = draw(st.sampled_from(_SEEDS))
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(text)))
        j = draw(st.integers(i, min(len(text), i + 12)))
        op = draw(st.sampled_from(["delete", "insert", "replace"]))
        piece = draw(st.sampled_from(_PIECES))
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + piece + text[i:]
        else:
            text = text[:i] + piece + text[j:]
    return text


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated())
def test_fuzzed_text_gives_a_system_or_a_compile_error(text: str) -> None:
    try:
        system = pep.parse(text, "fuzz.pep")
    except CompileError as e:
        assert e.diagnostics
        for d in e.diagnostics:
            assert d.span.file == "fuzz.pep" and d.span.line >= 1 and d.span.col >= 1
        str(e)  # renders
        return
    # accepted: every membrane and program points into the text it came from
    n_lines = text.count("\n") + 1
    for m in ast.membranes(system):
        for span in [m.span, *(p.span for p in m.programs)]:
            assert span.file == "fuzz.pep" and 1 <= span.line <= n_lines and span.col >= 1
    # what parses goes through the checks and, without errors, lowers: no traceback
    _, diags = pipeline.diagnose(text, "fuzz.pep", "pep")
    if not any(d.is_error for d in diags):
        lower.lower(system, text, "fuzz.pep")


@settings(max_examples=100, deadline=None)
@given(st.text(alphabet=st.characters(codec="utf-8"), max_size=60))
def test_arbitrary_text_gives_a_compile_error(text: str) -> None:
    with pytest.raises(CompileError):
        pep.parse(text, "junk.pep")


def test_division_by_zero_is_a_runtime_error_at_the_step_peps_raises() -> None:
    # divzero.pep: step 1 gives y = 1/2 and consumes x; step 2 divides by 0 (PeP raises
    # ZeroDivisionError there, tests/test_pep_reference.py compares the two)
    from penps.engines import interp

    system, text = load("divzero.pep")
    with pytest.raises(interp.PenpsRuntimeError) as info:
        trace(system, text, 3)
    assert info.value.step == 2


def test_shared_names_convert_with_the_same_meaning() -> None:
    from penps.frontend import printer, syntax

    system, text = load("shared_names.pep")
    penps_text = printer.to_penps(system)
    # the declarations PeP never uses get their own names, with a comment saying so
    assert "var x = 7, z = 1;" not in penps_text and "m1_x = 7" in penps_text
    assert "# m1_x: a second `x` in the .pep file" in penps_text
    assert "# m3_y: the .pep enzyme `y` (a variable has its name)" in penps_text
    assert "[m3_y ->]" in penps_text
    back = syntax.parse(penps_text, "shared.penps")
    names = {d.name for m in ast.membranes(back) for d in m.decls}
    assert {"x", "y", "m2_y", "m1_x", "z", "w", "m3_y"} == names
    # straight back to .pep, the file declares x, y and y again, in PeP's order
    again = printer.to_pep(system)
    assert "var = {x, y, y};" in again and "var = {x, z};" in again


_BLOCK = "ps = {{ H = {{m1}}; structure = [m1 ]m1; m1 = {{ var = {{a, b}}; E = {{e}}; {} }}; }}"


@pytest.mark.parametrize(
    ("body", "where", "says"),
    [
        # PeP skips every token of a list but names and numbers: it reads {~1} as 1
        ("var0 = {~1};", 77, "unexpected `~`"),
        # PeP starts a term at each number: `1 2|a` is 2|a, the 1 is dropped
        ("pr = {a [e -> ] 1 2|a};", 87, "unexpected number `2`"),
        # a call as a bare operand: PeP reads min(sin(a) (b)) as min(a, sin(b))
        ("pr = {min(sin(a) (b)) [e -> ] 1|a};", 86, "unexpected `(`"),
        # PeP skips a `{` in a production
        ("pr = {{a [e -> ] 1|a};", 75, "unexpected `{`"),
        # PeP takes any one token for the `->` of a gate
        ("pr = {a [e | ] 1|a};", 80, "unexpected `|`"),
        # PeP reads --1 as -1
        ("var0 = {--1};", 78, "unexpected `-`"),
        # a stray statement ends the block for PeP: what follows it is read elsewhere
        ("junk; pr = {a [e -> ] 1|a};", 69, "unexpected name `junk`"),
    ],
)
def test_what_pep_misreads_or_penps_does_not_read_is_a_syntax_error(
    body: str, where: int, says: str
) -> None:
    with pytest.raises(CompileError) as info:
        pep.parse(_BLOCK.format(body), "x.pep")
    d = info.value.diagnostics[0]
    assert (d.code, d.span.line, d.span.col) == ("E0001", 1, where)
    assert d.message.startswith(says)


def test_coefficients_whose_sum_overflows_are_an_error() -> None:
    big = "9" * 308
    text = f"""ps = {{
        H = {{m1}};
        structure = [m1 ]m1;
        m1 = {{ var = {{x, y}}; pr = {{x -> {big}|x + {big}|y}}; var0 = (1, 2); }};
    }}"""
    with pytest.raises(CompileError) as info:
        pep.parse(text, "big.pep")
    (d,) = info.value.diagnostics
    assert d.code == "E0205" and "more than the largest float" in d.message
