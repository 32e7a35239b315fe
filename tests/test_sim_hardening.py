"""Audit findings on the ``penps sim`` commands: no tracebacks, exit codes, never overwriting a
user's file, no silently ignored options, metrics labelled as integrals."""

from __future__ import annotations

import argparse
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from numba import njit

from penps_sim import outputs
from penps_sim.cli import main as cli
from penps_sim.experiments import report
from penps_sim.loops import closed_loop as cl

FIX = Path(__file__).parent / "fixtures" / "maps"


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(err: str, *words: str) -> None:
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for w in words:
        assert w in err, (w, err)


# ------------------------------------------------------------------ 1. no tracebacks


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["table1", "--plot", "/proc/x"], ["--plot /proc/x"]),
        (["table1", "--dt", "1e9"], ["dt"]),
        (["bench-kinematic", "--T-python", "1e-7"], ["--T-python", ">= 0.002"]),
        (["bench-kinematic", "--T", "nan"], ["argument --T:"]),
        (["track", "--trajectory", "circle", "--plot", "/tmp"], ["is a folder"]),
        (["track", "--trajectory", "circle", "--inner", "pid", "--animate", "/tmp"],
         ["--animate /tmp", "is a folder"]),
        (["track", "--trajectory", "circle", "--inner", "pid", "--animate", "x.mp4"],
         ["--animate x.mp4", ".gif"]),
    ],
)  # fmt: skip
def test_bad_arguments_are_one_line_exit_2(
    capsys: pytest.CaptureFixture[str], argv: list[str], words: list[str]
) -> None:
    code, _, err = run(capsys, *argv)
    assert code == 2
    one_line_error(err, *words)


@pytest.mark.parametrize("command", ["table1", "table4", "all", "robust"])
def test_plot_dir_that_is_a_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, command: str
) -> None:
    f = tmp_path / "existing.png"
    f.write_bytes(b"mine")
    code, _, err = run(capsys, command, "--plot", str(f))
    assert code == 2
    one_line_error(err, "is a file, expected a folder")
    assert f.read_bytes() == b"mine"


def test_plot_dir_with_missing_parent(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    code, _, err = run(capsys, "table1", "--plot", str(tmp_path / "no" / "figs"))
    assert code == 2
    one_line_error(err, f"folder {tmp_path / 'no'} does not exist")
    assert not (tmp_path / "no").exists()


def _fake_module(monkeypatch: pytest.MonkeyPatch, name: str, register) -> None:  # noqa: ANN001
    mod = types.ModuleType(name)
    mod.register = register  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, name, mod)
    monkeypatch.setattr(cli, "SUBCOMMANDS", [*cli.SUBCOMMANDS, name])


@pytest.mark.parametrize(
    ("exc", "code", "words"),
    [
        (FileNotFoundError(2, "No such file or directory", "/x/y"), 2, "/x/y: No such file"),
        (ValueError("bad value\nsecond line"), 2, "bad value second line"),
        (RuntimeError("it broke"), 1, "run failed: it broke"),
        (ZeroDivisionError("float division by zero"), 1, "run failed"),
    ],
)
def test_handler_exceptions_become_one_line(
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    exc: Exception,
    code: int,
    words: str,
) -> None:
    def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
        def handler(args: argparse.Namespace) -> int:
            raise exc

        sub.add_parser("boom").set_defaults(handler=handler)

    _fake_module(monkeypatch, "penps_sim._test_boom", register)
    got, _, err = run(capsys, "boom")
    assert got == code
    one_line_error(err, words)


def test_a_failing_register_does_not_break_the_others(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
        sub.add_parser("half")  # added, then the module fails before setting its handler
        raise KeyError("oops")

    _fake_module(monkeypatch, "penps_sim._test_broken", register)
    code, out, err = run(capsys, "track", "--trajectory", "circle", "--T", "1")
    assert code == 0 and "ISE" in out
    assert "warning: commands of penps_sim._test_broken unavailable" in err
    code, _, err = run(capsys, "half")
    assert code == 2 and "invalid choice" in err  # the half-registered command is gone


# ------------------------------------------------------------------ 2. exit codes


def test_diverged_kinematic_track_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "track", "--trajectory", "circle", "--T", "1",
                       "--kinematic", "feedforward", "--singular", "raw")  # fmt: skip
    assert code == 1 and "DIVERGED" in out


@njit(cache=False)
def _failing_sample(buf, ibuf, inputs, outputs):  # noqa: ANN001, ANN202
    buf[0] += 1.0
    outputs[0] = 0.0
    return -1 if buf[0] > 50.0 else 1


