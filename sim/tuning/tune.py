"""``penps sim tune``: evolutionary tuning of a full-loop run (the paper's "the proper parameters
of PIDMC are obtained by the evolutionary algorithms").

The objective of a parameter set is the metric (ISE by default) summed over the training runs
(``--trajectory``, repeatable), each a full-loop run of :mod:`penps_sim.loops.closed_loop` with
the kinematic law, inner controller, backend and disturbance given; a failed run scores the
finite penalty of :mod:`penps_sim.tuning.evaluation`. The search
(:mod:`penps_sim.tuning.optimizers`, CMA-ES or differential evolution) sees only those numbers;
the runs go to an executor (:mod:`penps_sim.tuning.executors`: this process, local workers or a
Dask scheduler). The held-out runs (``--test``) are scored with the starting and the tuned
parameters. The sensor-noise seed of every run is 0 (the objective must be a function of the
parameters alone); ``--seed`` seeds the search.

``--out DIR`` keeps the state (:mod:`penps_sim.tuning.state`): ``state.json`` (settings,
progress, best so far) and ``history.csv`` (every evaluation: generation, index, parameter
values, value, penalised runs), rewritten after every generation; ``--resume DIR`` continues
from there and ends with exactly the result of an uninterrupted search."""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from penps_sim.loops import closed_loop as cl
from penps_sim.outputs import Outputs
from penps_sim.tuning import state as run_state
from penps_sim.tuning.evaluation import (
    DEFAULT_PENALTY,
    Case,
    Outcome,
    SpaceError,
    Task,
    TuneParam,
    build_space,
    reference_for,
    values_dict,
)
from penps_sim.tuning.executors import Executor, ExecutorError, make_executor
from penps_sim.tuning.optimizers import METHODS, Replay, SearchError, generation_size, search
from penps_sim.tuning.options import (
    LoopOptions,
    add_command,
    count,
    interrupted,
    positive,
    print_result,
    settings_from,
    state_folder,
)

KIND = "tune"
HISTORY_FILE = "history.csv"
DEFAULT_BUDGET = 200


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``tune`` subcommand."""
    add_command(
        subparsers, "tune",
        help="tune controller parameters by CMA-ES or differential evolution over full-loop runs",
        description="Evolutionary tuning of full-loop runs: minimise the metric summed over the "
        "training runs, then score held-out runs with the starting and the tuned parameters.",
        runs=("a training run", "inner controller on both velocities (default pidmc)"),
        own=_own_options, state="search", handler=handle,
    )  # fmt: skip


def _own_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tune", action="append", default=None, metavar="NAME=LO:HI",
        help="a parameter to tune and its range (repeatable; NAME=LO:HI:log for a log scale); "
        "NAME is a --param, --loop-param or inner-controller parameter, group.NAME if ambiguous",
    )  # fmt: skip
    p.add_argument("--method", choices=METHODS, default="cma", help="cma (default) or de")
    p.add_argument(
        "--budget", type=count, default=None,
        help=f"evaluations (parameter sets), whole generations (default {DEFAULT_BUDGET})",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the search (default 0)")
    p.add_argument("--popsize", type=count, default=None, help="population per generation")
    p.add_argument(
        "--penalty", type=positive, default=DEFAULT_PENALTY,
        help=f"score of a failed run, times 1..2 (default {DEFAULT_PENALTY:g})",
    )  # fmt: skip
    p.add_argument(
        "--test", action="append", default=[], metavar="NAME|FILE|MAP",
        help="a held-out run (repeatable), scored with the default and the tuned parameters",
    )  # fmt: skip


# --------------------------------------------------------------------------- the search


@dataclass
class Settings(LoopOptions):
    """A search's settings (what ``state.json`` stores as ``config``)."""

    tune: list[str] = field(default_factory=list)
    test: list[str] = field(default_factory=list)
    inner: str = "pidmc"
    method: str = "cma"
    popsize: int | None = None
    penalty: float = DEFAULT_PENALTY
    budget: int = DEFAULT_BUDGET


