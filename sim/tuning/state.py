"""The state folder of a long run (``--out DIR`` / ``--resume DIR`` of ``tune`` and
``campaign``): a JSON state file and CSV tables, rewritten atomically after every generation or
batch, so an interrupted run loses at most the work in flight.

Rules (the project's rule for existing files, :mod:`penps_sim.outputs`): ``--out DIR`` creates
DIR if its parent exists; a DIR that already holds a run's state is refused unless ``--force``
(which starts over) and points at ``--resume``; a DIR holding anything penps did not write (a
user's ``notes.txt``, a folder) is refused unless ``--force`` (which writes beside it, never
removing it). Every file carries penps's marker: the
state file a ``"written_by"`` key, the CSV files a first ``# written by penps sim ...`` line
(read them with ``comment="#"``). Writes go to a temporary file in the same folder, then
``os.replace``: a reader (or a crash) never sees half a file.

``--resume DIR`` reads them back strictly (:func:`load_state`, :func:`read_table`): a file
that is not what penps wrote there (another program's, damaged, binary) is a
:class:`StateError` naming the file, and the line where there is one."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
import types
import typing
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from penps.outputs import write_atomically
from penps_sim import outputs

STATE_FILE = "state.json"


class StateError(ValueError):
    """A state folder that cannot be used as asked (one line, names the option and path)."""


@contextlib.contextmanager
def together() -> Iterator[None]:
    """The files of one state written together: a Ctrl-C inside the block is held back and
    raised at its end, so it cannot fall between a table and the state that counts its rows.
    (Outside the main thread, where no signal handler can be set, the block runs as it is.)"""
    caught: list[int] = []
    try:
        previous = signal.signal(signal.SIGINT, lambda signum, _frame: caught.append(signum))
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def atomic_write(path: str | os.PathLike[str], text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename
    (:func:`penps.outputs.write_atomically`: the file keeps the usual mode, not 0600)."""
    write_atomically(path, text)


