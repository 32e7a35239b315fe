"""TENNCell / GNPS models (YAML, ``tenncell`` 0.10.x) read into the penps AST.

A TENNCell module is one membrane in ``parallel`` mode (every rule whose guard holds
fires), ``zero-reset`` when ``module.zero_reset_mode`` is true; its variables are the
membrane's, in the order ``cells[].contents`` declares them (names are module-level, so
every cell's variables are the one membrane's); each rule ``guard | producer -> consumer``
is a program ``producer -> 1|consumer when guard``; ``input``/``output`` become the host's
inputs and outputs (one step per sample). The sugar is lowered here as TENNCell lowers it:
``constants`` (evaluated now, in order, with Python's floats and ``math``, as TENNCell
does), ``aliases``, ``if``/``then``/``else`` (nested: guards and-ed, ``else`` negated),
``fsm`` (state constants ``fsm__STATE`` numbered from 0, ``fsm.STATE`` in expressions, a
state's rules guarded by ``variable == state``, the last transition in YAML order winning),
``repeat`` (``${i}``, ``${i-1}``, nested) and ``module.include``. Initial values are
evaluated now too, so the AST holds numbers. A call whose arguments are all constant is
evaluated now with TENNCell's function (so ``round(pi())`` is exact); otherwise ``pow`` is
``^`` (both the C library's ``pow``), ``degrees`` and ``radians`` are products with
Python's factors, and ``round``, ``hypot`` and ``random()`` are refused (no exact penps
form; ``random()`` is not reproducible in TENNCell).

``imports`` are written out instance by instance, and a TENNCell step becomes a host
sample of several phases (:func:`_composed`). The ``verilog``, ``webots`` and
``verification`` sections belong to TENNCell's other back ends and are ignored, as its
simulator ignores them.

Every diagnostic names the YAML file's line and column (E0701-E0712, docs/tenncell.md).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import yaml

from .. import ast
from ..diagnostics import CompileError, Diagnostic, Span, error

__all__ = ["parse", "parse_file", "SECTIONS"]

#: The top-level sections TENNCell's loader knows (the last three: other back ends).
SECTIONS = (
    "name",
    "description",
    "module",
    "constants",
    "aliases",
    "cells",
    "rules",
    "fsm",
    "imports",
    "verilog",
    "webots",
    "verification",
)
_MODULE_KEYS = ("name", "description", "zero_reset_mode", "include")
_LIST_SECTIONS = ("cells", "imports", "rules", "fsm")


class _Bad(Exception):
    def __init__(self, code: str, message: str, span: Span, *notes: str):
        super().__init__(message)
        self.diagnostic = error(code, message, span, *notes)


# ---------------------------------------------------------------- YAML with positions


class LStr(str):
    """A YAML string with the place its text starts (line, column: 1-based)."""

    file: str
    line: int
    col: int
    one_line: bool

    def at(self, offset: int = 0, length: int = 1) -> Span:
        if not self.one_line:
            return Span(self.file, self.line, self.col, self.line, self.col + 1)
        return Span(self.file, self.line, self.col + offset, self.line, self.col + offset + length)

    def derive(self, text: str) -> LStr:
        """Another string at this one's place (a repeat's substitution)."""
        out = LStr(text)
        out.file, out.line, out.col, out.one_line = self.file, self.line, self.col, False
        return out


def _lstr(text: str, file: str, line: int, col: int, one_line: bool) -> LStr:
    out = LStr(text)
    out.file, out.line, out.col, out.one_line = file, line, col, one_line
    return out


class LMap(dict):
    """A YAML mapping with the place of each key."""

    span: Span
    keys_at: dict[Any, Span]


class LSeq(list):
    """A YAML sequence with the place of each item."""

    span: Span
    items_at: list[Span]


class _Loader(yaml.SafeLoader):
    """YAML 1.2 core scalars, as TENNCell reads them: only true/false are booleans (not
    yes/no/on/off), a leading zero is decimal, no dates."""


_Loader.yaml_implicit_resolvers = {
    k: [(tag, rx) for tag, rx in v if not tag.endswith((":bool", ":int", ":float", ":timestamp"))]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int",
    re.compile(r"^[-+]?(?:0b[01_]+|0o[0-7_]+|0x[0-9a-fA-F_]+|[0-9][0-9_]*)$"),
    list("-+0123456789"),
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"^(?:[-+]?(?:[0-9][0-9_]*\.[0-9_]*|\.[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)?"
        r"|[-+]?[0-9][0-9_]*[eE][-+]?[0-9]+|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
    ),
    list("-+.0123456789"),
)


def _int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    text = str(loader.construct_scalar(node)).replace("_", "")
    sign = -1 if text.startswith("-") else 1
    digits = text.lstrip("+-")
    base = {"0b": 2, "0o": 8, "0x": 16}.get(digits[:2], 10)
    return sign * int(digits[2:] if base != 10 else digits, base)


_Loader.add_constructor("tag:yaml.org,2002:int", _int)

#: a plain scalar that starts with `!` (TENNCell's negation) after `key: ` or `- `
_BANG = re.compile(r"^(\s*(?:-\s+|[^\s#'\"][^:#]*:\s+))(![^#]*?)(\s*(?:#.*)?)$")


def _quote_bangs(text: str) -> tuple[str, set[tuple[int, int]]]:
    """Quote the plain scalars that start with ``!`` (YAML would read a tag), as TENNCell
    does; the places (line, column of the quote) whose text starts one column early."""
    out: list[str] = []
    moved: set[tuple[int, int]] = set()
    for n, line in enumerate(text.split("\n"), start=1):
        m = _BANG.match(line)
        if m is not None:
            head, value, tail = m.groups()
            moved.add((n, len(head) + 1))
            line = head + "'" + value.replace("'", "''") + "'" + tail
        out.append(line)
    return "\n".join(out), moved


def _span(file: str, node: yaml.Node) -> Span:
    s, e = node.start_mark, node.end_mark
    return Span(file, s.line + 1, s.column + 1, e.line + 1, e.column + 1)


def load_yaml(text: str, file: str) -> Any:
    """The YAML document as LMap / LSeq / LStr (with places) and plain numbers."""
    quoted, moved = _quote_bangs(text)
    try:
        node = yaml.compose(quoted, Loader=_Loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        line, col = (mark.line + 1, mark.column + 1) if mark is not None else (1, 1)
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        at = Span(file, line, col, line, col + 1)
        raise _Bad("E0701", f"not valid YAML: {problem}", at) from None
    loader = _Loader("")

    def build(n: yaml.Node) -> Any:
        if isinstance(n, yaml.MappingNode):
            m = LMap()
            m.span, m.keys_at = _span(file, n), {}
            for k, v in n.value:
                key = build(k)
                if isinstance(key, (LMap, LSeq)):
                    raise _Bad("E0702", "a mapping key must be a plain value", _span(file, k))
                m[key] = build(v)
                m.keys_at[key] = _span(file, k)
            return m
        if isinstance(n, yaml.SequenceNode):
            s = LSeq(build(v) for v in n.value)
            s.span, s.items_at = _span(file, n), [_span(file, v) for v in n.value]
            return s
        assert isinstance(n, yaml.ScalarNode)
        value = loader.construct_object(n, deep=True)
        if isinstance(value, str):
            line, col = n.start_mark.line + 1, n.start_mark.column + 1
            if n.style in ("'", '"') and (line, col) not in moved:
                col += 1
            one_line = n.start_mark.line == n.end_mark.line and n.style in (None, "'", '"')
            return _lstr(value, file, line, col, one_line)
        return value

    return {} if node is None else build(node)


# ---------------------------------------------------------------- expressions

_TOKEN = re.compile(
    r"\s*(?:(?P<num>(?:\d+\.\d*|\.\d+|\d+)(?:[eE][+-]?\d+)?)"
    r"|(?P<name>[A-Za-z_][A-Za-z0-9_]*(?:\.[A-Za-z_][A-Za-z0-9_]*)*)"
    r"|(?P<op>->|&&|\|\||==|!=|<=|>=|[-+*/(),<>!|:]))"
)

#: TENNCell's functions (nnc.parser.ast.value.math_functions), evaluated as it does
_PY_FUNCTIONS: dict[str, tuple[Callable[..., Any], int | None]] = {
    "pi": (lambda: math.pi, 0),
    "e": (lambda: math.e, 0),
    **{
        n: (getattr(math, n), 1)
        for n in (
            "sin cos tan asin acos atan sinh cosh tanh exp log log10 sqrt ceil floor "
            "degrees radians".split()
        )
    },
    "abs": (abs, 1),
    "round": (round, 1),
    **{n: (getattr(math, n), 2) for n in ("pow", "atan2", "hypot")},
    "max": (max, None),
    "min": (min, None),
    "random": (lambda: 0.0, 0),
}
#: penps functions that compute exactly what TENNCell's do
_SAME = set("sin cos tan asin acos atan sinh cosh tanh exp log log10 sqrt ceil floor abs".split())
_SAME |= {"atan2", "min", "max"}

#: A guard: True or False (decided now), or a condition
Guard = bool | ast.Expr


@dataclass
class _Scope:
    """What names mean in a TENNCell expression: aliases first, then constants, then
    variables (TENNCell's order)."""

    variables: dict[str, int]
    constants: dict[str, float]
    aliases: dict[str, ast.Expr]
    #: the imports' aliases, each with its ports (inputs and outputs): ``alias.port``
    imports: dict[str, frozenset[str]] = field(default_factory=dict)


class _Expr:
    """Recursive descent over TENNCell's expression and condition grammar
    (nnc/parser/parser.py): ``+ -`` < ``* /`` < unary ``-`` < atoms; ``||`` < ``&&`` <
    ``!`` (of a comparison or a bracketed condition) < ``a OP b``."""

    def __init__(self, text: LStr, scope: _Scope, what: str):
        self.text, self.scope, self.what = text, scope, what
        self.toks: list[tuple[str, str, int]] = []  # kind, text, offset
        pos = 0
        while pos < len(text):
            m = _TOKEN.match(text, pos)
            if m is None or m.end() == pos:
                if text[pos:].strip() == "":
                    break
                at = pos + len(text[pos:]) - len(text[pos:].lstrip())
                raise _Bad("E0703", f"{what}: unexpected `{text[at]}`", text.at(at))
            kind = m.lastgroup or ""
            self.toks.append((kind, m.group(kind), m.start(kind)))
            pos = m.end()
        self.toks.append(("end", "", len(text)))
        self.i = 0

    # -- tokens

    def peek(self, k: int = 0) -> tuple[str, str, int]:
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def fail(self, expected: str) -> _Bad:
        kind, word, at = self.peek()
        got = "the end" if kind == "end" else f"`{word}`"
        return _Bad("E0703", f"{self.what}: expected {expected}, found {got}", self.text.at(at))

    def accept(self, word: str) -> bool:
        if self.peek()[0] == "op" and self.peek()[1] == word:
            self.i += 1
            return True
        return False

    def expect(self, word: str) -> None:
        if not self.accept(word):
            raise self.fail(f"`{word}`")

    def span(self, start: int, end: int) -> Span:
        return self.text.at(start, max(end - start, 1))

    def end_of(self, j: int) -> int:
        _, word, at = self.toks[j]
        return at + len(word)

    # -- numbers

    def _left(self, ops: str, operand: Callable[[], ast.Expr]) -> ast.Expr:
        """``operand (op operand)*`` for the operators ``ops``, left-associative."""
        left = operand()
        while self.peek()[0] == "op" and self.peek()[1] in ops:
            op = self.peek()[1]
            self.i += 1
            right = operand()
            left = ast.Binary(_join(left.span, right.span), op, left, right)
        return left

    def expr(self) -> ast.Expr:
        return self._left("+-", self.term)

    def term(self) -> ast.Expr:
        return self._left("*/", self.factor)

    def factor(self) -> ast.Expr:
        kind, word, at = self.peek()
        if kind == "num":
            self.i += 1
            return ast.Num(self.span(at, at + len(word)), float(word))
        if kind == "op" and word == "-":
            self.i += 1
            inner = self.factor()
            return ast.Unary(_join(self.span(at, at + 1), inner.span), "-", inner)
        if kind == "op" and word == "(":
            self.i += 1
            inner = self.expr()
            self.expect(")")
            return inner
        if kind == "name":
            self.i += 1
            span = self.span(at, at + len(word))
            if self.accept("("):
                args: list[ast.Expr] = []
                if not self.accept(")"):
                    args.append(self.expr())
                    while self.accept(","):
                        args.append(self.expr())
                    self.expect(")")
                return self.call(word, args, _join(span, self.span(at, self.end_of(self.i - 1))))
            return self.name(word, span)
        raise self.fail("a number, a name or `(`")

    def name(self, word: str, span: Span) -> ast.Expr:
        s = self.scope
        if "." in word:
            const = word.replace(".", "__")
            if const in s.constants:
                return ast.Num(span, s.constants[const])
            head, _, tail = word.partition(".")
            if head not in s.imports:
                raise _Bad(
                    "E0705",
                    f"`{word}`: there is no import `{head}`"
                    + (" here (an import's value is read by rules only)" if not s.imports else ""),
                    span,
                )
            if tail not in s.imports[head]:
                ports = ", ".join(sorted(s.imports[head])) or "none"
                raise _Bad(
                    "E0705",
                    f"`{word}` is not an input or output of import `{head}` (its ports: {ports})",
                    span,
                )
            return ast.Name(span, word)
        if word in s.aliases:
            return replace(s.aliases[word], span=span)
        if word in s.constants:
            return ast.Num(span, s.constants[word])
        if word in s.variables:
            return ast.Name(span, word)
        raise _Bad("E0705", f"`{word}` is not a variable, a constant or an alias", span)

    def call(self, func: str, args: list[ast.Expr], span: Span) -> ast.Expr:
        entry = _PY_FUNCTIONS.get(func)
        if entry is None:
            raise _Bad("E0706", f"unknown function `{func}`", span)
        arity = entry[1]
        if arity is not None and len(args) != arity:
            raise _Bad("E0706", f"`{func}` takes {arity} argument(s), not {len(args)}", span)
        if arity is None and not args:
            raise _Bad("E0706", f"`{func}` takes at least one argument", span)
        if func == "random":
            raise _Bad(
                "E0707",
                "`random()` is refused: TENNCell draws it unseeded, so no run can be reproduced",
                span,
            )
        if all(isinstance(a, ast.Num) for a in args):
            return ast.Num(span, _py_call(func, [a.value for a in args], span))  # type: ignore[attr-defined]
        if func in _SAME:
            return ast.Call(span, func, tuple(args))
        if func == "pow":
            return ast.Binary(span, "^", args[0], args[1])
        if func == "round":
            return _round(args[0], span)
        if func in ("degrees", "radians"):  # x * radToDeg, x * degToRad: CPython's factors
            factor = 180.0 / math.pi if func == "degrees" else math.pi / 180.0
            return ast.Binary(span, "*", args[0], ast.Num(span, factor))
        raise _Bad(
            "E0707",
            f"`{func}` of a value known only at run time has no exact penps form",
            span,
            "penps has no function that gives Python's `math.hypot` bit for bit",
        )

    # -- conditions

    def condition(self) -> Guard:
        left = self.conjunction()
        while self.accept("||"):
            left = _or(left, self.conjunction())
        return left

    def conjunction(self) -> Guard:
        left = self.atom()
        while self.accept("&&"):
            left = _and(left, self.atom())
        return left

    def atom(self) -> Guard:
        kind, word, at = self.peek()
        if kind == "op" and word == "!":
            self.i += 1
            return _not(self.literal(), self.span(at, at + 1))
        return self.literal()

    def literal(self) -> Guard:
        kind, word, _ = self.peek()
        if kind == "name" and word.lower() in ("true", "false"):
            self.i += 1
            return word.lower() == "true"
        if kind == "op" and word == "(":
            start = self.i
            try:  # `(a + b) > c` is a comparison; `(a > b || c)` a bracketed condition
                return self.comparison()
            except _Bad:
                self.i = start + 1
            inner = self.condition()
            self.expect(")")
            return inner
        return self.comparison()

    def comparison(self) -> ast.Expr:
        left = self.expr()
        kind, op, _ = self.peek()
        if kind != "op" or op not in ast.COMPARISONS:
            raise self.fail("a comparison (`< <= > >= == !=`)")
        self.i += 1
        right = self.expr()
        return ast.Binary(_join(left.span, right.span), op, left, right)

    def done(self) -> None:
        if self.peek()[0] != "end":
            raise self.fail("the end")


def _round(x: ast.Expr, at: Span) -> ast.Expr:
    """Python's ``round(x)`` (half to even) of a run-time value, exactly:
    ``f + (r > 0.5) + (r == 0.5) * (f - 2 * floor(f / 2) == 1)`` with ``f = floor(x)`` and
    ``r = x - f`` (exact: Sterbenz, or ``x`` whole; a tie rounded to 0.5 is one whose
    answer is the same). A non-finite x gives nan: a runtime error, where Python raises."""

    def b(op: str, left: ast.Expr, right: ast.Expr) -> ast.Expr:
        return ast.Binary(at, op, left, right)

    def n(v: float) -> ast.Expr:
        return ast.Num(at, v)

    f = ast.Call(at, "floor", (x,), func_span=at)
    r = b("-", x, f)
    odd = b("==", b("-", f, b("*", n(2.0), ast.Call(at, "floor", (b("/", f, n(2.0)),)))), n(1.0))
    return b("+", b("+", f, b(">", r, n(0.5))), b("*", b("==", r, n(0.5)), odd))


def _join(a: Span, b: Span) -> Span:
    return Span(a.file, a.line, a.col, b.end_line, b.end_col)


def _and(a: Guard, b: Guard) -> Guard:
    if a is True or b is False:
        return b
    if b is True or a is False:
        return a
    assert isinstance(a, ast.Expr) and isinstance(b, ast.Expr)
    return ast.Binary(_join(a.span, b.span), "and", a, b)


def _or(a: Guard, b: Guard) -> Guard:
    if a is True or b is False:
        return a
    if b is True or a is False:
        return b
    assert isinstance(a, ast.Expr) and isinstance(b, ast.Expr)
    return ast.Binary(_join(a.span, b.span), "or", a, b)


def _not(a: Guard, span: Span | None = None) -> Guard:
    if isinstance(a, bool):
        return not a
    return ast.Unary(_join(span, a.span) if span is not None else a.span, "not", a)


def _py_call(func: str, args: list[float], span: Span) -> float:
    f, _ = _PY_FUNCTIONS[func]
    try:
        return float(f(*args))
    except (ValueError, OverflowError, ZeroDivisionError, TypeError) as e:
        raise _Bad("E0708", f"`{func}` of {', '.join(map(repr, args))}: {e}", span) from None


def evaluate(e: ast.Expr, values: dict[str, float]) -> float:
    """An expression's value now, with Python's floats (TENNCell's loader does the same)."""
    try:
        if isinstance(e, ast.Num):
            return e.value
        if isinstance(e, ast.Name):
            return values[e.name]
        if isinstance(e, ast.Unary):
            return -evaluate(e.operand, values)
        if isinstance(e, ast.Binary):
            a, b = evaluate(e.left, values), evaluate(e.right, values)
            if e.op == "^":
                return math.pow(a, b)
            return {"+": a + b, "-": a - b, "*": a * b}[e.op] if e.op != "/" else a / b
        if isinstance(e, ast.Call):
            return _py_call(e.func, [evaluate(a, values) for a in e.args], e.span)
    except (ZeroDivisionError, OverflowError, ValueError) as x:
        raise _Bad("E0708", f"this value cannot be computed: {x}", e.span) from None
    raise TypeError(f"not an expression: {e!r}")


# ---------------------------------------------------------------- the module


@dataclass
class _Rule:
    guard: Guard
    production: ast.Expr
    consumer: str
    span: Span
    producer_text: str  # a state name for an FSM transition


@dataclass
class _Import:
    """``imports: [{module, as, connections}]``: the imported module (read), its alias,
    and the value each of its inputs is given (a number, or a name of the importing
    module: its variable or another import's ``alias.port``)."""

    alias: str
    module: _Reader
    given: dict[str, ast.Expr]
    span: Span


class _Reader:
    def __init__(
        self,
        file: str,
        stack: tuple[Path, ...] = (),
        texts: dict[str, str] | None = None,
    ):
        self.file = file
        self.values: dict[str, float] = {}  # variable -> initial value, declaration order
        self.decl_at: dict[str, Span] = {}
        self.inputs: list[str] = []
        self.outputs: list[str] = []
        self.scope = _Scope({}, {}, {})
        self.rules: list[_Rule] = []
        self.zero = False
        self.imports: list[_Import] = []
        #: the files being read, importer first (a cycle of imports is refused)
        self.stack = stack or (Path(file).resolve(),)
        #: every file read (for diagnostics in an imported file)
        self.texts: dict[str, str] = {} if texts is None else texts

    def whole(self, data: Any) -> Span:
        return data.span if isinstance(data, (LMap, LSeq)) else Span(self.file, 1, 1, 1, 2)

    def key_at(self, m: LMap, key: str) -> Span:
        return m.keys_at.get(key, m.span)

    # -- sections

    def module(self, data: Any) -> ast.System:
        if not isinstance(data, LMap):
            raise _Bad("E0702", "a TENNCell model is a YAML mapping", self.whole(data))
        for key in data:
            if key not in SECTIONS:
                raise _Bad(
                    "E0709",
                    f"unknown section `{key}`",
                    self.key_at(data, key),
                    "TENNCell's sections: " + ", ".join(SECTIONS),
                )
        module = data.get("module") or LMap()
        if not isinstance(module, LMap):
            raise _Bad("E0702", "`module` must be a mapping", self.key_at(data, "module"))
        for key in module:
            if key not in _MODULE_KEYS:
                raise _Bad("E0709", f"unknown key `module.{key}`", self.key_at(module, key))
        zero = module.get("zero_reset_mode", False)
        if not isinstance(zero, bool):
            raise _Bad(
                "E0702",
                "`module.zero_reset_mode` must be true or false",
                module.keys_at["zero_reset_mode"],
            )
        self.zero = zero
        self.constants(data.get("constants"))
        cells = _as_list(data.get("cells"))
        for i, cell in enumerate(cells):
            self.cell(cell, cells.items_at[i] if isinstance(cells, LSeq) else data.span)
        self.import_section(data.get("imports"), data)
        fsm = _as_list(data.get("fsm"))
        states = self.fsm_constants(fsm)
        self.alias_section(data.get("aliases"))
        for item in self.expand(data.get("rules")):
            self.rules += self.lower(item, True, None)
        for f, state_map in zip(fsm, states, strict=True):
            self.rules += self.lower_fsm(f, state_map)
        if self.imports:
            return _composed(self, data.span, _module_name(module, self.file))
        return self.system(data, module, zero)

    # -- imports

    def import_section(self, data: Any, doc: LMap) -> None:
        """Read every imported module (each its own instance), then what each of their
        inputs is given."""
        if data is None:
            return
        if not isinstance(data, list):
            raise _Bad("E0702", "`imports` must be a list", self.key_at(doc, "imports"))
        places = data.items_at if isinstance(data, LSeq) else [self.whole(data)] * len(data)
        read: list[tuple[LMap, str, _Reader, Span]] = []
        for item, at in zip(data, places, strict=True):
            if not isinstance(item, LMap):
                raise _Bad("E0704", "an import is a mapping {module, as, connections}", at)
            for key in item:
                if key not in ("module", "as", "connections"):
                    raise _Bad(
                        "E0709",
                        f"unknown key `{key}` in an import (module, as, connections)",
                        item.keys_at[key],
                    )
            module, alias = item.get("module"), item.get("as")
            if not isinstance(module, LStr) or not module.strip():
                raise _Bad("E0704", "an import needs `module: FILE.yaml`", item.span)
            if not isinstance(alias, LStr) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", alias):
                where = alias.at(0, len(alias)) if isinstance(alias, LStr) else item.span
                raise _Bad("E0704", "an import needs `as: NAME` (a name)", where)
            if any(a == alias for _, a, _, _ in read):
                raise _Bad("E0704", f"a second import `{alias}`", alias.at(0, len(alias)))
            read.append((item, str(alias), self.read_import(module), at))
        self.scope.imports = {a: frozenset(r.inputs) | frozenset(r.outputs) for _, a, r, _ in read}
        for item, alias, child, at in read:
            self.imports.append(_Import(alias, child, self.connections(item, alias, child), at))

    def read_import(self, module: LStr) -> _Reader:
        where = module.at(0, len(module))
        name = str(Path(self.file).parent / module.strip())
        target = Path(name).resolve()
        if target in self.stack:
            chain = [p.name for p in self.stack[self.stack.index(target) :]] + [target.name]
            raise _Bad("E0704", "a cycle of imports: " + " -> ".join(chain), where)
        try:
            text = target.read_text(encoding="utf-8-sig")
        except OSError as e:
            raise _Bad("E0704", f"cannot read `{module}`: {e.strerror}", where) from None
        self.texts[name] = text
        child = _Reader(name, (*self.stack, target), self.texts)
        child.module(_included(load_yaml(text, name), Path(name), (target,)))
        return child

    def connections(self, item: LMap, alias: str, child: _Reader) -> dict[str, ast.Expr]:
        """The value each input of ``child`` is given: a number, a variable or constant of
        this module, or another import's port (as before the step); 0 if not connected."""
        conns = item.get("connections")
        if conns is not None and not isinstance(conns, LMap):
            raise _Bad("E0704", "`connections` maps inputs to values", item.keys_at["connections"])
        given: dict[str, ast.Expr] = {}
        conns = conns or LMap()
        for port, value in conns.items():
            at = conns.keys_at[port]
            if port not in child.inputs:
                ins = ", ".join(child.inputs) or "none"
                raise _Bad(
                    "E0704", f"`{port}` is not an input of import `{alias}` (its inputs: {ins})", at
                )
            if isinstance(value, LStr):
                at = value.at(0, len(value))
            if value is None:
                given[port] = ast.Num(at, 0.0)
            elif isinstance(value, bool) or not isinstance(value, (int, float, str)):
                raise _Bad("E0704", f"connection `{port}` must be a name or a number", at)
            elif isinstance(value, (int, float)) or _number(str(value)) is not None:
                number = float(value) if not isinstance(value, str) else _number(value)
                if number is None or not math.isfinite(number):
                    raise _Bad("E0704", f"connection `{port}` must be a finite number", at)
                given[port] = ast.Num(at, number)
            else:
                word = str(value).strip()
                if not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)?", word):
                    raise _Bad("E0704", f"connection `{port}`: `{word}` is not a name", at)
                if "." not in word and word not in self.values and word not in self.scope.constants:
                    raise _Bad(
                        "E0705",
                        f"connection `{port}`: `{word}` is not a variable or a constant",
                        at,
                    )
                given[port] = _Expr(_lstr(word, at.file, at.line, at.col, True), self.scope,
                                    f"connection `{port}`").name(word, at)  # fmt: skip
        for port in child.inputs:
            given.setdefault(port, ast.Num(item.span, 0.0))
        return {port: given[port] for port in child.inputs}

    def constants(self, data: Any) -> None:
        if data is None:
            return
        if not isinstance(data, LMap):
            raise _Bad("E0702", "`constants` must be a mapping", self.whole(data))
        for key, value in data.items():
            span = data.keys_at[key]
            if isinstance(value, LStr):
                p = _Expr(value, _Scope({}, self.scope.constants, {}), f"constant `{key}`")
                e = p.expr()
                p.done()
                self.scope.constants[str(key)] = evaluate(e, {})
            elif isinstance(value, (int, float)) and not isinstance(value, bool):
                self.scope.constants[str(key)] = float(value)
            else:
                raise _Bad("E0702", f"constant `{key}` must be a number or an expression", span)

    def cell(self, cell: Any, span: Span) -> None:
        if not isinstance(cell, LMap):
            raise _Bad("E0702", "a cell must be a mapping", span)
        if not isinstance(cell.get("id"), int) or isinstance(cell.get("id"), bool):
            raise _Bad("E0702", "a cell needs a numeric `id`", cell.span)
        for item in self.expand(cell.get("contents")):
            if isinstance(item, LMap):
                name, value = item.get("name"), item.get("value")
                if not isinstance(name, str) or not isinstance(value, (int, float, str)):
                    raise _Bad("E0702", "a content needs a `name` and a `value`", item.span)
                self.declare(LStr(name) if not isinstance(name, LStr) else name, float(value))
            elif isinstance(item, LStr):
                self.assignments(item)
            else:
                raise _Bad("E0702", "a content is `x = value, ...` or {name, value}", span)
        for key, into in (("input", self.inputs), ("output", self.outputs)):
            for name in self.expand(cell.get(key)):
                if not isinstance(name, LStr) or name not in self.values:
                    where = name.at(0, len(name)) if isinstance(name, LStr) else cell.span
                    raise _Bad("E0705", f"{key} `{name}` is not a variable declared before", where)
                if name not in into:
                    into.append(str(name))

    def assignments(self, text: LStr) -> None:
        """``x = 1, y = x + 2``: each value evaluated now (earlier contents only)."""
        start = 0
        depth = 0
        parts: list[tuple[int, int]] = []
        for i, c in enumerate(text):
            depth += c == "("
            depth -= c == ")"
            if c == "," and depth == 0:
                parts.append((start, i))
                start = i + 1
        parts.append((start, len(text)))
        known = dict(self.values)
        for a, b in parts:
            piece = text[a:b]
            name, eq, value = piece.partition("=")
            lead = a + len(piece) - len(piece.lstrip())
            if not eq or not re.fullmatch(r"\s*[A-Za-z_][A-Za-z0-9_]*\s*", name):
                raise _Bad("E0703", "expected `name = value`", text.at(lead, max(b - lead, 1)))
            sub = text[a + len(name) + 1 : b]
            value_text = _lstr(
                sub, text.file, text.line, text.col + a + len(name) + 1, text.one_line
            )
            scope = _Scope({n: 0 for n in known}, self.scope.constants, self.scope.aliases)
            p = _Expr(value_text, scope, f"the value of `{name.strip()}`")
            e = p.expr()
            p.done()
            self.declare(
                _lstr(name.strip(), text.file, text.line, text.col + lead, text.one_line),
                evaluate(e, known),
            )

    def declare(self, name: LStr, value: float) -> None:
        span = name.at(0, len(name)) if isinstance(name, LStr) and hasattr(name, "file") else None
        span = span or Span(self.file, 1, 1, 1, 2)
        if name in self.values:
            first = self.decl_at[name]
            raise _Bad(
                "E0710",
                f"`{name}` has an initial value already",
                span,
                f"first given at {first.line}:{first.col}; TENNCell allows one per variable",
            )
        self.values[str(name)] = value
        self.decl_at[str(name)] = span
        self.scope.variables[str(name)] = len(self.scope.variables)

    def alias_section(self, data: Any) -> None:
        if data is None:
            return
        if not isinstance(data, LMap):
            raise _Bad("E0702", "`aliases` must be a mapping", self.whole(data))
        for key, target in data.items():
            if not isinstance(target, LStr):
                raise _Bad("E0702", f"alias `{key}` must name a variable", data.keys_at[key])
            p = _Expr(target, self.scope, f"alias `{key}`")
            e = p.factor()
            p.done()
            if not isinstance(e, (ast.Name, ast.Num)):
                raise _Bad(
                    "E0702", f"alias `{key}` must name a variable", target.at(0, len(target))
                )
            self.scope.aliases[str(key)] = e

    # -- repeat

    def expand(self, items: Any, bindings: dict[str, int] | None = None) -> list[Any]:
        """A list with its ``repeat`` items written out (``${i}``, ``${i+1}``, nested)."""
        bindings = bindings or {}
        if items is None:
            return []
        seq = items if isinstance(items, list) else [items]
        out: list[Any] = []
        for item in seq:
            if isinstance(item, LMap) and set(item) == {"repeat"}:
                out += self.repeat(item["repeat"], bindings, item.span)
            else:
                out.append(_substitute(item, bindings) if bindings else item)
        return out

    def repeat(self, r: Any, bindings: dict[str, int], span: Span) -> list[Any]:
        if not isinstance(r, LMap) or set(r) - {"var", "range", "body"}:
            raise _Bad("E0711", "a repeat is {var, range, body}", span)
        var, rng, body = r.get("var"), r.get("range"), r.get("body")
        if not isinstance(var, str) or not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", var):
            raise _Bad("E0711", "repeat.var must be a name", r.span)
        if var in bindings:
            raise _Bad("E0711", f"repeat variable `{var}` hides an enclosing one", r.span)
        if not (
            isinstance(rng, list)
            and len(rng) in (2, 3)
            and all(isinstance(v, int) and not isinstance(v, bool) for v in rng)
        ):
            raise _Bad("E0711", "repeat.range is [start, end] or [start, end, step]", r.span)
        start, end = rng[0], rng[1]
        step = rng[2] if len(rng) == 3 else 1
        if step == 0 or (end - start) * step < 0 or (end - start) % step:
            raise _Bad("E0711", "repeat.range: the step must reach the end exactly", r.span)
        if not isinstance(body, list):
            raise _Bad("E0711", "repeat.body must be a list", r.span)
        out: list[Any] = []
        for v in range(start, end + (1 if step > 0 else -1), step):
            out += self.expand(body, {**bindings, var: v})
        return out

    # -- rules

    def rule_string(self, text: LStr, scope: _Scope) -> _Rule:
        p = _Expr(text, scope, "this rule")
        # `guard | producer -> consumer` (or `guard : ...`): the guard ends at the first
        # single `|` or `:` outside brackets
        depth, split = 0, None
        for j, (kind, word, _) in enumerate(p.toks):
            if kind == "op" and word in "()":
                depth += 1 if word == "(" else -1
            elif kind == "op" and word in ("|", ":") and depth == 0:
                split = j
                break
        guard: Guard = True
        if split is not None:
            p.toks, rest = p.toks[:split] + [("end", "", p.toks[split][2])], p.toks[split + 1 :]
            guard = p.condition()
            p.done()
            p.toks, p.i = rest, 0
        start = p.peek()[2]
        production = p.expr()
        producer_text = text[start : p.peek()[2]].strip()
        p.expect("->")
        kind, word, at = p.peek()
        if kind != "name":
            raise p.fail("the consumer (a variable)")
        p.i += 1
        p.done()
        consumer = self.consumer(word, text.at(at, len(word)))
        return _Rule(guard, production, consumer, text.at(0, len(text)), producer_text)

    def consumer(self, word: str, span: Span) -> str:
        if word not in self.values:
            raise _Bad("E0712", f"the consumer `{word}` is not a variable of the model", span)
        if word in self.inputs:
            raise _Bad("E0712", f"the consumer `{word}` is an input: inputs are only read", span)
        return word

    def structured(self, item: LMap, scope: _Scope) -> _Rule:
        g = item.get("guard", True)
        guard: Guard
        if isinstance(g, bool):
            guard = g
        elif isinstance(g, LStr):
            p = _Expr(g, scope, "this guard")
            guard = p.condition()
            p.done()
        else:
            raise _Bad("E0702", "a guard is a condition or true/false", item.span)
        prod = item.get("producer")
        if isinstance(prod, (int, float)) and not isinstance(prod, bool):
            s = item.span
            prod = _lstr(repr(float(prod)), self.file, s.line, s.col, False)
        if not isinstance(prod, LStr):
            raise _Bad("E0702", "a rule needs a `producer` expression", item.span)
        p = _Expr(prod, scope, "this producer")
        production = p.expr()
        p.done()
        cons = item.get("consumer")
        where = cons.at(0, len(cons)) if isinstance(cons, LStr) else item.span
        if not isinstance(cons, str):
            raise _Bad("E0712", "a rule needs a `consumer` variable", item.span)
        return _Rule(guard, production, self.consumer(cons, where), item.span, str(prod).strip())

    def lower(self, item: Any, top: bool, scope: _Scope | None, guard: Guard = True) -> list[_Rule]:
        """One rule item (a string, a structured rule, an if block) as rules."""
        scope = scope or self.scope
        if isinstance(item, LStr):
            r = self.rule_string(item, scope)
            return [replace(r, guard=_and(guard, r.guard))]
        if isinstance(item, LMap) and "if" in item:
            cond = item["if"]
            if not isinstance(cond, (LStr, bool)):
                raise _Bad("E0702", "`if` takes a condition", item.span)
            if isinstance(cond, LStr):
                p = _Expr(cond, scope, "this condition")
                c: Guard = p.condition()
                p.done()
            else:
                c = cond
            if "then" not in item:
                raise _Bad("E0702", "an `if` needs `then`", item.span)
            out: list[_Rule] = []
            for sub in _as_list(item.get("then")):
                out += self.lower(sub, top, scope, _and(guard, c))
            if "else" in item:
                for sub in _as_list(item.get("else")):
                    out += self.lower(sub, top, scope, _and(guard, _not(c)))
            return out
        if isinstance(item, LMap):
            r = self.structured(item, scope)
            return [replace(r, guard=_and(guard, r.guard))]
        raise _Bad(
            "E0702",
            "a rule is a string, {guard, producer, consumer} or an if block",
            self.whole(item),
        )

    # -- fsm

    def fsm_constants(self, fsm: list[Any]) -> list[dict[str, float]]:
        out: list[dict[str, float]] = []
        names: set[str] = set()
        for f in fsm:
            if not isinstance(f, LMap) or not all(
                k in f for k in ("name", "variable", "initial", "states")
            ):
                raise _Bad("E0702", "an fsm has name, variable, initial and states", self.whole(f))
            name, var = str(f["name"]), f["variable"]
            if name in names:
                raise _Bad("E0702", f"a second fsm `{name}`", f.keys_at["name"])
            names.add(name)
            if var not in self.values:
                raise _Bad(
                    "E0705", f"fsm variable `{var}` is not a variable", f.keys_at["variable"]
                )
            states: dict[str, float] = {}
            for k, s in enumerate(_as_list(f["states"])):
                if not isinstance(s, LMap) or len(s) != 1:
                    raise _Bad("E0702", "each state is a one-key mapping", f.span)
                state = str(next(iter(s)))
                if state in states:
                    raise _Bad("E0702", f"state `{state}` twice in fsm `{name}`", s.span)
                states[state] = float(k)
                const = f"{name}__{state}"
                if const in self.scope.constants:
                    raise _Bad("E0702", f"the fsm constant `{const}` is a constant already", s.span)
                self.scope.constants[const] = float(k)
            if f["initial"] not in states:
                raise _Bad(
                    "E0702",
                    f"fsm `{name}`: initial state `{f['initial']}` is not declared",
                    f.keys_at["initial"],
                )
            self.values[str(var)] = states[str(f["initial"])]
            out.append(states)
        return out

    def lower_fsm(self, f: LMap, states: dict[str, float]) -> list[_Rule]:
        var = str(f["variable"])
        scope = _Scope(
            self.scope.variables,
            {**self.scope.constants, **states},
            self.scope.aliases,
            self.scope.imports,
        )
        rules: list[_Rule] = []
        for s in _as_list(f["states"]):
            state = str(next(iter(s)))
            body = s[state] or LMap()
            span = s.keys_at[state]
            here = ast.Binary(span, "==", ast.Name(span, var), ast.Num(span, states[state]))
            mine: list[_Rule] = []
            items = body.get("rules") if isinstance(body, LMap) else None
            for item in self.expand(items):
                mine += self.lower(item, False, scope, here)
            for i, r in enumerate(mine):  # a transition: `STATE -> var`
                if r.consumer == var and r.producer_text in states:
                    idx = states[r.producer_text]
                    at = r.production.span
                    zero = ast.Binary(at, "*", ast.Name(at, var), ast.Num(at, 0.0))
                    mine[i] = replace(r, production=ast.Binary(at, "+", zero, ast.Num(at, idx)))
            writes = [i for i, r in enumerate(mine) if r.consumer == var]
            for n, i in enumerate(writes):  # the last write in YAML order wins
                g = mine[i].guard
                for later in writes[n + 1 :]:
                    g = _and(g, _not(mine[later].guard))
                mine[i] = replace(mine[i], guard=g)
            rules += mine
        return rules

    # -- the system

    def system(self, data: LMap, module: LMap, zero: bool) -> ast.System:
        at = data.span
        decls = tuple(
            ast.VarDecl(n, ast.VAR, ast.Num(self.decl_at[n], v), self.decl_at[n])
            for n, v in self.values.items()
        )
        programs = tuple(
            ast.Program(
                production=r.production,
                targets=(ast.Target(1.0, r.consumer, r.span),),
                span=r.span,
                guard=r.guard if isinstance(r.guard, ast.Expr) else None,
            )
            for r in self.rules
            if r.guard is not False  # a rule that never fires changes nothing
        )
        if zero:  # TENNCell's zero-reset consumes nothing: an input read is given back
            kept: dict[str, Span] = {}
            for r in self.rules:
                if r.guard is not False:
                    for v in _names(r.production):
                        if v in self.inputs:
                            kept.setdefault(v, r.span)
            programs = tuple(_keep(v, at) for v, at in kept.items()) + programs
        name = _module_name(module, self.file)
        skin = ast.Membrane(
            name="cell",
            span=at,
            name_span=at,
            mode=ast.PARALLEL,
            decls=decls,
            programs=programs,
            zero_reset=zero,
        )
        host = ast.Host(
            at,
            inputs=tuple(ast.Name(self.decl_at[n], n) for n in self.inputs),
            outputs=tuple(ast.Name(self.decl_at[n], n) for n in self.outputs),
        )
        return ast.System(name, at, skin, host=host, source_format="tenncell")


