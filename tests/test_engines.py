"""The compiled engines (jit, and array for the shipped models) against the interpreter.

Traces must be bitwise identical, signed zeros included: the generated code performs the
same floating-point operations in the same order as the interpreter and calls the same C
library functions. Runtime errors must happen at the same step, in the same program, with
the same kind.

Each distinct model costs a numba compile (~0.5 s), so the property tests draw 40 model
STRUCTURES per mode and many start states each (IEEE corners among them). The structures
come from this run's seed (``runseed``, printed in pytest's header and in every failure),
so each run explores new models and ``PENPS_TEST_SEED`` replays a failing one.
"""

from __future__ import annotations

import dataclasses
import glob
import math
import os
import re

import numpy as np
import pytest
from astbuild import enz, membrane, sp, system, var
from hypothesis import HealthCheck, given, note, settings
from hypothesis import seed as seeded
from hypothesis import strategies as st
from runseed import RUN_SEED, reproduce_line

from penps import ast
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.lower import lower
from penps.frontend.printer import to_penps
from penps.frontend.syntax import parse
from penps.functions import FUNCTIONS
from penps.pipeline import load_text
from penps.runtime import System

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
#: models too large for the straight-line jit at their default size (2^16 membranes);
#: test_expand compares the engines on them at a small size
LARGE = {"grid_diffusion.penps"}
MODEL_FILES = sorted(
    p
    for p in glob.glob(os.path.join(ROOT, "models", "**", "*.penps"), recursive=True)
    + glob.glob(os.path.join(ROOT, "models", "**", "*.pep"), recursive=True)
    if os.path.basename(p) not in LARGE
)


def _outcome(s: System, n: int) -> tuple[np.ndarray, tuple[object, ...] | None]:
    rows = [s.state.copy()]
    for _ in range(n):
        try:
            s.step()
        except PenpsRuntimeError as e:
            return np.array(rows), (e.step, e.where, e.kind, str(e))
        rows.append(s.state.copy())
    return np.array(rows), None