def test_failed_full_loop_track_exits_1(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    def make() -> cl.InnerKernel:
        buf = np.zeros(1)

        def reset() -> None:
            buf[0] = 0.0

        return cl.InnerKernel("failing", _failing_sample, buf, np.zeros(8, np.uint64), reset)

    from penps_sim.control.inner import INNER

    monkeypatch.setitem(INNER, "failing", make)
    code, out, _ = run(capsys, "track", "--trajectory", "circle", "--T", "1", "--inner", "failing")
    assert code == 1 and "FAILED" in out


# ------------------------------------------------------------------ 3. never overwrite


def test_all_refuses_a_report_penps_did_not_write(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(report, "EXPERIMENTS", ())
    mine = tmp_path / "report.md"
    mine.write_text("# my notes\n")
    code, _, err = run(capsys, "all", "--plot", str(tmp_path))
    assert code == 2
    one_line_error(err, "report.md", "--force")
    assert mine.read_text() == "# my notes\n"
    # --force replaces it; afterwards it is penps's own and a re-run needs no --force.
    assert run(capsys, "all", "--plot", str(tmp_path), "--force")[0] == 0
    assert mine.read_text().splitlines()[0] == outputs.REPORT_MARKER
    assert run(capsys, "all", "--plot", str(tmp_path))[0] == 0


@pytest.mark.parametrize(
    ("name", "words"),
    [
        ("mine.txt", "expected a file name ending in .png"),
        ("exists.png", "file exists; use --force"),
        ("nodir/run.png", "does not exist"),
    ],
)
def test_track_plot_file_rule(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, name: str, words: str
) -> None:
    (tmp_path / "mine.txt").write_text("keep")
    (tmp_path / "exists.png").write_bytes(b"keep")
    code, _, err = run(capsys, "track", "--trajectory", "circle", "--T", "1",
                       "--plot", str(tmp_path / name))  # fmt: skip
    assert code == 2
    one_line_error(err, words)
    assert (tmp_path / "mine.txt").read_text() == "keep"
    assert (tmp_path / "exists.png").read_bytes() == b"keep"
    assert not (tmp_path / "nodir").exists()


def test_track_plot_force_replaces(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    png = tmp_path / "exists.png"
    png.write_bytes(b"keep")
    code, _, _ = run(capsys, "track", "--trajectory", "circle", "--T", "1",
                     "--plot", str(png), "--force")  # fmt: skip
    assert code == 0 and png.read_bytes()[:4] == b"\x89PNG"
    assert outputs.written_by_penps(png)


def test_folder_output_keeps_a_users_file(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    # table3: the cheapest experiment that writes a folder of figures
    code, _, _ = run(capsys, "table3", "--plot", str(tmp_path))
    assert code == 0 and outputs.written_by_penps(tmp_path / "fig6a_step.png")
    assert run(capsys, "table3", "--plot", str(tmp_path))[0] == 0  # its own files: replaced
    (tmp_path / "fig6a_step.png").write_bytes(b"a user's picture")
    code, _, err = run(capsys, "table3", "--plot", str(tmp_path))
    assert code == 2
    one_line_error(err, "fig6a_step.png", "penps did not write", "--force")
    assert (tmp_path / "fig6a_step.png").read_bytes() == b"a user's picture"


def test_gif_carries_the_marker(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    gif = tmp_path / "run.gif"
    code, _, _ = run(capsys, "track", "--trajectory", "circle", "--T", "0.5", "--inner", "pid",
                     "--animate", str(gif), "--frames", "3")  # fmt: skip
    assert code == 0 and gif.read_bytes()[:3] == b"GIF" and outputs.written_by_penps(gif)


# ------------------------------------------------------------------ 4. ignored options


@pytest.mark.parametrize(
    ("extra", "words"),
    [
        (["--animate", "x.gif"], "--animate needs the full loop"),
        (["--pair", "S1"], "--pair needs a map trajectory"),
        (["--speed", "1"], "--speed needs a map trajectory"),
        (["--inner", "pid", "--frames", "5"], "--frames needs --animate"),
        (["--inner", "pid", "--animate", "x.gif", "--frames", "0"], "at least 2 frames"),
        (["--inner", "pid", "--animate", "x.gif", "--frames", "-3"], "at least 2 frames"),
    ],
)
def test_options_are_not_silently_ignored(
    capsys: pytest.CaptureFixture[str], extra: list[str], words: str
) -> None:
    code, _, err = run(capsys, "track", "--trajectory", "circle", "--T", "1", *extra)
    assert code == 2
    one_line_error(err, words)


def test_help_says_what_needs_what(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "track", "--help")
    assert code == 0
    flat = " ".join(out.split())
    assert "map trajectories only (an error otherwise)" in flat
    assert "an error without --inner, --backend or a map" in flat


# ------------------------------------------------------------------ 8. integral or sum


def test_track_loop_lines_say_integral(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "track", "--trajectory", "circle", "--T", "1", "--inner", "pid")
    assert code == 0
    ise = next(ln for ln in out.splitlines() if "ISE " in ln and "ITSE" not in ln)
    itse = next(ln for ln in out.splitlines() if "ITSE" in ln)
    assert "integral" in ise and "integral" in itse


def test_table4_columns_say_integral(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = run(capsys, "table4", "--map", str(FIX / "small.map"), "--inner", "pid")
    assert code == 0
    header = out.splitlines()[1]
    assert "S->T ISE (integral)" in header and "S->T ITSE (integral)" in header
    assert "sum over samples times dt" in out
