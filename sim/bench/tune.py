"""``penps sim bench-tune``: evaluations per second of the tuning executors.

One evaluation is a 10 s figure-eight full-loop run with PIDMC (the compiled membrane model),
each with its own gain K, as ``penps sim tune`` sends them. The same set of evaluations is
scored by one worker (this process), by ``--workers`` local processes and by a Dask scheduler
with as many worker processes (a ``LocalCluster`` started here on 127.0.0.1, or the scheduler
of ``--scheduler``); every executor is warmed up first (compilation excluded), and each figure
is the best of ``--repeat`` rounds. The LocalCluster's workers run without Dask's profiler
(``distributed.worker.profile.enabled: false``, as README advises). Dask is measured twice:
batched as the tuner sends work (:func:`penps_sim.tuning.executors.batches`) and with one
task per run, which shows what batching saves. Every executor's results are checked to be
identical to the first one's.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Sequence
from typing import Any

from penps_sim.outputs import to_json
from penps_sim.tuning.evaluation import Case, Outcome, Task
from penps_sim.tuning.executors import DaskExecutor, Executor, InProcess, LocalPool
from penps_sim.tuning.options import count


def bench_tasks(n: int, T: float = 10.0, inner: str = "pidmc") -> list[Task]:
    """``n`` distinct evaluations: the figure-eight with K spread over [0.01, 0.05]."""
    case = Case("figure-eight", inner=inner, T=T)
    return [Task(case, (("inner.K", 0.01 + 0.04 * i / max(n - 1, 1)),)) for i in range(n)]


def _time(ex: Executor, tasks: Sequence[Task], repeat: int) -> tuple[float, list[Outcome]]:
    best = float("inf")
    out: list[Outcome] = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = ex.score(tasks)
        best = min(best, time.perf_counter() - t0)
    return len(tasks) / best, out


class _Unbatched(Executor):
    """A Dask executor that sends one task per run (to measure the per-task overhead)."""

    name = "dask"

    def __init__(self, dask: DaskExecutor):
        self.dask = dask
        self.workers = dask.workers

    def score(self, tasks: Sequence[Task]) -> list[Outcome]:
        from penps_sim.tuning.evaluation import score_batch

        futures = self.dask.client.map(score_batch, [[t] for t in tasks], pure=False)
        return [o for part in self.dask.client.gather(futures) for o in part]


def run_bench(
    n: int, workers: int, repeat: int, scheduler: str | None = None, T: float = 10.0
) -> dict[str, Any]:
    tasks = bench_tasks(n, T)
    rows: dict[str, float] = {}
    reference: list[Outcome] | None = None
    same = True

    def measure(label: str, ex: Executor) -> None:
        nonlocal reference, same
        ex.warm(["pidmc"])
        rate, out = _time(ex, tasks, repeat)
        rows[label] = rate
        if reference is None:
            reference = out
        same = same and [o.value for o in out] == [o.value for o in reference]

    with InProcess() as ex:
        measure("1 worker (this process)", ex)
    with LocalPool(workers) as ex:
        measure(f"{workers} local workers", ex)
    cluster = None
    try:
        if scheduler is None:
            import dask
            from distributed import LocalCluster

            # Dask's statistical profiler samples a worker's stack 100 times a second: ~15 %
            # of a run's time here, so it is off, as README advises for tuning workers.
            with dask.config.set({"distributed.worker.profile.enabled": False}):
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       host="127.0.0.1", dashboard_address=None)  # fmt: skip
            address = cluster.scheduler_address
        else:
            address = scheduler
        remote = DaskExecutor(address)
        try:
            measure(f"dask, {remote.workers} workers, batched", remote)
            measure(f"dask, {remote.workers} workers, one task per run", _Unbatched(remote))
        finally:
            remote.close()
    finally:
        if cluster is not None:
            cluster.close()
    base = rows["1 worker (this process)"]
    local = rows[f"{workers} local workers"]
    return {
        "evaluations": n,
        "T": T,
        "repeat": repeat,
        "cpus": os.cpu_count(),
        "evaluations_per_s": rows,
        "speedup_local": local / base,
        "dask_vs_local": {k: v / local for k, v in rows.items() if k.startswith("dask")},
        "identical_results": same,
    }


def format_bench(doc: dict[str, Any]) -> str:
    lines = [
        f"tuning executors: {doc['evaluations']} evaluations of a {doc['T']:g} s figure-eight "
        f"full-loop run with PIDMC (membrane model), best of {doc['repeat']}, "
        f"{doc['cpus']} CPUs",
        f"{'executor':<40}{'evaluations/s':>14}{'vs 1 worker':>13}",
    ]
    base = doc["evaluations_per_s"]["1 worker (this process)"]
    for label, rate in doc["evaluations_per_s"].items():
        lines.append(f"{label:<40}{rate:>14.3g}{rate / base:>12.2f}x")
    lines.append(f"local speed-up: {doc['speedup_local']:.2f}x (target >= 1.8x on 2 cores)")
    for label, ratio in doc["dask_vs_local"].items():
        lines.append(f"{label}: {100 * (ratio - 1):+.1f} % against local (target within 15 %)")
    same = "identical" if doc["identical_results"] else "DIFFERENT (a bug)"
    lines.append(f"results of all executors: {same}")
    return "\n".join(lines)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench-tune`` subcommand."""
    p = subparsers.add_parser(
        "bench-tune",
        help="evaluations/s of tuning on 1 worker, local workers and Dask",
        description="Time the executors of penps sim tune on 10 s figure-eight PIDMC runs.",
    )
    p.add_argument("--evaluations", type=count, default=48, help="evaluations per round")
    p.add_argument("--workers", type=count, default=os.cpu_count() or 1, help="workers")
    p.add_argument("--repeat", type=count, default=3, help="rounds (the best is reported)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="time this Dask scheduler instead of a LocalCluster")  # fmt: skip
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    from penps_sim.cli.main import CliError

    try:
        import distributed  # noqa: F401
    except ImportError:
        raise CliError(
            "bench-tune needs Dask's distributed package: pip install 'penps[dask]'"
        ) from None
    doc = run_bench(args.evaluations, args.workers, args.repeat, args.scheduler)
    print(to_json(doc) if args.json else format_bench(doc))
    return 0 if doc["identical_results"] else 1
