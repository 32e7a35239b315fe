"""The front end on one path: parse, expand the families, check.

:func:`front` takes source text, :func:`analyse` a parsed system; both give a
:class:`Front`. :func:`check` is the diagnostics of any system, families and all (the
checks of :mod:`penps.frontend.check` see a system whose families are expanded).
"""

from __future__ import annotations

import gc
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

from .. import ast
from ..diagnostics import CompileError, Diagnostic, sort_key
from .check import check as check_expanded
from .expand import expand, fold_instances
from .source import parse

__all__ = ["Front", "analyse", "check", "front", "no_cycle_collection"]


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


@contextmanager
def no_cycle_collection() -> Iterator[None]:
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
    with no_cycle_collection():
        try:
            system = parse(text, filename, format)
        except CompileError as e:
            return Front(None, None, {}, sorted(e.diagnostics, key=sort_key))
        return analyse(system, params, system.warnings)


def analyse(
    system: ast.System,
    params: dict[str, float] | None = None,
    warnings: Sequence[Diagnostic] = (),
) -> Front:
    """Expand the families of ``system`` (with ``params`` overriding parameter values) and
    check the expansion; ``warnings`` (the parser's) join the diagnostics."""
    ex = expand(system, params)
    if any(d.is_error for d in ex.diagnostics):
        return Front(system, None, ex.fixed, sorted(ex.diagnostics, key=sort_key), ex.sources)
    diags = [*warnings, *ex.diagnostics, *check_expanded(ex.system)]
    if ex.expanded:
        diags = fold_instances(sorted(diags, key=sort_key))
    return Front(system, ex.system, ex.fixed, sorted(diags, key=sort_key), ex.sources)


def check(system: ast.System) -> list[Diagnostic]:
    """Every error and warning of ``system``, sorted by place (file, line, column, code);
    a system with indexed families is expanded first (default parameter values)."""
    return analyse(system).diagnostics
