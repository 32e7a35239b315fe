"""``penps sim campaign``: Monte Carlo robustness of inner controllers over many disturbed runs.

Run ``i`` (0 .. N-1) draws its scenario from ``numpy.random.default_rng([seed, i])``, the same
for every controller (a paired comparison: each controller meets the same N robots and
disturbances). The draws, in the spirit of the variations (32) of the paper, on top of the
chosen ``--disturbance`` scenario:

- the inertia steps up by ``dI ~ U(0, 0.35)`` kg m^2 at ``t_I ~ U(0, T)``;
- the mass changes by ``dm ~ U(-0.5, 1.25)`` kg for ``t_m0 ~ U(0, T)`` to ``t_m0 + U(1, 3)`` s;
- a torque pulse ``d_r, d_l ~ U(-0.1, 0.1)`` N m on the wheels for ``t_d0 ~ U(0, T)`` to
  ``t_d0 + U(0.5, 2)`` s;
- sensor noise 0.005 m/s on v and 0.01 rad/s on w (as scenario 32), its seed drawn;
- a start-pose offset ``dx, dy ~ U(-0.1, 0.1)`` m, ``dtheta ~ U(-0.2, 0.2)`` rad;
- the trajectory: the ``--trajectory`` list taken in turn (run ``i`` gets item ``i mod n``).

A run fails when it diverges (a controller error, a non-finite value) or when its final
position error exceeds ``--tolerance`` (m). The statistics (mean, median, 95th percentile and
max of the metric) are over the runs that finished (diverged runs have no metric), and the
failures are counted beside them. Every run is a row of ``runs.csv`` in ``--out``, written
after every batch; ``--resume`` runs only the rows that are missing.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from penps_sim.outputs import Outputs
from penps_sim.tuning import state as run_state
from penps_sim.tuning.evaluation import (
    DEFAULT_PENALTY,
    METRICS,
    Outcome,
    SpaceError,
    Task,
    inner_defaults,
    reference_for,
)
from penps_sim.tuning.executors import Executor, ExecutorError, make_executor
from penps_sim.tuning.options import (
    LoopOptions,
    add_command,
    count,
    interrupted,
    positive,
    print_result,
    settings_from,
    split_names,
    state_folder,
)

KIND = "campaign"
RUNS_FILE = "runs.csv"
#: The drawn quantities of a run, in the CSV's order.
DRAWN: tuple[str, ...] = (
    "dI", "t_I", "dm", "t_m0", "t_m1", "d_r", "d_l", "t_d0", "t_d1", "noise_seed", "dx", "dy",
    "dtheta",
)  # fmt: skip
RESULT_COLUMNS: tuple[str, ...] = (*METRICS, "final_position_error", "max_position_error")
DEFAULT_RUNS = 20
DEFAULT_TOLERANCE = 0.1


def draw(seed: int, index: int, duration: float) -> dict[str, float]:
    """The random scenario of run ``index`` (see the module docstring)."""
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(index)])
    T = float(duration)
    t_m0 = rng.uniform(0.0, T)
    t_d0 = rng.uniform(0.0, T)
    return {
        "dI": float(rng.uniform(0.0, 0.35)),
        "t_I": float(rng.uniform(0.0, T)),
        "dm": float(rng.uniform(-0.5, 1.25)),
        "t_m0": float(t_m0),
        "t_m1": float(t_m0 + rng.uniform(1.0, 3.0)),
        "d_r": float(rng.uniform(-0.1, 0.1)),
        "d_l": float(rng.uniform(-0.1, 0.1)),
        "t_d0": float(t_d0),
        "t_d1": float(t_d0 + rng.uniform(0.5, 2.0)),
        "noise_seed": float(rng.integers(0, 2**31 - 1)),
        "dx": float(rng.uniform(-0.1, 0.1)),
        "dy": float(rng.uniform(-0.1, 0.1)),
        "dtheta": float(rng.uniform(-0.2, 0.2)),
    }


@dataclass
class CampaignSettings(LoopOptions):
    """A campaign's settings (what ``state.json`` stores as ``config``)."""

    inner: list[str] = field(default_factory=lambda: ["pidmc", "pid", "hebb"])
    runs: int = DEFAULT_RUNS
    tolerance: float = DEFAULT_TOLERANCE
    #: Per controller, qualified parameter values to use instead of the defaults (tuned ones).
    values: dict[str, dict[str, float]] = field(default_factory=dict)


