"""Ensembles against single runs: instance i equals a System with its parameters and seed.

Generated models (test_engines' batches of nested, enzymatic, random and parallel
membranes, host blocks) get their constants turned into parameters, so that every instance
runs the same model with values of its own; each engine's ensemble (the two compiled ones,
and the interpreter's) must give each instance the reference interpreter's trace, outputs,
buffers and errors, bit for bit. Then the API's shapes and checks, PIDMC, the host-loop
kernel, and ``penps run/bench --instances``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import os
from typing import Any

import numpy as np
import pytest
from hypothesis import given, note, settings
from hypothesis import seed as seeded
from hypothesis import strategies as st
from runseed import RUN_SEED
from test_engines import (
    CONSTANTS,
    CORNERS,
    HUGE,
    PROPERTY,
    _note_model,
    assert_bitwise,
    batches,
    host_models,
    start_states,
)

import penps
from penps import ast
from penps.cli import main
from penps.engines.interp import PenpsRuntimeError
from penps.ensemble import Ensemble, InstanceError
from penps.frontend.lower import lower
from penps.pipeline import UsageError
from penps.runtime import System

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PIDMC = os.path.join(ROOT, "models", "pidmc.penps")
FIX = os.path.join(ROOT, "tests", "fixtures", "backend")
CTL = os.path.join(FIX, "controller.penps")
DIV = os.path.join(FIX, "divzero.penps")
DICE = os.path.join(FIX, "random.penps")
N = 3


# ---------------------------------------------------------------- generated models


def parametrised(model: ast.System) -> ast.System:
    """``model`` with each distinct constant of its expressions read from a parameter whose
    default is that constant (so at the defaults it is the same model)."""
    names: dict[str, str] = {}  # repr(value) -> parameter name
    values: dict[str, float] = {}

    def walk(node: Any) -> Any:
        if isinstance(node, ast.Num):
            key = repr(node.value)
            if key not in names:
                names[key] = f"p{len(names)}"
                values[names[key]] = node.value
            return ast.Name(node.span, names[key])
        if isinstance(node, tuple):
            return tuple(walk(x) for x in node)
        if dataclasses.is_dataclass(node) and not isinstance(node, type):
            changes = {f.name: walk(getattr(node, f.name)) for f in dataclasses.fields(node)}
            return dataclasses.replace(node, **changes)
        return node

    skin = walk(model.skin)
    host = walk(model.host)
    params = tuple(ast.Param(n, v, model.span) for n, v in values.items())
    return ast.System(model.name, model.span, skin, params, host)


def instance_params(irs: Any, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Per parameter N values: instance 0 the defaults, the others often their own (zeros and
    IEEE corners among them, so that instances fail where others do not)."""
    out = {}
    for p in irs.params:
        col = np.full(N, p.default)
        for i in range(1, N):
            if rng.random() < 0.5:
                col[i] = rng.choice(np.array(CONSTANTS + CORNERS[:5]))
        out[p.name] = col
    return out


def singles(irs: Any, params: dict[str, np.ndarray], seeds: np.ndarray, ieee: bool) -> list[Any]:
    """Per instance the reference: an interpreter System with its values, or the error
    building it raised (an initial value that is not finite)."""
    out: list[Any] = []
    for i in range(N):
        try:
            out.append(
                System(irs, "interp", int(seeds[i]), ieee, {k: v[i] for k, v in params.items()})
            )
        except PenpsRuntimeError as e:
            out.append(e)
    return out


def ensemble_or_error(irs: Any, engine: str, **kw: Any) -> Ensemble | InstanceError:
    try:
        return Ensemble(irs, N, engine, **kw)
    except InstanceError as e:
        return e


