"""The SystemVerilog back end (``penps compile --emit verilog --number fixed:W.F``): its
testbench under Verilator prints ``penps run --csv``'s trace byte for byte (steps, host
samples from an inputs CSV, runtime errors at the same step); Verilator's ``-Wall`` lint is
clean on what it writes; hostile names; refusals; the exact integer forms it relies on.

Verilator builds are slow (tens of seconds each): the default suite builds two binaries
(one module fixture each); every shipped model, PIDMC over 20 000 samples and random models
are ``slow``. Without ``verilator`` on PATH the simulation tests skip, unless
PENPS_REQUIRE_VERILATOR=1 (CI), where they fail."""

from __future__ import annotations

import os
import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import penps
from penps import fixed
from penps.codegen import verilog, verilog_serial

ROOT = Path(__file__).resolve().parent.parent
PIDMC = ROOT / "models" / "pidmc.penps"
PIDMC_SETS = ["--set", "big=1000", "--set", "w_floor=-1000"]
PENPS = [sys.executable, "-m", "penps.cli"]


def _need(tool: str) -> None:
    if shutil.which(tool) is None:
        if os.environ.get("PENPS_REQUIRE_VERILATOR") == "1":
            pytest.fail(f"{tool} is not on PATH and PENPS_REQUIRE_VERILATOR=1")
        pytest.skip(f"{tool} is not on PATH (Debian: apt-get install verilator)")


def penps_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*PENPS, *args], capture_output=True, text=True, cwd=cwd, check=False)


class Built:
    """A model compiled with --emit verilog and its testbench built by Verilator."""

    def __init__(self, model: Path, number: str, folder: Path, sets: list[str] | None = None,
                 schedule: str = "parallel"):  # fmt: skip
        _need("verilator")
        self.model, self.number, self.folder, self.sets = model, number, folder, sets or []
        self.schedule = schedule
        r = penps_cli("compile", str(model), "--emit", "verilog", "--number", number,
                      "-o", str(folder), "--schedule", schedule, *self.sets)  # fmt: skip
        assert r.returncode == 0, r.stderr
        self.compile_err = r.stderr
        self.name = next(folder.glob("*_tb.sv")).name[: -len("_tb.sv")]
        b = subprocess.run(
            ["verilator", "--binary", "--top-module", f"{self.name}_tb",
             f"{self.name}.sv", f"{self.name}_tb.sv"],
            cwd=folder, capture_output=True, text=True, check=False,
        )  # fmt: skip
        assert b.returncode == 0, b.stdout[-3000:] + b.stderr[-3000:]
        self.binary = folder / "obj_dir" / f"V{self.name}_tb"

    def tb(self, *plusargs: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(self.binary), *plusargs], capture_output=True, text=True, check=False
        )

    def run(self, *args: str) -> subprocess.CompletedProcess[str]:
        return penps_cli("run", str(self.model), "--number", self.number, "--csv", "-",
                         *self.sets, *args)  # fmt: skip

    def same_steps(self, steps: int, seed: int) -> tuple[str, int]:
        hw = self.tb(f"+steps={steps}", f"+seed={seed}")
        sw = self.run("--steps", str(steps), "--seed", str(seed))
        assert hw.stdout == sw.stdout, (hw.stderr, sw.stderr)
        assert (hw.returncode == 0) == (sw.returncode == 0), (hw.stderr, sw.stderr)
        return hw.stderr, hw.returncode

    def same_inputs(self, csv: Path, seed: int = 0) -> tuple[str, int]:
        hw = self.tb(f"+inputs={csv}", f"+seed={seed}")
        sw = self.run("--inputs", str(csv), "--seed", str(seed))
        assert hw.stdout == sw.stdout, (hw.stderr, sw.stderr)
        assert (hw.returncode == 0) == (sw.returncode == 0), (hw.stderr, sw.stderr)
        return hw.stderr, hw.returncode


