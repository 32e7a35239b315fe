"""Fixed point (docs/semantics.md, "Fixed point"): the format, a hand-computed trace at
fixed:16.8, printing, and the one-line refusals."""

from __future__ import annotations

import io
from contextlib import redirect_stderr, redirect_stdout
from fractions import Fraction

import numpy as np
import pytest

import penps
from penps import fixed
from penps.cli import main
from penps.engines.interp import PenpsRuntimeError

# At fixed:16.8 a value is r/256 for a 16-bit r: -128 .. 127.99609375.
HAND = """system H {
    param k = 0.3;
    membrane m parallel {
        var a = 1.5, b = -2, c = 0, d = 20;
        a*k -> 1|a + 2|c;
        b/3 -> 1|b;
        d + d -> 1|d;
    }
}
"""


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(list(argv))
    return code, out.getvalue(), err.getvalue()


def test_hand_trace_16_8(tmp_path):
    s = penps.load_text(HAND).compile(engine="interp", number="fixed:16.8")
    # k = 0.3 * 256 = 76.8 -> 77 (nearest): 0.30078125
    assert s.params["k"] == 77 / 256
    # raw: a = 384, b = -512, c = 0, d = 5120
    trace = s.run(2)
    raw = (trace * 256).astype(int).tolist()
    assert raw[0] == [384, -512, 0, 5120]
    # step 1: a*k = 384*77 = 29568, >> 8 = 115 (115.5 rounded down);
    #   shares 1/3 and 2/3: a gets floor(115/3) = 38, c the rest 115 - 38 = 77;
    #   b/3 = floor(-512*256 / 768) = floor(-170.67) = -171 (toward minus infinity);
    #   d + d = 10240
    assert raw[1] == [38, -171, 77, 10240]
    # step 2: a*k = 38*77 = 2926 >> 8 = 11 (11.43); a = floor(11/3) = 3, c = 77 + 8 = 85;
    #   b/3 = -171*256 / 768 = -57 exactly; d = 20480 (80)
    assert raw[2] == [3, -57, 85, 20480]
    # step 3: d + d = 40960 > 32767: an overflow of program 3 at step 3, nothing changed
    with pytest.raises(PenpsRuntimeError) as e:
        s.step(1)
    msg = str(e.value)
    assert "runtime error: overflow" in msg and "`m program 3` at step 3" in msg
    assert "80 + 80 = 160 is outside fixed:16.8: -128 .. 127.99609375" in msg
    assert msg.startswith("<string>:7:9:")
    assert (s.state * 256).astype(int).tolist() == raw[2]
    assert s.steps == 2
    # the CSV prints exact decimals, which read back to the same values
    path = tmp_path / "h.penps"
    path.write_text(HAND)
    code, out, err = _cli("run", str(path), "--steps", "2", "--number", "fixed:16.8", "--csv", "-")
    assert code == 0, err
    assert out.splitlines() == [
        "step,a,b,c,d",
        "0,1.5,-2,0,20",
        "1,0.1484375,-0.66796875,0.30078125,40",
        "2,0.01171875,-0.22265625,0.33203125,80",
    ]
    for line, row in zip(out.splitlines()[1:], raw, strict=True):
        assert [Fraction(v) * 256 for v in line.split(",")[1:]] == row


def test_float_mode_unchanged():
    s = penps.load_text(HAND).compile(engine="interp")
    assert s.number is None
    s.step(1)
    assert s["b"] == -2 / 3


def test_format_rounding_and_text():
    f = fixed.parse_number("fixed:16.8")
    assert f is not None and (f.lo, f.hi) == (-32768, 32767)
    # ties to even: 1.5/256 -> 2, 2.5/256 -> 2, -1.5/256 -> -2
    assert f.round(1.5 / 256) == 2 and f.round(2.5 / 256) == 2 and f.round(-1.5 / 256) == -2
    assert f.round(127.99609375) == 32767 and f.round(128.0) is None
    assert f.round(float("nan")) is None and f.round(-128.0) == -32768
    assert f.text(-32768) == "-128" and f.text(1) == "0.00390625" and f.text(-3) == "-0.01171875"
    wide = fixed.parse_number("fixed:53.52")
    assert wide is not None and wide.text(1) == "0." + str(5**52).rjust(52, "0")
    for r in (1, -1, 12345, -(2**52), 2**52 - 1):
        assert wide.round(float(Fraction(wide.text(r)))) == r
    assert fixed.parse_number("float") is None


