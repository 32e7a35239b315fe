"""One adapter per experiment: its options and how they become its configuration.

:func:`add` turns an :class:`~penps_sim.experiments.base.Experiment` and its :class:`Adapter`
into a subcommand, and one handler (:func:`handle`) runs every one of them the same way:
validate the outputs up front (``--plot DIR``, ``--force``: one
:class:`~penps_sim.outputs.Outputs`), build the configuration, ``run(config)``, print the
result (``text()`` or ``--json``), draw its figures. The experiments know nothing of argparse.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from penps_sim.cli import parse
from penps_sim.control import kinematic as kc
from penps_sim.experiments.base import Experiment, load
from penps_sim.loops.track import METHODS
from penps_sim.outputs import OutputError, Outputs, add_folder_options, to_json


@dataclass(frozen=True)
class Adapter:
    """How one experiment looks on the command line."""

    command: str  # the subcommand
    module: str  # the module whose EXPERIMENT it runs
    help: str
    description: str
    options: Callable[[argparse.ArgumentParser], None]
    config: Callable[[argparse.Namespace, type], Any]  # (args, config type) -> config
    json_help: str = "print the result as JSON"
    plot_help: str | None = "write the figures (PNG) into DIR"
    json_figures: bool = False  # the JSON lists the figures written


def add(subparsers: argparse._SubParsersAction, adapter: Adapter) -> None:
    """The subcommand of ``adapter``'s experiment."""
    p = subparsers.add_parser(adapter.command, help=adapter.help, description=adapter.description)
    adapter.options(p)
    if adapter.plot_help is None:
        p.add_argument("--json", action="store_true", help=adapter.json_help)
    else:
        add_folder_options(p, json_help=adapter.json_help, plot_help=adapter.plot_help)
    p.set_defaults(handler=lambda args: handle(args, adapter))


def handle(args: argparse.Namespace, adapter: Adapter) -> int:
    """Run one experiment for the parsed ``args``. A bad value (ValueError), a failing
    controller (RuntimeError) or an unusable folder is a one-line CliError."""
    from penps_sim.cli.main import CliError

    plot = getattr(args, "plot", None)
    out = Outputs(force=bool(getattr(args, "force", False)))
    exp: Experiment = load(adapter.module)
    try:
        if plot:
            out.folder(plot)  # up front: a bad folder must not cost a whole run
        result = exp.run(adapter.config(args, exp.config))
        files = result.figures(out.subfolder(plot), out) if plot else []
    except (ValueError, RuntimeError) as exc:  # OutputError, MapError, PlanError included
        raise CliError(str(exc)) from None
    except OSError as exc:
        raise CliError(f"--plot {plot}: {exc.strerror or exc}") from None
    if args.json:
        doc = result.to_json()
        if adapter.json_figures:
            doc = {**doc, "figures": files}
        print(to_json(doc))
    else:
        print(result.text())
        for path in files:
            print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------- shared options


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


def _pidmc_adapter(
    command: str, help: str, description: str, param_help: str, json_help: str, plot_help: str
) -> Adapter:
    """An inner-loop experiment (:class:`~penps_sim.experiments.base.PidmcConfig`): its one
    option is ``--pidmc-param NAME=VALUE``, the membrane model's overrides."""

    def options(p: argparse.ArgumentParser) -> None:
        p.add_argument(
            "--pidmc-param", type=parse.number_assignment, action="append", default=[],
            metavar="NAME=VALUE", help=param_help,
        )  # fmt: skip

    return Adapter(
        command, f"penps_sim.experiments.{command}", help=help, description=description,
        options=options, config=lambda args, config: config(pidmc_params=dict(args.pidmc_param)),
        json_help=json_help, plot_help=plot_help,
    )  # fmt: skip


def _table4_options(p: argparse.ArgumentParser) -> None:
    from penps_sim.experiments.table4 import DEFAULT_INNERS, DEFAULT_MAP

    p.add_argument("--map", default=DEFAULT_MAP, metavar="FILE", help="map file or shipped name")
    p.add_argument(
        "--inner", action="append", default=None, metavar="NAME",
        help=f"inner controller (repeatable; default {' '.join(DEFAULT_INNERS)})",
    )  # fmt: skip
    p.add_argument(
        "--backend", choices=("equations", "mujoco"), default="equations",
        help="the robot's plant: our equations (18)-(19) or MuJoCo (needs mujoco)",
    )  # fmt: skip
    p.add_argument(
        "--speed", type=parse.positive, default=0.5, help="path speed in m/s (default 0.5)"
    )
    p.add_argument(
        "--disturbance", choices=("none", "32"), default="none",
        help="32: parameter variations (32), a torque pulse and sensor noise "
        "(penps_sim.robot.dynamics)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")


