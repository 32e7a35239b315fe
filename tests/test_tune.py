"""``penps sim tune``: validation before any run, tuning that helps, determinism across
executors, the state folder and --resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from penps_sim.cli.main import main
from penps_sim.tuning import evaluation

#: A case whose default is known to be poor: the incremental PID with a tenth of its gain K
#: lags the commanded velocities (ISE ~1.6 on this circle; K near 0.05 gives ~1.1).
POOR = ["--trajectory", "circle", "--T", "2", "--inner", "pid", "--inner-param", "K=0.002"]


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def tune_json(capsys: pytest.CaptureFixture[str], *argv: str) -> dict:
    code, out, err = run(capsys, "tune", *argv, "--json")
    assert code == 0, err
    assert err == ""  # --json: no progress line
    return json.loads(out)


@pytest.fixture
def no_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail the test if any run is scored."""

    def refuse(task: object) -> object:
        raise AssertionError("a run was started before the input was checked")

    monkeypatch.setattr(evaluation, "score", refuse)


@pytest.mark.parametrize(
    ("tune", "message"),
    [
        ("Kx=0:1", "unknown parameter 'Kx'"),
        ("K=0.1:0.01", "LO must be less than HI"),
        ("K=0.1:0.1", "LO must be less than HI"),
        ("K=-1:1", "inner parameter K must be positive"),
        ("loop.gain_v=-5:10", "loop parameter gain_v must be a positive number"),
        ("mu1=-1:1", "controller parameter mu1 must be positive"),
        ("K=a:b", "LO and HI must be numbers"),
        ("K", "expected NAME=LO:HI"),
        ("K=1:2:lin", "the third field can only be 'log'"),
        ("K=0:1:log", "a log range needs LO > 0"),
        ("loop.substeps=1:4", "is a choice, not a quantity"),
        ("nope.K=0:1", "unknown group 'nope'"),
    ],
)
def test_bad_tune_is_a_clear_error_before_any_run(
    capsys: pytest.CaptureFixture[str], no_runs: None, tune: str, message: str
) -> None:
    code, out, err = run(capsys, "tune", *POOR, "--tune", tune, "--workers", "1")
    assert code == 2 and out == ""
    assert message in err and "--tune" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_ambiguous_name_asks_for_its_group(
    capsys: pytest.CaptureFixture[str], no_runs: None
) -> None:
    # hebb's learning rate eta1 and the kinematic law's eta1 share a name
    code, _, err = run(capsys, "tune", "--trajectory", "circle", "--inner", "hebb",
                       "--tune", "eta1=0:1", "--workers", "1")  # fmt: skip
    assert code == 2 and "write kinematic.eta1 or inner.eta1" in err


def test_other_bad_input_is_caught_before_any_run(
    capsys: pytest.CaptureFixture[str], no_runs: None, tmp_path: Path
) -> None:
    base = ["tune", "--tune", "K=0.001:0.1", "--workers", "1"]
    code, _, err = run(capsys, *base)
    assert code == 2 and "at least one training run" in err
    code, _, err = run(capsys, *base, "--trajectory", "nowhere.csv")
    assert code == 2 and "nowhere.csv" in err
    code, _, err = run(capsys, *base, "--trajectory", "circle", "--inner", "bogus")
    assert code == 2 and "unknown inner controller 'bogus'" in err
    code, _, err = run(capsys, *base, *POOR, "--inner-param", "K=zero")
    assert code == 2 and "--inner-param K=zero" in err
    code, _, err = run(capsys, "tune", *POOR, "--workers", "1")
    assert code == 2 and "nothing to tune" in err
    code, _, err = run(capsys, *base, *POOR, "--budget", "3")
    assert code == 2 and "less than one CMA-ES generation" in err


