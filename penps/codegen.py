"""Code generation: IR -> the text of a plain Python module of numba-jitted kernels.

The module implements the compiled-kernel contract (see ``docs/semantics.md``):
``init(buf)``, ``step(buf, ibuf, n)`` and ``sample(buf, ibuf, inputs, outputs)``, each
``@numba.njit`` with an explicit signature and ``cache=True``. The code is straight-line:
one block per program, the same floating-point operations in the same order as the
reference interpreter (:mod:`penps.interp`), so traces agree bit for bit.

Safety: nothing from a model reaches the text except
- slot and parameter names that match ``[A-Za-z_][A-Za-z0-9_]{0,39}`` (prefixed, so no
  keyword or builtin can be shadowed; other names become ``SLOT_<i>`` / ``PARAM_<i>``),
- numbers, printed by ``repr(float)``,
- comments, reduced to printable ASCII (so a comment can never end its line early).
Operators and functions come from fixed tables; anything else is refused.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Callable

from . import __version__, ir
from .interp import (
    DIVISION_KIND,
    DOMAIN_KIND,
    IB_ERROR,
    IB_ERROR_KIND,
    IB_ERROR_STEP,
    IB_HALT_MODE,
    IB_HALTED,
    IB_LAST_STEPS,
    IB_RNG,
    IB_STEPS,
    NONFINITE_KIND,
    SPLITMIX_GAMMA,
    SPLITMIX_M1,
    SPLITMIX_M2,
    Layout,
    params_read,
)
from .lower import expr_text

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,39}")

_COMPARE = {"<": "<", "<=": "<=", ">": ">", ">=": ">=", "==": "==", "!=": "!="}
_ARITH = {"+": "+", "-": "-", "*": "*"}

# Functions that are a plain call of a numba-supported math function (no domain check).
_PLAIN: dict[str, Callable[[str], str]] = {
    "sin": lambda a: f"math.sin({a})",
    "cos": lambda a: f"math.cos({a})",
    "tan": lambda a: f"math.tan({a})",
    "atan": lambda a: f"math.atan({a})",
    "sinh": lambda a: f"math.sinh({a})",
    "cosh": lambda a: f"math.cosh({a})",
    "tanh": lambda a: f"math.tanh({a})",
    "exp": lambda a: f"math.exp({a})",
    "abs": lambda a: f"abs({a})",
    "floor": lambda a: f"np.floor({a})",
    "ceil": lambda a: f"np.ceil({a})",
    "acot": lambda a: f"(_HALF_PI - math.atan({a}))",
    "sind": lambda a: f"math.sin(({a}) * _DEG)",
    "cosd": lambda a: f"math.cos(({a}) * _DEG)",
    "tand": lambda a: f"math.tan(({a}) * _DEG)",
    "atand": lambda a: f"(math.atan({a}) / _DEG)",
    "acotd": lambda a: f"((_HALF_PI - math.atan({a})) / _DEG)",
}

# Functions with a domain: (check on the argument temp t -> condition that is an error,
# the value given t). The conditions mirror penps.functions exactly.
_CHECKED: dict[str, tuple[str, Callable[[str], str]]] = {
    "log": ("{t} <= 0.0", lambda t: f"math.log({t})"),
    "log10": ("{t} <= 0.0", lambda t: f"math.log10({t})"),
    "log2": ("{t} <= 0.0", lambda t: f"math.log2({t})"),
    "sqrt": ("{t} < 0.0", lambda t: f"math.sqrt({t})"),
    "asin": ("not ({t} >= -1.0 and {t} <= 1.0)", lambda t: f"math.asin({t})"),
    "acos": ("not ({t} >= -1.0 and {t} <= 1.0)", lambda t: f"math.acos({t})"),
    "asind": ("not ({t} >= -1.0 and {t} <= 1.0)", lambda t: f"(math.asin({t}) / _DEG)"),
    "acosd": ("not ({t} >= -1.0 and {t} <= 1.0)", lambda t: f"(math.acos({t}) / _DEG)"),
}


def safe_comment(text: str, limit: int = 160) -> str:
    """Text reduced to printable ASCII, fit to follow ``#`` on one line."""
    out = "".join(c if " " <= c <= "~" else "?" for c in text)
    return out if len(out) <= limit else out[: limit - 3] + "..."


