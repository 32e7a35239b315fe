"""The language features of ``penps lsp``, over an :class:`~penps.lsp.index.Index`.

Positions: the protocol counts lines from 0 and characters in UTF-16 code units; the AST
counts lines and columns from 1, in characters (:func:`to_ast`, :func:`to_lsp`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from typing import TYPE_CHECKING

from lsprotocol import types as T
from pygls.exceptions import JsonRpcInvalidRequest

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span
from ..frontend.printer import penps_expr, penps_number
from ..frontend.syntax import KEYWORDS
from ..functions import FUNCTIONS
from .index import (
    CALL,
    DECL,
    ENZYME,
    INSTANCE,
    LOOP,
    MEMBRANE,
    OVERRIDE,
    PARAM,
    PATH,
    VAR,
    Index,
    Occurrence,
    Symbol,
    name_span,
    resolve_use,
)

if TYPE_CHECKING:
    from .server import Doc, PenpsServer

#: At most this many programs are listed in a hover (the rest are counted).
HOVER_PROGRAMS = 8


# ---------------------------------------------------------------- positions


def _units(s: str) -> int:
    """UTF-16 code units of ``s``."""
    return len(s) + sum(1 for ch in s if ord(ch) > 0xFFFF)


def to_ast(lines: Sequence[str], pos: T.Position) -> tuple[int, int]:
    """(line, col), 1-based characters, of a protocol position."""
    line = pos.line + 1
    if pos.line >= len(lines):
        return line, pos.character + 1
    text = lines[pos.line]
    if text.isascii():
        return line, pos.character + 1
    units = 0
    for i, ch in enumerate(text):
        if units >= pos.character:
            return line, i + 1
        units += 2 if ord(ch) > 0xFFFF else 1
    return line, len(text) + 1


def to_lsp(lines: Sequence[str], line: int, col: int) -> T.Position:
    if line <= 0:
        return T.Position(0, 0)
    text = lines[line - 1] if line - 1 < len(lines) else ""
    if text.isascii():
        return T.Position(line - 1, max(0, col - 1))
    return T.Position(line - 1, _units(text[: max(0, col - 1)]))


def span_range(lines: Sequence[str], s: Span) -> T.Range:
    return T.Range(to_lsp(lines, s.line, s.col), to_lsp(lines, s.end_line, s.end_col))


def occ_range(lines: Sequence[str], o: Occurrence) -> T.Range:
    return T.Range(to_lsp(lines, o.line, o.col), to_lsp(lines, o.line, o.end_col))


def path_to_uri(path: str) -> str:
    from pathlib import Path

    return Path(os.path.abspath(path)).as_uri()


# ---------------------------------------------------------------- diagnostics


def lsp_diagnostic(d: Diagnostic, doc: Doc, lines: Sequence[str]) -> T.Diagnostic:
    """A diagnostic of ``penps check`` as the protocol carries it: its code, its message
    with its notes, its place. One in a used file is shown on that `use` of this file."""
    message = d.message
    notes = list(d.notes)
    if d.span.context:
        notes.insert(0, d.span.context)
    here = os.path.normpath(d.span.file) == os.path.normpath(doc.path)
    rng = span_range(lines, d.span) if here else None
    if not here:
        message = f"{d.span.file}:{d.span.line}:{d.span.col}: {message}"
        if doc.index is not None:
            for u in doc.index.uses:
                if resolve_use(u) == os.path.normpath(d.span.file):
                    rng = span_range(lines, u.path_span)
                    break
    if rng is None:
        rng = T.Range(T.Position(0, 0), T.Position(0, 1))
    if notes:
        message += "\n" + "\n".join(f"note: {n}" for n in notes)
    severity = T.DiagnosticSeverity.Error if d.is_error else T.DiagnosticSeverity.Warning
    return T.Diagnostic(range=rng, message=message, severity=severity, code=d.code, source="penps")


# ---------------------------------------------------------------- hover


def _declaration(sym: Symbol, index: Index) -> str:
    name = sym.name
    if sym.kind in (VAR, ENZYME):
        written = index.text_of(sym.written) if sym.written is not None else ""
        return f"{sym.kind} {written or name}"
    if sym.kind == PARAM:
        return f"param {name} = {penps_number(sym.value or 0.0)}"
    if sym.kind == MEMBRANE:
        info = index.membranes.get(name)
        mode = f" {info.mode}" if info is not None and info.mode != ast.AUTO else ""
        return f"membrane {name}{mode}"
    if sym.kind == LOOP and sym.scope is not None:
        return index.text_of(sym.scope).split("{")[0].strip()
    if sym.kind == INSTANCE and sym.use is not None:
        return index.text_of(sym.use.span).split("{")[0].strip().rstrip(";")
    return name


def _programs(title: str, spans: list[Span], index: Index) -> list[str]:
    if not spans:
        return []
    out = [f"{title} ({len(spans)}):"]
    for s in spans[:HOVER_PROGRAMS]:
        out.append(f"- line {s.line}: `{index.text_of(s)}`")
    if len(spans) > HOVER_PROGRAMS:
        out.append(f"- and {len(spans) - HOVER_PROGRAMS} more")
    return out


def describe(sym: Symbol, index: Index) -> str:
    """The markdown of a hover on a declared name."""
    parts = [f"```penps\n{_declaration(sym, index)}\n```"]
    where = []
    if sym.kind in (VAR, ENZYME):
        where.append(f"{'variable' if sym.kind == VAR else 'enzyme'} of membrane `{sym.membrane}`")
    elif sym.kind == PARAM:
        where.append("parameter of the system (overridable: `--set`)")
    elif sym.kind == MEMBRANE:
        info = index.membranes.get(sym.name)
        where.append(f"membrane inside `{sym.membrane}`" if sym.membrane else "the skin membrane")
        if info is not None:
            if info.children:
                where.append("children: " + ", ".join(f"`{c}`" for c in info.children))
            if info.members:
                where.append(f"{len(info.members)} variables and enzymes")
    elif sym.kind == LOOP:
        where.append("loop variable (compile time)")
    elif sym.kind == INSTANCE and sym.use is not None:
        where.append(f"an instance of `{resolve_use(sym.use)}` in membrane `{sym.membrane}`")
    if sym.family:
        where.append(f"in `{sym.family}`")
    if sym.kind in (VAR, ENZYME) and sym.init is not None:
        value = _constant(sym.init, index)
        shown = index.text_of(sym.init.span) or penps_expr(sym.init)
        if value is not None and shown != penps_number(value):
            shown += f" = {penps_number(value)}"
        where.append(f"initial value `{shown}`")
    parts.append("; ".join(where))
    lines = _programs("read by", sym.readers, index) + _programs("written by", sym.writers, index)
    if lines:
        parts.append("\n".join(lines))
    return "\n\n".join(parts)


def _constant(e: ast.Expr, index: Index) -> float | None:
    from ..frontend.check import _const_value  # numbers and parameters folded as the checker does

    values = {p.name: p.value for p in index.system.params}

    def sub(x: ast.Expr) -> ast.Expr:
        if isinstance(x, ast.Name) and not x.indices and x.name in values:
            return ast.Num(x.span, values[x.name])
        if isinstance(x, ast.Unary):
            return ast.Unary(x.span, x.op, sub(x.operand))
        if isinstance(x, ast.Binary):
            return ast.Binary(x.span, x.op, sub(x.left), sub(x.right))
        if isinstance(x, ast.Call):
            return ast.Call(x.span, x.func, tuple(sub(a) for a in x.args), x.func_span)
        return x

    try:
        return _const_value(sub(e))
    except (ArithmeticError, ValueError):
        return None


def describe_function(name: str) -> str:
    f = FUNCTIONS.get(name)
    if f is None:
        return f"`{name}`: not a function of the language"
    if f.max_args is None:
        args = ", ".join(f"x{i + 1}" for i in range(f.min_args)) + ", ..."
    else:
        args = ", ".join(f"x{i + 1}" for i in range(f.max_args))
        if f.max_args != f.min_args:
            args += f" (at least {f.min_args})"
    text = f"```penps\n{name}({args})\n```\n\nfunction, {f.arity_text()}"
    if f.domain:
        text += f"; domain: {f.domain}"
    return text


def hover(ls: PenpsServer, d: Doc, text: str, pos: T.Position) -> T.Hover | None:
    index = d.index
    if index is None:
        return None
    lines = text.splitlines()
    line, col = to_ast(lines, pos)
    occ = index.at(line, col)
    if occ is None:
        return None
    if occ.role == CALL:
        value = describe_function(occ.text)
    elif occ.role == PATH and occ.use is not None:
        value = _describe_use(ls, occ.use)
    elif occ.role == OVERRIDE and occ.use is not None:
        target = _override_target(ls, occ)
        used = resolve_use(occ.use)
        if target is None:
            value = f"`{occ.text}`: no parameter of that name in `{used}`"
        else:
            sym, other = target
            value = describe(sym, other) + f"\n\ndeclared in `{used}`"
    elif occ.symbol is not None:
        value = describe(occ.symbol, index)
    else:
        return None
    return T.Hover(
        contents=T.MarkupContent(kind=T.MarkupKind.Markdown, value=value),
        range=occ_range(lines, occ),
    )


def _describe_use(ls: PenpsServer, use: ast.Use) -> str:
    path = resolve_use(use)
    other = ls.used_index(path)
    if other is None:
        return f"`{path}`: cannot be read or does not parse"
    s = other.system
    params = ", ".join(f"{p.name} = {penps_number(p.value)}" for p in s.params) or "none"
    return f"system `{s.name}` from `{path}`\n\nparameters: {params}"


def _override_target(ls: PenpsServer, occ: Occurrence) -> tuple[Symbol, Index] | None:
    assert occ.use is not None
    other = ls.used_index(resolve_use(occ.use))
    if other is None:
        return None
    sym = other.symbols.get(occ.text)
    return (sym, other) if sym is not None and sym.kind == PARAM else None


# ---------------------------------------------------------------- definition, references


def _loc(path: str, lines: Sequence[str], line: int, col: int, end_col: int) -> T.Location:
    return T.Location(
        uri=path_to_uri(path),
        range=T.Range(to_lsp(lines, line, col), to_lsp(lines, line, end_col)),
    )


def definition(ls: PenpsServer, d: Doc, text: str, pos: T.Position) -> list[T.Location] | None:
    index = d.index
    if index is None:
        return None
    lines = text.splitlines()
    occ = index.at(*to_ast(lines, pos))
    if occ is None:
        return None
    if occ.role == PATH and occ.use is not None:
        path = resolve_use(occ.use)
        other = ls.used_index(path)
        if other is None:
            return [
                T.Location(uri=path_to_uri(path), range=T.Range(T.Position(0, 0), T.Position(0, 0)))
            ]
        s = name_span(other.system.span, "system")
        return [_loc(path, other.lines, s.line, s.col, s.end_col)]
    if occ.role == OVERRIDE:
        target = _override_target(ls, occ)
        if target is None:
            return None
        s = target[0].span
        return [_loc(s.file, target[1].lines, s.line, s.col, s.end_col)]
    sym = occ.symbol
    if sym is None:
        return None
    if sym.kind == INSTANCE and sym.use is not None:  # the system it places
        at = sym.use.path_span
        return definition(ls, d, text, to_lsp(lines, at.line, at.col))
    s = sym.span
    return [_loc(d.path, lines, s.line, s.col, s.end_col)]


def _symbol_at(
    ls: PenpsServer, d: Doc, lines: Sequence[str], pos: T.Position
) -> tuple[Symbol, Index, str] | None:
    """The symbol under the cursor, the index it belongs to and that index's file."""
    index = d.index
    if index is None:
        return None
    occ = index.at(*to_ast(lines, pos))
    if occ is None:
        return None
    if occ.role == OVERRIDE and occ.use is not None:
        target = _override_target(ls, occ)
        if target is None:
            return None
        return target[0], target[1], resolve_use(occ.use)
    if occ.symbol is None:
        return None
    return occ.symbol, index, d.path


