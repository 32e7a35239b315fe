"""The C back end in fixed point: IR -> ``NAME.h``, ``NAME.c`` and ``NAME_main.c`` for
``--number fixed:W.F`` (docs/semantics.md, "Fixed point"), integer-only C99 with no
floating-point type anywhere.

Every value is an ``int64_t`` raw value ``r`` (the value is ``r * 2^-F``); the API is that of
:mod:`penps.codegen.c` with ``int64_t`` in place of ``double`` (parameters, values, a host
sample's inputs and outputs). Each operation is the reference's (:mod:`penps.fixed`) on
integers, in its evaluation order, every result checked against the format's range, so a
program built with ``cc -std=c99 -O2 NAME.c NAME_main.c`` prints the trace of
``penps run FILE --number fixed:W.F --csv -`` byte for byte. For ``W > 32`` a product of two
raw values (up to 104 bits) is formed in ``__int128`` (GCC and Clang), declared with
``__extension__`` so that ``-pedantic`` accepts it; ``>>`` on a negative integer is assumed
to be arithmetic (GCC and Clang define it so; the generated file refuses to compile where it
is not). A random draw's index ``int(u * n)`` is the double product's, computed in integers:
the exact product ``(z >> 11) * n`` rounded to 53 significant bits, ties to even (as the
double multiplication rounds it), then shifted right by 53; the plain ``((z >> 11) * n) >> 53``
differs from it for some draws (the rounding can carry the product up to the next integer).

The host sample is the general one: the specialised sample of :mod:`penps.codegen.specialise`
reasons on doubles (its intervals, its simplified expressions and its constants are floating
point), so it does not apply here.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

from .. import fixed, ir
from ..kernel import DIVISION_KIND, OVERFLOW_KIND
from .c import (
    _DRIVER_ARGUMENTS,
    CFiles,
    _draw_lines,
    _one_parallel,
    _sequential,
    c_comment,
    c_names,
    c_prefix,
    c_string,
    driver_arguments,
    driver_report,
    driver_steps,
    fail_helper,
    gate_term,
    header_end,
    local,
    sample_declaration,
    sample_function,
    set_params_and_init,
    state_and_api,
    step_functions,
    texts,
    with_defaults,
)
from .c import _banner as _c_banner

#: the widest format whose products fit in int64 (wider ones use __int128)
NARROW_WIDTH = 32


class Refused(Exception):
    """A model the fixed-point C back end does not compile (the message says why)."""


def _bits(v: int) -> int:
    return abs(v).bit_length()


class _Writer:
    """Straight-line C for one fixed-point expression: each operation in a fresh ``int64_t``
    temporary, each check an early exit through ``fail`` (a format string taking ``{kind}``).
    """

    def __init__(
        self,
        gen: _Gen,
        lines: list[str],
        indent: int,
        fail: str,
        slot: Callable[[int], str],
        param: Callable[[int], str],
    ):
        self.gen = gen
        self.fmt = gen.fmt
        self.lines = lines
        self.ind = "    " * indent
        self.fail = fail
        self.slot = slot
        self.param = param

    def emit(self, text: str) -> None:
        self.lines.append(self.ind + text)

    def on_fail(self, cond: str, kind: int) -> None:
        self.emit(f"if ({cond}) {self.fail.replace('{kind}', str(kind))};")

    def temp(self, text: str, check: bool = True) -> str:
        t = self.gen.fresh()
        self.emit(f"const int64_t {t} = {text};")
        if check:
            self.on_fail(f"PENPS_OUT({t})", OVERFLOW_KIND)
        return t

    def call(self, func: str, a: str, b: str) -> str:
        """``func`` (penps_mul, penps_div) into a fresh temporary; 1 from it: an overflow."""
        t = self.gen.fresh()
        self.gen.used.add(func)
        self.emit(f"int64_t {t} = 0;")
        self.on_fail(f"{func}({a}, {b}, &{t})", OVERFLOW_KIND)
        return t

    def one(self, cond: str) -> str:
        # a comparison's or sgn's 1: out of range only when F = W - 1
        return self.temp(f"({cond}) ? PENPS_ONE : 0", check=self.fmt.one > self.fmt.hi)

    def __call__(self, e: ir.IExpr) -> str:
        fmt = self.fmt
        if isinstance(e, ir.Const):
            r = fmt.round(e.value)
            assert r is not None  # fixed.check_system refused it
            return f"INT64_C({r})" if r >= 0 else f"(-INT64_C({-r}))"
        if isinstance(e, ir.Ref):
            return self.slot(e.slot)
        if isinstance(e, ir.ParamRef):
            return self.param(e.index)
        if isinstance(e, ir.Neg):
            return self.temp(f"-{self(e.operand)}")
        if isinstance(e, ir.Bin):
            return self.binary(e)
        if isinstance(e, ir.Fn):
            return self.function(e)
        raise TypeError(f"not an IR expression: {e!r}")

    def binary(self, e: ir.Bin) -> str:
        if e.op == "^":
            n = fixed.power_exponent(e)
            assert n is not None
            a = self(e.left)
            if n == 0:
                return self.temp("PENPS_ONE", check=self.fmt.one > self.fmt.hi)
            acc = a
            for _ in range(n - 1):
                acc = self.call("penps_mul", acc, a)
            return acc
        a, b = self(e.left), self(e.right)
        if e.op in ("+", "-"):
            return self.temp(f"{a} {e.op} {b}")
        if e.op == "*":
            return self.call("penps_mul", a, b)
        if e.op == "/":
            self.on_fail(f"{b} == 0", DIVISION_KIND)
            return self.call("penps_div", a, b)
        return self.one(f"{a} {e.op} {b}")

    def function(self, e: ir.Fn) -> str:
        args = [self(a) for a in e.args]
        f = e.func
        if f in ("min", "max"):
            cmp = "<" if f == "min" else ">"
            acc = self.gen.fresh()
            self.emit(f"int64_t {acc} = {args[0]};")
            for v in args[1:]:
                self.emit(f"if ({v} {cmp} {acc}) {acc} = {v};")
            return acc
        a = args[0]
        if f == "abs":
            return self.temp(f"{a} < 0 ? -{a} : {a}")
        if f == "sgn":
            t = self.one(f"{a} > 0")
            return self.temp(f"{a} < 0 ? -PENPS_ONE : {t}", check=False)
        if f == "floor":  # (a >> F) << F, the shift left as a product (a may be negative)
            return self.temp(f"({a} >> PENPS_F) * PENPS_ONE", check=False)
        if f == "ceil":
            return self.temp(f"(({a} + (PENPS_ONE - 1)) >> PENPS_F) * PENPS_ONE")
        if f == "tanh":
            return self.call("penps_tanh", a, "0")
        raise Refused(f"`{f}` has no fixed-point form")


class _Gen:
    def __init__(self, system: ir.IRSystem, fmt: fixed.Format):
        self.system = system
        self.fmt = fmt
        self.name = c_prefix(system.name)
        self.slot_fields = c_names([s.name for s in system.slots], "v")
        self.param_fields = c_names([p.name for p in system.params], "p")
        self.counter = 0
        #: the helper functions and types the code uses (only those are emitted)
        self.used: set[str] = set()
        self.wide = fmt.width > NARROW_WIDTH

    def fresh(self) -> str:
        self.counter += 1
        return local("t", self.counter)

    def value(
        self,
        e: ir.IExpr,
        indent: int,
        target: str,
        fail: str,
        slot: Callable[[int], str],
        param: Callable[[int], str] | None = None,
    ) -> list[str]:
        """Lines setting ``target`` (an ``int64_t`` declared by the caller) to ``e``."""
        lines: list[str] = []
        fields = self.param_fields
        w = _Writer(self, lines, indent, fail, slot, param or (lambda i: f"p->{fields[i]}"))
        v = w(e)
        w.emit(f"{target} = {v};")
        return lines


def _banner(gen: _Gen, what: str) -> list[str]:
    return _c_banner(cast(Any, gen), what)  # it reads gen.system only


def refusal(system: ir.IRSystem, fmt: fixed.Format) -> str:
    """Why the fixed-point C cannot compile ``system`` in ``fmt`` ("" if it can): a share's
    ratio whose product with a raw value does not fit 127 bits, or whose numerator or
    denominator does not fit a 63-bit constant."""
    for p in system.programs:
        for num, den in fixed.share_fractions(p.coefficients):
            if _bits(num) > 62 or _bits(den) > 62 or fmt.width + _bits(num) > 126:
                return f"program `{p.label}`: a share's ratio {num}/{den} is too large for C"
    return ""


def generate(
    system: ir.IRSystem, fmt: fixed.Format, params: dict[str, float] | None = None
) -> CFiles:
    """The C files of ``system`` in ``fmt`` (deterministic); ``params``: parameter values
    by name that replace the defaults. Raises fixed.NumberError or Refused (one line)."""
    if params:
        system = with_defaults(system, params)
    fixed.check_system(system, fmt)
    why = refusal(system, fmt)
    if why:
        raise Refused(why)
    for prm in system.params:
        if fmt.round(prm.default) is None:
            place = f"{prm.span}: " if prm.span is not None and prm.span.line > 0 else ""
            raise Refused(
                f"{place}parameter `{prm.name}` = {prm.default!r} does not fit {fmt.range_text()}"
            )
    gen = _Gen(system, fmt)
    source = _source(gen)  # first: it finds whether tanh is used
    return CFiles(gen.name, _header(gen), source, _main(gen))


def _int(v: int) -> str:
    return f"INT64_C({v})" if v >= 0 else f"(-INT64_C({-v}))"


def _header(gen: _Gen) -> str:
    s = gen.system
    n = gen.name
    fmt = gen.fmt
    host = s.host
    out = _banner(gen, f"{n}.h: the C API of the compiled ENPS system (docs/embedding.md).")
    guard = f"PENPS_{n.upper()}_H"
    out += [f"#ifndef {guard}", f"#define {guard}", "", "#include <stdint.h>", ""]
    out += [
        f"/* arithmetic: {fmt.name} (docs/semantics.md, Fixed point): every value, parameter,",
        " * input and output is a raw int64_t r, the value r * 2^-FRAC_BITS, with",
        " * RAW_MIN <= r <= RAW_MAX; a result outside that range is a runtime error. */",
        f"#define {n}_WIDTH {fmt.width}",
        f"#define {n}_FRAC_BITS {fmt.frac}",
        f"#define {n}_RAW_MIN ({_int(fmt.lo + 1)} - 1)",
        f"#define {n}_RAW_MAX {_int(fmt.hi)}",
        f"#define {n}_N_SLOTS {len(s.slots)}",
        f"#define {n}_N_PARAMS {len(s.params)}",
        f"#define {n}_N_PROGRAMS {len(s.programs)}",
    ]
    if host is not None:
        out.append(f"#define {n}_N_INPUTS {len(host.inputs)}")
        out.append(f"#define {n}_N_OUTPUTS {len(host.outputs)}")
        out.append(f"#define {n}_MAX_STEPS {host.max_steps}")
    out += [
        "",
        "/* error kinds: the return value of init and step, minus that of sample */",
        f"#define {n}_OK 0",
        f"#define {n}_DIVISION {DIVISION_KIND}  /* division by zero */",
        f"#define {n}_OVERFLOW {OVERFLOW_KIND}  /* a result outside the format */",
        "/* where: a program index (0-based, membrane pre-order then source order), or */",
        f"#define {n}_AT_HALT (-1)  /* the halting condition */",
        f"#define {n}_AT_INIT (-2)  /* an initial value (error.slot tells which) */",
        f"#define {n}_AT_INPUT (-3)  /* a host input outside the format (error.slot) */",
        f"#define {n}_AT_PARAM (-4)  /* a parameter outside the format (error.slot: its index) */",
        "",
        "typedef struct {",
        "    int kind;        /* 0: no error */",
        "    int where;       /* program index, or _AT_HALT, _AT_INIT, _AT_INPUT, _AT_PARAM */",
        "    int slot;        /* for _AT_INIT, _AT_INPUT: the slot; _AT_PARAM: the parameter */",
        "    int line, col;   /* the source position (0 if none) */",
        "    uint64_t step;   /* the step that failed (1-based since init; 0: at init) */",
        f"}} {n}_error;",
        "",
        f"/* parameters (raw); the defaults are in {n}_default_params */",
        "typedef struct {",
    ]
    for p, f in zip(s.params, gen.param_fields, strict=True):
        out.append(
            f"    int64_t {f};  /* {c_comment(p.name, 60)} = {c_comment(repr(p.default))} */"
        )
    if not s.params:
        out.append("    int64_t unused_;  /* the model has no parameters */")
    out += [f"}} {n}_params;", ""]
    out.append("/* one raw value per variable and enzyme, in slot order */")
    out.append("typedef struct {")
    for sl, f in zip(s.slots, gen.slot_fields, strict=True):
        mem = s.membranes[sl.membrane].name
        out.append(
            f"    int64_t {f};  /* {sl.kind} {c_comment(sl.name, 60)} of {c_comment(mem, 60)} */"
        )
    if not s.slots:
        out.append("    int64_t unused_;  /* the model has no variables */")
    out += [f"}} {n}_values;", "", *state_and_api(n)]
    if host is not None:
        note = " (raw values; an input outside the format is an error)"
        out += sample_declaration(gen, "int64_t", note)
    out += header_end(n, guard)
    return "\n".join(out)


def _arithmetic(gen: _Gen) -> list[str]:
    """The format's constants and the checked products and quotients the code uses."""
    fmt = gen.fmt
    used = gen.used
    out = [
        f"#define PENPS_F {fmt.frac}",
        f"#define PENPS_ONE {_int(fmt.one)}",
        f"#define PENPS_LO ({_int(fmt.lo + 1)} - 1)",
        f"#define PENPS_HI {_int(fmt.hi)}",
        "#define PENPS_OUT(v) ((v) < PENPS_LO || (v) > PENPS_HI)",
        "",
        "/* >> on a negative integer must round toward minus infinity (arithmetic shift) */",
        "typedef char penps_arithmetic_shift[((-INT64_C(3)) >> 1) == -INT64_C(2) ? 1 : -1];",
    ]
    if gen.wide:
        out += [
            "/* a product of two raw values of up to 53 bits: up to 105 bits */",
            "__extension__ typedef __int128 penps_wide;",
        ]
    else:
        out += [
            f"/* a product of two raw values of up to {NARROW_WIDTH} bits fits in 63 bits */",
            "typedef int64_t penps_wide;",
        ]
    if "penps_big" in used:
        out += [
            "/* a raw value times a share's numerator: up to 126 bits */",
            "__extension__ typedef __int128 penps_big;",
        ]
    out.append("")
    if "penps_mul" in used:
        out += [
            "/* floor(a * b / 2^F) into *r; 1 if outside the format */",
            "static int penps_mul(int64_t a, int64_t b, int64_t *r)",
            "{",
            "    const penps_wide t = ((penps_wide)a * b) >> PENPS_F;",
            "    if (PENPS_OUT(t)) return 1;",
            "    *r = (int64_t)t;",
            "    return 0;",
            "}",
            "",
        ]
    if "penps_div" in used:
        out += [
            "/* floor(a * 2^F / b) into *r (b != 0); 1 if outside the format */",
            "static int penps_div(int64_t a, int64_t b, int64_t *r)",
            "{",
            "    const penps_wide num = (penps_wide)a * PENPS_ONE;",
            "    penps_wide q = num / b;",
            "    if (num % b != 0 && (num < 0) != (b < 0)) q -= 1;",
            "    if (PENPS_OUT(q)) return 1;",
            "    *r = (int64_t)q;",
            "    return 0;",
            "}",
            "",
        ]
    for name, typ in (("penps_floordiv", "int64_t"), ("penps_floordiv_big", "penps_big")):
        if name in used:
            out += [
                "/* floor(a / b) for b > 0 (C's / truncates toward zero) */",
                f"static {typ} {name}({typ} a, int64_t b)",
                "{",
                f"    const {typ} q = a / b;",
                "    return (a % b != 0 && a < 0) ? q - 1 : q;",
                "}",
                "",
            ]
    return out


