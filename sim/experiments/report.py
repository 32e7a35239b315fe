"""Figures of closed-loop runs and ``penps sim all``: every experiment of the paper, one report.

Figures (PNG via headless matplotlib, GIF via pillow), imported lazily:

- :func:`plot_map_runs`: the map's obstacles, the A* cells, the reference and each robot's path;
- :func:`plot_run_signals`: position error and posture errors over time, commanded and actual
  velocities, wheel torques, for one or several runs;
- :func:`animate_run`: a GIF of the robot (a disk with a heading mark) driving along.

``penps sim all --plot DIR`` runs table1, table3, lugre and robust (each through its own
subcommand in-process, with ``--plot DIR/<name>``: their printed tables are the stable
interface, whatever their run functions are called), then table4 on every shipped map (with
and without disturbances), the full loop with every inner controller on both backends, the
loop benchmark and a small ``tune-study --quick`` (PIDMC, PID and Hebb PID tuned with one
budget); it collects tables and PNGs and writes ``DIR/report.md``. An
experiment whose module is not present is listed as skipped, with the reason.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from penps_sim import outputs
from penps_sim.loops import closed_loop as cl
from penps_sim.world.maps import GridMap, shipped_maps


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: str | Path) -> str:
    """Save a PNG with penps's marker; refuses a file penps did not write (penps_sim.outputs)."""
    out = Path(path)
    try:
        outputs.claim(out)
        fig.savefig(out, dpi=110, format="png", metadata={"Software": outputs.MARKER})
    finally:
        _plt().close(fig)
    return str(out)


