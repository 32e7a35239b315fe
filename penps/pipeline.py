"""The whole pipeline on one screen: parse -> check -> lower -> compile.

:func:`load` reads a ``.penps`` or ``.pep`` file and gives a :class:`Model` (AST, IR and
the diagnostics of the checks); :meth:`Model.compile` turns it into a running
:class:`penps.runtime.System` with the chosen engine.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, overload

from . import ast, ir
from .ast import System as _System  # (a Model's field `ast` hides the module)
from .diagnostics import CompileError, Diagnostic, sort_key
from .frontend.source import read_source

if TYPE_CHECKING:
    import numpy as np

    from .ensemble import Ensemble
    from .runtime import System

FORMATS = ("penps", "pep", "yaml")  # yaml: a TENNCell model (penps.frontend.tenncell)


class UsageError(ValueError):
    """A request that cannot be met (unknown format, unknown parameter, ...): one line."""


def format_of(path: str | os.PathLike[str], format: str | None = None) -> str:
    """The input format: explicit, or from the file extension (.penps / .pep / .yaml)."""
    if format is not None:
        if format not in FORMATS:
            raise UsageError(f"unknown format `{format}` (choose from {', '.join(FORMATS)})")
        return format
    ext = Path(path).suffix.lower()
    if ext == ".pep":
        return "pep"
    if ext == ".penps":
        return "penps"
    if ext in (".yaml", ".yml"):
        return "yaml"
    raise UsageError(
        f"{os.fspath(path)}: cannot tell the format from the extension `{ext or '(none)'}`; "
        "use .penps, .pep or .yaml, or pass --format"
    )


def strip_bom(text: str) -> str:
    """``text`` without a leading byte-order mark (columns then count as an editor shows)."""
    return text[1:] if text.startswith("\ufeff") else text


def parse(text: str, filename: str, format: str = "penps") -> ast.System:
    """Parse source text of the given format to an AST (raises CompileError). A leading
    UTF-8 byte-order mark (U+FEFF, which some editors write) is skipped."""
    text = strip_bom(text)
    if format == "pep":
        from .frontend import pep

        return pep.parse(text, filename)
    if format == "penps":
        from .frontend import syntax

        return syntax.parse(text, filename)
    if format == "yaml":
        from .frontend import tenncell

        return tenncell.parse(text, filename)
    raise UsageError(f"unknown format `{format}` (choose from {', '.join(FORMATS)})")


@dataclass(frozen=True)
class Front:
    """What the front end makes of a source: the AST as written, the AST with its
    families expanded (the same object when it has none; None if it does not parse or
    expand), the parameters the expansion fixed, and every diagnostic, sorted."""

    source: ast.System | None
    expanded: ast.System | None
    fixed: dict[str, float]
    diagnostics: list[Diagnostic]
    sources: dict[str, str] = field(default_factory=dict)  # of the files it uses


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


@contextmanager
def _no_cycle_collection() -> Iterator[None]:
    """The front end builds hundreds of thousands of small objects and no reference cycles;
    Python's cycle collector would scan them again and again as they pile up (a 40 000
    program model: a third of the front end's time; a 2^16-membrane family's expansion
    most of it). They are freed by reference counting."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def front(
    text: str, filename: str, format: str = "penps", params: dict[str, float] | None = None
) -> Front:
    """Parse, expand the families (with ``params`` overriding parameter values), check."""
    with _no_cycle_collection():
        return _front(text, filename, format, params)


def _front(text: str, filename: str, format: str, params: dict[str, float] | None) -> Front:
    from .frontend.check import check as run_checks
    from .frontend.expand import expand, fold_instances

    try:
        system = parse(text, filename, format)
    except CompileError as e:
        return Front(None, None, {}, sorted(e.diagnostics, key=sort_key))
    ex = expand(system, params)
    if any(d.is_error for d in ex.diagnostics):
        return Front(system, None, ex.fixed, sorted(ex.diagnostics, key=sort_key), ex.sources)
    diags = [*system.warnings, *ex.diagnostics, *run_checks(ex.system)]
    if ex.expanded:
        diags = fold_instances(sorted(diags, key=sort_key))
    return Front(system, ex.system, ex.fixed, sorted(diags, key=sort_key), ex.sources)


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
    ) -> System | Ensemble:
        """A runnable system: engine "auto" (the default: "jit" for small models, "array"
        above :data:`penps.runtime.AUTO_JIT_MAX_PROGRAMS` programs), "jit" (straight-line
        numba code), "array" (kernels compiled once, :mod:`penps.engines.tape`) or "interp" (the
        reference interpreter). ``progress``: a line on stderr during a long cold compile.
        ``params`` overrides parameter values (on those given to :func:`load`).

        ``instances=N``: an :class:`penps.ensemble.Ensemble` of N instances instead, run in
        parallel; a parameter may then be a scalar or N values, and ``seed`` a seed S
        (instance i gets S + i) or N seeds."""
        values = {**self.params, **_check_params(self.ir, params, per_instance=True)}
        if instances is not None:
            from .ensemble import Ensemble

            return Ensemble(self.ir, instances, engine, seed, ieee, values, progress)
        from .runtime import System

        scalars = {k: float(v) for k, v in values.items()}
        return System(self.ir, engine=engine, seed=seed, ieee=ieee, params=scalars,
                      progress=progress)  # fmt: skip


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
        if per_instance and _ndim(value) != 0:
            out[name] = value
            continue
        try:
            out[name] = float(value)
        except (TypeError, ValueError):
            raise UsageError(f"parameter `{name}`: {value!r} is not a number") from None
    return out


def load_text(
    text: str,
    filename: str = "<string>",
    params: dict[str, float] | None = None,
    format: str = "penps",
) -> Model:
    """Parse, check and lower source text; raises CompileError with every error found."""
    from .frontend.lower import lower

    text = strip_bom(text)
    for name, value in (params or {}).items():
        try:
            float(value)
        except (TypeError, ValueError):
            raise UsageError(f"parameter `{name}`: {value!r} is not a number") from None
    f = front(text, filename, format, {k: float(v) for k, v in (params or {}).items()})
    errors = [d for d in f.diagnostics if d.is_error]
    if f.expanded is None or errors:
        raise CompileError(errors or f.diagnostics, {**f.sources, filename: text})
    system = f.expanded
    with _no_cycle_collection():
        irs = lower(system, text, filename)
        if len(irs.programs) + len(irs.slots) >= FREEZE_AT:
            _freeze()
    rest = {k: v for k, v in (params or {}).items() if k not in f.fixed}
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
    text = read_source(path)  # utf-8-sig: a leading BOM is skipped
    return load_text(text, os.fspath(path), params, fmt)
