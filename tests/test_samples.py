"""``System.samples(inputs)``: k host samples in one call of the compiled code, bit for
bit what k calls of ``System.sample`` do, in every engine (outputs, state, step counter),
up to and including a runtime error in the middle of the rows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from penps.engines.interp import PenpsRuntimeError
from penps.pipeline import load, load_text
from penps.runtime import System

ROOT = Path(__file__).resolve().parent.parent
MODELS = [
    ROOT / "models" / "pidmc.penps",  # run until ... max 4 per sample, restores
    ROOT / "tests" / "fixtures" / "tenncell" / "simple" / "fir.yaml",
    ROOT / "tests" / "fixtures" / "tenncell" / "local" / "composed_io.yaml",  # 5 steps each
]
ENGINES = ["interp", "jit", "array"]


def _rows(n_in: int, k: int = 300, seed: int = 7) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-2.0, 2.0, (k, n_in))


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("path", MODELS, ids=lambda p: p.name)
def test_samples_are_the_samples_one_by_one(path: Path, engine: str) -> None:
    model = load(path)
    assert model.ir.host is not None
    rows = _rows(len(model.ir.host.inputs))
    many, one = System(model.ir, engine), System(model.ir, engine)
    got = many.samples(rows)
    want = np.array([one.sample(r) for r in rows])
    assert got.shape == want.shape and got.tobytes() == want.tobytes()
    assert many.state.tobytes() == one.state.tobytes()
    assert many.steps == one.steps > 0
    assert np.array_equal(many.ibuf, one.ibuf)  # counters, generator, last sample's record


RANDOM = """system R {
    param k = 0.5;
    membrane m { var u, y = 1, z; u * k + y * 0.25 -> 1|y; u + z * 0.5 -> 1|z + 1|y; }
    host { input u; output y, z; }
}"""


@pytest.mark.parametrize("ieee", [False, True])
@pytest.mark.parametrize("engine", ENGINES)
def test_samples_of_a_random_membrane_draw_what_sample_draws(engine: str, ieee: bool) -> None:
    ir = load_text(RANDOM, "r.penps").ir
    rows = _rows(1, 500)
    many, one = System(ir, engine, seed=11, ieee=ieee), System(ir, engine, seed=11, ieee=ieee)
    many.params["k"] = one.params["k"] = 0.75
    got = many.samples(rows)
    want = np.array([one.sample(r) for r in rows])
    assert got.tobytes() == want.tobytes() and many.state.tobytes() == one.state.tobytes()
    assert np.array_equal(many.ibuf, one.ibuf)


FAILS = """system F {
    membrane m parallel { var u, y; 1 / u + y * 0.5 -> 1|y; }
    host { input u; output y; }
}"""


@pytest.mark.parametrize("engine", ENGINES)
def test_a_runtime_error_stops_the_rows_where_sample_stops(engine: str) -> None:
    ir = load_text(FAILS, "f.penps").ir
    rows = np.array([[1.0], [2.0], [4.0], [0.0], [8.0]])
    many, one = System(ir, engine), System(ir, engine)
    with pytest.raises(PenpsRuntimeError) as info:
        many.samples(rows)
    assert "division by zero" in str(info.value)
    for r in rows[:3]:
        one.sample(r)
    with pytest.raises(PenpsRuntimeError):
        one.sample(rows[3])
    assert many.state.tobytes() == one.state.tobytes() and many.steps == one.steps == 3
    assert np.array_equal(many.ibuf, one.ibuf)  # the error's program, step and kind
    assert many.error_message() == one.error_message()


def test_samples_wants_rows_of_the_inputs() -> None:
    s = System(load_text(FAILS, "f.penps").ir, "interp")
    with pytest.raises(ValueError, match=r"rows of 1 input\(s\) \(u\)"):
        s.samples(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="shape"):
        s.samples(np.zeros(3))
    assert s.samples(np.zeros((0, 1))).shape == (0, 1)


FIXED = """system Q {
    membrane m { var u, y = 1; u * 0.5 + y * 0.25 -> 1|y; }
    host { input u; output y; }
}"""


@pytest.mark.parametrize("engine", ["interp", "jit"])
def test_fixed_point_samples_check_each_rows_inputs(engine: str) -> None:
    # fixed:16.8 holds [-128, 128): row 3 does not fit, and fails as sample() fails on it
    rows = np.array([[0.3], [-1.7], [100.0], [200.0], [1.0]])
    model = load_text(FIXED)
    many = model.compile(engine=engine, number="fixed:16.8")
    one = model.compile(engine=engine, number="fixed:16.8")
    with pytest.raises(PenpsRuntimeError) as got:
        many.samples(rows)
    want = [one.sample(r) for r in rows[:3]]
    with pytest.raises(PenpsRuntimeError) as err:
        one.sample(rows[3])
    assert str(got.value) == str(err.value) and "does not fit" in str(got.value)
    assert many.state.tobytes() == one.state.tobytes() and many.steps == one.steps == 3
    assert np.array_equal(many.ibuf, one.ibuf)
    assert float(want[0][0]) != 0.0
