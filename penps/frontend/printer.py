"""Print an AST as source text: the penps language (:func:`to_penps`) or PeP's ``.pep``
format (:func:`to_pep`).

Both printers keep the meaning exactly: every expression is printed with the parentheses
its target grammar needs to rebuild the same tree (PeP's left-associative ``^`` prints as
``(2^3)^2`` in penps; penps's ``2^3^2`` prints as ``2^(3^2)`` in ``.pep``), numbers are
printed so that they read back as the same double, and comments are carried over next
to the item they were written beside. Parsing the output gives the same IR, so the same
trace, as the input.

:func:`to_pep` raises :class:`~penps.diagnostics.CompileError` naming everything the
``.pep`` format cannot express (parameters, the host interface, parallel membranes,
non-integer coefficients, ...), all at once.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from decimal import Decimal

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span, error
from ..functions import FUNCTIONS
from .grammar import KEYWORDS as PENPS_KEYWORDS
from .pep_vocabulary import PEP_FUNCTIONS, PEP_KEYWORDS, function_prefix
from .reader import read_source

__all__ = ["to_penps", "to_pep", "penps_expr", "pep_expr", "E_NOT_PEP", "E_NOT_PENPS"]

E_NOT_PEP = "E0420"  # the model uses something the .pep format cannot express
E_NOT_PENPS = "E0421"  # a .pep name that the penps language reserves

INDENT = "    "
#: a name, or an instance of an indexed family as the expansion names it (``x[3,-1]``)
_PENPS_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[-?[0-9]+(,-?[0-9]+)*\])?")
WIDTH = 100


def _sources(system: ast.System, given: dict[str, str] | None) -> dict[str, str]:
    """Source texts for rendering diagnostics: those given, else the model's own file."""
    if given is not None:
        return given
    try:
        return {system.span.file: read_source(system.span.file, encoding="utf-8")}
    except (OSError, UnicodeDecodeError, ValueError):
        return {}


# ---------------------------------------------------------------- numbers


def penps_number(v: float) -> str:
    """A float as the penps lexer reads it back exactly (``2``, ``0.1``, ``1e-05``)."""
    if v == int(v) and abs(v) < 1e15:
        return str(int(v))
    return repr(float(v))


def pep_number(v: float) -> str:
    """A non-negative float as PeP reads it back exactly: digits, maybe ``.digits``.

    Whole numbers are written without a dot (PeP then computes with a Python int, which
    is exact there), except beyond 2^53 where an int would no longer round like a double.
    """
    if v == int(v) and abs(v) < 2.0**53:
        return str(int(v))
    text = format(Decimal(repr(float(v))), "f")
    if "." in text:
        text = text.rstrip("0").rstrip(".")
    return text if "." in text else text + ".0"


# ---------------------------------------------------------------- expressions

_CMP = 1
_OR, _AND, _NOT = -2, -1, 0  # the levels of the conditions of a guard, below comparisons


def penps_expr(e: ast.Expr) -> str:
    """An expression in the penps language (standard precedence, right-associative ``^``)."""
    return _penps(e)[0]


# penps levels: comparison 1 < additive 2 < multiplicative 3 < unary 4 < power 5 < atom 6
_PENPS_LEVEL = {"+": 2, "-": 2, "*": 3, "/": 3, "%": 3, "^": 5}


def _penps(e: ast.Expr) -> tuple[str, int]:
    if isinstance(e, ast.Num):
        return _signed(e.value, penps_number, "-", 4, 6)
    if isinstance(e, ast.Name):
        return e.name, 6
    if isinstance(e, ast.Unary) and e.op == "not":
        text, level = _penps(e.operand)
        return "not " + _wrap(text, level < _NOT), _NOT
    if isinstance(e, ast.Unary):
        text, level = _penps(e.operand)
        # -a^b is -(a^b) in penps, so a power operand needs no brackets; a unary one does
        return "-" + (text if level >= 5 else f"({text})"), 4
    if isinstance(e, ast.Call):
        return f"{e.func}({', '.join(penps_expr(a) for a in e.args)})", 6
    if isinstance(e, ast.Binary):
        lt, ll = _penps(e.left)
        rt, rl = _penps(e.right)
        if e.op in ast.COMPARISONS:
            return _comparison(e.op, lt, ll, rt, rl)
        if e.op in ast.LOGIC_OPS:  # left-associative, below every other level
            level = _OR if e.op == "or" else _AND
            return f"{_wrap(lt, ll < level)} {e.op} {_wrap(rt, rl <= level)}", level
        level = _PENPS_LEVEL[e.op]
        if e.op == "^":  # right-associative; a unary base needs brackets: (-2)^2
            return f"{_wrap(lt, ll < 6)}^{_wrap(rt, rl < 5)}", level
        # left-associative; a unary right operand is bracketed for the reader: a - (-b)
        left = _wrap(lt, ll < level)
        right = _wrap(rt, rl <= level or rl == 4)
        return f"{left} {e.op} {right}", level
    raise TypeError(f"not an expression: {e!r}")


def _wrap(text: str, need: bool) -> str:
    return f"({text})" if need else text


def _signed(
    v: float, number: Callable[[float], str], minus: str, unary: int, atom: int
) -> tuple[str, int]:
    """A literal at its level: a negative one (-0.0 too) is the minus operator on ``-v``."""
    if v < 0 or (v == 0 and math.copysign(1.0, v) < 0):
        return minus + number(-v), unary
    return number(v), atom


