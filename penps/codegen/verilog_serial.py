"""The serial schedule of the SystemVerilog back end (``--schedule serial``): a step is a
sequence of micro-operations on one shared datapath, so the module's size does not grow with
the model's operations (only its micro-program does).

The datapath: a register file ``rf`` (the slots, their end-of-step values, each program's
production value, the temporaries of one expression and the constants; two synchronous read
ports and one write port, so it maps to block RAM), one multiplier, one sequential restoring
divider (a division ``a / b``, and each share ``floor(V * num / den)``), one ALU (add, sub,
neg, compare, min, max, abs, sgn, floor, ceil, the share sums) with one range check on its
wide result, and tanh's table as a ROM. The micro-program is a ROM of instructions
(``ucode``), written from the same IR as the parallel schedule, each instruction commented
with the program (and its source place) it belongs to. An instruction takes one cycle to read
its operands (READ) and one to execute (EXEC); a division takes W + F + 2 cycles in EXEC, a
share DN + 2 (DN = max(W + F, W + 31), the dividend's width), tanh 3 (two table reads).

A step runs: every program's gate and guard (the ``open`` flags), the choice (the
combinational block of the parallel schedule, on those flags: the same draws), every applied
program's production in program order (a non-applied one is skipped; the first failing
operation fails the step with that program's index), every slot's start value (0 where an
applied program reads it, or in a zero-reset membrane), the distribution in program order
(a share sum out of range fails the step), then the copy of the new values into the slots
(the state changes only there, so a failing step changes nothing), the generator and the
counters. A host sample first restores and takes its inputs (latched at ``start``), and with
``run until`` evaluates its condition after each step. Reset is a micro-routine too: every
slot gets its initial value (``busy`` is high meanwhile).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any

from .. import fixed, ir
from . import verilog
from .emitter import Emitter, program_text
from .verilog import (
    DIVISION_KIND,
    OVERFLOW_KIND,
    _choose,
    _expr_text,
    _Gen,
    _lit,
    comment,
    reset_counters,
)

#: the operations of the micro-program, in the order of their codes
OPS = (
    "END", "MOV", "MOVC", "INPUT", "ADD", "SUB", "NEG", "MUL", "DIV", "CMP", "MIN", "MAX",
    "ABS", "SGN", "FLOOR", "CEIL", "TANH", "OPEN1", "OPENGT", "GUARD", "SKIP", "SHBEGIN",
    "SHARE", "SHLAST", "STEPEND", "HALTCHK",
)  # fmt: skip
#: the operations that write their result into ``rf[d]`` (after its range check)
WRITES = ("MOV", "MOVC", "INPUT", "ADD", "SUB", "NEG", "MUL", "DIV", "CMP", "MIN", "MAX",
          "ABS", "SGN", "FLOOR", "CEIL", "TANH", "SHARE", "SHLAST")  # fmt: skip
#: a comparison's condition, in the ``k`` field of CMP
CMPS = {"<": 0, "<=": 1, ">": 2, ">=": 3, "==": 4, "!=": 5, "true": 6}


@dataclass
class UOp:
    """One micro-instruction: ``rf[d] = op(rf[a], rf[b])``; ``k`` a program, slot, input,
    share or comparison index; ``e`` the error index a failure reports (``g``: a guard's
    failure instead closes program ``e`` and goes to ``target``); ``target`` a jump."""

    op: str
    d: int = 0
    a: int = 0
    b: int = 0
    k: int = 0
    e: int = 0
    g: bool = False
    target: str = ""
    note: str = ""


@dataclass
class _Ctx:
    """Where an expression's failure goes: the step's error ``e`` or, for a guard (``g``),
    closing program ``e`` and jumping to ``target``."""

    e: int
    g: bool = False
    target: str = ""
    note: str = ""


@dataclass
class SerialSchedule:
    """Cycles of the serial schedule: at most (every program applied, no division by zero),
    per step and per host sample; the same interface as :class:`verilog.Schedule`."""

    step: int
    halt: int
    prologue: int
    host: bool
    until: bool
    max_steps: int
    reset: int
    ops: int
    regs: int
    div_cycles: int = 0
    step_levels: int = 0

    def sample(self, steps: int) -> int:
        return 1 + self.prologue + steps * (self.step + self.halt)

    def text(self, name: str) -> str:
        out = (
            f"{name}: serial schedule, at most {self.step} cycles per step "
            f"({self.ops} micro-instructions, {self.regs} registers)"
        )
        if self.host:
            if self.until:
                out += (
                    f"; a host sample of k steps: at most 1 + {self.prologue} + k x "
                    f"({self.step} + {self.halt}) cycles, at most {self.sample(self.max_steps)}"
                    f" (k = {self.max_steps})"
                )
            else:
                out += f"; at most {self.sample(self.max_steps)} cycles per host sample"
        return out


@dataclass
class _Prog:
    gen: _Gen
    init: list[int]
    code: list[UOp | str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # rf address -> what it holds
    consts: dict[int, int] = field(default_factory=dict)
    pool: list[int] = field(default_factory=list)
    shares: list[tuple[int, int]] = field(default_factory=list)
    used: set[str] = field(default_factory=set)
    n_temp: int = 0
    x: list[int] = field(default_factory=list)  # the slots' addresses

    def reg(self, note: str) -> int:
        self.notes.append(note)
        return len(self.notes) - 1

    def const(self, raw: int) -> int:
        if raw not in self.consts:
            self.consts[raw] = self.reg(f"constant {self.gen.fmt.text(raw)}")
        return self.consts[raw]

    def temp(self) -> int:
        while self.n_temp >= len(self.pool):
            self.pool.append(self.reg(f"temporary {len(self.pool)}"))
        self.n_temp += 1
        return self.pool[self.n_temp - 1]

    def emit(self, u: UOp) -> UOp:
        self.used.add(u.op)
        self.code.append(u)
        return u

    def op(self, name: str, ctx: _Ctx, a: int = 0, b: int = 0, k: int = 0, note: str = "") -> int:
        d = self.temp()
        self.emit(UOp(name, d, a, b, k, ctx.e, ctx.g, ctx.target, note or ctx.note))
        return d

    def share(self, num: int, den: int) -> int:
        if (num, den) not in self.shares:
            self.shares.append((num, den))
        return self.shares.index((num, den))


def _expr(pr: _Prog, e: ir.IExpr, ctx: _Ctx) -> int:
    """The micro-operations of ``e`` in the interpreter's evaluation order (operands left to
    right, then the operation and its check); the address of its value."""
    g = pr.gen
    if isinstance(e, ir.Const):
        r = g.fmt.round(e.value)
        assert r is not None  # refused before
        return pr.const(r)
    if isinstance(e, ir.Ref):
        return pr.x[e.slot]
    if isinstance(e, ir.ParamRef):
        return pr.const(g.params[e.index])
    if isinstance(e, ir.Neg):
        return pr.op("NEG", ctx, _expr(pr, e.operand, ctx))
    if isinstance(e, ir.Bin):
        if e.op == "^":
            n = fixed.power_exponent(e)
            assert n is not None
            a = _expr(pr, e.left, ctx)
            if n == 0:
                return pr.op("CMP", ctx, k=CMPS["true"])
            acc = a
            for _ in range(n - 1):
                acc = pr.op("MUL", ctx, acc, a)
            return acc
        a = _expr(pr, e.left, ctx)
        b = _expr(pr, e.right, ctx)
        if e.op in ("+", "-", "*", "/"):
            return pr.op({"+": "ADD", "-": "SUB", "*": "MUL", "/": "DIV"}[e.op], ctx, a, b)
        return pr.op("CMP", ctx, a, b, CMPS[e.op])
    if isinstance(e, ir.Fn):
        args = [_expr(pr, x, ctx) for x in e.args]
        if e.func in ("min", "max"):
            acc = args[0]
            for v in args[1:]:
                acc = pr.op(e.func.upper(), ctx, acc, v)
            return acc
        if e.func in ("abs", "sgn", "floor", "ceil", "tanh"):
            return pr.op(e.func.upper(), ctx, args[0])
    raise TypeError(f"not an IR expression of the fixed-point subset: {e!r}")


def _valued(pr: _Prog, e: ir.IExpr, ctx: _Ctx, home: int | None) -> int:
    """``e`` evaluated; its value left in ``home`` (when it needs an operation) so that it
    outlives the next expression's temporaries."""
    pr.n_temp = 0
    start = len(pr.code)
    v = _expr(pr, e, ctx)
    if home is not None and len(pr.code) > start and v in pr.pool:
        last = pr.code[-1]
        assert isinstance(last, UOp) and last.d == v
        last.d = home
        v = home
    return v