def test_shares_add_up_exactly():
    # 1|x + 1|y + 1.1|z: 10/31, 10/31, and the rest 11/31 plus the floors' remainder
    fr = fixed.share_fractions((1.0, 1.0, 1.1))
    assert fr == ((10, 31), (10, 31))
    for v in (-1000, -1, 0, 1, 31, 1000, 12345):
        parts = fixed.shares(v, fr)
        assert sum(parts) == v
        assert parts[0] == (v * 10) // 31


def test_arithmetic_rounding_and_errors():
    f = fixed.Format(16, 8)
    # products and quotients round toward minus infinity
    assert fixed.multiply(-384, 77, f) == -116  # -115.5 -> -116
    assert fixed.divide(256, 768, f) == 85  # 1/3 -> 85.33 -> 85
    with pytest.raises(fixed.Fault) as e:
        fixed.divide(256, 0, f)
    assert e.value.kind == fixed.DIVISION_KIND
    # a true comparison with F = W - 1 cannot give 1
    g = fixed.Format(8, 7)
    sysm = penps.load_text(
        "system C { membrane m { var a = 0.5, b = 0; (a > 0.25) -> 1|b; } }"
    ).compile(engine="interp", number="fixed:8.7")
    with pytest.raises(PenpsRuntimeError, match="overflow: a true comparison"):
        sysm.step(1)
    assert g.hi == 127


@pytest.mark.parametrize(
    "number, fragment",
    [
        ("fixed:64.40", "W = 64 is outside 2..53"),
        ("fixed:16.16", "F = 16 must be below W = 16"),
        ("fixed:16", "expected `float` or `fixed:W.F`"),
        ("fixed:1.0", "W = 1 is outside"),
        ("double", "expected `float` or `fixed:W.F`"),
    ],
)
def test_bad_number_one_line(number, fragment):
    for command in ("run", "bench", "compile", "check"):
        argv = [command, "models/pidmc.penps", "--number", number]
        if command == "run":
            argv += ["--steps", "1"]
        code, out, err = _cli(*argv)
        assert code == 2 and fragment in err and len(err.strip().splitlines()) == 1, (
            command,
            err,
        )
    with pytest.raises(fixed.NumberError, match=fragment.split(" ")[0]):
        penps.load_text(HAND).compile(engine="interp", number=number)


def test_refused_function_and_constant_one_line(tmp_path):
    root = tmp_path / "root.penps"
    root.write_text("system Q {\n membrane m { var a = 1;\n  2 + sqrt(a) -> 1|a; } }\n")
    code, out, err = _cli("run", str(root), "--steps", "1", "--number", "fixed:32.16")
    assert code == 1 and err.count("\n") == 1
    assert f"{root}:3:3: `sqrt` cannot be computed exactly in fixed point" in err
    # PIDMC's enzyme level `big` (1e300) does not fit: one line naming the parameter
    code, out, err = _cli("run", "models/pidmc.penps", "--steps", "1", "--number", "fixed:32.16")
    assert code == 1 and err.count("\n") == 1
    assert "models/pidmc.penps:56:11: runtime error: overflow: parameter `w_floor` = -1e+300" in err
    big = tmp_path / "big.penps"
    big.write_text("system B {\n membrane m { var a = 1;\n  1000*a -> 1|a; } }\n")
    code, out, err = _cli("run", str(big), "--steps", "1", "--number", "fixed:16.8")
    assert code != 0 and err.count("\n") == 1
    assert f"{big}:3:3: the constant 1000.0 does not fit fixed:16.8: -128 .. 127.99609375" in err
    code, out, err = _cli("check", str(big), "--number", "fixed:16.8")
    assert code == 1 and "the constant 1000.0 does not fit" in out
    code, out, err = _cli("check", str(big), "--number", "fixed:32.8")
    assert code == 0 and "0 errors" in out
    # a parameter's value out of range: at compile (reset), and when set
    code, out, err = _cli("check", "models/pidmc.penps", "--number", "fixed:32.16",
                          "--set", "sgn_mode=0")  # fmt: skip
    assert code == 1
    prm = tmp_path / "p.penps"
    prm.write_text("system P {\n param g = 200;\n membrane m { var a = 1;\n  g*a -> 1|a; } }\n")
    code, out, err = _cli("run", str(prm), "--steps", "1", "--number", "fixed:16.8")
    assert code == 1 and "parameter `g` = 200.0 does not fit fixed:16.8" in err
    assert err.strip().splitlines()[-1].startswith(f"{prm}:2:8: runtime error: overflow")
    s = penps.load(str(prm)).compile(engine="interp", number="fixed:16.8", params={"g": 2})
    with pytest.raises(ValueError, match="does not fit"):
        s.params["g"] = 1e9
    assert s.params["g"] == 2.0


