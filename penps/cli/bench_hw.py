"""``penps bench-hw FILE --number fixed:W.F``: what the generated SystemVerilog costs on an
FPGA: Yosys ``synth_ice40`` and ``synth_xilinx`` (LUTs, flip-flops, DSP blocks, latches),
the cycles per step and per host sample, and, where the design fits an iCE40, nextpnr-ice40's
Fmax with the time per step and per sample that gives."""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from typing import Any

from .common import _Fail, _load, _parse_sets, add_number, file_command

COMMANDS = ("bench-hw",)

#: the Debian package of each tool
PACKAGES = {"yosys": "yosys", "nextpnr-ice40": "nextpnr-ice40"}

#: the iCE40 parts tried for place and route, smallest first: (nextpnr option, package,
#: LUTs, DSP blocks, 4 kbit block RAMs)
ICE40_PARTS = (("--up5k", "sg48", 5280, 8, 30), ("--hx8k", "ct256", 7680, 0, 32))

#: the Xilinx 7 cells counted as block RAM, and as LUT RAM
BRAM_XILINX = r"RAMB\w+"
LUTRAM_XILINX = r"RAM\d+[SDMX]\w*"

#: seconds between two progress lines while nextpnr-ice40 runs
PROGRESS_EVERY = 30.0


@dataclass
class Synthesis:
    """One Yosys run: the cells by type and the latches it reported."""

    target: str
    cells: dict[str, int] = field(default_factory=dict)
    latches: int = 0

    def count(self, pattern: str) -> int:
        rx = re.compile(pattern)
        return sum(n for c, n in self.cells.items() if rx.fullmatch(c))


def need(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        raise _Fail(f"{tool} is not installed (Debian: apt-get install {PACKAGES[tool]})")
    return path


def _stat(log: str) -> dict[str, int]:
    """The cell counts of the last ``stat`` in a Yosys log."""
    cells: dict[str, int] = {}
    part = log[log.rfind("Number of cells:") :]
    for m in re.finditer(r"^\s+(\S+)\s+(\d+)\s*$", part, re.M):
        cells[m.group(1)] = int(m.group(2))
    return cells


#: synth_ice40's and synth_xilinx's ``coarse`` steps (Yosys 0.23, as ``help synth_ice40``
#: lists them) without ``share``: its SAT-based merging of exclusive operations ran for over
#: 12 minutes on PIDMC's module without finishing; without it PIDMC synthesizes in about a
#: minute of CPU (docs/hardware.md). The rest of each flow is the command's own (``-run``).
_ICE40_DSP = (
    "techmap -map +/mul2dsp.v -map +/ice40/dsp_map.v -D DSP_A_MAXWIDTH=16 -D DSP_B_MAXWIDTH=16 "
    "-D DSP_A_MINWIDTH=2 -D DSP_B_MINWIDTH=2 -D DSP_Y_MINWIDTH=11 -D DSP_NAME=$__MUL16X16; "
    "select a:mul2dsp; setattr -unset mul2dsp; opt_expr -fine; wreduce; select -clear; "
    "ice40_dsp; chtype -set $mul t:$__soft_mul; "
)
_COARSE = {
    "ice40": (
        "opt_expr; opt_clean; check; opt -nodffe -nosdff; fsm; opt; wreduce; peepopt; "
        "opt_clean; techmap -map +/cmp2lut.v -D LUT_WIDTH=4; opt_expr; opt_clean; memory_dff; "
        "wreduce t:$mul; {dsp}alumacc; opt; memory -nomap; opt_clean"
    ),
    "xilinx": (
        "techmap -map +/cmp2lut.v -map +/cmp2lcu.v -D LUT_WIDTH=6; alumacc; opt; "
        "memory -nomap; opt_clean"
    ),
}


def synth_script(sv: str, top: str, target: str, json_out: str, dsp: bool = True) -> str:
    """The Yosys script of :func:`synthesize`: the target's flow with ``share`` left out."""
    if target == "ice40":
        flow = f"synth_ice40 -top {top}{' -dsp' if dsp else ''}"
        coarse = _COARSE["ice40"].format(dsp=_ICE40_DSP if dsp else "")
        tail = f"{flow} -run map_ram: -json {json_out}"
    else:
        flow = f"synth_xilinx -top {top} -family xc7"
        coarse = _COARSE["xilinx"]
        tail = f"{flow} -run map_memory:"
    return f"read_verilog -sv {sv}; {flow} -run :coarse; {coarse}; {tail}; stat"


def synthesize(sv: str, top: str, target: str, folder: str, dsp: bool = True) -> Synthesis:
    """Yosys ``synth_<target>`` (without ``share``: :data:`_COARSE`) on the module ``top`` of
    the file ``sv``."""
    yosys = need("yosys")
    json_out = os.path.join(folder, f"{top}_{target}.json")
    script = synth_script(sv, top, target, json_out, dsp)
    print(f"penps bench-hw: yosys synth_{target} on {top}...", file=sys.stderr, flush=True)
    log = os.path.join(folder, f"yosys_{target}.log")
    r = subprocess.run([yosys, "-l", log, "-q", "-p", script], capture_output=True, text=True,
                       check=False)  # fmt: skip
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-1:] or ["(no message)"]
        raise _Fail(f"yosys {target}: {tail[0]}")
    with open(log, encoding="utf-8", errors="replace") as f:
        text = f.read()
    cells = _stat(text)
    latches = len(re.findall(r"Latch inferred", text))
    latches += sum(n for c, n in cells.items() if "LATCH" in c.upper())
    return Synthesis(target, cells, latches)