def _comparison(op: str, lt: str, ll: int, rt: str, rl: int) -> tuple[str, int]:
    """``l op r``: comparisons sit below every arithmetic level in both notations (level 1)."""
    return f"{_wrap(lt, ll < 2)} {op} {_wrap(rt, rl < 2)}", _CMP


def pep_expr(e: ast.Expr) -> str:
    """An expression in PeP's notation (``~`` for minus, ``min((a) (b))``, PeP's ranks)."""
    return _pep(e)[0]


# PeP ranks: comparison 1 < + 2 < - 3 < * 4 < / 5 < ^ 6 (left-assoc) < ~ 7 < atom 8
_PEP_LEVEL = {"+": 2, "-": 3, "*": 4, "/": 5, "^": 6}


def _pep(e: ast.Expr) -> tuple[str, int]:
    if isinstance(e, ast.Num):
        return _signed(e.value, pep_number, "~", 7, 8)
    if isinstance(e, ast.Name):
        return e.name, 8
    if isinstance(e, ast.Unary):
        text, level = _pep(e.operand)
        # a `~` right after a `~` closes it (PeP stops on `~~a`): bracket a unary operand
        return "~" + _wrap(text, level <= 7), 7
    if isinstance(e, ast.Call):
        if len(e.args) == 1:
            return f"{e.func}({pep_expr(e.args[0])})", 8
        return f"{e.func}({' '.join(f'({pep_expr(a)})' for a in e.args)})", 8
    if isinstance(e, ast.Binary):
        lt, ll = _pep(e.left)
        rt, rl = _pep(e.right)
        if e.op in ast.COMPARISONS:
            return _comparison(e.op, lt, ll, rt, rl)
        level = _PEP_LEVEL[e.op]
        text = f"{_wrap(lt, ll < level)} {e.op} {_wrap(rt, rl <= level)}"
        if e.op in ("^", "*", "/"):
            text = text.replace(f" {e.op} ", e.op)
        return text, level
    raise TypeError(f"not an expression: {e!r}")


def _split_variadic(e: ast.Expr) -> ast.Expr:
    """``min(a, b, c)`` as ``min(min(a, b), c)`` (PeP's min and max take two arguments)."""
    if isinstance(e, ast.Call):
        args = tuple(_split_variadic(a) for a in e.args)
        if e.func in ("min", "max") and len(args) > 2:
            acc: ast.Expr = ast.Call(e.span, e.func, args[:2], func_span=e.func_span)
            for a in args[2:]:
                acc = ast.Call(e.span, e.func, (acc, a), func_span=e.func_span)
            return acc
        return ast.Call(e.span, e.func, args, func_span=e.func_span)
    if isinstance(e, ast.Unary):
        return ast.Unary(e.span, e.op, _split_variadic(e.operand))
    if isinstance(e, ast.Binary):
        return ast.Binary(e.span, e.op, _split_variadic(e.left), _split_variadic(e.right))
    return e


# ---------------------------------------------------------------- comments


_BANNER = "# converted from "
_GLOBAL_NOTE = "# global: PeP's names are global"


@dataclass
class _Comments:
    """Comments sorted into the places of the printed text they belong to."""

    header: list[str] = field(default_factory=list)
    top: list[str] = field(default_factory=list)
    leading: dict[tuple, list[str]] = field(default_factory=dict)
    trailing: dict[tuple, list[str]] = field(default_factory=dict)
    footer: list[str] = field(default_factory=list)

    def lead(self, key: tuple) -> list[str]:
        return self.leading.get(key, [])

    def trail(self, key: tuple) -> str:
        return "  ".join(self.trailing.get(key, []))


def _place_comments(system: ast.System, sources: dict[str, str]) -> _Comments:
    """Attach each comment to the item on its line, else to the next item below it.

    Items are membrane headers, each membrane's variable and enzyme declarations, each
    program, and each membrane's closing brace; a comment after all of them ends the file.
    A comment at the end of a line of code that is none of these (``H``, ``structure``,
    ``param``), known when the source text is at hand, goes to the top of the system.
    An item with several comments on its lines gets them above it, in order.
    """
    out = _Comments()
    if not system.comments:
        return out
    source = sources.get(system.span.file)
    lines = source.splitlines() if source is not None else []
    same_line: dict[int, tuple] = {}
    starts: list[tuple[int, int, tuple]] = []  # (line, rank, key)

    def add(key: tuple, span: Span, rank: int, covers: bool = True) -> None:
        if span.line <= 0:
            return
        starts.append((span.line, rank, key))
        last = span.end_line if covers else span.line
        for line in range(span.line, max(span.line, last) + 1):
            same_line.setdefault(line, key)

    for m in ast.membranes(system):
        add(("membrane", m.name), m.name_span, 0, covers=False)
        for d in m.decls:
            key = ("decls", m.name, d.kind)
            add(key, d.span, 1)
            add(key, d.init.span, 1)
        for i, p in enumerate(m.programs):
            add(("program", m.name, i), p.span, 2)
        if m.span.end_line > 0:
            starts.append((m.span.end_line, 3, ("end", m.name)))
    starts.sort()
    for c in system.comments:
        text = c.text
        if text.startswith("//"):
            text = "#" + text[2:]
        if text.startswith(_GLOBAL_NOTE):
            continue  # written by to_penps beside each `global` program; made afresh
        line = c.span.line
        if line < system.span.line:
            if not text.startswith(_BANNER):  # a new banner replaces an old one
                out.header.append(text)
            continue
        on_line = same_line.get(line)
        if on_line is not None:
            out.trailing.setdefault(on_line, []).append(text)
            continue
        if 1 <= line <= len(lines) and lines[line - 1][: c.span.col - 1].strip():
            out.top.append(text)  # beside a line of code that is not an item
            continue
        nxt = next((k for ln, _, k in starts if ln > line), None)
        if nxt is None:
            out.footer.append(text)
        else:
            out.leading.setdefault(nxt, []).append(text)
    for key, texts in list(out.trailing.items()):
        if len(texts) > 1:  # one line cannot hold them readably
            out.leading.setdefault(key, []).extend(texts)
            del out.trailing[key]
    return out


