"""The inner-loop experiment commands: table3, lugre, robust, bench (JSON, plots, errors)."""

from __future__ import annotations

import json

import pytest

from penps_sim.cli.main import main


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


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


def test_lugre(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    out = _json(capsys, ["lugre", "--json", "--plot", str(tmp_path)])
    assert set(out) == {"positional", "pidmc"}  # the positional PID (25, 4, 7), by its name
    for row in out.values():
        assert 0.0 < row["rms_error"] <= row["max_error"] < 0.1  # tracks the 0.05 rad sine
    assert (tmp_path / "fig7_lugre.png").stat().st_size > 10_000


def test_robust(capsys: pytest.CaptureFixture[str], tmp_path) -> None:
    out = _json(capsys, ["robust", "--json", "--plot", str(tmp_path)])
    assert set(out) == {"pidmc", "nnsmc"}
    for row in out.values():
        assert row["rms_error_v_after_1s"] < 0.1 and row["rms_error_w_after_1s"] < 0.1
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
