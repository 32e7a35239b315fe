"""Faults and bad input at the ``penps`` command line: one line and the right exit code,
bounded memory and progress on long runs, outputs checked first and written atomically."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import time
import tracemalloc
from pathlib import Path

import pytest
from test_cli import run

from penps import progress, runtime
from penps.cli import main

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EX = os.path.join(ROOT, "models", "examples")
EXCHANGE = os.path.join(EX, "exchange.penps")
PLAIN = os.path.join(EX, "plain_nps.penps")


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def interruptible() -> None:
    """In the child: Ctrl-C raises KeyboardInterrupt even when the test runs in the
    background (a shell starts background jobs with SIGINT ignored, and Python keeps an
    ignored SIGINT ignored)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _spawn(*argv: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen(
        [sys.executable, "-m", "penps.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        preexec_fn=interruptible,
    )


def _readline(stream, timeout: float) -> bytes:
    ready, _, _ = select.select([stream], [], [], timeout)
    assert ready, f"no output within {timeout} s"
    return stream.readline()


# ------------------------------------------------------------------ run: streaming


def test_run_streams_rows_before_a_huge_run_ends() -> None:
    p = _spawn("run", EXCHANGE, "--steps", "10000000000", "--csv", "-")
    try:
        assert p.stdout is not None
        assert _readline(p.stdout, 120).startswith(b"step,a,b,e,c")
        assert _readline(p.stdout, 10).startswith(b"0,4.0,1.0,2.0,0.0")
        assert _readline(p.stdout, 10).startswith(b"1,0.75,")
    finally:
        p.kill()
        p.wait()


def test_run_memory_does_not_grow_with_the_steps(capsys, tmp_path) -> None:
    # what a run allocates whatever its length (reading the model, loading its compiled code
    # from the cache: a few MB) is the peak of a short run; a long run's peak may not exceed
    # it by more than 1 MB, where a kept trace of 60000 rows x 4 floats is over 10 MB
    out = tmp_path / "trace.csv"
    assert main(["run", EXCHANGE, "--steps", "10", "--csv", str(out)]) == 0  # compiled

    def peak(steps: int) -> int:
        tracemalloc.start()
        try:
            assert main(["run", EXCHANGE, "--steps", str(steps), "--csv", str(out), "--force"]) == 0
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    short = peak(600)
    long = peak(60000)
    assert out.read_text().count("\n") == 60002
    assert long - short < 1_000_000, (short, long)


def test_run_table_streams_in_blocks_with_the_same_short_output(capsys, monkeypatch) -> None:
    code, short, _ = run(capsys, "run", EXCHANGE, "--steps", "3")
    assert code == 0
    assert short.splitlines()[0].split() == ["step", "a", "b", "e", "c"]
    assert short.splitlines()[2] == "   1        0.75        2.75  2    0.5"
    import penps.cli.run as cli

    monkeypatch.setattr(cli, "TABLE_BLOCK", 2)  # widths from the first two rows, then grow
    code, out, _ = run(capsys, "run", EXCHANGE, "--steps", "3")
    assert code == 0 and len(out.splitlines()) == 5
    assert [r.split() for r in out.splitlines()] == [r.split() for r in short.splitlines()]


def test_long_run_shows_progress(capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(progress, "DELAY", 0.0)
    monkeypatch.setattr(progress, "EVERY_PLAIN", 0.0)
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "50", "--csv", str(tmp_path / "t.csv"))
    assert code == 0
    lines = without_compile_progress(err).splitlines()
    assert len(lines) == 50
    assert lines[-1].startswith("penps: 50/50 steps (100.0%)") and "left" in lines[-1]


def test_short_run_shows_no_progress(capsys, tmp_path) -> None:
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "50", "--csv", str(tmp_path / "t.csv"))
    assert code == 0 and without_compile_progress(err) == ""


@pytest.mark.parametrize("steps", ["99999999999999999999999", str(2**63)])
def test_counts_beyond_the_step_counter_are_refused(capsys, steps) -> None:
    code, out, err = run(capsys, "run", EXCHANGE, "--steps", steps)
    assert code == 2 and out == ""
    assert "64-bit step counter" in one_line(err)


def test_csv_that_cannot_fit_on_the_disk_is_refused_before_running(capsys, tmp_path) -> None:
    out = tmp_path / "t.csv"
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", str(10**16), "--csv", str(out))
    assert code == 2 and not out.exists()
    line = one_line(err)
    assert "needs at least" in line and "free" in line


def test_csv_to_a_device_needs_no_disk_space(capsys, tmp_path, monkeypatch) -> None:
    import shutil
    from collections import namedtuple

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda path: usage(1, 1, 0))  # a full disk
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "3", "--csv", os.devnull)
    assert code == 0 and "needs" not in err, err
    out = tmp_path / "t.csv"  # a regular file on the full disk is still refused
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "3", "--csv", str(out))
    assert code == 2 and "needs at least" in one_line(err) and not out.exists()


