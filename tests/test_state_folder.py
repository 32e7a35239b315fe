"""The state folder of ``penps sim tune`` and ``campaign`` read back by ``--resume`` and
claimed by ``--out``: whatever penps did not write there (a damaged, foreign or binary file)
is one line naming the file, and the line where there is one; never a traceback, never a run."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
from test_tune import no_runs, run  # noqa: F401 - no_runs: a fixture, used by name

from penps_sim.cli.main import main

TUNE = ["tune", "--trajectory", "circle", "--T", "0.5", "--inner", "pid",
        "--tune", "K=0.001:0.2:log", "--budget", "4", "--workers", "1"]  # fmt: skip
CAMPAIGN = ["campaign", "--trajectory", "circle", "--T", "0.5", "--inner", "pid", "--runs", "2",
            "--workers", "1"]  # fmt: skip


@pytest.fixture(scope="module")
def states(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A finished tune and a finished campaign, each with its state folder."""
    root = tmp_path_factory.mktemp("states")
    for kind, argv in (("tune", TUNE), ("campaign", CAMPAIGN)):
        assert main([*argv, "--out", str(root / kind), "--json"]) == 0
    return {"tune": root / "tune", "campaign": root / "campaign"}


def _config(key: str, value: object) -> Callable[[Path], None]:
    def change(folder: Path) -> None:
        doc = json.loads((folder / "state.json").read_text())
        doc["config"][key] = value
        (folder / "state.json").write_text(json.dumps(doc))

    return change


def _line(table: str, n: int, text: str) -> Callable[[Path], None]:
    def change(folder: Path) -> None:
        lines = (folder / table).read_text().splitlines()
        lines[n - 1] = text
        (folder / table).write_text("\n".join(lines) + "\n")

    return change


def _write(name: str, data: bytes) -> Callable[[Path], None]:
    return lambda folder: (folder / name).write_bytes(data)


BINARY = bytes(range(255, -1, -1)) * 2  # 0xff first: not UTF-8 from its first byte
GARBAGE = b"garbage\n1,2\n"
CASES = [
    ("tune", _write("history.csv", GARBAGE), "history.csv:1: not a table penps wrote"),
    ("tune", _write("history.csv", BINARY), "history.csv:1: not UTF-8 text"),
    ("tune", _write("history.csv", b"# written by penps sim tune\ngeneration,index\n0,1\n"),
     "history.csv:2: expected the header generation,index,x:inner.K,value,failures"),
    ("tune", _line("history.csv", 3, "0,0,abc,1.5,0"),
     "history.csv:3: x:inner.K 'abc' is not a number"),
    ("tune", _line("history.csv", 4, "-1,1,0.01,1.5,0"), "history.csv:4: generation '-1' is not"),
    ("tune", _line("history.csv", 5, "0,2,0.01"), "history.csv:5: 3 fields, expected 5"),
    ("tune", _write("state.json", b"[1,2,3]"), "state.json: not the state of a tune run"),
    ("tune", _write("state.json", BINARY), "state.json: not UTF-8 text"),
    ("tune", _write("state.json", b'{"a":\n'), "state.json:2:1: not JSON"),
    ("tune", _config("trajectory", 5), "state.json: setting trajectory 5 is not of type list[str]"),
    ("tune", _config("budget", -3), "state.json: setting budget -3: expected a whole number"),
    ("tune", _config("metric", "zz"), "state.json: setting metric 'zz' is not one of ISE"),
    ("campaign", _write("runs.csv", BINARY), "runs.csv:1: not UTF-8 text"),
    ("campaign", _write("runs.csv", GARBAGE), "runs.csv:1: not a table penps wrote"),
    ("campaign", _write("state.json", b"[1]"), "state.json: not the state of a campaign run"),
]  # fmt: skip


