"""The reference interpreter: the executable specification of one ENPS step.

Written straight from ``docs/semantics.md`` (and ENPS.md), for clarity rather than speed.
It runs over the very buffers of the compiled-kernel contract (``buf`` float64, ``ibuf``
uint64; :mod:`penps.kernel`), so that a :class:`penps.runtime.System` can switch
engines and the compiled code (:mod:`penps.codegen.python`) can be tested against it trace for
trace. The compiled code performs the same floating-point operations in the same order.

One step, all on start-of-step values:
1. choose: per membrane in pre-order; a gated program is active only if its enzyme >
   min(values its F reads) (or F reads none), a guarded one only if its guard holds (IEEE
   arithmetic: a guard never fails). ENZYMATIC and PARALLEL membranes apply
   every active program; a RANDOM membrane draws one program (one splitmix64 draw), applied
   if active; a SEQUENTIAL one draws one of its active programs (one draw); a ONE_PARALLEL
   one shuffles its programs (n - 1 draws) and takes greedily the active programs whose
   reads are disjoint from those taken before;
2. produce: F of every active program, in program order;
3. consume: every slot read by an active program's F becomes 0 (once), and every slot of a
   zero-reset membrane but the host's inputs;
4. distribute: each active program adds w_i * F to target i, program order, source order.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .. import fixed, ir
from ..diagnostics import PenpsError, Span
from ..functions import FUNCTIONS, DomainError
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
    KIND_TEXT,
    NONFINITE_KIND,
    OVERFLOW_KIND,
    Layout,
    draw_index,
)
from .engine import Engine, Kernels, Options


def shuffle(state: int, n: int) -> tuple[int, list[int]]:
    """A uniform permutation of ``range(n)`` by Fisher-Yates: (new state, permutation).

    From the identity, for ``i = n-1`` down to ``1``: ``j = draw_index(i + 1)``, then
    ``order[i], order[j] = order[j], order[i]``; n - 1 draws (none for n <= 1).
    """
    order = list(range(n))
    for i in range(n - 1, 0, -1):
        state, j = draw_index(state, i + 1)
        order[i], order[j] = order[j], order[i]
    return state, order


def one_parallel_set(
    programs: Sequence[ir.IRProgram],
    members: Sequence[int],
    open_: Sequence[bool],
    order: Sequence[int],
) -> list[int]:
    """The greedy pass of one-parallel: positions (into ``members``) of the programs taken.

    In the shuffled ``order``, a program is taken if it is active and reads no slot that a
    program taken before it reads. The set is maximal: every active program left out
    reads a slot of one that was taken. Returned in program order.
    """
    taken: list[int] = []
    claimed: set[int] = set()
    for j in order:
        if not open_[j]:
            continue
        reads = programs[members[j]].reads
        if claimed.isdisjoint(reads):
            taken.append(j)
            claimed.update(reads)
    return sorted(taken)


# ---------------------------------------------------------------- errors


class PenpsRuntimeError(PenpsError, ArithmeticError):
    """A runtime error in a model: names the program, its place, the step and the values read."""

    def __init__(
        self,
        kind: int,
        detail: str,
        where: str,
        span: Span | None,
        step: int,
        values: Sequence[tuple[str, float]],
        program: int | None = None,
    ):
        self.kind = kind
        self.detail = detail
        self.where = where
        self.span = span
        self.step = step
        self.values = tuple(values)
        self.program = program  # the IR index of the failing program, if it is one
        place = f"{span}: " if span is not None and span.line > 0 else ""
        vals = ", ".join(f"{n}={v!r}" for n, v in self.values) or "no values"
        when = f"at step {step}" if step > 0 else "at reset"
        what = KIND_TEXT.get(kind, "error")
        if not detail.startswith(what):
            what = f"{what}: {detail}" if detail else what
        else:
            what = detail
        super().__init__(f"{place}runtime error: {what} in {where} {when} (values read: {vals})")


class _Fault(Exception):
    """Raised inside evaluation; turned into a PenpsRuntimeError with context by the caller."""

    def __init__(self, kind: int, detail: str):
        super().__init__(detail)
        self.kind = kind
        self.detail = detail


# ---------------------------------------------------------------- expressions


def call_function(name: str, args: Sequence[float], ieee: bool) -> float:
    """Apply a function of the expression language with penps's error rules."""
    f = FUNCTIONS[name]
    try:
        return float(f.python(*args))
    except DomainError as e:
        if not ieee or f.ieee is None:
            raise _Fault(DOMAIN_KIND, str(e)) from None
        return f.ieee(*args)
    except (OverflowError, ValueError):
        # math raises on overflow and on inf/nan arguments; IEEE gives inf or nan and the
        # production's finiteness check decides
        if f.ieee is None:
            raise
        return f.ieee(*args)


