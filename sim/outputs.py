"""One rule for every file the ``penps sim`` commands write (``--plot``, ``--animate``, ``-o``).

- A single-file output (``track --plot FILE.png``, ``--animate FILE.gif``) must carry the
  right extension, its folder must already exist (never created silently) and an existing
  file is refused unless ``--force``.
- A folder output (``--plot DIR``) may be created (its parent must exist); the files penps
  writes into it carry a marker (PNG metadata ``Software: penps``, a GIF comment, a first
  Markdown line), and an existing file *without* that marker is refused unless ``--force``,
  so re-running a command replaces its own figures but never a user's file.

The rules are one object, :class:`Outputs` (``Outputs(force=True)`` for ``--force``), passed
to whatever writes: commands validate their outputs up front with :meth:`Outputs.single_file`
/ :meth:`Outputs.folder` (before a long run), and the writers call :meth:`Outputs.claim` right
before writing and :meth:`Outputs.write` to write (a temporary file in the same folder, then a
rename, so a file is never half-written). They raise :class:`OutputError` (a ``ValueError``)
with a one-line message naming the option and path. A written file gets the mode a file
written in place would (the replaced file's, or 0666 less the umask), not the temporary
file's 0600.

Every ``--json`` prints through :func:`to_json`: strict JSON, ``null`` for a non-finite number
(a diverged run's infinite ISE), the document's ``status`` saying why.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from penps.outputs import file_mode

#: What penps puts into every file it writes, so that it can recognise its own files.
MARKER = "penps sim"
#: The first line of a Markdown report written by penps.
REPORT_MARKER = "<!-- written by penps sim all; re-running it replaces this file -->"


def json_safe(obj: Any) -> Any:
    """``obj`` with every non-finite float replaced by None (and numpy scalars and arrays
    made Python numbers and lists), so that it prints as strict JSON."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def to_json(doc: Any) -> str:
    """The text every ``--json`` prints: indented strict JSON (``null`` for inf and NaN)."""
    return json.dumps(json_safe(doc), indent=2, allow_nan=False)


class OutputError(ValueError):
    """An output path that penps refuses to write (one line, names the option and path)."""


def add_folder_options(p: argparse.ArgumentParser, json_help: str, plot_help: str) -> None:
    """``--json``, ``--plot DIR`` (a folder output) and ``--force``, as the table and figure
    commands spell them."""
    p.add_argument("--json", action="store_true", help=json_help)
    p.add_argument("--plot", metavar="DIR", default=None, help=plot_help)
    p.add_argument(
        "--force", action="store_true", help="replace existing files penps did not write"
    )


