"""The command-line plumbing shared by the inner-loop experiments (``table3``, ``lugre``,
``robust``): the ``--json``/``--plot``/``--pidmc-param`` options and one handler that runs the
experiment, prints its table (text or JSON) and writes its figures."""

from __future__ import annotations

import argparse
import functools
import json
from collections.abc import Callable
from typing import Any

from penps_sim import outputs

#: ``run(params) -> (table, runs)``: the experiment with membrane-model parameter overrides.
Runner = Callable[[dict[str, float]], tuple[dict[str, Any], Any]]


def add_options(
    p: argparse.ArgumentParser, json_help: str, plot_help: str, param_help: str
) -> None:
    """``--json``, ``--plot DIR``, ``--force`` and the repeatable ``--pidmc-param NAME=VALUE``."""
    outputs.add_folder_options(p, json_help, plot_help)
    p.add_argument("--pidmc-param", action="append", metavar="NAME=VALUE", help=param_help)


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    *,
    help: str,
    description: str,
    json_help: str,
    plot_help: str,
    param_help: str,
    run: Runner,
    text: Callable[[dict[str, Any], Any, dict[str, float]], str],
    plot: Callable[[Any, str], list[str]],
) -> None:
    """Add the subcommand ``name`` of one experiment: :func:`add_options`, handled by
    :func:`handle` with ``run``, ``text`` and ``plot``."""
    p = subparsers.add_parser(name, help=help, description=description)
    add_options(p, json_help=json_help, plot_help=plot_help, param_help=param_help)
    p.set_defaults(handler=functools.partial(handle, run=run, text=text, plot=plot))


def parse_assignments(items: list[str] | None, what: str) -> dict[str, float]:
    """``["NAME=VALUE", ...]`` -> dict; raises CliError naming the bad item."""
    from penps_sim.cli.main import CliError

    out: dict[str, float] = {}
    for item in items or []:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise CliError(f"{what}: expected NAME=VALUE, got {item!r}")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise CliError(f"{what}: {value!r} is not a number (in {item!r})") from None
    return out


def handle(
    args: argparse.Namespace,
    run: Runner,
    text: Callable[[dict[str, Any], Any, dict[str, float]], str],
    plot: Callable[[Any, str], list[str]],
) -> int:
    """Run an experiment for the parsed ``args``: its table as text (``text(table, runs,
    params)``) or JSON, then the figures of ``plot(runs, outdir)`` with ``--plot``. A bad
    parameter (ValueError), a failing controller (RuntimeError) or an unwritable folder
    becomes a one-line CliError."""
    from penps_sim.cli.main import CliError

    params = parse_assignments(args.pidmc_param, "--pidmc-param")
    try:
        if args.plot:
            outputs.folder(args.plot)  # up front: a bad folder must not cost a whole run
        table, runs = run(params)
        report = json.dumps(table, indent=2) if args.json else text(table, runs, params)
    except (ValueError, RuntimeError) as exc:
        raise CliError(str(exc)) from None
    print(report)
    if args.plot:
        try:
            outputs.subfolder(args.plot)
            for path in plot(runs, args.plot):
                if not args.json:
                    print(f"wrote {path}")
        except OSError as exc:
            raise CliError(f"--plot {args.plot}: {exc.strerror or exc}") from None
        except outputs.OutputError as exc:
            raise CliError(str(exc)) from None
    return 0
