"""Every experiment's subcommand, from its registration (:mod:`penps_sim.experiments.base`).

:func:`add` turns an :class:`~penps_sim.experiments.base.Experiment` with a
:class:`~penps_sim.experiments.base.Command` into a subcommand, and one handler
(:func:`handle`) runs every one of them the same way: validate the outputs up front
(``--plot DIR``, ``--force``: one :class:`~penps_sim.outputs.Outputs`), build the configuration,
``run(config)``, print the result (``text()`` or ``--json``), draw its figures. An experiment's
module says how it looks on the command line; nothing here names one.
"""

from __future__ import annotations

import argparse
import sys

from penps_sim.experiments.base import Experiment, load, registry
from penps_sim.outputs import OutputError, Outputs, add_folder_options, to_json


def add(subparsers: argparse._SubParsersAction, exp: Experiment) -> None:
    """The subcommand of ``exp`` (which has a :attr:`~Experiment.cli`)."""
    cli, name = exp.cli, exp.subcommand
    assert cli is not None and name is not None
    p = subparsers.add_parser(name, help=cli.help, description=cli.description)
    cli.options(p)
    if cli.plot_help is None:
        p.add_argument("--json", action="store_true", help=cli.json_help)
    else:
        add_folder_options(p, json_help=cli.json_help, plot_help=cli.plot_help)
    p.set_defaults(handler=lambda args: handle(args, exp))


def handle(args: argparse.Namespace, exp: Experiment) -> int:
    """Run one experiment for the parsed ``args``. A bad value (ValueError), a failing
    controller (RuntimeError) or an unusable folder is a one-line CliError."""
    from penps_sim.cli.main import CliError

    cli = exp.cli
    assert cli is not None
    plot = getattr(args, "plot", None)
    out = Outputs(force=bool(getattr(args, "force", False)))
    try:
        if plot:
            out.folder(plot)  # up front: a bad folder must not cost a whole run
        result = exp.run(cli.config(args, exp.config))
        files = result.figures(out.subfolder(plot), out) if plot else []
    except (ValueError, RuntimeError) as exc:  # OutputError, MapError, PlanError included
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"--plot {plot}: {exc.strerror or exc}") from None
    if args.json:
        doc = result.to_json()
        if cli.json_figures:
            doc = {**doc, "figures": files}
        print(to_json(doc))
    else:
        print(result.text())
        for path in files:
            print(f"wrote {path}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Every experiment's subcommand (in the paper's order), and ``all``."""
    for exp in registry().values():
        if exp.cli is not None:
            add(subparsers, exp)
    _add_all(subparsers)


def _add_all(subparsers: argparse._SubParsersAction) -> None:
    from penps_sim.experiments.base import EXPERIMENTS

    p = subparsers.add_parser(
        "all",
        help="run every experiment of the paper and write a Markdown report with figures",
        description=f"Run every experiment ({', '.join(name for name, _ in EXPERIMENTS)}) and "
        "write DIR/report.md from their results.",
    )
    p.add_argument(
        "--plot", metavar="DIR", required=True,
        help="output folder (created if missing; its parent must exist); an existing "
        "DIR/report.md or figure that penps did not write is refused unless --force",
    )  # fmt: skip
    p.add_argument(
        "--force", action="store_true", help="replace existing files penps did not write"
    )
    p.add_argument(
        "--only", action="append", default=None, choices=[name for name, _ in EXPERIMENTS],
        help="run only this experiment (repeatable)",
    )  # fmt: skip
    p.epilog = "It runs, in this order, with a line on stderr as each starts:\n" + "\n".join(
        f"  {line}" for line in _experiment_lines()
    )
    p.set_defaults(handler=_handle_all)


def _experiment_lines() -> list[str]:
    """``name: title`` of every experiment ``all`` runs, in its order."""
    from penps_sim.experiments.base import EXPERIMENTS

    lines = []
    for name, module in EXPERIMENTS:
        try:
            lines.append(f"{name}: {load(module).title}")
        except ImportError as exc:
            lines.append(f"{name}: unavailable ({exc})")
    return lines


def _say(line: str) -> None:
    print(f"penps sim all: {line}", file=sys.stderr, flush=True)


def _handle_all(args: argparse.Namespace) -> int:
    from penps_sim.cli.main import CliError
    from penps_sim.experiments.report import run_all

    out = Outputs(force=args.force)
    try:
        out.folder(args.plot)
        path = run_all(args.plot, args.only, out, progress=_say)
    except OutputError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {path}")
    return 0
