"""Commands of the full loop: track --inner/--backend/maps, table4, bench-loop, all."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from penps_sim.cli.main import main
from penps_sim.experiments import report

FIX = Path(__file__).parent / "fixtures" / "maps"
SMALL = str(FIX / "small.map")


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_track_full_loop_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "track", "--trajectory", "circle", "--T", "4", "--inner", "pid",
                       "--json")  # fmt: skip
    assert code == 0
    doc = json.loads(out)
    # ISE = int e^2 dt and ITSE = int t e^2 dt over 4 s: 0 < ITSE < 4 ISE; the final error is
    # one of the errors the maximum is taken over
    assert 0.0 < doc["ITSE"] < 4.0 * doc["ISE"]
    assert 0.0 <= doc["final_position_error"] <= doc["max_position_error"]
    assert doc["inner"] == "pid" and doc["backend"] == "equations" and doc["status"] == "ok"
    assert doc["final_position_error"] < 0.05 and doc["real_time_factor"] > 1.0


def test_track_without_inner_is_still_kinematic(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "track", "--trajectory", "circle", "--json")
    assert code == 0
    doc = json.loads(out)
    assert "metrics" in doc and "inner" not in doc  # penps_sim.loops.track's own summary


def test_track_on_a_map_with_plots(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "run.png"
    gif = tmp_path / "run.gif"
    code, out, _ = run(capsys, "track", "--trajectory", SMALL, "--pair", "S1", "--inner", "hebb",
                       "--plot", str(png), "--animate", str(gif), "--frames", "8")  # fmt: skip
    assert code == 0, out
    assert "small:S1->T1" in out and "ISE" in out
    assert png.stat().st_size > 10_000 and gif.stat().st_size > 5_000
    assert gif.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["track", "--trajectory", "circle", "--inner", "foo"], "unknown inner controller 'foo'"),
        (["track", "--trajectory", str(FIX / "bad_char.map"), "--inner", "pid"],
         "bad_char.map:4:3: unknown cell character 'x'"),
        (["track", "--trajectory", "circle", "--inner", "pid", "--loop-param", "gain=1"],
         "unknown loop parameter 'gain'"),
        (["table4", "--map", str(FIX / "ragged.map")], "ragged.map:4:5: row has 4 cells"),
        (["table4", "--map", str(FIX / "nope.map")], "nope.map: no such map file"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], words: str
) -> None:
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_table4_json(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, out, _ = run(capsys, "table4", "--map", SMALL, "--inner", "pid", "--inner", "hebb",
                       "--json", "--plot", str(tmp_path))  # fmt: skip
    assert code == 0
    doc = json.loads(out)
    assert set(doc["results"]) == {"S->T", "S1->T1"}
    for pair in doc["results"].values():
        assert set(pair) == {"pid", "hebb"}
        for m in pair.values():
            assert m["ISE"] > 0 and m["ITSE"] > 0 and m["final_position_error"] < 0.05
    assert doc["paper"]["pidmc"]["S->T"] == {"ISE": 4.85, "ITSE": 2.21}
    assert "not comparable" in doc["caveat"]
    assert len(doc["figures"]) == 4 and all(Path(f).stat().st_size > 0 for f in doc["figures"])


def test_bench_loop_json(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "bench-loop", "--seconds", "0.5", "--repeat", "1",
                       "--mujoco-seconds", "0", "--json")  # fmt: skip
    assert code == 0
    doc = json.loads(out)
    hand = doc["loop"]["pidmc-hand"]["record"]  # keyed by the controllers' names
    assert hand["real_time_factor"] > 0 and hand["ns_per_sample"] > 0
    assert doc["loop"]["pidmc"]["record"]["inner_steps_per_sample"] > 2  # ENPS steps, both


def test_all_writes_a_report(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    experiments = (*report.EXPERIMENTS[:1], ("missing", "penps_sim.no_such_module"))
    monkeypatch.setattr(report, "EXPERIMENTS", experiments)
    code, out, _ = run(capsys, "all", "--plot", str(tmp_path))
    assert code == 0
    text = (tmp_path / "report.md").read_text()
    assert "## table1" in text and "](table1/" in text  # its table and its figures
    assert "*Skipped: module `penps_sim.no_such_module` is not present" in text
