"""Ensembles: N instances of one model, run in one call, in parallel over the cores.

An :class:`Ensemble` holds the kernel-contract buffers of its N instances as the rows of two
arrays, ``buf`` [N, L] and ``ibuf`` [N, IBUF_LEN] (layout in :mod:`penps.kernel`). Row i is
the buffer a single :class:`penps.runtime.System` with instance i's parameters and seed
holds, and it is run by that engine's own ``step``/``sample``/``init``, called on the row by
the drivers of :mod:`penps.engines.ensemble_kernels` (numba ``prange``: the rows spread over
``NUMBA_NUM_THREADS`` threads, default one per core). So instance i's trace, outputs and
errors are the single run's, bit for bit, with either compiled engine (and the interpreter,
which runs the rows one after another in Python).

Parameters are per instance: a scalar for all, or an array of N values. Seeds too: a seed S
gives instance i the seed S + i (as ``penps run --instances N --seed S`` does), an array of N
seeds gives them as they are.

A runtime error stops only the instance it happens in: its row stays as at the start of its
failing step (as a single run's state does), the other instances run on, and then
:class:`InstanceError` names the instance, with the single run's message. An instance that
failed is left alone by later calls until :meth:`Ensemble.reset`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from . import ir
from .diagnostics import UsageError
from .engines import registry as engines
from .engines.engine import Options
from .engines.interp import PenpsRuntimeError
from .kernel import (
    IB_ERROR,
    IB_HALTED,
    IB_LAST_STEPS,
    IB_RNG,
    IB_STEPS,
    IBUF_LEN,
    MASK64,
    EnsembleKernel,
    Layout,
    first_class,
)
from .runtime import System, _checked_seed

#: The module of the compiled drivers (in this package).
DRIVERS = "ensemble_kernels"

#: An ensemble may take at most this share of the machine's physical memory.
MEMORY_SHARE = 0.5


class InstanceError(PenpsRuntimeError):
    """A runtime error in instance :attr:`instance` of an ensemble: the single run's error
    (:attr:`error`, the same message) naming the instance; :attr:`failed` lists every instance
    that failed in the same call (the first is :attr:`instance`)."""

    def __init__(self, instance: int, error: PenpsRuntimeError, failed: Sequence[int]):
        super().__init__(
            error.kind,
            error.detail,
            f"{error.where} of instance {instance}",
            error.span,
            error.step,
            error.values,
            error.program,
        )
        self.instance = instance
        self.error = error
        self.failed = tuple(int(i) for i in failed)
        self.trace: np.ndarray | None = None  # what Ensemble.run computed
        others = self.failed[1:]
        if others:
            shown = ", ".join(str(i) for i in others[:10]) + (", ..." if len(others) > 10 else "")
            more = f"{len(others)} more instance{'s' * (len(others) != 1)} failed ({shown})"
            self.args = (f"{self.args[0]}; {more}",)


def memory_limit() -> int | None:
    """The most bytes an ensemble's buffers may take: :data:`MEMORY_SHARE` of the physical
    memory (None where the system does not say)."""
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None
    return int(total * MEMORY_SHARE) if total > 0 else None


def check_instances(instances: int, row_bytes: int, name: str) -> int:
    """``instances`` if it is a count of instances whose buffers (``row_bytes`` each) fit in
    memory; else :class:`UsageError` in one line."""
    from .outputs import human_bytes

    if isinstance(instances, bool) or not isinstance(instances, int | np.integer):
        raise UsageError(f"instances: {instances!r} is not an integer")
    n = int(instances)
    if n < 1:
        raise UsageError(f"instances: {n} (an ensemble has at least 1 instance)")
    limit = memory_limit()
    if limit is not None and n * row_bytes > limit:
        raise UsageError(
            f"{n} instances of {name} need {human_bytes(n * row_bytes)} "
            f"({human_bytes(row_bytes)} each); at most {human_bytes(limit)} may be used "
            f"({MEMORY_SHARE:.0%} of this machine's memory)"
        )
    return n


def seeds_of(seed: int | Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    """The instances' seeds: S + i for a seed S, or an array of ``n`` seeds as given
    (each in 0..2^64-1; never wrapped)."""
    try:
        if np.ndim(seed) == 0:
            first = _checked_seed(seed)  # type: ignore[arg-type]
            if first + n - 1 > MASK64:
                raise UsageError(
                    f"seed {first}: the seeds of {n} instances (S + i) would pass 2^64-1"
                )
            return np.arange(n, dtype=np.uint64) + np.uint64(first)
        values = list(np.asarray(seed).reshape(-1).tolist())
        if len(values) != n or np.ndim(seed) != 1:
            raise UsageError(f"seeds: expected one integer or {n}, got shape {np.shape(seed)}")
        return np.array([_checked_seed(v) for v in values], dtype=np.uint64)
    except (TypeError, ValueError) as e:  # (UsageError is a ValueError: one line either way)
        raise UsageError(str(e)) from None


def _values(name: str, value: Any, n: int) -> np.ndarray | float:
    """A parameter's value for every instance: a float, or an array of ``n`` floats."""
    try:
        if np.ndim(value) == 0:
            return float(value)
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise UsageError(f"parameter `{name}`: {value!r} is not a number") from None
    if array.shape != (n,):
        raise UsageError(
            f"parameter `{name}`: expected one value or {n} (one per instance), "
            f"got shape {array.shape}"
        )
    return array


