"""The array engine: a model as flat arrays, run by kernels compiled once for every model.

:func:`build` lowers the IR to a *tape* of float64 words: a header of offsets, a table of
membranes (mode, first program, count), a table of programs (gate, and where its reads,
its repartition and its code start; each list ends where the next program's begins, as in
CSR), the read slots, the (slot, weight) pairs, and each production function as postfix
code (two words per instruction: opcode, operand). Indices are stored as float64 (exact
below 2^53), so the whole model fits in one array.

The tape lives in the kernel-contract buffer itself, after the contract part
(``buf[:Layout.buf_len]``, unchanged), and ``buf[-1]`` says where it starts. So this
engine's ``init(buf)``, ``step(buf, ibuf, n)`` and ``sample(buf, ibuf, inputs, outputs)``
(:mod:`penps.tape_kernels`) have the contract's signatures, take any model, and are
compiled once (numba's cache beside that file) instead of once per model: loading a
model is building its tape, linear in its size. The tape also holds the step's scratch
space (production values, the active programs, the evaluation stack), so the kernels
allocate nothing.

The kernels do what :mod:`penps.interp` does, operation for operation: per membrane in
pre-order its choice by its mode (a random membrane's draw before any gate; a sequential
one's gates, then its draw; a one-parallel one's shuffle, then its greedy pass over the
gates, with a claimed flag per slot), each candidate's gate (its enzyme > the minimum of
what F reads, first of equals) and its production on start-of-step values,
postfix being the interpreter's left-to-right evaluation order; faults are found at the
same operation (so the same program and kind are reported first); then consumption, then
the shares in program and source order. Functions use the forms of :mod:`penps.codegen`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from . import ir
from .kernel import Layout

# ---------------------------------------------------------------- the instruction set

OP_REF = 0  # push buf[operand] (a state slot, or a parameter: operand is its buf index)
OP_CONST = 1  # push operand
OP_NEG = 2
OP_ADD = 3
OP_SUB = 4
OP_MUL = 5
OP_DIV = 6
OP_POW = 7
OP_LT = 8
OP_LE = 9
OP_GT = 10
OP_GE = 11
OP_EQ = 12
OP_NE = 13
OP_MIN = 14  # operand: the number of arguments, folded left, the first of equals kept
OP_MAX = 15
OP_FN = 16  # operand: a function code below, on the top of the stack
OP_ATAN2 = 17
OP_ATAN2D = 18
# fused: a binary operation whose right operand is a leaf, read from the instruction
# (the same operation on the same values as pushing the leaf, then operating)
OP_ADD_R = 20  # right operand buf[operand] (a slot or a parameter)
OP_SUB_R = 21
OP_MUL_R = 22
OP_DIV_R = 23
OP_ADD_K = 24  # right operand the constant operand
OP_SUB_K = 25
OP_MUL_K = 26
OP_DIV_K = 27
_FUSED = {"+": OP_ADD_R, "-": OP_SUB_R, "*": OP_MUL_R, "/": OP_DIV_R}
_CONST_OFFSET = OP_ADD_K - OP_ADD_R

_BINARY = {
    "+": OP_ADD,
    "-": OP_SUB,
    "*": OP_MUL,
    "/": OP_DIV,
    "^": OP_POW,
    "<": OP_LT,
    "<=": OP_LE,
    ">": OP_GT,
    ">=": OP_GE,
    "==": OP_EQ,
    "!=": OP_NE,
}

#: one-argument functions, by code (the order is the kernel's)
FUNCTION_CODES = {
    name: i
    for i, name in enumerate(
        "sin cos tan atan sinh cosh tanh exp abs floor ceil acot sind cosd tand atand acotd "
        "sgn log log10 log2 sqrt asin acos asind acosd cot cotd".split()
    )
}

MODE_ALL = 0  # every active program (enzymatic `all`, plain `parallel`)
MODE_RANDOM = 1
MODE_SEQUENTIAL = 3
MODE_ONE_PARALLEL = 4
_MODES = {
    ir.ENZYMATIC: MODE_ALL,
    ir.PARALLEL: MODE_ALL,
    ir.RANDOM: MODE_RANDOM,
    ir.SEQUENTIAL: MODE_SEQUENTIAL,
    ir.ONE_PARALLEL: MODE_ONE_PARALLEL,
}

# header words (offsets from the tape's start); every offset stored is absolute in buf
H_CHECKED = 0
H_N_PROGRAMS = 1
H_N_MEMBRANES = 2
H_N_SLOTS = 3
H_X0 = 4
H_WORK = 5
H_MEMBRANES = 6  # 3 words each: mode, first program, count
H_PROGRAMS = 7  # 4 words each: gate slot + 1 (0: none), reads, repartition, code starts
H_END = 8  # 3 words: where the reads, the repartition and the programs' code end
H_INIT = 11  # per slot: code start; one more word: the end
H_HOST = 12  # has host, has until, max steps, inputs, n, outputs, n, restore, n, until code
H_VALUES = 13  # scratch: the production value of each program this step
H_ACTIVE = 14  # scratch: the programs applied this step
H_STACK = 15  # scratch: the evaluation stack
H_ORDER = 16  # scratch, 2 words per program of the widest membrane (modes)
H_CLAIMED = 17  # scratch: per slot, 1 while a program taken by one-parallel reads it
HEADER = 18
HOST_WORDS = 11


def _max_stack(e: ir.IExpr) -> int:
    """The stack depth the postfix code of ``e`` needs."""
    if isinstance(e, ir.Neg):
        return _max_stack(e.operand)
    if isinstance(e, ir.Bin):
        return max(_max_stack(e.left), 1 + _max_stack(e.right))
    if isinstance(e, ir.Fn):
        return max([i + _max_stack(a) for i, a in enumerate(e.args)], default=1)
    return 1


class _Code:
    """Postfix code of expressions, appended to one list of words."""

    def __init__(self, param_offset: int):
        self.words: list[float] = []
        self.param_offset = param_offset

    def emit(self, e: ir.IExpr) -> None:
        w = self.words
        if isinstance(e, ir.Ref):
            w += (OP_REF, e.slot)
        elif isinstance(e, ir.Const):
            w += (OP_CONST, e.value)
        elif isinstance(e, ir.ParamRef):
            w += (OP_REF, self.param_offset + e.index)
        elif isinstance(e, ir.Neg):
            self.emit(e.operand)
            w += (OP_NEG, 0)
        elif isinstance(e, ir.Bin):
            self.emit(e.left)
            r = e.right
            if e.op in _FUSED and isinstance(r, ir.Ref):
                w += (_FUSED[e.op], r.slot)
            elif e.op in _FUSED and isinstance(r, ir.ParamRef):
                w += (_FUSED[e.op], self.param_offset + r.index)
            elif e.op in _FUSED and isinstance(r, ir.Const):
                w += (_FUSED[e.op] + _CONST_OFFSET, r.value)
            else:
                self.emit(r)
                w += (_BINARY[e.op], 0)
        elif isinstance(e, ir.Fn):
            for a in e.args:
                self.emit(a)
            if e.func in ("min", "max"):
                w += (OP_MIN if e.func == "min" else OP_MAX, len(e.args))
            elif e.func in ("atan2", "atan2d"):
                w += (OP_ATAN2 if e.func == "atan2" else OP_ATAN2D, 0)
            elif e.func in FUNCTION_CODES and len(e.args) == 1:
                w += (OP_FN, FUNCTION_CODES[e.func])
            else:
                raise ValueError(f"unknown function {e.func!r} with {len(e.args)} argument(s)")
        else:
            raise TypeError(f"not an IR expression: {e!r}")


def build(system: ir.IRSystem, ieee: bool = False) -> np.ndarray:
    """The tape of ``system``, to be placed at ``buf[Layout.buf_len:]`` (its last word
    included: it says where the tape starts)."""
    lay = Layout.of(system)
    base = lay.buf_len
    progs = system.programs
    n_p, n_m, n_s = len(progs), len(system.membranes), len(system.slots)
    code = _Code(lay.param_offset)
    reads: list[float] = []
    rep: list[float] = []
    table: list[float] = []
    stack = 1
    for p in progs:
        table += (0 if p.enzyme is None else p.enzyme + 1, len(reads), len(rep), len(code.words))
        reads += p.reads
        for slot, weight in p.repartition:
            rep += (slot, weight)
        code.emit(p.production)
        stack = max(stack, _max_stack(p.production))
    init_at: list[int] = []
    for e in system.init:
        init_at.append(len(code.words))
        code.emit(e)
        stack = max(stack, _max_stack(e))
    init_at.append(len(code.words))
    host = system.host
    until_at = len(code.words)
    if host is not None and host.until is not None:
        code.emit(host.until)
        stack = max(stack, _max_stack(host.until))
    until_end = len(code.words)
    host_lists: list[float] = []
    if host is not None:
        host_lists = [*host.inputs, *host.outputs, *host.restore]

    # the sections, in order, after the header
    mem_at = base + HEADER
    prog_at = mem_at + 3 * n_m
    reads_at = prog_at + 4 * n_p
    rep_at = reads_at + len(reads)
    code_at = rep_at + len(rep)
    init_tab = code_at + len(code.words)
    host_at = init_tab + len(init_at)
    lists_at = host_at + HOST_WORDS
    widest = 2 * max((len(m.programs) for m in system.membranes), default=0)
    values_at = lists_at + len(host_lists)
    active_at = values_at + n_p
    order_at = active_at + n_p
    claimed_at = order_at + widest
    stack_at = claimed_at + n_s
    end = stack_at + stack + 1  # the last word: where the tape starts

    tape = np.zeros(end - base, dtype=np.float64)
    header = [0.0] * HEADER
    header[H_CHECKED] = 0.0 if ieee else 1.0
    header[H_N_PROGRAMS] = n_p
    header[H_N_MEMBRANES] = n_m
    header[H_N_SLOTS] = n_s
    header[H_X0] = lay.x0_offset
    header[H_WORK] = lay.work_offset
    header[H_MEMBRANES] = mem_at
    header[H_PROGRAMS] = prog_at
    header[H_END] = reads_at + len(reads)
    header[H_END + 1] = rep_at + len(rep)
    header[H_END + 2] = code_at + init_at[0]  # the programs' code ends where init's starts
    header[H_INIT] = init_tab
    header[H_HOST] = host_at
    header[H_VALUES] = values_at
    header[H_ACTIVE] = active_at
    header[H_STACK] = stack_at
    header[H_ORDER] = order_at
    header[H_CLAIMED] = claimed_at
    tape[:HEADER] = header
    mems = [
        (_MODES[m.mode], m.programs[0] if m.programs else 0, len(m.programs))
        for m in system.membranes
    ]
    tape[mem_at - base : prog_at - base] = np.array(mems, dtype=np.float64).reshape(-1)
    tab = np.array(table, dtype=np.float64).reshape(-1, 4) if n_p else np.zeros((0, 4))
    tab[:, 1] += reads_at
    tab[:, 2] += rep_at
    tab[:, 3] += code_at
    tape[prog_at - base : reads_at - base] = tab.reshape(-1)
    tape[reads_at - base : rep_at - base] = reads
    tape[rep_at - base : code_at - base] = rep
    tape[code_at - base : init_tab - base] = code.words
    tape[init_tab - base : host_at - base] = np.array(init_at, dtype=np.float64) + code_at
    if host is not None:
        n_in, n_out, n_re = len(host.inputs), len(host.outputs), len(host.restore)
        tape[host_at - base : lists_at - base] = (
            1,
            0 if host.until is None else 1,
            host.max_steps,
            lists_at,
            n_in,
            lists_at + n_in,
            n_out,
            lists_at + n_in + n_out,
            n_re,
            code_at + until_at,
            code_at + until_end,
        )
        tape[lists_at - base : values_at - base] = host_lists
    tape[-1] = base
    return tape


def kernels() -> tuple[Any, Any, Any]:
    """The kernels ``(step, sample, init)``, compiled once per installation (numba's cache
    beside :mod:`penps.tape_kernels`) and loaded from there afterwards."""
    from . import tape_kernels

    return tape_kernels.step, tape_kernels.sample, tape_kernels.init