def _keep(v: str, at: Span, guard: ast.Expr | None = None) -> ast.Program:
    """``v -> 1|v``: what the step's productions consume of ``v`` is given back."""
    return ast.Program(ast.Name(at, v), (ast.Target(1.0, v, at),), at, guard=guard)


def _module_name(module: LMap, file: str) -> str:
    name = module.get("name") or Path(file).stem
    return re.sub(r"[^A-Za-z0-9_]", "_", str(name)) or "model"


def _number(text: str) -> float | None:
    """A connection written as a number (TENNCell reads numbers before names)."""
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def _prefixed(e: ast.Expr, prefix: str) -> ast.Expr:
    """``e`` with every name an instance's: ``prefix + name``."""
    return ast.renamed(e, lambda n: prefix + n) if prefix else e


def _names(e: ast.Expr) -> list[str]:
    """The names ``e`` reads, each once, in order."""
    return list(dict.fromkeys(n.name for n in ast.names_in(e)))


def _composed(root: _Reader, span: Span, name: str) -> ast.System:
    """A module with imports, as one penps system whose host sample is one TENNCell step.

    TENNCell's step of a module: its imports are given their inputs (from the module's
    values before the step), every import steps (its own imports first), then the
    module's rules fire, reading the imports' new values. Each instance is written out,
    its names prefixed by its path of aliases (``sensor0.level``, ``mid.g.b``), in one
    ``parallel`` membrane, and a sample runs ``2H + 1`` steps (H: the depth of imports),
    each step one phase, counted by ``phase`` (restored to 0 before each sample):

    - phase ``d`` (``d < H``): the instances at depth ``d`` give their imports' inputs
      their values (``S + 0 * IN -> 1|IN``: IN consumed, then given S; a source S read so
      is given back, ``S -> 1|S``, unless it is given a value itself in that phase);
    - phase ``2H - d``: the rules of the instances at depth ``d`` (deepest first), each
      guarded by ``phase == k`` as well as its own guard. TENNCell never consumes an
      import's value that a rule reads (``alias.port``), nor anything in zero-reset mode
      but by the reset: each such value read by a production is given back
      (``v -> 1|v``); a zero-reset instance's own variables but its inputs are consumed
      first (``0 * v -> 1|v``, ahead of the rules), which is TENNCell's reset.

    Every value is TENNCell's exactly: ``0 + S + (+-0)`` is S, ``0 + (+-0) + p`` is p
    (the sign of a zero aside), and in a phase only that phase's programs apply.
    """
    instances: list[tuple[str, _Reader, int]] = []

    def walk(m: _Reader, prefix: str, depth: int) -> None:
        instances.append((prefix, m, depth))
        for imp in m.imports:
            walk(imp.module, f"{prefix}{imp.alias}.", depth + 1)

    walk(root, "", 0)
    height = max(d for _, _, d in instances)
    taken = {prefix + v for prefix, m, _ in instances for v in m.values}
    phase = "phase"
    while phase in taken:
        phase = "_" + phase
    decls = [
        ast.VarDecl(prefix + v, ast.VAR, ast.Num(m.decl_at[v], x), m.decl_at[v])
        for prefix, m, _ in instances
        for v, x in m.values.items()
    ]
    decls.append(ast.VarDecl(phase, ast.VAR, ast.Num(span, 0.0), span))

    def at_phase(k: int, at: Span, guard: ast.Expr | None = None) -> ast.Expr:
        here = ast.Binary(at, "==", ast.Name(at, phase), ast.Num(at, float(k)))
        return here if guard is None else ast.Binary(at, "and", here, guard)

    def program(prod: ast.Expr, target: str, at: Span, guard: ast.Expr | None) -> ast.Program:
        return ast.Program(prod, (ast.Target(1.0, target, at),), at, guard=guard)

    def zero_times(v: str, at: Span) -> ast.Expr:
        return ast.Binary(at, "*", ast.Num(at, 0.0), ast.Name(at, v))

    programs = [program(ast.Binary(span, "+", ast.Name(span, phase), ast.Num(span, 1.0)),
                        phase, span, None)]  # fmt: skip
    for d in range(height):  # phase d: inputs of the imports of the instances at depth d
        targets = {
            prefix + imp.alias + "." + port
            for prefix, m, depth in instances
            if depth == d
            for imp in m.imports
            for port in imp.given
        }
        kept: list[tuple[str, Span]] = []
        copies: list[ast.Program] = []
        for prefix, m, depth in instances:
            if depth != d:
                continue
            for imp in m.imports:
                for port, value in imp.given.items():
                    into = prefix + imp.alias + "." + port
                    source = _prefixed(value, prefix)
                    at = value.span
                    prod = ast.Binary(at, "+", source, zero_times(into, at))
                    copies.append(program(prod, into, imp.span, at_phase(d, imp.span)))
                    if isinstance(source, ast.Name) and source.name not in targets:
                        if all(source.name != k for k, _ in kept):
                            kept.append((source.name, at))
        for v, at in kept:
            programs.append(program(ast.Name(at, v), v, at, at_phase(d, at)))
        programs += copies
    for d in range(height, -1, -1):  # phase 2H - d: the rules at depth d
        k = 2 * height - d
        for prefix, m, depth in instances:
            if depth != d:
                continue
            rules = [r for r in m.rules if r.guard is not False]
            if m.zero:
                for v in m.values:
                    if v not in m.inputs:
                        at = m.decl_at[v]
                        programs.append(program(zero_times(prefix + v, at), prefix + v, at,
                                                at_phase(k, at)))  # fmt: skip
            kept = []
            for r in rules:
                for v in _names(r.production):
                    if ("." in v or (m.zero and v in m.inputs)) and all(v != x for x, _ in kept):
                        kept.append((v, r.span))
            for v, at in kept:
                programs.append(program(ast.Name(at, prefix + v), prefix + v, at, at_phase(k, at)))
            for r in rules:
                guard = _prefixed(r.guard, prefix) if isinstance(r.guard, ast.Expr) else None
                programs.append(program(_prefixed(r.production, prefix), prefix + r.consumer,
                                        r.span, at_phase(k, r.span, guard)))  # fmt: skip
    skin = ast.Membrane(
        name="cell",
        span=span,
        name_span=span,
        mode=ast.PARALLEL,
        decls=tuple(decls),
        programs=tuple(programs),
    )
    host = ast.Host(
        span,
        inputs=tuple(ast.Name(root.decl_at[n], n) for n in root.inputs),
        outputs=tuple(ast.Name(root.decl_at[n], n) for n in root.outputs),
        restore=(ast.Name(span, phase),),
        steps=2 * height + 1,
    )
    return ast.System(name, span, skin, host=host, source_format="tenncell")


