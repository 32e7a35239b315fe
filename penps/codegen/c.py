"""The C back end: IR -> ``NAME.h``, ``NAME.c`` and ``NAME_main.c`` (C99).

The generated code performs the floating-point operations of the reference interpreter
(:mod:`penps.engines.interp`) in the same order and calls the same C library functions, so a
program built with ``cc -std=c99 -O2 -ffp-contract=off NAME.c NAME_main.c -lm`` prints
the same trace as ``penps run FILE --csv -``, bit for bit. ``-ffp-contract=off`` forbids
the compiler to fuse ``a * b + c`` into one fused multiply-add, which rounds once instead
of twice and so gives a different double.

The C API (``docs/embedding.md``): a parameter struct ``NAME_params`` (defaults in
``NAME_default_params``), a state struct ``NAME_state`` holding the values, the initial
values, the parameters, the splitmix64 generator, the step counter and the error record;
``NAME_init``, ``NAME_step`` and, for a model with a ``host`` block, ``NAME_sample``.
No heap, no global mutable state, no undefined behaviour on any input: every division,
power and domain is checked before the operation (unless compiled for IEEE semantics,
where IEC 60559 arithmetic is assumed), integer arithmetic is unsigned, and the one
float-to-integer conversion (a random draw) is of a value known to be in range.

Safety: nothing from a model reaches the C text except
- names as struct fields when they pass :func:`c_names` (a C identifier, not a keyword,
  not reserved, not a macro of the standard headers), otherwise mangled;
- names and file names inside string literals, every byte outside a small safe set
  written as an octal escape;
- numbers as exact hexadecimal floating constants (integers as decimals);
- comments reduced by :func:`c_comment` (no ``*/``, no trigraph, printable ASCII).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .. import ir
from ..frontend.lower import expr_text, reads_of
from ..kernel import (
    DIVISION_KIND,
    DOMAIN_KIND,
    NONFINITE_KIND,
    SPLITMIX_GAMMA,
    SPLITMIX_M1,
    SPLITMIX_M2,
)
from ..outputs import file_mode
from ..version import __version__
from . import specialise
from .emitter import Emitter, ExprWriter, Syntax, pairwise, program_text
from .target import EmitOptions, Target

# ---------------------------------------------------------------- names

_C_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,62}")

#: C89 to C23 keywords (and the alternative spellings of C23's).
C_KEYWORDS = frozenset(
    """auto break case char const continue default do double else enum extern float for goto
    if inline int long register restrict return short signed sizeof static struct switch
    typedef union unsigned void volatile while alignas alignof bool constexpr false nullptr
    static_assert thread_local true typeof typeof_unqual asm fortran""".split()
)

#: Macros (and macro-like names) of the standard headers the generated files and a host
#: program are likely to include: <math.h>, <stdint.h>, <stdio.h>, <stdlib.h>, <stddef.h>,
#: <errno.h>, <assert.h>, <float.h>, <limits.h>, <stdbool.h>, <complex.h>, <iso646.h>.
C_RESERVED = frozenset(
    """HUGE_VAL HUGE_VALF HUGE_VALL INFINITY NAN FP_INFINITE FP_NAN FP_NORMAL FP_SUBNORMAL
    FP_ZERO FP_FAST_FMA FP_FAST_FMAF FP_FAST_FMAL FP_ILOGB0 FP_ILOGBNAN MATH_ERRNO
    MATH_ERREXCEPT math_errhandling fpclassify isfinite isinf isnan isnormal signbit
    isgreater isgreaterequal isless islessequal islessgreater isunordered
    EOF NULL BUFSIZ FILENAME_MAX FOPEN_MAX L_tmpnam SEEK_CUR SEEK_END SEEK_SET TMP_MAX
    stdin stdout stderr EXIT_SUCCESS EXIT_FAILURE RAND_MAX MB_CUR_MAX errno assert
    offsetof CHAR_BIT SCHAR_MIN SCHAR_MAX UCHAR_MAX CHAR_MIN CHAR_MAX MB_LEN_MAX SHRT_MIN
    SHRT_MAX USHRT_MAX INT_MIN INT_MAX UINT_MAX LONG_MIN LONG_MAX ULONG_MAX LLONG_MIN
    LLONG_MAX ULLONG_MAX SIZE_MAX PTRDIFF_MIN PTRDIFF_MAX WCHAR_MIN WCHAR_MAX WINT_MIN
    WINT_MAX SIG_ATOMIC_MIN SIG_ATOMIC_MAX complex imaginary I and and_eq bitand bitor
    compl not not_eq or or_eq xor xor_eq main PENPS_DEG PENPS_HALF_PI""".split()
)
#: Name patterns reserved for the standard headers' macros: E<digit|upper> (errno.h),
#: DBL_/FLT_/LDBL_ (float.h), INT*/UINT* limits and constants (stdint.h), M_ constants,
#: PRI/SCN (inttypes.h), FP_, SIG, LC_, __ and _<upper>.
_RESERVED_PATTERN = re.compile(
    r"E[0-9A-Z].*|(DBL|FLT|LDBL|FP|LC|M|SIG)_.*|SIG[A-Z].*|U?INT(MAX|PTR|_LEAST|_FAST)?[0-9]*_"
    r"(MAX|MIN|C|WIDTH)|(PRI|SCN)[a-zX].*|_.*|.*__.*"
)


def _is_safe_name(name: str) -> bool:
    return (
        _C_IDENT.fullmatch(name) is not None
        and name not in C_KEYWORDS
        and name not in C_RESERVED
        and _RESERVED_PATTERN.fullmatch(name) is None
    )


def c_names(names: Sequence[str], fallback: str) -> list[str]:
    """The C field name of each model name, unique within ``names``.

    A name that is a C identifier of up to 63 characters, not a keyword, not reserved
    (leading ``_``, ``__`` anywhere) and not a macro of the standard headers is kept as
    it is. Any other name becomes its letters, digits and single underscores (others
    replaced by ``_``) with a trailing ``_`` (``int`` -> ``int_``); an empty or
    non-alphabetic start gets ``FALLBACK<i>_``. A name whose result is already taken
    gets ``_<i>`` appended (``i``: its index), repeated until it is unique. Kept names are
    taken first, so a valid name is never renamed because of a mangled one.
    """
    out: list[str | None] = [None] * len(names)
    used: set[str] = set()
    for i, n in enumerate(names):
        if _is_safe_name(n) and n not in used:
            out[i] = n
            used.add(n)
    for i, n in enumerate(names):
        if out[i] is not None:
            continue
        base = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9_]", "_", n)).strip("_")[:50]
        cand = base + "_"
        if not base or not base[0].isalpha() or not _is_safe_name(cand):
            cand = f"{fallback}{i}_{base}_" if base else f"{fallback}{i}_"
        while cand in used:
            cand += f"{i}_"
        out[i] = cand
        used.add(cand)
    return [n for n in out if n is not None]


def c_prefix(system_name: str) -> str:
    """NAME: the prefix of the files, types and functions (the system's name, mangled
    like a field name if it is not a safe C identifier)."""
    return c_names([system_name], "system")[0].rstrip("_") or "system"


_SAFE_STRING = re.compile(r"[A-Za-z0-9 _.,:;=+\-/()|<>\[\]{}#@!$%^&~`]")


def c_string(text: str) -> str:
    """``text`` as a C string literal (UTF-8; every byte outside a safe set, and ``?``,
    as a three-digit octal escape, so neither quotes, backslashes nor trigraphs appear)."""
    out = []
    for ch in text:
        if _SAFE_STRING.fullmatch(ch):
            out.append(ch)
        else:
            out += [f"\\{b:03o}" for b in ch.encode("utf-8")]
    return '"' + "".join(out) + '"'


def c_comment(text: str, limit: int = 160) -> str:
    """Text fit for the inside of a ``/* */`` comment: printable ASCII, no ``*/``, no
    ``/*``, no ``??`` (trigraphs), no backslash."""
    t = "".join(c if " " <= c <= "~" and c != "\\" else "?" for c in text)
    t = t.replace("*/", "*_/").replace("/*", "/_*")
    while "??" in t:
        t = t.replace("??", "?_?")
    return t if len(t) <= limit else t[: limit - 3] + "..."


def c_double(v: float) -> str:
    """A double as an exact C constant: an integer as ``2.0``, else hexadecimal."""
    v = float(v)
    if math.isnan(v):
        return "((double)NAN)"
    if math.isinf(v):
        return "((double)INFINITY)" if v > 0 else "(-(double)INFINITY)"
    if v == int(v) and abs(v) < 2.0**53 and not (v == 0.0 and math.copysign(1.0, v) < 0):
        text = f"{int(v)}.0"
    else:
        text = v.hex()
    return f"({text})" if text.startswith("-") else text


# ---------------------------------------------------------------- expressions

_DEG = math.pi / 180.0
_HALF_PI = math.pi / 2.0

#: How C writes an expression (:mod:`penps.codegen.emitter`): every operand of a checked
#: operation in a ``const double`` temporary, checked or not (readable, and free in C).
C = Syntax(
    literal=c_double,
    code=lambda f: f.c,
    temp="const double {name} = {value};",
    assign="{name} = {value};",
    compare="({a} {op} {b} ? 1.0 : 0.0)",
    power="pow({a}, {b})",
    both="{a} && {b}",
    floor="floor({x})",
    select="{c} ? {a} : {b}",
    nonfinite="!isfinite({x})",
    eager_temps=True,
)


#: The identity, through a ``volatile`` the compiler may not see through: an operand of a
#: function or a power that reads no slot goes through it. GCC evaluates a C library call on
#: constants at compile time (``sinh(2.0)``, ``exp(0.1)``, ``pow(2.0, 0.5)``, also after
#: propagating a ``const`` or a parameter default, even at -O0), correctly rounded, where the
#: C library, which the interpreter calls at run time, may differ in the last bit.
OPAQUE = "penps_opaque"
_OPAQUE_DEFINITION = [
    "/* v, read back through a volatile: the compiler cannot fold a call on it */",
    f"static double {OPAQUE}(double v)",
    "{",
    "    volatile double t = v;",
    "    return t;",
    "}",
    "",
]