# ---------------------------------------------------------------- the membrane tree


def _owners(system: ast.System) -> tuple[dict[str, str], dict[str, str | None], dict[str, list]]:
    """name -> its membrane; membrane -> parent; membrane -> children names."""
    owner: dict[str, str] = {}
    parent: dict[str, str | None] = {system.skin.name: None}
    children: dict[str, list[str]] = {}
    for m in ast.membranes(system):
        children[m.name] = [c.name for c in m.children]
        for c in m.children:
            parent[c.name] = m.name
        for d in m.decls:
            owner[d.name] = m.name
    return owner, parent, children


def _global_note(
    m: ast.Membrane, p: ast.Program, owner: dict[str, str], parent: dict, children: dict
) -> str:
    """Say what a program reaches beyond its locality (the reason it is `global`)."""
    near = {m.name, *children.get(m.name, [])}
    if parent.get(m.name):
        near.add(parent[m.name])
    parts: list[str] = []
    seen: set[str] = set()
    for n in (n for e in ast.program_exprs(p) for n in ast.names_in(e)):
        o = owner.get(n.name)
        if o is not None and o != m.name and n.name not in seen:
            seen.add(n.name)
            parts.append(f"reads `{n.name}` of `{o}`")
    if p.enzyme is not None and owner.get(p.enzyme.name) not in (None, m.name):
        parts.append(f"is gated by `{p.enzyme.name}` of `{owner[p.enzyme.name]}`")
    for t in p.targets:
        o = owner.get(t.name)
        if o is not None and o not in near and t.name not in seen:
            seen.add(t.name)
            parts.append(f"sends to `{t.name}` of `{o}`")
    what = ", ".join(parts) if parts else "reaches beyond its membrane"
    return f"{_GLOBAL_NOTE}, and this program {what}"


# ---------------------------------------------------------------- names declared twice in .pep


def _qualified_base(name: str, membrane: str) -> str | None:
    """``gyro_z`` for ``angular.gyro_z`` declared in membrane ``angular``, else None.

    The ``.pep`` front end gives a declaration that PeP never reads or writes (a name
    declared before elsewhere) the name ``membrane.name`` (``membrane.name.2`` for a
    second one in the same membrane); neither format can spell a name with a dot.
    """
    prefix = membrane + "."
    if not name.startswith(prefix):
        return None
    return name[len(prefix) :].split(".")[0]


def _qualified(system: ast.System) -> list[tuple[ast.Membrane, ast.VarDecl, str]]:
    """Every declaration with a qualified name: (membrane, declaration, the name PeP wrote)."""
    out = []
    for m in ast.membranes(system):
        for d in m.decls:
            base = _qualified_base(d.name, m.name)
            if base is not None:
                out.append((m, d, base))
    return out


def _rename_expr(e: ast.Expr, mapping: dict[str, str]) -> ast.Expr:
    return ast.renamed(e, lambda n: mapping.get(n, n))


def _rename_program(p: ast.Program, mapping: dict[str, str]) -> ast.Program:
    if not mapping:
        return p
    return replace(
        p,
        production=_rename_expr(p.production, mapping),
        guard=None if p.guard is None else _rename_expr(p.guard, mapping),
        targets=tuple(replace(t, name=mapping.get(t.name, t.name)) for t in p.targets),
        enzyme=None
        if p.enzyme is None
        else replace(p.enzyme, name=mapping.get(p.enzyme.name, p.enzyme.name)),
    )


def _rename(system: ast.System, mapping: dict[str, str]) -> ast.System:
    """The system with every variable and enzyme name in ``mapping`` renamed."""
    if not mapping:
        return system

    def name(n: ast.Name) -> ast.Name:
        return replace(n, name=mapping.get(n.name, n.name))

    def membrane(m: ast.Membrane) -> ast.Membrane:
        return replace(
            m,
            decls=tuple(replace(d, name=mapping.get(d.name, d.name)) for d in m.decls),
            programs=tuple(_rename_program(p, mapping) for p in m.programs),
            children=tuple(membrane(c) for c in m.children),
        )

    host = system.host
    if host is not None:
        host = replace(
            host,
            inputs=tuple(name(n) for n in host.inputs),
            outputs=tuple(name(n) for n in host.outputs),
            restore=tuple(name(n) for n in host.restore),
            until=None if host.until is None else _rename_expr(host.until, mapping),
        )
    layout = system.layout
    if layout is not None:
        layout = tuple(mapping.get(n, n) for n in layout)
    return replace(system, skin=membrane(system.skin), host=host, layout=layout)