class EnsembleParams:
    """The parameters of an ensemble by name: ``params[name]`` is an array of N values (a
    copy); setting a scalar or N values takes effect at once, initial values included."""

    def __init__(self, ensemble: Ensemble):
        self._ensemble = ensemble

    def _column(self, name: str) -> int:
        e = self._ensemble
        for p in e.ir.params:
            if p.name == name:
                return e.layout.param_offset + p.index
        known = ", ".join(p.name for p in e.ir.params) or "none"
        raise KeyError(f"no parameter `{name}` (parameters: {known})")

    def __getitem__(self, name: str) -> np.ndarray:
        return self._ensemble.buf[:, self._column(name)].copy()

    def __setitem__(self, name: str, value: Any) -> None:
        e = self._ensemble
        column = self._column(name)
        e.buf[:, column] = e._rounded(f"parameter `{name}`", _values(name, value, e.n))
        e._compute_initial_values()

    def __iter__(self) -> Iterator[str]:
        return iter(p.name for p in self._ensemble.ir.params)

    def __len__(self) -> int:
        return len(self._ensemble.ir.params)

    def __contains__(self, name: object) -> bool:
        return any(p.name == name for p in self._ensemble.ir.params)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {n: self[n] for n in self}

    def __repr__(self) -> str:
        return f"EnsembleParams({list(self)!r}, instances={self._ensemble.n})"


# ---------------------------------------------------------------- the drivers


def _py_step_all(step: Any, buf: Any, ibuf: Any, n: int, status: Any) -> None:
    for i in range(buf.shape[0]):
        if ibuf[i, IB_ERROR] == 0:
            try:
                status[i] = step(buf[i], ibuf[i], n)
            except PenpsRuntimeError:  # the interpreter raises where compiled code returns 1
                status[i] = 1


def _py_sample_all(
    sample: Any, buf: Any, ibuf: Any, inputs: Any, outputs: Any, status: Any
) -> None:
    for i in range(buf.shape[0]):
        if ibuf[i, IB_ERROR] == 0:
            try:
                status[i] = sample(buf[i], ibuf[i], inputs[i], outputs[i])
            except PenpsRuntimeError:
                status[i] = -1


def _py_run_all(step: Any, buf: Any, ibuf: Any, n: int, trace: Any, status: Any) -> None:
    n_slots = trace.shape[2]
    for i in range(buf.shape[0]):
        if ibuf[i, IB_ERROR] != 0:
            continue
        trace[i, 0] = buf[i, :n_slots]
        status[i] = 0
        for k in range(1, n + 1):
            try:
                step(buf[i], ibuf[i], 1)
            except PenpsRuntimeError:
                status[i] = 1
                break
            trace[i, k] = buf[i, :n_slots]