def csv_text(kind: str, header: Sequence[str], rows: Iterable[Sequence[Any]]) -> str:
    """A CSV table with penps's marker line first; floats written exactly (``repr``)."""
    buf = io.StringIO()
    buf.write(f"# written by {outputs.MARKER} {kind}\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([repr(c) if isinstance(c, float) else c for c in row])
    return buf.getvalue()


def read_csv(path: str | os.PathLike[str]) -> list[dict[str, str]]:
    """The rows of a CSV written by :func:`csv_text` (marker line skipped)."""
    with open(path, encoding="utf-8", newline="") as fh:
        lines = [line for line in fh if not line.startswith("#")]
    return list(csv.DictReader(lines))


def prepare_out(path: str, kind: str, force: bool, files: Sequence[str]) -> Path:
    """Validate (and create) the ``--out`` folder of a new run of ``kind`` before it starts:
    a folder holding an earlier run's state, or any file penps did not write, is refused
    unless ``force``."""
    try:
        folder = outputs.Outputs(force=force).folder(path, "--out")
    except outputs.OutputError as exc:
        raise StateError(str(exc)) from None
    state = folder / STATE_FILE
    if state.exists() and not force:
        raise StateError(
            f"--out {path}: holds the state of an earlier run; continue it with --resume {path} "
            "or start over with --force"
        )
    if not force:
        foreign = sorted(e.name for e in os.scandir(folder) if not _ours(Path(e.path)))
        if foreign:
            more = f" (and {len(foreign) - 1} more)" if len(foreign) > 1 else ""
            raise StateError(
                f"--out {path}: holds {foreign[0]}{more}, not written by penps; give an empty "
                "folder, or --force to write beside it"
            )
    return folder


def _ours(p: Path) -> bool:
    """A regular file carrying penps's marker (a state, a table, a figure of ``--plot``)."""
    return p.is_file() and not p.is_symlink() and outputs.written_by_penps(p)


def state_path(folder: str | os.PathLike[str]) -> Path:
    """The state file of the run in ``folder``."""
    return Path(folder) / STATE_FILE


def load_state(path: str, kind: str) -> dict[str, Any]:
    """The state of a run of ``kind`` stored in folder ``path`` (``--resume``)."""
    state = state_path(path)
    where = f"--resume {path}: {state}"
    try:
        doc = json.loads(state.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise StateError(f"--resume {path}: no {STATE_FILE} there (nothing to resume)") from None
    except OSError as exc:
        raise StateError(f"{where}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise StateError(f"{where}: not UTF-8 text (not a state penps wrote)") from None
    except json.JSONDecodeError as exc:
        raise StateError(f"{where}:{exc.lineno}:{exc.colno}: not JSON: {exc.msg}") from None
    if not isinstance(doc, dict) or doc.get("written_by") != f"{outputs.MARKER} {kind}":
        raise StateError(f"{where}: not the state of a {kind} run")
    if not isinstance(doc.get("config"), dict):
        raise StateError(f'{where}: no settings ("config") in it')
    return dict(doc)


def write_state(folder: Path, kind: str, doc: dict[str, Any]) -> None:
    """Write the state file of a run of ``kind`` (atomically)."""
    text = json.dumps({"written_by": f"{outputs.MARKER} {kind}", **doc}, indent=2)
    atomic_write(folder / STATE_FILE, text + "\n")


def fits(value: Any, hint: Any) -> bool:
    """Whether the JSON ``value`` has the type ``hint`` (a setting's annotation: str, int,
    float, None, unions, list, tuple, dict of those; a JSON list stands for a tuple)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(fits(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if hint in (int, str, bool):
        return isinstance(value, hint) and (hint is bool or not isinstance(value, bool))
    if origin is list:
        return isinstance(value, list) and all(fits(v, args[0]) for v in value)
    if origin is tuple:
        return (
            isinstance(value, list | tuple)
            and len(value) == len(args)
            and all(fits(v, a) for v, a in zip(value, args, strict=True))
        )
    if origin is dict:
        return isinstance(value, dict) and all(
            fits(k, args[0]) and fits(v, args[1]) for k, v in value.items()
        )
    return isinstance(value, hint) if isinstance(hint, type) else True


@dataclass(frozen=True)
class Table:
    """The rows of a table read back by ``--resume`` (:func:`read_table`), each with its line
    number, and the conversion of its cells (a bad cell is a StateError naming file:line)."""

    path: Path
    option: str
    rows: list[tuple[int, dict[str, str]]]

    def error(self, line: int | None, what: str) -> StateError:
        return StateError(f"{self.option}: {self.path}{f':{line}' if line else ''}: {what}")

    def number(self, line: int, row: dict[str, str], column: str) -> float:
        """The float in ``row[column]`` (as :func:`csv_text` wrote it: ``repr``, inf, nan)."""
        try:
            return float(row[column])
        except ValueError:
            raise self.error(line, f"{column} {row[column]!r} is not a number") from None

    def count(self, line: int, row: dict[str, str], column: str) -> int:
        """The whole number >= 0 in ``row[column]``."""
        text = row[column]
        if not (text.isascii() and text.isdigit()):
            raise self.error(line, f"{column} {text!r} is not a whole number >= 0")
        return int(text)


def read_table(path: str | os.PathLike[str], kind: str, header: Sequence[str]) -> Table:
    """The rows of a CSV table penps wrote for a run of ``kind`` (:func:`csv_text`): the marker
    line, then ``header``, then rows of as many fields. Anything else (another program's file,
    a damaged or binary one) is a StateError naming the file and line."""
    p = Path(path)
    table = Table(p, f"--resume {p.parent}", [])
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise table.error(None, f"cannot read: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise table.error(line, "not UTF-8 text (not a table penps wrote)") from None
    marker = f"# written by {outputs.MARKER} {kind}"
    first, _, rest = text.partition("\n")
    if first.rstrip("\r") != marker:
        raise table.error(1, f"not a table penps wrote (its first line would be {marker!r})")
    reader = csv.reader(io.StringIO(rest, newline=""))
    seen_header = False
    try:
        for fields in reader:
            line = reader.line_num + 1
            if not fields:
                continue
            if not seen_header:
                if fields != list(header):
                    raise table.error(line, f"expected the header {','.join(header)}")
                seen_header = True
                continue
            if len(fields) != len(header):
                raise table.error(line, f"{len(fields)} fields, expected {len(header)}")
            table.rows.append((line, dict(zip(header, fields, strict=True))))
    except csv.Error as exc:
        raise table.error(reader.line_num + 1, f"not CSV: {exc}") from None
    return table
