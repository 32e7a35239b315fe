"""The array engine: a model as flat arrays, run by kernels compiled once for every model.

:func:`build` lowers the IR to a *tape*, placed in the kernel-contract buffer after its
contract part (``buf[:Layout.buf_len]``, unchanged); ``buf[-1]`` says where it starts. Its
words are int64 where they are indices or code (the kernels read ``buf.view(np.int64)``:
the same memory, no conversion) and float64 where they are values: a header of offsets,
the constants (each distinct value once: the productions' constants and the weights), a
table of membranes (mode, first program, count), a table of where each program's *record*
starts, the records, the code of the initial values and of the halting condition, the
host's lists, then scratch space (the programs applied this step, a membrane's shuffle,
per slot a claimed and a consumed flag; the workspace values a failing step puts back, per
slot its two candidate new values, the evaluation stack). A program's
record is contiguous, so a step reads the tape front to back::

    gate slot + 1 (0: none) | n reads | n instructions | n targets | n guard instructions |
    reads ... | instructions ... | (target slot, weight's index in buf) ... |
    guard instructions ... (run with IEEE arithmetic: a guard never fails)

So this engine's ``init(buf)``, ``step(buf, ibuf, n)`` and ``sample(buf, ibuf, inputs,
outputs)`` (:mod:`penps.engines.tape_kernels`) have the contract's signatures, take any model, and
are compiled once (numba's cache beside that file) instead of once per model: loading a
model is building its tape, linear in its size, and the kernels allocate nothing.

**Instructions** run on an accumulator (the value of the expression so far) and a stack
for the left operands still waiting. One int64 word each: the opcode (bits 0-5), a
sub-code (a function or an operator, bits 6-11) and up to two operands (bits 12-37 and
38-63), each the index in ``buf`` of a *leaf*: a state slot, a parameter or a constant.
Common shapes are one instruction: ``x * y`` with both leaves (``*_2``), ``acc + y`` with
a leaf (``*_R``), ``acc + c * x`` with ``c * x`` a product of leaves (``ADDMUL``), a
function of a leaf (``FN_L``). Every instruction does the interpreter's operations on the
interpreter's operands in its order (left operand first, faults checked where it checks
them), so values are bit for bit the same and a fault is found at the same operation.

**Fixed point** (``build(..., number=fmt)``, ``W <= 32``: :func:`refusal`): the same tape
and instructions, its constants rounded into the format (the exponent of ``^`` kept as the
count it is), each target's weight word replaced by where its share's ratio ``c_i / C`` is
(two constants, numerator and denominator; 0 for the last target, which takes the rest),
tanh's table of raw values if the model calls tanh, and header words for F, the range and
where the per-slot overflow marks go. The same kernels then run every instruction as
:mod:`penps.fixed` does, on raw int64 values loaded from the doubles of ``buf``.

The kernels do what :mod:`penps.engines.interp` does: per membrane in pre-order its choice by its
mode (a random membrane's draw before any gate; a sequential one's gates, then its draw;
a one-parallel one's shuffle, then its greedy pass over the gates, with a claimed flag per
slot), each candidate's gate (its enzyme > the minimum of what F reads, first of equals)
and its production on start-of-step values; then consumption, then the shares in program
and source order. Functions use the forms of :mod:`penps.codegen.python`.
"""

from __future__ import annotations

import struct
from array import array
from typing import Any

import numpy as np

from .. import fixed, ir
from ..kernel import Layout
from .engine import Engine, Kernels, Options
from .tape_isa import (
    A_SHIFT,
    ARITH_CODES,
    B_SHIFT,
    BIN_CODES,
    FIELD,
    FUNCTION_CODES,
    HEADER,
    HOST_WORDS,
    MODE_CODES,
    OP_ADD_2,
    OP_ADD_R,
    OP_ADD_S,
    OP_ADDMUL,
    OP_BIN_2,
    OP_BIN_R,
    OP_BIN_S,
    OP_FN,
    OP_FN_L,
    OP_LD,
    OP_MAX_2,
    OP_MAX_R,
    OP_MAX_S,
    OP_MIN_2,
    OP_MIN_R,
    OP_MIN_S,
    OP_NEG,
    OP_PUSH,
    OP_SUBMUL,
    SUB_SHIFT,
)