def check_construction(ens: Ensemble | InstanceError, refs: list[Any]) -> bool:
    """Both failed at the same first instance with the same message, or neither; True if
    the ensemble was built."""
    first_bad = next((i for i, r in enumerate(refs) if isinstance(r, Exception)), None)
    if isinstance(ens, InstanceError):
        assert first_bad == ens.instance, (first_bad, ens)
        assert str(ens.error) == str(refs[first_bad])
        assert f"of instance {first_bad}" in str(ens)
        return False
    assert first_bad is None, refs[first_bad]
    return True


def step_both(ens: Ensemble, refs: list[System], steps: int) -> None:
    """Step the ensemble and each reference one step at a time: the same states, the same
    errors at the same step (the failed instance frozen, the others running on)."""
    done = [False] * N
    for _ in range(steps):
        try:
            ens.step(1)
            failed: tuple[int, ...] = ()
        except InstanceError as e:
            failed = e.failed
            assert e.instance == failed[0]
            assert str(e.error) in str(e).replace(f" of instance {e.instance}", "")
        for i, ref in enumerate(refs):
            if done[i]:
                continue
            try:
                ref.step(1)
                assert i not in failed, f"instance {i} failed alone"
            except PenpsRuntimeError as err:
                assert i in failed, f"instance {i} did not fail: {err}"
                with pytest.raises(PenpsRuntimeError) as info:
                    ens.instance(i).check_error()
                assert str(info.value) == str(err)
                done[i] = True
            assert_bitwise(ens.state[i], ref.state, f"instance {i}'s state")
            assert_bitwise(ens.workspace[i], ref.workspace, f"instance {i}'s workspace")
            assert (ens.ibuf[i, :5] == ref.ibuf[:5]).all()


def ensembles_equal_single_runs(model: ast.System, trial_seed: int, ieee: bool) -> None:
    model = parametrised(model)
    _note_model(model, trial_seed)
    irs = lower(model, "", "<test>")
    rng = np.random.default_rng(trial_seed)
    params = instance_params(irs, rng)
    note(f"instance parameters: {params}")
    seeds = np.arange(N) + trial_seed
    refs = singles(irs, params, seeds, ieee)
    for engine in ("jit", "array", "interp"):
        ens = ensemble_or_error(irs, engine, seed=trial_seed, ieee=ieee, params=params)
        if not check_construction(ens, refs):
            continue
        assert isinstance(ens, Ensemble)
        for trial in range(3):
            ens.reset()
            for i, ref in enumerate(refs):
                ref.reset()
                start = start_states(rng, ens.n_slots, trial)
                ens.state[i] = start
                ref.state[:] = start
            assert_bitwise(ens.buf[:, : refs[0].layout.buf_len], np.array([r.buf for r in refs]))
            step_both(ens, refs, 6)


def ensemble_samples_equal_single_samples(model: ast.System, trial_seed: int) -> None:
    model = parametrised(model)
    _note_model(model, trial_seed)
    irs = lower(model, "", "<test>")
    assert irs.host is not None
    rng = np.random.default_rng(trial_seed)
    params = instance_params(irs, rng)
    refs = singles(irs, params, np.arange(N) + trial_seed, False)
    n_in = len(irs.host.inputs)
    for engine in ("jit", "array"):
        ens = ensemble_or_error(irs, engine, seed=trial_seed, params=params)
        if not check_construction(ens, refs):
            continue
        assert isinstance(ens, Ensemble)
        ens.reset()
        for r in refs:
            r.reset()
        done = [False] * N
        for k in range(5):
            inputs = rng.normal(size=(N, n_in)) if k % 2 else rng.choice(CORNERS, (N, n_in))
            try:
                out = ens.sample(inputs)
                failed: tuple[int, ...] = ()
            except InstanceError as e:
                out, failed = None, e.failed
            for i, ref in enumerate(refs):
                if done[i]:
                    continue
                try:
                    expect = ref.sample(inputs[i])
                except PenpsRuntimeError as err:
                    assert i in failed
                    with pytest.raises(PenpsRuntimeError) as info:
                        ens.instance(i).check_error()
                    assert str(info.value) == str(err)
                    done[i] = True
                else:
                    assert i not in failed
                    if out is not None:
                        assert_bitwise(out[i], expect, f"instance {i}'s outputs")
                assert_bitwise(ens.buf[i, : ref.layout.buf_len], ref.buf, f"instance {i}")
                assert (ens.ibuf[i] == ref.ibuf).all()