def build(gen: _Gen, init: list[int]) -> tuple[_Prog, list[int], list[int]]:
    """The micro-program of ``gen``'s model: the routines RESET, SAMPLE (a host's), STEP,
    HALT (``run until``)."""
    system = gen.system
    progs = system.programs
    host = system.host
    pr = _Prog(gen, init)
    pr.const(0)
    x = [pr.reg(f"slot {s.name}") for s in system.slots]
    y = [pr.reg(f"{s.name} at the end of the step") for s in system.slots]
    pr.x = x
    return _build(pr, gen, init, x, y, progs, host)


def _build(pr: _Prog, gen: _Gen, init: list[int], x: list[int], y: list[int], progs: Any,
           host: Any) -> tuple[_Prog, list[int], list[int]]:  # fmt: skip
    system = gen.system
    slots = system.slots
    n = len(progs)
    none = _Ctx(0)
    pr.code.append("RESET")
    for i, s in enumerate(slots):
        pr.emit(UOp("MOV", x[i], pr.const(init[i]), note=f"reset: {s.name}"))
    pr.emit(UOp("END", note="reset done"))
    if host is not None:
        pr.code.append("SAMPLE")
        for s in host.restore:
            pr.emit(UOp("MOV", x[s], pr.const(init[s]), note=f"restore {slots[s].name}"))
        for j, s in enumerate(host.inputs):
            pr.emit(UOp("INPUT", x[s], k=j, note=f"input {slots[s].name}"))
    pr.code.append("STEP")
    # ---- gates and guards
    for p in progs:
        where, text = program_text(system, p)
        note = f"p{p.index} gate: {where}: {text}"
        if p.enzyme is not None and p.reads:
            low = x[p.reads[0]]
            pr.n_temp = 0
            for r in p.reads[1:]:
                low = pr.op("MIN", none, low, x[r], note=note)
            pr.emit(UOp("OPENGT", a=x[p.enzyme], b=low, k=p.index, note=note))
        else:
            pr.emit(UOp("OPEN1", k=p.index, note=note))
        if p.guard is not None:
            end = f"guard{p.index}"
            gnote = f"p{p.index} guard: {where}: {_expr_text(p.guard, system)}"
            v = _valued(pr, p.guard, _Ctx(p.index, True, end, gnote), None)
            pr.emit(UOp("GUARD", a=v, k=p.index, note=gnote))
            pr.code.append(end)
    # ---- productions of the applied programs
    value: dict[int, int] = {}
    for p in progs:
        where, text = program_text(system, p)
        note = f"p{p.index}: {where}: {text}"
        pr.emit(UOp("SKIP", k=p.index, target=f"prod{p.index}", note=note))
        home = pr.reg(f"p{p.index}'s production value")
        value[p.index] = _valued(pr, p.production, _Ctx(p.index + 1, note=note), home)
        if value[p.index] != home:
            pr.notes[home] = "(unused)"
        pr.code.append(f"prod{p.index}")
    # ---- the start values of the step's new state
    readers: dict[int, list[int]] = {}
    for p in progs:
        for r in p.reads:
            readers.setdefault(r, []).append(p.index)
    reset = {r for m in system.membranes for r in m.reset}
    targeted = {t for p in progs for t, _ in p.repartition}
    moving = [i for i in range(len(slots)) if i in reset or i in readers or i in targeted]
    for i in moving:
        note = f"{slots[i].name}'s new value starts"
        if i in reset:
            pr.emit(UOp("MOV", y[i], pr.const(0), note=note + " at 0 (zero-reset)"))
        elif i in readers:
            pr.emit(UOp("MOVC", y[i], x[i], k=i, note=note + " at 0 if a reader applies"))
        else:
            pr.emit(UOp("MOV", y[i], x[i], note=note))
    # ---- the distribution
    for p in progs:
        if not p.repartition:
            continue
        where, text = program_text(system, p)
        note = f"p{p.index} shares: {where}: {text}"
        v = value[p.index]
        e = p.index + 1
        pr.emit(UOp("SKIP", k=p.index, target=f"dist{p.index}", note=note))
        fr = fixed.share_fractions(p.coefficients)
        if len(p.repartition) == 1:
            t = p.repartition[0][0]
            pr.emit(UOp("ADD", y[t], y[t], v, e=e, note=note))
        else:
            pr.emit(UOp("SHBEGIN", b=v, note=note))
            for j, (t, _) in enumerate(p.repartition):
                if j < len(fr):
                    k = pr.share(*fr[j])
                    num, den = fr[j]
                    what = f"{note}: {slots[t].name} += floor(V * {num} / {den})"
                    pr.emit(UOp("SHARE", y[t], y[t], v, k=k, e=e, note=what))
                else:
                    pr.emit(UOp("SHLAST", y[t], y[t], e=e,
                                note=f"{note}: {slots[t].name} += the rest"))  # fmt: skip
        pr.code.append(f"dist{p.index}")
    # ---- the new state
    for i in moving:
        pr.emit(UOp("MOV", x[i], y[i], note=f"commit {slots[i].name}"))
    pr.emit(UOp("STEPEND", target="STEP", note="the generator, the counters; the sample goes on?"))
    if host is not None and host.until is not None:
        note = f"run until {_expr_text(host.until, system)}"
        v = _valued(pr, host.until, _Ctx(n + 1, note=note), None)
        pr.emit(UOp("HALTCHK", a=v, target="STEP", note=note))
    return pr, x, y


