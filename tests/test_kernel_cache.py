"""numba's cache of penps's own kernels (``penps.engines.jit.own_numba_cache``): kept under
``PENPS_CACHE``, rebuilt when damaged, and never fatal when nothing can be written.

The fast tests use a small module of ``cache=True`` functions in a folder registered the
way penps registers its own (the array engine's kernels take 20-50 s to compile); the slow
one damages the array engine's real cache."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from penps.engines import jit

KERNELS = """
import numba
import numpy as np

@numba.njit(numba.float64(numba.float64), cache=True)
def triple(x):
    return 3.0 * x

@numba.njit(cache=True)
def total(a):
    return np.sum(a)
"""

SCRIPT = """
import sys
from penps.engines import jit
{before}
jit.own_numba_cache({root!r})
sys.path.insert(0, {root!r})
import numpy as np
import ownkernels as k
print(k.triple(2.0) + k.total(np.ones(4)),
      sum(sum(f.stats.cache_hits.values()) for f in (k.triple, k.total)))
"""


def _go(root: Path, cache: Path, before: str = "") -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PENPS_CACHE=str(cache))
    env.pop("NUMBA_CACHE_DIR", None)
    script = SCRIPT.format(root=str(root), before=textwrap.dedent(before))
    return subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def kernels(tmp_path: Path) -> Path:
    root = tmp_path / "src"
    root.mkdir()
    (root / "ownkernels.py").write_text(KERNELS)
    return root


def _entries(cache: Path) -> list[Path]:
    return sorted((cache / jit.NUMBA_FOLDER).rglob("ownkernels.*.nb*"))


def test_own_kernels_are_cached_under_penps_cache(kernels: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    first = _go(kernels, cache)
    assert first.returncode == 0 and first.stdout.split() == ["10.0", "0"], first.stderr
    assert first.stderr == ""
    assert not (kernels / "__pycache__").exists() or not list(
        (kernels / "__pycache__").glob("*.nb*")
    )  # nothing in the source tree
    files = _entries(cache)
    assert {p.suffix for p in files} == {".nbi", ".nbc"}
    assert all(p.parent.parent == cache / jit.NUMBA_FOLDER for p in files)
    assert all(oct(p.parent.stat().st_mode & 0o777) == "0o700" for p in files)
    second = _go(kernels, cache)
    assert second.returncode == 0 and second.stdout.split() == ["10.0", "2"], second.stderr


def _empty(p: Path) -> None:
    p.write_bytes(b"")


def _garbage(p: Path) -> None:
    p.write_bytes(bytes(range(256)) * 3)


def _folder(p: Path) -> None:
    p.unlink()
    (p / "inside").mkdir(parents=True)


def test_damaged_kernel_cache_is_rebuilt_with_one_line(kernels: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    assert _go(kernels, cache).returncode == 0
    for damage in (_empty, _garbage, _folder):
        # one function's index and the other's code file
        damaged = [p for p in _entries(cache) if p.name.endswith((".nbi", ".nbc"))]
        index = [p for p in damaged if "triple" in p.name and p.suffix == ".nbi"]
        code = [p for p in damaged if "total" in p.name and p.suffix == ".nbc"]
        assert len(index) == len(code) == 1
        for p in index + code:
            damage(p)
        again = _go(kernels, cache)
        assert again.returncode == 0, again.stderr
        assert again.stdout.split() == ["10.0", "0"], damage
        (line,) = again.stderr.splitlines()
        assert "compiled-code cache" in line and "damaged" in line and "rebuilding" in line
    last = _go(kernels, cache)  # rebuilt for good: a clean hit, silent
    assert last.returncode == 0 and last.stdout.split() == ["10.0", "2"], last.stderr
    assert last.stderr == ""


def test_no_writable_cache_anywhere_compiles_every_run(kernels: Path, tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    # the configured folder, the shared fallback and a fresh private one: none can be made
    before = f"""
        import tempfile
        from pathlib import Path
        jit._fallback_dir = lambda: Path({str(blocker / "fallback")!r})
        def refuse(*args, **kwargs):
            raise PermissionError(13, "Permission denied", "tmp")
        tempfile.mkdtemp = refuse
    """
    for _ in range(2):
        r = _go(kernels, blocker / "cache", before)
        assert r.returncode == 0, r.stderr
        assert r.stdout.split() == ["10.0", "0"]  # compiled, nothing loaded
        assert "Traceback" not in r.stderr and "cannot cache function" not in r.stderr
        lines = r.stderr.splitlines()
        assert len(lines) == 1 and "compiling them in every run" in lines[0], lines
    assert not list(tmp_path.rglob("*.nbi"))


def test_unsafe_kernel_folder_is_not_loaded_from(kernels: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    assert _go(kernels, cache).returncode == 0
    (folder,) = {p.parent for p in _entries(cache)}
    os.chmod(folder, 0o777)  # anyone could plant a pickle here
    r = _go(kernels, cache)
    assert r.returncode == 0 and r.stdout.split() == ["10.0", "0"], r.stderr
    (line,) = r.stderr.splitlines()
    assert "writable by other users" in line and "compiling them in every run" in line


def test_penps_kernels_are_registered_for_the_cache() -> None:
    from penps.engines import ensemble_kernels, tape_kernels

    for mod in (tape_kernels, ensemble_kernels):
        assert jit._is_own(mod.__file__)
    assert jit._is_own(jit.__file__) and not jit._is_own(os.__file__)
    import penps_sim.robot.dynamics as dynamics

    assert jit._is_own(dynamics.__file__)
    where = Path(tape_kernels.step._cache._cache_path)
    if not __import__("numba").config.CACHE_DIR:
        assert where.parent == jit._folder() / jit.NUMBA_FOLDER


@pytest.mark.slow
def test_damaged_array_engine_cache_is_rebuilt(tmp_path: Path) -> None:
    # the array engine's real kernels: a cold compile, then every index and code file damaged
    model = Path(__file__).resolve().parent.parent / "models" / "examples" / "exchange.penps"
    env = dict(os.environ, PENPS_CACHE=str(tmp_path / "cache"))
    env.pop("NUMBA_CACHE_DIR", None)
    cmd = [sys.executable, "-m", "penps.cli", "run", str(model), "--steps", "3"]
    cmd += ["--engine", "array"]

    def run() -> subprocess.CompletedProcess[str]:
        return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)

    first = run()
    assert first.returncode == 0, first.stderr
    files = sorted((tmp_path / "cache" / jit.NUMBA_FOLDER).rglob("tape_kernels.*.nb*"))
    assert len(files) >= 6
    for k, p in enumerate(files):
        (_empty, _garbage, _folder)[k % 3](p)
    second = run()
    assert second.returncode == 0 and second.stdout == first.stdout, second.stderr
    (line,) = second.stderr.splitlines()
    assert "damaged" in line and "rebuilding" in line
    third = run()
    assert third.returncode == 0 and third.stderr == "" and third.stdout == first.stdout


def test_a_second_process_waits_for_the_first_ones_compile(kernels: Path, tmp_path: Path) -> None:
    # the first process, once it holds the lock, waits for the test before it compiles; the
    # second, started meanwhile, must wait for it and load its code rather than compile
    cache, started, go = tmp_path / "cache", tmp_path / "started", tmp_path / "go"
    slow = f"""
        import os, time
        from numba.core import dispatcher
        plain = dispatcher.Dispatcher.compile
        def held(self, sig):
            open({str(started)!r}, "w").close()
            while not os.path.exists({str(go)!r}):
                time.sleep(0.01)
            return plain(self, sig)
        dispatcher.Dispatcher.compile = held
    """
    env = dict(os.environ, PENPS_CACHE=str(cache))
    env.pop("NUMBA_CACHE_DIR", None)
    script = SCRIPT.format(root=str(kernels), before=textwrap.dedent(slow))
    first = subprocess.Popen(
        [sys.executable, "-c", script], env=env, stdout=subprocess.PIPE, text=True
    )
    try:
        for _ in range(6000):
            if started.exists() or first.poll() is not None:
                break
            time.sleep(0.01)
        assert started.exists(), "the first process never compiled"
        second = subprocess.Popen(
            [sys.executable, "-c", SCRIPT.format(root=str(kernels), before="")],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(1.0)  # long enough for the second to reach the lock
        assert second.poll() is None, "the second process did not wait"
        go.touch()
        out, err = second.communicate(timeout=120)
        assert first.wait(timeout=120) == 0
    finally:
        go.touch()
        if first.poll() is None:
            first.kill()
    assert second.returncode == 0, err
    assert out.split() == ["10.0", "2"], err  # both functions loaded, none compiled again
    assert first.stdout is not None and first.stdout.read().split() == ["10.0", "0"]