def _is_integral(b: float) -> bool:
    # the compiled code tests ``b == floor(b)``: true for +-inf, false for nan
    if math.isinf(b):
        return True
    return b == b and b == math.floor(b)


def power(a: float, b: float, ieee: bool) -> float:
    """``a ^ b``: 0 to a negative power is a division by zero, a negative base needs an
    integer exponent; otherwise the C library's pow."""
    if not ieee:
        if a == 0.0 and b < 0.0:
            raise _Fault(DIVISION_KIND, f"0 raised to a negative power ({a!r} ^ {b!r})")
        if a < 0.0 and not _is_integral(b):
            raise _Fault(DOMAIN_KIND, f"negative base with a non-integer exponent ({a!r} ^ {b!r})")
    try:
        return math.pow(a, b)
    except (OverflowError, ValueError):
        with np.errstate(all="ignore"):
            return float(np.power(np.float64(a), np.float64(b)))


def divide(a: float, b: float, ieee: bool) -> float:
    """``a / b``; dividing by zero is an error unless ``ieee``."""
    if b == 0.0:
        if not ieee:
            raise _Fault(DIVISION_KIND, f"division by zero ({a!r} / {b!r})")
        with np.errstate(all="ignore"):
            return float(np.float64(a) / np.float64(b))
    return a / b


def evaluate(e: ir.IExpr, x: Sequence[float], p: Sequence[float], ieee: bool) -> float:
    """Evaluate an IR expression on state values ``x`` and parameter values ``p``."""
    if isinstance(e, ir.Const):
        return e.value
    if isinstance(e, ir.Ref):
        return x[e.slot]
    if isinstance(e, ir.ParamRef):
        return p[e.index]
    if isinstance(e, ir.Neg):
        return -evaluate(e.operand, x, p, ieee)
    if isinstance(e, ir.Bin):
        a = evaluate(e.left, x, p, ieee)
        b = evaluate(e.right, x, p, ieee)
        op = e.op
        if op == "+":
            return a + b
        if op == "-":
            return a - b
        if op == "*":
            return a * b
        if op == "/":
            return divide(a, b, ieee)
        if op == "^":
            return power(a, b, ieee)
        if op == "<":
            return 1.0 if a < b else 0.0
        if op == "<=":
            return 1.0 if a <= b else 0.0
        if op == ">":
            return 1.0 if a > b else 0.0
        if op == ">=":
            return 1.0 if a >= b else 0.0
        if op == "==":
            return 1.0 if a == b else 0.0
        if op == "!=":
            return 1.0 if a != b else 0.0
        raise ValueError(f"unknown operator {op!r}")
    if isinstance(e, ir.Fn):
        args = [evaluate(a, x, p, ieee) for a in e.args]
        return call_function(e.func, args, ieee)
    raise TypeError(f"not an IR expression: {e!r}")


