"""Printed explanations use the measured / actual values, never fixed numbers."""

from __future__ import annotations

# ------------------------------------------------------------------ 7. measured text


def test_robust_prints_the_measured_peaks() -> None:
    from penps_sim.experiments import robust

    row = {k: 0.1 for k in ("rms_error_v", "rms_error_w", "rms_error_v_after_1s",
                            "rms_error_w_after_1s", "max_error_v", "max_error_w",
                            "tv_u1", "tv_u2")}  # fmt: skip
    table = {
        "pidmc": {**row, "peak_v_first_1s": 3.21, "peak_v_first_1s_no_learning": 0.61},
        "nnsmc": {**row, "peak_v_first_1s": 0.55},
    }
    text = robust.format_table(table)
    assert "3.21" in text and "0.61" in text and "2.2" not in text and "0.54" not in text


def test_table3_prints_the_parameters_in_use() -> None:
    from penps_sim.experiments import table3

    params = table3.controller_params({"K": 0.05, "M1": 0.7, "emax": 3.0})
    assert params["pidmc"]["K"] == 0.05
    table = {n: {m: 1.0 for m in table3.METRICS} for n in table3.CONTROLLERS}
    for row in table.values():
        row.update({f"{m}_integral": 1e-3 for m in table3.METRICS})
    text = " ".join(table3.format_table(table, None, None, params).split())
    assert "K = 0.05 (PIDMC) and 0.02 (ref PID)" in text
    assert "(ours: 3, 0.7, 0.2; zones on)" in text


def test_table4_caveat_explains_the_equal_ises() -> None:
    from penps_sim.experiments import table4

    assert "inner loops give nearly the same ISE" in table4.CAVEAT
    assert "faster" in table4.CAVEAT and "kinematic loop" in table4.CAVEAT
