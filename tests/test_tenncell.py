"""TENNCell YAML models (penps.frontend.tenncell) against TENNCell's own simulator.

Every model of ``tests/fixtures/tenncell/`` (TENNCell's examples, README there) is run by
``nnc-sim`` (the ``tenncell`` package, in the test extra) and by penps, in compute mode
(``nnc-sim X -c -s N --csv``) for a model without inputs and in IO mode (``nnc-sim X IN
OUT --csv-include-initial --csv-include-step``) for one with inputs: each value nnc-sim
prints, under the same column name, equals penps's to 1e-12 relative (nnc-sim prints 17
decimals: 1e-16 absolute). Generated models (guards, if blocks, FSMs, repeats,
zero-reset, functions) are compared the same way. Without ``nnc-sim`` these tests skip,
unless ``PENPS_REQUIRE_TENNCELL=1`` (CI), where a missing nnc-sim is a failure.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import random
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from runseed import RUN_SEED, reproduce_line

from penps.diagnostics import CompileError
from penps.frontend import tenncell
from penps.frontend.printer import to_penps, to_tenncell
from penps.frontend.syntax import parse
from penps.pipeline import load, load_text
from penps.runtime import System

NNC = shutil.which("nnc-sim") or (
    str(Path(sys.executable).parent / "nnc-sim")
    if (Path(sys.executable).parent / "nnc-sim").exists()
    else None
)
if NNC is None and os.environ.get("PENPS_REQUIRE_TENNCELL") != "1":
    pytest.skip(
        "nnc-sim (PyPI `tenncell`, in the test extra) is not installed", allow_module_level=True
    )

PENPS = shutil.which("penps") or str(Path(sys.executable).parent / "penps")
FIXTURES = Path(__file__).parent / "fixtures" / "tenncell"
FRAGMENTS = {"constants.yaml", "rules.yaml"}  # module.include fragments, not models
#: refused, with the reason (docs/tenncell.md)
REFUSED = {
    "math_functions_chain.yaml": "E0707",  # random()
}
#: a cycle of imports (local/cycle_a.yaml imports cycle_b.yaml, which imports it)
CYCLE = {"cycle_a.yaml", "cycle_b.yaml"}
MODELS = sorted(p for p in FIXTURES.rglob("*.yaml") if p.name not in FRAGMENTS | CYCLE)
#: models with imports (one TENNCell step is one host sample of several penps steps)
COMPOSED = {"python_composed_controller.yaml", "composed.yaml", "composed_io.yaml",
            "stage.yaml"}  # fmt: skip
STEPS = 30
#: inputs of the IO runs: every threshold of the examples is crossed (start > 0, x > 2,
#: x > 10, x > 20, ...)
PATTERN = [0.0, 1.0, 0.0, 3.0, 12.5, 25.0, -1.5, 0.0, 1.0, 21.0, 11.0, 2.5, 0.0, 7.25]


def load_text_tenncell(text: str):  # type: ignore[no-untyped-def]
    return load_text(text, "round.yaml", None, "yaml").ir


def nnc_rows(args: list[str]) -> list[dict[str, float]]:
    assert NNC is not None, "PENPS_REQUIRE_TENNCELL=1 but nnc-sim is not installed"
    done = subprocess.run([NNC, *args], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(io.StringIO(done.stdout))]


def input_csv(path: Path, names: list[str], rows: int = STEPS) -> Path:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(names)
        for k in range(rows):
            w.writerow([repr(PATTERN[(k + 3 * j) % len(PATTERN)]) for j in range(len(names))])
    return path


def penps_rows(path: Path, inputs: Path | None, engine: str = "interp") -> list[dict[str, float]]:
    model = load(path)
    system = System(model.ir, engine)
    names = [s.name for s in model.ir.slots]
    rows = [dict(zip(names, map(float, system.state), strict=True))]
    if inputs is None:
        for _ in range(STEPS):
            if path.name in COMPOSED:  # one TENNCell step: a sample (the inputs held)
                host = model.ir.host
                assert host is not None and host.max_steps > 1
                system.sample(system.state[list(host.inputs)])
            else:
                system.step()
            rows.append(dict(zip(names, map(float, system.state), strict=True)))
        return rows
    with inputs.open(newline="") as f:
        reader = csv.DictReader(f)
        host = model.ir.host
        assert host is not None
        for r in reader:
            system.sample(np.array([float(r[names[i]]) for i in host.inputs]))
            rows.append(dict(zip(names, map(float, system.state), strict=True)))
    return rows


def assert_same(theirs: list[dict[str, float]], ours: list[dict[str, float]]) -> None:
    assert len(theirs) == len(ours)
    for k, (t, o) in enumerate(zip(theirs, ours, strict=True)):
        assert t.pop("step") == k
        for name, v in t.items():
            assert name in o, f"nnc-sim column `{name}` is not a penps value"
            assert math.isclose(v, o[name], rel_tol=1e-12, abs_tol=1e-16), (
                f"{name} at step {k}: nnc-sim {v!r}, penps {o[name]!r}"
            )


def compare(path: Path, tmp: Path, engine: str = "interp") -> None:
    model = load(path)
    host = model.ir.host
    assert host is not None
    if not host.inputs:
        theirs = nnc_rows([str(path), "-c", "-s", str(STEPS), "--csv", "--csv-precision", "17"])
        assert_same(theirs, penps_rows(path, None, engine))
        return
    names = [model.ir.slots[i].name for i in host.inputs]
    inputs = input_csv(tmp / "in.csv", names)
    out = tmp / "nnc.csv"
    args = [str(path), str(inputs), str(out), "--csv-include-initial", "--csv-include-step"]
    nnc_rows([*args, "--csv-precision", "17"])
    theirs = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(out.open())]
    assert_same(theirs, penps_rows(path, inputs, engine))


@pytest.mark.parametrize("path", [p for p in MODELS if p.name not in REFUSED], ids=lambda p: p.stem)
def test_every_example_gives_nnc_sims_trace(path: Path, tmp_path: Path) -> None:
    compare(path, tmp_path)


@pytest.mark.parametrize(
    "name", ["fir.yaml", "fsm_counter.yaml", "ballistic_if.yaml", "composed.yaml",
             "composed_io.yaml", "zero_reset_input.yaml"],
)  # fmt: skip
def test_the_jit_gives_it_too(name: str, tmp_path: Path) -> None:
    compare(next(p for p in MODELS if p.name == name), tmp_path, "jit")


@pytest.mark.parametrize("name, code", sorted(REFUSED.items()))
def test_what_penps_refuses_is_one_line(name: str, code: str) -> None:
    path = next(p for p in MODELS if p.name == name)
    with pytest.raises(CompileError) as info:
        tenncell.parse_file(path)
    first = str(info.value).splitlines()[0]
    assert f"error[{code}]" in first and first.startswith(str(path) + ":")


def test_the_cli_io_mode_matches_nnc_sim(tmp_path: Path) -> None:
    path = next(p for p in MODELS if p.name == "fsm_dual.yaml")
    inputs = input_csv(tmp_path / "in.csv", ["stop", "start"])  # any column order
    out = tmp_path / "nnc.csv"
    nnc_rows([str(path), str(inputs), str(out), "--csv-include-initial", "--csv-include-step"])
    done = subprocess.run(
        [PENPS, "run", str(path), "--inputs", str(inputs), "--csv", "-",
         "--engine", "interp"],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    ours = list(csv.DictReader(io.StringIO(done.stdout)))
    theirs = list(csv.DictReader(out.open()))
    assert [list(r) for r in ours] == [list(r) for r in theirs]  # step, then the outputs
    assert [{k: float(v) for k, v in r.items()} for r in ours] == [
        {k: float(v) for k, v in r.items()} for r in theirs
    ]


# ---------------------------------------------------------------- bad YAML, one line each

BAD = [
    ("- a list", "E0702", "a TENNCell model is a YAML mapping", 1),
    ("cells: []\nrule: []\n", "E0709", "unknown section `rule`", 2),
    ("cells:\n  - id: 1\n    contents: [x = 1]\nrules:\n  - x + 1 -> K\n", "E0712", "`K`", 5),
    ("constants: {A: 2}\ncells:\n  - id: 1\n    contents: [x = B]\n", "E0705", "`B`", 4),
    ("cells:\n  - id: 1\n    contents: [x = 1]\n  - id: 2\n    contents: [x = 2]\n", "E0710",
     "`x` has an initial value already", 5),
    ("imports:\n  - module: a.yaml\n    as: a\ncells: []\n", "E0704", "cannot read `a.yaml`",
     2),
    ("cells:\n  - id: 1\n    contents: [x = 1]\nrules:\n  - x > | x -> x\n", "E0703", "", 5),
    ("cells: [\n", "E0701", "not valid YAML", 2),
]  # fmt: skip


@pytest.mark.parametrize("text, code, words, line", BAD, ids=[b[1] + b[2][:12] for b in BAD])
def test_bad_yaml_is_one_line(text: str, code: str, words: str, line: int) -> None:
    with pytest.raises(CompileError) as info:
        tenncell.parse(text, "bad.yaml")
    e = info.value
    assert len(e.diagnostics) == 1
    d = e.diagnostics[0]
    assert d.code == code and words in d.message and d.span.line == line, str(e)
    assert str(e).splitlines()[0].startswith(f"bad.yaml:{line}:")


def test_a_cli_error_on_yaml_is_a_line_not_a_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("cells:\n  - id: 1\n    contents: [x = 1]\nrules:\n  - x + 1 -> nope\n")
    done = subprocess.run([PENPS, "check", str(bad)], capture_output=True, text=True)
    assert done.returncode != 0
    said = done.stdout + done.stderr  # `check` prints its diagnostics on stdout
    assert f"{bad}:5:14: error[E0712]" in said and "Traceback" not in said


# ---------------------------------------------------------------- imports


def test_a_cycle_of_imports_is_one_line(tmp_path: Path) -> None:
    a = FIXTURES / "local" / "cycle_a.yaml"
    with pytest.raises(CompileError) as info:
        tenncell.parse_file(a)
    (d,) = info.value.diagnostics
    assert d.code == "E0704" and d.span.file.endswith("cycle_b.yaml") and d.span.line == 3
    assert d.message == "a cycle of imports: cycle_a.yaml -> cycle_b.yaml -> cycle_a.yaml"
    done = subprocess.run([PENPS, "check", str(a)], capture_output=True, text=True)
    assert done.returncode != 0 and "Traceback" not in done.stdout + done.stderr
    assert "cycle_b.yaml:3:13: error[E0704]: a cycle of imports" in done.stdout
    assert NNC is not None  # nnc-sim refuses it too
    theirs = subprocess.run([NNC, str(a), "-c", "-s", "1"], capture_output=True, text=True)
    assert "Import cycle detected" in theirs.stdout + theirs.stderr


def _child(tmp: Path) -> None:
    (tmp / "child.yaml").write_text(
        "cells:\n  - id: 1\n    contents: [i = 0, o = 1]\n    input: [i]\n"
        "    output: [o]\nrules:\n  - i + o * 0.5 -> o\n"
    )


BAD_IMPORTS = [
    ("imports:\n  - module: child.yaml\n    as: c\n    connections: {nope: 1}\n"
     "cells: []\n", "`nope` is not an input of import `c` (its inputs: i)", 4),
    ("imports:\n  - module: child.yaml\n    as: c\n    connections: {i: zz}\n"
     "cells: []\n", "`zz` is not a variable or a constant", 4),
    ("imports:\n  - module: child.yaml\n    as: c\ncells:\n  - id: 1\n"
     "    contents: [x = 0]\nrules:\n  - c.q -> x\n", "`c.q` is not an input or output", 8),
    ("imports:\n  - module: child.yaml\n    as: c\ncells:\n  - id: 1\n"
     "    contents: [x = 0]\nrules:\n  - k.o -> x\n", "there is no import `k`", 8),
    ("imports:\n  - module: child.yaml\n    as: c\n  - module: child.yaml\n    as: c\n"
     "cells: []\n", "a second import `c`", 5),
    ("imports:\n  - module: child.yaml\n    as: c\ncells:\n  - id: 1\n"
     "    contents: [x = 0]\nrules:\n  - x -> c.o\n", "the consumer `c.o`", 8),
]  # fmt: skip


@pytest.mark.parametrize("text, words, line", BAD_IMPORTS, ids=[b[1][:20] for b in BAD_IMPORTS])
def test_a_bad_import_is_one_line(text: str, words: str, line: int, tmp_path: Path) -> None:
    _child(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    with pytest.raises(CompileError) as info:
        tenncell.parse_file(bad)
    (d,) = info.value.diagnostics
    assert words in d.message and d.span.line == line, str(info.value)
    assert str(info.value).splitlines()[0].startswith(f"{bad}:{line}:")


def test_an_error_in_an_imported_file_names_that_file(tmp_path: Path) -> None:
    (tmp_path / "child.yaml").write_text("cells:\n  - id: 1\n    contents: [i = 0]\n"
                                         "rules:\n  - i + 1 -> nope\n")  # fmt: skip
    top = tmp_path / "top.yaml"
    top.write_text("imports:\n  - module: child.yaml\n    as: c\ncells: []\n")
    done = subprocess.run([PENPS, "check", str(top)], capture_output=True, text=True)
    assert done.returncode != 0 and "Traceback" not in done.stdout + done.stderr
    assert f"{tmp_path / 'child.yaml'}:5:14: error[E0712]" in done.stdout


def test_an_import_steps_before_its_parent_on_the_values_before_the_step() -> None:
    """composed.yaml by hand, step 1 (without nnc-sim): c is given x = 1 and d is given
    c's level *before* the step (1, not c's new 1.5); z reads d's *new* level."""
    model = load(FIXTURES / "local" / "composed.yaml")
    s = System(model.ir, "interp")
    s.sample([])
    assert s["c.level"] == 0 + 1 + 1 * 0.5  # raw (x) + level * 0.5
    assert s["d.level"] == 1 + 1 * 0.5  # raw = c.level before the step
    assert s["mm.g.b"] == 1.5 * 0.25 + 2 * 0.5  # given mm.m = 1.5 in the same step
    assert s["mm.out"] == s["mm.g.b"] + 1.5  # reads g's new b
    assert s["z"] == s["d.level"] + s["mm.out"] + 0.0 + 0.0  # c.raw was consumed by c
    assert s["mm.m"] == 1.5  # read by a zero-reset module: kept