@dataclass(frozen=True)
class Row:
    """One run of the campaign and its result."""

    inner: str
    index: int
    trajectory: str
    drawn: dict[str, float]
    outcome: Outcome
    off_target: bool

    @property
    def failed(self) -> bool:
        return self.outcome.failed or self.off_target


def _durations(s: CampaignSettings) -> dict[str, float]:
    """The duration in s of every trajectory of the campaign."""
    return {t: float(reference_for(t, s.dt, s.T, s.speed)[0].t[-1]) for t in s.trajectory}


def _tasks(s: CampaignSettings) -> list[tuple[str, int, str, dict[str, float], Task]]:
    """Every run of the campaign: ``(inner, index, trajectory, drawn, task)``, validated."""
    out = []
    durations = _durations(s)
    for inner in s.inner:
        inner_defaults(inner)
        fixed = s.fixed(inner)
        fixed.update(s.values.get(inner, {}))
        values = tuple(sorted(fixed.items()))
        for i in range(s.runs):
            traj = s.trajectory[i % len(s.trajectory)]
            d = draw(s.seed, i, durations[traj])
            dist = tuple((k, d[k]) for k in DRAWN[:9]) + (
                ("noise_v", 0.005),
                ("noise_w", 0.01),
            )
            offset = (d["dx"], d["dy"], d["dtheta"])
            case = s.case(traj, inner, disturbance=dist, seed=int(d["noise_seed"]),
                          start_offset=offset)  # fmt: skip
            out.append((inner, i, traj, d, Task(case, values, s.metric, DEFAULT_PENALTY)))
    return out


def _row_csv(r: Row) -> list[Any]:
    o = r.outcome
    return [
        r.inner, r.index, r.trajectory, *[r.drawn[k] for k in DRAWN], o.status,
        int(o.failed), int(r.off_target), int(r.failed),
        *[float(o.metrics.get(k, math.inf)) for k in RESULT_COLUMNS],
    ]  # fmt: skip


HEADER = ["inner", "run", "trajectory", *DRAWN, "status", "diverged", "off_target", "failed",
          *RESULT_COLUMNS]  # fmt: skip


def _read_rows(path: Path, s: CampaignSettings) -> dict[tuple[str, int], Row]:
    """The runs stored in ``runs.csv`` (StateError naming the file and line for anything penps
    did not write there for this campaign)."""
    table = run_state.read_table(path, KIND, HEADER)
    durations = _durations(s)
    out = {}
    for line, rec in table.rows:
        inner, traj = rec["inner"], rec["trajectory"]
        index = table.count(line, rec, "run")
        if (
            inner not in s.inner
            or index >= s.runs
            or traj != s.trajectory[index % len(s.trajectory)]
        ):
            raise table.error(line, f"run {inner} {index} on {traj} is not a run of this campaign")
        flags = {}
        for k in ("diverged", "off_target", "failed"):
            if rec[k] not in ("0", "1"):
                raise table.error(line, f"{k} {rec[k]!r} is not 0 or 1")
            flags[k] = rec[k] == "1"
        drawn = {k: table.number(line, rec, k) for k in DRAWN}
        if drawn != draw(s.seed, index, durations[traj]):
            raise table.error(line, f"run {index}'s scenario is not the one seed {s.seed} draws")
        metrics = {k: table.number(line, rec, k) for k in RESULT_COLUMNS}
        diverged = flags["diverged"]
        outcome = Outcome(DEFAULT_PENALTY if diverged else 0.0, diverged, rec["status"], metrics)
        row = Row(inner, index, traj, drawn, outcome, flags["off_target"])
        out[(row.inner, row.index)] = row
    return out


def _percentile(values: Sequence[float], q: float) -> float | None:
    return float(np.percentile(np.asarray(values, dtype=float), q)) if values else None