@pytest.mark.parametrize(("kind", "damage", "message"), CASES)
@pytest.mark.usefixtures("no_runs")
def test_a_damaged_state_is_one_line_naming_the_file(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    states: dict[str, Path],
    kind: str,
    damage: Callable[[Path], None],
    message: str,
) -> None:
    folder = tmp_path / "x"
    shutil.copytree(states[kind], folder)
    damage(folder)
    code, out, err = run(capsys, kind, "--resume", str(folder), "--workers", "1")
    assert code == 2 and out == ""
    assert f"--resume {folder}: {folder}/{message}" in err, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def _campaign_row(folder: Path, **cells: str) -> None:
    lines = (folder / "runs.csv").read_text().splitlines()
    header = lines[1].split(",")
    row = lines[2].split(",")
    for k, v in cells.items():
        row[header.index(k)] = v
    lines[2] = ",".join(row)
    (folder / "runs.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("cells", "message"),
    [
        ({"inner": "hebb"}, "runs.csv:3: run hebb 0 on circle is not a run of this campaign"),
        ({"run": "7"}, "runs.csv:3: run pid 7 on circle is not a run of this campaign"),
        ({"dI": "0.5"}, "runs.csv:3: run 0's scenario is not the one seed 0 draws"),
        ({"diverged": "yes"}, "runs.csv:3: diverged 'yes' is not 0 or 1"),
        ({"ISE": "x"}, "runs.csv:3: ISE 'x' is not a number"),
    ],
)
@pytest.mark.usefixtures("no_runs")
def test_a_campaign_row_that_is_not_of_this_campaign_is_named(
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    states: dict[str, Path],
    cells: dict[str, str],
    message: str,
) -> None:
    folder = tmp_path / "x"
    shutil.copytree(states["campaign"], folder)
    _campaign_row(folder, **cells)
    code, _, err = run(capsys, "campaign", "--resume", str(folder), "--workers", "1")
    assert code == 2 and f"{folder}/{message}" in err, err
    assert len(err.strip().splitlines()) == 1


def test_an_intact_state_still_resumes(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, states: dict[str, Path]
) -> None:
    for kind in ("tune", "campaign"):
        folder = tmp_path / kind
        shutil.copytree(states[kind], folder)
        before = (folder / ("history.csv" if kind == "tune" else "runs.csv")).read_text()
        code, _, err = run(capsys, kind, "--resume", str(folder), "--workers", "1", "--json")
        assert code == 0, err
        assert (folder / ("history.csv" if kind == "tune" else "runs.csv")).read_text() == before


@pytest.mark.parametrize("argv", [TUNE, CAMPAIGN], ids=["tune", "campaign"])
@pytest.mark.usefixtures("no_runs")
def test_out_refuses_a_folder_holding_a_file_penps_did_not_write(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, argv: list[str]
) -> None:
    folder = tmp_path / "mine"
    folder.mkdir()
    (folder / "notes.txt").write_text("my notes\n")
    code, _, err = run(capsys, *argv, "--out", str(folder))
    assert code == 2
    assert f"--out {folder}: holds notes.txt, not written by penps" in err and "--force" in err
    (folder / "data").mkdir()
    code, _, err = run(capsys, *argv, "--out", str(folder))
    assert code == 2 and "holds data (and 1 more), not written by penps" in err
    assert sorted(p.name for p in folder.iterdir()) == ["data", "notes.txt"]


def test_out_accepts_penps_own_files_and_force_writes_beside_a_users(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    folder = tmp_path / "figs"
    folder.mkdir()
    (folder / "tune_convergence.png").write_bytes(b"\x89PNG tEXtSoftware\x00penps sim")
    code, _, err = run(capsys, *TUNE, "--out", str(folder), "--json")
    assert code == 0, err
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("my notes\n")
    code, _, err = run(capsys, *TUNE, "--out", str(tmp_path / "mine"), "--force", "--json")
    assert code == 0, err
    assert (tmp_path / "mine" / "notes.txt").read_text() == "my notes\n"
    assert (tmp_path / "mine" / "state.json").is_file()