def literal(v: float) -> str:
    """A float as Python source (parenthesised when negative)."""
    v = float(v)
    if math.isnan(v):
        return "math.nan"
    if math.isinf(v):
        return "math.inf" if v > 0 else "(-math.inf)"
    text = repr(v)
    if not re.fullmatch(r"-?[0-9.e+\-]+", text):  # repr(float) never yields anything else
        raise ValueError(f"unexpected float text {text!r}")
    return f"({text})" if text.startswith("-") else text


def constant_names(system: ir.IRSystem) -> tuple[list[str], list[str]]:
    """The module-level names of slot indices and parameter indices, validated."""
    used: set[str] = set()

    def pick(prefix: str, fallback: str, name: str, i: int) -> str:
        cand = f"{prefix}{name}" if _IDENT.fullmatch(name) else ""
        if not cand or cand in used:
            cand = f"{fallback}{i}"
        used.add(cand)
        return cand

    slots = [pick("X_", "SLOT_", s.name, s.index) for s in system.slots]
    params = [pick("P_", "PARAM_", p.name, p.index) for p in system.params]
    return slots, params


class _Block:
    """Straight-line code for one expression: temporaries and the domain checks it needs.

    Checks are collected, not branched on: the caller folds them into one error code
    (``max(cond_i * code_i)``, the first failing check in evaluation order wins), which
    keeps the generated functions free of branches that numba would otherwise have to
    put into SSA form (the cost of compiling grows with branches times reassigned names).
    """

    def __init__(self, gen: _Gen, indent: int, local: bool = False):
        self.gen = gen
        self.indent = indent
        self.local = local  # read slots and parameters from the step's locals s<i>, p<i>
        self.lines: list[str] = []
        self.checks: list[tuple[str, int]] = []  # (boolean expression, kind), in order

    def add(self, line: str, extra: int = 0) -> None:
        self.lines.append("    " * (self.indent + extra) + line)

    def temp(self, value: str) -> str:
        name = self.gen.fresh()
        self.add(f"{name} = {value}")
        return name

    def check(self, condition: str, kind: int) -> None:
        if self.gen.checked:
            self.checks.append((condition, kind))

    def error_test(self, var: str) -> tuple[list[str], str, str] | None:
        """How to test for an error: (statements, condition, kind), or None (no checks).

        One check is tested directly; several are folded into ``var``, an int that is 0
        or 4 * rank + kind of the first failing check (``max(cond_i * code_i)``).
        """
        if not self.checks:
            return None
        if len(self.checks) == 1:
            cond, kind = self.checks[0]
            return [], cond, str(kind)
        n = len(self.checks)
        terms = [f"({c}) * {4 * (n - i) + k}" for i, (c, k) in enumerate(self.checks)]
        return [f"{var} = max({', '.join(terms)})"], f"{var} != 0", f"{var} % 4"

    def expr(self, e: ir.IExpr) -> str:
        """Emit the statements an expression needs; return its value as an expression."""
        g = self.gen
        if isinstance(e, ir.Const):
            return literal(e.value)
        if isinstance(e, ir.Ref):
            return f"s{e.slot}" if self.local else f"buf[{g.slot_names[e.slot]}]"
        if isinstance(e, ir.ParamRef):
            return f"p{e.index}" if self.local else f"buf[{g.param_names[e.index]}]"
        if isinstance(e, ir.Neg):
            return f"(-{self.expr(e.operand)})"
        if isinstance(e, ir.Bin):
            return self._binary(e)
        if isinstance(e, ir.Fn):
            return self._call(e)
        raise TypeError(f"not an IR expression: {e!r}")

    def _binary(self, e: ir.Bin) -> str:
        a = self.expr(e.left)
        b = self.expr(e.right)
        op = e.op
        if op in _ARITH:
            return f"({a} {_ARITH[op]} {b})"
        if op in _COMPARE:
            return f"np.float64({a} {_COMPARE[op]} {b})"
        if op == "/":
            if not self.gen.checked:
                return f"({a} / {b})"
            ta = self.temp(a)
            tb = self.temp(b)
            self.check(f"{tb} == 0.0", DIVISION_KIND)
            return f"({ta} / {tb})"
        if op == "^":
            if not self.gen.checked:
                return f"({a} ** {b})"
            ta = self.temp(a)
            tb = self.temp(b)
            self.check(f"({ta} == 0.0) & ({tb} < 0.0)", DIVISION_KIND)
            self.check(f"({ta} < 0.0) & ({tb} != np.floor({tb}))", DOMAIN_KIND)
            return f"({ta} ** {tb})"
        raise ValueError(f"unknown operator {op!r}")

    def _call(self, e: ir.Fn) -> str:
        name = e.func
        args = [self.expr(a) for a in e.args]
        if name in ("min", "max"):
            if len(args) < 2:
                raise ValueError(f"{name} needs two or more arguments")
            # numba's min/max fold left to right with `<` / `>` and keep the first of
            # equals, exactly as penps.functions does (nan included)
            return f"{name}({', '.join(args)})"
        if name == "sgn":
            t = self.temp(args[0])
            return f"(np.float64({t} > 0.0) - np.float64({t} < 0.0))"
        if name == "atan2":
            self._arity(name, args, 2)
            return f"math.atan2({args[0]}, {args[1]})"
        if name == "atan2d":
            self._arity(name, args, 2)
            return f"(math.atan2({args[0]}, {args[1]}) / _DEG)"
        self._arity(name, args, 1)
        if name in _PLAIN:
            return _PLAIN[name](args[0])
        if name in ("cot", "cotd"):
            arg = args[0] if name == "cot" else f"({args[0]}) * _DEG"
            if not self.gen.checked:
                return f"(1.0 / math.tan({arg}))"
            t = self.temp(f"math.tan({arg})")
            self.check(f"{t} == 0.0", DOMAIN_KIND)
            return f"(1.0 / {t})"
        if name in _CHECKED:
            cond, value = _CHECKED[name]
            if not self.gen.checked:
                return value(args[0])
            t = self.temp(args[0])
            self.check(cond.format(t=t), DOMAIN_KIND)
            return value(t)
        raise ValueError(f"unknown function {name!r}")

    @staticmethod
    def _arity(name: str, args: list[str], n: int) -> None:
        if len(args) != n:
            raise ValueError(f"{name} takes {n} argument(s), got {len(args)}")


