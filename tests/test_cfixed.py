"""The C back end in fixed point (``--emit c --number fixed:W.F``) against the interpreter.

Each test builds the generated files with the system C compiler (``-Wall -Wextra -pedantic
-Werror``, and no ``-lm``: the files use no C library mathematics) and compares what the
driver prints with what ``penps run --number fixed:W.F --csv`` prints: byte for byte, so every
value is the same raw value. Runtime errors must come at the same step, in the same program,
of the same kind. Without ``cc`` the tests are skipped, unless ``PENPS_REQUIRE_CC=1``.
"""

from __future__ import annotations

import contextlib
import glob
import io
import os
import random
import re
import shutil
import subprocess
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, note, settings
from hypothesis import seed as seeded
from hypothesis import strategies as st
from runseed import RUN_SEED, reproduce_line
from test_fixed_engines import fixed_models

import penps
from penps import cli, fixed
from penps.codegen import c_fixed
from penps.fixed import NumberError, parse_number

ROOT = Path(__file__).resolve().parent.parent
CC = shutil.which("cc") or shutil.which("gcc")
FLAGS = ["-std=c99", "-O1", "-Wall", "-Wextra", "-pedantic", "-Werror"]
PIDMC = str(ROOT / "models" / "pidmc.penps")
PIDMC_SETS = {"big": 1000.0, "w_floor": -1000.0}

if CC is None and os.environ.get("PENPS_REQUIRE_CC") != "1":
    pytest.skip("no C compiler (cc) on this machine", allow_module_level=True)


def build(files: c_fixed.CFiles, folder: Path, extra: str | None = None) -> Path:
    """Write the files and compile the driver (or ``extra``, a main of its own that
    includes NAME.c) warning-free; the program's path."""
    assert CC is not None, "PENPS_REQUIRE_CC=1 but no C compiler found"
    c_fixed_write(files, folder)
    exe = folder / "prog"
    if extra is None:
        sources = [folder / f"{files.name}.c", folder / f"{files.name}_main.c"]
    else:
        (folder / "extra.c").write_text(extra)
        sources = [folder / "extra.c"]
    done = subprocess.run(
        [CC, *FLAGS, *map(str, sources), "-o", str(exe)], capture_output=True, text=True
    )
    assert done.returncode == 0 and not done.stderr, done.stderr
    return exe


def c_fixed_write(files: c_fixed.CFiles, folder: Path) -> None:
    from penps.codegen import c as cbackend

    cbackend.write(files, str(folder), force=True)


def penps_run(args: list[str], tmp: Path) -> tuple[int, str, str]:
    """``penps run ARGS --csv FILE`` (the reference interpreter, unless ARGS name another
    engine): exit status, the CSV's text, stderr."""
    out = tmp / "penps.csv"
    if "--engine" not in args:
        args = [*args, "--engine", "interp"]
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        code = cli.main(["run", *args, "--csv", str(out), "--force"])
    text = out.read_text() if out.exists() else ""
    if out.exists():
        out.unlink()
    return code, text, err.getvalue()


_REPORT = re.compile(r"(?:(.*):(\d+):(\d+): )?runtime error: (.+?) in (.+) at step (\d+)$")
_PENPS = re.compile(
    r".*runtime error: (division by zero|overflow).* in (program `.*?`|the input `.*?`|"
    r"the halting condition) at step (\d+)"
)
KINDS = {"division by zero": 1, "overflow": 4}


def same_outcome(c: tuple[int, str, str], ref: tuple[int, str, str]) -> int | None:
    """The driver's outcome against penps run's: the same bytes on stdout; on an error the
    same step, kind and program. The failing step, or None."""
    code, out, err = c
    want_code, want, want_err = ref
    assert out == want
    assert code == want_code, (err, want_err)
    if code == 0:
        assert err == ""
        return None
    init = re.fullmatch(
        r"(.*:\d+:\d+): runtime error: (.+) in an initial value at init", err.strip()
    )
    if init:  # an initial value that fails: the same place and kind
        assert f"{init.group(1)}: runtime error: {init.group(2)}" in want_err
        assert "in the initial value of `" in want_err and "at reset" in want_err
        return 0
    m = _REPORT.fullmatch(err.strip())
    lines = [line for line in want_err.splitlines() if "runtime error" in line]
    r = _PENPS.match(lines[0]) if len(lines) == 1 else None
    assert m and r, (err, want_err)
    _, _, _, kind, where, step = m.groups()
    assert kind == r.group(1) and step == r.group(3)
    label = r.group(2)
    if label.startswith("program `"):
        assert where == label[len("program `") : -1]
    elif label.startswith("the input"):
        assert where == "a host input"
    else:
        assert where == label
    return int(step)


