"""The command line of a set of full-loop runs, shared by ``tune`` and ``campaign``: the run
options (trajectories, laws, backend, disturbance, fixed parameter values), the executor
options (``--workers``/``--scheduler``), the state options (``--out``/``--resume`` and the
figure and JSON switches), and :class:`LoopOptions`, the stored form of the run options;
:func:`add_command` puts them together, :func:`state_folder` opens the state before a run and
:func:`print_result` reports after it.
"""

from __future__ import annotations

import argparse
import os
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, TypeVar

from penps_sim import outputs
from penps_sim.cli.parse import assignment, count, positive
from penps_sim.control import kinematic as kc
from penps_sim.tuning import state as run_state
from penps_sim.tuning.evaluation import METRICS, Case, fixed_values
from penps_sim.tuning.executors import DEFAULT_TIMEOUT


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    help: str,
    description: str,
    runs: tuple[str, str],
    own: Callable[[argparse.ArgumentParser], None],
    state: str,
    handler: Callable[[argparse.Namespace], int],
) -> argparse.ArgumentParser:
    """A command over a set of full-loop runs: the run options (``runs``: the help of
    ``--trajectory`` and of ``--inner``), the command's ``own`` options, the executor options
    and the state options (``state`` names what ``--out`` keeps: search, campaign)."""
    p = subparsers.add_parser(name, help=help, description=description)
    add_run_options(p, *runs)
    own(p)
    add_executor_options(p)
    add_state_options(p, state)
    p.set_defaults(handler=handler)
    return p


def add_run_options(p: argparse.ArgumentParser, trajectory_help: str, inner_help: str) -> None:
    """``--trajectory``, ``--T``, ``--dt``, ``--speed``, the laws, ``--backend``,
    ``--disturbance``, ``--metric`` and the fixed values ``--param``, ``--loop-param``,
    ``--inner-param``."""
    p.add_argument(
        "--trajectory", action="append", metavar="NAME|FILE|MAP", default=None,
        help=f"{trajectory_help} (repeatable): circle, figure-eight, ..., a CSV file, or a map "
        "(lane, FILE.map; lane:S1 for the S1 -> T1 pair)",
    )  # fmt: skip
    p.add_argument(
        "--T", type=positive, default=None,
        help="duration in s of named trajectories (maps and CSV files keep their own)",
    )  # fmt: skip
    p.add_argument("--dt", type=positive, default=1e-3, help="sample time in s (default 0.001)")
    p.add_argument("--speed", type=positive, default=0.5, help="map paths' speed in m/s")
    p.add_argument(
        "--kinematic", choices=list(kc.KINDS), default="integrated", help="kinematic controller"
    )
    p.add_argument("--inner", default="pidmc", metavar="NAME", help=inner_help)
    p.add_argument(
        "--backend", choices=("equations", "mujoco"), default="equations",
        help="the robot's plant: our equations (18)-(19) or MuJoCo (needs mujoco)",
    )  # fmt: skip
    p.add_argument(
        "--disturbance", choices=("none", "32"), default="none",
        help="the disturbance scenario of every run (see penps_sim.robot.dynamics)",
    )  # fmt: skip
    p.add_argument("--metric", choices=METRICS, default="ISE", help="metric (default ISE)")
    for opt, what in (
        ("--param", "a kinematic-law parameter"),
        ("--loop-param", "an inner-loop shaping parameter"),
        ("--inner-param", "an inner-controller parameter"),
    ):
        p.add_argument(
            opt, type=assignment, action="append", default=[], metavar="NAME=VALUE",
            help=f"set {what} for every run (repeatable)",
        )  # fmt: skip


def add_executor_options(p: argparse.ArgumentParser) -> None:
    """``--workers N`` / ``--scheduler ADDRESS`` (and its ``--timeout SECONDS``)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--workers", type=count, default=None,
        help=f"local worker processes (default: every core, {os.cpu_count()} here)",
    )  # fmt: skip
    g.add_argument(
        "--scheduler", metavar="ADDRESS", default=None,
        help="run on the workers of a Dask distributed scheduler (tcp://HOST:PORT); needs "
        "pip install 'penps[dask]'",
    )  # fmt: skip
    p.add_argument(
        "--timeout", type=positive, default=None, metavar="SECONDS",
        help=f"with --scheduler: seconds to connect and for a first worker to join (default "
        f"{DEFAULT_TIMEOUT:g})",
    )  # fmt: skip


def add_state_options(p: argparse.ArgumentParser, what: str) -> None:
    """``--out DIR``, ``--resume DIR``, ``--plot DIR``, ``--force``, ``--json``."""
    p.add_argument("--out", metavar="DIR", default=None, help=f"keep the {what}'s state in DIR")
    p.add_argument("--resume", metavar="DIR", default=None, help=f"continue the {what} in DIR")
    p.add_argument("--plot", metavar="DIR", default=None, help="write the figures into DIR")
    p.add_argument("--force", action="store_true", help="replace existing files and state")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(_parser=p)


_ASSIGNMENTS = ("param", "loop_param", "inner_param")


@dataclass
class LoopOptions:
    """The stored run options (``state.json``'s ``config``); subclasses add their own."""

    trajectory: list[str] = field(default_factory=list)
    T: float | None = None
    dt: float = 1e-3
    speed: float = 0.5
    kinematic: str = "integrated"
    backend: str = "equations"
    disturbance: str = "none"
    param: list[tuple[str, str]] = field(default_factory=list)
    loop_param: list[tuple[str, str]] = field(default_factory=list)
    inner_param: list[tuple[str, str]] = field(default_factory=list)
    metric: str = "ISE"
    seed: int = 0

    @classmethod
    def names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls: type[_L], doc: Mapping[str, Any]) -> _L:
        """From a stored or parsed dict (JSON turns the NAME=VALUE pairs into lists)."""
        s = cls(**{k: v for k, v in doc.items() if k in cls.names()})
        for name in _ASSIGNMENTS:
            setattr(s, name, [(str(a), str(b)) for a, b in getattr(s, name)])
        return s

    def fixed(self, inner: str) -> dict[str, float]:
        """The fixed parameter values of inner controller ``inner`` (qualified names)."""
        return fixed_values(
            self.kinematic, inner,
            {"kinematic": self.param, "loop": self.loop_param, "inner": self.inner_param},
        )  # fmt: skip

    def case(self, trajectory: str, inner: str, **extra: Any) -> Case:
        return Case(
            trajectory, self.kinematic, inner, self.backend, self.dt, self.T, self.speed,
            self.disturbance, **extra,
        )  # fmt: skip


