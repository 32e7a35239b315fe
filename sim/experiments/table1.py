"""Table 1 of the paper: ISE of the three kinematic controllers, and Figs. 4 and 5.

The three controllers (classic (5), feed-forward (9), integrated (10)) track the scenarios
``circle``, ``circle-lateral`` and ``sine`` of docs/paper.md from the robot pose (0, 0, 0), on the
kinematic model (2) integrated by Euler at dt = 1 ms. ISE is the integral of
xe^2 + ye^2 + the^2 over [0, T) by rectangles. The paper's Table 1 has one "circular line"
column; which of the two circle scenarios it used is ambiguous, so its values are shown next to
both. The feed-forward column depends on eps (and dt), so the table prints the eps used.
"""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np
from penps_sim import outputs
from penps_sim.control import kinematic as kc
from penps_sim.loops.track import (
    KinematicRun,
    add_kinematic_arguments,
    params_from_args,
    run_kinematic,
)
from penps_sim.world.trajectories import Reference, by_name

#: The scenarios, in the order of the table (docs/paper.md definitions).
SCENARIOS: tuple[str, ...] = ("circle", "circle-lateral", "sine")
#: The controllers, in the order of the table.
CONTROLLERS: tuple[str, ...] = ("classic", "feedforward", "integrated")
#: The paper's Table 1 (ISE); "circular line" is shown for both circle scenarios.
PAPER_ISE: dict[str, dict[str, float]] = {
    "circular line": {"classic": 1.073, "feedforward": 0.708, "integrated": 0.441},
    "sine": {"classic": 12.734, "feedforward": 5.262, "integrated": 3.735},
}
_PAPER_COLUMN = {"circle": "circular line", "circle-lateral": "circular line", "sine": "sine"}


def run_table1(
    dt: float = 1e-3,
    method: str = "euler",
    params: dict[str, np.ndarray] | None = None,
    scenarios: tuple[str, ...] = SCENARIOS,
) -> dict[str, dict[str, KinematicRun]]:
    """Run every controller on every scenario; ``params`` maps a controller to its array."""
    out: dict[str, dict[str, KinematicRun]] = {}
    for name in scenarios:
        ref: Reference = by_name(name, dt=dt)
        out[name] = {}
        for kind in CONTROLLERS:
            p = None if params is None else params.get(kind)
            out[name][kind] = run_kinematic(ref, kind, p, method)
    return out


def ise_table(runs: dict[str, dict[str, KinematicRun]]) -> dict[str, dict[str, float]]:
    """``{scenario: {controller: ISE}}`` (the paper's ISE: the integral form)."""
    return {s: {k: r.ise for k, r in row.items()} for s, row in runs.items()}


def ordering_holds(row: dict[str, float]) -> bool:
    """Whether ISE(classic) > ISE(feedforward) > ISE(integrated), the paper's claim."""
    return row["classic"] > row["feedforward"] > row["integrated"]


def format_table(runs: dict[str, dict[str, KinematicRun]]) -> str:
    """The printed table: our ISE next to the paper's, with the settings that matter."""
    any_run = next(iter(next(iter(runs.values())).values()))
    p = next(iter(runs.values()))["feedforward"].params
    mode = {v: k for k, v in kc.SINGULAR_MODES.items()}[int(p[kc.SINGULAR])]
    lines = [
        "Table 1: ISE = integral of (xe^2 + ye^2 + the^2) dt over [0, T) (rectangle rule)",
        f"kinematic model (2), {any_run.method}, dt = {any_run.reference.dt:g} s, "
        "robot starts at (0, 0, 0)",
        f"law (9): eps = {p[kc.EPS]:g}, singular = {mode}, floor = {p[kc.FLOOR]:g}, "
        f"limits = {'analytic' if p[kc.LIMITS] else 'regularised'}",
        "",
        f"{'scenario':<16}{'T [s]':>6}  {'controller':<12}{'ISE (ours)':>12}"
        f"{'ISE (paper)':>13}  paper column",
    ]
    for scen, row in runs.items():
        col = _PAPER_COLUMN.get(scen)
        for kind, run in row.items():
            paper = PAPER_ISE[col][kind] if col else None
            ours = "diverged" if run.diverged else f"{run.ise:.4f}"
            lines.append(
                f"{scen:<16}{run.reference.duration:>6g}  {kind:<12}{ours:>12}"
                f"{(f'{paper:.3f}' if paper is not None else '-'):>13}  {col or '-'}"
            )
    table = ise_table(runs)
    verdicts = ", ".join(
        f"{s} {'yes' if ordering_holds(row) else 'no'}" for s, row in table.items()
    )
    lines += ["", f"ordering classic > feedforward > integrated: {verdicts}"]
    return "\n".join(lines)