def _uses_of_param(
    ls: PenpsServer, path: str, name: str
) -> list[tuple[str, list[str], Occurrence]]:
    """Every override of parameter ``name`` of file ``path`` in the open documents."""
    out = []
    for doc, idx in ls.users_of(os.path.normpath(path)):
        for occs in idx.by_line.values():
            for o in occs:
                if o.role == OVERRIDE and o.text == name and o.use is not None:
                    if resolve_use(o.use) == os.path.normpath(path):
                        out.append((doc.path, idx.lines, o))
    return out


def references(
    ls: PenpsServer, d: Doc, text: str, pos: T.Position, include_declaration: bool
) -> list[T.Location] | None:
    lines = text.splitlines()
    found = _symbol_at(ls, d, lines, pos)
    if found is None:
        return None
    sym, index, path = found
    own_lines = lines if index is d.index else index.lines
    out = [
        _loc(path, own_lines, o.line, o.col, o.end_col)
        for o in sym.refs
        if include_declaration or o.role != DECL
    ]
    if sym.kind == PARAM:
        for other, other_lines, o in _uses_of_param(ls, path, sym.name):
            out.append(_loc(other, other_lines, o.line, o.col, o.end_col))
    return out


# ---------------------------------------------------------------- rename


def prepare_rename(d: Doc, text: str, pos: T.Position) -> T.Range | None:
    index = d.index
    if index is None:
        return None
    lines = text.splitlines()
    occ = index.at(*to_ast(lines, pos))
    if occ is None or occ.symbol is None:
        return None
    return occ_range(lines, occ)


