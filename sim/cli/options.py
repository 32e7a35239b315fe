"""Options shared by several ``penps sim`` commands: the kinematic laws' (``table1``,
``track``)."""

from __future__ import annotations

import argparse

from penps_sim.cli import parse
from penps_sim.control import kinematic as kc
from penps_sim.loops.track import METHODS


def add_kinematic_options(p: argparse.ArgumentParser) -> None:
    """Options of the kinematic experiments: dt, integrator, the laws' parameters."""
    p.add_argument(
        "--dt", type=parse.positive, default=1e-3, help="sample time in s (default 0.001)"
    )
    p.add_argument(
        "--method", choices=sorted(METHODS), default="euler", help="integrator (default euler)"
    )
    p.add_argument(
        "--eps", type=float, default=None, help="regularisation eps of law (9) (default 0.1)"
    )
    p.add_argument(
        "--singular",
        choices=sorted(kc.SINGULAR_MODES),
        default=None,
        help="treatment of the 1/ye term of law (9) (default damped)",
    )
    p.add_argument(
        "--param",
        type=parse.assignment,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"override a controller parameter ({', '.join(kc.PARAM_NAMES)}; the classic "
        "law (5) reads k1-k3, feedforward (9) the others, integrated (10) all: naming one "
        "the law does not read is an error)",
    )


def kinematic_params(args: argparse.Namespace) -> dict[str, float | str]:
    """The overrides of :func:`add_kinematic_options` by name (ValueError if not a number)."""
    values = parse.assignments(args.param, text_names=("singular",))
    if args.eps is not None:
        values["eps"] = args.eps
    if args.singular is not None:
        values["singular"] = args.singular
    for name, value in values.items():  # validated here: a bad one is named before any run
        kc.set_param(kc.default_params(), name, value)
    kind = getattr(args, "kinematic", None)  # the law of one run (track); table1 runs all three
    if kind is not None:
        kc.check_used(kind, values)
    return values