class _Gen:
    def __init__(self, system: ir.IRSystem, checked: bool):
        self.system = system
        self.checked = checked
        self.slot_names, self.param_names = constant_names(system)
        self.counter = 0

    def fresh(self) -> str:
        self.counter += 1
        return f"t{self.counter}"

    def value(
        self, e: ir.IExpr, indent: int, target: str, code_var: str, local: bool = False
    ) -> tuple[list[str], tuple[list[str], str, str] | None]:
        """Lines computing ``target = e`` and the error test (see ``_Block.error_test``).

        The finiteness of the value is the last check, as in the interpreter.
        """
        b = _Block(self, indent, local)
        text = b.expr(e)
        b.add(f"{target} = {text}")
        b.check(f"not math.isfinite({target})", NONFINITE_KIND)
        return b.lines, b.error_test(code_var)


def generate(system: ir.IRSystem, ieee: bool = False) -> str:
    """The generated module's text (deterministic for a given IR and mode)."""
    gen = _Gen(system, checked=not ieee)
    lay = Layout.of(system)
    out: list[str] = []
    w = out.append
    import numba  # only for the version in the header

    w("# Generated by penps; do not edit (regenerate with `penps compile --emit python`).")
    w(f"# source: {safe_comment(system.file)}")
    w(f"# source sha256: {system.source_hash}")
    w(f"# system: {safe_comment(system.name)}")
    py = ".".join(str(v) for v in sys.version_info[:3])
    w(f"# penps {__version__}, numba {numba.__version__}, python {py}")
    w(f"# arithmetic: {'ieee (inf/nan propagate)' if ieee else 'checked (runtime errors)'}")
    w('"""Compiled ENPS kernels: init(buf), step(buf, ibuf, n), sample(buf, ibuf, in, out)."""')
    w("")
    w("import math")
    w("")
    w("import numba")
    w("import numpy as np")
    w("")
    w(f"N_SLOTS = {lay.n_slots}")
    w(f"N_PARAMS = {lay.n_params}")
    w(f"N_PROGRAMS = {lay.n_programs}")
    w(f"X0 = {lay.x0_offset}  # buf[X0 + i]: initial value of slot i")
    w(f"PARAMS = {lay.param_offset}")
    w(f"WORK = {lay.work_offset}  # buf[WORK + p]: last production value of program p")
    w(f"BUF_LEN = {lay.buf_len}")
    w("")
    w("# state slots: buf[X_<name>]")
    for s, cname in zip(system.slots, gen.slot_names, strict=True):
        w(f"{cname} = {s.index}  # {s.kind} {safe_comment(s.name, 60)}")
    if system.params:
        w("# parameters: buf[P_<name>]")
    for p, cname in zip(system.params, gen.param_names, strict=True):
        w(f"{cname} = {lay.param_offset + p.index}  # default {literal(p.default)}")
    w("")
    w(f"_GAMMA = np.uint64({SPLITMIX_GAMMA:#x})")
    w(f"_M1 = np.uint64({SPLITMIX_M1:#x})")
    w(f"_M2 = np.uint64({SPLITMIX_M2:#x})")
    w("_S11 = np.uint64(11)")
    w("_S27 = np.uint64(27)")
    w("_S30 = np.uint64(30)")
    w("_S31 = np.uint64(31)")
    w("_ONE = np.uint64(1)")
    w("_TWO_M53 = 2.0**-53")
    w("_DEG = math.pi / 180.0")
    w("_HALF_PI = math.pi / 2.0")
    w("")
    w("_INIT_SIG = numba.int64(numba.float64[::1])")
    w("_STEP_SIG = numba.int64(numba.float64[::1], numba.uint64[::1], numba.int64)")
    w("_FAIL_SIG = numba.int64(numba.uint64[::1], numba.int64, numba.int64, numba.int64)")
    w(
        "_SAMPLE_SIG = numba.int64(\n"
        "    numba.float64[::1], numba.uint64[::1], numba.float64[::1], numba.float64[::1]\n"
        ")"
    )
    w("")
    w("")
    out += _fail_helper()
    w("")
    w("")
    out += _init(gen)
    w("")
    w("")
    out += _step(gen)
    w("")
    w("")
    out += _sample(gen)
    return "\n".join(out) + "\n"


