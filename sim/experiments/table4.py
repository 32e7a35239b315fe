"""Table 4 and Fig. 9: the robot following planned paths on a grid map (Sec. 4.3).

For each start/target pair of the map (S -> T and S1 -> T1), the A* planner of
:mod:`penps_sim.world.planner` gives a rounded reference with a trapezoidal speed profile; the robot
starts one cell off the path's start (the paper's robot at grid (1, 0) for a path from grid (0, 0)),
and the full loop of :mod:`penps_sim.loops.closed_loop` tracks it with each inner controller. ISE
and ITSE are the integrals of xe^2 + ye^2 + the^2 (and t times it) over the run, as in Tables 1 and
4.

The paper's map is not given (Fig. 9 is missing from the text), so its numbers are printed
beside ours for orientation only: they are not comparable.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from penps_sim import names
from penps_sim.cli import parse
from penps_sim.control.registry import inner_names
from penps_sim.experiments.base import Command, Experiment
from penps_sim.loops import closed_loop as cl
from penps_sim.loops.closed_loop import run_loop
from penps_sim.loops.track import run_kinematic
from penps_sim.outputs import Outputs
from penps_sim.world.maps import GridMap, load_map, resolve_map, shipped_maps
from penps_sim.world.planner import PlannedPath, plan

#: The paper's Table 4 (controller -> pair -> (ISE, ITSE)); "hebb" is the controller of [5,48].
PAPER_TABLE4: dict[str, dict[str, tuple[float, float]]] = {
    "hebb": {"S->T": (25.37, 7.43), "S1->T1": (113.62, 28.48)},
    "pidmc": {"S->T": (4.85, 2.21), "S1->T1": (20.54, 6.31)},
}
CAVEAT = (
    "the paper's map (Fig. 9) is not in the text: its numbers come from another map, path and "
    "speed, so they are shown for orientation only and are not comparable with ours. All "
    "inner loops give nearly the same ISE because they settle much faster (~75 ms) than the "
    "kinematic loop (gains 4-6 /s, penps_sim.loops.closed_loop): the tracking error is set by the "
    "kinematic law, not by the inner controller"
)
#: How the metrics are computed (issue 3: integral or sum over samples).
METRIC_NOTE = (
    "ISE and ITSE are integrals over [0, T) of xe^2 + ye^2 + the^2 (times t for ITSE), "
    "computed as the sum over samples times dt; errors are in m"
)
DEFAULT_MAP = "lane"
#: Controllers of the paper's Table 4 first, then the other baselines.
DEFAULT_INNERS = ("hebb", "pidmc", "pid", "nnsmc")
#: The paragraph of the report above the table of a run under scenario 32.
DISTURBED_NOTE = (
    "the disturbances of `penps_sim.robot.dynamics` scenario 32 (I + 0.35 from 3 s, m + 1.25 "
    "for 6-9 s, a 0.05 N m torque pulse for 10-12 s, sensor noise 0.005 m/s and 0.01 rad/s)"
)


@dataclass
class Table4Result:
    """Runs per pair and controller, with the planned paths."""

    gmap: GridMap
    paths: dict[str, PlannedPath]
    runs: dict[str, dict[str, cl.LoopRun]]
    backend: str
    disturbance: str = "none"
    #: ISE/ITSE of the kinematic model alone on each pair (commands applied as velocities).
    ideal: dict[str, dict[str, float]] = field(default_factory=dict)

    def table(self) -> dict[str, dict[str, dict[str, float]]]:
        """``{pair: {inner: {ISE, ITSE, final_position_error, max_position_error}}}``."""
        keys = ("ISE", "ITSE", "final_position_error", "max_position_error")
        return {
            pair: {name: {k: run.metrics[k] for k in keys} for name, run in by.items()}
            for pair, by in self.runs.items()
        }

    def text(self) -> str:
        return format_table(self)

    def markdown(self) -> str:
        if self.disturbance == "none":
            head = f"Map `{self.gmap.name}`:"
        elif self.disturbance == "32":
            head = f"Map `{self.gmap.name}` with {DISTURBED_NOTE}:"
        else:
            head = f"Map `{self.gmap.name}`, disturbance {self.disturbance}:"
        return f"{head}\n\n{format_table(self, True)}"

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        return plot_figures(self, folder, out)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready result with the paper's values and the caveat."""
        return {
            "map": self.gmap.name,
            "backend": self.backend,
            "disturbance": self.disturbance,
            "paths": {
                key: {
                    "cells": len(p.cells),
                    "length_cells": p.cost_cells,
                    "straight_cells": straight_cells(self.gmap, p),
                    "duration_s": float(p.reference.t[-1]),
                    "start_pose": list(p.start_pose),
                    "corner_radius": p.corner_radius,
                    "min_clearance": p.min_clearance,
                }
                for key, p in self.paths.items()
            },
            "results": self.table(),
            "kinematic_only": self.ideal,
            "paper": {
                inner: {pair: {"ISE": v[0], "ITSE": v[1]} for pair, v in by.items()}
                for inner, by in PAPER_TABLE4.items()
            },
            "caveat": CAVEAT,
            "metrics": METRIC_NOTE,
        }


