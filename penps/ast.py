"""The abstract syntax tree: shaped like the source, frozen, a span on every node.

Both front ends (the penps language in :mod:`penps.frontend.syntax`, PeP's ``.pep`` format in
:mod:`penps.frontend.pep`) build these nodes; every later stage (:mod:`penps.frontend.check`,
:mod:`penps.frontend.lower`) reads only these nodes, so the two formats share one meaning.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

from .diagnostics import NOWHERE, Diagnostic, Span

# ---------------------------------------------------------------- expressions


@dataclass(frozen=True)
class Expr:
    span: Span


@dataclass(frozen=True)
class Num(Expr):
    value: float


@dataclass(frozen=True)
class Name(Expr):
    """A reference to a variable, an enzyme or a parameter (resolved by the checker).

    ``indices`` are those of an indexed name ``x[i, j+1]`` (``name`` is then ``x``) until
    :mod:`penps.frontend.expand` replaces it by the instance's name ``x[3,4]``.
    """

    name: str
    indices: tuple[Expr, ...] = ()


@dataclass(frozen=True)
class Unary(Expr):
    op: str  # "-", or "not" (a condition: in a guard only)
    operand: Expr


#: Binary operators of the expression language, from loosest to tightest binding:
#: ``or``, ``and`` (conditions, in a guard only), comparisons, additive, multiplicative,
#: power.
LOGIC_OPS = ("or", "and")
COMPARISONS = ("<", "<=", ">", ">=", "==", "!=")
BINARY_OPS = LOGIC_OPS + COMPARISONS + ("+", "-", "*", "/", "^")


@dataclass(frozen=True)
class Binary(Expr):
    op: str  # one of BINARY_OPS
    left: Expr
    right: Expr


@dataclass(frozen=True)
class Call(Expr):
    func: str
    args: tuple[Expr, ...]
    func_span: Span = NOWHERE  # the span of the function name alone


# ---------------------------------------------------------------- declarations


@dataclass(frozen=True)
class Target:
    """One term ``c|v`` of a repartition protocol."""

    coef: float
    name: str
    span: Span  # the whole term
    name_span: Span = NOWHERE
    coef_span: Span = NOWHERE
    indices: tuple[Expr, ...] = ()  # of an indexed target, until expanded


@dataclass(frozen=True)
class Program:
    """``F -> c1|v1 + ...`` or, enzymatic, ``F [e ->] c1|v1 + ...``.

    ``nonlocal_`` marks a program that may read and send to variables of any membrane
    (PeP's global names); the locality checks skip it. ``guard``: ``... when C``.
    """

    production: Expr
    targets: tuple[Target, ...]
    span: Span
    enzyme: Name | None = None
    nonlocal_: bool = False
    #: ``when C``: the program applies only when the condition C holds (and its gate is
    #: open); C reads what F may read and consumes nothing
    guard: Expr | None = None


VAR = "var"
ENZYME = "enzyme"


@dataclass(frozen=True)
class VarDecl:
    """A variable or enzyme with its initial value (an expression over parameters)."""

    name: str
    kind: str  # VAR or ENZYME
    init: Expr
    span: Span
    indices: tuple[Expr, ...] = ()  # of an indexed declaration, until expanded


AUTO = "auto"  # `all` if the membrane declares enzymes, else `random`
RANDOM = "random"  # one program per step, chosen uniformly from a seeded generator
PARALLEL = "parallel"  # all programs every step (a plain membrane only)
# derivation modes of an enzymatic membrane (Vasile, Pavel, Dumitrache and Paun, 2012)
ALL = "all"  # every active program (the default)
SEQUENTIAL = "sequential"  # one active program, uniformly at random
ONE_PARALLEL = "one-parallel"  # a random maximal set of active programs with disjoint reads
PLAIN_MODES = (RANDOM, PARALLEL)
ENZYMATIC_MODES = (ALL, SEQUENTIAL, ONE_PARALLEL)


@dataclass(frozen=True)
class Membrane:
    name: str
    span: Span  # the whole block
    name_span: Span
    mode: str = AUTO
    mode_span: Span = NOWHERE
    decls: tuple[VarDecl, ...] = ()
    programs: tuple[Program, ...] = ()
    children: tuple[Membrane, ...] = ()
    indices: tuple[Expr, ...] = ()  # of an indexed membrane, until expanded
    families: tuple[Family, ...] = ()  # expanded away by penps.frontend.expand
    uses: tuple[Use, ...] = ()  # instances of other systems, expanded by penps.frontend.compose
    #: `zero-reset`: every slot of the membrane but the host's inputs is 0 before each
    #: step's shares are added (TENNCell's zero_reset_mode)
    zero_reset: bool = False


@dataclass(frozen=True)
class Use:
    """``use "FILE" as NAME [mode] { PARAM = expr; ... }``: the system in FILE as a child
    membrane named NAME (indexed inside a family); ``at`` as for :class:`Family`."""

    path: str
    path_span: Span
    name: str
    indices: tuple[Expr, ...]
    name_span: Span
    span: Span
    mode: str = AUTO
    mode_span: Span = NOWHERE
    overrides: tuple[tuple[str, Expr, Span], ...] = ()
    at: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class Family:
    """``for var in lo..hi { body }``: the body once for each whole value lo..hi.

    ``body`` holds the family's declarations, programs, membranes and nested families
    (as a membrane without a name); ``at`` is how many declarations, programs and
    membranes of the enclosing block come before the family, so that the expansion
    keeps the source order.
    """

    var: str
    var_span: Span
    lo: Expr
    hi: Expr
    span: Span  # `for ... {` up to the closing `}`
    body: Membrane
    at: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class HostFamily:
    """``for var in lo..hi { input ...; output ...; }`` inside a host block; ``at`` counts
    the inputs, outputs and restores before it."""

    var: str
    var_span: Span
    lo: Expr
    hi: Expr
    span: Span
    body: Host
    at: tuple[int, int, int] = (0, 0, 0)


@dataclass(frozen=True)
class Param:
    """A named constant that a user may override at load or run time without recompiling."""

    name: str
    value: float
    span: Span


@dataclass(frozen=True)
class InputRange:
    """``input x in [lo, hi]``: the values a host writes to input ``x`` (the range
    analysis, :mod:`penps.ranges`, starts from them; a run does not check them)."""

    name: Name
    lo: float
    hi: float
    span: Span  # from the name to the closing bracket


@dataclass(frozen=True)
class Host:
    """The host interface: what a controller host writes, reads and restores each sample.

    A sample runs ``steps`` steps if ``until`` is None, else steps until ``until`` is
    non-zero (checked after each step), at most ``max_steps``.
    """

    span: Span
    inputs: tuple[Name, ...] = ()
    outputs: tuple[Name, ...] = ()
    restore: tuple[Name, ...] = ()
    steps: int = 1
    until: Expr | None = None
    steps_span: Span = NOWHERE
    families: tuple[HostFamily, ...] = ()  # expanded away by penps.frontend.expand
    ranges: tuple[InputRange, ...] = ()  # the declared ranges of inputs, in source order


@dataclass(frozen=True)
class Comment:
    """A source comment, kept so that converters can carry it over."""

    text: str
    span: Span


@dataclass(frozen=True)
class System:
    """A whole model: parameters, the membrane tree rooted at the skin, the host interface.

    ``layout`` fixes the order of value slots (variables and enzymes) when it is not
    the declaration order of a pre-order walk of the tree (PeP lays variables out in the
    order membrane blocks appear in the file). ``source_format`` is "penps" or "pep".
    """

    name: str
    span: Span
    skin: Membrane
    params: tuple[Param, ...] = ()
    host: Host | None = None
    layout: tuple[str, ...] | None = None
    source_format: str = "penps"
    comments: tuple[Comment, ...] = field(default=(), compare=False)
    #: warnings of the front end (how it read the source); the checker adds its own
    warnings: tuple[Diagnostic, ...] = field(default=(), compare=False)


# ---------------------------------------------------------------- walking


def membranes(system: System) -> list[Membrane]:
    """All membranes in pre-order (skin first, children in declaration order)."""
    out: list[Membrane] = []

    def walk(m: Membrane) -> None:
        out.append(m)
        for c in m.children:
            walk(c)

    walk(system.skin)
    return out


def names_in(expr: Expr) -> list[Name]:
    """Every name an expression reads, in left-to-right order (with repeats)."""
    out: list[Name] = []

    def walk(e: Expr) -> None:
        if isinstance(e, Name):
            out.append(e)
        elif isinstance(e, Unary):
            walk(e.operand)
        elif isinstance(e, Binary):
            walk(e.left)
            walk(e.right)
        elif isinstance(e, Call):
            for a in e.args:
                walk(a)

    walk(expr)
    return out


def renamed(expr: Expr, rename: Callable[[str], str]) -> Expr:
    """The expression with every name ``n`` read as ``rename(n)``."""
    if isinstance(expr, Name):
        return replace(expr, name=rename(expr.name))
    if isinstance(expr, Unary):
        return replace(expr, operand=renamed(expr.operand, rename))
    if isinstance(expr, Binary):
        return replace(expr, left=renamed(expr.left, rename), right=renamed(expr.right, rename))
    if isinstance(expr, Call):
        return replace(expr, args=tuple(renamed(a, rename) for a in expr.args))
    return expr


def program_exprs(p: Program) -> tuple[Expr, ...]:
    """The expressions of a program: its production, then its guard if it has one."""
    return (p.production,) if p.guard is None else (p.production, p.guard)


def calls_in(expr: Expr) -> list[Call]:
    """Every function call of an expression, outer calls before the calls in their arguments."""
    out: list[Call] = []

    def walk(e: Expr) -> None:
        if isinstance(e, Call):
            out.append(e)
            for a in e.args:
                walk(a)
        elif isinstance(e, Unary):
            walk(e.operand)
        elif isinstance(e, Binary):
            walk(e.left)
            walk(e.right)

    walk(expr)
    return out
