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
    """Lines of code at one indentation level, with fresh temporaries."""

    def __init__(
        self, gen: _Gen, indent: int, fail: Callable[[int], list[str]], local: bool = False
    ):
        self.gen = gen
        self.indent = indent
        self.fail = fail
        self.local = local  # read slots and parameters from locals instead of buf
        self.lines: list[str] = []

    def add(self, line: str, extra: int = 0) -> None:
        self.lines.append("    " * (self.indent + extra) + line)

    def temp(self, value: str) -> str:
        name = self.gen.fresh()
        self.add(f"{name} = {value}")
        return name

    def check(self, condition: str, kind: int) -> None:
        """Emit ``if condition: <fail>`` (only in checked mode)."""
        self.add(f"if {condition}:")
        for line in self.fail(kind):
            self.add(line, 1)

    def expr(self, e: ir.IExpr) -> str:
        """Emit the statements an expression needs; return its value as an expression."""
        g = self.gen
        if isinstance(e, ir.Const):
            return literal(e.value)
        if isinstance(e, ir.Ref):
            if self.local:
                return g.slot_local(e.slot)
            return f"buf[{g.slot_names[e.slot]}]"
        if isinstance(e, ir.ParamRef):
            if self.local:
                return g.param_local(e.index)
            return f"buf[{g.param_names[e.index]}]"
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
            return f"(1.0 if {a} {_COMPARE[op]} {b} else 0.0)"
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
            self.check(f"{ta} == 0.0 and {tb} < 0.0", DIVISION_KIND)
            self.check(f"{ta} < 0.0 and {tb} != np.floor({tb})", DOMAIN_KIND)
            return f"({ta} ** {tb})"
        raise ValueError(f"unknown operator {op!r}")

    def _call(self, e: ir.Fn) -> str:
        name = e.func
        args = [self.expr(a) for a in e.args]
        if name in ("min", "max"):
            if len(args) < 2:
                raise ValueError(f"{name} needs two or more arguments")
            # left to right, keeping the first of equals: as penps.functions does
            temps = [self.temp(a) for a in args]
            acc = temps[0]
            cmp = "<" if name == "min" else ">"
            for t in temps[1:]:
                self.add(f"if {t} {cmp} {acc}:")
                self.add(f"{acc} = {t}", 1)
            return acc
        if name == "sgn":
            t = self.temp(args[0])
            return f"(1.0 if {t} > 0.0 else (-1.0 if {t} < 0.0 else 0.0))"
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

    def slot_local(self, slot: int) -> str:
        # X_name -> x_name, SLOT_3 -> slot_3: no other local starts with x_ or slot_
        return (
            self.slot_names[slot].lower()
            if self.slot_names[slot].startswith("SLOT_")
            else ("x_" + self.slot_names[slot][2:])
        )

    def param_local(self, index: int) -> str:
        name = self.param_names[index]
        return name.lower() if name.startswith("PARAM_") else "p_" + name[2:]

    def fresh(self) -> str:
        self.counter += 1
        return f"t{self.counter}"


def _fail_step(program: int) -> Callable[[int], list[str]]:
    # leave the loop at once: the state locals are untouched until every production of
    # the step is known, so they still hold the start of the failing step
    def lines(kind: int) -> list[str]:
        return [
            f"err_prog = {program + 1}",
            f"err_kind = {kind}",
            "err_step = done + _ONE",
            "rng = rng0",
            "break",
        ]

    return lines


def _fail_init(kind: int) -> list[str]:
    return ["return 1"]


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
    w(
        "_SAMPLE_SIG = numba.int64(\n"
        "    numba.float64[::1], numba.uint64[::1], numba.float64[::1], numba.float64[::1]\n"
        ")"
    )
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