def run_c(exe: Path, *args: str) -> tuple[int, str, str]:
    done = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=120)
    return done.returncode, done.stdout, done.stderr


# ---------------------------------------------------------------- the draws' index


def _index_harness(name: str, pairs: list[tuple[int, int]]) -> str:
    rows = ",\n".join(f"    {{UINT64_C({z}), UINT64_C({n})}}" for z, n in pairs)
    return f"""
#include "{name}.c"
#include <stdio.h>

static const uint64_t cases[][2] = {{
{rows}
}};

int main(void)
{{
    size_t i;
    for (i = 0; i < sizeof cases / sizeof cases[0]; i++)
        printf("%llu\\n", (unsigned long long)penps_index(cases[i][0], cases[i][1]));
    return 0;
}}
"""


def test_draw_index_is_the_double_products_in_integers(tmp_path: Path) -> None:
    # the draws where the double product u * n rounds up to the next integer k: m * n just
    # below k * 2^53 (m = z >> 11); there ((m * n) >> 53) is k - 1 and int(u * n) is k
    rng = random.Random(7)
    pairs: list[tuple[int, int]] = []
    plain_differs = 0
    for n in [2, 3, 5, 6, 7, 12, 100, 101, 399, 400, 1000, 4099, 65537, 2**31 - 1]:
        for k in range(1, min(n, 40)):
            for j in range(1, 5):
                m, rest = divmod(k * 2**53 - j, n)
                if rest == 0 and m < 2**53:
                    pairs.append((m << 11 | rng.getrandbits(11), n))
        pairs += [(rng.getrandbits(64), n) for _ in range(20)]
        pairs += [((2**53 - 1) << 11, n), (0, n)]
    model = penps.load_text("system S { membrane m { var a = 1; a -> 1|a; a -> 1|a; } }")
    files = c_fixed.generate(model.ir, parse_number("fixed:16.8"))
    exe = build(files, tmp_path, extra=_index_harness(files.name, pairs))
    got = [int(v) for v in run_c(exe)[1].split()]
    want = [int(float(z >> 11) * 2.0**-53 * n) for z, n in pairs]
    assert got == want
    plain_differs = sum(((z >> 11) * n) >> 53 != w for (z, n), w in zip(pairs, want, strict=True))
    assert plain_differs > 0  # the cases where the plain integer form is wrong are here


# ---------------------------------------------------------------- random models

FORMATS = ["fixed:16.8", "fixed:10.9", "fixed:8.0", "fixed:32.16", "fixed:40.20", "fixed:53.30"]

PROPERTY = settings(
    max_examples=3,
    deadline=None,
    database=None,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: each example is a C build
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.data_too_large,
        HealthCheck.function_scoped_fixture,
    ],
)


@pytest.mark.parametrize("number", FORMATS)
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(), seed=st.integers(0, 2**64 - 1))
def test_random_models_c_equals_penps_run(src: str, seed: int, number: str, tmp_path: Path):
    note(reproduce_line())
    note(src)
    path = tmp_path / "r.penps"
    path.write_text(src)
    model = penps.load(str(path))
    fmt = parse_number(number)
    assert fmt is not None
    try:
        files = c_fixed.generate(model.ir, fmt)
    except NumberError as e:  # a constant that does not fit: penps run refuses it too
        code, _, err = penps_run([str(path), "--number", number, "--steps", "1"], tmp_path)
        assert code != 0 and "does not fit" in str(e) and "does not fit" in err
        return
    folder = tmp_path / "c"
    exe = build(files, folder)
    for steps, s in ((12, seed), (12, seed ^ 0x5DEECE66D)):
        args = [str(path), "--number", number, "--engine", "interp", "--seed", str(s)]
        ref = penps_run([*args, "--steps", str(steps)], tmp_path)
        same_outcome(run_c(exe, str(steps), str(s)), ref)