@pytest.mark.parametrize("args", [["run", EXCHANGE, "--steps", "100"], ["check", EXCHANGE]])
def test_closed_stdout_is_one_line_and_exit_2(args) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "penps.cli", *args],
        stderr=subprocess.PIPE, text=True, timeout=120,
        preexec_fn=lambda: os.close(1),  # as `>&-` leaves it
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr == "penps: error: [Errno 9] standard output is closed\n"


# ------------------------------------------------------------------ outputs checked first


@pytest.fixture
def no_run(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("the model was run before the output was checked")

    monkeypatch.setattr(runtime.System, "step", refuse)


def test_csv_in_a_missing_folder_is_refused_before_the_run(capsys, tmp_path, no_run) -> None:
    target = tmp_path / "nodir" / "x.csv"
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "1000000", "--csv", str(target))
    assert code == 2
    assert "does not exist" in one_line(err) and "nodir" in err


def test_csv_that_is_a_folder_is_refused(capsys, tmp_path, no_run) -> None:
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "5", "--csv", str(tmp_path))
    assert code == 2 and "is a folder" in one_line(err)


@pytest.mark.parametrize("command", ["compile", "graph", "convert"])
def test_o_in_a_missing_folder_is_refused(capsys, tmp_path, command) -> None:
    target = tmp_path / "nodir" / "out.txt"
    extra = ["--emit", "ir"] if command == "compile" else []
    code, _, err = run(capsys, command, PLAIN, *extra, "-o", str(target))
    assert code == 2 and "does not exist" in one_line(err)


def test_compile_o_without_emit_is_an_error(capsys, tmp_path) -> None:
    code, _, err = run(capsys, "compile", EXCHANGE, "-o", str(tmp_path / "x.py"))
    assert code == 2 and "needs --emit" in one_line(err)


# ------------------------------------------------------------------ atomic writes


def interrupt_while_writing(p: subprocess.Popen[bytes], folder: Path) -> str:
    """Send ``p`` SIGINT once its temporary output in ``folder`` has grown past 100 kB; its
    exit code must be 130; its one line on stderr."""
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:  # until the new trace is written
        temps = [f for f in folder.iterdir() if f.name.endswith(".tmp")]
        if temps and temps[0].stat().st_size > 100_000:
            break
        time.sleep(0.05)
    else:
        p.kill()
        pytest.fail("the run never started writing")
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=240)  # a busy machine may take a while
    assert p.returncode == 130
    return one_line(without_compile_progress(err.decode()))


def without_compile_progress(err: str) -> str:
    """``err`` without the two lines a cold compile of over a second prints before the run
    starts (``compiling NAME: N programs...``, ``compiled NAME: ... in T s``: a fresh install,
    or a busy machine); the run's own message must then be one line."""
    lines = err.strip().splitlines()
    if len(lines) >= 2 and lines[0].startswith("compiling ") and lines[1].startswith("compiled "):
        lines = lines[2:]
    return "\n".join(lines)


def test_interrupted_csv_with_force_keeps_the_original(tmp_path) -> None:
    target = tmp_path / "trace.csv"
    target.write_text("precious\n")
    p = _spawn("run", EXCHANGE, "--steps", "1000000000", "--csv", str(target), "--force")
    line = interrupt_while_writing(p, tmp_path)
    assert line == f"penps: interrupted; {target} not written"
    assert target.read_text() == "precious\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["trace.csv"]


