"""What the code generators share: an emitter that owns indentation, and the expression writer.

:class:`Emitter` holds the lines of a piece of generated code and the current indentation;
``with out.block("if x:"):`` writes the header and indents what the body writes (a C block
passes its closing brace too). :class:`ExprWriter` writes one IR expression as straight-line
code: temporaries, then the value, with the checks of the checked arithmetic in the
interpreter's evaluation order (operands left to right, then the operation's own check, the
finiteness of the value last). What differs between targets is a :class:`Syntax` (how a
temporary, a comparison, a power, a select are written) and what a check becomes: the numba
back end (:mod:`penps.codegen.python`) collects the checks as branch-free conditions and folds them
into one test; the C back end (:mod:`penps.codegen.c`) writes each as an early exit.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass

from .. import ir
from ..frontend.lower import expr_text
from ..functions import FUNCTIONS, Code, Function
from ..kernel import DIVISION_KIND, DOMAIN_KIND, NONFINITE_KIND


def program_text(system: ir.IRSystem, p: ir.IRProgram) -> tuple[str, str]:
    """What the generated code says of a program in a comment: where it is written
    (``m1 program 2 at file:3:5``) and the program itself, as the model writes it."""
    gate = " ->" if p.enzyme is None else f" [{system.slots[p.enzyme].name} ->]"
    rep = " + ".join(f"{w!r}|{system.slots[t].name}" for t, w in p.repartition)
    return f"{p.label} at {p.span}", f"{expr_text(p.production, system)}{gate} {rep}"


class Emitter:
    """Lines of generated code and the indentation they are written at."""

    def __init__(self, depth: int = 0, unit: str = "    "):
        self.lines: list[str] = []
        self.depth = depth
        self.unit = unit

    def __call__(self, *texts: str) -> None:
        """Write each text at the current indentation, each of its lines (an empty text: a
        blank line)."""
        for text in texts:
            for line in text.split("\n"):
                self.lines.append(self.unit * self.depth + line if line else "")

    @contextmanager
    def block(self, header: str | None = None, close: str | None = None) -> Iterator[Emitter]:
        """``header`` at this indentation, the body one level deeper, then ``close``."""
        if header is not None:
            self(header)
        self.depth += 1
        try:
            yield self
        finally:
            self.depth -= 1
        if close is not None:
            self(close)

    def child(self) -> Emitter:
        """An empty emitter at this indentation (for lines written before their place in the
        output is known; :meth:`extend` puts them in)."""
        return Emitter(self.depth, self.unit)

    def extend(self, lines: Iterable[str]) -> None:
        """Lines already indented (another emitter's, or a fixed piece of text)."""
        self.lines.extend(lines)

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


@dataclass(frozen=True)
class Syntax:
    """How a target writes the pieces of an expression (templates over ``{a}``, ``{b}``,
    ``{x}``, ``{c}``, ``{op}``, ``{name}``, ``{value}``)."""

    literal: Callable[[float], str]
    code: Callable[[Function], Code]  # the function table's form for this target
    temp: str  # a temporary bound once
    assign: str  # a value into a variable declared by the caller
    compare: str  # a comparison as the double 1.0 or 0.0
    power: str
    both: str  # the conjunction of two conditions
    floor: str
    select: str  # {a} if {c} else {b}
    nonfinite: str  # {x} is inf or nan
    #: operands of ``/``, ``^`` and of functions with a domain always go into temporaries
    #: (numba: only where a check reads them, as each local costs compile time)
    eager_temps: bool = False
    #: the base of a power of two constant operands, written so that the target's compiler
    #: cannot fold the power with its own rules (CPython folds ``(-1.5) ** 0.5`` into a
    #: complex number where the language gives nan); None: the target folds nothing
    unfolded: str | None = None


_ATOM = re.compile(r"[A-Za-z_][A-Za-z0-9_]*|[0-9.e+\-]+")


def _constant(e: ir.IExpr) -> bool:
    """Whether ``e`` is written with numbers and operators alone (no slot, parameter or call)."""
    if isinstance(e, ir.Const):
        return True
    if isinstance(e, ir.Neg):
        return _constant(e.operand)
    if isinstance(e, ir.Bin):
        return _constant(e.left) and _constant(e.right)
    return False


class ExprWriter(ABC):
    """Straight-line code for expressions, written to ``out``; ``slot(i)`` and ``param(i)``
    are the texts reading slot i and parameter i, ``fresh()`` names a new temporary.
    Subclasses say what a check becomes (:meth:`on_check`)."""

    def __init__(
        self,
        syntax: Syntax,
        out: Emitter,
        checked: bool,
        fresh: Callable[[], str],
        slot: Callable[[int], str],
        param: Callable[[int], str],
    ):
        self.syntax = syntax
        self.out = out
        self.checked = checked
        self.fresh = fresh
        self.slot = slot
        self.param = param

    @abstractmethod
    def on_check(self, condition: str, kind: int) -> None:
        """Write what a failed ``condition`` of error ``kind`` does in this target."""

    def check(self, condition: str, kind: int) -> None:
        if self.checked:
            self.on_check(condition, kind)

    def temp(self, value: str) -> str:
        name = self.fresh()
        self.out(self.syntax.temp.format(name=name, value=value))
        return name

    def atom(self, value: str) -> str:
        """``value`` itself if it is a plain name or number (and the target keeps those
        inline), else a temporary holding it."""
        if not self.syntax.eager_temps and _ATOM.fullmatch(value):
            return value
        return self.temp(value)

    def value(self, e: ir.IExpr, target: str) -> None:
        """``target = e`` with its checks; the finiteness of the value is the last check, as
        in the interpreter (``x - x`` is 0.0 for a finite x and nan for inf or nan)."""
        self.out(self.syntax.assign.format(name=target, value=self.expr(e)))
        self.check(self.syntax.nonfinite.format(x=target), NONFINITE_KIND)

    def expr(self, e: ir.IExpr) -> str:
        """Write the statements an expression needs; return its value as an expression."""
        if isinstance(e, ir.Const):
            return self.syntax.literal(e.value)
        if isinstance(e, ir.Ref):
            return self.slot(e.slot)
        if isinstance(e, ir.ParamRef):
            return self.param(e.index)
        if isinstance(e, ir.Neg):
            return f"(-{self.expr(e.operand)})"
        if isinstance(e, ir.Bin):
            return self._binary(e)
        if isinstance(e, ir.Fn):
            return self._call(e)
        raise TypeError(f"not an IR expression: {e!r}")

    def operand(self, e: ir.IExpr) -> str:
        """An operand of a function call or a power, as :meth:`expr` (a target may hide the
        value of a constant one from its compiler, which could otherwise fold the call)."""
        return self.expr(e)

    def _binary(self, e: ir.Bin) -> str:
        syn = self.syntax
        op = e.op
        value = self.operand if op == "^" else self.expr
        a = value(e.left)
        b = value(e.right)
        if op in ("+", "-", "*"):
            return f"({a} {op} {b})"
        if op in ("<", "<=", ">", ">=", "==", "!="):
            return syn.compare.format(a=a, op=op, b=b)
        if op not in ("/", "^"):
            raise ValueError(f"unknown operator {op!r}")
        if self.checked or syn.eager_temps:
            a, b = self.temp(a), self.temp(b)
        elif op == "^" and syn.unfolded and _constant(e.left) and _constant(e.right):
            a = syn.unfolded.format(x=a)
        if op == "/":
            self.check(f"{b} == 0.0", DIVISION_KIND)
            return f"({a} / {b})"
        self.check(syn.both.format(a=f"{a} == 0.0", b=f"{b} < 0.0"), DIVISION_KIND)
        not_integer = f"{b} != {syn.floor.format(x=b)}"
        self.check(syn.both.format(a=f"{a} < 0.0", b=not_integer), DOMAIN_KIND)
        return syn.power.format(a=a, b=b)

    def _call(self, e: ir.Fn) -> str:
        f = FUNCTIONS.get(e.func)
        if f is None:
            raise ValueError(f"unknown function {e.func!r}")
        code = self.syntax.code(f)
        args = [self.expr(a) if code.fold else self.operand(a) for a in e.args]
        if not f.accepts(len(args)):
            raise ValueError(f"{e.func} takes {f.arity_text()}, got {len(args)}")
        if code.fold:
            # a left fold keeping the first of equals (a later nan never wins, a first nan
            # stays), exactly as penps.functions; one select per argument, no branch
            acc = self.atom(args[0])
            for a in args[1:]:
                v = self.atom(a)
                acc = self.temp(self.syntax.select.format(c=f"{v} {code.fold} {acc}", a=v, b=acc))
            return acc
        if not code.reads_operand():
            return code.value.format(*args)
        operand = code.operand.format(*args)
        inline = not code.temp and not (code.error and self.checked)
        if inline and not self.syntax.eager_temps:
            return code.value.format(t=operand)
        t = self.temp(operand)
        if code.error:
            self.check(code.error.format(t=t), DOMAIN_KIND)
        return code.value.format(t=t)


def pairwise(terms: Sequence[str], op: str) -> str:
    """``terms`` joined by the operator ``op`` pairwise, in parentheses: a short chain of
    dependent operations (compilers keep the order of floating-point operations)."""
    if len(terms) == 1:
        return terms[0]
    half = len(terms) // 2
    return f"({pairwise(terms[:half], op)} {op} {pairwise(terms[half:], op)})"


def njit_decorator(sig: str | None = None, wrapper: bool = True) -> str:
    """The ``@numba.njit`` line of a generated kernel (``sig`` None: typed at its call, from
    a kernel). No reference counting (``_nrt=False``): the kernels allocate nothing and only
    borrow the arrays they are given, and the incref/decref pairs numba would put around a
    large function cost ~20 ns per call; a helper called only from kernels needs no Python
    wrapper (``wrapper=False``: less to compile)."""
    extra = "" if wrapper else ", no_cpython_wrapper=True"
    sig = "" if sig is None else f"{sig}, "
    return f'@numba.njit({sig}cache=True, error_model="numpy", nogil=True, _nrt=False{extra})'