def _leaf(e: ir.IExpr) -> bool:
    return isinstance(e, (ir.Ref, ir.ParamRef, ir.Const))


class _Code:
    """Accumulator code of expressions, appended to one array of int64 words; leaves are
    buf indices (constants are interned into the float part)."""

    def __init__(self, param_offset: int, const_at: int, fmt: fixed.Format | None = None):
        self.fmt = fmt  # fixed point: constants as the format rounds them (penps.fixed)
        self.words = array("q")
        self.param_offset = param_offset
        self.const_at = const_at
        self.consts = array("d")
        self._const_index: dict[bytes, int] = {}
        self.depth = 0  # the deepest stack so far
        self._sp = 0

    def const(self, value: float) -> int:
        key = struct.pack("<d", value)  # -0.0 and 0.0 differ; every nan is its own bits
        at = self._const_index.get(key)
        if at is None:
            at = self.const_at + len(self.consts)
            self.consts.append(value)
            self._const_index[key] = at
        return at

    def pair(self, num: int, den: int) -> int:
        """Where two consecutive constants ``num``, ``den`` are (a fixed-point share's ratio,
        exact as doubles below 2^53; each distinct pair once)."""
        key = struct.pack("<dd", num, den)
        at = self._const_index.get(key)
        if at is None:
            at = self.const_at + len(self.consts)
            self.consts.extend((float(num), float(den)))
            self._const_index[key] = at
        return at

    def leaf(self, e: ir.IExpr) -> int:
        if isinstance(e, ir.Ref):
            return e.slot
        if isinstance(e, ir.ParamRef):
            return self.param_offset + e.index
        assert isinstance(e, ir.Const)
        if self.fmt is None:
            return self.const(e.value)
        r = self.fmt.round(e.value)
        assert r is not None  # fixed.check_system refuses a constant that does not fit
        return self.const(self.fmt.value(r))

    def operand(self, op: str, e: ir.IExpr) -> int:
        """The right operand's leaf: in fixed point the exponent of `^` is a count (the
        constant as it is), not a value of the format."""
        if op == "^" and self.fmt is not None:
            assert isinstance(e, ir.Const)
            return self.const(float(e.value))
        return self.leaf(e)

    def op(self, opcode: int, sub: int = 0, a: int = 0, b: int = 0) -> None:
        if a > FIELD or b > FIELD:
            raise ValueError("the model is too large for the array engine (2^26 buffer words)")
        self.words.append(opcode | sub << SUB_SHIFT | a << A_SHIFT | b << B_SHIFT)

    def push(self) -> None:
        self.op(OP_PUSH)
        self._sp += 1
        self.depth = max(self.depth, self._sp)

    def pop(self) -> None:
        self._sp -= 1

    def emit(self, e: ir.IExpr) -> None:
        """Code leaving the value of ``e`` in the accumulator (the stack as it was)."""
        if _leaf(e):
            self.op(OP_LD, a=self.leaf(e))
        elif isinstance(e, ir.Neg):
            self.emit(e.operand)
            self.op(OP_NEG)
        elif isinstance(e, ir.Bin):
            self._binary(e.op, e.left, e.right)
        elif isinstance(e, ir.Fn):
            self._call(e)
        else:
            raise TypeError(f"not an IR expression: {e!r}")

    def append(self, ints: array, e: ir.IExpr) -> int:
        """Append the code of ``e`` to ``ints``; how many words it is."""
        self.words = array("q")
        self.emit(e)
        ints.extend(self.words)
        return len(self.words)

    def _binary(self, op: str, left: ir.IExpr, right: ir.IExpr) -> None:
        arith = ARITH_CODES.get(op)
        sub = 0 if arith is not None else BIN_CODES[op]
        if _leaf(left) and _leaf(right):
            base = OP_BIN_2 if arith is None else OP_ADD_2 + arith
            self.op(base, sub, self.leaf(left), self.operand(op, right))
            return
        self.emit(left)
        if _leaf(right):
            base = OP_BIN_R if arith is None else OP_ADD_R + arith
            self.op(base, sub, self.operand(op, right))
        elif (
            op in ("+", "-")
            and isinstance(right, ir.Bin)
            and right.op == "*"
            and _leaf(right.left)
            and _leaf(right.right)
        ):
            opcode = OP_ADDMUL if op == "+" else OP_SUBMUL
            self.op(opcode, 0, self.leaf(right.left), self.leaf(right.right))
        else:
            self.push()
            self.emit(right)
            self.pop()
            self.op(OP_BIN_S if arith is None else OP_ADD_S + arith, sub)

    def _call(self, e: ir.Fn) -> None:
        args = e.args
        if e.func in ("min", "max"):
            is_min = e.func == "min"
            if len(args) >= 2 and _leaf(args[0]) and _leaf(args[1]):
                self.op(OP_MIN_2 if is_min else OP_MAX_2, 0, self.leaf(args[0]), self.leaf(args[1]))
                rest = args[2:]
            else:
                self.emit(args[0])
                rest = args[1:]
            for a in rest:  # folded left to right as each is evaluated: the first of equals
                if _leaf(a):
                    self.op(OP_MIN_R if is_min else OP_MAX_R, 0, self.leaf(a))
                else:
                    self.push()
                    self.emit(a)
                    self.pop()
                    self.op(OP_MIN_S if is_min else OP_MAX_S)
        elif e.func in ("atan2", "atan2d") and len(args) == 2:
            self._binary(e.func, args[0], args[1])
        elif e.func in FUNCTION_CODES and len(args) == 1:
            code = FUNCTION_CODES[e.func]
            if _leaf(args[0]):
                self.op(OP_FN_L, code, self.leaf(args[0]))
            else:
                self.emit(args[0])
                self.op(OP_FN, code)
        else:
            raise ValueError(f"unknown function {e.func!r} with {len(args)} argument(s)")


