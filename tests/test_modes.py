"""Derivation modes: the choices are what docs/semantics.md says, drawn as it says.

- uniformity: chi-square tests at a fixed seed and a fixed number of steps (the budget),
  against the 0.1% critical value, so a biased choice fails and the test is repeatable;
- one-parallel: every applied set is conflict-free and maximal (hypothesis);
- the compiled engine equals the interpreter on models with every mode (hypothesis);
- `all` written out equals the default, trace for trace;
- the example models show the difference their headers explain.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_engines import assert_same_run, models

import penps
from penps import ast, ir
from penps.engines.interp import Interpreter, draw_index, shuffle
from penps.frontend.lower import lower
from penps.runtime import System

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "models" / "examples"

#: chi-square critical values at p = 0.001, by degrees of freedom
CHI2_999 = {1: 10.828, 2: 13.816, 3: 16.266, 5: 20.515}


def chi_square(observed: list[int], expected: list[float]) -> float:
    return sum((o - e) ** 2 / e for o, e in zip(observed, expected, strict=True))


def with_mode(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new)


# ---------------------------------------------------------------- uniformity

COUNTERS = """system S {
    membrane m sequential {
        var c0, c1, c2, c3;
        enzyme on = 1e9, off = 0;
        c0 + 1 [on ->] 1|c0;
        c1 + 1 [off ->] 1|c1;   # never active: off = 0 is not above c1 >= 0
        c2 + 1 [on ->] 1|c2;
        c3 + 1 [on ->] 1|c3;
    }
}
"""


def test_sequential_draws_uniformly_among_the_active_programs() -> None:
    s = penps.load_text(COUNTERS).compile(engine="jit", seed=12345)
    steps = 6000
    s.step(steps)
    c = [int(s[f"c{i}"]) for i in range(4)]
    assert c[1] == 0  # an inactive program is never drawn
    assert sum(c) == steps  # exactly one program per step
    active = [c[0], c[2], c[3]]
    assert chi_square(active, [steps / 3] * 3) < CHI2_999[2], active


def test_sequential_with_no_active_program_applies_none_but_draws() -> None:
    text = with_mode(COUNTERS, "on = 1e9", "on = 0")
    s = penps.load_text(text).compile(engine="interp", seed=5)
    s.step(10)
    assert all(s[f"c{i}"] == 0.0 for i in range(4))
    state = 5
    for _ in range(10):  # one draw per step, as for any sequential membrane
        state, _k = draw_index(state, 1)
    assert int(s.ibuf[0]) == state


def test_the_shuffle_is_uniform_over_permutations() -> None:
    counts: dict[tuple[int, ...], int] = {}
    state = 2024
    n = 6000
    for _ in range(n):
        state, order = shuffle(state, 3)
        counts[tuple(order)] = counts.get(tuple(order), 0) + 1
    assert len(counts) == 6
    assert chi_square(list(counts.values()), [n / 6] * 6) < CHI2_999[5], counts


CLIQUE = """system S {
    membrane m one-parallel {
        var s = 1, c0, c1, c2;
        enzyme on = 1e9;
        s + c0 + 1 [on ->] 1|c0 + 1|s;   # all three read s: one applies per step
        s + c1 + 1 [on ->] 1|c1 + 1|s;
        s + c2 + 1 [on ->] 1|c2 + 1|s;
    }
}
"""


@pytest.mark.parametrize("engine", ["jit", "array", "interp"])
def test_one_parallel_on_a_clique_picks_one_uniformly(engine: str) -> None:
    # the engine's own choice, read from its state: the program that applied is the one
    # whose counter c<k> changed (it becomes (s + c<k> + 1) / 2, the others keep theirs);
    # the interpreter's choice on the same seed is the same program
    sysm = penps.load_text(CLIQUE).compile(engine=engine, seed=99)
    interp = Interpreter(sysm.ir)
    counts = [0, 0, 0]
    x = sysm.state.tolist()
    rng = 99
    steps = 3000
    c = [sysm.names.index(f"c{i}") for i in range(3)]
    for k in range(steps):
        before = sysm.state.copy()
        sysm.step()
        applied = [i for i in range(3) if sysm.state[c[i]] != before[c[i]]]
        assert len(applied) == 1, (k, applied)
        counts[applied[0]] += 1
        x, rng, produced = interp.step_values(x, [], rng, k + 1)
        assert [i for i, v in enumerate(produced) if v is not None] == applied, k
    assert chi_square(counts, [steps / 3] * 3) < CHI2_999[2], counts


PATH = """system S {
    membrane m one-parallel {
        var x = 1, y = 1, n0, n1, n2;
        enzyme on = 1e9;
        n0 + 1 + 0*x [on ->] 1|n0;        # reads x (and counts)
        n1 + 1 + 0*x*y [on ->] 1|n1;      # reads x and y: conflicts with both others
        n2 + 1 + 0*y [on ->] 1|n2;        # reads y
    }
}
"""


def test_one_parallel_draws_the_greedy_distribution_the_docs_state() -> None:
    # {middle} when the shuffle puts it first (1/3), else {first, last} (2/3)
    sysm = penps.load_text(PATH).compile(engine="jit", seed=7)
    steps = 6000
    sysm.step(steps)
    middle, outer = int(sysm["n1"]), int(sysm["n0"])
    assert sysm["n0"] == sysm["n2"]  # the outer two always apply together
    assert middle + outer == steps  # and one of the two sets applies each step
    assert chi_square([middle, outer], [steps / 3, 2 * steps / 3]) < CHI2_999[1]


# ---------------------------------------------------------------- one-parallel sets


@st.composite
def mode_models(
    draw: st.DrawFn, modes: tuple[str, ...] = ast.ENZYMATIC_MODES, libm: bool = True
) -> ast.System:
    """test_engines' random models, each enzymatic membrane given a mode drawn from ``modes``."""
    base = draw(models(libm))

    def redo(m: ast.Membrane) -> ast.Membrane:
        enzymatic = any(d.kind == ast.ENZYME for d in m.decls)
        mode = draw(st.sampled_from(modes)) if enzymatic else m.mode
        return dataclasses.replace(m, mode=mode, children=tuple(redo(c) for c in m.children))

    return dataclasses.replace(base, skin=redo(base.skin))