# ---------------------------------------------------------------- cycles


def _cycles(u: UOp, fmt: fixed.Format, dn: int) -> int:
    """READ + EXEC cycles of ``u`` (at most: a division by zero ends after one EXEC cycle)."""
    if u.op == "DIV":
        return 2 + fmt.width + fmt.frac + 2 - 1
    if u.op == "SHARE":
        return 2 + dn + 2 - 1
    if u.op == "TANH":
        return 2 + 3 - 1
    return 2


# ---------------------------------------------------------------- the module


def _clog2(n: int) -> int:
    return max(1, (n - 1).bit_length())


def generate(gen: _Gen, init: list[int]) -> tuple[list[str], SerialSchedule, list[str]]:
    """The logic of the serial module (after the declarations, which go to ``gen.decls``),
    its schedule and the header notes."""
    system, fmt = gen.system, gen.fmt
    w, f = fmt.width, fmt.frac
    host = system.host
    n = len(system.programs)
    nslots = len(system.slots)
    pr, x, _y = build(gen, init)
    gen.probe = {i: f"dut.rf[{a}]" for i, a in enumerate(x)}
    # ---- resolve the labels
    labels: dict[str, int] = {}
    ops: list[UOp] = []
    for item in pr.code:
        if isinstance(item, str):
            labels[item] = len(ops)
        else:
            ops.append(item)
    length = len(ops)
    nregs = len(pr.notes)
    aw, pw = _clog2(nregs), _clog2(length)
    n_in = len(host.inputs) if host is not None else 0
    kw = _clog2(max(n + 2, nslots, n_in, len(pr.shares), len(CMPS), 2) + 1)
    ow = _clog2(len(OPS))
    iw = ow + 1 + 3 * aw + 2 * kw + pw
    bw = max(w, 32)  # the multiplier's second operand: a value, or a share's numerator
    mw = w + bw
    dn = max(w + f, w + 31)  # the divider's dividend magnitude: |a| * 2^F, or |V * num|
    dd = max(w, 31)  # its divisor: |b| or a share's denominator
    rw = dn + 14  # a share's rest
    res_w = max(mw, rw) + 2
    one = fmt.one
    table = fixed.tanh_table(f)
    last = len(table) - 1  # 512
    tb_w = max(v.bit_length() for v in table) + 1  # a table entry, signed (all >= 0)
    uses = pr.used
    has_div = bool(uses & {"DIV", "SHARE"})
    has_mul = bool(uses & {"MUL", "SHARE", "TANH"})
    has_tanh = "TANH" in uses
    has_share = bool(uses & {"SHARE", "SHBEGIN", "SHLAST"})
    end = _stepend(ops, labels)
    sched = SerialSchedule(
        step=sum(_cycles(u, fmt, dn) for u in ops[labels["STEP"] : end]),
        halt=sum(_cycles(u, fmt, dn) for u in ops[end:]),
        prologue=sum(_cycles(u, fmt, dn) for u in ops[labels.get("SAMPLE", 0) : labels["STEP"]])
        if host is not None else 0,
        host=host is not None,
        until=host is not None and host.until is not None,
        max_steps=host.max_steps if host else 1,
        reset=sum(_cycles(u, fmt, dn) for u in ops[: labels.get("SAMPLE", labels["STEP"])]),
        ops=length,
        regs=nregs,
    )  # fmt: skip
    d = gen.declare
    out = Emitter(unit="  ")
    size = 1 << kw
    c = SimpleNamespace(**locals())
    _declare(c)
    _memories(c)
    _units(c)
    _alu(c)
    _control(gen, out, labels, x, aw, pw, has_div, has_tanh, has_share, n_in, size, dn, dd)
    text = "\n".join(out.lines)
    lines = [
        line
        for line in out.lines
        if not line.startswith("localparam logic") or text.count(line.split()[3]) > 1
    ]
    return (
        lines,
        sched,
        [
            "// serial schedule: one shared datapath (register file, multiplier, divider, ALU)",
            f"// run by a micro-program of {length} instructions; {nregs} registers of {w} bits",
        ],
    )


