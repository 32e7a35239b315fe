"""Figures of closed-loop runs (PNG via headless matplotlib, GIF via pillow), drawn lazily.

- :func:`plot_map_runs`: the map's obstacles, the A* cells, the reference and each robot's path;
- :func:`plot_run_signals`: position error and posture errors over time, commanded and actual
  velocities, wheel torques, for one or several runs;
- :func:`plot_track`: one run's path beside its signals;
- :func:`animate_run`: a GIF of the robot (a disk with a heading mark) driving along;
- :func:`plot_swarm`: every robot's reference and path on one plane, and their position errors.

Every run is drawn in its controller's colour (:mod:`penps_sim.names`; a swarm's robots, which
share one controller, in the colours of matplotlib's cycle by robot), the reference dashed
black; files are written by the :class:`~penps_sim.outputs.Outputs` given (atomically).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from penps.progress import Progress
from penps_sim import names
from penps_sim.loops.closed_loop import LoopRun
from penps_sim.outputs import MARKER, Outputs
from penps_sim.plotting.plots import save_png
from penps_sim.robot.dynamics import TABLE2
from penps_sim.world.maps import GridMap

#: The most frames a GIF may have: each is drawn and encoded (tens of ms), so 1000 already
#: take a minute or more, and more would not look smoother at 15 frames per second.
MAX_FRAMES = 1000


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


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


def _colour(run: LoopRun, i: int) -> str:
    """A run's colour: its controller's, else one of a fixed cycle."""
    return names.colour(run.inner) or _CYCLE[i % len(_CYCLE)]


_CYCLE = ("tab:brown", "tab:pink", "tab:olive", "tab:gray")


def plot_map_runs(
    gmap: GridMap,
    planned: Any,
    runs: dict[str, LoopRun],
    path: str | Path,
    title: str = "",
    out: Outputs | None = None,
) -> str:
    """Fig. 9-like: the map, the A* cells, the reference (dashed) and every robot's path."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    draw_map(ax, gmap)
    cells = np.array([gmap.to_world(i, j) for i, j in planned.cells])
    ax.plot(cells[:, 0], cells[:, 1], ".", color="0.6", ms=4, label="A* cells")
    ref = planned.reference
    ax.plot(ref.x, ref.y, "k--", lw=1.2, label="reference")
    for i, (name, run) in enumerate(runs.items()):
        sl = _every(run.n_valid)
        ax.plot(run.col("x")[sl], run.col("y")[sl], "-", color=_colour(run, i), lw=1.1,
                label=f"{name} (ISE {run.metrics.get('ISE', math.nan):.2f})")  # fmt: skip
    x0, y0, _ = planned.start_pose
    ax.plot([x0], [y0], "ko", ms=4)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return save_png(fig, path, out)


def plot_run_signals(runs: Sequence[LoopRun], path: str | Path, out: Outputs | None = None) -> str:
    """Errors over time, commanded vs actual velocities, and wheel torques of ``runs``."""
    plt = _plt()
    fig, axes = plt.subplots(2, 3, figsize=(13, 6.5))
    ax = axes.flat
    for i, run in enumerate(runs):
        c = _colour(run, i)
        ref = run.reference
        n = run.n_valid
        sl = _every(n)
        t = run.t[sl]

        def col(name: str, run: LoopRun = run, sl: slice = sl) -> np.ndarray:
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
        a_max = float(TABLE2["a_max"])
        ax[5].axhline(a_max, color="k", lw=0.8, ls="--")
        fig.suptitle(f"{runs[0].reference.name}: {runs[0].kinematic} kinematic law", fontsize=10)
    fig.tight_layout()
    return save_png(fig, path, out)


def plot_track(
    run: LoopRun, path: str | Path, gmap: GridMap | None = None, out: Outputs | None = None
) -> str:
    """One ``track`` run: path on the plane (or map) beside its signals, one PNG."""
    plt = _plt()
    fig = plt.figure(figsize=(15, 6.5))
    gs = fig.add_gridspec(2, 4)
    axp = fig.add_subplot(gs[:, 0:2])
    if gmap is not None:
        draw_map(axp, gmap)
    ref = run.reference
    c = _colour(run, 0)
    axp.plot(ref.x, ref.y, "--", color=names.REFERENCE_COLOUR, lw=1.2, label="reference")
    axp.plot(run.col("x"), run.col("y"), "-", color=c, lw=1.0, label=f"robot ({run.inner})")
    axp.plot([run.initial_pose[0]], [run.initial_pose[1]], "o", color=c, ms=4)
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
    return save_png(fig, path, out)


