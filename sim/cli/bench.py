"""The benchmark subcommands ``bench`` and ``bench-kinematic`` (``bench-loop`` is an
experiment, :mod:`penps_sim.cli.experiments`): options, then the library's figures printed."""

from __future__ import annotations

import argparse

from penps_sim.cli import parse
from penps_sim.outputs import to_json


def _seconds(text: str) -> float:
    """A run length of at least two 1 ms samples (one timed step)."""
    from penps_sim.bench.kinematic import DT

    x = parse.positive(text)
    if x < 2 * DT:
        raise argparse.ArgumentTypeError(f"expected a number of seconds >= {2 * DT:g}, got {x:g}")
    return x


def _fixed_format(text: str) -> str:
    from penps.fixed import NumberError, parse_number

    try:
        fmt = parse_number(text)
    except NumberError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    if fmt is None:
        raise argparse.ArgumentTypeError("expected fixed:W.F (e.g. fixed:32.16)")
    return text


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``bench-kinematic`` and ``bench``."""
    p = subparsers.add_parser(
        "bench-kinematic",
        help="speed of the kinematic loop: compiled vs plain Python",
        description="Simulated seconds per wall second for each kinematic controller "
        "(figure-eight, Euler, dt = 1 ms), compiled loop vs the same loop in plain Python.",
    )
    p.add_argument(
        "--T", type=_seconds, default=200.0, help="simulated s for the compiled loop (>= 0.002)"
    )
    p.add_argument(
        "--T-python", type=_seconds, default=5.0, help="simulated s for plain Python (>= 0.002)"
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.set_defaults(handler=_kinematic)

    p = subparsers.add_parser(
        "bench",
        help="per-sample cost of PIDMC: compiled membrane model, hand-written, interpreter",
        description="Time the compiled models/pidmc.penps, the hand-written numba PIDMC and "
        "the interpreter on the same error sequence, per controller sample.",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument("--samples", type=parse.count, default=200_000, help="samples per timed run")
    p.add_argument(
        "--interp-samples", type=parse.count, default=300, help="samples for the interpreter"
    )
    p.add_argument("--repeat", type=parse.count, default=5, help="timed runs (the best is kept)")
    p.add_argument(
        "--c-fixed", metavar="fixed:W.F", type=_fixed_format,
        help="also time the C back end in this fixed-point format against the double C "
        "(both with big = 1000, w_floor = -1000)",
    )  # fmt: skip
    p.set_defaults(handler=_inner)


def _kinematic(args: argparse.Namespace) -> int:
    from penps_sim.bench import kinematic

    res = kinematic.bench(args.T, args.T_python, dt=kinematic.DT)
    print(to_json(kinematic.to_json(res)) if args.json else kinematic.format_bench(res))
    return 0


def _inner(args: argparse.Namespace) -> int:
    from penps_sim.bench import inner

    r = inner.run_bench(args.samples, args.interp_samples, args.repeat)
    if args.c_fixed is None:
        print(to_json(r) if args.json else inner.format_report(r))
        return 0
    fx = inner.time_c_fixed(inner.error_sequence(args.samples), args.repeat, args.c_fixed)
    if args.json:
        print(to_json({**r, **(fx or {})}))
    else:
        print(inner.format_report(r) + "\n" + inner.format_c_fixed(fx))
    return 0
