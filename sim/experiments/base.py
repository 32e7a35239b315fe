"""Experiments as objects: ``run(config) -> Result``, compute first, then print and plot.

An :class:`Experiment` names one of the paper's experiments: its configuration type (a frozen
dataclass whose defaults are the paper's setting), ``run(config) -> Result``, and the
configurations ``penps sim all`` runs for the report. A :class:`Result` holds everything the
run computed; it prints itself (:meth:`Result.text`, :meth:`Result.markdown`, JSON) and draws
its figures from what it holds (:meth:`Result.figures`), so drawing never reruns anything. The
command line (:mod:`penps_sim.cli.experiments`) and the report
(:mod:`penps_sim.experiments.report`) only go through this interface.

The registry :data:`EXPERIMENTS` lists them in the order of the paper
(:func:`registry` imports them).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from penps_sim.outputs import Outputs


class Result(Protocol):
    """What an experiment's run returns."""

    def text(self) -> str:
        """The printed table (what the subcommand prints)."""
        ...

    def markdown(self) -> str:
        """The report's section body (tables in Markdown, or the text in a code block)."""
        ...

    def to_json(self) -> Any:
        """A JSON-ready value (``--json``)."""
        ...

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        """Draw the figures into ``folder`` (which exists); the paths written."""
        ...


@dataclass(frozen=True)
class Experiment:
    """One experiment: ``run(config)``, its default configuration, what the report runs."""

    name: str  # the subcommand and the report's section
    title: str  # what it reproduces, for the report's heading
    config: type  # a dataclass; ``config()`` is the paper's setting
    run: Callable[[Any], Result]
    #: The configurations the report runs (default: the paper's setting only).
    report_configs: Callable[[], Sequence[Any]] | None = None
    #: The command that reproduces the report's section (shown under it).
    command: str = ""

    def configs_for_report(self) -> Sequence[Any]:
        return self.report_configs() if self.report_configs is not None else [self.config()]


@dataclass(frozen=True)
class PidmcConfig:
    """The configuration of the inner-loop experiments (Table 3, Figs. 7 and 8):
    ``pidmc_params`` override the membrane model's parameters (e.g. ``{"zones": 0}``)."""

    pidmc_params: Mapping[str, float] = field(default_factory=dict)


@dataclass
class TableResult:
    """A result that is a table of metrics per controller (``table``, also its JSON), the runs
    behind it (``runs``), and how to print it and draw its figures from them."""

    table: dict[str, dict[str, float]]
    runs: Any
    render: Callable[[], str]
    draw: Callable[[Path, Outputs], list[str]]

    def text(self) -> str:
        return self.render()

    def markdown(self) -> str:
        return code_block(self.render())

    def to_json(self) -> dict[str, dict[str, float]]:
        return self.table

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        return self.draw(folder, out)


def table_experiment(
    name: str,
    title: str,
    runner: Callable[[dict[str, float]], tuple[dict[str, dict[str, float]], Any]],
    format_table: Callable[[dict[str, dict[str, float]]], str],
    plot_figures: Callable[[Any, Path, Outputs], list[str]],
) -> Experiment:
    """An inner-loop experiment of :class:`PidmcConfig` whose result is a table: ``runner``
    runs it for the membrane model's overrides (``(table, runs)``), ``format_table(table)``
    prints it and ``plot_figures(runs, folder, out)`` draws its figures."""

    def run(config: PidmcConfig) -> TableResult:
        table, runs = runner(dict(config.pidmc_params))
        return TableResult(
            table, runs, lambda: format_table(table),
            lambda folder, out: plot_figures(runs, folder, out),
        )  # fmt: skip

    return Experiment(name, title, PidmcConfig, run, command=f"penps sim {name}")


def code_block(text: str) -> str:
    """``text`` as a Markdown code block (a printed table quoted in the report)."""
    return "```\n" + text.rstrip() + "\n```"


#: The experiments in the paper's order: (name, module whose ``EXPERIMENT`` it is).
EXPERIMENTS: tuple[tuple[str, str], ...] = (
    ("table1", "penps_sim.experiments.table1"),
    ("table3", "penps_sim.experiments.table3"),
    ("lugre", "penps_sim.experiments.lugre"),
    ("robust", "penps_sim.experiments.robust"),
    ("table4", "penps_sim.experiments.table4"),
    ("loop", "penps_sim.experiments.loop"),
    ("swarm", "penps_sim.experiments.swarm"),
    ("bench", "penps_sim.bench.loop"),
    ("tune-study", "penps_sim.experiments.tune_study"),
)


def load(module: str) -> Experiment:
    """The ``EXPERIMENT`` of ``module`` (ImportError if it cannot be imported)."""
    exp = importlib.import_module(module).EXPERIMENT
    if not isinstance(exp, Experiment):
        raise ImportError(f"{module}.EXPERIMENT is not an Experiment")
    return exp


def registry() -> dict[str, Experiment]:
    """Every experiment of :data:`EXPERIMENTS` by name, in order."""
    return {name: load(module) for name, module in EXPERIMENTS}