def _taken(sym: Symbol, index: Index, new: str) -> str | None:
    """Why ``new`` cannot be the new name of ``sym``, or None."""
    if sym.kind in (MEMBRANE, INSTANCE):
        if new in index.membranes or any(i.name == new for i in index.instances):
            return f"`{new}` is already a membrane of this system"
        return None
    other = index.symbols.get(new)
    if other is not None:
        return f"`{new}` is already declared at {other.span.line}:{other.span.col} ({other.kind})"
    if new in FUNCTIONS:
        return f"`{new}` is a function of the language"
    scope = sym.scope if sym.kind == LOOP else None
    for lp in index.loops:
        if lp.name != new or lp.scope is None:
            continue
        if scope is None or _overlap(lp.scope, scope):
            return f"`{new}` is a loop variable at {lp.span.line}:{lp.span.col}"
    return None


def _overlap(a: Span, b: Span) -> bool:
    return (a.line, a.col) <= (b.end_line, b.end_col) and (b.line, b.col) <= (a.end_line, a.end_col)


def rename(ls: PenpsServer, d: Doc, text: str, pos: T.Position, new: str) -> T.WorkspaceEdit | None:
    if d.format != "penps":
        raise JsonRpcInvalidRequest("rename works on .penps files (convert a .pep file first)")
    lines = text.splitlines()
    found = _symbol_at(ls, d, lines, pos)
    if found is None:
        raise JsonRpcInvalidRequest("nothing to rename here")
    sym, index, path = found
    if new == sym.name:
        return T.WorkspaceEdit(changes={})
    why = _taken(sym, index, new)
    if why is not None:
        raise JsonRpcInvalidRequest(f"cannot rename `{sym.name}` to `{new}`: {why}")
    own_lines = lines if index is d.index else index.lines
    changes: dict[str, list[T.TextEdit]] = {}
    uri = d.uri if path == d.path else path_to_uri(path)
    for o in sym.refs:
        rng = T.Range(to_lsp(own_lines, o.line, o.col), to_lsp(own_lines, o.line, o.end_col))
        changes.setdefault(uri, []).append(T.TextEdit(range=rng, new_text=new))
    if sym.kind == PARAM:
        for other, other_lines, o in _uses_of_param(ls, path, sym.name):
            other_uri = next(
                (x.uri for x in ls.docs.values() if x.path == other), path_to_uri(other)
            )
            rng = T.Range(
                to_lsp(other_lines, o.line, o.col), to_lsp(other_lines, o.line, o.end_col)
            )
            changes.setdefault(other_uri, []).append(T.TextEdit(range=rng, new_text=new))
    return T.WorkspaceEdit(changes=changes)