def _calls(e: ir.IExpr, name: str) -> bool:
    if isinstance(e, ir.Fn):
        return e.func == name or any(_calls(a, name) for a in e.args)
    if isinstance(e, ir.Bin):
        return _calls(e.left, name) or _calls(e.right, name)
    return isinstance(e, ir.Neg) and _calls(e.operand, name)


def _expressions(system: ir.IRSystem) -> list[ir.IExpr]:
    out = list(system.init)
    for p in system.programs:
        out += [p.production] if p.guard is None else [p.production, p.guard]
    if system.host is not None and system.host.until is not None:
        out.append(system.host.until)
    return out


#: a fixed-point share's ratio is kept as two doubles, and its product with a raw value
#: of at most 32 bits must fit in an int64
_MAX_DENOMINATOR = 1 << 53


def refusal(system: ir.IRSystem, fmt: fixed.Format) -> str:
    """Why the array engine cannot run ``system`` in ``fmt`` ("" if it can): the jit's
    limits (``W <= 32``: every product of two raw values in an int64; a share's ratio of at
    most 31 bits), and a ratio's denominator below 2^53 (kept as a double)."""
    from ..codegen.fixed_python import refusal as jit_refusal

    why = jit_refusal(system, fmt)
    if why:
        return why
    for p in system.programs:
        for _, den in fixed.share_fractions(p.coefficients):
            if den >= _MAX_DENOMINATOR:
                return f"program `{p.label}`: a share's ratio needs more than 53 bits"
    return ""


def _record(code: _Code, p: ir.IRProgram, ints: array, number: fixed.Format | None) -> None:
    """Append the record of program ``p`` to ``ints`` (the layout above; fixed point: each
    target's word is where its share's ratio is, 0 for the last, which takes the rest)."""
    if number is None:
        ws = [code.const(w) for _, w in p.repartition]
    else:  # (numerator, denominator) of every share but the last
        fractions = fixed.share_fractions(p.coefficients) if p.repartition else ()
        ws = [code.pair(num, den) for num, den in fractions] + [0] * bool(p.repartition)
    head = len(ints)
    ints.extend((0 if p.enzyme is None else p.enzyme + 1, len(p.reads), 0, len(ws), 0))
    ints.extend(p.reads)
    ints[head + 2] = code.append(ints, p.production)
    for (slot, _), w in zip(p.repartition, ws, strict=True):
        ints.extend((slot, w))
    if p.guard is not None:
        ints[head + 4] = code.append(ints, p.guard)


