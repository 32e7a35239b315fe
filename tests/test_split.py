"""The split step of a large model (penps.codegen.python._split_step) equals the interpreter.

A model of more than ``codegen.SPLIT_PROGRAMS`` programs gets its step as chunks of
functions. Here the thresholds are lowered, so that small models, which compile in
seconds, are split into chunks of two or three programs, and every derivation mode, the
checks, the draws and the host sample go through the split code.
"""

from __future__ import annotations

import numpy as np
import pytest
import test_engines as engines
from hypothesis import given, settings
from hypothesis import seed as seeded
from hypothesis import strategies as st
from runseed import RUN_SEED

from penps.codegen import python as codegen
from penps.engines.interp import PenpsRuntimeError
from penps.frontend.lower import lower
from penps.generate import tree_model
from penps.pipeline import load_text
from penps.runtime import System

#: every mode, a gate shared by programs, a division that fails, shares to parent and child,
#: a parameter, computed initial values, and a host sample that halts
MIXED = """
system Mixed {
    param k = 0.5;
    membrane skin {
        var x = 2 * k, y = 3, z = k - 0.5;
        enzyme e = 3;
        x / (y - 2) [e ->] 1|x + 1|w;
        k * y + 1 [e ->] 1|y;
        z + x -> 2|z + 1|u;
        membrane pick random {
            var u = 2 * k, w = 1 / k;
            u + 1 -> 1|u + 1|x;
            w * 2 -> 1|w;
            u - w -> 1|z;
        }
        membrane queue sequential {
            var a = 0, b = 0, c = 0;
            enzyme cap = 4;
            a + 1 [cap ->] 1|a;
            b + 1 [cap ->] 1|b + 1|y;
            c + 2 [cap ->] 1|c;
        }
        membrane tank one-parallel {
            var t = 0, p = 0, q = 0;
            enzyme open = 1e9;
            1 [open ->] 1|t;
            t [open ->] 1|p;
            t [open ->] 1|q;
        }
    }
    host {
        input z;
        output x, y;
        restore e;
        run until a > 2 max 4;
    }
}
"""


@pytest.fixture
def split_small(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(codegen, "SPLIT_PROGRAMS", 0)
    monkeypatch.setattr(codegen, "CHUNK_PROGRAMS", 3)


def test_chunks_keep_choosing_membranes_whole_and_cut_the_others() -> None:
    system = load_text(tree_model(130, per_membrane=40, random_every=2), "t.penps").ir
    parts = codegen.chunks(system, 25)
    assert [pi for chunk in parts for _, piece in chunk for pi in piece] == list(
        range(len(system.programs))
    )
    for chunk in parts:
        for m, piece in chunk:
            if m.mode == "random":
                assert list(piece) == list(m.programs)  # one draw: never divided
            else:
                assert len(piece) <= 25
        assert sum(len(piece) for _, piece in chunk) <= max(25, max(len(p) for _, p in chunk))


def test_a_model_above_the_threshold_is_split() -> None:
    small = load_text(tree_model(codegen.SPLIT_PROGRAMS), "s.penps").ir
    big = load_text(tree_model(codegen.SPLIT_PROGRAMS + 1), "b.penps").ir
    assert "def _produce0(" not in codegen.generate(small)
    text = codegen.generate(big)
    assert "def _produce0(" in text and "def _distribute0(" in text
    compile(text, "b.py", "exec")


def _samples(s: System, inputs: np.ndarray) -> list[tuple[object, ...]]:
    """Each sample's outputs, steps, halt and buffer, until the first error (its message)."""
    s.reset()
    out: list[tuple[object, ...]] = []
    for x in inputs:
        try:
            y = s.sample(x)
        except PenpsRuntimeError as e:
            return [*out, (str(e), s.buf.copy())]
        out.append((y.copy(), s.last_steps, s.halted, s.buf.copy(), s.ibuf.tolist()))
    return out


def test_every_mode_split_equals_the_interpreter(split_small: None) -> None:
    model = load_text(MIXED, "mixed.penps")
    text = codegen.generate(model.ir)
    assert "def _produce3(" in text  # a chunk per membrane, three programs each
    for seed in (0, 11):
        jit = model.compile("jit", seed=seed)
        ref = model.compile("interp", seed=seed)
        engines.assert_same_run(jit, ref, 40)
        inputs = np.random.default_rng(seed).normal(size=(12, 1))
        got, want = _samples(jit, inputs), _samples(ref, inputs)
        assert len(got) == len(want) == 12
        for a, b in zip(got, want, strict=True):
            assert [type(v) for v in a] == [type(v) for v in b]
            for u, v in zip(a, b, strict=True):
                if isinstance(u, np.ndarray):
                    engines.assert_bitwise(u, v, "outputs and buffers")
                else:
                    assert u == v


def test_split_initial_values_fail_as_the_interpreter_says(split_small: None) -> None:
    model = load_text(MIXED, "mixed.penps")
    assert "def _init1(" in codegen.generate(model.ir)
    jit = model.compile("jit")
    ref = model.compile("interp")
    engines.assert_bitwise(jit.initial, ref.initial, "initial values")
    messages = []
    for s in (jit, ref):
        with pytest.raises(PenpsRuntimeError) as info:
            s.params["k"] = 0.0  # w = 1 / k
        messages.append(str(info.value))
    assert messages[0] == messages[1] and "division by zero" in messages[0]


def test_a_failing_split_step_leaves_the_state_as_at_its_start(split_small: None) -> None:
    model = load_text(MIXED, "mixed.penps")
    jit = model.compile("jit", seed=1)
    ref = model.compile("interp", seed=1)
    for s in (jit, ref):
        s.state[s.names.index("y")] = 2.0  # x / (y - 2): division by zero at the next step
    engines.assert_same_run(jit, ref, 3)
    with pytest.raises(PenpsRuntimeError, match="division by zero"):
        jit.step()


@pytest.mark.slow
@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@seeded(RUN_SEED)
@settings(engines.PROPERTY, max_examples=3)
@given(model=engines.batches(), trial_seed=st.integers(0, 2**32))
def test_generated_models_split_equal_the_interpreter(
    model: object, trial_seed: int, ieee: bool
) -> None:
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(codegen, "SPLIT_PROGRAMS", 0)
        mp.setattr(codegen, "CHUNK_PROGRAMS", 3)
        engines._note_model(model, trial_seed)  # type: ignore[arg-type]
        irs = lower(model, "", "<test>")  # type: ignore[arg-type]
        jit = System(irs, "jit", seed=trial_seed, ieee=ieee)
        ref = System(irs, "interp", seed=trial_seed, ieee=ieee)
        rng = np.random.default_rng(trial_seed)
        for trial in range(6):
            jit.reset()
            ref.reset()
            start = engines.start_states(rng, jit.n_slots, trial)
            jit.state[:] = start
            ref.state[:] = start
            engines.assert_same_run(jit, ref, 8)
