"""Fixed point: the jit against the reference interpreter, bit for bit, errors included, on
random models (every derivation mode, gates, guards, zero-reset, hosts) at several formats,
narrow ones among them (fixed:16.8, fixed:10.9, fixed:8.0) where overflow is common.

The models come from this run's seed (``runseed``), as in test_engines."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, note, settings
from hypothesis import seed as seeded
from hypothesis import strategies as st
from runseed import RUN_SEED, reproduce_line
from test_engines import _outcome

import penps
from penps.engines.interp import PenpsRuntimeError
from penps.engines.registry import EngineRefused
from penps.fixed import NumberError, parse_number

FORMATS = ["fixed:16.8", "fixed:32.16", "fixed:10.9", "fixed:8.0", "fixed:24.12"]
CONSTANTS = ["0", "0.5", "1", "2", "3", "-1.5", "0.25", "0.1", "1.1", "7"]
BINARY = ["+", "-", "*", "/", "<", "<=", ">", ">=", "==", "!=", "*", "+"]
UNARY = ["abs", "sgn", "floor", "ceil", "tanh"]


def expressions(names: list[str]) -> st.SearchStrategy[str]:
    leaf = st.one_of(st.sampled_from(names), st.sampled_from(names), st.sampled_from(CONSTANTS))

    def extend(inner: st.SearchStrategy[str]) -> st.SearchStrategy[str]:
        return st.one_of(
            st.tuples(inner, st.sampled_from(BINARY), inner).map(
                lambda t: f"({t[0]} {t[1]} {t[2]})"
            ),
            inner.map(lambda e: f"(-{e})"),
            st.tuples(st.sampled_from(UNARY), inner).map(lambda t: f"{t[0]}({t[1]})"),
            st.tuples(st.sampled_from(["min", "max"]), inner, inner).map(
                lambda t: f"{t[0]}({t[1]}, {t[2]})"
            ),
            inner.map(lambda e: f"({e})^2"),
        )

    return st.recursive(leaf, extend, max_leaves=5)


@st.composite
def trees(draw: st.DrawFn, prefix: str) -> tuple[str, list[str], list[str]]:
    """A membrane and up to two children (every mode, gates, guards, zero-reset): its text,
    every name declared and every name a program sends to."""
    n_mem = draw(st.integers(1, 3))
    specs = []
    for m in range(n_mem):
        vars_ = [f"{prefix}v{m}_{i}" for i in range(draw(st.integers(1, 3)))]
        enzs = [f"{prefix}e{m}_{i}" for i in range(draw(st.integers(0, 2)))]
        specs.append((vars_, enzs))
    texts = []
    sent: list[str] = []
    for m, (vars_, enzs) in enumerate(specs):
        own = vars_ + enzs
        reach = own + ([n for v, e in specs[1:] for n in v + e] if m == 0 else specs[0][0])
        mode = draw(
            st.sampled_from(["", "sequential", "one-parallel"] if enzs else ["", "parallel"])
        )
        reset = " zero-reset" if draw(st.integers(0, 3)) == 0 else ""
        lines = [f"membrane {prefix}m{m} {mode}{reset} {{"]
        inits = [f"{v} = {draw(st.sampled_from(CONSTANTS))}" for v in vars_]
        lines.append(f"var {', '.join(inits)};")
        if enzs:
            lines.append(
                f"enzyme {', '.join(f'{e} = {draw(st.sampled_from(CONSTANTS))}' for e in enzs)};"
            )
        for _ in range(draw(st.integers(1, 3))):
            prod = draw(expressions(own))
            gate = " -> "
            if enzs and draw(st.booleans()):
                gate = f" [{draw(st.sampled_from(enzs))} ->] "
            targets = draw(
                st.lists(
                    st.tuples(
                        st.sampled_from(["1", "2", "0.5", "3", "1.1"]), st.sampled_from(reach)
                    ),
                    min_size=1,
                    max_size=3,
                )
            )
            rep = " + ".join(f"{c}|{v}" for c, v in targets)
            sent += [v for _, v in targets]
            guard = ""
            if draw(st.integers(0, 2)) == 0:
                op = draw(st.sampled_from(["<", ">", ">=", "!="]))
                guard = f" when {draw(expressions(own))} {op} {draw(expressions(own))}"
            lines.append(f"{prod}{gate}{rep}{guard};")
        texts.append(lines)
    body = texts[0] + [line for t in texts[1:] for line in t + ["}"]] + ["}"]
    return "\n".join(body), [n for v, e in specs for n in v + e], sent


@st.composite
def fixed_models(draw: st.DrawFn, host: bool = False) -> str:
    parts = [draw(trees(f"b{i}_")) for i in range(3)]
    names = [n for _, ns, _ in parts for n in ns]
    sent = [n for _, _, ns in parts for n in ns]
    src = "system R {\nmembrane root {\n" + "\n".join(t for t, _, _ in parts) + "\n}\n"
    if host:
        ins = draw(st.lists(st.sampled_from(names), max_size=2, unique=True))
        outs = draw(st.lists(st.sampled_from(names), min_size=1, max_size=2, unique=True))
        rest = draw(st.lists(st.sampled_from(names), max_size=2, unique=True))
        lines = [f"output {', '.join(outs)};"]
        if ins:
            lines.append(f"input {', '.join(ins)};")
        if rest:
            lines.append(f"restore {', '.join(rest)};")
        n = draw(st.integers(1, 5))
        if draw(st.booleans()):
            # the condition reads a name some program sends to, so that it can change
            # during a sample (E0302 otherwise)
            moving = draw(st.sampled_from(sent))
            lines.append(f"run until ({draw(expressions(names))}) + {moving} > 1 max {n};")
        else:
            lines.append(f"run {n};")
        src += "host {\n" + "\n".join(lines) + "\n}\n"
    return src + "}\n"


def _start(rng, fmt, n, trial):
    scale = [1.0, 10.0, 0.1, 100.0][trial % 4]
    raw = np.round(rng.normal(scale=scale, size=n) * fmt.one)
    return np.clip(raw, fmt.lo, fmt.hi) / fmt.one


PROPERTY = settings(
    max_examples=3,
    deadline=None,
    database=None,
    phases=[Phase.explicit, Phase.generate],  # no shrinking: each example compiles
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.mark.parametrize("number", FORMATS)
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(), trial_seed=st.integers(0, 2**32))
def test_random_models_jit_equals_interp(src: str, trial_seed: int, number: str) -> None:
    note(reproduce_line())
    note(src)
    model = penps.load_text(src)
    fmt = parse_number(number)
    assert fmt is not None
    try:
        ref = model.compile(engine="interp", seed=trial_seed, number=number)
    except (NumberError, PenpsRuntimeError) as e:  # a constant that does not fit: both refuse
        with pytest.raises(type(e), match="does not fit"):
            model.compile(engine="jit", seed=trial_seed, number=number)
        return
    jit = model.compile(engine="jit", seed=trial_seed, number=number)
    rng = np.random.default_rng(trial_seed)
    errors = 0
    for trial in range(8):
        jit.reset()
        ref.reset()
        start = _start(rng, fmt, jit.n_slots, trial)
        jit.state[:] = start
        ref.state[:] = start
        a, ea = _outcome(jit, 10)
        b, eb = _outcome(ref, 10)
        assert np.array_equal(a, b)
        assert ea == eb
        errors += ea is not None
        assert (jit.ibuf == ref.ibuf).all()
        assert np.array_equal(jit.buf, ref.buf)
    note(f"{errors} runs of 8 stopped on an error")


@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:32.16"])
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(host=True), trial_seed=st.integers(0, 2**32))
def test_random_host_samples_jit_equals_interp(src: str, trial_seed: int, number: str) -> None:
    note(reproduce_line())
    note(src)
    model = penps.load_text(src)
    fmt = parse_number(number)
    assert fmt is not None
    jit = model.compile(engine="jit", seed=trial_seed, number=number)
    ref = model.compile(engine="interp", seed=trial_seed, number=number)
    rng = np.random.default_rng(trial_seed)
    n_in = len(jit.inputs)
    for trial in range(6):
        jit.reset()
        ref.reset()
        for _ in range(5):
            inputs = rng.normal(scale=[1.0, 50.0, 1e4][trial % 3], size=n_in)
            try:
                out_j = jit.sample(inputs)
            except PenpsRuntimeError as e:
                with pytest.raises(PenpsRuntimeError) as info:
                    ref.sample(inputs)
                assert str(info.value) == str(e)
                assert np.array_equal(jit.buf, ref.buf) and (jit.ibuf == ref.ibuf).all()
                break
            out_r = ref.sample(inputs)
            assert np.array_equal(out_j, out_r)
            assert np.array_equal(jit.buf, ref.buf) and (jit.ibuf == ref.ibuf).all()
        # the kernel itself, as a host loop calls it: an input out of range is recorded
        k = jit.kernel
        if n_in:
            big = np.full(n_in, 1e30)
            assert k.sample(k.buf, k.ibuf, big, np.zeros(len(jit.outputs))) == -1
            assert int(k.ibuf[1]) == len(model.ir.programs) + 2 and int(k.ibuf[3]) == 4
            jit.reset()


def test_the_hand_trace_on_the_jit():
    from test_fixed import HAND

    jit = penps.load_text(HAND).compile(engine="jit", number="fixed:16.8")
    ref = penps.load_text(HAND).compile(engine="interp", number="fixed:16.8")
    assert jit.engine == "jit"
    a, ea = _outcome(jit, 5)
    b, eb = _outcome(ref, 5)
    assert np.array_equal(a, b) and ea == eb and ea is not None and ea[0] == 3


def test_engine_choice_in_fixed_point():
    model = penps.load_text("system S { membrane m { var a = 1; a -> 1|a; } }")
    assert model.compile(number="fixed:32.16").engine == "jit"
    wide = model.compile(number="fixed:48.16")
    assert wide.engine == "interp" and "W = 48 > 32" in wide.engine_reason
    with pytest.raises(EngineRefused, match="use --engine interp"):
        model.compile(engine="jit", number="fixed:40.16")
    with pytest.raises(EngineRefused, match="--engine array does not run fixed point"):
        model.compile(engine="array", number="fixed:16.8")