def build(
    system: ir.IRSystem, ieee: bool = False, number: fixed.Format | None = None
) -> np.ndarray:
    """The tape of ``system``, to be placed at ``buf[Layout.buf_len:]`` (its last word
    included: it says where the tape starts). ``number``: fixed point (its constants
    rounded into the format, each share's ratio as two constants, tanh's table if the
    model uses it; the caller has checked :func:`refusal`)."""
    lay = Layout.of(system)
    progs = system.programs
    n_p, n_m, n_s = len(progs), len(system.membranes), len(system.slots)
    base = lay.buf_len
    code = _Code(lay.param_offset, base + HEADER, number)
    # the integer part is built with offsets relative to its start (`rel`), which is known
    # once the constants are: each offset stored below gets `at` added at the end
    ints = array("q", bytes(8 * (3 * n_m + n_p)))
    mem_rel, prog_rel = 0, 3 * n_m
    for p in progs:
        ints[prog_rel + p.index] = len(ints)
        _record(code, p, ints, number)
    init_at = array("q")
    for e in system.init:
        init_at.append(len(ints))
        code.append(ints, e)
    init_at.append(len(ints))
    host = system.host
    until_at = until_end = len(ints)
    if host is not None and host.until is not None:
        code.append(ints, host.until)
        until_end = len(ints)
    init_rel = len(ints)
    ints.extend(init_at)
    host_rel = len(ints)
    lists_rel = host_rel + HOST_WORDS
    host_words = [0] * HOST_WORDS
    host_lists: list[int] = []
    if host is not None:
        host_lists = [*host.inputs, *host.outputs, *host.restore]
        n_in, n_out, n_re = len(host.inputs), len(host.outputs), len(host.restore)
        host_words = [1, 0 if host.until is None else 1, host.max_steps]
        host_words += [lists_rel, n_in, lists_rel + n_in, n_out, lists_rel + n_in + n_out]
        host_words += [n_re, until_at, until_end]
    ints.extend(host_words)
    ints.extend(host_lists)
    widest = max((len(m.programs) for m in system.membranes), default=0)
    active_rel = len(ints)
    order_rel = active_rel + n_p
    claimed_rel = order_rel + 2 * widest
    consumed_rel = claimed_rel + n_s
    ints.frombytes(bytes(8 * (n_p + 2 * widest + 2 * n_s)))
    reset_rel = len(ints)
    reset = array("q", bytes(8 * n_s))
    for m in system.membranes:
        for slot in m.reset:
            reset[slot] = 1
    ints.extend(reset)
    tanh_rel = overflow_rel = -1
    if number is not None:
        if any(_calls(e, "tanh") for e in _expressions(system)):
            tanh_rel = len(ints)
            ints.extend(fixed.tanh_table(number.frac))
        overflow_rel = len(ints)
        ints.frombytes(bytes(8 * 2 * n_s))

    n_c = len(code.consts)
    at = base + HEADER + n_c  # where the integer part starts in buf
    values_at = at + len(ints)
    acc0_at = values_at + n_p
    accx_at = acc0_at + n_s
    stack_at = accx_at + n_s
    end = stack_at + code.depth + 1  # the last word: where the tape starts
    tape = np.zeros(end - base, dtype=np.float64)
    t = tape.view(np.int64)
    t[:HEADER] = [
        0 if ieee else 1,
        n_p,
        n_m,
        n_s,
        lay.x0_offset,
        lay.work_offset,
        at + mem_rel,
        at + prog_rel,
        at + init_rel,
        at + host_rel,
        values_at,
        stack_at,
        at + active_rel,
        at + order_rel,
        at + claimed_rel,
        at + consumed_rel,
        acc0_at,
        accx_at,
        at + reset_rel,
        0 if number is None else number.frac + 1,
        0 if number is None else number.lo,
        0 if number is None else number.hi,
        0 if tanh_rel < 0 else at + tanh_rel,
        0 if overflow_rel < 0 else at + overflow_rel,
    ]
    tape[HEADER : HEADER + n_c] = np.frombuffer(code.consts, dtype=np.float64)
    body = t[HEADER + n_c : HEADER + n_c + len(ints)]
    body[:] = np.frombuffer(ints, dtype=np.int64)
    body[mem_rel:prog_rel] = np.array(
        [
            (MODE_CODES[m.mode], m.programs[0] if m.programs else 0, len(m.programs))
            for m in system.membranes
        ],
        dtype=np.int64,
    ).reshape(-1)
    body[prog_rel : prog_rel + n_p] += at
    body[init_rel : init_rel + n_s + 1] += at
    if host is not None:
        for k in (3, 5, 7, 9, 10):  # the offsets among the host words
            body[host_rel + k] += at
    tape[-1] = base
    return tape