class _Expr(ExprWriter):
    """Straight-line C for one expression, each check an early exit through ``fail`` (a
    format string taking ``{kind}``)."""

    def __init__(self, gen: _Gen, out: Emitter, fail: str, slot: Callable[[int], str]):
        fields = gen.param_fields
        super().__init__(C, out, gen.checked, gen.fresh, slot, lambda i: f"p->{fields[i]}")
        self.fail = fail
        self.gen = gen

    def on_check(self, condition: str, kind: int) -> None:
        self.out(f"if ({condition}) {self.fail.replace('{kind}', str(kind))};")

    def operand(self, e: ir.IExpr) -> str:
        # an operand that reads no slot (constants, parameters): through OPAQUE, so that the
        # compiler calls the C library at run time, as the interpreter does
        text = self.expr(e)
        if reads_of(e):
            return text
        self.gen.opaque = True
        return f"{OPAQUE}({text})"


#: The generated locals: each role's prefix (letters only, each once) and what it holds. A
#: local is its role's prefix followed by its keys (decimal integers joined by ``_``): the
#: name gives back the prefix (the letters before the first digit) and the keys, so two
#: different locals never get the same name, whatever the model. Every other identifier of
#: the generated functions (``s``, ``p``, ``i``, ``ok``, ...) has no digit, so it cannot be
#: the name of a local either, and none of these is a <math.h> name (``y0``, ``j1``).
LOCALS = {
    "t": "a temporary of an expression",
    "s": "the start-of-step value of a slot",
    "n": "the new value of a slot (in a specialised step: slot, node)",
    "v": "the value of a slot in the specialised steps",
    "a": "the activity flag of a program (after the membrane's choice)",
    "f": "the production value of a program (in a specialised step: program, node)",
    "low": "the least value a gated program reads (program[, node])",
    "g": "a gate of a sequential membrane's program, or of a specialised step (program, node)",
    "h": "a sequential membrane's chosen program (program)",
    "hv": "the halting condition after a specialised step (node)",
    "q": "a random membrane: the generator state after its draw (membrane)",
    "z": "the draw being mixed (membrane)",
    "r": "the drawn index (membrane)",
    "st": "the generator state a membrane draws from (membrane)",
    "k": "the number of active programs of a sequential membrane (membrane)",
    "c": "a sequential membrane's count of active programs passed (membrane)",
    "ord": "a one-parallel membrane's shuffled order (membrane)",
    "on": "a one-parallel membrane's active programs, by position (membrane)",
    "took": "a one-parallel membrane's taken programs, by position (membrane)",
    "u": "the value of a program's guard, 1.0 or 0.0 (program)",
    "e": "a value of the specialised sample (number)",
    "b": "a flag of the specialised sample: a gate or the halting condition (number)",
}
assert all(p.isalpha() for p in LOCALS)


def local(role: str, *keys: int) -> str:
    """The C name of a generated local: ``role`` (a prefix of :data:`LOCALS`) and its keys."""
    if role not in LOCALS or not keys or any(k < 0 for k in keys):
        raise ValueError(f"not a local: {role!r} {keys!r}")
    return role + "_".join(str(k) for k in keys)


class _Gen:
    def __init__(self, system: ir.IRSystem, checked: bool, specialised: bool = True):
        self.system = system
        self.checked = checked
        self.specialised = specialised
        self.name = c_prefix(system.name)
        self.slot_fields = c_names([s.name for s in system.slots], "v")
        self.param_fields = c_names([p.name for p in system.params], "p")
        self.counter = 0
        self.opaque = False  # whether a call reads an operand through OPAQUE
        self.bits = False  # whether the specialised sample compares the bits of doubles

    def fresh(self) -> str:
        self.counter += 1
        return local("t", self.counter)

    def value(
        self, e: ir.IExpr, indent: int, target: str, fail: str, slot: Callable[[int], str]
    ) -> list[str]:
        """Lines setting ``target`` (declared by the caller) to ``e``, checks included; the
        finiteness of the value is the last check, as in the interpreter."""
        out = Emitter(indent)
        _Expr(self, out, fail, slot).value(e, target)
        return out.lines


# ---------------------------------------------------------------- the files


@dataclass(frozen=True)
class CFiles:
    """The three generated files: name -> text."""

    name: str
    header: str
    source: str
    main: str

    def files(self) -> dict[str, str]:
        return {
            f"{self.name}.h": self.header,
            f"{self.name}.c": self.source,
            f"{self.name}_main.c": self.main,
        }


def generate(
    system: ir.IRSystem,
    ieee: bool = False,
    specialised: bool = True,
    params: Mapping[str, float] | None = None,
) -> CFiles:
    """The C files of a system (deterministic for a given IR, mode and parameters);
    ``specialised``: ``NAME_sample`` takes the specialised steps of :mod:`penps.codegen.specialise`
    where it can (faster, about twice the code); ``params``: parameter values by name
    (``penps compile --set``) that replace the model's defaults, in ``NAME_default_params``
    and in what the specialised steps assume (ValueError for a name the model lacks)."""
    if params:
        system = with_defaults(system, params)
    gen = _Gen(system, checked=not ieee, specialised=specialised)
    return CFiles(gen.name, _header(gen, ieee), _source(gen), _main(gen))


def with_defaults(system: ir.IRSystem, params: Mapping[str, float]) -> ir.IRSystem:
    """``system`` with the defaults of the parameters named in ``params`` replaced."""
    known = {p.name for p in system.params}
    unknown = sorted(set(params) - known)
    if unknown:
        raise ValueError(
            f"no parameter {unknown[0]!r} (the model has: {', '.join(sorted(known)) or 'none'})"
        )
    return dataclasses.replace(
        system,
        params=tuple(
            dataclasses.replace(p, default=float(params[p.name])) if p.name in params else p
            for p in system.params
        ),
    )