@dataclass
class Tuning:
    """A prepared search: settings, space, cases, fixed values; validated before any run."""

    settings: Settings
    space: tuple[TuneParam, ...]
    names: list[str]  # the names as the user wrote them, per parameter
    fixed: dict[str, float]
    training: list[Case]
    test: list[Case]

    @classmethod
    def prepare(cls, s: Settings) -> Tuning:
        """Validate every name, range and trajectory (SpaceError/ValueError) before a run."""
        from penps_sim.tuning.evaluation import inner_defaults

        if not s.trajectory:
            raise SpaceError("give at least one training run: --trajectory NAME|FILE|MAP")
        inner_defaults(s.inner)  # unknown inner controller: a clear error
        fixed = s.fixed(s.inner)
        space = build_space(s.tune, s.kinematic, s.inner, fixed)
        names = [t.partition("=")[0].strip() for t in s.tune]
        generation_size(s.method, len(space), s.budget, s.popsize)
        for spec in [*s.trajectory, *s.test]:
            reference_for(spec, s.dt, s.T, s.speed)
        if s.backend == "mujoco":
            from penps_sim.robot.mujoco_backend import available

            if not available():
                raise SpaceError("the mujoco backend needs the mujoco package (pip install mujoco)")
        training = [s.case(t, s.inner) for t in s.trajectory]
        return cls(s, space, names, fixed, training, [s.case(t, s.inner) for t in s.test])

    def values(self, point: Sequence[float] | None) -> dict[str, float]:
        """Fixed values plus the tuned ones at ``point`` (None: the starting values)."""
        out = dict(self.fixed)
        if point is not None:
            out.update(values_dict(self.space, point))
        return out

    def most_at_once(self) -> int:
        """The most runs scored in one call: a generation's, or the first call's (the starting
        values on the training and held-out runs)."""
        s = self.settings
        size = generation_size(s.method, len(self.space), s.budget, s.popsize)
        return max(size * len(self.training), len(self.training) + len(self.test))

    def tasks(self, cases: Sequence[Case], values: dict[str, float]) -> list[Task]:
        s = self.settings
        items = tuple(sorted(values.items()))
        return [Task(c, items, s.metric, s.penalty) for c in cases]


def _total(outcomes: Sequence[Outcome]) -> tuple[float, int]:
    return math.fsum(o.value for o in outcomes), sum(o.failed for o in outcomes)


class Progress:
    """One progress line on stderr (rewritten in place on a terminal), silent when ``quiet``."""

    def __init__(self, what: str, total: int, quiet: bool):
        self.what = what
        self.total = total
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.computed = 0
        self.seconds = 0.0
        self.shown = False

    def show(self, text: str, done: int, computed: int, seconds: float) -> None:
        """``computed`` evaluations took ``seconds`` (the rate counts run time only)."""
        if self.quiet:
            return
        self.computed += computed
        self.seconds += seconds
        rate = self.computed / self.seconds if self.seconds > 0 else 0.0
        left = self.total - done
        eta = f", ETA {left / rate:.0f} s" if rate > 0 and left > 0 else ""
        line = f"{self.what}: {text}, {rate:.3g} evaluations/s{eta}"
        if self.tty:
            sys.stderr.write("\r\x1b[K" + line)
        else:
            sys.stderr.write(line + "\n")
        sys.stderr.flush()
        self.shown = True

    def done(self) -> None:
        if self.shown and self.tty and not self.quiet:
            sys.stderr.write("\n")
            sys.stderr.flush()


@dataclass
class TuneResult:
    tuning: Tuning
    default_value: float
    default_failures: int
    best_point: list[float]
    best_value: float
    best_generation: int
    history: list[tuple[int, int, list[float], float, int]]
    evaluations: int
    stopped: str
    test_default: tuple[float, int] | None
    test_best: tuple[float, int] | None
    wall_s: float
    executor: str
    workers: int
    computed: int


def _header(tuning: Tuning) -> list[str]:
    """The columns of ``history.csv``."""
    return ["generation", "index", *[f"x:{p.name}" for p in tuning.space], "value", "failures"]