def _table4_config(args: argparse.Namespace, config: type) -> Any:
    if args.backend == "mujoco":
        from penps_sim.robot.mujoco_backend import available

        if not available():
            raise ValueError("the mujoco backend needs the mujoco package (pip install mujoco)")
    kw: dict[str, Any] = {}
    if args.inner:
        kw["inners"] = tuple(args.inner)
    return config(
        map=args.map, backend=args.backend, speed=args.speed, disturbance=args.disturbance,
        seed=args.seed, **kw,
    )  # fmt: skip


def _swarm_options(p: argparse.ArgumentParser) -> None:
    from penps_sim.experiments.swarm import MAX_ROBOTS, SwarmConfig
    from penps_sim.loops.swarm import ENGINES

    d = SwarmConfig()
    add = p.add_argument
    add("--robots", type=parse.count, default=d.robots,
        help=f"robots (1..{MAX_ROBOTS}, default {d.robots})")  # fmt: skip
    add("--trajectory", default=d.trajectory, metavar="NAME",
        help=f"the robots' trajectory, a name or CSV file (default {d.trajectory})")  # fmt: skip
    add("--T", type=parse.positive, default=None,
        help="duration in s (default: the trajectory's own)")  # fmt: skip
    add("--spacing", type=parse.non_negative, default=d.spacing,
        help=f"grid distance of the formation in m (default {d.spacing:g})")  # fmt: skip
    add("--start-offset", type=parse.non_negative, default=d.start_offset,
        help=f"start distance off the reference in m (default {d.start_offset:g})")  # fmt: skip
    add("--kinematic", choices=sorted(kc.KINDS), default=d.kinematic,
        help=f"kinematic law (default {d.kinematic})")  # fmt: skip
    add("--engine", choices=ENGINES, default=d.engine,
        help="engine of the composed model (default auto: chosen by its size, "
        "penps.runtime.choose_engine)")  # fmt: skip
    add("--no-check", action="store_true", help="do not run each robot alone to compare")


def _swarm_config(args: argparse.Namespace, config: type) -> Any:
    return config(
        robots=args.robots, trajectory=args.trajectory, T=args.T, spacing=args.spacing,
        start_offset=args.start_offset, kinematic=args.kinematic, engine=args.engine,
        check=not args.no_check,
    )  # fmt: skip


def _bench_loop_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=parse.positive, default=60.0, help="simulated seconds per run")
    p.add_argument("--repeat", type=parse.count, default=3, help="runs per figure (best is kept)")
    p.add_argument(
        "--mujoco-seconds", type=parse.non_negative, default=5.0,
        help="MuJoCo run length (0: skip)",
    )  # fmt: skip


def _tune_study_options(p: argparse.ArgumentParser) -> None:
    from penps_sim.experiments.tune_study import FULL, QUICK
    from penps_sim.tuning.options import add_executor_options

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


def _tune_study_config(args: argparse.Namespace, config: Any) -> Any:
    base = config.quick() if args.quick else config()
    workers = args.workers
    if args.quick and workers is None and not args.scheduler:
        workers = base.workers  # --quick: one worker unless told otherwise
    return config(
        budget=args.budget or base.budget, runs=args.runs or base.runs, T=args.T or base.T,
        seed=args.seed, workers=workers, scheduler=args.scheduler,
    )  # fmt: skip


