"""Code generation: IR -> the text of a plain Python module of numba-jitted kernels.

The module implements the compiled-kernel contract (see ``docs/semantics.md``):
``init(buf)``, ``step(buf, ibuf, n)`` and ``sample(buf, ibuf, inputs, outputs)``, each
``@numba.njit`` with an explicit signature and ``cache=True``. The code is straight-line:
the same floating-point operations in the same order as the reference interpreter
(:mod:`penps.engines.interp`), so traces agree bit for bit.

``step`` is written stage by stage, as the semantics runs a step (one function each, below):
:func:`_choose` (gates and draws on the start-of-step values: each program's activity
flag), :func:`_produce` (the production values, consuming what they read), :func:`_check`
(the checks of the checked arithmetic, folded into one test per step), :func:`_distribute`
(the shares, in program order) and :func:`_halt` (the halting condition). Lines go through
an :class:`penps.codegen.emitter.Emitter`, which owns the indentation; expressions through the
:class:`penps.codegen.emitter.ExprWriter` the C back end uses too.

Shape of ``step`` (each choice measured on PIDMC and the examples; see ``_step``): the
state is in locals for the whole call (loaded before the loop over the
steps, stored after it), so that one step's new values reach the next through registers,
not through a store and a reload of ``buf``; gates are computed once per distinct
(enzyme, read set) with branch-free minima; each run of consecutive programs sharing an
activity flag is one branch (the membrane's phases repeat, so these predict well), except
runs chosen by a random draw, which are branch-free selects; checks are folded into one
test per step; nothing does reference counting (``_nrt=False``), and float64 loads and
stores go through three tiny intrinsics that numba compiles faster than ``buf[i]``.

A large model (more than :data:`SPLIT_PROGRAMS` programs) gets the same stages in chunks
of functions (:func:`_split_step`): numba's compile time grows faster than linearly in the
size of one function, and linearly in the number of small ones.

Safety: nothing from a model reaches the text except
- slot and parameter names that match ``[A-Za-z_][A-Za-z0-9_]{0,39}`` (prefixed, so no
  keyword or builtin can be shadowed; other names become ``SLOT_<i>`` / ``PARAM_<i>``),
- numbers, printed by ``repr(float)``,
- comments, reduced to printable ASCII (so a comment can never end its line early).
Operators and functions come from fixed tables; anything else is refused.
"""

from __future__ import annotations

import itertools
import math
import re
import sys
import textwrap
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from typing import Any

from .. import ir
from ..engines.interp import params_read
from ..frontend.lower import expr_text, reads_of
from ..functions import FUNCTIONS
from ..kernel import (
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
from ..version import __version__
from . import specialise
from .emitter import Emitter, ExprWriter, Syntax, njit_decorator, pairwise, program_text
from .target import EmitOptions, Target

_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]{0,39}")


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


#: How the generated module writes an expression (:mod:`penps.codegen.emitter`).
NUMBA = Syntax(
    literal=literal,
    code=lambda f: f.numba,
    temp="{name} = {value}",
    assign="{name} = {value}",
    compare="np.float64({a} {op} {b})",
    power="({a} ** {b})",
    both="({a}) & ({b})",
    floor="np.floor({x})",
    select="_sel({c}, {a}, {b})",
    nonfinite="{x} - {x} != 0.0",
    unfolded="np.float64({x})",
)


class _Expr(ExprWriter):
    """Checks are collected, not branched on: each is a branch-free boolean expression, and
    the caller folds them (``|`` for "any", or ``max(cond_i * code_i)`` for "which first").
    The generated functions then have few branches for numba to put into SSA form (the
    cost of compiling grows with branches times reassigned names) and none for the CPU
    to mispredict."""

    def __init__(self, gen: _Gen, out: Emitter, local: bool = False):
        # local: read slots and parameters from the step's locals s<i>, p<i>
        sn, pn = gen.slot_names, gen.param_names
        super().__init__(
            NUMBA,
            out,
            gen.checked,
            gen.fresh,
            (lambda i: f"s{i}") if local else (lambda i: f"_ld(buf, {sn[i]})"),
            (lambda i: f"p{i}") if local else (lambda i: f"_ld(buf, {pn[i]})"),
        )
        self.checks: list[tuple[str, int]] = []  # (boolean expression, kind), in order

    def on_check(self, condition: str, kind: int) -> None:
        self.checks.append((condition, kind))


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
        # local: the slots the step keeps in locals for the whole call (``s<i>`` the
        # slot's value, ``y<i>`` its new value during a step), loaded before the loop and
        # stored after it (:func:`_step_function`): those no branch of the step changes
        # (measured: slots updated inside branches are faster in ``buf``, whose stores
        # stay in their branch, than as locals merged after each one). The others, and
        # the workspace, are read and written in ``buf`` as the programs apply.
        self.local: frozenset[int] = frozenset()

    def ld(self, slot: int) -> str:
        """A slot's current value within the step's stages (after its consumption)."""
        return f"y{slot}" if slot in self.local else f"_ld(buf, {self.slot_names[slot]})"

    def st(self, slot: int, value: str) -> str:
        if slot in self.local:
            return f"y{slot} = {value}"
        return f"_st(buf, {self.slot_names[slot]}, {value})"

    def acc(self, slot: int, value: str) -> str:
        if slot in self.local:
            return f"y{slot} = y{slot} + {value}"
        return f"_acc(buf, {self.slot_names[slot]}, {value})"

    def ld_work(self, k: int) -> str:
        return f"_ld(buf, {Layout.of(self.system).work_offset + k})"

    def st_work(self, k: int, value: str) -> str:
        return f"_st(buf, {Layout.of(self.system).work_offset + k}, {value})  # WORK + {k}"

    def fresh(self) -> str:
        self.counter += 1
        return f"t{self.counter}"

    def value(
        self,
        out: Emitter,
        e: ir.IExpr,
        target: str,
        local: bool = False,
        slot: dict[int, str] | None = None,
    ) -> list[tuple[str, int]]:
        """Write ``target = e`` to ``out``; its checks, in evaluation order (the finiteness
        of the value last). ``slot``: names read instead of some slots' locals."""
        w = _Expr(self, out, local)
        if slot:
            plain = w.slot
            w.slot = lambda i: slot.get(i) or plain(i)
        w.value(e, target)
        return w.checks

    def writer(self, out: Emitter) -> _Expr:
        """An expression writer over the step's locals (for the choice's temporaries)."""
        return _Expr(self, out, local=True)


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


def _share(f: str, weight: float) -> str:
    """Program value ``f`` times a normalised repartition weight (1.0: ``f`` itself)."""
    return f if weight == 1.0 else f"{literal(weight)} * {f}"


def _branch(out: Emitter, header: str | None) -> AbstractContextManager[object]:
    """``out.block(header)``, or the body at this indentation when there is no header."""
    return out.block(header) if header is not None else nullcontext()


def generate(system: ir.IRSystem, ieee: bool = False) -> str:
    """The generated module's text (deterministic for a given IR and mode)."""
    gen = _Gen(system, checked=not ieee)
    out = Emitter()
    out.extend(_module_header(gen, ieee))
    out("", "")
    out.extend(_select_helper())
    out("", "")
    out.extend(_fail_helper())
    out("", "")
    out.extend(_init(gen))
    out("", "")
    step = _step(gen)
    if gen.header:
        out.extend(gen.header)
        out("", "")
    out.extend(step)
    out("", "")
    out.extend(_sample(gen))
    return out.text()


