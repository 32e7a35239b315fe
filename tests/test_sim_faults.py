"""Faults at ``penps sim``'s command line: Ctrl-C, a disabled jit, a damaged kernel cache, runs
too long for memory, values that would hang, strict JSON, outputs; each ends in one line and
the right exit code (or works), never a traceback."""

from __future__ import annotations

import argparse
import json
import os
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_faults import interruptible

SIM = [sys.executable, "-m", "penps.cli", "sim"]


def sim(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*SIM, *argv], capture_output=True, text=True, timeout=600, env=env)


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def in_process(capsys, *argv: str) -> tuple[int, str, str]:
    from penps_sim.cli.main import main

    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def strict(text: str):
    def refuse(name: str):
        raise AssertionError(f"{name} is not JSON")

    return json.loads(text, parse_constant=refuse)


def without_timing(doc: dict) -> dict:
    return {k: v for k, v in doc.items() if k not in ("real_time_factor", "wall_time_s")}


# ------------------------------------------------------------------------------ Ctrl-C


def test_ctrl_c_in_sim_all_exits_130_with_one_line(tmp_path) -> None:
    p = subprocess.Popen([*SIM, "all", "--plot", str(tmp_path / "report")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=interruptible)  # fmt: skip
    assert p.stderr is not None
    first = p.stderr.readline()  # the first experiment has started
    assert first.startswith("penps sim all: [1/"), first
    time.sleep(1)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=240)
    assert p.returncode == 130, err
    assert one_line(err) == "penps sim: interrupted"
    assert not (tmp_path / "report" / "report.md").exists()


def test_ctrl_c_while_writing_a_gif_keeps_the_old_one(tmp_path) -> None:
    gif = tmp_path / "run.gif"
    gif.write_bytes(b"GIF89a the previous animation")
    p = subprocess.Popen([*SIM, "track", "--trajectory", "circle", "--T", "3", "--inner",
                          "pidmc-hand", "--animate", str(gif), "--frames", "400", "--force"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=interruptible)  # fmt: skip
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:  # the GIF's temporary file exists: it is being drawn
        if any(f.name.startswith(".run.gif.") for f in tmp_path.iterdir()):
            break
        time.sleep(0.05)
    else:
        p.kill()
        pytest.fail("the GIF was never started")
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=240)
    assert p.returncode == 130, err
    assert one_line(err) == "penps sim: interrupted"
    assert gif.read_bytes() == b"GIF89a the previous animation"
    assert [f.name for f in tmp_path.iterdir()] == ["run.gif"]  # no temporary file left


def test_ctrl_c_before_the_first_gif_frame_is_one_line(capsys, tmp_path, monkeypatch) -> None:
    from matplotlib.animation import PillowWriter

    def interrupt(self: PillowWriter, **kwargs: object) -> None:
        raise KeyboardInterrupt  # as a Ctrl-C arriving before any frame was grabbed

    monkeypatch.setattr(PillowWriter, "grab_frame", interrupt)
    gif = tmp_path / "run.gif"
    gif.write_bytes(b"GIF89a the previous animation")
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--inner",
                              "pid", "--animate", str(gif), "--frames", "3", "--force")  # fmt: skip
    assert code == 130 and one_line(err) == "penps sim: interrupted"
    assert gif.read_bytes() == b"GIF89a the previous animation"
    assert [f.name for f in tmp_path.iterdir()] == ["run.gif"]


# ------------------------------------------------------------------- NUMBA_DISABLE_JIT=1


@pytest.mark.parametrize(
    "argv",
    [
        ["table3", "--json"],
        ["track", "--trajectory", "circle", "--T", "2", "--inner", "pidmc", "--json"],
    ],
    ids=["table3", "track-pidmc"],
)
def test_disabled_jit_runs_the_same_numbers_in_python(argv) -> None:
    plain = sim(*argv, env=dict(os.environ, NUMBA_DISABLE_JIT="1"))
    assert plain.returncode == 0, plain.stderr
    assert plain.stderr == ""
    jitted = sim(*argv)
    assert jitted.returncode == 0, jitted.stderr
    assert without_timing(strict(plain.stdout)) == without_timing(strict(jitted.stdout))


# ------------------------------------------------------------------ damaged kernel cache