def test_a_model_with_imports_converts_to_nothing_in_one_line(tmp_path: Path) -> None:
    path = FIXTURES / "local" / "composed.yaml"
    for to in ("penps", "yaml"):
        out = tmp_path / f"out.{to}"
        done = subprocess.run([PENPS, "convert", str(path), "--to", to, "-o", str(out)],
                              capture_output=True, text=True)  # fmt: skip
        assert done.returncode != 0 and not (tmp_path / f"out.{to}").exists()
        lines = done.stderr.strip().splitlines()
        assert len(lines) == 1 and "with imports converts to neither" in lines[0]


def test_the_cli_runs_a_composed_model_one_tenncell_step_per_row() -> None:
    path = FIXTURES / "local" / "composed.yaml"
    done = subprocess.run([PENPS, "run", str(path), "--steps", "6", "--csv", "-"],
                          capture_output=True, text=True, timeout=120)  # fmt: skip
    assert done.returncode == 0, done.stderr
    ours = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(io.StringIO(done.stdout))]
    theirs = nnc_rows([str(path), "-c", "-s", "6", "--csv", "--csv-precision", "17"])
    assert len(ours) == 7
    for o, t in zip(ours, theirs, strict=True):
        assert all(math.isclose(o[k], v, rel_tol=1e-12, abs_tol=1e-16) for k, v in t.items())


