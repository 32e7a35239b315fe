"""The ensemble's drivers: every instance's row of ``buf``/``ibuf`` run by one model kernel.

Each driver takes the engine's kernel (``step``, ``sample`` or ``init`` of the contract,
:mod:`penps.kernel`) as a first-class function (:func:`penps.kernel.first_class`) and calls
it on row i of the ensemble's two-dimensional ``buf`` [N, L] and ``ibuf`` [N, IBUF_LEN], the
rows spread over numba's
threads (``prange``; as many as ``NUMBA_NUM_THREADS``, default: the cores). A row is exactly
one instance's contract buffer and the kernel is the one a single run calls, so instance i
computes what a single run with its parameters and seed computes, bit for bit; the
threads share nothing but the read-only arguments.

The functions' types are fixed (:data:`STEP_FN`, ...), so numba compiles these drivers once
per installation (``cache=True``: the machine code is kept in penps's cache folder,
:func:`penps.engines.jit.own_numba_cache`) and every model and engine after that uses the same
code: an ensemble compiles nothing of its own. A row whose ``ibuf`` records a runtime error
is left alone (its instance stays as at the start of its failing step until it is reset)
and its status is not written.
"""

from __future__ import annotations

from typing import Any

import numba
from numba import types

from ..kernel import IB_ERROR, function_type
from .jit import own_numba_cache

own_numba_cache()  # numba's code for these drivers under PENPS_CACHE (penps.engines.jit)

#: The types of the first-class contract functions the drivers take
#: (:func:`penps.kernel.first_class`).
STEP_FN = function_type("step")
SAMPLE_FN = function_type("sample")
INIT_FN = function_type("init")

_BUF = types.float64[:, ::1]
_IBUF = types.uint64[:, ::1]
_STATUS = types.int64[::1]
_OPTIONS: dict[str, Any] = {"cache": True, "parallel": True, "nogil": True}


@numba.njit(types.void(STEP_FN, _BUF, _IBUF, types.int64, _STATUS), **_OPTIONS)
def step_all(step, buf, ibuf, n, status):
    """``status[i] = step(buf[i], ibuf[i], n)`` (0, or 1 on a runtime error) for each row."""
    for i in numba.prange(buf.shape[0]):
        if ibuf[i, IB_ERROR] == 0:
            status[i] = step(buf[i], ibuf[i], n)


@numba.njit(types.void(SAMPLE_FN, _BUF, _IBUF, _BUF, _BUF, _STATUS), **_OPTIONS)
def sample_all(sample, buf, ibuf, inputs, outputs, status):
    """``status[i] = sample(buf[i], ibuf[i], inputs[i], outputs[i])`` (the steps run, or -1
    on a runtime error) for each row."""
    for i in numba.prange(buf.shape[0]):
        if ibuf[i, IB_ERROR] == 0:
            status[i] = sample(buf[i], ibuf[i], inputs[i], outputs[i])


@numba.njit(
    types.void(STEP_FN, _BUF, _IBUF, types.int64, types.float64[:, :, ::1], _STATUS), **_OPTIONS
)
def run_all(step, buf, ibuf, n, trace, status):
    """Each row's trace of ``n`` steps: ``trace[i, 0]`` its state now, ``trace[i, k]`` after
    step k; a row that fails stops there (``status[i] = 1``, its later rows not written)."""
    n_slots = trace.shape[2]
    for i in numba.prange(buf.shape[0]):
        if ibuf[i, IB_ERROR] != 0:
            continue
        row = buf[i]
        for j in range(n_slots):
            trace[i, 0, j] = row[j]
        status[i] = 0
        for k in range(1, n + 1):
            if step(row, ibuf[i], 1) != 0:
                status[i] = 1
                break
            for j in range(n_slots):
                trace[i, k, j] = row[j]


@numba.njit(types.void(INIT_FN, _BUF, _STATUS), **_OPTIONS)
def init_all(init, buf, status):
    """``status[i] = init(buf[i])`` (0, or 1 if an initial value is not finite) for each row."""
    for i in numba.prange(buf.shape[0]):
        status[i] = init(buf[i])
