"""The array engine (:mod:`penps.engines.tape`) against the reference interpreter.

(The shipped models are in test_engines.) Its kernels are compiled once for every model,
so unlike the jit tests these can draw many model structures: every one must give the
interpreter's trace bit for bit, its workspace and counters, and the same runtime error
(step, program, kind, message).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_engines import assert_same_run, host_models, models

import penps
from penps.engines import tape
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.lower import lower
from penps.functions import FUNCTIONS
from penps.generate import tree_model
from penps.pipeline import load_text
from penps.runtime import System

#: no per-model compile, so many structures are cheap; PENPS_FUZZ_EXAMPLES=500 explores more
MANY = settings(
    max_examples=int(os.environ.get("PENPS_FUZZ_EXAMPLES", "30")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


def same_samples(a: System, b: System, inputs: np.ndarray) -> None:
    """One sample on both systems: the same outputs, state and counters, or the same error."""
    try:
        out_a = a.sample(inputs)
    except PenpsRuntimeError as e:
        with pytest.raises(PenpsRuntimeError) as info:
            b.sample(inputs)
        assert str(info.value) == str(e)
        np.testing.assert_array_equal(a.state, b.state)
        raise
    out_b = b.sample(inputs)
    np.testing.assert_array_equal(out_a, out_b)
    np.testing.assert_array_equal(a.state, b.state)
    assert (a.last_steps, a.halted, a.steps) == (b.last_steps, b.halted, b.steps)


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@MANY
@given(model=models(), seed=st.integers(0, 2**32))
def test_generated_models(model: penps.ast.System, seed: int, ieee: bool) -> None:
    irs = lower(model, "", "<test>")
    arr = System(irs, "array", seed=seed, ieee=ieee)
    ref = System(irs, "interp", seed=seed, ieee=ieee)
    rng = np.random.default_rng(seed)
    for trial in range(4):
        arr.reset()
        ref.reset()
        start = rng.normal(scale=[1.0, 10.0, 0.1, 1.0][trial], size=arr.n_slots)
        if trial == 3:
            start = np.round(start)  # zeros and integers reach the domain edges
        arr.state[:] = start
        ref.state[:] = start
        assert_same_run(arr, ref, 8)


@MANY
@given(model=host_models(), seed=st.integers(0, 2**32))
def test_generated_host_samples(model: penps.ast.System, seed: int) -> None:
    irs = lower(model, "", "<test>")
    assert irs.host is not None
    arr = System(irs, "array", seed=seed)
    ref = System(irs, "interp", seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        arr.reset()
        ref.reset()
        start = rng.normal(size=arr.n_slots)
        arr.state[:] = start
        ref.state[:] = start
        try:
            for _ in range(5):
                same_samples(arr, ref, rng.normal(size=len(irs.host.inputs)))
        except PenpsRuntimeError:
            pass
        np.testing.assert_array_equal(arr.workspace, ref.workspace)


#: a one-parallel membrane whose programs read one or two slots, overlapping on either: a
#: taken program must claim every slot it reads (x and y), not only its first; each
#: program counts its applications
ONE_PARALLEL = """system Claims {
    membrane m one-parallel {
        var x = 1, y = 1, z = 1, nxy = 0, nx = 0, ny = 0, nyz = 0;
        enzyme open = 1e9;
        0 * (x + y) + 1 [open ->] 1|nxy;
        0 * x + 1 [open ->] 1|nx;
        0 * y + 1 [open ->] 1|ny;
        0 * (y + z) + 1 [open ->] 1|nyz;
    }
}"""


@pytest.mark.parametrize("engine", ["array", "jit"])
def test_one_parallel_program_claims_every_slot_it_reads(engine: str) -> None:
    model = load_text(ONE_PARALLEL, "claims.penps")
    for seed in (0, 1, 2):
        assert_same_run(model.compile(engine, seed=seed), model.compile("interp", seed=seed), 30)
    s = model.compile(engine, seed=3)
    for _ in range(200):
        before = s.values()
        s.step()
        n = {k: s[k] - before[k] for k in ("nxy", "nx", "ny", "nyz")}
        # x + y excludes x, y and y + z; y excludes y + z; the sets are maximal
        assert n["nxy"] + n["nx"] <= 1 and n["nxy"] + n["ny"] + n["nyz"] <= 1, n
        assert n["nxy"] + n["nx"] == 1 and n["nxy"] + n["ny"] + n["nyz"] == 1, n


def test_a_thousand_program_tree() -> None:
    model = load_text(tree_model(1000), "tree.penps")
    assert len(model.ir.programs) == 1000
    for seed in (1, 2):
        assert_same_run(model.compile("array", seed=seed), model.compile("interp", seed=seed), 6)


def test_ten_thousand_program_tree() -> None:
    model = load_text(tree_model(10_000), "tree.penps")
    assert len(model.ir.programs) == 10_000
    assert_same_run(model.compile("array", seed=5), model.compile("interp", seed=5), 2)


def test_every_function_of_the_table() -> None:
    # each one-argument function is in the kernel's dispatch and gives the interpreter's value
    one = {n for n, f in FUNCTIONS.items() if f.min_args == 1 and f.max_args == 1}
    assert one == set(tape.FUNCTION_CODES)
    values = [-2.5, -1.0, -0.5, -0.0, 0.0, 0.5, 1.0, 3.0, 1e300, -math.inf, math.nan]
    for name in sorted(one):
        for ieee in (False, True):
            text = f"system F {{ param a = 0; membrane m {{ var x; {name}(x + a) -> 1|x; }} }}"
            model = load_text(text, "f.penps")
            arr, ref = model.compile("array", ieee=ieee), model.compile("interp", ieee=ieee)
            for v in values:
                arr.reset()
                ref.reset()
                arr["x"] = ref["x"] = v
                assert_same_run(arr, ref, 1)


def test_runtime_errors_name_the_same_program_and_step() -> None:
    text = """system E {
        membrane m {
            var x = 3, y = 1, z = 0;
            enzyme e = 10;
            x - 1 [e ->] 1|x;
            y / x [e ->] 1|y + 1|z;
            sqrt(z - 5) [e ->] 1|z;
        }
    }"""
    model = load_text(text, "e.penps")
    arr, ref = model.compile("array"), model.compile("interp")
    with pytest.raises(PenpsRuntimeError) as a:
        arr.run(10)
    with pytest.raises(PenpsRuntimeError) as b:
        ref.run(10)
    assert str(a.value) == str(b.value)
    assert "e.penps:7" in str(a.value) and a.value.step == 1
    np.testing.assert_array_equal(arr.state, ref.state)
    assert arr.steps == ref.steps


def test_the_tape_sits_after_the_contract_part() -> None:
    model = load_text(tree_model(50), "t.penps")
    arr = model.compile("array")
    lay = arr.layout
    assert arr.buf.shape[0] > lay.buf_len
    assert int(arr.buf[-1]) == lay.buf_len
    assert arr.workspace.shape[0] == lay.n_programs + 1
    before = arr.buf[lay.buf_len :].copy()
    arr.run(3)
    arr.reset()
    # reset clears the contract part only; the tape's tables are untouched
    head = tape.HEADER + 3 * len(model.ir.membranes) + 4 * len(model.ir.programs)
    np.testing.assert_array_equal(arr.buf[lay.buf_len : lay.buf_len + head], before[:head])


def test_a_simulator_host_loop_runs_the_array_engine() -> None:
    # the kernel contract's sample, as the simulator's jitted host loops call it
    from penps_sim.control.kernels import first_class

    model = penps.load(str(Path(__file__).parent.parent / "models" / "pidmc.penps"))
    arr, ref = model.compile("array"), model.compile("interp")
    sample = first_class(arr.kernel.sample)

    @numba.njit
    def loop(sample, buf, ibuf, inputs, outputs):  # type: ignore[no-untyped-def]
        for k in range(inputs.shape[0]):
            if sample(buf, ibuf, inputs[k], outputs[k]) < 0:
                return -1
        return 0

    inputs = np.random.default_rng(3).normal(scale=0.2, size=(200, 3))
    outputs = np.zeros((200, 1))
    assert loop(sample, arr.buf, arr.ibuf, inputs, outputs) == 0
    expected = np.array([ref.sample(x) for x in inputs])
    np.testing.assert_array_equal(outputs, expected)


def test_a_runtime_error_is_explained_without_rerunning_the_step() -> None:
    # the message comes from evaluating the failing program alone: a step of a model of
    # 10^5 programs takes seconds in the interpreter
    text = tree_model(400).replace("0.03*x3_1 - 0.02*x3_4 + 1", "0.03*x3_1 / (x3_4 - x3_4) + 1", 1)
    model = load_text(text, "t.penps")
    arr, ref = model.compile("array"), model.compile("interp")

    def whole_step(*args: object) -> int:
        raise AssertionError("the interpreter re-ran the whole step")

    arr._interp.step = whole_step  # type: ignore[method-assign]
    with pytest.raises(PenpsRuntimeError) as a:
        arr.run(5)
    with pytest.raises(PenpsRuntimeError) as b:
        ref.run(5)
    assert str(a.value) == str(b.value)
    assert "division by zero" in str(a.value) and "t.penps:" in str(a.value)
    np.testing.assert_array_equal(arr.state, ref.state)
