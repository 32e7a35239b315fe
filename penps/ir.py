"""The execution IR: shaped for running, not for reading.

Every variable and enzyme is a numbered slot of one float64 state vector; parameters
are numbered slots of a parameter vector; a program knows the slots its production
function reads (which are exactly the slots it consumes), its gate slot, and its
repartition as (slot, normalised weight) pairs computed once here. The reference
interpreter (:mod:`penps.engines.interp`) and the code generator (:mod:`penps.codegen.python`) read
only this module's types. Built by :mod:`penps.frontend.lower` from a checked AST.
"""

from __future__ import annotations

from dataclasses import dataclass

from .diagnostics import Span

# ---------------------------------------------------------------- expressions


@dataclass(frozen=True)
class IExpr:
    pass


@dataclass(frozen=True)
class Const(IExpr):
    value: float


@dataclass(frozen=True)
class Ref(IExpr):
    """Read of a state slot (a variable or an enzyme)."""

    slot: int


@dataclass(frozen=True)
class ParamRef(IExpr):
    """Read of a parameter slot."""

    index: int


@dataclass(frozen=True)
class Neg(IExpr):
    operand: IExpr


@dataclass(frozen=True)
class Bin(IExpr):
    op: str  # + - * / ^ < <= > >= == !=
    left: IExpr
    right: IExpr


@dataclass(frozen=True)
class Fn(IExpr):
    func: str  # a key of penps.functions.FUNCTIONS
    args: tuple[IExpr, ...]


# ---------------------------------------------------------------- system

ENZYMATIC = "enzymatic"  # every active program applies (an enzymatic membrane in mode `all`)
SEQUENTIAL = "sequential"  # one active program, uniformly from the seeded generator
ONE_PARALLEL = "one-parallel"  # a random maximal set of active programs with disjoint reads
RANDOM = "random"  # one program per step, uniformly from the seeded generator
PARALLEL = "parallel"  # every program applies
#: Every mode; docs/semantics.md says exactly what each chooses and which draws it takes.
MODES = (ENZYMATIC, SEQUENTIAL, ONE_PARALLEL, RANDOM, PARALLEL)


@dataclass(frozen=True)
class Slot:
    index: int
    name: str
    kind: str  # "var" or "enzyme"
    membrane: int
    span: Span


@dataclass(frozen=True)
class Parameter:
    index: int
    name: str
    default: float
    span: Span


@dataclass(frozen=True)
class IRProgram:
    index: int
    membrane: int
    production: IExpr
    reads: tuple[int, ...]  # distinct slots F reads, first-appearance order; all consumed
    enzyme: int | None  # gate slot; None for a plain program (a guard is ``guard``)
    repartition: tuple[tuple[int, float], ...]  # (slot, c_i / sum c), source order
    span: Span
    label: str  # e.g. "m1 program 2"
    #: the guard as a number (1.0 holds, 0.0 not; see penps.lower.condition), evaluated
    #: with IEEE arithmetic (it never fails); None: no guard
    guard: IExpr | None = None
    #: each target's coefficient c_i as written (fixed point splits by their exact ratios)
    coefficients: tuple[float, ...] = ()


@dataclass(frozen=True)
class IRMembrane:
    index: int
    name: str
    mode: str  # one of MODES
    parent: int | None
    programs: tuple[int, ...]
    #: a `zero-reset` membrane's slots that are not host inputs: 0 at each step's consume
    reset: tuple[int, ...] = ()


def draws_per_step(mode: str, n_programs: int) -> int:
    """How many generator draws a membrane takes each step (the same every step).

    RANDOM and SEQUENTIAL draw once if the membrane has programs; ONE_PARALLEL shuffles
    all its programs (Fisher-Yates, n - 1 draws); ENZYMATIC and PARALLEL draw nothing.
    """
    if n_programs == 0:
        return 0
    if mode in (RANDOM, SEQUENTIAL):
        return 1
    if mode == ONE_PARALLEL:
        return n_programs - 1
    return 0


def conflicts(programs: tuple[IRProgram, ...], members: tuple[int, ...]) -> list[list[int]]:
    """For each program of ``members`` (by position), the positions of the others whose
    read set meets its own: the pairs one-parallel never applies together."""
    reads = [set(programs[p].reads) for p in members]
    return [
        [j for j in range(len(members)) if j != i and reads[i] & reads[j]]
        for i in range(len(members))
    ]


@dataclass(frozen=True)
class IRHost:
    inputs: tuple[int, ...]
    outputs: tuple[int, ...]
    restore: tuple[int, ...]
    max_steps: int  # the fixed count when ``until`` is None, else the upper bound
    until: IExpr | None
    #: (input slot, lo, hi): the declared ranges of inputs (``input x in [lo, hi]``), read
    #: by the range analysis (penps.ranges) only
    ranges: tuple[tuple[int, float, float], ...] = ()


@dataclass(frozen=True)
class IRSystem:
    name: str
    file: str
    source_hash: str  # sha256 of the source text
    slots: tuple[Slot, ...]
    params: tuple[Parameter, ...]
    init: tuple[IExpr, ...]  # initial value of each slot, over Const and ParamRef only
    membranes: tuple[IRMembrane, ...]  # pre-order
    programs: tuple[IRProgram, ...]  # membrane pre-order, then source order
    host: IRHost | None

    def slot(self, name: str) -> Slot:
        for s in self.slots:
            if s.name == name:
                return s
        raise KeyError(name)