def kernels(host: bool = True) -> tuple[Any, Any, Any]:
    """The kernels ``(step, sample, init)``, compiled once per installation (numba's cache
    in penps's cache folder, :func:`penps.engines.jit.own_numba_cache`) and loaded from there
    afterwards. ``host``: compile ``sample`` now too (else on its first call, if any: a
    model without a host never samples)."""
    from . import tape_kernels

    compile = getattr(tape_kernels.sample, "compile", None)  # None: NUMBA_DISABLE_JIT=1
    if host and compile is not None:
        compile(tape_kernels.SAMPLE_SIG)
    return tape_kernels.step, tape_kernels.sample, tape_kernels.init


#: The kernels of :mod:`penps.engines.tape_kernels` that a run needs: always ``step`` and
#: ``init``, ``sample`` for a model with a host.
KERNELS = ("step", "init")
HOST_KERNELS = ("sample",)


def numba_subfolder(py_file: str) -> str:
    """The folder, under numba's cache root, that holds the code of ``py_file``'s cached
    functions: the source folder's name and the SHA-1 of its absolute path (the layout of
    numba's ``NUMBA_CACHE_DIR``, which penps's own locator uses too; a test checks that it
    is numba's), computed without importing numba."""
    import hashlib
    import os

    folder = os.path.dirname(os.path.abspath(py_file))
    digest = hashlib.sha1(folder.encode()).hexdigest()
    return f"{os.path.basename(folder)}_{digest}"


def cached(host: bool = True) -> bool:
    """Whether numba's cache holds an index of every kernel a run needs (``host``: a model
    with a host, which samples): if so, loading them takes a second; if not, compiling them
    takes tens of seconds of CPU (once per installation). Imports neither numba nor the
    kernels. An index that numba finds stale (the kernels' source changed since) counts as
    cached: that run compiles them in the foreground, as before."""
    import os
    import sys
    from pathlib import Path

    from . import jit

    source = str(Path(__file__).resolve().parent / "tape_kernels.py")
    root = os.environ.get("NUMBA_CACHE_DIR")  # numba's own setting wins (jit.own_numba_cache)
    try:
        base = Path(root) if root else jit._folder() / jit.NUMBA_FOLDER
    except OSError:
        return False
    where = base / numba_subfolder(source)
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    names = KERNELS + (HOST_KERNELS if host else ())
    return all(any(where.glob(f"tape_kernels.{name}-*.{tag}.nbi")) for name in names)


def _words(system: ir.IRSystem, options: Options) -> np.ndarray:
    return build(system, ieee=options.ieee, number=fixed.parse_number(options.number))


def _kernels(system: ir.IRSystem, options: Options, interp: object) -> Kernels:
    from . import jit

    host = system.host is not None
    cold = options.progress and not cached(host)
    with jit.compile_progress("the array engine", None, options.progress, cold=cold):
        step, sample, init = kernels(host)
    return Kernels(step, sample, init)


#: The array engine: the model's tape (after the contract part of ``buf``), run by kernels
#: compiled once for every model.
ENGINE = Engine("array", _kernels, words=_words)