def write(files: CFiles, folder: str, force: bool = False) -> list[str]:
    """Write the three files into ``folder`` as one set; returns their paths.

    ``folder`` is created if missing, but not its parent (FileNotFoundError). An existing file
    of the set is replaced only with ``force`` (FileExistsError names it, before anything is
    written), and only if it is a file (IsADirectoryError). Other files in ``folder`` are
    never touched. The set is written into a temporary folder first and then swapped in:

    - a new ``folder``: the temporary folder is made beside it (``.FOLDER.penps-*`` in its
      parent) and renamed to ``folder``, one atomic rename: ``folder`` appears with all three
      files or not at all;
    - an existing ``folder``: the temporary folder is made inside it, so that every rename
      stays within one file system; each old file of the set is renamed into it, then each new
      one out of it into place. POSIX has no atomic rename of several files, so if any rename
      fails, those done are undone in reverse order (each an atomic rename too): the folder
      then holds the whole old set, as before, and the error is raised. Only a crash between
      two renames can leave a mixed set (and the temporary folder, with the old files in it).

    Each new file is flushed to the disk (``fsync``) before it is renamed into place, and gets
    the mode of the file it replaces (a new file: 0666 less the umask).
    """
    names = list(files.files())
    paths = [os.path.join(folder, n) for n in names]
    if os.path.isdir(folder):
        for path in paths:
            if os.path.lexists(path) and not force:
                raise FileExistsError(f"{path}: exists; not overwriting it (use --force)")
            if os.path.isdir(path) and not os.path.islink(path):
                raise IsADirectoryError(f"{path}: is a folder; not replacing it")
        _swap_in(files, folder)
        return paths
    if os.path.lexists(folder):
        raise NotADirectoryError(f"{folder}: not a folder")
    parent, base = os.path.split(os.path.abspath(folder))
    if not os.path.isdir(parent):
        raise FileNotFoundError(f"{folder}: folder {parent} does not exist")
    tmp = tempfile.mkdtemp(prefix=f".{base}.penps-", dir=parent)
    try:
        _write_new(files, tmp, folder)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's 0700 would stay the folder's
        os.rename(tmp, folder)  # fails if a folder with files in it appeared there meanwhile
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _sync_folder(parent)
    return paths


def _write_new(files: CFiles, tmp: str, folder: str) -> None:
    """The set in the temporary folder ``tmp``, each with the mode of its namesake in
    ``folder``, flushed to the disk."""
    for name, text in files.files().items():
        path = os.path.join(tmp, name)
        with open(path, "x", encoding="utf-8", newline="\n") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(path, file_mode(os.path.join(folder, name)))
    _sync_folder(tmp)


def _swap_in(files: CFiles, folder: str) -> None:
    """Replace the set in the existing ``folder`` (see :func:`write`)."""
    tmp = tempfile.mkdtemp(prefix=f".{files.name}.penps-", dir=folder)
    done: list[tuple[str, str]] = []  # the renames made, to undo in reverse order
    try:
        _write_new(files, tmp, folder)
        for name in files.files():
            target = os.path.join(folder, name)
            if os.path.isdir(target) and not os.path.islink(target):
                raise IsADirectoryError(f"{target}: is a folder; not replacing it")
            if os.path.lexists(target):
                old = os.path.join(tmp, f"old-{name}")
                os.rename(target, old)
                done.append((target, old))
            os.rename(os.path.join(tmp, name), target)
            done.append((os.path.join(tmp, name), target))
    except BaseException:
        for src, dst in reversed(done):
            with contextlib.suppress(OSError):
                os.rename(dst, src)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    shutil.rmtree(tmp, ignore_errors=True)  # the old files of the set, replaced with force
    _sync_folder(folder)