def _py_init_all(init: Any, buf: Any, status: Any) -> None:
    for i in range(buf.shape[0]):
        try:
            status[i] = init(buf[i])
        except PenpsRuntimeError:
            status[i] = 1


class _Drivers:
    """The four drivers and the kernels they are given, for one engine."""

    def __init__(self, one: System, progress: bool):
        if not engines.get(one.engine).compiled:  # Python functions, which raise
            self.step_all, self.sample_all = _py_step_all, _py_sample_all
            self.run_all, self.init_all = _py_run_all, _py_init_all
            self.step, self.sample, self.init = one._step, one._sample, one._init
            self.threads = 1
            return
        # OpenMP threads spin between parallel regions by default; a batched sample is one
        # short region, and on a machine shared with other work the spinning threads take
        # the cores the working ones need (PIDMC, 4096 instances, load 7 on 2 cores: 1.3-4.9
        # us per instance-sample spinning, 0.35 us passive). Only where the user has not chosen.
        os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
        import numba

        from .engines import jit

        with jit.compile_progress("the ensemble drivers", None, progress, None, DRIVERS):
            from .engines import ensemble_kernels as k

        self.step_all, self.sample_all = k.step_all, k.sample_all
        self.run_all, self.init_all = k.run_all, k.init_all
        self.step = first_class(one._step, "step")
        self.sample = first_class(one._sample, "sample")
        self.init = first_class(one._init, "init")
        self.threads = int(numba.get_num_threads())


# ---------------------------------------------------------------- the ensemble