def _declare(c: SimpleNamespace) -> None:
    """The serial module's signals (into ``gen.decls``)."""
    gen = c.gen
    system = c.system
    w = c.w
    host = c.host
    length = c.length
    nregs = c.nregs
    aw = c.aw
    pw = c.pw
    n_in = c.n_in
    kw = c.kw
    ow = c.ow
    iw = c.iw
    bw = c.bw
    mw = c.mw
    dn = c.dn
    dd = c.dd
    rw = c.rw
    res_w = c.res_w
    last = c.last
    tb_w = c.tb_w
    has_div = c.has_div
    has_mul = c.has_mul
    has_tanh = c.has_tanh
    has_share = c.has_share
    d = c.d
    size = c.size
    # ---- declarations
    gen.decls.append("/* verilator lint_off UNUSEDSIGNAL */")
    d("instr", iw, signed=False, note="the micro-instruction being run (ucode[pc])")
    d("pc", pw, signed=False, note="its address")
    d("fetch_addr", pw, signed=False, note="the next instruction's address")
    d("fetch_en", 1, signed=False)
    d("u_op", ow, signed=False)
    d("u_g", 1, signed=False, note="a guard's operation: a failure closes program u_e")
    d("u_d", aw, signed=False)
    d("u_a", aw, signed=False)
    d("u_b", aw, signed=False)
    d("u_k", kw, signed=False)
    d("u_e", kw, signed=False)
    d("u_target", pw, signed=False)
    d("cnt", 8, signed=False, note="the cycle within EXEC")
    d("ra", w, note="rf[u_a]")
    d("rb", w, note="rf[u_b]")
    d("rf_we", 1, signed=False)
    d("res", res_w, note="the operation's exact result")
    d("ovf", 1, signed=False, note="res is outside the format")
    d("dz", 1, signed=False, note="a division by zero")
    d("fin", 1, signed=False, note="the last EXEC cycle of the instruction")
    d("fail", 1, signed=False)
    d("cmp_true", 1, signed=False)
    size = 1 << kw
    d("open_q", size, signed=False, note="each program's gate and guard hold")
    d("applies_v", size, signed=False, note="each program applies this step")
    d("consumed_v", size, signed=False, note="an applied program reads the slot")
    if n_in:
        assert host is not None
        d("in_sel", w, note="the input u_k (latched at start)")
        for j, s in enumerate(host.inputs):
            d(f"in_latch{j}", w, note=f"input {system.slots[s].name}")
    if has_mul:
        d("mul_a", w)
        d("mul_b", bw)
        d("mul_p", mw, note="the one multiplier's full product")
    if has_share:
        d("sh_num", bw, note="the share's numerator")
        d("sh_den", dd, signed=False, note="and denominator (> 0)")
        d("sh_rest", rw, note="what the last target gets")
    if has_div:
        d("dv_quo", dn, signed=False, note="dividend shifted out, quotient shifted in")
        d("dv_rem", dd, signed=False)
        d("dv_den", dd, signed=False)
        d("dv_neg", 1, signed=False)
        d("dv_left", 8, signed=False, note="quotient bits still to find")
        d("dv_trial", dd + 1, signed=False)
        d("dv_q", dn + 1, note="floor of the signed quotient")
        d("dv_ma", w + 1, note="|ra|")
        d("dv_mb", w + 1, note="|rb|")
    if has_tanh:
        d("th_mag", w + 1)
        d("th_t", w + 8)
        d("th_i", w + 8)
        d("th_addr", 9, signed=False)
        d("th_q", tb_w, note="tanh_rom[th_addr], a cycle later")
        d("th_idx", 9, signed=False)
        d("th_big", 1, signed=False)
        d("th_last", 1, signed=False)
        d("th_neg", 1, signed=False)
        d("th_frac", w, note="t - (i << F)")
        d("th_t0", tb_w, note="T[i]")
        d("th_t1", tb_w, note="T[i + 1]")
        d("th_diff", w)
        d("th_y", res_w)
    for p in system.programs:
        d(f"p{p.index}_open", 1, signed=False)
        d(f"p{p.index}_applies", 1, signed=False)
    gen.decls.append("/* verilator lint_on UNUSEDSIGNAL */")
    gen.decls.append(f"logic signed [{w - 1}:0] rf [0:{nregs - 1}];  // the register file")
    gen.decls.append(f"logic [{iw - 1}:0] ucode [0:{length - 1}];  // the micro-program")
    if has_tanh:
        gen.decls.append(f"logic signed [{tb_w - 1}:0] tanh_rom [0:{last - 1}];  // T[0 .. 511]")


