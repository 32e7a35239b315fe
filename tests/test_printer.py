"""The printers: expression bracketing, comments carried over, what .pep cannot express,
and round trips (pep -> penps -> parse and penps -> pep -> parse give the same trace),
including a hypothesis test over random .pep-expressible models."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pep_trace import same_trace, trace

from penps import ast
from penps.diagnostics import NOWHERE, CompileError
from penps.engines import interp
from penps.frontend import check, pep, printer, syntax

FIXTURES = Path(__file__).parent / "fixtures" / "pep"
VALID_PEP = sorted(
    p
    for p in FIXTURES.glob("*.pep")
    if not p.name.endswith("_invalid.pep")
    and p.name not in ("random_choice.pep", "unicode_names.pep")  # penps names are ASCII
)


def native(text: str, name: str = "t.penps") -> ast.System:
    return syntax.parse(text, name)


# ---------------------------------------------------------------- expressions


def pep_e(src: str) -> ast.Expr:
    text = (
        "ps = { H = {m1}; structure = [m1 ]m1; "
        f"m1 = {{ var = {{a, b, c}}; pr = {{{src} -> 1|a}}; }}; }}"
    )
    return pep.parse(text, "e.pep").skin.programs[0].production


def penps_e(src: str) -> ast.Expr:
    text = f"system s {{ membrane m {{ var a, b, c; {src} -> 1|a; }} }}"
    return syntax.parse(text, "e.penps").skin.programs[0].production


@pytest.mark.parametrize(
    ("src", "penps_text"),
    [
        ("2^3^2", "(2^3)^2"),  # PeP's left-associative ^ keeps its meaning
        ("a^(b^c)", "a^b^c"),
        ("~2^2", "(-2)^2"),  # ~ binds tighter than ^
        ("~(2^2)", "-2^2"),
        ("a^~b", "a^(-b)"),
        ("a + b - c", "a + (b - c)"),  # PeP's + is looser than its -
        ("a - b + c", "a - b + c"),
        ("a * b / c", "a * (b / c)"),
        ("a - ~b", "a - (-b)"),
        ("~(~a)", "-(-a)"),
        ("1 == a < 2", "1 == (a < 2)"),  # chained comparisons get PeP's grouping, bracketed
        ("sin a^2", "sin(a)^2"),
        ("min((a) (b)) + atan2d((~a) (b))", "min(a, b) + atan2d(-a, b)"),
        ("(a < b) * 2", "(a < b) * 2"),
        ("0.1 + 2.5", "0.1 + 2.5"),
    ],
)
def test_pep_expressions_print_as_penps(src: str, penps_text: str) -> None:
    e = pep_e(src)
    assert printer.penps_expr(e) == penps_text
    assert strip(penps_e(penps_text)) == strip(e)


@pytest.mark.parametrize(
    ("src", "pep_text"),
    [
        ("2^3^2", "2^(3^2)"),
        ("(2^3)^2", "2^3^2"),
        ("-2^2", "~(2^2)"),
        ("(-2)^2", "~2^2"),
        ("a + b - c", "(a + b) - c"),  # PeP would read `a + b - c` as a + (b - c)
        ("a - b + c", "a - b + c"),
        ("a * b / c", "(a*b)/c"),
        ("a / b * c", "a/b*c"),
        ("min(a, b, c)", "min((min((a) (b))) (c))"),
        ("atan2(a, b) + sin(a)", "atan2((a) (b)) + sin(a)"),
        ("1e-3 * a", "0.001*a"),
        ("2.5e20 + a", "250000000000000000000.0 + a"),
    ],
)
def test_penps_expressions_print_as_pep(src: str, pep_text: str) -> None:
    e = penps_e(src)
    assert printer.pep_expr(printer._split_variadic(e)) == pep_text
    if "min(a, b, c)" not in src:
        assert strip(pep_e(pep_text)) == strip(e)


def strip(e: ast.Expr) -> object:
    """An expression without spans, for comparing trees from different sources."""
    if isinstance(e, ast.Num):
        return e.value
    if isinstance(e, ast.Name):
        return e.name
    if isinstance(e, ast.Unary):
        return ("neg", strip(e.operand))
    if isinstance(e, ast.Binary):
        return (e.op, strip(e.left), strip(e.right))
    if isinstance(e, ast.Call):
        return (e.func, *map(strip, e.args))
    raise TypeError(e)


def test_numbers_read_back_exactly() -> None:
    for v in [0.1, 1 / 3, 1e-300, 123456789.123, 2.5e20, 7.0, 1e15, 5e-324]:
        assert float(printer.pep_number(v)) == v
        assert float(printer.penps_number(v)) == v
        assert "e" not in printer.pep_number(v)


# ---------------------------------------------------------------- to_penps


def test_to_penps_keeps_comments_next_to_their_items() -> None:
    text = (FIXTURES / "pavel_buiu.pep").read_text()
    out = printer.to_penps(pep.parse(text, "pavel_buiu.pep"))
    lines = out.splitlines()
    assert (
        lines[0] == "# Pavel & Buiu (2011): the worked example of ENPS.md (its trace is in ENPS.md)"
    )
    assert lines[1].startswith("# converted from PeP's .pep format (pavel_buiu.pep)")
    i = lines.index("        # membrane 2")
    assert lines[i + 1].strip() == "membrane m2 {"
    var_line = next(ln for ln in lines if ln.strip().startswith("var x_1_1"))
    assert var_line.endswith("# variables used in the production function")
    assert any(ln.strip().startswith("enzyme e_1_1") and "# set of enzyme" in ln for ln in lines)


def test_comments_beside_h_go_to_the_top_and_pairs_go_above() -> None:
    text = (FIXTURES / "features.pep").read_text()
    system = pep.parse(text, "features.pep")
    lines = printer.to_penps(system, {"features.pep": text}).splitlines()
    at = lines.index("system feat {")
    assert lines[at + 1] == "    # spaces between names, a trailing comma"
    # two comments on the lines of one declaration go above it, in order
    v = next(i for i, ln in enumerate(lines) if ln.strip().startswith("var p = 3"))
    assert [ln.strip() for ln in lines[v - 2 : v]] == [
        "# no comma",
        "# braces, and a negative number with a space",
    ]


def test_to_penps_marks_global_programs_with_a_reason() -> None:
    text = (FIXTURES / "global_names.pep").read_text()
    out = printer.to_penps(pep.parse(text, "global_names.pep"))
    assert "global s + l -> 1|s + 1|l;" in out
    assert "# global: PeP's names are global, and this program reads `l` of `leaf`" in out
    assert "2 * m -> 1|m + 1|s;" in out and "global 2 * m" not in out
    assert "global d -> 1|l;" in out
    assert "sends to `l` of `leaf`" in out


def test_to_penps_refuses_penps_keywords_as_names() -> None:
    text = "ps = { H = {m1}; structure = [m1 ]m1; m1 = { var = {run, x}; }; }"
    with pytest.raises(CompileError) as info:
        printer.to_penps(pep.parse(text, "k.pep"))
    (d,) = info.value.diagnostics
    assert d.code == printer.E_NOT_PENPS and "`run` is a keyword" in d.message
    assert (d.span.line, d.span.col) == (1, text.index("run") + 1)


# ---------------------------------------------------------------- to_pep


def test_to_pep_names_everything_it_cannot_express() -> None:
    src = """system S {
    param k = 2;
    membrane skin {
        var x = k, cost = 1;
        enzyme e = 1;
        x -> 0.5|x + 1|cost;
        x [e ->] 1|x;
        membrane p parallel {
            var y;
            y -> 1|y;
        }
    }
    host { input x; output x; run 1; }
}
"""
    with pytest.raises(CompileError) as info:
        printer.to_pep(native(src, "s.penps"))
    got = [(d.span.line, d.message) for d in info.value.diagnostics]
    assert all(d.code == printer.E_NOT_PEP for d in info.value.diagnostics)
    text = "\n".join(m for _, m in got)
    assert "parameter `k`" in text
    assert "host interface" in text
    assert "`p` is `parallel`" in text
    assert "the initial value of `x` is not a number" in text
    assert "`cost` starts with the function name `cos`" in text
    assert "coefficient 0.5 of `x` is not a whole number" in text
    assert "a program without an enzyme in membrane `skin`" in text
    assert len(got) == 7


def test_to_penps_refuses_names_penps_cannot_spell() -> None:
    text = (FIXTURES / "unicode_names.pep").read_text()
    with pytest.raises(CompileError) as info:
        printer.to_penps(pep.parse(text, "unicode_names.pep"))
    got = [(d.code, d.span.line, d.message.split("`")[1]) for d in info.value.diagnostics]
    assert got == [("E0421", 12, "viteză"), ("E0421", 13, "θ")]
    # straight back to .pep they are fine
    again = printer.to_pep(pep.parse(text, "unicode_names.pep"))
    assert "var = {viteză};" in again


def test_to_pep_refuses_functions_pep_lacks() -> None:
    src = "system S { membrane m { var x = 1; exp(x) + floor(x) -> 1|x; } }"
    with pytest.raises(CompileError) as info:
        printer.to_pep(native(src))
    messages = [d.message for d in info.value.diagnostics]
    assert messages == [
        "`exp` is not one of PeP's functions: PeP would read it as a name",
        "`floor` is not one of PeP's functions: PeP would read it as a name",
    ]


def test_to_pep_refuses_pep_keywords_as_names() -> None:
    src = "system S { membrane m { var E, var0; } }"
    with pytest.raises(CompileError) as info:
        printer.to_pep(native(src))
    assert len(info.value.diagnostics) == 2


def test_to_pep_keeps_the_file_layout() -> None:
    text = (FIXTURES / "features.pep").read_text()
    system = pep.parse(text, "features.pep")
    again = pep.parse(printer.to_pep(system), "again.pep")
    assert again.layout == system.layout


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("path", VALID_PEP, ids=lambda p: p.stem)
def test_pep_to_penps_and_back_gives_the_same_trace(path: Path) -> None:
    text = path.read_text()
    system = pep.parse(text, path.name)
    want = run(system, text)
    # straight back to .pep: a name declared twice is written twice, in PeP's order
    direct = printer.to_pep(system)
    assert run(pep.parse(direct, path.stem + ".direct.pep"), direct) == want
    # penps cannot declare a name twice: `m.x` (a .pep declaration PeP never uses) is
    # written `m_x` (these fixtures have no other `m_x`)
    want = unqualified(want)
    penps_text = printer.to_penps(system)
    via_penps = native(penps_text, path.stem + ".penps")
    assert run(via_penps, penps_text) == want
    pep_text = printer.to_pep(via_penps)
    back = pep.parse(pep_text, path.stem + ".back.pep")
    assert run(back, pep_text) == want
    # the converted files are fixpoints of conversion (up to the banner line)
    assert body(printer.to_pep(back)) == body(pep_text)
    assert body(printer.to_penps(native(penps_text))) == body(penps_text)


def unqualified(t: object) -> object:
    return {k.replace(".", "_"): v for k, v in t.items()} if isinstance(t, dict) else t


def body(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if not ln.startswith("# converted from")]


def test_penps_to_pep_and_back_gives_the_same_trace() -> None:
    path = FIXTURES / "native_roundtrip.penps"
    text = path.read_text()
    system = native(text, path.name)
    want = run(system, text, steps=6)
    pep_text = printer.to_pep(system)
    via_pep = pep.parse(pep_text, "native_roundtrip.pep")
    assert run(via_pep, pep_text, steps=6) == want
    penps_text = printer.to_penps(via_pep)
    assert run(native(penps_text), penps_text, steps=6) == want


def run(system: ast.System, text: str, steps: int = 4) -> object:
    """The trace, or the runtime error (its step and kind) if the run fails."""
    try:
        return trace(system, text, steps)
    except interp.PenpsRuntimeError as e:
        return ("error", e.step, e.kind)


# ---------------------------------------------------------------- random models

# PeP's functions only: PeP reads any other (exp, tanh, ...) as a name
_FUNCS1 = ["sin", "cos", "atan", "abs", "sqrt", "sind", "cosd", "atand", "tan", "acotd", "acot"]
_FUNCS2 = ["min", "max", "atan2", "atan2d"]


def _num(value: float) -> ast.Num:
    return ast.Num(NOWHERE, value)


@st.composite
def expressions(draw: st.DrawFn, names: list[str], depth: int = 3) -> ast.Expr:
    if depth == 0 or draw(st.integers(0, 3)) == 0:
        if names and draw(st.booleans()):
            return ast.Name(NOWHERE, draw(st.sampled_from(names)))
        v = draw(st.sampled_from([0, 1, 2, 3, 0.5, 0.25, 1.5, 10, 0.1]))
        return _num(float(v))
    kind = draw(st.sampled_from(["bin", "bin", "bin", "neg", "f1", "f2", "cmp"]))
    sub = expressions(names, depth - 1)
    if kind == "bin":
        op = draw(st.sampled_from(["+", "-", "*", "/", "^"]))
        return ast.Binary(NOWHERE, op, draw(sub), draw(sub))
    if kind == "neg":
        return ast.Unary(NOWHERE, "-", draw(sub))
    if kind == "cmp":
        op = draw(st.sampled_from(list(ast.COMPARISONS)))
        return ast.Binary(NOWHERE, op, draw(sub), draw(sub))
    if kind == "f1":
        return ast.Call(NOWHERE, draw(st.sampled_from(_FUNCS1)), (draw(sub),))
    return ast.Call(NOWHERE, draw(st.sampled_from(_FUNCS2)), (draw(sub), draw(sub)))


@st.composite
def pep_models(draw: st.DrawFn) -> ast.System:
    """A random system that .pep can express (the printers' domain)."""
    n = draw(st.integers(1, 4))
    parent = [None] + [draw(st.integers(0, i - 1)) for i in range(1, n)]
    enzymatic = [draw(st.booleans()) for _ in range(n)]
    vars_ = [[f"x{i}_{j}" for j in range(draw(st.integers(1, 3)))] for i in range(n)]
    enzymes = [
        [f"e{i}_{j}" for j in range(draw(st.integers(1, 2)))] if enzymatic[i] else []
        for i in range(n)
    ]
    every = [v for vs in vars_ for v in vs] + [e for es in enzymes for e in es]
    owner = {v: i for i in range(n) for v in vars_[i] + enzymes[i]}
    children = {i: [k for k in range(n) if parent[k] == i] for i in range(n)}

    def init() -> ast.Expr:
        return _num(draw(st.sampled_from([0.0, 1.0, 2.0, 3.5, -1.0, 0.125, 7.0, 12.0])))

    programs: list[list[ast.Program]] = []
    for i in range(n):
        own = vars_[i] + enzymes[i]
        near = {i, *children[i]} | ({parent[i]} if parent[i] is not None else set())
        progs = []
        count = draw(st.integers(0, 3 if enzymatic[i] else 2))
        for _ in range(count):
            pool = own if draw(st.integers(0, 4)) else every  # sometimes global reads
            production = draw(expressions(pool))
            tpool = [v for v in every if owner[v] in near] if draw(st.integers(0, 4)) else every
            targets = tuple(
                ast.Target(float(draw(st.integers(1, 4))), draw(st.sampled_from(tpool)), NOWHERE)
                for _ in range(draw(st.integers(1, 3)))
            )
            enzyme = None
            if enzymatic[i]:
                gates = enzymes[i] if draw(st.integers(0, 5)) else [e for es in enzymes for e in es]
                enzyme = ast.Name(NOWHERE, draw(st.sampled_from(gates)))
            reads = [x.name for x in ast.names_in(production)]
            nonlocal_ = (
                any(owner[r] != i for r in reads)
                or any(owner[t.name] not in near for t in targets)
                or (enzyme is not None and owner[enzyme.name] != i)
            )
            progs.append(ast.Program(production, targets, NOWHERE, enzyme, nonlocal_))
        programs.append(progs)

    def build(i: int) -> ast.Membrane:
        decls = tuple(ast.VarDecl(v, ast.VAR, init(), NOWHERE) for v in vars_[i]) + tuple(
            ast.VarDecl(e, ast.ENZYME, init(), NOWHERE) for e in enzymes[i]
        )
        return ast.Membrane(
            name=f"m{i}",
            span=NOWHERE,
            name_span=NOWHERE,
            decls=decls,
            programs=tuple(programs[i]),
            children=tuple(build(k) for k in children[i]),
        )

    return ast.System(name="gen", span=NOWHERE, skin=build(0))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pep_models(), st.integers(0, 2**32))