def statistics(rows: Sequence[Row], metric: str) -> dict[str, Any]:
    """Per controller: runs, failures (diverged, off target) and the metric's statistics over
    the finished runs."""
    out: dict[str, Any] = {}
    for inner in dict.fromkeys(r.inner for r in rows):
        mine = [r for r in rows if r.inner == inner]
        done = [r.outcome.metrics[metric] for r in mine if not r.outcome.failed]
        out[inner] = {
            "runs": len(mine),
            "failures": sum(r.failed for r in mine),
            "diverged": sum(r.outcome.failed for r in mine),
            "off_target": sum(r.off_target for r in mine),
            "mean": float(np.mean(done)) if done else None,
            "median": _percentile(done, 50),
            "p95": _percentile(done, 95),
            "max": float(np.max(done)) if done else None,
        }
    return out


@dataclass
class CampaignResult:
    settings: CampaignSettings
    rows: list[Row]
    stats: dict[str, Any]
    wall_s: float
    executor: str
    workers: int


def run_campaign(
    s: CampaignSettings,
    executor: Executor,
    out: Path | None = None,
    done: dict[tuple[str, int], Row] | None = None,
    quiet: bool = True,
    batch: int | None = None,
) -> CampaignResult:
    """Every run of the campaign, in batches; the state is written after each batch."""
    t0 = time.perf_counter()
    todo = _tasks(s)
    rows = dict(done or {})
    pending = [t for t in todo if (t[0], t[1]) not in rows]
    executor.warm(s.inner)
    size = batch or max(16, 4 * executor.workers)
    t_run = 0.0
    n_run = 0
    for start in range(0, len(pending), size):
        part = pending[start : start + size]
        t1 = time.perf_counter()
        outcomes = executor.score([t[4] for t in part])
        t_run += time.perf_counter() - t1
        n_run += len(part)
        for (inner, i, traj, d, _), o in zip(part, outcomes, strict=True):
            off = (not o.failed) and o.metrics["final_position_error"] > s.tolerance
            rows[(inner, i)] = Row(inner, i, traj, d, o, off)
        if out is not None:
            _write(out, s, rows, len(todo), finished=False)
        if not quiet:
            rate = n_run / t_run if t_run > 0 else 0.0
            left = len(pending) - n_run
            eta = f", ETA {left / rate:.0f} s" if rate > 0 and left else ""
            print(f"campaign: {len(rows)}/{len(todo)} runs, {rate:.3g} runs/s{eta}",
                  file=sys.stderr)  # fmt: skip
    ordered = [rows[(t[0], t[1])] for t in todo]
    result = CampaignResult(s, ordered, statistics(ordered, s.metric),
                            time.perf_counter() - t0, executor.name, executor.workers)  # fmt: skip
    if out is not None:
        _write(out, s, rows, len(todo), finished=True, stats=result.stats)
    return result


def _write(
    folder: Path,
    s: CampaignSettings,
    rows: Mapping[tuple[str, int], Row],
    total: int,
    finished: bool,
    stats: dict[str, Any] | None = None,
) -> None:
    ordered = sorted(rows.values(), key=lambda r: (s.inner.index(r.inner), r.index))
    text = run_state.csv_text(KIND, HEADER, [_row_csv(r) for r in ordered])
    doc: dict[str, Any] = {"config": s.__dict__, "finished": finished, "runs_done": len(rows),
                           "runs_total": total}  # fmt: skip
    if stats is not None:
        doc["statistics"] = stats
    with run_state.together():  # runs.csv then state.json, no Ctrl-C between them
        run_state.atomic_write(folder / RUNS_FILE, text)
        run_state.write_state(folder, KIND, doc)