def _module_header(gen: _Gen, ieee: bool) -> list[str]:
    """The comment naming the source and versions, the imports and the named constants."""
    import numba  # only for the version in the header

    system = gen.system
    lay = Layout.of(system)
    py = ".".join(str(v) for v in sys.version_info[:3])
    out = Emitter()
    out(
        "# Generated by penps; do not edit (regenerate with `penps compile --emit python`).",
        f"# source: {safe_comment(system.file)}",
        f"# source sha256: {system.source_hash}",
        f"# system: {safe_comment(system.name)}",
        f"# penps {__version__}, numba {numba.__version__}, python {py}",
        f"# arithmetic: {'ieee (inf/nan propagate)' if ieee else 'checked (runtime errors)'}",
        '"""Compiled ENPS kernels: init(buf), step(buf, ibuf, n), sample(buf, ibuf, in, out)."""',
        "",
        "import math",
        "",
        "import numba",
        "import numpy as np",
        "",
        f"N_SLOTS = {lay.n_slots}",
        f"N_PARAMS = {lay.n_params}",
        f"N_PROGRAMS = {lay.n_programs}",
        f"X0 = {lay.x0_offset}  # buf[X0 + i]: initial value of slot i",
        f"PARAMS = {lay.param_offset}",
        f"WORK = {lay.work_offset}  # buf[WORK + p]: last production value of program p",
        f"BUF_LEN = {lay.buf_len}",
        "",
        "# state slots: buf[X_<name>]",
    )
    for s, cname in zip(system.slots, gen.slot_names, strict=True):
        out(f"{cname} = {s.index}  # {s.kind} {safe_comment(s.name, 60)}")
    if system.params:
        out("# parameters: buf[P_<name>]")
    for p, cname in zip(system.params, gen.param_names, strict=True):
        out(f"{cname} = {lay.param_offset + p.index}  # default {literal(p.default)}")
    out(
        "",
        f"_GAMMA = np.uint64({SPLITMIX_GAMMA:#x})",
        f"_M1 = np.uint64({SPLITMIX_M1:#x})",
        f"_M2 = np.uint64({SPLITMIX_M2:#x})",
        "_S11 = np.uint64(11)",
        "_S27 = np.uint64(27)",
        "_S30 = np.uint64(30)",
        "_S31 = np.uint64(31)",
        "_ONE = np.uint64(1)",
        "_TWO_M53 = 2.0**-53",
        "_DEG = math.pi / 180.0",
        "_HALF_PI = math.pi / 2.0",
        "_NEG0 = -0.0  # the share of an idle program: x + -0.0 == x for every x",
        "",
        "_INIT_SIG = numba.int64(numba.float64[::1])",
        "_STEP_SIG = numba.int64(numba.float64[::1], numba.uint64[::1], numba.int64)",
        "_FAIL_SIG = numba.int64(numba.uint64[::1], numba.int64, numba.int64, numba.int64)",
        "_SAMPLE_SIG = numba.int64(",
        "    numba.float64[::1], numba.uint64[::1], numba.float64[::1], numba.float64[::1]",
        ")",
    )
    return out.lines


def _fail_helper() -> list[str]:
    return [
        njit_decorator("_FAIL_SIG", wrapper=False),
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
        "@numba.extending.intrinsic",
        "def _bits(typingctx, x):",
        '    """The 64 bits of a float64, as an int64 (equal bits: the same double)."""',
        "    sig = numba.int64(numba.float64)",
        "",
        "    def codegen(context, builder, signature, args):",
        "        return builder.bitcast(args[0], context.get_value_type(signature.return_type))",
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
        "",
        "    def _bits(x):",
        "        a = np.array([x], dtype=np.float64)",
        "        return int(a.view(np.int64)[0])",
    ]


def _init(gen: _Gen) -> list[str]:
    """``init(buf)``; for a model of many computed initial values (more than
    :data:`SPLIT_PROGRAMS`), in chunks of functions of their own, as a split step."""
    system = gen.system
    out = Emitter()
    computed = [i for i, e in enumerate(system.init) if not _literal_value(e)]
    if len(computed) <= SPLIT_PROGRAMS:
        out(njit_decorator("_INIT_SIG"), "def init(buf):")
        with out.block():
            out('"""Compute the initial values buf[X0:X0+N_SLOTS] from the parameters."""')
            _initial_values(gen, out, range(len(system.slots)))
        return out.lines
    cuts = [0] + computed[CHUNK_PROGRAMS::CHUNK_PROGRAMS] + [len(system.slots)]
    for c, (lo, hi) in enumerate(itertools.pairwise(cuts)):
        out(njit_decorator(None, wrapper=False), f"def _init{c}(buf):")
        with out.block():
            out(f'"""The initial values of slots {lo} to {hi - 1}; 1 if one is not finite."""')
            _initial_values(gen, out, range(lo, hi))
        out("", "")
    out(njit_decorator("_INIT_SIG"), "def init(buf):")
    with out.block():
        out('"""Compute the initial values buf[X0:X0+N_SLOTS] from the parameters."""')
        out("bad = _init0(buf)")
        for c in range(1, len(cuts) - 1):
            out(f"bad = bad | _init{c}(buf)")
        out("return bad")
    return out.lines


def _literal_value(e: ir.IExpr) -> bool:
    return isinstance(e, ir.Const) and math.isfinite(e.value)


def _initial_values(gen: _Gen, out: Emitter, slots: Sequence[int]) -> None:
    """Store the initial values of ``slots``; return 1 if one failed a check, else 0."""
    x0 = Layout.of(gen.system).x0_offset
    conds: list[str] = []
    for i in slots:
        e, cname = gen.system.init[i], gen.slot_names[i]
        if isinstance(e, ir.Const) and _literal_value(e):
            out(f"_st(buf, {x0 + i}, {literal(e.value)})  # X0 + {cname}")
            continue
        conds += [c for c, _ in gen.value(out, e, f"v{i}")]
        out(f"_st(buf, {x0 + i}, v{i})  # X0 + {cname}")
    if 0 < len(conds) <= 16:
        # 1 if any value failed a check (the runtime asks the interpreter what and where)
        out(f"return np.int64({_any(conds)})")
    elif conds:
        # a few checks per line, not one expression of thousands (Python's compiler
        # recurses once per operator)
        out("bad = False")
        for at in range(0, len(conds), 16):
            out(f"bad = bad | {_any(conds[at : at + 16])}")
        out("return np.int64(bad)")
    else:
        out("return 0")


# ---------------------------------------------------------------- step: choose


@dataclass
class _Choice:
    """What the choice leaves for the other stages: each program's activity flag (the name
    of a local; None: the program always applies), the flags that depend on a random draw,
    and the name of the generator's state after the draws."""

    act: dict[int, str | None] = field(default_factory=dict)
    random_flags: set[str | None] = field(default_factory=set)
    rng: str = "rng"


#: Programs of one membrane, the unit of the choice (a whole membrane, or for an
#: enzymatic or parallel one, whose programs are chosen one by one, a stretch of it).
_Part = tuple[ir.IRMembrane, Sequence[int]]

#: A gate: its enzyme and what its program reads.
_GateKey = tuple[int, tuple[int, ...]]