def test_replaced_csv_is_complete_and_keeps_its_mode(capsys, tmp_path) -> None:
    target = tmp_path / "trace.csv"
    target.write_text("old\n")
    os.chmod(target, 0o640)
    assert main(["run", EXCHANGE, "--steps", "3", "--csv", str(target), "--force"]) == 0
    assert target.read_text().splitlines()[0] == "step,a,b,e,c"
    assert (os.stat(target).st_mode & 0o777) == 0o640
    assert sorted(f.name for f in tmp_path.iterdir()) == ["trace.csv"]


def test_o_is_written_atomically_and_devices_directly(capsys, tmp_path, monkeypatch) -> None:
    from penps import outputs

    target = tmp_path / "m.pep"
    target.write_text("mine\n")

    real_fdopen = os.fdopen

    class DiskFull:  # the disk fills up halfway through the write
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            self.f.write(data[:5])
            raise OSError(28, "No space left on device")

        def __getattr__(self, name):
            return getattr(self.f, name)

    def fdopen(fd, mode="r", **kw):
        return DiskFull(real_fdopen(fd, mode, **kw))

    monkeypatch.setattr(outputs.os, "fdopen", fdopen)
    code, _, err = run(capsys, "convert", PLAIN, "--to", "penps", "-o", str(target), "--force")
    monkeypatch.undo()
    assert code == 2 and "No space left" in one_line(err)
    assert target.read_text() == "mine\n"
    assert sorted(f.name for f in tmp_path.iterdir()) == ["m.pep"]
    code, _, _ = run(capsys, "convert", PLAIN, "--to", "penps", "-o", os.devnull)
    assert code == 0 and os.path.exists(os.devnull) and not os.path.isfile(os.devnull)


# ------------------------------------------------------------------ silently accepted input


def test_set_twice_is_an_error(capsys) -> None:
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "1", "--set", "rate=1", "--set",
                       "rate=2")  # fmt: skip
    assert code == 2 and "--set rate given twice" in one_line(err)


@pytest.mark.parametrize("seed", ["-1", str(2**64), "99999999999999999999999"])
def test_seeds_outside_64_bits_are_refused(capsys, seed) -> None:
    code, _, err = run(capsys, "run", EXCHANGE, "--steps", "1", "--seed", seed)
    assert code == 2 and "outside 0..2^64-1" in one_line(err)


def test_largest_seed_is_accepted_and_the_api_refuses_wrapping(capsys) -> None:
    code, _, _ = run(capsys, "run", EXCHANGE, "--steps", "1", "--seed", str(2**64 - 1))
    assert code == 0
    from penps.pipeline import load_text

    with open(EXCHANGE, encoding="utf-8") as f:
        model = load_text(f.read(), EXCHANGE)
    with pytest.raises(ValueError, match="0..2\\^64-1"):
        model.compile(engine="interp", seed=-1)
    system = model.compile(engine="interp", seed=2**64 - 1)
    with pytest.raises(ValueError):
        system.seed = 2**64


# ------------------------------------------------------------------ bench, help


def test_bench_takes_several_files(capsys) -> None:
    code, out, _ = run(capsys, "bench", EXCHANGE, PLAIN, "--json")
    assert code == 0
    doc = json.loads(out)
    assert [d["model"] for d in doc] == [EXCHANGE, PLAIN]
    assert all(d["jit_ns_per_step"] > 0 for d in doc)


def _help(capsys, *argv: str) -> str:
    assert main([*argv, "--help"]) == 0
    return " ".join(capsys.readouterr().out.split())


def test_help_texts_explain_every_option(capsys) -> None:
    text = _help(capsys, "run")
    assert "auto (default)" in text and "(default: 0)" in text and "0..2^64-1" in text
    assert "steps to run" in text
    text = _help(capsys, "compile")
    assert "without it, compile the model" in text and "jit cache" in text
    text = _help(capsys, "convert")
    assert "the output language" in text and "overwrite OUT" in text
    assert "overwrite OUT if it exists" in _help(capsys, "graph")