def test_ieee_is_for_doubles_only(tmp_path):
    path = tmp_path / "h.penps"
    path.write_text(HAND)
    code, out, err = _cli("run", str(path), "--steps", "1", "--number", "fixed:16.8", "--ieee")
    assert code == 2 and err.count("\n") == 1 and "IEEE semantics are for doubles only" in err


def test_input_out_of_range():
    src = """system I { membrane m { var x = 0, y = 0; x*2 -> 1|y; }
        host { input x; output y; run 1; } }"""
    s = penps.load_text(src).compile(engine="interp", number="fixed:16.8")
    assert s.sample([1.001]).tolist() == [2.0]  # 1.001 -> 256.256 -> 256: 1.0
    with pytest.raises(PenpsRuntimeError, match="input `x` = 300.0 does not fit"):
        s.sample([300.0])
    assert s.steps == 1 and np.isfinite(s.state).all()


def test_compile_in_fixed_point(tmp_path):
    path = tmp_path / "h.penps"
    path.write_text(HAND)
    code, out, err = _cli("compile", str(path), "--number", "fixed:16.8", "--emit", "python")
    assert code == 0 and "# arithmetic: fixed:16.8" in out and "def step(buf, ibuf, n):" in out
    code, out, err = _cli(
        "compile", str(path), "--number", "fixed:16.8", "--emit", "c", "-o", str(tmp_path / "c")
    )
    assert code == 0 and "wrote" in err  # integer-only C (tests/test_cfixed.py)
    assert "int64_t" in (tmp_path / "c" / "H.h").read_text()
    code, out, err = _cli("compile", str(path), "--number", "fixed:40.8", "--emit", "python")
    assert code == 2 and "W = 40 > 32" in err and err.count("\n") == 1


def test_tanh_by_its_table():
    import math

    f = fixed.Format(16, 8)
    table = fixed.tanh_table(8)
    assert len(table) == 8 * 64 + 1 and table[0] == 0 and table[-1] == 256  # tanh(8) -> 1
    assert table[64] == round(math.tanh(1.0) * 256)  # 194.96 -> 195
    # 0.5 = raw 128: t = 128 << 6 = 8192, cell i = 8192 >> 8 = 32 exactly: table[32]
    assert fixed.tanh(128, f) == table[32] == round(math.tanh(0.5) * 256)
    # between cells: raw 3 (0.01171875): t = 192, i = 0, table[1] = round(256 tanh(1/64)) = 4,
    # y = 0 + (4 * 192) >> 8 = 3; odd: tanh(-x) = -tanh(x)
    assert fixed.tanh(3, f) == 3 and fixed.tanh(-3, f) == -3
    assert fixed.tanh(f.hi, f) == 256 and fixed.tanh(f.lo, f) == -256
    g = fixed.Format(32, 16)
    worst = max(
        abs(g.value(fixed.tanh(r, g)) - math.tanh(g.value(r))) for r in range(-600000, 600000, 997)
    )
    assert worst <= 2.4e-5 + 1.5 * 2**-16


PIDMC_FIXED = {"big": 1000.0, "w_floor": -1000.0}