# Each generated model costs a numba compile: the quick suite draws two (hypothesis's first
# is the simplest model, the second a random one), the slow one as many as test_engines
# (python -m pytest -m slow tests/test_ensemble.py).
QUICK = settings(PROPERTY, max_examples=2)


@seeded(RUN_SEED)
@QUICK
@given(model=batches(), trial_seed=st.integers(0, 2**32))
def test_generated_ensembles_equal_single_runs(model, trial_seed) -> None:
    ensembles_equal_single_runs(model, trial_seed, False)


@seeded(RUN_SEED)
@settings(QUICK, max_examples=1)
@given(model=batches(), trial_seed=st.integers(0, 2**32))
def test_generated_ieee_ensemble_equals_single_runs(model, trial_seed) -> None:
    ensembles_equal_single_runs(model, trial_seed, True)


@seeded(RUN_SEED)
@QUICK
@given(model=host_models(), trial_seed=st.integers(0, 2**32))
def test_generated_ensemble_samples_equal_single_samples(model, trial_seed) -> None:
    ensemble_samples_equal_single_samples(model, trial_seed)


@pytest.mark.slow
@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@seeded(RUN_SEED + 1)
@PROPERTY
@given(model=batches(), trial_seed=st.integers(0, 2**32))
def test_many_generated_ensembles_equal_single_runs(model, trial_seed, ieee) -> None:
    ensembles_equal_single_runs(model, trial_seed, ieee)


@pytest.mark.slow
@seeded(RUN_SEED + 1)
@PROPERTY
@given(model=host_models(), trial_seed=st.integers(0, 2**32))
def test_many_generated_ensemble_samples_equal_single_samples(model, trial_seed) -> None:
    ensemble_samples_equal_single_samples(model, trial_seed)


# ---------------------------------------------------------------- the API


@pytest.fixture(scope="module")
def pidmc() -> penps.pipeline.Model:
    return penps.load(PIDMC)


@pytest.mark.parametrize("engine", ["jit", "array"])
def test_pidmc_ensemble_with_varied_gain_equals_single_controllers(pidmc, engine) -> None:
    gains = np.linspace(0.01, 0.05, 5)
    ens = pidmc.compile(engine=engine, instances=5, seed=11, params={"K": gains, "P": 3.0})
    assert ens.engine == engine and ens.state.shape == (5, len(pidmc.ir.slots))
    rng = np.random.default_rng(1)
    inputs = rng.normal(scale=0.2, size=(40, 5, 3))
    outs = np.array([ens.sample(x) for x in inputs])
    assert outs.shape == (40, 5, 1)
    for i, gain in enumerate(gains):
        one = pidmc.compile(engine=engine, seed=11 + i, params={"K": gain, "P": 3.0})
        expect = np.array([one.sample(x[i]) for x in inputs])
        assert_bitwise(outs[:, i], expect, f"instance {i}")
        assert (ens.buf[i] == one.buf).all() and (ens.ibuf[i] == one.ibuf).all()
    assert len(np.unique(outs[-1, :, 0])) == 5  # the gains made a difference
    assert (ens.last_steps == 4).all() and ens.halted.all()


#: the shipped models whose jit compile the suite pays once already (test_engines); the
#: composed swarm and the 2^16-membrane family are left to those tests
SHIPPED = [
    os.path.join(ROOT, "models", "examples", name)
    for name in ("exchange.penps", "host_interface.penps", "one_parallel.penps",
                 "pavel_buiu.penps", "plain_nps.penps", "random_choice.penps",
                 "sequential.penps")
]  # fmt: skip


