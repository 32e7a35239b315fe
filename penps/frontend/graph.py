"""The membrane tree as a Graphviz DOT drawing (``penps graph``).

Each membrane is a cluster nested like the model; variables are ellipses, enzymes
diamonds, programs boxes labelled with their production function. Solid edges go from
the values a program reads (and consumes) into it and from it to its repartition
targets, labelled with the coefficient; a dashed edge marks the gating enzyme. This is
the picture the membrane-computing papers draw by hand (Fig. 3 of the PIDMC paper).
"""

from __future__ import annotations

from .. import ast
from ..ast import Binary, Call, Expr, Name, Num, Unary

_PREC = {"<": 1, "<=": 1, ">": 1, ">=": 1, "==": 1, "!=": 1, "+": 2, "-": 2}
_PREC.update({"*": 3, "/": 3, "%": 3, "^": 5, "or": -2, "and": -1})  # `not` is 0


def expr_text(e: Expr, parent: int = 0) -> str:
    """A compact, fully faithful infix rendering of an expression (for labels)."""
    if isinstance(e, Num):
        return _num(e.value)
    if isinstance(e, Name):
        return ref_text(e.name, e.indices)
    if isinstance(e, Unary) and e.op == "not":
        text = "not " + expr_text(e.operand, 0)
        return f"({text})" if parent > 0 else text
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


def ref_text(name: str, indices: tuple[Expr, ...]) -> str:
    """A name as written: ``x`` or ``x[i, (i + 1) % N]``."""
    return f"{name}[{', '.join(expr_text(i) for i in indices)}]" if indices else name


def _num(v: float) -> str:
    return str(int(v)) if v == int(v) and abs(v) < 1e15 else repr(v)


def _quote(text: str) -> str:
    """A DOT double-quoted string; nothing in a model can break out of it."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'


def to_dot(system: ast.System, counts: dict[int, int] | None = None) -> str:
    """Render the system as DOT text (deterministic).

    A system as written draws each indexed family once, folded: a dotted cluster
    labelled ``for i in 0..N-1`` with the instance count (``counts``, by ``id`` of the
    family, when known), holding its body with names as written (``x[i]``); every name
    of a family is one node (``x[...]``) whatever its index. The expanded system draws
    every instance (``penps graph --unfold``)."""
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

    def node_id(name: str, indices: tuple[Expr, ...] = ()) -> str:
        return _quote("v:" + name + ("[...]" if indices else ""))

    def walk(m: ast.Membrane, depth: int) -> None:
        ind = "  " * (depth + 1)
        name = ref_text(m.name, m.indices)
        lines.append(f"{ind}subgraph {_quote('cluster_' + name)} {{")
        mode = "" if m.mode == ast.AUTO else f" ({m.mode})"
        lines.append(f"{ind}  label={_quote(name + mode)}; style=rounded;")
        body(m, name, depth)
        lines.append(f"{ind}}}")

    def body(m: ast.Membrane, where: str, depth: int) -> None:
        ind = "  " * (depth + 1)
        for d in m.decls:
            shape = "diamond" if d.kind == ast.ENZYME else "ellipse"
            label = f"{ref_text(d.name, d.indices)}\n[{expr_text(d.init)}]"
            nid = node_id(d.name, d.indices)
            lines.append(f"{ind}  {nid} [shape={shape}, label={_quote(label)}];")
        for i, p in enumerate(m.programs, 1):
            counter[0] += 1
            pid = _quote(f"p:{counter[0]}")
            head = f"{where} #{i}  (line {p.span.line})"
            text = expr_text(p.production)
            if p.guard is not None:
                text += "\nwhen " + expr_text(p.guard)
            lines.append(f"{ind}  {pid} [shape=box, label={_quote(head + chr(10) + text)}];")
            seen: set[str] = set()
            for n in ast.names_in(p.production):  # a guard's names are not consumed: not drawn
                key = node_id(n.name, n.indices)
                if key not in seen and not _is_param(system, n.name):
                    seen.add(key)
                    edges.append(f"  {key} -> {pid};")
            if p.enzyme is not None:
                gate = node_id(p.enzyme.name, p.enzyme.indices)
                edges.append(f"  {gate} -> {pid} [style=dashed, arrowhead=odot];")
            for t in p.targets:
                label = _num(t.coef) + (f" to {ref_text(t.name, t.indices)}" if t.indices else "")
                edges.append(f"  {pid} -> {node_id(t.name, t.indices)} [label={_quote(label)}];")
        for c in m.children:
            walk(c, depth + 1)
        for u in m.uses:
            counter[0] += 1
            label = f'{ref_text(u.name, u.indices)} = use "{u.path}"'
            label += "".join(f"\n{k} = {expr_text(e)}" for k, e, _ in u.overrides)
            lines.append(
                f"{ind}  {_quote(f'u:{counter[0]}')} [shape=component, label={_quote(label)}];"
            )
        for f in m.families:
            counter[0] += 1
            head = f"for {f.var} in {expr_text(f.lo)}..{expr_text(f.hi)}"
            count = (counts or {}).get(id(f))
            label = head + (f"  (x{count})" if count is not None else "")
            lines.append(f"{ind}  subgraph {_quote(f'cluster_family_{counter[0]}')} {{")
            lines.append(f"{ind}    label={_quote(label)}; style=dotted;")
            body(f.body, where, depth + 1)
            lines.append(f"{ind}  }}")

    walk(system.skin, 0)
    lines.extend(edges)
    lines.append("}")
    return "\n".join(lines) + "\n"


def _is_param(system: ast.System, name: str) -> bool:
    return any(p.name == name for p in system.params)