def _sync_folder(folder: str) -> None:
    """Flush a folder's entries (the renames) to the disk, where the system allows it."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _banner(gen: _Gen, what: str) -> list[str]:
    s = gen.system
    return [
        f"/* {c_comment(what)}",
        f" * Generated by penps {__version__} from {c_comment(s.file, 100)}; do not edit.",
        f" * source sha256: {s.source_hash}",
        f" * system: {c_comment(s.name, 80)}",
        " */",
    ]


def _header(gen: _Gen, ieee: bool) -> str:
    s = gen.system
    n = gen.name
    host = s.host
    out = _banner(gen, f"{n}.h: the C API of the compiled ENPS system (docs/embedding.md).")
    guard = f"PENPS_{n.upper()}_H"
    out += [f"#ifndef {guard}", f"#define {guard}", "", "#include <stdint.h>", ""]
    arith = "IEEE (inf/nan propagate)" if ieee else "checked (runtime errors)"
    out.append(f"/* arithmetic: {arith} */")
    out.append(f"#define {n}_N_SLOTS {len(s.slots)}")
    out.append(f"#define {n}_N_PARAMS {len(s.params)}")
    out.append(f"#define {n}_N_PROGRAMS {len(s.programs)}")
    if host is not None:
        out.append(f"#define {n}_N_INPUTS {len(host.inputs)}")
        out.append(f"#define {n}_N_OUTPUTS {len(host.outputs)}")
        out.append(f"#define {n}_MAX_STEPS {host.max_steps}")
    out += [
        "",
        "/* error kinds: the return value of init and step, minus that of sample */",
        f"#define {n}_OK 0",
        f"#define {n}_DIVISION {DIVISION_KIND}  /* division by zero, 0 to a negative power */",
        f"#define {n}_DOMAIN {DOMAIN_KIND}  /* a value outside a function's domain */",
        f"#define {n}_NONFINITE {NONFINITE_KIND}  /* a production value is inf or nan */",
        "/* where: a program index (0-based, membrane pre-order then source order), or */",
        f"#define {n}_AT_HALT (-1)  /* the halting condition */",
        f"#define {n}_AT_INIT (-2)  /* an initial value (error.slot tells which) */",
        "",
        "typedef struct {",
        "    int kind;        /* 0: no error */",
        "    int where;       /* program index, or _AT_HALT, _AT_INIT */",
        "    int slot;        /* for _AT_INIT: the slot; else -1 */",
        "    int line, col;   /* the source position (0 if none) */",
        "    uint64_t step;   /* the step that failed (1-based since init; 0: at init) */",
        f"}} {n}_error;",
        "",
        "/* parameters; the defaults are in " + f"{n}_default_params */",
        "typedef struct {",
    ]
    for p, f in zip(s.params, gen.param_fields, strict=True):
        out.append(f"    double {f};  /* {c_comment(p.name, 60)} = {c_comment(repr(p.default))} */")
    if not s.params:
        out.append("    double unused_;  /* the model has no parameters */")
    out += [f"}} {n}_params;", ""]
    out.append("/* one double per variable and enzyme, in slot order */")
    out.append("typedef struct {")
    for sl, f in zip(s.slots, gen.slot_fields, strict=True):
        mem = s.membranes[sl.membrane].name
        out.append(
            f"    double {f};  /* {sl.kind} {c_comment(sl.name, 60)} of {c_comment(mem, 60)} */"
        )
    if not s.slots:
        out.append("    double unused_;  /* the model has no variables */")
    out += [f"}} {n}_values;", "", *state_and_api(n)]
    if host is not None:
        out += sample_declaration(gen, "double")
    out += header_end(n, guard)
    return "\n".join(out)


def state_and_api(n: str) -> list[str]:
    """The header's state struct and the declarations of init, set_params and step (one
    text for every number format)."""
    return [
        "typedef struct {",
        f"    {n}_values x;      /* the current values */",
        f"    {n}_values x0;     /* the initial values (what restore writes back) */",
        f"    {n}_params p;      /* the parameters the programs read */",
        "    uint64_t rng;        /* splitmix64 state of the random membranes */",
        "    uint64_t steps;      /* steps run since init */",
        "    uint64_t last_steps; /* steps run by the last sample */",
        "    int halted;          /* 1 if the last sample stopped on its halting condition */",
        f"    {n}_error error;   /* the first runtime error since init */",
        f"}} {n}_state;",
        "",
        f"extern const {n}_params {n}_default_params;",
        "",
        "/* Initial values from the parameters (NULL: the defaults), counters cleared, the",
        " * generator seeded; 0, or an error kind (then s->error says where). */",
        f"int {n}_init({n}_state *s, const {n}_params *params, uint64_t seed);",
        "/* New parameter values: the initial values are recomputed, the state is kept. */",
        f"int {n}_set_params({n}_state *s, const {n}_params *params);",
        "/* Run n steps; 0, or an error kind: the state is then as at the start of the",
        " * failing step and s->error says which program failed, where and at which step. */",
        f"int {n}_step({n}_state *s, uint64_t n);",
    ]


def sample_declaration(gen: Any, ctype: str, note: str = "") -> list[str]:
    """The comment and declaration of NAME_sample, its inputs and outputs of ``ctype``."""
    s = gen.system
    n = gen.name
    host = s.host
    assert host is not None
    ins = ", ".join(s.slots[i].name for i in host.inputs) or "none"
    outs = ", ".join(s.slots[i].name for i in host.outputs) or "none"
    cond = "" if host.until is None else f" until {expr_text(host.until, s)}"
    return [
        "/* One host sample: restore, write the inputs, run "
        + c_comment(f"{host.max_steps} steps" if host.until is None else "the steps" + cond)
        + f" (at most {host.max_steps}), read the outputs{note}.",
        f" * inputs[{n}_N_INPUTS]: {c_comment(ins)}",
        f" * outputs[{n}_N_OUTPUTS]: {c_comment(outs)}",
        " * Returns the number of steps run, or minus an error kind (outputs untouched). */",
        f"int {n}_sample({n}_state *s, const {ctype} *inputs, {ctype} *outputs);",
    ]


def header_end(n: str, guard: str) -> list[str]:
    """The header's last lines: the texts of errors and places, the include guard's end."""
    return [
        '/* The text of an error kind, and the label of a program ("m1 program 2"). */',
        f"const char *{n}_error_text(int kind);",
        f"const char *{n}_where_text(int where);",
        "",
        f"#endif /* {guard} */",
        "",
    ]


def _source(gen: _Gen) -> str:
    s = gen.system
    n = gen.name
    out = _banner(gen, f"{n}.c: the compiled ENPS system.")
    out += [
        "",
        f'#include "{n}.h"',
        "",
        "#include <math.h>",
        "#include <string.h>",
        "",
        f"#define PENPS_DEG {c_double(_DEG)}  /* pi / 180 */",
        f"#define PENPS_HALF_PI {c_double(_HALF_PI)}  /* pi / 2 */",
        "",
        f"const {n}_params {n}_default_params = {{",
    ]
    for p, f in zip(s.params, gen.param_fields, strict=True):
        out.append(f"    {c_double(p.default)},  /* {f} */")
    if not s.params:
        out.append("    0.0")
    out += ["};", ""]
    if gen.checked:  # IEEE code never fails
        out += fail_helper(n)
    body = _init(gen) + _step(gen)
    if s.host is not None:
        body += _sample(gen)
    if gen.opaque:
        out += _OPAQUE_DEFINITION
    if gen.bits:
        out += [
            "/* the 64 bits of a double (the specialised sample compares them) */",
            f"static uint64_t {n}_bits(double v)",
            "{",
            "    uint64_t b;",
            "    memcpy(&b, &v, sizeof b);",
            "    return b;",
            "}",
            "",
        ]
    out += body
    out += _texts(gen)
    return "\n".join(out)


def fail_helper(n: str) -> list[str]:
    """NAME_fail: the first error recorded in the state; returns its kind."""
    return [
        f"static int {n}_fail({n}_state *s, int kind, int where, int line, int col, uint64_t step)",
        "{",
        "    if (s->error.kind == 0) {",
        "        s->error.kind = kind;",
        "        s->error.where = where;",
        "        s->error.slot = -1;",
        "        s->error.line = line;",
        "        s->error.col = col;",
        "        s->error.step = step;",
        "    }",
        "    return kind;",
        "}",
        "",
    ]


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
    for i, (sl, e) in enumerate(zip(s.slots, s.init, strict=True)):
        f = gen.slot_fields[i]
        line, col = sl.span.line, sl.span.col
        fail = (
            f"{{ e->kind = {{kind}}; e->where = {n}_AT_INIT; e->slot = {i}; "
            f"e->line = {line}; e->col = {col}; e->step = 0; return {{kind}}; }}"
        )
        out.append("    {")
        out.append(f"        double v;  /* {c_comment(sl.name, 60)} */")
        out += gen.value(e, 2, "v", fail, lambda _: "0.0")
        out.append(f"        init->{f} = v;")
        out.append("    }")
    out += ["    return 0;", "}", ""]
    return out + set_params_and_init(n)


def set_params_and_init(n: str) -> list[str]:
    """NAME_set_params and NAME_init, on NAME_initial_values (one text for every format)."""
    return [
        f"int {n}_set_params({n}_state *s, const {n}_params *params)",
        "{",
        f"    {n}_values init;",
        f"    {n}_error e = {{0, 0, -1, 0, 0, 0}};",
        f"    int r = {n}_initial_values(&init, params, &e);",
        "    if (r != 0) {",
        "        if (s->error.kind == 0)",
        "            s->error = e;",
        "        return r;",
        "    }",
        "    s->p = *params;",
        "    s->x0 = init;",
        "    return 0;",
        "}",
        "",
        f"int {n}_init({n}_state *s, const {n}_params *params, uint64_t seed)",
        "{",
        f"    {n}_error none = {{0, 0, -1, 0, 0, 0}};",
        "    int r;",
        "    s->error = none;",
        "    s->rng = seed;",
        "    s->steps = 0;",
        "    s->last_steps = 0;",
        "    s->halted = 0;",
        f"    r = {n}_set_params(s, params ? params : &{n}_default_params);",
        "    if (r != 0)",
        "        return r;",
        "    s->x = s->x0;",
        "    return 0;",
        "}",
        "",
    ]


def gate_term(p: ir.IRProgram, ctype: str, lines: list[str]) -> str:
    """The C condition of ``p``'s enzyme gate, ``E > min(reads)`` over the step's start values
    (``s`` locals of type ``ctype``); the minimum of several reads goes into ``lines``."""
    assert p.enzyme is not None and p.reads
    low = local("s", p.reads[0])
    if len(p.reads) > 1:
        low = local("low", p.index)
        lines.append(f"    {ctype} {low} = {local('s', p.reads[0])};")
        for rd in p.reads[1:]:
            lines.append(f"    if ({local('s', rd)} < {low}) {low} = {local('s', rd)};")
    return f"({local('s', p.enzyme)} > {low})"


def _choose(gen: _Gen, m: ir.IRMembrane, rng: str) -> tuple[list[str], dict[int, str], str]:
    """A membrane's choice of programs on start-of-step values: the C lines, each
    program's activity flag (a C expression) and the generator state after the choice.

    ENZYMATIC and PARALLEL membranes take every program; a RANDOM membrane draws one
    (one splitmix64 draw, index = floor(u * k)); a gated program is then active only if
    its enzyme > min(what its F reads), first of equals (or F reads none); SEQUENTIAL
    and ONE_PARALLEL membranes then choose among the active programs."""
    s = gen.system
    lines: list[str] = []
    flags: dict[int, str] = {}
    chosen: dict[int, str] = {}
    if m.mode == ir.RANDOM:
        k = len(m.programs)
        q, z, r = local("q", m.index), local("z", m.index), local("r", m.index)
        lines += [
            f"    /* membrane {c_comment(m.name, 60)}: random, one of {k} (splitmix64) */",
            f"    const uint64_t {q} = {rng} + UINT64_C({SPLITMIX_GAMMA:#x});",
            f"    uint64_t {z} = {q};",
            f"    {z} = ({z} ^ ({z} >> 30)) * UINT64_C({SPLITMIX_M1:#x});",
            f"    {z} = ({z} ^ ({z} >> 27)) * UINT64_C({SPLITMIX_M2:#x});",
            f"    {z} = {z} ^ ({z} >> 31);",
            # u * k < k: the conversion is in range (see penps.engines.interp.draw_index)
            f"    const uint64_t {r} = (uint64_t)((double)({z} >> 11) * 0x1p-53 * {float(k)!r});",
        ]
        rng = q
        for j, pi in enumerate(m.programs):
            chosen[pi] = f"({r} == {j})"
    else:
        lines.append(f"    /* membrane {c_comment(m.name, 60)}: {m.mode} */")
    for pi in m.programs:
        p = s.programs[pi]
        terms = [chosen[pi]] if pi in chosen else []
        if p.enzyme is not None and p.reads:
            terms.append(gate_term(p, "double", lines))
        if p.guard is not None:  # IEEE arithmetic: a guard never fails
            out = Emitter(1)
            w = _Expr(gen, out, "", lambda i: local("s", i))
            w.checked = False
            out(f"const double {local('u', pi)} = {w.expr(p.guard)};  /* the guard */")
            lines += out.lines
            terms.append(f"({local('u', pi)} != 0.0)")
        flags[pi] = " && ".join(terms) if terms else "1"
    if m.mode == ir.SEQUENTIAL:
        rng = _sequential(m, flags, rng, lines)
    elif m.mode == ir.ONE_PARALLEL:
        rng = _one_parallel(s, m, flags, rng, lines)
    return lines, flags, rng


def _draw_lines(state: str, z: str, scale: str) -> list[str]:
    """One splitmix64 draw advancing the mutable ``state``; the index ``int(u * scale)``
    is the value of the last line's expression, written into a variable by the caller."""
    return [
        f"{state} += UINT64_C({SPLITMIX_GAMMA:#x});",
        f"uint64_t {z} = {state};",
        f"{z} = ({z} ^ ({z} >> 30)) * UINT64_C({SPLITMIX_M1:#x});",
        f"{z} = ({z} ^ ({z} >> 27)) * UINT64_C({SPLITMIX_M2:#x});",
        f"{z} = {z} ^ ({z} >> 31);",
        f"(int)((double)({z} >> 11) * 0x1p-53 * {scale})",
    ]


