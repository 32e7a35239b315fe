"""``penps sim campaign``: drawn scenarios, statistics, failures, the CSV, --resume."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from penps_sim.cli.main import main
from penps_sim.tuning import campaign
from penps_sim.tuning.state import read_csv

BASE = ["campaign", "--trajectory", "circle", "--T", "2", "--runs", "4", "--inner", "pid,hebb",
        "--workers", "1"]  # fmt: skip


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_draws_depend_on_seed_and_run_only() -> None:
    a = campaign.draw(0, 3, 10.0)
    assert a == campaign.draw(0, 3, 10.0)
    assert a != campaign.draw(0, 4, 10.0) and a != campaign.draw(1, 3, 10.0)
    assert 0.0 <= a["dI"] <= 0.35 and -0.5 <= a["dm"] <= 1.25
    assert a["t_m0"] + 1.0 <= a["t_m1"] <= a["t_m0"] + 3.0
    assert abs(a["dx"]) <= 0.1 and abs(a["dtheta"]) <= 0.2


def test_statistics_and_failures_of_rows() -> None:
    from penps_sim.tuning.evaluation import Outcome

    def row(inner: str, i: int, ise: float, failed: bool = False, off: bool = False):
        m = {k: (math.inf if failed else ise) for k in campaign.RESULT_COLUMNS}
        o = Outcome(2e6 if failed else ise, failed, "penalty (x)" if failed else "ok", m)
        return campaign.Row(inner, i, "circle", {}, o, off)

    rows = [row("a", i, float(i + 1)) for i in range(19)] + [row("a", 19, 0.0, failed=True)]
    rows += [row("b", 0, 5.0, off=True)]
    st = campaign.statistics(rows, "ISE")
    assert st["a"]["runs"] == 20 and st["a"]["failures"] == 1 and st["a"]["diverged"] == 1
    assert st["a"]["mean"] == 10.0 and st["a"]["median"] == 10.0 and st["a"]["max"] == 19.0
    assert st["a"]["p95"] == pytest.approx(18.1)
    assert st["b"] == {"runs": 1, "failures": 1, "diverged": 0, "off_target": 1, "mean": 5.0,
                       "median": 5.0, "p95": 5.0, "max": 5.0}  # fmt: skip


def test_campaign_writes_every_run_and_resumes(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "c"
    code, text, err = run(capsys, *BASE, "--out", str(out), "--plot", str(tmp_path), "--json")
    assert code == 0, err
    doc = json.loads(text)
    rows = read_csv(out / "runs.csv")
    assert len(rows) == 8 and {r["inner"] for r in rows} == {"pid", "hebb"}
    # the same scenario for both controllers (a paired comparison)
    for i in range(4):
        pid, hebb = (next(r for r in rows if r["inner"] == c and r["run"] == str(i))
                     for c in ("pid", "hebb"))  # fmt: skip
        assert all(pid[k] == hebb[k] for k in campaign.DRAWN)
    ise = sorted(float(r["ISE"]) for r in rows if r["inner"] == "pid")
    st = doc["statistics"]["pid"]
    assert st["max"] == ise[-1] and st["runs"] == 4
    assert st["failures"] == sum(r["failed"] == "1" for r in rows if r["inner"] == "pid")
    assert (tmp_path / "campaign_box.png").stat().st_size > 5000
    # an interrupted campaign (two rows lost) is completed by --resume with the same numbers
    lines = (out / "runs.csv").read_text().splitlines()
    (out / "runs.csv").write_text("\n".join(lines[:-2]) + "\n")
    state = json.loads((out / "state.json").read_text())
    code, text, err = run(capsys, "campaign", "--resume", str(out), "--workers", "1", "--json")
    assert code == 0, err
    assert json.loads(text)["statistics"] == doc["statistics"]
    assert state["config"]["inner"] == ["pid", "hebb"]
    assert read_csv(out / "runs.csv") == rows


def test_bad_campaign_input(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run(capsys, "campaign", "--trajectory", "circle", "--inner", "pid,pid")
    assert code == 2 and "distinct" in err
    code, _, err = run(capsys, "campaign", "--trajectory", "circle", "--inner", "pid,bogus")
    assert code == 2 and "unknown inner controller 'bogus'" in err
    code, _, err = run(capsys, "campaign", "--inner", "pid")
    assert code == 2 and "--trajectory" in err