@pytest.mark.parametrize("path", SHIPPED, ids=os.path.basename)
def test_shipped_models_ensembles_equal_single_runs(path: str) -> None:
    model = penps.load(path)
    lacking = {m.mode for m in model.ir.membranes} & {"sequential", "one-parallel"}
    engines = ["jit"] + ([] if lacking else ["array"])
    for engine in engines:
        ens = model.compile(engine=engine, instances=3, seed=5)
        traces = ens.run(40)
        for i in range(3):
            one = model.compile(engine=engine, seed=5 + i)
            assert_bitwise(traces[i], one.run(40), f"{engine} instance {i}")
            assert (ens.ibuf[i] == one.ibuf).all()


def test_run_traces_equal_single_runs_and_stop_at_a_failure() -> None:
    model = penps.load(DIV)
    ens = model.compile(engine="jit", instances=4)
    ens["a"] = [2.0, 5.0, 1.0, 3.0]  # a = 0 after a steps, and 5 / a fails in the next
    start = ens.state.copy()
    with pytest.raises(InstanceError) as info:
        ens.run(4)
    e = info.value
    assert e.failed == (0, 2, 3) and e.instance == 0
    assert "of instance 0 at step 3" in str(e) and "2 more instances failed (2, 3)" in str(e)
    assert e.trace is not None and e.trace.shape == (4, 5, 2)
    for i in range(4):
        one = model.compile(engine="interp")
        one.state[:] = start[i]
        rows = [one.state.copy()]
        try:
            for _ in range(4):
                one.step()
                rows.append(one.state.copy())
        except PenpsRuntimeError:
            pass
        got = e.trace[i, : len(rows)]
        assert_bitwise(got, np.array(rows), f"instance {i}")
        assert np.isnan(e.trace[i, len(rows) :]).all()
        assert ens.failed[i] == (len(rows) < 5)
    # the failed instances are left alone until reset; the others run on
    before = ens.state.copy()
    ens.step(1)
    assert (ens.state[[0, 2, 3]] == before[[0, 2, 3]]).all()
    assert (ens.steps == [2, 5, 1, 3]).all()
    ens.reset()
    assert not ens.failed.any() and (ens.steps == 0).all()


def test_seeds_are_s_plus_i_or_given() -> None:
    model = penps.load(DICE)
    ens = model.compile(instances=3, seed=40)
    assert ens.seeds.tolist() == [40, 41, 42]
    trace = ens.run(30)
    for i in range(3):
        one = model.compile(seed=40 + i)
        assert_bitwise(trace[i], one.run(30), f"instance {i}")
    assert not (trace[0] == trace[1]).all()  # the streams differ
    ens.reset(seed=[7, 7, 9])
    trace = ens.run(30)
    assert (trace[0] == trace[1]).all() and not (trace[0] == trace[2]).all()
    with pytest.raises(UsageError, match="2\\^64-1"):
        model.compile(instances=3, seed=2**64 - 2)
    with pytest.raises(ValueError, match="expected one integer or 3"):
        model.compile(instances=3, seed=[1, 2])


def test_bad_counts_and_parameters_are_one_line_errors() -> None:
    model = penps.load(CTL)
    for bad in (0, -3, 2.5, True):
        with pytest.raises(UsageError, match="instances"):
            model.compile(instances=bad)
    with pytest.raises(UsageError, match="need .* each.*machine's memory"):
        model.compile(instances=10**13)
    with pytest.raises(UsageError, match="expected one value or 3"):
        model.compile(instances=3, params={"gain": [1.0, 2.0]})
    with pytest.raises(UsageError, match="not a parameter"):
        model.compile(instances=3, params={"nope": 1.0})
    ens = model.compile(instances=3, params={"gain": [1.0, 2.0, 3.0]})
    assert ens.params["gain"].tolist() == [1.0, 2.0, 3.0]
    assert ens["K"].tolist() == [1.0, 2.0, 3.0]  # initial values from each one's gain
    ens.params["gain"] = 4.0
    assert ens.initial[:, ens.index("K")].tolist() == [4.0] * 3
    with pytest.raises(ValueError, match=r"expected shape \(3, 1\) or \(1,\)"):
        ens.sample(np.zeros((2, 1)))
    assert ens.sample([0.5]).shape == (3, 1)  # one input row for all


