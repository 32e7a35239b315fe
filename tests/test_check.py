"""Checker tests: a valid/invalid fixture pair for every diagnostic code, plus unit tests.

Each ``tests/fixtures/check/<CODE>_invalid.penps`` has a ``<CODE>_invalid.expected`` with
the exact header lines (``file:line:col: severity[code]: message``) of every diagnostic
the file produces; ``<CODE>_valid.penps`` must produce no diagnostic of that code (and no
error at all). Set PENPS_REFRESH_EXPECTED=1 to rewrite the ``.expected`` files (then
review the diff: they are the specification of the messages).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import pytest

from penps import ast
from penps.diagnostics import Diagnostic, Span, render
from penps.frontend.check import check, check_membrane_tree, errors_of
from penps.frontend.syntax import parse
from penps.pipeline import front

FIXTURES = Path(__file__).parent / "fixtures" / "check"
CODES = sorted({p.name.split("_")[0] for p in FIXTURES.glob("*_invalid.penps")})
REFRESH = os.environ.get("PENPS_REFRESH_EXPECTED") == "1"
REFRESHED = "rewrote {} from the code: review its diff (it is not checked against itself)"


def diagnose(path: Path) -> tuple[list[Diagnostic], str]:
    """Every diagnostic of a model file, from the parser or, if it parses, the checker."""
    text = path.read_text()
    with contextlib.chdir(path.parent):  # files a fixture uses are relative to it
        return front(text, path.name).diagnostics, text


def headers(diags: list[Diagnostic], text: str) -> str:
    return "".join(render(d, text).splitlines()[0] + "\n" for d in diags)


def test_every_code_has_a_pair() -> None:
    expected = {
        *(f"E000{i}" for i in range(1, 9)),
        *(f"E01{i:02d}" for i in (1, 2, 3, 5)),
        *(f"E02{i:02d}" for i in (*range(1, 11), 12)),
        *(f"E03{i:02d}" for i in range(1, 6)),
        *(f"E06{i:02d}" for i in range(1, 12)),
        *(f"W01{i:02d}" for i in range(1, 5)),
    }
    assert expected <= set(CODES)
    for code in CODES:
        assert (FIXTURES / f"{code}_valid.penps").exists()
        assert (FIXTURES / f"{code}_invalid.expected").exists() or REFRESH


@pytest.mark.parametrize("code", CODES)
def test_invalid_fixture(code: str) -> None:
    path = FIXTURES / f"{code}_invalid.penps"
    diags, text = diagnose(path)
    got = headers(diags, text)
    exp_path = path.with_suffix(".expected")
    assert code in {d.code for d in diags}
    if REFRESH:
        exp_path.write_text(got)
        pytest.skip(REFRESHED.format(exp_path.name))
    assert got == exp_path.read_text()


@pytest.mark.parametrize("code", CODES)
def test_valid_fixture(code: str) -> None:
    diags, text = diagnose(FIXTURES / f"{code}_valid.penps")
    assert code not in {d.code for d in diags}, headers(diags, text)
    assert not errors_of(diags), headers(diags, text)


# ---------------------------------------------------------------- unit tests


def diags_of(src: str) -> list[Diagnostic]:
    return check(parse(src, "u.penps"))


def test_all_errors_of_a_file_are_reported() -> None:
    src = """system S {
    membrane m1 {
        var x = 1;
        x + nope -> 1|x;
        sinus(x) -> 1|x;
        x -> 0|x;
    }
}
"""
    ds = errors_of(diags_of(src))
    assert [(d.code, d.span.line, d.span.col) for d in ds] == [
        ("E0101", 4, 13),
        ("E0206", 5, 9),
        ("E0204", 6, 14),
    ]


def test_rendered_diagnostic_with_caret_and_notes() -> None:
    path = FIXTURES / "E0201_invalid.penps"
    diags, text = diagnose(path)
    assert render(diags[0], text) == (
        "E0201_invalid.penps:6:34: error[E0201]: the production function reads `x`, "
        "a variable of membrane `m1`\n"
        " 6 |         membrane m2 { var y = 2; x + y -> 1|y; }\n"
        "   |                                  ^\n"
        "   = note: a program of membrane `m2` reads only its own membrane's variables and "
        "enzymes, and parameters\n"
        "   = note: `x` is declared at 4:13; write `global` before the program to lift this rule"
    )


def test_near_miss_notes() -> None:
    (d,) = diags_of("system S { membrane m { var x_1_2 = 1; x_1_3 -> 1|x_1_2; } }")
    assert d.code == "E0101" and d.notes == ("did you mean `x_1_2`?",)
    (d,) = diags_of("system S { membrane m { var x = 1; sinh(x) + cso(x) -> 1|x; } }")
    assert d.code == "E0206" and "`cos`" in d.notes[0]
    (d,) = diags_of("system S { membrane m { var x = 1; x + sin -> 1|x; } }")
    assert "call it as `sin(...)`" in d.notes[0]


def test_global_lifts_locality_but_gate_must_be_an_enzyme() -> None:
    src = """system S {
    membrane a {
        var x = 1; enzyme e = 1;
        x [e ->] 1|x;
        membrane b { var y; membrane c { var z; global x + z [e ->] 1|x + 1|z; } }
    }
    host { output y; }
}"""
    assert errors_of(diags_of(src)) == []
    bad = src.replace("global x + z [e ->]", "global x + z [y ->]")
    assert [d.code for d in errors_of(diags_of(bad))] == ["E0203"]


def test_w0102_is_honest_about_when_it_fires() -> None:
    src = "system S { membrane m { var x = 1; enzyme e = -1; x [e ->] 1|x; } }"
    (d,) = diags_of(src)
    assert d.code == "W0102" and "is always -1" in d.message
    assert "fires only when" in d.notes[0] and "below -1" in d.notes[0]
    # a zero-threshold gate on a value that can go negative is an idiom, not a mistake
    src_neg = "system S { membrane m { var x = 1; enzyme e = 0; x - 2 [e ->] 1|x; } }"
    assert diags_of(src_neg) == []
    src_in = "system S { membrane m { var x = 1; enzyme e = 0; x [e ->] 1|x; } host { input x; } }"
    assert diags_of(src_in) == []
    # an enzyme whose start depends on a parameter may be overridden: no warning
    src2 = "system S { param p = 0; membrane m { var x = 1; enzyme e = p; x [e ->] 1|x; } }"
    assert diags_of(src2) == []
    # F reads no variable: always active
    src3 = "system S { membrane m { var x = 1; enzyme e = 0; 2 [e ->] 1|x; } }"
    assert diags_of(src3) == []


def test_diagnostics_are_sorted_by_place() -> None:
    ds = diags_of(
        "system S { param q = 1; membrane m { var a, b; c -> 1|a; a -> 1|d; b -> 0|b; } }"
    )
    keys = [(d.span.line, d.span.col) for d in ds]
    assert keys == sorted(keys) and len(ds) >= 4


def test_check_of_an_ast_built_in_code() -> None:
    """A front end may build nodes without real spans; the checker must still work."""
    from penps.diagnostics import NOWHERE

    prog = ast.Program(
        production=ast.Name(NOWHERE, "x"),
        targets=(ast.Target(1.0, "y", NOWHERE),),
        span=NOWHERE,
    )
    skin = ast.Membrane(
        "m",
        NOWHERE,
        NOWHERE,
        decls=(ast.VarDecl("x", ast.VAR, ast.Num(NOWHERE, 1.0), NOWHERE),),
        programs=(prog,),
    )
    ds = check(ast.System("S", NOWHERE, skin))
    assert [d.code for d in ds] == ["E0101"]


# ---------------------------------------------------------------- membrane tree helper


def _s(line: int) -> Span:
    return Span("t.pep", line, 1, line, 2)


def test_tree_valid() -> None:
    nodes = [("m1", _s(1)), ("m2", _s(2)), ("m3", _s(3))]
    edges = [("m1", "m2", _s(4)), ("m1", "m3", _s(4))]
    assert check_membrane_tree(nodes, edges) == []


def test_tree_cycle_is_e0104() -> None:
    nodes = [("m1", _s(1)), ("m2", _s(2)), ("m3", _s(3))]
    edges = [("m2", "m3", _s(4)), ("m3", "m2", _s(4))]
    ds = check_membrane_tree(nodes, edges)
    assert [d.code for d in ds] == ["E0104"]
    assert "cycle" in ds[0].message and "`m2`" in ds[0].message


def test_tree_two_parents_and_self_parent() -> None:
    nodes = [("a", _s(1)), ("b", _s(2)), ("c", _s(3))]
    ds = check_membrane_tree(nodes, [("a", "b", _s(5)), ("a", "c", _s(5)), ("c", "b", _s(6))])
    assert [d.code for d in ds] == ["E0104"] and "two parents" in ds[0].message
    ds = check_membrane_tree([("a", _s(1))], [("a", "a", _s(2))])
    assert [d.code for d in ds] == ["E0104"]


def test_tree_duplicates_roots_and_unknown() -> None:
    nodes = [("a", _s(1)), ("b", _s(2)), ("a", _s(3))]
    ds = check_membrane_tree(nodes, [("a", "zz", _s(4))])
    assert sorted(d.code for d in ds) == ["E0101", "E0103", "E0105"]


def test_e0211_expression_too_deep_from_another_front_end() -> None:
    """The parser refuses deep expressions itself (E0006); check covers built ASTs."""
    from penps import ast
    from penps.diagnostics import NOWHERE
    from penps.frontend.check import MAX_EXPR_DEPTH

    def chain(n: int) -> ast.Expr:
        e: ast.Expr = ast.Name(NOWHERE, "x")
        for _ in range(n - 1):
            e = ast.Binary(NOWHERE, "+", e, ast.Name(NOWHERE, "x"))
        return e

    def system(depth: int) -> ast.System:
        decl = ast.VarDecl("x", ast.VAR, ast.Num(NOWHERE, 1.0), NOWHERE)
        prog = ast.Program(chain(depth), (ast.Target(1.0, "x", NOWHERE),), NOWHERE)
        return ast.System(
            "S", NOWHERE, ast.Membrane("m", NOWHERE, NOWHERE, decls=(decl,), programs=(prog,))
        )

    assert check(system(MAX_EXPR_DEPTH)) == []
    assert [d.code for d in check(system(5000))] == ["E0211"]
    # the documented limit, at its edge (a chain of n names is n levels deep)
    assert check(system(150)) == []
    (d,) = check(system(151))
    assert d.message == "this expression is nested 151 levels deep; the limit is 150"


@pytest.mark.parametrize(
    "src",
    [
        # the condition reads only an input: it changes from one sample to the next
        "system S { membrane m { var u, x; x -> 1|x; }"
        " host { input u; output x; run until u > 0 max 3; } }",
        # an input the condition reads together with a constant enzyme
        "system S { membrane m { var u, x; enzyme done = 0; x -> 1|x; }"
        " host { input u; output x; run until done + u > 0 max 3; } }",
        # a value a program consumes (reads) changes too
        "system S { membrane m { var x, y; x -> 1|y; }"
        " host { input y; output y; run until x == 0 max 3; } }",
    ],
    ids=["input", "input-and-constant", "consumed"],
)
def test_halting_on_an_input_or_a_consumed_value_is_accepted(src: str) -> None:
    assert "E0302" not in {d.code for d in diags_of(src)}, src
    assert not errors_of(diags_of(src))


def test_halting_on_a_constant_is_e0302_with_its_reason() -> None:
    src = (
        "system S { membrane m { var u, x; enzyme done = 0; x -> 1|x; }\n"
        " host { input u; output x; run until done > 0 max 3; } }"
    )
    (d,) = [d for d in diags_of(src) if d.code == "E0302"]
    # " host { input u; output x; run until " is 37 characters: `done` starts at column 38
    assert (d.span.line, d.span.col) == (2, 38)
    assert "no program targets or consumes `done`, and none is an input" in render(d, src)


def _w0102(src: str) -> list[str]:
    return [d.message for d in diags_of(src) if d.code == "W0102"]


@pytest.mark.parametrize(
    "init,value",
    [
        # the enzyme's start folded by hand from its constant expression
        ("0 - 3 * 2 / 4", "-1.5"),  # 3*2 = 6, 6/4 = 1.5
        ("2 ^ 2 - 4", "0"),
        ("(1 < 2) - (2 <= 1) - 1", "0"),  # comparisons are 1 or 0
        ("1 / 4 - 0.5", "-0.25"),
        ("-(1 + 1)", "-2"),
        ("min(1, -3) + max(0, 1)", "-2"),
        ("(2 < 2) + (2 <= 2) - 2", "-1"),  # strict and not strict
        ("(3 > 3) + (3 >= 3) + (2 == 2) + (2 != 2) - 3", "-1"),
    ],
)
def test_w0102_folds_the_enzyme_start(init: str, value: str) -> None:
    src = f"system S {{ membrane m {{ var x = 1, y; enzyme e = {init}; x [e ->] 1|y; }} }}"
    assert _w0102(src) == [f"this program can never fire: its enzyme `e` is always {value}"]


@pytest.mark.parametrize("init", ["1 - 0.5", "2 * 3 - 5", "(2 > 1)", "3 / 2 - 1"])
def test_w0102_not_given_for_a_positive_start(init: str) -> None:
    src = f"system S {{ membrane m {{ var x = 1, y; enzyme e = {init}; x [e ->] 1|y; }} }}"
    assert _w0102(src) == []


@pytest.mark.parametrize(
    "feed,fires",
    [
        # what a second program sends into x, the value the gated program reads: W0102 only
        # if x provably stays >= 0 (then e = 0 is never above min(x))
        ("y ^ 2", False),  # an even power of anything is >= 0
        ("y ^ 3", True),  # y may be negative (an input)
        ("y * y", True),  # not recognised as a square: over-approximated
        ("x - 1", True),
        ("x - 0", False),
        ("-2", True),
        ("-0.5", True),  # a negative constant below 1 in magnitude too
        ("-0", False),
        ("x + 1", False),
        ("(y < 0)", False),  # a comparison is 0 or 1
        ("abs(y)", False),
        ("0.5", False),  # a positive constant
        ("0", False),
    ],
)
def test_w0102_follows_what_may_go_negative(feed: str, fires: bool) -> None:
    src = (
        "system S { membrane m { var x = 1, y, z; enzyme e = 0;"
        f" x [e ->] 1|z; {feed} -> 1|x; }} host {{ input y; output z; }} }}"
    )
    assert bool(_w0102(src)) == (not fires), src


@pytest.mark.parametrize(
    "program,fate",
    [
        ("x -> 1|y;", "it only ever keeps its value or is consumed to 0"),  # x is read
        ("y -> 1|y;", "it always reads its initial value"),  # x is never touched
    ],
)
def test_w0104_says_why_an_output_never_changes(program: str, fate: str) -> None:
    src = f"system S {{ membrane m {{ var x = 1, y = 2; {program} }} host {{ output x, y; }} }}"
    (d,) = [d for d in diags_of(src) if d.code == "W0104"]
    assert "`x`" in d.message and fate in render(d, src)


@pytest.mark.parametrize(
    "label,hint",
    [
        ("restore", "parameters never change, so they need no restoring"),
        ("input", "set parameters at load time (--set NAME=VALUE)"),
    ],
)
def test_e0301_hint_for_a_listed_parameter(label: str, hint: str) -> None:
    src = (
        "system S { param k = 1; membrane m { var x; k -> 1|x; }"
        f" host {{ {label} k; output x; }} }}"
    )
    (d,) = [d for d in diags_of(src) if d.code == "E0301"]
    assert hint in render(d, src)


@pytest.mark.parametrize(
    "start,fires",
    [("0.5", False), ("0", False), ("-0.5", True), ("k", True)],  # k: a user may override it
)
def test_w0102_reads_the_start_values(start: str, fires: bool) -> None:
    src = (
        "system S { param k = 1; membrane m {"
        f" var x = {start}, z; enzyme e = 0; x [e ->] 1|z; }} }}"
    )
    assert bool(_w0102(src)) == (not fires), src


def test_tree_without_a_root_anchors_at_the_first_membrane() -> None:
    nodes = [("m1", _s(3)), ("m2", _s(5))]
    ds = check_membrane_tree(nodes, [("m1", "m2", _s(7)), ("m2", "m1", _s(8))])
    (root,) = [d for d in ds if d.code == "E0105"]
    assert root.span == _s(3)


def test_e0211_counts_unary_minus_levels() -> None:
    NOWHERE = Span("<built>", 0, 0, 0, 0)  # noqa: N806
    e: ast.Expr = ast.Name(NOWHERE, "x")
    for _ in range(150):  # 150 minus signs over a name: 151 levels
        e = ast.Unary(NOWHERE, "-", e)
    decl = ast.VarDecl("x", ast.VAR, ast.Num(NOWHERE, 1.0), NOWHERE)
    prog = ast.Program(e, (ast.Target(1.0, "x", NOWHERE),), NOWHERE)
    system = ast.System(
        "S", NOWHERE, ast.Membrane("m", NOWHERE, NOWHERE, decls=(decl,), programs=(prog,))
    )
    (d,) = check(system)
    assert d.message == "this expression is nested 151 levels deep; the limit is 150"


def test_e0211_counts_call_levels() -> None:
    NOWHERE = Span("<built>", 0, 0, 0, 0)  # noqa: N806
    e: ast.Expr = ast.Name(NOWHERE, "x")
    for _ in range(150):  # abs(abs(...abs(x))): 151 levels
        e = ast.Call(NOWHERE, "abs", (e,))
    decl = ast.VarDecl("x", ast.VAR, ast.Num(NOWHERE, 1.0), NOWHERE)
    prog = ast.Program(e, (ast.Target(1.0, "x", NOWHERE),), NOWHERE)
    system = ast.System(
        "S", NOWHERE, ast.Membrane("m", NOWHERE, NOWHERE, decls=(decl,), programs=(prog,))
    )
    assert [d.message for d in check(system)] == [
        "this expression is nested 151 levels deep; the limit is 150"
    ]


def test_unary_chains_count_in_the_depth_limit() -> None:
    # - - ... - x, n minus signs: n + 1 levels (each minus one, the name one)
    from penps.diagnostics import NOWHERE

    def system(n: int) -> ast.System:
        e: ast.Expr = ast.Name(NOWHERE, "x")
        for _ in range(n):
            e = ast.Unary(NOWHERE, "-", e)
        decl = ast.VarDecl("x", ast.VAR, ast.Num(NOWHERE, 1.0), NOWHERE)
        prog = ast.Program(e, (ast.Target(1.0, "x", NOWHERE),), NOWHERE)
        return ast.System(
            "S", NOWHERE, ast.Membrane("m", NOWHERE, NOWHERE, decls=(decl,), programs=(prog,))
        )

    assert check(system(149)) == []
    (d,) = check(system(150))
    assert d.message == "this expression is nested 151 levels deep; the limit is 150"


def test_right_nested_chains_count_in_the_depth_limit() -> None:
    # x + (x + (... + x)): n names, n levels, nested to the right this time
    from penps.diagnostics import NOWHERE

    def system(n: int) -> ast.System:
        e: ast.Expr = ast.Name(NOWHERE, "x")
        for _ in range(n - 1):
            e = ast.Binary(NOWHERE, "*", ast.Name(NOWHERE, "x"), e)
        decl = ast.VarDecl("x", ast.VAR, ast.Num(NOWHERE, 1.0), NOWHERE)
        prog = ast.Program(e, (ast.Target(1.0, "x", NOWHERE),), NOWHERE)
        return ast.System(
            "S", NOWHERE, ast.Membrane("m", NOWHERE, NOWHERE, decls=(decl,), programs=(prog,))
        )

    assert check(system(150)) == []
    (d,) = check(system(151))
    assert d.message == "this expression is nested 151 levels deep; the limit is 150"


def test_positions_of_diagnostics_on_the_first_line() -> None:
    # counted by hand: `foo` starts at column 32, `0` after `run ` at column 70; the function's
    # span is its name (3 characters), not the whole call `foo(x)`
    src = "system S { membrane m { var x; foo(x) -> 1|x; } host { output x; run 0; } }"
    by_code = {d.code: d.span for d in diags_of(src)}
    assert (by_code["E0206"].line, by_code["E0206"].col, by_code["E0206"].end_col) == (1, 32, 35)
    assert (by_code["E0303"].line, by_code["E0303"].col) == (1, 70)


def _notes(src: str, code: str) -> list[tuple[str, ...]]:
    return [d.notes for d in diags_of(src) if d.code == code]


def test_e0212_says_what_each_enzymatic_mode_is_for_a_plain_membrane() -> None:
    def notes(mode: str) -> str:
        src = f"system S {{ membrane m {mode} {{ var x; x -> 1|x; }} }}"
        ((note,),) = _notes(src, "E0212")
        return note

    assert notes("sequential").endswith("; for it, `sequential` is `random`")
    assert notes("all").endswith("; for it, `all` is `parallel`")
    assert notes("one-parallel") == "a plain membrane is `random` (the default) or `parallel`"


def test_e0205_advises_scaling_only_for_an_overflow() -> None:
    zero = "system S { membrane m { var x, y; x -> 1|x + -1|y; } }"
    big = "system S { membrane m { var x, y; x -> 1e308|x + 1e308|y; } }"
    (z,) = [d for d in diags_of(zero) if d.code == "E0205"]
    (b,) = [d for d in diags_of(big) if d.code == "E0205"]
    assert z.message.endswith("sum to zero") and "scale" not in " ".join(z.notes)
    assert b.message.endswith("sum to more than the largest float")
    assert b.notes[-1].endswith("; scale the coefficients down (only their ratios matter)")


def test_names_read_only_by_the_halting_condition_are_used() -> None:
    # `lim` (a parameter) and `done` (an enzyme) appear only in `run until`: neither is
    # unused (W0103, W0101), and the condition reads a value a program changes
    src = (
        "system S { param lim = 3; membrane m { var x, done; x + 1 -> 1|x; }"
        " host { output x; run until x > lim + done max 5; } }"
    )
    assert [d.code for d in diags_of(src) if d.code.startswith("W01")] == []
    # the same names unused anywhere are reported: the test above can fail
    unused = "system S { param lim = 3; membrane m { var x, done; x + 1 -> 1|x; } }"
    codes = sorted(d.code for d in diags_of(unused) if d.code.startswith("W01"))
    assert codes == ["W0101", "W0103"]


def test_suggestions_are_the_three_nearest_names() -> None:
    src = "system S { membrane m { var speed1, speed2, speed3, speed4, y; speedx -> 1|y; } }"
    (d,) = [d for d in diags_of(src) if d.code == "E0101"]
    assert d.notes[0].startswith("did you mean ") and d.notes[0].count("`speed") == 3