class _Gates:
    """Each distinct gate (enzyme, read set) compared once, each minimum computed once.

    A gate's flag is named after the first program that has it, ``a<p>``, unless the choice
    then overwrites ``a<p>`` with that program's own activity (a random draw, a sequential
    or one-parallel choice) while another program still reads the gate: those gates, the
    keys of ``apart``, are named ``gate<p>`` instead."""

    def __init__(self, w: _Expr, apart: set[_GateKey]):
        self.w = w
        self.apart = apart
        self.mins: dict[tuple[int, ...], str] = {}
        self.gates: dict[_GateKey, str] = {}
        self.guards: dict[str, str] = {}  # repr of a guard -> the flag computed for it

    def minimum(self, reads: tuple[int, ...]) -> str:
        # the minimum over what F reads, first of equals as in the interpreter; a read set
        # that extends one already computed starts from it
        if reads in self.mins:
            return self.mins[reads]
        if len(reads) == 1:
            low = f"s{reads[0]}"
        else:
            low = self.minimum(reads[:-1])
            r = reads[-1]
            low = self.w.temp(f"_sel(s{r} < {low}, s{r}, {low})")
        self.mins[reads] = low
        return low

    def gate(self, p: ir.IRProgram) -> str:
        """The name of the flag ``enzyme > min(reads)`` of ``p``, and its guard if it has
        one ("" if it has neither)."""
        flag = self.enzyme_gate(p)
        if p.guard is None:
            return flag
        # a guard: IEEE arithmetic (it never fails), computed once for the programs that
        # have the same one (repr tells -0.0 from 0.0); no choice overwrites its flag
        w = self.w
        key = repr(p.guard)
        guard = self.guards.get(key)
        if guard is None:
            guard = self.guards[key] = f"u{p.index}"
            checked, w.checked = w.checked, False
            try:
                w.out(f"{guard} = {_truth(w, p.guard)}  # the guard")
            finally:
                w.checked = checked
        if not flag:
            return guard
        w.out(f"b{p.index} = {flag} & {guard}")
        return f"b{p.index}"

    def enzyme_gate(self, p: ir.IRProgram) -> str:
        """The name of the flag ``enzyme > min(reads)`` of ``p`` ("" if it has no gate)."""
        if p.enzyme is None or not p.reads:
            return ""
        key = (p.enzyme, p.reads)
        if key not in self.gates:
            low = self.minimum(p.reads)
            flag = f"gate{p.index}" if key in self.apart else f"a{p.index}"
            self.w.out(f"{flag} = s{p.enzyme} > {low}")
            self.gates[key] = flag
        return self.gates[key]


_COMPARE = ("<", "<=", ">", ">=", "==", "!=")


def _is_condition(e: ir.IExpr) -> bool:
    """Whether ``e`` is always 0.0 or 1.0 as :func:`penps.frontend.lower` writes a guard's
    ``and`` (a product), ``or`` (a sum compared with 0) and ``not`` (``== 0``)."""
    if not isinstance(e, ir.Bin):
        return False
    if e.op in _COMPARE:
        return True
    return e.op == "*" and _is_condition(e.left) and _is_condition(e.right)


def _truth(w: _Expr, e: ir.IExpr) -> str:
    """``e != 0.0`` as a Boolean expression: comparisons, and ``and``/``or``/``not`` of
    conditions as ``&``/``|``/``^ True`` (exact, each operand 0.0 or 1.0, every one
    evaluated), with no conversion to a number and back (a shorter chain for the CPU)."""
    if isinstance(e, ir.Bin):
        zero = isinstance(e.right, ir.Const) and e.right.value == 0.0
        if e.op == "==" and zero and _is_condition(e.left):
            return f"({_truth(w, e.left)} ^ True)"
        if e.op == "*" and _is_condition(e.left) and _is_condition(e.right):
            return f"({_truth(w, e.left)} & {_truth(w, e.right)})"
        if e.op == ">" and zero and isinstance(e.left, ir.Bin) and e.left.op == "+":
            a, b = e.left.left, e.left.right
            if _is_condition(a) and _is_condition(b):
                return f"({_truth(w, a)} | {_truth(w, b)})"
        if e.op in _COMPARE:
            return f"({w.expr(e.left)} {e.op} {w.expr(e.right)})"
    return f"({w.expr(e)} != 0.0)"


def _apart(progs: Sequence[ir.IRProgram], parts: Sequence[_Part]) -> set[_GateKey]:
    """The gates of ``parts`` that a program reads after the choice overwrote the flag of
    the first program having it: a random membrane's draw overwrites at once, a sequential
    one after counting the active programs, a one-parallel one after its greedy pass (so
    only a later membrane reads the overwritten flag)."""
    first: dict[_GateKey, ir.IRMembrane] = {}
    apart: set[_GateKey] = set()
    for m, members in parts:
        for pi in members:
            p = progs[pi]
            if p.enzyme is None or not p.reads:
                continue
            key = (p.enzyme, p.reads)
            if key not in first:
                first[key] = m
                continue
            owner = first[key]
            drawn = owner.mode == ir.RANDOM and len(owner.programs) > 1
            later = owner.mode == ir.ONE_PARALLEL and owner is not m
            if drawn or later or owner.mode == ir.SEQUENTIAL:
                apart.add(key)
    return apart


def _choose(gen: _Gen, out: Emitter, parts: Sequence[_Part]) -> _Choice:
    """Stage 1, on start-of-step values: the draws of random membranes (one per membrane,
    splitmix64), the gates, and the choice of sequential and one-parallel membranes."""
    w = gen.writer(out)
    gates = _Gates(w, _apart(gen.system.programs, parts))
    choice = _Choice()
    for m, members in parts:
        _choose_membrane(gen, w, gates, m, members, choice)
    return choice


def _choose_membrane(
    gen: _Gen, w: _Expr, gates: _Gates, m: ir.IRMembrane, members: Sequence[int], choice: _Choice
) -> None:
    out = w.out
    progs = gen.system.programs
    out(f"# membrane {safe_comment(m.name, 60)}: {m.mode}")
    chosen: dict[int, str] = {}
    if m.mode == ir.RANDOM and len(m.programs) == 1:
        # a draw among one program always picks it (the uniform value is < 1): only the
        # generator's state advances
        q = f"q{m.index}"
        out(f"{q} = {choice.rng} + _GAMMA  # splitmix64 (the draw itself is not needed)")
        choice.rng = q
    elif m.mode == ir.RANDOM:
        r, choice.rng = _draw(out, choice.rng, f"{m.index}", literal(float(len(m.programs))))
        for j, pi in enumerate(m.programs):
            chosen[pi] = f"({r} == {j})"
    gate_of: dict[int, str] = {}
    for pi in members:
        gate = gate_of[pi] = gates.gate(progs[pi])
        if pi in chosen:
            out(f"a{pi} = {chosen[pi]} & {gate}" if gate else f"a{pi} = {chosen[pi]}")
            choice.act[pi] = f"a{pi}"
            choice.random_flags.add(f"a{pi}")
        elif m.mode not in (ir.SEQUENTIAL, ir.ONE_PARALLEL):
            choice.act[pi] = gate or None
    if m.mode == ir.SEQUENTIAL:
        choice.rng = _sequential(w, m, gate_of, choice.rng, choice.act)
        choice.random_flags.update(f"a{pi}" for pi in m.programs)  # at most one applies
    elif m.mode == ir.ONE_PARALLEL:
        choice.rng = _one_parallel(gen, w, m, gate_of, choice.rng, choice.act)


def _draw(out: Emitter, rng: str, tag: str, n: str) -> tuple[str, str]:
    """One splitmix64 draw from the generator state ``rng``: lines computing the index
    ``int(u * n)`` into ``r<tag>``; returns (index name, new state name)."""
    q, r = f"q{tag}", f"r{tag}"
    out(
        f"{q} = {rng} + _GAMMA  # splitmix64",
        f"za{tag} = ({q} ^ ({q} >> _S30)) * _M1",
        f"zb{tag} = (za{tag} ^ (za{tag} >> _S27)) * _M2",
        f"zc{tag} = zb{tag} ^ (zb{tag} >> _S31)",
        f"{r} = int(np.float64(zc{tag} >> _S11) * _TWO_M53 * {n})",
    )
    return r, q


