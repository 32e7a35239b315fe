"""The array engine's instruction set and tape header: what the tape's builder
(:mod:`penps.engines.tape`) writes and its kernels (:mod:`penps.engines.tape_kernels`) read.

The layout of the tape and of an instruction word is described in :mod:`penps.engines.tape`.
"""

from __future__ import annotations

from .. import ir

# ---------------------------------------------------------------- the instruction set

OP_LD = 0  # acc = buf[a]
OP_PUSH = 1  # stack <- acc
OP_ADD_R = 2  # acc = acc + buf[a]
OP_SUB_R = 3
OP_MUL_R = 4
OP_DIV_R = 5
OP_ADD_2 = 6  # acc = buf[a] + buf[b]
OP_SUB_2 = 7
OP_MUL_2 = 8
OP_DIV_2 = 9
OP_ADD_S = 10  # acc = (stack ->) + acc
OP_SUB_S = 11
OP_MUL_S = 12
OP_DIV_S = 13
OP_ADDMUL = 14  # acc = acc + buf[a] * buf[b]
OP_SUBMUL = 15  # acc = acc - buf[a] * buf[b]
OP_BIN_R = 16  # acc = acc (sub-code) buf[a]: the other binary operators, below
OP_BIN_2 = 17  # acc = buf[a] (sub-code) buf[b]
OP_BIN_S = 18  # acc = (stack ->) (sub-code) acc
OP_NEG = 19
OP_FN = 20  # acc = f(acc), f the function of the sub-code
OP_FN_L = 21  # acc = f(buf[a])
OP_MIN_R = 22  # acc = min(acc, buf[a]), the first of equals kept
OP_MAX_R = 23
OP_MIN_2 = 24  # acc = min(buf[a], buf[b])
OP_MAX_2 = 25
OP_MIN_S = 26  # acc = min((stack ->), acc)
OP_MAX_S = 27

#: the sub-codes of OP_BIN_*
BIN_POW = 0
BIN_LT = 1
BIN_LE = 2
BIN_GT = 3
BIN_GE = 4
BIN_EQ = 5
BIN_NE = 6
BIN_ATAN2 = 7
BIN_ATAN2D = 8
BIN_CODES = {
    "^": BIN_POW,
    "<": BIN_LT,
    "<=": BIN_LE,
    ">": BIN_GT,
    ">=": BIN_GE,
    "==": BIN_EQ,
    "!=": BIN_NE,
    "atan2": BIN_ATAN2,
    "atan2d": BIN_ATAN2D,
}
#: + - * / have their own opcodes (offset 0..3 from the *_R, *_2 and *_S bases)
ARITH_CODES = {"+": 0, "-": 1, "*": 2, "/": 3}

SUB_SHIFT = 6
A_SHIFT = 12
B_SHIFT = 38
FIELD = (1 << 26) - 1  # an operand is a buf index below 2^26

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
MODE_CODES = {
    ir.ENZYMATIC: MODE_ALL,
    ir.PARALLEL: MODE_ALL,
    ir.RANDOM: MODE_RANDOM,
    ir.SEQUENTIAL: MODE_SEQUENTIAL,
    ir.ONE_PARALLEL: MODE_ONE_PARALLEL,
}

# header words, at the tape's start (buf[-1]); every offset stored is absolute in buf
H_CHECKED = 0
H_N_PROGRAMS = 1
H_N_MEMBRANES = 2
H_N_SLOTS = 3
H_X0 = 4
H_WORK = 5
H_MEMBRANES = 6  # 3 words each: mode, first program, count
H_PROGRAMS = 7  # per program: where its record starts
H_INIT = 8  # per slot: where its initial value's code starts; one more word: the end
H_HOST = 9  # has host, has until, max steps, inputs, n, outputs, n, restore, n, until code
H_VALUES = 10  # scratch: the workspace value of each program applied this step, before it
H_STACK = 11  # scratch: the evaluation stack
H_ACTIVE = 12  # scratch: the programs applied this step
H_ORDER = 13  # scratch, 2 words per program of the widest membrane (sequential, one-parallel)
H_CLAIMED = 14  # scratch: per slot, 1 while a program taken by one-parallel reads it
H_CONSUMED = 15  # scratch: per slot, 1 once a program applied this step has read it
H_ACC0 = 16  # scratch: per slot, its new value if consumed (0.0 + the shares so far)
H_ACCX = 17  # scratch: per slot, its new value if not (its value + the shares so far)
H_RESET = 18  # per slot, 1 if a zero-reset membrane clears it every step
# fixed point (docs/semantics.md, "Fixed point"): H_FRAC is F + 1 (0: doubles)
H_FRAC = 19
H_LO = 20  # the smallest raw value, -2^(W-1)
H_HI = 21  # the largest, 2^(W-1) - 1
H_TANH = 22  # where tanh's table of raw values starts (0: the model has no tanh)
H_OVERFLOW = 23  # scratch: per slot, the first program (+ 1) whose share took acc0 out of
# the format, then per slot the same for accx (0: none)
HEADER = 24
HOST_WORDS = 11
R_READS = 5  # a record's reads start after its 5 counts