def _decorator(sig: str) -> str:
    return f'@numba.njit({sig}, cache=True, error_model="numpy", nogil=True)'


def _fail_helper() -> list[str]:
    return [
        _decorator("_FAIL_SIG"),
        "def _fail(ibuf, which, kind, offset):",
        '    """Record a runtime error: ibuf[1] = which, [2] = the step, [3] = kind; 1."""',
        f"    ibuf[{IB_ERROR}] = which",
        f"    ibuf[{IB_ERROR_STEP}] = ibuf[{IB_STEPS}] + np.uint64(offset)",
        f"    ibuf[{IB_ERROR_KIND}] = kind",
        "    return 1",
    ]


def _init(gen: _Gen) -> list[str]:
    system = gen.system
    lines = [_decorator("_INIT_SIG"), "def init(buf):"]
    lines.append('    """Compute the initial values buf[X0:X0+N_SLOTS] from the parameters."""')
    for i, (e, cname) in enumerate(zip(system.init, gen.slot_names, strict=True)):
        if isinstance(e, ir.Const) and math.isfinite(e.value):
            lines.append(f"    buf[X0 + {cname}] = {literal(e.value)}")
            continue
        body, test = gen.value(e, 1, f"v{i}", f"e{i}")
        lines += body
        lines.append(f"    buf[X0 + {cname}] = v{i}")
        if test is not None:
            pre, cond, _ = test
            lines += [f"    {line}" for line in pre]
            lines.append(f"    if {cond}:")
            lines.append("        return 1")
    lines.append("    return 0")
    return lines


