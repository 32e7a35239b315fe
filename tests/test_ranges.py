"""The range analysis (penps/ranges.py, docs/ranges.md): soundness on random models (the
fixed-point generator of test_fixed_engines), hand-made models with known ranges, the
proposal, the cases with no proof, the `input x in [lo, hi]` syntax, and the command line
(`penps ranges`, `penps check --number fixed:W.F`).

The random models come from this run's seed (``runseed``), as in test_engines."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, note, settings
from hypothesis import seed as seeded
from hypothesis import strategies as st
from runseed import RUN_SEED, reproduce_line
from test_fixed_engines import fixed_models

import penps
from penps import ranges
from penps.cli import main
from penps.engines.interp import PenpsRuntimeError
from penps.fixed import NumberError, parse_number
from penps.frontend.fast import _fast_parse
from penps.frontend.syntax import parse

OVERFLOW = 4  # the kernel's error kind of an overflow

PROPERTY = settings(
    max_examples=20,
    deadline=None,
    database=None,
    phases=[Phase.explicit, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

HORIZON = 8
IN_RANGE = (-2.0, 2.0)


def _can_overflow(res: ranges.Result) -> bool:
    return res.unbounded is not None or any(s.first_out is not None for s in res.sites)


def _inside_raw(raw: int, iv: object) -> bool:
    return iv is None or iv[0] <= raw <= iv[1]  # type: ignore[index]


def _inside_float(v: float, iv: object) -> bool:
    return not iv.finite or iv.lo <= v <= iv.hi  # type: ignore[attr-defined]


# ---------------------------------------------------------------- soundness


def _interpreter(src: str, number: str, seed: int) -> tuple[Any, Any, Any] | None:
    """The model, its format and the interpreter at it (None: a constant does not fit)."""
    note(reproduce_line())
    note(src)
    model = penps.load_text(src)
    fmt = parse_number(number)
    assert fmt is not None
    try:
        return model, fmt, model.compile(engine="interp", seed=seed, number=number)
    except (NumberError, PenpsRuntimeError):
        return None


@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:10.9", "fixed:24.12", "fixed:8.0"])
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(), seed=st.integers(0, 2**32))
def test_fixed_runs_stay_inside_and_never_overflow_when_proved(
    src: str, seed: int, number: str
) -> None:
    """Every state of an interpreter run at the format lies in the analysed intervals of its
    step; when the analysis finds no site out of W bits, the run has no overflow."""
    got = _interpreter(src, number, seed)
    if got is None:
        return  # a constant that does not fit: no run to compare
    model, fmt, system = got
    res = ranges.analyse(model.ir, model.ast, frac=fmt.frac, horizon=HORIZON, width=fmt.width,
                         trace=True)  # fmt: skip
    proved = not _can_overflow(res)
    note(f"proved: {proved}")
    for k in range(HORIZON + 1):
        state = res.state_at(k)
        for i, v in enumerate(system.state):
            assert _inside_raw(fmt.raw(v), state[i]), (k, model.ir.slots[i].name, v, state[i])
        if k == HORIZON:
            break
        try:
            system.step()
        except PenpsRuntimeError as e:
            assert not (proved and e.kind == OVERFLOW), str(e)
            return


@pytest.mark.parametrize("number", ["fixed:16.8", "fixed:12.6"])
@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(host=True), seed=st.integers(0, 2**32))
def test_fixed_host_samples_stay_inside(src: str, seed: int, number: str) -> None:
    """Host models: inputs drawn within their ranges; each sample's end state lies in the
    analysed intervals of that sample, and a proved format does not overflow."""
    got = _interpreter(src, number, seed)
    if got is None:
        return
    model, fmt, system = got
    inputs = {name: IN_RANGE for name in system.inputs}
    res = ranges.analyse(model.ir, model.ast, frac=fmt.frac, horizon=HORIZON, width=fmt.width,
                         inputs=inputs, trace=True)  # fmt: skip
    proved = not _can_overflow(res)
    rng = np.random.default_rng(seed)
    for k in range(1, HORIZON + 1):
        values = rng.uniform(*IN_RANGE, size=len(system.inputs))
        values[rng.random(len(values)) < 0.2] = IN_RANGE[1]  # the bounds themselves
        try:
            system.sample(values)
        except PenpsRuntimeError as e:
            assert not (proved and e.kind == OVERFLOW), str(e)
            return
        state = res.state_at(k)
        for i, v in enumerate(system.state):
            assert _inside_raw(fmt.raw(v), state[i]), (k, model.ir.slots[i].name, v, state[i])


@seeded(RUN_SEED)
@PROPERTY
@given(src=fixed_models(), seed=st.integers(0, 2**32))
def test_float_runs_stay_inside(src: str, seed: int) -> None:
    """A run in doubles reaches at step k only values inside the float analysis's
    intervals of step k."""
    note(reproduce_line())
    note(src)
    model = penps.load_text(src)
    system = model.compile(engine="interp", seed=seed)
    res = ranges.analyse(model.ir, model.ast, horizon=HORIZON, trace=True)
    for k in range(HORIZON + 1):
        state = res.state_at(k)
        for i, v in enumerate(system.state):
            assert _inside_float(float(v), state[i]), (k, model.ir.slots[i].name, v, state[i])
        if k == HORIZON:
            break
        try:
            system.step()
        except PenpsRuntimeError:
            return


# ---------------------------------------------------------------- known ranges


COUNTER = """system C {
    membrane m parallel {
        var x = 5;
        x + 1 -> 1|x;
    }
}
"""

WALK = """system W {
    membrane m {
        var x = 5;
        x + 1 -> 1|x;
        x -> 1|x;
    }
}
"""


def test_counter_is_exact() -> None:
    model = penps.load_text(COUNTER)
    res = ranges.analyse(model.ir, model.ast, frac=4, horizon=50, trace=True)
    for k in range(51):
        assert res.state_at(k)[0] == ((5 + k) * 16, (5 + k) * 16)
    site = res.widest()
    assert site is not None and (site.lo, site.hi) == (6 * 16, 55 * 16)


def test_random_walk_is_the_join_of_both_programs() -> None:
    # a random membrane: one of the two programs a step; x in [x0, x0 + k] at step k
    model = penps.load_text(WALK)
    res = ranges.analyse(model.ir, model.ast, frac=0, horizon=30, trace=True)
    for k in range(31):
        assert res.state_at(k)[0] == (5, 5 + k)
    flt = ranges.analyse(model.ir, model.ast, horizon=30, trace=True)
    iv = flt.state_at(30)[0]
    # outward rounded: a few ulps wider
    assert iv.lo <= 5.0 and math.isclose(iv.lo, 5.0, rel_tol=1e-12)
    assert iv.hi >= 35.0 and math.isclose(iv.hi, 35.0, rel_tol=1e-12)


def test_gated_feedback_reaches_a_fixed_point() -> None:
    # an enzyme closes the program after the first step: the intervals stop changing
    src = """system G {
    membrane m {
        var x = 0.5, z = 0;
        enzyme E = 1;
        x * 3 [E ->] 1|x;
        z - E [E ->] 1|E;
    }
}
"""
    model = penps.load_text(src)
    res = ranges.analyse(model.ir, model.ast, frac=2, horizon=100, trace=True)
    # step 1: E = 1 > 0.5 opens both programs, x = 1.5 and E = 0 - 1; then both stay shut
    assert res.stable and res.done == 2
    assert res.state_at(100)[0] == (6, 6)  # 1.5 at F = 2


def test_product_overflow_is_warned_at_its_place(tmp_path, capsys) -> None:
    f = tmp_path / "mul.penps"
    f.write_text(
        """system M {
    membrane m parallel {
        var a = 3, b = 2;
        a * 50 + b -> 1|b;
        a -> 1|a;
    }
}
"""
    )
    assert main(["check", str(f), "--number", "fixed:16.8"]) == 0
    out = capsys.readouterr().out
    # 3 * 50 = 150 > 127.99: the product at 4:9 (the sum after it overflows too)
    assert f"{f}:4:9: warning[W0501]: the product can overflow fixed:16.8" in out
    assert " 4 |         a * 50 + b -> 1|b;\n   |         ^^^^^^\n" in out
    assert f"{f}: 0 errors, " in out
    # at 32.16 nothing overflows over the default horizon: 150 + 100 * 150 < 32768
    assert main(["check", str(f), "--number", "fixed:32.16"]) == 0
    assert "W0501" not in capsys.readouterr().out


def test_loss_of_bits_is_warned(tmp_path, capsys) -> None:
    f = tmp_path / "loss.penps"
    f.write_text(
        """system L {
    membrane m parallel {
        var a = 0.01, b = 0;
        a * 0.05 + 0.001 -> 1|b;
        a -> 1|a;
    }
}
"""
    )
    main(["check", str(f), "--number", "fixed:16.8"])
    out = capsys.readouterr().out
    # 0.01 is 3/256, 0.05 is 13/256: their product is 39/65536, floored to 0 every step
    assert f"{f}:4:9: warning[W0502]: the product always floors to 0" in out
    assert f"{f}:4:20: warning[W0502]: the constant 0.001 (0.001) rounds to 0" in out
    main(["check", str(f), "--number", "fixed:24.16"])
    assert "W0502" not in capsys.readouterr().out


# ---------------------------------------------------------------- the proposal


def test_proposal_is_tight_on_the_counter() -> None:
    model = penps.load_text(COUNTER.replace("x = 5", "x = 0"))
    prop = ranges.propose(model.ir, model.ast, horizon=100)
    # the constants are whole: F = 0; x reaches 100 (7 bits and a sign bit)
    assert prop.frac == 0 and prop.format == "fixed:8.0"
    ok = model.compile(engine="interp", number="fixed:8.0")
    ok.step(100)
    assert ok.state[0] == 100
    narrow = model.compile(engine="interp", number="fixed:7.0")
    with pytest.raises(PenpsRuntimeError, match="overflow"):
        narrow.step(100)


HOST = """system H {
    param k = 0.25;
    membrane m {
        var u = 0, e = 0;
        enzyme E = 1;
        k * e + 0.5 * u [E ->] 1|u;
    }
    host {
        input e in [-3, 3];
        output u;
        run 1;
    }
}
"""


def test_proposed_format_runs_the_horizon() -> None:
    model = penps.load_text(HOST)
    prop = ranges.propose(model.ir, model.ast, horizon=200)
    assert prop.format is not None and prop.frac == 2  # 0.25 needs F = 2
    system = model.compile(engine="interp", number=prop.format)
    rng = np.random.default_rng(1)
    for _ in range(200):  # the worst case: the input at its bounds
        system.sample([rng.choice([-3.0, 3.0])])
    # the contraction u <- u/2 + e/4 keeps |u| <= 1.5: a few bits (and the ranges show it)
    res = prop.result
    assert res is not None and res.stable
    assert prop.width is not None and prop.width <= 6


def test_smallest_frac_rule() -> None:
    assert ranges.smallest_frac([3.0, 7.0]) == (0, None)
    assert ranges.smallest_frac([0.5]) == (1, 0.5)
    assert ranges.smallest_frac([0.02, 0.5]) == (11, 0.02)  # 41/2048 is within 0.1 %
    assert ranges.smallest_frac([0.1], 0.001) == (11, 0.1)  # 205/2048: 0.098 % off
    assert ranges.smallest_frac([1e-30])[0] == -1


# ---------------------------------------------------------------- no proof


def test_doubling_feedback_has_no_proof() -> None:
    src = COUNTER.replace("x + 1", "2 * x")
    model = penps.load_text(src)
    prop = ranges.propose(model.ir, model.ast, horizon=60)
    assert prop.format is None
    assert prop.reason is not None and "needs" in prop.reason and "still grows" in prop.reason
    assert ":4:9" in prop.reason  # the product's place
    far = ranges.propose(model.ir, model.ast, horizon=2000)
    assert far.reason is not None and "diverge" in far.reason


def test_input_without_range_has_no_proof() -> None:
    model = penps.load_text(HOST.replace(" in [-3, 3]", ""))
    prop = ranges.propose(model.ir, model.ast)
    assert prop.format is None and prop.reason is not None
    assert "input `e` has no declared range" in prop.reason
    # given on the command line instead, it has one
    given = ranges.propose(model.ir, model.ast, inputs={"e": (-3.0, 3.0)})
    assert given.format == ranges.propose(penps.load_text(HOST).ir).format


def test_division_by_an_interval_containing_zero(tmp_path, capsys) -> None:
    f = tmp_path / "div.penps"
    f.write_text(
        """system D {
    membrane m {
        var u = 0, e = 0;
        enzyme E = 1;
        1 / e [E ->] 1|u;
    }
    host { input e in [-1, 1]; output u; }
}
"""
    )
    main(["ranges", str(f), "--number", "fixed:16.8"])
    out = capsys.readouterr().out
    assert f"{f}:5:9: warning[W0503]: the divisor can be 0" in out
    # the quotient of the runs that do not stop: |1 / e| <= 256 at F = 8, 1 / (1/256)
    assert "the quotient can overflow fixed:16.8" in out


# ---------------------------------------------------------------- the syntax


def test_input_range_syntax_in_both_parsers_and_fmt(tmp_path, capsys) -> None:
    text = HOST.replace("input e in [-3, 3];", "input e in [-3, 2.5], u;")
    full = parse(text, "h.penps")
    fast = _fast_parse(text, "h.penps")
    assert fast is not None and full.host == fast.host
    (r,) = full.host.ranges
    assert (r.name.name, r.lo, r.hi) == ("e", -3.0, 2.5)
    assert (r.span.line, r.span.col, r.span.end_col) == (9, 15, 29)
    model = penps.load_text(text)
    assert model.ir.host.ranges == ((model.ir.slot("e").index, -3.0, 2.5),)
    f = tmp_path / "h.penps"
    f.write_text(text.replace("input e in [-3, 2.5]", "input e  in [ -3 ,2.5 ]"))
    assert main(["fmt", str(f)]) == 0
    assert "input e in [-3, 2.5], u;" in f.read_text()
    assert main(["convert", str(f), "--to", "penps"]) == 0
    assert "input e in [-3, 2.5], u;" in capsys.readouterr().out


def test_empty_input_range_is_an_error(tmp_path, capsys) -> None:
    f = tmp_path / "bad.penps"
    f.write_text(HOST.replace("[-3, 3]", "[3, -3]"))
    assert main(["check", str(f)]) == 1
    out = capsys.readouterr().out
    assert f"{f}:9:15: error[E0306]: the range [3.0, -3.0] of input `e` is empty" in out


def test_ranges_in_a_host_family() -> None:
    src = """system F {
    membrane m {
        var u = 0, e[0] = 0, e[1] = 0;
        enzyme E = 1;
        e[0] + e[1] [E ->] 1|u;
    }
    host {
        for i in 0..1 { input e[i] in [-1, 1]; }
        output u;
    }
}
"""
    model = penps.load_text(src)
    assert [lo_hi for _, *lo_hi in model.ir.host.ranges] == [[-1.0, 1.0], [-1.0, 1.0]]
    prop = ranges.propose(model.ir, model.ast, horizon=3)
    assert prop.format is not None


# ---------------------------------------------------------------- the command line


def test_ranges_text_and_json(tmp_path, capsys) -> None:
    f = tmp_path / "h.penps"
    f.write_text(HOST)
    assert main(["ranges", str(f), "--horizon", "20"]) == 0
    out = capsys.readouterr().out
    assert f"{f}: inputs e in [-3, 3]" in out
    assert f"{f}: F = 2: the smallest F at which every constant" in out
    assert f"{f}: proposes fixed:" in out and "cannot overflow over every horizon" in out
    assert main(["ranges", str(f), "--json", "--number", "fixed:6.2", "--input", "e=-1:1"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["inputs"] == {"e": [-1.0, 1.0]} and r["unit"] == "samples"
    assert r["format"] == "fixed:6.2" and r["overflow_free"] is True
    assert r["proposal"] == "fixed:4.2" and r["reason"] is None
    # u <- u/2 + e/4 floors: -0.25/2 is -0.25 at F = 2, so the range is lopsided
    assert r["ranges"]["u"] == [-0.5, 0.25] and r["stable"] is True
    assert main(["ranges", str(f), "--json", "--number", "fixed:4.2", "--input", "e=-3:3"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["overflow_free"] is False
    # the declared range is the input's place: 3 does not fit 4.2 (-2 .. 1.75)
    assert main(["ranges", str(f), "--json", "--number", "fixed:4.2"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["overflow_free"] is False
    (w,) = r["warnings"]
    assert (w["code"], w["line"], w["col"]) == ("W0501", 9, 15)
    assert w["message"].startswith("the input `e` can overflow fixed:4.2")


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--input", "e=1"], "--input 'e=1': expected NAME=LO:HI"),
        (["--input", "e=a:1"], "LO and HI must be numbers"),
        (["--input", "e=2:1"], "LO = 2 is above HI = 1"),
        (["--input", "q=0:1"], "--input q: not an input of H (inputs: e)"),
        (["--input", "e=0:1", "--input", "e=0:2"], "--input e given twice"),
        (["--horizon", "0"], "argument --horizon: 0 is outside 1..100000"),
        (["--horizon", "x"], "argument --horizon: 'x' is not an integer"),
        (["--frac", "60"], "argument --frac: 60 is outside 0..52"),
    ],
)
def test_bad_arguments_are_one_line(tmp_path, capsys, argv, message) -> None:
    f = tmp_path / "h.penps"
    f.write_text(HOST)
    assert main(["ranges", str(f), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err


def test_input_on_a_model_without_host(tmp_path, capsys) -> None:
    f = tmp_path / "c.penps"
    f.write_text(COUNTER)
    assert main(["ranges", str(f), "--input", "x=0:1"]) == 2
    err = capsys.readouterr().err
    assert "--input: C has no host block" in err and err.count("\n") == 1
    assert main(["check", str(f), "--number", "fixed:16.8", "--horizon", "-3"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_check_says_an_input_has_no_range(tmp_path, capsys) -> None:
    f = tmp_path / "h.penps"
    f.write_text(HOST.replace(" in [-3, 3]", ""))
    assert main(["check", str(f), "--number", "fixed:16.8"]) == 0
    out = capsys.readouterr().out
    assert "warning[W0504]: input `e` has no declared range" in out
    assert main(["check", str(f), "--number", "fixed:16.8", "--input", "e=-3:3"]) == 0
    assert "W0504" not in capsys.readouterr().out