def _penps_names_for_qualified(
    system: ast.System,
) -> tuple[dict[str, str], dict[str, list[str]]]:
    """penps names for the qualified declarations (``angular.gyro_z`` -> ``angular_gyro_z``,
    made unique) and, per membrane, a comment line for each saying what it is."""
    found = _qualified(system)
    if not found:
        return {}, {}
    taken = {d.name for m in ast.membranes(system) for d in m.decls}
    taken |= {p.name for p in system.params} | set(PENPS_KEYWORDS)
    gated = {p.enzyme.name for m in ast.membranes(system) for p in m.programs if p.enzyme}
    mapping: dict[str, str] = {}
    notes: dict[str, list[str]] = {}
    for m, d, base in found:
        new = f"{m.name}_{base}"
        i = 2
        while new in taken:
            new, i = f"{m.name}_{base}_{i}", i + 1
        taken.add(new)
        mapping[d.name] = new
        if d.name in gated:
            what = f"the .pep enzyme `{base}` (a variable has its name); PeP uses it only as a gate"
        else:
            what = f"a second `{base}` in the .pep file; PeP reads and writes only the first"
        notes.setdefault(m.name, []).append(f"# {new}: {what}")
    return mapping, notes


# ---------------------------------------------------------------- to penps


def to_penps(system: ast.System, sources: dict[str, str] | None = None) -> str:
    """The system in the penps language: readable, nested, with its comments.

    Programs that rely on PeP's global names are written ``global``, with a comment
    naming what they reach. Raises :class:`CompileError` (E0421) for a name the penps
    language reserves as a keyword or cannot spell (``θ``); ``sources`` (file name ->
    text) lets its diagnostics show the source lines (by default the file named by the
    spans is read, if it exists).
    """
    mapping, renamed = _penps_names_for_qualified(system)
    named = _rename(system, mapping)
    diags: list[Diagnostic] = []
    for name, span in _all_names(named):
        if name in PENPS_KEYWORDS:
            diags.append(
                error(
                    E_NOT_PENPS,
                    f"`{name}` is a keyword of the penps language and cannot be a name there",
                    span,
                    "rename it before converting",
                )
            )
        elif not _PENPS_NAME.fullmatch(name):
            diags.append(
                error(
                    E_NOT_PENPS,
                    f"`{name}` is not a name in the penps language, whose names are ASCII "
                    "letters, digits and `_`",
                    span,
                    "rename it before converting",
                )
            )
    if diags:
        raise CompileError(diags, _sources(system, sources))

    comments = _place_comments(system, _sources(system, sources))
    system = named
    owner, parent, children = _owners(system)
    out: list[str] = []
    out.extend(comments.header)
    if system.source_format == "pep":
        out.append(f"# converted from PeP's .pep format ({system.span.file}) by penps convert")
    out.append(f"system {system.name} {{")
    for c in comments.top:
        out.append(INDENT + c)
    for prm in system.params:
        out.append(f"{INDENT}param {prm.name} = {penps_number(prm.value)};")

    def emit(line: str, depth: int, trail: str = "") -> None:
        text = INDENT * depth + line
        out.append(f"{text}  {trail}" if trail else text)

    def membrane(m: ast.Membrane, depth: int) -> None:
        key = ("membrane", m.name)
        for c in comments.lead(key):
            emit(c, depth)
        mode = "" if m.mode == ast.AUTO else f" {m.mode}"
        mode += " zero-reset" if m.zero_reset else ""
        emit(f"membrane {m.name}{mode} {{", depth, comments.trail(key))
        for note in renamed.get(m.name, []):
            emit(note, depth + 1)
        # one line per run of declarations of one kind, in source order (the slot order);
        # runs of one kind after another are joined unless that would reorder slots
        runs: list[tuple[str, list[ast.VarDecl]]] = []
        for d in m.decls:
            if runs and runs[-1][0] == d.kind:
                runs[-1][1].append(d)
            else:
                runs.append((d.kind, [d]))
        seen: set[str] = set()
        for kind, decls in runs:
            word = "var" if kind == ast.VAR else "enzyme"
            dkey = ("decls", m.name, kind)
            first_run = kind not in seen
            seen.add(kind)
            for c in comments.lead(dkey) if first_run else []:
                emit(c, depth + 1)
            items = [f"{d.name} = {penps_expr(d.init)}" for d in decls]
            one = f"{word} {', '.join(items)};"
            trail = comments.trail(dkey) if first_run else ""
            if len(INDENT * (depth + 1) + one) <= WIDTH:
                emit(one, depth + 1, trail)
            else:
                pad = " " * (len(word) + 1)
                for i, it in enumerate(items):
                    last = i == len(items) - 1
                    head = f"{word} " if i == 0 else pad
                    emit(head + it + (";" if last else ","), depth + 1, trail if last else "")
        for i, p in enumerate(m.programs):
            pkey = ("program", m.name, i)
            for c in comments.lead(pkey):
                emit(c, depth + 1)
            if p.nonlocal_:
                emit(_global_note(m, p, owner, parent, children), depth + 1)
            emit(_penps_program(p) + ";", depth + 1, comments.trail(pkey))
        for child in m.children:
            membrane(child, depth + 1)
        for c in comments.lead(("end", m.name)):
            emit(c, depth + 1)
        emit("}", depth)

    membrane(system.skin, 1)
    if system.host is not None:
        out.extend(_penps_host(system.host))
    for c in comments.footer:
        emit(c, 1)
    out.append("}")
    return "\n".join(out) + "\n"


