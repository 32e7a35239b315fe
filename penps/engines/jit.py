"""The disk cache of generated modules, and importing them.

numba caches machine code only for functions that live in a real file, keyed by that
file's path and modification time. So each generated module is written once, atomically,
to ``$PENPS_CACHE`` (default ``~/.cache/penps``) under a hash of its text and of every
version that affects the binary (penps, numba, numpy, python); it is never rewritten
while its content is right, so numba's ``cache=True`` finds its compiled code beside it
(in ``__pycache__``) in the next process.

numba's cache holds pickles, and loading a pickle runs code, so nothing is loaded from a
folder another user could have written into: the cache folder is created with mode 0700
and, before every load, it (and its ``__pycache__``) must be owned by this user and
writable by nobody else. Otherwise, or if it cannot be written, a private folder of this
user's in the system's temporary directory is used, and one line on stderr says so. A
damaged cache entry (a truncated index or code file) is removed and rebuilt, with one
line on stderr.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import pickle
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

from .. import ir
from ..diagnostics import PenpsError
from ..outputs import write_atomically  # also used by the C back end
from ..version import __version__
from .engine import Engine, Kernels, Options

MODULE_PREFIX = "penps_kernel_"

#: Where the one-line cache notes go (shown on stderr unless the application configures
#: logging itself).
log = logging.getLogger("penps")


class UnsafeCacheError(OSError):
    """The cache folder could be written by another user; nothing is loaded from it."""


def cache_dir() -> Path:
    """The cache folder: ``$PENPS_CACHE`` if set, else ``~/.cache/penps``."""
    env = os.environ.get("PENPS_CACHE")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "penps"


def _versions() -> str:
    import numba
    import numpy

    py = ".".join(str(v) for v in sys.version_info[:3])
    return f"penps={__version__};numba={numba.__version__};numpy={numpy.__version__};py={py}"


def cache_key(text: str) -> str:
    """The content hash naming a generated module."""
    h = hashlib.sha256()
    h.update(_versions().encode())
    h.update(b"\0")
    h.update(text.encode("utf-8"))
    return h.hexdigest()[:32]


def module_path(text: str) -> Path:
    """Where the module for this text lives in the (preferred) cache folder."""
    return cache_dir() / f"{MODULE_PREFIX}{cache_key(text)}.py"


def _uid() -> int | None:
    return os.getuid() if hasattr(os, "getuid") else None


def check_private(folder: Path) -> None:
    """Raise :class:`UnsafeCacheError` unless ``folder`` is a directory owned by this user
    that no other user can write."""
    st = os.stat(folder)
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafeCacheError(f"{folder} is not a folder")
    uid = _uid()
    if uid is not None and st.st_uid != uid:
        raise UnsafeCacheError(f"{folder} is owned by another user (uid {st.st_uid})")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeCacheError(
            f"{folder} is writable by other users (mode {stat.S_IMODE(st.st_mode):04o})"
        )


def _prepare(folder: Path) -> Path:
    """Create ``folder`` (mode 0700) if needed and check it and its ``__pycache__``."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_private(folder)
    pycache = folder / "__pycache__"
    if os.path.lexists(pycache):
        check_private(pycache)
    if not os.access(folder, os.W_OK | os.X_OK):
        raise PermissionError(13, "Permission denied", str(folder))
    return folder


def _fallback_dir() -> Path:
    """This user's cache folder in the system's temporary directory."""
    uid = _uid()
    return Path(tempfile.gettempdir()) / f"penps-cache-{uid if uid is not None else 'user'}"


_chosen: dict[Path, Path] = {}  # preferred folder -> the folder in use (one note per process)


def _folder() -> Path:
    """The cache folder to use now: the configured one, or a private fallback (said once)."""
    wanted = cache_dir()
    known = _chosen.get(wanted)
    if known is not None:
        return known
    try:
        use = _prepare(wanted)
    except OSError as e:
        reason = str(e) if isinstance(e, UnsafeCacheError) else (e.strerror or str(e))
        try:
            use = _prepare(_fallback_dir())
        except OSError:  # the shared name is taken by someone else: a fresh private one
            use = Path(tempfile.mkdtemp(prefix="penps-cache-"))
        log.warning("penps: cannot use the cache folder %s (%s); using %s", wanted, reason, use)
    _chosen[wanted] = use
    return use


