"""SystemVerilog for fixed point: IR -> one synthesizable module, its testbench and a README.

``penps compile FILE --emit verilog --number fixed:W.F -o DIR`` writes ``NAME.sv`` (the
module), ``NAME_tb.sv`` (a testbench that prints the trace of ``penps run --csv``, byte for
byte) and ``README.txt`` (the commands). docs/hardware.md describes the interface and the
schedule; the arithmetic is the reference one of :mod:`penps.fixed`, operation for operation.

The schedule. Everything a step computes is combinational logic over the state registers,
except each division ``a / b``, which is a sequential radix-2 divider of its own: it loads
``|a| * 2^F`` and ``|b|`` in one cycle and takes W + F cycles, one quotient bit each
(``DIV_CYCLES = W + F + 1`` in all). A division whose operands need another division's
quotient waits for it: the divisions of a step run in *levels* (level 1: operands from the
state only; level l: from quotients of levels below l), all the dividers of a level at once.
A step is ``levels * DIV_CYCLES + 1`` cycles, the last one (COMMIT) choosing the programs,
checking every operation and writing the new state, or the error. A host sample is one cycle
(restore, inputs) and then its steps, each followed by the halting condition's own levels
and one cycle (HALT_CHECK) when it has ``run until``.

Nothing from a model reaches the text but numbers, mangled names (letters, digits and ``_``
behind a prefix that no generated name uses) and comments reduced to printable ASCII.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, cast

from .. import fixed, ir
from ..kernel import SPLITMIX_GAMMA, SPLITMIX_M1, SPLITMIX_M2
from ..version import __version__
from .emitter import Emitter, program_text
from .python import safe_comment
from .target import EmitOptions, Target

#: the most programs a membrane may draw among (its index is 16 bits wide in the RTL;
#: :func:`draw_index` is what the RTL computes)
MAX_DRAW_N = 4096

#: the most programs, and slots, a module is generated for (each slot is a register, each
#: program its own logic: larger models are refused, with one line)
MAX_SIZE = 2000

#: SystemVerilog's reserved words (IEEE 1800-2017, Annex B), refused as a module name
SV_KEYWORDS = frozenset(
    """
    accept_on alias always always_comb always_ff always_latch and assert assign assume
    automatic before begin bind bins binsof bit break buf bufif0 bufif1 byte case casex casez
    cell chandle checker class clocking cmos config const constraint context continue cover
    covergroup coverpoint cross deassign default defparam design disable dist do edge else end
    endcase endchecker endclass endclocking endconfig endfunction endgenerate endgroup
    endinterface endmodule endpackage endprimitive endprogram endproperty endspecify
    endsequence endtable endtask enum event eventually expect export extends extern final
    first_match for force foreach forever fork forkjoin function generate genvar global
    highz0 highz1 if iff ifnone ignore_bins illegal_bins implements implies import incdir
    include initial inout input inside instance int integer interconnect interface intersect
    join join_any join_none large let liblist library local localparam logic longint
    macromodule matches medium modport module nand negedge nettype new nexttime nmos nor
    noshowcancelled not notif0 notif1 null or output package packed parameter pmos posedge
    primitive priority program property protected pull0 pull1 pulldown pullup
    pulsestyle_ondetect pulsestyle_onevent pure rand randc randcase randsequence rcmos real
    realtime ref reg reject_on release repeat restrict return rnmos rpmos rtran rtranif0
    rtranif1 s_always s_eventually s_nexttime s_until s_until_with scalared sequence shortint
    shortreal showcancelled signed small soft solve specify specparam static string strong
    strong0 strong1 struct super supply0 supply1 sync_accept_on sync_reject_on table tagged
    task this throughout time timeprecision timeunit tran tranif0 tranif1 tri tri0 tri1
    triand trior trireg type typedef union unique unique0 unsigned until until_with untyped
    use uwire var vectored virtual void wait wait_order wand weak weak0 weak1 while wildcard
    wire with within wor xnor xor
    """.split()
)

#: the error kinds (penps.kernel's, repeated in the module's ports)
DIVISION_KIND = fixed.DIVISION_KIND
OVERFLOW_KIND = fixed.OVERFLOW_KIND


class Unsupported(fixed.NumberError):
    """A model outside the subset this back end compiles (one line, with its place)."""


# ---------------------------------------------------------------- names


def _base(name: str) -> str:
    return re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", name)).strip("_")[:48]


def sv_names(names: Sequence[str]) -> list[str]:
    """Each model name as the tail of a generated identifier: its letters, digits and
    single underscores (others replaced by ``_``), made unique within ``names`` by ``_<i>``
    (``i`` its index), repeated until unique. The generator puts a prefix in front (``x_``
    for a slot, ``in_``/``out_`` for a port, ``P_`` for a parameter) that none of its own
    names start with, so neither keywords nor generated names can be hit."""
    out: list[str] = []
    used: set[str] = set()
    bases = [_base(n) or "v" for n in names]
    counts: dict[str, int] = {}
    for b in bases:
        counts[b] = counts.get(b, 0) + 1
    for i, b in enumerate(bases):
        cand = b if counts[b] == 1 else f"{b}_{i}"
        while cand in used:
            cand += f"_{i}"
        out.append(cand)
        used.add(cand)
    return out


def module_name(system_name: str) -> str:
    """The module's name (and the files'): the system's name mangled as above; a keyword,
    an empty name, a leading digit or a name ending in ``_tb`` (the testbench's) gets
    ``penps_`` in front."""
    b = _base(system_name)
    if not b or b in SV_KEYWORDS or b[0].isdigit() or b.endswith("_tb") or b.startswith("_"):
        b = f"penps_{b}" if b else "penps_system"
    return b


def sv_string(text: str) -> str:
    """``text`` as an SV string literal: UTF-8, every byte outside a safe set as a
    three-digit octal escape (no quote, backslash or ``%`` appears)."""
    out = []
    for byte in text.encode("utf-8"):
        c = chr(byte)
        if c.isascii() and (c.isalnum() or c in " _.,:;=+-/()|<>[]{}#@!$^&~`'*"):
            out.append(c)
        else:
            out.append(f"\\{byte:03o}")
    return '"' + "".join(out) + '"'


def comment(text: str) -> str:
    return safe_comment(text).replace("*/", "* /")


# ---------------------------------------------------------------- exact helpers


def draw_index(z: int, n: int) -> int:
    """The index below ``n`` of the draw ``z`` as the RTL computes it, in integers: the
    interpreter's ``int(u * n)`` with ``u = (z >> 11) * 2^-53``. The exact product
    ``p = (z >> 11) * n`` is rounded to 53 significant bits, to nearest, ties to even (the
    double product), then shifted right by 53. Without that rounding, ``p >> 53`` differs
    from the double product where it rounds up onto a whole number (``z >> 11 =
    6004799503160661``, ``n = 3``: 1, but ``int(u * 3)`` = 2)."""
    p = (z >> 11) * n
    s = max(p.bit_length() - 53, 0)
    if s:
        keep, rem = p >> s, p & ((1 << s) - 1)
        half = 1 << (s - 1)
        if rem > half or (rem == half and keep & 1):
            keep += 1
        p = keep << s
    return p >> 53


def _wrap_casts(text: str) -> str:
    """Every size cast ``N'(...)`` in parentheses: Yosys reads ``-33'(x)`` as a cast to
    size -33."""
    out = []
    i = 0
    cast = re.compile(r"(?<![\w'])\d+'\(")
    while True:
        m = cast.search(text, i)
        if m is None:
            out.append(text[i:])
            return "".join(out)
        depth, j = 0, m.end() - 1
        while True:
            if text[j] == "(":
                depth += 1
            elif text[j] == ")":
                depth -= 1
                if depth == 0:
                    break
            j += 1
        inner = _wrap_casts(text[m.end() : j])
        out.append(f"{text[i : m.start()]}({text[m.start() : m.end()]}{inner}))")
        i = j + 1


@dataclass(frozen=True)
class ConstDiv:
    """floor(P / d) for a constant d > 0 and a signed P of ``width`` bits, as the RTL does
    it: a shift for a power of two; else the magnitude (P, or -P + d - 1 for a negative P)
    times ``magic`` shifted right by ``shift`` (exact for a magnitude below 2^``bits``, since
    magic = ceil(2^shift / d) with shift >= bits + log2(d)), negated back."""

    d: int
    width: int

    @property
    def pow2(self) -> bool:
        return self.d & (self.d - 1) == 0

    @property
    def bits(self) -> int:  # the magnitude's width
        return max(self.width - 1, self.d.bit_length()) + 1

    @property
    def shift(self) -> int:
        if self.pow2:
            return self.d.bit_length() - 1
        return self.bits + self.d.bit_length()

    @property
    def magic(self) -> int:
        return -(-(1 << self.shift) // self.d)

    def __call__(self, p: int) -> int:
        if self.pow2:
            return p >> self.shift
        if p < 0:
            return -(((-p + self.d - 1) * self.magic) >> self.shift)
        return (p * self.magic) >> self.shift


# ---------------------------------------------------------------- the model's analysis


def _divisions(e: ir.IExpr) -> list[ir.Bin]:
    out: list[ir.Bin] = []

    def walk(x: ir.IExpr) -> None:
        if isinstance(x, ir.Neg):
            walk(x.operand)
        elif isinstance(x, ir.Bin):
            walk(x.left)
            if x.op != "^":
                walk(x.right)
            if x.op == "/":
                out.append(x)
        elif isinstance(x, ir.Fn):
            for a in x.args:
                walk(a)

    walk(e)
    return out


def _level(e: ir.IExpr, levels: dict[int, int]) -> int:
    """The division level of ``e``'s value: 0 if no division, else 1 + the deepest division
    level among a division's operands (recorded in ``levels`` by id)."""
    if isinstance(e, ir.Neg):
        return _level(e.operand, levels)
    if isinstance(e, ir.Bin):
        a = _level(e.left, levels)
        b = 0 if e.op == "^" else _level(e.right, levels)
        if e.op == "/":
            levels[id(e)] = max(a, b) + 1
            return max(a, b) + 1
        return max(a, b)
    if isinstance(e, ir.Fn):
        return max((_level(x, levels) for x in e.args), default=0)
    return 0


def _uses_tanh(system: ir.IRSystem) -> bool:
    def walk(x: ir.IExpr) -> bool:
        if isinstance(x, ir.Fn):
            return x.func == "tanh" or any(walk(a) for a in x.args)
        if isinstance(x, ir.Neg):
            return walk(x.operand)
        if isinstance(x, ir.Bin):
            return walk(x.left) or walk(x.right)
        return False

    exprs = [p.production for p in system.programs] + [
        p.guard for p in system.programs if p.guard is not None
    ]
    if system.host is not None and system.host.until is not None:
        exprs.append(system.host.until)
    return any(walk(e) for e in exprs)


def refuse(system: ir.IRSystem, fmt: fixed.Format) -> None:
    """Raise :class:`Unsupported` (one line, its place) for what is outside the subset: the
    format checks of :func:`penps.fixed.check_system`, a share ratio of more than 31 bits,
    a random membrane of more than :data:`MAX_DRAW_N` programs."""
    for what, items in (("programs", system.programs), ("slots", system.slots)):
        if len(items) > MAX_SIZE:
            raise Unsupported(
                f"{items[MAX_SIZE].span}: the model has {len(items)} {what}; --emit verilog "
                f"generates at most {MAX_SIZE} (each its own logic)"
            )
    try:
        fixed.check_system(system, fmt)
    except fixed.NumberError as e:
        raise Unsupported(f"{e} (--emit verilog)") from None
    for p in system.programs:
        for num, den in fixed.share_fractions(p.coefficients):
            if abs(num) >= 1 << 31 or den >= 1 << 31:
                raise Unsupported(
                    f"{p.span}: a share ratio of program `{p.label}` needs more than 31 bits "
                    "(--emit verilog)"
                )
    for m in system.membranes:
        if m.mode in (ir.RANDOM, ir.SEQUENTIAL, ir.ONE_PARALLEL) and len(m.programs) > MAX_DRAW_N:
            first = system.programs[m.programs[0]]
            raise Unsupported(
                f"{first.span}: membrane `{m.name}` draws among {len(m.programs)} programs; "
                f"--emit verilog takes at most {MAX_DRAW_N}"
            )


# ---------------------------------------------------------------- the generator


def _lit(r: int, width: int) -> str:
    """A signed literal of ``width`` bits with the value ``r``."""
    if r >= 0:
        return f"{width}'sd{r}"
    if -r < 1 << (width - 1):
        return f"-{width}'sd{-r}"
    return f"{width}'sh{r & ((1 << width) - 1):x}"


@dataclass
class _Div:
    index: int
    group: str  # "step" or "halt"
    level: int
    where: str


@dataclass
class _Gen:
    system: ir.IRSystem
    fmt: fixed.Format
    params: list[int]
    name: str
    slot: list[str]
    param: list[str]
    decls: list[str] = field(default_factory=list)
    divs: list[_Div] = field(default_factory=list)
    tanh: bool = False
    outputs: list[int] = field(default_factory=list)  # the slots with an output port
    used_params: set[int] = field(default_factory=set)
    #: how the testbench reads a slot that has no output port (the serial schedule keeps
    #: the state in a register file): slot -> hierarchical name
    probe: dict[int, str] = field(default_factory=dict)

    @property
    def w(self) -> int:
        return self.fmt.width

    def declare(self, name: str, width: int, signed: bool = True, note: str = "") -> str:
        s = " signed" if signed else ""
        rng = f" [{width - 1}:0]" if width > 1 else ""
        tail = f"  // {comment(note)}" if note else ""
        self.decls.append(f"logic{s}{rng} {name};{tail}")
        return name

    def levels(self, group: str) -> int:
        return max((d.level for d in self.divs if d.group == group), default=0)


class _Expr:
    """One expression as blocking assignments inside an ``always_comb``: every operation a
    named temporary of its exact width, its range check setting the block's kind variable
    (only the first failure counts: the rest is computed but not looked at, as the
    interpreter stops there); a value that passed its check is kept in W bits."""

    def __init__(self, gen: _Gen, out: Emitter, prefix: str, kind: str, group: str, levels):
        self.g = gen
        self.out = out
        self.prefix = prefix
        self.kind = kind
        self.group = group
        self.levels = levels
        self.n = 0

    def temp(self, width: int, text: str, note: str = "") -> str:
        self.n += 1
        t = self.g.declare(f"{self.prefix}_t{self.n}", width, note=note)
        self.out(f"{t} = {text};")
        return t

    def fail_if(self, cond: str, kind: int) -> None:
        self.out(f"if ({self.kind} == 3'd0 && ({cond})) {self.kind} = 3'd{kind};")

    def checked(self, width: int, text: str, note: str = "") -> str:
        """``text`` at ``width`` bits, range-checked, kept in W bits."""
        w = self.g.w
        fmt = self.g.fmt
        t = self.temp(width, text, note)
        if width > w:
            self.fail_if(f"{t} < {_lit(fmt.lo, width)} || {t} > {_lit(fmt.hi, width)}", 4)
            return self.temp(w, f"{t}[{w - 1}:0]")
        return t

    def one(self, cond: str) -> str:
        """A comparison's 1 (or 0): overflows when F = W - 1."""
        fmt, w = self.g.fmt, self.g.w
        if fmt.one > fmt.hi:
            self.fail_if(cond, OVERFLOW_KIND)
            return self.temp(w, f"{_lit(0, w)}")
        return self.temp(w, f"({cond}) ? {_lit(fmt.one, w)} : {_lit(0, w)}")

    def mul(self, a: str, b: str) -> str:
        w, f = self.g.w, self.g.fmt.frac
        m = self.temp(2 * w, f"{2 * w}'({a}) * {2 * w}'({b})", "full product")
        return self.checked(2 * w, f"{m} >>> {f}" if f else m)

    def __call__(self, e: ir.IExpr) -> str:
        g, w = self.g, self.g.w
        if isinstance(e, ir.Const):
            r = g.fmt.round(e.value)
            assert r is not None  # refused before
            return _lit(r, w)
        if isinstance(e, ir.Ref):
            return f"x_{g.slot[e.slot]}"
        if isinstance(e, ir.ParamRef):
            g.used_params.add(e.index)
            return f"P_{g.param[e.index]}"
        if isinstance(e, ir.Neg):
            a = self(e.operand)
            return self.checked(w + 1, f"-{w + 1}'({a})")
        if isinstance(e, ir.Bin):
            return self.binary(e)
        if isinstance(e, ir.Fn):
            return self.function(e)
        raise TypeError(f"not an IR expression: {e!r}")

    def binary(self, e: ir.Bin) -> str:
        g, w, f = self.g, self.g.w, self.g.fmt.frac
        if e.op == "^":
            n = fixed.power_exponent(e)
            assert n is not None
            a = self(e.left)
            if n == 0:
                return self.one("1'b1")
            acc = a
            for _ in range(n - 1):
                acc = self.mul(acc, a)
            return acc
        a, b = self(e.left), self(e.right)
        if e.op in ("+", "-"):
            return self.checked(w + 1, f"{w + 1}'({a}) {e.op} {w + 1}'({b})")
        if e.op == "*":
            return self.mul(a, b)
        if e.op == "/":
            d = _Div(len(g.divs), self.group, self.levels[id(e)], self.prefix)
            g.divs.append(d)
            self.out(f"div{d.index}_a = {a};", f"div{d.index}_b = {b};")
            self.fail_if(f"{b} == {_lit(0, w)}", DIVISION_KIND)
            return self.checked(w + f + 1, f"div{d.index}_q", f"quotient of divider {d.index}")
        return self.one(f"{a} {e.op} {b}")

    def function(self, e: ir.Fn) -> str:
        g, w, fmt = self.g, self.g.w, self.g.fmt
        f = fmt.frac
        args = [self(a) for a in e.args]
        if e.func in ("min", "max"):
            cmp = "<" if e.func == "min" else ">"
            acc = self.temp(w, args[0], e.func)
            for v in args[1:]:
                self.out(f"if ({v} {cmp} {acc}) {acc} = {v};")
            return acc
        a = args[0]
        if e.func == "abs":
            return self.checked(w + 1, f"({a} < {_lit(0, w)}) ? -{w + 1}'({a}) : {w + 1}'({a})")
        if e.func == "sgn":
            t = self.one(f"{a} > {_lit(0, w)}")
            self.out(f"if ({a} < {_lit(0, w)}) {t} = {_lit(-fmt.one, w)};")
            return t
        if e.func == "floor":
            return self.temp(w, f"({a} >>> {f}) <<< {f}" if f else a, "floor")
        if e.func == "ceil":
            s = self.temp(w + 1, f"{w + 1}'({a}) + {_lit(fmt.one - 1, w + 1)}")
            return self.checked(w + 1, f"({s} >>> {f}) <<< {f}" if f else s, "ceil")
        if e.func == "tanh":
            g.tanh = True
            last = len(fixed.tanh_table(f)) - 1
            wide = 2 * w + 2 * fixed.TANH_BITS + 4
            m = self.temp(wide, f"({a} < {_lit(0, w)}) ? -{wide}'({a}) : {wide}'({a})", "|a|")
            t = self.temp(wide, f"{m} <<< {fixed.TANH_BITS}")
            i = self.temp(wide, f"{t} >>> {f}" if f else t, "table cell")
            y = self.temp(wide, f"{wide}'(tanh_table(10'({i})))")
            nxt = f"{wide}'(tanh_table(10'({i} + {_lit(1, wide)})))"
            frac_part = f"({t} - ({i} <<< {f}))"
            interp = f"{y} + ((({nxt} - {y}) * {frac_part}) >>> {f})"
            self.out(f"if ({i} >= {_lit(last, wide)}) {y} = {wide}'(tanh_table(10'd{last}));")
            self.out(f"else {y} = {interp};")
            return self.checked(wide, f"({a} < {_lit(0, w)}) ? -{y} : {y}", "tanh")
        raise Unsupported(f"`{e.func}` has no fixed-point form")


def _draws(system: ir.IRSystem) -> int:
    return sum(ir.draws_per_step(m.mode, len(m.programs)) for m in system.membranes)


@dataclass(frozen=True)
class Schedule:
    """Cycles: of one divider, per step, and per host sample (one per step count)."""

    div_cycles: int
    step_levels: int
    halt_levels: int
    host: bool
    until: bool
    max_steps: int

    @property
    def step(self) -> int:
        return self.step_levels * self.div_cycles + 1

    @property
    def halt(self) -> int:
        return self.halt_levels * self.div_cycles + 1 if self.until else 0

    def sample(self, steps: int) -> int:
        return 1 + steps * (self.step + self.halt)

    def text(self, name: str) -> str:
        out = f"{name}: {self.step} cycle{'s' * (self.step != 1)} per step"
        if self.step_levels:
            out += f" ({self.step_levels} divider level(s) of {self.div_cycles} cycles + 1)"
        if self.host:
            if self.until:
                out += (
                    f"; a host sample of k steps: 1 + k x ({self.step} + {self.halt}) cycles, "
                    f"at most {self.sample(self.max_steps)} (k = {self.max_steps})"
                )
            else:
                out += f"; {self.sample(self.max_steps)} cycles per host sample"
        return out


@dataclass(frozen=True)
class VFiles:
    """The generated files: name -> text, and the schedule."""

    name: str
    module: str
    testbench: str
    readme: str
    schedule: Schedule | Any

    def files(self) -> dict[str, str]:
        return {
            f"{self.name}.sv": self.module,
            f"{self.name}_tb.sv": self.testbench,
            "README.txt": self.readme,
        }


def generate(
    system: ir.IRSystem,
    fmt: fixed.Format,
    params: dict[str, float] | None = None,
    serial: Any = None,
) -> VFiles:
    """The files of ``system`` in ``fmt``, the parameters' values (``--set``) baked in; with
    ``serial`` (:func:`penps.codegen.verilog_serial.generate`, which
    :func:`penps.codegen.verilog_serial.generate_files` passes) in the serial schedule."""
    from .c import with_defaults

    if params:
        system = with_defaults(system, params)
    refuse(system, fmt)
    raw_params = []
    for p in system.params:
        r = fmt.round(p.default)
        if r is None:
            raise Unsupported(
                f"{p.span}: parameter `{p.name}` = {p.default!r} does not fit {fmt.range_text()}"
            )
        raw_params.append(r)
    name = module_name(system.name)
    gen = _Gen(
        system, fmt, raw_params, name, sv_names([s.name for s in system.slots]),
        sv_names([p.name for p in system.params]),
    )  # fmt: skip
    host = system.host
    # the output ports: the host's outputs; every slot without a host (or without outputs)
    gen.outputs = list(host.outputs) if host is not None and host.outputs else []
    gen.outputs = gen.outputs or list(range(len(system.slots)))
    init = []
    for s, e in zip(system.slots, system.init, strict=True):
        try:
            init.append(fixed.evaluate(e, [0] * len(system.slots), raw_params, fmt))
        except fixed.Fault as f:
            raise Unsupported(f"{s.span}: the initial value of `{s.name}`: {f.detail}") from None
    if serial is not None:
        body, plan, notes = serial(gen, init)
        module = _wrap_casts(
            _module(gen, body, plan, "IDLE, READ, EXEC", notes, registered_outputs=True)
        )
        tb = _testbench(gen, plan)
        return VFiles(name, module, tb, _readme(gen, plan), plan)
    body = _module_body(gen, init)
    host = system.host
    sched = Schedule(
        fmt.width + fmt.frac + 1, gen.levels("step"), gen.levels("halt"), host is not None,
        host is not None and host.until is not None, host.max_steps if host else 1,
    )  # fmt: skip
    module = _wrap_casts(_module(gen, body, sched))
    tb = _testbench(gen, sched)
    return VFiles(name, module, tb, _readme(gen, sched), sched)


def _module_body(gen: _Gen, init: list[int]) -> list[str]:
    """The logic after the declarations (the declarations are collected in ``gen.decls``)."""
    system, w = gen.system, gen.w
    progs = system.programs
    host = system.host
    out = Emitter(unit="  ")
    x = [f"x_{s}" for s in gen.slot]
    # a slot that no program, gate, guard or output reads (a variable of a zero-reset
    # membrane, say) is still state: the testbench prints it through the hierarchy
    gen.decls.append("/* verilator lint_off UNUSEDSIGNAL */")
    for i, s in enumerate(system.slots):
        gen.declare(x[i], w, note=f"{s.kind} {s.name} ({s.span})")
        gen.declare(f"y_{gen.slot[i]}", w, note=f"{s.name} at the end of the step")
    gen.decls.append("/* verilator lint_on UNUSEDSIGNAL */")
    # ---- gates and guards
    for p in progs:
        o = gen.declare(f"p{p.index}_open", 1, signed=False)
        gen.declare(f"p{p.index}_applies", 1, signed=False)
        where, text = program_text(system, p)
        out(f"// {comment(where)}: {comment(text)}")
        with out.block(f"always_comb begin : p{p.index}_gate", "end"):
            cond = "1'b1"
            if p.enzyme is not None and p.reads:
                low = gen.declare(f"p{p.index}_low", w, note="min of the values F reads")
                out(f"{low} = {x[p.reads[0]]};")
                for r in p.reads[1:]:
                    out(f"if ({x[r]} < {low}) {low} = {x[r]};")
                cond = f"{x[p.enzyme]} > {low}"
            if p.guard is not None:
                levels: dict[int, int] = {}
                _level(p.guard, levels)
                k = gen.declare(f"p{p.index}_gk", 3, signed=False)
                out(f"{k} = 3'd0;")
                ex = _Expr(gen, out, f"p{p.index}_g", k, "step", levels)
                v = ex(p.guard)
                cond = f"({cond}) && {k} == 3'd0 && {v} != {_lit(0, w)}"
            out(f"{o} = {cond};")
        out("")
    # ---- the draws and the choice
    _choose(gen, out)
    # ---- productions
    for p in progs:
        where, text = program_text(system, p)
        gen.declare(f"p{p.index}_value", w, note="production value")
        gen.declare(f"p{p.index}_kind", 3, signed=False, note="0, or the kind of its error")
        out(f"// {comment(where)}: {comment(text)}")
        with out.block(f"always_comb begin : p{p.index}_produce", "end"):
            levels = {}
            _level(p.production, levels)
            out(f"p{p.index}_kind = 3'd0;")
            ex = _Expr(gen, out, f"p{p.index}", f"p{p.index}_kind", "step", levels)
            v = ex(p.production)
            out(f"p{p.index}_value = {v};")
        out("")
    # ---- the step's outcome: the first error, or the new state
    readers: dict[int, list[int]] = {}
    for p in progs:
        for r in p.reads:
            readers.setdefault(r, []).append(p.index)
    reset = {r for m in system.membranes for r in m.reset}
    gen.declare("step_fail", 1, signed=False, note="the step fails (nothing is written)")
    gen.declare("step_kind", 3, signed=False)
    gen.declare("step_index", 16, signed=False, note="1 + the failing program")
    out("// the step: the first failing applied program (program order), else consume and")
    out("// distribute in program order, each partial sum range-checked")
    with out.block("always_comb begin : step_outcome", "end"):
        out("step_fail = 1'b0;", "step_kind = 3'd0;", "step_index = 16'd0;")
        for p in progs:
            with out.block(
                f"if (!step_fail && p{p.index}_applies && p{p.index}_kind != 3'd0) begin", "end"
            ):
                out("step_fail = 1'b1;", f"step_kind = p{p.index}_kind;")
                out(f"step_index = 16'd{p.index + 1};")
        for i in range(len(system.slots)):
            y = f"y_{gen.slot[i]}"
            if i in reset:
                out(f"{y} = {_lit(0, w)};  // zero-reset")
            elif i in readers:
                cond = " || ".join(f"p{pi}_applies" for pi in readers[i])
                out(f"{y} = ({cond}) ? {_lit(0, w)} : {x[i]};")
            else:
                out(f"{y} = {x[i]};")
        for p in progs:
            _distribute(gen, out, p)
    out("")
    # ---- the halting condition, on the state after the step
    if host is not None and host.until is not None:
        gen.declare("halt_value", w, note="the halting condition's value")
        gen.declare("halt_kind", 3, signed=False)
        out(f"// run until {comment(_expr_text(host.until, system))}")
        with out.block("always_comb begin : halting", "end"):
            levels = {}
            _level(host.until, levels)
            out("halt_kind = 3'd0;")
            ex = _Expr(gen, out, "h", "halt_kind", "halt", levels)
            out(f"halt_value = {ex(host.until)};")
        out("")
    # ---- dividers
    for d in gen.divs:
        _divider(gen, out, d)
    # ---- the control
    _control(gen, out, init)
    return out.lines


def _expr_text(e: ir.IExpr, system: ir.IRSystem) -> str:
    from ..frontend.lower import expr_text

    return expr_text(e, system)


def _choose(gen: _Gen, out: Emitter) -> None:
    """``p<i>_applies`` from the open flags and this step's draws (docs/semantics.md, The
    random generator: membrane by membrane in pre-order, ``draw_index``)."""
    system = gen.system
    progs = system.programs
    draw = 0
    gen.declare("rng_next", 64, signed=False, note="the generator after this step's draws")
    out("// the choice: each membrane by its mode, the draws in pre-order")
    with out.block("always_comb begin : choose", "end"):
        for m in system.membranes:
            ms = m.programs
            if not ms:
                continue
            out(f"// membrane {comment(m.name)} ({m.mode})")
            if m.mode == ir.RANDOM:
                z = gen.declare(f"draw{draw}", 64, signed=False)
                out(f"{z} = splitmix(rng + 64'd{(draw + 1) * SPLITMIX_GAMMA % 2**64});")
                k = gen.declare(f"m{m.index}_pick", 16, signed=False)
                out(f"{k} = draw_index({z}, 16'd{len(ms)});")
                draw += 1
                for j, pi in enumerate(ms):
                    out(f"p{pi}_applies = p{pi}_open && {k} == 16'd{j};")
            elif m.mode == ir.SEQUENTIAL:
                z = gen.declare(f"draw{draw}", 64, signed=False)
                c = gen.declare(f"m{m.index}_active", 16, signed=False)
                k = gen.declare(f"m{m.index}_pick", 16, signed=False)
                out(f"{z} = splitmix(rng + 64'd{(draw + 1) * SPLITMIX_GAMMA % 2**64});")
                draw += 1
                out(f"{c} = 16'd0;")
                for pi in ms:
                    out(f"{c} = {c} + 16'(p{pi}_open);")
                out(f"{k} = draw_index({z}, ({c} == 16'd0) ? 16'd1 : {c});")
                out(f"{c} = 16'd0;")
                for pi in ms:
                    out(f"p{pi}_applies = p{pi}_open && {c} == {k};")
                    out(f"{c} = {c} + 16'(p{pi}_open);")
            elif m.mode == ir.ONE_PARALLEL:
                nm = len(ms)
                bits = max(1, (nm - 1).bit_length())
                order = [gen.declare(f"m{m.index}_order{j}", bits, signed=False) for j in range(nm)]
                for j in range(nm):
                    out(f"{order[j]} = {bits}'d{j};")
                if nm > 1:
                    tmp = gen.declare(f"m{m.index}_swap", bits, signed=False)
                    k = gen.declare(f"m{m.index}_pick", 16, signed=False)
                    out(f"{tmp} = {bits}'d0;")
                for i in range(nm - 1, 0, -1):
                    z = gen.declare(f"draw{draw}", 64, signed=False)
                    out(f"{z} = splitmix(rng + 64'd{(draw + 1) * SPLITMIX_GAMMA % 2**64});")
                    draw += 1
                    out(f"{k} = draw_index({z}, 16'd{i + 1});")
                    for j in range(i):
                        out(
                            f"if ({k} == 16'd{j}) begin {tmp} = {order[j]}; "
                            f"{order[j]} = {order[i]}; {order[i]} = {tmp}; end"
                        )
                conflicts = ir.conflicts(progs, ms)
                for pi in ms:
                    out(f"p{pi}_applies = 1'b0;")
                for pos in range(nm):
                    for j, pi in enumerate(ms):
                        busy = " || ".join(f"p{ms[c]}_applies" for c in conflicts[j])
                        cond = f"{order[pos]} == {bits}'d{j} && p{pi}_open"
                        cond += f" && !({busy})" if busy else ""
                        out(f"if ({cond}) p{pi}_applies = 1'b1;")
            else:
                for pi in ms:
                    out(f"p{pi}_applies = p{pi}_open;")
        out(f"rng_next = rng + 64'd{draw * SPLITMIX_GAMMA % 2**64};")
    out("")


def _distribute(gen: _Gen, out: Emitter, p: ir.IRProgram) -> None:
    """The shares of program ``p`` added to their targets (inside ``step_outcome``)."""
    w = gen.w
    fr = fixed.share_fractions(p.coefficients)
    if not p.repartition:
        return
    bits = max((abs(num).bit_length() for num, _ in fr), default=1)
    pw = w + bits + 1  # V * num
    i = p.index
    rw = pw + len(p.repartition).bit_length() + 1  # the rest and the partial sums
    rest = gen.declare(f"p{i}_rest", rw, note="what the last target gets")
    if True:  # every temporary assigned on every path (no latch)
        out(f"{rest} = {rw}'(p{i}_value);")
        for k, (s, _) in enumerate(p.repartition):
            y = f"y_{gen.slot[s]}"
            if k < len(fr):
                num, den = fr[k]
                prod = gen.declare(f"p{i}_share{k}_prod", pw)
                h = gen.declare(f"p{i}_share{k}", pw, note=f"floor(V * {num} / {den})")
                out(f"{prod} = {pw}'(p{i}_value) * {_lit(num, pw)};")
                cd = ConstDiv(den, pw)
                if cd.pow2:
                    out(f"{h} = {prod} >>> {cd.shift};")
                else:
                    mag = gen.declare(f"p{i}_share{k}_mag", cd.bits, signed=False)
                    wide = cd.bits + cd.magic.bit_length()
                    q = gen.declare(f"p{i}_share{k}_quo", cd.bits, signed=False)
                    out(
                        f"{mag} = ({prod} < {_lit(0, pw)}) ? {cd.bits}'(-{prod}) + "
                        f"{cd.bits}'d{den - 1} : {cd.bits}'({prod});"
                    )
                    out(f"{q} = {cd.bits}'(({wide}'({mag}) * {wide}'d{cd.magic}) >> {cd.shift});")
                    out(f"{h} = ({prod} < {_lit(0, pw)}) ? -{pw}'({q}) : {pw}'({q});")
                out(f"{rest} = {rest} - {rw}'({h});")
                add = f"{rw}'({y}) + {rw}'({h})"
            else:
                add = f"{rw}'({y}) + {rest}"
            sum_ = gen.declare(f"p{i}_sum{k}", rw)
            out(f"{sum_} = {add};")
            lo, hi = _lit(gen.fmt.lo, rw), _lit(gen.fmt.hi, rw)
            with out.block(f"if (p{i}_applies) begin", "end"):
                cond = f"!step_fail && ({sum_} < {lo} || {sum_} > {hi})"
                with out.block(f"if ({cond}) begin", "end"):
                    out("step_fail = 1'b1;", f"step_kind = 3'd{OVERFLOW_KIND};")
                    out(f"step_index = 16'd{i + 1};")
                out(f"{y} = {sum_}[{w - 1}:0];")


def _divider(gen: _Gen, out: Emitter, d: _Div) -> None:
    w, f = gen.w, gen.fmt.frac
    n = w + f
    j = d.index
    phase = "STEP_DIV" if d.group == "step" else "HALT_DIV"
    gen.declare(f"div{j}_a", w, note=f"dividend of divider {j} ({d.where}, level {d.level})")
    gen.declare(f"div{j}_b", w, note="divisor")
    gen.declare(f"div{j}_quo", n, signed=False, note="|a| * 2^F shifted out, quotient in")
    gen.declare(f"div{j}_rem", w, signed=False)
    gen.declare(f"div{j}_den", w, signed=False)
    gen.declare(f"div{j}_neg", 1, signed=False)
    gen.declare(f"div{j}_trial", w + 1, signed=False)
    gen.declare(f"div{j}_q", n + 1, note="floor(a * 2^F / b) when b != 0")
    mag_a = f"(div{j}_a < {_lit(0, w)}) ? {w}'(-div{j}_a) : {w}'(div{j}_a)"
    mag_b = f"(div{j}_b < {_lit(0, w)}) ? {w}'(-div{j}_b) : {w}'(div{j}_b)"
    shifted = f"{{{mag_a}, {f}'d0}}" if f else f"({mag_a})"
    out(f"// divider {j}: {d.where}, level {d.level}: restoring, one quotient bit a cycle")
    out(f"assign div{j}_trial = {{div{j}_rem, div{j}_quo[{n - 1}]}} - {{1'b0, div{j}_den}};")
    out(
        f"assign div{j}_q = div{j}_neg ? -{n + 1}'(div{j}_quo) - "
        f"{n + 1}'(div{j}_rem != {w}'d0) : {n + 1}'(div{j}_quo);"
    )
    with out.block(f"always_ff @(posedge clk) begin : div{j}", "end"):
        with out.block(
            f"if (phase == {phase} && level == 8'd{d.level} && count == 8'd0) begin", None
        ):
            out(f"div{j}_quo <= {shifted};")
            out(f"div{j}_rem <= {w}'d0;")
            out(f"div{j}_den <= {mag_b};")
            out(f"div{j}_neg <= div{j}_a[{w - 1}] ^ div{j}_b[{w - 1}];")
        with out.block(f"end else if (phase == {phase} && level == 8'd{d.level}) begin", "end"):
            rest = f"div{j}_quo[{n - 2}:0], " if n > 1 else ""
            out(f"div{j}_rem <= div{j}_trial[{w}] ? {{div{j}_rem[{w - 2}:0], div{j}_quo[{n - 1}]}}"
                f" : div{j}_trial[{w - 1}:0];")  # fmt: skip
            out(f"div{j}_quo <= {{{rest}!div{j}_trial[{w}]}};")
    out("")


def reset_counters(out: Emitter, host: bool) -> None:
    """What ``rst`` clears in both schedules: the generator, the counters, the error."""
    out("rng <= seed;", "steps <= 64'd0;", "error <= 1'b0;", "error_kind <= 3'd0;")
    out("error_index <= 16'd0;")
    if host:
        out("sampling <= 1'b0;", "halted <= 1'b0;", "sample_steps <= 32'd0;")


def _control(gen: _Gen, out: Emitter, init: list[int]) -> None:
    system, w = gen.system, gen.w
    host = system.host
    x = [f"x_{s}" for s in gen.slot]
    ls, lh = gen.levels("step"), gen.levels("halt")
    cycles = gen.fmt.width + gen.fmt.frac + 1
    first_step = ("STEP_DIV", 1) if ls else ("COMMIT", 0)
    first_halt = ("HALT_DIV", 1) if lh else ("HALT_CHECK", 0)

    def go(state: tuple[str, int]) -> list[str]:
        if not gen.divs:
            return [f"phase <= {state[0]};"]
        return [f"phase <= {state[0]};", f"level <= 8'd{state[1]};", "count <= 8'd0;"]

    def fail(kind: str, index: str) -> list[str]:
        return ["error <= 1'b1;", f"error_kind <= {kind};", f"error_index <= {index};",
                "phase <= IDLE;", "done <= 1'b1;"]  # fmt: skip

    out("// the control: reset, the phases of a step and of a host sample")
    with out.block("always_ff @(posedge clk) begin : control", "end"):
        out("done <= 1'b0;")
        with out.block("if (rst) begin", None):
            for i, r in enumerate(init):
                out(f"{x[i]} <= {_lit(r, w)};")
            reset_counters(out, host is not None)
            out("phase <= IDLE;")
            if gen.divs:
                out("level <= 8'd0;", "count <= 8'd0;")
        with out.block("end else begin", "end"):
            with out.block("case (phase)", "endcase"):
                with out.block("IDLE: begin", "end"):
                    if host is not None:
                        with out.block("if (start && !error) begin", None):
                            out("// restore, then the inputs (a slot both gets its input)")
                            for s in host.restore:
                                out(f"{x[s]} <= {_lit(init[s], w)};")
                            for s in host.inputs:
                                out(f"{x[s]} <= in_{gen.slot[s]};")
                            out("sampling <= 1'b1;", "halted <= 1'b0;", "sample_steps <= 32'd0;")
                            out(*go(first_step))
                        out("end else if (step && !error) begin")
                    else:
                        out("if (step && !error) begin")
                    with out.block():
                        out(*(["sampling <= 1'b0;"] if host is not None else []), *go(first_step))
                    out("end")
                for ph, last, nxt in (("STEP_DIV", ls, "COMMIT"), ("HALT_DIV", lh, "HALT_CHECK")):
                    if not last:
                        continue
                    with out.block(f"{ph}: begin", "end"):
                        with out.block(f"if (count == 8'd{cycles - 1}) begin", None):
                            out("count <= 8'd0;")
                            out(f"if (level == 8'd{last}) phase <= {nxt};")
                            out("else level <= level + 8'd1;")
                        out("end else count <= count + 8'd1;")
                with out.block("COMMIT: begin", "end"):
                    with out.block("if (step_fail) begin", None):
                        out(*fail("step_kind", "step_index"))
                    with out.block("end else begin", "end"):
                        for i in range(len(x)):
                            out(f"{x[i]} <= y_{gen.slot[i]};")
                        out("rng <= rng_next;", "steps <= steps + 64'd1;")
                        if host is None:
                            out("phase <= IDLE;", "done <= 1'b1;")
                        else:
                            out("sample_steps <= sample_steps + 32'd1;")
                            with out.block("if (!sampling) begin", None):
                                out("phase <= IDLE;", "done <= 1'b1;")
                            if host.until is not None:
                                with out.block("end else begin", "end"):
                                    out(*go(first_halt))
                            else:
                                with out.block(
                                    f"end else if (sample_steps + 32'd1 == 32'd{host.max_steps}) "
                                    "begin",
                                    None,
                                ):
                                    out("phase <= IDLE;", "done <= 1'b1;")
                                with out.block("end else begin", "end"):
                                    out(*go(first_step))
                if host is not None and host.until is not None:
                    n = len(system.programs)
                    with out.block("HALT_CHECK: begin", "end"):
                        with out.block("if (halt_kind != 3'd0) begin", None):
                            out(*fail("halt_kind", f"16'd{n + 1}"))
                        with out.block(f"end else if (halt_value != {_lit(0, w)}) begin", None):
                            out("halted <= 1'b1;", "phase <= IDLE;", "done <= 1'b1;")
                        with out.block(
                            f"end else if (sample_steps == 32'd{host.max_steps}) begin", None
                        ):
                            out("phase <= IDLE;", "done <= 1'b1;")
                        with out.block("end else begin", "end"):
                            out(*go(first_step))
                out("default: phase <= IDLE;")


def _tanh_function(gen: _Gen) -> list[str]:
    w = gen.w
    table = fixed.tanh_table(gen.fmt.frac)
    lines = [
        f"// tanh(i / 64) * 2^F rounded (penps.fixed.tanh_table), i = 0 .. {len(table) - 1}",
        f"function automatic logic signed [{w}:0] tanh_table(input logic [9:0] i);",
        "  case (i)",
    ]
    lines += [f"    10'd{i}: tanh_table = {_lit(v, w + 1)};" for i, v in enumerate(table)]
    lines += [
        f"    default: tanh_table = {_lit(table[-1], w + 1)};",
        "  endcase",
        "endfunction",
        "",
    ]
    return lines


def _module(
    gen: _Gen,
    body: list[str],
    sched: Schedule | Any,
    phases: str = "IDLE, STEP_DIV, COMMIT, HALT_DIV, HALT_CHECK",
    notes: Sequence[str] = (),
    registered_outputs: bool = False,
) -> str:
    system, fmt, w = gen.system, gen.fmt, gen.w
    host = system.host
    n = len(system.programs)
    lines = [
        "// Generated by penps; do not edit.",
        f"// source: {comment(system.file)}",
        f"// source sha256: {system.source_hash}",
        f"// penps {__version__}; arithmetic {fmt.name} (docs/semantics.md, Fixed point)",
        f"// schedule: {comment(sched.text(gen.name))}",
        *(notes or [f"// a divider takes {sched.div_cycles} cycles (load + W + F quotient bits)"]),
        "// errors: error_kind 1 division by zero, 4 overflow; error_index 1 + the program",
        f"// (1..{n}), {n + 1} the halting condition; the state is that of the failing",
        "// step's start (the halting condition: its step's end) and stays until rst",
        "",
        f"module {gen.name} (",
        "  input  logic clk,",
        "  input  logic rst,               // synchronous: the initial values, rng = seed",
        "  input  logic [63:0] seed,       // the generator's state at reset",
        "  input  logic step,              // one ENPS step (when idle)",
    ]
    if host is not None:
        lines.append("  input  logic start,             // one host sample (when idle)")
        for s in host.inputs:
            lines.append(f"  input  logic signed [{w - 1}:0] in_{gen.slot[s]},"
                         f"  // {comment(system.slots[s].name)}")  # fmt: skip
        lines.append("  output logic halted,            // the last sample's condition held")
        lines.append("  output logic [31:0] sample_steps, // steps of the last sample")
    for s in gen.outputs:
        lines.append(f"  output logic signed [{w - 1}:0] out_{gen.slot[s]},"
                     f"  // {comment(system.slots[s].name)}")  # fmt: skip
    lines += [
        "  output logic busy,              // a step or a sample is running",
        "  output logic done,              // one cycle: it finished (or failed)",
        "  output logic error,             // a runtime error (sticky until rst)",
        "  output logic [2:0] error_kind,",
        "  output logic [15:0] error_index,",
        "  output logic [63:0] steps       // steps since reset",
        ");",
    ]
    for i, p in enumerate(system.params):
        if i not in gen.used_params:
            continue
        lines.append(
            f"  localparam logic signed [{w - 1}:0] P_{gen.param[i]} = {_lit(gen.params[i], w)};"
            f"  // {comment(p.name)} = {fmt.text(gen.params[i])}"
        )
    lines += [
        f"  typedef enum logic [2:0] {{{phases}}} phase_t;",
        "  phase_t phase;",
        "  logic [63:0] rng;     // splitmix64 state",
    ]
    if gen.divs:
        lines.append("  logic [7:0] level;    // the division level running")
        lines.append("  logic [7:0] count;    // the cycle within it")
    if host is not None:
        lines.append("  logic sampling;       // the step belongs to a host sample")
    lines += ["  " + d for d in gen.decls]
    lines += [
        "",
        "  // splitmix64's output for the state s (already advanced by the increment)",
        "  function automatic logic [63:0] splitmix(input logic [63:0] s);",
        "    logic [63:0] z;",
        f"    z = (s ^ (s >> 30)) * 64'h{SPLITMIX_M1:016x};",
        f"    z = (z ^ (z >> 27)) * 64'h{SPLITMIX_M2:016x};",
        "    splitmix = z ^ (z >> 31);",
        "  endfunction",
        "",
        "  // an index below n: int(u * n), u = (z >> 11) * 2^-53, as the double product does",
        "  // it: p = (z >> 11) * n rounded to 53 significant bits (ties to even), then >> 53",
        "  function automatic logic [15:0] draw_index(input logic [63:0] z, input logic [15:0] n);",
        "    logic [63:0] m;",
        "    logic [69:0] p;",
        "    logic [69:0] keep;",
        "    logic [69:0] rest;",
        "    logic [69:0] half;",
        "    int s;",
        "    m = z >> 11;",
        "    p = 70'(m) * 70'(n);",
        "    s = 0;",
        "    for (int i = 53; i < 70; i++) if (p[i]) s = i - 52;  // bit length - 53",
        "    keep = p >> s;",
        "    rest = p - (keep << s);",
        "    half = (s == 0) ? 70'd0 : 70'd1 << (s - 1);",
        "    if (s != 0 && (rest > half || (rest == half && keep[0]))) keep = keep + 70'd1;",
        "    p = keep << s;",
        "    draw_index = 16'(p >> 53);",
        "  endfunction",
        "",
    ]
    if gen.tanh:
        lines += ["  " + t if t else "" for t in _tanh_function(gen)]
    lines.append("  assign busy = phase != IDLE;")
    for s in gen.outputs:
        if not registered_outputs:
            lines.append(f"  assign out_{gen.slot[s]} = x_{gen.slot[s]};")
    lines.append("")
    lines += ["  " + t if t else "" for t in body]
    lines.append("endmodule")
    return "\n".join(lines) + "\n"


def _testbench(gen: _Gen, sched: Schedule | Any) -> str:
    system, fmt, w = gen.system, gen.fmt, gen.w
    host = system.host
    slots = system.slots
    name = gen.name
    ins = list(host.inputs) if host is not None else []
    shown = (list(host.outputs) or list(range(len(slots)))) if host is not None else []
    out = Emitter(unit="  ")
    out(
        "// Generated by penps; do not edit. The testbench of " + name + ".sv:",
        f"// build: verilator --binary --top-module {name}_tb DIR/*.sv",
        f"// run:   obj_dir/V{name}_tb +steps=N +seed=S"
        + ("  (or +inputs=IN.csv: one host sample per row)" if ins else ""),
        "// prints the trace of `penps run FILE --number " + fmt.name + " ... --csv -`;",
        "// a runtime error: one line on stderr and exit status 1.",
        "",
        f"module {name}_tb;",
    )
    with out.block():
        out('import "DPI-C" function void _exit(input int status);', "")
        out("logic clk = 1'b0;", "bit running = 1'b1;", "logic rst = 1'b1;")
        out("logic step = 1'b0;", "logic [63:0] seed = 64'd0;")
        out("logic busy, done, error;", "logic [2:0] error_kind;", "logic [15:0] error_index;")
        out("logic [63:0] steps;")
        ports = [".clk", ".rst", ".seed", ".step", ".busy", ".done", ".error", ".error_kind",
                 ".error_index", ".steps"]  # fmt: skip
        if host is not None:
            if not ins:  # no inputs: penps run takes --steps only, the sample ports stay idle
                out("/* verilator lint_off UNUSEDSIGNAL */")
            out("logic start = 1'b0;", "logic halted;", "logic [31:0] sample_steps;")
            ports += [".start", ".halted", ".sample_steps"]
            for s in host.inputs:
                out(f"logic signed [{w - 1}:0] in_{gen.slot[s]} = '0;")
                ports.append(f".in_{gen.slot[s]}")
            if not ins:
                out("/* verilator lint_on UNUSEDSIGNAL */")
        for s in gen.outputs:
            out(f"logic signed [{w - 1}:0] out_{gen.slot[s]};")
            ports.append(f".out_{gen.slot[s]}")
        out(f"{name} dut ({', '.join(ports)});", "")
        with out.block("initial begin : clock", "end"):
            out("while (running) #1 clk = ~clk;")
        out("")
        out("longint unsigned busy_cycles = 0;  // +cycles: printed on stderr at the end")
        out("always @(posedge clk) if (!rst && busy) busy_cycles <= busy_cycles + 64'd1;", "")
        _tb_helpers(gen, out)
        for task, cells in (("row", range(len(slots))), ("sample_row", shown)):
            if task == "sample_row" and not ins:
                continue
            with out.block(f"task automatic {task}(input longint unsigned k);", "endtask"):
                out('$write("%0d", k);')
                for i in cells:
                    src = (
                        f"out_{gen.slot[i]}"
                        if i in gen.outputs
                        else gen.probe.get(i, f"dut.x_{gen.slot[i]}")
                    )
                    out(f'$write(",%s", fx({src}));')
                out('$write("\\n");')
            out("")
        # a count: decimal digits, 0 .. 2^64-1
        with out.block("task automatic number(input string s, output logic [63:0] v);", "endtask"):
            out("logic [7:0] c;", "v = 64'd0;")
            out('if (s.len() == 0) die({"not a number: ", s});')
            with out.block("for (int i = 0; i < s.len(); i++) begin", "end"):
                out('if (s[i] < "0" || s[i] > "9") die({"not a number: ", s});')
                out("c = s[i];", "v = v * 64'd10 + {56'd0, c} - 64'd48;")
        out("")
        if ins:
            _tb_inputs(gen, out, ins, shown)
        with out.block("initial begin : run", "end"):
            out("string text;", "logic [63:0] n;", "longint unsigned reset_cycles;")
            out('if ($value$plusargs("seed=%s", text)) number(text, seed);')
            out("repeat (2) @(posedge clk);", "rst = 1'b0;")
            out("@(negedge clk);", "while (busy) @(negedge clk);  // the reset's own cycles")
            out("reset_cycles = busy_cycles;")
            if ins:
                out('if ($value$plusargs("inputs=%s", text)) begin')
                out("  run_inputs(text);")
                out("end else begin")
            with out.block():
                out('if (!$value$plusargs("steps=%s", text)) die("give +steps=N'
                    + (' or +inputs=IN.csv' if ins else '') + '");')  # fmt: skip
                out("number(text, n);")
                header = ",".join(["step"] + [s.name for s in slots])
                out(f'$write("%s\\n", {sv_string(header)});', "row(0);")
                with out.block("for (longint unsigned k = 1; k <= n; k++) begin", "end"):
                    out('if (busy) die("the module is busy when idle was expected");')
                    out("@(negedge clk) step = 1'b1;", "@(negedge clk) step = 1'b0;")
                    out("while (!done) @(negedge clk);")
                    out("if (error) runtime_error();")
                    out("row(k);")
            if ins:
                out("end")
            with out.block('if ($test$plusargs("cycles")) begin', "end"):
                out('$fdisplay(32\'h8000_0002, "cycles: %0d busy cycles in %0d steps", '
                    "busy_cycles - reset_cycles, steps);")  # fmt: skip
            out("running = 1'b0;")
    out("endmodule")
    return "\n".join(out.lines) + "\n"


def _tb_helpers(gen: _Gen, out: Emitter) -> None:
    """The testbench's exact decimal printing and its runtime-error report."""
    system, w, f = gen.system, gen.w, gen.fmt.frac
    n = len(system.programs)
    name = gen.name
    # exact decimal of a raw value
    with out.block(
        f"function automatic string fx(input logic signed [{w - 1}:0] r);", "endfunction"
    ):
        out(f"logic [{w - 1}:0] a;", "string s;")
        if f:
            out(f"logic [{f + 3}:0] rest;")
        out(f"a = r < 0 ? {w}'(-r) : {w}'(r);")
        out('s = "";', 'if (r < 0) s = "-";', f's = {{s, $sformatf("%0d", a >> {f})}};')
        if f:
            out(f"rest = {f + 4}'(a[{f - 1}:0]);")
            with out.block("if (rest != 0) begin", "end"):
                out('s = {s, "."};')
                with out.block("while (rest != 0) begin", "end"):
                    out(f"rest = rest * {f + 4}'d10;")
                    out(f's = {{s, $sformatf("%0d", rest >> {f})}};')
                    out(f"rest = rest & {f + 4}'d{(1 << f) - 1};")
        out("return s;")
    out("")
    with out.block("task automatic die(input string msg);", "endtask"):
        out("$fflush();", '$fdisplay(32\'h8000_0002, "%s", msg);', "$fflush();", "_exit(1);")
    out("")
    with out.block("task automatic runtime_error();", "endtask"):
        out("string what;", "string where;", "string kind;")
        with out.block("case (error_index)", "endcase"):
            for p in system.programs:
                out(f"16'd{p.index + 1}: begin where = "
                    f"{sv_string(f'{p.span}: ')}; what = {sv_string(f'program `{p.label}`')};"
                    " end")  # fmt: skip
            out(f"16'd{n + 1}: begin where = {sv_string(system.file + ': ')}; "
                'what = "the halting condition"; end')  # fmt: skip
            out('default: begin where = ""; what = "?"; end')
        out('kind = "overflow";', 'if (error_kind == 3\'d1) kind = "division by zero";')
        out(
            f'die($sformatf("%sruntime error: %s in %s at step %0d (fixed point, {name}.sv)",'
            " where, kind, what,"
            f" steps + ((error_index <= 16'd{n}) ? 64'd1 : 64'd0)));"
        )
    out("")


def _tb_inputs(gen: _Gen, out: Emitter, ins: list[int], shown: list[int]) -> None:
    """The task that reads an inputs CSV (as ``penps run --inputs``: columns by name, blank
    lines skipped) and runs one sample per row."""
    fmt, w = gen.fmt, gen.w
    slots = gen.system.slots
    host = gen.system.host
    n = len(gen.system.programs)
    with out.block("function automatic string trim(input string s);", "endfunction"):
        out("int a;", "int b;", "a = 0;", "b = s.len() - 1;")
        out('while (a <= b && (s[a] == " " || s[a] == "\\t")) a++;')
        out('while (b >= a && (s[b] == " " || s[b] == "\\t" || s[b] == "\\n" || '
            's[b] == "\\r")) b--;')  # fmt: skip
        out('if (a > b) return "";')
        out("s = s.substr(a, b);")
        out('if (s.len() >= 2 && s[0] == "\\"" && s[s.len() - 1] == "\\"")'
            " s = s.substr(1, s.len() - 2);")  # fmt: skip
        out("return s;")
    out("")
    with out.block("task automatic split(input string s, output string cells[$]);", "endtask"):
        out("int from;", "cells.delete();", "from = 0;")
        with out.block("for (int i = 0; i <= s.len(); i++) begin", "end"):
            with out.block('if (i == s.len() || s[i] == ",") begin', "end"):
                out('cells.push_back(trim(i > from ? s.substr(from, i - 1) : ""));')
                out("from = i + 1;")
    out("")
    with out.block(
        f"function automatic logic signed [{w - 1}:0] to_raw(input real v, output bit ok);",
        "endfunction",
    ):
        out("real x;", "real t;", "longint r;")
        out(f"x = v * {float(fmt.one)!r};", "ok = 1'b0;")
        out(f"if (x != x || x < {float(fmt.lo) - 2.0!r} || x > {float(fmt.hi) + 2.0!r}) return '0;")
        out("t = $floor(x);", "r = longint'(t);")
        out("if (x - t > 0.5 || (x - t == 0.5 && r[0])) r = r + 64'sd1;  // ties to even")
        out(f"if (r < {_lit(fmt.lo, 64)} || r > {_lit(fmt.hi, 64)}) return '0;")
        out("ok = 1'b1;", f"return {w}'(r);")
    out("")
    names = [slots[i].name for i in ins]
    with out.block("task automatic run_inputs(input string path);", "endtask"):
        out("int fd;", "int lineno;", "string line;", "string cells[$];", "string header[$];")
        out(f"int col[{len(ins)}];", "real v;", "bit ok;", "string junk;", "longint unsigned k;")
        out("int rows;")
        out("real values[$];  // every row's inputs, read before the first sample",
            "string texts[$];")  # fmt: skip
        out(f"logic signed [{w - 1}:0] raw;")
        out('fd = $fopen(path, "r");')
        out('if (fd == 0) die({path, ": cannot open it"});')
        out('line = "";', 'if ($fgets(line, fd) == 0) die({path, ":1: no header"});')
        out("if (line.len() >= 3 && line[0] == 8'hEF && line[1] == 8'hBB && line[2] == 8'hBF)"
            " line = line.substr(3, line.len() - 1);")  # fmt: skip
        out("split(line, header);")
        for j, nm in enumerate(names):
            out(f"col[{j}] = -1;")
            with out.block("for (int c = 0; c < header.size(); c++) begin", "end"):
                out(f"if (header[c] == {sv_string(nm)}) col[{j}] = c;")
            out(f"if (col[{j}] < 0) die({{path, {sv_string(f':1: no column `{nm}`')}}});")
        with out.block("for (int c = 0; c < header.size(); c++) begin", "end"):
            known = " || ".join(f"header[c] == {sv_string(nm)}" for nm in names)
            out(f'if (!({known})) die({{path, ":1: column `", header[c], "` is not an input"}});')
        out("lineno = 1;")
        with out.block("while (!$feof(fd)) begin", "end"):
            out('line = "";', "if ($fgets(line, fd) == 0) break;", "lineno++;")
            out('if (trim(line) == "") continue;', "split(line, cells);")
            out("if (cells.size() != header.size()) "
                'die($sformatf("%s:%0d: %0d values, the header has %0d", path, lineno, '
                "cells.size(), header.size()));")  # fmt: skip
            for j in range(len(ins)):
                out(f'if ($sscanf(cells[col[{j}]], "%f%s", v, junk) != 1) '
                    f'die($sformatf("%s:%0d: `%s` in column `%s` is not a number", path, lineno, '
                    f"cells[col[{j}]], {sv_string(names[j])}));")  # fmt: skip
                out("values.push_back(v);", f"texts.push_back(cells[col[{j}]]);")
        out("$fclose(fd);")
        header = ",".join(["step"] + [slots[i].name for i in shown])
        out(f'$write("%s\\n", {sv_string(header)});', "sample_row(0);")
        out(f"rows = values.size() / {len(ins)};")
        with out.block("for (int r = 0; r < rows; r++) begin", "end"):
            out("k = longint'(r) + 64'd1;")
            for j, s in enumerate(ins):
                out(f"v = values[r * {len(ins)} + {j}];", f"junk = texts[r * {len(ins)} + {j}];")
                out("raw = to_raw(v, ok);")
                out(
                    f'if (!ok) die($sformatf("runtime error: the input {comment(names[j])} = %s '
                    f'is outside {fmt.range_text()} at sample %0d", junk, k));'
                )
                out(f"in_{gen.slot[s]} = raw;")
            out('if (busy) die("the module is busy when idle was expected");')
            out("@(negedge clk) start = 1'b1;", "@(negedge clk) start = 1'b0;")
            out("while (!done) @(negedge clk);")
            out("if (error) runtime_error();")
            assert host is not None
            if host.until is None:
                out(
                    f"if (sample_steps != 32'd{host.max_steps} || halted) die($sformatf(\"a "
                    f'sample ran %0d steps, not {host.max_steps}", sample_steps));'
                )
            else:
                out(
                    f"if (!halted && sample_steps != 32'd{host.max_steps}) die($sformatf(\"a "
                    f'sample stopped after %0d steps, neither halted nor at {host.max_steps}", '
                    "sample_steps));"
                )
            out("sample_row(k);")
    del n
    out("")


def _readme(gen: _Gen, sched: Schedule | Any) -> str:
    name = gen.name
    host = gen.system.host
    lines = [
        f"{name}: SystemVerilog generated by penps {__version__} from {gen.system.file}",
        f"arithmetic {gen.fmt.name}; {sched.text(name)}",
        "",
        f"{name}.sv      the module (synthesizable; docs/hardware.md describes its ports)",
        f"{name}_tb.sv   its testbench: prints the trace of penps run ... --csv -",
        "",
        "Build and run (Verilator 5, from the folder that holds these files):",
        f"  verilator --binary --top-module {name}_tb {name}.sv {name}_tb.sv",
        f"  obj_dir/V{name}_tb +steps=N +seed=S",
    ]
    if host is not None and host.inputs:
        lines.append(f"  obj_dir/V{name}_tb +inputs=IN.csv +seed=S    (one host sample per row)")
    lines += [
        "",
        "The same trace from the interpreter:",
        f"  penps run {gen.system.file} --number {gen.fmt.name} --steps N --seed S --csv -",
        "",
        "Lint and synthesis figures:",
        f"  verilator --lint-only -Wall {name}.sv",
        f"  penps bench-hw {gen.system.file} --number {gen.fmt.name}"
        + (" --schedule serial" if hasattr(sched, "ops") else ""),
    ]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- the target


def write(files: VFiles, folder: str, force: bool = False) -> list[str]:
    """The files written into ``folder`` as one set (as :func:`penps.codegen.c.write`)."""
    from .c import write as write_set

    return write_set(cast(Any, files), folder, force)


def _emit(model: Any, options: EmitOptions) -> VFiles:
    number = fixed.parse_number(options.number)
    if number is None:
        raise Unsupported("--emit verilog needs --number fixed:W.F (it generates fixed point)")
    return generate(model.ir, number, params=model.params)


#: ``--emit verilog --number fixed:W.F -o DIR``: the module, its testbench and a README.
TARGET = Target("verilog", _emit, write=write, files=("NAME.sv", "NAME_tb.sv", "README.txt"))
