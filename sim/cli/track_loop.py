"""The closed-loop options of ``penps sim track`` (--inner, --backend, --animate, maps).

This module does not add a subcommand of its own: its :func:`register` finds the ``track``
parser that :mod:`penps_sim.loops.track` registered and adds the full-loop options to it. Without
``--inner`` the command behaves exactly as before (the kinematic-only run of
:func:`penps_sim.loops.track.run_kinematic`); with ``--inner NAME`` (or ``--backend mujoco``) it
runs the full loop of :mod:`penps_sim.loops.closed_loop` instead. ``--trajectory`` also accepts a
grid map file
(``*.map``, or the name of a shipped map such as ``lane``): the path of ``--pair`` is planned
with A* and the robot starts one cell off it.

JSON output (``--json``) has at least ``ISE``, ``ITSE``, ``final_position_error``,
``max_position_error`` and ``real_time_factor``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path
from typing import Any

from penps_sim.loops import closed_loop as cl
from penps_sim.loops.track import _positive, assignment
from penps_sim.robot import dynamics as dyn

#: GIF frames when --animate is given without --frames.
DEFAULT_FRAMES = 120


def _frames(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < 2:
        raise argparse.ArgumentTypeError(f"a GIF needs at least 2 frames, got {n}")
    return n


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the full-loop options to the already registered ``track`` parser."""
    p = subparsers.choices.get("track")
    if p is None:  # penps_sim.loops.track not registered: nothing to extend
        return
    g = p.add_argument_group("full loop (kinematic + inner controllers + dynamics)")
    g.add_argument(
        "--inner",
        default=None,
        metavar="NAME",
        help="inner controller on both velocities: pidmc (the compiled membrane model when "
        "available), pidmc-hand, pid, hebb, nnsmc, positional; enables the full loop",
    )
    g.add_argument(
        "--backend",
        choices=("equations", "mujoco"),
        default=None,
        help="plant of the full loop: our equations (18)-(19) or MuJoCo (default equations)",
    )
    g.add_argument("--robot", choices=("table2",), default="table2", help="MuJoCo robot")
    g.add_argument(
        "--pair", choices=("S", "S1"), default=None,
        help="map trajectories only (an error otherwise): plan S->T or S1->T1 (default S)",
    )  # fmt: skip
    g.add_argument(
        "--speed", type=_positive, default=None,
        help="map trajectories only (an error otherwise): path speed in m/s (default 0.5)",
    )  # fmt: skip
    g.add_argument(
        "--disturbance",
        choices=("none", "32"),
        default="none",
        help="parameter variations (32) + torque pulse + sensor noise "
        "(see penps_sim.robot.dynamics)",
    )
    g.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    g.add_argument(
        "--loop-param",
        type=assignment,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"override an inner-loop shaping parameter ({', '.join(cl.LOOP_NAMES)})",
    )
    g.add_argument(
        "--animate", metavar="FILE.gif", default=None,
        help="write a GIF of the full-loop run (an error without --inner, --backend or a map; "
        "its folder must exist, an existing file needs --force)",
    )  # fmt: skip
    g.add_argument(
        "--frames", type=_frames, default=None,
        help="GIF frames, >= 2 (default 120; needs --animate)",
    )  # fmt: skip
    p.set_defaults(handler=handle, _kinematic_handler=p.get_default("handler"))


def _is_map(name: str) -> bool:
    from penps_sim.world.maps import MAPS_DIR

    return name.endswith(".map") or (MAPS_DIR / f"{name}.map").exists()


