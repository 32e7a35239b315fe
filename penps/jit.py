"""The disk cache of generated modules, and importing them.

numba caches machine code only for functions that live in a real file, keyed by that
file's path and modification time. So each generated module is written once, atomically,
to ``$PENPS_CACHE`` (default ``~/.cache/penps``) under a hash of its text and of every
version that affects the binary (penps, numba, numpy, python); it is never rewritten
while its content is right, so numba's ``cache=True`` finds its compiled code beside it
(in ``__pycache__``) in the next process.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import sys
import tempfile
import threading
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from types import ModuleType

from . import __version__

MODULE_PREFIX = "penps_kernel_"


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
    """Where the module for this text lives in the cache."""
    return cache_dir() / f"{MODULE_PREFIX}{cache_key(text)}.py"


def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to a temporary file beside ``path``, then rename it into place."""
    fd, tmp = tempfile.mkstemp(prefix=path.stem + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _fallback_dir() -> Path:
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"penps-cache-{uid}"


def write_module(text: str) -> Path:
    """Make sure the cache holds this module's text; return its path.

    If the cache folder cannot be written (a read-only home, say), a folder in the
    system's temporary directory is used instead, with a warning.
    """
    path = module_path(text)
    try:
        return _ensure(path, text)
    except OSError as e:
        fallback = _fallback_dir() / path.name
        warnings.warn(
            f"penps: cannot write the cache {path.parent} ({e.strerror or e}); "
            f"using {fallback.parent}",
            RuntimeWarning,
            stacklevel=2,
        )
        return _ensure(fallback, text)


def _ensure(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        current = path.read_text(encoding="utf-8")
    except (FileNotFoundError, UnicodeDecodeError):
        current = None
    if current != text:  # missing or damaged: (re)write; an intact file keeps its mtime
        write_atomically(path, text)
    return path


def load_module(text: str) -> ModuleType:
    """Import the generated module for ``text`` (compiling it, or loading numba's cache)."""
    path = write_module(text)
    name = path.stem
    mod = sys.modules.get(name)
    if mod is not None:
        return mod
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


class CompileFailed(RuntimeError):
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


def _cold(text: str | None) -> bool:
    """Whether loading the module for ``text`` (None: the array engine's kernels) has to
    compile: no numba index beside it. (If numba keeps the kernels' cache elsewhere, a
    load that takes more than a second is announced too.)"""
    if text is None:
        path = Path(__file__).resolve().parent / "tape_kernels.py"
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
    name: str, programs: int | None, enabled: bool, text: str | None = None
) -> Iterator[None]:
    """While the body runs a cold compile for more than a second, say so on stderr
    (``compiling NAME: N programs...``), then how long it took; silent on a warm cache."""
    if not enabled or not _cold(text):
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