def _step(gen: _Gen) -> list[str]:
    system = gen.system
    sn = gen.slot_names
    progs = system.programs
    lines = [_decorator("_STEP_SIG"), "def step(buf, ibuf, n):"]
    lines.append('    """Run n steps; 0, or 1 on a runtime error (state as at its start)."""')

    def top(text: str) -> None:
        lines.append("    " + text)

    def add(text: str, depth: int = 0) -> None:
        lines.append("    " * (2 + depth) + text)

    def fail(kind: str, program: int, offset: int, depth: int) -> None:
        # a failing program has changed nothing of the state, the RNG or the counter yet;
        # the step of the error is ibuf[4] + offset
        add(f"return _fail(ibuf, {program + 1}, {kind}, {offset})", depth)

    host = system.host
    until = host.until if host is not None else None
    if until is not None:
        # a sample sets the halt mode: stop after the first step at whose end the halting
        # condition holds, so that a whole sample is one call
        top(f"halt = ibuf[{IB_HALT_MODE}] != 0")
    # The start-of-step values that programs read are loaded once per step into s<i>
    # (parameters once per call into p<i>): fewer array accesses for numba to lower.
    read_slots: set[int] = set()
    read_params: set[int] = set()
    for prg in progs:
        read_slots.update(prg.reads)
        read_params.update(params_read(prg.production))
        if prg.enzyme is not None and prg.reads:
            read_slots.add(prg.enzyme)
    for i in sorted(read_params):
        top(f"p{i} = buf[{gen.param_names[i]}]")
    top("for _ in range(n):")
    for i in sorted(read_slots):
        add(f"s{i} = buf[{sn[i]}]")
    # 1. choose (on start-of-step values; every name is assigned once per step)
    always: set[int] = set()
    rng = f"ibuf[{IB_RNG}]"
    draws = 0
    for m in system.membranes:
        if not m.programs:
            continue
        add(f"# membrane {safe_comment(m.name, 60)}: {m.mode}")
        chosen: dict[int, str] = {}
        if m.mode == ir.RANDOM:
            k = len(m.programs)
            r = f"r{m.index}"
            q = f"q{draws}"
            draws += 1
            add(f"{q} = {rng} + _GAMMA  # splitmix64")
            add(f"za{m.index} = ({q} ^ ({q} >> _S30)) * _M1")
            add(f"zb{m.index} = (za{m.index} ^ (za{m.index} >> _S27)) * _M2")
            add(f"zc{m.index} = zb{m.index} ^ (zb{m.index} >> _S31)")
            add(f"{r} = int(np.float64(zc{m.index} >> _S11) * _TWO_M53 * {literal(float(k))})")
            rng = q
            for j, pi in enumerate(m.programs):
                chosen[pi] = f"({r} == {j})"
        for pi in m.programs:
            p = progs[pi]
            cond = chosen.get(pi, "")
            if p.enzyme is not None and p.reads:
                reads = [f"s{r}" for r in p.reads]
                low = reads[0] if len(reads) == 1 else f"min({', '.join(reads)})"
                gate = f"(s{p.enzyme} > {low})"
                cond = f"{cond} & {gate}" if cond else gate
            if cond:
                add(f"a{pi} = {cond}")
            else:
                always.add(pi)
    # 2. produce, in program order; the first failing check stops the step
    for p in progs:
        where = f"{p.label} at {p.span}"
        gate = "" if p.enzyme is None else f" [{system.slots[p.enzyme].name} ->]"
        rep = " + ".join(f"{wt!r}|{system.slots[s].name}" for s, wt in p.repartition)
        add(f"# {safe_comment(where, 100)}")
        add(f"#   {safe_comment(expr_text(p.production, system) + gate + ' ' + rep)}")
        depth = 0
        if p.index not in always:
            add(f"f{p.index} = 0.0")
            add(f"if a{p.index}:")
            depth = 1
        body, test = gen.value(p.production, 2 + depth, f"f{p.index}", f"e{p.index}", True)
        lines.extend(body)
        if test is not None:
            pre, cond, kind = test
            for line in pre:
                add(line, depth)
            add(f"if {cond}:", depth)
            fail(kind, p.index, 1, depth + 1)
    # 3. consume: each slot read by an applied program, once (grouped by who reads it)
    readers: dict[int, list[int]] = {}
    for p in progs:
        for rslot in p.reads:
            readers.setdefault(rslot, []).append(p.index)
    groups: dict[str, list[int]] = {}
    for rslot in sorted(readers):
        who = readers[rslot]
        key = "" if any(pi in always for pi in who) else " | ".join(f"a{pi}" for pi in who)
        groups.setdefault(key, []).append(rslot)
    if groups:
        add("# consume")
    for key, slots in groups.items():
        depth = 0
        if key:
            add(f"if {key}:")
            depth = 1
        for rslot in slots:
            add(f"buf[{sn[rslot]}] = 0.0", depth)
    # 4. distribute, in program order
    if progs:
        add("# distribute")
    for p in progs:
        depth = 0
        if p.index not in always:
            add(f"if a{p.index}:")
            depth = 1
        add(f"buf[WORK + {p.index}] = f{p.index}", depth)
        for target, wt in p.repartition:
            add(f"buf[{sn[target]}] += {literal(wt)} * f{p.index}", depth)
    if rng != f"ibuf[{IB_RNG}]":
        add(f"ibuf[{IB_RNG}] = {rng}")
    add(f"ibuf[{IB_STEPS}] += _ONE")
    if until is not None:
        add(f"# halting condition: {safe_comment(expr_text(until, system), 100)}")
        add("if halt:")
        body, test = gen.value(until, 3, "h", "eh")
        lines.extend(body)
        if test is not None:
            pre, cond, kind = test
            for line in pre:
                add(line, 1)
            add(f"if {cond}:", 1)
            fail(kind, len(progs), 0, 2)  # the step completed: the state stays after it
        add(f"buf[WORK + {len(progs)}] = h", 1)
        add("if h != 0.0:", 1)
        add(f"ibuf[{IB_HALTED}] = 1", 2)
        add("return 0", 2)
    top("return 0")
    return lines