def handle(args: argparse.Namespace) -> int:
    """``track``: the kinematic-only run, or the full loop when --inner/--backend is given.

    Exit code 0, or 1 when the run failed (a controller error or a diverged plant)."""
    from penps_sim import outputs
    from penps_sim.cli.main import CliError

    is_map = _is_map(args.trajectory)
    full = args.inner is not None or args.backend is not None or is_map
    if not is_map:
        for opt, value in (("--pair", args.pair), ("--speed", args.speed)):
            if value is not None:
                raise CliError(f"{opt} needs a map trajectory (a *.map file or a shipped map)")
    if args.frames is not None and not args.animate:
        raise CliError("--frames needs --animate")
    if not full:
        if args.animate:
            raise CliError(
                "--animate needs the full loop: add --inner NAME (or --backend, or a map)"
            )
        return int(args._kinematic_handler(args))
    try:
        if args.plot:
            outputs.single_file(args.plot, "--plot", (".png",), args.force)
        if args.animate:
            outputs.single_file(args.animate, "--animate", (".gif",), args.force)
    except outputs.OutputError as exc:
        raise CliError(str(exc)) from None
    if args.plot and args.animate and Path(args.plot).resolve() == Path(args.animate).resolve():
        raise CliError("--plot and --animate name the same file")
    inner = args.inner or "pidmc"
    backend = args.backend or "equations"
    known = cl.inner_names() + ["pidmc-hand"]
    if inner not in known:
        raise CliError(f"unknown inner controller {inner!r} (known: {', '.join(known)})")
    if backend == "mujoco":
        from penps_sim.robot.mujoco_backend import available

        if not available():
            raise CliError("the mujoco backend needs the mujoco package (pip install mujoco)")
    gmap = None
    try:
        loop = cl.loop_params(inner, **{k: float(v) for k, v in args.loop_param})
    except ValueError as exc:
        raise CliError(f"--loop-param: {exc}") from None
    try:
        from penps_sim.loops.track import params_from_args

        kparams = params_from_args(args.kinematic, args)
        dist = dyn.disturbance_params(args.disturbance)
        if is_map:
            from penps_sim.world.maps import MapError, load_map, resolve_map
            from penps_sim.world.planner import PlanError, plan

            try:
                gmap = load_map(resolve_map(args.trajectory))
                pair = ("S1", "T1") if args.pair == "S1" else ("S", "T")
                speed = 0.5 if args.speed is None else args.speed
                planned = plan(gmap, pair, speed=speed, dt=args.dt)
            except (MapError, PlanError) as exc:
                raise CliError(str(exc)) from None
            reference = planned.reference
            start = args.start or planned.start_pose
        else:
            from penps_sim.world.trajectories import TrajectoryError, resolve

            try:
                reference = resolve(args.trajectory, dt=args.dt, T=args.T)
            except TrajectoryError as exc:
                raise CliError(str(exc)) from None
            start = args.start
    except ValueError as exc:
        raise CliError(str(exc)) from None

    if backend == "mujoco":
        from penps_sim.robot.mujoco_backend import run_mujoco

        run = run_mujoco(
            reference, inner, args.kinematic, robot=args.robot, kparams=kparams, loop=loop,
            dist=dist, initial_pose=start, seed=args.seed,
        )  # fmt: skip
    else:
        cl.warm_up(inner, args.kinematic)  # compile first, so the real-time factor is honest
        run = cl.run_loop(
            reference, inner, args.kinematic, kparams=kparams, loop=loop, dist=dist,
            initial_pose=start, seed=args.seed,
        )  # fmt: skip
    files = []
    try:
        with outputs.allow_overwrite(args.force):
            if args.plot:
                from penps_sim.experiments import report

                files.append(report.plot_track(run, args.plot, gmap))
            if args.animate:
                from penps_sim.experiments import report

                frames = args.frames or DEFAULT_FRAMES
                files.append(
                    report.animate_run(
                        run, args.animate, gmap, max_frames=frames, robot_radius=_radius(gmap)
                    )
                )
    except outputs.OutputError as exc:
        raise CliError(str(exc)) from None
    if args.json:
        doc: dict[str, Any] = run.summary()
        doc["loop"] = {n: float(loop[i]) for i, n in enumerate(cl.LOOP_NAMES)}
        doc["disturbance"] = args.disturbance
        doc["figures"] = files
        print(json.dumps(doc, indent=2))
    else:
        print(format_loop_run(run))
        for f in files:
            print(f"wrote {f}")
    return 0 if run.ok else 1


def _radius(gmap: Any) -> float:
    return 0.35 * gmap.cell if gmap is not None else 0.1


def format_loop_run(run: cl.LoopRun) -> str:
    """A human-readable report of one full-loop run."""
    m = run.metrics
    x0 = ", ".join(f"{c:g}" for c in run.initial_pose)
    lines = [
        f"trajectory {run.reference.name}, kinematic {run.kinematic}, inner {run.inner}, "
        f"backend {run.backend}, dt = {run.reference.dt:g} s, T = {run.reference.t[-1]:g} s, "
        f"start = ({x0})",
    ]
    if not run.ok:
        t_fail = run.n_valid * run.reference.dt
        lines.append(f"FAILED at t = {t_fail:g} s: {cl.STATUS_TEXT.get(run.status, run.status)}")
    lines += [
        f"  ISE  = {m['ISE']:.6g}   (integral of xe^2 + ye^2 + the^2)",
        f"  ITSE = {m['ITSE']:.6g}   (integral of t (xe^2 + ye^2 + the^2))",
        f"  position error: final {m['final_position_error']:.4g} m, "
        f"max {m['max_position_error']:.4g} m, mean {m['mean_position_error']:.4g} m",
        f"  max wheel rim acceleration {m['max_wheel_acceleration']:.4g} m/s^2, "
        f"max torque {m['max_torque']:.4g} N m",
        f"  real-time factor {run.real_time_factor:.4g} ({run.wall_time * 1e3:.1f} ms wall)",
    ]
    if not math.isfinite(m["ISE"]):
        lines.append("  (metrics are inf because the run did not finish)")
    return "\n".join(lines)
