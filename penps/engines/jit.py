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
damaged cache entry (a truncated index or code file, garbage, a folder in its place) is
removed and rebuilt, with one line on stderr.

numba's machine code for penps's own kernels (the array engine's, the ensemble drivers,
the simulator's: every ``cache=True`` function in a source folder registered with
:func:`own_numba_cache`) goes under the same folder too, in ``numba/`` (numba's own
``NUMBA_CACHE_DIR``, when it is set, holds all of numba's caches and wins). If no folder
can be written at all, the kernels are compiled in every process, with one line saying so.
"""

from __future__ import annotations

import hashlib
import importlib.util
import logging
import os
import pickle
import shutil
import stat
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType
from typing import Any

from .. import ir
from ..diagnostics import PenpsError
from ..outputs import write_atomically  # also used by the C back end
from ..version import __version__
from .engine import Engine, Kernels, Options

MODULE_PREFIX = "penps_kernel_"
#: The cache folder's subfolder for numba's code of penps's own kernels.
NUMBA_FOLDER = "numba"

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


def check_private(folder: Path, follow: bool = True) -> None:
    """Raise :class:`UnsafeCacheError` unless ``folder`` is a directory owned by this user
    that no other user can write. With ``follow=False`` the check is of ``folder`` itself
    (``lstat``), and a symbolic link is refused: in a shared folder such as the system's
    temporary directory, anyone can plant a link to a folder of this user's."""
    st = os.stat(folder) if follow else os.lstat(folder)
    if stat.S_ISLNK(st.st_mode):
        raise UnsafeCacheError(f"{folder} is a symbolic link")
    if not stat.S_ISDIR(st.st_mode):
        raise UnsafeCacheError(f"{folder} is not a folder")
    uid = _uid()
    if uid is not None and st.st_uid != uid:
        raise UnsafeCacheError(f"{folder} is owned by another user (uid {st.st_uid})")
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        raise UnsafeCacheError(
            f"{folder} is writable by other users (mode {stat.S_IMODE(st.st_mode):04o})"
        )


def _prepare(folder: Path, follow: bool = True) -> Path:
    """Create ``folder`` (mode 0700) if needed and check it and its ``__pycache__`` and
    ``numba`` (``follow=False``: ``folder`` itself must not be a symbolic link)."""
    folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    check_private(folder, follow)
    for sub in ("__pycache__", NUMBA_FOLDER):
        if os.path.lexists(folder / sub):
            check_private(folder / sub, follow=False)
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
            use = _prepare(_fallback_dir(), follow=False)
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
    array engine's by default) has to compile: no numba index for it where numba keeps it.
    (If numba keeps the code elsewhere, under ``NUMBA_CACHE_DIR``, a load that takes more
    than a second is announced too.)"""
    if text is None:
        path = Path(__file__).resolve().parent / f"{kernels}.py"
        where = own_numba_folder(str(path))
    else:
        path = module_path(text)
        where = path.parent / "__pycache__"
    return not any(where.glob(f"{path.stem}.*.nbi"))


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
    cold: bool | None = None,
) -> Iterator[None]:
    """While the body runs a cold compile for more than a second, say so on stderr
    (``compiling NAME: N programs...``), then how long it took; silent on a warm cache.
    What is compiled: the module of ``text``, else the package's module ``kernels``
    (``cold``: whether that is cold, when the caller knows better)."""
    if not enabled or not (_cold(text, kernels) if cold is None else cold):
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


#: What unpickling a truncated or garbled file raises (and reading a folder in its place).
_DAMAGE = (
    pickle.UnpicklingError, EOFError, ValueError, TypeError, AttributeError, IndexError,
    KeyError, ImportError, IsADirectoryError,
)  # fmt: skip
_told: list[str] = []  # the first cache fault reported (one line per process)
_guarded = False


def _note(message: str, *args: object) -> None:
    """One line about numba's cache: only the first of the process is shown."""
    if not _told:
        _told.append(message % args)
        log.warning(message, *args)


def _why(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def _damaged(path: str, exc: BaseException) -> None:
    """Remove an unreadable cache file (or the folder in its place); say so once per process."""
    try:
        if os.path.isdir(path) and not os.path.islink(path):
            shutil.rmtree(path)
        else:
            os.unlink(path)
    except OSError:
        pass
    _note(
        "penps: the compiled-code cache in %s was damaged (%s: %s); rebuilding the "
        "damaged entries", os.path.dirname(path), os.path.basename(path), _why(exc),
    )  # fmt: skip


#: numba cache folders that are not used: nothing is loaded from them or saved to them (the
#: folder penps chose could not be made private and writable, so the kernels are compiled
#: in every process).
_uncached: set[str] = set()
#: The source folders whose numba caches :func:`own_numba_cache` keeps in the cache folder.
_own_roots: list[str] = []
_located = False


def own_numba_folder(py_file: str) -> Path:
    """Where numba's code for the ``cache=True`` functions of ``py_file`` (a module in a
    folder given to :func:`own_numba_cache`) is kept: ``numba/<folder>_<hash>`` in the
    cache folder (the name as numba's own ``NUMBA_CACHE_DIR`` layout gives it)."""
    from numba.core.caching import _CacheLocator

    sub = _CacheLocator.get_suitable_cache_subpath(py_file)
    try:
        base = _folder()
    except OSError:  # not even a fresh private folder: the preferred place, unused
        base = cache_dir()
    return base / NUMBA_FOLDER / sub


def _is_own(py_file: str) -> bool:
    real = os.path.realpath(py_file)
    return any(real.startswith(root + os.sep) for root in _own_roots)


def own_numba_cache(root: str | os.PathLike[str] | None = None) -> None:
    """Keep numba's machine code of every ``cache=True`` function of the modules under
    ``root`` (default: the penps package) in the cache folder's ``numba/`` instead of the
    source tree's ``__pycache__``, with the checks of the generated modules' cache (a private
    folder, damage rebuilt, no writable folder: compiled in every process, one line).

    numba chooses a function's cache folder when it is decorated, so a module calls this
    before its first ``@njit(cache=True)``. Idempotent. Functions elsewhere keep numba's
    own locators; numba's ``NUMBA_CACHE_DIR``, when it is set, still comes first."""
    guard_numba_cache()
    if root is None:  # the package folder (this module is penps/engines/jit.py)
        root = os.fspath(Path(__file__).resolve().parents[1])
    real = os.path.realpath(root)
    if real not in _own_roots:
        _own_roots.append(real)
    _install_locator()


def _install_locator() -> None:
    """Put penps's locator in numba's list, right after the one of ``NUMBA_CACHE_DIR``."""
    global _located
    if _located:
        return
    _located = True
    from numba.core import caching

    provided = caching.UserProvidedCacheLocator

    class OwnKernelLocator(provided):  # type: ignore[misc,valid-type]
        """numba's locator for the modules under :func:`own_numba_cache`'s folders."""

        def __init__(self, py_func: Any, py_file: str) -> None:
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno
            self._cache_path = str(own_numba_folder(py_file))

        def ensure_cache_path(self) -> None:
            if self._cache_path in _uncached:  # numba asks again before each save
                return
            path = Path(self._cache_path)
            base = path.parent.parent
            for folder in (path.parent, path):  # numba/ and its folder for this source
                folder.mkdir(mode=0o700, exist_ok=True)
                check_private(folder, follow=False)
            check_private(base)
            tempfile.TemporaryFile(dir=path).close()

        @classmethod
        def from_function(cls, py_func: Any, py_file: str) -> Any:
            if not _is_own(py_file):
                return None
            self = cls(py_func, py_file)
            try:
                self.ensure_cache_path()
            except OSError as e:
                if self._cache_path not in _uncached:
                    _uncached.add(self._cache_path)
                    _note(
                        "penps: cannot use %s for the compiled kernels (%s); compiling them "
                        "in every run", self._cache_path, _why(e),
                    )  # fmt: skip
            return self  # never None: no "cannot cache function" for penps's kernels

    impl = caching.CacheImpl
    classes = list(impl._locator_classes)
    at = classes.index(provided) + 1 if provided in classes else 0
    classes.insert(at, OwnKernelLocator)
    impl._locator_classes = classes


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

    save = IndexDataCacheFile.save

    def _load_index(self: Any) -> object:
        if self._cache_path in _uncached:
            return {}
        try:
            return load_index(self)
        except _DAMAGE as e:
            _damaged(self._index_path, e)
            return {}  # no entries: compile, then save a fresh index

    def _load_data(self: Any, name: str) -> object:
        try:
            return load_data(self, name)
        except _DAMAGE as e:
            _damaged(self._data_path(name), e)
            raise OSError(f"damaged cache file {name}") from e  # numba: a miss

    def _save(self: Any, key: object, data: object) -> None:
        if self._cache_path in _uncached:
            return
        try:
            save(self, key, data)
        except OSError as e:  # the code is compiled; it is just not kept for the next run
            _note(
                "penps: cannot write the compiled-code cache in %s (%s); compiling again "
                "in the next run", self._cache_path, _why(e),
            )  # fmt: skip

    IndexDataCacheFile._load_index = _load_index  # type: ignore[method-assign]
    IndexDataCacheFile._load_data = _load_data  # type: ignore[method-assign]
    IndexDataCacheFile.save = _save  # type: ignore[method-assign]
    _install_compile_lock()


#: Longest wait, in seconds, for another process's compile of the same function; after it
#: the function is compiled here too (a stopped process must not stop every other one).
COMPILE_WAIT = 600.0
_held = threading.local()  # the lock files this thread holds (a nested compile of the same
# function, for another signature, must not wait for itself)


def _lock_path(dispatcher: Any) -> str | None:
    """The lock file of a ``cache=True`` function of penps's (its own kernels, a generated
    module in the cache folder) beside its numba index, or None (no disk cache, another
    program's function, or a cache folder that is not used)."""
    from numba.core.caching import FunctionCache

    cache = getattr(dispatcher, "_cache", None)
    if not isinstance(cache, FunctionCache):
        return None
    folder = getattr(cache, "_cache_path", None)
    base = getattr(getattr(cache, "_impl", None), "filename_base", None)
    py_file = getattr(getattr(cache, "_py_func", None), "__code__", None)
    py_file = getattr(py_file, "co_filename", None)
    if not (isinstance(folder, str) and isinstance(base, str) and isinstance(py_file, str)):
        return None
    if folder in _uncached:
        return None
    if not (_is_own(py_file) or Path(py_file).parent in set(_chosen.values())):
        return None
    return os.path.join(folder, f".{base}.lock")


@contextmanager
def _compile_lock(path: str) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if needed) while the body runs: the
    other processes compiling the same function wait for this one's code (then load it
    from the cache) instead of compiling it again. Without ``fcntl``, or when the file cannot
    be opened, the body runs unlocked; after :data:`COMPILE_WAIT` seconds it runs anyway."""
    held: set[str] = _held.__dict__.setdefault("paths", set())
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX
        fcntl = None  # type: ignore[assignment]
    fd = -1
    if fcntl is not None and path not in held:
        try:  # the folder is this user's alone (checked before numba uses it)
            fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o600)
        except OSError:
            fd = -1
    if fd < 0:
        yield
        return
    try:
        deadline = time.monotonic() + COMPILE_WAIT
        locked = False
        while not locked:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                locked = True
            except BlockingIOError:  # another process compiles it now
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            except OSError:  # a file system without locks
                break
        held.add(path)
        try:
            yield
        finally:
            held.discard(path)
    finally:
        os.close(fd)  # closing the file releases the lock


def _install_compile_lock() -> None:
    """Make numba compile each of penps's cached functions in one process at a time: two
    processes (test workers, tuning workers, two runs) that need the same cold kernel at once
    compile it once; the later one waits and loads the first one's code from the cache.
    What is compiled, and the machine code, are numba's as before."""
    from numba.core import dispatcher
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.sigutils import normalize_signature

    compile = dispatcher.Dispatcher.compile
    if getattr(compile, "_penps_lock", False):
        return

    def locked_compile(self: Any, sig: Any) -> Any:
        # numba's own lock first (as in Dispatcher.compile): within a process compiles are
        # one at a time, so a thread never waits for a file another thread of it holds
        with global_compiler_lock:
            path = _lock_path(self)
            if path is None or tuple(normalize_signature(sig)[0]) in self.overloads:
                return compile(self, sig)
            with _compile_lock(path):
                return compile(self, sig)

    locked_compile._penps_lock = True  # type: ignore[attr-defined]
    dispatcher.Dispatcher.compile = locked_compile  # type: ignore[method-assign]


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
    from ..fixed import parse_number

    number = parse_number(options.number)
    if number is not None:
        from ..codegen import fixed_python

        text = fixed_python.generate(system, number)
    else:
        text = codegen.generate(system, ieee=options.ieee)
    with compile_progress(system.name, len(system.programs), options.progress, text):
        module = load_module(text)
    return Kernels(module.step, module.sample, module.init, module)


#: The jit as an engine: straight-line numba code generated and compiled per model.
ENGINE = Engine("jit", _kernels)