# ---------------------------------------------------------------- completion

_STATEMENT_END = re.compile(r"[;{}]")


def _context(before: str) -> str:
    """What the cursor is writing, from the statement's text up to it: "target" (after an
    arrow), "gate" (inside `[ ... ->]`), "init" (a declaration's value), "host" (a host
    list, a `run until` condition), "global" (a `global` program) or "expr" (a production
    function)."""
    stmt = _STATEMENT_END.split(before)[-1]
    words = stmt.split()
    first = words[0] if words else ""
    if first in ("input", "output", "restore", "run"):
        return "host"
    if first in ("var", "enzyme", "param", "for") or "=" in stmt.replace("==", "").replace(
        "<=", ""
    ).replace(">=", "").replace("!=", ""):
        return "init"
    if first == "global":
        return "global"
    if (
        "->" in stmt
        and not stmt.rstrip().endswith("->")
        or stmt.rstrip().endswith("->")
        and "[" not in stmt
    ):
        return "target"
    if re.search(r"(^|[^A-Za-z0-9_])\[[^\]]*$", stmt):
        return "gate"
    return "expr"


def completion(d: Doc, text: str, pos: T.Position) -> T.CompletionList | None:
    index = d.index
    if d.format != "penps":
        return None  # PeP's statements are not the language's: no completion there
    if index is None:
        return T.CompletionList(is_incomplete=False, items=_keywords())
    lines = text.splitlines()
    line, col = to_ast(lines, pos)
    start = sum(len(x) + 1 for x in lines[: line - 1])
    src_line = lines[line - 1] if line - 1 < len(lines) else ""
    before = text[max(0, start - 4000) : start] + src_line[: col - 1]
    kind = _context(before)
    info = index.membrane_at(line, col)
    items: list[T.CompletionItem] = []

    def add(sym: Symbol) -> None:
        kinds = {
            VAR: T.CompletionItemKind.Variable,
            ENZYME: T.CompletionItemKind.Field,
            PARAM: T.CompletionItemKind.Constant,
            LOOP: T.CompletionItemKind.TypeParameter,
        }
        where = f" ({sym.membrane})" if sym.membrane else ""
        items.append(
            T.CompletionItem(label=sym.name, kind=kinds.get(sym.kind), detail=f"{sym.kind}{where}")
        )

    params = [s for s in index.symbols.values() if s.kind == PARAM]
    loops = index.loops_at(line, col)
    mname = info.name if info is not None else None
    own = index.membranes[mname].members if mname in index.membranes else []
    if kind == "host" or kind == "global":
        for s in index.symbols.values():
            if s.kind != PARAM or kind == "global":
                add(s)
    elif kind == "target":
        near = {mname}
        if info is not None:
            near |= set(info.children)
            if info.parent is not None:
                near.add(info.parent)
        for s in index.symbols.values():
            if s.kind in (VAR, ENZYME) and s.membrane in near:
                add(s)
    elif kind == "gate":
        for s in own:
            if s.kind == ENZYME:
                add(s)
    elif kind == "init":
        for s in params:
            add(s)
    else:
        for s in own:
            add(s)
        for s in params:
            add(s)
        for name, f in sorted(FUNCTIONS.items()):
            items.append(
                T.CompletionItem(
                    label=name, kind=T.CompletionItemKind.Function, detail=f.arity_text()
                )
            )
    for lp in loops:
        if kind != "gate":
            add(lp)
    if kind == "expr" and not before.rstrip() or _STATEMENT_END.split(before)[-1].strip() == "":
        items.extend(_keywords())
    return T.CompletionList(is_incomplete=False, items=items)


