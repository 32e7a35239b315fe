"""Code generation for fixed point: IR -> a numba module computing on int64 raw values.

The same kernel contract as :mod:`penps.codegen.python` (``init``, ``step``, ``sample`` over
``buf`` float64 and ``ibuf`` uint64; docs/semantics.md), for ``--number fixed:W.F`` with
``W <= 32``: a product of two raw values of at most 32 bits, or a raw value shifted left by
F < 32, fits in an int64, so every operation is one int64 operation and a range check.
The buffers keep values as doubles (``r * 2^-F``, exact); a step loads them as raw int64
locals, computes, and stores them back. Each production, guard, initial value and the
halting condition is inline straight-line code in a ``while True:`` block left at the first
failing operation (the error kind in ``k``), in the reference interpreter's evaluation order
(:mod:`penps.fixed`), so that traces and errors agree with it bit for bit.

Nothing from a model reaches the text but numbers (slots and parameters are numbered
locals ``x<i>``, ``p<i>``) and comments reduced to printable ASCII.
"""

from __future__ import annotations

import sys

from .. import fixed, ir
from ..kernel import (
    DIVISION_KIND,
    IB_ERROR,
    IB_ERROR_KIND,
    IB_ERROR_STEP,
    IB_HALTED,
    IB_LAST_STEPS,
    IB_RNG,
    IB_STEPS,
    OVERFLOW_KIND,
    SPLITMIX_GAMMA,
    SPLITMIX_M1,
    SPLITMIX_M2,
    Layout,
)
from ..version import __version__
from .emitter import Emitter, njit_decorator
from .python import safe_comment

#: the widest format this generator compiles (products in int64)
MAX_WIDTH = 32


class Unsupported(Exception):
    """A model this generator does not compile (the message says why)."""


def refusal(system: ir.IRSystem, fmt: fixed.Format) -> str:
    """Why the fixed-point jit cannot compile ``system`` in ``fmt`` ("" if it can)."""
    if fmt.width > MAX_WIDTH:
        return f"W = {fmt.width} > {MAX_WIDTH} (its products must fit in 64 bits)"
    for p in system.programs:
        for num, _ in fixed.share_fractions(p.coefficients):
            if abs(num) >= 1 << 31:
                return f"program `{p.label}`: a share's ratio needs more than 31 bits"
    return ""


def _outside(t: str) -> str:
    """``t`` outside [_LO, _HI], as one unsigned comparison."""
    return f"np.uint64({t} - _LO) > _SPAN"