def test_tuning_reduces_the_metric_on_a_poor_default(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    doc = tune_json(capsys, *POOR, "--tune", "K=0.001:0.2:log", "--budget", "24", "--workers",
                    "1", "--test", "figure-eight", "--T", "2", "--plot", str(tmp_path))  # fmt: skip
    assert sorted(Path(f).name for f in doc["figures"]) == ["tune_convergence.png",
                                                            "tune_tracks.png"]  # fmt: skip
    assert all(Path(f).stat().st_size > 10_000 for f in doc["figures"])
    assert doc["default"] == {"K": 0.002}
    assert doc["best_ISE"] < 0.8 * doc["default_ISE"]
    assert doc["test_best_ISE"] < doc["test_default_ISE"]
    assert doc["best"]["K"] > 0.01
    assert doc["evaluations"] == 24 and doc["executor"] == "local" and doc["workers"] == 1
    assert doc["best_failures"] == 0 and doc["default_failures"] == 0


def test_metric_names_the_keys(capsys: pytest.CaptureFixture[str]) -> None:
    doc = tune_json(capsys, *POOR, "--tune", "K=0.001:0.2:log", "--budget", "8", "--workers",
                    "1", "--metric", "IAE", "--method", "de")  # fmt: skip
    assert doc["metric"] == "IAE" and "best_IAE" in doc and "best_ISE" not in doc
    assert doc["best_IAE"] <= doc["default_IAE"] or doc["best"]["K"] != 0.002


def test_same_seed_same_result_for_any_worker_count(capsys: pytest.CaptureFixture[str]) -> None:
    args = [*POOR, "--tune", "K=0.001:0.2:log", "--tune", "loop.gain_v=200:3000:log",
            "--budget", "12", "--seed", "3"]  # fmt: skip
    one = tune_json(capsys, *args, "--workers", "1")
    two = tune_json(capsys, *args, "--workers", "2")
    assert two["workers"] == 2
    for key in ("best", "best_ISE", "default_ISE", "evaluations"):
        assert one[key] == two[key]
    other = tune_json(capsys, *args, "--workers", "1", "--seed", "4")
    assert other["best"] != one["best"]


def test_a_failed_run_gets_a_finite_named_penalty() -> None:
    # the membrane PIDMC with an absurd gain overflows: its runtime error fails the run
    task = evaluation.Task(evaluation.Case("circle", inner="pidmc", T=1.0),
                           (("inner.K", 1e200),), "ISE", 1e6)  # fmt: skip
    out = evaluation.score(task)
    assert out.failed and out.status == "penalty (the v inner controller reported a runtime error)"
    assert 1e6 < out.value < 2e6  # early in the run: close to 2x the penalty
    assert out.metrics["ISE"] == float("inf")
    ok = evaluation.score(evaluation.Task(task.case, (("inner.K", 0.02),), "ISE", 1e6))
    assert not ok.failed and ok.status == "ok" and ok.value == ok.metrics["ISE"] < 2.0


def _state_ready(folder: Path, generations: int) -> bool:
    hist = folder / "history.csv"
    if not hist.exists():
        return False
    rows = [r for r in hist.read_text().splitlines()[2:] if r]
    return len({r.split(",")[0] for r in rows}) >= generations


def test_resume_after_ctrl_c_equals_an_uninterrupted_search(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # 50 generations of 8 s runs: the search is still going when the signal comes
    args = [*POOR, "--T", "8", "--tune", "K=0.001:0.2:log", "--budget", "200", "--popsize", "4",
            "--workers", "1"]  # fmt: skip
    whole = tune_json(capsys, *args)
    folder = tmp_path / "state"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "penps_sim", "tune", *args, "--out", str(folder), "--json"]
    # SIGINT's default action in the child even where the suite runs as a background job
    # (started with SIGINT ignored, which Python would keep)
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not _state_ready(folder, 1) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert b"continue with --resume" in err
    state = json.loads((folder / "state.json").read_text())
    assert not state["finished"] and 0 < state["evaluations"] < 200
    resumed = tune_json(capsys, "--resume", str(folder), "--workers", "1")
    for key in ("best", "best_ISE", "default_ISE", "evaluations", "generations"):
        assert resumed[key] == whole[key]
    state = json.loads((folder / "state.json").read_text())
    assert state["finished"] and state["evaluations"] == 200


def test_out_folder_rules(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    folder = tmp_path / "s"
    args = [*POOR, "--tune", "K=0.001:0.2:log", "--budget", "4", "--workers", "1"]
    code, out, err = run(capsys, "tune", *args, "--out", str(folder))
    assert code == 0 and "training ISE: start" in out
    assert "tune: generation 1, 4/4 evaluations, best ISE" in err and "evaluations/s" in err
    assert json.loads((folder / "state.json").read_text())["finished"] is True
    assert (folder / "history.csv").read_text().startswith("# written by penps sim tune")
    code, _, err = run(capsys, "tune", *args, "--out", str(folder))
    assert code == 2 and f"--resume {folder}" in err and "--force" in err
    tune_json(capsys, *args, "--out", str(folder), "--force")
    code, _, err = run(capsys, "tune", "--resume", str(folder), "--inner", "hebb")
    assert code == 2 and "drop --inner" in err
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "history.csv").write_text("my data\n")
    code, _, err = run(capsys, "tune", *args, "--out", str(mine))
    assert code == 2 and "not written by penps" in err
    assert (mine / "history.csv").read_text() == "my data\n"
    code, _, err = run(capsys, "tune", "--resume", str(tmp_path / "none"))
    assert code == 2 and "nothing to resume" in err


def test_study_verdict_names_a_winner_only_beyond_the_tie_margin() -> None:
    from penps_sim.experiments.tune_study import verdict

    assert verdict({"pidmc": 1.0, "pid": 1.015, "hebb": 1.5}, "x") == (
        "x: a tie within 2 % (PIDMC, Normal PID)"
    )
    assert verdict({"pidmc": 1.2, "pid": 1.0, "hebb": 1.5}, "x") == (
        "x: Normal PID wins, 16.7 % below PIDMC"
    )


def test_scheduler_without_distributed_is_a_clear_error(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch, no_runs: None
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if it were not installed
    code, _, err = run(capsys, "tune", *POOR, "--tune", "K=0.001:0.2", "--scheduler", "tcp://x:1")
    assert code == 2 and "pip install 'penps[dask]'" in err
    code, _, err = run(capsys, "tune", *POOR, "--tune", "K=0.001:0.2", "--scheduler", "tcp://x:1",
                       "--workers", "2")  # fmt: skip
    assert code == 2 and "not allowed with argument" in err


def test_workers_are_capped_at_what_the_work_and_the_cores_can_use(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from penps_sim.tuning import executors

    monkeypatch.setattr(executors, "usable_cores", lambda: 3)
    ex = executors.make_executor(100000, most=4, who="penps sim tune")
    assert isinstance(ex, executors.LocalPool) and ex.workers == 4
    assert capsys.readouterr().err == (
        "penps sim tune: --workers 100000: using 4 (4 runs at a time, 3 cores)\n"
    )
    assert executors.make_executor(100000, most=50).workers == 6  # 2 per core
    assert isinstance(executors.make_executor(7, most=1), executors.InProcess)
    capsys.readouterr()
    assert executors.make_executor(None, most=50).workers == 3  # the default: every core
    assert executors.make_executor(2, most=50).workers == 2
    assert isinstance(executors.make_executor(None, most=1), executors.InProcess)
    assert capsys.readouterr().err == ""  # not capped, or not asked for: nothing to say


def test_a_huge_worker_count_starts_no_more_than_the_cap(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from penps_sim.tuning import executors

    def pool(self: executors.LocalPool, workers: int) -> None:
        raise AssertionError(f"a pool of {workers} processes")  # the cap is 1: none at all

    monkeypatch.setattr(executors.LocalPool, "__init__", pool)
    monkeypatch.setattr(executors, "usable_cores", lambda: 1)
    monkeypatch.setattr(executors, "WORKERS_PER_CORE", 1)
    code, out, err = run(capsys, "tune", *POOR, "--T", "0.5", "--tune", "K=0.001:0.2:log",
                         "--budget", "4", "--workers", "100000", "--json")  # fmt: skip
    assert code == 0, err
    assert err == "penps sim tune: --workers 100000: using 1 (4 runs at a time, 1 core)\n"
    assert json.loads(out)["workers"] == 1
    code, out, err = run(capsys, "campaign", "--trajectory", "circle", "--T", "0.5", "--inner",
                         "pid", "--runs", "3", "--workers", "100000", "--json")  # fmt: skip
    assert code == 0, err
    assert err == "penps sim campaign: --workers 100000: using 1 (3 runs at a time, 1 core)\n"
