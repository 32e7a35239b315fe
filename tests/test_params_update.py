"""Changing a compiled system's parameters: ``System.params.update`` (docs/api.md), checked
once, written at once, the initial values recomputed once."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

import penps

PIDMC = Path(__file__).parent.parent / "models" / "pidmc.penps"


@pytest.fixture(scope="module")
def model():  # type: ignore[no-untyped-def]
    return penps.load(PIDMC)


@pytest.mark.parametrize("engine", ["interp", "array"])
def test_update_sets_several_and_the_initial_values_follow(model, engine: str) -> None:
    s = model.compile(engine=engine)
    one = model.compile(engine=engine)
    s.params.update({"w1_0": 0.5, "K": 0.03})
    one.params["w1_0"] = 0.5
    one.params["K"] = 0.03
    assert s.params["w1_0"] == 0.5 and s.params["K"] == 0.03
    assert s.initial[s.index("w_1")] == 0.5  # x0 = w1_0, recomputed at once
    np.testing.assert_array_equal(s.buf, one.buf)
    s.reset()
    one.reset()
    inputs = [0.3, 0.1, -0.05]
    np.testing.assert_array_equal(s.sample(inputs), one.sample(inputs))


@pytest.mark.parametrize(
    ("values", "error", "words"),
    [
        ({"K": 0.05, "nope": 1.0}, KeyError, "no parameter `nope` (parameters: K, zeta1"),
        ({"K": 0.05, "zeta1": math.nan}, ValueError, "parameter `zeta1`: nan is not a finite"),
        ({"K": 0.05, "zeta1": math.inf}, ValueError, "parameter `zeta1`: inf is not a finite"),
        ({"K": 0.05, "zeta1": "fast"}, ValueError, "parameter `zeta1`: 'fast' is not a finite"),
    ],
)
def test_a_bad_name_or_value_changes_nothing(model, values, error, words: str) -> None:
    s = model.compile(engine="interp")
    before = s.buf.copy()
    with pytest.raises(error) as info:
        s.params.update(values)
    assert words in str(info.value) and "\n" not in str(info.value)
    np.testing.assert_array_equal(s.buf, before)  # K was not written either
    with pytest.raises(ValueError, match="not a finite number"):
        s.params["K"] = math.inf  # one at a time: the same check
    np.testing.assert_array_equal(s.buf, before)