def _zoom_for(runs: dict[str, KinematicRun]) -> tuple[float, float, float, float]:
    """A window on the reference where the robots join it (the paper zooms in Fig. 5)."""
    ends = []
    for r in runs.values():
        norm = np.sqrt(r.xe**2 + r.ye**2 + r.the**2)
        small = np.flatnonzero(norm[: r.n_valid] < 0.02)
        ends.append(int(small[0]) if small.size else r.n_valid - 1)
    ref = next(iter(runs.values())).reference
    k = max(ends) + 1
    x0, x1 = float(np.min(ref.x[:k])), float(np.max(ref.x[:k]))
    y0, y1 = float(np.min(ref.y[:k])), float(np.max(ref.y[:k]))
    pad = 0.15 * max(x1 - x0, y1 - y0, 0.5)
    return (x0 - pad, y0 - pad, x1 + pad, y1 + pad)


def plot_figures(runs: dict[str, dict[str, KinematicRun]], outdir: str) -> list[str]:
    """Figs. 4 and 5 equivalents, one PNG per scenario in ``outdir``.

    Row 1: one panel per controller (reference dashed, robot solid); for ``sine`` row 2 zooms
    on where the robots join the reference, as the paper's Fig. 5 does; last: the error norms.
    """
    from penps_sim.plotting import plots

    outputs.subfolder(outdir)
    files = {
        "circle": "fig4_circle.png",
        "circle-lateral": "fig4_circle_lateral.png",
        "sine": "fig5_sine.png",
    }
    written = []
    for scen, row in runs.items():
        flat = scen == "sine"  # 30 m long and 2 m high: equal scales would squash it
        panels: list[plots.XYPanel | plots.SeriesPanel] = []
        for kind, r in row.items():
            k = r.n_valid
            title = f"{scen}: {kind} (ISE {r.ise:.3f})"
            ref = r.reference
            panels.append(plots.XYPanel(title, ref.x, ref.y, r.x[:k], r.y[:k], equal=not flat))
        if flat:
            zoom = _zoom_for(row)
            for kind, r in row.items():
                k = r.n_valid
                ref = r.reference
                panels.append(
                    plots.XYPanel(f"zoom: {kind}", ref.x, ref.y, r.x[:k], r.y[:k], window=zoom)
                )
        norms = {
            kind: (r.t[: r.n_valid], np.sqrt(r.xe**2 + r.ye**2 + r.the**2)[: r.n_valid] + 1e-12)
            for kind, r in row.items()
        }
        panels.append(plots.SeriesPanel("|(xe, ye, the)|", "error norm", norms, logy=True))
        path = os.path.join(outdir, files.get(scen, f"table1_{scen}.png"))
        title = f"{scen}: reference dashed, robot solid"
        written.append(plots.save_figure(path, panels, ncols=3, title=title))
    return written


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``table1`` subcommand."""
    p = subparsers.add_parser(
        "table1",
        help="the paper's Table 1: ISE of the three kinematic controllers (and Figs. 4, 5)",
        description="Run classic, feed-forward and integrated kinematic control on circle, "
        "circle-lateral and sine, and print ISE next to the paper's Table 1.",
    )
    add_kinematic_arguments(p)
    outputs.add_folder_options(
        p,
        json_help="print {scenario: {controller: ISE}}",
        plot_help="write Fig. 4/5 PNGs into DIR (created if missing; its parent must exist)",
    )
    p.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    """Run the ``table1`` subcommand."""
    from penps_sim.cli.main import CliError

    try:
        params = {kind: params_from_args(kind, args) for kind in CONTROLLERS}
        if args.plot:
            outputs.folder(args.plot)
        runs = run_table1(args.dt, args.method, params)
    except ValueError as exc:  # bad parameter, sample time or output folder
        raise CliError(str(exc)) from None
    written = plot_figures(runs, args.plot) if args.plot else []
    if args.json:
        table = {
            s: {k: (v if math.isfinite(v) else None) for k, v in row.items()}
            for s, row in ise_table(runs).items()
        }  # a diverged run's inf is not JSON: null
        print(json.dumps(table, indent=2))
    else:
        print(format_table(runs))
        for path in written:
            print(f"wrote {path}")
    return 0
