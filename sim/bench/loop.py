"""``penps sim bench-loop``: the cost of the full closed loop per 1 ms sample.

It times :func:`penps_sim.loops.closed_loop.simulate` (compiled beforehand) over a long circle run
with each inner controller on both channels, best of ``--repeat`` runs, and prints the real-time
factor (simulated seconds per wall second; the target with PIDMC through the membrane model
is >= 1000) and nanoseconds per sample, with the recording of every sample on (the normal
runs) and off (only the loop), and the cost of one controller sample alone, measured exactly as
``penps sim bench`` measures it (:func:`penps_sim.bench.inner.time_kernel`: the same jitted host
loop and error sequence, best of 3 here, of ``--repeat`` there; only the controller's parameters
differ: the loop's :data:`penps_sim.control.registry.DEFAULT_INNER_PARAMS` here, the model's own
there). The MuJoCo backend's factor follows
when mujoco is installed.
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from penps_sim.cli import parse
from penps_sim.control.registry import make_inner
from penps_sim.experiments.base import Command, Experiment, code_block
from penps_sim.loops import closed_loop as cl
from penps_sim.outputs import Outputs
from penps_sim.world.trajectories import circle


def time_loop(inner: str, seconds: float, repeat: int, record: bool) -> dict[str, float]:
    """Best-of-``repeat`` timing of the equations loop with ``inner`` over ``seconds``."""
    ref = circle(seconds, 1e-3)
    iv = make_inner(inner)
    iw = make_inner(inner)
    cl.run_loop(circle(0.01, 1e-3), inner, inner_v=iv, inner_w=iw, record=record)  # compile
    best = math.inf
    steps = 0.0
    for _ in range(repeat):
        t0 = time.perf_counter()
        run = cl.run_loop(ref, inner, inner_v=iv, inner_w=iw, record=record)
        best = min(best, time.perf_counter() - t0)
        if record:
            steps = float(run.col("inner_steps").mean())
    n = ref.n
    out = {
        "real_time_factor": n * ref.dt / best,
        "ns_per_sample": best / n * 1e9,
        "samples": float(n),
    }
    if record:
        out["inner_steps_per_sample"] = steps
    return out


def time_sample(inner: str, n: int = 200_000) -> dict[str, float]:
    """Cost of one controller sample alone: :func:`penps_sim.bench.inner.time_kernel` (best of 3) on
    :func:`penps_sim.bench.inner.error_sequence`, the measurement of ``penps sim bench``."""
    from penps.kernel import Kernel
    from penps_sim.bench.inner import error_sequence, run_host_loop, time_kernel

    k = make_inner(inner)
    errors = error_sequence(n)
    ns = time_kernel(Kernel(k.sample, k.buf, k.ibuf), k.reset, errors, 3)
    k.reset()
    _, steps = run_host_loop(k.sample, k.buf, k.ibuf, errors)
    return {"ns_per_sample": ns, "steps_per_sample": steps / n}


def time_mujoco(inner: str, seconds: float) -> dict[str, float]:
    """The MuJoCo backend's real-time factor with ``inner`` (one run after a warm-up)."""
    from penps_sim.robot.mujoco_backend import run_mujoco

    run_mujoco(circle(0.05, 1e-3), inner)
    ref = circle(seconds, 1e-3)
    run = run_mujoco(ref, inner)
    return {
        "real_time_factor": run.real_time_factor,
        "ns_per_sample": run.wall_time / ref.n * 1e9,
        "samples": float(ref.n),
    }


def run_bench(
    seconds: float = 60.0, repeat: int = 3, mujoco_seconds: float = 5.0
) -> dict[str, Any]:
    """All figures: membrane-model PIDMC, hand-written PIDMC, MuJoCo."""
    res: dict[str, Any] = {"dt": 1e-3, "trajectory": f"circle {seconds:g} s"}
    # keyed by the controllers' names (penps_sim.names), as in every table and JSON
    res["loop"] = {
        name: {
            "record": time_loop(name, seconds, repeat, True),
            "no_record": time_loop(name, seconds, repeat, False),
        }
        for name in ("pidmc", "pidmc-hand")
    }
    res["sample_only"] = {name: time_sample(name) for name in ("pidmc", "pidmc-hand")}
    ns = {name: r["record"]["ns_per_sample"] for name, r in res["loop"].items()}
    res["model_over_hand"] = ns["pidmc"] / ns["pidmc-hand"]
    from penps_sim.robot.mujoco_backend import available

    if available() and mujoco_seconds > 0:
        res["mujoco"] = time_mujoco("pidmc", mujoco_seconds)
    else:
        res["mujoco"] = None
    return res