def test_instance_view_and_host_loop_kernel() -> None:
    import numba

    model = penps.load(CTL)
    ens = model.compile(engine="jit", instances=4, params={"gain": [1.0, 2.0, 3.0, 4.0]})
    view = ens.instance(2)
    assert view["gain"] == 3.0 and view.buf.base is not None
    view.sample([0.25])
    assert ens.steps.tolist() == [0, 0, view.steps, 0]

    @numba.njit  # (docs/semantics.md's loop has parallel=True and prange: a longer compile)
    def host_loop(sample, buf, ibuf, inputs, outputs, samples):
        for i in range(buf.shape[0]):
            for _ in range(samples):
                if sample(buf[i], ibuf[i], inputs[i], outputs[i]) < 0:
                    break

    ens.reset()
    k = ens.kernel
    inputs = np.array([[0.1], [0.2], [0.3], [0.4]])
    outputs = np.zeros((4, 1))
    host_loop(k.sample, k.buf, k.ibuf, inputs, outputs, 3)
    for i in range(4):
        one = model.compile(engine="jit", params={"gain": float(i + 1)})
        for _ in range(3):
            expect = one.sample(inputs[i])
        assert_bitwise(outputs[i], expect, f"instance {i}")
        assert (k.instance(i).buf == one.buf).all()


# ---------------------------------------------------------------- the command line


@pytest.mark.parametrize("engine", ["jit", "array"])
def test_instance_i_draws_with_seed_s_plus_i(engine: str) -> None:
    # each instance's trace is the single run's with seed S + i: after construction, after
    # reset(), after reset(seed) and after setting the seeds (random membranes, 4 instances)
    model = penps.load(DICE)
    ens = Ensemble(model.ir, 4, engine, seed=2**63)

    def same(first: int) -> None:
        ens.step(12)
        for i in range(4):
            one = model.compile(engine, seed=first + i)
            one.step(12)
            assert ens.state[i].tolist() == one.state.tolist(), (first, i)

    same(2**63)
    ens.reset()
    same(2**63)
    ens.reset(seed=7)
    same(7)
    ens.seeds = 100
    ens.reset()
    same(100)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_csv_has_an_instance_column_and_each_instance_is_its_single_run(capsys) -> None:
    code, out, _ = run(capsys, "run", DICE, "--steps", "6", "--instances", "3", "--seed", "5",
                       "--csv", "-")  # fmt: skip
    assert code == 0
    rows = list(csv.reader(io.StringIO(out)))
    assert rows[0] == ["instance", "step", "n0", "n1", "n2"]
    assert len(rows) == 1 + 3 * 7
    for i in range(3):
        code, single, _ = run(capsys, "run", DICE, "--steps", "6", "--seed", str(5 + i),
                              "--csv", "-")  # fmt: skip
        mine = [r[1:] for r in rows[1:] if r[0] == str(i)]
        assert mine == list(csv.reader(io.StringIO(single)))[1:]