def _double_draw(state: str, z: str, count: str) -> list[str]:
    """:func:`_draw_lines` with the index ``int(u * count)`` of an int ``count``."""
    return _draw_lines(state, z, f"(double)({count})")


#: A draw's lines for a back end: (state, z, the int count) -> lines advancing ``state``,
#: the last one the expression of the drawn index (as :func:`_draw_lines`).
Draw = Callable[[str, str, str], list[str]]


def _sequential(
    m: ir.IRMembrane, flags: dict[int, str], rng: str, lines: list[str], draw: Draw = _double_draw
) -> str:
    """Sequential (docs/semantics.md): one draw every step, scaled by the number k of
    active programs (1 if none); the active program at that position among the active
    ones applies."""
    t = m.index
    st, k, r, c = local("st", t), local("k", t), local("r", t), local("c", t)
    lines.append("    /* sequential: one draw, the r-th of the k active programs */")
    lines.append(f"    uint64_t {st} = {rng};")
    lines.append(f"    int {k} = 0;")
    for pi in m.programs:
        lines.append(f"    const int {local('g', pi)} = {flags[pi]};")
        lines.append(f"    {k} += {local('g', pi)};")
    drawn = draw(st, local("z", t), f"{k} > 0 ? {k} : 1")
    lines += ["    " + x for x in drawn[:-1]]
    lines.append(f"    const int {r} = {drawn[-1]};")
    lines.append(f"    int {c} = 0;")
    for pi in m.programs:
        g, h = local("g", pi), local("h", pi)
        lines.append(f"    const int {h} = {g} && {c} == {r};")
        lines.append(f"    {c} += {g};")
        flags[pi] = h
    return st


def _one_parallel(
    s: ir.IRSystem,
    m: ir.IRMembrane,
    flags: dict[int, str],
    rng: str,
    lines: list[str],
    draw: Draw = _double_draw,
) -> str:
    """One-parallel (docs/semantics.md): Fisher-Yates over the n programs from the
    identity (n - 1 draws, i = n-1 down to 1), then a greedy pass in that order taking
    each active program that reads no slot a taken one reads."""
    t = m.index
    n = len(m.programs)
    st, o, on, took = local("st", t), local("ord", t), local("on", t), local("took", t)
    lines.append(f"    /* one-parallel: shuffle {n} programs, then take greedily */")
    lines.append(f"    uint64_t {st} = {rng};")
    lines.append(f"    int {o}[{n}], {on}[{n}], {took}[{n}];")
    for j, pi in enumerate(m.programs):
        lines.append(f"    {o}[{j}] = {j}; {on}[{j}] = {flags[pi]}; {took}[{j}] = 0;")
    drawn = draw(st, local("z", t), "i + 1")
    lines.append(f"    for (int i = {n - 1}; i >= 1; i--) {{")
    lines += ["        " + x for x in drawn[:-1]]
    lines.append(f"        const int j = {drawn[-1]};")
    lines.append(f"        const int w = {o}[i]; {o}[i] = {o}[j]; {o}[j] = w;")
    lines.append("    }")
    clash = ir.conflicts(s.programs, m.programs)
    lines.append(f"    for (int pos = 0; pos < {n}; pos++) {{")
    lines.append(f"        const int q = {o}[pos];")
    lines.append(f"        int ok = {on}[q];")
    lines.append("        switch (q) {")
    for q in range(n):
        if clash[q]:
            others = " || ".join(f"{took}[{c}]" for c in clash[q])
            lines.append(f"        case {q}: ok = ok && !({others}); break;")
    lines.append("        default: break;")
    lines.append("        }")
    lines.append(f"        {took}[q] = ok;")
    lines.append("    }")
    for j, pi in enumerate(m.programs):
        flags[pi] = f"{took}[{j}]"
    return st


def _step(gen: _Gen) -> list[str]:
    """``NAME_step``: one static function per step (start-of-step values in locals, the
    choice, the production of every active program with its checks, then consume and
    distribute into new locals, stored only when the whole step succeeded)."""

    def distribute(p: ir.IRProgram) -> list[str]:
        f = local("f", p.index)
        lines = [f"    if ({local('a', p.index)}) {{"]
        for t, w in p.repartition:
            share = f if w == 1.0 else f"{c_double(w)} * {f}"
            lines.append(f"        {local('n', t)} += {share};")
        return lines + ["    }"]

    return step_functions(gen, "double", "0.0", _choose, distribute)


def step_functions(
    gen: Any,
    ctype: str,
    zero: str,
    choose: Callable[[Any, ir.IRMembrane, str], tuple[list[str], dict[int, str], str]],
    distribute: Callable[[ir.IRProgram], list[str]],
) -> list[str]:
    """NAME_step1 and NAME_step for values of C type ``ctype`` (``zero`` its 0): ``choose``
    gives a membrane's lines, flags and generator state; ``distribute`` a program's lines
    adding its shares (the program has targets)."""
    s = gen.system
    n = gen.name
    x = gen.slot_fields
    progs = s.programs
    body: list[str] = []
    for i in range(len(s.slots)):
        body.append(f"    const {ctype} {local('s', i)} = s->x.{x[i]};")
    body.append(f"    const {n}_params *p = &s->p;")
    body.append("    (void)p;")
    rng = "s->rng"
    flags: dict[int, str] = {}
    for m in s.membranes:
        if not m.programs:
            continue
        lines, chosen, rng = choose(gen, m, rng)
        body += lines
        flags.update(chosen)
    for pi in flags:
        body.append(f"    const int {local('a', pi)} = {flags[pi]};")
    for p in progs:
        where, text = program_text(s, p)
        fail = f"return {n}_fail(s, {{kind}}, {p.index}, {p.span.line}, {p.span.col}, s->steps + 1)"
        a, f = local("a", p.index), local("f", p.index)
        body.append(f"    /* {c_comment(where, 100)}")
        body.append(f"     *   {c_comment(text)} */")
        body.append(f"    {ctype} {f} = {zero};")
        body.append(f"    if ({a}) {{")
        body += gen.value(p.production, 2, f, fail, lambda i: local("s", i))
        body.append("    }")
    # consume, then distribute in program order, source order
    readers: dict[int, list[int]] = {}
    for p in progs:
        for r in p.reads:
            readers.setdefault(r, []).append(p.index)
    reset = {r for m in s.membranes for r in m.reset}
    for i in range(len(s.slots)):
        who = readers.get(i)
        if i in reset:
            body.append(f"    {ctype} {local('n', i)} = {zero};  /* zero-reset */")
            body.append(f"    (void){local('s', i)};")
        elif who:
            cond = " || ".join(local("a", pi) for pi in who)
            body.append(f"    {ctype} {local('n', i)} = ({cond}) ? {zero} : {local('s', i)};")
        else:
            body.append(f"    {ctype} {local('n', i)} = {local('s', i)};")
    for p in progs:
        if p.repartition:
            body += distribute(p)
    for i in range(len(s.slots)):
        body.append(f"    s->x.{x[i]} = {local('n', i)};")
    if rng != "s->rng":
        body.append(f"    s->rng = {rng};")
    body.append("    s->steps += 1;")
    body.append("    return 0;")
    out = [f"static int {n}_step1({n}_state *s)", "{", *body, "}", ""]
    out += [
        f"int {n}_step({n}_state *s, uint64_t n)",
        "{",
        "    uint64_t k;",
        "    for (k = 0; k < n; k++) {",
        f"        const int r = {n}_step1(s);",
        "        if (r != 0)",
        "            return r;",
        "    }",
        "    return 0;",
        "}",
        "",
    ]
    return out