class _Expr:
    """Expressions as straight-line code inside a ``while True:`` block: temporaries, and at
    the first failing operation the error kind in ``kind`` and a ``break`` out of the block
    (the rest is not evaluated, as in the interpreter)."""

    def __init__(self, fmt: fixed.Format, out: Emitter):
        self.fmt = fmt
        self.out = out
        self.kind = "k"  # the variable that receives the kind (None: a guard, just break)
        self.n = 0
        self.last = len(fixed.tanh_table(fmt.frac)) - 1

    def fail_if(self, cond: str, kind: int) -> None:
        with self.out.block(f"if {cond}:"):
            if self.kind:
                self.out(f"{self.kind} = {kind}")
            self.out("break")

    def temp(self, text: str, check: bool = True) -> str:
        self.n += 1
        t = f"t{self.n}"
        self.out(f"{t} = {text}")
        if check:
            self.fail_if(_outside(t), OVERFLOW_KIND)
        return t

    def one(self, cond: str) -> str:
        # a comparison's or sgn's 1: it overflows only when F = W - 1
        return self.temp(f"_ONE if {cond} else 0", check=self.fmt.one > self.fmt.hi)

    def mul(self, a: str, b: str) -> str:
        return self.temp(f"({a} * {b}) >> _F")

    def __call__(self, e: ir.IExpr) -> str:
        fmt = self.fmt
        if isinstance(e, ir.Const):
            r = fmt.round(e.value)
            assert r is not None  # fixed.check_system refused it
            return f"np.int64({r})"
        if isinstance(e, ir.Ref):
            return f"x{e.slot}"
        if isinstance(e, ir.ParamRef):
            return f"p{e.index}"
        if isinstance(e, ir.Neg):
            return self.temp(f"-{self(e.operand)}")
        if isinstance(e, ir.Bin):
            return self.binary(e)
        if isinstance(e, ir.Fn):
            return self.function(e)
        raise TypeError(f"not an IR expression: {e!r}")

    def binary(self, e: ir.Bin) -> str:
        if e.op == "^":
            n = fixed.power_exponent(e)
            assert n is not None
            a = self(e.left)
            if n == 0:
                return self.temp("_ONE", check=self.fmt.one > self.fmt.hi)
            acc = a
            for _ in range(n - 1):
                acc = self.mul(acc, a)
            return acc
        a, b = self(e.left), self(e.right)
        if e.op in ("+", "-"):
            return self.temp(f"{a} {e.op} {b}")
        if e.op == "*":
            return self.mul(a, b)
        if e.op == "/":
            self.fail_if(f"{b} == 0", DIVISION_KIND)
            return self.temp(f"({a} << _F) // {b}")
        return self.one(f"{a} {e.op} {b}")

    def function(self, e: ir.Fn) -> str:
        args = [self(a) for a in e.args]
        f = e.func
        if f in ("min", "max"):
            cmp = "<" if f == "min" else ">"
            acc = self.temp(args[0], check=False)
            for v in args[1:]:
                self.out(f"{acc} = {v} if {v} {cmp} {acc} else {acc}")
            return acc
        a = args[0]
        if f == "abs":
            return self.temp(f"-{a} if {a} < 0 else {a}")
        if f == "sgn":
            t = self.one(f"{a} > 0")
            self.out(f"{t} = -_ONE if {a} < 0 else {t}")
            return t
        if f == "floor":
            return self.temp(f"({a} >> _F) << _F", check=False)
        if f == "ceil":
            return self.temp(f"(({a} + (_ONE - 1)) >> _F) << _F")
        if f == "tanh":  # penps.fixed.tanh, its table in _TANH
            m = self.temp(f"-{a} if {a} < 0 else {a}", check=False)
            t = self.temp(f"{m} << {fixed.TANH_BITS}", check=False)
            i = self.temp(f"{t} >> _F", check=False)
            last = self.last
            cell = f"_TANH[{i}] + (((_TANH[{i} + 1] - _TANH[{i}]) * ({t} - ({i} << _F))) >> _F)"
            y = self.temp(f"_TANH[{last}] if {i} >= {last} else {cell}", check=False)
            return self.temp(f"-{y} if {a} < 0 else {y}")
        raise Unsupported(f"`{f}` has no fixed-point form")


def _inline(w: _Expr, e: ir.IExpr, result: str, guard: bool = False) -> None:
    """Lines computing ``e`` into ``result`` (int64), the kind into ``k`` (0: no error); a
    guard: ``result`` the truth, False if an operation fails."""
    out = w.out
    w.kind = "" if guard else "k"
    out(f"{result} = False" if guard else "k = 0")
    with out.block("while True:"):
        v = w(e)
        out(f"{result} = {v} != 0" if guard else f"{result} = np.int64({v})", "break")