class Ensemble:
    """N instances of one model: reset, step, sample and run them all in one call.

    ``engine``, ``ieee`` and ``progress`` are :class:`penps.runtime.System`'s; ``params``
    maps a parameter's name to a scalar (every instance) or N values; ``seed`` is a seed S
    (instance i gets S + i) or N seeds. ``state`` is [N, slots], ``sample`` takes inputs
    [N, k] and gives outputs [N, m], ``run(n)`` gives the traces [N, n + 1, slots];
    :meth:`instance` is instance i as a System over its rows (named access, its own steps,
    its kernel for a host loop), and :attr:`kernel` hands all the rows to a host loop.
    """

    def __init__(
        self,
        system: ir.IRSystem,
        instances: int,
        engine: str = "auto",
        seed: int | Sequence[int] | np.ndarray = 0,
        ieee: bool = False,
        params: Mapping[str, Any] | None = None,
        progress: bool = False,
        number: str = "float",
    ):
        layout = Layout.of(system)
        # before compiling anything: the contract part alone must fit (the tape is added below)
        n = check_instances(instances, 8 * (layout.buf_len + IBUF_LEN), system.name)
        values = {name: _values(name, v, n) for name, v in (params or {}).items()}
        seeds = seeds_of(seed, n)
        first = {k: v if isinstance(v, float) else float(v[0]) for k, v in values.items()}
        try:  # instance 0, which compiles the model; its buffers are every row's start
            options = Options(engine, int(seeds[0]), ieee, progress, number=number)
            one = System.of(system, options, first)
        except PenpsRuntimeError as e:
            raise InstanceError(0, e, [0]) from None
        check_instances(n, one.buf.nbytes + one.ibuf.nbytes, system.name)
        self.ir = system
        self.n = n
        self.layout = layout
        self.engine = one.engine
        self.engine_reason = one.engine_reason
        self.ieee = ieee
        #: None: doubles; else the fixed-point format every instance runs (penps.fixed)
        self.number = one.number
        self._one = one
        self._drivers = _Drivers(one, progress)
        try:
            self.buf = np.empty((n, one.buf.shape[0]), dtype=np.float64)
            self.ibuf = np.zeros((n, IBUF_LEN), dtype=np.uint64)
        except MemoryError:
            raise UsageError(f"{n} instances of {system.name}: not enough memory") from None
        self.buf[:] = one.buf
        for name, v in values.items():
            self.buf[:, one.params._index(name) + layout.param_offset] = v
        self._seeds = seeds
        self.params = EnsembleParams(self)
        self.reset()

    @classmethod
    def of(
        cls, system: ir.IRSystem, options: Options, params: Mapping[str, Any] | None = None
    ) -> Ensemble:
        """The ensemble ``options`` ask for (``options.instances`` of them)."""
        if options.instances is None:
            raise UsageError("an ensemble needs its number of instances")
        return cls(
            system, options.instances, options.engine, options.seed, options.ieee, params,
            options.progress, options.number,
        )  # fmt: skip

    # ------------------------------------------------------------ views

    @property
    def names(self) -> tuple[str, ...]:
        """Every variable and enzyme, in slot order."""
        return self._one.names

    @property
    def param_names(self) -> tuple[str, ...]:
        return self._one.param_names

    @property
    def inputs(self) -> tuple[str, ...]:
        return self._one.inputs

    @property
    def outputs(self) -> tuple[str, ...]:
        return self._one.outputs

    @property
    def n_slots(self) -> int:
        return self.layout.n_slots

    @property
    def threads(self) -> int:
        """The threads the instances are spread over (numba's, ``NUMBA_NUM_THREADS``)."""
        return self._drivers.threads

    def index(self, name: str) -> int:
        """The slot index of a variable or enzyme."""
        return self._one.index(name)

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, name: str) -> np.ndarray:
        """A variable, enzyme or parameter of every instance (N values, a copy)."""
        if name not in self._one._slot_index and name in self.params:
            return self.params[name]
        return self.buf[:, self.index(name)].copy()

    def __setitem__(self, name: str, value: Any) -> None:
        if name not in self._one._slot_index and name in self.params:
            self.params[name] = value
            return
        self.buf[:, self.index(name)] = self._rounded(f"`{name}`", _values(name, value, self.n))

    def _rounded(self, what: str, values: np.ndarray | float) -> np.ndarray | float:
        """Fixed point: ``values`` rounded into the format, as a single run rounds one
        (ValueError naming ``what`` and the first instance whose value does not fit);
        doubles: as they are."""
        fmt = self.number
        if fmt is None:
            return values
        raw = np.rint(np.asarray(values, dtype=np.float64) * fmt.one)
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(~((raw >= fmt.lo) & (raw <= fmt.hi)).reshape(-1))
        if bad.size:
            v = np.asarray(values).reshape(-1)[bad[0]]
            where = "" if np.ndim(values) == 0 else f" (instance {bad[0]})"
            raise ValueError(f"{what}: {float(v)!r}{where} does not fit {fmt.range_text()}")
        return raw / fmt.one if np.ndim(values) else float(raw) / fmt.one

    @property
    def state(self) -> np.ndarray:
        """The states, [N, slots] (a writable view into ``buf``)."""
        return self.buf[:, : self.layout.n_slots]

    @property
    def initial(self) -> np.ndarray:
        """The initial values, [N, slots] (a view; computed from each instance's parameters)."""
        return self.buf[:, self.layout.x0_offset : self.layout.param_offset]

    @property
    def param_values(self) -> np.ndarray:
        """The parameters, [N, n_params] (a view; prefer ``params[name] = values``)."""
        return self.buf[:, self.layout.param_offset : self.layout.work_offset]

    @property
    def workspace(self) -> np.ndarray:
        return self.buf[:, self.layout.work_offset : self.layout.buf_len]

    @property
    def seeds(self) -> np.ndarray:
        """The instances' seeds (a copy); setting S or N seeds reseeds them at once."""
        return self._seeds.copy()

    @seeds.setter
    def seeds(self, value: int | Sequence[int] | np.ndarray) -> None:
        self._seeds = seeds_of(value, self.n)
        self.ibuf[:, IB_RNG] = self._seeds

    @property
    def steps(self) -> np.ndarray:
        """Steps run by each instance since the last reset."""
        return self.ibuf[:, IB_STEPS].astype(np.int64)

    @property
    def last_steps(self) -> np.ndarray:
        """Steps run by each instance's last sample."""
        return self.ibuf[:, IB_LAST_STEPS].astype(np.int64)

    @property
    def halted(self) -> np.ndarray:
        """Whether each instance's last sample stopped on its halting condition."""
        return self.ibuf[:, IB_HALTED] != 0

    @property
    def failed(self) -> np.ndarray:
        """Whether each instance has a runtime error recorded (and is left alone until reset)."""
        return self.ibuf[:, IB_ERROR] != 0

    def instance(self, i: int) -> System:
        """Instance ``i`` as a System over its rows of the buffers: what it does happens in the
        ensemble (its seed for :meth:`System.reset` is the ensemble's for it)."""
        j = int(i)
        if not -self.n <= j < self.n:
            raise IndexError(f"instance {i} of {self.n} (0..{self.n - 1})")
        j %= self.n
        return self._one.sharing(self.buf[j], self.ibuf[j], int(self._seeds[j]))

    @property
    def kernel(self) -> EnsembleKernel:
        """The engine's contract functions and the buffers, for a host's ``@numba.njit``
        loop over the instances (``docs/semantics.md``, "Ensembles")."""
        one = self._one
        return EnsembleKernel(one._sample, self.buf, self.ibuf, one._step, one._init)

    # ------------------------------------------------------------ running

    def _error(self, failed: np.ndarray) -> InstanceError:
        """The error of the first failed instance, as the single run reports it."""
        first = self.instance_error(int(failed[0]))
        if first is None:
            raise AssertionError(f"instance {failed[0]} reported a failure and recorded none")
        return InstanceError(first.instance, first.error, failed.tolist())

    def _compute_initial_values(self) -> None:
        status = np.zeros(self.n, dtype=np.int64)
        d = self._drivers
        d.init_all(d.init, self.buf, status)
        bad = np.flatnonzero(status)
        if bad.size:
            i = int(bad[0])
            try:
                self.instance(i)._compute_initial_values()
            except PenpsRuntimeError as e:
                raise InstanceError(i, e, bad.tolist()) from None
            raise AssertionError(f"instance {i}: init failed once and not again")

    def reset(self, seed: int | Sequence[int] | np.ndarray | None = None) -> None:
        """Every instance: initial values from its parameters, counters and errors cleared,
        its generator seeded (``seed``: new seeds, as in the constructor)."""
        if seed is not None:
            self._seeds = seeds_of(seed, self.n)
        self._compute_initial_values()
        self.state[:] = self.initial
        self.workspace[:] = 0.0
        self.ibuf[:, :IBUF_LEN] = 0
        self.ibuf[:, IB_RNG] = self._seeds

    def check_error(self) -> None:
        """Raise the error of the first instance with one recorded, if any (after a host loop
        of one's own, like :meth:`System.check_error`)."""
        failed = np.flatnonzero(self.failed)
        if failed.size:
            raise self._error(failed)

    def step(self, n: int = 1) -> None:
        """Run ``n`` steps of every instance (raises :class:`InstanceError` if one fails)."""
        if n < 0:
            raise ValueError("the number of steps must be >= 0")
        status = np.zeros(self.n, dtype=np.int64)
        d = self._drivers
        d.step_all(d.step, self.buf, self.ibuf, int(n), status)
        failed = np.flatnonzero(status)
        if failed.size:
            raise self._error(failed)

    def sample(self, inputs: Sequence[float] | np.ndarray = ()) -> np.ndarray:
        """One host sample of every instance: inputs [N, k] (or k values for all), outputs
        [N, m] (raises :class:`InstanceError` if one fails; its row of outputs stays 0)."""
        n_in, n_out = len(self.inputs), len(self.outputs)
        inp = np.asarray(inputs, dtype=np.float64)
        if inp.ndim == 1 and inp.shape[0] == n_in:
            inp = np.broadcast_to(inp, (self.n, n_in))
        elif inp.size == 0 and n_in == 0:
            inp = np.zeros((self.n, 0))
        if inp.shape != (self.n, n_in):
            raise ValueError(
                f"system {self.ir.name} takes {n_in} input(s) ({', '.join(self.inputs)}) per "
                f"instance: expected shape ({self.n}, {n_in}) or ({n_in},), got {inp.shape}"
            )
        inp = np.ascontiguousarray(inp)
        out = np.zeros((self.n, n_out), dtype=np.float64)
        status = np.zeros(self.n, dtype=np.int64)
        early = self._check_inputs(inp, status)
        d = self._drivers
        d.sample_all(d.sample, self.buf, self.ibuf, inp, out, status)
        failed = np.flatnonzero(status < 0)
        if failed.size:
            first = int(failed[0])
            if first in early:  # the single run's own error for an input out of the format
                raise InstanceError(first, early[first], failed.tolist())
            raise self._error(failed)
        return out

    def _check_inputs(self, inputs: np.ndarray, status: np.ndarray) -> dict[int, PenpsRuntimeError]:
        """Fixed point: each running instance whose inputs do not fit the format gets the
        error a single run's sample gives (recorded in its row, which the sample then leaves
        alone; its status -1); returns those errors by instance."""
        fmt, host = self.number, self.ir.host
        if fmt is None or host is None or not host.inputs:
            return {}
        raw = np.rint(inputs * fmt.one)
        with np.errstate(invalid="ignore"):
            fits = ((raw >= fmt.lo) & (raw <= fmt.hi)).all(axis=1)
        errors: dict[int, PenpsRuntimeError] = {}
        interp = self._one._interp
        for i in np.flatnonzero(~fits & ~self.failed).tolist():
            try:
                interp.check_inputs(self.ibuf[i], inputs[i])
            except PenpsRuntimeError as e:
                errors[i] = e
                status[i] = -1
        return errors

    def run(self, n: int) -> np.ndarray:
        """The traces of ``n`` steps: [N, n + 1, slots], row 0 the current states. If an
        instance fails, :class:`InstanceError` carries the traces (``.trace``; a failed
        instance's rows after its last good step are nan)."""
        if n < 0:
            raise ValueError("the number of steps must be >= 0")
        trace = np.full((self.n, n + 1, self.layout.n_slots), np.nan)
        failed = self.run_into(trace)
        if failed.size:
            error = self._error(failed)
            error.trace = trace
            raise error
        return trace

    def run_into(self, trace: np.ndarray) -> np.ndarray:
        """Run ``trace.shape[1] - 1`` steps, writing each instance's states into ``trace``
        [N, steps + 1, slots] (C-contiguous float64) as :meth:`run` does; raises nothing:
        returns the instances that failed in this call (for a caller streaming the traces;
        :meth:`instance_error` gives each one's error). An instance that failed before is
        skipped, its rows left as they were."""
        if trace.ndim != 3 or trace.shape[0] != self.n or trace.shape[2] != self.n_slots:
            raise ValueError(f"trace of shape {trace.shape}, expected ({self.n}, steps + 1, "
                             f"{self.n_slots})")  # fmt: skip
        status = np.zeros(self.n, dtype=np.int64)
        d = self._drivers
        d.run_all(d.step, self.buf, self.ibuf, trace.shape[1] - 1, trace, status)
        return np.flatnonzero(status)

    def instance_error(self, i: int) -> InstanceError | None:
        """Instance i's recorded runtime error, naming the instance (None if it has none)."""
        try:
            self.instance(i).check_error()
        except PenpsRuntimeError as e:
            return InstanceError(int(i), e, [int(i)])
        return None

    def __repr__(self) -> str:
        return (
            f"<Ensemble {self.ir.name} instances={self.n} engine={self.engine} "
            f"slots={self.layout.n_slots} threads={self.threads}>"
        )