def _penps_program(p: ast.Program) -> str:
    arrow = "->" if p.enzyme is None else f"[{p.enzyme.name} ->]"
    terms = " + ".join(f"{penps_number(t.coef)}|{t.name}" for t in p.targets)
    head = "global " if p.nonlocal_ else ""
    guard = "" if p.guard is None else f" when {penps_expr(p.guard)}"
    return f"{head}{penps_expr(p.production)} {arrow} {terms}{guard}"


def _penps_host(h: ast.Host) -> list[str]:
    out = [f"{INDENT}host {{"]
    ranges = {r.name.name: r for r in h.ranges}

    def shown(n: ast.Name) -> str:
        r = ranges.get(n.name)
        if r is None:
            return n.name
        return f"{n.name} in [{penps_number(r.lo)}, {penps_number(r.hi)}]"

    if h.inputs:
        out.append(f"{INDENT * 2}input {', '.join(shown(n) for n in h.inputs)};")
    for word, names in (("output", h.outputs), ("restore", h.restore)):
        if names:
            out.append(f"{INDENT * 2}{word} {', '.join(n.name for n in names)};")
    if h.until is None:
        out.append(f"{INDENT * 2}run {h.steps};")
    else:
        out.append(f"{INDENT * 2}run until {penps_expr(h.until)} max {h.steps};")
    out.append(f"{INDENT}}}")
    return out


def _all_names(system: ast.System) -> list[tuple[str, Span]]:
    """Every name the system declares (system, membranes, values, parameters)."""
    out = [(system.name, system.span)]
    for prm in system.params:
        out.append((prm.name, prm.span))
    for m in ast.membranes(system):
        out.append((m.name, m.name_span))
        for d in m.decls:
            out.append((d.name, d.span))
    return out


# ---------------------------------------------------------------- to pep


def _const_value(e: ast.Expr) -> float | None:
    """The value of an expression made of numbers only (an initial value), else None."""
    if isinstance(e, ast.Num):
        return e.value
    if isinstance(e, ast.Unary):
        v = _const_value(e.operand)
        return None if v is None else -v
    if isinstance(e, ast.Binary) and e.op in _PEP_LEVEL:
        a, b = _const_value(e.left), _const_value(e.right)
        if a is None or b is None:
            return None
        try:
            ops: dict[str, Callable[[float, float], float]] = {
                "+": lambda x, y: x + y,
                "-": lambda x, y: x - y,
                "*": lambda x, y: x * y,
                "/": lambda x, y: x / y,
                "^": lambda x, y: x**y,
            }
            r = ops[e.op](a, b)
        except (ZeroDivisionError, OverflowError, ValueError):
            return None
        return float(r) if isinstance(r, (int, float)) else None
    if isinstance(e, ast.Call) and e.func in FUNCTIONS:
        args = [_const_value(a) for a in e.args]
        if any(a is None for a in args) or not FUNCTIONS[e.func].accepts(len(args)):
            return None
        try:
            return float(FUNCTIONS[e.func].python(*args))
        except (ArithmeticError, ValueError):
            return None
    return None


def _pep_name_problems(name: str, span: Span, what: str) -> list[Diagnostic]:
    out = []
    if name in PEP_KEYWORDS:
        out.append(
            error(
                E_NOT_PEP,
                f"the {what} `{name}` is spelled like a PeP keyword; .pep cannot express it",
                span,
                "rename it before converting",
            )
        )
    f = function_prefix(name)
    if f is not None:
        how = "is a function name" if f == name else f"starts with the function name `{f}`"
        out.append(
            error(
                E_NOT_PEP,
                f"the {what} `{name}` {how}, which PeP's tokenizer splits; .pep cannot express it",
                span,
                "rename it before converting",
            )
        )
    return out


def _family_spans(system: ast.System) -> list[Span]:
    """Where the families of a system as written are (none once expanded)."""
    out: list[Span] = []

    def walk(m: ast.Membrane) -> None:
        for f in m.families:
            out.append(Span(f.span.file, f.span.line, f.span.col, f.span.line, f.span.col + 3))
            walk(f.body)
        for c in m.children:
            walk(c)

    walk(system.skin)
    host = system.host
    stack = list(host.families) if host is not None else []
    while stack:
        hf = stack.pop()
        out.append(Span(hf.span.file, hf.span.line, hf.span.col, hf.span.line, hf.span.col + 3))
        stack.extend(hf.body.families)
    return out