def test_cli_vary_spaces_the_values_and_text_output(capsys, tmp_path) -> None:
    target = tmp_path / "t.csv"
    code, _, _ = run(capsys, "run", CTL, "--steps", "0", "--instances", "5",
                     "--vary", "gain=1:3", "--csv", str(target))  # fmt: skip
    assert code == 0
    rows = list(csv.DictReader(target.open()))
    assert [float(r["K"]) for r in rows] == [1.0, 1.5, 2.0, 2.5, 3.0]
    code, out, _ = run(capsys, "run", CTL, "--steps", "1", "--instances", "2")
    lines = out.splitlines()
    assert lines[0].split() == ["instance", "step", "e", "u", "K", "E_T"]
    assert [ln.split()[:2] for ln in lines[1:]] == [["0", "0"], ["1", "0"], ["0", "1"], ["1", "1"]]


def test_cli_vary_whose_span_overflows_gives_finite_values_and_exact_ends(capsys) -> None:
    # 1e308 - (-1e308) overflows: linspace gave nan and -inf
    code, out, err = run(capsys, "run", CTL, "--steps", "0", "--instances", "3", "--ieee",
                         "--vary", "gain=1e308:-1e308", "--csv", "-")  # fmt: skip
    assert code == 0, err
    assert [float(r["K"]) for r in csv.DictReader(io.StringIO(out))] == [1e308, 0.0, -1e308]


@pytest.mark.parametrize(
    ("lo", "hi", "n"),
    [(1e308, -1e308, 2), (-HUGE, HUGE, 7), (HUGE, -HUGE, 1000), (0.0, HUGE, 10**5), (1.0, 3.0, 5)],
)
def test_vary_spacing_is_finite_monotone_with_exact_ends(lo: float, hi: float, n: int) -> None:
    from penps.cli.run import spaced

    v = spaced(lo, hi, n)
    assert len(v) == n and v[0] == lo and v[-1] == hi and np.isfinite(v).all()
    assert ((v[:-1] < v[1:]) if hi > lo else (v[:-1] > v[1:])).all()
    if np.isfinite(hi - lo):
        assert (v == np.linspace(lo, hi, n)).all()  # unchanged where linspace is finite


def test_cli_instance_errors(capsys) -> None:
    code, out, err = run(capsys, "run", DIV, "--steps", "5", "--instances", "2", "--vary",
                         "nope=1:2", "--csv", "-")  # fmt: skip
    assert code == 2 and "nope" in err and len(err.strip().splitlines()) == 1
    for argv, what in [
        (["--instances", "0"], "--instances"),
        (["--instances", "x"], "--instances"),
        (["--instances", str(10**13)], "memory"),
        (["--vary", "gain=1:2"], "--instances"),
        (["--instances", "2", "--vary", "gain=1"], "START:STOP"),
        (["--instances", "2", "--vary", "gain=a:2"], "START:STOP"),
        (["--instances", "2", "--vary", "gain=1:2", "--vary", "gain=2:3"], "twice"),
        (["--instances", "2", "--vary", "gain=1:2", "--set", "gain=1"], "gain"),
        (["--instances", "2", "--seed", str(2**64 - 1)], "2^64-1"),
    ]:
        code, out, err = run(capsys, "run", CTL, "--steps", "1", *argv)
        assert code == 2, (argv, err)
        assert what in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
        assert out == ""


DIV_PARAM = """
system D {
    param a0 = 1;
    membrane m parallel {
        var a = a0, out = 0;
        5 / a -> 1|out;
        a - 1 -> 1|a;
    }
}
"""


def test_cli_runtime_error_names_the_instance_and_keeps_the_others(capsys, tmp_path) -> None:
    path = tmp_path / "d.penps"
    path.write_text(DIV_PARAM)
    # instance i starts at a = 1 + i and divides by zero at step 2 + i (on the array engine,
    # which compiles nothing for this model of a fresh path)
    code, out, err = run(capsys, "run", str(path), "--steps", "3", "--instances", "4",
                         "--vary", "a0=1:4", "--csv", "-", "--engine", "array")  # fmt: skip
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 3, err
    for i, line in enumerate(lines[:2]):
        assert "d.penps:6:9: runtime error: division by zero" in line
        assert f"of instance {i} at step {2 + i}" in line
    assert lines[2] == "penps: 2 of 4 instances failed"
    rows = list(csv.reader(io.StringIO(out)))
    keys = [(int(r[0]), int(r[1])) for r in rows[1:]]
    assert keys == [(0, 0), (1, 0), (2, 0), (3, 0), (0, 1), (1, 1), (2, 1), (3, 1),
                    (1, 2), (2, 2), (3, 2), (2, 3), (3, 3)]  # fmt: skip