def _cells(rng: random.Random, fmt: fixed.Format) -> str:
    """A decimal cell: values of the format, ties, long decimals, out of range ones."""
    kind = rng.randrange(6)
    if kind == 0:
        r = rng.randint(fmt.lo, fmt.hi)
        return fmt.text(r)
    if kind == 1:  # a tie between two values of the format
        r = rng.randint(fmt.lo, fmt.hi - 1)
        return str(Decimal(r) / Decimal(2**fmt.frac) + Decimal(1) / Decimal(2 ** (fmt.frac + 1)))
    if kind == 2:
        return repr(rng.uniform(-1.2, 1.2) * 2.0 ** (fmt.width - 1 - fmt.frac))
    if kind == 3:
        return f"{rng.uniform(-3, 3):.{rng.randrange(1, 30)}f}"
    if kind == 4:
        return rng.choice(["1e-3", " 2.5 ", "-0", "+.5", "3.", "1_000.5", "7E-1", "0.000"])
    return repr(rng.gauss(0, 1))


@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:32.16", "fixed:53.40"])
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(host=True), seed=st.integers(0, 2**32))
def test_random_host_samples_c_equals_penps_run_inputs(
    src: str, seed: int, number: str, tmp_path: Path
):
    note(reproduce_line())
    note(src)
    path = tmp_path / "h.penps"
    path.write_text(src)
    model = penps.load(str(path))
    host = model.ir.host
    assert host is not None
    if not host.inputs:
        return
    fmt = parse_number(number)
    assert fmt is not None
    try:
        files = c_fixed.generate(model.ir, fmt)
    except NumberError:
        return
    exe = build(files, tmp_path / "c")
    rng = random.Random(seed)
    names = [model.ir.slots[i].name for i in host.inputs]
    order = rng.sample(names, len(names))  # columns in any order
    rows = [",".join(_cells(rng, fmt) for _ in names) for _ in range(10)]
    (tmp_path / "in.csv").write_text(",".join(order) + "\n" + "\n".join(rows) + "\n")
    args = [str(path), "--number", number, "--engine", "interp", "--seed", str(seed)]
    ref = penps_run([*args, "--inputs", str(tmp_path / "in.csv")], tmp_path)
    same_outcome(run_c(exe, "--inputs", str(tmp_path / "in.csv"), str(seed)), ref)


# ---------------------------------------------------------------- decimals into the format

ECHO = """system S {
    membrane m { var u = 0, z = 0; z -> 1|z; }
    host { input u; output u; run 1; }
}
"""

TRICKY = [
    "0", "-0", "1", "-1", "0.5", "-0.5", "1.5", "2.5", "-2.5", " 3.25 ", "\t4\t", "+7", ".5",
    "5.", "1e2", "1E+2", "-1e-2", "1_0.2_5", "1_0e1_0", "0.1", "0.2", "0.3", "1.1", "127.99",
    "127.998046875", "127.998046874", "127.998046876", "-128", "-128.001953125",
    "-128.0019531250001", "128", "1e400", "-1e400", "1e-400", "0.00390625", "0.001953125",
    "0.0019531250000000000000000000000000000000000000000000000000000000000000000000001",
    "0.005859375", "-0.005859375", "00000000000000000000000000000000000000000000000001.5",
    "0." + "0" * 120 + "1", "1" + "0" * 30, "9" * 20 + "e-18", "inf", "-Infinity", "nan",
    '"2.75"', "1e", "e1", "1.2.3", "--1", "1__0", "_1", "1_", "", " ", "abc", "0x10", "1.5f",
]  # fmt: skip


@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:12.0", "fixed:53.52", "fixed:53.0"])
def test_input_decimals_are_rounded_exactly_as_penps_run(number: str, tmp_path: Path) -> None:
    fmt = parse_number(number)
    assert fmt is not None
    (tmp_path / "echo.penps").write_text(ECHO)
    model = penps.load(str(tmp_path / "echo.penps"))
    exe = build(c_fixed.generate(model.ir, fmt), tmp_path / "c")
    checked = 0
    for cell in TRICKY:
        (tmp_path / "in.csv").write_text(f"u\n{cell}\n")
        ref = penps_run(
            [
                str(tmp_path / "echo.penps"),
                "--number",
                number,
                "--inputs",
                str(tmp_path / "in.csv"),
            ],
            tmp_path,
        )
        got = run_c(exe, "--inputs", str(tmp_path / "in.csv"))
        if ref[0] == 2:  # not a number: one line each, the same message after `error: `
            assert got[0] == 2 and got[1] == ""
            assert got[2].split("error: ", 1)[1] == ref[2].split("error: ", 1)[1], cell
            continue
        same_outcome(got, ref)
        if ref[0] == 0 and cell.strip():  # the value: the exact decimal's, half to even
            exact = Fraction(Decimal(cell.strip().strip('"').replace("_", "")))
            r = round(exact * fmt.one)
            assert ref[1].splitlines()[-1] == f"1,{fmt.text(r)}", cell
            checked += 1
    assert checked > 12