def draw_map(ax: Any, gmap: GridMap) -> None:
    """Obstacle squares (grey) and the map's outer edge on ``ax``."""
    from matplotlib.patches import Rectangle

    x0, y0, x1, y1 = gmap.bounds()
    # One image for all obstacle cells (a patch per cell makes animations crawl).
    rgba = np.zeros((*gmap.occupied.shape, 4))
    rgba[gmap.occupied] = (0.45, 0.45, 0.45, 1.0)
    ax.imshow(rgba, origin="lower", extent=(x0, x1, y0, y1), interpolation="nearest", zorder=0)
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="k", lw=1.0))
    for name, (i, j) in gmap.marks.items():
        x, y = gmap.to_world(i, j)
        ax.annotate(name, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlim(x0 - 0.5, x1 + 0.5)
    ax.set_ylim(y0 - 0.5, y1 + 0.5)
    ax.set_aspect("equal")


def _every(n: int, most: int = 4000) -> slice:
    """A stride that keeps at most ``most`` points of ``n`` (plots of 60 000 samples are slow)."""
    return slice(None, None, max(1, n // most))


_COLOURS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:brown")


def plot_map_runs(
    gmap: GridMap,
    planned: Any,
    runs: dict[str, cl.LoopRun],
    path: str | Path,
    title: str = "",
) -> str:
    """Fig. 9-like: the map, the A* cells, the reference (dashed) and every robot's path."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    draw_map(ax, gmap)
    cells = np.array([gmap.to_world(i, j) for i, j in planned.cells])
    ax.plot(cells[:, 0], cells[:, 1], ".", color="0.6", ms=4, label="A* cells")
    ref = planned.reference
    ax.plot(ref.x, ref.y, "k--", lw=1.2, label="reference")
    for c, (name, run) in zip(_COLOURS, runs.items(), strict=False):
        sl = _every(run.n_valid)
        ax.plot(run.col("x")[sl], run.col("y")[sl], "-", color=c, lw=1.1,
                label=f"{name} (ISE {run.metrics.get('ISE', math.nan):.2f})")  # fmt: skip
    x0, y0, _ = planned.start_pose
    ax.plot([x0], [y0], "ko", ms=4)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def plot_run_signals(runs: Sequence[cl.LoopRun], path: str | Path) -> str:
    """Errors over time, commanded vs actual velocities, and wheel torques of ``runs``."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    ax = axes.flat
    for c, run in zip(_COLOURS, runs, strict=False):
        ref = run.reference
        n = run.n_valid
        sl = _every(n)
        t = run.t[sl]

        def col(name: str, run: cl.LoopRun = run, sl: slice = sl) -> np.ndarray:
            return run.col(name)[sl]

        pos = np.hypot(run.col("x") - ref.x[:n], run.col("y") - ref.y[:n])[sl]
        lab = run.inner
        ax[0].plot(t, pos, color=c, lw=1, label=lab)
        ax[1].plot(t, col("ye"), color=c, lw=1, label=f"{lab} ye")
        ax[1].plot(t, col("the"), color=c, lw=0.8, ls=":", label=f"{lab} the")
        ax[2].plot(t, col("v_c"), color=c, lw=0.8, ls="--", label=f"{lab} v_c")
        ax[2].plot(t, col("v"), color=c, lw=1, label=f"{lab} v")
        ax[3].plot(t, col("w_c"), color=c, lw=0.8, ls="--", label=f"{lab} w_c")
        ax[3].plot(t, col("w"), color=c, lw=1, label=f"{lab} w")
        ax[4].plot(t, col("tau_r"), color=c, lw=0.8, label=f"{lab} tau_r")
        ax[4].plot(t, col("tau_l"), color=c, lw=0.8, ls=":", label=f"{lab} tau_l")
        # The largest rim acceleration within each plotted stride, so no peak is hidden.
        rim = np.maximum(np.abs(run.col("a_r")), np.abs(run.col("a_l")))
        step = sl.step or 1
        peaks = np.maximum.reduceat(rim, np.arange(0, n, step)) if n else rim
        ax[5].plot(run.t[::step][: len(peaks)], peaks, color=c, lw=0.8, label=lab)
    titles = (
        ("position error", "|p - p_r| [m]"),
        ("posture errors", "ye [m], the [rad]"),
        ("linear velocity (dashed: commanded)", "v [m/s]"),
        ("angular velocity (dashed: commanded)", "w [rad/s]"),
        ("wheel torques", "tau [N m]"),
        ("largest wheel rim acceleration", "[m/s^2]"),
    )
    for a, (ti, yl) in zip(ax, titles, strict=True):
        a.set_title(ti, fontsize=9)
        a.set_ylabel(yl)
        a.set_xlabel("t [s]")
        a.grid(True, lw=0.3)
        a.legend(fontsize=6, loc="best")
    if runs:
        a_max = float(cl.dyn.TABLE2["a_max"])
        ax[5].axhline(a_max, color="k", lw=0.8, ls="--")
        fig.suptitle(f"{runs[0].reference.name}: {runs[0].kinematic} kinematic law", fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def plot_track(run: cl.LoopRun, path: str | Path, gmap: GridMap | None = None) -> str:
    """One ``track`` run: path on the plane (or map) beside its signals, one PNG."""
    plt = _plt()
    fig = plt.figure(figsize=(15, 6.5))
    gs = fig.add_gridspec(2, 4)
    axp = fig.add_subplot(gs[:, 0:2])
    if gmap is not None:
        draw_map(axp, gmap)
    ref = run.reference
    axp.plot(ref.x, ref.y, "r--", lw=1.2, label="reference")
    axp.plot(run.col("x"), run.col("y"), "b-", lw=1.0, label=f"robot ({run.inner})")
    axp.plot([run.initial_pose[0]], [run.initial_pose[1]], "bo", ms=4)
    if gmap is None:  # draw_map fixed the limits and the aspect already
        axp.set_aspect("equal", adjustable="datalim")
    axp.grid(True, lw=0.3)
    axp.legend(fontsize=8)
    axp.set_title(
        f"{ref.name}: {run.kinematic} + {run.inner} ({run.backend}), "
        f"ISE {run.metrics.get('ISE', math.nan):.3f}",
        fontsize=9,
    )
    n = run.n_valid
    sl = _every(n)
    t = run.t[sl]
    panels = [
        ("position error [m]", {"|p - p_r|": np.hypot(run.col("x") - ref.x[:n],
                                                      run.col("y") - ref.y[:n])}),
        ("velocities", {"v": run.col("v"), "v_c": run.col("v_c"), "w": run.col("w"),
                        "w_c": run.col("w_c")}),
        ("posture errors", {"xe": run.col("xe"), "ye": run.col("ye"), "the": run.col("the")}),
        ("torques [N m]", {"tau_r": run.col("tau_r"), "tau_l": run.col("tau_l")}),
    ]  # fmt: skip
    for idx, (ti, lines) in enumerate(panels):
        a = fig.add_subplot(gs[idx // 2, 2 + idx % 2])
        for lab, y in lines.items():
            a.plot(t, y[sl], "--" if lab.endswith("_c") else "-", lw=0.9, label=lab)
        a.set_title(ti, fontsize=9)
        a.set_xlabel("t [s]")
        a.grid(True, lw=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    return _save(fig, path)


def animate_run(
    run: cl.LoopRun,
    path: str | Path,
    gmap: GridMap | None = None,
    fps: int = 15,
    max_frames: int = 120,
    robot_radius: float = 0.1,
) -> str:
    """A GIF of the robot (disk with heading line) following the reference; needs pillow."""
    plt = _plt()
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle

    ref = run.reference
    n = run.n_valid
    x, y, th = run.col("x"), run.col("y"), run.col("theta")
    frames = np.unique(np.linspace(0, n - 1, min(max_frames, n)).astype(int))
    fig, ax = plt.subplots(figsize=(5.5, 5.0))
    if gmap is not None:
        draw_map(ax, gmap)
    sl = _every(n, 1500)  # every frame redraws the lines: keep them light
    ax.plot(ref.x[sl], ref.y[sl], "r--", lw=1.0)
    xs, ys = x[sl], y[sl]
    stride = sl.step or 1
    pad = 3 * robot_radius
    if gmap is None:
        ax.set_xlim(min(x.min(), ref.x.min()) - pad, max(x.max(), ref.x.max()) + pad)
        ax.set_ylim(min(y.min(), ref.y.min()) - pad, max(y.max(), ref.y.max()) + pad)
        ax.set_aspect("equal")
    (trail,) = ax.plot([], [], "b-", lw=1.0)
    body = Circle((x[0], y[0]), robot_radius, fc="tab:blue", ec="k", alpha=0.7)
    ax.add_patch(body)
    (head,) = ax.plot([], [], "k-", lw=1.5)
    (target,) = ax.plot([], [], "r.", ms=8)
    label = ax.set_title("", fontsize=9)

    def draw(k: int) -> tuple[Any, ...]:
        m = k // stride + 1
        trail.set_data(np.append(xs[:m], x[k]), np.append(ys[:m], y[k]))
        body.center = (x[k], y[k])
        head.set_data([x[k], x[k] + robot_radius * math.cos(th[k])],
                      [y[k], y[k] + robot_radius * math.sin(th[k])])  # fmt: skip
        target.set_data([ref.x[k]], [ref.y[k]])
        label.set_text(f"{ref.name} / {run.inner}: t = {ref.t[k]:.2f} s")
        return trail, body, head, target, label

    class _MarkedWriter(PillowWriter):
        """PillowWriter whose GIF carries penps's marker as its comment."""

        def finish(self) -> None:
            frames = self._frames  # type: ignore[attr-defined]
            frames[0].save(
                self.outfile, save_all=True, append_images=frames[1:],
                duration=int(1000 / self.fps), loop=0, comment=outputs.MARKER.encode(),
            )  # fmt: skip

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    out = Path(path)
    try:
        outputs.claim(out)
        anim.save(str(out), writer=_MarkedWriter(fps=fps))
    finally:
        plt.close(fig)
    return str(out)


# --------------------------------------------------------------------------- sim all

#: The experiments of the paper, in the order of the paper, with what they reproduce.
EXPERIMENTS: tuple[tuple[str, str, str], ...] = (
    (
        "table1",
        "penps_sim.experiments.table1",
        "Table 1, Figs. 4-5: kinematic controllers (Sec. 4.1)",
    ),
    (
        "table3",
        "penps_sim.experiments.table3",
        "Table 3, Fig. 6: PID controllers on the delayed plant (Sec. 4.2)",
    ),
    ("lugre", "penps_sim.experiments.lugre", "Fig. 7: servo with LuGre friction (Sec. 4.2 (2))"),
    ("robust", "penps_sim.experiments.robust", "Fig. 8: PIDMC vs NNSMC under (32) (Sec. 4.2 (3))"),
    (
        "table4",
        "penps_sim.experiments.table4",
        "Table 4, Fig. 9: planned grid paths, full loop (Sec. 4.3)",
    ),
    ("loop", "penps_sim.loops.closed_loop", "The full loop of Fig. 2 with every inner controller"),
    ("bench", "penps_sim.bench.loop", "Speed of the full loop (bench-loop)"),
    (
        "tune-study",
        "penps_sim.experiments.tune_study",
        "Beyond the paper: PIDMC, PID and Hebb PID tuned alike, held out and in a campaign",
    ),
)
#: Extra arguments of an experiment's command in this report (a small tuning budget here; the
#: full study is `penps sim tune-study`).
EXTRA_ARGS: dict[str, tuple[str, ...]] = {"tune-study": ("--quick",)}
#: Inner controllers of the full-loop section.
LOOP_INNERS = ("pidmc", "pidmc-hand", "pid", "hebb", "nnsmc")


def _run_command(argv: list[str]) -> tuple[int, str, str]:
    from penps_sim.cli.main import main

    out = io.StringIO()
    err = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _loop_section(sub: Path, outdir: Path) -> list[str]:
    """Circle and figure-eight with every inner controller; MuJoCo beside the equations."""
    from penps_sim.robot.mujoco_backend import available, run_mujoco
    from penps_sim.world.trajectories import circle, figure_eight

    refs = [circle(10.0, 1e-3), figure_eight(T=20.0, dt=1e-3)]
    names = [n for n in LOOP_INNERS if n != "pidmc" or "pidmc-enps" in cl.inner_names()]
    rows = [
        "| trajectory | inner | backend | ISE (integral) | ITSE (integral) | final err [m] | "
        "max err [m] | "
        "max rim acc [m/s^2] | real-time factor |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    keep: list[cl.LoopRun] = []
    for ref in refs:
        for inner in names:
            cl.warm_up(inner)
            runs = [cl.run_loop(ref, inner)]
            if inner == "pidmc-hand" and available():
                runs.append(run_mujoco(ref, inner))
            for run in runs:
                m = run.metrics
                rows.append(
                    f"| {ref.name} | {inner} | {run.backend} | {m['ISE']:.4f} | "
                    f"{m['ITSE']:.4f} | {m['final_position_error']:.4f} | "
                    f"{m['max_position_error']:.3f} | {m['max_wheel_acceleration']:.2f} | "
                    f"{run.real_time_factor:.0f} |"
                )
            if ref.name == "figure-eight":
                keep.extend(runs)
    outputs.subfolder(sub)
    figs = [plot_run_signals(keep, sub / "loop_figure_eight_signals.png")]
    pidmc = next((r for r in keep if r.backend == "equations"), None)
    if pidmc is not None:
        figs.append(plot_track(pidmc, sub / "loop_figure_eight_track.png"))
        figs.append(animate_run(pidmc, sub / "loop_figure_eight.gif", max_frames=80))
    out = [
        "Integrated kinematic law (10), Table 2 robot, dt = 1 ms, robot at rest at the "
        "reference's start pose (docs/paper.md scenarios). Inner-loop shaping: "
        "`penps_sim.loops.closed_loop.DEFAULT_SHAPING`. ISE and ITSE are integrals over [0, T) of "
        "xe^2 + ye^2 + the^2 (times t for ITSE), the sum over samples times dt. `pidmc` is "
        "the compiled membrane model "
        "(`models/pidmc.penps`), `pidmc-hand` the hand-written numba PIDMC (bit-identical "
        "runs); MuJoCo runs the same jitted controller on a physics model of the robot.",
        "",
        *rows,
        "",
        "Command: `penps sim track --trajectory NAME --inner NAME [--backend mujoco] --json`",
        "",
    ]
    for f in figs:
        rel = Path(f).relative_to(outdir).as_posix()
        out += [f"![{Path(f).stem}]({rel})", ""]
    return out


def run_all(outdir: str | Path, only: Sequence[str] | None = None) -> str:
    """Run every experiment, write ``outdir/report.md`` with tables and figures; returns it.

    ``outdir`` is created if missing. An existing ``report.md`` (or figure) that penps did not
    write is refused with :class:`penps_sim.outputs.OutputError` before anything runs, unless
    overwriting is allowed (:func:`penps_sim.outputs.allow_overwrite`, ``--force``).
    """
    outdir = outputs.subfolder(outdir)
    report = outputs.claim_report(outdir / "report.md")
    force = ["--force"] if outputs.overwrite_allowed() else []
    sections = [
        outputs.REPORT_MARKER,
        "# penps: the paper's experiments",
        "",
        "Reproduction of *Design and implementation of membrane controllers for trajectory "
        "tracking of nonholonomic wheeled mobile robots* (ICAE 23(1), 2016) with penps. "
        "Each section is one `penps sim` command; its printed output is quoted, its figures "
        "follow. Where our numbers differ from the paper's, the printed tables say so.",
        "",
    ]
    for name, module, what in EXPERIMENTS:
        if only and name not in only:
            continue
        sections += [f"## {name}: {what}", ""]
        try:
            importlib.import_module(module)
        except ImportError as exc:
            sections += [f"*Skipped: module `{module}` is not present ({exc}).*", ""]
            continue
        sub = outdir / name
        t0 = time.perf_counter()
        if name == "table4":  # ours: a real Markdown table, one run per shipped map
            from penps_sim.experiments import table4

            for mp in shipped_maps():
                res = table4.run_table4(mp)
                table4.plot_figures(res, sub)
                sections += [f"Map `{mp.stem}`:", "", table4.format_table(res, True), ""]
            res = table4.run_table4(shipped_maps()[0], disturbance="32")
            sections += [
                f"Map `{shipped_maps()[0].stem}` with the disturbances of "
                "`penps_sim.robot.dynamics` scenario 32 (I + 0.35 from 3 s, m + 1.25 for 6-9 s, "
                "a 0.05 N m torque pulse for 10-12 s, sensor noise 0.005 m/s and 0.01 rad/s):",
                "",
                table4.format_table(res, True),
                "",
                f"Command: `penps sim table4 --map NAME [--disturbance 32] --plot {sub}`",
                "",
            ]
        elif name == "loop":
            sections += _loop_section(sub, outdir)
        elif name == "bench":
            from penps_sim.bench import loop as bench_loop

            res_b = bench_loop.run_bench(seconds=20.0, repeat=2, mujoco_seconds=3.0)
            sections += ["Command: `penps sim bench-loop`", "", "```"]
            sections += [bench_loop.format_bench(res_b), "```", ""]
        else:
            extra = list(EXTRA_ARGS.get(name, ()))
            code, text, errs = _run_command([name, *extra, "--plot", str(sub), *force])
            wall = time.perf_counter() - t0
            shown = " ".join([name, *extra])
            sections += [f"Command: `penps sim {shown} --plot {sub}` ({wall:.1f} s)", ""]
            if code != 0:
                sections += [f"*Failed with exit code {code}:* `{errs.strip()}`", ""]
                continue
            text = "\n".join(ln for ln in text.splitlines() if not ln.startswith("wrote "))
            sections += ["```", text.rstrip(), "```", ""]
        if name == "loop":
            continue
        for png in sorted(sub.glob("*.png")):
            rel = png.relative_to(outdir)
            sections += [f"![{png.stem}]({rel.as_posix()})", ""]
    outputs.claim_report(report)  # again: the file may have appeared during the run
    report.write_text("\n".join(sections), encoding="utf-8")
    return str(report)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``all`` subcommand."""
    p = subparsers.add_parser(
        "all",
        help="run every experiment of the paper and write a Markdown report with figures",
        description="Run table1, table3, lugre, robust, table4, the full loop, its benchmark and "
        "a small tuning study, and write DIR/report.md.",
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
        "--only", action="append", default=None, choices=[e[0] for e in EXPERIMENTS],
        help="run only this experiment (repeatable)",
    )  # fmt: skip
    p.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    """Run the ``all`` subcommand."""
    from penps_sim.cli.main import CliError

    try:
        outputs.folder(args.plot)
        with outputs.allow_overwrite(args.force):
            path = run_all(args.plot, args.only)
    except outputs.OutputError as exc:
        raise CliError(str(exc)) from None
    print(f"wrote {path}")
    return 0