def _memories(c: SimpleNamespace) -> None:
    """Op codes, the register file, the micro-program, decode, the flags."""
    gen = c.gen
    system = c.system
    w = c.w
    n = c.n
    pr = c.pr
    labels = c.labels
    ops = c.ops
    aw = c.aw
    pw = c.pw
    n_in = c.n_in
    kw = c.kw
    ow = c.ow
    iw = c.iw
    table = c.table
    last = c.last
    tb_w = c.tb_w
    has_tanh = c.has_tanh
    out = c.out
    size = c.size
    # ---- op codes
    for i, o in enumerate(OPS):
        out(f"localparam logic [{ow - 1}:0] OP_{o} = {ow}'d{i};")
    out("")
    # ---- register file layout and contents
    out("// the register file: rf[i] holds")
    for i, note in enumerate(pr.notes):
        out(f"//   {i}: {comment(note)}")
    with out.block("initial begin : constants", "end"):
        for raw, addr in sorted(pr.consts.items(), key=lambda t: t[1]):
            out(f"rf[{addr}] = {_lit(raw, w)};")
    out("")

    # ---- the micro-program
    def field_text(u: UOp) -> str:
        tgt = labels[u.target] if u.target else 0
        return (
            f"{{OP_{u.op}, 1'b{int(u.g)}, {aw}'d{u.d}, {aw}'d{u.a}, {aw}'d{u.b}, "
            f"{kw}'d{u.k}, {kw}'d{u.e}, {pw}'d{tgt}}}"
        )

    out("// the micro-program: {op, g, d, a, b, k, e, target}; rf[d] = op(rf[a], rf[b])")
    with out.block("initial begin : microprogram", "end"):
        where_of = {v: k for k, v in labels.items() if k[:4] not in ("prod", "dist", "guar")}
        for i, u in enumerate(ops):
            if i in where_of:
                out(f"// ---- {where_of[i]}")
            out(f"ucode[{i}] = {field_text(u)};  // {comment(u.note)}")
    out("")
    if has_tanh:
        out(f"// tanh(i / 64) * 2^F rounded (penps.fixed.tanh_table), i = 0 .. {last - 1}; "
            f"T[{last}] = {table[last]}")  # fmt: skip
        with out.block("initial begin : tanh_table", "end"):
            for i, v in enumerate(table[:-1]):
                out(f"tanh_rom[{i}] = {tb_w}'sd{v};")
        out("")
    # ---- decode, memories
    at = iw
    for name, width in (("u_op", ow), ("u_g", 1), ("u_d", aw), ("u_a", aw), ("u_b", aw),
                        ("u_k", kw), ("u_e", kw), ("u_target", pw)):  # fmt: skip
        at -= width
        out(f"assign {name} = instr[{at + width - 1}:{at}];" if width > 1
            else f"assign {name} = instr[{at}];")  # fmt: skip
    out("")
    out("always_ff @(posedge clk) if (fetch_en) instr <= ucode[fetch_addr];")
    with out.block("always_ff @(posedge clk) begin : register_file", "end"):
        with out.block("if (phase == READ) begin", "end"):
            out("ra <= rf[u_a];", "rb <= rf[u_b];")
        out("if (rf_we) rf[u_d] <= res[" + str(w - 1) + ":0];")
    if has_tanh:
        out("always_ff @(posedge clk) th_q <= tanh_rom[th_addr];")
    out("")
    # ---- flags: open (registers), applies (the choice), consumed
    for p in system.programs:
        out(f"assign p{p.index}_open = open_q[{p.index}];")
    _choose(gen, out)
    bits = ", ".join(f"p{i}_applies" for i in reversed(range(n)))
    pad = size - n
    out(f"assign applies_v = {{{f'{pad}' + chr(39) + 'd0, ' if pad else ''}{bits}}};")
    readers: dict[int, list[int]] = {}
    for p in system.programs:
        for r in p.reads:
            readers.setdefault(r, []).append(p.index)
    with out.block("always_comb begin : consumed", "end"):
        out(f"consumed_v = {size}'d0;")
        for i in sorted(readers):
            out(f"consumed_v[{i}] = " + " || ".join(f"p{j}_applies" for j in readers[i]) + ";")
    out("")
    if n_in:
        with out.block("always_comb begin : inputs", "end"):
            out("in_sel = in_latch0;")
            for j in range(1, n_in):
                out(f"if (u_k == {kw}'d{j}) in_sel = in_latch{j};")
        out("")