def plot_swarm(
    runs: Sequence[LoopRun], path: str | Path, title: str = "", out: Outputs | None = None
) -> str:
    """A swarm run: every robot's reference (dashed) and path (robot ``r`` in colour ``Cr``,
    its start a dot, its end a cross) on one plane, and each robot's position error."""
    plt = _plt()
    fig, (axp, axe) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={"width_ratios": [3, 2]})
    for r, run in enumerate(runs):
        c = f"C{r % 10}"
        ref = run.reference
        n = run.n_valid
        sl = _every(n)
        axp.plot(ref.x[sl], ref.y[sl], "--", color=names.REFERENCE_COLOUR, lw=0.9,
                 label="references" if r == 0 else None)  # fmt: skip
        x, y = run.col("x"), run.col("y")
        axp.plot(x[sl], y[sl], "-", color=c, lw=1.1,
                 label=f"robot {r} (ISE {run.metrics.get('ISE', math.nan):.3f})")  # fmt: skip
        axp.plot([run.initial_pose[0]], [run.initial_pose[1]], "o", color=c, ms=4)
        if n:
            axp.plot([x[-1]], [y[-1]], "x", color=c, ms=6)
        pos = np.hypot(x - ref.x[:n], y - ref.y[:n])
        axe.plot(run.t[sl], pos[sl], color=c, lw=1, label=f"robot {r}")
    axp.set_aspect("equal", adjustable="datalim")
    axp.set_xlabel("x [m]")
    axp.set_ylabel("y [m]")
    axp.grid(True, lw=0.3)
    axp.legend(fontsize=7, loc="best")
    axp.set_title("paths (dot: start, cross: end) and references", fontsize=9)
    axe.set_yscale("log")
    axe.set_xlabel("t [s]")
    axe.set_ylabel("|p - p_r| [m]")
    axe.grid(True, lw=0.3)
    axe.legend(fontsize=7, loc="best")
    axe.set_title("position error", fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_png(fig, path, out)


def animate_run(
    run: LoopRun,
    path: str | Path,
    gmap: GridMap | None = None,
    fps: int = 15,
    max_frames: int = 120,
    robot_radius: float = 0.1,
    out: Outputs | None = None,
) -> str:
    """A GIF of the robot (disk with heading line) following the reference; needs pillow.
    ``max_frames`` is 2 to :data:`MAX_FRAMES` (ValueError otherwise); a long write shows
    its progress on stderr."""
    if not 2 <= max_frames <= MAX_FRAMES:
        raise ValueError(f"a GIF has 2 to {MAX_FRAMES} frames, not {max_frames}")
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
    ax.plot(ref.x[sl], ref.y[sl], "--", color=names.REFERENCE_COLOUR, lw=1.0)
    xs, ys = x[sl], y[sl]
    stride = sl.step or 1
    pad = 3 * robot_radius
    if gmap is None:
        ax.set_xlim(min(x.min(), ref.x.min()) - pad, max(x.max(), ref.x.max()) + pad)
        ax.set_ylim(min(y.min(), ref.y.min()) - pad, max(y.max(), ref.y.max()) + pad)
        ax.set_aspect("equal")
    c = _colour(run, 0)
    (trail,) = ax.plot([], [], "-", color=c, lw=1.0)
    body = Circle((x[0], y[0]), robot_radius, fc=c, ec="k", alpha=0.7)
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
            if not frames:  # interrupted before the first frame: nothing to write (matplotlib
                return  # calls finish on the way out, and the interrupt must pass through)
            frames[0].save(
                self.outfile, save_all=True, append_images=frames[1:],
                duration=int(1000 / self.fps), loop=0, comment=MARKER.encode(),
            )  # fmt: skip

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    progress = Progress(len(frames), "frames")

    def save(tmp: str) -> None:
        try:
            anim.save(
                tmp, writer=_MarkedWriter(fps=fps),
                progress_callback=lambda i, _n: progress.update(i + 1),
            )  # fmt: skip
        finally:
            progress.close()

    try:
        return (out or Outputs()).write(path, save)
    finally:
        plt.close(fig)