def test_pidmc_in_fixed_point_jit_equals_interp_and_tracks_float():
    model = penps.load("models/pidmc.penps", params=PIDMC_FIXED)
    jit = model.compile(number="fixed:32.16")
    ref = model.compile(engine="interp", number="fixed:32.16")
    flt = model.compile()
    assert jit.engine == "jit"
    rng = np.random.default_rng(3)
    for k in range(40):
        e = rng.normal(scale=0.3, size=3)
        a, b, c = jit.sample(e), ref.sample(e), flt.sample(e)
        assert np.array_equal(a, b) and np.array_equal(jit.buf, ref.buf), k
        assert (jit.ibuf == ref.ibuf).all()
        assert abs(a[0] - c[0]) < 2e-3, (k, a, c)
    # fixed:16.8 cannot hold big = 1000; at fixed:24.8 the products lose most bits
    narrow = model.compile(number="fixed:24.8")
    out = narrow.sample([0.5, 0.1, 0.01])
    assert out[0] == 0.00390625  # the increment rounds down to one unit, 2^-8


def test_bench_in_fixed_point_measures_against_float(tmp_path):
    import json

    path = tmp_path / "io.penps"
    path.write_text(
        "system I { membrane m { var x = 0, y = 0; x*0.5 -> 1|y; }\n"
        "host { input x; output y; run 2; } }\n"
    )
    code, out, err = _cli("bench", str(path), "--number", "fixed:16.8", "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["number"] == "fixed:16.8" and d["engine"] == "jit" and d["float_engine"] == "jit"
    ratio = d["fixed_ns_per_sample_best"] / d["float_ns_per_sample_best"]
    assert d["fixed_over_float"] == pytest.approx(ratio) and ratio > 0


@pytest.mark.parametrize("engine", ["auto", "array"])
def test_ensembles_run_fixed_point(tmp_path, engine):
    path = tmp_path / "h.penps"
    path.write_text(HAND)
    argv = ["run", str(path), "--steps", "3", "--number", "fixed:16.8", "--engine", engine]
    code, single, err1 = _cli(*argv, "--csv", "-")
    code2, out, err = _cli(*argv, "--instances", "2", "--csv", "-")
    # each instance prints the single run's rows (exact decimals), then the same error
    assert code == code2 == 1 and single.splitlines()[2] == "1,0.1484375,-0.66796875,0.30078125,40"
    rows = out.splitlines()
    assert rows[0] == "instance," + single.splitlines()[0]
    for line in single.splitlines()[1:]:
        assert {f"0,{line}", f"1,{line}"} <= set(rows)
    assert len(rows) == 1 + 2 * (len(single.splitlines()) - 1)
    for i in (0, 1):
        assert f"`m program 3` of instance {i} at step 3" in err
    assert err.splitlines()[-1] == "penps: 2 of 2 instances failed"


@pytest.mark.parametrize(
    "path", ["models/examples/exchange.penps", "models/examples/plain_nps.penps"]
)
def test_differences_from_doubles_are_those_of_rounding(path):
    # every step rounds each product and share down by less than one unit 2^-F, so over n
    # steps a value drifts from the doubles' by at most a few units per step; and the drift
    # shrinks with the unit (by 2^8 from F = 8 to F = 16, up to the first few steps' luck)
    model = penps.load(path)
    ref = model.compile(engine="interp").run(30)
    drift = {}
    for frac in (8, 16, 24):
        got = model.compile(engine="interp", number=f"fixed:48.{frac}").run(30)
        drift[frac] = float(np.max(np.abs(got - ref)))
        assert drift[frac] <= 30 * 4 * 2.0**-frac, (frac, drift)
    assert drift[24] < drift[16] < drift[8]


def test_a_value_that_does_not_fit_is_refused_before_the_compile(monkeypatch):
    # the engine's kernels are never built: the error comes from the check before them (a
    # cold fixed-point compile of PIDMC would take 30 s before saying the same)
    import penps.runtime
    from penps.engines.interp import PenpsRuntimeError

    real = penps.runtime.engines.get

    class NoKernels:
        def __init__(self, name):
            self.engine = real(name)

        def words(self, *args):
            return self.engine.words(*args)

        def kernels(self, *args):
            raise AssertionError("compiled a model whose parameter does not fit")

    monkeypatch.setattr(penps.runtime.engines, "get", NoKernels)
    with pytest.raises(PenpsRuntimeError, match="parameter `w_floor` = -1e\\+300"):
        penps.load("models/pidmc.penps").compile(engine="jit", number="fixed:32.16")