def _keywords() -> list[T.CompletionItem]:
    return [T.CompletionItem(label=k, kind=T.CompletionItemKind.Keyword) for k in sorted(KEYWORDS)]


# ---------------------------------------------------------------- symbols


def document_symbols(index: Index) -> list[T.DocumentSymbol]:
    lines = index.lines
    K = T.SymbolKind

    def sym(name: str, kind: T.SymbolKind, whole: Span, sel: Span, detail: str = "",
            children: list[T.DocumentSymbol] | None = None) -> T.DocumentSymbol:  # fmt: skip
        whole_r = span_range(lines, whole)
        sel_r = span_range(lines, sel)
        if not _inside(sel_r, whole_r):
            whole_r = sel_r
        return T.DocumentSymbol(
            name=name, kind=kind, range=whole_r, selection_range=sel_r, detail=detail,
            children=children or [],
        )  # fmt: skip

    def membrane(m: ast.Membrane) -> list[T.DocumentSymbol]:
        out: list[T.DocumentSymbol] = []
        for c in m.children:
            ns = name_span(c.name_span, c.name)
            label = index.text_of(ns) if not c.indices else c.name + "[...]"
            out.append(sym(label or c.name, K.Module, c.span, ns, _detail(c), membrane(c)))
        for f in m.families:
            label = index.text_of(f.span).split("{")[0].strip()
            out.append(sym(label, K.Array, f.span, f.var_span, "family", membrane(f.body)))
        for u in m.uses:
            ns = name_span(u.name_span, u.name)
            out.append(sym(u.name, K.Package, u.span, ns, f'use "{u.path}"'))
        return out

    s = index.system
    children = [
        sym(
            p.name,
            K.Constant,
            p.span,
            name_span(p.span, p.name),
            f"param = {penps_number(p.value)}",
        )
        for p in s.params
    ]
    skin = s.skin
    ns = name_span(skin.name_span, skin.name)
    detail = ", ".join(x for x in ("skin", _detail(skin)) if x)
    children.append(sym(skin.name, K.Module, skin.span, ns, detail, membrane(skin)))
    if s.host is not None:
        h = s.host
        children.append(
            sym("host", K.Interface, h.span, name_span(h.span, "host"), "host interface")
        )
    top = name_span(s.span, "system")
    return [sym(s.name, K.Class, s.span, top, "system", children)]