def _as_list(x: Any) -> Any:
    if x is None:
        return LSeq()
    return x if isinstance(x, list) else [x]


_PLACE = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?:([+-])([0-9]+))?\}")


def _substitute(value: Any, bindings: dict[str, int]) -> Any:
    if isinstance(value, str):

        def one(m: re.Match[str]) -> str:
            name, sign, k = m.groups()
            if name not in bindings:
                raise _Bad("E0711", f"unknown repeat placeholder `{m.group()}`", _at(value))
            v = bindings[name] + (int(k) if sign == "+" else -int(k) if sign else 0)
            return str(v)

        whole = _PLACE.fullmatch(value)
        if whole is not None:
            return int(one(whole))
        text = _PLACE.sub(one, value)
        return value.derive(text) if isinstance(value, LStr) else text
    if isinstance(value, LSeq):
        out = LSeq(_substitute(v, bindings) for v in value)
        out.span, out.items_at = value.span, value.items_at
        return out
    if isinstance(value, LMap):
        m = LMap()
        m.span, m.keys_at = value.span, {}
        for k, v in value.items():
            key = _substitute(k, bindings)
            m[key] = _substitute(v, bindings)
            m.keys_at[key] = value.keys_at.get(k, value.span)
        return m
    return value


def _at(value: Any) -> Span:
    if isinstance(value, LStr) and hasattr(value, "file"):
        return value.at(0, len(value))
    return Span("<yaml>", 1, 1, 1, 2)