def format_bench(res: dict[str, Any]) -> str:
    """The figures as a small table."""
    lines = [
        f"full loop at dt = 1 ms on {res['trajectory']} (kinematic (10) + 2 inner + dynamics)",
        f"{'loop':34s} {'real-time factor':>17s} {'ns/sample':>10s}",
    ]
    loops = res.get("loop", {})
    rows = [
        ("PIDMC via membrane model", loops.get("pidmc", {}).get("record")),
        ("  (no recording)", loops.get("pidmc", {}).get("no_record")),
        ("PIDMC hand-written numba", loops.get("pidmc-hand", {}).get("record")),
        ("  (no recording)", loops.get("pidmc-hand", {}).get("no_record")),
        ("MuJoCo backend (Python stepping)", res.get("mujoco")),
    ]
    for label, r in rows:
        if r is None:
            lines.append(f"{label:34s} {'n/a':>17s}")
            continue
        lines.append(f"{label:34s} {r['real_time_factor']:17.1f} {r['ns_per_sample']:10.0f}")
    for name, r in res.get("sample_only", {}).items():
        label = "membrane model" if name == "pidmc" else "hand-written"
        lines.append(
            f"one {label} PIDMC sample alone: {r['ns_per_sample']:.0f} ns "
            f"({r['steps_per_sample']:.0f} step(s))"
        )
    if "model_over_hand" in res:
        lines.append(
            "full loop, membrane model / hand-written PIDMC (ns per loop sample, recording on): "
            f"{res['model_over_hand']:.2f}x"
        )
    only = res.get("sample_only", {})
    if "pidmc" in only and "pidmc-hand" in only:
        ratio = only["pidmc"]["ns_per_sample"] / only["pidmc-hand"]["ns_per_sample"]
        lines.append(f"one controller sample alone, membrane model / hand-written: {ratio:.2f}x")
    model = loops.get("pidmc", {}).get("record")
    if model:
        steps = model.get("inner_steps_per_sample", 0.0)
        lines.append(f"ENPS steps per sample (both controllers): {steps:.1f}")
    return "\n".join(lines)


@dataclass(frozen=True)
class BenchLoopConfig:
    """Simulated seconds per run, runs per figure (the best is kept), MuJoCo's run length
    (0: skip)."""

    seconds: float = 60.0
    repeat: int = 3
    mujoco_seconds: float = 5.0


@dataclass
class BenchLoopResult:
    config: BenchLoopConfig
    figures_: dict[str, Any]

    def text(self) -> str:
        return format_bench(self.figures_)

    def markdown(self) -> str:
        return code_block(self.text())

    def to_json(self) -> dict[str, Any]:
        return self.figures_

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        return []


def run(config: BenchLoopConfig) -> BenchLoopResult:
    """The loop's speed figures (ValueError for a non-positive duration or repeat count)."""
    if not (config.seconds > 0 and math.isfinite(config.seconds)) or config.repeat < 1:
        raise ValueError("seconds must be positive and repeat at least 1")
    return BenchLoopResult(config, run_bench(config.seconds, config.repeat, config.mujoco_seconds))


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=parse.positive, default=60.0, help="simulated seconds per run")
    p.add_argument("--repeat", type=parse.count, default=3, help="runs per figure (best is kept)")
    p.add_argument(
        "--mujoco-seconds", type=parse.non_negative, default=5.0,
        help="MuJoCo run length (0: skip)",
    )  # fmt: skip


EXPERIMENT = Experiment(
    "bench",
    "Speed of the full loop (bench-loop)",
    BenchLoopConfig,
    run,
    report_configs=lambda: [BenchLoopConfig(seconds=20.0, repeat=2, mujoco_seconds=3.0)],
    order=8,
    cli=Command(
        help="real-time factor and ns per 1 ms sample of the full loop (membrane PIDMC etc.)",
        description="Time the full closed loop (kinematic law (10), two inner controllers, the "
        "robot's dynamics) at dt = 1 ms on a circle: real-time factor and ns per sample with "
        "PIDMC through the compiled membrane model and hand-written, with and without "
        "recording; the cost of one controller sample alone (measured as `penps sim bench` "
        "does); and the MuJoCo backend's real-time factor when mujoco is installed.",
        options=_options,
        config=lambda args, config: config(
            seconds=args.seconds, repeat=args.repeat, mujoco_seconds=args.mujoco_seconds
        ),
        json_help="print the figures as JSON",
        plot_help=None,
        name="bench-loop",
    ),
)
