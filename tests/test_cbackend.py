"""The C back end against the reference interpreter.

Each test builds the generated files with the system C compiler exactly as the docs say
(``cc -std=c99 -O2 -ffp-contract=off NAME.c NAME_main.c -lm``) and compares what the
program prints with what ``penps run --csv -`` prints: byte for byte, so every value is
the same double. Without ``cc`` the tests are skipped, unless ``PENPS_REQUIRE_CC=1``
(CI), where a missing compiler is a failure.
"""

from __future__ import annotations

import functools
import glob
import io
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from astbuild import enz, membrane, prog, sp, system, var
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from test_engines import SHARED_GATES, host_models, models
from test_modes import mode_models

import penps
from penps import ast, cli, ir
from penps.codegen import c as cbackend
from penps.diagnostics import CompileError
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.lower import lower
from penps.pipeline import load_text
from penps.runtime import System

ROOT = Path(__file__).resolve().parent.parent
CC = shutil.which("cc") or shutil.which("gcc")
CFLAGS = ["-std=c99", "-O2", "-ffp-contract=off"]
WARN = ["-Wall", "-Wextra", "-pedantic", "-Werror"]

if CC is None and os.environ.get("PENPS_REQUIRE_CC") != "1":
    pytest.skip("no C compiler (cc) on this machine", allow_module_level=True)

#: the 2^16-membrane family example is too large to build here at its default size
LARGE = {"grid_diffusion.penps"}
MODEL_FILES = sorted(
    p
    for p in glob.glob(str(ROOT / "models" / "**" / "*.penps"), recursive=True)
    + glob.glob(str(ROOT / "models" / "**" / "*.pep"), recursive=True)
    if os.path.basename(p) not in LARGE
)
PEP_FILES = sorted(glob.glob(str(ROOT / "tests" / "fixtures" / "**" / "*.pep"), recursive=True))