def fmax(json_path: str, part: str, package: str, folder: str) -> float | None:
    """nextpnr-ice40's Fmax (MHz) for the clock ``clk``, None if it does not place."""
    import time

    tool = need("nextpnr-ice40")
    report = os.path.join(folder, f"nextpnr{part[1:]}.json")
    log = os.path.join(folder, f"nextpnr{part[1:]}.log")
    # --timing-allow-fail: below the 12 MHz asked for, nextpnr still routes and reports its
    # Fmax (else it stops with an error)
    cmd = [tool, part, "--package", package, "--json", json_path, "--report", report,
           "--freq", "12", "--timing-allow-fail", "-q", "-l", log]  # fmt: skip
    print(f"penps bench-hw: nextpnr-ice40 {part} --package {package} (place and route; "
          "this can take minutes)...", file=sys.stderr, flush=True)  # fmt: skip
    t0 = time.monotonic()
    with subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as proc:
        while True:
            try:
                rc = proc.wait(timeout=PROGRESS_EVERY)
                break
            except subprocess.TimeoutExpired:
                print(f"penps bench-hw: nextpnr-ice40 still running ({time.monotonic() - t0:.0f} s)"
                      f"{_phase(log)}", file=sys.stderr, flush=True)  # fmt: skip
    print(f"penps bench-hw: nextpnr-ice40 done in {time.monotonic() - t0:.0f} s",
          file=sys.stderr, flush=True)  # fmt: skip
    if rc != 0 or not os.path.exists(report):
        return None
    with open(report, encoding="utf-8") as f:
        data = json.load(f)
    clocks = data.get("fmax", {})
    values: list[float] = [
        float(v["achieved"])
        for v in clocks.values()
        if isinstance(v, dict) and isinstance(v.get("achieved"), int | float)
    ]
    return min(values) if values else None


def _phase(log: str) -> str:
    """What nextpnr's log says it is doing (its last ``Info: ...`` line naming a phase)."""
    try:
        with open(log, encoding="utf-8", errors="replace") as f:
            lines = f.read().splitlines()
    except OSError:
        return ""
    for line in reversed(lines):
        m = re.match(r"Info: (Running|Placed|Routing|Device utilisation|\s*\d+ \|)(.*)", line)
        if m:
            return f": {line[6:].strip()[:70]}"
    return ""


_PORT = re.compile(r"^\s+(input|output)\s+logic(?:\s+signed)?(?:\s+\[(\d+):0\])?\s+(\w+)", re.M)


def wrapper(module: str, top: str) -> str:
    """A top for place and route with two pins: a shift register from ``din`` drives every
    input port of ``top`` (clk aside), every output bit is folded into the register ``dout``
    (so nothing is optimised away and the design fits a package's pins)."""
    at = module.index(f"module {top} (")
    head = module[at : module.index(");", at)]
    ins: list[tuple[str, int]] = []
    outs: list[tuple[str, int]] = []
    for m in _PORT.finditer(head):
        width = int(m.group(2)) + 1 if m.group(2) else 1
        if m.group(3) != "clk":
            (ins if m.group(1) == "input" else outs).append((m.group(3), width))
    ni, no = sum(w for _, w in ins), sum(w for _, w in outs)
    conns, at = [".clk(clk)"], 0
    for name, width in ins:
        conns.append(f".{name}(sh[{at + width - 1}:{at}])")
        at += width
    at = 0
    for name, width in outs:
        conns.append(f".{name}(folded[{at + width - 1}:{at}])")
        at += width
    return "\n".join([
        "module penps_bench (input logic clk, input logic din, output logic dout);",
        f"  logic [{ni}:0] sh;",
        f"  logic [{no - 1}:0] folded;",
        f"  always_ff @(posedge clk) sh <= {{sh[{ni - 1}:0], din}};",
        f"  {top} dut ({', '.join(conns)});",
        "  always_ff @(posedge clk) dout <= ^folded;",
        "endmodule",
        "",
    ])  # fmt: skip