def _units(c: SimpleNamespace) -> None:
    """The multiplier, the share constants, the divider, tanh."""
    w = c.w
    f = c.f
    pr = c.pr
    kw = c.kw
    bw = c.bw
    mw = c.mw
    dn = c.dn
    dd = c.dd
    res_w = c.res_w
    table = c.table
    last = c.last
    tb_w = c.tb_w
    has_div = c.has_div
    has_mul = c.has_mul
    has_tanh = c.has_tanh
    has_share = c.has_share
    out = c.out
    # ---- the multiplier
    if has_mul:
        out("// the one multiplier: a product, a share's V * num, tanh's interpolation")
        with out.block("always_comb begin : multiplier", "end"):
            out("mul_a = ra;", f"mul_b = {bw}'(rb);")
            if has_share:
                out("if (u_op == OP_SHARE) begin mul_a = rb; mul_b = sh_num; end")
            if has_tanh:
                out(f"if (u_op == OP_TANH) begin mul_a = th_diff; mul_b = {bw}'(th_frac); end")
            out(f"mul_p = {mw}'(mul_a) * {mw}'(mul_b);")
        out("")
    if has_share:
        with out.block("always_comb begin : share_constants", "end"):
            out(f"sh_num = {_lit(0, bw)};", f"sh_den = {dd}'d1;")
            with out.block("case (u_k)", "endcase"):
                for i, (num, den) in enumerate(pr.shares):
                    out(f"{kw}'d{i}: begin sh_num = {_lit(num, bw)}; sh_den = {dd}'d{den}; end"
                        f"  // {num}/{den}")  # fmt: skip
                out("default: ;")
        out("")
    if has_div:
        out("// the one divider: restoring, on magnitudes, one quotient bit a cycle")
        out(f"assign dv_ma = (ra < {_lit(0, w)}) ? -{w + 1}'(ra) : {w + 1}'(ra);")
        out(f"assign dv_mb = (rb < {_lit(0, w)}) ? -{w + 1}'(rb) : {w + 1}'(rb);")
        out(f"assign dv_trial = {{dv_rem, dv_quo[{dn - 1}]}} - {{1'b0, dv_den}};")
        out(f"assign dv_q = dv_neg ? -{dn + 1}'(dv_quo) - {dn + 1}'(dv_rem != {dd}'d0) : "
            f"{dn + 1}'(dv_quo);")  # fmt: skip
        out("")
    if has_tanh:
        out("// tanh: |a| << 6, its table cell i and the fraction; T[i], T[i + 1] from the ROM")
        with out.block("always_comb begin : tanh_unit", "end"):
            out(f"th_mag = (ra < {_lit(0, w)}) ? -{w + 1}'(ra) : {w + 1}'(ra);")
            out(f"th_t = {w + 8}'(th_mag) <<< 6;")
            out(f"th_i = th_t >>> {f};")
            out("th_addr = (cnt == 8'd0) ? th_i[8:0] : th_idx + 9'd1;")
            out(f"th_t1 = th_last ? {tb_w}'sd{table[last]} : th_q;")
            out(f"th_diff = {w}'(th_t1) - {w}'(th_t0);")
            out(f"th_y = th_big ? {res_w}'sd{table[last]} : {res_w}'(th_t0) + "
                f"({res_w}'(mul_p) >>> {f});")  # fmt: skip
        out("")


def _alu(c: SimpleNamespace) -> None:
    """The ALU: every operation's exact result and its range check."""
    fmt = c.fmt
    w = c.w
    f = c.f
    n_in = c.n_in
    kw = c.kw
    res_w = c.res_w
    one = c.one
    uses = c.uses
    has_div = c.has_div
    has_mul = c.has_mul
    has_tanh = c.has_tanh
    has_share = c.has_share
    out = c.out
    # ---- the ALU and its check
    lo, hi = _lit(fmt.lo, res_w), _lit(fmt.hi, res_w)
    out("// the ALU: every operation's exact result, one range check")
    with out.block("always_comb begin : alu", "end"):
        with out.block("case (u_k)", "endcase"):
            for sym, code in CMPS.items():
                cond = "1'b1" if sym == "true" else f"ra {sym} rb"
                out(f"{kw}'d{code}: cmp_true = {cond};")
            out("default: cmp_true = 1'b0;")
        out(f"res = {_lit(0, res_w)};", "dz = 1'b0;")
        R = res_w
        with out.block("case (u_op)", "endcase"):
            out(f"OP_MOV: res = {R}'(ra);")
            out(f"OP_MOVC: res = consumed_v[u_k] ? {_lit(0, R)} : {R}'(ra);")
            if n_in:
                out(f"OP_INPUT: res = {R}'(in_sel);")
            out(f"OP_ADD: res = {R}'(ra) + {R}'(rb);")
            out(f"OP_SUB: res = {R}'(ra) - {R}'(rb);")
            out(f"OP_NEG: res = -{R}'(ra);")
            if has_mul:
                out(f"OP_MUL: res = {R}'(mul_p) >>> {f};")
            if has_div:
                out(f"OP_DIV: begin res = {R}'(dv_q); dz = rb == {_lit(0, w)}; end")
                out(f"OP_SHARE: res = {R}'(ra) + {R}'(dv_q);")
            if has_share:
                out(f"OP_SHLAST: res = {R}'(ra) + {R}'(sh_rest);")
            out(f"OP_CMP: res = cmp_true ? {_lit(one, R)} : {_lit(0, R)};")
            out(f"OP_MIN: res = (rb < ra) ? {R}'(rb) : {R}'(ra);")
            out(f"OP_MAX: res = (rb > ra) ? {R}'(rb) : {R}'(ra);")
            out(f"OP_ABS: res = (ra < {_lit(0, w)}) ? -{R}'(ra) : {R}'(ra);")
            out(f"OP_SGN: res = (ra > {_lit(0, w)}) ? {_lit(one, R)} : "
                f"(ra < {_lit(0, w)}) ? {_lit(-one, R)} : {_lit(0, R)};")  # fmt: skip
            out(f"OP_FLOOR: res = ({R}'(ra) >>> {f}) <<< {f};")
            out(f"OP_CEIL: res = (({R}'(ra) + {_lit(one - 1, R)}) >>> {f}) <<< {f};")
            if has_tanh:
                out("OP_TANH: res = th_neg ? -th_y : th_y;")
            out("default: ;")
        out(f"ovf = res < {lo} || res > {hi};")
        multi = []
        if has_div:
            multi.append("((u_op == OP_DIV || u_op == OP_SHARE) && cnt != 8'd0 "
                         "&& dv_left == 8'd0) || (u_op == OP_DIV && dz)")  # fmt: skip
        if has_tanh:
            multi.append("(u_op == OP_TANH && cnt == 8'd2)")
        single = []
        if has_div:
            single += ["u_op != OP_DIV", "u_op != OP_SHARE"]
        if has_tanh:
            single.append("u_op != OP_TANH")
        fin = " || ".join(multi + ([f"({' && '.join(single)})"] if single else ["1'b1"]))
        out(f"fin = phase == EXEC && ({fin});")
        writes = " || ".join(f"u_op == OP_{o}" for o in WRITES if o in uses or o == "MOV")
        out(f"fail = fin && (dz || (ovf && ({writes})));")
        out(f"rf_we = fin && !fail && ({writes});")
    out("")


