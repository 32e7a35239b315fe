"""Guards (`F -> 1|y when C;`) and zero-reset membranes: syntax, checks, semantics, every
engine, the printer and the `.pep` export (docs/language.md "Guards", docs/semantics.md)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from penps import ast
from penps.diagnostics import CompileError
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.check import check
from penps.frontend.lower import lower
from penps.frontend.printer import to_penps, to_pep
from penps.frontend.syntax import parse, recovering_parse
from penps.runtime import System

GUARDED = """system G {
    param k = 2;
    membrane m parallel {
        var x = 5, y = 0, g = 1, c = 0;
        x -> 1|y when g > 0 and c < k;       # g is read, not consumed
        c + 1 -> 1|c;
        y -> 1|g when not (y == 0 or c < 3);
    }
}
"""


def values(src: str, steps: int, engine: str = "interp", name: str = "t.penps") -> list[dict]:
    irs = lower(parse(src, name), src, name)
    s = System(irs, engine)
    out = [s.values()]
    for _ in range(steps):
        s.step()
        out.append(s.values())
    return out


def test_the_guard_is_in_the_ast_with_its_spans() -> None:
    p = parse(GUARDED, "t.penps").skin.programs[0]
    assert p.guard is not None
    assert isinstance(p.guard, ast.Binary) and p.guard.op == "and"
    assert (p.guard.span.line, p.guard.span.col) == (5, 23)
    assert p.span.end_col == p.guard.span.end_col  # the program's span takes the guard in
    neg = parse(GUARDED, "t.penps").skin.programs[2].guard
    assert isinstance(neg, ast.Unary) and neg.op == "not"
    assert isinstance(neg.operand, ast.Binary) and neg.operand.op == "or"


def test_the_fast_and_the_recovering_parser_agree_on_guards() -> None:
    src = GUARDED.replace("parallel {", "parallel zero-reset {")
    assert parse(src, "t.penps") == recovering_parse(src, "t.penps")
    assert parse(src, "t.penps").skin.zero_reset


def test_a_guarded_trace_by_hand() -> None:
    rows = values(GUARDED, 5)
    # step 1: 1 > 0 and 0 < 2: x (5) goes to y and is consumed; g is not; c counts
    assert rows[1] == {"x": 0.0, "y": 5.0, "g": 1.0, "c": 1.0}
    # step 2: the first guard holds (c = 1 < 2) but x is 0 now
    assert rows[2] == {"x": 0.0, "y": 5.0, "g": 1.0, "c": 2.0}
    # step 3: c = 2, so `not (y == 0 or c < 3)` is false; step 4: c = 3, y goes to g
    assert rows[3]["g"] == 1.0 and rows[4] == {"x": 0.0, "y": 0.0, "g": 6.0, "c": 4.0}


def test_a_guard_with_an_enzyme_needs_both() -> None:
    src = """system E { membrane m {
        var x = 2, y = 0, h = 0; enzyme e = 3;
        x [e ->] 1|y when h > 0;
        h + 1 -> 1|h;
    } }"""
    rows = values(src, 2)
    assert rows[1]["y"] == 0.0 and rows[1]["x"] == 2.0  # gate open (3 > 2), guard not
    assert rows[2]["y"] == 2.0 and rows[2]["x"] == 0.0  # both hold


def test_a_guard_never_fails_it_is_ieee() -> None:
    # 1/x with x = 0 is inf in a guard (no runtime error); the production stays checked
    src = """system D { membrane m parallel {
        var x = 0, y = 0, z = 0;
        1 -> 1|y when x != 0 and 1 / x > 2;
        1 -> 1|z when 1 / x > 2;
    } }"""
    rows = values(src, 1)
    assert rows[1] == {"x": 0.0, "y": 0.0, "z": 1.0}


def test_zero_reset_keeps_host_inputs_and_clears_the_rest() -> None:
    src = """system Z {
        membrane m parallel zero-reset {
            var u = 1, a = 3, b = 7, c = 0;
            a + 1 -> 1|a;
            u + 0 * b -> 1|c;
        }
        host { input u; output c; }
    }"""
    irs = lower(parse(src, "z.penps"), src, "z.penps")
    s = System(irs, "interp")
    s.step()
    # a: consumed and sent 4; b: reset (read, consumed); c: reset, then gets u; u consumed
    assert s.values() == {"u": 0.0, "a": 4.0, "b": 0.0, "c": 1.0}
    s.reset()
    s["u"] = 2.0
    s["b"] = 5.0
    s.step()
    assert s.values() == {"u": 0.0, "a": 4.0, "b": 0.0, "c": 2.0}
    # without zero-reset, c accumulates
    plain = values(src.replace(" zero-reset", ""), 2)
    assert [r["c"] for r in plain] == [0.0, 1.0, 1.0]
    reset = values(src, 2)
    assert [r["c"] for r in reset] == [0.0, 1.0, 0.0]


def test_an_input_nothing_reads_survives_zero_reset() -> None:
    src = """system Z {
        membrane m parallel zero-reset { var u = 4, v = 1; v -> 1|v; }
        host { input u; output v; }
    }"""
    assert values(src, 3)[3] == {"u": 4.0, "v": 1.0}
    assert values(src.replace("input u; ", ""), 1)[1] == {"u": 0.0, "v": 1.0}


MODES_SRC = """system M {
    membrane a {
        var x = 1, y = 2, z = 0; enzyme e = 10, f = 0.5;
        x [e ->] 1|z when y > 1;
        y [e ->] 1|z when x < 0;
        x + y [f ->] 1|z when z >= 0;
        membrane b random { var p = 1, q = 0; p -> 1|q when q < 5; q -> 1|p when p > q; }
        membrane c parallel zero-reset {
            var r = 2, s = 3, w = 4;
            r * s -> 1|r + 1|w when s > 1;
            0.5 * r -> 1|s + 2|w when w < 30;
        }
    }
}"""


@pytest.mark.parametrize("mode", ["all", "sequential", "one-parallel"])
@pytest.mark.parametrize("engine", ["jit", "array"])
def test_every_engine_equals_the_interpreter_in_every_mode(mode: str, engine: str) -> None:
    src = MODES_SRC.replace("membrane a {", f"membrane a {mode} {{")
    irs = lower(parse(src, "m.penps"), src, "m.penps")
    for seed in (1, 2, 3):
        ref, other = System(irs, "interp", seed=seed), System(irs, engine, seed=seed)
        for _ in range(12):
            ref.step()
            other.step()
            assert np.array_equal(ref.state, other.state)


def test_errors_in_productions_of_guarded_programs_agree() -> None:
    src = """system F { membrane m parallel {
        var x = 1, y = 0, c = 0;
        x / y -> 1|x when c > 1;
        c + 1 -> 1|c;
    } }"""
    irs = lower(parse(src, "f.penps"), src, "f.penps")
    messages = []
    for engine in ("interp", "jit", "array"):
        s = System(irs, engine)
        s.step()
        s.step()
        with pytest.raises(PenpsRuntimeError) as info:
            s.step()
        messages.append(str(info.value))
    assert len(set(messages)) == 1 and "at step 3" in messages[0]


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler (cc)")
def test_the_c_back_end_runs_guards_and_zero_reset(tmp_path) -> None:
    from test_cbackend import assert_same_trace, build

    for mode in ("all", "sequential", "one-parallel"):
        src = MODES_SRC.replace("membrane a {", f"membrane a {mode} {{")
        irs = lower(parse(src, "m.penps"), src, "m.penps")
        exe = build(irs, tmp_path / mode.replace("-", "_"))
        assert_same_trace(irs, exe, 15, 7, False)


# ---------------------------------------------------------------- diagnostics


def codes(src: str) -> list[tuple[str, int, int]]:
    system = recovering_parse(src, "c.penps")
    return [(d.code, d.span.line, d.span.col) for d in check(system)]


def test_a_number_where_a_condition_is_needed() -> None:
    src = "system S { membrane m parallel { var x, y; x -> 1|y when x; } }"
    assert ("E0213", 1, 58) in codes(src)
    src = "system S { membrane m parallel { var x, y; x -> 1|y when x > 0 and y; } }"
    assert ("E0213", 1, 68) in codes(src)


def test_a_condition_where_a_number_is_needed() -> None:
    src = "system S { membrane m parallel { var x, y; (x > 0 and y > 0) -> 1|y; } }"
    assert ("E0214", 1, 45) in codes(src)
    src = "system S { membrane m parallel { var x = not 1 > 0, y; x -> 1|y; } }"
    assert ("E0214", 1, 42) in [c for c in codes(src)]


def test_a_guard_that_can_never_hold() -> None:
    src = "system S { membrane m parallel { var x, y; x -> 1|y when x > 3 and x < 2; } }"
    assert ("W0215", 1, 58) in codes(src)
    src = "system S { membrane m parallel { var x, y; x -> 1|y when 1 > 2 or x < 2 and 2 < x; } }"
    assert ("W0215", 1, 58) in codes(src)
    # satisfiable: no warning
    for guard in (
        "x > 3 and x < 4",
        "x > 3 or x < 2",
        "not (x > 3 and x < 2)",
        "x >= 2 and x <= 2",
    ):
        src = f"system S {{ membrane m parallel {{ var x, y; x -> 1|y when {guard}; }} }}"
        assert not [c for c in codes(src) if c[0] == "W0215"], guard


def test_a_guard_reads_only_its_own_membrane() -> None:
    src = """system S { membrane m parallel { var x, y; x -> 1|y when z > 0;
        membrane n parallel { var z; } } }"""
    assert any(c[0] == "E0201" for c in codes(src))
    src = "system S { membrane m parallel { var x, y; x -> 1|y when w > 0; } }"
    assert any(c[0] == "E0101" for c in codes(src))


def test_the_diagnostic_has_a_caret_under_the_guard() -> None:
    src = "system S { membrane m parallel { var x, y; x -> 1|y when x; } }\n"
    with pytest.raises(CompileError) as info:
        from penps.pipeline import load_text

        load_text(src, "c.penps")
    text = str(info.value)
    assert "c.penps:1:58: error[E0213]" in text
    source, caret = text.splitlines()[1:3]
    assert source.endswith(src.rstrip("\n")) and caret.index("^") == source.index("when x;") + 5


# ---------------------------------------------------------------- printer, .pep


def test_to_penps_round_trips_guards_and_zero_reset() -> None:
    src = GUARDED.replace("parallel {", "parallel zero-reset {")
    first = parse(src, "t.penps")
    text = to_penps(first)
    assert "when g > 0 and c < k;" in text
    assert "when not (y == 0 or c < 3);" in text
    assert "membrane m parallel zero-reset {" in text
    again = parse(text, "u.penps")
    assert to_penps(again) == text
    assert values(text, 6) == values(src, 6)


def test_to_penps_brackets_what_precedence_needs() -> None:
    src = """system P { membrane m parallel { var a, b, c;
        a -> 1|b when (a > 0 or b > 0) and not c > 1;
        a -> 1|c when a > 0 or b > 0 and c > 0;
    } }"""
    text = to_penps(parse(src, "p.penps"))
    assert "when (a > 0 or b > 0) and not c > 1;" in text
    assert "when a > 0 or b > 0 and c > 0;" in text


@pytest.mark.parametrize(
    "src, what",
    [
        ("system S { membrane m { var x, y; x -> 1|y when x > 0; } }", "guard"),
        ("system S { membrane m random zero-reset { var x, y; x -> 1|y; } }", "zero-reset"),
    ],
)
def test_the_pep_export_refuses_guards_and_zero_reset(src: str, what: str) -> None:
    with pytest.raises(CompileError) as info:
        to_pep(parse(src, "s.penps"), {"s.penps": src})
    assert what in str(info.value).splitlines()[0] and "E0420" in str(info.value)


def test_guard_values_are_not_finite_checked() -> None:
    # a guard value is 1.0 or 0.0 whatever its operands: nan and inf compare
    src = """system N { membrane m parallel {
        var x = 0, y = 0;
        1 -> 1|y when 0 * (1 / x) == 0 or 1 / x > 1e308;
    } }"""
    assert values(src, 1)[1]["y"] == 1.0  # nan == 0 is false, inf > 1e308 is true


def test_the_editor_index_sees_the_names_a_guard_reads() -> None:
    from penps.lsp.index import Index

    index = Index(parse(GUARDED, "t.penps"), GUARDED)
    hit = index.at(5, 23)  # `g` in `when g > 0 and c < k`
    assert hit is not None and hit.symbol is not None and hit.symbol.name == "g"
    k = index.at(5, 37)
    assert k is not None and k.symbol is not None and k.symbol.name == "k"