def straight_cells(gmap: GridMap, path: PlannedPath) -> float:
    """Straight-line distance (in cells) between the two marks of ``path``: the planned
    length over it says how much of a detour (a sub-optimal route, Fig. 9's S1->T1) it is."""
    (i0, j0), (i1, j1) = gmap.marks[path.pair[0]], gmap.marks[path.pair[1]]
    return math.hypot(i1 - i0, j1 - j0)


def pair_key(pair: tuple[str, str]) -> str:
    """``("S1", "T1") -> "S1->T1"``."""
    return f"{pair[0]}->{pair[1]}"


def run_table4(
    map_path: str | Path | None = None,
    inners: tuple[str, ...] | list[str] = DEFAULT_INNERS,
    *,
    backend: str = "equations",
    speed: float = 0.5,
    kinematic: str = "integrated",
    dt: float = 1e-3,
    disturbance: str = "none",
    seed: int = 0,
) -> Table4Result:
    """Plan every pair of the map and track it with each inner controller.

    Raises :class:`~penps_sim.world.maps.MapError` or :class:`~penps_sim.world.planner.PlanError`
    for a bad map.
    """
    gmap = load_map(resolve_map(str(map_path or DEFAULT_MAP)))
    paths: dict[str, PlannedPath] = {}
    runs: dict[str, dict[str, cl.LoopRun]] = {}
    ideal: dict[str, dict[str, float]] = {}
    for pair in gmap.pairs():
        key = pair_key(pair)
        pp = plan(gmap, pair, speed=speed, dt=dt)
        paths[key] = pp
        runs[key] = {}
        kin = run_kinematic(pp.reference, kinematic, initial_pose=pp.start_pose)
        ideal[key] = {
            "ISE": kin.metrics["ise_integral"],
            "ITSE": kin.metrics["itse_integral"],
        }
        for inner in inners:
            runs[key][inner] = run_loop(
                pp.reference, kinematic=kinematic, inner=inner, backend=backend,
                disturbance=disturbance, initial_pose=pp.start_pose, seed=seed,
            )  # fmt: skip
    return Table4Result(gmap, paths, runs, backend, disturbance, ideal)


def _fmt(x: float) -> str:
    return "inf" if not math.isfinite(x) else f"{x:.3f}"