def _sample(gen: _Gen) -> list[str]:
    """``NAME_sample``: restore, inputs, the specialised steps where a schedule exists
    (:mod:`penps.codegen.specialise`), then the general steps for whatever is left."""
    s = gen.system
    assert s.host is not None
    sched = specialise.schedule(s, ieee=not gen.checked) if gen.specialised else None
    if sched is None:
        return sample_function(gen, "double", "0.0", [], [])
    fast, resume = _whole_sample(gen, specialise.plan(s, sched))
    return sample_function(gen, "double", "0.0", [], [], first=fast, resume=resume)


def sample_function(
    gen: Any,
    ctype: str,
    zero: str,
    checks: list[str],
    fast: list[str],
    first: Sequence[str] = (),
    resume: str | None = None,
) -> list[str]:
    """NAME_sample for values of C type ``ctype`` (``zero`` its 0): ``checks`` first (lines
    that may return before anything changes), then ``first`` (lines that may run the whole
    sample and return, or run some steps and jump to the label ``resume``), restore, the
    inputs, the ``fast`` steps (lines that may run some steps first), then the general
    steps and the halting condition."""
    s = gen.system
    n = gen.name
    x = gen.slot_fields
    host = s.host
    assert host is not None
    out = [f"int {n}_sample({n}_state *s, const {ctype} *inputs, {ctype} *outputs)", "{"]
    out += ["    const uint64_t begin = s->steps;", "    int r;"]
    if not host.inputs:
        out.append("    (void)inputs;")
    if not host.outputs:
        out.append("    (void)outputs;")
    out += ["    s->last_steps = 0;", "    s->halted = 0;", *checks, *first]
    for i in host.restore:
        out.append(f"    s->x.{x[i]} = s->x0.{x[i]};  /* restore */")
    for j, i in enumerate(host.inputs):
        out.append(f"    s->x.{x[i]} = inputs[{j}];")
    if resume is not None:
        out.append(f"{resume}:")
    if fast:
        out += fast
        out.append("    s->last_steps = s->steps - begin;")
    if host.until is None:
        out += [
            f"    r = {n}_step(s, {host.max_steps} - (s->steps - begin));",
            "    s->last_steps = s->steps - begin;",
            "    if (r != 0)",
            "        return -r;",
        ]
    else:
        fail = (
            f"{{ s->last_steps = s->steps - begin; "
            f"return -{n}_fail(s, {{kind}}, {n}_AT_HALT, 0, 0, s->steps); }}"
        )
        out += [
            f"    while (!s->halted && s->steps - begin < {host.max_steps}) {{",
            f"        {ctype} h;",
            f"        r = {n}_step1(s);",
            "        s->last_steps = s->steps - begin;",
            "        if (r != 0)",
            "            return -r;",
            "        {",
            f"            const {n}_params *p = &s->p;",
            "            (void)p;",
        ]
        out += [f"            /* halting condition: {c_comment(expr_text(host.until, s), 100)} */"]
        out += gen.value(host.until, 3, "h", fail, lambda i: f"s->x.{x[i]}")
        out += [
            f"            if (h != {zero}) {{",
            "                s->halted = 1;",
            "                break;",
            "            }",
            "        }",
            "    }",
        ]
    for j, i in enumerate(host.outputs):
        out.append(f"    outputs[{j}] = s->x.{x[i]};")
    out += ["    return (int)s->last_steps;", "}", ""]
    return out


class _Checks(_Expr):
    """An expression's checks collected (the whole sample folds them into ``bad``)."""

    def __init__(self, gen: _Gen, out: Emitter, slot: Callable[[int], str]):
        super().__init__(gen, out, "", slot)
        self.checks: list[str] = []

    def on_check(self, condition: str, kind: int) -> None:
        self.checks.append(condition)


def _whole_sample(gen: _Gen, plan: specialise.SamplePlan) -> tuple[list[str], str | None]:
    """The whole specialised sample (:func:`penps.codegen.specialise.plan`): under the
    schedule's guards, values in locals (``v<i>``: slot i at the start of the sample, ``e<j>``
    a value computed, ``b<j>`` a flag); each leaf stores what its path changed if no check
    failed (``bad``) and returns, or jumps to the general steps (the label returned, None if
    no leaf does); if a guard or a check fails, nothing is written and the general steps run
    the whole sample. The workspace is the Python kernels' alone: no statement for it here."""
    s = gen.system
    n = gen.name
    x = gen.slot_fields
    host = s.host
    assert host is not None
    sched = plan.schedule
    n_slots = plan.n_slots
    source = {i: f"s->x.{x[i]}" for i in range(n_slots)}
    for i in host.restore:
        source[i] = f"s->x0.{x[i]}"
    for j, i in enumerate(host.inputs):
        source[i] = f"inputs[{j}]"

    def name(e: object) -> str:
        if isinstance(e, ir.Const):
            return c_double(e.value)
        if isinstance(e, ir.Ref):
            return local("v", e.slot) if e.slot < n_slots else local("e", e.slot)
        if isinstance(e, specialise.Scaled):
            return f"{c_double(e.weight)} * {name(e.value)}"
        if isinstance(e, specialise.Pick):
            flags = " || ".join(local("b", f) for f in e.flags)
            return f"(({flags}) ? {name(e.a)} : {name(e.b)})"
        raise TypeError(f"not an atom: {e!r}")

    gen.bits = True
    out = Emitter(1)
    out("/* the specialised sample (penps.codegen.specialise): all its specialised steps,")
    out("   under these assumptions: */")
    for i in plan.loads:
        out(f"const double {local('v', i)} = {source[i]};")
    # the values assumed, bit for bit (so a zero is +0.0): one test of all their bits
    same = [(f"s->p.{gen.param_fields[i]}", v) for i, v in sched.params]
    same += [(local("v", i), v) for i, v in sched.exact]
    same += [(f"s->x.{x[i]}", v) for kind, i, v in plan.held if kind == "slot"]
    terms = []
    for text, v in same:
        b = specialise.bits(v) & (2**64 - 1)
        terms.append(f"({n}_bits({text}) ^ UINT64_C({b:#x}))" if b else f"{n}_bits({text})")
    guard = [f"{pairwise(terms, '|')} == 0"] if terms else []
    # every bounded value within BOUND (a sum of magnitudes is a stricter test; nan fails)
    if sched.bounded:
        size = pairwise([f"fabs({local('v', i)})" for i in sched.bounded], "+")
        guard.append(f"{size} <= {c_double(specialise.BOUND)}")
    resume = [False]
    with out.block(f"if ({' && '.join(guard) or '1'}) {{", "}"):
        out(f"const {n}_params *p = &s->p;", "int bad = 0;", "(void)p;")

        waiting: tuple[list[str], list[str]] = ([], [])  # checks that always count

        def bad(conds: list[str], mask: int | None, finite: Sequence[str] = ()) -> None:
            if mask is None:
                waiting[0].extend(conds)
                waiting[1].extend(finite)
                return
            conds = conds + [f"!isfinite({v})" for v in finite]
            if conds:
                any_ = " | ".join(f"({c})" for c in conds)
                out(f"bad |= {local('b', mask)} & ({any_});")

        def flush() -> None:
            # one test: a sum of v - v is 0.0 only if every v is finite
            conds = list(waiting[0])
            if waiting[1]:
                conds.append(pairwise([f"({v} - {v})" for v in waiting[1]], "+") + " != 0.0")
            if conds:
                out(f"bad |= {' | '.join(f'({c})' for c in conds)};")
            waiting[0].clear()
            waiting[1].clear()

        def block(stmts: Sequence[specialise.Stmt]) -> None:
            for st in stmts:
                if isinstance(st, specialise.Let):
                    w = _Checks(gen, out, lambda i: name(ir.Ref(i)))
                    text = w.expr(st.expr)
                    var = local("e", st.var)
                    out(f"const double {var} = {text};")
                    bad(list(w.checks), st.mask, [var] if st.final else [])
                elif isinstance(st, specialise.Check):
                    bad([], st.mask, [name(st.value)])
                elif isinstance(st, specialise.Gate):
                    low = name(st.reads[0])
                    for r in st.reads[1:]:
                        t = gen.fresh()
                        out(f"const double {t} = {name(r)} < {low} ? {name(r)} : {low};")
                        low = t
                    out(f"const int {local('b', st.flag)} = {name(st.enzyme)} > {low};")
                elif isinstance(st, specialise.Nonzero):
                    out(f"const int {local('b', st.flag)} = {name(st.value)} != 0.0;")
                elif isinstance(st, specialise.Sum):
                    if not st.work:
                        terms = [name(st.base), *(name(t) for t in st.terms)]
                        out(f"const double {local('e', st.var)} = {' + '.join(terms)};")
                elif isinstance(st, specialise.Branch):
                    flush()
                    with out.block(f"if ({local('b', st.flag)}) {{", "}"):
                        block(st.then)
                    with out.block("else {", "}"):
                        block(st.other)
                else:
                    commit(st)

        def commit(c: specialise.Commit) -> None:
            flush()
            with out.block("if (!bad) {", "}"):
                for i, v in c.stores:
                    out(f"s->x.{x[i]} = {name(v)};")
                out(f"s->steps += {c.steps};")
                if c.halted:
                    out("s->halted = 1;", f"s->last_steps = {c.steps};")
                    for j, v in enumerate(c.outputs):
                        out(f"outputs[{j}] = {name(v)};")
                    out(f"return {c.steps};")
                else:
                    resume[0] = True
                    out(f"goto {n}_general;")

        block(plan.body)
    return out.lines, (f"{n}_general" if resume[0] else None)


