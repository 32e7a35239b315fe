"""The System API: buffers, named access, params, seeds, host samples, the kernel."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from astbuild import host_model, membrane, num, pavel_buiu, prog, system, var

from penps import ast
from penps.frontend.lower import lower
from penps.kernel import IB_HALTED, IB_LAST_STEPS, IB_STEPS, IBUF_LEN
from penps.runtime import System

ENGINES = ["interp", "jit"]


@pytest.fixture(scope="module")
def controller_ir():
    return lower(host_model(), "", "<test>")


@pytest.mark.parametrize("engine", ENGINES)
def test_layout_views_and_names(engine: str) -> None:
    s = System(lower(pavel_buiu(), "", "<t>"), engine)
    assert s.names[:3] == ("x_1_1", "x_2_1", "x_3_1")
    assert s.n_slots == 11
    assert s.x0_offset == 11 and s.param_offset == 22 and s.work_offset == 22
    assert s.buf.shape == (22 + 5 + 1,) and s.ibuf.shape == (IBUF_LEN,)
    assert s.buf.dtype == np.float64 and s.ibuf.dtype == np.uint64
    assert np.shares_memory(s.state, s.buf) and np.shares_memory(s.initial, s.buf)
    assert s["x_2_1"] == 3.0
    s["x_2_1"] = 7.5
    assert s.state[s.index("x_2_1")] == 7.5
    with pytest.raises(KeyError, match="no variable or enzyme `nope`"):
        s["nope"]
    s.reset()
    assert s["x_2_1"] == 3.0 and s.steps == 0


@pytest.mark.parametrize("engine", ENGINES)
def test_run_returns_trace_with_initial_row(engine: str) -> None:
    s = System(lower(pavel_buiu(), "", "<t>"), engine)
    trace = s.run(4)
    assert trace.shape == (5, 11)
    assert trace[0, 0] == 2.0
    np.testing.assert_array_equal(trace[-1], s.state)
    assert s.steps == 4 and int(s.ibuf[IB_STEPS]) == 4


@pytest.mark.parametrize("engine", ENGINES)
def test_params_change_at_run_time_without_recompiling(engine: str, controller_ir) -> None:
    s = System(controller_ir, engine)
    module = s.module
    assert s.params["gain"] == 2.5 and dict(s.params.as_dict()) == {"gain": 2.5, "lim": 3.0}
    assert s["K"] == 2.5  # initial value K = gain
    out1 = s.sample([1.0])
    s.params["gain"] = 4.0
    assert s.module is module
    assert s.initial[s.index("K")] == 4.0  # x0 follows the parameter at once
    s.reset()
    out2 = s.sample([1.0])
    assert out2[0] != out1[0]
    with pytest.raises(KeyError, match="no parameter `nope`"):
        s.params["nope"] = 1.0


def test_constructor_param_overrides(controller_ir) -> None:
    s = System(controller_ir, "interp", params={"gain": 10.0})
    assert s["K"] == 10.0


def test_sample_restores_writes_inputs_runs_until_and_reads_outputs(controller_ir) -> None:
    # the jit against the interpreter; the interpreter's own numbers are checked against a
    # trace computed by hand in test_hand_traces.py
    s = System(controller_ir, "jit")
    ref = System(controller_ir, "interp")
    for e in (0.1, -0.3, 0.0, 2.0, 0.05):
        out = s.sample([e])
        assert out.shape == (1,)
        r = ref.sample(np.array([e]))
        np.testing.assert_array_equal(out, r)
        assert s.last_steps == ref.last_steps >= 1
        assert s.halted == ref.halted
        assert s.last_steps <= 4
        if not s.halted:
            assert s.last_steps == 4
    with pytest.raises(ValueError, match="takes 1 input"):
        s.sample([1.0, 2.0])


@pytest.mark.parametrize("engine", ENGINES)
def test_sample_halts_on_condition(engine: str) -> None:
    # x counts 1, 2, 3, ...; run until x > 2.5 (max 10): halts after the 3rd step
    m = membrane("m", [var("x")], [prog(num(1.0), [(1, "x")])], mode=ast.PARALLEL)
    from astbuild import binop, name, sp

    host = ast.Host(
        sp(), outputs=(name("x"),), restore=(name("x"),), steps=10, until=binop(">", "x", num(2.5))
    )
    s = System(lower(system(m, host=host), "", "<t>"), engine)
    out = s.sample()
    assert out[0] == 3.0 and s.last_steps == 3 and s.halted
    assert int(s.ibuf[IB_LAST_STEPS]) == 3 and int(s.ibuf[IB_HALTED]) == 1
    out = s.sample()  # x restored to 0 first
    assert out[0] == 3.0 and s.last_steps == 3


@pytest.mark.parametrize("engine", ENGINES)
def test_seed_reproducible(engine: str) -> None:
    m = membrane(
        "m", [var(f"n{i}") for i in range(3)], [prog(num(1), [(1, f"n{i}")]) for i in range(3)]
    )
    irs = lower(system(m), "", "<t>")
    a = System(irs, engine, seed=5).run(20)
    b = System(irs, engine, seed=5).run(20)
    c = System(irs, engine, seed=6).run(20)
    np.testing.assert_array_equal(a, b)
    assert not (a == c).all()
    s = System(irs, engine, seed=6)
    s.reset(seed=5)
    np.testing.assert_array_equal(s.run(20), a)


@numba.njit(cache=False)
def _host_loop(sample_fn, buf, ibuf, n):
    inp = np.zeros(1)
    out = np.zeros(1)
    total = 0.0
    steps = 0
    for k in range(n):
        inp[0] = 0.001 * (k % 7)
        r = sample_fn(buf, ibuf, inp, out)
        if r < 0:
            return -1.0, steps
        steps += r
        total += out[0]
    return total, steps


def test_kernel_callable_from_a_users_njit_loop(controller_ir) -> None:
    s = System(controller_ir, "jit")
    kern = s.kernel
    total, steps = _host_loop(kern.sample, kern.buf, kern.ibuf, 1000)
    assert steps >= 1000 and np.isfinite(total)
    # the same 1000 samples through the Python API give the same result
    s2 = System(controller_ir, "jit")
    ref = 0.0
    for k in range(1000):
        ref += s2.sample([0.001 * (k % 7)])[0]
    assert total == ref
    np.testing.assert_array_equal(s.state, s2.state)


def test_kernel_step_and_init_from_njit() -> None:
    s = System(lower(pavel_buiu(), "", "<t>"), "jit")

    @numba.njit
    def drive(step_fn, init_fn, buf, ibuf):
        if init_fn(buf) != 0:
            return -1
        return step_fn(buf, ibuf, 100)

    k = s.kernel
    assert drive(k.step, k.init, k.buf, k.ibuf) == 0
    assert s.steps == 100
    ref = System(lower(pavel_buiu(), "", "<t>"), "interp")
    ref.step(100)
    np.testing.assert_array_equal(s.state, ref.state)


def test_unknown_engine() -> None:
    with pytest.raises(ValueError, match="unknown engine"):
        System(lower(pavel_buiu(), "", "<t>"), "gpu")


def _failing_system(engine: str) -> System:
    """sqrt(x) -> out with x = -4: the first step fails."""
    from penps.pipeline import load_text

    text = (
        "system Bad {\n    membrane m {\n        var x = -4, out = 0;\n"
        "        sqrt(x) -> 1|out;\n    }\n}\n"
    )
    return System(load_text(text, "bad.penps").ir, engine)


def test_check_error_after_a_kernel_call() -> None:
    from penps.engines.interp import PenpsRuntimeError

    s = _failing_system("jit")
    assert not s.failed and s.error_message() is None
    s.check_error()  # nothing recorded: no exception
    k = s.kernel
    assert k.step(k.buf, k.ibuf, 3) == 1  # the kernel only returns a code
    assert s.failed
    with pytest.raises(PenpsRuntimeError) as info:
        s.check_error()
    text = str(info.value)
    assert text.startswith("bad.penps:4:9: runtime error:") and "sqrt" in text
    assert "x=-4.0" in text and "at step 1" in text
    assert s.error_message() == text
    s.reset()
    assert not s.failed and s.error_message() is None