def _tanh(gen: _Gen) -> list[str]:
    fmt = gen.fmt
    table = fixed.tanh_table(fmt.frac)
    last = len(table) - 1
    wide = "penps_wide"
    out = [
        f"/* tanh(i / {1 << fixed.TANH_BITS}) * 2^F rounded to the nearest, i = 0 .. {last}",
        " * (penps.fixed.tanh_table) */",
        f"static const int64_t penps_tanh_table[{len(table)}] = {{",
    ]
    for i in range(0, len(table), 6):
        out.append("    " + ", ".join(_int(v) for v in table[i : i + 6]) + ",")
    out += [
        "};",
        "",
        "/* tanh(a) by the table, linearly interpolated (penps.fixed.tanh) into *r; 1 if",
        " * outside the format (unused: an argument for the calling convention) */",
        "static int penps_tanh(int64_t a, int64_t unused, int64_t *r)",
        "{",
        "    const int64_t m = a < 0 ? -a : a;",
        f"    const int64_t t = m * {1 << fixed.TANH_BITS};",
        "    const int64_t i = t >> PENPS_F;",
        "    int64_t y;",
        "    (void)unused;",
        f"    if (i >= {last}) {{",
        f"        y = penps_tanh_table[{last}];",
        "    } else {",
        "        const int64_t d = penps_tanh_table[i + 1] - penps_tanh_table[i];",
        f"        const {wide} part = ({wide})d * (t - i * PENPS_ONE);",
        "        y = penps_tanh_table[i] + (int64_t)(part >> PENPS_F);",
        "    }",
        "    if (a < 0) y = -y;",
        "    if (PENPS_OUT(y)) return 1;",
        "    *r = y;",
        "    return 0;",
        "}",
        "",
    ]
    return out