def _detail(m: ast.Membrane) -> str:
    """A membrane's mode and how many variables and enzymes it declares (its own lines)."""
    n_var = sum(d.kind == ast.VAR for d in m.decls)
    n_enz = len(m.decls) - n_var
    parts = [] if m.mode == ast.AUTO else [m.mode]
    if n_var:
        parts.append(f"{n_var} var{'s' * (n_var != 1)}")
    if n_enz:
        parts.append(f"{n_enz} enzyme{'s' * (n_enz != 1)}")
    return ", ".join(parts)


def _inside(a: T.Range, b: T.Range) -> bool:
    def key(p: T.Position) -> tuple[int, int]:
        return (p.line, p.character)

    return key(b.start) <= key(a.start) and key(a.end) <= key(b.end)


# ---------------------------------------------------------------- formatting


def formatting(d: Doc, text: str) -> list[T.TextEdit] | None:
    """``penps fmt`` of the document: one edit replacing it, none if it is formatted; a
    file that does not parse is left as it is (its diagnostics say why)."""
    if d.format != "penps":
        return None
    from ..frontend.format import format_text

    try:
        out = format_text(text, d.path)
    except CompileError:
        return None
    if out == text:
        return []
    lines = text.splitlines()
    if text.endswith(("\n", "\r")) or not lines:
        end = T.Position(len(lines), 0)
    else:
        end = T.Position(len(lines) - 1, _units(lines[-1]))
    return [T.TextEdit(range=T.Range(T.Position(0, 0), end), new_text=out)]