# ---------------------------------------------------------------- include


def _included(data: Any, path: Path, seen: tuple[Path, ...]) -> Any:
    """The document with its ``module.include`` fragments merged in (their lists first)."""
    if not isinstance(data, LMap):
        return data
    module = data.get("module")
    if not isinstance(module, LMap) or "include" not in module:
        return data
    names = module["include"]
    names = [names] if isinstance(names, str) else names
    merged = LMap()
    merged.span, merged.keys_at = data.span, {}
    for name in names:
        if not isinstance(name, LStr):
            raise _Bad("E0702", "module.include lists file names", module.keys_at["include"])
        target = (path.parent / name).resolve()
        if target in seen:
            raise _Bad("E0702", f"`{name}` includes itself", name.at(0, len(name)))
        try:
            text = target.read_text(encoding="utf-8")
        except OSError as e:
            where = name.at(0, len(name))
            raise _Bad("E0702", f"cannot read `{name}`: {e.strerror}", where) from None
        part = load_yaml(text, str(target))
        if not isinstance(part, LMap) or "module" in part:
            raise _Bad(
                "E0702",
                f"`{name}` is not a fragment (a mapping without `module`)",
                name.at(0, len(name)),
            )
        _merge(merged, part)
    rest = LMap()
    rest.span, rest.keys_at = data.span, data.keys_at
    for k, v in data.items():
        if k == "module":
            v2 = LMap({kk: vv for kk, vv in v.items() if kk != "include"})
            v2.span, v2.keys_at = v.span, v.keys_at
            v = v2
        rest[k] = v
    _merge(merged, rest)
    return merged