def test_the_double_rounding_of_a_decimal_is_avoided(tmp_path: Path) -> None:
    # 0.5 + 2^-60 is a tie for fixed:8.0 once read as a double (the nearest double is 0.5,
    # rounded to 0, even); the decimal itself is above the tie, so it rounds to 1
    cell = str(Decimal(1) / 2 + Decimal(2) ** -60)
    assert float(cell) == 0.5
    (tmp_path / "echo.penps").write_text(ECHO)
    (tmp_path / "in.csv").write_text(f"u\n{cell}\n")
    model = penps.load(str(tmp_path / "echo.penps"))
    exe = build(c_fixed.generate(model.ir, parse_number("fixed:8.0")), tmp_path / "c")
    got = run_c(exe, "--inputs", str(tmp_path / "in.csv"))
    ref = penps_run(
        [
            str(tmp_path / "echo.penps"),
            "--number",
            "fixed:8.0",
            "--inputs",
            str(tmp_path / "in.csv"),
        ],
        tmp_path,
    )
    assert got == (0, "step,u\n0,0\n1,1\n", "") and ref[1] == got[1]


# ---------------------------------------------------------------- shipped models


def _shipped() -> list[str]:
    out = []
    for p in sorted(glob.glob(str(ROOT / "models" / "**" / "*.penps"), recursive=True)):
        if os.path.basename(p) in {"grid_diffusion.penps"} or re.search(
            r'^\s*use\s+"', open(p).read(), re.M
        ):
            continue
        out.append(p)
    return out


@pytest.mark.parametrize("number", ["fixed:32.16", "fixed:53.20"])
@pytest.mark.parametrize("path", _shipped(), ids=os.path.basename)
def test_shipped_models_c_equals_penps_run(path: str, number: str, tmp_path: Path) -> None:
    sets = PIDMC_SETS if path == PIDMC else {}
    model = penps.load(path, params=sets)
    fmt = parse_number(number)
    assert fmt is not None
    try:
        files = c_fixed.generate(model.ir, fmt, params=model.params)
    except (NumberError, c_fixed.Refused) as e:
        # refused with one line, as the interpreter refuses it
        assert "\n" not in str(e)
        code, _, err = penps_run([path, "--number", number, "--steps", "1"], tmp_path)
        assert code != 0
        pytest.skip(f"refused in {number}: {e}")
    text = "\n".join(files.files().values())
    assert not re.search(r"\b(float|double)\b|math\.h|\bfabs\b", text)
    exe = build(files, tmp_path / "c")
    set_args = [a for k, v in sets.items() for a in ("--set", f"{k}={v:g}")]
    ref = penps_run([path, *set_args, "--number", number, "--steps", "40", "--seed", "3"], tmp_path)
    same_outcome(run_c(exe, "40", "3"), ref)