def generate(system: ir.IRSystem, fmt: fixed.Format) -> str:
    """The generated module's text (deterministic for a given IR and format)."""
    why = refusal(system, fmt)
    if why:
        raise Unsupported(why)
    fixed.check_system(system, fmt)
    import numba

    lay = Layout.of(system)
    out = Emitter()
    py = ".".join(str(v) for v in sys.version_info[:3])
    out(
        "# Generated by penps; do not edit.",
        f"# source: {safe_comment(system.file)}",
        f"# source sha256: {system.source_hash}",
        f"# penps {__version__}, numba {numba.__version__}, python {py}",
        f"# arithmetic: {fmt.name} (docs/semantics.md, Fixed point)",
        '"""Compiled fixed-point ENPS kernels: init(buf), step(buf, ibuf, n), sample(...)."""',
        "",
        "import numba",
        "import numpy as np",
        "",
        f"_F = np.int64({fmt.frac})",
        f"_ONE = np.int64({fmt.one})",
        f"_LO = np.int64({fmt.lo})",
        f"_HI = np.int64({fmt.hi})",
        f"_SPAN = np.uint64({fmt.hi - fmt.lo})",
        f"_SCALE = {float(fmt.one)!r}",
        f"_INV = {2.0**-fmt.frac!r}",
        f"_GAMMA = np.uint64({SPLITMIX_GAMMA:#x})",
        f"_M1 = np.uint64({SPLITMIX_M1:#x})",
        f"_M2 = np.uint64({SPLITMIX_M2:#x})",
        "_TWO_M53 = 2.0**-53",
        f"_TANH = np.array({list(fixed.tanh_table(fmt.frac))!r}, dtype=np.int64)",
        "_INIT_SIG = numba.int64(numba.float64[::1])",
        "_STEP_SIG = numba.int64(numba.float64[::1], numba.uint64[::1], numba.int64)",
        "_SAMPLE_SIG = numba.int64(",
        "    numba.float64[::1], numba.uint64[::1], numba.float64[::1], numba.float64[::1]",
        ")",
        "",
        "",
        njit_decorator(),
        "def _draw(q, n):",
        '    """One splitmix64 draw: (new state, int(u * n))."""',
        "    q = q + _GAMMA",
        "    z = (q ^ (q >> np.uint64(30))) * _M1",
        "    z = (z ^ (z >> np.uint64(27))) * _M2",
        "    z = z ^ (z >> np.uint64(31))",
        "    return q, np.int64(np.float64(z >> np.uint64(11)) * _TWO_M53 * n)",
        "",
        "",
        njit_decorator(),
        "def _raw(v):",
        '    """A double rounded into the format (nearest, ties to even): (raw, fits)."""',
        "    t = np.rint(v * _SCALE)",
        "    if not (t >= _LO and t <= _HI):",
        "        return np.int64(0), False",
        "    return np.int64(t), True",
        "",
        "",
        njit_decorator(),
        "def _fail(ibuf, which, kind, offset):",
        f"    ibuf[{IB_ERROR}] = np.uint64(which)",
        f"    ibuf[{IB_ERROR_STEP}] = ibuf[{IB_STEPS}] + np.uint64(offset)",
        f"    ibuf[{IB_ERROR_KIND}] = np.uint64(kind)",
        "    return 1",
        "",
        "",
    )
    w = _Expr(fmt, out)
    _init(w, system, lay)
    _step(w, system, lay)
    _sample(w, system, lay)
    return "\n".join(out.lines) + "\n"


def _load_params(out: Emitter, lay: Layout) -> None:
    for i in range(lay.n_params):
        out(f"p{i} = np.int64(np.rint(buf[{lay.param_offset + i}] * _SCALE))")


def _init(w: _Expr, system: ir.IRSystem, lay: Layout) -> None:
    out = w.out
    out(njit_decorator("_INIT_SIG"), "def init(buf):")
    with out.block():
        for i in range(lay.n_params):
            out(f"p{i}, ok = _raw(buf[{lay.param_offset + i}])", "if not ok:", "    return 1")
        for i in range(lay.n_params):
            out(f"buf[{lay.param_offset + i}] = np.float64(p{i}) * _INV")
        for i, e in enumerate(system.init):
            _inline(w, e, "v")
            out("if k != 0:", "    return 1", f"buf[{lay.x0_offset + i}] = np.float64(v) * _INV")
        out("return 0")
    out("", "")