def _index_function(gen: _Gen) -> list[str]:
    """int(u * n) of the double semantics, in integers (the module docstring)."""
    return [
        "/* int(u * n), u = (z >> 11) * 2^-53, as the semantics computes it (in binary64):",
        " * the exact product (z >> 11) * n rounded to 53 significant bits (ties to even),",
        " * then >> 53 */",
        "static uint64_t penps_index(uint64_t z, uint64_t n)",
        "{",
        "    const uint64_t m = z >> 11;",
        "    uint64_t hi, lo, q, rest, half;",
        "    int bits = 0, shift;",
        "    /* the 117-bit product m * n as hi * 2^64 + lo, from 32-bit halves */",
        "    {",
        "        const uint64_t a0 = m & 0xffffffffu, a1 = m >> 32;",
        "        const uint64_t b0 = n & 0xffffffffu, b1 = n >> 32;",
        "        const uint64_t p00 = a0 * b0, p01 = a0 * b1, p10 = a1 * b0, p11 = a1 * b1;",
        "        const uint64_t mid = (p00 >> 32) + (p01 & 0xffffffffu) + (p10 & 0xffffffffu);",
        "        lo = (p00 & 0xffffffffu) | (mid << 32);",
        "        hi = p11 + (p01 >> 32) + (p10 >> 32) + (mid >> 32);",
        "    }",
        "    for (q = hi; q != 0; q >>= 1) bits++;",
        "    if (hi == 0)",
        "        for (q = lo; q != 0; q >>= 1) bits++;",
        "    else",
        "        bits += 64;",
        "    if (bits <= 53)",
        "        return 0;  /* exact, below 2^53: the index is 0 */",
        "    shift = bits - 53;  /* 1 .. 64 */",
        "    if (shift < 64) {",
        "        q = (lo >> shift) | (shift == 0 ? 0 : hi << (64 - shift));",
        "        rest = lo & ((UINT64_C(1) << shift) - 1);",
        "        half = UINT64_C(1) << (shift - 1);",
        "    } else {",
        "        q = hi;",
        "        rest = lo;",
        "        half = UINT64_C(1) << 63;",
        "    }",
        "    if (rest > half || (rest == half && (q & 1) != 0))",
        "        q += 1;  /* may reach 2^53: the exponent goes up, the value stays right */",
        "    /* the rounded product is q * 2^shift; its integer part after >> 53 */",
        "    return shift >= 53 ? q << (shift - 53) : q >> (53 - shift);",
        "}",
        "",
    ]


