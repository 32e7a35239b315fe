"""Compiling the array engine's kernels in the background, once per installation.

On a fresh install the array engine's kernels (:mod:`penps.engines.tape_kernels`) are not in
numba's cache yet, and compiling them costs seconds of CPU. When auto runs a short run of a
large model with the reference interpreter for that reason
(:func:`penps.engines.registry.choose_engine`), :func:`start` has them compiled by another
process meanwhile, so that a later run finds them in the cache. That process

- runs at the lowest priority (``nice 19``), in a session of its own, with no terminal:
  its stdin, stdout and stderr are ``/dev/null`` and its working folder is ``/``; it writes
  nothing but numba's cache files (in the cache folder's ``numba/``) and says nothing;
- is detached twice: the process :func:`start` runs exits at once, after forking the one
  that compiles, so the caller waits a few tens of milliseconds and never keeps a zombie
  (the compiling process is reparented to the system's init, which reaps it);
- runs one at a time: it holds a lock file (``numba/background.lock`` in the cache folder)
  while it works, and a start while it holds it does nothing; its compiles take numba's
  compile locks (:func:`penps.engines.jit.guard_numba_cache`), so a run that needs the
  kernels meanwhile (``--engine array``) waits for them and loads them instead of
  compiling them a second time.

``PENPS_BACKGROUND_COMPILE=0`` turns it off (so does ``NUMBA_DISABLE_JIT=1``, which compiles
nothing). Run as ``python -m penps.engines.background``, it is that process.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: The environment variable that turns the background compile off (``0``).
ENV = "PENPS_BACKGROUND_COMPILE"
#: The lock file the compiling process holds, in the cache folder's ``numba/``.
LOCK_NAME = "background.lock"


def enabled() -> bool:
    """Whether :func:`start` may start a process: not turned off, and a POSIX system (fork,
    file locks)."""
    if os.environ.get(ENV, "1").strip() == "0":
        return False
    if os.environ.get("NUMBA_DISABLE_JIT", "0").strip() not in ("", "0"):
        return False
    try:
        import fcntl  # noqa: F401
    except ImportError:  # pragma: no cover - not POSIX
        return False
    return hasattr(os, "fork") and hasattr(os, "setsid")


def lock_path() -> Path:
    """The lock file (its folder created private if needed)."""
    from . import jit

    folder = jit._folder() / jit.NUMBA_FOLDER
    folder.mkdir(mode=0o700, exist_ok=True)
    jit.check_private(folder, follow=False)
    return folder / LOCK_NAME


def _open_lock() -> int:
    return os.open(lock_path(), os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o600)


def running() -> bool:
    """Whether a background compile holds its lock now."""
    import fcntl

    try:
        fd = _open_lock()
    except OSError:
        return False
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    except OSError:  # a file system without locks
        return False
    finally:
        os.close(fd)  # releases the lock if this process took it
    return False


def start() -> bool:
    """Start compiling the kernels in a detached background process, unless that is off
    (:func:`enabled`), the cache folder cannot be used, or one runs already; whether one
    was started."""
    import subprocess

    if not enabled():
        return False
    try:
        if running():
            return False
    except OSError:
        return False
    package_root = str(Path(__file__).resolve().parents[2])  # the folder holding penps/
    path = os.environ.get("PYTHONPATH")
    env = dict(os.environ, PYTHONPATH=package_root + (os.pathsep + path if path else ""))
    try:
        subprocess.run(
            [sys.executable, "-m", "penps.engines.background"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            cwd="/",
            env=env,
            timeout=60,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return False
    return True


def compile_kernels() -> int:
    """In this process: hold the lock and compile (or load) every kernel; 0, or 1 if
    another process holds the lock."""
    import fcntl

    fd = _open_lock()
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return 1
        from . import tape

        tape.kernels(host=True)
        return 0
    finally:
        os.close(fd)


def main() -> int:
    """The detached process: fork (the parent exits at once), a session of its own, the
    lowest priority, then :func:`compile_kernels` (its errors are the foreground run's to
    meet: this process says nothing)."""
    if os.fork() > 0:
        os._exit(0)
    os.setsid()
    try:
        os.nice(19)
    except OSError:
        pass
    try:
        return compile_kernels()
    except Exception:
        return 1


if __name__ == "__main__":
    sys.exit(main())