def generate_files(
    system: ir.IRSystem, fmt: fixed.Format, params: dict[str, float] | None = None
) -> verilog.VFiles:
    """The files of ``system`` in ``fmt`` in the serial schedule (as
    :func:`penps.codegen.verilog.generate`: the same ports and testbench)."""
    return verilog.generate(system, fmt, params=params, serial=generate)


def _stepend(ops: list[UOp], labels: dict[str, int]) -> int:
    return next(i for i in range(labels["STEP"], len(ops)) if ops[i].op == "STEPEND") + 1


def _control(gen: _Gen, out: Emitter, labels: dict[str, int], x: list[int], aw: int,
             pwidth: int, has_div: bool, has_tanh: bool, has_share: bool, n_in: int,
             size: int, dn: int, dd: int) -> None:  # fmt: skip
    system = gen.system
    host = system.host
    w, f = gen.w, gen.fmt.frac
    step_at = labels["STEP"]
    sample_at = labels.get("SAMPLE", step_at)
    # the next instruction (comb): where a jump or the end of a routine goes
    gen.declare("npc", pwidth, signed=False, note="the instruction after this one")
    gen.declare("stop", 1, signed=False, note="the routine ends here (back to IDLE)")
    gen.declare("finish", 1, signed=False, note="... and done goes high")
    out("// the sequencer: the next instruction, the end of a routine")
    with out.block("always_comb begin : sequencer", "end"):
        out(f"npc = pc + {pwidth}'d1;", "stop = 1'b0;", "finish = 1'b0;")
        with out.block("if (fail) begin", None):
            out("if (u_g) npc = u_target;  // a guard that fails does not hold")
            out("else begin stop = 1'b1; finish = 1'b1; end")
        with out.block("end else begin", "end"):
            with out.block("case (u_op)", "endcase"):
                out("OP_END: stop = 1'b1;")
                out("OP_SKIP: if (!applies_v[u_k]) npc = u_target;")
                with out.block("OP_STEPEND: begin", "end"):
                    if host is None:
                        out("stop = 1'b1;", "finish = 1'b1;")
                    else:
                        out("if (!sampling) begin stop = 1'b1; finish = 1'b1; end")
                        if host.until is None:
                            out(f"else if (sample_steps + 32'd1 == 32'd{host.max_steps}) begin "
                                "stop = 1'b1; finish = 1'b1; end")  # fmt: skip
                            out("else npc = u_target;")
                if host is not None and host.until is not None:
                    with out.block("OP_HALTCHK: begin", "end"):
                        out(f"if (ra != {_lit(0, w)} || sample_steps == 32'd{host.max_steps}) "
                            "begin stop = 1'b1; finish = 1'b1; end")  # fmt: skip
                        out("else npc = u_target;")
                out("default: ;")
        with out.block("if (rst) begin", None):
            out(f"fetch_en = 1'b1; fetch_addr = {pwidth}'d{labels['RESET']};")
        with out.block("end else if (phase == IDLE) begin", None):
            out("fetch_en = !error && (step" + (" || start" if host is not None else "") + ");")
            if host is not None:
                out(f"fetch_addr = start ? {pwidth}'d{sample_at} : {pwidth}'d{step_at};")
            else:
                out(f"fetch_addr = {pwidth}'d{step_at};")
        with out.block("end else begin", "end"):
            out("fetch_en = fin && !stop;", "fetch_addr = npc;")
    out("")
    out("// the control: the phases, the flags, the counters, the errors")
    x_out = {s: i for i, s in enumerate(gen.outputs)}
    with out.block("always_ff @(posedge clk) begin : control", "end"):
        out("done <= 1'b0;")
        for s in x_out:
            out(f"if (rf_we && u_d == {aw}'d{x[s]}) "
                f"out_{gen.slot[s]} <= res[{w - 1}:0];")  # fmt: skip
        with out.block("if (rst) begin", None):
            out("phase <= READ;", f"pc <= {pwidth}'d{labels['RESET']};")
            reset_counters(out, host is not None)
            out(f"open_q <= {size}'d0;")
        with out.block("end else begin", "end"):
            with out.block("case (phase)", "endcase"):
                with out.block("IDLE: begin", "end"):
                    if host is not None:
                        with out.block("if (start && !error) begin", None):
                            for j in range(n_in):
                                out(f"in_latch{j} <= in_{gen.slot[host.inputs[j]]};")
                            out("sampling <= 1'b1;", "halted <= 1'b0;", "sample_steps <= 32'd0;")
                            out("phase <= READ;", f"pc <= {pwidth}'d{sample_at};")
                        with out.block("end else if (step && !error) begin", "end"):
                            out("sampling <= 1'b0;", "phase <= READ;")
                            out(f"pc <= {pwidth}'d{step_at};")
                    else:
                        with out.block("if (step && !error) begin", "end"):
                            out("phase <= READ;", f"pc <= {pwidth}'d{step_at};")
                out("READ: begin phase <= EXEC; cnt <= 8'd0; end")
                with out.block("EXEC: begin", "end"):
                    out("cnt <= cnt + 8'd1;")
                    if has_div:
                        _divider_steps(out, dn, dd, w, f)
                    if has_tanh:
                        with out.block("if (u_op == OP_TANH) begin", "end"):
                            with out.block("if (cnt == 8'd0) begin", None):
                                out("th_idx <= th_i[8:0];", f"th_big <= th_i >= {w + 8}'sd512;")
                                out(f"th_last <= th_i == {w + 8}'sd511;")
                                out(f"th_neg <= ra < {_lit(0, w)};")
                                if f:
                                    out(f"th_frac <= {w}'(th_t[{f - 1}:0]);")
                                else:
                                    out(f"th_frac <= {_lit(0, w)};")
                            out("end else if (cnt == 8'd1) th_t0 <= th_q;")
                    with out.block("if (fin) begin", "end"):
                        with out.block("if (fail && !u_g) begin", None):
                            out("error <= 1'b1;", "error_index <= 16'(u_e);")
                            out(f"error_kind <= dz ? 3'd{DIVISION_KIND} : 3'd{OVERFLOW_KIND};")
                        with out.block("end else if (fail) begin", None):
                            out("open_q[u_e] <= 1'b0;")
                        with out.block("end else begin", "end"):
                            with out.block("case (u_op)", "endcase"):
                                out("OP_OPEN1: open_q[u_k] <= 1'b1;")
                                out("OP_OPENGT: open_q[u_k] <= ra > rb;")
                                out(f"OP_GUARD: open_q[u_k] <= open_q[u_k] && ra != {_lit(0, w)};")
                                if has_share:
                                    out(f"OP_SHBEGIN: sh_rest <= {dn + 14}'(rb);")
                                if has_div and has_share:
                                    out(f"OP_SHARE: sh_rest <= sh_rest - {dn + 14}'(dv_q);")
                                with out.block("OP_STEPEND: begin", "end"):
                                    out("rng <= rng_next;", "steps <= steps + 64'd1;")
                                    if host is not None:
                                        out("sample_steps <= sample_steps + 32'd1;")
                                if host is not None and host.until is not None:
                                    out(f"OP_HALTCHK: if (ra != {_lit(0, w)}) halted <= 1'b1;")
                                out("default: ;")
                        out("phase <= stop ? IDLE : READ;", "if (finish) done <= 1'b1;")
                        out("pc <= npc;")
                out("default: phase <= IDLE;")


