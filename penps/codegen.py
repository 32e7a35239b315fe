"""Code generation: IR -> the text of a plain Python module of numba-jitted kernels.

The module implements the compiled-kernel contract (see ``docs/semantics.md``):
``init(buf)``, ``step(buf, ibuf, n)`` and ``sample(buf, ibuf, inputs, outputs)``, each
``@numba.njit`` with an explicit signature and ``cache=True``. The code is straight-line:
the same floating-point operations in the same order as the reference interpreter
(:mod:`penps.interp`), so traces agree bit for bit.

Shape of ``step`` (each choice measured on PIDMC and the examples; see ``_step``): the
start-of-step values are loaded into locals; gates are computed once per distinct
(enzyme, read set) with branch-free minima; each run of consecutive programs sharing an
activity flag is one branch (the membrane's phases repeat, so these predict well), except
runs chosen by a random draw, which are branch-free selects; checks are folded into one
test per step; nothing does reference counting (``_nrt=False``), and float64 loads and
stores go through three tiny intrinsics that numba compiles faster than ``buf[i]``.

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

from . import __version__, ir, specialise
from .functions import FUNCTIONS
from .interp import params_read
from .kernel import (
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
from .lower import expr_text, reads_of

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,39}")

_COMPARE = {"<": "<", "<=": "<=", ">": ">", ">=": ">=", "==": "==", "!=": "!="}
_ARITH = {"+": "+", "-": "-", "*": "*"}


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

    Checks are collected, not branched on: each is a branch-free boolean expression, and
    the caller folds them (``|`` for "any", or ``max(cond_i * code_i)`` for "which first").
    The generated functions then have few branches for numba to put into SSA form (the
    cost of compiling grows with branches times reassigned names) and none for the CPU
    to mispredict.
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

    def atom(self, value: str) -> str:
        """``value`` itself if it is a plain name or number, else a temporary holding it."""
        return (
            value
            if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*|[0-9.e+\-]+", value)
            else self.temp(value)
        )

    def check(self, condition: str, kind: int) -> None:
        if self.gen.checked:
            self.checks.append((condition, kind))

    def expr(self, e: ir.IExpr) -> str:
        """Emit the statements an expression needs; return its value as an expression."""
        g = self.gen
        if isinstance(e, ir.Const):
            return literal(e.value)
        if isinstance(e, ir.Ref):
            return f"s{e.slot}" if self.local else f"_ld(buf, {g.slot_names[e.slot]})"
        if isinstance(e, ir.ParamRef):
            return f"p{e.index}" if self.local else f"_ld(buf, {g.param_names[e.index]})"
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
        f = FUNCTIONS.get(name)
        if f is None:
            raise ValueError(f"unknown function {name!r}")
        args = [self.expr(a) for a in e.args]
        if not f.accepts(len(args)):
            raise ValueError(f"{name} takes {f.arity_text()}, got {len(args)}")
        code = f.numba
        if code.fold:
            # a left fold keeping the first of equals (a later nan never wins, a first nan
            # stays), exactly as penps.functions; one select per argument, no branch
            acc = self.atom(args[0])
            for a in args[1:]:
                v = self.atom(a)
                acc = self.temp(f"_sel({v} {code.fold} {acc}, {v}, {acc})")
            return acc
        if not code.reads_operand():
            return code.value.format(*args)
        operand = code.operand.format(*args)
        if not code.temp and not (code.error and self.gen.checked):
            return code.value.format(t=operand)
        t = self.temp(operand)
        if code.error:
            self.check(code.error.format(t=t), DOMAIN_KIND)
        return code.value.format(t=t)


def _is_cheap(e: ir.IExpr) -> bool:
    if isinstance(e, ir.Const | ir.Ref | ir.ParamRef):
        return True
    if isinstance(e, ir.Neg):
        return _is_cheap(e.operand)
    if isinstance(e, ir.Bin):
        return e.op != "^" and _is_cheap(e.left) and _is_cheap(e.right)
    if isinstance(e, ir.Fn):
        return FUNCTIONS[e.func].cheap and all(_is_cheap(a) for a in e.args)
    return False


class _Gen:
    def __init__(self, system: ir.IRSystem, checked: bool):
        self.system = system
        self.checked = checked
        self.slot_names, self.param_names = constant_names(system)
        self.counter = 0
        self.header: list[str] = []  # module-level constants the functions need

    def fresh(self) -> str:
        self.counter += 1
        return f"t{self.counter}"

    def value(
        self, e: ir.IExpr, indent: int, target: str, local: bool = False
    ) -> tuple[list[str], list[tuple[str, int]]]:
        """Lines computing ``target = e`` and its checks, in evaluation order.

        The finiteness of the value is the last check, as in the interpreter
        (``x - x`` is 0.0 for a finite x and nan for inf or nan).
        """
        b = _Block(self, indent, local)
        text = b.expr(e)
        b.add(f"{target} = {text}")
        b.check(f"{target} - {target} != 0.0", NONFINITE_KIND)
        return b.lines, b.checks


def _first_failure(checks: list[tuple[str, int]], var: str) -> tuple[list[str], str]:
    """Statements setting ``var`` to 4 * rank + kind of the first failing check (0: none),
    and the expression of its kind; for one check, no statements and its fixed kind."""
    if len(checks) == 1:
        return [], str(checks[0][1])
    n = len(checks)
    terms = [f"({c}) * {4 * (n - i) + k}" for i, (c, k) in enumerate(checks)]
    return [f"{var} = max({', '.join(terms)})"], f"{var} % 4"


#: The deepest nesting of calls the generated code uses for one select chain (Python's
#: parser refuses more than 200 nested parentheses).
MAX_NESTED_SELECTS = 40


def _one_of(group: list[tuple[str, str]]) -> list[str]:
    """Terms whose sum is the share of whichever program of ``group`` (flag, share)
    applies: nested selects, -0.0 when none applies, one term per MAX_NESTED_SELECTS
    programs (at most one term is not -0.0, and x + -0.0 == x for every x)."""
    out = []
    for at in range(0, len(group), MAX_NESTED_SELECTS):
        inner = "_NEG0"
        for a, share in reversed(group[at : at + MAX_NESTED_SELECTS]):
            inner = f"_sel({a}, {share}, {inner})"
        out.append(inner)
    return out


def _tree_sum(terms: list[str]) -> str:
    """``terms`` added pairwise (a short dependency chain; the order does not matter
    here: the sum only tells whether some term is not finite, or it overflowed)."""
    if len(terms) == 1:
        return terms[0]
    half = len(terms) // 2
    return f"({_tree_sum(terms[:half])} + {_tree_sum(terms[half:])})"


def _any(conds: list[str]) -> str:
    return " | ".join(f"({c})" for c in conds)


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
    w("_NEG0 = -0.0  # the share of an idle program: x + -0.0 == x for every x")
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
    out += _select_helper()
    w("")
    w("")
    out += _fail_helper()
    w("")
    w("")
    out += _init(gen)
    w("")
    w("")
    step = _step(gen)
    if gen.header:
        out += gen.header + ["", ""]
    out += step
    w("")
    w("")
    out += _sample(gen)
    return "\n".join(out) + "\n"


def _decorator(sig: str, wrapper: bool = True) -> str:
    # no reference counting (_nrt=False): the kernels allocate nothing and only borrow
    # the arrays they are given, and the incref/decref pairs numba would put around a
    # large function cost ~20 ns per call; a helper called only from kernels needs no
    # Python wrapper (less to compile)
    extra = "" if wrapper else ", no_cpython_wrapper=True"
    return f'@numba.njit({sig}, cache=True, error_model="numpy", nogil=True, _nrt=False{extra})'


def _fail_helper() -> list[str]:
    return [
        _decorator("_FAIL_SIG", wrapper=False),
        "def _fail(ibuf, which, kind, offset):",
        '    """Record a runtime error: ibuf[1] = which, [2] = the step, [3] = kind; 1."""',
        f"    ibuf[{IB_ERROR}] = which",
        f"    ibuf[{IB_ERROR_STEP}] = ibuf[{IB_STEPS}] + np.uint64(offset)",
        f"    ibuf[{IB_ERROR_KIND}] = kind",
        "    return 1",
    ]


def _select_helper() -> list[str]:
    # An LLVM `select` written by hand: numba would turn `a if c else b` into branches
    # (and blocks to type and put into SSA form) that LLVM may or may not fold back.
    # Loads and stores of float64 arrays at constant indices likewise: numba types and
    # lowers `buf[i]` through its general indexing machinery (negative indices and all),
    # ~3 ms of compiling per access against ~1.5 ms for these (no bounds check either way).
    return [
        "@numba.extending.intrinsic",
        "def _ld(typingctx, a, i):",
        '    """``a[i]`` for a float64 array and an index known to be in range."""',
        "    sig = numba.float64(a, numba.intp)",
        "",
        "    def codegen(context, builder, signature, args):",
        "        make = context.make_array(signature.args[0])",
        "        ary = make(context, builder, args[0])",
        "        return builder.load(builder.gep(ary.data, [args[1]], inbounds=True))",
        "",
        "    return sig, codegen",
        "",
        "",
        "@numba.extending.intrinsic",
        "def _acc(typingctx, a, i, v):",
        '    """``a[i] += v`` for a float64 array and an index known to be in range."""',
        "    sig = numba.void(a, numba.intp, numba.float64)",
        "",
        "    def codegen(context, builder, signature, args):",
        "        make = context.make_array(signature.args[0])",
        "        ary = make(context, builder, args[0])",
        "        ptr = builder.gep(ary.data, [args[1]], inbounds=True)",
        "        builder.store(builder.fadd(builder.load(ptr), args[2]), ptr)",
        "        return context.get_dummy_value()",
        "",
        "    return sig, codegen",
        "",
        "",
        "@numba.extending.intrinsic",
        "def _st(typingctx, a, i, v):",
        '    """``a[i] = v`` for a float64 array and an index known to be in range."""',
        "    sig = numba.void(a, numba.intp, numba.float64)",
        "",
        "    def codegen(context, builder, signature, args):",
        "        make = context.make_array(signature.args[0])",
        "        ary = make(context, builder, args[0])",
        "        builder.store(args[2], builder.gep(ary.data, [args[1]], inbounds=True))",
        "        return context.get_dummy_value()",
        "",
        "    return sig, codegen",
        "",
        "",
        "@numba.extending.intrinsic",
        "def _sel(typingctx, c, a, b):",
        '    """``a if c else b`` for float64 as one branch-free LLVM select."""',
        "    sig = numba.float64(numba.boolean, numba.float64, numba.float64)",
        "",
        "    def codegen(context, builder, signature, args):",
        "        return builder.select(args[0], args[1], args[2])",
        "",
        "    return sig, codegen",
        "",
        "",
        "if numba.config.DISABLE_JIT:  # NUMBA_DISABLE_JIT=1: the same kernels as plain Python",
        "    import warnings",
        "",
        "    # splitmix64 wraps modulo 2**64 on purpose; numpy scalars warn about it",
        "    warnings.filterwarnings(",
        '        "ignore", "overflow encountered", RuntimeWarning, module=__name__',
        "    )",
        "",
        "    def _ld(a, i):",
        "        return a[i]",
        "",
        "    def _acc(a, i, v):",
        "        a[i] += v",
        "",
        "    def _st(a, i, v):",
        "        a[i] = v",
        "",
        "    def _sel(c, a, b):",
        "        return a if c else b",
    ]


def _init(gen: _Gen) -> list[str]:
    system = gen.system
    lay = Layout.of(system)
    lines = [_decorator("_INIT_SIG"), "def init(buf):"]
    lines.append('    """Compute the initial values buf[X0:X0+N_SLOTS] from the parameters."""')
    conds: list[str] = []
    for i, (e, cname) in enumerate(zip(system.init, gen.slot_names, strict=True)):
        if isinstance(e, ir.Const) and math.isfinite(e.value):
            lines.append(f"    _st(buf, {lay.x0_offset + i}, {literal(e.value)})  # X0 + {cname}")
            continue
        body, checks = gen.value(e, 1, f"v{i}")
        lines += body
        lines.append(f"    _st(buf, {lay.x0_offset + i}, v{i})  # X0 + {cname}")
        conds += [c for c, _ in checks]
    if 0 < len(conds) <= 16:
        # 1 if any value failed a check (the runtime asks the interpreter what and where)
        lines.append(f"    return np.int64({_any(conds)})")
    elif conds:
        # a few checks per line, not one expression of thousands (Python's compiler
        # recurses once per operator)
        lines.append("    bad = False")
        for at in range(0, len(conds), 16):
            lines.append(f"    bad = bad | {_any(conds[at : at + 16])}")
        lines.append("    return np.int64(bad)")
    else:
        lines.append("    return 0")
    return lines


def _runs(progs: tuple[ir.IRProgram, ...], act: dict[int, str | None]) -> list[list[int]]:
    """Consecutive programs with the same activity flag (None: always), in program order."""
    runs: list[list[int]] = []
    for p in progs:
        if runs and act[runs[-1][0]] == act[p.index]:
            runs[-1].append(p.index)
        else:
            runs.append([p.index])
    return runs


def _draw(blk: _Block, rng: str, tag: str, n: str) -> tuple[str, str]:
    """One splitmix64 draw from the generator state ``rng``: lines computing the index
    ``int(u * n)`` into ``r<tag>``; returns (index name, new state name)."""
    q, r = f"q{tag}", f"r{tag}"
    blk.add(f"{q} = {rng} + _GAMMA  # splitmix64")
    blk.add(f"za{tag} = ({q} ^ ({q} >> _S30)) * _M1")
    blk.add(f"zb{tag} = (za{tag} ^ (za{tag} >> _S27)) * _M2")
    blk.add(f"zc{tag} = zb{tag} ^ (zb{tag} >> _S31)")
    blk.add(f"{r} = int(np.float64(zc{tag} >> _S11) * _TWO_M53 * {n})")
    return r, q


def _sequential(
    blk: _Block, m: ir.IRMembrane, gate_of: dict[int, str], rng: str, act: dict[int, str | None]
) -> str:
    """Flags ``a<p>`` of a sequential membrane: one draw, the k-th active program applies.

    ``k<m>_<j>`` counts the active programs before position j (straight-line, no branch);
    the draw scales by the count of active programs (1 when none is, and then none applies).
    """
    t = m.index
    blk.add(f"k{t}_0 = 0")
    for j, pi in enumerate(m.programs):
        gate = gate_of[pi]
        blk.add(f"k{t}_{j + 1} = k{t}_{j} + " + (f"np.int64({gate})" if gate else "1"))
    n = len(m.programs)
    r, rng = _draw(blk, rng, f"{t}", f"np.float64(max(k{t}_{n}, 1))")
    for j, pi in enumerate(m.programs):
        gate = gate_of[pi]
        pick = f"(k{t}_{j} == {r})"
        blk.add(f"a{pi} = {gate} & {pick}" if gate else f"a{pi} = {pick}")
        act[pi] = f"a{pi}"
    return rng


def _one_parallel(
    gen: _Gen,
    blk: _Block,
    m: ir.IRMembrane,
    gate_of: dict[int, str],
    rng: str,
    act: dict[int, str | None],
) -> str:
    """Flags ``a<p>`` of a one-parallel membrane: Fisher-Yates over its n programs (n - 1
    draws), then the greedy pass, both unrolled (n^2 lines, no branch, no array).

    ``order`` holds the names of the integer locals of the permutation; a swap is one
    sum of products for the new ``order[i]`` and one product per earlier position.
    """
    t = m.index
    n = len(m.programs)
    order = [str(j) for j in range(n)]
    for i in range(n - 1, 0, -1):
        r, rng = _draw(blk, rng, f"{t}_{i}", literal(float(i + 1)))
        picked = " + ".join(f"{order[j]} * np.int64({r} == {j})" for j in range(i + 1))
        new_i = blk.temp(picked)  # order[j]
        for j in range(i):
            order[j] = blk.temp(f"{order[j]} + np.int64({r} == {j}) * ({order[i]} - {order[j]})")
        order[i] = new_i
    clash = ir.conflicts(gen.system.programs, m.programs)
    taken = ["False"] * n
    for pos in range(n):
        for q, pi in enumerate(m.programs):
            cond = [f"({order[pos]} == {q})"]
            if gate_of[pi]:
                cond.append(gate_of[pi])
            others = [taken[c] for c in clash[q] if taken[c] != "False"]
            if others:
                cond.append(f"(not ({' | '.join(others)}))")
            now = " & ".join(cond)
            taken[q] = blk.temp(now if taken[q] == "False" else f"{taken[q]} | ({now})")
    for q, pi in enumerate(m.programs):
        blk.add(f"a{pi} = {taken[q]}")
        act[pi] = f"a{pi}"
    return rng


def _step(gen: _Gen) -> list[str]:
    """``step``: per step, the start-of-step values in locals, then two passes over branches.

    1. gates: one compare per distinct (enzyme, read set), the minimum once per read set;
    2. produce: one branch per run of consecutive programs with the same activity flag
       computes their values from the start-of-step locals and consumes what they read
       (buf[slot] = 0.0: nothing reads buf until the next step); checks are folded into one
       error code, tested once per step: on an error the consumed slots get their
       start-of-step values back, so the state is as at the start of the failing step;
    3. distribute: again one branch per run, in program order (so every slot receives its
       shares in the interpreter's order), storing the workspace too.
    Branches here follow the membrane's own phases, which repeat, so they predict well;
    evaluating idle programs branch-free costs more than that (measured: PIDMC ~1.6x,
    Pavel & Buiu ~2x slower). Runs chosen by a random draw are the exception (their
    branch is a coin toss): they are computed anyway and selected. Slots that no branch
    touches get their new value as one expression, stored once per step.
    """
    system = gen.system
    sn = gen.slot_names
    progs = system.programs
    n_progs = len(progs)
    work = Layout.of(system).work_offset
    checked = gen.checked
    host = system.host
    until = host.until if host is not None else None
    lines = [_decorator("_STEP_SIG"), "def step(buf, ibuf, n):"]
    lines.append('    """Run n steps; 0, or 1 on a runtime error (state as at its start)."""')

    def top(text: str) -> None:
        lines.append("    " + text)

    def add(text: str, depth: int = 0) -> None:
        lines.append("    " * (2 + depth) + text)

    used: set[int] = set()
    params: set[int] = set()
    for p in progs:
        used.update(p.reads)
        params.update(params_read(p.production))
        if p.enzyme is not None and p.reads:
            used.add(p.enzyme)
    has_random = any(ir.draws_per_step(m.mode, len(m.programs)) for m in system.membranes)

    if until is not None:
        # a sample sets the halt mode: stop after the first step at whose end the halting
        # condition holds, so that a whole sample is one call
        top(f"halt = ibuf[{IB_HALT_MODE}] != 0")
    if has_random:
        top(f"rng = ibuf[{IB_RNG}]")
    for i in sorted(params):
        top(f"p{i} = _ld(buf, {gen.param_names[i]})")
    top(f"steps = ibuf[{IB_STEPS}]  # in a register for the call, stored at its end")
    if checked or until is not None:
        top("status = 0  # 1: halted, 2: runtime error")
    if checked:
        top("which = kind = offset = 0")
    top("for _ in range(n):")
    for i in sorted(used):
        add(f"s{i} = _ld(buf, {sn[i]})")
    loads_at = len(lines)

    # 1. choose (on start-of-step values)
    act: dict[int, str | None] = {}  # program -> name of its activity flag, None: always
    random_flags: set[str | None] = set()  # the flags that depend on a random draw
    mins: dict[tuple[int, ...], str] = {}
    gates: dict[tuple[int, tuple[int, ...]], str] = {}
    blk = _Block(gen, 2, local=True)
    rng = "rng"

    def minimum(reads: tuple[int, ...]) -> str:
        # the minimum over what F reads, first of equals as in the interpreter; a read set
        # that extends one already computed starts from it
        if reads in mins:
            return mins[reads]
        if len(reads) == 1:
            low = f"s{reads[0]}"
        else:
            low = minimum(reads[:-1])
            r = reads[-1]
            low = blk.temp(f"_sel(s{r} < {low}, s{r}, {low})")
        mins[reads] = low
        return low

    for m in system.membranes:
        if not m.programs:
            continue
        blk.add(f"# membrane {safe_comment(m.name, 60)}: {m.mode}")
        chosen: dict[int, str] = {}
        if m.mode == ir.RANDOM and len(m.programs) == 1:
            # a draw among one program always picks it (the uniform value is < 1): only
            # the generator's state advances
            q = f"q{m.index}"
            blk.add(f"{q} = {rng} + _GAMMA  # splitmix64 (the draw itself is not needed)")
            rng = q
        elif m.mode == ir.RANDOM:
            r, rng = _draw(blk, rng, f"{m.index}", literal(float(len(m.programs))))
            for j, pi in enumerate(m.programs):
                chosen[pi] = f"({r} == {j})"
        gate_of: dict[int, str] = {}
        for pi in m.programs:
            p = progs[pi]
            gate = ""
            if p.enzyme is not None and p.reads:
                key = (p.enzyme, p.reads)
                if key not in gates:
                    low = minimum(p.reads)
                    blk.add(f"a{pi} = s{p.enzyme} > {low}")
                    gates[key] = f"a{pi}"
                gate = gates[key]
            gate_of[pi] = gate
            if pi in chosen:
                blk.add(f"a{pi} = {chosen[pi]} & {gate}" if gate else f"a{pi} = {chosen[pi]}")
                act[pi] = f"a{pi}"
                random_flags.add(f"a{pi}")
            elif m.mode not in (ir.SEQUENTIAL, ir.ONE_PARALLEL):
                act[pi] = gate or None
        if m.mode == ir.SEQUENTIAL:
            rng = _sequential(blk, m, gate_of, rng, act)
            random_flags.update(f"a{pi}" for pi in m.programs)  # at most one applies
        elif m.mode == ir.ONE_PARALLEL:
            rng = _one_parallel(gen, blk, m, gate_of, rng, act)
    lines.extend(blk.lines)
    runs = _runs(progs, act)

    # 2. produce and consume
    finite_only: list[int] = []  # programs whose only check is that the value is finite
    if checked:
        add("err = 0  # 4 * (N_PROGRAMS - p) + kind of the first failing program p")
    # A run chosen by a random draw is evaluated branch-free when that is cheap: its
    # branch would be mispredicted about every other step. Its values are then computed
    # whether or not it applies and selected: 0.0 for the checks, -0.0 as the share of
    # an idle program (x + -0.0 == x for every x), the slot's current value when it is
    # not consumed.
    selected = {
        run[0]
        for run in runs
        if act[run[0]] in random_flags and all(_is_cheap(progs[pi].production) for pi in run)
    }
    value = {p.index: f"f{p.index}" for p in progs}  # what the checks see
    # Slots that no branch touches get their new value in registers, stored once per
    # step at its end (no chain of stores and reloads of one slot through memory).
    in_branch = {pi for run in runs if run[0] not in selected and act[run[0]] for pi in run}
    touched_by_branch = {
        s for pi in in_branch for s in (*progs[pi].reads, *(t for t, _ in progs[pi].repartition))
    }
    direct = sorted(
        {s for p in progs for s in (*p.reads, *(t for t, _ in p.repartition))} - touched_by_branch
    )
    for s in direct:
        if s not in used:
            used.add(s)
            lines.insert(loads_at, "    " * 2 + f"s{s} = _ld(buf, {sn[s]})")
    for run in runs:
        flag = act[run[0]]
        depth = 0
        if run[0] in selected:
            pass
        elif flag is not None:
            add(" = ".join(f"f{pi}" for pi in run) + " = 0.0")
            add(f"if {flag}:")
            depth = 1
        consumed: list[int] = []
        for pi in run:
            p = progs[pi]
            where = f"{p.label} at {p.span}"
            gate = " ->" if p.enzyme is None else f" [{system.slots[p.enzyme].name} ->]"
            rep = " + ".join(f"{wt!r}|{system.slots[s].name}" for s, wt in p.repartition)
            add(f"# {safe_comment(where, 100)}", depth)
            add(f"#   {safe_comment(expr_text(p.production, system) + gate + ' ' + rep)}", depth)
            body, checks = gen.value(p.production, 2 + depth, f"f{pi}", True)
            lines.extend(body)
            if run[0] in selected and checks:
                value[pi] = f"g{pi}"
                add(f"g{pi} = _sel({flag}, f{pi}, 0.0)")
                checks = [(f"{flag} & ({c})", k) for c, k in checks]
            if len(checks) == 1 and checks[0][1] == NONFINITE_KIND:
                finite_only.append(pi)  # checked once per step, all together
            elif checks:
                pre, kind = _first_failure(checks, f"c{pi}")
                for line in pre:
                    add(line, depth)
                cond = f"c{pi} != 0" if pre else checks[0][0]
                add(f"err = max(err, ({cond}) * ({4 * (n_progs - pi)} + {kind}))", depth)
            consumed += [slot for slot in p.reads if slot not in consumed]
        for slot in consumed:
            if slot in direct:
                continue
            if run[0] in selected:
                add(f"_st(buf, {sn[slot]}, _sel({flag}, 0.0, _ld(buf, {sn[slot]})))")
            else:
                add(f"_st(buf, {sn[slot]}, 0.0)", depth)
    all_consumed = sorted({slot for p in progs for slot in p.reads})
    if checked:
        # one test per step. The values that only need to be finite are summed (an idle
        # program's is 0.0): a non-finite one makes the sum non-finite; only then, in
        # program order, the first non-finite one is looked for (the sum of finite values
        # may overflow too: then none is found and the step goes on). The first failing
        # program in program order has the largest code.
        depth = 0
        if finite_only:
            add(f"v0 = {_tree_sum([value[pi] for pi in finite_only])}")
            add("if (err != 0) | (v0 - v0 != 0.0):")
            add(f"v1 = ({', '.join(value[pi] for pi in finite_only)},)", 1)
            add(f"for j in range({len(finite_only)}):", 1)
            add("if v1[j] - v1[j] != 0.0:", 2)
            add("err = max(err, _FIN[j])", 3)
            add("break", 3)
            depth = 1
        add("if err != 0:", depth)
        if len(all_consumed) > 4:
            # the consumed slots get their start-of-step values back (a loop: less code)
            add(f"v2 = ({', '.join(f's{r}' for r in all_consumed)})", depth + 1)
            add(f"for j in range({len(all_consumed)}):", depth + 1)
            add("_st(buf, _CON[j], v2[j])", depth + 2)
            slots = ", ".join(str(r) for r in all_consumed)
            gen.header.append(f"_CON = ({slots})  # the slots a step may consume")
        else:
            for slot in all_consumed:
                add(f"_st(buf, {sn[slot]}, s{slot})", depth + 1)
        add(f"which = {n_progs + 1} - err // 4  # 1 + program index", depth + 1)
        add("kind = err % 4", depth + 1)
        add("offset = 1  # the failing step is the next one", depth + 1)
        add("status = 2", depth + 1)
        add("break", depth + 1)
        if finite_only:
            codes = ", ".join(str(4 * (n_progs - pi) + NONFINITE_KIND) for pi in finite_only)
            gen.header.append(f"_FIN = ({codes},)  # error code of each value in the sum v0")

    # 3. distribute, in program order
    for run in runs:
        flag = act[run[0]]
        depth = 0
        if flag is not None and run[0] not in selected:
            add(f"if {flag}:")
            depth = 1
        for pi in run:
            if run[0] in selected:
                add(f"_st(buf, {work + pi}, _sel({flag}, f{pi}, _ld(buf, {work + pi})))")
                for target, wt in progs[pi].repartition:
                    if target in direct:
                        continue
                    share = f"f{pi}" if wt == 1.0 else f"{literal(wt)} * f{pi}"
                    add(f"_acc(buf, {sn[target]}, _sel({flag}, {share}, _NEG0))")
                continue
            add(f"_st(buf, {work + pi}, f{pi})  # WORK + {pi}", depth)
            for target, wt in progs[pi].repartition:
                if target in direct:
                    continue
                share = f"f{pi}" if wt == 1.0 else f"{literal(wt)} * f{pi}"
                add(f"_acc(buf, {sn[target]}, {share})", depth)
    for s in direct:
        # start value (0.0 if consumed) plus the shares in program order
        who = [progs[pi] for pi in range(n_progs) if s in progs[pi].reads]
        if any(act[p.index] is None for p in who):
            base = "0.0"
        elif who:
            flags = " | ".join(dict.fromkeys(str(act[p.index]) for p in who))
            base = f"_sel({flags}, 0.0, s{s})"
        else:
            base = f"s{s}"
        # consecutive shares from one random membrane: at most one of them applies, so
        # adding them one by one equals adding the one chosen (idle ones add -0.0), and
        # nested selects give that one without a chain of additions
        terms = [base]
        # (a program that sends two shares to the slot starts a new group: both apply)
        group: list[tuple[str, str]] = []  # (flag, share) of the current random run
        group_membrane = -1
        for p in progs:
            for target, wt in p.repartition:
                if target != s:
                    continue
                share = f"f{p.index}" if wt == 1.0 else f"{literal(wt)} * f{p.index}"
                a = act[p.index]
                fresh = all(flag != a for flag, _ in group)
                if a in random_flags and fresh and (not group or p.membrane == group_membrane):
                    group.append((str(a), share))
                    group_membrane = p.membrane
                    continue
                if group:
                    terms += _one_of(group)
                    group = []
                if a in random_flags:
                    group.append((str(a), share))
                    group_membrane = p.membrane
                else:
                    terms.append(share if a is None else f"_sel({a}, {share}, _NEG0)")
        if group:
            terms += _one_of(group)
        add(f"_st(buf, {sn[s]}, {' + '.join(terms)})")
    if rng != "rng":
        add(f"rng = {rng}")
    add("steps += _ONE")
    if until is not None:
        add(f"# halting condition: {safe_comment(expr_text(until, system), 100)}")
        add("if halt:")
        body, checks = gen.value(until, 3, "h")
        lines.extend(body)
        if checks:
            pre, kind = _first_failure(checks, "eh")
            for line in pre:
                add(line, 1)
            add(f"if {'eh != 0' if pre else checks[0][0]}:", 1)
            add(f"which = {n_progs + 1}", 2)
            add(f"kind = {kind}", 2)
            add("offset = 0  # the step completed: the state stays after it", 2)
            add("status = 2", 2)
            add("break", 2)
        add(f"_st(buf, {work + n_progs}, h)  # WORK + {n_progs}", 1)
        add("if h != 0.0:", 1)
        add("status = 1", 2)
        add("break", 2)
    top(f"ibuf[{IB_STEPS}] = steps")
    if has_random:
        top(f"ibuf[{IB_RNG}] = rng")
    if until is not None:
        top("if status == 1:")
        top(f"    ibuf[{IB_HALTED}] = 1")
    if checked:
        top("if status == 2:")
        top("    return _fail(ibuf, which, kind, offset)")
    top("return 0")
    return lines


def _sample(gen: _Gen) -> list[str]:
    system = gen.system
    lay = Layout.of(system)
    x0 = lay.x0_offset
    sn = gen.slot_names
    host = system.host
    lines = [_decorator("_SAMPLE_SIG"), "def sample(buf, ibuf, inputs, outputs):"]
    lines.append('    """One host sample; the number of steps run, or -1 on a runtime error."""')

    def add(text: str, depth: int = 0) -> None:
        lines.append("    " * (1 + depth) + text)

    add(f"ibuf[{IB_LAST_STEPS}] = 0")
    add(f"ibuf[{IB_HALTED}] = 0")
    add(f"steps0 = ibuf[{IB_STEPS}]  # (s<i>: the values of slot i)")
    if host is None:
        add("if step(buf, ibuf, 1) != 0:")
        add(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - steps0", 1)
        add("return -1", 1)
        add(f"ibuf[{IB_LAST_STEPS}] = 1")
        add("return 1")
        return lines
    if host.restore:
        add("# restore")
    for s in host.restore:
        add(f"_st(buf, {sn[s]}, _ld(buf, {x0 + s}))  # X0 + {sn[s]}")
    if host.inputs:
        add("# inputs")
    for i, s in enumerate(host.inputs):
        add(f"_st(buf, {sn[s]}, _ld(inputs, {i}))")
    sched = specialise.schedule(system, ieee=not gen.checked)
    add("done = 0")
    if sched is not None:
        lines.extend(_fast_sample(gen, sched))
    if host.until is None:
        add(f"if step(buf, ibuf, {host.max_steps} - done) != 0:")
        add(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - steps0", 1)
        add("return -1", 1)
        add(f"k = ibuf[{IB_STEPS}] - steps0")
    else:
        cond = safe_comment(expr_text(host.until, system), 100)
        add(f"# run until {cond}, at most {host.max_steps} steps (the step checks it)")
        add(f"if ibuf[{IB_HALTED}] == 0 and done < {host.max_steps}:")
        add(f"ibuf[{IB_HALT_MODE}] = 1", 1)
        add(f"r = step(buf, ibuf, {host.max_steps} - done)", 1)
        add(f"ibuf[{IB_HALT_MODE}] = 0", 1)
        add("if r != 0:", 1)
        add(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - steps0", 2)
        add("return -1", 2)
        add(f"k = ibuf[{IB_STEPS}] - steps0")
    add(f"ibuf[{IB_LAST_STEPS}] = k")
    if host.outputs:
        add("# outputs")
    for j, s in enumerate(host.outputs):
        add(f"_st(outputs, {j}, _ld(buf, {sn[s]}))")
    add("return k")
    return lines


def _fast_sample(gen: _Gen, sched: specialise.Schedule) -> list[str]:
    """The specialised steps (:mod:`penps.specialise`): under the schedule's guards, values
    in locals, each step evaluating only the programs that can apply and gates only where
    the schedule left them open. A failing check leaves its step uncommitted; the state is
    then stored and the general step takes over from that step (and fails as always)."""
    system = gen.system
    lay = Layout.of(system)
    work = lay.work_offset
    sn = gen.slot_names
    progs = system.programs
    host = system.host
    assert host is not None
    until = host.until
    lines: list[str] = []
    nodes = sched.root.nodes()

    def add(text: str, depth: int) -> None:
        lines.append("    " * (1 + depth) + text)

    guard = [f"(_ld(buf, {gen.param_names[i]}) == {literal(v)})" for i, v in sched.params]
    guard += [f"(_ld(buf, {sn[i]}) == {literal(v)})" for i, v in sched.exact]
    guard += [f"(abs(_ld(buf, {sn[i]})) <= {literal(specialise.BOUND)})" for i in sched.bounded]
    active = [p for p in progs if sched.may_apply(p.index)]
    touched = sorted({s for p in active for s in (*p.reads, *(t for t, _ in p.repartition))})
    used = set(touched)
    params: set[int] = set()
    for nd in nodes:
        for p in progs:
            if nd.status[p.index] == specialise.GATED and p.enzyme is not None:
                used.add(p.enzyme)
            if nd.status[p.index] != specialise.IDLE:
                params.update(params_read(p.production))
    if until is not None:
        used |= set(reads_of(until))
        params.update(params_read(until))
    add("# the specialised steps (penps.specialise), under these assumptions:", 0)
    add("if " + (" & ".join(guard) or "True") + ":", 0)
    for i in sorted(params):
        add(f"p{i} = _ld(buf, {gen.param_names[i]})", 1)
    for i in sorted(used):
        add(f"s{i} = _ld(buf, {sn[i]})", 1)
    counter = [0]

    def node(step: specialise.Step, depth: int) -> None:
        counter[0] += 1
        k = counter[0]
        add(f"# specialised step, node {k}", depth)
        flags: dict[int, str] = {}
        for p in progs:
            if step.status[p.index] != specialise.GATED:
                continue
            flag = f"g{p.index}_{k}"
            flags[p.index] = flag
            if p.enzyme is None or not p.reads:
                add(f"{flag} = True", depth)
                continue
            low = f"s{p.reads[0]}"
            for j, r in enumerate(p.reads[1:]):
                add(f"m{p.index}_{k}_{j} = _sel(s{r} < {low}, s{r}, {low})", depth)
                low = f"m{p.index}_{k}_{j}"
            add(f"{flag} = s{p.enzyme} > {low}", depth)
        add(f"bad{k} = False", depth)
        for p in progs:
            st = step.status[p.index]
            if st == specialise.IDLE:
                continue
            f = f"f{p.index}_{k}"
            d = depth
            if st == specialise.GATED:
                add(f"{f} = 0.0", depth)
                add(f"if {flags[p.index]}:", depth)
                d = depth + 1
            body, checks = gen.value(
                specialise.simplify(p.production, sched, step.start), 1 + d, f, True
            )
            lines.extend(body)
            if checks:
                add(f"bad{k} = bad{k} | {_any([c for c, _ in checks])}", d)
        add(f"if not bad{k}:", depth)
        d = depth + 1
        readers = step.consumers(system)
        changed = step.changed(system)
        for i in changed:
            who = readers.get(i, [])
            if any(step.status[pi] == specialise.ACTIVE for pi in who):
                base = "0.0"
            elif who:
                base = f"_sel({' | '.join(flags[pi] for pi in who)}, 0.0, s{i})"
            else:
                base = f"s{i}"
            terms = [base]
            for p in progs:
                st = step.status[p.index]
                if st == specialise.IDLE:
                    continue
                for t, w in p.repartition:
                    if t != i:
                        continue
                    f = f"f{p.index}_{k}"
                    share = f if w == 1.0 else f"{literal(w)} * {f}"
                    terms.append(
                        share
                        if st == specialise.ACTIVE
                        else f"_sel({flags[p.index]}, {share}, _NEG0)"
                    )
            add(f"n{i}_{k} = {' + '.join(terms)}", d)
        if until is not None:
            # the halting condition on the new values (before they are committed)
            new = {i: f"n{i}_{k}" for i in changed}

            def rename(line: str) -> str:
                return re.sub(r"\bs(\d+)\b", lambda m: new.get(int(m.group(1)), m.group(0)), line)

            body, checks = gen.value(until, 1 + d, f"h{k}", True)
            lines.extend(rename(line) for line in body)
            if checks:
                add(f"if not ({rename(_any([c for c, _ in checks]))}):", d)
                d += 1
        for i in changed:
            add(f"s{i} = n{i}_{k}", d)
        add("done += 1", d)
        for p in progs:
            st = step.status[p.index]
            if st == specialise.ACTIVE:
                add(f"_st(buf, {work + p.index}, f{p.index}_{k})", d)
            elif st == specialise.GATED:
                add(f"if {flags[p.index]}:", d)
                add(f"_st(buf, {work + p.index}, f{p.index}_{k})", d + 1)
        if until is not None:
            add(f"_st(buf, {work + len(progs)}, h{k})", d)
            add(f"if h{k} != 0.0:", d)
            add(f"ibuf[{IB_HALTED}] = 1", d + 1)
            add("else:", d)
            d += 1
        children(step, k, d)

    def children(step: specialise.Step, k: int, depth: int) -> None:
        def pick(j: int, bits: int, d: int) -> None:
            if j == len(step.forks):
                child = step.children[bits]
                if child is None:
                    add("pass", d)
                else:
                    node(child, d)
                return
            add(f"if g{step.forks[j]}_{k}:", d)
            pick(j + 1, bits | 1 << j, d + 1)
            add("else:", d)
            pick(j + 1, bits, d + 1)

        pick(0, 0, depth)

    node(sched.root, 1)
    for i in touched:
        add(f"_st(buf, {sn[i]}, s{i})", 1)
    add(f"ibuf[{IB_STEPS}] = ibuf[{IB_STEPS}] + np.uint64(done)", 1)
    return lines