def cmd_bench_hw(args: argparse.Namespace) -> int:
    from ..codegen import verilog, verilog_serial
    from ..codegen.verilog_serial import SerialSchedule
    from ..fixed import parse_number

    number = parse_number(args.number)
    if number is None:
        raise _Fail("bench-hw measures the fixed-point RTL: give --number fixed:W.F")
    need("yosys")
    model = _load(args.file, args.format, _parse_sets(args.set or []))
    try:
        if args.schedule == "serial":
            files = verilog_serial.generate_files(model.ir, number, params=model.params)
        else:
            files = verilog.generate(model.ir, number, params=model.params)
    except verilog.Unsupported as e:
        raise _Fail(str(e)) from None
    sched = files.schedule
    host = model.ir.host
    steps = host.max_steps if host is not None else 1
    sample = sched.sample(steps) if host is not None else sched.step
    print(f"{files.name} ({number.name}): {sched.text(files.name)}")
    with tempfile.TemporaryDirectory(prefix="penps-hw-") as folder:
        sv = os.path.join(folder, f"{files.name}.sv")
        with open(sv, "w", encoding="utf-8") as f:
            f.write(files.module)
        ice = synthesize(sv, files.name, "ice40", folder, dsp=True)
        luts, ffs, dsps = ice.count("SB_LUT4"), ice.count(r"SB_DFF\w*"), ice.count("SB_MAC16")
        print(f"ice40 (yosys synth_ice40 -dsp): {luts} LUT4, {ffs} flip-flops, {dsps} SB_MAC16, "
              f"{ice.count('SB_RAM40_4K')} SB_RAM40_4K, {ice.latches} latches")  # fmt: skip
        xil = synthesize(sv, files.name, "xilinx", folder)
        print(
            f"xilinx 7-series (yosys synth_xilinx): {xil.count(r'LUT[1-6]')} LUTs, "
            f"{xil.count(r'FD[CPRS]E')} flip-flops, {xil.count(r'DSP48E1')} DSP48E1, "
            f"{xil.count(r'CARRY4')} CARRY4, {xil.count(BRAM_XILINX)} block RAMs, "
            f"{xil.count(LUTRAM_XILINX)} LUT RAMs, {xil.latches} latches"
        )
        measured = _measure(files, folder, args.inputs) if args.inputs else None
        if args.no_pnr:
            return 0
        bench = os.path.join(folder, "penps_bench.sv")
        with open(bench, "w", encoding="utf-8") as f:
            f.write(files.module + wrapper(files.module, files.name))
        brams = ice.count("SB_RAM40_4K")
        for part, package, lut_cap, dsp_cap, bram_cap in ICE40_PARTS:
            if luts > lut_cap or dsps > dsp_cap or brams > bram_cap:
                if dsp_cap or luts > lut_cap or brams > bram_cap:
                    continue
            placed = synthesize(bench, "penps_bench", "ice40", folder, dsp=dsp_cap > 0)
            if (
                placed.count("SB_LUT4") > lut_cap
                or placed.count("SB_MAC16") > dsp_cap
                or placed.count("SB_RAM40_4K") > bram_cap
            ):
                continue
            print(f"ice40 {part[2:]} fits: {placed.count('SB_LUT4')} LUT4, "
                  f"{placed.count('SB_MAC16')} SB_MAC16, {placed.count('SB_RAM40_4K')} "
                  f"SB_RAM40_4K with the two-pin harness; package {package}")  # fmt: skip
            mhz = fmax(os.path.join(folder, "penps_bench_ice40.json"), part, package, folder)
            if mhz is None:
                print(f"ice40 {part[2:]}: nextpnr-ice40 did not place and route it")
                continue
            bound = "at most " if host is not None and host.until is not None else ""
            per_sample = (
                f", {sample * 1e3 / mhz:.0f} ns per host sample of {bound}{steps} steps"
                if host is not None
                else ""
            )
            most = "at most " if isinstance(sched, SerialSchedule) else ""
            print(
                f"ice40 {part[2:]} (nextpnr-ice40, {placed.count('SB_LUT4')} LUT4 with the "
                f"two-pin harness): Fmax {mhz:.1f} MHz; {most}{sched.step * 1e3 / mhz:.0f} ns "
                f"per step{per_sample.replace(', ', ', ' + most, 1)}"
            )
            if measured is not None:
                step_c, sample_c, n = measured
                print(f"ice40 {part[2:]} at {mhz:.1f} MHz, measured over the {n} samples of "
                      f"{args.inputs}: {step_c * 1e3 / mhz:.0f} ns per step, "
                      f"{sample_c * 1e3 / mhz:.0f} ns per host sample")  # fmt: skip
            _c_beside(model, number.name)
            return 0
        print(f"ice40: {luts} LUT4 and {dsps} SB_MAC16 fit neither up5k nor hx8k (no Fmax)")
    return 0