def _divider_steps(out: Emitter, dn: int, dd: int, w: int, f: int) -> None:
    with out.block("if (u_op == OP_DIV && cnt == 8'd0) begin", None):
        out(f"dv_quo <= {dn}'(dv_ma) << {dn - w};")
        out(f"dv_rem <= {dd}'d0;", f"dv_den <= {dd}'(dv_mb);")
        out(f"dv_neg <= ra[{w - 1}] ^ rb[{w - 1}];", f"dv_left <= 8'd{w + f};")
    with out.block("end else if (u_op == OP_SHARE && cnt == 8'd0) begin", None):
        out(f"dv_quo <= {dn}'((mul_p < {_lit(0, w + max(w, 32))}) ? -mul_p : mul_p);")
        out(f"dv_rem <= {dd}'d0;", "dv_den <= sh_den;")
        out(f"dv_neg <= mul_p < {_lit(0, w + max(w, 32))};", f"dv_left <= 8'd{dn};")
    with out.block("end else if ((u_op == OP_DIV || u_op == OP_SHARE) && dv_left != 8'd0) begin",
                   "end"):  # fmt: skip
        out(f"dv_rem <= dv_trial[{dd}] ? {{dv_rem[{dd - 2}:0], dv_quo[{dn - 1}]}} : "
            f"dv_trial[{dd - 1}:0];")  # fmt: skip
        out(f"dv_quo <= {{dv_quo[{dn - 2}:0], !dv_trial[{dd}]}};")
        out("dv_left <= dv_left - 8'd1;")