def format_result(r: CampaignResult) -> str:
    s = r.settings
    m = s.metric
    lines = [
        f"campaign: {s.runs} runs per controller on {', '.join(s.trajectory)}, seed {s.seed}, "
        f"{s.kinematic} law, disturbance {s.disturbance} plus drawn variations, torque "
        "pulses, sensor noise and start offsets",
        f"{m} over the finished runs; a failure is a diverged run or a final position error "
        f"over {s.tolerance:g} m",
        f"{'controller':<14}{'mean':>10}{'median':>10}{'p95':>10}{'max':>10}   failures",
    ]
    for inner, st in r.stats.items():
        cells = "".join(
            f"{st[k]:>10.4g}" if st[k] is not None else f"{'-':>10}"
            for k in ("mean", "median", "p95", "max")
        )
        lines.append(
            f"{inner:<14}{cells}   {st['failures']}/{st['runs']} ({st['diverged']} diverged, "
            f"{st['off_target']} off target)"
        )
    n = len(r.rows)
    plural = "s" if r.workers != 1 else ""
    lines.append(f"executor {r.executor} ({r.workers} worker{plural}), {n} runs, {r.wall_s:.1f} s")
    return "\n".join(lines)


def plot_result(r: CampaignResult, outdir: str, out: Outputs | None = None) -> list[str]:
    """``campaign_box.png``: the metric per controller over the finished runs."""
    from penps_sim.plotting import plots

    m = r.settings.metric
    groups = {
        inner: np.array(
            [x.outcome.metrics[m] for x in r.rows if x.inner == inner and not x.outcome.failed]
        )  # fmt: skip
        for inner in r.stats
    }
    title = f"{m} over {r.settings.runs} disturbed runs (whiskers 5-95 %)"
    path = os.path.join(outdir, "campaign_box.png")
    return [plots.save_figure(path, [plots.BoxPanel(title, m, groups, logy=True)],
                              panel_size=(6.0, 4.0), out=out)]  # fmt: skip


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``campaign`` subcommand."""
    p = add_command(
        subparsers, "campaign",
        help="Monte Carlo robustness: N disturbed runs per inner controller, statistics, box plot",
        description="Run every inner controller of --inner on the same N randomly disturbed "
        "full-loop runs and report the mean, median, p95 and max of the metric and the failures.",
        runs=("a run", "inner controllers, comma-separated (default pidmc,pid,hebb)"),
        own=_own_options, state="campaign", handler=handle,
    )  # fmt: skip
    p.set_defaults(inner="pidmc,pid,hebb")


def _own_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--runs", type=count, default=DEFAULT_RUNS, help="runs per controller")
    p.add_argument("--seed", type=int, default=0, help="seed of the random scenarios")
    p.add_argument(
        "--tolerance", type=positive, default=DEFAULT_TOLERANCE,
        help=f"final position error (m) above which a run fails (default {DEFAULT_TOLERANCE})",
    )  # fmt: skip


def handle(args: argparse.Namespace) -> int:
    """Run ``penps sim campaign``."""
    from penps_sim.cli.main import CliError

    try:
        inners = split_names(args.inner, "--inner")
        settings, _ = settings_from(
            CampaignSettings, args, KIND, inner=None if args.resume else inners
        )
        if not settings.trajectory:
            raise SpaceError("give at least one run: --trajectory NAME|FILE|MAP")
        folder, done = state_folder(args, KIND, RUNS_FILE, lambda path: _read_rows(path, settings))
        todo = len(_tasks(settings))  # every name, value and trajectory checked before any run
        left = todo - len(done or {})
        executor = make_executor(
            args.workers, args.scheduler, left, who="penps sim campaign", timeout=args.timeout
        )
    except (SpaceError, ExecutorError, run_state.StateError, ValueError) as exc:
        raise CliError(str(exc)) from None
    try:
        with executor:
            result = run_campaign(settings, executor, folder, done, quiet=args.json)
    except KeyboardInterrupt:
        return interrupted("campaign", folder)
    runs_csv = [folder / RUNS_FILE] if folder else []
    return print_result(
        args, lambda folder, out: plot_result(result, folder, out=out),
        lambda files: {
            "statistics": result.stats, "metric": settings.metric,
            "runs_csv": str(runs_csv[0]) if runs_csv else None, "figures": files,
            "wall_s": result.wall_s, "executor": result.executor, "workers": result.workers,
        },
        format_result(result), wrote=runs_csv,
    )  # fmt: skip
