"""The state folder of a long run (``--out DIR`` / ``--resume DIR`` of ``tune`` and
``campaign``): a JSON state file and CSV tables, rewritten atomically after every generation or
batch, so an interrupted run loses at most the work in flight.

Rules (the project's rule for existing files, :mod:`penps_sim.outputs`): ``--out DIR`` creates
DIR if its parent exists; a DIR that already holds a run's state is refused unless ``--force``
(which starts over) and points at ``--resume``; any other existing file penps would write there
is refused unless penps wrote it or ``--force`` is given. Every file carries penps's marker: the
state file a ``"written_by"`` key, the CSV files a first ``# written by penps sim ...`` line
(read them with ``comment="#"``). Writes go to a temporary file in the same folder, then
``os.replace``: a reader (or a crash) never sees half a file."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
from collections.abc import Iterable, Iterator, Sequence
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
    """Validate (and create) the ``--out`` folder of a new run of ``kind`` before it starts."""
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
    for name in (STATE_FILE, *files):
        p = folder / name
        if p.exists() and not force and not outputs.written_by_penps(p):
            raise StateError(
                f"--out {path}: {name} exists and was not written by penps; use --force"
            )
    return folder


def load_state(path: str, kind: str) -> dict[str, Any]:
    """The state of a run of ``kind`` stored in folder ``path`` (``--resume``)."""
    state = Path(path) / STATE_FILE
    try:
        doc = json.loads(state.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StateError(f"--resume {path}: no {STATE_FILE} there (nothing to resume)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise StateError(f"--resume {path}: cannot read {STATE_FILE}: {exc}") from None
    if doc.get("written_by") != f"{outputs.MARKER} {kind}":
        raise StateError(f"--resume {path}: {STATE_FILE} is not the state of a {kind} run")
    return dict(doc)


def write_state(folder: Path, kind: str, doc: dict[str, Any]) -> None:
    """Write the state file of a run of ``kind`` (atomically)."""
    text = json.dumps({"written_by": f"{outputs.MARKER} {kind}", **doc}, indent=2)
    atomic_write(folder / STATE_FILE, text + "\n")
