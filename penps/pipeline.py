"""The whole pipeline on one screen: parse -> check -> lower -> compile.

:func:`load` reads a ``.penps`` or ``.pep`` file and gives a :class:`Model` (AST, IR and
the diagnostics of the checks); :meth:`Model.compile` turns it into a running
:class:`penps.runtime.System` with the chosen engine.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, overload

from . import ast, ir
from .ast import System as _System  # (a Model's field `ast` hides the module)
from .diagnostics import CompileError, Diagnostic, UsageError
from .engines.engine import Options
from .frontend.front import Front, front, no_cycle_collection
from .frontend.source import FORMATS, format_of, parse, read_source, strip_bom

if TYPE_CHECKING:
    import numpy as np

    from .ensemble import Ensemble
    from .runtime import System

__all__ = [
    "FORMATS", "Front", "Model", "UsageError", "diagnose", "format_of", "front", "load",
    "load_text", "parse", "strip_bom",
]  # fmt: skip


#: A model at least this large (programs + slots) is moved out of the cycle collector's
#: generations once it is built (:func:`_freeze`).
FREEZE_AT = 100_000


def _freeze() -> None:
    """Move every object now alive (a large model's millions of AST and IR nodes among
    them) to the collector's permanent generation, which no collection scans. They came
    to life while the collector was off, so they all sit in its youngest generation: the
    first collections after it is back on would scan them all, then again as they are
    promoted (a 2^16-membrane family: 13 s of a 20 s load, and the numba import after it
    as long again). They have no cycles and are still freed by reference counting."""
    gc.freeze()


def diagnose(
    text: str, filename: str, format: str = "penps"
) -> tuple[ast.System | None, list[Diagnostic]]:
    """Parse, expand and check: the expanded AST (None if it does not parse or expand)
    and every diagnostic, sorted."""
    f = front(text, filename, format)
    return f.expanded, f.diagnostics


@dataclass(frozen=True)
class Model:
    """A parsed, checked and lowered model; :meth:`compile` makes it runnable."""

    ast: ast.System  # with its families expanded
    ir: ir.IRSystem
    diagnostics: tuple[Diagnostic, ...]
    source: str
    filename: str
    params: dict[str, float] = field(default_factory=dict)
    source_ast: _System | None = None  # as written, if it has families (else `ast`)
    fixed: dict[str, float] = field(default_factory=dict)  # parameters the expansion fixed

    @property
    def written(self) -> _System:
        """The AST as written (families folded)."""
        return self.source_ast if self.source_ast is not None else self.ast

    @property
    def warnings(self) -> tuple[Diagnostic, ...]:
        return tuple(d for d in self.diagnostics if not d.is_error)

    @overload
    def compile(
        self,
        engine: str = ...,
        seed: int = ...,
        ieee: bool = ...,
        progress: bool = ...,
        *,
        instances: None = ...,
        params: Mapping[str, float] | None = ...,
        number: str = ...,
        steps: int | None = ...,
    ) -> System: ...

    @overload
    def compile(
        self,
        engine: str = ...,
        seed: int | Sequence[int] | np.ndarray = ...,
        ieee: bool = ...,
        progress: bool = ...,
        *,
        instances: int,
        params: Mapping[str, Any] | None = ...,
        number: str = ...,
        steps: int | None = ...,
    ) -> Ensemble: ...

    def compile(
        self,
        engine: str = "auto",
        seed: Any = 0,
        ieee: bool = False,
        progress: bool = False,
        *,
        instances: int | None = None,
        params: Mapping[str, Any] | None = None,
        number: str = "float",
        steps: int | None = None,
    ) -> System | Ensemble:
        """A runnable system: engine "auto" (the default: "jit" for small models, "array"
        above :data:`penps.engines.registry.AUTO_JIT_MAX_PROGRAMS` programs), "jit" (straight-line
        numba code), "array" (kernels compiled once, :mod:`penps.engines.tape`) or "interp" (the
        reference interpreter). ``progress``: a line on stderr during a long cold compile.
        ``params`` overrides parameter values (on those given to :func:`load`).

        ``instances=N``: an :class:`penps.ensemble.Ensemble` of N instances instead, run in
        parallel; a parameter may then be a scalar or N values, and ``seed`` a seed S
        (instance i gets S + i) or N seeds.

        ``number``: ``"float"`` (IEEE doubles) or ``"fixed:W.F"``, exact W-bit fixed point with
        F fraction bits (docs/semantics.md, "Fixed point"), for one system or an ensemble.

        ``steps``: how many steps the run will take, if known (one system): where auto would
        pick the array engine while its kernels are not compiled yet (a fresh install) and
        the reference interpreter would finish sooner, auto picks the interpreter and has the
        kernels compiled in the background (:func:`penps.engines.registry.choose_engine`)."""
        options = Options(engine, seed, ieee, progress, instances, number, steps)
        if instances is not None:
            from .ensemble import Ensemble

            extra = _check_params(self.ir, params, per_instance=True)
            return Ensemble.of(self.ir, options, {**self.params, **extra})
        from .runtime import System

        return System.of(self.ir, options, {**self.params, **_check_params(self.ir, params)})


def _ndim(value: Any) -> int:
    import numpy

    return int(numpy.ndim(value))


def _check_params(
    system: ir.IRSystem, params: Mapping[str, Any] | None, per_instance: bool = False
) -> dict[str, Any]:
    """``params`` with its names checked and its values as floats (``per_instance``: an
    array of values, one per instance, is kept as it is for the ensemble to check)."""
    out: dict[str, Any] = {}
    known = {p.name for p in system.params}
    slots = {s.name for s in system.slots}
    for name, value in (params or {}).items():
        if name not in known:
            listing = ", ".join(p.name for p in system.params) or "none"
            what = "a variable, not a parameter" if name in slots else "not a parameter"
            raise UsageError(f"`{name}` is {what} of {system.name} (parameters: {listing})")
        out[name] = value if per_instance and _ndim(value) != 0 else _number(name, value)
    return out


def _number(name: str, value: Any) -> float:
    """A parameter's value as a float (or one line saying it is not a number)."""
    if isinstance(value, float):
        return value
    try:
        return float(value)
    except (TypeError, ValueError):
        raise UsageError(f"parameter `{name}`: {value!r} is not a number") from None


def load_text(
    text: str,
    filename: str = "<string>",
    params: dict[str, float] | None = None,
    format: str = "penps",
) -> Model:
    """Parse, check and lower source text; raises CompileError with every error found."""
    from .frontend.lower import lower

    text = strip_bom(text)
    values = {name: _number(name, value) for name, value in (params or {}).items()}
    f = front(text, filename, format, values)
    errors = [d for d in f.diagnostics if d.is_error]
    if f.expanded is None or errors:
        raise CompileError(errors or f.diagnostics, {**f.sources, filename: text})
    system = f.expanded
    with no_cycle_collection():
        irs = lower(system, text, filename)
        if len(irs.programs) + len(irs.slots) >= FREEZE_AT:
            _freeze()
    rest = {k: v for k, v in values.items() if k not in f.fixed}
    return Model(
        system,
        irs,
        tuple(f.diagnostics),
        text,
        filename,
        _check_params(irs, rest),
        source_ast=f.source if f.source is not system else None,
        fixed=f.fixed,
    )


def load(
    path: str | os.PathLike[str],
    params: dict[str, float] | None = None,
    format: str | None = None,
) -> Model:
    """Load a model file (.penps or .pep, or ``format``); OSError if it cannot be read."""
    fmt = format_of(path, format)
    return load_text(read_source(path), os.fspath(path), params, fmt)
