"""The membrane tree as a Graphviz DOT drawing (``penps graph``).

Each membrane is a cluster nested like the model; variables are ellipses, enzymes
diamonds, programs boxes labelled with their production function. Solid edges go from
the values a program reads (and consumes) into it and from it to its repartition
targets, labelled with the coefficient; a dashed edge marks the gating enzyme. This is
the picture the membrane-computing papers draw by hand (Fig. 3 of the PIDMC paper).
"""

from __future__ import annotations

from . import ast
from .ast import Binary, Call, Expr, Name, Num, Unary

_PREC = {"<": 1, "<=": 1, ">": 1, ">=": 1, "==": 1, "!=": 1, "+": 2, "-": 2, "*": 3, "/": 3, "^": 5}


def expr_text(e: Expr, parent: int = 0) -> str:
    """A compact, fully faithful infix rendering of an expression (for labels)."""
    if isinstance(e, Num):
        return _num(e.value)
    if isinstance(e, Name):
        return e.name
    if isinstance(e, Unary):
        text = "-" + expr_text(e.operand, 4)
        return f"({text})" if parent > 4 else text
    if isinstance(e, Binary):
        p = _PREC[e.op]
        if e.op == "^":  # right-associative
            left, right = expr_text(e.left, p + 1), expr_text(e.right, p)
        else:
            left, right = expr_text(e.left, p), expr_text(e.right, p + 1)
        text = f"{left}{e.op}{right}" if p >= 3 else f"{left} {e.op} {right}"
        return f"({text})" if p < parent else text
    if isinstance(e, Call):
        return f"{e.func}({', '.join(expr_text(a) for a in e.args)})"
    raise TypeError(f"not an expression: {e!r}")


def _num(v: float) -> str:
    return str(int(v)) if v == int(v) and abs(v) < 1e15 else repr(v)


def _quote(text: str) -> str:
    """A DOT double-quoted string; nothing in a model can break out of it."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(system: ast.System) -> str:
    """Render the system as DOT text (deterministic)."""
    lines = [
        f"digraph {_quote(system.name)} {{",
        "  compound=true; rankdir=TB; newrank=true;",
        '  node [fontname="Helvetica", fontsize=10];',
        '  edge [fontname="Helvetica", fontsize=9];',
        f"  label={_quote(f'{system.name} (penps graph)')}; labelloc=t;",
    ]
    params = ", ".join(f"{p.name}={_num(p.value)}" for p in system.params)
    if params:
        lines.append(f"  params [shape=note, label={_quote('parameters: ' + params)}];")
    edges: list[str] = []
    counter = [0]

    def node_id(name: str) -> str:
        return _quote("v:" + name)

    def walk(m: ast.Membrane, depth: int) -> None:
        ind = "  " * (depth + 1)
        lines.append(f"{ind}subgraph {_quote('cluster_' + m.name)} {{")
        mode = "" if m.mode == ast.AUTO else f" ({m.mode})"
        lines.append(f"{ind}  label={_quote(m.name + mode)}; style=rounded;")
        for d in m.decls:
            shape = "diamond" if d.kind == ast.ENZYME else "ellipse"
            label = f"{d.name}\n[{expr_text(d.init)}]"
            lines.append(f"{ind}  {node_id(d.name)} [shape={shape}, label={_quote(label)}];")
        for i, p in enumerate(m.programs, 1):
            counter[0] += 1
            pid = _quote(f"p:{counter[0]}")
            head = f"{m.name} #{i}  (line {p.span.line})"
            body = expr_text(p.production)
            lines.append(f"{ind}  {pid} [shape=box, label={_quote(head + chr(10) + body)}];")
            seen: set[str] = set()
            for n in ast.names_in(p.production):
                if n.name not in seen and not _is_param(system, n.name):
                    seen.add(n.name)
                    edges.append(f"  {node_id(n.name)} -> {pid};")
            if p.enzyme is not None:
                edges.append(f"  {node_id(p.enzyme.name)} -> {pid} [style=dashed, arrowhead=odot];")
            for t in p.targets:
                edges.append(f"  {pid} -> {node_id(t.name)} [label={_quote(_num(t.coef))}];")
        for c in m.children:
            walk(c, depth + 1)
        lines.append(f"{ind}}}")

    walk(system.skin, 0)
    lines.extend(edges)
    lines.append("}")
    return "\n".join(lines) + "\n"


def _is_param(system: ast.System, name: str) -> bool:
    return any(p.name == name for p in system.params)