def build(
    irs: ir.IRSystem, folder: Path, ieee: bool = False, warn: bool = False, opt: str = "-O2"
) -> Path:
    """Generate, write and compile the driver; the program's path."""
    assert CC is not None, "PENPS_REQUIRE_CC=1 but no C compiler found"
    files = cbackend.generate(irs, ieee=ieee)
    cbackend.write(files, str(folder), force=True)
    exe = folder / "prog"
    cmd = [CC, *[opt if f == "-O2" else f for f in CFLAGS], *(WARN if warn else [])]
    cmd += [str(folder / f"{files.name}.c"), str(folder / f"{files.name}_main.c")]
    cmd += ["-lm", "-o", str(exe)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 0 and not done.stderr, done.stderr
    return exe


def run_c(exe: Path, steps: int, seed: int | None = None) -> tuple[int, str, str]:
    args = [str(exe), str(steps)] + ([] if seed is None else [str(seed)])
    done = subprocess.run(args, capture_output=True, text=True, timeout=60)
    return done.returncode, done.stdout, done.stderr


def interp_run(
    irs: ir.IRSystem, steps: int, seed: int, ieee: bool = False
) -> tuple[str, PenpsRuntimeError | None]:
    """What ``penps run --steps STEPS --seed SEED --csv - --engine interp`` prints."""
    s = System(irs, "interp", seed=seed, ieee=ieee)
    out = io.StringIO()
    failure = cli.stream_trace(s, steps, cli.CsvTrace(s.names, out))
    assert failure is None or isinstance(failure, PenpsRuntimeError)
    return out.getvalue(), failure


_REPORT = re.compile(r"(?:(.*):(\d+):(\d+): )?runtime error: (.+?) in (.+) at step (\d+)$")


def assert_same_trace(irs: ir.IRSystem, exe: Path, steps: int, seed: int, ieee: bool = False):
    code, out, err = run_c(exe, steps, seed)
    want, failure = interp_run(irs, steps, seed, ieee)
    assert out == want
    if failure is None:
        assert (code, err) == (0, "")
        return
    assert code == 1
    m = _REPORT.fullmatch(err.strip())
    assert m, err
    _, line, col, kind, where, step = m.groups()
    assert int(step) == failure.step
    assert failure.program is not None
    assert where == irs.programs[failure.program].label
    assert failure.kind == {"division by zero": 1, "domain error": 2, "non-finite value": 3}[kind]
    span = irs.programs[failure.program].span
    if span.line > 0:
        assert (int(line), int(col)) == (span.line, span.col)


# ---------------------------------------------------------------- shipped models, fixtures


@pytest.mark.parametrize(
    "path",
    [
        # a composed model (copies of PIDMC) is a large C file: minutes at -O2
        pytest.param(
            p,
            id=os.path.relpath(p, ROOT),
            marks=[pytest.mark.slow] if re.search(r'^\s*use\s+"', open(p).read(), re.M) else [],
        )
        for p in MODEL_FILES
    ],
)
def test_shipped_models_c_equals_penps_run(path: str, tmp_path: Path, capsys) -> None:
    exe = build(penps.load(path).ir, tmp_path, warn=True)
    for seed in (0, 7, 2**64 - 5):  # penps run refuses seeds outside 0..2^64-1
        code, out, err = run_c(exe, 120, seed)
        argv = ["run", path, "--steps", "120", "--seed", str(seed), "--csv", "-"]
        want = cli.main([*argv, "--engine", "interp"])
        captured = capsys.readouterr()
        assert (code, out) == (want, captured.out)


def test_names_colliding_with_c_keywords_and_generated_identifiers(tmp_path: Path) -> None:
    from test_codegen import colliding_model

    model = load_text(colliding_model()[0], "collide.penps")
    exe = build(model.ir, tmp_path, warn=True, opt="-O0")  # -O2 takes minutes on this file
    for seed in (0, 7):
        assert_same_trace(model.ir, exe, 6, seed)


def _loadable(path: str) -> ir.IRSystem | None:
    try:
        return penps.load(path).ir
    except CompileError:
        return None


@pytest.mark.parametrize("path", PEP_FILES, ids=[os.path.relpath(p, ROOT) for p in PEP_FILES])
def test_pep_fixtures_c_equals_interp(path: str, tmp_path: Path) -> None:
    irs = _loadable(path)
    if irs is None:
        pytest.skip("an invalid fixture (rejected by the importer)")
    exe = build(irs, tmp_path)
    for seed in (0, 3):
        assert_same_trace(irs, exe, 40, seed)


def test_runtime_fault_same_step_and_program(tmp_path: Path) -> None:
    path = str(ROOT / "tests" / "fixtures" / "backend" / "divzero.penps")
    irs = penps.load(path).ir
    exe = build(irs, tmp_path)
    code, out, err = run_c(exe, 50, 0)
    _, failure = interp_run(irs, 50, 0)
    assert failure is not None and code == 1  # the fixture fails, and so does the program
    assert_same_trace(irs, exe, 50, 0)
    assert err.startswith(f"{path}:")


def test_faults_of_every_kind_at_the_interpreters_step(tmp_path: Path) -> None:
    from astbuild import binop, call, num

    # x counts 3, 2, 1, 0: each program faults when its operand reaches zero, one per run
    cases = {
        "division": binop("/", num(1.0), "x"),
        "log": call("log", "x"),
        "power": binop("^", "x", num(-1.0)),
        "nonfinite": binop("*", call("exp", binop("/", num(800.0), binop("+", "x", 1.0))), 1e300),
        "sqrt": call("sqrt", binop("-", "x", 1.5)),
    }
    for i, (label, expr) in enumerate(cases.items()):
        m = membrane(
            "m",
            [var("x", 3.0), var("y", 0.0), enz("E", 1e9)],
            [prog(binop("-", "x", 1.0), [(1, "x")]), prog(expr, [(1, "y")], "E", line=7 + i)],
        )
        irs = lower(system(m, n=f"Fault_{label}"), "", "<test>")
        exe = build(irs, tmp_path / label)
        _, failure = interp_run(irs, 10, 0)
        assert failure is not None, label
        assert_same_trace(irs, exe, 10, 0)


def test_initial_value_fault_is_reported(tmp_path: Path) -> None:
    from astbuild import binop

    m = membrane("m", [var("x", binop("/", 1.0, "p0")), var("y", 1.0)], [prog("y", [(1, "y")])])
    irs = lower(system(m, params=[("p0", 0.0)], n="BadInit"), "", "<test>")
    exe = build(irs, tmp_path)
    code, out, err = run_c(exe, 3)
    assert (code, out) == (1, "")
    assert "runtime error: division by zero in an initial value at init" in err


@pytest.mark.parametrize("name", list(SHARED_GATES))
def test_shared_gates_c_equals_interp(name: str, tmp_path: Path) -> None:
    # the C back end computes each program's gate on its own: no flag to share
    src = SHARED_GATES[name]
    irs = load_text(src, "t.penps").ir
    exe = build(irs, tmp_path)
    for seed in (0, 1, 2):
        assert_same_trace(irs, exe, 12, seed)


def test_ieee_constant_power_with_a_complex_value_c_equals_interp(tmp_path: Path) -> None:
    src = "system P { membrane m { var x = 1, y; min(x, (-1.5)^0.5) -> 1|y; } }"
    irs = load_text(src, "t.penps").ir
    exe = build(irs, tmp_path, ieee=True)
    assert run_c(exe, 1, 0)[1].splitlines()[-1] == "1,0.0,1.0"
    assert_same_trace(irs, exe, 1, 0, ieee=True)


# ---------------------------------------------------------------- generated models


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@settings(
    max_examples=8,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(model=models(), seed=st.integers(0, 2**64 - 1))
def test_generated_models_c_equals_interp(
    model: ast.System, seed: int, ieee: bool, tmp_path_factory: pytest.TempPathFactory
) -> None:
    irs = lower(model, "", "<test>")
    exe = build(irs, tmp_path_factory.mktemp("gen"), ieee=ieee)
    assert_same_trace(irs, exe, 25, seed, ieee)


@settings(
    max_examples=6,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(model=mode_models(), seed=st.integers(0, 2**64 - 1))
def test_generated_models_in_every_mode_c_equals_interp(
    model: ast.System, seed: int, tmp_path_factory: pytest.TempPathFactory
) -> None:
    irs = lower(model, "", "<test>")
    exe = build(irs, tmp_path_factory.mktemp("modes"), ieee=True)
    assert_same_trace(irs, exe, 25, seed, True)


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
def test_every_function_c_equals_interp(ieee: bool, tmp_path: Path) -> None:
    from astbuild import binop, call, num

    from penps.functions import FUNCTIONS

    # x walks over [-3.2, 3.2] in uneven steps (and through 0, +-1, multiples of 90);
    # every function reads a copy of it (each program consumes what it reads)
    names = sorted(FUNCTIONS)
    decls = [var("x", -3.2), var("d", 0.37)] + [var(f"x_{f}", -3.2) for f in names]
    decls += [var(f"y_{f}", 0.0) for f in names]
    progs = [prog(binop("+", "x", "d"), [(1, "x")] + [(1, f"x_{f}") for f in names])]
    progs.append(prog("d", [(1, "d")]))
    for f in names:
        arg = f"x_{f}"
        scaled = binop("*", arg, num(30.0)) if f.endswith("d") and f != "d" else arg
        args = (scaled,) if FUNCTIONS[f].max_args == 1 else (scaled, num(0.5))
        progs.append(prog(call(f, *args), [(1, f"y_{f}")]))
    m = membrane("m", decls, progs, mode=ast.PARALLEL)
    irs = lower(system(m, n="Functions"), "", "<test>")
    exe = build(irs, tmp_path, ieee=ieee, warn=True)
    assert_same_trace(irs, exe, 20, 0, ieee)


# ---------------------------------------------------------------- names


HOSTILE = [
    "int",
    'x"); system("rm -rf /"); ("',
    "a*/b/*c",
    "q??/",
    "back\\slash",
    "EOF",
    "NULL",
    "_under",
    "a__b",
    "main",
    "line\nbreak",
    "λ",
    "int_",
    "E1",
    "9lives",
    "",
    "x" * 80,
]


def test_hostile_names_cannot_inject_c(tmp_path: Path) -> None:
    names = HOSTILE
    decls = [var(n, float(i)) for i, n in enumerate(names)]
    progs = [prog(names[i], [(1.0, names[(i + 1) % len(names)])]) for i in range(3)]
    m = membrane("skin */ int x; /*", decls, progs, mode=ast.PARALLEL)
    params = [("double", 2.0), ("p-q", 3.0)]
    model = ast.System('sys"; int', sp(), m, tuple(ast.Param(a, v, sp()) for a, v in params), None)
    irs = lower(model, "", 'file"name\n.penps')
    files = cbackend.generate(irs)
    for text in files.files().values():
        # outside comments and string literals, no trace of a name's text
        code = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
        code = re.sub(r'"(?:\\.|[^"\\\n])*"', '""', code)
        assert "rm -rf" not in code and "system(" not in code and "??" not in text
    exe = build(irs, tmp_path, warn=True)
    assert_same_trace(irs, exe, 6, 0)
    fields = cbackend.c_names(names, "v")
    assert len(set(fields)) == len(fields)
    assert fields[names.index("int_")] == "int_" and fields[0] == "int_0_"
    assert fields[names.index("main")] == "main_"
    assert all(re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", f) for f in fields)


def test_field_naming_rule() -> None:
    names = ["Ucur", "int", "int_", "EOF", "E_T", "EDOM", "a b", "K", "_x", "x__y", "main"]
    got = cbackend.c_names(names, "v")
    assert got[:2] == ["Ucur", "int_1_"]
    assert got[2] == "int_"  # a safe name is kept even though a mangled one wanted it
    assert got[3] == "v3_EOF_"  # E<upper> is reserved for errno macros
    assert got[4] == "E_T"  # E followed by _ is not an errno macro
    assert got[5] == "v5_EDOM_"
    assert got[6] == "a_b_"
    assert got[7] == "K"
    assert got[8] == "x_"
    assert got[9] == "x_y_"
    assert got[10] == "main_"


# ---------------------------------------------------------------- the host sample


HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "PIDMC.h"

int main(void)
{
    PIDMC_state s;
    double in[PIDMC_N_INPUTS], out[PIDMC_N_OUTPUTS];
    if (PIDMC_init(&s, NULL, 0) != 0) return 1;
    while (scanf("%la %la %la", &in[0], &in[1], &in[2]) == 3) {
        const int k = PIDMC_sample(&s, in, out);
        printf("%a %d %d\n", out[0], k, s.halted);
    }
    return 0;
}
"""


@pytest.mark.parametrize("specialised", [True, False], ids=["specialised", "general"])
def test_pidmc_sample_from_c_equals_python(specialised: bool, tmp_path: Path) -> None:
    model = penps.load(str(ROOT / "models" / "pidmc.penps"))
    files = cbackend.generate(model.ir, specialised=specialised)
    assert ("specialised step" in files.source) == specialised
    cbackend.write(files, str(tmp_path))
    (tmp_path / "harness.c").write_text(HARNESS)
    exe = tmp_path / "harness"
    cmd = [CC, *CFLAGS, *WARN, str(tmp_path / "PIDMC.c"), str(tmp_path / "harness.c")]
    subprocess.run([*cmd, "-lm", "-o", str(exe)], check=True)
    # a long error sequence: a slow sine with noise and steps, and its differences
    rng = np.random.default_rng(1)
    k = np.arange(20000)
    e = 0.8 * np.sin(k / 300.0) + 0.05 * rng.normal(size=k.size) + 1.5 * ((k // 4000) % 2)
    de = np.diff(e, prepend=0.0)
    dde = np.diff(de, prepend=0.0)
    rows = np.stack([e, de, dde], axis=1)
    text = "".join(f"{a.hex()} {b.hex()} {c.hex()}\n" for a, b, c in rows.tolist())
    done = subprocess.run([str(exe)], input=text, capture_output=True, text=True, check=True)
    got = [line.split() for line in done.stdout.splitlines()]
    assert len(got) == len(rows)
    s = model.compile()
    for row, (u, steps, halted) in zip(rows, got, strict=True):
        want = s.sample(row)[0]
        assert float.fromhex(u) == want
        assert (int(steps), int(halted)) == (s.last_steps, int(s.halted))
    assert s.halted and s.last_steps == 4


def _sample_harness(name: str) -> str:
    return f"""
#include <stdio.h>
#include "{name}.h"

int main(void)
{{
    {name}_state s;
    double in[{name}_N_INPUTS + 1], out[{name}_N_OUTPUTS + 1];
    int i;
    if ({name}_init(&s, NULL, 0) != 0) return 1;
    for (;;) {{
        for (i = 0; i < {name}_N_INPUTS; i++)
            if (scanf("%la", &in[i]) != 1) return 0;
        if (scanf(" x") == EOF) return 0;  /* each line ends in x (lines without inputs) */
        const int k = {name}_sample(&s, in, out);
        if (k < 0) {{
            printf("error %d %d %llu\\n", -k, s.error.where, (unsigned long long)s.error.step);
            return 0;
        }}
        printf("%d %d", k, s.halted);
        for (i = 0; i < {name}_N_OUTPUTS; i++) printf(" %a", out[i]);
        printf("\\n");
    }}
}}
"""


@settings(
    max_examples=6,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(model=host_models(), seed=st.integers(0, 2**32))
def test_generated_host_samples_c_equals_interp(
    model: ast.System, seed: int, tmp_path_factory: pytest.TempPathFactory
) -> None:
    irs = lower(model, "", "<test>")
    assert irs.host is not None
    folder = tmp_path_factory.mktemp("host")
    files = cbackend.generate(irs)
    cbackend.write(files, str(folder))
    (folder / "harness.c").write_text(_sample_harness(files.name))
    exe = folder / "harness"
    cmd = [CC, *CFLAGS, *WARN, str(folder / f"{files.name}.c"), str(folder / "harness.c")]
    subprocess.run([*cmd, "-lm", "-o", str(exe)], check=True)
    rng = np.random.default_rng(seed)
    inputs = rng.normal(size=(12, len(irs.host.inputs)))
    feed = "".join(" ".join(v.hex() for v in row) + " x\n" for row in inputs.tolist())
    done = subprocess.run([str(exe)], input=feed, capture_output=True, text=True, check=True)
    got = done.stdout.splitlines()
    ref = System(irs, "interp", seed=0)
    for k, row in enumerate(inputs):
        try:
            out = ref.sample(row)
        except PenpsRuntimeError as e:
            where = -1 if e.program is None else e.program
            assert got[k] == f"error {e.kind} {where} {e.step}"
            assert len(got) == k + 1
            return
        fields = got[k].split()
        assert [int(fields[0]), int(fields[1])] == [ref.last_steps, int(ref.halted)]
        np.testing.assert_array_equal([float.fromhex(v) for v in fields[2:]], out)
    assert len(got) == len(inputs)


# ---------------------------------------------------------------- printing doubles


def test_driver_prints_doubles_as_python_repr(tmp_path: Path) -> None:
    # the driver's printer, compiled with a main that reads hex doubles
    m = membrane("m", [var("x", 1.0)], [prog("x", [(1, "x")])])
    irs = lower(system(m, n="Printer"), "", "<test>")
    files = cbackend.generate(irs)
    cbackend.write(files, str(tmp_path))
    wrapper = (
        "#define main penps_driver_main\n"
        '#include "Printer_main.c"\n'
        "#undef main\n"
        "int main(void) {\n"
        "    double v; char buf[40];\n"
        '    while (scanf("%la", &v) == 1) { penps_repr(v, buf); puts(buf); }\n'
        "    return penps_driver_main == 0;\n"
        "}\n"
    )
    (tmp_path / "wrap.c").write_text(wrapper)
    exe = tmp_path / "wrap"
    cmd = [CC, *CFLAGS, "-I", str(tmp_path), str(tmp_path / "Printer.c"), str(tmp_path / "wrap.c")]
    subprocess.run([*cmd, "-lm", "-o", str(exe)], check=True)
    rng = np.random.default_rng(5)
    bits = rng.integers(0, 2**63, size=20000, dtype=np.uint64) | (
        rng.integers(0, 2, size=20000, dtype=np.uint64) << np.uint64(63)
    )
    values = [float(v) for v in bits.view(np.float64) if np.isfinite(v)]
    values += [2.0**k for k in range(-1074, 1024)]
    values += [float(f"1e{k}") for k in range(-30, 30)] + [float(f"9.5e{k}") for k in range(-6, 20)]
    values += [5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1, 0.3, 1 / 3]
    values += [1e16, 9999999999999998.0, 1e-4, 9.999999999999999e-05, 123456789012345680.0]
    values += [0.0, -0.0, float("inf"), float("-inf"), float("nan"), 2.0**53, 2.0**53 + 2]
    values += [float(k) for k in range(-50, 50)] + [k / 7 for k in range(-50, 50)]
    feed = "\n".join(v.hex() if np.isfinite(v) else repr(v) for v in values)
    done = subprocess.run([str(exe)], input=feed, capture_output=True, text=True, check=True)
    got = done.stdout.splitlines()
    assert got == [repr(v) for v in values]


# ---------------------------------------------------------------- the command line


def test_cli_emit_c(tmp_path: Path, capsys) -> None:
    path = str(ROOT / "models" / "pidmc.penps")
    out = tmp_path / "c"
    assert cli.main(["compile", path, "--emit", "c", "-o", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["PIDMC.c", "PIDMC.h", "PIDMC_main.c"]
    before = (out / "PIDMC.c").read_text()
    (out / "PIDMC.c").write_text("/* mine */\n")
    capsys.readouterr()
    assert cli.main(["compile", path, "--emit", "c", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "exists; not overwriting it (use --force)" in err and err.count("\n") == 1
    assert (out / "PIDMC.c").read_text() == "/* mine */\n"  # nothing was replaced
    assert cli.main(["compile", path, "--emit", "c", "-o", str(out), "--force"]) == 0
    assert (out / "PIDMC.c").read_text() == before
    assert cli.main(["compile", path, "--emit", "c"]) == 2
    assert "-o DIR" in capsys.readouterr().err
    (tmp_path / "plain").write_text("x")
    assert cli.main(["compile", path, "--emit", "c", "-o", str(tmp_path / "plain")]) == 2
    assert "not a folder" in capsys.readouterr().err


def test_driver_rejects_bad_arguments(tmp_path: Path) -> None:
    m = membrane("m", [var("x", 1.0)], [prog("x", [(1, "x")])])
    exe = build(lower(system(m, n="Args"), "", "<test>"), tmp_path)
    for args in ([], ["1", "2", "3"]):
        done = subprocess.run([str(exe), *args], capture_output=True, text=True)
        assert (done.returncode, done.stdout) == (2, "")
        assert done.stderr == f"usage: {exe} STEPS [SEED]\n"
    for args in (["-1"], ["x"], ["1", "2x"], ["99999999999999999999999"], ["1", "-5"]):
        done = subprocess.run([str(exe), *args], capture_output=True, text=True)
        assert (done.returncode, done.stdout) == (2, "")
        assert done.stderr.startswith(f"{exe}: error: argument ") and done.stderr.count("\n") == 1


# ---------------------------------------------------------------- issue fixtures


def _penps_run_csv(capsys, path: str, steps: int, seed: int, *extra: str) -> tuple[int, str, str]:
    """What ``penps run PATH --steps STEPS --seed SEED --csv -`` prints (exit, out, err)."""
    capsys.readouterr()
    argv = ["run", path, "--steps", str(steps), "--seed", str(seed), "--csv", "-", *extra]
    code = cli.main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


#: A sequential membrane (its gates are locals g0, g1 by program) beside a one-parallel one
#: (membrane 1: its arrays were g1[], t1[], also the name of a temporary): the C did not build.
CLASH = """system Clash {
    membrane m sequential {
        var a = 0, b = 0;
        enzyme e = 1e9;
        a + 1 [e ->] 1|a;
        b + 1 [e ->] 1|b;
        membrane n one-parallel {
            var c = 0, d = 1;
            enzyme f = 1e9;
            c + 1 [f ->] 1|c;
            c + log(d + 1) [f ->] 1|d;
        }
    }
}
"""


def test_locals_of_sequential_and_one_parallel_membranes_do_not_clash(tmp_path: Path) -> None:
    model = load_text(CLASH, "clash.penps")
    exe = build(model.ir, tmp_path, warn=True, opt="-O0")
    for seed in (0, 1, 5):
        assert_same_trace(model.ir, exe, 12, seed)


def test_local_names_are_one_per_role_and_keys() -> None:
    names = {
        cbackend.local(role, *keys)
        for role in cbackend.LOCALS
        for keys in [(0,), (1,), (12,), (1, 2), (12, 3), (1, 23), (0, 0, 1)]
    }
    assert len(names) == len(cbackend.LOCALS) * 7
    assert not names & {"s", "p", "i", "j", "w", "q", "ok", "pos", "done", "begin", "init"}
    with pytest.raises(ValueError):
        cbackend.local("x", 1)  # not a role
    with pytest.raises(ValueError):
        cbackend.local("t")  # a local has keys


#: C library calls on constants, on a parameter and in initial values: GCC folds each
#: (correctly rounded, at any -O) where glibc's sinh, cosh, tanh and log10 differ from the
#: correctly rounded value in the last bit; exp, pow and the degree functions as well.
FOLD = """system Fold {
    param k = 2, q = 0.4;
    membrane m {
        var a = 0, b = 0, c = 0, d = 0, e = sinh(k), f = cosh(q), g = 0, h = 0, x = 1;
        sinh(2) + cosh(0.4) -> 1|a;
        tanh(0.8) + log10(1.1) + exp(0.1) + x * 0 -> 1|b;
        2^0.3 + 10^0.1 + sinh(k) + 3^0.7 -> 1|c;
        sind(30) + tanh(3 / 10) + x^0.7 + log10(0.6) -> 1|d;
        x + 0.1 -> 1|x;
        e + f + cosh(q) + sinh(k * 1.2) -> 1|g;
        sinh(x) + cosh(1.8) -> 1|h;
    }
}
"""


FOLD_BUILDS = [("-O0", False), ("-O2", False), ("-O2", True)]


@pytest.fixture(scope="module")
def fold_model(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, dict[tuple, Path]]:
    folder = tmp_path_factory.mktemp("fold")
    path = folder / "fold.penps"
    path.write_text(FOLD)
    irs = penps.load(str(path)).ir
    exes = {
        (opt, ieee): build(irs, folder / f"{opt.strip('-')}{'-ieee' * ieee}", ieee=ieee, opt=opt)
        for opt, ieee in FOLD_BUILDS
    }
    return str(path), exes


@pytest.mark.parametrize("opt, ieee", FOLD_BUILDS, ids=["O0", "O2", "O2-ieee"])
def test_library_calls_on_constants_are_not_folded(
    fold_model, opt: str, ieee: bool, capsys
) -> None:
    path, exes = fold_model
    code, out, err = run_c(exes[opt, ieee], 6, 0)
    assert (code, err) == (0, "")
    extra = ["--engine", "interp"] + ["--ieee"] * ieee
    assert (0, out, "") == _penps_run_csv(capsys, path, 6, 0, *extra)
    text = (exes[opt, ieee].parent / "Fold.c").read_text()
    assert "sinh(penps_opaque(2.0))" in text and "sinh(penps_opaque(p->k))" in text
    assert "sinh(s8)" in text  # an operand that reads a slot cannot be folded: as it was


def _constant_calls() -> st.SearchStrategy[list[tuple[str, tuple[float, ...]]]]:
    """Calls of the C library's functions (and powers) on constants: (name, arguments)."""
    from penps.functions import FUNCTIONS

    names = sorted(n for n, f in FUNCTIONS.items() if not f.c.fold)
    # tenths and eighths, where glibc's sinh, cosh, tanh, log10 often differ from the
    # correctly rounded value (sinh(0.2), cosh(0.4), tanh(0.8), log10(1.1)), and any double
    arg = st.integers(-60, 60).map(lambda k: k / 10) | st.integers(-40, 40).map(lambda k: k / 8)
    arg |= st.floats(0.05, 6.0)

    def args(n: str) -> st.SearchStrategy[tuple[float, ...]]:
        f = FUNCTIONS.get(n)
        return st.tuples(arg, arg) if f is None or f.min_args == 2 else st.tuples(arg)

    name = st.sampled_from([*names, "^"])
    return st.lists(name.flatmap(lambda n: args(n).map(lambda a: (n, a))), min_size=30, max_size=60)


@settings(
    max_examples=4,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    phases=[Phase.explicit, Phase.reuse, Phase.generate],  # no shrinking: a C build a try
)
@given(calls=_constant_calls(), ieee=st.booleans())
def test_generated_calls_on_constants_c_equals_interp(
    calls: list[tuple[str, tuple[float, ...]]], ieee: bool, tmp_path_factory
) -> None:
    from astbuild import binop, call, num

    exprs = [binop("^", *map(num, a)) if n == "^" else call(n, *map(num, a)) for n, a in calls]
    decls = [var(f"y{i}") for i in range(len(exprs))] + [var("x", 1.0)]
    progs = [prog(e, [(1, f"y{i}")]) for i, e in enumerate(exprs)]
    progs.append(prog("x", [(1, "x")]))
    m = membrane("m", decls, progs, mode=ast.PARALLEL)
    irs = lower(system(m, n="Calls"), "", "<test>")
    exe = build(irs, tmp_path_factory.mktemp("calls"), ieee=ieee)
    assert_same_trace(irs, exe, 2, 0, ieee)


# ---------------------------------------------------------------- the driver as penps run

#: A random membrane: every seed gives its own trace.
DRAWS = """system Draws {
    membrane m random {
        var x = 0, y = 0;
        x + 1 -> 1|x;
        y + 2 -> 1|y;
    }
}
"""


@pytest.fixture(scope="module")
def draws(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, Path]:
    folder = tmp_path_factory.mktemp("draws")
    path = folder / "draws.penps"
    path.write_text(DRAWS)
    return str(path), build(penps.load(str(path)).ir, folder)


SEEDS = ["0", "7", "-5", "-0", "+3", " 5 ", "\t9\n", "0x10", "0X_1f", "0o17", "0b101", "0B1_1",
         "1_000", "1__0", "_1", "1_", "007", "00", "0_0", "0_7", "0x", "0x_", "+-1", "1e3", "",
         " ", "18446744073709551615", "18446744073709551616", "0x1" + "0" * 16, "0xffff_ffff",
         "-18446744073709551616", "99999999999999999999999", "0" * 4300, "0" * 4301,
         "0x" + "0" * 5000 + "3", "0" * 4300 + "_0"]  # fmt: skip
STEPS = ["3", "+3", " 3", "0", "-0", "-1", "03", "0_3", "1_0", "0x3", "3.0", "",
         "9223372036854775808", "18446744073709551616", "-9223372036854775809"]  # fmt: skip


def test_driver_accepts_exactly_the_arguments_penps_run_accepts(draws, capsys) -> None:
    path, exe = draws
    cases = [("3", seed) for seed in SEEDS] + [(steps, "1") for steps in STEPS]
    accepted = 0
    for steps, seed in cases:
        done = subprocess.run([str(exe), steps, seed], capture_output=True, text=True)
        capsys.readouterr()
        argv = ["run", path, f"--steps={steps}", f"--seed={seed}", "--csv", "-"]
        want = cli.main([*argv, "--engine", "interp"])
        out = capsys.readouterr().out
        assert (done.returncode, done.stdout) == (want, out), (steps, seed, done.stderr)
        if want == 0:
            accepted += 1
        else:
            assert done.stderr.count("\n") == 1 and "error: argument " in done.stderr
    assert 20 <= accepted <= len(cases) - 20  # neither all refused nor all accepted


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_driver_fails_on_a_write_error_as_penps_run_does(draws, capsys) -> None:
    path, exe = draws
    with open("/dev/full", "w") as full:
        done = subprocess.run([str(exe), "100000"], stdout=full, stderr=subprocess.PIPE, text=True)
        small = subprocess.run([str(exe), "3"], stdout=full, stderr=subprocess.PIPE, text=True)
    assert done.returncode == small.returncode == 2  # a trace smaller than the buffer too
    assert done.stderr == small.stderr == f"{exe}: error: [Errno 28] No space left on device\n"
    closed = subprocess.run(
        ["sh", "-c", f"exec '{exe}' 5 >&-"], capture_output=True, text=True, timeout=60
    )
    assert closed.returncode == 2 and "[Errno 9] Bad file descriptor" in closed.stderr
    main = "import sys; from penps import cli; sys.exit(cli.main(sys.argv[1:]))"
    with open("/dev/full", "w") as full:  # penps run itself, into the same device
        argv = ["run", path, "--steps", "100000", "--csv", "-", "--engine", "interp"]
        run = subprocess.run([sys.executable, "-c", main, *argv], stdout=full, timeout=120)
    want = run.returncode
    assert want == done.returncode


# ---------------------------------------------------------------- the specialised sample's guards


def _command_harness(name: str) -> str:
    """A host program reading commands: ``i P0 P1 ...`` (init with these parameters; ``d``: with
    the defaults), ``x I V``
    (slot I := V), ``g I`` (print slot I), ``s IN0 IN1 ...`` (one sample); every number a hex
    double."""
    return f"""
#include <stdio.h>
#include "{name}.h"

typedef char values_are_doubles[sizeof({name}_values) % sizeof(double) == 0 ? 1 : -1];

int main(void)
{{
    {name}_state s;
    {name}_params p = {name}_default_params;
    double in[{name}_N_INPUTS + 1], out[{name}_N_OUTPUTS + 1], v;
    char c;
    int i;
    while (scanf(" %c", &c) == 1) {{
        if (c == 'i') {{
            for (i = 0; i < {name}_N_PARAMS; i++)
                if (scanf("%la", &((double *)&p)[i]) != 1) return 1;
            printf("init %d\\n", {name}_init(&s, &p, 0));
        }} else if (c == 'd') {{
            printf("init %d\\n", {name}_init(&s, NULL, 0));
        }} else if (c == 'x') {{
            if (scanf("%d %la", &i, &v) != 2) return 1;
            ((double *)&s.x)[i] = v;
        }} else if (c == 'g') {{
            if (scanf("%d", &i) != 1) return 1;
            printf("%a\\n", ((double *)&s.x)[i]);
        }} else {{
            for (i = 0; i < {name}_N_INPUTS; i++)
                if (scanf("%la", &in[i]) != 1) return 1;
            const int k = {name}_sample(&s, in, out);
            if (k < 0) {{
                printf("error %d %d %llu\\n", -k, s.error.where, (unsigned long long)s.error.step);
                continue;
            }}
            printf("%d %d", k, s.halted);
            for (i = 0; i < {name}_N_OUTPUTS; i++) printf(" %a", out[i]);
            printf("\\n");
        }}
    }}
    return 0;
}}
"""


@pytest.fixture(scope="module")
def pidmc_harness(tmp_path_factory: pytest.TempPathFactory) -> tuple[ir.IRSystem, Path]:
    """PIDMC's specialised C sample behind :func:`_command_harness` (built once)."""
    irs = penps.load(str(ROOT / "models" / "pidmc.penps")).ir
    folder = tmp_path_factory.mktemp("guards")
    files = cbackend.generate(irs)
    assert "specialised step" in files.source
    cbackend.write(files, str(folder))
    (folder / "harness.c").write_text(_command_harness(files.name))
    exe = folder / "harness"
    cmd = [CC, *CFLAGS, *WARN, str(folder / f"{files.name}.c"), str(folder / "harness.c")]
    subprocess.run([*cmd, "-lm", "-o", str(exe)], check=True)
    return irs, exe


def _schedule():
    from penps.codegen import specialise

    sched = specialise.schedule(penps.load(str(ROOT / "models" / "pidmc.penps")).ir)
    assert sched is not None
    return sched


_SCHED = _schedule()
_PIDMC = penps.load(str(ROOT / "models" / "pidmc.penps")).ir
#: a value for every parameter the specialised steps assume, each far from its default
_OTHER = {"zones": 0.0, "M1": 0.3, "M2": 0.6, "emax": 0.5, "sgn_mode": 1.0, "sgn_gain": 3.0,
          "w_floor": 0.1, "big": 0.25, "K": 0.5, "zeta1": 0.1, "zeta2": 40.0, "zeta3": 0.0,
          "P": 0.0, "Q": 7.0}  # fmt: skip
GUARD_CASES = [f"param {_PIDMC.params[i].name}" for i, _ in _SCHED.params]
# a restored slot is the initial value at every sample's start: only parameters change it
GUARD_CASES += [
    f"exact {_PIDMC.slots[i].name} {v}"
    for i, _ in _SCHED.exact
    if i not in _PIDMC.host.restore
    for v in ("+", "-")
]
GUARD_CASES += [f"bounded {_PIDMC.slots[i].name} {v}" for i in _SCHED.bounded for v in ("+", "-")]


@functools.cache
def _pidmc_jit() -> System:
    """One jit system of PIDMC for every case (its parameters set and reset by each)."""
    return System(_PIDMC, "jit")


def _same_u(
    irs: ir.IRSystem,
    exe: Path,
    params: dict[str, float],
    inputs: np.ndarray,
    changes: dict[int, list[tuple[int, float]]],
    defaults: bool = False,
) -> None:
    """The C sample's u(k) (and steps, halted, errors) against the interpreter's, sample by
    sample; ``params``: the interpreter's, and the C's (``defaults``: the C's are its
    defaults); ``changes``: slot values set before the sample of that index, in both."""
    ref = System(irs, "interp", params=params)
    values = [params.get(p.name, p.default) for p in irs.params]
    jit = _pidmc_jit()  # the jit's specialised sample, under the same parameters and changes
    for p, v in zip(irs.params, values, strict=True):
        jit.params[p.name] = v
    jit.reset(0)
    feed = ["d" if defaults else "i " + " ".join(v.hex() for v in values)]
    for k, row in enumerate(inputs.tolist()):
        feed += [f"x {i} {v.hex()}" for i, v in changes.get(k, [])]
        feed.append("s " + " ".join(v.hex() for v in row))
    done = subprocess.run([str(exe)], input="\n".join(feed) + "\n", capture_output=True,
                          text=True, check=True, timeout=60)  # fmt: skip
    got = done.stdout.splitlines()
    assert got[0] == "init 0" and len(got) == len(inputs) + 1
    for k, row in enumerate(inputs):
        for i, v in changes.get(k, []):
            ref[irs.slots[i].name] = jit[irs.slots[i].name] = v
        try:
            want = ref.sample(row)
        except PenpsRuntimeError as e:
            where = -1 if e.program is None else e.program
            assert got[k + 1] == f"error {e.kind} {where} {e.step}", k
            with pytest.raises(PenpsRuntimeError) as info:
                jit.sample(row)
            assert str(info.value) == str(e)
            return
        assert jit.sample(row).tobytes() == want.tobytes(), ("jit", k)
        assert (jit.last_steps, jit.halted) == (ref.last_steps, ref.halted), ("jit", k)
        fields = got[k + 1].split()
        assert [int(fields[0]), int(fields[1])] == [ref.last_steps, int(ref.halted)], k
        u = np.array([float.fromhex(f) for f in fields[2:]])
        assert u.tobytes() == want.tobytes(), (k, u, want)


@pytest.mark.parametrize("case", GUARD_CASES)
def test_pidmc_c_sample_guards_with_other_parameters_and_state(case: str, pidmc_harness) -> None:
    irs, exe = pidmc_harness
    rng = np.random.default_rng(len(case))
    kind, name, *sign = case.split()
    if kind == "param":
        assert name in _OTHER  # every assumed parameter has its other value
        inputs = rng.normal(scale=0.7, size=(300, 3))
        _same_u(irs, exe, {name: _OTHER[name]}, inputs, {})
        return
    # a slot outside what the specialised steps assume, before samples 5 and 20
    i = irs.slot(name).index
    if kind == "exact":
        value = dict(_SCHED.exact)[i] + (0.5 if sign == ["+"] else -1e305)
    else:
        value = 1e305 if sign == ["+"] else -1e305  # beyond specialise.BOUND (1e30)
    inputs = rng.normal(scale=0.7, size=(40, 3))
    if i in irs.host.inputs:
        inputs[[5, 20], irs.host.inputs.index(i)] = value
        changes = {}
    else:
        changes = {5: [(i, value)], 20: [(i, value)]}
    _same_u(irs, exe, {}, inputs, changes)


def _held_slots() -> list[str]:
    from penps.codegen import specialise

    plan = specialise.plan(_PIDMC, _SCHED)
    return [_PIDMC.slots[i].name for kind, i, _ in plan.held if kind == "slot"]


@pytest.mark.parametrize("name", _held_slots())
def test_pidmc_c_sample_checks_what_the_state_must_hold(name: str, pidmc_harness) -> None:
    # a slot every leaf of the specialised sample would set to the same value, so that none
    # writes it (E_D's 0 at the end of a sample, ...), changed between samples: the C sample
    # must find it and give the interpreter's samples
    irs, exe = pidmc_harness
    inputs = np.random.default_rng(9).normal(scale=0.7, size=(30, 3))
    i = irs.slot(name).index
    changes = {5: [(i, 5.0)], 20: [(i, -0.0)]}
    _same_u(irs, exe, {}, inputs, changes)
    # and the slot after each sample (a sample that did not check would leave it changed)
    ref = System(irs, "interp")
    feed = ["d"]
    for k, row in enumerate(inputs.tolist()):
        feed += [f"x {j} {v.hex()}" for j, v in changes.get(k, [])]
        feed += ["s " + " ".join(v.hex() for v in row), f"g {i}"]
    done = subprocess.run([str(exe)], input="\n".join(feed) + "\n", capture_output=True,
                          text=True, check=True, timeout=60)  # fmt: skip
    got = done.stdout.splitlines()[1:][1::2]
    for k, row in enumerate(inputs):
        for j, v in changes.get(k, []):
            ref[irs.slots[j].name] = v
        ref.sample(row)
        c_value = np.float64(float.fromhex(got[k]))
        assert c_value.tobytes() == np.float64(ref[name]).tobytes(), (k, got[k], ref[name])


# ---------------------------------------------------------------- penps compile --emit c

#: a parameter in an initial value and in a production (the trace shows its value)
PARAMS = """system Params {
    param k = 1, j = 0.5;
    membrane m {
        var x = k, y = 0;
        x * k + j -> 1|x;
        sinh(k) -> 1|y;
    }
}
"""


def test_compile_emit_c_applies_set_to_plain_parameters(tmp_path: Path, capsys) -> None:
    path = tmp_path / "params.penps"
    path.write_text(PARAMS)
    out = tmp_path / "c"
    argv = ["compile", str(path), "--emit", "c", "-o", str(out), "--set", "k=2"]
    assert cli.main(argv) == 0
    source = (out / "Params.c").read_text()
    assert (
        "Params_default_params = {\n    2.0,  /* k */\n    0x1.0000000000000p-1,  /* j */" in source
    )
    exe = tmp_path / "prog"
    cmd = [CC, *CFLAGS, str(out / "Params.c"), str(out / "Params_main.c"), "-lm", "-o", str(exe)]
    subprocess.run(cmd, check=True)
    code, got, err = run_c(exe, 5)
    want = _penps_run_csv(capsys, str(path), 5, 0, "--set", "k=2", "--engine", "interp")
    assert (code, got, err) == want
    assert got != _penps_run_csv(capsys, str(path), 5, 0, "--engine", "interp")[1]  # k matters
    assert cli.main(["compile", str(path), "--emit", "c", "-o", str(out), "--set", "q=2"]) == 2
    err = capsys.readouterr().err
    assert "q" in err and err.count("\n") == 1
    with pytest.raises(ValueError, match="no parameter 'q'"):
        cbackend.generate(load_text(PARAMS, "p.penps").ir, params={"q": 2.0})


def test_compile_emit_c_set_reaches_the_specialised_sample(tmp_path: Path) -> None:
    irs = penps.load(str(ROOT / "models" / "pidmc.penps")).ir
    files = cbackend.generate(irs, params={"zones": 0.0, "M1": 0.3})
    # what the specialised steps assume: zones is +0.0, bit for bit
    assert "PIDMC_bits(s->p.zones)" in files.source
    cbackend.write(files, str(tmp_path))
    (tmp_path / "harness.c").write_text(_command_harness(files.name))
    exe = tmp_path / "harness"
    cmd = [CC, *CFLAGS, str(tmp_path / f"{files.name}.c"), str(tmp_path / "harness.c")]
    subprocess.run([*cmd, "-lm", "-o", str(exe)], check=True)
    inputs = np.random.default_rng(2).normal(scale=0.7, size=(200, 3))
    _same_u(irs, exe, {"zones": 0.0, "M1": 0.3}, inputs, {}, defaults=True)


def _emit_c(path: str, out: Path, *extra: str) -> int:
    return cli.main(["compile", path, "--emit", "c", "-o", str(out), *extra])


def test_emit_c_refuses_a_missing_parent_folder(tmp_path: Path, capsys) -> None:
    path = str(ROOT / "models" / "examples" / "sequential.penps")
    capsys.readouterr()
    assert _emit_c(path, tmp_path / "no" / "a" / "b") == 2
    err = capsys.readouterr().err
    assert (
        err
        == f"penps: error: -o {tmp_path / 'no/a/b'}: folder {tmp_path / 'no/a'} does not exist\n"
    )
    assert list(tmp_path.iterdir()) == []  # nothing created
    umask = os.umask(0o022)
    try:
        assert _emit_c(path, tmp_path / "new") == 0  # the folder itself is made
    finally:
        os.umask(umask)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["new"]  # no temporary folder left
    assert (tmp_path / "new").stat().st_mode & 0o777 == 0o755
    assert sorted(p.name for p in (tmp_path / "new").iterdir()) == [
        "Workers.c", "Workers.h", "Workers_main.c"
    ]  # fmt: skip
    assert all((tmp_path / "new" / n).stat().st_mode & 0o777 == 0o644 for n in ["Workers.c"])


def _old_set(folder: Path) -> dict[str, bytes]:
    folder.mkdir()
    old = {n: f"/* old {n} */\n".encode() for n in ["Workers.h", "Workers.c", "Workers_main.c"]}
    old["notes.txt"] = b"mine\n"
    for n, data in old.items():
        (folder / n).write_bytes(data)
    os.chmod(folder / "Workers.c", 0o600)
    return old


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def test_emit_c_force_swaps_in_the_whole_set(tmp_path: Path, capsys) -> None:
    path = str(ROOT / "models" / "examples" / "sequential.penps")
    out = tmp_path / "c"
    old = _old_set(out)
    assert _emit_c(path, out) == 2  # without --force: nothing replaced
    assert _contents(out) == old
    assert _emit_c(path, out, "--force") == 0
    new = _contents(out)
    assert sorted(new) == sorted(old) and new["notes.txt"] == b"mine\n"  # no temporary folder
    assert all(new[n] != old[n] for n in ["Workers.h", "Workers.c", "Workers_main.c"])
    assert (out / "Workers.c").stat().st_mode & 0o777 == 0o600  # a replaced file keeps its mode


def test_emit_c_force_keeps_the_old_set_when_one_file_cannot_be_replaced(
    tmp_path: Path, capsys, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = str(ROOT / "models" / "examples" / "sequential.penps")
    out = tmp_path / "c"
    old = _old_set(out)
    real = {"rename": os.rename, "replace": os.replace}

    def refusing(kind: str):
        # as an immutable file, or one of another user in a sticky folder: it can neither be
        # moved nor replaced
        def move(src, dst, *args, **kwargs):
            locked = str(out / "Workers_main.c")
            if os.fspath(src) == locked or (os.fspath(dst) == locked and os.path.lexists(locked)):
                raise PermissionError(1, "Operation not permitted", locked)
            return real[kind](src, dst, *args, **kwargs)

        return move

    for kind in real:  # the last file of the set cannot be replaced
        monkeypatch.setattr(os, kind, refusing(kind))
    capsys.readouterr()
    assert _emit_c(path, out, "--force") == 2
    err = capsys.readouterr().err
    assert err == f"penps: error: {out}: Operation not permitted\n"
    assert _contents(out) == old  # the old set, whole; the temporary folder removed
    monkeypatch.undo()
    os.remove(out / "Workers_main.c")
    (out / "Workers_main.c").mkdir()  # a folder where a file of the set goes: refused first
    (out / "Workers_main.c" / "keep").write_text("x")
    assert _emit_c(path, out, "--force") == 2
    assert "Workers_main.c: is a folder; not replacing it" in capsys.readouterr().err
    assert (out / "Workers_main.c" / "keep").read_text() == "x"
    assert (out / "Workers.c").read_bytes() == old["Workers.c"]
    assert sorted(p.name for p in out.iterdir()) == sorted(old)