def test_cli_bench_instances_json(capsys, monkeypatch) -> None:
    import json

    from penps.cli import bench as cli
    from penps.cli import benchensemble

    measure = cli.ns_per_step  # the figures' budgets cut short: only the keys are tested
    monkeypatch.setattr(cli, "ns_per_step", lambda s, chunk, budget: measure(s, chunk, 0.01))
    monkeypatch.setattr(benchensemble, "SECONDS", 0.01)
    code, out, err = run(capsys, "bench", CTL, "--engine", "jit", "--instances", "64", "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["instances"] == 64 and r["threads"] >= 1
    assert r["batch_ns_per_instance_step"] > 0
    assert r["batch_over_single"] == pytest.approx(
        r["batch_ns_per_instance_step"] / r["single_ns_per_instance_step"]
    )
    assert r["batch_ns_per_instance_sample"] > 0  # the model has a host block
    assert "jit_ns_per_step" in r  # the keys of a plain bench stay
    code, out, err = run(capsys, "bench", DICE, "--engine", "array", "--instances", "3")
    assert code == 0, err
    assert "ns per instance-step (3 instances on" in out and "1 thread" in out
    assert "per instance-sample" not in out  # no host block


def test_the_simulators_loop_runs_ensemble_instances_as_its_controllers(pidmc) -> None:
    from penps_sim import circle, run_loop

    gains = [0.015, 0.025]
    ens = pidmc.compile(engine="jit", instances=2, params={"K": gains})

    def channels(controllers: list[Any]) -> Any:
        it = iter(controllers)
        return lambda: next(it)

    ref = circle(0.2)
    a = run_loop(ref, inner=channels([ens.instance(0), ens.instance(1)]))
    b = run_loop(ref, inner=channels([pidmc.compile(params={"K": k}) for k in gains]))
    assert a.ok and b.ok
    assert_bitwise(a.data, b.data, "the loops' records")
    assert (ens.steps == 4 * ref.n).all()  # each instance did its channel's samples


def test_cli_long_ensemble_run_shows_progress(capsys, tmp_path, monkeypatch) -> None:
    from penps import progress
    from penps.cli import run as cli

    monkeypatch.setattr(progress, "DELAY", 0.0)
    monkeypatch.setattr(progress, "EVERY_PLAIN", 0.0)
    monkeypatch.setattr(cli, "ENSEMBLE_CHUNK_VALUES", 3 * 3 * 10)  # 10 steps of 3 instances
    target = tmp_path / "t.csv"
    code, _, err = run(capsys, "run", DICE, "--steps", "50", "--instances", "3",
                       "--csv", str(target))  # fmt: skip
    assert code == 0
    assert [ln.split(" steps")[0] for ln in err.splitlines()] == [
        f"penps: {k}/50" for k in (10, 20, 30, 40, 50)
    ]
    assert len(target.read_text().splitlines()) == 1 + 3 * 51


def test_cli_interrupted_ensemble_keeps_the_original_csv(tmp_path) -> None:
    from test_faults import _spawn, interrupt_while_writing

    target = tmp_path / "trace.csv"
    target.write_text("precious\n")
    p = _spawn("run", DICE, "--steps", "10000000", "--instances", "4", "--csv", str(target),
               "--force")  # fmt: skip
    assert interrupt_while_writing(p, tmp_path) == f"penps: interrupted; {target} not written"
    assert target.read_text() == "precious\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["trace.csv"]