# ---------------------------------------------------------------- convert, both ways


CONVERTIBLE = [p for p in MODELS if p.name not in REFUSED and p.name not in COMPOSED]
#: run-time `round` is written with comparisons as numbers, which TENNCell's rules lack
NOT_BACK_TO_YAML = {"round.yaml"}


def test_a_run_time_round_does_not_go_back_to_yaml() -> None:
    system, _ = tenncell.parse_file(FIXTURES / "local" / "round.yaml")
    with pytest.raises(CompileError) as info:
        to_tenncell(system)
    assert "E0422" in str(info.value).splitlines()[0] and "comparison" in str(info.value)


def test_round_of_run_time_values_is_pythons_exactly() -> None:
    """``round(u)`` as penps writes it, against Python's ``round`` (TENNCell's), on ties,
    their neighbours, tiny, negative and huge values."""
    text = ("module: {zero_reset_mode: true}\ncells:\n  - id: 1\n    contents: [u = 0, r = 0]\n"
            "    input: [u]\n    output: [r]\nrules:\n  - round(u) -> r\n")  # fmt: skip
    s = System(load_text_tenncell(text), "interp")
    rnd = random.Random(RUN_SEED)
    values = [k / 2 for k in range(-40, 41)] + [0.0, -0.0, 5e-324, -5e-324, 2.0**52 + 1,
              -(2.0**53), 0.49999999999999994, -0.49999999999999994, 2.5 - 2**-51]  # fmt: skip
    values += [math.nextafter(v, d) for v in values[:81] for d in (-math.inf, math.inf)]
    values += [rnd.uniform(-1e6, 1e6) for _ in range(300)] + [
        rnd.uniform(-3, 3) for _ in range(300)
    ]
    for v in values:
        (out,) = s.sample([v])
        assert out == round(v) and math.copysign(1, out) == math.copysign(1, round(v)), v