def _damage_and_rerun(tmp_path: Path, *args: str) -> None:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"),
               PENPS_CACHE=str(tmp_path / "penps"))  # fmt: skip
    first = sim(*args, env=env)
    assert first.returncode == 0, first.stderr
    index = [*(tmp_path / "numba").rglob("*.nbi"), *(tmp_path / "numba").rglob("*.nbc")]
    assert len(index) >= 6  # the simulator's own njit(cache=True) kernels
    for p in index:
        os.truncate(p, 20)
    second = sim(*args, env=env)
    assert second.returncode == 0, second.stderr
    assert without_timing(strict(second.stdout)) == without_timing(strict(first.stdout))
    line = one_line(second.stderr)
    assert "compiled-code cache" in line and "damaged" in line and "rebuilding" in line
    third = sim(*args, env=env)
    assert third.returncode == 0 and third.stderr == ""  # rebuilt: nothing more to say


def test_damaged_kernel_cache_of_the_simulator_is_rebuilt(tmp_path) -> None:
    _damage_and_rerun(tmp_path, "track", "--trajectory", "circle", "--T", "0.5", "--json")


@pytest.mark.slow
def test_damaged_cache_of_the_full_loop_is_rebuilt(tmp_path) -> None:
    _damage_and_rerun(tmp_path, "track", "--trajectory", "circle", "--T", "0.5", "--inner",
                      "pidmc", "--json")  # fmt: skip


# -------------------------------------------------------------------------------- outputs


def test_written_figures_get_the_usual_mode(capsys, tmp_path) -> None:
    png = tmp_path / "run.png"
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--plot",
                              str(png))  # fmt: skip
    assert code == 0, err
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(png).st_mode) == 0o666 & ~umask  # not a temporary file's 0600


def test_a_replaced_figure_keeps_its_mode(capsys, tmp_path) -> None:
    png = tmp_path / "run.png"
    png.write_bytes(b"mine")
    os.chmod(png, 0o640)
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--plot",
                              str(png))  # fmt: skip
    assert code == 2 and "--force" in one_line(err) and png.read_bytes() == b"mine"
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--plot",
                              str(png), "--force")  # fmt: skip
    assert code == 0, err
    assert png.read_bytes()[:4] == b"\x89PNG" and stat.S_IMODE(os.stat(png).st_mode) == 0o640
    assert [f.name for f in tmp_path.iterdir()] == ["run.png"]


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder this process cannot create a file in: a chmod 0555 one, or as root (whom
    permissions do not stop) the kernel's /sys."""
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o555)
    for folder in (ro, Path("/sys")):
        try:
            (folder / ".probe").touch()
        except OSError:
            return folder
        (folder / ".probe").unlink()
    pytest.skip("no folder here refuses new files")


@pytest.mark.parametrize(
    ("option", "name"), [("--plot", "run.png"), ("--animate", "run.gif")]
)  # fmt: skip
def test_a_read_only_folder_is_named_not_a_temporary_file(capsys, tmp_path, option, name) -> None:
    folder = _read_only_folder(tmp_path)
    target = folder / name
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--inner",
                              "pid", option, str(target))  # fmt: skip
    assert code == 2
    line = one_line(err)
    assert f"{option} {target}: cannot write into folder {folder}:" in line
    assert f".{name}." not in line  # the temporary file's name


def test_a_folder_made_read_only_during_the_run_is_named(tmp_path, monkeypatch) -> None:
    import tempfile

    from penps_sim import outputs

    def refuse(prefix: str = "", suffix: str = "", dir: str | None = None) -> tuple[int, str]:
        raise PermissionError(13, "Permission denied", f"{dir}/{prefix}x1y2z3{suffix}")

    target = tmp_path / "fig.png"
    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(outputs.OutputError) as info:
        outputs.Outputs().write(target, lambda tmp: None, "--plot")
    assert str(info.value) == (
        f"--plot {target}: cannot write into folder {tmp_path}: Permission denied"
    )
    monkeypatch.undo()

    def fail(tmp: str) -> None:
        raise OSError(28, "No space left on device", tmp)

    with pytest.raises(outputs.OutputError, match=r"fig.png: cannot write: No space left"):
        outputs.Outputs().write(target, fail, "--plot")
    assert list(tmp_path.iterdir()) == []  # the temporary file removed


# ---------------------------------------------------------------- runs too long, hangs


