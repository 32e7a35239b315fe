"""The inner-loop experiment commands: table3, lugre, robust, bench (JSON, plots, errors)."""

from __future__ import annotations

import json

import pytest

from penps_sim.cli.main import main


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


# Table 3 measured on this code: ISE, ITSE (step test), IAE, ITAE (sawtooth), sums
TABLE3_MEASURED = {
    "pid": (43.01, 7.207, 157.65, 238.70),
    "hebb": (29.34, 4.219, 95.65, 126.43),
    "pidmc": (29.34, 4.334, 88.97, 124.82),
}


def test_table3_json_and_plots(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    out = _json(capsys, ["table3", "--json", "--plot", str(tmp_path)])
    assert set(out) == {"pid", "hebb", "pidmc"}  # the names of --inner and every table
    for row in out.values():
        for key in ("ISE", "ITSE", "IAE", "ITAE"):
            assert row[key] > 0.0
            assert row[f"{key}_integral"] == pytest.approx(1e-3 * row[key])
    # the adaptive controllers beat the fixed one on every index
    for key in ("ISE", "IAE", "ITAE"):
        assert out["pidmc"][key] < out["pid"][key]
        assert out["hebb"][key] < out["pid"][key]
    # Within 1.2x of the values measured here (deterministic runs: the margin is for another
    # platform's rounding and small retuning); pid and pidmc are told apart by ISE (43.0
    # against 29.3) and pidmc and hebb by IAE (89.0 against 95.7, 7%: pinned by their ratio).
    for name, row in TABLE3_MEASURED.items():
        for key, value in zip(("ISE", "ITSE", "IAE", "ITAE"), row, strict=True):
            assert value / 1.2 <= out[name][key] <= 1.2 * value, (name, key, out[name][key])
    assert 0.88 < out["pidmc"]["IAE"] / out["hebb"]["IAE"] < 0.96
    # Doing nothing (a zero gain: u = 0) leaves the whole step and sawtooth as the error:
    # ISE 818, ITSE 445, IAE 1498.5, ITAE 2497, 7 to 28 times the controllers' figures.
    from penps_sim.control.inner import IncrementalPID
    from penps_sim.experiments import table3

    idle = table3.table_metrics(
        table3.run_test(IncrementalPID(K=0.0), "step"),
        table3.run_test(IncrementalPID(K=0.0), "sawtooth"),
    )
    for key in ("ISE", "ITSE", "IAE", "ITAE"):
        assert idle[key] > 5.0 * max(out[n][key] for n in out), key
    for name in ("fig6a_step.png", "fig6b_sawtooth.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_table3_text_names_the_paper(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table3", "--pidmc-param", "zones=0"]) == 0
    text = capsys.readouterr().out
    assert "ours / paper" in text and "20.21" in text and "Differences from the paper" in text


def test_bad_model_parameter_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table3", "--pidmc-param", "nope=1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "nope" in err and "\n" not in err and "Traceback" not in err
    assert main(["lugre", "--pidmc-param", "K"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err


# LuGre servo (Sec. 4.2 (2)), measured on this code: rms/max angle error (rad)
LUGRE_MEASURED = {"positional": (0.02529, 0.03863), "pidmc": (0.02555, 0.03966)}


def test_lugre(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    import numpy as np

    from penps_sim.control.inner import PositionalPID
    from penps_sim.experiments import lugre

    out = _json(capsys, ["lugre", "--json", "--plot", str(tmp_path)])
    assert set(out) == {"positional", "pidmc"}
    # The do-nothing baseline, run on the same plant (a PID with zero gains): theta stays
    # 0, so the error is the reference 0.05 sin(2 pi t) itself, rms 0.05/sqrt(2) = 0.0354.
    idle = lugre.run_servo(PositionalPID(Kp=0.0, Ki=0.0, Kd=0.0, ts=lugre.TS), np.ones(3))
    idle_rms = float(np.sqrt(np.mean(idle["e"] ** 2)))
    assert idle_rms == pytest.approx(0.05 / np.sqrt(2.0), rel=1e-3)
    for name, (rms, peak) in LUGRE_MEASURED.items():
        row = out[name]
        # The run has no noise, so these repeat to the digit here; 1.2x either way leaves
        # room for another libm's rounding through the stick-slip and small retuning, yet
        # excludes the idle controller (rms 0.0354 > 1.2 x 0.0256 = 0.0307, max 0.05 >
        # 1.2 x 0.0397 = 0.0476) and one that makes things worse.
        assert rms / 1.2 <= row["rms_error"] <= rms * 1.2, (name, row)
        assert peak / 1.2 <= row["max_error"] <= peak * 1.2, (name, row)
        assert row["rms_error"] < 0.85 * idle_rms
    assert (tmp_path / "fig7_lugre.png").stat().st_size > 10_000


# The two-channel robot (Sec. 4.2 (3)), measured on this code: rms velocity errors after
# the first second, linear and angular (m/s, rad/s)
ROBUST_MEASURED = {"pidmc": (0.03725, 0.05895), "nnsmc": (0.01691, 0.03181)}


def test_robust(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    import numpy as np

    from penps_sim.control.inner import IncrementalPID
    from penps_sim.experiments import robust

    out = _json(capsys, ["robust", "--json", "--plot", str(tmp_path)])
    assert set(out) == {"pidmc", "nnsmc"}
    # doing nothing (zero gains) leaves the reference 0.5 cos(2 pi t): rms 0.5/sqrt(2)
    idle = robust.run_pair(IncrementalPID(K=0.0), IncrementalPID(K=0.0), np.ones(3))
    idle_rms = float(np.sqrt(np.mean((idle["ref"] - idle["v"])[1000:] ** 2)))
    assert idle_rms == pytest.approx(0.5 / np.sqrt(2.0), rel=1e-3)
    for name, (ev, ew) in ROBUST_MEASURED.items():
        row = out[name]
        # 1.2x either way (deterministic runs; see test_lugre); idle is 6 to 20x worse
        assert ev / 1.2 <= row["rms_error_v_after_1s"] <= 1.2 * ev, (name, row)
        assert ew / 1.2 <= row["rms_error_w_after_1s"] <= 1.2 * ew, (name, row)
        assert row["rms_error_v_after_1s"] < idle_rms / 5.0
        assert row["tv_u1"] > 0.0 and row["tv_u2"] > 0.0
    assert (tmp_path / "fig8_robust.png").stat().st_size > 10_000


def test_bench_json(capsys: pytest.CaptureFixture[str]) -> None:
    out = _json(
        capsys, ["bench", "--json", "--samples", "2000", "--interp-samples", "5", "--repeat", "1"]
    )
    for key in (
        "enps_ns_per_sample",
        "handwritten_ns_per_sample",
        "interp_ns_per_sample",
        "steps_per_sample",
    ):
        assert out[key] > 0
    assert out["steps_per_sample"] == 4
    assert out["outputs_identical"] is True
    assert main(["bench", "--samples", "0"]) == 2


def test_membrane_runtime_error_names_the_program(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["table3", "--pidmc-param", "emax=0"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pidmc.penps:" in err and "division by zero" in err and "\n" not in err
