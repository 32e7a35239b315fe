"""The compiled-kernel contract: the buffers every engine and every host shares.

One module states it, and the reference interpreter (:mod:`penps.engines.interp`), the code
generator (:mod:`penps.codegen.python`), the runtime (:mod:`penps.runtime`) and the simulator's
host loops import it from here (``docs/semantics.md``, "The kernel contract"):

- ``buf`` (float64) = [state | initial values | parameters | workspace], offsets in
  :class:`Layout`;
- ``ibuf`` (uint64), :data:`IBUF_LEN` slots named ``IB_*``;
- the error kinds recorded in ``ibuf[IB_ERROR_KIND]`` and their text;
- the splitmix64 generator of random membranes (its constants and one draw);
- :class:`Kernel`, the one kernel type: what a host loop is handed (and
  :class:`EnsembleKernel`, the same over the rows of an ensemble's buffers);
- :func:`first_class`, a jitted contract function as a first-class numba function of its
  fixed type (:func:`signature`), for host loops compiled once for every model: the
  ensemble's drivers and the simulator's loops.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from . import ir

# ---------------------------------------------------------------- ibuf

IB_RNG = 0  # splitmix64 state
IB_ERROR = 1  # 0 = no error, else 1 + program index (n_programs + 1: halting condition)
IB_ERROR_STEP = 2  # the step (1-based since reset) that failed
IB_ERROR_KIND = 3  # one of the *_KIND codes below
IB_STEPS = 4  # steps run since reset
IB_LAST_STEPS = 5  # steps run by the last sample
IB_HALTED = 6  # 1 if the last sample stopped because its halting condition held
IB_HALT_MODE = 7  # internal: 1 while a compiled sample runs steps until its halting condition
IBUF_LEN = 8

# ---------------------------------------------------------------- error kinds

DIVISION_KIND = 1
DOMAIN_KIND = 2
NONFINITE_KIND = 3
OVERFLOW_KIND = 4  # fixed point: a result outside the format (penps.fixed)
KIND_TEXT = {
    DIVISION_KIND: "division by zero",
    DOMAIN_KIND: "domain error",
    NONFINITE_KIND: "non-finite value",
    OVERFLOW_KIND: "overflow",
}

# ---------------------------------------------------------------- the generator

MASK64 = (1 << 64) - 1
SPLITMIX_GAMMA = 0x9E3779B97F4A7C15
SPLITMIX_M1 = 0xBF58476D1CE4E5B9
SPLITMIX_M2 = 0x94D049BB133111EB


def splitmix64(state: int) -> tuple[int, int]:
    """One splitmix64 draw: (new state, 64-bit output)."""
    state = (state + SPLITMIX_GAMMA) & MASK64
    z = state
    z = ((z ^ (z >> 30)) * SPLITMIX_M1) & MASK64
    z = ((z ^ (z >> 27)) * SPLITMIX_M2) & MASK64
    return state, z ^ (z >> 31)


def draw_index(state: int, n: int) -> tuple[int, int]:
    """A uniform index in [0, n): (new state, index), index = int(u * n), u in [0, 1)."""
    state, z = splitmix64(state)
    u = float(z >> 11) * 2.0**-53
    return state, int(u * n)


# ---------------------------------------------------------------- buf


@dataclass(frozen=True)
class Layout:
    """Offsets into ``buf``: [state | initial values | params | workspace]."""

    n_slots: int
    n_params: int
    n_programs: int

    @property
    def x0_offset(self) -> int:
        return self.n_slots

    @property
    def param_offset(self) -> int:
        return 2 * self.n_slots

    @property
    def work_offset(self) -> int:
        return 2 * self.n_slots + self.n_params

    @property
    def buf_len(self) -> int:
        # workspace: the production value of each program at its last application, then
        # the last value of the halting condition
        return self.work_offset + self.n_programs + 1

    @staticmethod
    def of(system: ir.IRSystem) -> Layout:
        return Layout(len(system.slots), len(system.params), len(system.programs))


def new_ibuf() -> np.ndarray:
    """A cleared ``ibuf``."""
    return np.zeros(IBUF_LEN, dtype=np.uint64)


# ---------------------------------------------------------------- the kernel type


class Kernel(NamedTuple):
    """What a host loop needs: ``sample(buf, ibuf, inputs, outputs) -> int64`` and the two
    buffers; a compiled system adds ``step(buf, ibuf, n) -> int64`` and ``init(buf) -> int64``
    (None for a hand-written controller, which only samples)."""

    sample: Any
    buf: np.ndarray
    ibuf: np.ndarray
    step: Any = None
    init: Any = None


class EnsembleKernel(NamedTuple):
    """What a host loop over an ensemble needs (:attr:`penps.ensemble.Ensemble.kernel`): the
    engine's contract functions and the instances' buffers as rows, ``buf`` [N, L] and
    ``ibuf`` [N, IBUF_LEN]; instance i is ``sample(buf[i], ibuf[i], inputs, outputs)``
    (a row is a C-contiguous 1-d array, as the contract asks)."""

    sample: Any
    buf: np.ndarray
    ibuf: np.ndarray
    step: Any
    init: Any

    def instance(self, i: int) -> Kernel:
        """Instance i's kernel: its rows of the buffers (views), for a single-instance loop."""
        return Kernel(self.sample, self.buf[i], self.ibuf[i], self.step, self.init)


