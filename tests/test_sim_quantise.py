"""``penps sim quantise``: the membrane PIDMC in fixed point in the full loop (rows, statuses,
the float and hand-written baselines, the command line)."""

from __future__ import annotations

import json

import pytest

from penps import fixed
from penps_sim.cli.main import main
from penps_sim.experiments import base
from penps_sim.experiments.quantise import QuantiseConfig, big_for, run
from penps_sim.loops.closed_loop import run_loop

KEYS = {"format", "trajectory", "ISE", "float_ISE", "hand_ISE", "status"}


# The tests marked slow compile PIDMC at formats no other test needs (on a fresh install,
# 30 to 100 s of CPU each); the default suite keeps the command line at fixed:32.16, which
# tests/test_fixed.py compiles too, and the refusal, which compiles nothing.


@pytest.fixture(scope="module")
def result():
    # fixed:32.16 and fixed:24.8 are compiled by tests/test_fixed.py too (one disk cache)
    config = QuantiseConfig(formats=("fixed:32.16", "fixed:24.8", "fixed:16.8"),
                            trajectories=("circle", "figure-eight"))  # fmt: skip
    return run(config)


@pytest.mark.slow
def test_rows_shape_and_baselines(result):
    rows = result.rows
    assert [(r["format"], r["trajectory"]) for r in rows] == [
        (f, t) for f in ("fixed:32.16", "fixed:24.8", "fixed:16.8")
        for t in ("circle", "figure-eight")
    ]  # fmt: skip
    assert all(KEYS <= set(r) for r in rows)
    # the baselines are the loop's own float membrane model and hand-written law
    for traj in ("circle", "figure-eight"):
        flt = run_loop(traj, inner="pidmc").metrics["ISE"]
        hand = run_loop(traj, inner="pidmc-hand").metrics["ISE"]
        for r in (r for r in rows if r["trajectory"] == traj):
            assert r["float_ISE"] == flt and r["hand_ISE"] == hand


@pytest.mark.slow
def test_wide_format_tracks_float_and_is_really_fixed_point(result):
    wide = [r for r in result.rows if r["format"] == "fixed:32.16"]
    for r in wide:
        assert r["status"] == "ok" and r["big"] == 1000.0
        # near float (measured: 1e-4 relative), but not equal: the run was in fixed point
        assert r["ISE"] != r["float_ISE"]
        assert abs(r["ISE"] - r["float_ISE"]) <= 1e-3 * r["float_ISE"]
        assert result.within(r)
    assert result.smallest() == {"circle": "fixed:32.16", "figure-eight": "fixed:32.16"}


@pytest.mark.slow
def test_narrow_formats_fail_as_statuses(result):
    by = {(r["format"], r["trajectory"]): r for r in result.rows}
    # fixed:24.8 (8 fraction bits): the loop runs but loses the path on the figure-eight
    r = by[("fixed:24.8", "figure-eight")]
    assert r["status"] == "ok" and r["ISE"] > 10 * r["float_ISE"] and not result.within(r)
    # fixed:16.8: big = 8 is too small a gate beside the data, the weights' sum never comes
    # in and the normalisation divides by zero; a status at its sample, not an exception
    r = by[("fixed:16.8", "figure-eight")]
    assert r["big"] == 8.0 and r["ISE"] is None
    assert r["status"] == "division by zero at step 8323 (w channel)"
    assert "pidmc.penps:82:13" in r["detail"]


@pytest.mark.slow
def test_overflow_is_a_status():
    # errors normalised by 0.01 on the v channel: at fixed:16.10 (-32 .. 32) the P branch's
    # learning product overflows in the second sample
    config = QuantiseConfig(formats=("fixed:16.10",), trajectories=("circle",),
                            shaping=(("e_scale_v", 0.01),))  # fmt: skip
    res = run(config)
    (over,) = res.rows
    assert over["ISE"] is None and over["status"] == "overflow at step 1 (v channel)"
    assert "is outside fixed:16.10" in over["detail"]
    assert over["float_ISE"] == run_loop("circle", shaping={"e_scale_v": 0.01}).metrics["ISE"]
    assert res.smallest() == {"circle": None}


def test_refusal_is_a_status():
    # fixed:16.12 (-8 .. 8) cannot hold the model's constant 8: refused before it runs
    res = run(QuantiseConfig(formats=("fixed:16.12",), trajectories=("circle",)))
    (refused,) = res.rows
    assert refused["ISE"] is None and refused["status"].startswith("error: ")
    assert "the constant 8.0 does not fit fixed:16.12" in refused["status"]
    assert refused["float_ISE"] == run_loop("circle", inner="pidmc").metrics["ISE"]
    assert res.smallest() == {"circle": None}


def test_the_report_finds_what_the_full_set_finds():
    from penps_sim.experiments.quantise import DEFAULT_FORMATS, REPORT_FORMATS

    assert QuantiseConfig().formats == REPORT_FORMATS
    assert set(REPORT_FORMATS) <= set(DEFAULT_FORMATS)
    # the command under the report's section reproduces it (the subcommand alone runs all)
    from penps_sim.experiments.quantise import EXPERIMENT

    cmd = EXPERIMENT.command.split()
    assert cmd[:3] == ["penps", "sim", "quantise"]
    assert cmd[3:] == [w for f in REPORT_FORMATS for w in ("--format", f)]


def test_big_for():
    assert big_for(fixed.Format(32, 16)) == 1000.0  # 8000 fits 32768
    # the top is 2048 - 2^-20, so 8 * 256 = 2048 does not fit: 128
    assert big_for(fixed.Format(32, 20)) == 128.0
    assert big_for(fixed.Format(16, 8)) == 8.0  # 127.996 / 8 = 15.99...


def test_command_line(capsys, tmp_path):
    assert "quantise" in base.registry()  # so `penps sim all` runs it
    argv = ["quantise", "--format", "fixed:32.16", "--trajectory", "circle", "--json"]
    assert main([*argv, "--plot", str(tmp_path)]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [r["format"] for r in doc["rows"]] == ["fixed:32.16"]
    (row,) = doc["rows"]
    # near float (1e-4 relative measured), but not equal: the run was in fixed point
    assert row["status"] == "ok" and row["ISE"] != row["float_ISE"]
    assert abs(row["ISE"] - row["float_ISE"]) <= 1e-3 * row["float_ISE"]
    assert doc["smallest_within_tolerance"] == {"circle": "fixed:32.16"}
    assert (tmp_path / "quantise_ise.png").stat().st_size > 0
    for bad, why in (("fixed:40.16", "W <= 32"), ("fixed:16.16", "F = 16 must be below W")):
        assert main(["quantise", "--format", bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "--format" in err and why in err
