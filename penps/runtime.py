"""The runtime API: a compiled system over the kernel-contract buffers.

A :class:`System` owns two flat buffers (``buf`` float64, ``ibuf`` uint64; layout in
:mod:`penps.kernel` and ``docs/semantics.md``) and runs them with either engine:
``"jit"`` (the generated numba module, see :mod:`penps.codegen.python` and
:mod:`penps.engines.jit`) or
``"interp"`` (the reference interpreter). Both engines read and write the same buffers in
the same way, so a system can be inspected, tuned and stepped identically.

For a simulator's own ``@numba.njit`` loop, :attr:`System.kernel` hands out the jitted
``sample``/``step`` functions and the buffers (a :class:`penps.kernel.Kernel`); calling them
allocates nothing.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from . import fixed, ir
from .diagnostics import UsageError
from .engines import registry as engines
from .engines.engine import Options
from .engines.interp import Interpreter, PenpsRuntimeError
from .engines.registry import (  # (here as well: where they were first)
    AUTO_JIT_MAX_PROGRAMS,
    COLD_ARRAY,
    JIT_MAX_MEMBRANE_PROGRAMS,
    JIT_MAX_ONE_PARALLEL_PROGRAMS,
    JIT_MAX_PROGRAMS,
    EngineRefused,
    choose_engine,
    jit_size,
)
from .kernel import (
    IB_ERROR,
    IB_ERROR_KIND,
    IB_ERROR_STEP,
    IB_HALTED,
    IB_LAST_STEPS,
    IB_RNG,
    IB_STEPS,
    IBUF_LEN,
    KIND_TEXT,
    MASK64,
    Kernel,
    Layout,
    new_ibuf,
)

__all__ = [
    "AUTO_JIT_MAX_PROGRAMS", "ENGINES", "EngineRefused", "JIT_MAX_MEMBRANE_PROGRAMS",
    "JIT_MAX_ONE_PARALLEL_PROGRAMS", "JIT_MAX_PROGRAMS", "Params", "System", "choose_engine",
    "jit_size",
]  # fmt: skip

#: The engines' names, ``auto`` first (those that come with penps: an engine added later is
#: in :func:`penps.engines.registry.names`).
ENGINES = engines.names()


@functools.lru_cache(maxsize=64)
def _samples_loop(sample: Any) -> Any:
    """A jitted loop of ``sample`` (a numba dispatcher) over the rows of an inputs array:
    ``loop(buf, ibuf, inputs, outputs)`` -> the rows done (all of them, or the index of
    the failing one). numba calls ``sample`` directly (not through a pointer), so a sample
    costs what its code costs; compiled once per model and process, on first use. None for
    a kernel that is not a numba dispatcher (the array engine's, NUMBA_DISABLE_JIT)."""
    from numba.core.dispatcher import Dispatcher

    if not isinstance(sample, Dispatcher):
        return None
    import numba

    def loop(buf: Any, ibuf: Any, inputs: Any, outputs: Any) -> int:
        for k in range(inputs.shape[0]):
            if sample(buf, ibuf, inputs[k], outputs[k]) < 0:
                return k
        return inputs.shape[0]

    # no reference counting: the loop only borrows its arrays (as the kernels do)
    options: dict[str, Any] = {"nogil": True, "error_model": "numpy", "_nrt": False}
    return numba.njit(**options)(loop)


def _checked_seed(seed: int) -> int:
    """A seed of the 64-bit generator: an integer in 0..2^64-1 (never wrapped silently)."""
    value = int(seed)
    if value != seed or not 0 <= value <= MASK64:
        raise ValueError(f"seed {seed!r} is not an integer in 0..2^64-1")
    return value


class Params:
    """The parameters of a system by name; setting one takes effect at once (no recompile).

    A parameter is read by production functions on every step; the initial values
    (``x0``, which ``restore`` and :meth:`System.reset` use) are recomputed at once too.
    ``params[name] = value`` sets one, :meth:`update` several at once.
    """

    def __init__(self, system: System):
        self._system = system

    def _index(self, name: str) -> int:
        for p in self._system.ir.params:
            if p.name == name:
                return p.index
        known = ", ".join(p.name for p in self._system.ir.params) or "none"
        raise KeyError(f"no parameter `{name}` (parameters: {known})")

    def __getitem__(self, name: str) -> float:
        s = self._system
        return float(s.buf[s.layout.param_offset + self._index(name)])

    def __setitem__(self, name: str, value: float) -> None:
        self.update({name: value})

    def update(self, values: Mapping[str, float]) -> None:
        """Set the parameters named in ``values``; the initial values are recomputed once.

        Every name and value is checked before anything is written: an unknown name raises
        KeyError naming the parameters, a value that is not a finite number ValueError naming
        the parameter; the system is then left as it was."""
        checked: list[tuple[int, float]] = []
        for name, value in values.items():
            index = self._index(name)
            try:
                x = float(value)
            except (TypeError, ValueError):
                x = math.nan
            if not math.isfinite(x):
                raise ValueError(f"parameter `{name}`: {value!r} is not a finite number")
            fmt = self._system.number
            if fmt is not None:
                r = fmt.round(x)
                if r is None:
                    raise ValueError(
                        f"parameter `{name}`: {value!r} does not fit {fmt.range_text()}"
                    )
                x = fmt.value(r)
            checked.append((index, x))
        s = self._system
        for index, x in checked:
            s.buf[s.layout.param_offset + index] = x
        s._compute_initial_values()

    def __iter__(self) -> Iterator[str]:
        return iter(p.name for p in self._system.ir.params)

    def __len__(self) -> int:
        return len(self._system.ir.params)

    def __contains__(self, name: object) -> bool:
        return any(p.name == name for p in self._system.ir.params)

    def as_dict(self) -> dict[str, float]:
        return {n: self[n] for n in self}

    def __repr__(self) -> str:
        return f"Params({self.as_dict()!r})"


class System:
    """An ENPS system ready to run: reset, step, sample, named access, both engines.

    ``engine`` is ``"auto"`` (default: see :func:`choose_engine`), ``"jit"`` (straight-line
    numba code generated per model), ``"array"`` (the model as arrays, run by kernels
    compiled once: :mod:`penps.engines.tape`) or ``"interp"``; :attr:`engine` is the one chosen and
    :attr:`engine_reason` says why. ``progress`` prints a line on stderr while a cold
    compile runs longer than a second. ``seed`` seeds the splitmix64
    generator of random membranes at every :meth:`reset`; ``ieee`` lets inf/nan propagate
    instead of raising :class:`PenpsRuntimeError`; ``params`` overrides parameter values;
    ``number`` is ``"float"`` or ``"fixed:W.F"`` (docs/semantics.md, "Fixed point"; :attr:`number`
    is its :class:`penps.fixed.Format`, None for doubles). ``steps``: how many steps the run
    will take, if known; on a fresh install auto may then run a short run with the reference
    interpreter while the array engine's kernels compile in the background
    (:func:`choose_engine`, :mod:`penps.engines.background`).
    """

    def __init__(
        self,
        system: ir.IRSystem,
        engine: str = "auto",
        seed: int = 0,
        ieee: bool = False,
        params: dict[str, float] | None = None,
        progress: bool = False,
        number: str = "float",
        steps: int | None = None,
    ):
        self.number = fixed.parse_number(number)
        if self.number is not None and ieee:
            raise UsageError(f"--ieee and --number {number}: IEEE semantics are for doubles only")
        self._interp = Interpreter(system, ieee=ieee, number=self.number)  # checks the format
        engine, self.engine_reason = choose_engine(system, engine, self.number, steps)
        if self.engine_reason.startswith(f"auto: {COLD_ARRAY}"):
            from .engines import background

            if background.start():
                self.engine_reason += "; compiling them in the background for the next run"
        kind = engines.get(engine)
        options = Options(engine, seed, ieee, progress, number=number)
        self.ir = system
        self.engine = engine
        self.ieee = ieee
        self.layout = Layout.of(system)
        words = kind.words(system, options)
        extra = 0 if words is None else words.shape[0]
        self.buf = np.zeros(self.layout.buf_len + extra, dtype=np.float64)
        if words is not None:
            self.buf[self.layout.buf_len :] = words  # after the contract part (the engine's)
        self.ibuf = new_ibuf()
        self._slot_index = {s.name: s.index for s in system.slots}
        self.params = Params(self)
        po = self.layout.param_offset
        for p in system.params:
            self.buf[po + p.index] = p.default
        for name, value in (params or {}).items():
            self.buf[po + self.params._index(name)] = float(value)
        if self.number is not None:
            # a parameter or initial value that does not fit the format: its error before
            # the compile, not after it (a cold fixed-point compile of PIDMC takes 30 s)
            self._interp.initial_values(self.buf[po : po + len(system.params)].tolist())
        built = kind.kernels(system, options, self._interp)
        self.module: Any = built.module
        self._step, self._sample, self._init = built.step, built.sample, built.init
        self._seed = _checked_seed(seed)
        self.reset()

    @classmethod
    def of(
        cls, system: ir.IRSystem, options: Options, params: dict[str, float] | None = None
    ) -> System:
        """The system ``options`` ask for (one system: ``options.instances`` is not read)."""
        return cls(
            system,
            options.engine,
            options.seed,
            options.ieee,
            params,
            options.progress,
            options.number,
            options.steps,
        )

    # ------------------------------------------------------------ layout and views

    @property
    def names(self) -> tuple[str, ...]:
        """Every variable and enzyme, in slot order."""
        return tuple(s.name for s in self.ir.slots)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.ir.params)

    @property
    def n_slots(self) -> int:
        return self.layout.n_slots

    @property
    def state(self) -> np.ndarray:
        """The state vector (a writable view into ``buf``)."""
        return self.buf[: self.layout.n_slots]

    @property
    def initial(self) -> np.ndarray:
        """The initial values x0 (a view into ``buf``; computed from the parameters)."""
        return self.buf[self.layout.x0_offset : self.layout.param_offset]

    @property
    def param_values(self) -> np.ndarray:
        """The parameter vector (a view into ``buf``; prefer ``params[name] = v``)."""
        return self.buf[self.layout.param_offset : self.layout.work_offset]

    @property
    def workspace(self) -> np.ndarray:
        """Per program its last production value, then the last halting-condition value."""
        return self.buf[self.layout.work_offset : self.layout.buf_len]

    @property
    def x0_offset(self) -> int:
        return self.layout.x0_offset

    @property
    def param_offset(self) -> int:
        return self.layout.param_offset

    @property
    def work_offset(self) -> int:
        return self.layout.work_offset

    @property
    def inputs(self) -> tuple[str, ...]:
        h = self.ir.host
        return tuple(self.ir.slots[i].name for i in h.inputs) if h else ()

    @property
    def outputs(self) -> tuple[str, ...]:
        h = self.ir.host
        return tuple(self.ir.slots[i].name for i in h.outputs) if h else ()

    def index(self, name: str) -> int:
        """The slot index of a variable or enzyme."""
        try:
            return self._slot_index[name]
        except KeyError:
            raise KeyError(f"no variable or enzyme `{name}` in system {self.ir.name}") from None

    def __getitem__(self, name: str) -> float:
        if name not in self._slot_index and name in self.params:
            return self.params[name]
        return float(self.buf[self.index(name)])

    def __setitem__(self, name: str, value: float) -> None:
        if name not in self._slot_index and name in self.params:
            self.params[name] = value
            return
        index = self.index(name)
        v = float(value)
        if self.number is not None:
            r = self.number.round(v)
            if r is None:
                raise ValueError(f"`{name}`: {value!r} does not fit {self.number.range_text()}")
            v = self.number.value(r)
        self.buf[index] = v

    def values(self) -> dict[str, float]:
        """The state as a dict name -> value."""
        return dict(zip(self.names, self.state.tolist(), strict=True))

    # ------------------------------------------------------------ running

    @property
    def seed(self) -> int:
        """The RNG seed used by :meth:`reset`; setting it reseeds the generator at once."""
        return self._seed

    @seed.setter
    def seed(self, value: int) -> None:
        self._seed = _checked_seed(value)
        self.ibuf[IB_RNG] = np.uint64(self._seed & MASK64)

    @property
    def steps(self) -> int:
        """Steps run since the last reset."""
        return int(self.ibuf[IB_STEPS])

    @property
    def last_steps(self) -> int:
        """Steps run by the last sample."""
        return int(self.ibuf[IB_LAST_STEPS])

    @property
    def halted(self) -> bool:
        """Whether the last sample stopped because its halting condition held."""
        return bool(self.ibuf[IB_HALTED])

    def _compute_initial_values(self) -> None:
        if self._init(self.buf) != 0:
            # the compiled init only says "failed"; the interpreter says where and why
            self._interp.initial_values(self.param_values.tolist())
            raise PenpsRuntimeError(0, "an initial value is not finite", "reset", None, 0, ())

    def reset(self, seed: int | None = None) -> None:
        """Initial values from the parameters, counters cleared, the RNG seeded."""
        if seed is not None:
            self._seed = _checked_seed(seed)
        self._compute_initial_values()
        self.state[:] = self.initial
        self.workspace[:] = 0.0
        self.ibuf[:IBUF_LEN] = 0
        self.ibuf[IB_RNG] = np.uint64(self._seed & MASK64)

    def _raise_runtime_error(self) -> None:
        """Turn the error recorded in ibuf by the compiled code into a detailed exception.

        The compiled step left the state (and RNG) as at the start of the failing step,
        so the interpreter evaluates the failing program on it and reports the same fault
        in full (re-running the whole step on copies if that program does not fail).
        """
        which = int(self.ibuf[IB_ERROR]) - 1
        step = int(self.ibuf[IB_ERROR_STEP])
        kind = int(self.ibuf[IB_ERROR_KIND])
        buf, ibuf = self.buf.copy(), self.ibuf.copy()
        if which == len(self.ir.programs) + 1:  # fixed point: a host input out of range
            fmt = self.number
            assert fmt is not None
            raise PenpsRuntimeError(
                kind, f"a host input does not fit {fmt.range_text()}", "a sample", None, step, ()
            )
        if which < len(self.ir.programs):
            # the failing program alone first (a step of a large model takes seconds in
            # the interpreter), then the whole step
            self._interp.program_error(which, buf, step)
            ibuf[IB_STEPS] = step - 1
            self._interp.step(buf, ibuf, 1)  # raises the detailed error
        else:
            self._interp.halted(buf, step)
        # only reached if the two engines disagree about the fault
        where = (
            f"program `{self.ir.programs[which].label}`"
            if 0 <= which < len(self.ir.programs)
            else "the halting condition"
        )
        span = self.ir.programs[which].span if 0 <= which < len(self.ir.programs) else None
        raise PenpsRuntimeError(kind, KIND_TEXT.get(kind, "error"), where, span, step, ())

    @property
    def failed(self) -> bool:
        """Whether a runtime error has been recorded in ``ibuf`` since the last reset."""
        return int(self.ibuf[IB_ERROR]) != 0

    def check_error(self) -> None:
        """Raise the recorded runtime error, if any, as a detailed :class:`PenpsRuntimeError`.

        For hosts that call :attr:`kernel` functions themselves: after ``sample`` returned -1
        or ``step`` returned 1, this names the program, its source place, the step and the
        values it read. Does nothing when no error is recorded (``ibuf[1] == 0``); the record
        stays until :meth:`reset`.
        """
        if self.failed:
            self._raise_runtime_error()

    def error_message(self) -> str | None:
        """The message of the recorded runtime error (see :meth:`check_error`), or None."""
        try:
            self.check_error()
        except PenpsRuntimeError as exc:
            return str(exc)
        return None

    def step(self, n: int = 1) -> None:
        """Run ``n`` steps (raises PenpsRuntimeError; the state is then as at the start of
        the failing step)."""
        if n < 0:
            raise ValueError("the number of steps must be >= 0")
        if self._step(self.buf, self.ibuf, int(n)) != 0:
            self._raise_runtime_error()

    def sample(self, inputs: Sequence[float] | np.ndarray = ()) -> np.ndarray:
        """One host sample: restore, write ``inputs``, run the steps, return the outputs."""
        host = self.ir.host
        n_in = len(host.inputs) if host else 0
        n_out = len(host.outputs) if host else 0
        inp = np.ascontiguousarray(inputs, dtype=np.float64).reshape(-1)
        if inp.shape[0] != n_in:
            raise ValueError(
                f"system {self.ir.name} takes {n_in} input(s) ({', '.join(self.inputs)}), "
                f"got {inp.shape[0]}"
            )
        out = np.zeros(n_out, dtype=np.float64)
        if self.number is not None and host is not None:
            self._interp.check_inputs(self.ibuf, inp)  # the detailed error, before the kernel
        if self._sample(self.buf, self.ibuf, inp, out) < 0:
            self._raise_runtime_error()
        return out

    def samples(self, inputs: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
        """One host sample per row of ``inputs`` (shape ``(k, len(self.inputs))``), all in
        one call of the compiled code where the engine has it (the jit: no Python between
        samples); the outputs, one row per sample. What ``k`` calls of :meth:`sample` do,
        bit for bit: at the first failing sample it raises PenpsRuntimeError, the samples
        before it done and the state as at the start of its failing step."""
        host = self.ir.host
        n_in = len(host.inputs) if host else 0
        n_out = len(host.outputs) if host else 0
        inp = np.ascontiguousarray(inputs, dtype=np.float64)
        if inp.ndim != 2 or inp.shape[1] != n_in:
            raise ValueError(
                f"system {self.ir.name} takes rows of {n_in} input(s) "
                f"({', '.join(self.inputs)}), got an array of shape {inp.shape}"
            )
        out = np.zeros((inp.shape[0], n_out), dtype=np.float64)
        if self.number is not None:
            # fixed point: each row's inputs are checked against the format before its
            # sample (sample's own error), which the compiled loops do not do
            for k in range(inp.shape[0]):
                out[k] = self.sample(inp[k])
            return out
        loop = getattr(self.module, "samples", None) if self.engine == "jit" else None
        loop = loop or _samples_loop(self._sample)
        if loop is not None:
            done = int(loop(self.buf, self.ibuf, inp, out))
        else:
            done = 0
            while (
                done < inp.shape[0] and self._sample(self.buf, self.ibuf, inp[done], out[done]) >= 0
            ):
                done += 1
        if done < inp.shape[0]:
            self._raise_runtime_error()
        return out

    def run(self, n: int) -> np.ndarray:
        """The trace of ``n`` steps: an (n+1, n_slots) array, row 0 the current state."""
        if n < 0:
            raise ValueError("the number of steps must be >= 0")
        trace = np.empty((n + 1, self.layout.n_slots), dtype=np.float64)
        trace[0] = self.state
        for k in range(1, n + 1):
            self.step(1)
            trace[k] = self.state
        return trace

    def sharing(self, buf: np.ndarray, ibuf: np.ndarray, seed: int) -> System:
        """This system's model, engine and compiled code over other buffers (of this
        system's shape: an ensemble's row, :meth:`penps.ensemble.Ensemble.instance`):
        nothing is compiled or copied, and everything the new system does happens in them."""
        if buf.shape != self.buf.shape or ibuf.shape != self.ibuf.shape:
            raise ValueError(
                f"buffers of shapes {buf.shape}, {ibuf.shape}; this system's are "
                f"{self.buf.shape}, {self.ibuf.shape}"
            )
        view = copy.copy(self)
        view.buf, view.ibuf, view._seed = buf, ibuf, _checked_seed(seed)
        view.params = Params(view)
        return view

    @property
    def kernel(self) -> Kernel:
        """The jitted functions and buffers, for a host's own ``@numba.njit`` loop.

        For the interpreter engine the functions are plain Python (usable from Python
        loops only, and they raise instead of returning error codes).
        """
        return Kernel(self._sample, self.buf, self.ibuf, self._step, self._init)

    def __repr__(self) -> str:
        return (
            f"<System {self.ir.name} engine={self.engine} slots={self.layout.n_slots} "
            f"steps={self.steps}>"
        )