def format_table(res: Table4Result, markdown: bool = False) -> str:
    """Our ISE/ITSE per pair and controller, the paper's beside them, and the caveat."""
    pairs = list(res.runs)
    inners = list(next(iter(res.runs.values())))
    head = ["controller"]
    for p in pairs:
        head += [
            f"{p} ISE (integral)", f"{p} ITSE (integral)", f"{p} final err [m]",
            f"paper {p} ISE", "paper ITSE",
        ]  # fmt: skip
    rows = []
    for inner in inners:
        row = [names.label(inner)]
        for p in pairs:
            m = res.runs[p][inner].metrics
            paper = PAPER_TABLE4.get(inner, {}).get(p)
            row += [_fmt(m["ISE"]), _fmt(m["ITSE"]), _fmt(m["final_position_error"])]
            row += [f"{paper[0]:.2f}", f"{paper[1]:.2f}"] if paper else ["-", "-"]
        rows.append(row)
    if res.ideal:
        row = ["(kinematic model only, no dynamics)"]
        for p in pairs:
            row += [_fmt(res.ideal[p]["ISE"]), _fmt(res.ideal[p]["ITSE"]), "-", "-", "-"]
        rows.append(row)
    lines = []
    if markdown:
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        lines += ["| " + " | ".join(r) + " |" for r in rows]
    else:
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        for r in [head, *rows]:
            lines.append(
                "  ".join(
                    c.rjust(w) if i else c.ljust(w)
                    for i, (c, w) in enumerate(zip(r, widths, strict=True))
                )
            )
    info = []
    for p, pp in res.paths.items():
        info.append(
            f"{p}: {len(pp.cells)} cells, {pp.cost_cells:.2f} cells long "
            f"({pp.cost_cells / max(straight_cells(res.gmap, pp), 1e-12):.2f} x the straight "
            f"{straight_cells(res.gmap, pp):.2f}), {len(pp.waypoints) - 2} corners, "
            f"{pp.reference.t[-1]:.1f} s, corner radius {pp.corner_radius:g} m, "
            f"robot start ({pp.start_pose[0]:g}, {pp.start_pose[1]:g})"
        )
    title = (
        f"Table 4 on map {res.gmap.name!r} ({res.backend} backend, disturbance {res.disturbance})"
    )
    note = f"Note: {CAVEAT}.\n{METRIC_NOTE}."
    if markdown:
        return "\n".join([*lines, "", *[f"- {i}" for i in info], "", note])
    return "\n".join([title, *lines, *info, note])


def plot_figures(res: Table4Result, outdir: str | Path, out: Outputs | None = None) -> list[str]:
    """Fig. 9-like figures: paths on the map, errors over time, velocities and torques."""
    from penps_sim.plotting import runs as figures

    written = []
    folder = Outputs.subfolder(outdir)
    for p, by in res.runs.items():
        tag = p.replace("->", "-") + ("" if res.disturbance == "none" else "_dist")
        written.append(
            figures.plot_map_runs(
                res.gmap, res.paths[p], by, folder / f"fig9_{res.gmap.name}_{tag}.png",
                title=f"{res.gmap.name}: {p}", out=out,
            )
        )  # fmt: skip
        written.append(
            figures.plot_run_signals(
                list(by.values()), folder / f"table4_{res.gmap.name}_{tag}_signals.png", out
            )
        )
    return written


@dataclass(frozen=True)
class Table4Config:
    """A map (file or shipped name), the inner controllers, and how the loop runs."""

    map: str = DEFAULT_MAP
    inners: tuple[str, ...] = DEFAULT_INNERS
    backend: str = "equations"
    speed: float = 0.5
    kinematic: str = "integrated"
    dt: float = 1e-3
    disturbance: str = "none"
    seed: int = 0


def run(config: Table4Config) -> Table4Result:
    """Table 4 on one map (ValueError for an unknown controller or a bad speed; MapError or
    PlanError for a bad map)."""
    known = inner_names()
    for name in config.inners:
        if name not in known:
            raise ValueError(f"unknown inner controller {name!r} (known: {', '.join(known)})")
    if not (config.speed > 0 and math.isfinite(config.speed)):
        raise ValueError(f"speed must be a positive number, got {config.speed}")
    return run_table4(
        config.map, config.inners, backend=config.backend, speed=config.speed,
        kinematic=config.kinematic, dt=config.dt, disturbance=config.disturbance,
        seed=config.seed,
    )  # fmt: skip


def _report_configs() -> list[Table4Config]:
    """Every shipped map, then the first one under scenario 32."""
    maps = shipped_maps()
    return [Table4Config(map=str(mp)) for mp in maps] + [
        Table4Config(map=str(maps[0]), disturbance="32")
    ]


def _options(p: argparse.ArgumentParser) -> None:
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


def _config(args: argparse.Namespace, config: type) -> Any:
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


EXPERIMENT = Experiment(
    "table4",
    "Table 4, Fig. 9: planned grid paths, full loop (Sec. 4.3)",
    Table4Config,
    run,
    report_configs=_report_configs,
    command="penps sim table4 --map NAME [--disturbance 32]",
    order=5,
    cli=Command(
        help="Table 4 / Fig. 9: track planned grid paths with PIDMC and the other controllers",
        description="Plan S->T and S1->T1 on a grid map with A*, track them with the full loop "
        "and print ISE/ITSE per path and controller next to the paper's Table 4.",
        options=_options,
        config=_config,
        plot_help="write Fig. 9-like PNGs into DIR (created if missing; its parent must exist)",
        json_figures=True,
    ),
)