def _history_rows(path: Path, tuning: Tuning) -> dict[int, list[tuple[list[float], float, int]]]:
    """The evaluations stored in ``history.csv`` by generation (StateError naming the file and
    line for anything penps did not write there)."""
    table = run_state.read_table(path, KIND, _header(tuning))
    xs = [f"x:{p.name}" for p in tuning.space]
    out: dict[int, list[tuple[list[float], float, int]]] = {}
    for line, row in table.rows:
        gen = table.count(line, row, "generation")
        point = [table.number(line, row, k) for k in xs]
        value = table.number(line, row, "value")
        out.setdefault(gen, []).append((point, value, table.count(line, row, "failures")))
    return out


def run_tuning(
    tuning: Tuning,
    executor: Executor,
    out: Path | None = None,
    resume: dict[int, list[tuple[list[float], float, int]]] | None = None,
    quiet: bool = True,
) -> TuneResult:
    """Run the search (and the default and held-out scoring) on ``executor``."""
    s = tuning.settings
    t0 = time.perf_counter()
    executor.warm([s.inner])
    default_values = tuning.values(None)
    default_tasks = tuning.tasks(tuning.training, default_values)
    test_tasks = tuning.tasks(tuning.test, default_values)
    first = executor.score(default_tasks + test_tasks)
    default_value, default_failures = _total(first[: len(default_tasks)])
    test_default = _total(first[len(default_tasks) :]) if tuning.test else None

    stored = resume or {}
    history: list[tuple[int, int, list[float], float, int]] = []
    failures: dict[int, list[int]] = {}
    seconds: dict[int, float] = {}
    progress = Progress("tune", s.budget, quiet)
    computed = 0

    def compute(gen: int, points: list[list[float]]) -> list[float]:
        nonlocal computed
        tasks = [t for x in points for t in tuning.tasks(tuning.training, tuning.values(x))]
        t1 = time.perf_counter()
        outcomes = executor.score(tasks)
        seconds[gen] = time.perf_counter() - t1
        k = len(tuning.training)
        totals = [_total(outcomes[i * k : (i + 1) * k]) for i in range(len(points))]
        failures[gen] = [f for _, f in totals]
        computed += len(points)
        return [v for v, _ in totals]

    def after(gen: int, points: list[list[float]], values: list[float], replayed: bool) -> None:
        fails = [f for _, _, f in stored[gen]] if replayed else failures[gen]
        for i, (x, v, f) in enumerate(zip(points, values, fails, strict=True)):
            history.append((gen, i, x, v, f))
        best = min(history, key=lambda h: h[3])
        if out is not None:
            _write_state(out, tuning, history, default_value, default_failures, finished=False)
        label = f"{s.metric} {best[3]:.4g}"
        text = f"generation {gen + 1}, {len(history)}/{s.budget} evaluations, best {label}"
        if replayed:
            progress.show(text + " (stored)", len(history), 0, 0.0)
        else:
            progress.show(text, len(history), len(points), seconds[gen])

    replay = Replay({g: ([r[0] for r in rows], [r[1] for r in rows]) for g, rows in stored.items()},
                    compute, after)  # fmt: skip
    try:
        result = search(s.method, tuning.space, replay, s.budget, s.seed, s.popsize)
    finally:
        progress.done()
    point, value, gen = result.best()
    test_best = None
    if tuning.test:
        test_best = _total(executor.score(tuning.tasks(tuning.test, tuning.values(point))))
    res = TuneResult(
        tuning, default_value, default_failures, point, value, gen, history, result.evaluations,
        result.stopped, test_default, test_best, time.perf_counter() - t0, executor.name,
        executor.workers, computed,
    )  # fmt: skip
    if out is not None:
        _write_state(out, tuning, history, default_value, default_failures, True, res)
    return res