def _sample(gen: _Gen) -> list[str]:
    system = gen.system
    sn = gen.slot_names
    host = system.host
    lines = [_decorator("_SAMPLE_SIG"), "def sample(buf, ibuf, inputs, outputs):"]
    lines.append('    """One host sample; the number of steps run, or -1 on a runtime error."""')

    def add(text: str, depth: int = 0) -> None:
        lines.append("    " * (1 + depth) + text)

    add(f"ibuf[{IB_LAST_STEPS}] = 0")
    add(f"ibuf[{IB_HALTED}] = 0")
    add(f"s0 = ibuf[{IB_STEPS}]")
    if host is None:
        add("if step(buf, ibuf, 1) != 0:")
        add(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - s0", 1)
        add("return -1", 1)
        add(f"ibuf[{IB_LAST_STEPS}] = 1")
        add("return 1")
        return lines
    if host.restore:
        add("# restore")
    for s in host.restore:
        add(f"buf[{sn[s]}] = buf[X0 + {sn[s]}]")
    if host.inputs:
        add("# inputs")
    for i, s in enumerate(host.inputs):
        add(f"buf[{sn[s]}] = inputs[{i}]")
    if host.until is None:
        add(f"k = {host.max_steps}")
        add("if step(buf, ibuf, k) != 0:")
        add(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - s0", 1)
        add("return -1", 1)
    else:
        cond = safe_comment(expr_text(host.until, system), 100)
        add(f"# run until {cond}, at most {host.max_steps} steps (the step checks it)")
        add(f"ibuf[{IB_HALT_MODE}] = 1")
        add(f"r = step(buf, ibuf, {host.max_steps})")
        add(f"ibuf[{IB_HALT_MODE}] = 0")
        add(f"k = ibuf[{IB_STEPS}] - s0")
        add("if r != 0:")
        add(f"ibuf[{IB_LAST_STEPS}] = k", 1)
        add("return -1", 1)
    add(f"ibuf[{IB_LAST_STEPS}] = k")
    if host.outputs:
        add("# outputs")
    for j, s in enumerate(host.outputs):
        add(f"outputs[{j}] = buf[{sn[s]}]")
    add("return k")
    return lines
