"""What the benchmark commands print: labelled ratios, one sample measurement, the target."""

from __future__ import annotations

import json

import pytest

from penps_sim.bench import kinematic as bench_kinematic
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
    # a real (short) run: the verdict must follow from the ratios the table printed
    code, out, _ = run(capsys, "bench-kinematic", "--T", "1", "--T-python", "0.02")
    assert code == 0
    lines = out.strip().splitlines()
    rows = [ln.split() for ln in lines[2:-1]]
    assert rows and all(len(r) == 4 and r[3].endswith("x") for r in rows)
    for r in rows:  # ratio = compiled / plain Python, as printed (4 significant digits)
        assert float(r[3][:-1]) == pytest.approx(float(r[1]) / float(r[2]), rel=2e-3, abs=1)
    lowest = min(float(r[3][:-1]) for r in rows)
    verdict = "met" if lowest >= bench_kinematic.TARGET_RATIO else "NOT met"
    assert lines[-1] == f"target compiled / plain Python >= 100x: {verdict} (lowest {lowest:.0f}x)"
    code, out, _ = run(capsys, "bench-kinematic", "--T", "1", "--T-python", "0.02", "--json")
    doc = json.loads(out)
    for r in doc.values():
        assert r["ratio"] == pytest.approx(r["compiled_sim_s_per_s"] / r["python_sim_s_per_s"])
        assert r["meets_target"] == (r["ratio"] >= r["target_ratio"] == 100)


@pytest.mark.parametrize("ratios,verdict", [((150.0, 120.0), "met"), ((150.0, 99.0), "NOT met")])
def test_bench_kinematic_verdict_is_the_lowest_ratio(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    ratios: tuple[float, float],
    verdict: str,
) -> None:
    def fake(t: float, t_python: float, dt: float) -> dict[str, dict[str, float]]:
        return {
            name: {"compiled_sim_s_per_s": 10.0 * r, "python_sim_s_per_s": 10.0, "ratio": r}
            for name, r in zip(("classic", "feedforward"), ratios, strict=True)
        }

    monkeypatch.setattr(bench_kinematic, "bench", fake)
    code, out, _ = run(capsys, "bench-kinematic", "--T", "1", "--T-python", "0.02")
    low = min(ratios)
    assert code == 0
    assert out.strip().splitlines()[-1] == (
        f"target compiled / plain Python >= 100x: {verdict} (lowest {low:.0f}x)"
    )