def test_random_models_give_the_same_trace_through_both_front_ends(
    model: ast.System, seed: int
) -> None:
    pep_text = printer.to_pep(model)
    penps_text = printer.to_penps(model)
    via_pep = pep.parse(pep_text, "gen.pep")
    via_penps = syntax.parse(penps_text, "gen.penps")
    want = run_seeded(model, "", seed)
    assert run_seeded(via_pep, pep_text, seed) == want
    assert run_seeded(via_penps, penps_text, seed) == want
    # the .pep front end marks `global` exactly where the model relies on it, and the
    # native checks accept both parses
    flags = [p.nonlocal_ for m in ast.membranes(via_pep) for p in m.programs]
    assert flags == [p.nonlocal_ for m in ast.membranes(model) for p in m.programs]
    for parsed in (via_pep, via_penps):
        assert not check.errors_of(check.check(parsed))


def run_seeded(system: ast.System, text: str, seed: int) -> object:
    try:
        t = trace(system, text, 3, seed=seed)
    except interp.PenpsRuntimeError as e:
        return ("error", e.step, e.kind)
    # NaN never equals itself; both front ends must agree on where it appears
    return {k: [("nan" if math.isnan(v) else v) for v in vs] for k, vs in t.items()}


def test_same_trace_helper() -> None:
    a = {"x": [1.0, 2.0]}
    assert same_trace(a, {"x": [1.0, 2.0]})
    assert not same_trace(a, {"x": [1.0, 2.0000001]})
    assert same_trace(a, {"x": [1.0, 2.0000000000001]}, rel=1e-9)