def _active(interp: Interpreter, x: list[float]) -> list[bool]:
    return [interp._gate_open(p, x) for p in interp.system.programs]


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(model=mode_models(modes=(ast.ONE_PARALLEL,)), seed=st.integers(0, 2**64 - 1))
def test_one_parallel_sets_are_conflict_free_and_maximal(model: ast.System, seed: int) -> None:
    irs = lower(model, "", "<test>")
    interp = Interpreter(irs, ieee=True)
    rng = np.random.default_rng(seed % 2**32)
    x = rng.normal(size=len(irs.slots)).tolist()
    state = seed
    for k in range(10):
        active = _active(interp, x)
        x_new, state, produced = interp.step_values(x, [], state, k + 1)
        for m in irs.membranes:
            if m.mode != ir.ONE_PARALLEL:
                continue
            applied = [p for p in m.programs if produced[p] is not None]
            assert all(active[p] for p in applied)
            reads = {p: set(irs.programs[p].reads) for p in m.programs}
            for i, p in enumerate(applied):  # conflict-free
                for q in applied[i + 1 :]:
                    assert not reads[p] & reads[q], (p, q)
            for p in m.programs:  # maximal
                if active[p] and p not in applied:
                    assert any(reads[p] & reads[q] for q in applied), p
        x = x_new


# ---------------------------------------------------------------- engines