def _source(gen: _Gen) -> str:
    s = gen.system
    n = gen.name
    fmt = gen.fmt
    body = _init(gen) + _step(gen)
    if s.host is not None:
        body += _sample(gen)
    out = _banner(gen, f"{n}.c: the compiled ENPS system, in {fmt.name} (integers only).")
    out += ["", f'#include "{n}.h"', ""]
    out += _arithmetic(gen)
    if "penps_tanh" in gen.used:
        out += _tanh(gen)
    if any(m.programs and m.mode != ir.PARALLEL and m.mode != ir.ENZYMATIC for m in s.membranes):
        out += _index_function(gen)
    out += [f"const {n}_params {n}_default_params = {{"]
    for p, f in zip(s.params, gen.param_fields, strict=True):
        r = fmt.round(p.default)
        assert r is not None
        out.append(f"    {_int(r)},  /* {f} = {c_comment(repr(p.default))} */")
    if not s.params:
        out.append("    0")
    out += ["};", ""]
    out += fail_helper(n)
    out += body
    places = [(f"{n}_AT_INPUT", "a host input"), (f"{n}_AT_PARAM", "a parameter")]
    out += texts(gen, [(DIVISION_KIND, "division by zero"), (OVERFLOW_KIND, "overflow")], places)
    return "\n".join(out)


def _init(gen: _Gen) -> list[str]:
    s = gen.system
    n = gen.name
    out = [
        f"static int {n}_initial_values({n}_values *init, const {n}_params *p, {n}_error *e)",
        "{",
    ]
    if not s.slots:
        out += ["    (void)init;"]
    out += ["    (void)p;", "    (void)e;"]
    for i, prm in enumerate(s.params):
        f = gen.param_fields[i]
        line, col = prm.span.line, prm.span.col
        out.append(
            f"    if (PENPS_OUT(p->{f})) {{ e->kind = {OVERFLOW_KIND}; e->where = {n}_AT_PARAM; "
            f"e->slot = {i}; e->line = {line}; e->col = {col}; e->step = 0; "
            f"return {OVERFLOW_KIND}; }}"
        )
    for i, (sl, e) in enumerate(zip(s.slots, s.init, strict=True)):
        f = gen.slot_fields[i]
        line, col = sl.span.line, sl.span.col
        fail = (
            f"{{ e->kind = {{kind}}; e->where = {n}_AT_INIT; e->slot = {i}; "
            f"e->line = {line}; e->col = {col}; e->step = 0; return {{kind}}; }}"
        )
        out.append("    {")
        out.append(f"        int64_t v;  /* {c_comment(sl.name, 60)} */")
        out += gen.value(e, 2, "v", fail, lambda _: "0")
        out.append(f"        init->{f} = v;")
        out.append("    }")
    out += ["    return 0;", "}", ""]
    return out + set_params_and_init(n)


def _draw(state: str, z: str, count: str) -> list[str]:
    """One splitmix64 draw advancing ``state`` (:func:`penps.codegen.c._draw_lines`), the
    last line the index int(u * count) in integers (:func:`_index_function`)."""
    return [*_draw_lines(state, z, "")[:-1], f"(int)penps_index({z}, (uint64_t)({count}))"]


def _choose(gen: _Gen, m: ir.IRMembrane, rng: str) -> tuple[list[str], dict[int, str], str]:
    """A membrane's choice on start-of-step values: the lines, each program's activity flag
    and the generator state after the choice (docs/semantics.md, "One step")."""
    s = gen.system
    lines: list[str] = []
    flags: dict[int, str] = {}
    chosen: dict[int, str] = {}
    t = m.index
    if m.mode == ir.RANDOM:
        st, r = local("st", t), local("r", t)
        lines.append(
            f"    /* membrane {c_comment(m.name, 60)}: random, one of {len(m.programs)} */"
        )
        lines.append(f"    uint64_t {st} = {rng};")
        drawn = _draw(st, local("z", t), str(len(m.programs)))
        lines += ["    " + x for x in drawn[:-1]]
        lines.append(f"    const int {r} = {drawn[-1]};")
        rng = st
        for j, pi in enumerate(m.programs):
            chosen[pi] = f"({r} == {j})"
    else:
        lines.append(f"    /* membrane {c_comment(m.name, 60)}: {m.mode} */")
    for pi in m.programs:
        p = s.programs[pi]
        terms = [chosen[pi]] if pi in chosen else []
        if p.enzyme is not None and p.reads:
            terms.append(gate_term(p, "int64_t", lines))
        if p.guard is not None:  # a failing operation makes the guard not hold
            u = local("u", pi)
            lines.append(f"    int {u} = 0;  /* the guard */")
            lines.append("    do {")
            lines.append("        int64_t v;")
            lines += gen.value(p.guard, 2, "v", "break", lambda i: local("s", i))
            lines.append(f"        {u} = v != 0;")
            lines.append("    } while (0);")
            terms.append(u)
        flags[pi] = " && ".join(terms) if terms else "1"
    if m.mode == ir.SEQUENTIAL:
        rng = _sequential(m, flags, rng, lines, draw=_draw)
    elif m.mode == ir.ONE_PARALLEL:
        rng = _one_parallel(s, m, flags, rng, lines, draw=_draw)
    return lines, flags, rng