def _pep_problems(
    system: ast.System, shown: dict[str, str], mems: list[ast.Membrane]
) -> list[Diagnostic]:
    """What :func:`to_pep` cannot write of ``system`` (``shown``: the names PeP sees)."""
    diags: list[Diagnostic] = []

    def bad(message: str, span: Span, *notes: str) -> None:
        diags.append(error(E_NOT_PEP, message, span, *notes))

    for prm in system.params:
        bad(
            f"parameter `{prm.name}`: .pep has no parameters",
            prm.span,
            "replace it by its value, or keep the model in penps",
        )
    if system.host is not None:
        bad(
            "the host interface (input, output, restore, run): .pep has none",
            system.host.span,
            "PeP runs a system on its own, step by step; keep controllers in penps",
        )
    diags.extend(_pep_name_problems(system.name, system.span, "system name"))
    for fam_span in _family_spans(system):
        bad(
            "an indexed family: .pep has no families",
            fam_span,
            "`penps convert --expand` writes the expansion (instance `x[3]` as `x_3`)",
        )
    for m in mems:
        diags.extend(_pep_name_problems(m.name, m.name_span, "membrane name"))
        has_enzymes = any(d.kind == ast.ENZYME for d in m.decls)
        if m.mode == ast.PARALLEL:
            bad(
                f"membrane `{m.name}` is `parallel`: .pep has no parallel plain membranes",
                m.mode_span if m.mode_span.line > 0 else m.name_span,
                "PeP applies one random program per step in a membrane without `E`",
            )
        if m.zero_reset:
            bad(
                f"membrane `{m.name}` is `zero-reset`: .pep has no zero-reset membranes",
                m.name_span,
                "PeP keeps a value nothing consumes",
            )
        if m.mode in (ast.SEQUENTIAL, ast.ONE_PARALLEL):
            bad(
                f"membrane `{m.name}` is `{m.mode}`: .pep has no derivation modes",
                m.mode_span if m.mode_span.line > 0 else m.name_span,
                "PeP applies every active program of a membrane with `E` (the mode `all`)",
            )
        for d in m.decls:
            diags.extend(_pep_name_problems(shown.get(d.name, d.name), d.span, "name"))
            v = _const_value(d.init)
            if v is None:
                bad(
                    f"the initial value of `{d.name}` is not a number: .pep lists plain numbers",
                    d.init.span,
                )
            elif not math.isfinite(v):
                bad(f"the initial value of `{d.name}` is {v!r}", d.init.span)
        for p in m.programs:
            if has_enzymes and p.enzyme is None:
                bad(
                    f"a program without an enzyme in membrane `{m.name}`, which has enzymes: "
                    "PeP crashes on these",
                    p.span,
                    "give it an enzyme that is always active, or move it to a membrane "
                    "without enzymes",
                )
            if p.guard is not None:
                bad(
                    "a guard (`when ...`): .pep has no guards",
                    p.guard.span,
                    "PeP applies a program whenever its enzyme allows it",
                )
            if p.enzyme is not None and not has_enzymes:
                bad(
                    f"an enzymatic program in membrane `{m.name}`, which declares no enzyme: "
                    "PeP makes a membrane enzymatic by declaring `E`",
                    p.enzyme.span,
                )
            for t in p.targets:
                if t.coef != int(t.coef) or t.coef < 0:
                    bad(
                        f"the coefficient {penps_number(t.coef)} of `{t.name}` is not a whole "
                        "number: PeP's coefficients are whole numbers",
                        t.coef_span if t.coef_span.line > 0 else t.span,
                        "scale the coefficients of this program to whole numbers "
                        "(only their ratios matter)",
                    )
            for n in _numbers(p.production):
                if not math.isfinite(n.value):
                    bad(f"the number {n.value!r} has no .pep spelling", n.span)
            for call in ast.calls_in(p.production):
                if call.func not in PEP_FUNCTIONS:
                    bad(
                        f"`{call.func}` is not one of PeP's functions: PeP would read it as a name",
                        call.func_span if call.func_span.line > 0 else call.span,
                        "PeP's functions: " + ", ".join(PEP_FUNCTIONS),
                    )
    return diags


def to_pep(system: ast.System, sources: dict[str, str] | None = None) -> str:
    """The system in PeP's ``.pep`` format.

    Raises :class:`CompileError` (E0420) naming every construct ``.pep`` cannot express:
    parameters, the host interface, parallel and zero-reset membranes, guards, non-integer
    coefficients, plain programs in a membrane with enzymes, initial values that are not
    numbers, names that PeP's tokenizer would split or read as keywords, non-finite
    numbers. ``sources`` as for :func:`to_penps`.
    """
    # a declaration PeP never reads or writes (see _qualified_base) is written with the
    # name PeP saw; the order of blocks and lists, kept below, makes PeP read it the same
    shown = {d.name: base for _, d, base in _qualified(system)}
    mems = ast.membranes(system)
    diags = _pep_problems(system, shown, mems)
    if diags:
        raise CompileError(diags, _sources(system, sources))

    comments = _place_comments(system, _sources(system, sources))
    index = {n: i for i, n in enumerate(system.layout)} if system.layout else {}
    order = _block_order(mems, index) if index else mems

    out: list[str] = []
    out.extend(comments.header)
    if system.source_format == "penps":
        out.append(f"# converted from the penps language ({system.span.file}) by penps convert")
    out.append(f"{system.name} = {{")
    for c in comments.top:
        out.append(INDENT + c)
    out.append(f"{INDENT}H = {{{', '.join(m.name for m in mems)}}};")
    out.append(f"{INDENT}structure = {_pep_structure(system.skin)};")

    def emit(line: str, depth: int, trail: str = "") -> None:
        text = INDENT * depth + line
        out.append(f"{text}  {trail}" if trail else text)

    for m in order:
        out.append("")
        key = ("membrane", m.name)
        for c in comments.lead(key):
            emit(c, 1)
        emit(f"{m.name} = {{", 1, comments.trail(key))
        for kind, word, word0 in ((ast.VAR, "var", "var0"), (ast.ENZYME, "E", "E0")):
            decls = [d for d in m.decls if d.kind == kind]
            if index:
                decls.sort(key=lambda d: index.get(d.name, math.inf))
            if not decls:
                continue
            dkey = ("decls", m.name, kind)
            for c in comments.lead(dkey):
                emit(c, 2)
            names = ", ".join(shown.get(d.name, d.name) for d in decls)
            emit(f"{word} = {{{names}}};", 2, comments.trail(dkey))
            values = []
            for d in decls:
                v = _const_value(d.init)
                assert v is not None
                values.append(("-" if v < 0 else "") + pep_number(abs(v)))
            emit(f"{word0} = ({', '.join(values)});", 2)
        for i, p in enumerate(m.programs):
            pkey = ("program", m.name, i)
            for c in comments.lead(pkey):
                emit(c, 2)
            emit(f"pr = {{{_pep_program(_rename_program(p, shown))}}};", 2, comments.trail(pkey))
        for c in comments.lead(("end", m.name)):
            emit(c, 2)
        emit("};", 1)
    for c in comments.footer:
        emit(c, 1)
    out.append("}")
    return "\n".join(out) + "\n"