def _pidmc_inputs(n: int, seed: int) -> str:
    import numpy as np

    rng = np.random.default_rng(seed)
    k = np.arange(n)
    e = 0.8 * np.sin(k / 300.0) + 0.05 * rng.normal(size=n) + 1.5 * ((k // 400) % 2)
    de = np.diff(e, prepend=0.0)
    dde = np.diff(de, prepend=0.0)
    rows = [
        f"{a!r},{b!r},{c!r}" for a, b, c in zip(e.tolist(), de.tolist(), dde.tolist(), strict=True)
    ]
    return "Ne,x_2,x_3\n" + "\n".join(rows) + "\n"


@pytest.mark.parametrize(
    "number,rows",
    [("fixed:32.16", 2000), ("fixed:53.30", 300), ("fixed:24.10", 600), ("fixed:20.8", 5),
     pytest.param("fixed:53.40", 20000, marks=pytest.mark.slow),
     pytest.param("fixed:32.16", 20000, marks=pytest.mark.slow)],
)  # fmt: skip
def test_pidmc_input_sequence_c_equals_penps_run(number: str, rows: int, tmp_path: Path):
    model = penps.load(PIDMC, params=PIDMC_SETS)
    fmt = parse_number(number)
    assert fmt is not None
    exe = build(c_fixed.generate(model.ir, fmt, params=model.params), tmp_path / "c")
    (tmp_path / "in.csv").write_text(_pidmc_inputs(rows, rows))
    args = [PIDMC, "--set", "big=1000", "--set", "w_floor=-1000", "--number", number]
    ref = penps_run([*args, "--inputs", str(tmp_path / "in.csv")], tmp_path)
    got = run_c(exe, "--inputs", str(tmp_path / "in.csv"))
    same_outcome(got, ref)
    assert len(got[1].splitlines()) == rows + 2 or got[0] == 1


# ---------------------------------------------------------------- errors and refusals

FAULTS = """system F {
    membrane m parallel {
        var a = 100, b = 0, c = 1, d = 0, x = 1;
        c + c -> 1|c;
        a / b -> 1|d when c > 1000;
        x -> 1|x when a * a * a * a > 0;
    }
}
"""


@pytest.mark.parametrize(
    "number,kind,program", [("fixed:16.4", "overflow", "m program 1"),
                            ("fixed:24.8", "division by zero", "m program 2"),
                            ("fixed:53.40", "division by zero", "m program 2")],
)  # fmt: skip
def test_faults_at_the_interpreters_step(number: str, kind: str, program: str, tmp_path: Path):
    # c doubles every step; at step 11 (c = 1024 at its start) c + c overflows fixed:16.4
    # (2048 > 2047.9375), and elsewhere the guard c > 1000 opens a / 0. The guard of the
    # third program overflows (10^8) in every format: it never holds, and is no error.
    path = tmp_path / "f.penps"
    path.write_text(FAULTS)
    model = penps.load(str(path))
    fmt = parse_number(number)
    assert fmt is not None
    exe = build(c_fixed.generate(model.ir, fmt), tmp_path / "c")
    ref = penps_run([str(path), "--number", number, "--steps", "30"], tmp_path)
    got = run_c(exe, "30")
    assert same_outcome(got, ref) == 11
    assert f"runtime error: {kind} in {program} at step 11" in got[2]
    assert got[1].splitlines()[-1] == "10,100,0,1024,0,1"  # the state before the failing step


OPERATIONS = """system O {
    membrane m parallel zero-reset {
        var a = -2.75, b = 0.3, c = 7, g = 1;
        var r1 = 0, r2 = 0, r3 = 0, r4 = 0, r5 = 0, r6 = 0, r7 = 0, r8 = 0, r9 = 0;
        var s1 = 0, s2 = 0, s3 = 0;
        a + 0 -> 1|a;
        b + 0 -> 1|b;
        c + 0 -> 1|c;
        g * 1.5 -> 1|g;
        a / b + (-a) / c -> 1|r1;
        a * b - floor(a) + ceil(a) * 2 -> 1|r2;
        abs(a) + sgn(a) - sgn(b) * (a < b) + (a >= c) -> 1|r3;
        tanh(a) + tanh(b * 3) - tanh(c) -> 1|r4;
        a ^ 3 / c + b ^ 0 -> 1|r5;
        min(a, b, c) - max(a, -c) + (a != a) -> 1|r6;
        min(g * 3, 1) -> 1|r7;
        a * c / 3 -> 1|s1 + 2|s2 + 1.1|s3;
        -(c / 3) -> 3|s1 + 1|s2;
        (g + 0) / (c - 6 - (r9 > 15)) -> 1|r8;
        r9 + 1 -> 1|r9;
    }
}
"""


@pytest.mark.parametrize(
    "number", ["fixed:16.8", "fixed:20.13", "fixed:32.16", "fixed:40.20", "fixed:53.30"]
)
def test_every_operation_c_equals_penps_run(number: str, tmp_path: Path) -> None:
    # negative operands (floors, not truncations), shares of negative productions, tanh on
    # and off its table, and g growing by 1.5 a step until g * 3 overflows inside min()
    # (where no later check would see it), or (g > 20) opens g / 0
    path = tmp_path / "o.penps"
    path.write_text(OPERATIONS)
    model = penps.load(str(path))
    fmt = parse_number(number)
    assert fmt is not None
    exe = build(c_fixed.generate(model.ir, fmt), tmp_path / "c")
    ref = penps_run([str(path), "--number", number, "--steps", "60"], tmp_path)
    assert same_outcome(run_c(exe, "60"), ref) is not None  # every format fails, at its step


def test_refusals_are_one_line(tmp_path: Path, capsys) -> None:
    src = tmp_path / "s.penps"
    src.write_text("system S { membrane m { var a = 2; sqrt(a) -> 1|a; } }\n")
    code = cli.main(
        ["compile", str(src), "--emit", "c", "--number", "fixed:32.16", "-o", str(tmp_path / "o")]
    )
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1 and "`sqrt`" in err and "s.penps:1:" in err
    assert not (tmp_path / "o").exists()
    code = cli.main(
        ["compile", PIDMC, "--emit", "c", "--number", "fixed:16.8", "-o", str(tmp_path / "o")]
    )
    err = capsys.readouterr().err
    assert code != 0 and err.count("\n") == 1 and "`w_floor`" in err and "pidmc.penps:" in err
    code = cli.main(["compile", PIDMC, "--emit", "c", "--number", "fixed:64.8", "-o", "x"])
    assert code == 2 and capsys.readouterr().err.count("\n") == 1
    ieee = ["compile", PIDMC, "--emit", "c", "--number", "fixed:32.16", "--ieee"]
    code = cli.main([*ieee, "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "IEEE semantics are for doubles only" in err


def test_cli_emit_c_in_fixed_point_and_its_driver(tmp_path: Path, capsys) -> None:
    out = tmp_path / "o"
    args = ["compile", PIDMC, "--emit", "c", "--number", "fixed:40.20", "-o", str(out)]
    args += ["--set", "big=1000", "--set", "w_floor=-1000"]
    assert cli.main(args) == 0
    assert "wrote" in capsys.readouterr().err
    assert cli.main([*args]) != 0  # the files exist: not overwritten without --force
    assert "use --force" in capsys.readouterr().err
    header = (out / "PIDMC.h").read_text()
    assert "int64_t Ucur;" in header and "#define PIDMC_FRAC_BITS 20" in header
    source = (out / "PIDMC.c").read_text()
    assert "__int128" in source and "specialised step" not in source
    assert f"(-INT64_C({1000 << 20}))" in source
    exe = out / "prog"
    assert CC is not None
    done = subprocess.run(
        [CC, *FLAGS, str(out / "PIDMC.c"), str(out / "PIDMC_main.c"), "-o", str(exe)]
    )
    assert done.returncode == 0
    bad = run_c(exe)
    assert bad[0] == 2 and "usage:" in bad[2] and "--inputs IN.csv" in bad[2]
    (tmp_path / "in.csv").write_text("Ne,x_2\n1,2\n")
    bad = run_c(exe, "--inputs", str(tmp_path / "in.csv"))
    assert bad[0] == 2 and bad[2].endswith(
        "in.csv:1: no column `x_3` (the model's inputs: Ne, x_2, x_3)\n"
    )
    (tmp_path / "in.csv").write_text("Ne,x_2,x_3\n1,2,3\n1,2\n")
    bad = run_c(exe, "--inputs", str(tmp_path / "in.csv"))
    assert bad[0] == 2 and bad[2].endswith("in.csv:3: 2 values, the header has 3\n")


def test_sim_bench_c_fixed_runs_the_interpreters_samples() -> None:
    # `penps sim bench --c-fixed`: the fixed-point C in the benchmark's host loop gives the
    # interpreter's outputs (the figures compare like with like)
    from penps_sim.bench import inner

    errors = inner.error_sequence(300)
    r = inner.time_c_fixed(errors, 1, "fixed:40.20")
    assert r is not None and r["c_fixed_steps"] == r["c_double_steps"]
    ref = penps.load(PIDMC, params=PIDMC_SETS).compile(engine="interp", number="fixed:40.20")
    acc, e1, de1 = 0.0, 0.0, 0.0
    for e in errors.tolist():
        de = e - e1
        acc += float(ref.sample([e, de, de - de1])[0])
        e1, de1 = e, de
    assert r["c_fixed_sum_u"] == acc
