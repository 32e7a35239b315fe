"""What the benchmark commands print: labelled ratios, one sample measurement, the target."""

from __future__ import annotations

import json

import pytest

from penps_sim.bench import loop as bench_loop
from penps_sim.cli import main as cli


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------ 9, 10. benchmarks


def test_bench_loop_ratio_label_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    res = {
        "trajectory": "circle 1 s",
        "loop": {
            "pidmc": {"record": {"real_time_factor": 1.0, "ns_per_sample": 300.0}},
            "pidmc-hand": {"record": {"real_time_factor": 2.0, "ns_per_sample": 100.0}},
        },
        "sample_only": {
            "pidmc": {"ns_per_sample": 120.0, "steps_per_sample": 4.0},
            "pidmc-hand": {"ns_per_sample": 40.0, "steps_per_sample": 1.0},
        },
        "model_over_hand": 3.0,
    }
    text = bench_loop.format_bench(res)
    assert "full loop, membrane model / hand-written PIDMC (ns per loop sample" in text
    assert "one controller sample alone, membrane model / hand-written: 3.00x" in text
    code, out, _ = run(capsys, "bench-loop", "--help")
    assert code == 0 and "Time the full closed loop" in out


def test_bench_loop_sample_is_measured_as_bench_does(monkeypatch: pytest.MonkeyPatch) -> None:
    import penps_sim.bench.inner as bench

    seen: list[int] = []
    real = bench.time_kernel

    def spy(kernel, reset, errors, repeat):  # noqa: ANN001, ANN202
        seen.append(errors.shape[0])
        return real(kernel, reset, errors, repeat)

    monkeypatch.setattr(bench, "time_kernel", spy)
    r = bench_loop.time_sample("pidmc-hand", n=2000)
    assert seen == [2000] and r["ns_per_sample"] > 0 and r["steps_per_sample"] == 1.0


def test_bench_kinematic_reports_the_target(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "bench-kinematic", "--T", "1", "--T-python", "0.02")
    assert code == 0
    line = out.strip().splitlines()[-1]
    assert line.startswith("target compiled / plain Python >= 100x: ")
    assert ("NOT met" in line) or (": met" in line)
    code, out, _ = run(capsys, "bench-kinematic", "--T", "1", "--T-python", "0.02", "--json")
    doc = json.loads(out)
    assert all(isinstance(r["meets_target"], bool) for r in doc.values())
