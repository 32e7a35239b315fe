"""The full loop of Fig. 2 with every inner controller, on both backends (a report section).

Circle (10 s) and figure-eight (20 s) with the integrated kinematic law (10), the Table 2
robot, dt = 1 ms, the robot at rest at the reference's start pose; every inner controller on
both channels through :func:`penps_sim.loops.closed_loop.run_loop`, and the hand-written PIDMC
on the MuJoCo backend too when mujoco is installed. The figures show the figure-eight runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from penps_sim.experiments.base import Experiment
from penps_sim.loops import closed_loop as cl
from penps_sim.loops.closed_loop import run_loop
from penps_sim.outputs import Outputs
from penps_sim.world.trajectories import Reference, circle, figure_eight

#: The inner controllers of the section, in its order.
INNERS: tuple[str, ...] = ("pidmc", "pidmc-hand", "pid", "hebb", "nnsmc")

NOTE = (
    "Integrated kinematic law (10), Table 2 robot, dt = 1 ms, robot at rest at the "
    "reference's start pose (docs/paper.md scenarios). Inner-loop shaping: "
    "`penps_sim.loops.closed_loop.DEFAULT_SHAPING`. ISE and ITSE are integrals over [0, T) of "
    "xe^2 + ye^2 + the^2 (times t for ITSE), the sum over samples times dt. `pidmc` is "
    "the compiled membrane model (`models/pidmc.penps`), `pidmc-hand` the hand-written numba "
    "PIDMC (bit-identical runs); MuJoCo runs the same jitted controller on a physics model of "
    "the robot."
)


@dataclass(frozen=True)
class LoopConfig:
    """The inner controllers, and which of them also run on MuJoCo (when installed)."""

    inners: tuple[str, ...] = INNERS
    mujoco: tuple[str, ...] = ("pidmc-hand",)


@dataclass
class LoopResult:
    config: LoopConfig
    runs: list[cl.LoopRun]  # in the order of the table

    def rows(self) -> list[str]:
        rows = [
            "| trajectory | inner | backend | ISE (integral) | ITSE (integral) | final err [m] | "
            "max err [m] | max rim acc [m/s^2] | real-time factor |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for run in self.runs:
            m = run.metrics
            rows.append(
                f"| {run.reference.name} | {run.inner} | {run.backend} | {m['ISE']:.4f} | "
                f"{m['ITSE']:.4f} | {m['final_position_error']:.4f} | "
                f"{m['max_position_error']:.3f} | {m['max_wheel_acceleration']:.2f} | "
                f"{run.real_time_factor:.0f} |"
            )
        return rows

    def text(self) -> str:
        return "\n".join(self.rows())

    def markdown(self) -> str:
        return "\n".join([NOTE, "", *self.rows()])

    def to_json(self) -> list[dict[str, object]]:
        return [run.summary() for run in self.runs]

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        from penps_sim.plotting.runs import animate_run, plot_run_signals, plot_track

        keep = [r for r in self.runs if r.reference.name == "figure-eight"]
        if not keep:
            return []
        figs = [plot_run_signals(keep, folder / "loop_figure_eight_signals.png", out)]
        first = next((r for r in keep if r.backend == "equations"), None)
        if first is not None:
            figs.append(plot_track(first, folder / "loop_figure_eight_track.png", out=out))
            figs.append(
                animate_run(first, folder / "loop_figure_eight.gif", max_frames=80, out=out)
            )
        return figs


def references() -> list[Reference]:
    return [circle(10.0, 1e-3), figure_eight(T=20.0, dt=1e-3)]


def run(config: LoopConfig) -> LoopResult:
    """Every inner controller on both references (compiled first, so the timing is fair)."""
    from penps_sim.robot.mujoco_backend import available

    runs: list[cl.LoopRun] = []
    for ref in references():
        for inner in config.inners:
            cl.warm_up(inner)
            runs.append(run_loop(ref, inner=inner))
            if inner in config.mujoco and available():
                runs.append(run_loop(ref, inner=inner, backend="mujoco"))
    return LoopResult(config, runs)


EXPERIMENT = Experiment(
    "loop",
    "The full loop of Fig. 2 with every inner controller",
    LoopConfig,
    run,
    command="penps sim track --trajectory NAME --inner NAME [--backend mujoco] --json",
    order=6,
)