@pytest.mark.parametrize("extra", [[], ["--inner", "pidmc"]], ids=["kinematic", "full-loop"])
def test_a_run_too_long_for_memory_is_refused_before_it_starts(capsys, extra) -> None:
    code, out, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1e9", *extra)
    assert code == 2 and out == ""
    line = one_line(err)
    assert "1e+12 samples" in line and "TB of memory" in line and "available" in line


def test_a_csv_spanning_too_long_is_refused_at_its_last_line(capsys, tmp_path) -> None:
    csv = tmp_path / "long.csv"
    csv.write_text("t,x,y,theta\n0,0,0,0\n1e9,1,0,0\n")
    code, _, err = in_process(capsys, "track", "--trajectory", str(csv))
    assert code == 2 and f"{csv}:3:" in one_line(err) and "of memory" in err


def test_a_planned_path_too_slow_for_memory_is_refused(capsys) -> None:
    code, _, err = in_process(capsys, "track", "--trajectory", "lane", "--speed", "1e-9")
    assert code == 2 and "of memory" in one_line(err)


def test_memory_estimate_uses_what_is_available(monkeypatch) -> None:
    from penps_sim.world import trajectories as tr

    monkeypatch.setattr(tr, "available_memory", lambda: 10 * 10**9)
    assert tr.sample_count(10.0, 1e-3) == 10001
    assert tr.circle(10.0).n == 10001
    with pytest.raises(ValueError, match=r"24.0 GB of memory, and 10.0 GB is available"):
        tr.sample_count(1e5, 1e-3)  # the CSV spanning 1e5 s that took 18 GB
    monkeypatch.setattr(tr, "available_memory", lambda: None)  # unknown: nothing refused
    assert tr.sample_count(1e5, 1e-3) == 100_000_001


def test_too_many_gif_frames_are_refused(capsys, tmp_path) -> None:
    gif = str(tmp_path / "a.gif")
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--inner", "pidmc",
                              "--animate", gif, "--frames", "1000000")  # fmt: skip
    assert code == 2 and "at most 1000 frames" in one_line(err)
    from penps_sim.plotting.runs import animate_run

    with pytest.raises(ValueError, match="2 to 1000 frames"):
        animate_run(None, gif, max_frames=5000)  # type: ignore[arg-type]


def test_a_long_gif_shows_its_progress(capsys, tmp_path, monkeypatch) -> None:
    from penps import progress

    monkeypatch.setattr(progress, "DELAY", 0.0)
    monkeypatch.setattr(progress, "EVERY_PLAIN", 0.0)
    gif = tmp_path / "a.gif"
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "0.5",
                              "--inner", "pidmc-hand", "--animate", str(gif), "--frames",
                              "5")  # fmt: skip
    assert code == 0, err
    lines = err.splitlines()
    assert lines and lines[-1].startswith("penps: 5/5 frames (100.0%)"), err
    assert gif.read_bytes()[:6] == b"GIF89a"


@pytest.mark.parametrize("value", ["1e9", "1.5", "0", "1001"])
def test_substeps_must_be_a_whole_number_in_range(capsys, value) -> None:
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--inner",
                              "pidmc", "--loop-param", f"substeps={value}")  # fmt: skip
    assert code == 2 and "substeps" in one_line(err)
    from penps_sim.loops import closed_loop as cl

    assert cl.loop_params("pidmc", substeps=4)[cl.SUBSTEPS] == 4.0
    assert cl.loop_params("pidmc", substeps=1000)[cl.SUBSTEPS] == 1000.0


# ----------------------------------------------------------------- silently accepted input


@pytest.mark.parametrize(
    ("law", "param"),
    [("classic", "eta1=0.2"), ("classic", "mu2=1"), ("feedforward", "k1=2")],
)
def test_param_the_law_does_not_read_is_an_error(capsys, law, param) -> None:
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1",
                              "--kinematic", law, "--param", param)  # fmt: skip
    name = param.split("=")[0]
    line = one_line(err)
    assert code == 2 and f"the {law} law does not use {name}" in line
    assert "its parameters: " in line
    code, _, _ = in_process(capsys, "track", "--trajectory", "circle", "--T", "1",
                            "--kinematic", "integrated", "--param", param)  # fmt: skip
    assert code == 0


def test_eps_of_the_classic_law_is_an_error(capsys) -> None:
    code, _, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1",
                              "--kinematic", "classic", "--eps", "0.2")  # fmt: skip
    assert code == 2 and "the classic law does not use eps" in one_line(err)


