"""A fully bracketed rendering of an expression tree, shared by the parser tests."""

from __future__ import annotations

from penps import ast


def bracketed(e: ast.Expr, call: str = "()") -> str:
    """Every operation in brackets, so two trees compare by grouping; ``call`` brackets calls."""
    if isinstance(e, ast.Num):
        return repr(e.value)
    if isinstance(e, ast.Name):
        return e.name
    if isinstance(e, ast.Unary):
        return f"(-{bracketed(e.operand, call)})"
    if isinstance(e, ast.Binary):
        return f"({bracketed(e.left, call)} {e.op} {bracketed(e.right, call)})"
    if isinstance(e, ast.Call):
        args = ", ".join(bracketed(a, call) for a in e.args)
        return f"{e.func}{call[0]}{args}{call[1]}"
    raise TypeError(e)