def _share(gen: _Gen, f: str, num: int, den: int) -> str:
    """floor(f * num / den) as a C expression (den > 0)."""
    exact = gen.fmt.width + _bits(num) <= 62
    typ = "int64_t" if exact else "penps_big"
    if not exact:
        gen.used.add("penps_big")
    prod = f"(({typ}){f} * {_int(num)})"
    if den & (den - 1) == 0:
        return f"(int64_t)({prod} >> {den.bit_length() - 1})"
    helper = "penps_floordiv" if exact else "penps_floordiv_big"
    gen.used.add(helper)
    return f"(int64_t){helper}({prod}, {_int(den)})"


def _step(gen: _Gen) -> list[str]:
    """``NAME_step`` (:func:`penps.codegen.c.step_functions` on int64_t): every share added
    and checked, the remainder to the last target (docs/semantics.md, "Shares")."""
    n = gen.name

    def distribute(p: ir.IRProgram) -> list[str]:
        f = local("f", p.index)
        fail = (
            f"return {n}_fail(s, {OVERFLOW_KIND}, {p.index}, {p.span.line}, {p.span.col}, "
            "s->steps + 1)"
        )
        fractions = fixed.share_fractions(p.coefficients)
        lines = [f"    if ({local('a', p.index)}) {{  /* the shares of {c_comment(p.label)} */"]
        rest = f
        for k, (t, _) in enumerate(p.repartition):
            nt = local("n", t)
            if k < len(fractions):
                num, den = fractions[k]
                h = f"h{k}"
                lines.append(f"        const int64_t {h} = {_share(gen, f, num, den)};")
                rest = f"{rest} - {h}"
                lines.append(f"        {nt} += {h};")
            else:
                lines.append(f"        {nt} += {rest};")
            lines.append(f"        if (PENPS_OUT({nt})) {fail};")
        return lines + ["    }"]

    return step_functions(gen, "int64_t", "0", _choose, distribute)


def _sample(gen: _Gen) -> list[str]:
    """``NAME_sample`` (:func:`penps.codegen.c.sample_function` on int64_t, the general
    steps only): each input checked against the format first, in order."""
    s = gen.system
    n = gen.name
    host = s.host
    assert host is not None
    checks: list[str] = []
    for j, i in enumerate(host.inputs):
        sp = s.slots[i].span
        checks += [
            f"    if (PENPS_OUT(inputs[{j}])) {{",
            f"        {n}_fail(s, {OVERFLOW_KIND}, {n}_AT_INPUT, {sp.line}, {sp.col},",
            "                 s->steps + 1);",
            f"        if (s->error.where == {n}_AT_INPUT && s->error.slot == -1)",
            f"            s->error.slot = {i};",
            f"        return -{OVERFLOW_KIND};",
            "    }",
        ]
    return sample_function(gen, "int64_t", "0", checks, [])


#: The driver's exact decimal of a raw value (as penps.fixed.Format.text).
_DRIVER_FIXED = r"""
/* the exact decimal of raw value r: at most F digits after the point, trailing zeros
 * dropped, a whole number without a point (penps.fixed.Format.text) */
static void penps_text(int64_t r, char *out)
{
    char digits[24];
    int k = 0, nd = 0;
    uint64_t a = r < 0 ? (uint64_t)0 - (uint64_t)r : (uint64_t)r;
    uint64_t whole = a >> PENPS_F, rest = a & (((uint64_t)1 << PENPS_F) - 1);
    if (r < 0) out[k++] = '-';
    do {
        digits[nd++] = (char)('0' + (int)(whole % 10));
        whole /= 10;
    } while (whole != 0);
    while (nd > 0) out[k++] = digits[--nd];
    if (rest != 0) {
        out[k++] = '.';
        while (rest != 0) {  /* rest / 2^F: each digit is the integer part of rest * 10 */
            rest *= 10;
            out[k++] = (char)('0' + (int)(rest >> PENPS_F));
            rest &= ((uint64_t)1 << PENPS_F) - 1;
        }
    }
    out[k] = 0;
}
"""

