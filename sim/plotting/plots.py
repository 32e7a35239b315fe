"""Headless figure helpers shared by the experiments (matplotlib with the Agg backend, PNG).

This module imports matplotlib only when a figure is drawn, so commands without ``--plot`` never
pay for it. A figure is a grid of panels: :class:`XYPanel` (a path in the plane, reference
dashed, robot solid), :class:`SeriesPanel` (signals over time) and :class:`BoxPanel`
(distributions side by side).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from penps_sim import names
from penps_sim.outputs import MARKER, Outputs


@dataclass
class XYPanel:
    """A path in the plane: the reference dashed, the robot solid, equal axes."""

    title: str
    ref_x: np.ndarray
    ref_y: np.ndarray
    x: np.ndarray
    y: np.ndarray
    ref_label: str = "reference"
    label: str = "robot"
    #: Optional (x0, y0, x1, y1) window to show instead of the whole path (a zoom).
    window: tuple[float, float, float, float] | None = None
    #: Equal scales on both axes (a long flat path reads better without).
    equal: bool = True
    #: The robot's colour: that of its controller (:func:`penps_sim.names.colour`).
    colour: str | None = None


@dataclass
class SeriesPanel:
    """Signals over time: ``lines`` maps a legend label to ``(t, values)``.

    Labels starting with ``ref`` are drawn dashed and black; a controller's name or label
    (:mod:`penps_sim.names`) gets its colour, the same in every panel and figure.
    """

    title: str
    ylabel: str
    lines: Mapping[str, tuple[np.ndarray, np.ndarray]]
    xlabel: str = "t [s]"
    logy: bool = False


@dataclass
class BoxPanel:
    """Distributions side by side: ``groups`` maps a label to its values (a box plot)."""

    title: str
    ylabel: str
    groups: Mapping[str, np.ndarray]
    logy: bool = False


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)  # headless: never needs a display
    import matplotlib.pyplot as plt

    return plt


def _draw_xy(ax: Any, p: XYPanel) -> None:
    c = p.colour or "tab:blue"
    ax.plot(p.ref_x, p.ref_y, "--", color=names.REFERENCE_COLOUR, lw=1.2, label=p.ref_label)
    ax.plot(p.x, p.y, "-", color=c, lw=1.0, label=p.label)
    if len(p.x):
        ax.plot([p.x[0]], [p.y[0]], "o", color=c, ms=3)
    if p.window is not None:
        x0, y0, x1, y1 = p.window
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    if p.equal:
        ax.set_aspect("equal", adjustable="box" if p.window is not None else "datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(p.title, fontsize=9)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=7, loc="best")


_STYLES = ("-", ":", "-.")


def _draw_series(ax: Any, p: SeriesPanel) -> None:
    used: dict[str, int] = {}  # a controller's second signal in a panel is dotted, ...
    for label, (t, y) in p.lines.items():
        if label.startswith("ref"):
            ax.plot(t, y, "--", color=names.REFERENCE_COLOUR, lw=1.0, label=label)
            continue
        c = names.colour(label)
        k = used.get(c, 0) if c is not None else 0
        if c is not None:
            used[c] = k + 1
        ax.plot(t, y, _STYLES[k % len(_STYLES)], color=c, lw=1.0, label=label)
    if p.logy:
        ax.set_yscale("log")
    ax.set_xlabel(p.xlabel)
    ax.set_ylabel(p.ylabel)
    ax.set_title(p.title, fontsize=9)
    ax.grid(True, lw=0.3)
    if p.lines:
        ax.legend(fontsize=7, loc="best")


def _draw_box(ax: Any, p: BoxPanel) -> None:
    labels = list(p.groups)
    data = [np.asarray(p.groups[k], dtype=float) for k in labels]
    ax.boxplot(data, whis=(5, 95), showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels)
    if p.logy:
        ax.set_yscale("log")
    ax.set_ylabel(p.ylabel)
    ax.set_title(p.title, fontsize=9)
    ax.grid(True, axis="y", lw=0.3)


def save_figure(
    path: str | os.PathLike[str],
    panels: Sequence[XYPanel | SeriesPanel | BoxPanel],
    ncols: int | None = None,
    title: str | None = None,
    panel_size: tuple[float, float] = (4.0, 3.6),
    out: Outputs | None = None,
) -> str:
    """Draw ``panels`` on a grid (``ncols`` per row, default all in one row) and save a PNG.

    The folder must exist (folder outputs create theirs first, :meth:`Outputs.subfolder`); an
    existing file penps did not write is refused unless ``out.force`` (:meth:`Outputs.claim`).
    The PNG carries penps's marker in its metadata. Returns the path written.
    """
    if not panels:
        raise ValueError("a figure needs at least one panel")
    plt = _pyplot()
    ncols = ncols or len(panels)
    nrows = (len(panels) + ncols - 1) // ncols
    fig, axes = plt.subplots(
        nrows, ncols, figsize=(panel_size[0] * ncols, panel_size[1] * nrows), squeeze=False
    )
    for i, ax in enumerate(axes.flat):
        if i >= len(panels):
            ax.set_visible(False)
            continue
        p = panels[i]
        if isinstance(p, XYPanel):
            _draw_xy(ax, p)
        elif isinstance(p, BoxPanel):
            _draw_box(ax, p)
        else:
            _draw_series(ax, p)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_png(fig, path, out)


def save_png(fig: Any, path: str | os.PathLike[str], out: Outputs | None = None) -> str:
    """Save (and close) a matplotlib figure as a PNG with penps's marker, atomically."""

    def write(tmp: str) -> None:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": MARKER})

    try:
        return (out or Outputs()).write(path, write)
    finally:
        _pyplot().close(fig)
