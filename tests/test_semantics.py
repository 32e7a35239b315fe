"""Property tests of the ENPS step semantics, on the reference interpreter.

Models are built as ASTs directly (tests/astbuild.py), lowered, and run with the
interpreter engine: these tests pin down the meaning that the compiled engine is then
checked against in test_engines.py.
"""

from __future__ import annotations

import math
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from astbuild import add, enz, membrane, mul, num, pavel_buiu, prog, system, var
from hypothesis import given, settings
from hypothesis import strategies as st

from penps import ast
from penps.frontend.lower import lower
from penps.runtime import System

values = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False, allow_subnormal=False)
positive = st.floats(min_value=0.1, max_value=10.0)


def interp(s: ast.System, seed: int = 0) -> System:
    return System(lower(s, "", "<test>"), engine="interp", seed=seed)


# ---------------------------------------------------------------- the worked example


SHIPPED_PB = Path(__file__).resolve().parent.parent / "models" / "examples" / "pavel_buiu.penps"


@pytest.mark.parametrize("source", ["ast", "shipped", "shipped-jit"])
def test_pavel_buiu_trace_matches_enps_md(source: str) -> None:
    if source == "ast":
        sysm = interp(pavel_buiu())
    else:
        import penps

        engine = "jit" if source.endswith("jit") else "interp"
        sysm = penps.load(SHIPPED_PB).compile(engine=engine)
    trace = sysm.run(2)
    names = ["x_1_1", "x_2_1", "x_3_1", "x_1_2", "x_2_2", "x_1_3", "x_2_3", "x_3_3"]
    F = Fraction
    expected = [
        [2, 3, 4, 3, 2, 2, 4, 1],
        [0, 9, F(7, 3), 14, F(5, 3), F(7, 3), F(7, 3), F(7, 3)],
        [F(28, 9), F(178, 9), 3, F(170, 9), F(47, 9), F(7, 3), F(7, 3), F(7, 3)],
    ]
    for k, row in enumerate(expected):
        for n, want in zip(names, row, strict=True):
            got = trace[k, sysm.index(n)]
            assert got == pytest.approx(float(want), rel=1e-12, abs=1e-12), (k, n)
    for e, want in (("e_1_1", 4), ("e_2_1", 1), ("e_1_2", 5)):
        assert (trace[:, sysm.index(e)] == want).all()


# ---------------------------------------------------------------- enzymes


@given(e=values, a=values, b=values, c=values)
def test_enzymatic_program_fires_iff_enzyme_exceeds_min_of_reads(
    e: float, a: float, b: float, c: float
) -> None:
    s = system(
        membrane(
            "m",
            [enz("e", e), var("a", a), var("b", b), var("c", c)],
            [prog(add("a", "b"), [(1, "c")], "e")],
        )
    )
    sysm = interp(s)
    sysm.step()
    if e > min(a, b):
        assert (sysm["a"], sysm["b"], sysm["c"]) == (0.0, 0.0, c + (a + b))
    else:
        assert (sysm["a"], sysm["b"], sysm["c"]) == (a, b, c)
    assert sysm["e"] == e  # a gate-only enzyme is never consumed


@given(e=values, c=values)
def test_enzymatic_program_reading_nothing_always_fires(e: float, c: float) -> None:
    s = system(membrane("m", [enz("e", e), var("c", c)], [prog(num(2), [(1, "c")], "e")]))
    sysm = interp(s)
    sysm.step()
    assert sysm["c"] == c + 2.0
    assert sysm["e"] == e


@given(e=values, a=values)
def test_enzyme_read_by_production_is_consumed(e: float, a: float) -> None:
    # an enzyme that F also reads is a value like any other: consumed when applied
    s = system(
        membrane("m", [enz("e", e), var("a", a), var("c")], [prog(add("a", "e"), [(1, "c")], "e")])
    )
    sysm = interp(s)
    sysm.step()
    fired = e > min(a, e)
    assert sysm["e"] == (0.0 if fired else e)


@given(a=values)
def test_plain_program_in_enzymatic_membrane_always_fires(a: float) -> None:
    s = system(membrane("m", [enz("e", -1e9), var("a", a), var("c")], [prog("a", [(1, "c")])]))
    sysm = interp(s)
    sysm.step()
    assert (sysm["a"], sysm["c"]) == (0.0, a)


# ---------------------------------------------------------------- consume and distribute


@given(x=values, y=values)
def test_consumed_once_and_targeted_ends_with_new_share_only(x: float, y: float) -> None:
    # x is read by two programs (consumed once) and receives a share from the second
    s = system(
        membrane(
            "m",
            [var("x", x), var("y", y)],
            [prog("x", [(1, "y")]), prog(mul(2, "x"), [(1, "x"), (1, "y")])],
            mode=ast.PARALLEL,
        )
    )
    sysm = interp(s)
    sysm.step()
    assert sysm["x"] == 0.0 + 0.5 * (2 * x)
    assert sysm["y"] == (y + 1.0 * x) + 0.5 * (2 * x)


@given(y=values, z=values)
def test_never_consumed_variable_accumulates(y: float, z: float) -> None:
    s = system(
        membrane(
            "m",
            [var("a", 3), var("y", y), var("z", z)],
            [prog("a", [(1, "y"), (1, "z")])],
            mode=ast.PARALLEL,
        )
    )
    sysm = interp(s)
    sysm.step()
    assert sysm["y"] == y + 0.5 * 3
    assert sysm["z"] == z + 0.5 * 3