def _measure(files: Any, folder: str, inputs: str) -> tuple[float, float, int]:
    """The mean busy cycles per step and per host sample (one more: the cycle that takes
    ``start``) of the module over the samples of ``inputs``, from its testbench in Verilator
    (``+cycles``)."""
    tool = shutil.which("verilator")
    if tool is None:
        raise _Fail("--inputs needs verilator (Debian: apt-get install verilator)")
    if not os.path.isfile(inputs):
        raise _Fail(f"{inputs}: no such file (--inputs)")
    tb = os.path.join(folder, f"{files.name}_tb.sv")
    with open(tb, "w", encoding="utf-8") as f:
        f.write(files.testbench)
    print(f"penps bench-hw: verilator --binary {files.name}_tb (the cycles of {inputs})...",
          file=sys.stderr, flush=True)  # fmt: skip
    b = subprocess.run(
        [tool, "--binary", "--top-module", f"{files.name}_tb", f"{files.name}.sv",
         f"{files.name}_tb.sv"], cwd=folder, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if b.returncode != 0:
        raise _Fail(f"verilator: {(b.stderr or b.stdout).strip().splitlines()[-1:]}")
    exe = os.path.join(folder, "obj_dir", f"V{files.name}_tb")
    r = subprocess.run([exe, f"+inputs={os.path.abspath(inputs)}", "+seed=0", "+cycles"],
                       capture_output=True, text=True, check=False)  # fmt: skip
    m = re.search(r"cycles: (\d+) busy cycles in (\d+) steps", r.stderr)
    if r.returncode != 0 or m is None:
        raise _Fail(f"{inputs}: the testbench stopped: {r.stderr.strip()[:200]}")
    samples = len(r.stdout.splitlines()) - 2  # the header and the initial row
    cycles, steps = int(m.group(1)), int(m.group(2))
    if samples <= 0 or steps <= 0:
        raise _Fail(f"{inputs}: no sample ran")
    print(f"measured (Verilator, {samples} samples of {inputs}, seed 0): {cycles / steps:.1f} "
          f"cycles per step, {cycles / samples + 1:.1f} per host sample (mean)")  # fmt: skip
    return cycles / steps, cycles / samples + 1, samples


def _c_beside(model: Any, number: str) -> None:
    """For PIDMC: the C back end's ns per sample on this CPU, in the same run (the host loop
    of ``penps sim bench --c-fixed``, with its parameters big = 1000, w_floor = -1000)."""
    if model.ir.name != "PIDMC":
        return
    try:
        from penps_sim.bench import inner
    except ImportError:
        return
    print("penps bench-hw: the C back end's host loop (penps sim bench)...", file=sys.stderr,
          flush=True)  # fmt: skip
    r = inner.time_c_fixed(inner.error_sequence(100_000), 3, number)
    if r is None:
        print("C back end: no C compiler")
        return
    print(f"C back end on this CPU (models/pidmc.penps, big = 1000, w_floor = -1000, "
          f"cc -O2): {r['c_fixed_ns_per_sample']:.1f} ns per sample in {number}, "
          f"{r['c_double_ns_per_sample']:.1f} in doubles")  # fmt: skip


def register(sub: Any) -> None:
    """Add `bench-hw` to the subcommands ``sub``."""
    c = file_command(
        sub,
        "bench-hw",
        "synthesize the SystemVerilog of --emit verilog with Yosys (iCE40, Xilinx 7-series): "
        "LUTs, flip-flops, DSP blocks, cycles per step and per host sample; Fmax from "
        "nextpnr-ice40 where it fits an iCE40",
    )
    add_number(c)
    c.add_argument("--set", action="append", metavar="NAME=VALUE", help="set a parameter")
    c.add_argument("--no-pnr", action="store_true", help="synthesis only (no nextpnr-ice40)")
    c.add_argument(
        "--schedule",
        choices=("parallel", "serial"),
        default="parallel",
        help="the schedule of the generated module (penps compile --emit verilog --schedule)",
    )
    c.add_argument(
        "--inputs",
        metavar="IN.csv",
        help="also run the testbench (Verilator) on these host samples: the measured mean "
        "cycles, and ns, per step and per sample",
    )
    c.set_defaults(handler=cmd_bench_hw)
