"""``penps run FILE --steps N``: a trace, streamed (one system or an ensemble)."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from typing import IO, Any

from ..engines import registry as engines
from ..engines.registry import AUTO_JIT_MAX_PROGRAMS
from ..fixed import parse_number
from .common import (
    PROG,
    T,
    _check_out,
    _compile,
    _Fail,
    _fmt,
    _instances,
    _Interrupted,
    _load,
    _nonneg_int,
    _parse_sets,
    _seed,
    add_number,
    file_command,
)

COMMANDS = ("run",)


#: Rows the table collects before printing, to choose its column widths from them.
TABLE_BLOCK = 2048


class TableTrace:
    """The trace as an aligned table, streamed: the widths come from the first
    :data:`TABLE_BLOCK` rows (all of them for a short run); a wider value later widens its
    column from that row on."""

    def __init__(
        self, names: Sequence[str], out: IO[str], instances: bool = False, number: Any = None
    ):
        self.cols = ["instance"] * instances + ["step", *names]
        self.out = out
        self.pending: list[list[str]] = []
        self.widths: list[int] | None = None

    def row(self, k: int, values: Sequence[float], instance: int | None = None) -> None:
        cells = ([] if instance is None else [str(instance)]) + [str(k)]
        cells += [_fmt(v) for v in values]
        if self.widths is None:
            self.pending.append(cells)
            if len(self.pending) >= TABLE_BLOCK:
                self._flush_pending()
            return
        self._write(cells)

    def _write(self, cells: list[str]) -> None:
        assert self.widths is not None
        for i, c in enumerate(cells):
            if len(c) > self.widths[i]:
                self.widths[i] = len(c)
        self.out.write("  ".join(c.rjust(w) for c, w in zip(cells, self.widths, strict=True)))
        self.out.write("\n")

    def _flush_pending(self) -> None:
        self.widths = [len(c) for c in self.cols]
        for r in self.pending:
            for i, c in enumerate(r):
                self.widths[i] = max(self.widths[i], len(c))
        self._write(self.cols)
        for r in self.pending:
            self._write(r)
        self.pending = []

    def close(self) -> None:
        if self.widths is None:
            self._flush_pending()


class CsvTrace:
    """The trace as CSV (exact values, ``repr``), streamed row by row; an ensemble's rows
    (``instances``) start with the instance."""

    def __init__(
        self, names: Sequence[str], out: IO[str], instances: bool = False, number: Any = None
    ):
        self.out = out
        out.write(",".join(["instance"] * instances + ["step", *names]) + "\n")
        # fixed point (a penps.fixed.Format): each value's exact decimal expansion
        self.text: Callable[[float], str] = (
            repr if number is None else (lambda v: number.text(number.raw(v)))
        )

    def row(self, k: int, values: Sequence[float], instance: int | None = None) -> None:
        lead = "" if instance is None else f"{instance},"
        self.out.write(f"{lead}{k},{','.join(map(self.text, values))}\n")

    def close(self) -> None:
        pass


#: The engines count steps in 64 bits (``ibuf``), and ``step`` takes an int64.
MAX_STEPS = 2**63 - 1


def _min_csv_bytes(steps: int, n_slots: int, fixed_point: bool = False) -> int:
    """A lower bound on the size of a CSV trace of ``steps`` steps: every value takes at
    least 3 characters (``0.0``; 1 in fixed point, ``0``) and a separator, every step number
    its digits."""
    total = (steps + 1) * ((2 if fixed_point else 4) * n_slots + 1)
    digits, lo = 1, 0
    while lo <= steps:
        hi = min(steps, 10**digits - 1)
        total += (hi - lo + 1) * digits
        lo, digits = hi + 1, digits + 1
    return total


def _check_steps(
    steps: int, n_slots: int, csv_path: str | None, instances: int = 1, fixed_point: bool = False
) -> None:
    """Refuse a step count that cannot finish, saying why."""
    if steps > MAX_STEPS:
        raise _Fail(
            f"--steps {steps}: more than the engines' 64-bit step counter holds "
            f"(at most {MAX_STEPS})"
        )
    if csv_path in (None, "-") or not os.path.isdir(os.path.dirname(csv_path) or "."):
        return
    if os.path.exists(csv_path) and not os.path.isfile(csv_path):
        return  # a device or a pipe (/dev/null): written as it goes, it takes no disk space
    import shutil

    from ..outputs import human_bytes

    need = instances * _min_csv_bytes(steps, n_slots, fixed_point)
    if instances > 1:  # the instance column: a digit at least, and a comma
        need += instances * (steps + 1) * 2
    free = shutil.disk_usage(os.path.dirname(csv_path) or ".").free
    if need > free:
        raise _Fail(
            f"--steps {steps}: the CSV trace needs at least {human_bytes(need)} and its folder "
            f"has {human_bytes(free)} free"
        )


def stream_trace(system: Any, steps: int, writer: Any, progress: Any = None) -> Exception | None:
    """Step ``system`` ``steps`` times, handing every state to ``writer``; memory stays
    bounded. Returns the runtime error that stopped the run, if any."""
    from ..engines.interp import PenpsRuntimeError

    writer.row(0, system.state.tolist())
    try:
        for k in range(1, steps + 1):
            system.step(1)
            writer.row(k, system.state.tolist())
            if progress is not None:
                progress.update(k)
    except PenpsRuntimeError as e:
        return e
    finally:
        if progress is not None:
            progress.close()
    return None


def composed_steps(model: Any) -> bool:
    """A TENNCell model with imports: one of its steps is one host sample (several penps
    steps, ``penps.frontend.tenncell``), so ``--steps N`` runs N samples."""
    host = model.ir.host
    return model.ast.source_format == "tenncell" and host is not None and host.max_steps > 1


class SampleStepper:
    """A system whose ``step`` is one host sample with its inputs held (their values
    now): the trace of a TENNCell model with imports, one row per TENNCell step."""

    def __init__(self, system: Any):
        self.system = system
        self.names = system.names
        self.number = system.number
        host = system.ir.host
        self._inputs = list(host.inputs) if host is not None else []

    @property
    def state(self) -> Any:
        return self.system.state

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.system.sample(self.system.state[self._inputs])


#: An ensemble's trace is computed this many values (instances x steps x slots) at a time.
ENSEMBLE_CHUNK_VALUES = 1 << 21


#: At most this many instances' runtime errors are printed in full.
ERRORS_SHOWN = 5


def stream_ensemble(ensemble: Any, steps: int, writer: Any, progress: Any = None) -> list[Any]:
    """Step every instance of ``ensemble`` ``steps`` times, handing each state to ``writer``
    (rows by step, then instance; a failed instance's rows stop at its failing step), in
    chunks of :data:`ENSEMBLE_CHUNK_VALUES` values. Returns the instances' runtime errors."""
    import numpy as np

    n, n_slots = ensemble.n, ensemble.n_slots
    for i, values in enumerate(ensemble.state.tolist()):
        writer.row(0, values, i)
    errors = []
    chunk = max(1, min(steps, ENSEMBLE_CHUNK_VALUES // max(1, n * n_slots)))
    done = 0
    try:
        while done < steps:
            k = min(chunk, steps - done)
            trace = np.empty((n, k + 1, n_slots))
            before = ensemble.steps
            failed = ensemble.run_into(trace)
            ran = ensemble.steps - before  # a failed instance: the steps before its failure
            for r in range(1, k + 1):
                for i in np.flatnonzero(ran >= r).tolist():
                    writer.row(done + r, trace[i, r].tolist(), i)
            errors += [ensemble.instance_error(i) for i in failed.tolist()]
            done += k
            if progress is not None:
                progress.update(done)
    finally:
        if progress is not None:
            progress.close()
    return errors


def _parse_vary(items: Sequence[str], n: int, sets: dict[str, float], model: Any) -> dict[str, Any]:
    """``--vary NAME=START:STOP``: per parameter the N evenly spaced values (the ends
    included; START alone for one instance)."""

    out: dict[str, Any] = {}
    for item in items:
        name, sep, rest = item.partition("=")
        name = name.strip()
        start, colon, stop = rest.partition(":")
        try:
            lo, hi = float(start), float(stop)
        except ValueError:
            lo = hi = math.nan
        if not sep or not name or not colon or not (math.isfinite(lo) and math.isfinite(hi)):
            raise _Fail(f"--vary {item!r}: expected NAME=START:STOP with two finite numbers")
        if name in out:
            raise _Fail(f"--vary {name} given twice")
        if name in sets:
            raise _Fail(f"--vary {name} and --set {name}: a parameter is varied or set, not both")
        if name in model.fixed:
            raise _Fail(
                f"--vary {name}: `{name}` sizes the model's families, fixed when the model is "
                "expanded; it cannot differ between instances (use --set)"
            )
        out[name] = spaced(lo, hi, n)
    return out


def spaced(lo: float, hi: float, n: int) -> Any:
    """N evenly spaced values from ``lo`` to ``hi``, both included (numpy's linspace).
    Where ``hi - lo`` overflows (``1e308:-1e308``), the spacing of the halves, doubled:
    halving and doubling values that large is exact, so every value is finite, the ends
    are ``lo`` and ``hi`` and the others what linspace would give with a wider exponent."""
    import numpy as np

    # linspace's last product i * step may overflow before it is replaced by the end
    with np.errstate(over="ignore"):
        if math.isfinite(hi - lo):
            return np.linspace(lo, hi, n)
        return 2.0 * np.linspace(lo / 2.0, hi / 2.0, n)


def _write_trace(
    csv_path: str | None, make: Callable[[IO[str]], Any], run: Callable[[Any], T]
) -> T:
    """``run(writer)`` with a writer (``make(stream)``) on stdout, or on the CSV file written
    atomically (Ctrl-C or an error leaves no file); returns what ``run`` returns."""
    from ..outputs import atomic_file

    if csv_path in (None, "-"):
        writer = make(sys.stdout)
        result = run(writer)
        writer.close()
        return result
    try:
        with atomic_file(csv_path) as f:
            writer = make(f)
            result = run(writer)
            writer.close()
    except KeyboardInterrupt:
        raise _Interrupted(f"{csv_path} not written") from None
    except OSError as e:
        raise _Fail(f"{csv_path}: {e.strerror or e}") from None
    return result


def _run_progress(args: argparse.Namespace) -> Any:
    """The progress line of ``penps run`` (from now: the compile is done), or None on a
    terminal, where the rows themselves show progress."""
    from ..progress import Progress, isatty

    if args.csv not in (None, "-") or not isatty(sys.stdout):
        return Progress(args.steps, "steps")
    return None


def _run_ensemble(args: argparse.Namespace, model: Any, make: Any) -> int:
    from ..ensemble import check_instances
    from ..kernel import IBUF_LEN, Layout

    n = args.instances
    check_instances(n, 8 * (Layout.of(model.ir).buf_len + IBUF_LEN), model.ir.name)
    varied = _parse_vary(args.vary or [], n, _parse_sets(args.set or []), model)
    ens = _compile(model, args.engine, False, seed=args.seed, ieee=args.ieee, instances=n,
                   params=varied, number=args.number)  # fmt: skip
    if args.verbose:
        print(f"engine: {ens.engine} ({ens.engine_reason}); {n} instances on {ens.threads} "
              f"thread{'s' * (ens.threads != 1)}", file=sys.stderr)  # fmt: skip
    progress = _run_progress(args)
    errors = _write_trace(
        args.csv, make(ens.names, instances=True, number=ens.number),
        lambda writer: stream_ensemble(ens, args.steps, writer, progress),
    )  # fmt: skip
    if not errors:
        return 0
    for error in errors[:ERRORS_SHOWN]:
        print(str(error), file=sys.stderr)
    shown = f" (the first {ERRORS_SHOWN} shown)" if len(errors) > ERRORS_SHOWN else ""
    print(f"{PROG}: {len(errors)} of {n} instances failed{shown}", file=sys.stderr)
    return 1


def read_inputs(path: str, names: Sequence[str], number: Any = None) -> list[list[float]]:
    """The rows of an inputs CSV, as the values of ``names`` (its columns matched by name, in
    any order); a missing or unknown column, a ragged row or a value that is not a number
    is one line naming the file and the line. In fixed point (``number``, a Format) each
    decimal is rounded into the format exactly (:func:`_fixed_cell`)."""
    import csv

    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = list(csv.reader(f))
    except OSError as e:
        raise _Fail(f"{path}: {e.strerror or e}") from None
    except csv.Error as e:
        raise _Fail(f"{path}: not a CSV file ({e})") from None
    if not lines:
        raise _Fail(f"{path}:1: no header (the model's inputs: {', '.join(names)})")
    header = [h.strip() for h in lines[0]]
    for h in header:
        if h not in names:
            raise _Fail(f"{path}:1: column `{h}` is not an input of the model "
                        f"(its inputs: {', '.join(names)})")  # fmt: skip
    for n in names:
        if n not in header:
            raise _Fail(f"{path}:1: no column `{n}` (the model's inputs: {', '.join(names)})")
    where = [header.index(n) for n in names]
    rows: list[list[float]] = []
    for k, cells in enumerate(lines[1:], start=2):
        if not cells:
            continue  # a blank line
        if len(cells) != len(header):
            raise _Fail(f"{path}:{k}: {len(cells)} values, the header has {len(header)}")
        row = []
        for n, j in zip(names, where, strict=True):
            try:
                v = float(cells[j])
                row.append(v if number is None else _fixed_cell(cells[j], v, number))
            except ValueError:
                raise _Fail(f"{path}:{k}: `{cells[j]}` in column `{n}` is not a number") from None
        rows.append(row)
    return rows


def _fixed_cell(cell: str, v: float, number: Any) -> float:
    """A decimal cell in fixed point: round(cell * 2^F) from its exact decimal (ties to even,
    one rounding; not through the nearest double), as the value of the format; a value the
    format does not hold stays out of range, for the sample to refuse."""
    from decimal import Decimal
    from fractions import Fraction

    if not math.isfinite(v):
        return v
    r = round(Fraction(Decimal(cell.strip().replace("_", ""))) * number.one)
    if number.fits(r):
        return float(number.value(r))
    return v if number.round(v) is None else math.ldexp(float(r), -number.frac)


def _run_inputs(args: argparse.Namespace, model: Any, kind: Any) -> int:
    """IO mode: one host sample per row of ``--inputs``; the rows of the trace are the
    outputs (every value, if the host names no output) before the first sample (step 0)
    and after each."""
    import numpy as np

    from ..engines.interp import PenpsRuntimeError

    host = model.ir.host
    if host is None or not host.inputs:
        raise _Fail(f"{args.file}: --inputs needs a model with host inputs (it has none)")
    slots = model.ir.slots
    number = parse_number(args.number)
    rows = read_inputs(args.inputs, [slots[i].name for i in host.inputs], number)
    shown = list(host.outputs) or list(range(len(slots)))
    names = [slots[i].name for i in shown]
    system = _compile(
        model, args.engine, args.verbose, seed=args.seed, ieee=args.ieee, number=args.number
    )

    def run(writer: Any) -> Exception | None:
        writer.row(0, [float(system.state[i]) for i in shown])
        for k, row in enumerate(rows, start=1):
            try:
                out = system.sample(np.array(row, dtype=np.float64))
            except PenpsRuntimeError as e:
                return e
            writer.row(k, [float(v) for v in (out if host.outputs else system.state)])
        return None

    failure = _write_trace(args.csv, lambda out: kind(names, out, number=system.number), run)
    if failure is not None:
        print(str(failure), file=sys.stderr)
        return 1
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    if (args.steps is None) == (args.inputs is None):
        raise _Fail("give --steps N, or --inputs IN.csv (one host sample per row)")
    if args.inputs is not None and args.instances is not None:
        raise _Fail("--inputs runs one system; it does not take --instances")
    if args.vary and args.instances is None:
        raise _Fail("--vary needs --instances N (it spreads a parameter over the instances)")
    _check_out(args.csv, args.force, "--csv")  # before the run, not after it
    sets = _parse_sets(args.set or [])
    model = _load(args.file, args.format, sets)
    kind = TableTrace if args.csv is None else CsvTrace
    if args.inputs is not None:
        return _run_inputs(args, model, kind)
    fixed_point = args.number != "float"
    _check_steps(args.steps, len(model.ir.slots), args.csv, args.instances or 1, fixed_point)

    def make(
        names: Sequence[str], instances: bool = False, number: Any = None
    ) -> Callable[[IO[str]], Any]:
        return lambda out: kind(names, out, instances, number)

    if args.instances is not None:
        if composed_steps(model):
            raise _Fail(f"{args.file}: --instances does not run a TENNCell model with imports")
        return _run_ensemble(args, model, make)
    composed = composed_steps(model)  # a step is then a host sample (many steps)
    system = _compile(
        model, args.engine, args.verbose, seed=args.seed, ieee=args.ieee, number=args.number,
        steps=None if composed else args.steps,
    )  # fmt: skip
    if composed:
        system = SampleStepper(system)
    progress = _run_progress(args)
    failure = _write_trace(
        args.csv, make(system.names, number=system.number),
        lambda writer: stream_trace(system, args.steps, writer, progress),
    )  # fmt: skip
    if failure is not None:
        print(str(failure), file=sys.stderr)
        return 1
    return 0


def register(sub: Any) -> None:
    """Add `run` to the subcommands ``sub``."""
    c = file_command(
        sub,
        "run",
        "run N steps and print the trace (rows are streamed; memory does not grow with N)",
    )
    c.add_argument(
        "--steps", type=_nonneg_int, metavar="N",
        help=f"steps to run after the initial state (0..{MAX_STEPS})",
    )  # fmt: skip
    c.add_argument(
        "--inputs", metavar="IN.csv",
        help="IO mode (instead of --steps): one host sample per row of IN.csv, its columns "
        "the host's inputs by name; the trace has the outputs, row 0 before the first sample",
    )  # fmt: skip
    c.add_argument(
        "--engine",
        choices=engines.names(),
        default="auto",
        help=f"auto (default): jit up to {AUTO_JIT_MAX_PROGRAMS} programs, array above; "
        "interp: the reference interpreter",
    )
    c.add_argument(
        "-v", "--verbose", action="store_true", help="say which engine runs and why (stderr)"
    )
    c.add_argument(
        "--seed", type=_seed, default=0, metavar="S",
        help="seed of the random membranes' generator, 0..2^64-1 (default: 0)",
    )  # fmt: skip
    c.add_argument(
        "--set", action="append", metavar="NAME=VALUE",
        help="set a parameter (repeat for several; each name at most once)",
    )  # fmt: skip
    c.add_argument(
        "--csv", metavar="OUT",
        help="write the trace as CSV with exact values ('-' for stdout); a long run shows "
        "progress on stderr",
    )  # fmt: skip
    c.add_argument("--force", action="store_true", help="overwrite the CSV file if it exists")
    c.add_argument(
        "--ieee", action="store_true", help="let inf/nan propagate instead of stopping the run"
    )
    add_number(c)
    c.add_argument(
        "--instances", type=_instances, metavar="N",
        help="run N instances at once, in parallel (NUMBA_NUM_THREADS threads); instance i "
        "gets the seed S+i; the trace's rows start with the instance",
    )  # fmt: skip
    c.add_argument(
        "--vary", action="append", metavar="NAME=START:STOP",
        help="with --instances N: instance i gets the i-th of N evenly spaced values of the "
        "parameter NAME, START and STOP included (repeat for several parameters)",
    )  # fmt: skip
    c.set_defaults(handler=cmd_run)
