"""``penps sim tune-study``: PIDMC, the incremental PID and the Hebb PID, each tuned with the
same budget on the same training runs, compared on held-out runs and in a campaign.

Beyond the paper, which tunes PIDMC only ("by the evolutionary algorithms or trial-and-error")
and compares it untuned against untuned baselines. Here every controller gets the same four
parameters with the same ranges, the ones they share: the gain ``K`` (log-uniform in
[0.002, 0.5]) and the starting weights ``w1_0, w2_0, w3_0`` of the P, I and D branches
(log-uniform in [0.01, 1]; fixed weights for the PID, learnt from there by PIDMC and Hebb at
their default rates). The search is CMA-ES with one seed for all three; every run has the
disturbances of scenario 32 (inertia step, mass change, torque pulse, sensor noise).

- training: circle and figure-eight (``--T`` seconds each);
- held-out: the line and the lane map's S -> T path (a 63 s run);
- campaign: ``--runs`` randomly disturbed runs per controller on the lane path
  (:mod:`penps_sim.tuning.campaign`), with the starting and with the tuned parameters.

The verdict is computed from the numbers: a controller "wins" a comparison only when it beats
the next one by more than 2 %; closer than that, the report says they tie.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from penps_sim import names
from penps_sim.cli import parse
from penps_sim.experiments.base import Command, Experiment, code_block
from penps_sim.outputs import Outputs
from penps_sim.tuning.campaign import CampaignSettings, run_campaign
from penps_sim.tuning.executors import ExecutorError, make_executor
from penps_sim.tuning.options import add_executor_options
from penps_sim.tuning.tune import Settings, TuneResult, Tuning, run_tuning

INNERS: tuple[str, ...] = ("pidmc", "pid", "hebb")
LABELS = {name: names.label(name) for name in INNERS}
TUNED: tuple[str, ...] = ("K=0.002:0.5:log", "w1_0=0.01:1:log", "w2_0=0.01:1:log",
                          "w3_0=0.01:1:log")  # fmt: skip
TRAINING: tuple[str, ...] = ("circle", "figure-eight")
HELD_OUT: tuple[str, ...] = ("line", "lane")
#: The campaign's trajectory: the long map path (a line's ISE is a tenth of it, and mixing
#: them would make a two-humped distribution).
CAMPAIGN: tuple[str, ...] = ("lane",)
#: A difference below this fraction is a tie.
TIE = 0.02
FULL = {"budget": 160, "runs": 30, "T": 12.0}
QUICK = {"budget": 16, "runs": 4, "T": 6.0}


def run_study(
    budget: int, runs: int, T: float, seed: int, workers: int | None, scheduler: str | None
) -> dict[str, Any]:
    """Tune each controller, score the held-out runs and run both campaigns."""
    results: dict[str, TuneResult] = {}
    with make_executor(workers, scheduler) as ex:
        for inner in INNERS:
            s = Settings(trajectory=list(TRAINING), test=list(HELD_OUT), T=T, inner=inner,
                         disturbance="32", tune=list(TUNED), budget=budget, seed=seed)  # fmt: skip
            results[inner] = run_tuning(Tuning.prepare(s), ex)
        tuned = {i: r.tuning.values(r.best_point) for i, r in results.items()}
        plain = CampaignSettings(trajectory=list(CAMPAIGN), inner=list(INNERS), runs=runs, T=T,
                                 seed=seed)  # fmt: skip
        before = run_campaign(plain, ex)
        after = run_campaign(dataclasses.replace(plain, values=tuned), ex)
        executor = ex.describe()
    rows = {}
    for inner, r in results.items():
        rows[inner] = {
            "best": dict(zip(r.tuning.names, r.best_point, strict=True)),
            "train_start": r.default_value,
            "train_tuned": r.best_value,
            "test_start": r.test_default[0] if r.test_default else None,
            "test_tuned": r.test_best[0] if r.test_best else None,
            "test_failures_start": r.test_default[1] if r.test_default else None,
            "test_failures_tuned": r.test_best[1] if r.test_best else None,
            "campaign_start": before.stats[inner],
            "campaign_tuned": after.stats[inner],
            "wall_s": r.wall_s,
        }
    return {
        "budget": budget, "runs": runs, "T": T, "seed": seed, "executor": executor,
        "training": list(TRAINING), "held_out": list(HELD_OUT), "tuned": list(TUNED),
        "controllers": rows,
        "convergence": {i: _convergence(r) for i, r in results.items()},
        "campaign_ISE": {
            f"{i} {when}": [x.outcome.metrics["ISE"] for x in res.rows
                            if x.inner == i and not x.outcome.failed]
            for i in INNERS for when, res in (("start", before), ("tuned", after))
        },
    }  # fmt: skip


def _convergence(r: TuneResult) -> list[float]:
    best: list[float] = []
    for g in sorted({h[0] for h in r.history}):
        v = min(h[3] for h in r.history if h[0] == g)
        best.append(min(v, best[-1]) if best else v)
    return best


def verdict(values: dict[str, float], what: str) -> str:
    """Who wins ``what`` (lower is better), or a tie within :data:`TIE`."""
    order = sorted(values, key=lambda k: values[k])
    first, second = order[0], order[1]
    lead = (values[second] - values[first]) / values[second] if values[second] > 0 else 0.0
    if lead <= TIE:
        tied = [k for k in order if values[k] <= values[first] * (1 + TIE)]
        names = ", ".join(LABELS[k] for k in tied)
        return f"{what}: a tie within {100 * TIE:.0f} % ({names})"
    return f"{what}: {LABELS[first]} wins, {100 * lead:.1f} % below {LABELS[second]}"


def format_study(doc: dict[str, Any]) -> str:
    c = doc["controllers"]
    lines = [
        f"Each controller tuned by CMA-ES ({doc['budget']} evaluations, seed {doc['seed']}) over "
        f"{', '.join(doc['tuned'])}",
        f"training: {' + '.join(doc['training'])} ({doc['T']:g} s each), held-out: "
        f"{' + '.join(doc['held_out'])}; every run with scenario 32 (ISE summed over the runs)",
        "",
        f"{'controller':<18}{'train start':>12}{'tuned':>10}{'held-out start':>16}{'tuned':>10}"
        f"{'campaign median start':>23}{'tuned':>10}{'p95 tuned':>11}{'failures':>10}",
    ]
    for inner, r in c.items():
        cs, ct = r["campaign_start"], r["campaign_tuned"]
        lines.append(
            f"{LABELS[inner]:<18}{r['train_start']:>12.4g}{r['train_tuned']:>10.4g}"
            f"{r['test_start']:>16.4g}{r['test_tuned']:>10.4g}{cs['median']:>23.4g}"
            f"{ct['median']:>10.4g}{ct['p95']:>11.4g}{ct['failures']:>6}/{ct['runs']}"
        )
    lines += ["", "tuned parameters:"]
    for inner, r in c.items():
        values = ", ".join(f"{k} = {v:.4g}" for k, v in r["best"].items())
        lines.append(f"  {LABELS[inner]:<18}{values}")
    lines += [
        "",
        verdict({k: r["train_tuned"] for k, r in c.items()}, "training ISE, tuned"),
        verdict({k: r["test_tuned"] for k, r in c.items()}, "held-out ISE, tuned"),
        verdict(
            {k: r["campaign_tuned"]["median"] for k, r in c.items()}, "campaign median ISE, tuned"
        ),  # fmt: skip
        verdict({k: r["test_start"] for k, r in c.items()}, "held-out ISE, untuned"),
        f"(campaign: {doc['runs']} disturbed runs per controller on the lane path; "
        f"failures = diverged or final position error > 0.1 m; {doc['executor']})",
    ]
    return "\n".join(lines)


def plot_study(doc: dict[str, Any], outdir: str | Path, out: Outputs | None = None) -> list[str]:
    import numpy as np

    from penps_sim.plotting import plots

    conv = {
        LABELS[i]: (np.arange(1, len(v) + 1, dtype=float), np.array(v))
        for i, v in doc["convergence"].items()
    }
    return [
        plots.save_figure(
            Path(outdir) / "tune_study_convergence.png",
            [
                plots.SeriesPanel(
                    "best training ISE so far", "ISE", conv, xlabel="generation", logy=True
                )
            ],  # fmt: skip
            panel_size=(6.0, 4.0),
            out=out,
        ),
        plots.save_figure(
            Path(outdir) / "tune_study_campaign.png",
            [
                plots.BoxPanel(
                    f"ISE over {doc['runs']} disturbed runs on the lane path",
                    "ISE",
                    {k: np.array(v) for k, v in doc["campaign_ISE"].items()},
                    logy=True,
                )
            ],
            panel_size=(9.0, 4.0),
            out=out,
        ),
    ]


@dataclass(frozen=True)
class TuneStudyConfig:
    """The search budget per controller, the campaign's runs, the runs' duration, the seed,
    and where the runs go (``workers``/``scheduler``, :mod:`penps_sim.tuning.executors`)."""

    budget: int = int(FULL["budget"])
    runs: int = int(FULL["runs"])
    T: float = float(FULL["T"])
    seed: int = 0
    workers: int | None = None
    scheduler: str | None = None

    @staticmethod
    def quick() -> TuneStudyConfig:
        # one worker: a pool's start-up (fresh interpreters importing and warming up) costs
        # more than it saves on a hundred short runs
        return TuneStudyConfig(
            int(QUICK["budget"]), int(QUICK["runs"]), float(QUICK["T"]), workers=1
        )


@dataclass
class TuneStudyResult:
    config: TuneStudyConfig
    doc: dict[str, Any]

    def text(self) -> str:
        return format_study(self.doc)

    def markdown(self) -> str:
        return code_block(self.text())

    def to_json(self) -> dict[str, Any]:
        return self.doc

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        return plot_study(self.doc, folder, out)


def run(config: TuneStudyConfig) -> TuneStudyResult:
    """Tune each controller, score the held-out runs, run both campaigns (ValueError for an
    executor that cannot start)."""
    try:
        doc = run_study(
            config.budget, config.runs, config.T, config.seed, config.workers, config.scheduler
        )
    except ExecutorError as exc:
        raise ValueError(str(exc)) from None
    return TuneStudyResult(config, doc)


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quick", action="store_true",
                   help=f"a small study ({QUICK['budget']} evaluations, {QUICK['runs']} "
                   f"campaign runs, {QUICK['T']:g} s runs), as penps sim all runs it")  # fmt: skip
    p.add_argument("--budget", type=parse.count, default=None,
                   help=f"evaluations per controller (default {FULL['budget']})")  # fmt: skip
    p.add_argument("--runs", type=parse.count, default=None,
                   help=f"campaign runs per controller (default {FULL['runs']})")  # fmt: skip
    p.add_argument("--T", type=parse.positive, default=None,
                   help=f"duration of the named runs in s (default {FULL['T']:g})")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the searches and the campaign")
    add_executor_options(p)


def _config(args: argparse.Namespace, config: Any) -> Any:
    base = config.quick() if args.quick else config()
    workers = args.workers
    if args.quick and workers is None and not args.scheduler:
        workers = base.workers  # --quick: one worker unless told otherwise
    return config(
        budget=args.budget or base.budget, runs=args.runs or base.runs, T=args.T or base.T,
        seed=args.seed, workers=workers, scheduler=args.scheduler,
    )  # fmt: skip


EXPERIMENT = Experiment(
    "tune-study",
    "Beyond the paper: PIDMC, PID and Hebb PID tuned alike, held out and in a campaign",
    TuneStudyConfig,
    run,
    report_configs=lambda: [TuneStudyConfig.quick()],
    command="penps sim tune-study --quick",
    order=9,
    cli=Command(
        help="PIDMC, PID and Hebb PID tuned with the same budget, compared held-out and in a "
        "campaign",
        description="Tune each inner controller with the same budget on the same training "
        "runs, then compare them on held-out runs and in a Monte Carlo campaign.",
        options=_options,
        config=_config,
        plot_help="write the figures into DIR",
        json_figures=True,
    ),
)