@pytest.mark.parametrize(
    "path", [p for p in CONVERTIBLE if p.name not in NOT_BACK_TO_YAML], ids=lambda p: p.stem
)
def test_convert_to_yaml_gives_nnc_sim_the_same_trace(path: Path, tmp_path: Path) -> None:
    """YAML -> penps AST -> YAML again: nnc-sim runs the converted model with the trace
    penps gives the original."""
    system, _ = tenncell.parse_file(path)
    again = tmp_path / path.name
    again.write_text(to_tenncell(system))
    model = load(path)
    host = model.ir.host
    assert host is not None
    if not host.inputs:
        theirs = nnc_rows([str(again), "-c", "-s", str(STEPS), "--csv", "--csv-precision", "17"])
        assert_same(theirs, penps_rows(path, None))
        return
    inputs = input_csv(tmp_path / "in.csv", [model.ir.slots[i].name for i in host.inputs])
    out = tmp_path / "nnc.csv"
    nnc_rows([str(again), str(inputs), str(out), "--csv-include-initial", "--csv-include-step",
              "--csv-precision", "17"])  # fmt: skip
    theirs = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(out.open())]
    assert_same(theirs, penps_rows(path, inputs))


@pytest.mark.parametrize("path", CONVERTIBLE, ids=lambda p: p.stem)
def test_convert_to_penps_keeps_the_trace(path: Path, tmp_path: Path) -> None:
    system, _ = tenncell.parse_file(path)
    try:
        text = to_penps(system)
    except CompileError as e:  # a TENNCell name that is a penps keyword (`max`)
        assert "E0421" in str(e).splitlines()[0]
        return
    converted = tmp_path / (path.stem.replace("-", "_") + ".penps")
    converted.write_text(text)
    ours, back = load(path), load(converted)
    a, b = System(ours.ir, "interp"), System(back.ir, "interp")
    assert [s.name for s in ours.ir.slots] == [s.name for s in back.ir.slots]
    for _ in range(STEPS):
        a.step()
        b.step()
        assert np.array_equal(a.state, b.state)


