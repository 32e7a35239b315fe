"""Output files: checked before any work, written atomically.

Every file penps writes goes through :func:`atomic_file`: the content is written to a
temporary file in the same folder, flushed, and renamed over the target only when it is
complete. An interrupted or failed write (Ctrl-C, a full disk) leaves the previous file as
it was and no temporary file behind. Devices and pipes (``/dev/null``, ``/dev/stdout``, a
FIFO) cannot be replaced by a rename, so they are written directly.

:func:`check_output` is the check a command makes before it computes anything: the folder
must exist, the path must not be a folder, and an existing regular file is replaced only
with ``--force``. It raises :class:`OutputPathError` with one line naming the path.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

__all__ = [
    "OutputPathError",
    "atomic_file",
    "check_output",
    "file_mode",
    "human_bytes",
    "write_atomically",
]


class OutputPathError(OSError):
    """An output path that cannot or must not be written (one line, names the path)."""


def check_output(path: str | os.PathLike[str], force: bool = False, what: str = "") -> Path:
    """Check ``path`` before any work is done; return it. ``what`` (an option name such as
    ``--csv``) starts the message."""
    p = Path(path)
    lead = f"{what} {p}" if what else str(p)
    if p.is_dir():
        raise OutputPathError(f"{lead}: is a folder, expected a file name")
    parent = p.parent
    if not parent.is_dir():
        raise OutputPathError(f"{lead}: folder {parent} does not exist")
    if p.is_file() and not force:
        raise OutputPathError(f"{lead}: exists; not overwriting it (use --force)")
    if p.exists() and not p.is_file():  # a device or a pipe: written as asked
        return p
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputPathError(f"{lead}: folder {parent} is not writable")
    return p


def human_bytes(n: float) -> str:
    """A byte count for a message: ``512 B``, ``20.0 GB``, ``200.0 TB`` (powers of 1000)."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} PB"  # pragma: no cover


def file_mode(path: str | os.PathLike[str]) -> int:
    """The mode a file written at ``path`` gets: the replaced file's, or the usual one for a
    new file (0666 less the umask; a temporary file alone would be 0600)."""
    try:
        return stat.S_IMODE(os.stat(path).st_mode)  # a replaced file keeps its mode
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextlib.contextmanager
def atomic_file(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """``with atomic_file(p) as f: ...`` writes ``p`` atomically (see the module docstring);
    ``mode`` is ``"w"`` (UTF-8 text) or ``"wb"``."""
    if mode not in ("w", "wb"):
        raise ValueError(f"mode must be 'w' or 'wb', not {mode!r}")
    p = Path(path)
    encoding = "utf-8" if mode == "w" else None
    f: IO[Any]
    if p.exists() and not p.is_file():
        with open(p, mode, encoding=encoding) as f:
            yield f
        return
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        os.chmod(tmp, file_mode(p))
        with os.fdopen(fd, mode, encoding=encoding) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_atomically(path: str | os.PathLike[str], data: str | bytes) -> None:
    """Write all of ``data`` (text as UTF-8) to ``path`` atomically."""
    with atomic_file(path, "w" if isinstance(data, str) else "wb") as f:
        f.write(data)
