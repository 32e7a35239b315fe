"""The compiled engines (jit, and array for the shipped models) against the interpreter.

Traces must be bitwise identical: the generated code performs the same floating-point
operations in the same order as the interpreter and calls the same C library functions.
Runtime errors must happen at the same step, in the same program, with the same kind.

Each distinct model costs a numba compile (~1 s), so the hypothesis test draws few model
STRUCTURES (derandomized, so a warm cache makes reruns fast) and many initial states each.
"""

from __future__ import annotations

import glob
import os

import numpy as np
import pytest
from astbuild import enz, membrane, prog, sp, system, var
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from penps import ast
from penps.interp import PenpsRuntimeError
from penps.lower import lower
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


def assert_same_run(jit: System, ref: System, n: int) -> None:
    a, ea = _outcome(jit, n)
    b, eb = _outcome(ref, n)
    np.testing.assert_array_equal(a, b)  # bitwise (nan == nan here)
    assert ea == eb
    assert (jit.ibuf[:5] == ref.ibuf[:5]).all()
    np.testing.assert_array_equal(jit.workspace, ref.workspace)


# ---------------------------------------------------------------- shipped models


@pytest.mark.parametrize("engine", ["jit", "array"])
@pytest.mark.parametrize("path", MODEL_FILES, ids=[os.path.relpath(p, ROOT) for p in MODEL_FILES])
def test_shipped_models_jit_equals_interp(path: str, engine: str) -> None:
    import penps

    model = penps.load(path)
    lacking = {m.mode for m in model.ir.membranes} & {"sequential", "one-parallel"}
    if engine == "array" and lacking:
        pytest.skip(f"the array engine does not run {', '.join(sorted(lacking))} membranes yet")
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

FUNCS1 = [
    "sin",
    "cos",
    "tan",
    "atan",
    "tanh",
    "exp",
    "log",
    "sqrt",
    "abs",
    "sgn",
    "floor",
    "ceil",
    "asin",
    "acos",
    "log10",
    "log2",
    "cot",
    "acot",
    "sind",
    "asind",
    "sinh",
]
FUNCS2 = ["min", "max", "atan2", "atan2d"]
OPS = ["+", "-", "*", "/", "^", "<", "<=", ">", ">=", "==", "!="]


def expressions(names: list[str]) -> st.SearchStrategy[ast.Expr]:
    leaf = st.one_of(
        st.sampled_from(names).map(lambda n: ast.Name(sp(), n)),
        st.sampled_from([0.0, 0.5, 1.0, 2.0, 3.0, -1.5, 1e-3]).map(lambda v: ast.Num(sp(), v)),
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
        )

    return st.recursive(leaf, extend, max_leaves=6)


@st.composite
def models(draw: st.DrawFn) -> ast.System:
    n_mem = draw(st.integers(1, 3))
    specs = []
    for m in range(n_mem):
        n_var = draw(st.integers(1, 3))
        n_enz = draw(st.integers(0, 2))
        vars_ = [f"v{m}_{i}" for i in range(n_var)]
        enzs = [f"e{m}_{i}" for i in range(n_enz)]
        specs.append((vars_, enzs))
    mems: list[ast.Membrane] = []
    # the skin is membrane 0; the others are its children
    for m in range(n_mem):
        vars_, enzs = specs[m]
        own = vars_ + enzs
        reach = own + ([n for v, e in specs[1:] for n in v + e] if m == 0 else specs[0][0])
        progs = []
        for _ in range(draw(st.integers(1, 3))):
            production = draw(expressions(own))
            targets = draw(
                st.lists(
                    st.tuples(st.sampled_from([1.0, 2.0, 0.5, 3.0]), st.sampled_from(reach)),
                    min_size=1,
                    max_size=3,
                )
            )
            gate = draw(st.sampled_from(enzs)) if enzs and draw(st.booleans()) else None
            progs.append(prog(production, targets, gate))
        mode = ast.AUTO if enzs else draw(st.sampled_from([ast.RANDOM, ast.PARALLEL]))
        decls = [var(v, 1.0) for v in vars_] + [enz(e, 1.0) for e in enzs]
        mems.append(membrane(f"m{m}", decls, progs, mode=mode))
    skin = ast.Membrane(
        mems[0].name,
        sp(),
        sp(),
        mems[0].mode,
        sp(),
        mems[0].decls,
        mems[0].programs,
        tuple(mems[1:]),
    )
    return system(skin)


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@settings(
    max_examples=4,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(model=models(), seed=st.integers(0, 2**32))
def test_generated_models_jit_equals_interp(model: ast.System, seed: int, ieee: bool) -> None:
    irs = lower(model, "", "<test>")
    jit = System(irs, "jit", seed=seed, ieee=ieee)
    ref = System(irs, "interp", seed=seed, ieee=ieee)
    rng = np.random.default_rng(seed)
    for trial in range(12):
        jit.reset()
        ref.reset()
        # vary the start state rather than the structure (one compile per structure)
        scale = [1.0, 10.0, 0.1][trial % 3]
        start = rng.normal(scale=scale, size=jit.n_slots)
        if trial % 4 == 3:
            start = np.round(start)  # zeros and integers reach the domain edges
        jit.state[:] = start
        ref.state[:] = start
        assert_same_run(jit, ref, 8)


@st.composite
def host_models(draw: st.DrawFn) -> ast.System:
    base = draw(models())
    names = [d.name for m in ast.membranes(base) for d in m.decls]
    inputs = draw(st.lists(st.sampled_from(names), min_size=0, max_size=2, unique=True))
    outputs = draw(st.lists(st.sampled_from(names), min_size=1, max_size=2, unique=True))
    restore = draw(st.lists(st.sampled_from(names), min_size=0, max_size=2, unique=True))
    until = draw(st.one_of(st.none(), expressions(names)))
    host = ast.Host(
        sp(),
        inputs=tuple(ast.Name(sp(), n) for n in inputs),
        outputs=tuple(ast.Name(sp(), n) for n in outputs),
        restore=tuple(ast.Name(sp(), n) for n in restore),
        steps=draw(st.integers(1, 4)),
        until=until,
    )
    return ast.System(base.name, base.span, base.skin, base.params, host)


@settings(
    max_examples=3,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(model=host_models(), seed=st.integers(0, 2**32))
def test_generated_host_samples_jit_equals_interp(model: ast.System, seed: int) -> None:
    irs = lower(model, "", "<test>")
    jit = System(irs, "jit", seed=seed)
    ref = System(irs, "interp", seed=seed)
    rng = np.random.default_rng(seed)
    assert irs.host is not None
    for _ in range(6):
        jit.reset()
        ref.reset()
        start = rng.normal(size=jit.n_slots)
        jit.state[:] = start
        ref.state[:] = start
        for _ in range(5):
            inputs = rng.normal(size=len(irs.host.inputs))
            try:
                out_j = jit.sample(inputs)
            except PenpsRuntimeError as e:
                with pytest.raises(PenpsRuntimeError) as info:
                    ref.sample(inputs)
                assert str(info.value) == str(e)
                np.testing.assert_array_equal(jit.state, ref.state)
                break
            out_r = ref.sample(inputs)
            np.testing.assert_array_equal(out_j, out_r)
            assert (jit.last_steps, jit.halted) == (ref.last_steps, ref.halted)
            np.testing.assert_array_equal(jit.buf, ref.buf)
            assert (jit.ibuf == ref.ibuf).all()