def _merge(into: LMap, part: LMap) -> None:
    for k, v in part.items():
        if k not in into:
            into[k] = v
            into.keys_at[k] = part.keys_at.get(k, part.span)
        elif k in _LIST_SECTIONS and isinstance(into[k], list) and isinstance(v, list):
            joined = LSeq([*into[k], *v])
            joined.span = into[k].span
            joined.items_at = [*getattr(into[k], "items_at", []), *getattr(v, "items_at", [])]
            into[k] = joined
        elif isinstance(into[k], LMap) and isinstance(v, LMap):
            _merge(into[k], v)
        elif into[k] != v:
            raise _Bad(
                "E0702", f"`{k}` is given twice, differently", part.keys_at.get(k, part.span)
            )


# ---------------------------------------------------------------- entry points


def parse(text: str, filename: str = "<string>") -> ast.System:
    """A TENNCell YAML model as a penps AST; raises CompileError (one diagnostic, with the
    YAML file's line and column)."""
    reader = _Reader(filename)
    try:
        data = load_yaml(text, filename)
        data = _included(data, Path(filename), (Path(filename).resolve(),))
        return reader.module(data)
    except _Bad as bad:
        raise CompileError([bad.diagnostic], {**reader.texts, filename: text}) from None


def parse_file(path: str | Path) -> tuple[ast.System, str]:
    text = Path(path).read_text(encoding="utf-8-sig")
    return parse(text, str(path)), text


def diagnostics_of(text: str, filename: str) -> Iterator[Diagnostic]:
    """The diagnostics of a model (at most one: reading stops at the first problem)."""
    try:
        parse(text, filename)
    except CompileError as e:
        yield from e.diagnostics
