"""The disk cache of generated modules and numba's machine-code cache beside them."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from astbuild import pavel_buiu

from penps import jit
from penps.codegen import generate
from penps.lower import lower

TESTS = os.path.dirname(os.path.abspath(__file__))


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
        from penps.codegen import generate
        from penps.lower import lower
        from penps import jit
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


def test_unwritable_cache_falls_back_to_temp(tmp_path, monkeypatch) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("PENPS_CACHE", str(blocker / "cache"))  # cannot be created
    monkeypatch.setattr(jit, "_fallback_dir", lambda: tmp_path / "fallback")
    with pytest.warns(RuntimeWarning, match="cannot write the cache"):
        path = jit.write_module("# fallback\n")
    assert path.parent == tmp_path / "fallback" and path.read_text() == "# fallback\n"
