"""``penps sim track``: one run, kinematic only or the full loop, from the command line.

Without ``--inner``, ``--backend`` or a map the run is the kinematic model alone
(:func:`penps_sim.loops.track.run_kinematic`); with any of them it is the full loop
(:func:`penps_sim.loops.closed_loop.run_loop`). ``--trajectory`` also accepts a grid map file
(``*.map``, or the name of a shipped map such as ``lane``): the path of ``--pair`` is planned
with A* and the robot starts one cell off it.

JSON output (``--json``) of a full-loop run has at least ``ISE``, ``ITSE``,
``final_position_error``, ``max_position_error`` and ``real_time_factor``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from penps_sim import names
from penps_sim.cli import parse
from penps_sim.cli.options import add_kinematic_options, kinematic_params
from penps_sim.control import kinematic as kc
from penps_sim.loops import closed_loop as cl
from penps_sim.loops.closed_loop import run_loop
from penps_sim.loops.track import KinematicRun, run_kinematic
from penps_sim.outputs import Outputs, to_json
from penps_sim.plotting.runs import MAX_FRAMES

#: GIF frames when --animate is given without --frames.
DEFAULT_FRAMES = 120


def _frames(text: str) -> int:
    n = parse.count(text, least=2, why="a GIF needs at least 2 frames")
    if n > MAX_FRAMES:
        raise argparse.ArgumentTypeError(
            f"at most {MAX_FRAMES} frames (each is drawn and encoded: {n} would take hours)"
        )
    return n


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``track`` subcommand."""
    p = subparsers.add_parser(
        "track",
        help="track one trajectory with one kinematic controller and print its metrics",
        description="Run one tracking case and print its metrics: the kinematic model alone "
        "(ISE/ITSE/IAE/ITAE, integrals and sums over samples), or with --inner, --backend or "
        "a map the full loop.",
    )
    from penps_sim.world.maps import shipped_maps
    from penps_sim.world.trajectories import BUILDERS

    p.add_argument(
        "--trajectory",
        required=True,
        metavar="NAME|FILE.csv|MAP",
        help=f"a named trajectory ({', '.join(BUILDERS)}), a CSV file of timed poses "
        "t,x,y,theta, or a grid map: a map file (*.map) or a shipped map "
        f"({', '.join(m.stem for m in shipped_maps())}), whose --pair path is planned with "
        "A* (runs the full loop)",
    )
    p.add_argument(
        "--kinematic", choices=list(kc.KINDS), default="integrated", help="kinematic controller"
    )
    p.add_argument(
        "--T",
        type=parse.positive,
        default=None,
        help="duration in s of a named trajectory (default its own: 10 for circle, 20 for "
        "sine; a CSV or a map has its own)",
    )
    p.add_argument(
        "--start",
        type=parse.pose,
        default=None,
        metavar="X,Y,THETA",
        help="robot start (default the scenario's: the origin, a CSV's first pose, one cell "
        "off a planned path)",
    )
    add_kinematic_options(p)
    p.add_argument(
        "--plot", metavar="FILE.png", default=None,
        help="write a PNG of the run (its folder must exist; an existing file needs --force)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    g = p.add_argument_group("full loop (kinematic + inner controllers + dynamics)")
    g.add_argument(
        "--inner",
        default=None,
        metavar="NAME",
        help="inner controller on both velocities: "
        + ", ".join(f"{n} ({names.NAMES[n].what})" if n in names.NAMES else n
                    for n in cl.inner_names())
        + "; enables the full loop",
    )  # fmt: skip
    g.add_argument(
        "--backend",
        choices=("equations", "mujoco"),
        default=None,
        help="plant of the full loop: our equations (18)-(19) or MuJoCo (default equations)",
    )
    g.add_argument(
        "--pair", choices=("S", "S1"), default=None,
        help="map trajectories only (an error otherwise): plan S->T or S1->T1 (default S)",
    )  # fmt: skip
    g.add_argument(
        "--speed", type=parse.positive, default=None,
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
        type=parse.number_assignment,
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
        help=f"GIF frames, 2 to {MAX_FRAMES} (default {DEFAULT_FRAMES}; needs --animate)",
    )  # fmt: skip
    p.set_defaults(handler=handle)


def _is_map(name: str) -> bool:
    from penps_sim.world.maps import MAPS_DIR

    return name.endswith(".map") or (MAPS_DIR / f"{name}.map").exists()


def handle(args: argparse.Namespace) -> int:
    """``track``: exit code 0, or 1 when the run failed (diverged, a controller error)."""
    from penps_sim.cli.main import CliError

    is_map = _is_map(args.trajectory)
    full = args.inner is not None or args.backend is not None or is_map
    if not is_map:
        for opt, value in (("--pair", args.pair), ("--speed", args.speed)):
            if value is not None:
                raise CliError(f"{opt} needs a map trajectory (a *.map file or a shipped map)")
    if args.frames is not None and not args.animate:
        raise CliError("--frames needs --animate")
    if not full and args.animate:
        raise CliError("--animate needs the full loop: add --inner NAME (or --backend, or a map)")
    out = Outputs(force=args.force)
    try:
        if args.plot:
            out.single_file(args.plot, "--plot", (".png",))
        if args.animate:
            out.single_file(args.animate, "--animate", (".gif",))
        if args.plot and args.animate:
            if Path(args.plot).resolve() == Path(args.animate).resolve():
                raise ValueError("--plot and --animate name the same file")
        kparams = kinematic_params(args)
        if not full:
            return _kinematic(args, kparams, out)
        return _full_loop(args, kparams, is_map, out)
    except (ValueError, ImportError) as exc:  # bad values, files, maps; no mujoco
        raise CliError(str(exc)) from None


def _kinematic(args: argparse.Namespace, kparams: dict[str, float | str], out: Outputs) -> int:
    from penps_sim.world.trajectories import resolve

    reference = resolve(args.trajectory, dt=args.dt, T=args.T)
    params = kc.params_from(args.kinematic, kparams)
    run = run_kinematic(reference, args.kinematic, params, args.method, args.start)
    if args.plot:
        plot_run(run, args.plot, out)
    if args.json:
        print(to_json(run.summary()))
    else:
        print(format_run(run))
        if args.plot:
            print(f"wrote {args.plot}")
    return 1 if run.diverged else 0


def _full_loop(
    args: argparse.Namespace, kparams: dict[str, float | str], is_map: bool, out: Outputs
) -> int:
    from penps_sim.plotting.runs import animate_run, plot_track

    inner = args.inner or "pidmc"
    backend = args.backend or "equations"
    if inner not in cl.inner_names():
        raise ValueError(
            f"unknown inner controller {inner!r} (known: {', '.join(cl.inner_names())})"
        )
    if backend == "mujoco":
        from penps_sim.robot.mujoco_backend import available

        if not available():
            raise ValueError("the mujoco backend needs the mujoco package (pip install mujoco)")
    shaping = dict(args.loop_param)
    try:
        loop = cl.loop_params(inner, **shaping)
    except ValueError as exc:
        raise ValueError(f"--loop-param: {exc}") from None
    gmap = None
    if is_map:
        from penps_sim.world.maps import load_map, resolve_map
        from penps_sim.world.planner import plan

        gmap = load_map(resolve_map(args.trajectory))
        pair = ("S1", "T1") if args.pair == "S1" else ("S", "T")
        speed = 0.5 if args.speed is None else args.speed
        planned = plan(gmap, pair, speed=speed, dt=args.dt)
        reference = planned.reference
        start = args.start or planned.start_pose
    else:
        from penps_sim.world.trajectories import resolve

        reference = resolve(args.trajectory, dt=args.dt, T=args.T)
        start = args.start
    if backend == "equations":
        cl.warm_up(inner, args.kinematic)  # compile first, so the real-time factor is honest
    run = run_loop(
        reference, kinematic=args.kinematic, inner=inner, backend=backend,
        disturbance=args.disturbance, kinematic_params=kparams, shaping=shaping,
        initial_pose=start, seed=args.seed,
    )  # fmt: skip
    files = []
    if args.plot:
        files.append(plot_track(run, args.plot, gmap, out))
    if args.animate:
        frames = args.frames or DEFAULT_FRAMES
        radius = 0.35 * gmap.cell if gmap is not None else 0.1
        files.append(
            animate_run(run, args.animate, gmap, max_frames=frames, robot_radius=radius, out=out)
        )
    if args.json:
        doc: dict[str, Any] = run.summary()
        doc["loop"] = {n: float(loop[i]) for i, n in enumerate(cl.LOOP_NAMES)}
        doc["disturbance"] = args.disturbance
        doc["figures"] = files
        print(to_json(doc))
    else:
        print(format_loop_run(run))
        for f in files:
            print(f"wrote {f}")
    return 0 if run.ok else 1


def format_run(run: KinematicRun) -> str:
    """A human-readable report of one run."""
    r = run.reference
    lines = [
        f"trajectory {r.name}, kinematic {run.kind}, {run.method} dt = {r.dt:g} s, "
        f"T = {r.duration:g} s, start = ({', '.join(f'{c:g}' for c in run.initial_pose)})",
    ]
    if run.kind != "classic":
        p = run.params
        mode = {v: k for k, v in kc.SINGULAR_MODES.items()}[int(p[kc.SINGULAR])]
        lines.append(f"law (9): eps = {p[kc.EPS]:g}, singular = {mode}, floor = {p[kc.FLOOR]:g}")
    if run.diverged:
        lines.append(f"DIVERGED: non-finite command at t = {run.t[run.n_valid]:g} s")
    else:
        lines.append("posture error e = (xe, ye, the):")
        m = run.metrics
        for base in ("ise", "itse", "iae", "itae"):
            lines.append(
                f"  {base.upper():5s} integral = {m[base + '_integral']:.6g}"
                f"   sum over samples = {m[base + '_sum']:.6g}"
            )
        last = run.n_valid - 1
        lines.append(
            f"final error: xe = {run.xe[last]:.3g}, ye = {run.ye[last]:.3g}, "
            f"the = {run.the[last]:.3g}"
        )
    return "\n".join(lines)


def plot_run(run: KinematicRun, path: str, out: Outputs) -> str:
    """Write a PNG with the path (reference dashed, robot solid) and the errors over time."""
    from penps_sim.plotting import plots

    r = run.reference
    k = run.n_valid
    return plots.save_figure(
        path,
        [
            plots.XYPanel(
                f"{r.name}: {run.kind}",
                r.x,
                r.y,
                run.x[:k],
                run.y[:k],
                colour=names.colour(run.kind),
            ),  # fmt: skip
            plots.SeriesPanel(
                "posture error",
                "error",
                {
                    "xe": (run.t[:k], run.xe[:k]),
                    "ye": (run.t[:k], run.ye[:k]),
                    "the": (run.t[:k], run.the[:k]),
                },
            ),
        ],
        ncols=2,
        out=out,
    )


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
        lines.append(f"FAILED at t = {t_fail:g} s: {run.status_text}")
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