@pytest.mark.parametrize(
    "src, words",
    [
        ("system S { membrane m { var x; enzyme e = 1; x [e ->] 1|x; } }", "enzyme `e`"),
        ("system S { membrane m { var x, y; x -> 1|x; y -> 1|y; } }", "at random"),
        ("system S { membrane m parallel { var x; (x > 1) + 1 -> 1|x; } }", "comparison"),
        ("system S { membrane m parallel { var x; sgn(x) -> 1|x; } }", "`sgn`"),
        ("system S { membrane m parallel { var x; x -> 1|x; } host { run 2; } }", "one step"),
        (
            "system S { membrane m parallel zero-reset { var u, y; u -> 1|y; } host { input u; } }",
            "consumes the host input `u`",
        ),
        (
            "system S { membrane m parallel { var u, y; y -> 1|u; } host { input u; } }",
            "sends to the host input `u`",
        ),
    ],
)
def test_convert_to_yaml_refuses_in_one_line(src: str, words: str) -> None:
    with pytest.raises(CompileError) as info:
        to_tenncell(parse(src, "s.penps"), {"s.penps": src})
    first = str(info.value).splitlines()[0]
    assert first.startswith("s.penps:1:") and "E0422" in first and words in first


# ---------------------------------------------------------------- generated models