# ---------------------------------------------------------------- first-class functions

#: The contract's functions, by the name :func:`signature` and :func:`first_class` take.
FUNCTIONS = ("step", "sample", "init")


@functools.cache
def signature(function: str) -> Any:
    """The numba signature of contract function ``function`` over C-contiguous 1-d arrays:
    ``step(buf, ibuf, n)``, ``sample(buf, ibuf, inputs, outputs)``, ``init(buf)``, each
    returning int64. numba is imported here, not when penps is."""
    from numba import types

    f64, u64 = types.float64[::1], types.uint64[::1]
    sigs = {
        "step": types.int64(f64, u64, types.int64),
        "sample": types.int64(f64, u64, f64, f64),
        "init": types.int64(f64),
    }
    if function not in sigs:
        raise ValueError(f"no contract function {function!r} (functions: {', '.join(FUNCTIONS)})")
    return sigs[function]


@functools.cache
def function_type(function: str) -> Any:
    """The numba type of a first-class ``function`` (what a host loop is compiled for)."""
    from numba import types

    return types.FunctionType(signature(function))


class FirstClass:
    """A jitted contract function as a first-class numba function of the fixed type
    :func:`function_type`: the machine address of its compiled code. A loop compiled for that
    type serves every model and engine with one body (and caches on disk), at the price of a
    call through a pointer. Callable from Python too (it forwards to the dispatcher).

    numba's first-class functions are the objects of its ``WrapperAddressProtocol``; the class
    is registered as one when the first instance is made, so that importing penps does not
    import numba."""

    def __init__(self, dispatcher: Any, function: str):
        from numba.core.types import WrapperAddressProtocol

        WrapperAddressProtocol.register(FirstClass)
        sig = signature(function)
        cres: Any = dispatcher.overloads.get(sig.args)
        if cres is None:  # a lazily compiled function (one with explicit signatures is compiled)
            try:
                dispatcher.compile(sig)
            except RuntimeError:  # compilation disabled: fixed signatures, none of them this
                pass
            cres = dispatcher.overloads.get(sig.args)
        if cres is None:
            raise TypeError(f"{dispatcher.py_func.__qualname__} has no {sig} version")
        self.dispatcher = dispatcher
        self.function = function
        self._sig = sig
        self._address = int(
            cres.library.get_pointer_to_function(cres.fndesc.llvm_cfunc_wrapper_name)
        )

    def __wrapper_address__(self) -> int:
        return self._address

    def signature(self) -> Any:
        return self._sig

    def __call__(self, *args: Any) -> int:
        return int(self.dispatcher(*args))

    def __repr__(self) -> str:
        return f"FirstClass({self.function}: {self.dispatcher.py_func.__qualname__})"


_FIRST_CLASS: dict[tuple[int, str], FirstClass] = {}


def first_class(kernel: Any, function: str = "sample") -> Any:
    """``kernel``, contract function ``function``, for a loop compiled for first-class
    functions: a numba dispatcher as its :class:`FirstClass` (one per dispatcher and
    function), a :class:`FirstClass` as it is; anything else (a plain Python function: with
    ``NUMBA_DISABLE_JIT=1`` the loops are plain Python too) as it is."""
    if isinstance(kernel, FirstClass):
        if kernel.function != function:
            raise TypeError(f"{kernel!r} is no first-class {function} function")
        return kernel
    from numba.core.dispatcher import Dispatcher

    if not isinstance(kernel, Dispatcher):
        return kernel
    key = (id(kernel), function)
    wrapped = _FIRST_CLASS.get(key)
    if wrapped is None or wrapped.dispatcher is not kernel:
        wrapped = _FIRST_CLASS[key] = FirstClass(kernel, function)
    return wrapped