_L = TypeVar("_L", bound=LoopOptions)
_R = TypeVar("_R")


def settings_from(
    cls: type[_L], args: argparse.Namespace, kind: str, **overrides: Any
) -> tuple[_L, dict[str, Any] | None]:
    """The settings of a new run from ``args``, or with ``--resume DIR`` those stored in DIR's
    state (then giving a run option on the command line is an error; ``overrides`` that are not
    None replace stored values, e.g. a larger budget)."""
    if args.out and args.resume:
        raise run_state.StateError(
            "--out and --resume exclude each other (--resume DIR writes to DIR)"
        )
    names = cls.names()
    if args.resume is None:
        doc = {k: getattr(args, k) for k in names if hasattr(args, k)}
        doc.update({k: v for k, v in overrides.items() if v is not None})
        doc = {k: v for k, v in doc.items() if v is not None}
        return cls.from_dict(doc), None
    state = run_state.load_state(args.resume, kind)
    parser = args._parser
    given = [k for k in names if hasattr(args, k) and getattr(args, k) != parser.get_default(k)]
    if given:
        opts = ", ".join("--" + k.replace("_", "-") for k in given)
        raise run_state.StateError(
            f"--resume {args.resume}: the {kind}'s settings come from its "
            f"{run_state.STATE_FILE}; drop {opts}"
        )
    config = dict(state["config"])
    config.update({k: v for k, v in overrides.items() if v is not None})
    _check_stored(
        cls, config, parser, f"--resume {args.resume}: {run_state.state_path(args.resume)}"
    )
    return cls.from_dict(config), state


def _check_stored(
    cls: type[LoopOptions], config: Mapping[str, Any], parser: argparse.ArgumentParser, where: str
) -> None:
    """The stored settings pass what the command line checks: each has its type, and the
    value an option of that name accepts (its choices, ``count``, ``positive``)."""
    import reprlib

    hints = typing.get_type_hints(cls)
    actions = {a.dest: a for a in parser._actions}
    for name in cls.names():
        if name not in config:
            continue
        value = config[name]
        bad = f"{where}: setting {name} {reprlib.repr(value)}"
        if not run_state.fits(value, hints[name]):
            kind = hints[name].__name__ if isinstance(hints[name], type) else hints[name]
            raise run_state.StateError(f"{bad} is not of type {kind}")
        action = actions.get(name)
        if action is None or value is None:
            continue
        if action.choices is not None and value not in action.choices:
            raise run_state.StateError(f"{bad} is not one of {', '.join(map(str, action.choices))}")
        if action.type in (count, positive):
            try:
                action.type(str(value))
            except argparse.ArgumentTypeError as exc:
                raise run_state.StateError(f"{bad}: {exc}") from None


def state_folder(
    args: argparse.Namespace, kind: str, table: str, read: Callable[[Path], _R]
) -> tuple[Path | None, _R | None]:
    """Where a run of ``kind`` keeps its state, and what ``--resume DIR`` has done already:
    ``(DIR, read(DIR/table))`` (``read`` is not called when the table is missing: nothing done
    yet gives ``{}``); ``--out DIR``, checked and created: ``(DIR, None)``; neither:
    ``(None, None)``. A ``--plot DIR`` is checked here too, before any run."""
    folder: Path | None = None
    done: Any = None
    if args.resume:
        folder = Path(args.resume)
        done = read(folder / table) if (folder / table).exists() else {}
    elif args.out:
        folder = run_state.prepare_out(args.out, kind, args.force, [table])
    if args.plot:
        outputs.Outputs().folder(args.plot)
    return folder, done


def print_result(
    args: argparse.Namespace,
    draw: Callable[[str, outputs.Outputs], list[str]],
    doc: Callable[[list[str]], dict[str, Any]],
    text: str,
    wrote: Sequence[str | Path] = (),
) -> int:
    """After a run: the figures (``draw(DIR, outputs)`` for ``--plot DIR``, replacing files
    only with ``--force``), then the JSON ``doc(figures)`` or the ``text`` and a ``wrote`` line
    per file written. Returns exit code 0."""
    files = draw(args.plot, outputs.Outputs(force=args.force)) if args.plot else []
    if args.json:
        print(outputs.to_json(doc(files)))
    else:
        print(text)
        for f in [*wrote, *files]:
            print(f"wrote {f}")
    return 0


def interrupted(command: str, folder: object) -> int:
    """After Ctrl-C: say where the state is (exit code 130)."""
    import sys

    where = f"; continue with --resume {folder}" if folder else ""
    print(f"penps sim {command}: interrupted{where}", file=sys.stderr)
    return 130


def split_names(text: str, option: str) -> list[str]:
    """``a,b,c`` -> distinct names; ValueError if empty or repeated."""
    names = [x.strip() for x in text.split(",") if x.strip()]
    if not names or len(set(names)) != len(names):
        raise ValueError(f"{option} {text!r}: give distinct names, comma-separated")
    return names