def _write_state(
    folder: Path,
    tuning: Tuning,
    history: list[tuple[int, int, list[float], float, int]],
    default_value: float,
    default_failures: int,
    finished: bool,
    result: TuneResult | None = None,
) -> None:
    """``history.csv`` then ``state.json`` (so the state never names rows that are missing),
    with no Ctrl-C between them."""
    header = _header(tuning)
    rows = [[g, i, *x, v, f] for g, i, x, v, f in history]
    best = min(history, key=lambda h: h[3]) if history else None
    doc: dict[str, Any] = {
        "config": tuning.settings.__dict__,
        "finished": finished,
        "generations": (history[-1][0] + 1) if history else 0,
        "evaluations": len(history),
        "default_value": default_value,
        "default_failures": default_failures,
        "best": dict(zip(tuning.names, best[2], strict=True)) if best else None,
        "best_value": best[3] if best else None,
    }
    if result is not None:
        doc["result"] = result_json(result)
    with run_state.together():
        run_state.atomic_write(folder / HISTORY_FILE, run_state.csv_text(KIND, header, rows))
        run_state.write_state(folder, KIND, doc)


# --------------------------------------------------------------------------- output


def result_json(r: TuneResult) -> dict[str, Any]:
    """The ``--json`` document (keys named after the metric: ``default_ISE`` ...)."""
    m = r.tuning.settings.metric
    doc: dict[str, Any] = {
        "best": dict(zip(r.tuning.names, r.best_point, strict=True)),
        "best_qualified": values_dict(r.tuning.space, r.best_point),
        "default": dict(zip(r.tuning.names, [p.default for p in r.tuning.space], strict=True)),
        f"default_{m}": r.default_value,
        f"best_{m}": r.best_value,
        f"test_default_{m}": r.test_default[0] if r.test_default else None,
        f"test_best_{m}": r.test_best[0] if r.test_best else None,
        "metric": m,
        "default_failures": r.default_failures,
        "best_failures": next(f for g, _, x, v, f in r.history if x == r.best_point),
        "test_default_failures": r.test_default[1] if r.test_default else None,
        "test_best_failures": r.test_best[1] if r.test_best else None,
        "penalised_runs": sum(f for *_, f in r.history),
        "penalty": r.tuning.settings.penalty,
        "method": r.tuning.settings.method,
        "seed": r.tuning.settings.seed,
        "evaluations": r.evaluations,
        "generations": (r.history[-1][0] + 1) if r.history else 0,
        "best_generation": r.best_generation,
        "stopped": r.stopped,
        "training": r.tuning.settings.trajectory,
        "test": r.tuning.settings.test,
        "wall_s": r.wall_s,
        "executor": r.executor,
        "workers": r.workers,
    }
    return doc


def _pct(new: float, old: float) -> str:
    return f"{100.0 * (new - old) / old:+.1f} %" if old > 0 and math.isfinite(old) else ""


def format_result(r: TuneResult) -> str:
    """The human-readable report of a search."""
    s = r.tuning.settings
    m = s.metric
    lines = [
        f"tune {s.inner} ({s.kinematic} law, {s.backend}, disturbance {s.disturbance}): "
        f"{s.method}, seed {s.seed}, {r.evaluations} evaluations in "
        f"{(r.history[-1][0] + 1) if r.history else 0} generation(s) (stopped: {r.stopped})",
        f"objective: {m} summed over {len(r.tuning.training)} training run(s): "
        + ", ".join(c.label for c in r.tuning.training),
        f"{'parameter':<22}{'start':>12}{'tuned':>12}   range",
    ]
    for name, p, x in zip(r.tuning.names, r.tuning.space, r.best_point, strict=True):
        scale = " log" if p.log else ""
        lines.append(
            f"{name:<22}{p.default:>12.5g}{x:>12.5g}   [{p.lo:g}, {p.hi:g}]{scale} ({p.name})"
        )
    lines.append(
        f"training {m}: start {r.default_value:.5g}, tuned {r.best_value:.5g} "
        f"{_pct(r.best_value, r.default_value)}"
    )
    if r.test_default and r.test_best:
        lines.append(
            f"held-out {m} ({', '.join(s.test)}): start {r.test_default[0]:.5g}, tuned "
            f"{r.test_best[0]:.5g} {_pct(r.test_best[0], r.test_default[0])}"
        )
    pen_runs = sum(f for *_, f in r.history)
    n_runs = r.evaluations * len(r.tuning.training)
    lines.append(
        f"penalised runs during the search (failed, scored >= the penalty {s.penalty:g}): "
        f"{pen_runs} of {n_runs}"
    )
    if r.default_failures or (r.test_default and r.test_default[1]):
        lines.append("note: the starting parameters fail on some runs (their score is a penalty)")
    rate = r.computed / r.wall_s if r.wall_s > 0 else 0.0
    lines.append(
        f"executor {r.executor} ({r.workers} worker{'s' if r.workers != 1 else ''}), "
        f"{r.wall_s:.1f} s in all (start-up included), {rate:.3g} evaluations/s"
    )
    return "\n".join(lines)