def _texts(gen: _Gen) -> list[str]:
    kinds = [(DIVISION_KIND, "division by zero"), (DOMAIN_KIND, "domain error")]
    return texts(gen, [*kinds, (NONFINITE_KIND, "non-finite value")], [])


def texts(gen: Any, kinds: list[tuple[int, str]], places: list[tuple[str, str]]) -> list[str]:
    """NAME_error_text (``kinds``: code, text) and NAME_where_text (the program labels, the
    halting condition, the initial values and ``places``: C constant, text)."""
    n = gen.name
    out = [
        f"const char *{n}_error_text(int kind)",
        "{",
        "    switch (kind) {",
        '    case 0: return "no error";',
        *[f'    case {k}: return "{text}";' for k, text in kinds],
        '    default: return "unknown error";',
        "    }",
        "}",
        "",
        f"const char *{n}_where_text(int where)",
        "{",
        "    switch (where) {",
        f'    case {n}_AT_HALT: return "the halting condition";',
        f'    case {n}_AT_INIT: return "an initial value";',
        *[f'    case {c}: return "{text}";' for c, text in places],
    ]
    for p in gen.system.programs:
        out.append(f"    case {p.index}: return {c_string(p.label)};")
    out += ['    default: return "nowhere";', "    }", "}", ""]
    return out


#: The driver's arguments, read as ``penps run`` reads ``--steps`` and ``--seed``: Python's
#: ``int(text)`` (STEPS: decimal) and ``int(text, 0)`` (SEED: also 0x, 0o, 0b), that is
#: blanks around, a sign, ``_`` between digits (and after a prefix), no leading zero in a
#: decimal SEED other than 0 itself, at most 4300 decimal digits; STEPS in 0..2^63-1 and
#: SEED in 0..2^64-1 (-0 is 0). Only ASCII text: Python also takes other Unicode digits.
_DRIVER_ARGUMENTS = r"""
static int penps_digit(char c, int base)
{
    int d = 99;
    if (c >= '0' && c <= '9') d = c - '0';
    else if (c >= 'a' && c <= 'f') d = c - 'a' + 10;
    else if (c >= 'A' && c <= 'F') d = c - 'A' + 10;
    return d < base ? d : -1;
}

static int penps_blank(char c)
{
    return c == ' ' || (c >= '\t' && c <= '\r');
}

/* 1: an integer in 0..max (in *out); 0: not an integer; -1: an integer outside 0..max */
static int penps_int(const char *t, int prefixes, uint64_t max, uint64_t *out)
{
    int neg = 0, base = 10, prefixed = 0, first = -1, big = 0, d;
    long nd = 0;
    uint64_t v = 0;
    while (penps_blank(*t)) t++;
    if (*t == '+' || *t == '-') neg = *t++ == '-';
    if (prefixes && t[0] == '0' && t[1] != 0 && strchr("xXoObB", t[1]) != NULL) {
        base = (t[1] == 'x' || t[1] == 'X') ? 16 : (t[1] == 'o' || t[1] == 'O') ? 8 : 2;
        prefixed = 1;
        t += 2;
    }
    for (;; t++) {
        if (*t == '_') {  /* between two digits, or after a prefix */
            if (nd == 0 && !prefixed) return 0;
            t++;
            if ((d = penps_digit(*t, base)) < 0) return 0;
        } else if ((d = penps_digit(*t, base)) < 0) {
            break;
        }
        if (nd == 0) first = d;
        nd++;
        if (v > (UINT64_MAX - (uint64_t)d) / (uint64_t)base) big = 1;
        else v = v * (uint64_t)base + (uint64_t)d;
    }
    while (penps_blank(*t)) t++;
    if (*t != 0 || nd == 0) return 0;
    if (prefixes && !prefixed && first == 0 && (v != 0 || big)) return 0;  /* 007 */
    if (base == 10 && nd > 4300) return 0;  /* Python's limit on decimal digits */
    if (big || v > max || (neg && v != 0)) return -1;
    *out = v;
    return 1;
}

/* STEPS (prefixes 0) or SEED (1): 1 and *out, or 0 after one line on stderr */
static int penps_argument(const char *prog, const char *what, const char *t, int prefixes,
                          uint64_t *out)
{
    const uint64_t max = prefixes ? UINT64_MAX : (uint64_t)INT64_MAX;
    const int r = penps_int(t, prefixes, max, out);
    if (r == 1) return 1;
    fprintf(stderr, "%s: error: argument %s: ", prog, what);
    if (r == 0)
        fprintf(stderr, "'%s' is not an integer", t);
    else if (prefixes)
        fprintf(stderr, "%s is outside 0..2^64-1 (18446744073709551615)", t);
    else
        fprintf(stderr, "'%s' is negative or more than the 64-bit step counter holds "
                "(at most 9223372036854775807)", t);
    fprintf(stderr, " (usage: %s STEPS [SEED])\n", prog);
    return 0;
}
"""


def driver_report(gen: Any) -> list[str]:
    """The driver's report of a runtime error, and of a failed write (one line each)."""
    n = gen.name
    s = gen.system
    return [
        f"static void penps_report(const {n}_state *s)",
        "{",
        f"    const {n}_error *e = &s->error;",
        "    if (e->line > 0)",
        f'        fprintf(stderr, "%s:%d:%d: ", {c_string(s.file)}, e->line, e->col);',
        f'    fprintf(stderr, "runtime error: %s in %s", {n}_error_text(e->kind),',
        f"            {n}_where_text(e->where));",
        "    if (e->step > 0)",
        '        fprintf(stderr, " at step %llu\\n", (unsigned long long)e->step);',
        "    else",
        '        fprintf(stderr, " at init\\n");',
        "}",
        "",
        "/* A failed write of the trace (or its final flush): one line, exit status 2. */",
        "static int penps_write_error(const char *prog, int err)",
        "{",
        "    if (err != 0)",
        '        fprintf(stderr, "%s: error: [Errno %d] %s\\n", prog, err, strerror(err));',
        "    else",
        '        fprintf(stderr, "%s: error: cannot write the trace\\n", prog);',
        "    return 2;",
        "}",
        "",
    ]