def _block_order(mems: list[ast.Membrane], index: dict[str, int]) -> list[ast.Membrane]:
    """The order of blocks that gives back ``index`` (a layout PeP made from block order).

    PeP's layout is every block's ``var`` list in block order, then every block's ``E``
    list in block order: blocks with variables are ordered by their variables, and a block
    with only enzymes goes before the first block whose enzymes come after its own.
    """

    def first(m: ast.Membrane, kind: str) -> float:
        idx = [index[d.name] for d in m.decls if d.kind == kind and d.name in index]
        return min(idx) if idx else math.inf

    order = sorted(
        (m for m in mems if first(m, ast.VAR) < math.inf), key=lambda m: first(m, ast.VAR)
    )
    for m in mems:
        if first(m, ast.VAR) < math.inf:
            continue
        mine = first(m, ast.ENZYME)
        at = next(
            (i for i, o in enumerate(order) if mine < first(o, ast.ENZYME) < math.inf),
            len(order),
        )
        order.insert(at, m)
    return order


def _numbers(e: ast.Expr) -> list[ast.Num]:
    out: list[ast.Num] = []

    def walk(x: ast.Expr) -> None:
        if isinstance(x, ast.Num):
            out.append(x)
        elif isinstance(x, ast.Unary):
            walk(x.operand)
        elif isinstance(x, ast.Binary):
            walk(x.left)
            walk(x.right)
        elif isinstance(x, ast.Call):
            for a in x.args:
                walk(a)

    walk(e)
    return out


def _pep_program(p: ast.Program) -> str:
    arrow = "->" if p.enzyme is None else f"[{p.enzyme.name} -> ]"
    terms = " + ".join(f"{int(t.coef)}|{t.name}" for t in p.targets)
    return f"{pep_expr(_split_variadic(p.production))} {arrow} {terms}"


def _pep_structure(m: ast.Membrane) -> str:
    inner = " ".join(_pep_structure(c) for c in m.children)
    return f"[{m.name} {inner + ' ' if inner else ''}]{m.name}"


# ---------------------------------------------------------------- TENNCell YAML

E_NOT_TENNCELL = "E0422"  # the model uses something a TENNCell model cannot express
#: penps functions whose TENNCell namesake (Python's math and builtins) gives the same value
_TENNCELL_FUNCTIONS = frozenset(
    "sin cos tan asin acos atan atan2 sinh cosh tanh exp log log10 sqrt abs floor ceil min max"
    .split()
)  # fmt: skip
_TENNCELL_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _keeps(p: ast.Program) -> bool:
    """``v -> 1|v`` (no gate, no guard): what the step consumes of ``v`` given back."""
    return (
        isinstance(p.production, ast.Name)
        and p.enzyme is None
        and p.guard is None
        and len(p.targets) == 1
        and p.targets[0].name == p.production.name
    )


def _tenncell_inputs(
    mems: list[ast.Membrane],
    host: ast.Host | None,
    zero: bool,
    bad: Callable[..., None],
) -> set[int]:
    """The host's inputs against TENNCell's (only read, never consumed in zero-reset
    mode): ``bad`` for a program that sends to one, or in zero-reset mode consumes one that
    is not given back; the ids of the programs that give one back (``u -> 1|u``), which the
    YAML leaves out."""
    inputs = {n.name for n in host.inputs} if host is not None else set()
    keeps = {
        id(p): p.targets[0].name
        for m in mems
        for p in m.programs
        if zero and _keeps(p) and p.targets[0].name in inputs
    }
    kept = set(keeps.values())
    for m in mems:
        for p in m.programs:
            if id(p) in keeps:
                continue
            for t in p.targets:
                if t.name in inputs:
                    bad(f"a program sends to the host input `{t.name}`: TENNCell's inputs are "
                        "only read", t.span)  # fmt: skip
            consumed = {n.name for n in ast.names_in(p.production)} & (inputs - kept)
            for name in sorted(consumed if zero else ()):
                bad(f"this program consumes the host input `{name}`, which TENNCell's "
                    "zero-reset mode never consumes", p.span,
                    f"give it back with `{name} -> 1|{name};` to keep it")  # fmt: skip
    return set(keeps)