def plot_result(
    r: TuneResult,
    outdir: str,
    executor: Executor | None = None,
    out: Outputs | None = None,
) -> list[str]:
    """``tune_convergence.png`` (best so far and median per generation) and, with held-out
    runs, ``tune_tracks.png`` (each held-out path with the starting and the tuned parameters)."""
    from penps_sim.plotting import plots
    from penps_sim.tuning.evaluation import run_case

    s = r.tuning.settings
    gens = sorted({h[0] for h in r.history})
    best_so_far: list[float] = []
    medians: list[float] = []
    running = math.inf
    for g in gens:
        vals = [h[3] for h in r.history if h[0] == g]
        running = min(running, min(vals))
        best_so_far.append(running)
        medians.append(statistics.median(vals))
    import numpy as np

    x = np.array(gens, dtype=float) + 1
    files = [
        plots.save_figure(
            os.path.join(outdir, "tune_convergence.png"),
            [
                plots.SeriesPanel(
                    f"{s.method}: {s.metric} over {len(r.tuning.training)} training run(s)",
                    s.metric,
                    {
                        "best so far": (x, np.array(best_so_far)),
                        "median": (x, np.array(medians)),
                        "start": (x, np.full(len(x), r.default_value)),
                    },  # fmt: skip
                    xlabel="generation",
                    logy=True,
                )
            ],
            panel_size=(6.0, 4.0),
            out=out,
        )
    ]
    if r.tuning.test:
        panels: list[Any] = []
        for case in r.tuning.test:
            for label, point in (("start", None), ("tuned", r.best_point)):
                run = run_case(case, r.tuning.values(point))
                k = run.n_valid
                ref = run.reference
                panels.append(
                    plots.XYPanel(
                        f"{case.label}, {label}: {s.metric} {_metric_text(run, s.metric)}",
                        ref.x,
                        ref.y,
                        run.col("x")[:k],
                        run.col("y")[:k],
                    )  # fmt: skip
                )
        files.append(
            plots.save_figure(
                os.path.join(outdir, "tune_tracks.png"),
                panels,
                ncols=2,
                title=f"held-out runs, {s.inner}: start vs tuned",
                out=out,
            )  # fmt: skip
        )
    return files


def _metric_text(run: cl.LoopRun, metric: str) -> str:
    from penps_sim.tuning.evaluation import run_metrics

    if not run.ok:
        return "(failed)"
    return f"{run_metrics(run)[metric]:.4g}"


# --------------------------------------------------------------------------- CLI


def handle(args: argparse.Namespace) -> int:
    """Run ``penps sim tune``."""
    from penps_sim.cli.main import CliError

    try:
        settings, _ = settings_from(Settings, args, KIND, budget=args.budget)
        tuning = Tuning.prepare(settings)
        folder, resume = state_folder(
            args, KIND, HISTORY_FILE, lambda path: _history_rows(path, tuning)
        )
        executor = make_executor(
            args.workers,
            args.scheduler,
            tuning.most_at_once(),
            who="penps sim tune",
            timeout=args.timeout,
        )
    except (SpaceError, SearchError, ExecutorError, run_state.StateError, ValueError) as exc:
        raise CliError(str(exc)) from None
    try:
        with executor:
            result = run_tuning(tuning, executor, folder, resume, quiet=args.json)
    except SearchError as exc:
        raise CliError(str(exc)) from None
    except KeyboardInterrupt:
        return interrupted("tune", folder)
    return print_result(
        args, lambda folder, out: plot_result(result, folder, out=out),
        lambda files: {**result_json(result), "figures": files}, format_result(result),
    )  # fmt: skip
