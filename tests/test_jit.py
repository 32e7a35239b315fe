"""The disk cache of generated modules and numba's machine-code cache beside them."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from astbuild import pavel_buiu

from penps.codegen.python import generate
from penps.engines import jit
from penps.frontend.lower import lower

TESTS = os.path.dirname(os.path.abspath(__file__))
EXCHANGE = os.path.join(os.path.dirname(TESTS), "models", "examples", "exchange.penps")


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PENPS_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_cache_dir_from_environment(cache, monkeypatch) -> None:
    assert jit.cache_dir() == cache
    monkeypatch.delenv("PENPS_CACHE")
    assert str(jit.cache_dir()).endswith(os.path.join(".cache", "penps"))


def test_key_depends_on_text_and_is_stable() -> None:
    a = jit.cache_key("x = 1\n")
    assert a == jit.cache_key("x = 1\n")
    assert a != jit.cache_key("x = 2\n")
    assert len(a) == 32


def test_write_module_is_idempotent_and_repairs_damage(cache) -> None:
    text = "# a module\nVALUE = 1\n"
    path = jit.write_module(text)
    assert path.parent == cache and path.read_text() == text
    mtime = path.stat().st_mtime_ns
    assert jit.write_module(text) == path
    assert path.stat().st_mtime_ns == mtime  # intact: not rewritten (numba keys on mtime)
    path.write_text("damaged")
    jit.write_module(text)
    assert path.read_text() == text
    assert not [p for p in cache.iterdir() if p.suffix == ".tmp"]


def test_load_module_registers_in_sys_modules(cache) -> None:
    text = generate(lower(pavel_buiu(), "src", "<test>"))
    mod = jit.load_module(text)
    assert sys.modules[mod.__name__] is mod
    assert jit.load_module(text) is mod
    assert mod.__file__ == str(jit.module_path(text))
    # numba wrote its index where its locator says: beside the module, or under
    # NUMBA_CACHE_DIR when that is set (the test holds either way)
    import numba

    where = Path(mod.step._cache._cache_path)
    if not numba.config.CACHE_DIR:
        assert where == cache / "__pycache__"
    assert any(p.suffix == ".nbi" and p.name.startswith(mod.__name__) for p in where.iterdir())


def test_second_process_loads_machine_code_from_cache(cache) -> None:
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {TESTS!r})
        from astbuild import pavel_buiu
        from penps.codegen.python import generate
        from penps.frontend.lower import lower
        from penps.engines import jit
        mod = jit.load_module(generate(lower(pavel_buiu(), "src", "<test>")))
        hits = sum(sum(f.stats.cache_hits.values()) for f in (mod.init, mod.step, mod.sample))
        misses = sum(sum(f.stats.cache_misses.values()) for f in (mod.init, mod.step, mod.sample))
        print(hits, misses)
        """
    )
    env = dict(os.environ, PENPS_CACHE=str(cache))
    env.pop("NUMBA_CACHE_DIR", None)  # numba's code beside the module, in this cache
    first = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    second = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True)
    assert second.returncode == 0, second.stderr
    hits, misses = map(int, second.stdout.split())
    assert hits == 3 and misses == 0


def test_unwritable_cache_falls_back_to_a_private_folder(tmp_path, monkeypatch, caplog) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("PENPS_CACHE", str(blocker / "cache"))  # cannot be created
    monkeypatch.setattr(jit, "_fallback_dir", lambda: tmp_path / "fallback")
    with caplog.at_level("WARNING", logger="penps"):
        path = jit.write_module("# fallback\n")
    assert path.parent == tmp_path / "fallback" and path.read_text() == "# fallback\n"
    assert stat.S_IMODE(os.stat(path.parent).st_mode) == 0o700
    (note,) = caplog.messages
    assert "cannot use the cache folder" in note and str(tmp_path / "fallback") in note
    assert "\n" not in note


def test_symlinked_fallback_folder_is_refused(tmp_path, monkeypatch, caplog) -> None:
    # anyone can plant /tmp/penps-cache-<uid> as a link to a folder of this user's
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("PENPS_CACHE", str(blocker / "cache"))
    target = tmp_path / "elsewhere"
    target.mkdir(mode=0o700)
    link = tmp_path / "fallback"
    link.symlink_to(target)
    monkeypatch.setattr(jit, "_fallback_dir", lambda: link)
    with caplog.at_level("WARNING", logger="penps"):
        path = jit.write_module("# not through the link\n")
    assert path.parent not in (link, target) and not list(target.iterdir())
    assert stat.S_IMODE(os.stat(path.parent).st_mode) == 0o700
    with pytest.raises(jit.UnsafeCacheError, match="symbolic link"):
        jit.check_private(link, follow=False)


def test_cache_folder_is_created_private(cache) -> None:
    jit.write_module("# private\n")
    assert stat.S_IMODE(os.stat(cache).st_mode) == 0o700


def test_cache_writable_by_others_is_not_loaded_from(tmp_path, monkeypatch, caplog) -> None:
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o777)  # anyone could plant a pickle here
    monkeypatch.setenv("PENPS_CACHE", str(shared))
    monkeypatch.setattr(jit, "_fallback_dir", lambda: tmp_path / "mine")
    with caplog.at_level("WARNING", logger="penps"):
        path = jit.write_module("# kept away\n")
    assert path.parent == tmp_path / "mine"
    assert not list(shared.iterdir())
    assert "writable by other users (mode 0777)" in caplog.text