GEN_FUNCS = ["sin({})", "cos({})", "sqrt(abs({}) + 1)", "log(abs({}) + 2)", "min({}, 2.5)",
             "max({}, -1, 0.5)", "pow(abs({}) + 1, 0.5)", "abs({})", "floor({} * 4) / 8",
             "degrees({}) / 360", "radians({} * 10)", "atan2({}, 1.5)", "tanh({})",
             "round({} * 2) / 4", "round({} + 0.5) * 0.25"]  # fmt: skip


def generated_model(rnd: random.Random) -> str:
    """A random TENNCell model: 2-5 variables (repeats write some), constants, guarded
    rules, if blocks, an FSM, zero-reset, functions, in half of them an input `u` that
    rules read (then run in IO mode); values stay bounded (contractions)."""
    n = rnd.randint(2, 5)
    names = [f"v{i}" for i in range(n)]
    has_input = rnd.random() < 0.5
    read = names + ["u"] * has_input  # what rules read; an input is never a consumer
    out = ["module:", "  name: generated"]
    if rnd.random() < 0.3:
        out.append("  zero_reset_mode: true")
    out += ["constants:", f"  K: {rnd.choice([0.5, 0.25, 0.75])}", "  H: K * 2 + 1"]
    out += ["cells:", "  - id: 1", "    contents:"]
    out += [
        "      - repeat:",
        "          var: i",
        f"          range: [0, {n - 1}]",
        "          body:",
        f'            - "v${{i}} = {rnd.uniform(-2, 2)!r} + ${{i}}"',
    ]
    out.append("      - s = 0, u = 0")
    out += [f"    input: [{'u' if has_input else ''}]", f"    output: [{', '.join(names + ['s'])}]"]

    def expr() -> str:
        a, b = rnd.choice(read), rnd.choice(read)
        shape = rnd.choice(GEN_FUNCS).format(a)
        return rnd.choice([f"K * {a} - 0.3 * {b}", f"0.5 * {shape}", f"({a} + {b}) * 0.25",
                           f"-{a} * 0.5 + H * 0.1", f"0.4 * {shape} + 0.1 * {b}"])  # fmt: skip

    def cond() -> str:
        a = rnd.choice(read)
        c = f"{a} {rnd.choice(['<', '<=', '>', '>=', '==', '!='])} {rnd.uniform(-2, 2):.3f}"
        r = rnd.random()
        if r < 0.25:
            return f"{c} && {cond()}"
        if r < 0.45:
            return f"({c} || {cond()})"
        if r < 0.55:
            return f"!({c})"
        return c

    out.append("rules:")
    for _ in range(rnd.randint(2, 6)):
        target = rnd.choice(names)
        kind = rnd.random()
        if kind < 0.35:
            out.append(f'  - "{cond()} | {expr()} -> {target}"')
        elif kind < 0.55:
            out += [f'  - if: "{cond()}"', f'    then: "{expr()} -> {target}"',
                    f'    else: "{expr()} -> {rnd.choice(names)}"']  # fmt: skip
        elif kind < 0.7:
            out += ["  - guard: " + json.dumps(cond()), f'    producer: "{expr()}"',
                    f"    consumer: {target}"]  # fmt: skip
        else:
            out.append(f'  - "{expr()} -> {target}"')
    out.append('  - "s + 1 -> s"')
    if rnd.random() < 0.6:
        out += ["fsm:", "  - name: f", "    variable: s", "    initial: B", "    states:",
                "      - A:", "          rules:", f'            - "{cond()} | B -> s"',
                f'            - "{expr()} -> {names[0]}"',
                "      - B:", "          rules:", '            - "s >= 0 | C -> s"',
                f'            - if: "{cond()}"', "              then: A -> s",
                "              else: B -> s",  # the last write wins: never C here
                "      - C:", "          rules:", f'            - "{cond()} | A -> s"']  # fmt: skip
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("k", range(12))
def test_generated_models_give_nnc_sims_trace(k: int, tmp_path: Path) -> None:
    rnd = random.Random(RUN_SEED * 1000 + k)
    path = tmp_path / "generated.yaml"
    path.write_text(generated_model(rnd))
    note = f"{reproduce_line()}; the model:\n{path.read_text()}"
    try:
        compare(path, tmp_path)
    except AssertionError as e:
        raise AssertionError(f"{e}\n{note}") from None