def _distinct(e: ir.IExpr, leaf: type[ir.Ref] | type[ir.ParamRef]) -> tuple[int, ...]:
    """The distinct slots (Ref) or parameters (ParamRef) an expression reads, first-appearance
    order."""
    seen: dict[int, None] = {}

    def walk(n: ir.IExpr) -> None:
        if isinstance(n, ir.Ref) and leaf is ir.Ref:
            seen.setdefault(n.slot, None)
        elif isinstance(n, ir.ParamRef) and leaf is ir.ParamRef:
            seen.setdefault(n.index, None)
        elif isinstance(n, ir.Neg):
            walk(n.operand)
        elif isinstance(n, ir.Bin):
            walk(n.left)
            walk(n.right)
        elif isinstance(n, ir.Fn):
            for a in n.args:
                walk(a)

    walk(e)
    return tuple(seen)


def params_read(e: ir.IExpr) -> tuple[int, ...]:
    """The distinct parameters an IR expression reads, in first-appearance order."""
    return _distinct(e, ir.ParamRef)


def _slots_read(e: ir.IExpr) -> tuple[int, ...]:
    return _distinct(e, ir.Ref)


# ---------------------------------------------------------------- the interpreter


class Interpreter:
    """Runs an IR system over kernel-contract buffers, one step at a time, in Python.

    ``step`` and ``sample`` have the kernel's signatures but raise
    :class:`PenpsRuntimeError` on a runtime error (after recording it in ``ibuf`` and
    leaving the state, RNG included, as at the start of the failing step).
    """

    def __init__(self, system: ir.IRSystem, ieee: bool = False, number: fixed.Format | None = None):
        self.system = system
        self.ieee = ieee
        self.layout = Layout.of(system)
        #: None: IEEE doubles; a Format: fixed point on raw integers (penps.fixed)
        self.number = number
        if number is not None:
            fixed.check_system(system, number)
            self._fractions = [fixed.share_fractions(p.coefficients) for p in system.programs]

    # -- the number representation: lists of doubles, or of raw integers in fixed point

    def _load(self, values: np.ndarray) -> list[Any]:
        if self.number is None:
            return values.tolist()
        fmt = self.number
        return [fmt.raw(v) for v in values.tolist()]

    def _store(self, values: Sequence[Any]) -> list[float]:
        if self.number is None:
            return list(values)
        return [self.number.value(r) for r in values]

    def _eval(self, e: ir.IExpr, x: Sequence[Any], p: Sequence[Any]) -> Any:
        if self.number is None:
            return evaluate(e, x, p, self.ieee)
        try:
            return fixed.evaluate(e, x, p, self.number)
        except fixed.Fault as f:
            raise _Fault(f.kind, f.detail) from None

    def _shown(self, v: Any) -> float:
        return float(v) if self.number is None else self.number.value(v)

    def raw_params(self, params: Sequence[float]) -> list[int]:
        """Fixed point: the parameters' raw values (PenpsRuntimeError for one that does not
        fit the format)."""
        fmt = self.number
        assert fmt is not None
        out = []
        for prm, v in zip(self.system.params, params, strict=True):
            r = fmt.round(v)
            if r is None:
                raise PenpsRuntimeError(
                    OVERFLOW_KIND,
                    f"parameter `{prm.name}` = {v!r} does not fit {fmt.range_text()}",
                    f"parameter `{prm.name}`",
                    prm.span,
                    0,
                    (),
                )
            out.append(r)
        return out

    # -- values

    def initial_values(self, params: Sequence[float]) -> list[float]:
        """The initial value of every slot for the given parameter values."""
        out = []
        if self.number is not None:
            raw = self.raw_params(params)
            for s, e in zip(self.system.slots, self.system.init, strict=True):
                try:
                    out.append(self.number.value(self._eval(e, (), raw)))
                except _Fault as f:
                    raise self._error(f.kind, f.detail, s, 0, e, (), raw) from None
            return out
        for s, e in zip(self.system.slots, self.system.init, strict=True):
            try:
                v = evaluate(e, (), params, self.ieee)
            except _Fault as f:
                raise self._error(f.kind, f.detail, s, 0, e, (), params) from None
            if not self.ieee and not math.isfinite(v):
                detail = f"initial value of `{s.name}` is {v!r}"
                raise self._error(NONFINITE_KIND, detail, s, 0, e, (), params)
            out.append(v)
        return out

    def init(self, buf: np.ndarray) -> int:
        """Compute the initial values (x0) from the parameters in ``buf``."""
        lay = self.layout
        params = buf[lay.param_offset : lay.work_offset].tolist()
        buf[lay.x0_offset : lay.param_offset] = self.initial_values(params)
        if self.number is not None:  # the parameters as the format holds them
            buf[lay.param_offset : lay.work_offset] = self._store(self.raw_params(params))
        return 0

    def _error(
        self,
        kind: int,
        detail: str,
        where: ir.IRProgram | ir.Slot | None,
        step: int,
        expr: ir.IExpr,
        x: Sequence[float],
        p: Sequence[float],
    ) -> PenpsRuntimeError:
        sysm = self.system
        values = [(sysm.slots[i].name, self._shown(x[i])) for i in _slots_read(expr)]
        values += [(sysm.params[i].name, self._shown(p[i])) for i in params_read(expr)]
        if isinstance(where, ir.IRProgram):
            return PenpsRuntimeError(
                kind, detail, f"program `{where.label}`", where.span, step, values, where.index
            )
        if isinstance(where, ir.Slot):
            return PenpsRuntimeError(
                kind, detail, f"the initial value of `{where.name}`", where.span, step, values
            )
        return PenpsRuntimeError(kind, detail, "the halting condition", None, step, values)

    # -- one step

    def _gate_open(self, prog: ir.IRProgram, x: list[float], p: Sequence[float] = ()) -> bool:
        """Whether ``prog`` is active on ``x``: its gate open (if it has one) and its guard
        holding (if it has one; parameters ``p``)."""
        if prog.guard is not None:
            if self.number is not None:
                if not fixed.guard(prog.guard, x, p, self.number):
                    return False
            elif evaluate(prog.guard, x, p, True) == 0.0:
                return False
        if prog.enzyme is None or not prog.reads:
            return True
        low = x[prog.reads[0]]
        for r in prog.reads[1:]:
            if x[r] < low:
                low = x[r]
        return x[prog.enzyme] > low

    def _active(self, x: list[float], p: Sequence[float], rng: int) -> tuple[list[bool], int]:
        sysm = self.system
        active = [False] * len(sysm.programs)
        for m in sysm.membranes:
            if not m.programs:
                continue
            if m.mode == ir.RANDOM:
                rng, k = draw_index(rng, len(m.programs))
                pi = m.programs[k]
                active[pi] = self._gate_open(sysm.programs[pi], x, p)
                continue
            open_ = [self._gate_open(sysm.programs[pi], x, p) for pi in m.programs]
            if m.mode == ir.SEQUENTIAL:
                # one draw whether or not a program is active; the k-th active one applies
                candidates = [pi for pi, o in zip(m.programs, open_, strict=True) if o]
                rng, k = draw_index(rng, max(len(candidates), 1))
                if candidates:
                    active[candidates[k]] = True
            elif m.mode == ir.ONE_PARALLEL:
                rng, order = shuffle(rng, len(m.programs))
                for j in one_parallel_set(sysm.programs, m.programs, open_, order):
                    active[m.programs[j]] = True
            else:  # ENZYMATIC and PARALLEL: every active program
                for pi, o in zip(m.programs, open_, strict=True):
                    active[pi] = o
        return active, rng

    def step_values(
        self, x: list[float], p: Sequence[float], rng: int, step: int
    ) -> tuple[list[float], int, list[float | None]]:
        """One step on plain lists: (new state, new RNG state, production per program,
        None for a program not applied).

        ``x`` is not modified. Raises PenpsRuntimeError (nothing is changed then).
        """
        sysm = self.system
        active, rng = self._active(x, p, rng)
        produced: list[float | None] = [None] * len(sysm.programs)
        for prog in sysm.programs:
            if not active[prog.index]:
                continue
            try:
                v = self._eval(prog.production, x, p)
            except _Fault as f:
                raise self._error(f.kind, f.detail, prog, step, prog.production, x, p) from None
            if self.number is None and not self.ieee and not math.isfinite(v):
                raise self._error(
                    NONFINITE_KIND,
                    f"the production value is {v!r}",
                    prog,
                    step,
                    prog.production,
                    x,
                    p,
                )
            produced[prog.index] = v
        new = list(x)
        zero = 0.0 if self.number is None else 0
        for prog in sysm.programs:  # consume: each read slot becomes 0, once
            if active[prog.index]:
                for r in prog.reads:
                    new[r] = zero
        for m in sysm.membranes:  # and every slot of a zero-reset membrane but the inputs
            for r in m.reset:
                new[r] = zero
        if self.number is not None:
            self._distribute_fixed(new, active, produced, x, p, step)
            return new, rng, produced
        for prog in sysm.programs:  # distribute
            if active[prog.index]:
                value = produced[prog.index]
                assert value is not None
                for s, w in prog.repartition:
                    new[s] += w * value
        return new, rng, produced

    def _distribute_fixed(
        self,
        new: list[Any],
        active: list[bool],
        produced: Sequence[int | float | None],
        x: Sequence[Any],
        p: Sequence[Any],
        step: int,
    ) -> None:
        fmt = self.number
        assert fmt is not None
        for prog in self.system.programs:
            if not active[prog.index]:
                continue
            value = produced[prog.index]
            assert isinstance(value, int)
            parts = fixed.shares(value, self._fractions[prog.index])
            for (s, _), share in zip(prog.repartition, parts, strict=True):
                total = new[s] + share
                if not fmt.fits(total):
                    name = self.system.slots[s].name
                    detail = (
                        f"`{name}` = {fmt.text(new[s])} + {fmt.text(share)} = "
                        f"{fmt.text(total)} is outside {fmt.range_text()}"
                    )
                    raise self._error(OVERFLOW_KIND, detail, prog, step, prog.production, x, p)
                new[s] = total

    def program_error(self, index: int, buf: np.ndarray, step: int) -> None:
        """Raise the runtime error of program ``index`` at ``step`` on the state in ``buf``
        (the start of that step), as :meth:`step_values` would: for an engine that found
        that this program failed first, without re-running the whole step. Returns if the
        program does not fail there."""
        lay = self.layout
        x = self._load(buf[: lay.n_slots])
        p = self._load(buf[lay.param_offset : lay.work_offset])
        prog = self.system.programs[index]
        try:
            v = self._eval(prog.production, x, p)
        except _Fault as f:
            raise self._error(f.kind, f.detail, prog, step, prog.production, x, p) from None
        if self.number is None and not self.ieee and not math.isfinite(v):
            detail = f"the production value is {v!r}"
            raise self._error(NONFINITE_KIND, detail, prog, step, prog.production, x, p)

    def step(self, buf: np.ndarray, ibuf: np.ndarray, n: int) -> int:
        """Run ``n`` steps on the buffers; returns 0 (raises on a runtime error)."""
        lay = self.layout
        x = self._load(buf[: lay.n_slots])
        p = self._load(buf[lay.param_offset : lay.work_offset])
        rng = int(ibuf[IB_RNG])
        steps = int(ibuf[IB_STEPS])
        try:
            for _ in range(n):
                x, rng, produced = self.step_values(x, p, rng, steps + 1)
                steps += 1
                for i, v in enumerate(produced):
                    if v is not None:
                        buf[lay.work_offset + i] = self._shown(v)
        except PenpsRuntimeError as e:
            ibuf[IB_ERROR] = (len(self.system.programs) if e.program is None else e.program) + 1
            ibuf[IB_ERROR_STEP] = e.step
            ibuf[IB_ERROR_KIND] = e.kind
            raise
        finally:
            buf[: lay.n_slots] = self._store(x)
            ibuf[IB_RNG] = np.uint64(rng)
            ibuf[IB_STEPS] = steps
        return 0

    def halted(self, buf: np.ndarray, step: int) -> bool:
        """Evaluate the halting condition on the current state (stores it in the workspace)."""
        host = self.system.host
        assert host is not None and host.until is not None
        lay = self.layout
        x = self._load(buf[: lay.n_slots])
        p = self._load(buf[lay.param_offset : lay.work_offset])
        try:
            v = self._eval(host.until, x, p)
        except _Fault as f:
            raise self._error(f.kind, f.detail, None, step, host.until, x, p) from None
        if self.number is None and not self.ieee and not math.isfinite(v):
            raise self._error(
                NONFINITE_KIND, f"the halting condition is {v!r}", None, step, host.until, x, p
            )
        buf[lay.work_offset + lay.n_programs] = self._shown(v)
        return v != 0

    def sample(
        self, buf: np.ndarray, ibuf: np.ndarray, inputs: np.ndarray, outputs: np.ndarray
    ) -> int:
        """One host sample: restore, write inputs, run the steps, read outputs.

        Returns the number of steps run (raises PenpsRuntimeError on a runtime error).
        """
        lay = self.layout
        host = self.system.host
        ibuf[IB_LAST_STEPS] = 0
        ibuf[IB_HALTED] = 0
        if host is None:
            self.step(buf, ibuf, 1)
            ibuf[IB_LAST_STEPS] = 1
            return 1
        if self.number is not None:
            self.check_inputs(ibuf, inputs)
        for s in host.restore:
            buf[s] = buf[lay.x0_offset + s]
        for i, s in enumerate(host.inputs):
            buf[s] = (
                inputs[i] if self.number is None else self.number.value(self.number.raw(inputs[i]))
            )
        if host.until is None:
            s0 = int(ibuf[IB_STEPS])
            try:
                self.step(buf, ibuf, host.max_steps)
            finally:
                ibuf[IB_LAST_STEPS] = int(ibuf[IB_STEPS]) - s0
        else:
            done = 0
            while done < host.max_steps:
                self.step(buf, ibuf, 1)
                done += 1
                ibuf[IB_LAST_STEPS] = done
                try:
                    stop = self.halted(buf, int(ibuf[IB_STEPS]))
                except PenpsRuntimeError as e:
                    ibuf[IB_ERROR] = lay.n_programs + 1
                    ibuf[IB_ERROR_STEP] = e.step
                    ibuf[IB_ERROR_KIND] = e.kind
                    raise
                if stop:
                    ibuf[IB_HALTED] = 1
                    break
        for j, s in enumerate(host.outputs):
            outputs[j] = buf[s]
        return int(ibuf[IB_LAST_STEPS])

    def check_inputs(self, ibuf: np.ndarray, inputs: np.ndarray) -> None:
        """Fixed point: raise (and record in ``ibuf``) the error of a host input that does not
        fit the format, before the sample changes anything."""
        fmt = self.number
        host = self.system.host
        assert fmt is not None and host is not None
        for i, s in enumerate(host.inputs):
            v = float(inputs[i])
            if fmt.round(v) is None:
                step = int(ibuf[IB_STEPS]) + 1
                ibuf[IB_ERROR] = self.layout.n_programs + 2
                ibuf[IB_ERROR_STEP] = step
                ibuf[IB_ERROR_KIND] = OVERFLOW_KIND
                name = self.system.slots[s].name
                raise PenpsRuntimeError(
                    OVERFLOW_KIND,
                    f"input `{name}` = {v!r} does not fit {fmt.range_text()}",
                    f"the input `{name}`",
                    self.system.slots[s].span,
                    step,
                    (),
                )


def _kernels(system: ir.IRSystem, options: Options, interp: Interpreter) -> Kernels:
    return Kernels(interp.step, interp.sample, interp.init)


#: The reference interpreter as an engine: plain Python, run row by row in an ensemble.
ENGINE = Engine("interp", _kernels, compiled=False)