def written_by_penps(path: str | os.PathLike[str]) -> bool:
    """True if the file at ``path`` carries penps's marker (read from its first 4 KiB)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(4096)
    except OSError:
        return False
    return MARKER.encode() in head


def _unwritable(what: str, path: Path, exc: OSError) -> str:
    return f"{what} {path}: cannot write into folder {path.parent}: {exc.strerror or exc}"


def _probe_folder(folder: Path, option: str, given: Path) -> None:
    """Create and remove a file in ``folder``: before a long run, a folder penps cannot write
    into (read-only, even for root, where ``os.access`` says yes) is refused, naming ``given``
    (the path the user gave: the folder, or the file to write in it)."""
    try:
        fd, probe = tempfile.mkstemp(prefix=".penps-probe.", dir=folder)
    except OSError as exc:
        if given == folder:
            why = f"{option} {given}: cannot write into it: {exc.strerror or exc}"
        else:
            why = _unwritable(option, given, exc)
        raise OutputError(why) from None
    os.close(fd)
    os.unlink(probe)


@dataclass(frozen=True)
class Outputs:
    """The output rules of one command: ``force`` replaces files penps did not write."""

    force: bool = False

    def claim(self, path: str | os.PathLike[str], what: str = "output") -> Path:
        """Check right before writing ``path``: not a folder, and not an existing file that
        penps did not write (unless ``force``); its folder must exist."""
        p = Path(path)
        if p.is_dir():
            raise OutputError(f"{what} {p}: is a folder, expected a file")
        parent = p.parent
        if not parent.is_dir():
            raise OutputError(f"{what} {p}: folder {parent} does not exist")
        if p.exists() and not self.force and not written_by_penps(p):
            raise OutputError(
                f"{what} {p}: an existing file that penps did not write; use --force to replace it"
            )
        return p

    def claim_report(self, path: str | os.PathLike[str], option: str = "--plot") -> Path:
        """Like :meth:`claim` for a Markdown report: penps's own report starts with
        :data:`REPORT_MARKER` on its first line; any other existing file needs ``force``."""
        p = Path(path)
        if p.is_dir():
            raise OutputError(f"{option}: {p} is a folder, expected a file")
        if p.exists() and not self.force:
            try:
                with open(p, encoding="utf-8", errors="replace") as fh:
                    first = fh.readline().rstrip("\n")
            except OSError as exc:
                raise OutputError(f"{option}: cannot read {p}: {exc.strerror or exc}") from None
            if first != REPORT_MARKER:
                raise OutputError(
                    f"{option}: {p} exists and was not written by penps; use --force to replace it"
                )
        return p

    def single_file(self, path: str, option: str, extensions: tuple[str, ...]) -> Path:
        """Validate a single-file output given as ``option`` (e.g. ``--plot``): the extension
        must be one of ``extensions``, the folder must exist, an existing file needs ``force``."""
        p = Path(path)
        if p.is_dir():
            raise OutputError(
                f"{option} {path}: is a folder, expected a {'/'.join(extensions)} file"
            )
        if p.suffix.lower() not in extensions:
            raise OutputError(
                f"{option} {path}: expected a file name ending in {' or '.join(extensions)}"
            )
        parent = p.parent
        if not parent.is_dir():
            raise OutputError(f"{option} {path}: folder {parent} does not exist")
        if p.exists() and not self.force:
            raise OutputError(f"{option} {path}: file exists; use --force to replace it")
        _probe_folder(parent, option, p)
        return p

    def folder(self, path: str | os.PathLike[str], option: str = "--plot") -> Path:
        """Validate (and create) a folder output: not an existing file, parent folder exists."""
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise OutputError(f"{option} {path}: is a file, expected a folder")
        if not p.exists():
            parent = p.parent
            if not parent.is_dir():
                raise OutputError(f"{option} {path}: folder {parent} does not exist")
            try:
                p.mkdir()
            except OSError as exc:
                raise OutputError(
                    f"{option} {path}: cannot create: {exc.strerror or exc}"
                ) from None
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputError(f"{option} {path}: folder is not writable")
        _probe_folder(p, option, p)
        return p

    @staticmethod
    def subfolder(path: str | os.PathLike[str]) -> Path:
        """A folder penps makes inside a validated output folder (``DIR/table1``)."""
        p = Path(path)
        if p.exists() and not p.is_dir():
            raise OutputError(f"{p}: is a file, expected a folder")
        p.mkdir(parents=True, exist_ok=True)
        return p

    def write(
        self,
        path: str | os.PathLike[str],
        writer: Callable[[str], object],
        what: str = "output",
    ) -> str:
        """Claim ``path``, let ``writer`` write a temporary file in its folder (given its
        name), then rename it over ``path``: a reader never sees a half-written file."""
        p = self.claim(path, what)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=p.suffix, dir=p.parent)
        except OSError as exc:  # its error names the temporary file: name the user's instead
            raise OutputError(_unwritable(what, p, exc)) from None
        os.close(fd)
        try:
            os.chmod(tmp, file_mode(p))  # as a file written in place would be, not 0600
            writer(tmp)
            os.replace(tmp, p)
        except OSError as exc:
            Path(tmp).unlink(missing_ok=True)
            raise OutputError(f"{what} {p}: cannot write: {exc.strerror or exc}") from None
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return str(p)

    def write_text(self, path: str | os.PathLike[str], text: str, what: str = "output") -> str:
        """:meth:`write` for a text file (UTF-8)."""
        return self.write(path, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"), what)
