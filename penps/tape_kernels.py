"""The array engine's kernels: ``init``, ``step`` and ``sample`` over a tape in ``buf``.

The tape's layout and the instruction set are :mod:`penps.tape`'s; these functions run any
model's tape, so numba compiles them once per installation (``cache=True``: the machine code
is kept beside this file) and every model after that loads nothing new. Importing this
module compiles them (or loads them from the cache): :func:`penps.tape.kernels` does it on
first use.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from .kernel import (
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
    SPLITMIX_GAMMA,
    SPLITMIX_M1,
    SPLITMIX_M2,
)
from .tape import (
    H_ACTIVE,
    H_CHECKED,
    H_CLAIMED,
    H_END,
    H_HOST,
    H_INIT,
    H_MEMBRANES,
    H_N_MEMBRANES,
    H_N_PROGRAMS,
    H_N_SLOTS,
    H_ORDER,
    H_PROGRAMS,
    H_STACK,
    H_VALUES,
    H_WORK,
    H_X0,
    MODE_ONE_PARALLEL,
    MODE_RANDOM,
    MODE_SEQUENTIAL,
    OP_ADD,
    OP_ADD_K,
    OP_ADD_R,
    OP_ATAN2,
    OP_CONST,
    OP_DIV,
    OP_EQ,
    OP_FN,
    OP_GE,
    OP_GT,
    OP_LE,
    OP_LT,
    OP_MAX,
    OP_MIN,
    OP_MUL,
    OP_MUL_R,
    OP_NE,
    OP_NEG,
    OP_POW,
    OP_REF,
    OP_SUB,
    OP_SUB_R,
)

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


@numba.njit(
    numba.types.Tuple((numba.float64, numba.int64))(
        numba.float64[::1], numba.int64, numba.int64, numba.int64, numba.boolean
    ),
    cache=True,
    error_model="numpy",
    nogil=True,
    boundscheck=False,
    inline="always",
)
def _evaluate(buf, pc, end, sp, checked):
    """Run postfix code buf[pc:end] on a stack at buf[sp:]: (value, fault kind or 0)."""
    base = sp
    while pc < end:
        op = int(buf[pc])
        arg = buf[pc + 1]
        pc += 2
        if op == OP_REF:
            buf[sp] = buf[int(arg)]
            sp += 1
        elif op == OP_CONST:
            buf[sp] = arg
            sp += 1
        elif op >= OP_ADD_R:  # fused with a leaf right operand
            if op >= OP_ADD_K:
                b = arg
                op -= OP_ADD_K - OP_ADD_R
            else:
                b = buf[int(arg)]
            a = buf[sp - 1]
            if op == OP_MUL_R:
                buf[sp - 1] = a * b
            elif op == OP_ADD_R:
                buf[sp - 1] = a + b
            elif op == OP_SUB_R:
                buf[sp - 1] = a - b
            else:
                if checked and b == 0.0:
                    return 0.0, DIVISION_KIND
                buf[sp - 1] = a / b
        elif op == OP_NEG:
            buf[sp - 1] = -buf[sp - 1]
        elif op == OP_FN:
            code = int(arg)
            x = buf[sp - 1]
            if checked and _outside(code, x):
                return 0.0, DOMAIN_KIND
            buf[sp - 1] = _function(code, x)
        elif op == OP_MIN or op == OP_MAX:
            k = int(arg)
            sp -= k
            acc = buf[sp]
            for j in range(sp + 1, sp + k):
                v = buf[j]
                if (v < acc) if op == OP_MIN else (v > acc):
                    acc = v
            buf[sp] = acc
            sp += 1
        else:
            sp -= 1
            a = buf[sp - 1]
            b = buf[sp]
            if op == OP_ADD:
                r = a + b
            elif op == OP_SUB:
                r = a - b
            elif op == OP_MUL:
                r = a * b
            elif op == OP_DIV:
                if checked and b == 0.0:
                    return 0.0, DIVISION_KIND
                r = a / b
            elif op == OP_POW:
                if checked:
                    if a == 0.0 and b < 0.0:
                        return 0.0, DIVISION_KIND
                    if a < 0.0 and b != np.floor(b):
                        return 0.0, DOMAIN_KIND
                r = a**b
            elif op == OP_LT:
                r = 1.0 if a < b else 0.0
            elif op == OP_LE:
                r = 1.0 if a <= b else 0.0
            elif op == OP_GT:
                r = 1.0 if a > b else 0.0
            elif op == OP_GE:
                r = 1.0 if a >= b else 0.0
            elif op == OP_EQ:
                r = 1.0 if a == b else 0.0
            elif op == OP_NE:
                r = 1.0 if a != b else 0.0
            elif op == OP_ATAN2:
                r = math.atan2(a, b)
            else:  # OP_ATAN2D
                r = math.atan2(a, b) / _DEG
            buf[sp - 1] = r
    value = buf[base]
    if checked and value - value != 0.0:
        return value, NONFINITE_KIND
    return value, 0


@numba.njit(cache=True, error_model="numpy", nogil=True, boundscheck=False, inline="always")
def _draw(rng):
    """One splitmix64 draw: (new state, u in [0, 1))."""
    rng = rng + _GAMMA
    z = (rng ^ (rng >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    z = z ^ (z >> np.uint64(31))
    return rng, np.float64(z >> np.uint64(11)) * _TWO_M53


@numba.njit(cache=True, error_model="numpy", nogil=True, boundscheck=False, inline="always")
def _gate_open(buf, progs, p, n_prog, reads_end):
    """Whether program p is active: no gate, no reads, or its enzyme > min(what F reads)."""
    row = progs + 4 * p
    gate = int(buf[row])
    if gate == 0:
        return True
    r0 = int(buf[row + 1])
    r1 = int(buf[row + 5]) if p + 1 < n_prog else reads_end
    if r1 <= r0:
        return True
    low = buf[int(buf[r0])]
    for j in range(r0 + 1, r1):
        v = buf[int(buf[j])]
        if v < low:
            low = v
    return buf[gate - 1] > low


@numba.njit(cache=True, error_model="numpy", nogil=True, boundscheck=False)
def _one_parallel(buf, progs, first, count, n_prog, reads_end, order, claimed, rng):
    """A one-parallel membrane's choice (docs/semantics.md): Fisher-Yates over its
    ``count`` programs from the identity (count - 1 draws, i = count-1 first), then one
    greedy pass in that order taking each active program that reads no slot already
    claimed. Leaves buf[order + j] = 1.0 for the taken position j, else 0.0; the
    claimed flags are all 0 again on return. Returns the generator state."""
    perm = order + count  # the permutation; order[0..count) gets the taken flags
    for j in range(count):
        buf[perm + j] = j
    for i in range(count - 1, 0, -1):
        rng, u = _draw(rng)
        j = int(u * (i + 1))
        t = buf[perm + i]
        buf[perm + i] = buf[perm + j]
        buf[perm + j] = t
    for j in range(count):
        buf[order + j] = 0.0
    for k in range(count):
        j = int(buf[perm + k])
        p = first + j
        if not _gate_open(buf, progs, p, n_prog, reads_end):
            continue
        row = progs + 4 * p
        r0 = int(buf[row + 1])
        r1 = int(buf[row + 5]) if p + 1 < n_prog else reads_end
        free = True
        for r in range(r0, r1):
            if buf[claimed + int(buf[r])] != 0.0:
                free = False
                break
        if free:
            for r in range(r0, r1):
                buf[claimed + int(buf[r])] = 1.0
            buf[order + j] = 1.0
    for j in range(count):
        if buf[order + j] != 0.0:
            p = first + j
            row = progs + 4 * p
            r1 = int(buf[row + 5]) if p + 1 < n_prog else reads_end
            for r in range(int(buf[row + 1]), r1):
                buf[claimed + int(buf[r])] = 0.0
    return rng


_STEP_SIG = numba.int64(numba.float64[::1], numba.uint64[::1], numba.int64)


@numba.njit(_STEP_SIG, cache=True, error_model="numpy", nogil=True, boundscheck=False)
def step(buf, ibuf, n):
    """Run n steps; 0, or 1 on a runtime error (the state as at the failing step's start)."""
    h = int(buf[buf.size - 1])
    checked = buf[h + H_CHECKED] != 0.0
    n_mem = int(buf[h + H_N_MEMBRANES])
    n_prog = int(buf[h + H_N_PROGRAMS])
    mems = int(buf[h + H_MEMBRANES])
    progs = int(buf[h + H_PROGRAMS])
    reads_end = int(buf[h + H_END])
    rep_end = int(buf[h + H_END + 1])
    code_end = int(buf[h + H_END + 2])
    work = int(buf[h + H_WORK])
    values = int(buf[h + H_VALUES])
    active = int(buf[h + H_ACTIVE])
    stack = int(buf[h + H_STACK])
    order = int(buf[h + H_ORDER])
    claimed = int(buf[h + H_CLAIMED])
    rng = ibuf[IB_RNG]
    for _ in range(n):
        n_active = 0
        for m in range(n_mem):
            mode = int(buf[mems + 3 * m])
            first = int(buf[mems + 3 * m + 1])
            count = int(buf[mems + 3 * m + 2])
            if count == 0:
                continue
            if mode == MODE_RANDOM:  # one draw picks the candidate
                rng, u = _draw(rng)
                first = first + int(u * count)
                count = 1
            elif mode == MODE_SEQUENTIAL:  # one draw picks one of the active programs
                k = 0
                for p in range(first, first + count):
                    if _gate_open(buf, progs, p, n_prog, reads_end):
                        buf[order + k] = p
                        k += 1
                rng, u = _draw(rng)
                if k == 0:
                    continue
                first = int(buf[order + int(u * k)])
                count = 1
            elif mode == MODE_ONE_PARALLEL:
                rng = _one_parallel(
                    buf, progs, first, count, n_prog, reads_end, order, claimed, rng
                )
            for p in range(first, first + count):
                if mode == MODE_ONE_PARALLEL:
                    if buf[order + p - first] == 0.0:  # not taken
                        continue
                elif mode != MODE_SEQUENTIAL and not _gate_open(buf, progs, p, n_prog, reads_end):
                    continue
                row = progs + 4 * p
                c0 = int(buf[row + 3])
                c1 = int(buf[row + 7]) if p + 1 < n_prog else code_end
                value, fault = _evaluate(buf, c0, c1, stack, checked)
                if fault != 0:
                    ibuf[IB_ERROR] = p + 1
                    ibuf[IB_ERROR_STEP] = ibuf[IB_STEPS] + np.uint64(1)
                    ibuf[IB_ERROR_KIND] = fault
                    return 1
                buf[values + p] = value
                buf[active + n_active] = p
                n_active += 1
        # consume, then distribute, in program order
        for k in range(n_active):
            p = int(buf[active + k])
            row = progs + 4 * p
            r1 = int(buf[row + 5]) if p + 1 < n_prog else reads_end
            for j in range(int(buf[row + 1]), r1):
                buf[int(buf[j])] = 0.0
        for k in range(n_active):
            p = int(buf[active + k])
            row = progs + 4 * p
            value = buf[values + p]
            buf[work + p] = value
            t1 = int(buf[row + 6]) if p + 1 < n_prog else rep_end
            for j in range(int(buf[row + 2]), t1, 2):
                s = int(buf[j])
                buf[s] += buf[j + 1] * value
        ibuf[IB_RNG] = rng
        ibuf[IB_STEPS] += np.uint64(1)
    return 0


@numba.njit(
    numba.int64(numba.float64[::1]), cache=True, error_model="numpy", nogil=True, boundscheck=False
)
def init(buf):
    """Compute the initial values buf[X0:X0+N_SLOTS] from the parameters; 1 if one fails."""
    h = int(buf[buf.size - 1])
    checked = buf[h + H_CHECKED] != 0.0
    n_slots = int(buf[h + H_N_SLOTS])
    x0 = int(buf[h + H_X0])
    tab = int(buf[h + H_INIT])
    stack = int(buf[h + H_STACK])
    failed = 0
    for i in range(n_slots):
        value, fault = _evaluate(buf, int(buf[tab + i]), int(buf[tab + i + 1]), stack, checked)
        if fault != 0:
            failed = 1
        buf[x0 + i] = value
    return failed


@numba.njit(
    numba.int64(numba.float64[::1], numba.uint64[::1], numba.float64[::1], numba.float64[::1]),
    cache=True,
    error_model="numpy",
    nogil=True,
    boundscheck=False,
)
def sample(buf, ibuf, inputs, outputs):
    """One host sample; the number of steps run, or -1 on a runtime error."""
    h = int(buf[buf.size - 1])
    ibuf[IB_LAST_STEPS] = 0
    ibuf[IB_HALTED] = 0
    host = int(buf[h + H_HOST])
    s0 = ibuf[IB_STEPS]
    if buf[host] == 0.0:
        if step(buf, ibuf, 1) != 0:
            return -1
        ibuf[IB_LAST_STEPS] = 1
        return 1
    x0 = int(buf[h + H_X0])
    max_steps = int(buf[host + 2])
    inp, n_in = int(buf[host + 3]), int(buf[host + 4])
    out, n_out = int(buf[host + 5]), int(buf[host + 6])
    res, n_res = int(buf[host + 7]), int(buf[host + 8])
    for j in range(res, res + n_res):
        s = int(buf[j])
        buf[s] = buf[x0 + s]
    for i in range(n_in):
        buf[int(buf[inp + i])] = inputs[i]
    if buf[host + 1] == 0.0:
        r = step(buf, ibuf, max_steps)
        k = ibuf[IB_STEPS] - s0
        ibuf[IB_LAST_STEPS] = k
        if r != 0:
            return -1
    else:
        checked = buf[h + H_CHECKED] != 0.0
        n_prog = int(buf[h + H_N_PROGRAMS])
        work = int(buf[h + H_WORK])
        stack = int(buf[h + H_STACK])
        for _ in range(max_steps):
            if step(buf, ibuf, 1) != 0:
                ibuf[IB_LAST_STEPS] = ibuf[IB_STEPS] - s0
                return -1
            ibuf[IB_LAST_STEPS] = ibuf[IB_STEPS] - s0
            value, fault = _evaluate(buf, int(buf[host + 9]), int(buf[host + 10]), stack, checked)
            if fault != 0:
                ibuf[IB_ERROR] = n_prog + 1
                ibuf[IB_ERROR_STEP] = ibuf[IB_STEPS]
                ibuf[IB_ERROR_KIND] = fault
                return -1
            buf[work + n_prog] = value
            if value != 0.0:
                ibuf[IB_HALTED] = 1
                break
        k = ibuf[IB_STEPS] - s0
    for j in range(n_out):
        outputs[j] = buf[int(buf[out + j])]
    return int(k)