#: ``--inputs``: a CSV cell read as Python reads a number, converted exactly into the format.
_DRIVER_PARSE = r"""
static int penps_lower(char c)
{
    return c >= 'A' && c <= 'Z' ? c - 'A' + 'a' : c;
}

static int penps_word(const char *t, const char *end, const char *word)
{
    while (*word && t < end && penps_lower(*t) == *word) { t++; word++; }
    return *word == 0 && t == end;
}

#define PENPS_KEEP 96  /* significant digits kept (the rest only: whether one is not 0) */

/* digits with single '_' between two digits, as Python reads a number, appended to dg
 * without leading zeros (at most PENPS_KEEP kept, the count in *nd; *nz: a dropped digit
 * was not 0); *point: the digits before the point (frac 0) or minus the leading zeros
 * after it (frac 1); *count: the digits read. Returns where the run ends. */
static const char *penps_digit_run(const char *t, const char *end, char *dg, int *nd,
                                   int *nz, long *point, int frac, int *count)
{
    *count = 0;
    while (t < end) {
        if (*t >= '0' && *t <= '9') {
            if (*nd == 0 && *t == '0') {
                if (frac) --*point;
            } else {
                if (*nd < PENPS_KEEP) dg[(*nd)++] = *t;
                else if (*t != '0') *nz = 1;
                if (!frac) ++*point;
            }
            ++*count;
            t++;
        } else if (*t == '_' && *count > 0 && t + 1 < end && t[1] >= '0' && t[1] <= '9') {
            t++;
        } else {
            break;
        }
    }
    return t;
}

/* A CSV cell read as Python reads a number (blanks around, a sign, digits with '_'
 * between them, a point, an exponent; inf, infinity, nan in any case), into raw *r:
 * 1 in the format; 2 a number outside the format (or not finite); 0 not a number.
 * The decimal is converted exactly: round(v * 2^F), ties to even. */
static int penps_parse(const char *t, const char *end, int64_t *r)
{
    char dg[PENPS_KEEP];
    int nd = 0, nz = 0, neg = 0, ni = 0, nf = 0, eneg = 0, j;
    long ex = 0, point = 0;
    uint64_t whole = 0, acc = 0;
    unsigned char fd[PENPS_F + 1];
    while (t < end && penps_blank(*t)) t++;
    while (end > t && penps_blank(end[-1])) end--;
    if (t < end && (*t == '+' || *t == '-')) neg = *t++ == '-';
    if (penps_word(t, end, "inf") || penps_word(t, end, "infinity") || penps_word(t, end, "nan"))
        return 2;
    t = penps_digit_run(t, end, dg, &nd, &nz, &point, 0, &ni);
    if (t < end && *t == '.')
        t = penps_digit_run(t + 1, end, dg, &nd, &nz, &point, 1, &nf);
    if (ni + nf == 0) return 0;
    if (t < end && (*t == 'e' || *t == 'E')) {
        int ne = 0;
        t++;
        if (t < end && (*t == '+' || *t == '-')) eneg = *t++ == '-';
        while (t < end) {
            if (*t >= '0' && *t <= '9') {
                if (ex < 100000000L) ex = ex * 10 + (*t - '0');
                ne++;
                t++;
            } else if (*t == '_' && ne > 0 && t + 1 < end && t[1] >= '0' && t[1] <= '9') {
                t++;
            } else {
                break;
            }
        }
        if (ne == 0) return 0;
    }
    if (t != end) return 0;
    if (nd == 0) { *r = 0; return 1; }  /* every digit 0 */
    /* the value: 0.d0 d1 d2 ... times 10^point, d0 not 0 */
    point += eneg ? -ex : ex;
    if (point > 17) return 2;  /* at least 10^17: outside every format */
    for (j = 0; j < point; j++)
        whole = whole * 10 + (uint64_t)(j < nd ? dg[j] - '0' : 0);
    if (whole > ((uint64_t)1 << (PENPS_W - 1 - PENPS_F))) return 2;
    /* the fraction: its first F + 1 digits and whether a later one is not 0 decide
     * round(fraction * 2^F) exactly (with F + 1 digits, 1/2 is on their grid) */
    {
        const long P = PENPS_F + 1;
        int sticky = nz, up = 0, more;
        long pos;
        for (j = 0; j < P; j++) {
            pos = point + j;  /* the index in dg of fraction digit j */
            fd[j] = (unsigned char)(pos >= 0 && pos < nd ? dg[pos] - '0' : 0);
        }
        for (pos = point + P < 0 ? 0 : point + P; pos < nd; pos++)
            if (dg[pos] != '0') sticky = 1;
        for (j = 0; j < PENPS_F; j++) {  /* the fraction times 2, F times: its bits */
            int c = 0, d;
            for (d = (int)P - 1; d >= 0; d--) {
                const int v = fd[d] * 2 + c;
                fd[d] = (unsigned char)(v % 10);
                c = v / 10;
            }
            acc = acc * 2 + (uint64_t)c;
        }
        acc += whole << PENPS_F;
        more = sticky;
        for (j = 1; j < P; j++)
            if (fd[j] != 0) more = 1;
        if (fd[0] > 5 || (fd[0] == 5 && (more || (acc & 1) != 0))) up = 1;
        acc += (uint64_t)up;
    }
    if (neg ? acc > (uint64_t)1 << (PENPS_W - 1) : acc > ((uint64_t)1 << (PENPS_W - 1)) - 1)
        return 2;
    *r = neg ? -(int64_t)acc : (int64_t)acc;
    return 1;
}
"""

#: The CSV reader of ``--inputs``: records as Python's csv module (the default dialect)
#: splits them: ',' between cells, '"' quoting with "" for a quote, a record ending at
#: \n, \r or \r\n outside quotes; a blank line is a record without cells.
_DRIVER_CSV = r"""
typedef struct {
    const char *start[PENPS_MAX_CELLS];
    const char *end[PENPS_MAX_CELLS];
    int n;
} penps_record;

/* the next record from *pos (< stop): 1, 0 at the end of the text, -1 too many cells.
 * A '"' opens a quoted part only at the start of a cell; inside it "" is a quote and a
 * lone '"' closes it. A quoted cell is kept with its quotes: penps_cell removes them. */
static int penps_next(const char **pos, const char *stop, penps_record *rec)
{
    const char *t = *pos;
    rec->n = 0;
    if (t >= stop) return 0;
    if (*t == '\n' || *t == '\r') {  /* a blank line */
        if (*t == '\r' && t + 1 < stop && t[1] == '\n') t++;
        *pos = t + 1;
        return 1;
    }
    for (;;) {
        int q = 0;
        if (rec->n == PENPS_MAX_CELLS) return -1;
        rec->start[rec->n] = t;
        while (t < stop) {
            if (*t == '"' && (q || t == rec->start[rec->n])) {
                if (q && t + 1 < stop && t[1] == '"') { t += 2; continue; }
                q = !q;
                t++;
                continue;
            }
            if (!q && (*t == ',' || *t == '\n' || *t == '\r')) break;
            t++;
        }
        rec->end[rec->n] = t;
        rec->n++;
        if (t < stop && *t == ',') { t++; continue; }
        if (t < stop && *t == '\r' && t + 1 < stop && t[1] == '\n') t++;
        *pos = t < stop ? t + 1 : t;
        return 1;
    }
}

/* cell i of rec without its quoting into buf (of size cap): its length, -1 if too long */
static int penps_cell(const penps_record *rec, int i, char *buf, int cap)
{
    const char *t = rec->start[i], *e = rec->end[i];
    int k = 0, q = 0;
    while (t < e) {
        if (*t == '"' && (q || t == rec->start[i])) {
            if (q && t + 1 < e && t[1] == '"') {
                if (k >= cap - 1) return -1;
                buf[k++] = '"';
                t += 2;
                continue;
            }
            q = !q;
            t++;
            continue;
        }
        if (k >= cap - 1) return -1;
        buf[k++] = *t++;
    }
    buf[k] = 0;
    return k;
}

static void penps_fail(const char *prog, const char *path, long line, const char *msg,
                       const char *a, const char *b)
{
    fprintf(stderr, "%s: error: %s", prog, path);
    if (line > 0) fprintf(stderr, ":%ld", line);
    fprintf(stderr, ": ");
    fprintf(stderr, msg, a, b);
    fputc('\n', stderr);
}

static int penps_is_blank_text(const char *t, const char *e)
{
    while (t < e && penps_blank(*t)) t++;
    return t == e;
}

/* the whole file (NULL after one line on stderr), its size in *size */
static char *penps_read_file(const char *prog, const char *path, long *size)
{
    long cap = 1 << 16;
    char *text;
    FILE *f = fopen(path, "rb");
    *size = 0;
    if (f == NULL) {
        penps_fail(prog, path, 0, "%s%s", strerror(errno), "");
        return NULL;
    }
    text = malloc((size_t)cap);
    while (text != NULL) {
        const size_t got = fread(text + *size, 1, (size_t)(cap - *size), f);
        *size += (long)got;
        if (*size < cap) break;
        cap *= 2;
        text = realloc(text, (size_t)cap);
    }
    fclose(f);
    if (text == NULL) fprintf(stderr, "%s: error: %s: out of memory\n", prog, path);
    return text;
}

/* cell c of rec without its quoting and its blanks around, in buf (of size cap) */
static const char *penps_name_cell(const penps_record *rec, int c, char *buf, int cap)
{
    int len = penps_cell(rec, c, buf, cap);
    const char *t = buf, *e;
    if (len < 0) len = 0;
    e = buf + len;
    while (t < e && penps_blank(*t)) t++;
    while (e > t && penps_blank(e[-1])) e--;
    buf[e - buf] = 0;
    return t;
}
"""