def _init(gen: _Gen) -> list[str]:
    system = gen.system
    lines = [_decorator("_INIT_SIG"), "def init(buf):"]
    lines.append('    """Compute the initial values buf[X0:X0+N_SLOTS] from the parameters."""')
    for e, cname in zip(system.init, gen.slot_names, strict=True):
        b = _Block(gen, 1, _fail_init)
        value = b.expr(e)
        lines += b.lines
        lines.append(f"    buf[X0 + {cname}] = {value}")
        if gen.checked and not (isinstance(e, ir.Const) and math.isfinite(e.value)):
            lines.append(f"    if not math.isfinite(buf[X0 + {cname}]):")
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

    # The state, parameters and workspace live in locals during the loop (registers,
    # not memory), and go back to buf when the loop ends or fails.
    top("# load")
    for s in system.slots:
        top(f"{gen.slot_local(s.index)} = buf[{sn[s.index]}]")
    for par in system.params:
        top(f"{gen.param_local(par.index)} = buf[{gen.param_names[par.index]}]")
    for prg in progs:
        top(f"w{prg.index} = buf[WORK + {prg.index}]")
    host = system.host
    until = host.until if host is not None else None
    if until is not None:
        top(f"wh = buf[WORK + {len(progs)}]")
    top(f"rng = ibuf[{IB_RNG}]")
    top(f"done = ibuf[{IB_STEPS}]")
    top("err_prog = 0")
    top("err_kind = 0")
    top("err_step = done")
    if until is not None:
        # a sample sets the halt mode: stop after the first step at whose end the halting
        # condition holds (evaluated here, on the locals, so a sample is one call)
        top(f"halt = ibuf[{IB_HALT_MODE}] != 0")
    top("for _ in range(n):")
    add("rng0 = rng")
    # 1. choose
    always: set[int] = set()
    for m in system.membranes:
        if not m.programs:
            continue
        add(f"# membrane {safe_comment(m.name, 60)}: {m.mode}")
        chosen: dict[int, str] = {}
        if m.mode == ir.RANDOM:
            k = len(m.programs)
            r = f"r{m.index}"
            add("rng = rng + _GAMMA")
            add("z = (rng ^ (rng >> _S30)) * _M1")
            add("z = (z ^ (z >> _S27)) * _M2")
            add("z = z ^ (z >> _S31)")
            add(f"{r} = int(np.float64(z >> _S11) * _TWO_M53 * {literal(float(k))})")
            for j, pi in enumerate(m.programs):
                chosen[pi] = f"{r} == {j}"
        for pi in m.programs:
            p = progs[pi]
            cond = chosen.get(pi, "")
            if p.enzyme is not None and p.reads:
                g = f"g{pi}"
                add(f"{g} = {gen.slot_local(p.reads[0])}")
                for rslot in p.reads[1:]:
                    add(f"if {gen.slot_local(rslot)} < {g}:")
                    add(f"{g} = {gen.slot_local(rslot)}", 1)
                gate = f"{gen.slot_local(p.enzyme)} > {g}"
                cond = f"{cond} and {gate}" if cond else gate
            if cond:
                add(f"a{pi} = {cond}")
            else:
                always.add(pi)
    # 2. produce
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
        b = _Block(gen, 2 + depth, _fail_step(p.index), local=True)
        value = b.expr(p.production)
        lines.extend(b.lines)
        add(f"f{p.index} = {value}", depth)
        if gen.checked:
            add(f"if not math.isfinite(f{p.index}):", depth)
            for line in _fail_step(p.index)(NONFINITE_KIND):
                add(line, depth + 1)
    # 3. consume: each slot read by an applied program, once
    readers: dict[int, list[int]] = {}
    for p in progs:
        for rslot in p.reads:
            readers.setdefault(rslot, []).append(p.index)
    if readers:
        add("# consume")
    for rslot in sorted(readers):
        who = readers[rslot]
        if any(pi in always for pi in who):
            add(f"{gen.slot_local(rslot)} = 0.0")
        else:
            add(f"if {' or '.join(f'a{pi}' for pi in who)}:")
            add(f"{gen.slot_local(rslot)} = 0.0", 1)
    # 4. distribute
    if progs:
        add("# distribute")
    for p in progs:
        depth = 0
        if p.index not in always:
            add(f"if a{p.index}:")
            depth = 1
        add(f"w{p.index} = f{p.index}", depth)
        for target, wt in p.repartition:
            add(f"{gen.slot_local(target)} += {literal(wt)} * f{p.index}", depth)
    add("done += _ONE")
    if until is not None:
        assert host is not None
        n_prog = len(progs)

        def fail_until(kind: int) -> list[str]:
            # the step itself completed: the state stays after it
            return [f"err_prog = {n_prog + 1}", f"err_kind = {kind}", "err_step = done", "break"]

        add(f"# halting condition: {safe_comment(expr_text(until, system), 100)}")
        add("if halt:")
        b = _Block(gen, 3, fail_until, local=True)
        value = b.expr(until)
        lines.extend(b.lines)
        add(f"wh = {value}", 1)
        if gen.checked:
            add("if not math.isfinite(wh):", 1)
            for line in fail_until(NONFINITE_KIND):
                add(line, 2)
        add("if wh != 0.0:", 1)
        add(f"ibuf[{IB_HALTED}] = 1", 2)
        add("break", 2)
    top("# store")
    for s in system.slots:
        top(f"buf[{sn[s.index]}] = {gen.slot_local(s.index)}")
    for p in progs:
        top(f"buf[WORK + {p.index}] = w{p.index}")
    if until is not None:
        top(f"buf[WORK + {len(progs)}] = wh")
    top(f"ibuf[{IB_RNG}] = rng")
    top(f"ibuf[{IB_STEPS}] = done")
    top("if err_prog != 0:")
    top(f"    ibuf[{IB_ERROR}] = err_prog")
    top(f"    ibuf[{IB_ERROR_STEP}] = err_step")
    top(f"    ibuf[{IB_ERROR_KIND}] = err_kind")
    top("    return 1")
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