@given(
    a=values,
    coefs=st.lists(st.floats(min_value=0.01, max_value=50.0), min_size=1, max_size=6),
)
def test_repartition_shares_add_up_to_the_production_value(a: float, coefs: list[float]) -> None:
    targets = [f"t{i}" for i in range(len(coefs))]
    s = system(
        membrane(
            "m",
            [var("a", a)] + [var(t) for t in targets],
            [prog(mul(3, "a"), list(zip(coefs, targets, strict=True)))],
            mode=ast.PARALLEL,
        )
    )
    sysm = interp(s)
    sysm.step()
    shares = [sysm[t] for t in targets]
    assert math.fsum(shares) == pytest.approx(3 * a, rel=1e-12, abs=1e-12)
    total = sum(coefs)
    for c, v in zip(coefs, shares, strict=True):
        assert v == pytest.approx(c / total * 3 * a, rel=1e-12, abs=1e-12)


def test_same_target_twice_receives_both_shares() -> None:
    s = system(
        membrane("m", [var("a", 6), var("t")], [prog("a", [(1, "t"), (2, "t")])], mode=ast.PARALLEL)
    )
    sysm = interp(s)
    sysm.step()
    assert sysm["t"] == pytest.approx(6.0)


@given(x=values)
def test_variable_read_by_several_programs_gives_each_the_same_value(x: float) -> None:
    s = system(
        membrane(
            "m",
            [var("x", x), var("y"), var("z"), var("w")],
            [prog("x", [(1, "y")]), prog(mul(2, "x"), [(1, "z")]), prog(add("x", 1), [(1, "w")])],
            mode=ast.PARALLEL,
        )
    )
    sysm = interp(s)
    sysm.step()
    assert (sysm["y"], sysm["z"], sysm["w"]) == (x, 2 * x, x + 1)
    assert sysm["x"] == 0.0


@settings(max_examples=60)
@given(
    init=st.lists(values, min_size=5, max_size=5),
    order=st.permutations(range(4)),
)
def test_program_order_within_a_step_does_not_matter(init: list[float], order: list[int]) -> None:
    names = ["e", "a", "b", "c", "d"]
    programs = [
        prog(add("a", "b"), [(1, "c"), (2, "d")], "e"),
        prog(mul("b", 2), [(1, "a"), (1, "c")], "e"),
        prog(add("c", "d"), [(3, "a")]),
        prog(num(1.5), [(1, "b"), (1, "d")], "e"),
    ]

    def build(progs: list[ast.Program]) -> System:
        decls = [enz("e", init[0])] + [var(n, v) for n, v in zip(names[1:], init[1:], strict=True)]
        return interp(system(membrane("m", decls, progs)))

    ref = build(programs).run(3)
    other = build([programs[i] for i in order]).run(3)
    # the same additions in another order may round differently: 1e-12 relative
    np.testing.assert_allclose(other, ref, rtol=1e-12, atol=1e-9)


# ---------------------------------------------------------------- random mode


def _counters(k: int, mode: str = ast.RANDOM) -> ast.System:
    return system(
        membrane(
            "m",
            [var(f"n{i}") for i in range(k)],
            [prog(num(1), [(1, f"n{i}")]) for i in range(k)],
            mode=mode,
        )
    )


@given(seed=st.integers(min_value=0, max_value=2**64 - 1))
@settings(max_examples=20)
def test_random_mode_is_reproducible_for_a_seed(seed: int) -> None:
    a = interp(_counters(4), seed).run(30)
    b = interp(_counters(4), seed).run(30)
    assert (a == b).all()
    # exactly one program per step
    assert (np.diff(a.sum(axis=1)) == 1.0).all()


def test_random_mode_differs_between_seeds() -> None:
    a = interp(_counters(4), 1).run(40)
    b = interp(_counters(4), 2).run(40)
    assert not (a == b).all()


def test_random_mode_is_uniform_chi_square() -> None:
    k, n = 5, 20000
    sysm = interp(_counters(k), seed=12345)
    sysm.step(n)
    counts = np.array([sysm[f"n{i}"] for i in range(k)])
    assert counts.sum() == n
    expected = n / k
    chi2 = float(((counts - expected) ** 2 / expected).sum())
    assert chi2 < 18.47  # chi-square, 4 degrees of freedom, p = 0.001


def test_parallel_mode_applies_every_program() -> None:
    sysm = interp(_counters(3, ast.PARALLEL))
    sysm.step(5)
    assert [sysm[f"n{i}"] for i in range(3)] == [5.0, 5.0, 5.0]


def test_rng_draws_one_per_random_membrane_in_preorder() -> None:
    # two random membranes: the skin draws first, then the child, from one generator
    from penps.kernel import draw_index

    child = membrane(
        "c", [var("q0"), var("q1"), var("q2")], [prog(num(1), [(1, f"q{i}")]) for i in range(3)]
    )
    skin = membrane(
        "s", [var("p0"), var("p1")], [prog(num(1), [(1, f"p{i}")]) for i in range(2)], [child]
    )
    sysm = interp(system(skin), seed=99)
    state = 99
    for _ in range(10):
        state, i = draw_index(state, 2)
        state, j = draw_index(state, 3)
        before_p = [sysm[f"p{t}"] for t in range(2)]
        before_q = [sysm[f"q{t}"] for t in range(3)]
        sysm.step()
        assert sysm[f"p{i}"] == before_p[i] + 1
        assert sysm[f"q{j}"] == before_q[j] + 1