@st.composite
def lenient_spelling(draw: st.DrawFn, text: str) -> str:
    """``text`` (as to_pep writes it) respelled with PeP's leniencies, chosen at random:
    spaces or commas in lists, trailing commas, `- 2`, braces for value lists, `E` before
    `var`, no `;` after a block's last item, a statement split over two lines."""
    out: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        ln = lines[i]
        s = ln.strip()
        indent = ln[: len(ln) - len(ln.lstrip())]
        if s.startswith(("var = {", "E = {", "H = {")):
            head, body = s.split("{", 1)
            items = body[: body.index("}")].split(", ")
            sep = draw(st.sampled_from([", ", " ", ",", " , "]))
            tail = draw(st.sampled_from(["", ","]))
            ln = f"{indent}{head}{{{sep.join(items)}{tail}}};"
        elif s.startswith(("var0 = (", "E0 = (")):
            head, body = s.split("(", 1)
            minus = draw(st.sampled_from(["-", "- "]))
            items = [v.replace("-", minus) for v in body[:-2].split(", ")]
            o, c = draw(st.sampled_from([("(", ")"), ("{", "}")]))
            sep = draw(st.sampled_from([", ", " "]))
            ln = f"{indent}{head}{o}{sep.join(items)}{c};"
        elif s.startswith("pr = {") and " -> " in s and draw(st.booleans()):
            cut = s.index(" -> ") if "[" not in s else s.index(" [")
            ln = f"{indent}{s[:cut]}\n{indent}      {s[cut + 1 :]}"
        out.append(ln)
        i += 1
    # E before var: swap a block's `var` and `E` statements (with their value lists)
    joined = "\n".join(out)
    if draw(st.booleans()):
        joined = re.sub(
            r"(\n +var = \{[^\n]*\n +var0 = [^\n]*)(\n +E = \{[^\n]*\n +E0 = [^\n]*)",
            r"\2\1",
            joined,
        )
    # the `;` after the last item of a block may be left out
    if draw(st.booleans()):
        joined = re.sub(r";(\n +\};)", r"\1", joined)
    return joined + "\n"


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_peps_leniencies_do_not_change_the_model(data: st.DataObject) -> None:
    model = data.draw(pep_models())
    text = printer.to_pep(model)
    respelled = data.draw(lenient_spelling(text))
    plain = pep.parse(text, "plain.pep")
    lenient = pep.parse(respelled, "lenient.pep")
    assert lenient.layout == plain.layout
    assert run_seeded(lenient, respelled, 7) == run_seeded(plain, text, 7)
    assert body(printer.to_pep(lenient)) == body(text)