# ------------------------------------------------------------------------------- --json


def test_json_of_a_diverged_run_is_strict_with_a_status(capsys) -> None:
    raw = ["--kinematic", "feedforward", "--singular", "raw", "--json"]
    code, out, _ = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", *raw)
    assert code == 1
    doc = strict(out)
    assert doc["status"] == "diverged" and doc["diverged"] is True and doc["samples"] == 0
    assert doc["metrics"]["ise_integral"] is None
    assert doc["final_error"] == {"xe": None, "ye": None, "the": None}
    code, out, _ = in_process(capsys, "track", "--trajectory", "circle", "--T", "1", "--json")
    assert code == 0 and strict(out)["status"] == "ok"


def test_json_of_a_full_loop_with_infinite_metrics_is_strict(capsys) -> None:
    code, out, err = in_process(capsys, "track", "--trajectory", "circle", "--T", "1",
                                "--inner", "pidmc-hand", "--start", "1e308,1e308,0",
                                "--json")  # fmt: skip
    assert code == 0 and err == ""  # no numpy warning either
    doc = strict(out)
    assert doc["ISE"] is None and doc["ITSE"] is None


def test_to_json_turns_non_finite_numbers_into_null() -> None:
    import numpy as np

    from penps_sim.outputs import to_json

    doc = {"a": float("inf"), "b": [float("nan"), 1.5, np.float64(-np.inf)], "c": "x",
           "d": np.array([1.0, np.nan]), "e": np.int64(3)}  # fmt: skip
    assert strict(to_json(doc)) == {"a": None, "b": [None, 1.5, None], "c": "x",
                                    "d": [1.0, None], "e": 3}  # fmt: skip


# ------------------------------------------------------------------ sim all, help texts


def test_sim_all_says_a_line_as_each_experiment_starts(capsys, tmp_path) -> None:
    code, out, err = in_process(capsys, "all", "--plot", str(tmp_path / "rep"), "--only",
                                "table1")  # fmt: skip
    assert code == 0, err
    assert err.splitlines() == ["penps sim all: [1/1] table1 (0 s so far)"]
    assert out.strip() == f"wrote {tmp_path / 'rep' / 'report.md'}"


def test_sim_all_help_lists_everything_it_runs(capsys) -> None:
    from penps_sim.experiments.base import EXPERIMENTS, load

    code, out, _ = in_process(capsys, "all", "--help")
    assert code == 0
    for name, module in EXPERIMENTS:
        assert f"  {name}: {load(module).title.split()[0]}" in out  # the epilog


def test_trajectory_help_names_maps_and_shipped_maps(capsys) -> None:
    code, out, _ = in_process(capsys, "track", "--help")
    text = " ".join(out.split())
    assert "a map file (*.map) or a shipped map (lane, pillars" in text
    assert "GIF frames, 2 to 1000 (default 120" in text


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    from penps_sim.cli.main import build_parser

    parser = build_parser()
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_every_option_has_help_and_shows_its_default() -> None:
    for command, parser in _subparsers().items():
        text = " ".join(parser.format_help().split())
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"{command} {action.option_strings} has no help"
            d = action.default
            if d is None or d is False or d == [] or not action.option_strings:
                continue
            shown = str(d) if not isinstance(d, float) else f"{d:g}"
            helped = " ".join(str(action.help).split())
            assert f"default {shown}" in text or "default" in helped, (
                f"{command} {action.option_strings}: default {d!r} not shown"
            )


def test_state_files_get_the_usual_mode(tmp_path) -> None:
    from penps_sim.tuning import state

    state.atomic_write(tmp_path / "runs.csv", "a,b\n")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(os.stat(tmp_path / "runs.csv").st_mode) == 0o666 & ~umask
    assert [f.name for f in tmp_path.iterdir()] == ["runs.csv"]


def test_ctrl_c_between_a_table_and_its_state_waits_for_both(tmp_path) -> None:
    from penps_sim.tuning import state

    with pytest.raises(KeyboardInterrupt):
        with state.together():
            state.atomic_write(tmp_path / "history.csv", "a\n")
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)  # the handler runs here: held back, not raised
            state.atomic_write(tmp_path / "state.json", "{}\n")
    assert sorted(f.name for f in tmp_path.iterdir()) == ["history.csv", "state.json"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