# ------------------------------------------------------------------ front end


@pytest.mark.parametrize("suffix", [".penps", ".pep"])
def test_a_utf8_byte_order_mark_is_accepted(capsys, tmp_path, suffix) -> None:
    from penps.pipeline import load_text

    if suffix == ".penps":
        with open(EXCHANGE, encoding="utf-8") as f:
            text = f.read()
    else:
        text = "ps = {\n H = {m1};\n structure = [m1 ]m1;\n m1 = { var = {x}; pr = {x -> 1|x}; "
        text += "var0 = (1); };\n}\n"
    path = tmp_path / f"bom{suffix}"
    path.write_bytes(b"\xef\xbb\xbf" + text.encode())
    code, out, err = run(capsys, "check", str(path))
    assert code == 0 and "0 errors, 0 warnings" in out, out + err
    code, out, _ = run(capsys, "run", str(path), "--steps", "1")
    assert code == 0
    assert load_text("\ufeff" + text, "<bom>", format=suffix[1:]).ir.slots
    bad = tmp_path / f"late{suffix}"
    bad.write_text(text.replace("\n", "\n\ufeff", 1), encoding="utf-8")  # not at the start
    code, out, _ = run(capsys, "check", str(bad))
    assert code == 1 and "U+FEFF" in out


def test_broken_example_of_the_readme_prints_its_places(capsys, tmp_path, monkeypatch) -> None:
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as f:
        readme = f.read()
    start = readme.index("# exchange.penps")
    model = readme[start : readme.index("```", start)]
    broken = model.replace("rate*a + b  [e ->] 1|a + 3|b;", "rate*a + d  [e ->] 1|a + 0|b;")
    broken = broken.replace("c + 1 -> 1|c + 1|b;", "c + 1 -> 1|c + 1|x;")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "broken.penps").write_text(broken)
    code, out, _ = run(capsys, "check", "broken.penps")
    assert code == 1
    shown = readme[readme.index("$ penps check broken.penps") :]
    shown = shown[: shown.index("```")]
    assert out.splitlines() == shown.splitlines()[1:]  # the places and the whole report


def test_language_docs_list_every_diagnostic_code() -> None:
    import glob
    import re

    used: set[str] = set()
    for path in glob.glob(os.path.join(ROOT, "penps", "**", "*.py"), recursive=True):
        with open(path, encoding="utf-8") as f:
            used |= set(re.findall(r"[\"']([EW]0\d{3})[\"']", f.read()))
    with open(os.path.join(ROOT, "docs", "language.md"), encoding="utf-8") as f:
        docs = f.read()
    listed = set(re.findall(r"^\| ([EW]0\d{3}) \|", docs, re.M))
    for lo, hi in re.findall(r"^\| ([EW]0\d{3})-[EW](0\d{3}) \|", docs, re.M):
        listed |= {f"{lo[0]}{n:04d}" for n in range(int(lo[1:]), int(hi) + 1)}
    assert sorted(used - listed) == []


# ------------------------------------------------------------------ signed zeros

SIGNED_ZERO = """
system Z {
    membrane m parallel {
        var a = -0.5, z = -0.0, y = -0.0, r = 0, f = 0, c = 0;
        atan2(ceil(a), -1) -> 1|r;
        atan2(floor(z), -1) -> 1|f;
        atan2(ceil(y), -1) -> 1|c;
    }
}
"""


@pytest.mark.parametrize("engine", ["interp", "jit"])
def test_floor_and_ceil_keep_the_sign_of_zero_through_atan2(engine: str) -> None:
    import math

    from penps.pipeline import load_text

    s = load_text(SIGNED_ZERO, "<zero>").compile(engine=engine)
    s.step(1)
    # ceil(-0.5), floor(-0.0) and ceil(-0.0) are -0.0, so atan2(-0.0, -1) is -pi (IEEE, C)
    assert s.values() == {"a": 0.0, "z": 0.0, "y": 0.0, "r": -math.pi, "f": -math.pi,
                          "c": -math.pi}  # fmt: skip