def _main(gen: _Gen) -> str:
    """The driver: ``./prog STEPS [SEED]`` prints the trace as ``penps run --number
    fixed:W.F --csv -``; with host inputs also ``./prog --inputs IN.csv [SEED]``, one
    sample per row, as ``penps run --inputs``."""
    s = gen.system
    n = gen.name
    fmt = gen.fmt
    x = gen.slot_fields
    host = s.host
    io = host is not None and bool(host.inputs)
    usage = "STEPS [SEED]" + (" | --inputs IN.csv [SEED]" if io else "")
    out = _banner(gen, f"{n}_main.c: ./prog {usage} prints the trace as penps run --csv -.")
    out += [
        "",
        f'#include "{n}.h"',
        "",
        "#include <errno.h>",
        "#include <stdio.h>",
        "#include <stdlib.h>",
        "#include <string.h>",
        "",
        f"#define PENPS_W {fmt.width}",
        f"#define PENPS_F {fmt.frac}",
        "",
        *_DRIVER_ARGUMENTS.splitlines(),
        *_DRIVER_FIXED.splitlines(),
        *(_DRIVER_PARSE.splitlines() if io else []),
        "",
        "static int penps_values(uint64_t k, const int64_t *v, int count)",
        "{",
        "    char buf[80];",
        "    int i;",
        '    if (printf("%llu", (unsigned long long)k) < 0) return -1;',
        "    for (i = 0; i < count; i++) {",
        "        penps_text(v[i], buf);",
        '        if (printf(",%s", buf) < 0) return -1;',
        "    }",
        "    return putchar('\\n') == EOF ? -1 : 0;",
        "}",
        "",
        f"static int penps_row(uint64_t k, const {n}_state *s)",
        "{",
        f"    int64_t v[{max(len(s.slots), 1)}];",
    ]
    for i in range(len(s.slots)):
        out.append(f"    v[{i}] = s->x.{x[i]};")
    out += [
        f"    return penps_values(k, v, {len(s.slots)});",
        "}",
        "",
        *driver_report(gen),
        "static int penps_header(const char *const *names, int count)",
        "{",
        "    int i;",
        '    if (fputs("step", stdout) == EOF) return -1;',
        "    for (i = 0; i < count; i++)",
        "        if (putchar(',') == EOF || fputs(names[i], stdout) == EOF) return -1;",
        "    return putchar('\\n') == EOF ? -1 : 0;",
        "}",
        "",
        f"static const char *const penps_names[{max(len(s.slots), 1)}] = {{",
    ]
    for sl in s.slots:
        out.append(f"    {c_string(sl.name)},")
    if not s.slots:
        out.append("    0")
    out += ["};", ""]
    if io:
        out += _inputs_mode(gen)
    out += [
        "int main(int argc, char **argv)",
        "{",
        f"    {n}_state s;",
        "    uint64_t steps, seed = 0, k;",
        '    const char *prog = argc > 0 ? argv[0] : "prog";',
    ]
    if io:
        out += [
            '    if (argc >= 3 && argc <= 4 && strcmp(argv[1], "--inputs") == 0) {',
            '        if (argc == 4 && !penps_argument(prog, "SEED", argv[3], 1, &seed))',
            "            return 2;",
            "        return penps_inputs(prog, argv[2], seed);",
            "    }",
        ]
    out += [
        *driver_arguments(n, usage),
        f"    if (penps_header(penps_names, {len(s.slots)}) != 0 || penps_row(0, &s) != 0)",
        "        return penps_write_error(prog, errno);",
        *driver_steps(n),
    ]
    return "\n".join(out)


