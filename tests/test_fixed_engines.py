"""Fixed point: the jit, the array engine and ensembles (each member) against the reference
interpreter, bit for bit, errors included, on random models (every derivation mode, gates,
guards, zero-reset, hosts) at several formats, narrow ones among them (fixed:16.8,
fixed:10.9, fixed:8.0) where overflow is common.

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
from penps.ensemble import InstanceError
from penps.fixed import NumberError, parse_number
from penps.generate import tree_model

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


#: the engines checked against the interpreter: "ensemble:E" is an ensemble of MEMBERS
#: instances on engine E, each member against a single interpreter run of its seed; the
#: array engine's kernels and the ensemble drivers are compiled once for every model, the
#: jit per model (an ensemble on it, which compiles the model again, is in the slow runs)
ENGINES = ["jit", "array", "ensemble:array", pytest.param("ensemble:jit", marks=pytest.mark.slow)]
MEMBERS = 4
EXAMPLES = {"jit": 3, "array": 15, "ensemble:array": 5, "ensemble:jit": 3}


def _member_outcomes(ens, n: int) -> list[tuple[np.ndarray, tuple[object, ...] | None]]:
    """What _outcome gives for each member of an ensemble run for ``n`` steps at once."""
    trace = np.full((ens.n, n + 1, ens.n_slots), np.nan)
    ens.run_into(trace)
    out = []
    for i in range(ens.n):
        error = ens.instance_error(i)
        done = int(ens.steps[i])
        e = None if error is None else error.error
        out.append((trace[i, : done + 1], None if e is None else (e.step, e.where, e.kind, str(e))))
    return out


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("number", FORMATS)
def test_random_models_equal_interp(number: str, engine: str) -> None:
    # examples per engine: the jit compiles each model, the array engine nothing (its
    # products and shares round on few of them: many constants are powers of two)
    @seeded(RUN_SEED)
    @settings(PROPERTY, max_examples=EXAMPLES[engine])
    @given(src=fixed_models(), trial_seed=st.integers(0, 2**32))
    def check(src: str, trial_seed: int) -> None:
        note(reproduce_line())
        note(src)
        model = penps.load_text(src)
        fmt = parse_number(number)
        assert fmt is not None
        kind = engine.removeprefix("ensemble:")
        members = MEMBERS if engine.startswith("ensemble:") else None
        try:
            ref = model.compile(engine="interp", seed=trial_seed, number=number)
        except (NumberError, PenpsRuntimeError) as e:  # a constant that does not fit: both refuse
            with pytest.raises(type(e), match="does not fit"):
                model.compile(engine=kind, seed=trial_seed, number=number, instances=members)
            return
        fast = model.compile(engine=kind, seed=trial_seed, number=number, instances=members)
        assert fast.engine == kind
        rng = np.random.default_rng(trial_seed)
        errors = 0
        for trial in range(8):
            fast.reset()
            starts = [_start(rng, fmt, ref.n_slots, trial) for _ in range(members or 1)]
            if members is None:
                fast.state[:] = starts[0]
                got = [_outcome(fast, 10)]
            else:
                fast.state[:] = np.array(starts)
                got = _member_outcomes(fast, 10)
            for i, (a, ea) in enumerate(got):  # member i: seed trial_seed + i
                ref.reset(trial_seed + i)
                ref.state[:] = starts[i]
                b, eb = _outcome(ref, 10)
                assert np.array_equal(a, b)
                assert ea == eb
                errors += ea is not None
                row = fast.buf[i] if members else fast.buf
                irow = fast.ibuf[i] if members else fast.ibuf
                assert (irow == ref.ibuf).all()
                assert np.array_equal(row[: ref.layout.buf_len], ref.buf)
        note(f"{errors} runs of {8 * (members or 1)} stopped on an error")

    check()


@pytest.mark.parametrize("engine", ["jit", "array"])
@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:32.16"])
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(host=True), trial_seed=st.integers(0, 2**32))
def test_random_host_samples_equal_interp(
    src: str, trial_seed: int, number: str, engine: str
) -> None:
    note(reproduce_line())
    note(src)
    model = penps.load_text(src)
    fmt = parse_number(number)
    assert fmt is not None
    jit = model.compile(engine=engine, seed=trial_seed, number=number)
    ref = model.compile(engine="interp", seed=trial_seed, number=number)
    rng = np.random.default_rng(trial_seed)
    n_in = len(jit.inputs)
    contract = ref.layout.buf_len  # (the array engine's tape follows)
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
                assert np.array_equal(jit.buf[:contract], ref.buf) and (jit.ibuf == ref.ibuf).all()
                break
            out_r = ref.sample(inputs)
            assert np.array_equal(out_j, out_r)
            assert np.array_equal(jit.buf[:contract], ref.buf) and (jit.ibuf == ref.ibuf).all()
        # the kernel itself, as a host loop calls it: an input out of range is recorded
        k = jit.kernel
        if n_in:
            big = np.full(n_in, 1e30)
            assert k.sample(k.buf, k.ibuf, big, np.zeros(len(jit.outputs))) == -1
            assert int(k.ibuf[1]) == len(model.ir.programs) + 2 and int(k.ibuf[3]) == 4
            jit.reset()


@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:32.16"])
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(host=True), trial_seed=st.integers(0, 2**32))
def test_random_host_samples_of_ensemble_members_equal_interp(
    src: str, trial_seed: int, number: str
) -> None:
    """Each member's samples (its own inputs, some out of the format) are a single
    interpreter run's: outputs, buffers and errors (the same message)."""
    note(reproduce_line())
    note(src)
    model = penps.load_text(src)
    ens = model.compile(engine="array", seed=trial_seed, number=number, instances=MEMBERS)
    ref = model.compile(engine="interp", seed=trial_seed, number=number)
    rng = np.random.default_rng(trial_seed)
    n_in, contract = len(ens.inputs), ref.layout.buf_len
    for _ in range(4):
        ens.reset()
        rows = [rng.normal(scale=[1.0, 50.0, 1e4][k % 3], size=(5, n_in)) for k in range(MEMBERS)]
        outputs, errors = np.zeros((5, MEMBERS, len(ens.outputs))), {}
        for k in range(5):
            try:
                outputs[k] = ens.sample(np.array([r[k] for r in rows]).reshape(MEMBERS, n_in))
            except InstanceError as e:  # the first failed member's error is its own
                errors.setdefault(e.instance, str(e.error))
                outputs[k] = np.nan
        for i in range(MEMBERS):
            ref.reset(trial_seed + i)
            for k in range(5):
                try:
                    out = ref.sample(rows[i][k])
                except PenpsRuntimeError as e:
                    assert errors.get(i, str(e)) == str(e)
                    assert ens.instance_error(i) is not None
                    break
                assert np.array_equal(outputs[k, i], out) or np.isnan(outputs[k]).all()
            else:
                assert ens.instance_error(i) is None
            assert np.array_equal(ens.buf[i, :contract], ref.buf)
            assert (ens.ibuf[i] == ref.ibuf).all()