def lint(folder: Path) -> None:
    """``verilator --lint-only -Wall`` on the module alone and with its testbench."""
    name = next(folder.glob("*_tb.sv")).name[: -len("_tb.sv")]
    for args in (
        [f"{name}.sv"],
        ["--timing", "--top-module", f"{name}_tb", f"{name}.sv", f"{name}_tb.sv"],
    ):
        r = subprocess.run(["verilator", "--lint-only", "-Wall", *args], cwd=folder,
                           capture_output=True, text=True, check=False)  # fmt: skip
        assert r.returncode == 0 and "%Warning" not in r.stderr, r.stderr[-3000:]


# A model with every construct of the subset, named to be hostile: a system named `module`,
# SystemVerilog keywords and names the generator uses itself.
KITCHEN = """\
system module {
    param gain = 0.75;
    membrane always_ff {
        var clk = 1, x_a = 0.5, in_sample = 2, step = -1, p0_value = 3;
        enzyme rng = 4, done = 0;
        clk / (step + 1.25) + tanh(x_a) [rng ->] 1|x_a + 2|p0_value;
        min(clk, x_a) * gain - abs(step) -> 1|step + 1.1|clk when x_a < 3;
        floor(p0_value) + ceil(x_a) / 3 -> 1|in_sample;
        x_a / (in_sample - 5) -> 1|clk;
        sgn(step) - (x_a >= 1) + max(clk, 0.5)^2 -> 1|done;
        membrane begin sequential {
            var y0 = 1, y1 = 2;
            enzyme e0 = 1;
            y0 + y1 / (y0 + 7) [e0 ->] 1|y1;
            y1 * 0.5 -> 1|y0 + 1|e0;
            y0 -> 1|y0;
        }
        membrane end one-parallel {
            var z0 = 1, z1 = 2, z2 = 3;
            enzyme f0 = 5;
            z0 + z1 -> 1|z2;
            z1 - 0.25 [f0 ->] 1|z0;
            z2 * z0 -> 1|z1;
            z2 / 4 -> 1|f0;
        }
        membrane wire {
            var r0 = 1, r1 = 0;
            r0 + 1 -> 1|r1;
            r1 - 1 -> 1|r0;
            r0 * r1 -> 1|r0;
        }
    }
    host {
        input x_a, in_sample;
        output clk, step;
        restore done;
        run until done > 1 max 3;
    }
}
"""


SCHEDULES = ["parallel", "serial"]