def _inputs_rows(gen: _Gen) -> list[str]:
    """``--inputs``: the rows after the header, each cell a number of the format (raw), or
    RAW_MAX + 1 for one outside it (the sample refuses it); a ragged row or a cell that is not
    a number is one line and exit status 2, before anything runs."""
    host = gen.system.host
    assert host is not None
    k = len(host.inputs)
    n = gen.name
    return [
        f"    rows = malloc((size_t)(size / 2 + 1) * sizeof(int64_t) * {k} + 1);",
        "    if (rows == NULL) return 2;",
        "    for (line = 2;; line++) {",
        "        const int got = penps_next(&pos, stop, &rec);",
        "        if (got == 0) break;",
        "        if (got < 0 || rec.n != ncols) {",
        "            if (rec.n == 0 && got > 0) continue;  /* a blank line */",
        '            fprintf(stderr, "%s: error: %s:%ld: %d values, the header has %d\\n", prog,',
        "                    path, line, got < 0 ? PENPS_MAX_CELLS + 1 : rec.n, ncols);",
        "            return 2;",
        "        }",
        f"        for (j = 0; j < {k}; j++) {{",
        "            int64_t v = 0;",
        "            const int len = penps_cell(&rec, where[j], cell, (int)sizeof cell);",
        "            const int ok = len < 0 ? 0 : penps_parse(cell, cell + len, &v);",
        "            if (ok == 0 || penps_is_blank_text(cell, cell + (len < 0 ? 0 : len))) {",
        '                fprintf(stderr, "%s: error: %s:%ld: `%s` in column `%s` "',
        '                        "is not a number\\n",',
        '                        prog, path, line, len < 0 ? "..." : cell, penps_inputs_names[j]);',
        "                return 2;",
        "            }",
        f"            rows[nrows * {k} + j] = ok == 1 ? v : {n}_RAW_MAX + 1;",
        "        }",
        "        nrows++;",
        "    }",
    ]


def _inputs_mode(gen: _Gen) -> list[str]:
    """``--inputs IN.csv``: the file read whole and checked first (its messages those of
    ``penps run --inputs``), then one sample per row."""
    s = gen.system
    n = gen.name
    host = s.host
    assert host is not None
    ins = [s.slots[i].name for i in host.inputs]
    shown = list(host.outputs) or list(range(len(s.slots)))
    listed = ", ".join(ins)
    out = [
        f"#define PENPS_MAX_CELLS {max(64, 4 * len(ins))}",
        *_DRIVER_CSV.splitlines(),
        f"static const char *const penps_inputs_names[{len(ins)}] = {{",
        *[f"    {c_string(name)}," for name in ins],
        "};",
        f"static const char *const penps_shown_names[{len(shown)}] = {{",
        *[f"    {c_string(s.slots[i].name)}," for i in shown],
        "};",
        "",
        "static int penps_inputs(const char *prog, const char *path, uint64_t seed)",
        "{",
        f"    {n}_state s;",
        f"    int64_t in[{len(ins)}], outv[{max(len(host.outputs), 1)}], shown[{len(shown)}];",
        f"    int where[{len(ins)}], j, c, ncols;",
        "    char *text;",
        "    const char *pos, *stop;",
        "    long size = 0, line, nrows = 0, r;",
        "    int64_t *rows;",
        "    penps_record rec;",
        "    char cell[512];",
        "    if ((text = penps_read_file(prog, path, &size)) == NULL)",
        "        return 2;",
        "    pos = text;",
        "    stop = text + size;",
        "    if (size >= 3 && (unsigned char)text[0] == 0xEF && (unsigned char)text[1] == 0xBB",
        "        && (unsigned char)text[2] == 0xBF)",
        "        pos += 3;  /* utf-8-sig */",
        "    if (penps_next(&pos, stop, &rec) <= 0) {",
        '        penps_fail(prog, path, 1, "no header (the model\'s inputs: %s)%s",',
        f'                   {c_string(listed)}, "");',
        "        return 2;",
        "    }",
        "    ncols = rec.n;",
        "    for (c = 0; c < ncols; c++) {  /* every column an input, by its stripped name */",
        "        const char *t = penps_name_cell(&rec, c, cell, (int)sizeof cell);",
        "        int found = 0;",
        f"        for (j = 0; j < {len(ins)}; j++)",
        "            if (strcmp(t, penps_inputs_names[j]) == 0) found = 1;",
        "        if (!found) {",
        '            penps_fail(prog, path, 1, "column `%s` is not an input of the model "',
        f'                       "(its inputs: %s)", t, {c_string(listed)});',
        "            return 2;",
        "        }",
        "    }",
        f"    for (j = 0; j < {len(ins)}; j++) {{",
        "        where[j] = -1;",
        "        for (c = ncols - 1; c >= 0; c--) {  /* the first column of the name */",
        "            const char *t = penps_name_cell(&rec, c, cell, (int)sizeof cell);",
        "            if (strcmp(t, penps_inputs_names[j]) == 0) where[j] = c;",
        "        }",
        "        if (where[j] < 0) {",
        '            penps_fail(prog, path, 1, "no column `%s` (the model\'s inputs: %s)",',
        f"                       penps_inputs_names[j], {c_string(listed)});",
        "            return 2;",
        "        }",
        "    }",
        *_inputs_rows(gen),
        "    free(text);",
        f"    if ({n}_init(&s, NULL, seed) != 0) {{",
        "        penps_report(&s);",
        "        return 1;",
        "    }",
        "    errno = 0;",
        f"    if (penps_header(penps_shown_names, {len(shown)}) != 0)",
        "        return penps_write_error(prog, errno);",
    ]
    get = [f"    shown[{k}] = s.x.{gen.slot_fields[i]};" for k, i in enumerate(shown)]
    out += get
    out += [
        f"    if (penps_values(0, shown, {len(shown)}) != 0)",
        "        return penps_write_error(prog, errno);",
        "    for (r = 0; r < nrows; r++) {",
        f"        for (j = 0; j < {len(ins)}; j++) in[j] = rows[r * {len(ins)} + j];",
        f"        if ({n}_sample(&s, in, outv) < 0) {{",
        "            if (fflush(stdout) != 0)",
        "                return penps_write_error(prog, errno);",
        "            penps_report(&s);",
        "            return 1;",
        "        }",
    ]
    if host.outputs:
        out += [f"        shown[{k}] = outv[{k}];" for k in range(len(shown))]
    else:
        out += ["    " + line for line in get]
    out += [
        f"        if (penps_values((uint64_t)r + 1, shown, {len(shown)}) != 0)",
        "            return penps_write_error(prog, errno);",
        "    }",
        "    free(rows);",
        "    if (fflush(stdout) != 0 || ferror(stdout) || fclose(stdout) != 0)",
        "        return penps_write_error(prog, errno);",
        "    return 0;",
        "}",
        "",
    ]
    return out
