"""The one reader of a model's source file (``.penps``, ``.pep``, ``.yaml``, and the files
``use`` names): only a regular file, at most :data:`MAX_SOURCE_BYTES`, without blocking.

A leaf of the front end (it imports nothing of penps), so that every reader, the printer's
diagnostics included, can use it; :mod:`penps.frontend.source` re-exports it.
"""

from __future__ import annotations

import errno
import os
import stat

__all__ = ["MAX_SOURCE_BYTES", "SourceFileError", "read_source"]

#: The largest source file read (1 GiB). A generated model of 10^6 programs is about 115 MB;
#: a file beyond this is refused without reading it, so that a mistaken path cannot exhaust
#: the memory.
MAX_SOURCE_BYTES = 1 << 30

_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISSOCK, "a socket"),
)


class SourceFileError(OSError):
    """A source path that is not read: not a regular file, or too large. ``strerror`` is
    the reason (``not a regular file (a FIFO)``), as for any other :class:`OSError`."""


def _check(mode: int, size: int, path: str) -> None:
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "not a file")
        raise SourceFileError(errno.EINVAL, f"not a regular file ({kind})", path)
    if size > MAX_SOURCE_BYTES:
        raise SourceFileError(
            errno.EFBIG, f"larger than {MAX_SOURCE_BYTES >> 30} GiB ({size} bytes)", path
        )


def read_source(path: str | os.PathLike[str], encoding: str = "utf-8-sig") -> str:
    """The text of the source file at ``path`` (``utf-8-sig``: a leading byte-order mark is
    skipped). Raises :class:`SourceFileError` (an :class:`OSError`) for what is not a
    regular file or is too large, :class:`OSError` for what cannot be read and
    :class:`UnicodeDecodeError` for what is not text in ``encoding``."""
    name = os.fspath(path)
    st = os.stat(name)  # before opening: opening a FIFO would wait for a writer
    _check(st.st_mode, st.st_size, name)
    fd = os.open(name, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    with open(fd, "rb", closefd=True) as f:
        st = os.fstat(f.fileno())  # the file opened, which may not be the one checked
        _check(st.st_mode, st.st_size, name)
        # read(n) allocates n bytes up front: ask for the size the file has, then (if it
        # grew since) the rest in pieces, up to the cap
        parts = [f.read(st.st_size + 1)]
        total = len(parts[0])
        while total > st.st_size and total <= MAX_SOURCE_BYTES and parts[-1]:
            parts.append(f.read(min(1 << 20, MAX_SOURCE_BYTES + 1 - total)))
            total += len(parts[-1])
        data = b"".join(parts)
    if len(data) > MAX_SOURCE_BYTES:  # it grew while being read
        raise SourceFileError(errno.EFBIG, f"larger than {MAX_SOURCE_BYTES >> 30} GiB", name)
    return data.decode(encoding)