@pytest.mark.parametrize("engine", ["jit", "array", "ensemble"])
def test_the_hand_trace_on_the_compiled_engines(engine: str):
    from test_fixed import HAND

    model = penps.load_text(HAND)
    ref = model.compile(engine="interp", number="fixed:16.8")
    b, eb = _outcome(ref, 5)
    if engine == "ensemble":  # two members, each the single run
        ens = model.compile(engine="array", number="fixed:16.8", instances=2)
        for a, ea in _member_outcomes(ens, 5):
            assert np.array_equal(a, b) and ea == eb and ea is not None and ea[0] == 3
        return
    fast = model.compile(engine=engine, number="fixed:16.8")
    assert fast.engine == engine
    a, ea = _outcome(fast, 5)
    assert np.array_equal(a, b) and ea == eb and ea is not None and ea[0] == 3


def test_engine_choice_in_fixed_point():
    model = penps.load_text("system S { membrane m { var a = 1; a -> 1|a; } }")
    assert model.compile(number="fixed:32.16").engine == "jit"
    wide = model.compile(number="fixed:48.16")
    assert wide.engine == "interp" and "W = 48 > 32" in wide.engine_reason
    with pytest.raises(EngineRefused, match="use --engine interp"):
        model.compile(engine="jit", number="fixed:40.16")
    assert model.compile(engine="array", number="fixed:32.20").engine == "array"
    # a large model: the array engine, as auto picks it for doubles
    big = penps.load_text(tree_model(150).replace("sin(", "tanh("))
    assert big.compile().engine == "array"
    chosen = big.compile(number="fixed:32.16", engine="auto")
    assert chosen.engine == "array" and "fixed:32.16, W <= 32; 150 programs > 100" in (
        chosen.engine_reason
    )
    assert big.compile(number="fixed:33.16").engine == "interp"


