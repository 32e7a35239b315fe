"""Composition: a system used as a membrane of another (``use "FILE" as NAME { ... }``).

``use "pidmc.penps" as ctl[i] { K = 0.02; }`` (inside a membrane, usually inside a family)
places a copy of the system defined in ``pidmc.penps`` (a path relative to the using
file; ``.penps`` or ``.pep``) as a child membrane named ``ctl[3]``: its skin becomes that
membrane, its inner membranes ``ctl[3].NAME``, its variables and enzymes ``ctl[3].NAME``.
Its parameters are set at compile time, each to its override in the block (a
compile-time expression: numbers, loop variables, parameters of the using system) or
its default, and written into its expressions as numbers.

Locality is kept by construction: an instance's programs read and write only its own
names, and no program of the using system can name them; an instance talks to the
outside only through its host interface. The using system's host interface lists its
own names, then each instance's inputs, outputs and restores in instance order; an
instance's ``run`` line becomes the system's when the system has none (every instance
must then run the same way: E0611); with ``run until C max K`` the instances run in
lockstep and a sample stops after the first step at whose end every instance's
condition holds, so instances whose steps per sample are fixed (PIDMC: 4) sample
exactly as they would alone.

Codes: E0608 a used file that cannot be read or has errors; E0609 a file that uses
itself (directly or through others); E0610 an override of a parameter the used system
does not have; E0611 instances whose ``run`` lines differ.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span, error
from .source import format_of, parse, read_source

__all__ = ["Instance", "instantiate", "merge_hosts"]


class Expanded(Protocol):
    """What expanding a used system gives (:class:`penps.frontend.expand.Expansion`)."""

    @property
    def system(self) -> ast.System: ...
    @property
    def diagnostics(self) -> tuple[Diagnostic, ...]: ...
    @property
    def sources(self) -> dict[str, str]: ...


#: How a used system is expanded: :func:`penps.frontend.expand.expand`, which calls
#: :func:`instantiate` and hands itself over (so that this module need not import it).
Expand = Callable[..., Expanded]


@dataclass(frozen=True)
class Instance:
    """A used system, renamed for its place: its skin as a membrane, its host interface,
    and the diagnostics and source texts of its file."""

    membrane: ast.Membrane | None
    host: ast.Host | None
    diagnostics: tuple[Diagnostic, ...]
    sources: dict[str, str]


def _resolve(use: ast.Use) -> str:
    base = os.path.dirname(use.span.file) if use.span.file not in ("", "<string>") else "."
    return os.path.normpath(os.path.join(base, use.path))


@functools.lru_cache(maxsize=64)
def _parse_at(path: str, mtime_ns: int, size: int) -> tuple[str, ast.System]:
    text = read_source(path)
    return text, parse(text, path, format_of(path))


def parsed(path: str) -> tuple[str, ast.System]:
    """The text and syntax tree of the used file at ``path``, parsed once while it is
    unchanged (a family of 1000 uses of one file reads and parses it once). OSError,
    UnicodeDecodeError, ValueError or CompileError as :func:`penps.pipeline.parse`."""
    st = os.stat(path)
    return _parse_at(path, st.st_mtime_ns, st.st_size)


def instantiate(
    use: ast.Use,
    name: str,
    overrides: dict[str, float],
    using: tuple[str, ...],
    at: Callable[[Span], Span],
    expand: Expand,
    limit: int,
    shared: dict[Any, Any] | None = None,
) -> Instance:
    """The system ``use`` names, expanded (by ``expand``) with ``overrides`` and renamed
    ``name`` (its membranes ``name.m``, its variables and enzymes ``name.x``); ``using``
    holds the files being expanded (to refuse a cycle), ``at`` gives a span of the using
    file its context. Its expansion gets at most ``limit`` items, and is computed once per
    file and overrides for all the instances of one expansion (``shared``).
    """
    here = at(use.path_span)
    path = _resolve(use)
    if os.path.abspath(path) in using:
        chain = " -> ".join(os.path.basename(p) for p in (*using, path))
        d = error("E0609", f"`{use.path}` uses itself ({chain})", here)
        return Instance(None, None, (d,), {})
    try:
        text, system = parsed(path)
    except (OSError, UnicodeDecodeError, ValueError) as e:
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        return Instance(
            None, None, (error("E0608", f"cannot read `{use.path}`: {reason}", here),), {}
        )
    except CompileError as e:
        note = error("E0608", f"`{use.path}` has errors (shown with it)", here)
        return Instance(None, None, (*e.diagnostics, note), dict(e.sources))
    known = {p.name for p in system.params}
    bad = [
        error(
            "E0610",
            f"`{use.path}` has no parameter `{k}`",
            at(span),
            "its parameters: " + (", ".join(sorted(known)) or "none"),
        )
        for k, _, span in use.overrides
        if k not in known
    ]
    if bad:
        return Instance(None, None, tuple(bad), {path: text})
    shared = {} if shared is None else shared
    key = ("expansion", os.path.abspath(path), tuple(sorted(overrides.items())), using)
    ex = shared.get(key)
    if ex is None:
        ex = expand(system, overrides, limit, (*using, os.path.abspath(path)), shared)
        if not any(d.is_error for d in ex.diagnostics):
            shared[key] = ex
    if any(d.is_error for d in ex.diagnostics):
        note = error("E0608", f"`{use.path}` has errors (shown with it)", here)
        return Instance(None, None, (*ex.diagnostics, note), {path: text, **ex.sources})
    values = {p.name: overrides.get(p.name, p.value) for p in ex.system.params}
    context = f"instance `{name}` of `{use.path}` (used at {here.line}:{here.col})"
    if here.context:
        context += f", {here.context}"
    membrane, host = _renamed(ex.system, name, values, context, use.mode, at(use.mode_span))
    return Instance(membrane, host, ex.diagnostics, {path: text, **ex.sources})


def _renamed(
    system: ast.System,
    prefix: str,
    values: dict[str, float],
    context: str,
    mode: str,
    mode_span: Span,
) -> tuple[ast.Membrane, ast.Host | None]:
    """The system's skin named ``prefix`` and everything in it prefixed, parameters
    written as numbers, every span given ``context``."""

    def sp(s: Span) -> Span:
        return Span(s.file, s.line, s.col, s.end_line, s.end_col, context) if s.line > 0 else s

    def slot(n: str) -> str:
        return f"{prefix}.{n}"

    def expr(e: ast.Expr) -> ast.Expr:
        if isinstance(e, ast.Num):
            return ast.Num(sp(e.span), e.value)
        if isinstance(e, ast.Name):
            if e.name in values:
                return ast.Num(sp(e.span), float(values[e.name]))
            return ast.Name(sp(e.span), slot(e.name))
        if isinstance(e, ast.Unary):
            return ast.Unary(sp(e.span), e.op, expr(e.operand))
        if isinstance(e, ast.Binary):
            return ast.Binary(sp(e.span), e.op, expr(e.left), expr(e.right))
        if isinstance(e, ast.Call):
            args = tuple(expr(a) for a in e.args)
            return ast.Call(sp(e.span), e.func, args, func_span=sp(e.func_span))
        raise TypeError(f"not an expression: {e!r}")

    def name(n: ast.Name) -> ast.Name:
        return ast.Name(sp(n.span), slot(n.name))

    def membrane(m: ast.Membrane, top: bool) -> ast.Membrane:
        return ast.Membrane(
            name=prefix if top else slot(m.name),
            span=sp(m.span),
            name_span=sp(m.name_span),
            mode=mode if top and mode != ast.AUTO else m.mode,
            mode_span=mode_span if top and mode != ast.AUTO else sp(m.mode_span),
            decls=tuple(
                ast.VarDecl(slot(d.name), d.kind, expr(d.init), sp(d.span)) for d in m.decls
            ),
            programs=tuple(
                ast.Program(
                    expr(p.production),
                    tuple(
                        dataclasses.replace(
                            t,
                            name=slot(t.name),
                            span=sp(t.span),
                            name_span=sp(t.name_span),
                            coef_span=sp(t.coef_span),
                        )
                        for t in p.targets
                    ),
                    sp(p.span),
                    name(p.enzyme) if p.enzyme is not None else None,
                    p.nonlocal_,
                    expr(p.guard) if p.guard is not None else None,
                )
                for p in m.programs
            ),
            children=tuple(membrane(c, False) for c in m.children),
            zero_reset=m.zero_reset,
        )

    h = system.host
    host = None
    if h is not None:
        host = ast.Host(
            span=sp(h.span),
            inputs=tuple(name(n) for n in h.inputs),
            outputs=tuple(name(n) for n in h.outputs),
            restore=tuple(name(n) for n in h.restore),
            steps=h.steps,
            until=expr(h.until) if h.until is not None else None,
            steps_span=sp(h.steps_span),
            ranges=tuple(ast.InputRange(name(r.name), r.lo, r.hi, sp(r.span)) for r in h.ranges),
        )
    return membrane(system.skin, True), host


def merge_hosts(
    own: ast.Host | None, instances: list[tuple[ast.Use, str, ast.Host]], span: Span
) -> tuple[ast.Host | None, list[Diagnostic]]:
    """The host interface of a system with instances: its own names, then each
    instance's; its own ``run`` line, or the instances' (which must agree: E0611)."""
    hosts = [h for _, _, h in instances]
    if not hosts:
        return own, []
    inputs = list(own.inputs if own else ()) + [n for h in hosts for n in h.inputs]
    outputs = list(own.outputs if own else ()) + [n for h in hosts for n in h.outputs]
    restore = list(own.restore if own else ()) + [n for h in hosts for n in h.restore]
    ranges = list(own.ranges if own else ()) + [r for h in hosts for r in h.ranges]
    explicit = own is not None and (own.steps_span.line > 0 or own.until is not None)
    diags: list[Diagnostic] = []
    if explicit:
        assert own is not None
        steps, until, steps_span = own.steps, own.until, own.steps_span
    else:
        first_use, first_name, first = instances[0]
        shape = (first.steps, first.until is None)
        for use, nm, h in instances[1:]:
            if (h.steps, h.until is None) != shape:
                diags.append(
                    error(
                        "E0611",
                        f"instance `{nm}` runs differently from `{first_name}`",
                        use.span,
                        f"`{first_name}`: {_run_text(first)}; `{nm}`: {_run_text(h)}",
                        "give the system its own `run` line in a host block",
                    )
                )
                break
        steps, steps_span = first.steps, first.steps_span
        until = None
        conds = [h.until for h in hosts if h.until is not None]
        if len(conds) == 1:
            until = conds[0]
        elif conds:
            # every instance's condition at once: min over (C != 0) is 1 only then
            tests = tuple(ast.Binary(c.span, "!=", c, ast.Num(c.span, 0.0)) for c in conds)
            until = ast.Call(conds[0].span, "min", tests, func_span=conds[0].span)
    return (
        ast.Host(
            span=own.span if own is not None else span,
            inputs=tuple(inputs),
            outputs=tuple(outputs),
            restore=tuple(restore),
            steps=steps,
            until=until,
            steps_span=steps_span,
            ranges=tuple(ranges),
        ),
        diags,
    )


def _run_text(h: ast.Host) -> str:
    return f"run {h.steps}" if h.until is None else f"run until ... max {h.steps}"