def _main(gen: _Gen) -> str:
    """The driver: ``./prog STEPS [SEED]`` prints the trace as ``penps run --csv -``."""
    s = gen.system
    n = gen.name
    x = gen.slot_fields
    header = ",".join(["step", *(sl.name for sl in s.slots)])
    out = _banner(gen, f"{n}_main.c: ./prog STEPS [SEED] prints the trace as penps run --csv -.")
    out += [
        "",
        f'#include "{n}.h"',
        "",
        "#include <errno.h>",
        "#include <math.h>",
        "#include <stdio.h>",
        "#include <stdlib.h>",
        "#include <string.h>",
        "",
        "/* Python's repr of a double: the shortest digits that read back as the same",
        " * double (of the two p-digit decimals around v, the nearer that does), in fixed",
        " * notation for 1e-4 <= |v| < 1e16 and as d.ddde+XX otherwise. */",
        "static int penps_digits(double v, int prec, int bump, char *digits, int *decpt)",
        "{",
        "    char buf[40];",
        "    char *e;",
        "    int i, nd = 0;",
        '    snprintf(buf, sizeof buf, "%.*e", prec - 1, v);',
        "    for (i = 0; buf[i] != 'e'; i++)",
        "        if (buf[i] >= '0' && buf[i] <= '9')",
        "            digits[nd++] = buf[i];",
        "    *decpt = (int)strtol(buf + i + 1, &e, 10) + 1;",
        "    if (bump != 0) {  /* the next p-digit decimal up (+1) or down (-1) */",
        "        for (i = nd - 1; i >= 0; i--) {",
        "            if (bump > 0 && digits[i] == '9') { digits[i] = '0'; continue; }",
        "            if (bump < 0 && digits[i] == '0') { digits[i] = '9'; continue; }",
        "            digits[i] = (char)(digits[i] + bump);",
        "            break;",
        "        }",
        "        if (i < 0) {  /* 99..9 + 1 = 100..0 */",
        "            digits[0] = '1';",
        "            for (i = 1; i < nd; i++) digits[i] = '0';",
        "            *decpt += 1;",
        "        } else if (digits[0] == '0') {  /* 10..0 - 1 = 9.9..9 times 10^(E-1) */",
        "            for (i = 0; i < nd; i++) digits[i] = '9';",
        "            *decpt -= 1;",
        "        }",
        "    }",
        "    digits[nd] = 0;",
        "    return nd;",
        "}",
        "",
        "static double penps_value(const char *digits, int decpt)",
        "{",
        "    char buf[48];",
        '    snprintf(buf, sizeof buf, "0.%se%d", digits, decpt);',
        "    return strtod(buf, NULL);",
        "}",
        "",
        "static void penps_repr(double v, char *out)",
        "{",
        "    char d[24], best[24];",
        "    int prec, decpt = 0, nd, bd = 0, i, k = 0;",
        '    if (isnan(v)) { strcpy(out, "nan"); return; }',
        '    if (isinf(v)) { strcpy(out, v > 0 ? "inf" : "-inf"); return; }',
        "    if (signbit(v)) { out[k++] = '-'; v = -v; }",
        '    if (v == 0.0) { strcpy(out + k, "0.0"); return; }',
        "    best[0] = 0;",
        "    for (prec = 1; prec <= 17 && best[0] == 0; prec++) {",
        "        nd = penps_digits(v, prec, 0, d, &decpt);",
        "        if (penps_value(d, decpt) == v) {",
        "            strcpy(best, d); bd = decpt;",
        "        } else {",
        "            int dp2;",
        "            const int bump = penps_value(d, decpt) < v ? 1 : -1;",
        "            char d2[24];",
        "            if (penps_digits(v, prec, bump, d2, &dp2) > 0 && penps_value(d2, dp2) == v) {",
        "                strcpy(best, d2); bd = dp2;",
        "            }",
        "        }",
        "    }",
        "    nd = (int)strlen(best);",
        "    while (nd > 1 && best[nd - 1] == '0') best[--nd] = 0;",
        "    if (bd <= -4 || bd > 16) {",
        "        const int x = bd - 1;",
        "        out[k++] = best[0];",
        "        if (nd > 1) {",
        "            out[k++] = '.';",
        "            for (i = 1; i < nd; i++) out[k++] = best[i];",
        "        }",
        "        sprintf(out + k, \"e%c%02d\", x < 0 ? '-' : '+', x < 0 ? -x : x);",
        "    } else if (bd <= 0) {",
        "        out[k++] = '0';",
        "        out[k++] = '.';",
        "        for (i = 0; i < -bd; i++) out[k++] = '0';",
        "        for (i = 0; i < nd; i++) out[k++] = best[i];",
        "        out[k] = 0;",
        "    } else if (bd >= nd) {",
        "        for (i = 0; i < nd; i++) out[k++] = best[i];",
        "        for (i = nd; i < bd; i++) out[k++] = '0';",
        "        out[k++] = '.';",
        "        out[k++] = '0';",
        "        out[k] = 0;",
        "    } else {",
        "        for (i = 0; i < nd; i++) {",
        "            if (i == bd) out[k++] = '.';",
        "            out[k++] = best[i];",
        "        }",
        "        out[k] = 0;",
        "    }",
        "}",
        "",
        *_DRIVER_ARGUMENTS.splitlines(),
        f"static int penps_row(uint64_t k, const {n}_state *s)",
        "{",
        "    char buf[40];",
        '    if (printf("%llu", (unsigned long long)k) < 0) return -1;',
    ]
    for i in range(len(s.slots)):
        out.append(f'    penps_repr(s->x.{x[i]}, buf); if (printf(",%s", buf) < 0) return -1;')
    out += [
        "    return putchar('\\n') == EOF ? -1 : 0;",
        "}",
        "",
        *driver_report(gen),
        "int main(int argc, char **argv)",
        "{",
        f"    {n}_state s;",
        "    uint64_t steps, seed = 0, k;",
        '    const char *prog = argc > 0 ? argv[0] : "prog";',
        *driver_arguments(n, "STEPS [SEED]"),
        # pieces of 250 characters (at most 4 bytes, each escaped as 4): ISO C only promises
        # string literals of 4095 characters
        *[
            f"    if (fputs({c_string(header[i : i + 250])}, stdout) == EOF)"
            " return penps_write_error(prog, errno);"
            for i in range(0, len(header), 250)
        ],
        "    if (putchar('\\n') == EOF || penps_row(0, &s) != 0)",
        "        return penps_write_error(prog, errno);",
        *driver_steps(n),
    ]
    return "\n".join(out)


def driver_arguments(n: str, usage: str) -> list[str]:
    """main's STEPS [SEED] read, and the system initialised (its error reported)."""
    return [
        "    if (argc < 2 || argc > 3) {",
        f'        fprintf(stderr, "usage: %s {usage}\\n", prog);',
        "        return 2;",
        "    }",
        '    if (!penps_argument(prog, "STEPS", argv[1], 0, &steps)',
        '        || (argc == 3 && !penps_argument(prog, "SEED", argv[2], 1, &seed)))',
        "        return 2;",
        f"    if ({n}_init(&s, NULL, seed) != 0) {{",
        "        penps_report(&s);",
        "        return 1;",
        "    }",
        "    errno = 0;",
    ]


def driver_steps(n: str) -> list[str]:
    """main's steps after row 0: a row after each, a runtime error reported after the rows
    before it are flushed, the trace closed."""
    return [
        "    for (k = 1; k <= steps; k++) {",
        f"        if ({n}_step(&s, 1) != 0) {{",
        "            if (fflush(stdout) != 0)",
        "                return penps_write_error(prog, errno);",
        "            penps_report(&s);",
        "            return 1;",
        "        }",
        "        if (penps_row(k, &s) != 0)",
        "            return penps_write_error(prog, errno);",
        "    }",
        "    if (fflush(stdout) != 0 || ferror(stdout) || fclose(stdout) != 0)",
        "        return penps_write_error(prog, errno);",
        "    return 0;",
        "}",
        "",
    ]


def _emit(model: Any, options: EmitOptions) -> CFiles:
    # the --set values of plain parameters become the defaults
    return generate(
        model.ir, ieee=options.ieee, specialised=options.specialised, params=model.params
    )


#: ``--emit c -o DIR``: the header, the source and the driver, written into DIR.
TARGET = Target("c", _emit, write=write, files=("NAME.h", "NAME.c", "NAME_main.c"))