ENGINE_SETTINGS = settings(
    max_examples=5,
    derandomize=True,  # few structures (each is a numba compile), many start states
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@ENGINE_SETTINGS
@given(model=mode_models(), seed=st.integers(0, 2**32))
def test_jit_equals_interp_in_every_mode(model: ast.System, seed: int) -> None:
    irs = lower(model, "", "<test>")
    engines = [System(irs, e, seed=seed, ieee=True) for e in ("jit", "interp")]
    starts = np.random.default_rng(seed).normal(size=(8, len(irs.slots)))
    for trial, start in enumerate(starts):
        for s in engines:
            s.reset()
            s.state[:] = start * (10.0 if trial % 2 else 1.0)
        assert_same_run(*engines, 12)


@pytest.mark.parametrize("engine", ["jit", "array"])
@pytest.mark.parametrize("name", ["sequential.penps", "one_parallel.penps"])
def test_mode_examples_engines_equal_interp_over_seeds(name: str, engine: str) -> None:
    model = penps.load(EXAMPLES / name)
    for seed in (0, 1, 2**63 + 5):
        assert_same_run(
            model.compile(engine=engine, seed=seed), model.compile(engine="interp", seed=seed), 40
        )


ARRAY_SETTINGS = settings(
    max_examples=40,  # the array engine compiles nothing per model: many structures
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)


@pytest.mark.parametrize("ieee", [False, True], ids=["checked", "ieee"])
@ARRAY_SETTINGS
@given(model=mode_models(), seed=st.integers(0, 2**64 - 1))
def test_array_equals_interp_in_every_mode(model: ast.System, seed: int, ieee: bool) -> None:
    # checked: the first fault (step, program, kind, message) is the same, and so is the state
    irs = lower(model, "", "<test>")
    engines = [System(irs, e, seed=seed, ieee=ieee) for e in ("array", "interp")]
    starts = np.random.default_rng(seed % 2**32).normal(size=(6, len(irs.slots)))
    for trial, start in enumerate(starts):
        for s in engines:
            s.reset()
            s.state[:] = np.round(start) if trial == 5 else start * (10.0 if trial % 2 else 1.0)
        assert_same_run(*engines, 12)


def test_array_one_parallel_in_a_wide_membrane_equals_interp() -> None:
    # 60 programs over 12 shared slots: long shuffles, many conflicts, a partial greedy set
    lines = [
        f"x{i % 12} * 0.5 + x{(i * 7 + 3) % 12} + 1 [e ->] 1|x{(i + 1) % 12};" for i in range(60)
    ]
    text = (
        "system W { membrane m one-parallel { var "
        + ", ".join(f"x{i} = {i}" for i in range(12))
        + "; enzyme e = 1e300; "
        + " ".join(lines)
        + " } }"
    )
    model = penps.load_text(text, "w.penps")
    for seed in (3, 2**64 - 1):
        assert_same_run(model.compile("array", seed=seed), model.compile("interp", seed=seed), 30)


# ---------------------------------------------------------------- `all` is today's mode


def test_all_written_out_is_the_default_trace_for_trace() -> None:
    text = (EXAMPLES / "pavel_buiu.penps").read_text()
    explicit = with_mode(text, "membrane m1 {", "membrane m1 all {")
    explicit = with_mode(explicit, "membrane m2 {", "membrane m2 all {")
    a = penps.load_text(text, "pb.penps")
    b = penps.load_text(explicit, "pb.penps")
    assert a.ir.membranes == b.ir.membranes and a.ir.programs == b.ir.programs
    for engine in ("interp", "jit"):
        sa, sb = a.compile(engine=engine), b.compile(engine=engine)
        assert_same_run(sa, sb, 30)


# ---------------------------------------------------------------- the examples


def test_sequential_example_applies_one_active_program_per_step() -> None:
    text = (EXAMPLES / "sequential.penps").read_text()
    for seed in range(5):
        s = penps.load_text(text).compile(seed=seed)
        s.step(12)
        a, b, c = s["a"], s["b"], s["c"]
        assert a + b + c == 12 and a <= 3 and b <= 5
    s = penps.load_text(with_mode(text, "office sequential", "office all")).compile()
    s.step(12)
    assert (s["a"], s["b"], s["c"]) == (3.0, 5.0, 12.0)


def test_one_parallel_example_conserves_what_all_counts_twice() -> None:
    text = (EXAMPLES / "one_parallel.penps").read_text()
    n = 25
    seen_u = seen_v = False
    for seed in range(4):
        s = penps.load_text(text).compile(seed=seed)
        s.step(n)
        assert s["t"] + s["u"] + s["v"] == n
        seen_u |= s["u"] > 0
        seen_v |= s["v"] > 0
    assert seen_u and seen_v  # both drains get drawn
    s = penps.load_text(with_mode(text, "plant one-parallel", "plant all")).compile()
    s.step(n)
    assert (s["t"], s["u"], s["v"]) == (1.0, n - 1.0, n - 1.0)


@pytest.mark.parametrize("name", ["sequential.penps", "one_parallel.penps"])
def test_pep_export_refuses_modes_with_e0420(name: str) -> None:
    from penps.diagnostics import CompileError
    from penps.frontend.printer import to_pep

    model = penps.load(EXAMPLES / name)
    with pytest.raises(CompileError) as info:
        to_pep(model.ast)
    assert any(
        d.code == "E0420" and "derivation modes" in d.message for d in info.value.diagnostics
    )


def test_engine_choice_knows_which_engines_run_the_modes() -> None:
    from penps.runtime import choose_engine

    model = penps.load(EXAMPLES / "one_parallel.penps")
    engine, why = choose_engine(model.ir, "auto")
    assert engine == "jit" and "programs <= " in why  # by size, whatever the modes
    assert choose_engine(model.ir, "array") == ("array", "as asked")
    wide = "\n".join(f"x + {i} [e ->] 1|x;" for i in range(150))
    text = f"system B {{ membrane m sequential {{ var x; enzyme e = 1; {wide} }} }}"
    big = penps.load_text(text, "b.penps")
    engine, why = choose_engine(big.ir, "auto")
    assert engine == "array" and "150 programs" in why
    with pytest.raises(ValueError, match="unknown engine"):
        choose_engine(model.ir, "fast")