def test_loading_rechecks_the_folder(cache) -> None:
    text = generate(lower(pavel_buiu(), "src", "<test>")) + "# recheck\n"
    jit.write_module(text)
    os.chmod(cache, 0o777)  # changed after the folder was chosen
    with pytest.raises(jit.UnsafeCacheError, match="writable by other users"):
        jit.load_module(text)


@pytest.mark.skipif(not hasattr(os, "getuid") or os.getuid() != 0, reason="needs chown")
def test_fallback_owned_by_another_user_is_not_used(tmp_path, monkeypatch, caplog) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    planted = tmp_path / "penps-cache-planted"
    planted.mkdir(mode=0o700)
    os.chown(planted, 4242, 4242)  # another user created the predictable name first
    monkeypatch.setenv("PENPS_CACHE", str(blocker / "cache"))
    monkeypatch.setattr(jit, "_fallback_dir", lambda: planted)
    with caplog.at_level("WARNING", logger="penps"):
        path = jit.write_module("# not theirs\n")
    assert path.parent != planted and path.parent.name.startswith("penps-cache-")
    assert os.stat(path.parent).st_uid == os.getuid()
    assert stat.S_IMODE(os.stat(path.parent).st_mode) == 0o700
    assert not list(planted.iterdir())


def _run_exchange(cache, *extra):
    env = dict(os.environ, PENPS_CACHE=str(cache))
    cmd = [sys.executable, "-m", "penps.cli", *extra]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)


def test_damaged_numba_cache_is_rebuilt_with_one_line(tmp_path) -> None:
    # the command; a damaged code file (.nbc) is the guard test's other case
    suffix = ".nbi"
    cache = tmp_path / "cache"
    args = ("run", EXCHANGE, "--steps", "3")
    first = _run_exchange(cache, *args)
    assert first.returncode == 0, first.stderr
    damaged = sorted((cache / "__pycache__").glob(f"*{suffix}"))
    assert len(damaged) >= 3
    for p in damaged:  # truncate the real files numba wrote
        os.truncate(p, 20)
    second = _run_exchange(cache, *args)
    assert second.returncode == 0, second.stderr
    assert second.stdout == first.stdout
    (line,) = second.stderr.splitlines()
    assert "compiled-code cache" in line and "damaged" in line and "rebuilding" in line
    third = _run_exchange(cache, *args)  # rebuilt for good: silent again
    assert third.returncode == 0 and third.stderr == ""
    assert all(p.stat().st_size > 20 for p in (cache / "__pycache__").glob(f"*{suffix}"))


def test_compile_prints_the_path_it_wrote(tmp_path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    env_cache = blocker / "cache"  # unusable: penps falls back
    r = _run_exchange(env_cache, "compile", EXCHANGE)
    assert r.returncode == 0, r.stderr
    written = r.stdout.split(" -> ")[1].rsplit(" (", 1)[0]
    assert os.path.isfile(written) and not written.startswith(str(env_cache))
    assert len(r.stderr.splitlines()) == 1 and "cannot use the cache folder" in r.stderr


USER_MODULE = """
import numba

@numba.njit(cache=True)
def triple(x):
    return 3.0 * x
"""


@pytest.mark.parametrize("suffix", [".nbi", ".nbc"])
def test_guard_makes_any_damaged_numba_cache_a_miss(tmp_path, suffix) -> None:
    # a module of njit(cache=True) functions of its own, as the simulator has
    (tmp_path / "usermod.py").write_text(USER_MODULE)
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {str(tmp_path)!r})
        from penps.engines import jit
        jit.guard_numba_cache()
        import usermod
        print(usermod.triple(2.0), sum(usermod.triple.stats.cache_hits.values()))
        """
    )
    env = dict(os.environ, PENPS_CACHE=str(tmp_path / "cache"))

    def go():
        return subprocess.run([sys.executable, "-c", script], env=env, capture_output=True,
                              text=True, timeout=300)  # fmt: skip

    first = go()
    assert first.returncode == 0 and first.stdout.split() == ["6.0", "0"], first.stderr
    files = list((tmp_path / "__pycache__").glob(f"usermod.triple-*{suffix}"))
    assert files
    for p in files:
        os.truncate(p, 20)
    second = go()
    assert second.returncode == 0 and second.stdout.split()[0] == "6.0", second.stderr
    (line,) = second.stderr.splitlines()
    assert "compiled-code cache in" in line and "damaged" in line and "rebuilding" in line
    third = go()  # rebuilt: a clean hit
    assert third.returncode == 0 and third.stdout.split() == ["6.0", "1"] and third.stderr == ""


def test_load_module_retries_once_without_the_damaged_entries(tmp_path) -> None:
    # numba's reader as it is (no guard): the import itself fails, load_module recovers
    script = textwrap.dedent(
        f"""
        import sys
        sys.path.insert(0, {TESTS!r})
        from astbuild import pavel_buiu
        from penps.codegen.python import generate
        from penps.frontend.lower import lower
        from penps.engines import jit
        jit.guard_numba_cache = lambda: None
        mod = jit.load_module(generate(lower(pavel_buiu(), "src", "<test>")))
        print(mod.__name__)
        """
    )
    env = dict(os.environ, PENPS_CACHE=str(tmp_path))
    run = [sys.executable, "-c", script]
    assert subprocess.run(run, env=env, capture_output=True, timeout=300).returncode == 0
    for p in (tmp_path / "__pycache__").glob("*.nbi"):
        os.truncate(p, 20)
    again = subprocess.run(run, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    (line,) = again.stderr.splitlines()
    assert "was damaged (UnpicklingError" in line and "rebuilding it" in line