def _sequential(
    w: _Expr, m: ir.IRMembrane, gate_of: dict[int, str], rng: str, act: dict[int, str | None]
) -> str:
    """Flags ``a<p>`` of a sequential membrane: one draw, the k-th active program applies.

    ``k<m>_<j>`` counts the active programs before position j (straight-line, no branch);
    the draw scales by the count of active programs (1 when none is, and then none applies).
    """
    out = w.out
    t = m.index
    out(f"k{t}_0 = 0")
    for j, pi in enumerate(m.programs):
        gate = gate_of[pi]
        out(f"k{t}_{j + 1} = k{t}_{j} + " + (f"np.int64({gate})" if gate else "1"))
    n = len(m.programs)
    r, rng = _draw(out, rng, f"{t}", f"np.float64(max(k{t}_{n}, 1))")
    for j, pi in enumerate(m.programs):
        gate = gate_of[pi]
        pick = f"(k{t}_{j} == {r})"
        out(f"a{pi} = {gate} & {pick}" if gate else f"a{pi} = {pick}")
        act[pi] = f"a{pi}"
    return rng


def _one_parallel(
    gen: _Gen,
    w: _Expr,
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
        r, rng = _draw(w.out, rng, f"{t}_{i}", literal(float(i + 1)))
        picked = " + ".join(f"{order[j]} * np.int64({r} == {j})" for j in range(i + 1))
        new_i = w.temp(picked)  # order[j]
        for j in range(i):
            order[j] = w.temp(f"{order[j]} + np.int64({r} == {j}) * ({order[i]} - {order[j]})")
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
            taken[q] = w.temp(now if taken[q] == "False" else f"{taken[q]} | ({now})")
    for q, pi in enumerate(m.programs):
        w.out(f"a{pi} = {taken[q]}")
        act[pi] = f"a{pi}"
    return rng


# ---------------------------------------------------------------- step: the plan


@dataclass
class _Plan:
    """How the programs are laid out in the step, decided from the choice: ``runs`` of
    consecutive programs with one activity flag (one branch each), the runs evaluated
    branch-free and selected (keyed by their first program), and the ``direct`` slots that
    no branch touches (their new value is one expression, stored once per step)."""

    runs: list[list[int]]
    selected: set[int]
    direct: list[int]


def _runs(progs: Sequence[ir.IRProgram], act: dict[int, str | None]) -> list[list[int]]:
    """Consecutive programs with the same activity flag (None: always), in program order."""
    runs: list[list[int]] = []
    for p in progs:
        if runs and act[runs[-1][0]] == act[p.index]:
            runs[-1].append(p.index)
        else:
            runs.append([p.index])
    return runs


def _plan(
    progs: Sequence[ir.IRProgram], choice: _Choice, members: Sequence[int], direct: bool = True
) -> _Plan:
    """The plan for the programs ``members`` (indices into ``progs``); without ``direct``
    every share goes through ``buf`` (the split step's distribute functions)."""
    act = choice.act
    runs = _runs([progs[pi] for pi in members], act)
    # A run chosen by a random draw is evaluated branch-free when that is cheap: its
    # branch would be mispredicted about every other step. Its values are then computed
    # whether or not it applies and selected: 0.0 for the checks, -0.0 as the share of
    # an idle program (x + -0.0 == x for every x), the slot's current value when it is
    # not consumed.
    selected = {
        run[0]
        for run in runs
        if act[run[0]] in choice.random_flags and all(_is_cheap(progs[pi].production) for pi in run)
    }
    # Slots that no branch touches get their new value in registers, stored once per
    # step at its end (no chain of stores and reloads of one slot through memory).
    in_branch = {pi for run in runs if run[0] not in selected and act[run[0]] for pi in run}
    touched_by_branch = {
        s for pi in in_branch for s in (*progs[pi].reads, *(t for t, _ in progs[pi].repartition))
    }
    if not direct:
        return _Plan(runs, selected, [])
    every = {
        s for pi in members for s in (*progs[pi].reads, *(t for t, _ in progs[pi].repartition))
    }
    return _Plan(runs, selected, sorted(every - touched_by_branch))


# ---------------------------------------------------------------- step: produce


def _program_comment(out: Emitter, system: ir.IRSystem, p: ir.IRProgram) -> None:
    """Two comment lines naming the program's source place and showing it."""
    where, text = program_text(system, p)
    out(f"# {safe_comment(where, 100)}", f"#   {safe_comment(text)}")


def _produce(
    gen: _Gen, out: Emitter, choice: _Choice, plan: _Plan, consume: bool = True
) -> tuple[dict[int, str], list[int]]:
    """Stage 2: each run's production values from the start-of-step locals (``f<p>``, 0.0
    when idle), each program's checks folded into the step's error code ``err``, and what
    the run reads consumed (its new value ``y<slot>``, or buf[slot] in a split step, set to
    0.0: the productions read the start-of-step locals).

    Returns the name each program's value has for the checks (``g<p>`` for a selected one:
    0.0 when idle) and the programs whose only check is that the value is finite (checked
    once per step, all together, by :func:`_check`)."""
    system = gen.system
    progs = system.programs
    n_progs = len(progs)
    value = {p.index: f"f{p.index}" for p in progs}  # what the checks see
    finite_only: list[int] = []
    for run in plan.runs:
        flag = choice.act[run[0]]
        selected = run[0] in plan.selected
        header = None
        if flag is not None and not selected:
            out(" = ".join(f"f{pi}" for pi in run) + " = 0.0")
            header = f"if {flag}:"
        with _branch(out, header):
            for pi in run:
                p = progs[pi]
                _program_comment(out, system, p)
                checks = gen.value(out, p.production, f"f{pi}", local=True)
                if selected and checks:
                    value[pi] = f"g{pi}"
                    out(f"g{pi} = _sel({flag}, f{pi}, 0.0)")
                    checks = [(f"{flag} & ({c})", k) for c, k in checks]
                if len(checks) == 1 and checks[0][1] == NONFINITE_KIND:
                    finite_only.append(pi)
                elif checks:
                    pre, kind = _first_failure(checks, f"c{pi}")
                    out(*pre)
                    cond = f"c{pi} != 0" if pre else checks[0][0]
                    out(f"err = max(err, ({cond}) * ({4 * (n_progs - pi)} + {kind}))")
            if consume:
                _consume_run(gen, out, flag if selected else None, run, plan.direct)
    return value, finite_only


def _consume_run(
    gen: _Gen, out: Emitter, select: str | None, run: list[int], direct: Sequence[int] = ()
) -> None:
    """What the programs of ``run`` read becomes 0.0 (``select``: only where that flag
    holds, branch-free); a direct slot gets its new value whole, later."""
    consumed: list[int] = []
    for pi in run:
        consumed += [s for s in gen.system.programs[pi].reads if s not in consumed]
    for slot in consumed:
        if slot in direct:
            continue
        if select is not None:
            out(gen.st(slot, f"_sel({select}, 0.0, {gen.ld(slot)})"))
        else:
            out(gen.st(slot, "0.0"))


# ---------------------------------------------------------------- step: check


def _check(
    gen: _Gen,
    out: Emitter,
    value: dict[int, str],
    finite_only: list[int],
    fin: str = "_FIN",
    stop: bool = True,
) -> None:
    """Stage 3, one test per step. The values that only need to be finite are summed (an
    idle program's is 0.0): a non-finite one makes the sum non-finite; only then, in
    program order, the first non-finite one is looked for (the sum of finite values may
    overflow too: then none is found and the step goes on). The first failing program in
    program order has the largest code. ``stop``: then, on an error, stop the step
    (:func:`_stop`); ``fin``: the name of the module constant holding the codes."""
    n_progs = len(gen.system.programs)
    if finite_only:
        out(f"v0 = {_tree_sum([value[pi] for pi in finite_only])}")
    with _branch(out, "if (err != 0) | (v0 - v0 != 0.0):" if finite_only else None):
        if finite_only:
            out(f"v1 = ({', '.join(value[pi] for pi in finite_only)},)")
            with out.block(f"for j in range({len(finite_only)}):"):
                with out.block("if v1[j] - v1[j] != 0.0:"):
                    out(f"err = max(err, {fin}[j])", "break")
        if stop:
            _stop(gen, out, restore=True)
    if finite_only:
        codes = ", ".join(str(4 * (n_progs - pi) + NONFINITE_KIND) for pi in finite_only)
        gen.header.append(f"{fin} = ({codes},)  # error code of each value in the sum v0")


def _stop(gen: _Gen, out: Emitter, restore: bool) -> None:
    """On an error, leave the loop with the failing program and kind. ``restore``: the
    consumed slots kept in ``buf`` get their start-of-step values back first, so that the
    state is as at the start of the failing step (nothing of the step is in the locals)."""
    progs = gen.system.programs
    back = sorted({slot for p in progs for slot in p.reads} - gen.local) if restore else []
    with out.block("if err != 0:"):
        if len(back) > 4:
            # the consumed slots get their start-of-step values back (a loop: less code)
            out(f"v2 = ({', '.join(f's{r}' for r in back)})")
            with out.block(f"for j in range({len(back)}):"):
                out("_st(buf, _CON[j], v2[j])")
            gen.header.append(f"_CON = ({', '.join(map(str, back))})  # the slots to restore")
        else:
            for slot in back:
                out(f"_st(buf, {gen.slot_names[slot]}, s{slot})")
        out(
            f"which = {len(progs) + 1} - err // 4  # 1 + program index",
            "kind = err % 4",
            "offset = 1  # the failing step is the next one",
            "status = 2",
            "break",
        )


def _zero_reset(gen: _Gen, out: Emitter, direct: Sequence[int]) -> None:
    """The slots of zero-reset membranes (but the host's inputs) become 0.0, whether or not
    anything read them, once the step is known to succeed (a direct slot gets its new
    value whole, from 0.0: :func:`_direct_terms`)."""
    for m in gen.system.membranes:
        for slot in m.reset:
            if slot not in direct:
                out(gen.st(slot, "0.0") + "  # zero-reset")


# ---------------------------------------------------------------- step: distribute


def _distribute(gen: _Gen, out: Emitter, choice: _Choice, plan: _Plan) -> None:
    """Stage 4, in program order (so every slot receives its shares in the interpreter's
    order): one branch per run again, storing the workspace too; then the direct slots."""
    progs = gen.system.programs
    direct = set(plan.direct)
    for run in plan.runs:
        flag = choice.act[run[0]]
        if run[0] in plan.selected:
            for pi in run:
                out(gen.st_work(pi, f"_sel({flag}, f{pi}, {gen.ld_work(pi)})"))
                for target, wt in progs[pi].repartition:
                    if target not in direct:
                        share = _share(f"f{pi}", wt)
                        out(gen.acc(target, f"_sel({flag}, {share}, _NEG0)"))
            continue
        with _branch(out, f"if {flag}:" if flag is not None else None):
            for pi in run:
                out(gen.st_work(pi, f"f{pi}"))
                for target, wt in progs[pi].repartition:
                    if target not in direct:
                        out(gen.acc(target, _share(f"f{pi}", wt)))
    for s in plan.direct:
        out(gen.st(s, " + ".join(_direct_terms(gen, choice, s))))


def _direct_terms(gen: _Gen, choice: _Choice, s: int) -> list[str]:
    """The new value of a direct slot as terms to add left to right: its start value (0.0
    if consumed), then the shares in program order."""
    progs = gen.system.programs
    act = choice.act
    who = [p for p in progs if s in p.reads]
    if any(act[p.index] is None for p in who) or any(s in m.reset for m in gen.system.membranes):
        base = "0.0"
    elif who:
        flags = " | ".join(dict.fromkeys(str(act[p.index]) for p in who))
        base = f"_sel({flags}, 0.0, s{s})"
    else:
        base = f"s{s}"
    # consecutive shares from one random membrane: at most one of them applies, so adding
    # them one by one equals adding the one chosen (idle ones add -0.0), and nested
    # selects give that one without a chain of additions
    terms = [base]
    # (a program that sends two shares to the slot starts a new group: both apply)
    group: list[tuple[str, str]] = []  # (flag, share) of the current random run
    group_membrane = -1
    for p in progs:
        for target, wt in p.repartition:
            if target != s:
                continue
            share = _share(f"f{p.index}", wt)
            a = act[p.index]
            fresh = all(flag != a for flag, _ in group)
            if a in choice.random_flags and fresh and (not group or p.membrane == group_membrane):
                group.append((str(a), share))
                group_membrane = p.membrane
                continue
            if group:
                terms += _one_of(group)
                group = []
            if a in choice.random_flags:
                group.append((str(a), share))
                group_membrane = p.membrane
            else:
                terms.append(share if a is None else f"_sel({a}, {share}, _NEG0)")
    if group:
        terms += _one_of(group)
    return terms


# ---------------------------------------------------------------- step: halt


def _halt(gen: _Gen, out: Emitter, until: ir.IExpr) -> None:
    """Stage 5, in a sample's halt mode: the halting condition on the new state (its
    value stored in the workspace); a failing check is an error of the halting condition
    after the step (which stays done)."""
    n_progs = len(gen.system.programs)
    out(f"# halting condition: {safe_comment(expr_text(until, gen.system), 100)}")
    with out.block("if halt:"):
        checks = gen.value(out, until, "h", slot={i: f"s{i}" for i in gen.local})
        if checks:
            pre, kind = _first_failure(checks, "eh")
            out(*pre)
            with out.block(f"if {'eh != 0' if pre else checks[0][0]}:"):
                out(
                    f"which = {n_progs + 1}",
                    f"kind = {kind}",
                    "offset = 0  # the step completed: the state stays after it",
                    "status = 2",
                    "break",
                )
        out(gen.st_work(n_progs, "h"))
        with out.block("if h != 0.0:"):
            out("status = 1", "break")


# ---------------------------------------------------------------- step


def _reads(progs: Sequence[ir.IRProgram]) -> tuple[set[int], set[int]]:
    """The slots (what F reads, and the enzymes of gates) and parameters ``progs`` read."""
    used: set[int] = set()
    params: set[int] = set()
    for p in progs:
        used.update(p.reads)
        params.update(params_read(p.production))
        if p.enzyme is not None and p.reads:
            used.add(p.enzyme)
        if p.guard is not None:
            used.update(reads_of(p.guard))
            params.update(params_read(p.guard))
    return used, params


def _step(gen: _Gen) -> list[str]:
    """``step``: per step, the start-of-step values in locals, then the stages.

    1. choose: one compare per distinct (enzyme, read set), the minimum once per read set;
    2. produce: one branch per run of consecutive programs with the same activity flag
       computes their values from the start-of-step locals and consumes what they read;
    3. check: the checks folded into one error code, tested once per step;
    4. distribute: again one branch per run, in program order;
    5. halt (in a sample's halt mode): the halting condition.
    Branches here follow the membrane's own phases, which repeat, so they predict well;
    evaluating idle programs branch-free costs more than that (measured: PIDMC ~1.6x,
    Pavel & Buiu ~2x slower). Runs chosen by a random draw are the exception (their
    branch is a coin toss): they are computed anyway and selected. Slots that no branch
    touches get their new value as one expression, stored once per step.

    A model of more than :data:`SPLIT_PROGRAMS` programs gets :func:`_split_step`.
    """
    if is_split(gen.system):
        return _split_step(gen)
    system = gen.system
    progs = system.programs
    used, params = _reads(progs)
    out = Emitter()
    # every slot a step may change: what it consumes, its targets, the zero-reset slots
    written = {s for p in progs for s in (*p.reads, *(t for t, _ in p.repartition))}
    written |= {s for m in system.membranes for s in m.reset}
    host = system.host
    until: set[int] = set()
    if host is not None and host.until is not None:
        until = set(reads_of(host.until))
        params = params | set(params_read(host.until))  # read from the locals too
    # the choice and the plan, once for step and samples (its lines at no indentation,
    # written again at the loop's); the direct slots are those no branch changes
    chosen = Emitter()
    choice = _choose(gen, chosen, [(m, m.programs) for m in system.membranes if m.programs])
    plan = _plan(progs, choice, range(len(progs)))
    direct = set(plan.direct)
    # in locals for the whole call: the direct slots, and those no step changes
    local = direct | ((used | until) - written)

    def one_step() -> None:
        for i in sorted((used | direct) - gen.local):
            out(f"s{i} = _ld(buf, {gen.slot_names[i]})")
        out(*chosen.lines)
        if gen.checked:
            out("err = 0  # 4 * (N_PROGRAMS - p) + kind of the first failing program p")
        value, finite_only = _produce(gen, out, choice, plan)
        if gen.checked:
            _check(gen, out, value, finite_only)
        _zero_reset(gen, out, plan.direct)
        _distribute(gen, out, choice, plan)
        if direct:
            out("# the step is done: the new values of the slots in locals")
            out(*(f"s{i} = y{i}" for i in sorted(direct)))
        if choice.rng != "rng":
            out(f"rng = {choice.rng}")

    try:
        gen.local = frozenset(local)
        _step_function(gen, out, params, one_step, _Frame(sorted(local), sorted(direct)))
        if has_plain_samples(system):
            assert host is not None
            out("", "")
            # the host's inputs and outputs too, where no step changes them
            gen.local = frozenset(local | ((set(host.inputs) | set(host.outputs)) - written))
            stored = sorted(direct | (gen.local & set(host.inputs)))
            _samples_function(gen, out, params, one_step, _Frame(sorted(gen.local), stored))
    finally:
        gen.local = frozenset()
    return out.lines


@dataclass(frozen=True)
class _Frame:
    """What a step function keeps in locals for the whole call (:attr:`_Gen.local`): those
    slots (``s<i>``, loaded before the loop) and the ones stored back after it."""

    slots: list[int]
    stored: list[int]

    def load(self, gen: _Gen, out: Emitter) -> None:
        out("# the state in locals for the whole call")
        for i in self.slots:
            out(f"s{i} = _ld(buf, {gen.slot_names[i]})")

    def store(self, gen: _Gen, out: Emitter) -> None:
        for i in self.stored:
            out(f"_st(buf, {gen.slot_names[i]}, s{i})")


def has_plain_samples(system: ir.IRSystem) -> bool:
    """Whether the module has ``samples``: a host sample that is one step (no `restore`,
    no `run` line), and a step that is not split."""
    host = system.host
    return (
        host is not None
        and not host.restore
        and host.until is None
        and host.max_steps == 1
        and not is_split(system)
    )


def _samples_function(
    gen: _Gen, out: Emitter, params: set[int], one_step: Callable[[], None], frame: _Frame
) -> None:
    """``samples(buf, ibuf, inputs, outputs)``: ``sample`` for each row of ``inputs`` in one
    loop, the step's code inline (no call per sample); compiled on its first call. The
    buffers end as ``len(inputs)`` calls of ``sample`` leave them; returns the rows done
    (all of them, or the index of the one whose step failed)."""
    system = gen.system
    host = system.host
    assert host is not None
    checked = gen.checked
    has_random = any(ir.draws_per_step(m.mode, len(m.programs)) for m in system.membranes)
    out(njit_decorator(None), "def samples(buf, ibuf, inputs, outputs):")
    with out.block():
        out('"""sample() for each row of inputs; the rows done (a failing one: its index)."""')
        if has_random:
            out(f"rng = ibuf[{IB_RNG}]")
        for i in sorted(params):
            out(f"p{i} = _ld(buf, {gen.param_names[i]})")
        out(f"steps = ibuf[{IB_STEPS}]")
        if checked:
            out("status = 0  # 2: runtime error")
            out("which = kind = offset = 0")
        out("rows = 0")
        frame.load(gen, out)
        with out.block("for row in range(inputs.shape[0]):"):
            for j, slot in enumerate(host.inputs):
                if slot in gen.local:
                    out(f"s{slot} = inputs[row, {j}]")
                else:
                    out(f"_st(buf, {gen.slot_names[slot]}, inputs[row, {j}])")
            one_step()
            out("steps += _ONE")
            for j, slot in enumerate(host.outputs):
                value = f"s{slot}" if slot in gen.local else gen.ld(slot)
                out(f"outputs[row, {j}] = {value}")
            out("rows += 1")
        frame.store(gen, out)
        out(f"ibuf[{IB_STEPS}] = steps")
        if has_random:
            out(f"ibuf[{IB_RNG}] = rng")
        with out.block("if inputs.shape[0] > 0:"):
            out(f"ibuf[{IB_HALTED}] = 0")
            out(f"ibuf[{IB_LAST_STEPS}] = 1")
        if checked:
            with out.block("if status == 2:"):
                out(f"ibuf[{IB_LAST_STEPS}] = 0")
                out("_fail(ibuf, which, kind, offset)")
        out("return rows")


def _step_function(
    gen: _Gen,
    out: Emitter,
    params: set[int],
    one_step: Callable[[], None],
    frame: _Frame | None = None,
) -> None:
    """``step(buf, ibuf, n)`` around the stages of one step (written by ``one_step`` at
    the loop's indentation): the counters in locals, the halting condition after each
    step in a sample's halt mode, the error recorded at the end."""
    system = gen.system
    checked = gen.checked
    host = system.host
    until = host.until if host is not None else None
    has_random = any(ir.draws_per_step(m.mode, len(m.programs)) for m in system.membranes)
    out(njit_decorator("_STEP_SIG"), "def step(buf, ibuf, n):")
    with out.block():
        out('"""Run n steps; 0, or 1 on a runtime error (state as at its start)."""')
        if until is not None:
            # a sample sets the halt mode: stop after the first step at whose end the halting
            # condition holds, so that a whole sample is one call
            out(f"halt = ibuf[{IB_HALT_MODE}] != 0")
        if has_random:
            out(f"rng = ibuf[{IB_RNG}]")
        for i in sorted(params):
            out(f"p{i} = _ld(buf, {gen.param_names[i]})")
        out(f"steps = ibuf[{IB_STEPS}]  # in a register for the call, stored at its end")
        if checked or until is not None:
            out("status = 0  # 1: halted, 2: runtime error")
        if checked:
            out("which = kind = offset = 0")
        if frame is not None:
            frame.load(gen, out)
        with out.block("for _ in range(n):"):
            one_step()
            out("steps += _ONE")
            if until is not None:
                _halt(gen, out, until)
        if frame is not None:
            frame.store(gen, out)
        out(f"ibuf[{IB_STEPS}] = steps")
        if has_random:
            out(f"ibuf[{IB_RNG}] = rng")
        if until is not None:
            with out.block("if status == 1:"):
                out(f"ibuf[{IB_HALTED}] = 1")
        if checked:
            with out.block("if status == 2:"):
                out("return _fail(ibuf, which, kind, offset)")
        out("return 0")


# ---------------------------------------------------------------- step, split

#: Above this many programs the step is split (:func:`_split_step`), and the sample has
#: no specialised steps (their code would be one function as large as the model).
SPLIT_PROGRAMS = 200
#: Programs per chunk of a split step (a random, sequential or one-parallel membrane is
#: never divided, so a chunk may hold more).
CHUNK_PROGRAMS = 50


def is_split(system: ir.IRSystem) -> bool:
    """Whether the generated step of ``system`` is split into chunks."""
    return len(system.programs) > SPLIT_PROGRAMS


def chunks(system: ir.IRSystem, size: int | None = None) -> list[list[_Part]]:
    """Consecutive programs in chunks of about ``size``: whole membranes, except that an
    enzymatic or parallel membrane (whose programs are chosen one by one) is cut into
    stretches of ``size``; a membrane that chooses among its programs stays whole."""
    size = CHUNK_PROGRAMS if size is None else size
    out: list[list[_Part]] = []
    count = 0
    for m in system.membranes:
        whole = m.mode in (ir.RANDOM, ir.SEQUENTIAL, ir.ONE_PARALLEL)
        step = len(m.programs) if whole else size
        for at in range(0, len(m.programs), max(step, 1)):
            piece = m.programs[at : at + step]
            if not out or count + len(piece) > size:
                out.append([])
                count = 0
            out[-1].append((m, piece))
            count += len(piece)
    return out


@dataclass
class _Chunk:
    """The call of each of a chunk's functions, as ``step`` writes it."""

    produce: str
    consume: str | None
    distribute: str
    draws: bool  # whether the chunk advances the generator


def _split_step(gen: _Gen) -> list[str]:
    """``step`` of a large model: per chunk of programs, three functions of its own, so
    that numba compiles many small functions (its time grows with the size of each) instead
    of one as large as the model. ``_produce<c>`` chooses and produces on the start-of-step
    values and writes nothing (so every chunk reads them from ``buf``), folding its checks
    into the error code; only when no chunk failed, ``_consume<c>`` of every chunk, then
    ``_distribute<c>`` of every chunk in program order (each slot receives its shares in
    the interpreter's order, after it was consumed). Nothing is written before the test,
    so a failing step leaves the state as it was at its start."""
    out = Emitter()
    calls = [_chunk(gen, out, c, parts) for c, parts in enumerate(chunks(gen.system))]

    draws = any(call.draws for call in calls)

    def one_step() -> None:
        if gen.checked:
            out("err = 0  # 4 * (N_PROGRAMS - p) + kind of the first failing program p")
        if draws:
            out("drawn = rng  # the generator's state, kept only if the step succeeds")
        for call in calls:
            out(call.produce)
        if gen.checked:
            _stop(gen, out, restore=False)
        for call in calls:
            if call.consume:
                out(call.consume)
        _zero_reset(gen, out, ())
        for call in calls:
            out(call.distribute)
        if draws:
            out("rng = drawn")

    _step_function(gen, out, set(), one_step)
    return out.lines


def _chunk(gen: _Gen, out: Emitter, c: int, parts: list[_Part]) -> _Chunk:
    """Write the functions of chunk ``c``; return their calls."""
    system = gen.system
    progs = system.programs
    sn = gen.slot_names
    members = [pi for _, piece in parts for pi in piece]
    what = f"programs {members[0]} to {members[-1]}"
    where = safe_comment(", ".join(dict.fromkeys(m.name for m, _ in parts)))
    body = Emitter(1)
    chosen = body.child()
    choice = _choose(gen, chosen, parts)
    plan = _plan(progs, choice, members, direct=False)
    used, params = _reads([progs[pi] for pi in members])
    for i in sorted(params):
        body(f"p{i} = _ld(buf, {gen.param_names[i]})")
    for i in sorted(used):
        body(f"s{i} = _ld(buf, {sn[i]})")
    body.extend(chosen.lines)
    value, finite_only = _produce(gen, body, choice, plan, consume=False)
    if gen.checked:
        _check(gen, body, value, finite_only, fin=f"_FIN{c}", stop=False)
    flags = list(dict.fromkeys(a for pi in members if (a := choice.act[pi]) is not None))
    values = [f"f{pi}" for pi in members]
    draws = choice.rng != "rng"
    ins = ["buf"] + ["rng"] * draws + ["err"] * gen.checked
    args = ["buf"] + ["drawn"] * draws + ["err"] * gen.checked
    results = [choice.rng] * draws + ["err"] * gen.checked
    results += [_tuple(flags)] * bool(flags) + [_tuple(values)]
    names = ["drawn"] * draws + ["err"] * gen.checked + [f"flags{c}"] * bool(flags)
    names.append(f"values{c}")
    body(f"return {', '.join(results)}")
    out(njit_decorator(None, wrapper=False), f"def _produce{c}({', '.join(ins)}):")
    with out.block():
        out(f'"""Choose and produce {what} on the start-of-step values."""')
        out(f"# membranes: {where}")
    out.extend(body.lines)
    out("", "")
    produce = f"{', '.join(names)} = _produce{c}({', '.join(args)})"

    flag_in = [f"flags{c}"] * bool(flags)
    consume = Emitter(1)
    for run in plan.runs:
        if any(progs[pi].reads for pi in run):
            with _branch(consume, f"if {choice.act[run[0]]}:" if choice.act[run[0]] else None):
                _consume_run(gen, consume, None, run)
    if consume.lines:
        out(njit_decorator(wrapper=False), f"def _consume{c}({', '.join(['buf', *flag_in])}):")
        with out.block():
            out(f'"""What {what} read becomes 0.0 where they apply."""')
            if flags:
                out(f"{_tuple(flags)} = flags{c}")
        out.extend(consume.lines)
        out("", "")

    out(
        njit_decorator(None, wrapper=False),
        f"def _distribute{c}({', '.join(['buf', *flag_in, f'values{c}'])}):",
    )
    with out.block():
        out(f'"""The shares of {what}, in program order, and their workspace."""')
        if flags:
            out(f"{_tuple(flags)} = flags{c}")
        out(f"{_tuple(values)} = values{c}")
        _distribute(gen, out, choice, plan)
    out("", "")
    return _Chunk(
        produce,
        f"_consume{c}({', '.join(['buf', *flag_in])})" if consume.lines else None,
        f"_distribute{c}({', '.join(['buf', *flag_in, f'values{c}'])})",
        draws,
    )


def _tuple(names: Sequence[str]) -> str:
    """A tuple of names (over several lines when long)."""
    one = f"({', '.join(names)},)" if len(names) == 1 else f"({', '.join(names)})"
    if len(one) <= 80:
        return one
    lines = textwrap.wrap(", ".join(names) + ",", 80, break_on_hyphens=False)
    return "(\n" + "\n".join(f"    {line}" for line in lines) + "\n)"


# ---------------------------------------------------------------- sample


def _sample(gen: _Gen) -> list[str]:
    system = gen.system
    x0 = Layout.of(system).x0_offset
    sn = gen.slot_names
    host = system.host
    out = Emitter()
    out(njit_decorator("_SAMPLE_SIG"), "def sample(buf, ibuf, inputs, outputs):")
    with out.block():
        out(
            '"""One host sample; the number of steps run, or -1 on a runtime error."""',
            f"ibuf[{IB_LAST_STEPS}] = 0",
            f"ibuf[{IB_HALTED}] = 0",
            f"steps0 = ibuf[{IB_STEPS}]  # (s<i>: the values of slot i)",
        )
        if host is None:
            with out.block("if step(buf, ibuf, 1) != 0:"):
                out(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - steps0", "return -1")
            out(f"ibuf[{IB_LAST_STEPS}] = 1", "return 1")
            return out.lines
        sched = None if is_split(system) else specialise.schedule(system, ieee=not gen.checked)
        out("done = 0")
        if sched is not None:
            _whole_sample(gen, out, specialise.plan(system, sched))
        with _branch(out, None if sched is None else "if not fast:"):
            if host.restore:
                out("# restore")
            for s in host.restore:
                out(f"_st(buf, {sn[s]}, _ld(buf, {x0 + s}))  # X0 + {sn[s]}")
            if host.inputs:
                out("# inputs")
            for i, s in enumerate(host.inputs):
                out(f"_st(buf, {sn[s]}, _ld(inputs, {i}))")
            if not host.restore and not host.inputs:
                out("pass")
        if host.until is None:
            with out.block(f"if step(buf, ibuf, {host.max_steps} - done) != 0:"):
                out(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - steps0", "return -1")
            out(f"k = ibuf[{IB_STEPS}] - steps0")
        else:
            cond = safe_comment(expr_text(host.until, system), 100)
            out(f"# run until {cond}, at most {host.max_steps} steps (the step checks it)")
            with out.block(f"if ibuf[{IB_HALTED}] == 0 and done < {host.max_steps}:"):
                out(
                    f"ibuf[{IB_HALT_MODE}] = 1",
                    f"r = step(buf, ibuf, {host.max_steps} - done)",
                    f"ibuf[{IB_HALT_MODE}] = 0",
                )
                with out.block("if r != 0:"):
                    out(f"ibuf[{IB_LAST_STEPS}] = ibuf[{IB_STEPS}] - steps0", "return -1")
            out(f"k = ibuf[{IB_STEPS}] - steps0")
        out(f"ibuf[{IB_LAST_STEPS}] = k")
        if host.outputs:
            out("# outputs")
        for j, s in enumerate(host.outputs):
            out(f"_st(outputs, {j}, _ld(buf, {sn[s]}))")
        out("return k")
    return out.lines


def _whole_sample(gen: _Gen, out: Emitter, plan: specialise.SamplePlan) -> None:
    """The whole specialised sample (:func:`penps.codegen.specialise.plan`): under the
    schedule's guards, every value in a local (``s<i>``: slot i at the start of the sample,
    ``e<j>``: a value computed, ``b<j>``: a flag), each leaf storing what its path changed
    if no check failed (``bad``); else nothing is written, ``fast`` stays False and the
    general steps run the whole sample."""
    system = gen.system
    host = system.host
    assert host is not None
    lay = Layout.of(system)
    sn, pn = gen.slot_names, gen.param_names
    sched = plan.schedule
    source = {i: f"_ld(buf, {sn[i]})" for i in range(len(system.slots))}
    for i in host.restore:
        source[i] = f"_ld(buf, {lay.x0_offset + i})"
    for j, i in enumerate(host.inputs):
        source[i] = f"_ld(inputs, {j})"
    out("fast = False")
    out("# the specialised sample (penps.codegen.specialise): all its specialised steps,")
    out("# under these assumptions:")
    for i in plan.loads:
        out(f"s{i} = {source[i]}")
    # the values assumed, bit for bit (so a zero is +0.0): one test of all their bits
    # (in the order of their places in memory, which the compiler may read as vectors)
    same = [(lay.param_offset + i, f"_ld(buf, {pn[i]})", v) for i, v in sched.params]
    for i, v in sched.exact:
        same.append((lay.x0_offset + i if i in host.restore else i, f"s{i}", v))
    work = lay.work_offset
    for kind, i, v in plan.held:
        at = i if kind == "slot" else work + i
        same.append((at, f"_ld(buf, {sn[i]})" if kind == "slot" else f"_ld(buf, {at})", v))
    same.sort()
    bits = [f"(_bits({x}) ^ {specialise.bits(v)})" if v else f"_bits({x})" for _, x, v in same]
    guard = [f"({pairwise(bits, '|')} == 0)"] if bits else []
    # every bounded value within BOUND (a sum of magnitudes is a stricter test; nan fails)
    size = pairwise([f"abs(s{i})" for i in sched.bounded], "+") if sched.bounded else ""
    guard += [f"({size} <= {literal(specialise.BOUND)})"] if sched.bounded else []
    with out.block("if " + (" & ".join(guard) or "True") + ":"):
        for i in plan.params:
            out(f"p{i} = _ld(buf, {pn[i]})")
        out("bad = False")
        _Whole(gen, out, plan).block(plan.body)


class _Whole:
    """The statements of a :class:`penps.codegen.specialise.SamplePlan` in Python."""

    def __init__(self, gen: _Gen, out: Emitter, plan: specialise.SamplePlan):
        self.gen = gen
        self.out = out
        self.n = plan.n_slots
        self.work = Layout.of(gen.system).work_offset
        self.conds: list[str] = []
        self.finite: list[str] = []

    def atom(self, e: object) -> str:
        if isinstance(e, ir.Const):
            return literal(e.value)
        if isinstance(e, ir.Ref):
            return f"s{e.slot}" if e.slot < self.n else f"e{e.slot}"
        if isinstance(e, specialise.Workspace):
            return f"_ld(buf, {self.work + e.index})"
        if isinstance(e, specialise.Scaled):
            return f"{literal(e.weight)} * {self.atom(e.value)}"
        if isinstance(e, specialise.Pick):
            flags = " | ".join(f"b{f}" for f in e.flags)
            return f"_sel({flags}, {self.atom(e.a)}, {self.atom(e.b)})"
        raise TypeError(f"not an atom: {e!r}")

    def bad(self, conds: list[str], mask: int | None, finite: Sequence[str] = ()) -> None:
        """Checks: ``conds`` fail where true, the values ``finite`` where not finite; those
        that always count wait for :meth:`flush`, in one test."""
        if mask is None:
            self.conds += conds
            self.finite += finite
            return
        conds = conds + [f"{x} - {x} != 0.0" for x in finite]
        if conds:
            self.out(f"bad = bad | (b{mask} & ({_any(conds)}))")

    def flush(self) -> None:
        """The waiting checks: a sum of ``x - x`` is 0.0 only if every x is finite."""
        conds = list(self.conds)
        if self.finite:  # added pairwise: a short chain of dependent additions
            conds.append(pairwise([f"({x} - {x})" for x in self.finite], "+") + " != 0.0")
        if conds:
            self.out(f"bad = bad | {_any(conds)}")
        self.conds, self.finite = [], []

    def block(self, stmts: Sequence[specialise.Stmt]) -> None:
        out = self.out
        if not stmts:
            out("pass")
        for st in stmts:
            if isinstance(st, specialise.Let):
                w = self.gen.writer(out)
                w.slot = lambda i: f"s{i}" if i < self.n else f"e{i}"
                name = f"e{st.var}"
                out(f"{name} = {w.expr(st.expr)}")
                self.bad([c for c, _ in w.checks], st.mask, [name] if st.final else [])
            elif isinstance(st, specialise.Check):
                self.bad([], st.mask, [self.atom(st.value)])
            elif isinstance(st, specialise.Gate):
                low = self.atom(st.reads[0])
                for r in st.reads[1:]:
                    t = self.gen.fresh()
                    out(f"{t} = _sel({self.atom(r)} < {low}, {self.atom(r)}, {low})")
                    low = t
                out(f"b{st.flag} = {self.atom(st.enzyme)} > {low}")
            elif isinstance(st, specialise.Nonzero):
                out(f"b{st.flag} = {self.atom(st.value)} != 0.0")
            elif isinstance(st, specialise.Sum):
                terms = [self.atom(st.base), *(self.atom(t) for t in st.terms)]
                out(f"e{st.var} = {' + '.join(terms)}")
            elif isinstance(st, specialise.Branch):
                self.flush()
                with out.block(f"if b{st.flag}:"):
                    self.block(st.then)
                with out.block("else:"):
                    self.block(st.other)
            else:
                self.commit(st)

    def commit(self, c: specialise.Commit) -> None:
        out = self.out
        sn = self.gen.slot_names
        self.flush()
        with out.block("if not bad:"):
            for i, v in c.stores:
                out(f"_st(buf, {sn[i]}, {self.atom(v)})")
            for p, v in c.work:
                out(f"_st(buf, {self.work + p}, {self.atom(v)})")
            out(f"ibuf[{IB_STEPS}] = ibuf[{IB_STEPS}] + np.uint64({c.steps})")
            if c.halted:
                out(f"ibuf[{IB_HALTED}] = 1", f"ibuf[{IB_LAST_STEPS}] = {c.steps}")
                for j, v in enumerate(c.outputs):
                    out(f"_st(outputs, {j}, {self.atom(v)})")
                out(f"return {c.steps}")
            else:
                out(f"done = {c.steps}", "fast = True")


def _emit(model: Any, options: EmitOptions) -> str:
    return generate(model.ir, ieee=options.ieee)


#: ``--emit python``: the module the jit compiles.
TARGET = Target("python", _emit)