@pytest.mark.parametrize("instances", [None, 3])
def test_wider_formats_are_refused_by_the_array_engine(instances):
    model = penps.load_text("system S { membrane m { var a = 1; a -> 1|a; } }")
    with pytest.raises(EngineRefused) as e:
        model.compile(engine="array", number="fixed:40.16", instances=instances)
    assert str(e.value) == (
        "--engine array runs fixed point up to W = 32 (--number fixed:40.16); use --engine interp"
    )


def test_the_array_engine_refuses_a_share_ratio_it_cannot_hold():
    model = penps.load_text(
        "system S { membrane m { var a = 1, b = 0; a -> 1.1|a + 0.30000000001|b; } }"
    )
    with pytest.raises(EngineRefused) as e:
        model.compile(engine="array", number="fixed:32.16")
    assert "\n" not in str(e.value) and "a share's ratio needs more than 31 bits" in str(e.value)
    assert model.compile(number="fixed:32.16").engine == "interp"


def test_ensemble_values_and_parameters_round_as_a_single_run():
    model = penps.load_text(
        "system S { param k = 0.5; membrane m parallel { var a = 1, b = 0; a*k -> 1|b; } }"
    )
    ens = model.compile(engine="array", number="fixed:16.8", instances=3)
    one = model.compile(engine="interp", number="fixed:16.8")
    ens["a"] = [0.3, -1.001, 2]  # 0.3 * 256 = 76.8 -> 77; -1.001 * 256 = -256.256 -> -256
    assert ens["a"].tolist() == [77 / 256, -1.0, 2.0]
    ens.params["k"] = [0.1, 0.2, 0.3]
    assert ens.params["k"].tolist() == [26 / 256, 51 / 256, 77 / 256]
    for i in range(3):
        one.params["k"] = [0.1, 0.2, 0.3][i]
        one.reset()
        one["a"] = [0.3, -1.001, 2][i]
        assert np.array_equal(ens.buf[i, : one.layout.buf_len], one.buf)
    with pytest.raises(ValueError) as e:
        ens.params["k"] = [0.1, 200.0, 0.3]
    assert str(e.value) == (
        "parameter `k`: 200.0 (instance 1) does not fit fixed:16.8: -128 .. 127.99609375"
    )
    with pytest.raises(ValueError, match="`a`: 1e\\+30 does not fit fixed:16.8"):
        ens["a"] = 1e30
    assert ens.params["k"].tolist() == [26 / 256, 51 / 256, 77 / 256]  # nothing written


def test_bench_instances_measures_an_ensemble_in_the_format(monkeypatch):
    from test_fixed import HAND

    from penps.cli import benchensemble

    model = penps.load_text(HAND)
    single = model.compile(engine="array", number="fixed:16.8")
    made = []
    real = type(model).compile

    def spy(self, *args, **kwargs):
        made.append(real(self, *args, **kwargs))
        return made[-1]

    monkeypatch.setattr(type(model), "compile", spy)
    figures = benchensemble.measure(model, single, 2, 2, seconds=0.01)
    assert made[0].number == single.number and made[0].engine == "array"
    assert figures["instances"] == 2 and figures["batch_ns_per_instance_step"] > 0
