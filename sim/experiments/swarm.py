"""A swarm of robots driven by the composed PIDMC swarm model (``penps sim swarm``).

N robots in a grid formation follow copies of one trajectory, each offset by ``spacing``
metres in the formation's grid (a translation keeps the reference's velocities exact), each
from its own start pose (``start_offset`` metres off its reference's start in direction
``2 pi r / N``, heading off by ``heading_offset sin(2 pi r / N)``). They run together in one
numba host loop (:func:`penps_sim.loops.swarm.run_swarm`) whose inner loops are the
instances of ``models/examples/robot_swarm.penps`` (2 N PIDMC copies): robot ``r``'s
velocity loops are ``v[r]`` and ``w[r]`` (learning rate ``zeta1 = 12 + 2 r``), one
kernel-contract call per sample for the whole swarm, on the engine ``auto`` chooses.

The result checks every robot against that robot alone: ``run_loop(reference_r,
inner="pidmc", inner_params={"zeta1": zeta1_r}, initial_pose=start_r)``, which runs the
single PIDMC model (engine jit); the recorded arrays must be equal bit for bit. It also
gives each robot's do-nothing baseline: the ISE of a robot that stays at its start pose.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from penps_sim.cli import parse
from penps_sim.control import kinematic as kc
from penps_sim.experiments.base import Command, Experiment
from penps_sim.loops import closed_loop as cl
from penps_sim.loops.closed_loop import run_loop
from penps_sim.loops.swarm import ENGINES, SwarmRun, run_swarm, zeta1
from penps_sim.outputs import Outputs
from penps_sim.robot.kinematics import posture_error
from penps_sim.world.trajectories import Reference, resolve

#: Most robots a run takes: each adds two PIDMC copies (58 programs) to the composed system.
MAX_ROBOTS = 64


@dataclass(frozen=True)
class SwarmConfig:
    """``robots`` robots on ``trajectory`` (a name or CSV file; ``T`` s, default the
    trajectory's own length) in a grid ``spacing`` m apart, starting ``start_offset`` m and up
    to ``heading_offset`` rad off their references, under the kinematic law ``kinematic``;
    the composed model on ``engine`` (auto, jit, array); ``check``: run each robot alone
    too and compare."""

    robots: int = 4
    trajectory: str = "figure-eight"
    T: float | None = None
    spacing: float = 5.0
    start_offset: float = 0.3
    heading_offset: float = 0.5
    kinematic: str = "integrated"
    engine: str = "auto"
    check: bool = True


def formation(config: SwarmConfig) -> tuple[list[Reference], list[tuple[float, float, float]]]:
    """Every robot's reference and start pose (module docstring)."""
    if not 1 <= config.robots <= MAX_ROBOTS:
        raise ValueError(f"robots must be 1..{MAX_ROBOTS}, got {config.robots}")
    for name in ("spacing", "start_offset", "heading_offset"):
        value = getattr(config, name)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"{name} must be a number >= 0, got {value!r}")
    base = resolve(config.trajectory, T=config.T)
    cols = math.ceil(math.sqrt(config.robots))
    refs, starts = [], []
    for r in range(config.robots):
        dx, dy = config.spacing * (r % cols), config.spacing * (r // cols)
        ref = dataclasses.replace(base, x=base.x + dx, y=base.y + dy, name=f"{base.name}+{r}")
        phi = 2.0 * math.pi * r / config.robots
        starts.append(
            (
                float(ref.x[0]) + config.start_offset * math.cos(phi),
                float(ref.y[0]) + config.start_offset * math.sin(phi),
                float(ref.theta[0]) + config.heading_offset * math.sin(phi),
            )
        )
        refs.append(ref)
    return refs, starts


def still_ise(ref: Reference, pose: tuple[float, float, float]) -> float:
    """The ISE of a robot that does nothing (stays at ``pose``): the do-nothing baseline."""
    total = 0.0
    for k in range(ref.n):
        xe, ye, the = posture_error(pose[0], pose[1], pose[2], ref.x[k], ref.y[k], ref.theta[k])
        total += xe * xe + ye * ye + the * the
    return total * ref.dt


@dataclass
class SwarmResult:
    config: SwarmConfig
    swarm: SwarmRun
    alone: list[cl.LoopRun] | None  # each robot run alone (None: not checked)
    baseline: list[float]  # the do-nothing ISE per robot
    alone_wall: float

    @property
    def runs(self) -> list[cl.LoopRun]:
        return self.swarm.runs

    def equal(self, r: int) -> bool | None:
        """Robot ``r``'s swarm run equals its run alone, bit for bit (None: not checked)."""
        if self.alone is None:
            return None
        a, s = self.alone[r], self.runs[r]
        return a.n_valid == s.n_valid and a.status == s.status and np.array_equal(a.data, s.data)

    def max_difference(self, r: int) -> float:
        if self.alone is None:
            return math.nan
        a, s = self.alone[r], self.runs[r]
        n = min(a.n_valid, s.n_valid)
        return float(np.max(np.abs(a.data[:n] - s.data[:n]))) if n else math.nan

    def _equal_text(self, r: int) -> str:
        eq = self.equal(r)
        if eq is None:
            return "not checked"
        return "bit for bit" if eq else f"NO (max difference {self.max_difference(r):.3g})"

    def header(self) -> list[str]:
        s = self.swarm
        ref = self.runs[0].reference
        seconds = ref.n * ref.dt
        factor = seconds / s.wall_time if s.wall_time > 0 else math.inf
        lines = [
            f"{len(self.runs)} robots on {self.config.trajectory} ({seconds:g} s), "
            f"{self.config.kinematic} kinematic law; inner loops: instances v[r], w[r] of "
            f"models/examples/robot_swarm.penps (N = {len(self.runs)}, {s.programs} "
            f"programs), engine {s.engine} ({s.engine_reason})",
            f"swarm: {s.status_text}, {s.wall_time:.3f} s of wall time, real-time factor "
            f"{factor:.1f} ({factor * len(self.runs):.0f} robot-seconds per second)",
        ]
        if self.alone is not None:
            same = sum(bool(self.equal(r)) for r in range(len(self.runs)))
            lines.append(
                f"alone: {same} of {len(self.runs)} robots equal their single-PIDMC run bit for "
                f"bit ({self.alone_wall:.3f} s for the {len(self.runs)} single runs)"
            )
        return lines

    def rows(self) -> list[str]:
        rows = [
            "| robot | zeta1 | start (x, y, theta) | ISE | ISE doing nothing | final err [m] | "
            "max err [m] | alone |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r, run in enumerate(self.runs):
            m = run.metrics
            x, y, th = run.initial_pose
            rows.append(
                f"| {r} | {zeta1(r):g} | ({x:.2f}, {y:.2f}, {th:.2f}) | {m['ISE']:.4f} | "
                f"{self.baseline[r]:.2f} | {m['final_position_error']:.4f} | "
                f"{m['max_position_error']:.3f} | {self._equal_text(r)} |"
            )
        return rows

    def text(self) -> str:
        return "\n".join([*self.header(), "", *self.rows()])

    def markdown(self) -> str:
        return "\n".join([*(f"{line}." for line in self.header()), "", *self.rows()])

    def to_json(self) -> dict[str, Any]:
        s = self.swarm
        return {
            "engine": s.engine,
            "engine_reason": s.engine_reason,
            "programs": s.programs,
            "status": s.status_text,
            "wall_time_s": s.wall_time,
            "robots": [
                {
                    "robot": r,
                    "zeta1": zeta1(r),
                    **run.summary(),
                    "ISE_doing_nothing": self.baseline[r],
                    "equal_alone": self.equal(r),
                }
                for r, run in enumerate(self.runs)
            ],
        }

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        from penps_sim.plotting.runs import plot_swarm

        title = (
            f"{len(self.runs)} robots, inner loops: the composed PIDMC swarm "
            f"(engine {self.swarm.engine})"
        )
        return [plot_swarm(self.runs, folder / "swarm_paths.png", title, out)]


def run(config: SwarmConfig) -> SwarmResult:
    """The swarm run, each robot alone (``config.check``), and the do-nothing baselines."""
    if config.engine not in ENGINES:
        raise ValueError(f"unknown engine {config.engine!r} (choose from {', '.join(ENGINES)})")
    refs, starts = formation(config)
    swarm = run_swarm(refs, starts, kinematic=config.kinematic, engine=config.engine)
    alone = None
    t0 = time.perf_counter()
    if config.check:
        alone = [
            run_loop(
                ref,
                kinematic=config.kinematic,
                inner="pidmc",
                inner_params={"zeta1": zeta1(r)},
                initial_pose=start,
            )  # fmt: skip
            for r, (ref, start) in enumerate(zip(refs, starts, strict=True))
        ]
    wall = time.perf_counter() - t0
    baseline = [still_ise(ref, start) for ref, start in zip(refs, starts, strict=True)]
    return SwarmResult(config, swarm, alone, baseline, wall)


def _options(p: argparse.ArgumentParser) -> None:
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


def _config(args: argparse.Namespace, config: type) -> Any:
    return config(
        robots=args.robots, trajectory=args.trajectory, T=args.T, spacing=args.spacing,
        start_offset=args.start_offset, kinematic=args.kinematic, engine=args.engine,
        check=not args.no_check,
    )  # fmt: skip


EXPERIMENT = Experiment(
    "swarm",
    "A swarm of robots, its inner loops one composed PIDMC model (robot_swarm.penps)",
    SwarmConfig,
    run,
    order=7,
    cli=Command(
        help="N robots in one loop, their inner loops the composed PIDMC swarm model",
        description="Run N robots together in one numba loop, each on its own offset copy of "
        "a trajectory from its own start pose, their velocity loops the instances of "
        "models/examples/robot_swarm.penps (2 N PIDMC copies) through the kernel contract; "
        "check each robot against that robot alone with one PIDMC, bit for bit.",
        options=_options,
        config=_config,
        json_help="print the swarm and every robot's metrics as JSON",
        plot_help="write the paths PNG into DIR",
        json_figures=True,
    ),
)