#: Every experiment's command line, in the order of ``--help``.
ADAPTERS: tuple[Adapter, ...] = (
    Adapter(
        "table1",
        "penps_sim.experiments.table1",
        help="the paper's Table 1: ISE of the three kinematic controllers (and Figs. 4, 5)",
        description="Run classic, feed-forward and integrated kinematic control on circle, "
        "circle-lateral and sine, and print ISE next to the paper's Table 1.",
        options=add_kinematic_options,
        config=lambda args, config: config(
            dt=args.dt, method=args.method, kinematic_params=kinematic_params(args)
        ),
        json_help="print {scenario: {controller: ISE}}",
        plot_help="write Fig. 4/5 PNGs into DIR (created if missing; its parent must exist)",
    ),
    Adapter(
        "table4",
        "penps_sim.experiments.table4",
        help="Table 4 / Fig. 9: track planned grid paths with PIDMC and the other controllers",
        description="Plan S->T and S1->T1 on a grid map with A*, track them with the full loop "
        "and print ISE/ITSE per path and controller next to the paper's Table 4.",
        options=_table4_options,
        config=_table4_config,
        plot_help="write Fig. 9-like PNGs into DIR (created if missing; its parent must exist)",
        json_figures=True,
    ),
    Adapter(
        "swarm",
        "penps_sim.experiments.swarm",
        help="N robots in one loop, their inner loops the composed PIDMC swarm model",
        description="Run N robots together in one numba loop, each on its own offset copy of "
        "a trajectory from its own start pose, their velocity loops the instances of "
        "models/examples/robot_swarm.penps (2 N PIDMC copies) through the kernel contract; check "
        "each robot against that robot alone with one PIDMC, bit for bit.",
        options=_swarm_options,
        config=_swarm_config,
        json_help="print the swarm and every robot's metrics as JSON",
        plot_help="write the paths PNG into DIR",
        json_figures=True,
    ),
    Adapter(
        "bench-loop",
        "penps_sim.bench.loop",
        help="real-time factor and ns per 1 ms sample of the full loop (membrane PIDMC etc.)",
        description="Time the full closed loop (kinematic law (10), two inner controllers, the "
        "robot's dynamics) at dt = 1 ms on a circle: real-time factor and ns per sample with "
        "PIDMC through the compiled membrane model and hand-written, with and without "
        "recording; the cost of one controller sample alone (measured as `penps sim bench` "
        "does); and the MuJoCo backend's real-time factor when mujoco is installed.",
        options=_bench_loop_options,
        config=lambda args, config: config(
            seconds=args.seconds, repeat=args.repeat, mujoco_seconds=args.mujoco_seconds
        ),
        json_help="print the figures as JSON",
        plot_help=None,
    ),
    _pidmc_adapter(
        "table3",
        help="the paper's Table 3: normal PID, ref PID and PIDMC on the delayed plant (Fig. 6)",
        description="Step (with disturbances) and sawtooth tracking on the delayed plant of "
        "docs/paper.md; PIDMC runs through the compiled membrane model models/pidmc.penps.",
        param_help="override a parameter of the membrane model (repeatable), e.g. zones=0",
        json_help="print {controller: {ISE, ITSE, ...}}",
        plot_help="write Fig. 6 PNGs into DIR",
    ),
    _pidmc_adapter(
        "lugre",
        help="Fig. 7: servo with LuGre friction, conventional PID (25, 4, 7) vs PIDMC",
        description="Track 0.05 sin(2 pi t) on I theta_dd = u - F(LuGre) for 3 s with the "
        "positional PID (25, 4, 7) and with PIDMC (the compiled membrane model).",
        param_help="override a parameter of the membrane model (repeatable)",
        json_help="print {controller: {max_error, ...}}",
        plot_help="write the Fig. 7 PNG into DIR",
    ),
    _pidmc_adapter(
        "robust",
        help="Fig. 8: velocity tracking under the mass/inertia variations (32), PIDMC vs NNSMC",
        description="Track 0.5 cos(2 pi t) with both velocity channels of the robot under the "
        "variations (32), with PIDMC (the compiled membrane model) and NNSMC.",
        param_help="override a parameter of the membrane model on both channels (repeatable)",
        json_help="print {controller: {metric: value}}",
        plot_help="write the Fig. 8 PNG into DIR",
    ),
    Adapter(
        "tune-study",
        "penps_sim.experiments.tune_study",
        help="PIDMC, PID and Hebb PID tuned with the same budget, compared held-out and in a "
        "campaign",
        description="Tune each inner controller with the same budget on the same training "
        "runs, then compare them on held-out runs and in a Monte Carlo campaign.",
        options=_tune_study_options,
        config=_tune_study_config,
        plot_help="write the figures into DIR",
        json_figures=True,
    ),
)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Every experiment's subcommand, and ``all``."""
    for adapter in ADAPTERS:
        add(subparsers, adapter)
    _add_all(subparsers)


def _add_all(subparsers: argparse._SubParsersAction) -> None:
    from penps_sim.experiments.base import EXPERIMENTS

    p = subparsers.add_parser(
        "all",
        help="run every experiment of the paper and write a Markdown report with figures",
        description="Run every experiment (table1, table3, lugre, robust, table4, the full "
        "loop, the swarm, the loop's speed) and write DIR/report.md from their results.",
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