@pytest.fixture(scope="module", params=SCHEDULES)
def kitchen(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Built:
    d = tmp_path_factory.mktemp("kitchen")
    (d / "kitchen.penps").write_text(KITCHEN)
    return Built(d / "kitchen.penps", "fixed:16.8", d / "out", schedule=request.param)


def test_kitchen_steps_byte_for_byte_and_the_failing_step(kitchen: Built) -> None:
    for seed in (0, 1, 2**64 - 1):
        err, rc = kitchen.same_steps(60, seed)
        assert rc == 0 and err == ""
    # at fixed:16.8 a sum overflows at step 171 (seed 1): the same rows, then the error
    err, rc = kitchen.same_steps(300, 1)
    assert rc == 1
    assert ":10:9: runtime error: overflow in program `always_ff program 5` at step 171" in err


def test_kitchen_host_samples_and_errors(kitchen: Built, tmp_path: Path) -> None:
    rng = random.Random(3)
    rows = ["x_a,in_sample"] + [
        f"{rng.uniform(-3, 3):.3f},{rng.choice([1, 2, -3, 0.5, 7])}" for _ in range(40)
    ]
    ok = tmp_path / "ok.csv"
    ok.write_text("\n".join(rows[:13]) + "\n")
    err, rc = kitchen.same_inputs(ok, seed=9)
    assert rc == 0 and err == ""
    # sample 16: a quotient out of range, in the step the interpreter names
    over = tmp_path / "over.csv"
    over.write_text("\n".join(rows) + "\n")
    err, rc = kitchen.same_inputs(over, seed=9)
    assert rc == 1 and "overflow in program `always_ff program 1` at step 47 " in err, err
    # in_sample = 5: a division by zero at that sample's first step (step 10)
    div0 = tmp_path / "div0.csv"
    div0.write_text("in_sample, x_a\n1,0.5\n2,-1\n-3,0.25\n5,5\n3,3\n")
    err, rc = kitchen.same_inputs(div0)
    assert rc == 1 and "division by zero in program `always_ff program 4` at step 10" in err
    # an input outside the format: the rows before it, then the error of that sample
    big = tmp_path / "big.csv"
    big.write_text("x_a,in_sample\n0.5,1\n300,1\n")
    err, rc = kitchen.same_inputs(big)
    assert rc == 1 and "outside fixed:16.8" in err


def test_a_slot_nothing_reads_lints_clean(tmp_path: Path) -> None:
    # `u` of a zero-reset membrane is written and never read (only `v` is an output): still
    # state, printed by the testbench, so no UNUSEDSIGNAL warning (found by the random models)
    _need("verilator")
    src = tmp_path / "unused.penps"
    src.write_text("system R {\nmembrane root {\nmembrane a zero-reset {\nvar u = 0, v = 0;\n"
                   "0.25 -> 0.5|u;\n}\n}\nhost {\noutput v;\nrun 1;\n}\n}\n")  # fmt: skip
    out = tmp_path / "rtl"
    r = penps_cli("compile", str(src), "--emit", "verilog", "--number", "fixed:32.16", "-o",
                  str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    lint(out)


def test_kitchen_lint_and_mangled_names(kitchen: Built) -> None:
    _need("verilator")
    lint(kitchen.folder)
    sv = (kitchen.folder / "penps_module.sv").read_text()
    assert "module penps_module (" in sv
    for hostile in ("x_clk", "x_x_a", "x_in_sample", "x_step", "x_p0_value", "x_rng"):
        if kitchen.schedule == "parallel":
            assert f" {hostile};" in sv
        else:  # the slots live in the register file: named in its comments only
            assert re.search(rf"^  //   \d+: slot {hostile[2:]}$", sv, re.M), hostile
    assert "input  logic signed [15:0] in_in_sample" in sv
    assert "cycles per step" in kitchen.compile_err


@pytest.fixture(scope="module", params=["parallel", pytest.param("serial", marks=pytest.mark.slow)])
def pidmc(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory) -> Built:
    folder = tmp_path_factory.mktemp("pidmc") / "out"
    return Built(PIDMC, "fixed:32.16", folder, PIDMC_SETS, schedule=request.param)


def busy_cycles(stderr: str) -> tuple[int, int]:
    """The testbench's ``+cycles`` line: busy cycles and steps."""
    m = re.fullmatch(r"cycles: (\d+) busy cycles in (\d+) steps\n", stderr)
    assert m, stderr
    return int(m.group(1)), int(m.group(2))


def pidmc_inputs(n: int, seed: int) -> tuple[str, dict[str, int]]:
    """A random input sequence whose errors fall in every expert zone (30): PD (|e|/emax >
    M1), PI (< M2) and the middle; the counts per zone."""
    rng = random.Random(seed)
    zones = {"PD": 0, "PI": 0, "PID": 0}
    lines = ["Ne,x_2,x_3"]
    for _ in range(n):
        e = rng.choice([rng.uniform(-3.5, 3.5), rng.uniform(-0.35, 0.35), rng.uniform(-1.5, 1.5)])
        e = round(e, 4)
        zone = "PD" if min(abs(e) / 2, 1) > 0.8 else "PI" if min(abs(e) / 2, 1) < 0.2 else "PID"
        zones[zone] += 1
        lines.append(f"{e},{rng.uniform(-0.6, 0.6):.4f},{rng.uniform(-0.3, 0.3):.4f}")
    return "\n".join(lines) + "\n", zones


def test_pidmc_samples_byte_for_byte(pidmc: Built, tmp_path: Path) -> None:
    text, zones = pidmc_inputs(400, 1)
    assert min(zones.values()) > 50
    path = tmp_path / "in.csv"
    path.write_text(text)
    err, rc = pidmc.same_inputs(path)
    assert rc == 0 and err == ""
    if pidmc.schedule == "parallel":
        assert "PIDMC: 50 cycles per step" in pidmc.compile_err
        assert "1 + k x (50 + 1) cycles" in pidmc.compile_err
    else:
        # every sample is 4 steps: the measured cycles stay within the printed bound
        m = re.search(r"at most (\d+) cycles per step .*: at most 1 \+ (\d+) \+ k x \((\d+) "
                      r"\+ (\d+)\) cycles", pidmc.compile_err)  # fmt: skip
        assert m, pidmc.compile_err
        step, prologue, _, halt = (int(g) for g in m.groups())
        cycles, steps = busy_cycles(pidmc.tb(f"+inputs={path}", "+seed=0", "+cycles").stderr)
        assert steps == 4 * 400
        assert prologue + halt * 4 < cycles / 400 < prologue + 4 * (step + halt)


def test_pidmc_lint_and_an_input_out_of_range(pidmc: Built, tmp_path: Path) -> None:
    lint(pidmc.folder)
    path = tmp_path / "bad.csv"
    path.write_text("x_2,Ne,x_3\n0.1,0.5,0\n0,40000,0\n")
    err, rc = pidmc.same_inputs(path)
    assert rc == 1 and "outside fixed:32.16" in err and err.count("\n") == 1


@pytest.mark.slow
def test_pidmc_20000_samples(pidmc: Built, tmp_path: Path) -> None:
    text, zones = pidmc_inputs(20000, 7)
    assert min(zones.values()) > 3000
    path = tmp_path / "in.csv"
    path.write_text(text)
    err, rc = pidmc.same_inputs(path, seed=5)
    assert rc == 0 and err == ""


# ---------------------------------------------------------------- every shipped model


SHIPPED = [
    ("exchange", "fixed:24.12"),
    ("host_interface", "fixed:24.12"),
    ("one_parallel", "fixed:48.8"),
    ("pavel_buiu", "fixed:24.12"),
    ("plain_nps", "fixed:24.12"),
    ("random_choice", "fixed:24.12"),
    ("sequential", "fixed:48.8"),
    ("thermostat", "fixed:24.12"),
]


@pytest.mark.slow
@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize(("model", "number"), SHIPPED)
def test_shipped_models(model: str, number: str, schedule: str, tmp_path: Path) -> None:
    path = ROOT / "models" / "examples" / f"{model}.penps"
    built = Built(path, number, tmp_path / "out", schedule=schedule)
    lint(built.folder)
    for seed in (0, 11):
        built.same_steps(150, seed)
    if schedule == "serial":
        m = re.search(r"at most (\d+) cycles per step", built.compile_err)
        assert m, built.compile_err
        cycles, steps = busy_cycles(built.tb("+steps=150", "+seed=0", "+cycles").stderr)
        assert steps == 150 and 0 < cycles <= 150 * int(m.group(1))


# ---------------------------------------------------------------- random models


@pytest.mark.slow
@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:10.9", "fixed:8.0", "fixed:32.16"])
def test_random_models(number: str, schedule: str, tmp_path: Path) -> None:
    """Random models of every mode (tests/test_fixed_engines.py's generator), with hosts
    and without: overflow and division by zero are common in the narrow formats."""
    from hypothesis import HealthCheck, given, settings
    from test_fixed_engines import fixed_models

    failed = []

    @settings(max_examples=3, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))  # fmt: skip
    @given(src=fixed_models(host=number == "fixed:32.16"))
    def check(src: str) -> None:
        d = Path(tmp_path) / f"m{len(failed)}"
        failed.append(0)
        d.mkdir()
        (d / "m.penps").write_text(src)
        try:
            verilog.generate(penps.load(str(d / "m.penps")).ir, fixed.parse_number(number))
        except fixed.NumberError:
            return  # a constant out of range, refused as by the interpreter
        built = Built(d / "m.penps", number, d / "out", schedule=schedule)
        lint(built.folder)
        for seed in (1, 2):
            _, rc = built.same_steps(40, seed)
            failed[-1] |= rc

    check()


# ---------------------------------------------------------------- without Verilator


def test_draw_index_equals_the_double_product() -> None:
    """The RTL's index (the exact product rounded to 53 bits, then >> 53) is int(u * n),
    u = (z >> 11) * 2^-53, a product of doubles, for every n <= 300 (up to MAX_DRAW_N under
    -m slow): the product can round up onto a whole k only from just below it, so the two
    closest m * n around every k * 2^53 are checked, and random draws."""
    _check_draws(300)
    # the plain truncation (z >> 11) * n >> 53 is not enough: here the double rounds up
    m = 6004799503160661
    assert int(m * 2.0**-53 * 3) == 2 == verilog.draw_index(m << 11, 3)
    assert (m * 3) >> 53 == 1


@pytest.mark.slow
def test_draw_index_up_to_the_bound() -> None:
    _check_draws(verilog.MAX_DRAW_N)


def _check_draws(top: int) -> None:
    two53 = 1 << 53
    rng = random.Random(1)
    for n in range(1, top + 1):
        ms = [rng.getrandbits(53) for _ in range(20)] + [two53 - 1, 0, 1]
        for k in range(1, n + 1):
            m = (k * two53 - 1) // n  # the largest m with m * n < k * 2^53
            ms += [m - 1, m, m + 1]
        for m in ms:
            if 0 <= m < two53:
                assert int(m * 2.0**-53 * n) == verilog.draw_index(m << 11, n), (n, m)


def test_constant_division_is_floor() -> None:
    rng = random.Random(5)
    for d in [3, 5, 7, 10, 31, 1000003, (1 << 31) - 1, 2, 8]:
        for width in (10, 40, 70):
            cd = verilog.ConstDiv(d, width)
            hi = (1 << (width - 2)) - 1
            values = [0, 1, -1, hi, -hi, d, -d, d - 1, -(d - 1), d + 1, -(d + 1)]
            values += [rng.randint(-hi, hi) for _ in range(2000)]
            values += [q * d + r for q in (hi // d, -(hi // d)) for r in (-1, 0, 1)]
            for p in values:
                assert cd(p) == p // d, (d, width, p)


def test_names_are_mangled_apart() -> None:
    names = verilog.sv_names(["a.b", "a_b", "module", "", "é", "x", "x"])
    assert len(set(names)) == len(names)
    assert all(n.replace("_", "").isalnum() for n in names)
    assert verilog.module_name("module") == "penps_module"
    assert verilog.module_name("3d") == "penps_3d"
    assert verilog.module_name("m_tb") == "penps_m_tb"
    assert verilog.module_name("PIDMC") == "PIDMC"
    assert verilog.sv_string('a"b\\c%d') == '"a\\042b\\134c\\045d"'


REFUSED = """\
system R {
    membrane m {
        var a = 1, b = 2;
        a + 1 -> 1|b;
        sqrt(b) -> 1|a;
    }
}
"""


def test_refusals_are_one_line_with_the_place(tmp_path: Path) -> None:
    src = tmp_path / "r.penps"
    src.write_text(REFUSED)
    r = penps_cli("compile", str(src), "--emit", "verilog", "--number", "fixed:16.8",
                  "-o", str(tmp_path / "o"))  # fmt: skip
    assert r.returncode != 0 and r.stderr.count("\n") == 1, r.stderr
    assert f"{src}:5:9:" in r.stderr and "`sqrt`" in r.stderr
    assert not (tmp_path / "o").exists()
    r = penps_cli("compile", str(src), "--emit", "verilog", "-o", str(tmp_path / "o"))
    assert r.returncode != 0 and "--number fixed:W.F" in r.stderr and r.stderr.count("\n") == 1
    r = penps_cli("compile", str(PIDMC), "--emit", "verilog", "--number", "fixed:32.16",
                  "-o", str(tmp_path / "o"))  # fmt: skip
    assert r.returncode != 0 and "does not fit" in r.stderr and r.stderr.count("\n") == 1
    grid = ROOT / "models" / "examples" / "grid_diffusion.penps"  # 2 N^2 programs
    r = penps_cli("compile", str(grid), "--emit", "verilog", "--number", "fixed:24.12",
                  "--set", "N=32", "-o", str(tmp_path / "o"))  # fmt: skip
    assert r.returncode != 0 and "generates at most 2000" in r.stderr, r.stderr
    assert "has 2048 programs" in r.stderr and f"{grid}:" in r.stderr, r.stderr
    assert r.stderr.count("\n") == 1 and not (tmp_path / "o").exists()


def test_the_folder_is_written_once_and_kept_without_force(tmp_path: Path) -> None:
    out = tmp_path / "o"
    args = ["compile", str(PIDMC), "--emit", "verilog", "--number", "fixed:32.16", "-o",
            str(out), *PIDMC_SETS]  # fmt: skip
    r = penps_cli(*args)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["PIDMC.sv", "PIDMC_tb.sv", "README.txt"]
    (out / "PIDMC.sv").write_text("mine")
    r = penps_cli(*args)
    assert r.returncode != 0 and "--force" in r.stderr
    assert (out / "PIDMC.sv").read_text() == "mine"
    assert penps_cli(*args, "--force").returncode == 0
    readme = (out / "README.txt").read_text()
    assert "verilator --binary --top-module PIDMC_tb PIDMC.sv PIDMC_tb.sv" in readme


@pytest.mark.slow
def test_bench_hw_reports_the_synthesis(tmp_path: Path) -> None:
    """Yosys figures (and nextpnr's Fmax where installed) for a small host model: no
    latches, a figure for each part."""
    if shutil.which("yosys") is None:
        pytest.skip("yosys is not on PATH (Debian: apt-get install yosys)")
    model = ROOT / "models" / "examples" / "host_interface.penps"
    r = penps_cli("bench-hw", str(model), "--number", "fixed:16.4")
    assert r.returncode == 0, r.stderr
    assert "1 cycle per step" in r.stdout
    assert re.search(r"ice40 \(yosys synth_ice40 -dsp\): [1-9]\d* LUT4, [1-9]\d* flip-flops, "
                     r"\d+ SB_MAC16, \d+ SB_RAM40_4K, 0 latches", r.stdout), r.stdout  # fmt: skip
    assert re.search(r"xilinx 7-series .*: [1-9]\d* LUTs, .* 0 latches", r.stdout), r.stdout
    if shutil.which("nextpnr-ice40"):
        assert re.search(r"Fmax \d+\.\d MHz; \d+ ns per step, \d+ ns per host sample", r.stdout)


@pytest.mark.slow
def test_pidmc_synthesizes_for_ice40_without_latches(tmp_path: Path) -> None:
    """Yosys synth_ice40 (the flow of bench-hw, without ``share``) takes PIDMC's module at
    fixed:32.16 without an error or a latch; its multipliers go to SB_MAC16 blocks."""
    if shutil.which("yosys") is None:
        pytest.skip("yosys is not on PATH (Debian: apt-get install yosys)")
    from penps.cli import bench_hw

    model = penps.load(str(PIDMC), params={"big": 1000, "w_floor": -1000})
    files = verilog.generate(model.ir, fixed.parse_number("fixed:32.16"), params=model.params)
    sv = tmp_path / "PIDMC.sv"
    sv.write_text(files.module)
    ice = bench_hw.synthesize(str(sv), files.name, "ice40", str(tmp_path), dsp=True)
    assert ice.latches == 0
    assert ice.count("SB_LUT4") > 1000 and ice.count(r"SB_DFF\w*") > 32 * 35
    assert ice.count("SB_MAC16") > 0


def test_bench_hw_names_a_missing_tool(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from penps.cli import main

    monkeypatch.setenv("PATH", "/nonexistent")
    assert main(["bench-hw", str(PIDMC), "--number", "fixed:32.16"]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "apt-get install yosys" in err, err


def test_serial_microprogram_is_listed_with_its_source() -> None:
    """The serial module of PIDMC: its micro-program names each program's place in every
    instruction's comment, the register file lists every slot, and the size of the module's
    text does not grow with the operations (one multiplier, one divider)."""
    model = penps.load(str(PIDMC), params={"big": 1000, "w_floor": -1000})
    fmt = fixed.parse_number("fixed:32.16")
    files = verilog_serial.generate_files(model.ir, fmt, params=model.params)
    sv = files.module
    ucode = re.findall(r"^\s+ucode\[(\d+)\] = \{OP_(\w+),.*// (.*)$", sv, re.M)
    assert (
        [int(i) for i, _, _ in ucode] == list(range(len(ucode))) == list(range(files.schedule.ops))
    )
    for p in model.ir.programs:
        assert any(f"{p.span}" in note for _, _, note in ucode), p.span
    ops = [op for _, op, _ in ucode]
    # PIDMC: 4 divisions (|Ne| / emax twice, Sum_i / Sum_all twice); every program skipped
    # when it does not apply
    assert ops.count("DIV") == 4 and ops.count("SKIP") >= len(model.ir.programs)
    assert ops.count("STEPEND") == 1 and ops.count("HALTCHK") == 1
    for s in model.ir.slots:
        assert re.search(rf"^  //   \d+: slot {s.name}$", sv, re.M), s.name
    # the one multiplier (and the generator's three, in splitmix and draw_index)
    assert _products(sv) == 4
    assert files.schedule.step < files.schedule.sample(4) < files.schedule.sample(8)
    assert "serial schedule, at most" in files.schedule.text(files.name)
    # the parallel module multiplies side by side
    par = verilog.generate(model.ir, fmt, params=model.params).module
    assert _products(par) > 20


def _products(sv: str) -> int:
    return sum(line.split("//")[0].count(" * ") for line in sv.splitlines())


def test_schedule_option_is_checked(tmp_path: Path) -> None:
    r = penps_cli("compile", str(PIDMC), "--emit", "c", "--schedule", "serial", "-o",
                  str(tmp_path / "o"))  # fmt: skip
    assert r.returncode != 0 and r.stderr.count("\n") == 1 and "--schedule" in r.stderr
    assert not (tmp_path / "o").exists()
    r = penps_cli("compile", str(PIDMC), "--emit", "verilog", "--schedule", "fast")
    assert r.returncode != 0 and "--schedule" in r.stderr


@pytest.mark.slow
def test_serial_pidmc_synthesizes_for_ice40_without_latches(tmp_path: Path) -> None:
    """The serial PIDMC at fixed:32.16 in Yosys synth_ice40: no latch, its register file,
    micro-program and tanh table in block RAM, one multiplier's SB_MAC16s, within an up5k
    (5280 LUT4, 8 SB_MAC16, 30 SB_RAM40_4K)."""
    if shutil.which("yosys") is None:
        pytest.skip("yosys is not on PATH (Debian: apt-get install yosys)")
    from penps.cli import bench_hw

    model = penps.load(str(PIDMC), params={"big": 1000, "w_floor": -1000})
    files = verilog_serial.generate_files(
        model.ir, fixed.parse_number("fixed:32.16"), params=model.params
    )
    sv = tmp_path / "PIDMC.sv"
    sv.write_text(files.module)
    ice = bench_hw.synthesize(str(sv), files.name, "ice40", str(tmp_path), dsp=True)
    assert ice.latches == 0
    assert 0 < ice.count("SB_LUT4") <= 5280
    assert 0 < ice.count("SB_MAC16") <= 8
    assert 3 <= ice.count("SB_RAM40_4K") <= 30
