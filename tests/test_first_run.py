"""The first run on a fresh install: auto's choice while the array engine's kernels are not
compiled yet (the reference interpreter for a short run, the same values), and their
compile in a detached background process (:mod:`penps.engines.background`).

The fast tests keep the kernels compiled in this process (loaded from the usual cache) and
point ``PENPS_CACHE`` at an empty folder, so that the cache looks cold; the slow one
compiles the kernels for real in a fresh cache, in the background."""

from __future__ import annotations

import fcntl
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from penps.cli import main
from penps.engines import background, jit, registry, tape
from penps.generate import tree_model
from penps.pipeline import load_text

COLD_LINE = "engine: interp (auto: the array engine's kernels are not compiled yet"


@pytest.fixture
def cold(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty cache folder in use; the kernels themselves already loaded in this process."""
    tape.kernels(host=True)  # from the usual cache (or compiled there), before the switch
    folder = tmp_path / "cache"
    monkeypatch.setenv("PENPS_CACHE", str(folder))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv(background.ENV, "0")
    return folder


def test_the_kernels_folder_is_numbas() -> None:
    from numba.core.caching import _CacheLocator

    source = str(Path(tape.__file__).resolve().parent / "tape_kernels.py")
    assert tape.numba_subfolder(source) == _CacheLocator.get_suitable_cache_subpath(source)


def test_cached_needs_the_index_of_every_kernel_a_run_needs(cold: Path) -> None:
    assert not tape.cached(host=False)
    source = str(Path(tape.__file__).resolve().parent / "tape_kernels.py")
    where = cold / jit.NUMBA_FOLDER / tape.numba_subfolder(source)
    where.mkdir(parents=True)
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}"
    (where / f"tape_kernels.step-700.{tag}.nbi").write_bytes(b"")
    assert not tape.cached(host=False)  # init's is missing
    (where / f"tape_kernels.init-800.{tag}.nbi").write_bytes(b"")
    assert tape.cached(host=False) and not tape.cached(host=True)  # a host needs sample's
    (where / f"tape_kernels.sample-900.{tag}.nbi").write_bytes(b"")
    assert tape.cached(host=True)


def test_cold_cache_short_run_is_the_interpreters_with_the_array_engines_csv(
    cold: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "tree.penps"
    path.write_text(tree_model(1000))
    out_auto, out_array = tmp_path / "auto.csv", tmp_path / "array.csv"
    assert main(["run", str(path), "--steps", "10", "-v", "--csv", str(out_auto)]) == 0
    err = capsys.readouterr().err
    assert COLD_LINE in err and "1000 programs > 100" in err, err
    assert "compiling them in the background" not in err  # turned off here
    args = ["run", str(path), "--steps", "10", "-v", "--engine", "array", "--csv", str(out_array)]
    assert main(args) == 0
    assert "engine: array (as asked)" in capsys.readouterr().err  # asked for: never replaced
    assert out_auto.read_bytes() == out_array.read_bytes()


def test_cold_cache_choice_weighs_the_run_against_the_compile(cold: Path) -> None:
    system = load_text(tree_model(1000), "tree.penps").ir
    engine, why = registry.choose_engine(system, steps=1000)
    assert engine == "interp" and why.startswith(f"auto: {registry.COLD_ARRAY}"), why
    # longer than the compile (1000 programs at 4 us each, 12 s): the array engine
    assert registry.choose_engine(system, steps=3000)[0] == "array"
    assert registry.choose_engine(system)[0] == "array"  # the length unknown
    assert registry.choose_engine(system, "array", steps=10) == ("array", "as asked")
    small = load_text(tree_model(50), "small.penps").ir
    assert registry.choose_engine(small, steps=10)[0] == "jit"  # not the array engine's


def test_the_model_api_takes_the_runs_length(cold: Path) -> None:
    model = load_text(tree_model(200), "tree.penps")
    system = model.compile(steps=5)
    assert system.engine == "interp" and registry.COLD_ARRAY in system.engine_reason
    assert model.compile().engine == "array"
    assert system.run(5).tobytes() == model.compile("array").run(5).tobytes()


def test_background_compile_is_off_or_waits_for_the_one_running(
    cold: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert not background.start()  # PENPS_BACKGROUND_COMPILE=0
    monkeypatch.setenv(background.ENV, "1")
    fd = os.open(background.lock_path(), os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # as a compiling process holds it
        assert background.running()
        assert not background.start()  # one runs: none started
        assert background.compile_kernels() == 1  # and a second one would stop at once
    finally:
        os.close(fd)
    assert not background.running()


@pytest.mark.slow
def test_background_compile_fills_a_fresh_cache_for_the_next_run(tmp_path: Path) -> None:
    # a fresh cache: the first run is the interpreter's and starts the compile; it leaves
    # no process of its own behind (the compiling one is detached) and says nothing; the
    # next run after it loads the kernels: the array engine, no compile line, same CSV
    path = tmp_path / "tree.penps"
    path.write_text(tree_model(1000))
    cache = tmp_path / "cache"
    env = dict(os.environ, PENPS_CACHE=str(cache), PENPS_PROGRESS_AFTER="0")
    env[background.ENV] = "1"
    env.pop("NUMBA_CACHE_DIR", None)

    def run(csv: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "penps.cli", "run", str(path), "--steps", "10", "-v"]
        return subprocess.run(
            [*cmd, "--csv", str(tmp_path / csv)], env=env, capture_output=True, text=True
        )

    first = run("first.csv")
    assert first.returncode == 0, first.stderr
    assert COLD_LINE in first.stderr and "compiling them in the background" in first.stderr
    lock = cache / jit.NUMBA_FOLDER / background.LOCK_NAME
    deadline = time.monotonic() + 900
    time.sleep(1.0)  # the compiling process takes the lock as it starts
    while True:  # wait for it to release the lock
        fd = os.open(lock, os.O_RDWR)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            assert time.monotonic() < deadline
        finally:
            os.close(fd)
        time.sleep(0.5)
    files = sorted(p.name for p in (cache / jit.NUMBA_FOLDER).rglob("tape_kernels.*.nbi"))
    assert any(".step-" in f for f in files) and any(".sample-" in f for f in files), files
    second = run("second.csv")
    assert second.returncode == 0, second.stderr
    assert "engine: array (auto: 1000 programs > 100" in second.stderr
    assert "compiling the array engine" not in second.stderr
    assert (tmp_path / "first.csv").read_bytes() == (tmp_path / "second.csv").read_bytes()
