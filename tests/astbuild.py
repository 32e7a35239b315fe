"""Building ASTs by hand in back-end tests (no parser needed)."""

from __future__ import annotations

from penps import ast
from penps.diagnostics import Span

FILE = "<test>"


def sp(line: int = 1, col: int = 1) -> Span:
    return Span(FILE, line, col, line, col + 1)


def num(v: float) -> ast.Num:
    return ast.Num(sp(), float(v))


def name(n: str) -> ast.Name:
    return ast.Name(sp(), n)


def _e(x: ast.Expr | str | float) -> ast.Expr:
    if isinstance(x, ast.Expr):
        return x
    if isinstance(x, str):
        return name(x)
    return num(x)


def binop(op: str, a: ast.Expr | str | float, b: ast.Expr | str | float) -> ast.Binary:
    return ast.Binary(sp(), op, _e(a), _e(b))


def add(*xs: ast.Expr | str | float) -> ast.Expr:
    out = _e(xs[0])
    for x in xs[1:]:
        out = binop("+", out, x)
    return out


def mul(a: ast.Expr | str | float, b: ast.Expr | str | float) -> ast.Binary:
    return binop("*", a, b)


def neg(a: ast.Expr | str | float) -> ast.Unary:
    return ast.Unary(sp(), "-", _e(a))


def call(f: str, *args: ast.Expr | str | float) -> ast.Call:
    return ast.Call(sp(), f, tuple(_e(a) for a in args))


def prog(
    production: ast.Expr | str | float,
    targets: list[tuple[float, str]],
    enzyme: str | None = None,
    line: int = 1,
) -> ast.Program:
    return ast.Program(
        production=_e(production),
        targets=tuple(ast.Target(float(c), v, sp(line)) for c, v in targets),
        span=sp(line, 5),
        enzyme=name(enzyme) if enzyme else None,
    )


def var(n: str, init: ast.Expr | str | float = 0.0) -> ast.VarDecl:
    return ast.VarDecl(n, ast.VAR, _e(init), sp())


def enz(n: str, init: ast.Expr | str | float = 0.0) -> ast.VarDecl:
    return ast.VarDecl(n, ast.ENZYME, _e(init), sp())


def membrane(
    n: str,
    decls: list[ast.VarDecl] = (),  # type: ignore[assignment]
    programs: list[ast.Program] = (),  # type: ignore[assignment]
    children: list[ast.Membrane] = (),  # type: ignore[assignment]
    mode: str = ast.AUTO,
) -> ast.Membrane:
    return ast.Membrane(n, sp(), sp(), mode, sp(), tuple(decls), tuple(programs), tuple(children))


def system(
    skin: ast.Membrane,
    params: list[tuple[str, float]] = (),  # type: ignore[assignment]
    host: ast.Host | None = None,
    n: str = "Test",
) -> ast.System:
    return ast.System(n, sp(), skin, tuple(ast.Param(a, float(v), sp()) for a, v in params), host)


def pavel_buiu() -> ast.System:
    """The worked example of ENPS.md (Pavel & Buiu 2011)."""
    m2 = membrane(
        "m2",
        [var("x_1_2", 3), var("x_2_2", 2), enz("e_1_2", 5)],
        [prog(add("x_1_2", "x_2_2"), [(1, "x_1_2"), (1, "x_2_2"), (1, "x_2_1")], "e_1_2", 10)],
    )
    m3 = membrane(
        "m3",
        [var("x_1_3", 2), var("x_2_3", 4), var("x_3_3", 1)],
        [
            prog(
                add("x_1_3", "x_2_3", "x_3_3"), [(1, "x_1_3"), (1, "x_2_3"), (1, "x_3_3")], None, 12
            )
        ],
    )
    m1 = membrane(
        "m1",
        [var("x_1_1", 2), var("x_2_1", 3), var("x_3_1", 4), enz("e_1_1", 4), enz("e_2_1", 1)],
        [
            prog(
                add(mul(2, "x_1_1"), "x_2_1"),
                [(1, "x_2_1"), (1, "x_3_1"), (1, "x_1_2")],
                "e_1_1",
                5,
            ),
            prog(add("x_2_1", mul(3, "x_3_1")), [(1, "x_2_1"), (2, "x_1_2")], "e_1_1", 6),
            prog(add("x_1_1", mul(4, "x_3_1")), [(1, "x_1_1"), (2, "x_2_1")], "e_2_1", 7),
        ],
        [m2, m3],
    )
    return system(m1, n="PavelBuiu")


def host_model() -> ast.System:
    """A controller-like model: params, inputs, outputs, restore, run until."""
    m = membrane(
        "ctl",
        [var("e_in"), var("u"), var("K", "gain"), enz("E_T")],
        [
            prog(mul("K", "e_in"), [(1, "u")]),
            prog(call("max", "E_T", num(0.0), binop("/", num(1.0), add("lim", 1.0))), [(1, "E_T")]),
            prog(binop("^", "u", num(2.0)), [(3, "u"), (1, "E_T")], "E_T"),
        ],
    )
    host = ast.Host(
        sp(),
        inputs=(name("e_in"),),
        outputs=(name("u"),),
        restore=(name("K"),),
        steps=4,
        until=binop(">", "E_T", num(0.5)),
    )
    return system(m, params=[("gain", 2.5), ("lim", 3.0)], host=host, n="Controller")