def assert_bitwise(a: np.ndarray, b: np.ndarray, what: str = "values") -> None:
    """Equal bit for bit (so -0.0 differs from 0.0); any nan matches any nan."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    assert a.shape == b.shape, (what, a.shape, b.shape)
    nan = np.isnan(a)
    same = (a.view(np.uint64) == b.view(np.uint64)) | (nan & np.isnan(b))
    if not same.all():
        where = [tuple(int(i) for i in ix) for ix in np.argwhere(~same)[:5]]
        pairs = ", ".join(f"{ix}: {a[ix]!r} vs {b[ix]!r}" for ix in where)
        raise AssertionError(f"{what} differ (jit vs interp) at {pairs}")


def assert_same_run(jit: System, ref: System, n: int) -> None:
    a, ea = _outcome(jit, n)
    b, eb = _outcome(ref, n)
    assert_bitwise(a, b, "traces")
    assert ea == eb
    assert (jit.ibuf[:5] == ref.ibuf[:5]).all()
    assert_bitwise(jit.workspace, ref.workspace, "workspaces")


# ---------------------------------------------------------------- shipped models


#: numba compiles a composed model's copies of PIDMC for minutes on a cold cache: their jit
#: cases run with the slow tests (python -m pytest -m slow), the array engine's always
SLOW_JIT = {p for p in MODEL_FILES if re.search(r'^\s*use\s+"', open(p).read(), re.M)}
SHIPPED = [
    pytest.param(
        path,
        engine,
        id=f"{os.path.relpath(path, ROOT)}-{engine}",
        marks=([pytest.mark.slow] if engine == "jit" and path in SLOW_JIT else []),
    )
    for path in MODEL_FILES
    for engine in ("jit", "array")
]


@pytest.mark.parametrize(("path", "engine"), SHIPPED)
def test_shipped_models_jit_equals_interp(path: str, engine: str) -> None:
    import penps

    model = penps.load(path)
    for seed in (0, 7):
        jit = model.compile(engine=engine, seed=seed)
        ref = model.compile(engine="interp", seed=seed)
        assert_same_run(jit, ref, 50)
        if model.ir.host is not None:
            rng = np.random.default_rng(seed)
            jit.reset()
            ref.reset()
            for _ in range(20):
                inputs = rng.normal(size=len(model.ir.host.inputs))
                try:
                    out_j = jit.sample(inputs)
                except PenpsRuntimeError as e:
                    with pytest.raises(PenpsRuntimeError) as info:
                        ref.sample(inputs)
                    assert str(info.value) == str(e)
                    break
                out_r = ref.sample(inputs)
                np.testing.assert_array_equal(out_j, out_r)
                assert (jit.last_steps, jit.halted) == (ref.last_steps, ref.halted)
                np.testing.assert_array_equal(jit.state, ref.state)


def test_pavel_buiu_engines_bitwise_long_run() -> None:
    from astbuild import pavel_buiu

    irs = lower(pavel_buiu(), "", "<test>")
    assert_same_run(System(irs, "jit"), System(irs, "interp"), 300)


# ---------------------------------------------------------------- generated models

# Whether the interpreter's floor/ceil keep the sign of a zero result, as IEEE and the jit
# do (this was mended after these tests were written; until a checkout has the fix, floor
# and ceil stay out of the generated expressions and their signed-zero cases are strict
# expected failures, so the tests hold either way and say which state they found).
SIGNED_ZERO_FIXED = math.copysign(1.0, FUNCTIONS["floor"].python(-0.0)) < 0.0

# Every function of the language with one argument.
FUNCS1 = [
    "sin",
    "cos",
    "tan",
    "atan",
    "tanh",
    "cosh",
    "exp",
    "log",
    "sqrt",
    "abs",
    "sgn",
    "asin",
    "acos",
    "log10",
    "log2",
    "cot",
    "acot",
    "sind",
    "cosd",
    "tand",
    "cotd",
    "asind",
    "acosd",
    "atand",
    "acotd",
    "sinh",
] + (["floor", "ceil"] if SIGNED_ZERO_FIXED else [])
FUNCS2 = ["min", "max", "atan2", "atan2d"]
OPS = ["+", "-", "*", "/", "^", "<", "<=", ">", ">=", "==", "!="]

# IEEE corners: signed zeros, infinities, nan, the smallest subnormal and normal, the
# largest finite value, and values at the functions' domain edges.
TINY = 5e-324
MIN_NORMAL = 2.2250738585072014e-308
HUGE = 1.7976931348623157e308
CORNERS = [
    0.0,
    -0.0,
    math.inf,
    -math.inf,
    math.nan,
    TINY,
    -TINY,
    MIN_NORMAL,
    -MIN_NORMAL,
    HUGE,
    -HUGE,
    1.0,
    -1.0,
    0.5,
    -0.5,
    710.0,
    180.0,
]
CONSTANTS = [0.0, -0.0, 0.5, 1.0, 2.0, 3.0, -1.5, 1e-3, 1e308, TINY, 180.0]


#: a negative base to a fractional power: nan in the language (complex in Python, which
#: folds a power of two constants at compile time), a domain error when checked
COMPLEX_POWERS = st.tuples(
    st.sampled_from([-1.5, -2.0, -0.5, -8.0]), st.sampled_from([0.5, 1.0 / 3.0, 1.5, -0.5])
).map(lambda t: ast.Binary(sp(), "^", ast.Num(sp(), t[0]), ast.Num(sp(), t[1])))
#: a C library function of a constant (a C compiler may evaluate it at compile time,
#: correctly rounded, where the C library called at run time differs in the last bit)
LIBM_CONSTANTS = st.tuples(
    st.sampled_from(FUNCS1), st.sampled_from([2.0, 0.5, 3.0, 1e-3, 0.1, 0.7, 1.5, 100.0])
).map(lambda t: ast.Call(sp(), t[0], (ast.Num(sp(), t[1]),)))


def expressions(
    names: list[str], libm: bool = True, powers: bool = True
) -> st.SearchStrategy[ast.Expr]:
    """Expressions over ``names``; one leaf in six (if any is asked for) a library function
    of a constant (``libm``) or a constant power whose value is complex (``powers``)."""
    specials = [LIBM_CONSTANTS] * libm + [COMPLEX_POWERS] * powers
    return expressions_of(names, [st.one_of(*specials)] if specials else [])


def expressions_of(
    names: list[str], specials: list[st.SearchStrategy[ast.Expr]]
) -> st.SearchStrategy[ast.Expr]:
    name = st.sampled_from(names).map(lambda n: ast.Name(sp(), n))
    leaf = st.one_of(
        name,
        name,
        name,
        st.sampled_from(CONSTANTS).map(lambda v: ast.Num(sp(), v)),
        st.sampled_from(CONSTANTS).map(lambda v: ast.Num(sp(), v)),
        *specials,
    )

    def extend(inner: st.SearchStrategy[ast.Expr]) -> st.SearchStrategy[ast.Expr]:
        return st.one_of(
            st.tuples(st.sampled_from(OPS), inner, inner).map(
                lambda t: ast.Binary(sp(), t[0], t[1], t[2])
            ),
            inner.map(lambda e: ast.Unary(sp(), "-", e)),
            st.tuples(st.sampled_from(FUNCS1), inner).map(lambda t: ast.Call(sp(), t[0], (t[1],))),
            st.tuples(st.sampled_from(FUNCS2), inner, inner).map(
                lambda t: ast.Call(sp(), t[0], (t[1], t[2]))
            ),
            st.tuples(st.sampled_from(["min", "max"]), inner, inner, inner).map(
                lambda t: ast.Call(sp(), t[0], t[1:])
            ),
        )

    return st.recursive(leaf, extend, max_leaves=6)


def conditions(names: list[str]) -> st.SearchStrategy[ast.Expr]:
    """Guards: comparisons of expressions, joined by `and` and `or`, negated by `not`."""
    comparison = st.tuples(st.sampled_from(OPS[5:]), expressions(names), expressions(names)).map(
        lambda t: ast.Binary(sp(), t[0], t[1], t[2])
    )

    def extend(inner: st.SearchStrategy[ast.Expr]) -> st.SearchStrategy[ast.Expr]:
        return st.one_of(
            st.tuples(st.sampled_from(ast.LOGIC_OPS), inner, inner).map(
                lambda t: ast.Binary(sp(), t[0], t[1], t[2])
            ),
            inner.map(lambda c: ast.Unary(sp(), "not", c)),
        )

    return st.recursive(comparison, extend, max_leaves=3)


def _twin(draw: st.DrawFn, production: ast.Expr) -> ast.Expr:
    """A production reading exactly what ``production`` reads."""
    c = ast.Num(sp(), draw(st.sampled_from([1.0, 0.5, -2.0])))
    return draw(
        st.sampled_from(
            [
                production,
                ast.Binary(sp(), "+", production, c),
                ast.Binary(sp(), "*", c, production),
                ast.Call(sp(), "min", (production, c)),
            ]
        )
    )


def _skin(draw: st.DrawFn, prefix: str, libm: bool = True, powers: bool = True) -> ast.Membrane:
    """A random membrane tree: a skin and up to two children, every name led by ``prefix``.

    A membrane with enzymes is `all`, `sequential` or `one-parallel`, one without `random`
    or `parallel`. One program in three is the twin of an earlier one: the same gate and the
    same reads, in its membrane or (``global``) in another, so that gates and read sets are
    shared within and across membranes (a random membrane's global program gated by another
    membrane's enzyme among them); one gated program in eight is gated by the enzyme of
    another membrane (``global``). ``libm``, ``powers``: see :func:`expressions`."""
    n_mem = draw(st.integers(1, 3))
    specs = []
    for m in range(n_mem):
        n_var = draw(st.integers(1, 3))
        n_enz = draw(st.integers(0, 2))
        vars_ = [f"{prefix}v{m}_{i}" for i in range(n_var)]
        enzs = [f"{prefix}e{m}_{i}" for i in range(n_enz)]
        specs.append((vars_, enzs))
    every_enzyme = [e for _, enzs in specs for e in enzs]
    earlier: list[tuple[int, ast.Program]] = []  # (membrane, program) with something read
    mems: list[ast.Membrane] = []
    # the skin is membrane 0; the others are its children
    for m in range(n_mem):
        vars_, enzs = specs[m]
        own = vars_ + enzs
        reach = own + ([n for v, e in specs[1:] for n in v + e] if m == 0 else specs[0][0])
        progs = []
        for _ in range(draw(st.integers(1, 3))):
            targets = draw(
                st.lists(
                    st.tuples(st.sampled_from([1.0, 2.0, 0.5, 3.0]), st.sampled_from(reach)),
                    min_size=1,
                    max_size=3,
                )
            )
            terms = tuple(ast.Target(float(c), v, sp()) for c, v in targets)
            if earlier and draw(st.integers(0, 2)) == 0:
                src_m, src = draw(st.sampled_from(earlier))
                production = _twin(draw, src.production)
                enzyme, nonlocal_ = src.enzyme, src_m != m or src.nonlocal_
            else:
                production = draw(expressions(own, libm, powers))
                enzyme, nonlocal_ = None, False
                if enzs and draw(st.booleans()):
                    enzyme = ast.Name(sp(), draw(st.sampled_from(enzs)))
                foreign = [e for e in every_enzyme if e not in enzs]
                if foreign and draw(st.integers(0, 7)) == 0:
                    enzyme, nonlocal_ = ast.Name(sp(), draw(st.sampled_from(foreign))), True
            p = ast.Program(production, terms, sp(1, 5), enzyme, nonlocal_)
            progs.append(p)
            if ast_reads(production):
                earlier.append((m, p))
            if draw(st.integers(0, 2)) == 0:  # a guard on one program in three
                progs[-1] = dataclasses.replace(progs[-1], guard=draw(conditions(own)))
        if enzs:
            mode = draw(st.sampled_from([ast.AUTO, ast.SEQUENTIAL, ast.ONE_PARALLEL]))
        else:
            mode = draw(st.sampled_from([ast.RANDOM, ast.PARALLEL]))
        decls = [var(v, 1.0) for v in vars_] + [enz(e, 1.0) for e in enzs]
        mems.append(membrane(f"{prefix}m{m}", decls, progs, mode=mode))
        if draw(st.integers(0, 3)) == 0:  # one membrane in four is zero-reset
            mems[-1] = dataclasses.replace(mems[-1], zero_reset=True)
    skin = membrane(
        mems[0].name, list(mems[0].decls), list(mems[0].programs), mems[1:], mems[0].mode
    )
    return dataclasses.replace(skin, zero_reset=mems[0].zero_reset)


def ast_reads(e: ast.Expr) -> bool:
    """Whether ``e`` reads a name."""
    if isinstance(e, ast.Name):
        return True
    if isinstance(e, ast.Binary):
        return ast_reads(e.left) or ast_reads(e.right)
    if isinstance(e, ast.Unary):
        return ast_reads(e.operand)
    if isinstance(e, ast.Call):
        return any(ast_reads(a) for a in e.args)
    return False


@st.composite
def models(draw: st.DrawFn, libm: bool = True) -> ast.System:
    # complex powers in half the models: checked, each is a domain error when its program
    # applies, which stops the run
    return system(_skin(draw, "", libm, draw(st.booleans())))


# Most of a numba compile is a fixed cost per module (~0.7 s of ~1 s here), so the property
# tests compile BATCH generated models at a time: each model's membrane tree, its names
# prefixed, hangs as a child of an empty skin. Nothing crosses between the trees (a program
# reaches only its own membrane, parent and children), so each keeps its own meaning; they
# share the random generator and, in checked mode, the first fault stops the whole step.
BATCH = 5


@st.composite
def batches(draw: st.DrawFn, libm: bool = True) -> ast.System:
    powers = draw(st.booleans())  # (as in models)
    trees = [_skin(draw, f"b{i}_", libm, powers) for i in range(BATCH)]
    return system(membrane("root", [], [], trees))


def start_states(rng: np.random.Generator, n: int, trial: int) -> np.ndarray:
    """Varied start states: three scales, rounded values (zeros and integers reach the
    domain edges), and IEEE corners."""
    kind = trial % 5
    if kind == 4:
        return rng.choice(np.array(CORNERS), size=n)
    start = rng.normal(scale=[1.0, 10.0, 0.1, 1.0][kind], size=n)
    if kind == 3:
        start = np.round(start)  # -0.0 among them, where a negative value rounds to zero
    return start


def _note_model(model: ast.System, trial_seed: int) -> None:
    note(reproduce_line())
    note(f"start states from numpy seed {trial_seed}")
    note("the model:\n" + to_penps(model))


PROPERTY = settings(
    max_examples=40 // BATCH,  # 40 generated models
    deadline=None,
    database=None,  # the run's seed alone decides the models, so a failure can be replayed
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@seeded(RUN_SEED)
@PROPERTY
@given(model=batches(), trial_seed=st.integers(0, 2**32))
def test_generated_models_jit_equals_interp(model: ast.System, trial_seed: int, ieee: bool) -> None:
    _note_model(model, trial_seed)
    irs = lower(model, "", "<test>")
    jit = System(irs, "jit", seed=trial_seed, ieee=ieee)
    ref = System(irs, "interp", seed=trial_seed, ieee=ieee)
    rng = np.random.default_rng(trial_seed)
    for trial in range(10):
        jit.reset()
        ref.reset()
        # vary the start state rather than the structure (one compile per structure)
        start = start_states(rng, jit.n_slots, trial)
        jit.state[:] = start
        ref.state[:] = start
        assert_same_run(jit, ref, 8)


@st.composite
def host_models(draw: st.DrawFn, libm: bool = True) -> ast.System:
    """A batch of generated models with a host interface; three in four halt on a condition, which
    may read inputs, outputs or anything else."""
    base = draw(batches(libm))
    names = [d.name for m in ast.membranes(base) for d in m.decls]
    inputs = draw(st.lists(st.sampled_from(names), min_size=0, max_size=2, unique=True))
    outputs = draw(st.lists(st.sampled_from(names), min_size=1, max_size=2, unique=True))
    restore = draw(st.lists(st.sampled_from(names), min_size=0, max_size=2, unique=True))
    until = None
    if draw(st.integers(0, 3)) > 0:
        left = draw(expressions(names, libm, powers=False))
        op = draw(st.sampled_from(["<", "<=", ">", ">=", "==", "!="]))
        right = draw(st.sampled_from(CONSTANTS).map(lambda v: ast.Num(sp(), v)))
        until = ast.Binary(sp(), op, left, right)
    host = ast.Host(
        sp(),
        inputs=tuple(ast.Name(sp(), n) for n in inputs),
        outputs=tuple(ast.Name(sp(), n) for n in outputs),
        restore=tuple(ast.Name(sp(), n) for n in restore),
        steps=draw(st.integers(1, 5)),
        until=until,
    )
    return ast.System(base.name, base.span, base.skin, base.params, host)


@seeded(RUN_SEED)
@PROPERTY
@given(model=host_models(), trial_seed=st.integers(0, 2**32))
def test_generated_host_samples_jit_equals_interp(model: ast.System, trial_seed: int) -> None:
    _note_model(model, trial_seed)
    irs = lower(model, "", "<test>")
    jit = System(irs, "jit", seed=trial_seed)
    ref = System(irs, "interp", seed=trial_seed)
    rng = np.random.default_rng(trial_seed)
    assert irs.host is not None
    for trial in range(6):
        jit.reset()
        ref.reset()
        start = start_states(rng, jit.n_slots, trial)
        jit.state[:] = start
        ref.state[:] = start
        for _ in range(5):
            inputs = rng.normal(size=len(irs.host.inputs))
            if trial % 2:
                inputs = rng.choice(np.array(CORNERS), size=len(irs.host.inputs))
            try:
                out_j = jit.sample(inputs)
            except PenpsRuntimeError as e:
                with pytest.raises(PenpsRuntimeError) as info:
                    ref.sample(inputs)
                assert str(info.value) == str(e)
                assert_bitwise(jit.state, ref.state, "states after the error")
                break
            out_r = ref.sample(inputs)
            assert_bitwise(out_j, out_r, "outputs")
            assert (jit.last_steps, jit.halted) == (ref.last_steps, ref.halted)
            assert_bitwise(jit.buf, ref.buf, "buffers")
            assert (jit.ibuf == ref.ibuf).all()


# ---------------------------------------------------------------- fixed cases


def _both(src: str, ieee: bool = False) -> tuple[System, System]:
    irs = lower(parse(src, "t.penps"), src, "t.penps")
    return System(irs, "jit", ieee=ieee), System(irs, "interp", ieee=ieee)


@pytest.mark.parametrize("engine", ["jit", "interp"])
def test_gate_equal_to_the_least_read_value_does_not_fire(engine: str) -> None:
    # ENPS: an enzyme-gated program fires only if e > min(the values it reads), strictly.
    src = """system G { membrane m {
        var x = 2, y = 3, z = 0; enzyme e = 2;
        x + y [e ->] 1|z;
    } }"""
    s = dict(zip(["jit", "interp"], _both(src), strict=True))[engine]
    s.step()
    assert s.values() == {"x": 2.0, "y": 3.0, "z": 0.0, "e": 2.0}  # not fired, not consumed
    s.reset()
    s["e"] = math.nextafter(2.0, 3.0)  # the least value above min(x, y) = 2
    s.step()
    assert s.values() == {"x": 0.0, "y": 0.0, "z": 5.0, "e": math.nextafter(2.0, 3.0)}


#: programs with the same gate (enzyme and read set) whose membrane's choice can switch one
#: off and not the other: the jit computes such a gate once, and must not let the choice of
#: one program overwrite the flag the others read
SHARED_GATES = {
    # the fixture: the draw picks the second program, which must apply (e = 1)
    "sequential": """system S { membrane m sequential {
        enzyme e = 0, c = 1;
        e [c ->] 1|c;
        e + 1 [c ->] 1|e;
    } }""",
    # two global programs of a random membrane, gated by an enzyme of its child
    "global, random": """system R {
        membrane m random {
            var y = 0, z = 0;
            global x [e ->] 1|y;
            global x + 1 [e ->] 1|z;
            membrane c { var x = 1; enzyme e = 5; 1 -> 1|x; }
        }
    }""",
    # a global program of a random membrane has the gate of a program of an `all` membrane
    "global, random then all": """system G {
        membrane b random {
            var z = 0, w = 0;
            global x [e ->] 1|z;
            w -> 1|w;
            membrane a {
                var x = 1, y = 0; enzyme e = 5;
                x [e ->] 1|y;
                1 -> 1|x;
            }
        }
    }""",
    # a one-parallel membrane takes one of two programs reading t; a global program of its
    # child has the gate of the first
    "global, one-parallel then all": """system O {
        membrane p one-parallel {
            var t = 1, u = 0, v = 0; enzyme open = 1e9, shut = 1e9;
            t [open ->] 1|u;
            t [shut ->] 1|v;
            1 [open ->] 1|t;
            membrane c { var w = 0; global t [open ->] 1|w; }
        }
    }""",
}


@pytest.mark.parametrize("engine", ["jit", "array"])
@pytest.mark.parametrize("name", list(SHARED_GATES))
def test_shared_gates_engines_equal_interp(name: str, engine: str) -> None:
    irs = load_text(SHARED_GATES[name], "t.penps").ir
    for seed in (0, 1, 2):
        assert_same_run(System(irs, engine, seed=seed), System(irs, "interp", seed=seed), 12)


def test_shared_gate_sequential_fixture_applies_the_drawn_program() -> None:
    model = load_text(SHARED_GATES["sequential"], "t.penps")
    for s in (model.compile("jit"), model.compile("interp")):
        s.step()
        assert (s["e"], s["c"]) == (1.0, 1.0)


@pytest.mark.parametrize("engine", ["jit", "array", "interp"])
def test_ieee_constant_power_with_a_complex_value_is_nan(engine: str) -> None:
    # CPython folds (-1.5) ** 0.5 into a complex number; the language gives nan, and
    # min(1, nan) is 1 (a later nan never wins)
    src = "system P { membrane m { var x = 1, y; min(x, (-1.5)^0.5) -> 1|y; } }"
    s = load_text(src, "t.penps").compile(engine, ieee=True)
    s.step()
    assert (s["x"], s["y"]) == (0.0, 1.0)


UNARY_ONLY = sorted(n for n, f in FUNCTIONS.items() if f.max_args == 1)
BINARY = ["+", "-", "*", "/", "^", "<", "==", "min", "max", "atan2", "atan2d"]
# floor and ceil with a zero result of negative sign: IEEE (and both engines) give -0.0
SIGNED_ZERO_CASES = [
    ("floor", -0.0),
    ("ceil", -0.0),
    ("ceil", -0.5),
    ("ceil", -TINY),
    ("ceil", -MIN_NORMAL),
]


def _slug(op: str) -> str:
    return op if op[0].isalpha() else f"op{BINARY.index(op)}"


def _corner_model(ops: list[str], arity: int) -> str:
    """One parallel membrane, one program per function or operator on its own variables,
    so a single compile covers them all. Each r starts at -0.0, so that r + f(a) keeps the
    sign of a zero result."""
    lines = []
    for op in ops:
        k = _slug(op)
        if arity == 1:
            lines.append(f"var a_{k} = 0, r_{k} = -0.0; {op}(a_{k}) -> 1|r_{k};")
        else:
            expr = f"{op}(a_{k}, b_{k})" if op[0].isalpha() else f"a_{k} {op} b_{k}"
            lines.append(f"var a_{k} = 0, b_{k} = 0, r_{k} = -0.0; {expr} -> 1|r_{k};")
    return "system C { membrane m parallel {\n" + "\n".join(lines) + "\n} }"


def _corner_run(
    jit: System, ref: System, values: dict[str, float], skip: set[str] | None = None
) -> None:
    """Set the named slots in both engines, run one step and compare them bit for bit
    (except the slots named in ``skip``)."""
    for s in (jit, ref):
        s.reset()
        for k, v in values.items():
            s[k] = v
    a, ea = _outcome(jit, 1)
    b, eb = _outcome(ref, 1)
    assert ea == eb, values
    keep = [i for i, n in enumerate(jit.names) if n not in (skip or set())]
    assert_bitwise(a[:, keep], b[:, keep], f"traces for {values}")


def _corner_values(names: list[str], given: dict[str, float]) -> dict[str, float]:
    # 0.5 is inside every function's domain: in checked mode the first fault stops the
    # step, so only the slots under test get a corner value
    return {n: 0.5 for n in names} | given


@pytest.mark.parametrize("ieee", [True, False], ids=["ieee", "checked"])
def test_function_corners_jit_equals_interp(ieee: bool) -> None:
    jit, ref = _both(_corner_model(UNARY_ONLY, 1), ieee)
    args = [f"a_{f}" for f in UNARY_ONLY]
    for a in CORNERS:
        skip = (
            set()
            if SIGNED_ZERO_FIXED
            else {f"r_{f}" for f, v in SIGNED_ZERO_CASES if repr(v) == repr(a)}
        )
        if ieee:  # all functions at once
            _corner_run(jit, ref, {n: a for n in args}, skip)
        else:  # one at a time, so each one's fault (or none) is compared
            for n in args:
                _corner_run(jit, ref, _corner_values(args, {n: a}), skip)


@pytest.mark.parametrize("ieee", [True, False], ids=["ieee", "checked"])
def test_operator_corners_jit_equals_interp(ieee: bool) -> None:
    jit, ref = _both(_corner_model(BINARY, 2), ieee)
    names = [f"{p}_{_slug(op)}" for op in BINARY for p in "ab"]
    for a in CORNERS:
        for b in CORNERS:
            if ieee:
                values = {f"a_{_slug(op)}": a for op in BINARY}
                _corner_run(jit, ref, values | {f"b_{_slug(op)}": b for op in BINARY})
            else:
                for op in BINARY:
                    k = _slug(op)
                    _corner_run(jit, ref, _corner_values(names, {f"a_{k}": a, f"b_{k}": b}))


@pytest.mark.xfail(
    not SIGNED_ZERO_FIXED,
    strict=True,
    reason="this checkout's interpreter gives +0.0 for floor/ceil where IEEE gives -0.0",
)
@pytest.mark.parametrize("func,a", SIGNED_ZERO_CASES, ids=lambda v: repr(v))
def test_floor_and_ceil_keep_the_sign_of_zero(func: str, a: float) -> None:
    jit, ref = _both(_corner_model(UNARY_ONLY, 1), ieee=True)
    _corner_run(jit, ref, {f"a_{func}": a})
    assert math.copysign(1.0, ref[f"r_{func}"]) == -1.0
