"""The array engine's kernels: ``init``, ``step`` and ``sample`` over a tape in ``buf``.

The tape's layout is :mod:`penps.engines.tape`'s, its instruction set
:mod:`penps.engines.tape_isa`'s; these functions run any model's tape, so numba compiles
them once per installation (``cache=True``: the machine code is kept in penps's cache
folder, :func:`penps.engines.jit.own_numba_cache`) and every model after that loads nothing
new. Importing this module compiles ``step`` and ``init`` (or loads them from the cache),
and :func:`penps.engines.tape.kernels` compiles ``sample`` too for a model with a host:
it does it on first use. A helper that is inlined (``inline="always"``) is compiled again
in every function that calls it, so only the code of a step's productions inlines the
evaluation loop; the rest calls one compiled copy (:func:`_evaluate_called`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, cast

import numba
import numpy as np
from llvmlite import ir as llvm
from numba.core import types
from numba.extending import intrinsic

from ..fixed import TANH_BITS, TANH_END
from ..kernel import (
    DIVISION_KIND,
    DOMAIN_KIND,
    IB_ERROR,
    IB_ERROR_KIND,
    IB_ERROR_STEP,
    IB_HALTED,
    IB_LAST_STEPS,
    IB_RNG,
    IB_STEPS,
    NONFINITE_KIND,
    OVERFLOW_KIND,
    SPLITMIX_GAMMA,
    SPLITMIX_M1,
    SPLITMIX_M2,
)
from .jit import own_numba_cache
from .tape_isa import (
    A_SHIFT,
    B_SHIFT,
    BIN_ATAN2,
    BIN_EQ,
    BIN_GE,
    BIN_GT,
    BIN_LE,
    BIN_LT,
    BIN_NE,
    BIN_POW,
    FIELD,
    FUNCTION_CODES,
    H_ACC0,
    H_ACCX,
    H_ACTIVE,
    H_CHECKED,
    H_CLAIMED,
    H_CONSUMED,
    H_FRAC,
    H_HI,
    H_HOST,
    H_INIT,
    H_LO,
    H_MEMBRANES,
    H_N_MEMBRANES,
    H_N_PROGRAMS,
    H_N_SLOTS,
    H_ORDER,
    H_OVERFLOW,
    H_PROGRAMS,
    H_RESET,
    H_STACK,
    H_TANH,
    H_VALUES,
    H_WORK,
    H_X0,
    MODE_ONE_PARALLEL,
    MODE_RANDOM,
    MODE_SEQUENTIAL,
    OP_ADD_2,
    OP_ADD_R,
    OP_ADD_S,
    OP_ADDMUL,
    OP_BIN_2,
    OP_BIN_R,
    OP_BIN_S,
    OP_DIV_2,
    OP_DIV_R,
    OP_DIV_S,
    OP_FN,
    OP_FN_L,
    OP_LD,
    OP_MAX_2,
    OP_MAX_R,
    OP_MIN_2,
    OP_MIN_R,
    OP_MIN_S,
    OP_NEG,
    OP_PUSH,
    OP_SUBMUL,
    R_READS,
    SUB_SHIFT,
)

own_numba_cache()  # numba's code for these kernels under PENPS_CACHE (penps.engines.jit)

_GAMMA = np.uint64(SPLITMIX_GAMMA)
_M1 = np.uint64(SPLITMIX_M1)
_M2 = np.uint64(SPLITMIX_M2)
_TWO_M53 = 2.0**-53
_DEG = math.pi / 180.0
_HALF_PI = math.pi / 2.0


@numba.njit(
    numba.float64(numba.int64, numba.float64),
    cache=True,
    error_model="numpy",
    nogil=True,
    boundscheck=False,
)
def _function(code: int, x: float) -> float:
    """A one-argument function (its domain is checked by the caller)."""
    if code == 0:
        return math.sin(x)
    if code == 1:
        return math.cos(x)
    if code == 2:
        return math.tan(x)
    if code == 3:
        return math.atan(x)
    if code == 4:
        return math.sinh(x)
    if code == 5:
        return math.cosh(x)
    if code == 6:
        return math.tanh(x)
    if code == 7:
        return math.exp(x)
    if code == 8:
        return abs(x)
    if code == 9:
        return np.floor(x)
    if code == 10:
        return np.ceil(x)
    if code == 11:
        return _HALF_PI - math.atan(x)
    if code == 12:
        return math.sin(x * _DEG)
    if code == 13:
        return math.cos(x * _DEG)
    if code == 14:
        return math.tan(x * _DEG)
    if code == 15:
        return math.atan(x) / _DEG
    if code == 16:
        return (_HALF_PI - math.atan(x)) / _DEG
    if code == 17:
        return np.float64(x > 0.0) - np.float64(x < 0.0)
    if code == 18:
        return math.log(x)
    if code == 19:
        return math.log10(x)
    if code == 20:
        return math.log2(x)
    if code == 21:
        return math.sqrt(x)
    if code == 22:
        return math.asin(x)
    if code == 23:
        return math.acos(x)
    if code == 24:
        return math.asin(x) / _DEG
    if code == 25:
        return math.acos(x) / _DEG
    if code == 26:
        return 1.0 / math.tan(x)
    return 1.0 / math.tan(x * _DEG)


@numba.njit(
    numba.boolean(numba.int64, numba.float64),
    cache=True,
    error_model="numpy",
    nogil=True,
    boundscheck=False,
)
def _outside(code: int, x: float) -> bool:
    """Whether ``x`` is outside the domain of function ``code`` (penps.functions' rules)."""
    if code >= 18 and code <= 20:
        return x <= 0.0
    if code == 21:
        return x < 0.0
    if code >= 22 and code <= 25:
        return not (x >= -1.0 and x <= 1.0)
    if code == 26:
        return math.tan(x) == 0.0
    if code == 27:
        return math.tan(x * _DEG) == 0.0
    return False


# ---------------------------------------------------------------- the tape's words
#
# The kernels read and write the tape through the address of buf's data (``mem``) with
# these four intrinsics: a word as a float64 or as an int64 (the tape's indices and code),
# at an index. Helpers that took the array itself would pay numba's reference counting
# (two atomic operations) on every call, that is on every program of every step; an
# address is a plain integer. Every index the kernels use comes from the tape that
# penps.engines.tape built for this buffer, so it is in bounds (the tests run every engine on it).


def _pointer(builder, address, index, kind):
    ptr = builder.inttoptr(address, llvm.PointerType(kind))
    return builder.gep(ptr, [index])


def _get_intrinsic(typingctx, address, index):
    """buf[index] (a float64)."""

    def codegen(context, builder, signature, args):
        return builder.load(_pointer(builder, args[0], args[1], llvm.DoubleType()))

    return types.float64(address, index), codegen


_get = cast(Callable[[int, int], float], intrinsic(_get_intrinsic))


def _int_intrinsic(typingctx, address, index):
    """The word buf[index] read as an int64."""

    def codegen(context, builder, signature, args):
        return builder.load(_pointer(builder, args[0], args[1], llvm.IntType(64)))

    return types.int64(address, index), codegen


_int = cast(Callable[[int, int], int], intrinsic(_int_intrinsic))


def _put_intrinsic(typingctx, address, index, value):
    """buf[index] = value (a float64)."""

    def codegen(context, builder, signature, args):
        v = context.cast(builder, args[2], signature.args[2], types.float64)
        builder.store(v, _pointer(builder, args[0], args[1], llvm.DoubleType()))

    return types.void(address, index, value), codegen


_put = cast(Callable[[int, int, float], None], intrinsic(_put_intrinsic))


def _put_int_intrinsic(typingctx, address, index, value):
    """The word buf[index] = value as an int64."""

    def codegen(context, builder, signature, args):
        v = context.cast(builder, args[2], signature.args[2], types.int64)
        builder.store(v, _pointer(builder, args[0], args[1], llvm.IntType(64)))

    return types.void(address, index, value), codegen


_put_int = cast(Callable[[int, int, int], None], intrinsic(_put_int_intrinsic))


@numba.njit(inline="always", cache=True)
def _memory(buf):
    """What the four accessors above take: the address of buf's data."""
    return buf.ctypes.data


if getattr(numba.config, "DISABLE_JIT", 0):  # NUMBA_DISABLE_JIT=1: the same kernels as Python
    import warnings

    # splitmix64 wraps modulo 2**64 on purpose, and --ieee lets a value overflow or divide
    # by zero: numpy scalars warn about both, numba's code does not
    warnings.filterwarnings("ignore", category=RuntimeWarning, module=__name__)

    def _memory(buf):  # type: ignore[misc]
        """buf's words as float64 and as int64 (an address cannot be read in Python)."""
        return buf, buf.view(np.int64)

    def _get(mem, index):
        return mem[0][index]

    def _int(mem, index):
        return int(mem[1][index])

    def _put(mem, index, value):
        mem[0][index] = value

    def _put_int(mem, index, value):
        mem[1][index] = value


_OPTS: dict[str, Any] = {"cache": True, "error_model": "numpy", "nogil": True, "boundscheck": False}


@numba.njit(inline="always", **_OPTS)
def _binary(sub, x, y, checked):
    """``x (sub) y`` for the operators without an opcode of their own: (value, fault)."""
    if sub == BIN_POW:
        if checked:
            if x == 0.0 and y < 0.0:
                return 0.0, DIVISION_KIND
            if x < 0.0 and y != np.floor(y):
                return 0.0, DOMAIN_KIND
        return x**y, 0
    if sub == BIN_LT:
        return (1.0 if x < y else 0.0), 0
    if sub == BIN_LE:
        return (1.0 if x <= y else 0.0), 0
    if sub == BIN_GT:
        return (1.0 if x > y else 0.0), 0
    if sub == BIN_GE:
        return (1.0 if x >= y else 0.0), 0
    if sub == BIN_EQ:
        return (1.0 if x == y else 0.0), 0
    if sub == BIN_NE:
        return (1.0 if x != y else 0.0), 0
    if sub == BIN_ATAN2:
        return math.atan2(x, y), 0
    return math.atan2(x, y) / _DEG, 0


@numba.njit(inline="always", **_OPTS)
def _arith(k, x, y, checked):
    """``x + - * / y`` for k = 0 1 2 3: (value, fault)."""
    if k == 2:
        return x * y, 0
    if k == 0:
        return x + y, 0
    if k == 1:
        return x - y, 0
    if checked and y == 0.0:
        return 0.0, DIVISION_KIND
    return x / y, 0


@numba.njit(inline="always", **_OPTS)
def _evaluate(mem, pc, end, sp, checked):
    """Run the code _int(mem, pc:end) (stack at _get(mem, sp:)): (value, fault kind or 0)."""
    acc = 0.0
    fault = 0
    while pc < end:
        w = _int(mem, pc)
        pc += 1
        op = w & 63
        a = (w >> A_SHIFT) & FIELD
        if op == OP_ADDMUL:
            acc = acc + _get(mem, a) * _get(mem, (w >> B_SHIFT) & FIELD)
        elif op <= OP_DIV_R and op >= OP_ADD_R:
            acc, fault = _arith(op - OP_ADD_R, acc, _get(mem, a), checked)
        elif op <= OP_DIV_2 and op >= OP_ADD_2:
            acc, fault = _arith(
                op - OP_ADD_2, _get(mem, a), _get(mem, (w >> B_SHIFT) & FIELD), checked
            )
        elif op == OP_LD:
            acc = _get(mem, a)
        elif op == OP_PUSH:
            _put(mem, sp, acc)
            sp += 1
        elif op <= OP_DIV_S and op >= OP_ADD_S:
            sp -= 1
            acc, fault = _arith(op - OP_ADD_S, _get(mem, sp), acc, checked)
        elif op == OP_SUBMUL:
            acc = acc - _get(mem, a) * _get(mem, (w >> B_SHIFT) & FIELD)
        elif op == OP_FN or op == OP_FN_L:
            code = (w >> SUB_SHIFT) & 63
            x = _get(mem, a) if op == OP_FN_L else acc
            if checked and _outside(code, x):
                return 0.0, DOMAIN_KIND
            acc = _function(code, x)
        elif op == OP_BIN_R:
            acc, fault = _binary((w >> SUB_SHIFT) & 63, acc, _get(mem, a), checked)
        elif op == OP_BIN_2:
            sub = (w >> SUB_SHIFT) & 63
            acc, fault = _binary(sub, _get(mem, a), _get(mem, (w >> B_SHIFT) & FIELD), checked)
        elif op == OP_BIN_S:
            sp -= 1
            acc, fault = _binary((w >> SUB_SHIFT) & 63, _get(mem, sp), acc, checked)
        elif op == OP_NEG:
            acc = -acc
        elif op == OP_MIN_R or op == OP_MAX_R:
            v = _get(mem, a)
            if (v < acc) if op == OP_MIN_R else (v > acc):
                acc = v
        elif op == OP_MIN_2 or op == OP_MAX_2:
            acc = _get(mem, a)
            v = _get(mem, (w >> B_SHIFT) & FIELD)
            if (v < acc) if op == OP_MIN_2 else (v > acc):
                acc = v
        else:  # OP_MIN_S, OP_MAX_S: the accumulator is the later argument
            sp -= 1
            v = acc
            acc = _get(mem, sp)
            if (v < acc) if op == OP_MIN_S else (v > acc):
                acc = v
        if fault != 0:
            return 0.0, fault
    if checked and acc - acc != 0.0:
        return acc, NONFINITE_KIND
    return acc, 0


@numba.njit(
    types.Tuple((types.float64, types.int64))(
        types.uint64, types.int64, types.int64, types.int64, types.boolean
    ),
    **_OPTS,
)
def _evaluate_called(mem, pc, end, sp, checked):
    """:func:`_evaluate` compiled once as a function of its own, for the code that runs
    less often than a step's productions (guards, initial values, the halting condition):
    numba compiles an inlined helper again at every call site, and each copy of this one
    costs seconds of the kernels' first compile."""
    return _evaluate(mem, pc, end, sp, checked)


# ---------------------------------------------------------------- fixed point
#
# docs/semantics.md, "Fixed point" (penps.fixed is the reference): the buffers hold the
# values as doubles (r * 2^-F, exact), a leaf is loaded as its raw int64 r, and every
# operation is penps.fixed's on raw values with W <= 32 (a product of two raw values, or
# one shifted left by F, fits in an int64), its result checked against [lo, hi]. The
# stack and the new values of a step (acc0, accx) hold raw int64 words in this mode.

_FX_ABS = FUNCTION_CODES["abs"]
_FX_SGN = FUNCTION_CODES["sgn"]
_FX_FLOOR = FUNCTION_CODES["floor"]
_FX_CEIL = FUNCTION_CODES["ceil"]
_FX_TANH_CELLS = TANH_END << TANH_BITS  # the table's last index


@numba.njit(inline="always", **_OPTS)
def _raw(mem, a, scale):
    """The raw value of the double at buf[a] (a value of the format)."""
    return int(np.rint(_get(mem, a) * scale))


@numba.njit(inline="always", **_OPTS)
def _fx_binary(code, x, y, f, one):
    """Raw ``x (code) y``, unchecked: code 0..3 is + - * /, 4 + sub the other operators
    (``^``: y is the whole exponent, repeated products checked by the caller); (value,
    fault)."""
    if code == 0:
        return x + y, 0
    if code == 1:
        return x - y, 0
    if code == 2:
        return (x * y) >> f, 0
    if code == 3:
        if y == 0:
            return np.int64(0), DIVISION_KIND
        return (x << f) // y, 0
    sub = code - 4
    if sub == BIN_LT:
        t = x < y
    elif sub == BIN_LE:
        t = x <= y
    elif sub == BIN_GT:
        t = x > y
    elif sub == BIN_GE:
        t = x >= y
    elif sub == BIN_EQ:
        t = x == y
    else:
        t = x != y
    return (one if t else np.int64(0)), 0


@numba.njit(**_OPTS)
def _fx_power(x, n, f, lo, hi, one):
    """Raw ``x ^ n`` for a whole 0 <= n <= 64: 1, or n - 1 products left to right, each
    checked; (value, fault)."""
    if n == 0:
        return one, (OVERFLOW_KIND if one > hi else 0)
    acc = x
    for _ in range(n - 1):
        acc = (acc * x) >> f
        if acc < lo or acc > hi:
            return acc, OVERFLOW_KIND
    return acc, 0


@numba.njit(**_OPTS)
def _fx_function(mem, code, x, f, one, tanh):
    """Raw ``abs sgn floor ceil tanh`` of ``x``, unchecked (penps.fixed's forms; tanh by
    its table at ``tanh``)."""
    if code == _FX_ABS:
        return -x if x < 0 else x
    if code == _FX_SGN:
        return one if x > 0 else (-one if x < 0 else np.int64(0))
    if code == _FX_FLOOR:
        return (x >> f) << f
    if code == _FX_CEIL:
        return ((x + (one - 1)) >> f) << f
    m = -x if x < 0 else x  # tanh
    t = m << TANH_BITS
    i = t >> f
    if i >= _FX_TANH_CELLS:
        y = _int(mem, tanh + _FX_TANH_CELLS)
    else:
        y0 = _int(mem, tanh + i)
        y = y0 + (((_int(mem, tanh + i + 1) - y0) * (t - (i << f))) >> f)
    return -y if x < 0 else y


@numba.njit(**_OPTS)
def _evaluate_fixed(mem, pc, end, sp, h):
    """Run the code _int(mem, pc:end) on raw values (stack of int64 words at sp): (raw
    value, fault kind or 0), the first failing operation in penps.fixed's order."""
    f = _int(mem, h + H_FRAC) - 1
    lo = _int(mem, h + H_LO)
    hi = _int(mem, h + H_HI)
    tanh = _int(mem, h + H_TANH)
    one = np.int64(1) << f
    scale = np.float64(one)
    acc = 0
    while pc < end:
        w = _int(mem, pc)
        pc += 1
        op = w & 63
        a = (w >> A_SHIFT) & FIELD
        b = (w >> B_SHIFT) & FIELD
        sub = (w >> SUB_SHIFT) & 63
        fault = 0
        if op == OP_LD:
            acc = _raw(mem, a, scale)
            continue
        if op == OP_PUSH:
            _put_int(mem, sp, acc)
            sp += 1
            continue
        if op == OP_ADDMUL or op == OP_SUBMUL:  # acc +- (a * b), the product checked first
            t = (_raw(mem, a, scale) * _raw(mem, b, scale)) >> f
            if t < lo or t > hi:
                return t, OVERFLOW_KIND
            acc = acc + t if op == OP_ADDMUL else acc - t
        elif op == OP_NEG:
            acc = -acc
        elif op == OP_FN or op == OP_FN_L:
            acc = _fx_function(mem, sub, _raw(mem, a, scale) if op == OP_FN_L else acc, f, one,
                               tanh)  # fmt: skip
        elif op >= OP_MIN_R:  # min and max: the first of equals kept, nothing to check
            is_min = op == OP_MIN_R or op == OP_MIN_2 or op == OP_MIN_S
            if op == OP_MIN_R or op == OP_MAX_R:
                x, y = acc, _raw(mem, a, scale)
            elif op == OP_MIN_2 or op == OP_MAX_2:
                x, y = _raw(mem, a, scale), _raw(mem, b, scale)
            else:
                sp -= 1
                x, y = _int(mem, sp), acc
            acc = y if ((y < x) if is_min else (y > x)) else x
            continue
        else:  # the binary operators: left operand x, right y
            if op >= OP_ADD_R and op <= OP_DIV_R:
                x, code = acc, op - OP_ADD_R
            elif op >= OP_ADD_2 and op <= OP_DIV_2:
                x, code = _raw(mem, a, scale), op - OP_ADD_2
                a = b
            elif op >= OP_ADD_S and op <= OP_DIV_S:
                x, code = _int(mem, sp - 1), op - OP_ADD_S
            elif op == OP_BIN_R:
                x, code = acc, 4 + sub
            elif op == OP_BIN_2:
                x, code = _raw(mem, a, scale), 4 + sub
                a = b
            else:  # OP_BIN_S
                x, code = _int(mem, sp - 1), 4 + sub
            if op == OP_BIN_S or (op >= OP_ADD_S and op <= OP_DIV_S):
                sp -= 1
                y = acc
            elif code == 4 + BIN_POW:  # the exponent: a whole count, not a raw value
                acc, fault = _fx_power(x, np.int64(_get(mem, a)), f, lo, hi, one)
                if fault != 0:
                    return acc, fault
                continue
            else:
                y = _raw(mem, a, scale)
            acc, fault = _fx_binary(code, x, y, f, one)
            if fault != 0:
                return acc, fault
        if acc < lo or acc > hi:
            return acc, OVERFLOW_KIND
    return acc, 0


@numba.njit(inline="always", **_OPTS)
def _draw(rng):
    """One splitmix64 draw: (new state, u in [0, 1))."""
    rng = rng + _GAMMA
    z = (rng ^ (rng >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    z = z ^ (z >> np.uint64(31))
    return rng, np.float64(z >> np.uint64(11)) * _TWO_M53


@numba.njit(
    types.boolean(types.uint64, types.int64, types.int64, types.int64, types.int64), **_OPTS
)
def _guard_holds(mem, pc, end, stack, h):
    """Whether the guard whose code is _int(mem, pc:end) holds (IEEE arithmetic: it never
    fails; in fixed point, a fault makes it not hold). A function of its own: the step
    inlines the gate's test, and calls this only for a program that has a guard."""
    if _int(mem, h + H_FRAC) != 0:
        raw, fault = _evaluate_fixed(mem, pc, end, stack, h)
        return fault == 0 and raw != 0
    value, _ = _evaluate_called(mem, pc, end, stack, False)
    return value != 0.0


@numba.njit(inline="always", **_OPTS)
def _gate_open(mem, r, stack, h):
    """Whether the program whose record starts at _int(mem, r) is active: its gate open (no
    gate, no reads, or its enzyme > min(what F reads), the first of equals kept) and its
    guard, if it has one, not 0.0 (IEEE arithmetic: it never fails; ``stack`` is free). In
    fixed point (the tape at ``h`` says) the gate compares the doubles of raw values (the
    same order) and the guard is computed on raw values, a fault making it not hold."""
    gate = _int(mem, r)
    n_reads = _int(mem, r + 1)
    if gate != 0 and n_reads != 0:
        j = r + R_READS
        low = _get(mem, _int(mem, j))
        for k in range(j + 1, j + n_reads):
            v = _get(mem, _int(mem, k))
            if v < low:
                low = v
        if not _get(mem, gate - 1) > low:
            return False
    n_guard = _int(mem, r + 4)
    if n_guard == 0:
        return True
    g0 = r + R_READS + n_reads + _int(mem, r + 2) + 2 * _int(mem, r + 3)
    return _guard_holds(mem, g0, g0 + n_guard, stack, h)


@numba.njit(**_OPTS)
def _one_parallel(mem, progs, first, count, order, claimed, rng, stack, h):
    """A one-parallel membrane's choice (docs/semantics.md): Fisher-Yates over its
    ``count`` programs from the identity (count - 1 draws, i = count-1 first), then one
    greedy pass in that order taking each active program that reads no slot already
    claimed. Leaves word order + j = 1 for each taken position j, else 0; the claimed
    flags are all 0 again on return. Returns the generator state."""
    perm = order + count  # the permutation; order[0..count) gets the taken flags
    for j in range(count):
        _put_int(mem, perm + j, j)
    for i in range(count - 1, 0, -1):
        rng, u = _draw(rng)
        j = int(u * (i + 1))
        x = _int(mem, perm + i)
        _put_int(mem, perm + i, _int(mem, perm + j))
        _put_int(mem, perm + j, x)
    for j in range(count):
        _put_int(mem, order + j, 0)
    for k in range(count):
        j = _int(mem, perm + k)
        r = _int(mem, progs + first + j)
        if not _gate_open(mem, r, stack, h):
            continue
        r0 = r + R_READS
        r1 = r0 + _int(mem, r + 1)
        free = True
        for q in range(r0, r1):
            if _int(mem, claimed + _int(mem, q)) != 0:
                free = False
                break
        if free:
            for q in range(r0, r1):
                _put_int(mem, claimed + _int(mem, q), 1)
            _put_int(mem, order + j, 1)
    for j in range(count):
        if _int(mem, order + j) != 0:
            r = _int(mem, progs + first + j)
            r0 = r + R_READS
            for q in range(r0, r0 + _int(mem, r + 1)):
                _put_int(mem, claimed + _int(mem, q), 0)
    return rng


@numba.njit(**_OPTS)
def _fx_shares(mem, c1, n_targets, raw, acc0, accx, overflow, n_slots, lo, hi, which):
    """Fixed point: add a production's raw shares to its targets' two candidate new values
    (floor(raw * c_i / C) for each target but the last, the rest to the last); a sum out
    of the format marks the slot's candidate with ``which`` (the program + 1) if it is the
    first to take it out."""
    rest = raw
    for q in range(n_targets):
        j = c1 + 2 * q
        s = _int(mem, j)
        if q == n_targets - 1:
            share = rest
        else:
            k = _int(mem, j + 1)
            share = (raw * np.int64(_get(mem, k))) // np.int64(_get(mem, k + 1))
            rest -= share
        v0 = _int(mem, acc0 + s) + share
        vx = _int(mem, accx + s) + share
        _put_int(mem, acc0 + s, v0)
        _put_int(mem, accx + s, vx)
        if (v0 < lo or v0 > hi) and _int(mem, overflow + s) == 0:
            _put_int(mem, overflow + s, which)
        if (vx < lo or vx > hi) and _int(mem, overflow + n_slots + s) == 0:
            _put_int(mem, overflow + n_slots + s, which)


@numba.njit(**_OPTS)
def _fx_overflow(mem, n_slots, consumed, reset, overflow):
    """Fixed point, at the end of a step: the first program (+ 1) whose share took a slot's
    new value out of the format (the candidate that applies), 0 if none."""
    first = 0
    for s in range(n_slots):
        cleared = _int(mem, consumed + s) != 0 or _int(mem, reset + s) != 0
        which = _int(mem, overflow + s) if cleared else _int(mem, overflow + n_slots + s)
        if which != 0 and (first == 0 or which < first):
            first = which
    return first


@numba.njit(inline="always", **_OPTS)
def _fail(mem, ibuf, work, values, active, n_active, consumed, n_slots, which, kind):
    """A failing step changes nothing: the workspace back, no marks; the error recorded."""
    for k in range(n_active):
        q = _int(mem, active + k)
        _put(mem, work + q, _get(mem, values + k))
    for s in range(n_slots):
        _put_int(mem, consumed + s, 0)
    ibuf[IB_ERROR] = which
    ibuf[IB_ERROR_STEP] = ibuf[IB_STEPS] + np.uint64(1)
    ibuf[IB_ERROR_KIND] = kind
    return 1


_STEP_SIG = numba.int64(numba.float64[::1], numba.uint64[::1], numba.int64)


@numba.njit(_STEP_SIG, **_OPTS)
def step(buf, ibuf, n):
    """Run n steps; 0, or 1 on a runtime error (the state as at the failing step's start)."""
    mem = _memory(buf)
    h = int(buf[buf.size - 1])
    checked = _int(mem, h + H_CHECKED) != 0
    n_mem = _int(mem, h + H_N_MEMBRANES)
    mems = _int(mem, h + H_MEMBRANES)
    progs = _int(mem, h + H_PROGRAMS)
    work = _int(mem, h + H_WORK)
    values = _int(mem, h + H_VALUES)
    stack = _int(mem, h + H_STACK)
    active = _int(mem, h + H_ACTIVE)
    order = _int(mem, h + H_ORDER)
    claimed = _int(mem, h + H_CLAIMED)
    n_slots = _int(mem, h + H_N_SLOTS)
    acc0 = _int(mem, h + H_ACC0)
    accx = _int(mem, h + H_ACCX)
    consumed = _int(mem, h + H_CONSUMED)
    reset = _int(mem, h + H_RESET)
    # fixed point: acc0 and accx hold raw int64 words; overflow marks the sums out of range
    fx = _int(mem, h + H_FRAC) != 0
    scale = np.float64(np.int64(1) << (_int(mem, h + H_FRAC) - 1)) if fx else 1.0
    inv = 1.0 / scale
    lo, hi, overflow = _int(mem, h + H_LO), _int(mem, h + H_HI), _int(mem, h + H_OVERFLOW)
    # One pass over the programs per step. Each slot's new value is computed twice as the
    # shares come, in program order: from 0.0 (acc0, if the step consumes the slot) and
    # from its value (accx, if not); at the end of the step the one that applies is kept.
    # These are the interpreter's additions (consume everything, then add the shares),
    # without a second and third pass over the programs' records.
    for s in range(n_slots):
        if fx:
            _put_int(mem, acc0 + s, 0)
            _put_int(mem, accx + s, _raw(mem, s, scale))
            _put_int(mem, overflow + s, 0)
            _put_int(mem, overflow + n_slots + s, 0)
        else:
            _put(mem, acc0 + s, 0.0)
            _put(mem, accx + s, _get(mem, s))
    rng = ibuf[IB_RNG]
    for _ in range(n):
        n_active = 0
        for m in range(n_mem):
            mode = _int(mem, mems + 3 * m)
            first = _int(mem, mems + 3 * m + 1)
            count = _int(mem, mems + 3 * m + 2)
            if count == 0:
                continue
            if mode == MODE_RANDOM:  # one draw picks the candidate
                rng, u = _draw(rng)
                first = first + int(u * count)
                count = 1
            elif mode == MODE_SEQUENTIAL:  # one draw picks one of the active programs
                k = 0
                for p in range(first, first + count):
                    if _gate_open(mem, _int(mem, progs + p), stack, h):
                        _put_int(mem, order + k, p)
                        k += 1
                rng, u = _draw(rng)
                if k == 0:
                    continue
                first = _int(mem, order + int(u * k))
                count = 1
            elif mode == MODE_ONE_PARALLEL:
                rng = _one_parallel(mem, progs, first, count, order, claimed, rng, stack, h)
            for p in range(first, first + count):
                r = _int(mem, progs + p)
                if mode == MODE_ONE_PARALLEL:
                    if _int(mem, order + p - first) == 0:  # not taken
                        continue
                elif mode != MODE_SEQUENTIAL and not _gate_open(mem, r, stack, h):
                    continue
                c0 = r + R_READS + _int(mem, r + 1)
                c1 = c0 + _int(mem, r + 2)
                raw = np.int64(0)
                if fx:
                    raw, fault = _evaluate_fixed(mem, c0, c1, stack, h)
                    value = np.float64(raw) * inv
                else:
                    value, fault = _evaluate(mem, c0, c1, stack, checked)
                if fault != 0:
                    return _fail(mem, ibuf, work, values, active, n_active, consumed, n_slots,
                                 p + 1, fault)  # fmt: skip
                _put(mem, values + n_active, _get(mem, work + p))  # kept for a fault
                _put(mem, work + p, value)
                _put_int(mem, active + n_active, p)
                n_active += 1
                for j in range(r + R_READS, c0):
                    _put_int(mem, consumed + _int(mem, j), 1)
                if fx:
                    _fx_shares(mem, c1, _int(mem, r + 3), raw, acc0, accx, overflow, n_slots, lo,
                               hi, p + 1)  # fmt: skip
                    continue
                for q in range(_int(mem, r + 3)):
                    j = c1 + 2 * q
                    s = _int(mem, j)
                    share = _get(mem, _int(mem, j + 1)) * value
                    _put(mem, acc0 + s, _get(mem, acc0 + s) + share)
                    _put(mem, accx + s, _get(mem, accx + s) + share)
        if fx:
            which = _fx_overflow(mem, n_slots, consumed, reset, overflow)
            if which != 0:
                return _fail(mem, ibuf, work, values, active, n_active, consumed, n_slots,
                             which, OVERFLOW_KIND)  # fmt: skip
        for s in range(n_slots):
            cleared = _int(mem, consumed + s) != 0 or _int(mem, reset + s) != 0
            if fx:
                r = _int(mem, acc0 + s) if cleared else _int(mem, accx + s)
                _put(mem, s, np.float64(r) * inv)
                _put_int(mem, acc0 + s, 0)
                _put_int(mem, accx + s, r)
            else:
                v = _get(mem, acc0 + s) if cleared else _get(mem, accx + s)
                _put(mem, s, v)
                _put(mem, acc0 + s, 0.0)
                _put(mem, accx + s, v)
            _put_int(mem, consumed + s, 0)
        ibuf[IB_RNG] = rng
        ibuf[IB_STEPS] += np.uint64(1)
    return 0


@numba.njit(numba.int64(numba.float64[::1]), **_OPTS)
def init(buf):
    """Compute the initial values _get(mem, X0:X0+N_SLOTS) from the parameters; 1 if one fails."""
    mem = _memory(buf)
    h = int(buf[buf.size - 1])
    checked = _int(mem, h + H_CHECKED) != 0
    n_slots = _int(mem, h + H_N_SLOTS)
    x0 = _int(mem, h + H_X0)
    tab = _int(mem, h + H_INIT)
    stack = _int(mem, h + H_STACK)
    fx = _int(mem, h + H_FRAC) != 0
    if fx:  # the parameters rounded into the format first (1 if one does not fit)
        scale = np.float64(np.int64(1) << (_int(mem, h + H_FRAC) - 1))
        lo = np.float64(_int(mem, h + H_LO))
        hi = np.float64(_int(mem, h + H_HI))
        for j in range(x0 + n_slots, _int(mem, h + H_WORK)):
            t = np.rint(_get(mem, j) * scale)
            if not (t >= lo and t <= hi):
                return 1
        for j in range(x0 + n_slots, _int(mem, h + H_WORK)):
            _put(mem, j, np.rint(_get(mem, j) * scale) / scale)
    failed = 0
    for i in range(n_slots):
        if fx:
            raw, fault = _evaluate_fixed(mem, _int(mem, tab + i), _int(mem, tab + i + 1), stack, h)
            value = np.float64(raw) / scale
        else:
            value, fault = _evaluate_called(mem, _int(mem, tab + i), _int(mem, tab + i + 1), stack,
                                     checked)  # fmt: skip
        if fault != 0:
            failed = 1
        _put(mem, x0 + i, value)
    return failed


#: ``sample``'s signature: compiled when a model with a host needs it
#: (:func:`penps.engines.tape.kernels`), not on import (a model without a host never
#: calls it).
SAMPLE_SIG = numba.int64(
    numba.float64[::1], numba.uint64[::1], numba.float64[::1], numba.float64[::1]
)


@numba.njit(**_OPTS)
def sample(buf, ibuf, inputs, outputs):
    """One host sample; the number of steps run, or -1 on a runtime error."""
    mem = _memory(buf)
    h = int(buf[buf.size - 1])
    ibuf[IB_LAST_STEPS] = 0
    ibuf[IB_HALTED] = 0
    host = _int(mem, h + H_HOST)
    s0 = ibuf[IB_STEPS]
    if _int(mem, host) == 0:
        if step(buf, ibuf, 1) != 0:
            return -1
        ibuf[IB_LAST_STEPS] = 1
        return 1
    x0 = _int(mem, h + H_X0)
    max_steps = _int(mem, host + 2)
    inp, n_in = _int(mem, host + 3), _int(mem, host + 4)
    out, n_out = _int(mem, host + 5), _int(mem, host + 6)
    res, n_res = _int(mem, host + 7), _int(mem, host + 8)
    n_prog = _int(mem, h + H_N_PROGRAMS)
    fx = _int(mem, h + H_FRAC) != 0
    scale = np.float64(np.int64(1) << (_int(mem, h + H_FRAC) - 1)) if fx else 1.0
    if fx:  # an input that does not fit the format: the sample changes nothing
        lo = np.float64(_int(mem, h + H_LO))
        hi = np.float64(_int(mem, h + H_HI))
        for i in range(n_in):
            t = np.rint(inputs[i] * scale)
            if not (t >= lo and t <= hi):
                ibuf[IB_ERROR] = n_prog + 2
                ibuf[IB_ERROR_STEP] = s0 + np.uint64(1)
                ibuf[IB_ERROR_KIND] = OVERFLOW_KIND
                return -1
    for j in range(res, res + n_res):
        s = _int(mem, j)
        _put(mem, s, _get(mem, x0 + s))
    for i in range(n_in):
        v = np.rint(inputs[i] * scale) / scale if fx else inputs[i]
        _put(mem, _int(mem, inp + i), v)
    if _int(mem, host + 1) == 0:
        r = step(buf, ibuf, max_steps)
        k = ibuf[IB_STEPS] - s0
        ibuf[IB_LAST_STEPS] = k
        if r != 0:
            return -1
    else:
        checked = _int(mem, h + H_CHECKED) != 0
        work = _int(mem, h + H_WORK)
        stack = _int(mem, h + H_STACK)
        for _ in range(max_steps):
            if step(buf, ibuf, 1) != 0:
                ibuf[IB_LAST_STEPS] = ibuf[IB_STEPS] - s0
                return -1
            ibuf[IB_LAST_STEPS] = ibuf[IB_STEPS] - s0
            u0, u1 = _int(mem, host + 9), _int(mem, host + 10)
            if fx:
                raw, fault = _evaluate_fixed(mem, u0, u1, stack, h)
                value = np.float64(raw) / scale
            else:
                value, fault = _evaluate_called(mem, u0, u1, stack, checked)
            if fault != 0:
                ibuf[IB_ERROR] = n_prog + 1
                ibuf[IB_ERROR_STEP] = ibuf[IB_STEPS]
                ibuf[IB_ERROR_KIND] = fault
                return -1
            _put(mem, work + n_prog, value)
            if value != 0.0:
                ibuf[IB_HALTED] = 1
                break
        k = ibuf[IB_STEPS] - s0
    for j in range(n_out):
        outputs[j] = _get(mem, _int(mem, out + j))
    return int(k)
