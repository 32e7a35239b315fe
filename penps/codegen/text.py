"""The model as text: ``--emit ast`` (the AST as written), ``ir`` (the IR) and
``expanded`` (the model with its families written out, in penps)."""

from __future__ import annotations

import dataclasses
from typing import Any

from ..diagnostics import Span, UsageError
from .target import EmitOptions, Target

__all__ = ["AST", "EXPANDED", "IR", "dump_ast"]


def dump_ast(node: Any, indent: int = 0) -> str:
    """A readable, indented dump of an AST (``--emit ast``); spans shown as @line:col."""
    pad = "  " * indent
    if dataclasses.is_dataclass(node) and not isinstance(node, type):
        name = type(node).__name__
        if isinstance(node, Span):
            return f"@{node.line}:{node.col}"
        simple = []
        nested = []
        for f in dataclasses.fields(node):
            v = getattr(node, f.name)
            if f.name.endswith("span") or f.name == "comments":
                if f.name == "span":
                    simple.append(f"@{v.line}:{v.col}")
                continue
            if dataclasses.is_dataclass(v) or (
                isinstance(v, tuple) and v and not isinstance(v[0], str | int | float)
            ):
                nested.append((f.name, v))
            elif v is not None and v != () and v != "":
                simple.append(f"{f.name}={v!r}")
        head = f"{pad}{name}({', '.join(simple)})"
        lines = [head]
        for fname, v in nested:
            if isinstance(v, tuple):
                lines.append(f"{pad}  {fname}:")
                lines.extend(dump_ast(item, indent + 2) for item in v)
            else:
                lines.append(f"{pad}  {fname}:")
                lines.append(dump_ast(v, indent + 2))
        return "\n".join(lines)
    return f"{pad}{node!r}"


def _ast(model: Any, options: EmitOptions) -> str:
    return dump_ast(model.written) + "\n"


def _ir(model: Any, options: EmitOptions) -> str:
    from ..frontend.lower import format_ir

    return format_ir(model.ir)


def _expanded(model: Any, options: EmitOptions) -> str:
    from ..frontend.printer import to_penps

    if any("." in sl.name for sl in model.ir.slots):
        raise UsageError(
            f"{options.file}: the model uses other systems, whose names (ctl[0].x) the penps "
            "language cannot write; --emit ir shows the expansion"
        )
    return to_penps(model.ast)


AST = Target("ast", _ast)
IR = Target("ir", _ir)
EXPANDED = Target("expanded", _expanded)