def write_module(text: str) -> Path:
    """Make sure the cache holds this module's text; return its path (in the configured
    cache folder, or in the fallback one if that cannot be used)."""
    path = _folder() / module_path(text).name
    try:
        current = path.read_text(encoding="utf-8")
    except (FileNotFoundError, UnicodeDecodeError):
        current = None
    if current != text:  # missing or damaged: (re)write; an intact file keeps its mtime
        write_atomically(path, text)
    return path


def _cache_entries(path: Path) -> list[Path]:
    """numba's index and code files (and any bytecode) for the module at ``path``."""
    pycache = path.parent / "__pycache__"
    try:
        return [p for p in pycache.iterdir() if p.name.startswith(path.stem + ".")]
    except OSError:
        return []


def _import(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - only for a broken path
        raise ImportError(f"cannot import generated module {path}")
    mod = importlib.util.module_from_spec(spec)
    # numba's cache locator looks the module up by name while compiling
    sys.modules[name] = mod
    loader = spec.loader
    try:
        _with_deep_stack(lambda: loader.exec_module(mod))
    except BaseException:
        del sys.modules[name]
        raise
    return mod


class CompileFailed(PenpsError, RuntimeError):
    """numba (or Python) could not compile a generated module: one line, no traceback."""


#: numba's SSA reconstruction and Python's own compiler recurse once per block or nested
#: expression; a wide model's step function needs more than the default 1000 frames (300
#: gated programs in one membrane: RecursionError). A thread with a large stack gets them.
COMPILE_RECURSION_LIMIT = 200_000
COMPILE_STACK_BYTES = 1 << 30


def _with_deep_stack(fn: Callable[[], None]) -> None:
    """Run ``fn`` in a thread with a deep stack and recursion limit (re-raising its error);
    a RecursionError or MemoryError even there becomes :class:`CompileFailed`."""
    result: list[BaseException] = []

    def run() -> None:
        try:
            fn()
        except BaseException as e:  # re-raised in the caller's thread
            result.append(e)

    old_limit = sys.getrecursionlimit()
    old_size = threading.stack_size()
    try:
        threading.stack_size(COMPILE_STACK_BYTES)
        sys.setrecursionlimit(max(old_limit, COMPILE_RECURSION_LIMIT))
        worker = threading.Thread(target=run, name="penps-compile")
        worker.start()
    finally:
        threading.stack_size(old_size)
    try:
        worker.join()
    finally:
        sys.setrecursionlimit(old_limit)
    if result:
        e = result[0]
        if isinstance(e, RecursionError | MemoryError):
            what = "ran out of memory" if isinstance(e, MemoryError) else "nested too deeply"
            raise CompileFailed(
                f"the generated code could not be compiled ({what}); "
                "use --engine array, which compiles nothing per model"
            ) from None
        raise e


def _cold(text: str | None, kernels: str = "tape_kernels") -> bool:
    """Whether loading the module for ``text`` (None: the package's module ``kernels``, the
    array engine's by default) has to compile: no numba index beside it. (If numba keeps the
    kernels' cache elsewhere, a load that takes more than a second is announced too.)"""
    if text is None:
        path = Path(__file__).resolve().parent / f"{kernels}.py"
    else:
        path = module_path(text)
    return not any((path.parent / "__pycache__").glob(f"{path.stem}.*.nbi"))


def _progress_delay() -> float:
    """Seconds a cold compile runs before it is announced: 1, or ``$PENPS_PROGRESS_AFTER``
    (tests set 0 so that the line does not depend on how fast the machine is)."""
    try:
        return max(0.0, float(os.environ.get("PENPS_PROGRESS_AFTER", "1")))
    except ValueError:
        return 1.0


@contextmanager
def compile_progress(
    name: str,
    programs: int | None,
    enabled: bool,
    text: str | None = None,
    kernels: str = "tape_kernels",
) -> Iterator[None]:
    """While the body runs a cold compile for more than a second, say so on stderr
    (``compiling NAME: N programs...``), then how long it took; silent on a warm cache.
    What is compiled: the module of ``text``, else the package's module ``kernels``."""
    if not enabled or not _cold(text, kernels):
        yield
        return
    shown = threading.Event()
    what = f"{name}: {programs} programs" if programs is not None else name
    t0 = time.perf_counter()

    def announce() -> None:
        shown.set()
        print(f"compiling {what}...", file=sys.stderr, flush=True)

    timer = threading.Timer(_progress_delay(), announce)
    timer.daemon = True
    timer.start()
    try:
        yield
    finally:
        timer.cancel()
        if shown.is_set():
            print(f"compiled {what} in {time.perf_counter() - t0:.1f} s", file=sys.stderr)


#: What unpickling a truncated or garbled file raises.
_DAMAGE = (
    pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError,
    KeyError, ImportError,
)  # fmt: skip
_told: list[str] = []  # the first damaged file reported (one line per process)
_guarded = False


def _damaged(path: str, exc: BaseException) -> None:
    """Remove an unreadable cache file; say so once (the first one) per process."""
    try:
        os.unlink(path)
    except OSError:
        pass
    if not _told:
        _told.append(path)
        why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        log.warning(
            "penps: the compiled-code cache in %s was damaged (%s: %s); rebuilding the "
            "damaged entries", os.path.dirname(path), os.path.basename(path), why,
        )  # fmt: skip


def guard_numba_cache() -> None:
    """Make numba treat a cache file it cannot unpickle as a miss (removed, recompiled,
    reported once, in one line) instead of failing every later run. Idempotent; does nothing if
    this numba's cache reader is not the one it knows."""
    global _guarded
    if _guarded:
        return
    _guarded = True
    try:
        from numba.core.caching import IndexDataCacheFile
    except ImportError:  # pragma: no cover - another numba layout
        return
    load_index = getattr(IndexDataCacheFile, "_load_index", None)
    load_data = getattr(IndexDataCacheFile, "_load_data", None)
    if load_index is None or load_data is None:  # pragma: no cover
        return

    def _load_index(self: object) -> object:
        try:
            return load_index(self)
        except _DAMAGE as e:
            _damaged(self._index_path, e)  # type: ignore[attr-defined]
            return {}  # no entries: compile, then save a fresh index

    def _load_data(self: object, name: str) -> object:
        try:
            return load_data(self, name)
        except _DAMAGE as e:
            _damaged(self._data_path(name), e)  # type: ignore[attr-defined]
            raise OSError(f"damaged cache file {name}") from e  # numba: a miss

    IndexDataCacheFile._load_index = _load_index  # type: ignore[method-assign]
    IndexDataCacheFile._load_data = _load_data  # type: ignore[method-assign]


def load_module(text: str) -> ModuleType:
    """Import the generated module for ``text`` (compiling it, or loading numba's cache).

    If loading fails while numba's cache holds entries for the module (a truncated or
    otherwise damaged file), the entries are removed, the module compiled afresh, and
    one line says so; an error that the fresh compile repeats is raised as it is.
    """
    path = write_module(text)
    name = path.stem
    mod = sys.modules.get(name)
    if mod is not None:
        return mod
    guard_numba_cache()
    check_private(path.parent)  # again, right before numba unpickles from it
    try:
        return _import(name, path)
    except CompileFailed:
        raise
    except Exception as e:
        damaged = _cache_entries(path)
        if not damaged:
            raise
        for p in damaged:
            p.unlink(missing_ok=True)
        mod = _import(name, path)
        why = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        log.warning(
            "penps: the compiled-code cache of %s was damaged (%s); rebuilding it", path.name, why
        )
        return mod


def _kernels(system: ir.IRSystem, options: Options, interp: object) -> Kernels:
    """The model's straight-line numba module (:mod:`penps.codegen.python`), from the cache
    or compiled (``options.progress``: a line on stderr while a cold compile runs)."""
    from ..codegen import python as codegen

    text = codegen.generate(system, ieee=options.ieee)
    with compile_progress(system.name, len(system.programs), options.progress, text):
        module = load_module(text)
    return Kernels(module.step, module.sample, module.init, module)


#: The jit as an engine: straight-line numba code generated and compiled per model.
ENGINE = Engine("jit", _kernels)
