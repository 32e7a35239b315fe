"""Lark's parse tree of a valid file -> the AST (:mod:`penps.ast`), spans included."""

from __future__ import annotations

import difflib
import math
from typing import Any

from lark import Token, Tree

from .. import ast
from ..diagnostics import Diagnostic, Span, error
from .grammar import MAX_EXPR_DEPTH, _tok_span, too_deep


def _tree_depth(t: Tree | Token) -> int:
    """Nesting depth of a parse tree, computed without recursion."""
    best = 0
    stack: list[tuple[Any, int]] = [(t, 1)]
    while stack:
        node, d = stack.pop()
        if isinstance(node, Tree):
            best = max(best, d)
            stack.extend((c, d + 1) for c in node.children)
    return best


def _meta_span(file: str, tree: Tree) -> Span:
    m = tree.meta
    if getattr(m, "empty", True):
        return Span(file, 0, 0, 0, 0)
    return Span(file, m.line, m.column, m.end_line, m.end_column)


class _Builder:
    """Turns Lark's parse tree into AST nodes; reports E0105/E0303/E0304 while at it."""

    def __init__(self, file: str, diags: list[Diagnostic]):
        self.file = file
        self.diags = diags

    def span(self, node: Tree | Token) -> Span:
        if isinstance(node, Token):
            return _tok_span(self.file, node)
        return _meta_span(self.file, node)

    # -- expressions

    def top_expr(self, t: Tree | Token) -> ast.Expr:
        """A whole expression, refused (E0006) if nested deeper than MAX_EXPR_DEPTH."""
        depth = _tree_depth(t)
        if depth > MAX_EXPR_DEPTH:
            span = self.span(t)
            self.diags.append(too_deep(span.file, span.line, span.col, depth))
            return ast.Num(span, 0.0)
        return self.expr(t)

    def expr(self, t: Tree | Token) -> ast.Expr:
        if isinstance(t, Token):  # only via inlined rules; never expected
            return (
                ast.Num(self.span(t), float(t))
                if t.type == "NUMBER"
                else ast.Name(self.span(t), str(t))
            )
        d = t.data
        span = self.span(t)
        if d == "number":
            return ast.Num(span, self.number(t.children[0]))
        if d == "name":
            return ast.Name(span, str(t.children[0]))
        if d == "iname":
            base, indices, _ = self.ref(t.children[0])
            return ast.Name(span, base, indices)
        if d == "neg":
            return ast.Unary(span, "-", self.expr(t.children[1]))
        if d == "negate":
            return ast.Unary(span, "not", self.expr(t.children[1]))
        if d in ("binary", "compare", "logic"):
            left, op, right = t.children
            return ast.Binary(span, str(op), self.expr(left), self.expr(right))
        if d == "call":
            fname = t.children[0]
            args = tuple(self.expr(a) for a in t.children[1:] if a is not None)
            return ast.Call(span, str(fname), args, func_span=self.span(fname))
        raise AssertionError(f"unknown expression node {d}")

    def number(self, tok: Any) -> float:
        value = float(str(tok))
        if not math.isfinite(value):
            self.diags.append(
                error(
                    "E0005",
                    f"the number `{tok}` is too large for double precision",
                    self.span(tok),
                    "the largest double is about 1.8e308",
                )
            )
            return 0.0
        return value

    def signed(self, t: Tree) -> float:
        toks = t.children
        value = self.number(toks[-1])
        return -value if len(toks) == 2 else value

    # -- structure

    def system(self, t: Tree) -> ast.System:
        name_tok = t.children[0]
        params: list[ast.Param] = []
        skins: list[ast.Membrane] = []
        hosts: list[tuple[Tree, ast.Host]] = []
        for item in t.children[1:]:
            if not isinstance(item, Tree):
                continue
            if item.data == "param_decl":
                for pd in item.children:
                    if isinstance(pd, Tree):
                        params.append(
                            ast.Param(
                                str(pd.children[0]), self.signed(pd.children[1]), self.span(pd)
                            )
                        )
            elif item.data == "membrane":
                skins.append(self.membrane(item))
            elif item.data == "host":
                host = self.host(item)
                if hosts:
                    first = hosts[0][0]
                    self.diags.append(
                        error(
                            "E0304",
                            "a second `host` block; a system has at most one",
                            Span(
                                self.file,
                                item.meta.line,
                                item.meta.column,
                                item.meta.line,
                                item.meta.column + 4,
                            ),
                            f"the first `host` block is at {first.meta.line}:{first.meta.column}",
                        )
                    )
                else:
                    hosts.append((item, host))
        span = self.span(t)
        if not skins:
            self.diags.append(
                error(
                    "E0105",
                    f"system `{name_tok}` has no membrane; it needs exactly one top-level "
                    "membrane (the skin)",
                    self.span(name_tok),
                )
            )
            skin = ast.Membrane("", span, span)
        else:
            skin = skins[0]
            for extra in skins[1:]:
                self.diags.append(
                    error(
                        "E0105",
                        f"a second top-level membrane `{extra.name}`; a system has exactly one "
                        "skin membrane",
                        extra.name_span,
                        f"the skin is `{skin.name}` ({skin.name_span.line}:{skin.name_span.col});"
                        " nest the other membranes inside it",
                    )
                )
        return ast.System(
            name=str(name_tok),
            span=span,
            skin=skin,
            params=tuple(params),
            host=hosts[0][1] if hosts else None,
        )

    def ref(self, node: Tree | Token) -> tuple[str, tuple[ast.Expr, ...], Span]:
        """A name or an indexed name ``x[i, j]``: (base name, index expressions, span)."""
        if isinstance(node, Token):
            return str(node), (), self.span(node)
        head = node.children[0]
        indices = tuple(self.top_expr(c) for c in node.children[1:] if c is not None)
        return str(head)[:-1], indices, self.span(node)

    def family(self, t: Tree) -> tuple[str, Span, ast.Expr, ast.Expr]:
        """The head ``for NAME in lo..hi`` of a family: (variable, its span, lo, hi)."""
        var_tok, lo, hi = t.children[1], t.children[2], t.children[3]
        return str(var_tok), self.span(var_tok), self.top_expr(lo), self.top_expr(hi)

    def membrane(self, t: Tree) -> ast.Membrane:
        name, indices, name_span = self.ref(t.children[0])
        mode = ast.AUTO
        mode_span = ast.NOWHERE
        decls: list[ast.VarDecl] = []
        programs: list[ast.Program] = []
        children: list[ast.Membrane] = []
        families: list[ast.Family] = []
        uses: list[ast.Use] = []
        items = t.children[1:]
        if t.data == "family":
            items = t.children[4:]
        for item in items:
            if not isinstance(item, Tree):
                continue
            if item.data == "family":
                var, var_span, lo, hi = self.family(item)
                body = self.membrane(item)
                at = (len(decls), len(programs), len(children))
                families.append(ast.Family(var, var_span, lo, hi, self.span(item), body, at))
            elif item.data == "use":
                uses.append(self.use(item, (len(decls), len(programs), len(children))))
            elif item.data == "mode":
                mtok = item.children[0]
                assert isinstance(mtok, Token)
                mode_span = self.span(mtok)
                mode = self.mode(mtok, mode_span)
            elif item.data in ("var_decl", "enzyme_decl"):
                kind = ast.VAR if item.data == "var_decl" else ast.ENZYME
                for d in item.children:
                    if isinstance(d, Tree):
                        decls.append(self.decl(d, kind))
            elif item.data == "program":
                programs.append(self.program(item))
            elif item.data == "membrane":
                children.append(self.membrane(item))
        zero_reset = any(isinstance(c, Token) and c.type == "ZERO_RESET" for c in t.children)
        return ast.Membrane(
            name="" if t.data == "family" else name,
            span=self.span(t),
            name_span=name_span,
            mode=mode,
            mode_span=mode_span,
            decls=tuple(decls),
            programs=tuple(programs),
            children=tuple(children),
            indices=() if t.data == "family" else indices,
            families=tuple(families),
            uses=tuple(uses),
            zero_reset=zero_reset,
        )

    def use(self, t: Tree, at: tuple[int, int, int]) -> ast.Use:
        path_tok = t.children[1]
        name, indices, name_span = self.ref(t.children[2])
        mode, mode_span = ast.AUTO, ast.NOWHERE
        overrides: list[tuple[str, ast.Expr, Span]] = []
        for item in t.children[3:]:
            if isinstance(item, Tree) and item.data == "mode":
                mtok = item.children[0]
                assert isinstance(mtok, Token)
                mode_span = self.span(mtok)
                mode = self.mode(mtok, mode_span)
            elif isinstance(item, Tree) and item.data == "use_set":
                ptok = item.children[0]
                overrides.append((str(ptok), self.top_expr(item.children[1]), self.span(ptok)))
        return ast.Use(
            path=str(path_tok)[1:-1],
            path_span=self.span(path_tok),
            name=name,
            indices=indices,
            name_span=name_span,
            span=self.span(t),
            mode=mode,
            mode_span=mode_span,
            overrides=tuple(overrides),
            at=at,
        )

    def mode(self, tok: Token, span: Span) -> str:
        """The derivation mode a mode word names (``all`` and ``sequential`` are not
        reserved words, so any name parses here and is judged now: E0008)."""
        word = str(tok)
        if word in ast.PLAIN_MODES or word in ast.ENZYMATIC_MODES:
            return word
        known = (*ast.ENZYMATIC_MODES, *ast.PLAIN_MODES)
        near = difflib.get_close_matches(word, known, n=1, cutoff=0.6)
        notes = [f"did you mean `{near[0]}`?"] if near else []
        notes.append("the modes are " + ", ".join(f"`{m}`" for m in known))
        self.diags.append(error("E0008", f"unknown derivation mode `{word}`", span, *notes))
        return ast.AUTO

    def decl(self, t: Tree, kind: str) -> ast.VarDecl:
        name, indices, name_span = self.ref(t.children[0])
        init_tree = t.children[1] if len(t.children) > 1 else None
        if init_tree is None:
            init: ast.Expr = ast.Num(name_span, 0.0)
        else:
            init = self.top_expr(init_tree)
        return ast.VarDecl(name, kind, init, self.span(t), indices)

    def program(self, t: Tree) -> ast.Program:
        children = list(t.children)
        nonlocal_ = False
        if isinstance(children[0], Token) and children[0].type == "GLOBAL":
            nonlocal_ = True
            children = children[1:]
        production = self.top_expr(children[0])
        arrow = children[1]
        enzyme = None
        if arrow.data == "enzyme_arrow":
            ename, eindices, espan = self.ref(arrow.children[0])
            enzyme = ast.Name(espan, ename, eindices)
        guard = None
        when = [i for i, c in enumerate(children) if isinstance(c, Token) and c.type == "WHEN"]
        if when:
            guard = self.top_expr(children[when[0] + 1])
            children = children[: when[0]]
        targets = []
        for term in children[2:]:
            if isinstance(term, Tree) and term.data == "term":
                coef_tree, name_node = term.children
                tname, tindices, tspan = self.ref(name_node)
                targets.append(
                    ast.Target(
                        coef=self.signed(coef_tree),
                        name=tname,
                        span=self.span(term),
                        name_span=tspan,
                        coef_span=self.span(coef_tree),
                        indices=tindices,
                    )
                )
        return ast.Program(
            production=production,
            targets=tuple(targets),
            span=self.span(t),
            enzyme=enzyme,
            nonlocal_=nonlocal_,
            guard=guard,
        )

    def host(self, t: Tree) -> ast.Host:
        inputs: list[ast.Name] = []
        outputs: list[ast.Name] = []
        restore: list[ast.Name] = []
        steps = 1
        until: ast.Expr | None = None
        steps_span = ast.NOWHERE
        first_run: Token | None = None
        families: list[ast.HostFamily] = []
        ranges: list[ast.InputRange] = []
        lists = {"host_input": inputs, "host_output": outputs, "host_restore": restore}
        items = t.children[4:] if t.data == "host_family" else t.children
        for item in items:
            if not isinstance(item, Tree):
                continue
            if item.data == "host_input":
                for one in item.children:
                    if not isinstance(one, Tree):
                        continue
                    name, indices, span = self.ref(one.children[0])
                    n = ast.Name(span, name, indices)
                    inputs.append(n)
                    if len(one.children) == 3:
                        ranges.append(self.input_range(n, one))
                continue
            if item.data in lists:
                names = item.children[0]
                for node in names.children:
                    if node is not None:
                        name, indices, span = self.ref(node)
                        lists[item.data].append(ast.Name(span, name, indices))
                continue
            if item.data == "host_family":
                var, var_span, lo, hi = self.family(item)
                at = (len(inputs), len(outputs), len(restore))
                body = self.host(item)
                families.append(ast.HostFamily(var, var_span, lo, hi, self.span(item), body, at))
                continue
            run_tok = item.children[0]
            if t.data == "host_family":
                self.diags.append(
                    error(
                        "E0607",
                        "a `run` line inside a family; a host block has one, outside families",
                        self.span(run_tok),
                    )
                )
                continue
            if first_run is not None:
                self.diags.append(
                    error(
                        "E0304",
                        "a second `run` line; a host block has exactly one",
                        self.span(run_tok),
                        f"the first `run` is at {first_run.line}:{first_run.column}",
                    )
                )
                continue
            assert isinstance(run_tok, Token)
            first_run = run_tok
            if item.data == "host_run":
                count_tree = item.children[1]
            else:
                until = self.top_expr(item.children[1])
                count_tree = item.children[-1]
            steps_span = self.span(count_tree)
            value = self.signed(count_tree)
            if value != int(value) or abs(value) >= 2**62:
                self.diags.append(
                    error(
                        "E0303",
                        "the step count must be a whole number >= 1, not "
                        f"{count_tree.children[-1]}",
                        steps_span,
                    )
                )
                steps = 1
            else:
                steps = int(value)
        return ast.Host(
            span=self.span(t),
            inputs=tuple(inputs),
            outputs=tuple(outputs),
            restore=tuple(restore),
            steps=steps,
            until=until,
            steps_span=steps_span,
            families=tuple(families),
            ranges=tuple(ranges),
        )

    def input_range(self, n: ast.Name, t: Tree) -> ast.InputRange:
        """``x in [lo, hi]``; E0306 if lo > hi."""
        lo, hi = self.signed(t.children[1]), self.signed(t.children[2])
        span = self.span(t)
        if not lo <= hi:
            self.diags.append(
                error(
                    "E0306",
                    f"the range [{lo!r}, {hi!r}] of input `{n.name}` is empty (lo > hi)",
                    span,
                )
            )
        return ast.InputRange(n, lo, hi, span)
