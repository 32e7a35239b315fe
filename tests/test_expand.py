"""Indexed families: expansion into the same IR a hand-written model gives, located
diagnostics, bounded size, and the commands that show or export the expansion.
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_engines import assert_same_run

import penps
from penps import ir
from penps.cli import main
from penps.diagnostics import CompileError, render
from penps.frontend.expand import MAX_ITEMS, plain_name
from penps.pipeline import front

ROOT = Path(__file__).resolve().parent.parent
GRID = ROOT / "models" / "examples" / "grid_diffusion.penps"


def shape(system: ir.IRSystem, rename=lambda n: n) -> tuple:  # type: ignore[no-untyped-def]
    """Everything of an IR but places in the source (file, spans, hash)."""
    return (
        tuple((s.index, rename(s.name), s.kind, s.membrane) for s in system.slots),
        tuple((p.index, p.name, p.default) for p in system.params),
        system.init,
        tuple((m.index, rename(m.name), m.mode, m.parent, m.programs) for m in system.membranes),
        tuple(
            (p.index, p.membrane, p.production, p.reads, p.enzyme, p.repartition)
            for p in system.programs
        ),
        system.host,
    )


# ---------------------------------------------------------------- the same IR as by hand


def grid_by_hand(n: int) -> str:
    """The grid_diffusion example written out with plain names, as a generator would."""
    out = ["system GridDiffusion {", "    membrane skin parallel {"]
    cells = [(i, j) for i in range(n) for j in range(n)]
    for i, j in cells:
        out.append(f"        var inbox_{i}_{j} = ({i} == 0) * ({j} == 0);")
        out.append(f"        inbox_{i}_{j} -> 1|a_{i}_{j};")
        out.append(f"        membrane cell_{i}_{j} parallel {{")
        out.append(f"            var a_{i}_{j};")
        nb = [((i + 1) % n, j), ((i + n - 1) % n, j), (i, (j + 1) % n), (i, (j + n - 1) % n)]
        sends = " + ".join(f"1|inbox_{a}_{b}" for a, b in nb)
        out.append(f"            a_{i}_{j} -> 4|a_{i}_{j} + {sends};")
        out.append("        }")
    out += ["    }", "}"]
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("n", [1, 2, 5])
def test_grid_family_lowers_to_the_hand_written_ir(n: int) -> None:
    family = penps.load(GRID, params={"N": n})
    hand = penps.load_text(grid_by_hand(n), "hand.penps")
    assert len(family.ir.membranes) == n * n + 1
    assert shape(family.ir, plain_name) == shape(hand.ir)
    assert family.fixed == {"N": float(n)}


RING = """system Ring {
    param N = 5, k = 0.5;
    membrane skin {
        for i in 0..N-1 {
            var x[i] = i;
            membrane c[i] one-parallel {
                var y[i]; enzyme e[i] = N;
                for j in 0..1 { var z[i, j] = j; }
                k*y[i] + z[i, 0] [e[i] ->] 1|y[i] + 1|x[(i + 1) % N];
                z[i, 1] [e[i] ->] 1|z[i, 0];
            }
            x[i] -> 1|y[i];
        }
    }
    host { for i in 0..N-1 { input x[i]; output y[i]; } run 2; }
}
"""


def ring_by_hand(n: int) -> str:
    out = ["system Ring {", "    param k = 0.5;", "    membrane skin {"]
    for i in range(n):
        out.append(f"        var x_{i} = {i};")
        out.append(f"        membrane c_{i} one-parallel {{")
        out.append(f"            var y_{i}; enzyme e_{i} = {n};")
        out.append(f"            var z_{i}_0 = 0, z_{i}_1 = 1;")
        out.append(f"            k*y_{i} + z_{i}_0 [e_{i} ->] 1|y_{i} + 1|x_{(i + 1) % n};")
        out.append(f"            z_{i}_1 [e_{i} ->] 1|z_{i}_0;")
        out.append("        }")
        out.append(f"        x_{i} -> 1|y_{i};")
    ins = ", ".join(f"x_{i}" for i in range(n))
    outs = ", ".join(f"y_{i}" for i in range(n))
    out += ["    }", f"    host {{ input {ins}; output {outs}; run 2; }}", "}"]
    return "\n".join(out) + "\n"


def test_nested_families_with_modes_and_host_equal_the_hand_written_ir() -> None:
    family = penps.load_text(RING, "ring.penps")
    hand = penps.load_text(ring_by_hand(5), "hand.penps")
    assert shape(family.ir, plain_name) == shape(hand.ir)
    assert [p.name for p in family.ir.params] == ["k"]  # N is fixed by the expansion
    assert family.ir.membranes[1].mode == ir.ONE_PARALLEL


def test_a_fixed_parameter_set_at_load_expands_again() -> None:
    model = penps.load_text(RING, "ring.penps", params={"N": 3, "k": 2.0})
    assert len(model.ir.membranes) == 4 and model.params == {"k": 2.0}
    assert shape(penps.load_text(ring_by_hand(3)).ir) == shape(model.ir, plain_name)


def test_the_grid_conserves_its_amount_and_engines_agree() -> None:
    model = penps.load(GRID, params={"N": 4})
    jit, ref = model.compile(engine="jit"), model.compile(engine="interp")
    assert_same_run(jit, ref, 12)
    ref.reset()
    for _ in range(9):
        ref.step()
        assert abs(ref.state.sum() - 1.0) < 1e-12
    a = {s.name: ref[s.name] for s in model.ir.slots if s.name.startswith("a[")}
    assert a["a[0,1]"] == a["a[1,0]"] == a["a[0,3]"] == a["a[3,0]"]  # symmetric spread


# ---------------------------------------------------------------- diagnostics


def errors(text: str) -> list:  # type: ignore[type-arg]
    return [d for d in front(text, "f.penps").diagnostics if d.is_error]


def test_out_of_range_names_the_instance_and_the_family() -> None:
    text = """system S {
    param N = 8;
    membrane m {
        for i in 0..N-1 {
            var x[i] = i;
            x[i] -> 1|x[i + 1];
        }
    }
}
"""
    (d,) = errors(text)
    assert d.code == "E0603" and (d.span.line, d.span.col) == (6, 23)
    assert "`x[8]` is out of range: `x` is declared for [0..7]" in d.message
    assert "in `for i in 0..N - 1` at 4:9, with i = 7" in d.notes
    assert "6 |             x[i] -> 1|x[i + 1];" in render(d, text)


def test_a_checker_error_in_a_family_is_reported_once_for_all_instances() -> None:
    text = """system S {
    membrane m {
        for i in 0..3 { var x[i]; x[i] + nope -> 1|x[i]; }
    }
}
"""
    (d,) = errors(text)
    assert d.code == "E0101" and "`nope`" in d.message
    assert "in `for i in 0..3` at 3:9, with i = 0" in d.notes
    assert "the same in 3 more instances" in d.notes


def test_nested_instances_are_named_with_every_variable() -> None:
    text = """system S {
    membrane m {
        for i in 0..2 { for j in 0..i { var x[i, j]; } }
        x[2, 2] -> 1|x[1, 2];
    }
}
"""
    (d,) = errors(text)
    assert d.code == "E0603" and "(not every index in between)" in d.message


def test_membranes_of_a_family_get_distinct_names_or_an_error() -> None:
    text = "system S { membrane m { for i in 0..3 { membrane c[i % 2] { var v[i]; } } } }"
    (d,) = errors(text)
    assert d.code == "E0103" and "`c[0]`" in d.message
    assert any("with i = 2" in n for n in d.notes)


# ---------------------------------------------------------------- bounded size


@pytest.mark.parametrize(
    "body",
    [
        "for i in 0..10^18 { }",
        "for i in 0..10^9 { for j in 0..10^9 { var x[i, j]; } }",
        "for i in 0..2^20 { var x[i]; var y[i]; }",
        "for i in 0..9 { for j in 0..i * 10^6 { var x[i, j]; } }",  # grows with i
    ],
)
def test_an_expansion_beyond_the_limit_is_refused_quickly(body: str) -> None:
    t0 = time.perf_counter()
    (d,) = errors(f"system S {{ membrane m {{ {body} }} }}")
    assert d.code == "E0602" and str(MAX_ITEMS) in d.message
    assert time.perf_counter() - t0 < 60  # bounded work (a loaded 2-core machine)


def test_compile_time_values_are_bounded() -> None:
    (d,) = errors("system S { membrane m { for i in 0..2^100 { } } }")
    assert d.code == "E0601" and "power" in d.message
    (d,) = errors("system S { membrane m { for i in 0..2^60 * 2^60 { } } }")
    assert d.code == "E0601" and "2^62" in d.message


FAMILY_VOCAB = [
    "for", "in", "..", "{", "}", "[", "]", ",", ";", "i", "j", "N", "x", "y", "e", "c",
    "0", "1", "2", "-1", "+", "-", "*", "/", "%", "^", "(", ")", "var", "enzyme", "membrane",
    "->", "|", "1|", "[e ->]", "x[", "y[", "c[", "floor(", "max(", "one-parallel", "10^9",
]  # fmt: skip


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(FAMILY_VOCAB), max_size=40))
def test_fuzzed_family_syntax_gives_only_diagnostics(tokens: list[str]) -> None:
    text = "system S {\n param N = 3;\n membrane m {\n" + " ".join(tokens) + "\n }\n}\n"
    f = front(text, "fuzz.penps")
    for d in f.diagnostics:
        assert 1 <= d.span.line <= text.count("\n") + 1, d
        assert d.code[0] in "EW" and len(d.code) == 5
        render(d, text)
    if f.expanded is not None and not any(d.is_error for d in f.diagnostics):
        penps.load_text(text, "fuzz.penps")  # and lowers


# ---------------------------------------------------------------- commands


def test_emit_expanded_prints_a_model_that_gives_the_same_ir(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "ring.penps"
    src.write_text(RING)
    assert main(["compile", str(src), "--emit", "expanded", "--set", "N=3"]) == 0
    text = capsys.readouterr().out
    assert "for " not in text and "membrane c[2] one-parallel" in text
    again = penps.load_text(text, "again.penps")
    assert shape(again.ir) == shape(penps.load_text(RING, params={"N": 3}).ir)


def test_convert_to_pep_refuses_families_and_writes_the_expansion_with_expand(
    tmp_path, capsys
) -> None:  # type: ignore[no-untyped-def]
    text = """system Chain {
    membrane m {
        for i in 0..3 { var x[i] = i; x[i] [e ->] 1|x[(i + 1) % 4]; }
        enzyme e = 100;             # after the variables, as .pep lays them out
    }
}
"""
    src = tmp_path / "chain.penps"
    src.write_text(text)
    assert main(["convert", str(src), "--to", "pep", "-o", str(tmp_path / "a.pep")]) == 1
    err = capsys.readouterr().err
    assert "error[E0420]: an indexed family: .pep has no families" in err and "--expand" in err
    out = tmp_path / "b.pep"
    assert main(["convert", str(src), "--to", "pep", "--expand", "-o", str(out)]) == 0
    pep = penps.load(out)
    model = penps.load(src)
    assert [s.name for s in pep.ir.slots] == [plain_name(s.name) for s in model.ir.slots]
    a, b = pep.compile(engine="interp"), model.compile(engine="interp")
    a.step(5)
    b.step(5)
    np.testing.assert_array_equal(a.state, b.state)
    assert main(["convert", str(src), "--to", "penps"]) == 2  # families: only --expand


def test_plain_names_that_collide_are_refused(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "clash.penps"
    src.write_text(
        "system S { membrane m { enzyme e = 1; var x_1; for i in 0..1 { var x[i]; "
        "x[i] + x_1 [e ->] 1|x[i]; } } }"
    )
    assert main(["convert", str(src), "--to", "pep", "--expand"]) == 1
    assert "`x[1]` would be written `x_1`" in capsys.readouterr().err


def test_run_sets_a_fixed_parameter(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    assert main(["run", str(GRID), "--steps", "1", "--set", "N=2", "--engine", "interp"]) == 0
    header = capsys.readouterr().out.splitlines()[0].split()
    assert header == ["step", *[f"inbox[{i},{j}]" for i in (0, 1) for j in (0, 1)],
                      *[f"a[{i},{j}]" for i in (0, 1) for j in (0, 1)]]  # fmt: skip


@pytest.mark.slow
def test_the_grid_example_has_two_to_the_sixteen_membranes() -> None:
    model = penps.load(GRID)
    assert len(model.ir.membranes) == 2**16 + 1
    assert len(model.ir.slots) == len(model.ir.programs) == 2**17


def test_a_family_that_is_fine_stays_clean_of_errors() -> None:
    with pytest.raises(CompileError):
        penps.load_text("system S { membrane m { for i in 0..1 { var x[i]; x[i] -> 1|x[i+1]; } } }")


def test_graph_draws_a_family_once_with_its_count_and_unfolds_on_request(tmp_path, capsys) -> None:  # type: ignore[no-untyped-def]
    src = tmp_path / "ring.penps"
    src.write_text(RING)
    assert main(["graph", str(src)]) == 0
    folded = capsys.readouterr().out
    assert 'label="for i in 0..N - 1  (x5)"; style=dotted;' in folded
    assert 'label="c[i] (one-parallel)"' in folded and "c[3]" not in folded
    assert '"v:x[...]" [shape=ellipse, label="x[i]\\n[i]"]' in folded
    assert 'label="1 to x[(i + 1)%N]"' in folded
    assert main(["graph", str(src), "--unfold"]) == 0
    unfolded = capsys.readouterr().out
    assert "for i" not in unfolded
    assert all(f'label="c[{i}] (one-parallel)"' in unfolded for i in range(5))
    if shutil.which("dot"):
        for text in (folded, unfolded):
            out = subprocess.run(["dot", "-Tsvg"], input=text, capture_output=True, text=True)
            assert out.returncode == 0 and "<svg" in out.stdout, out.stderr


def test_the_grid_runs_on_the_array_engine_as_on_the_interpreter() -> None:
    model = penps.load(GRID, params={"N": 12})
    assert_same_run(model.compile(engine="array"), model.compile(engine="interp"), 6)