def _choose(w: _Expr, system: ir.IRSystem) -> None:
    """Lines setting ``a<p>`` (program p applies) and advancing ``rng``."""
    out = w.out
    progs = system.programs
    for p in progs:  # o<p>: open (gate and guard), on start-of-step values
        cond = "True"
        if p.enzyme is not None and p.reads:
            low = f"x{p.reads[0]}"
            for r in p.reads[1:]:
                low = f"min({low}, x{r})"
            cond = f"x{p.enzyme} > {low}"
        out(f"o{p.index} = {cond}")
        if p.guard is not None:
            _inline(w, p.guard, "g", guard=True)
            out(f"o{p.index} = o{p.index} and g")
    for m in system.membranes:
        ms = m.programs
        if not ms:
            continue
        if m.mode == ir.RANDOM:
            out(f"rng, k = _draw(rng, {len(ms)})")
            for j, pi in enumerate(ms):
                out(f"a{pi} = o{pi} and k == {j}")
        elif m.mode == ir.SEQUENTIAL:
            out("c = " + " + ".join(f"np.int64(o{pi})" for pi in ms))
            out("rng, k = _draw(rng, max(c, 1))", "c = 0")
            for pi in ms:
                out(f"a{pi} = o{pi} and c == k", f"c += np.int64(o{pi})")
        elif m.mode == ir.ONE_PARALLEL:
            n = len(ms)
            for j in range(n):
                out(f"s{j} = {j}")
            for i in range(n - 1, 0, -1):
                out(f"rng, k = _draw(rng, {i + 1})")
                for j in range(i):
                    out(f"if k == {j}:", f"    s{j}, s{i} = s{i}, s{j}")
            conflicts = ir.conflicts(progs, ms)
            for pi in ms:
                out(f"a{pi} = False")
            for pos in range(n):
                for j, pi in enumerate(ms):
                    free = " or ".join(f"a{ms[c]}" for c in conflicts[j])
                    cond = f"s{pos} == {j} and o{pi}" + (f" and not ({free})" if free else "")
                    out(f"if {cond}:", f"    a{pi} = True")
        else:
            for pi in ms:
                out(f"a{pi} = o{pi}")


def _body(w: _Expr, system: ir.IRSystem, lay: Layout) -> None:
    """One step inside a loop over the locals ``x<i>``, ``p<i>``, ``rng``: on a runtime
    error ``status`` = 1, the error recorded, ``rng`` back to the step's start and ``break``
    (the locals are those of the step's start); else the step committed to the locals, the
    workspace and the step counter."""
    out = w.out
    progs = system.programs
    readers: dict[int, list[int]] = {}
    for p in progs:
        for r in p.reads:
            readers.setdefault(r, []).append(p.index)
    reset = {r for m in system.membranes for r in m.reset}
    out("q0 = rng")
    _choose(w, system)
    for p in progs:  # produce, in program order
        out(f"v{p.index} = np.int64(0)")
        with out.block(f"if a{p.index}:"):
            _inline(w, p.production, f"v{p.index}")
            with out.block("if k != 0:"):
                out(f"status = _fail(ibuf, {p.index + 1}, k, 1)", "rng = q0", "break")
    for i in range(lay.n_slots):  # consume
        if i in reset:
            out(f"y{i} = np.int64(0)")
        elif i in readers:
            cond = " or ".join(f"a{pi}" for pi in readers[i])
            out(f"y{i} = np.int64(0) if ({cond}) else x{i}")
        else:
            out(f"y{i} = x{i}")
    out("bad = 0")
    for p in progs:  # distribute, program order then source order
        fr = fixed.share_fractions(p.coefficients)
        with out.block(f"if a{p.index} and bad == 0:"):
            if not p.repartition:
                out("pass")
            rest = f"v{p.index}"
            for k, (s, _) in enumerate(p.repartition):
                if k < len(fr):
                    num, den = fr[k]
                    if den & (den - 1) == 0:  # a power of two: floor by a shift
                        out(f"h{k} = (v{p.index} * {num}) >> {den.bit_length() - 1}")
                    else:
                        out(f"h{k} = (v{p.index} * {num}) // {den}")
                    out(f"y{s} = y{s} + h{k}")
                    rest = f"{rest} - h{k}"
                else:
                    out(f"y{s} = y{s} + ({rest})")
                out(f"if {_outside(f'y{s}')}:", f"    bad = {p.index + 1}")
    with out.block("if bad != 0:"):
        out(f"status = _fail(ibuf, bad, {OVERFLOW_KIND}, 1)", "rng = q0", "break")
    for i in range(lay.n_slots):
        out(f"x{i} = y{i}")
    for p in progs:
        out(f"if a{p.index}:", f"    buf[{lay.work_offset + p.index}] = v{p.index} * _INV")
    out(f"ibuf[{IB_STEPS}] += np.uint64(1)")