def to_tenncell(system: ast.System, sources: dict[str, str] | None = None) -> str:
    """The system as a TENNCell YAML model (``nnc-sim`` runs it with penps's trace).

    Every membrane's variables and programs go into one module (TENNCell's names are
    module-level); a program ``F -> c1|v1 + ...`` becomes one rule per target, ``w * (F)``
    with its normalised weight w (the same product penps computes), its guard in
    TENNCell's notation (``&&``, ``||``, ``!``); parameters become constants; initial
    values are written as numbers; the host's inputs and outputs are the cell's (every
    variable is an output when there is no host). Raises :class:`CompileError` (E0422)
    naming each construct TENNCell cannot express: enzymes, a membrane that draws
    (``random`` with several programs), zero-reset on some membranes only, a host that
    restores or runs more than one step per sample, a comparison used as a number, a
    function TENNCell lacks, a non-finite number, a name TENNCell cannot spell.
    """
    from ..engines.interp import Interpreter
    from .lower import lower

    diags: list[Diagnostic] = []

    def bad(message: str, span: Span, *notes: str) -> None:
        diags.append(error(E_NOT_TENNCELL, message, span, *notes))

    mems = ast.membranes(system)
    resets = {m.zero_reset for m in mems}
    if len(resets) > 1:
        bad("`zero-reset` on some membranes only: TENNCell's zero-reset is the module's",
            system.skin.name_span)  # fmt: skip
    for m in mems:
        for d in m.decls:
            if d.kind == ast.ENZYME:
                note = "a gate `e > min(reads)` is a guard there; write it as `when` first"
                bad(f"enzyme `{d.name}`: TENNCell has no enzymes", d.span, note)
            if not _TENNCELL_NAME.fullmatch(d.name) or d.name.lower() in ("true", "false"):
                bad(f"`{d.name}` is not a TENNCell name", d.span)
        if m.mode in (ast.SEQUENTIAL, ast.ONE_PARALLEL) or (
            m.mode in (ast.RANDOM, ast.AUTO) and len(m.programs) > 1
        ):
            bad(f"membrane `{m.name}` chooses its programs at random: TENNCell fires every rule",
                m.name_span, "make it `parallel` if every program should apply")  # fmt: skip
    host = system.host
    if host is not None:
        if host.restore:
            bad("the host's `restore`: TENNCell has none", host.span)
        if host.until is not None or host.steps != 1:
            bad("a sample of more than one step: TENNCell steps once per input row", host.span)

    def cond(e: ast.Expr) -> str:
        if isinstance(e, ast.Unary) and e.op == "not":
            return f"!({cond(e.operand)})"
        if isinstance(e, ast.Binary) and e.op in ast.LOGIC_OPS:
            joint = " && " if e.op == "and" else " || "
            return f"({cond(e.left)}{joint}{cond(e.right)})"
        assert isinstance(e, ast.Binary) and e.op in ast.COMPARISONS
        return f"{num(e.left)} {e.op} {num(e.right)}"

    def num(e: ast.Expr) -> str:
        if isinstance(e, ast.Num):
            if not math.isfinite(e.value):
                bad(f"the number {e.value!r} has no TENNCell spelling", e.span)
            return repr(e.value) if e.value >= 0 else f"(-{-e.value!r})"
        if isinstance(e, ast.Name):
            return e.name
        if isinstance(e, ast.Unary):
            return f"(-{num(e.operand)})"
        if isinstance(e, ast.Binary) and e.op in ast.COMPARISONS:
            bad("a comparison used as a number: TENNCell's comparisons are in guards only", e.span)
            return "0"
        if isinstance(e, ast.Binary) and e.op == "^":
            return f"pow({num(e.left)}, {num(e.right)})"
        if isinstance(e, ast.Binary):
            return f"({num(e.left)} {e.op} {num(e.right)})"
        if isinstance(e, ast.Call):
            if e.func not in _TENNCELL_FUNCTIONS:
                bad(f"`{e.func}` is not one of TENNCell's functions", e.func_span or e.span)
            return f"{e.func}({', '.join(num(a) for a in e.args)})"
        raise TypeError(f"not an expression: {e!r}")

    rules: list[str] = []
    left_out = _tenncell_inputs(mems, host, resets == {True}, bad)
    for m in mems:
        for p in m.programs:
            if id(p) in left_out:
                continue  # TENNCell's zero-reset consumes nothing: an input stays as it is
            guard = "" if p.guard is None else cond(p.guard) + " | "
            total = 0.0
            for t in p.targets:
                total += t.coef
            value = num(p.production)
            for t in p.targets:
                w = t.coef / total
                share = value if w == 1.0 else f"{w!r} * {value}"
                rules.append(f"{guard}{share} -> {t.name}")
    if diags:
        raise CompileError(diags, _sources(system, sources))
    irs = lower(system, "", system.span.file)
    x0 = Interpreter(irs).initial_values([p.default for p in irs.params])
    out = [f"# converted from {system.span.file} by penps convert", "module:"]
    out.append(f"  name: {json.dumps(system.name)}")
    if resets == {True}:
        out.append("  zero_reset_mode: true")
    if system.params:
        out.append("constants:")
        out += [f"  {prm.name}: {prm.value!r}" for prm in system.params]
    out += ["cells:", "  - id: 1", "    contents:"]
    out += [
        f"      - {json.dumps(f'{s.name} = {v!r}')}" for s, v in zip(irs.slots, x0, strict=True)
    ]
    inputs = [n.name for n in host.inputs] if host is not None else []
    outputs = [n.name for n in host.outputs] if host is not None else [s.name for s in irs.slots]
    out.append(f"    input: [{', '.join(inputs)}]")
    out.append(f"    output: [{', '.join(outputs)}]")
    out.append("rules:" if rules else "rules: []")
    out += [f"  - {json.dumps(r)}" for r in rules]
    return "\n".join(out) + "\n"
