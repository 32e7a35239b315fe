"""Experiments as objects: ``run(config) -> Result``, compute first, then print and plot.

An :class:`Experiment` names one of the paper's experiments: its configuration type (a frozen
dataclass whose defaults are the paper's setting), ``run(config) -> Result``, the
configurations ``penps sim all`` runs for the report, and how it looks on the command line
(:class:`Command`: its options and how they become its configuration). A :class:`Result`
holds everything the run computed; it prints itself (:meth:`Result.text`,
:meth:`Result.markdown`, JSON) and draws its figures from what it holds
(:meth:`Result.figures`), so drawing never reruns anything. The command line
(:mod:`penps_sim.cli.experiments`) and the report (:mod:`penps_sim.experiments.report`) only go
through this interface.

Registering an experiment is defining it: a module of :data:`PACKAGES` whose ``EXPERIMENT`` is
an :class:`Experiment` is one. :data:`EXPERIMENTS` (found on first use, in the order of
:attr:`Experiment.order`, the paper's) and :func:`registry` list them; ``penps sim`` gives each
one with a :class:`Command` its subcommand.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import pkgutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from penps_sim.cli import parse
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
class Command:
    """How an experiment looks on the command line (:mod:`penps_sim.cli.experiments` makes it
    a subcommand): ``options(parser)`` adds its options, ``config(args, config type)`` turns
    the parsed ones into its configuration; ``--json`` and (unless ``plot_help`` is None)
    ``--plot DIR``/``--force`` are added for it."""

    help: str
    description: str
    options: Callable[[argparse.ArgumentParser], None]
    config: Callable[[argparse.Namespace, Any], Any]
    json_help: str = "print the result as JSON"
    plot_help: str | None = "write the figures (PNG) into DIR"
    json_figures: bool = False  # the JSON lists the figures written
    name: str = ""  # the subcommand, where it is not the experiment's name


@dataclass(frozen=True)
class Experiment:
    """One experiment: ``run(config)``, its default configuration, what the report runs."""

    name: str  # the report's section (and the subcommand, unless cli.name says otherwise)
    title: str  # what it reproduces, for the report's heading
    config: type  # a dataclass; ``config()`` is the paper's setting
    run: Callable[[Any], Result]
    #: The configurations the report runs (default: the paper's setting only).
    report_configs: Callable[[], Sequence[Any]] | None = None
    #: The command that reproduces the report's section (shown under it; default:
    #: ``penps sim`` and the subcommand).
    command: str = ""
    #: Its place in the paper's order (``penps sim all`` runs, ``--help`` lists them by it).
    order: float = 0.0
    #: Its subcommand of ``penps sim`` (None: none, the report runs it only).
    cli: Command | None = None

    def __post_init__(self) -> None:
        if not self.command:
            object.__setattr__(self, "command", f"penps sim {self.subcommand or self.name}")

    @property
    def subcommand(self) -> str | None:
        """The name of its ``penps sim`` subcommand (None if it has none)."""
        if self.cli is None:
            return None
        return self.cli.name or self.name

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


def pidmc_command(
    help: str, description: str, param_help: str, json_help: str, plot_help: str
) -> Command:
    """The command line of an inner-loop experiment (:class:`PidmcConfig`): its one option is
    ``--pidmc-param NAME=VALUE``, the membrane model's overrides."""

    def options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--pidmc-param", type=parse.number_assignment, action="append", default=[],
            metavar="NAME=VALUE", help=param_help,
        )  # fmt: skip

    return Command(
        help, description, options,
        lambda args, config: config(pidmc_params=dict(args.pidmc_param)),
        json_help=json_help, plot_help=plot_help,
    )  # fmt: skip


def table_experiment(
    name: str,
    title: str,
    runner: Callable[[dict[str, float]], tuple[dict[str, dict[str, float]], Any]],
    format_table: Callable[[dict[str, dict[str, float]]], str],
    plot_figures: Callable[[Any, Path, Outputs], list[str]],
    *,
    order: float,
    cli: Command,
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

    return Experiment(name, title, PidmcConfig, run, order=order, cli=cli)


def code_block(text: str) -> str:
    """``text`` as a Markdown code block (a printed table quoted in the report)."""
    return "```\n" + text.rstrip() + "\n```"


#: The packages whose modules are experiments when they define an ``EXPERIMENT``.
PACKAGES: tuple[str, ...] = ("penps_sim.experiments", "penps_sim.bench")

if TYPE_CHECKING:
    #: Every experiment as ``(name, module whose EXPERIMENT it is)``, in the paper's order.
    EXPERIMENTS: tuple[tuple[str, str], ...]


@functools.cache
def _discover() -> tuple[tuple[str, str], ...]:
    """``(name, module)`` of every experiment of :data:`PACKAGES`, by :attr:`Experiment.order`
    (a module that cannot be imported is none: it has no subcommand, and the report lists
    only what it found). ValueError if two have one name."""
    found: list[tuple[float, str, str]] = []
    for package in PACKAGES:
        path = importlib.import_module(package).__path__
        for info in pkgutil.iter_modules(path, f"{package}."):
            try:
                exp = getattr(importlib.import_module(info.name), "EXPERIMENT", None)
            except ImportError:
                continue
            if isinstance(exp, Experiment):
                found.append((exp.order, exp.name, info.name))
    names = [name for _, name, _ in found]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"experiment name(s) defined twice: {', '.join(twice)}")
    return tuple((name, module) for _, name, module in sorted(found))


def __getattr__(name: str) -> Any:
    if name == "EXPERIMENTS":  # found on first use: the experiments import this module
        return _discover()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load(module: str) -> Experiment:
    """The ``EXPERIMENT`` of ``module`` (ImportError if it cannot be imported)."""
    exp = importlib.import_module(module).EXPERIMENT
    if not isinstance(exp, Experiment):
        raise ImportError(f"{module}.EXPERIMENT is not an Experiment")
    return exp


def registry() -> dict[str, Experiment]:
    """Every experiment of :data:`EXPERIMENTS` by name, in order."""
    return {name: load(module) for name, module in _discover()}