def _load(out: Emitter, lay: Layout) -> None:
    _load_params(out, lay)
    for i in range(lay.n_slots):
        out(f"x{i} = np.int64(np.rint(buf[{i}] * _SCALE))")
    out(f"rng = ibuf[{IB_RNG}]", "status = 0")


def _store(out: Emitter, lay: Layout) -> None:
    for i in range(lay.n_slots):
        out(f"buf[{i}] = np.float64(x{i}) * _INV")
    out(f"ibuf[{IB_RNG}] = rng")


def _step(w: _Expr, system: ir.IRSystem, lay: Layout) -> None:
    out = w.out
    out(njit_decorator("_STEP_SIG"), "def step(buf, ibuf, n):")
    with out.block():
        _load(out, lay)
        with out.block("for _ in range(n):"):
            _body(w, system, lay)
        _store(out, lay)
        out("return status")
    out("", "")


def _sample(w: _Expr, system: ir.IRSystem, lay: Layout) -> None:
    """The host sample; its steps run on locals (loaded once, stored once), the halting
    condition evaluated on them after each step."""
    out = w.out
    host = system.host
    out(njit_decorator("_SAMPLE_SIG"), "def sample(buf, ibuf, inputs, outputs):")
    with out.block():
        out(f"ibuf[{IB_LAST_STEPS}] = 0", f"ibuf[{IB_HALTED}] = 0")
        if host is None:
            out("if step(buf, ibuf, 1) != 0:", "    return -1")
            out(f"ibuf[{IB_LAST_STEPS}] = 1", "return 1")
            out("", "")
            return
        for j in range(len(host.inputs)):
            out(f"u{j}, ok = _raw(inputs[{j}])", "if not ok:")
            out(f"    _fail(ibuf, {lay.n_programs + 2}, {OVERFLOW_KIND}, 1)", "    return -1")
        for s in host.restore:
            out(f"buf[{s}] = buf[{lay.x0_offset + s}]")
        for j, s in enumerate(host.inputs):
            out(f"buf[{s}] = np.float64(u{j}) * _INV")
        _load(out, lay)
        out("done = 0")
        with out.block(f"while done < {host.max_steps}:"):
            _body(w, system, lay)
            out("done += 1")
            if host.until is not None:
                _inline(w, host.until, "v")
                with out.block("if k != 0:"):
                    out(f"status = _fail(ibuf, {lay.n_programs + 1}, k, 0)", "break")
                out(f"buf[{lay.work_offset + lay.n_programs}] = np.float64(v) * _INV")
                with out.block("if v != 0:"):
                    out(f"ibuf[{IB_HALTED}] = 1", "break")
        _store(out, lay)
        out(f"ibuf[{IB_LAST_STEPS}] = done", "if status != 0:", "    return -1")
        for j, s in enumerate(host.outputs):
            out(f"outputs[{j}] = buf[{s}]")
        out("return done")
    out("", "")
