"""Table 1 of the paper: ISE of the three kinematic controllers, and Figs. 4 and 5.

The three controllers (classic (5), feed-forward (9), integrated (10)) track the scenarios
``circle``, ``circle-lateral`` and ``sine`` of docs/paper.md from the robot pose (0, 0, 0), on the
kinematic model (2) integrated by Euler at dt = 1 ms. ISE is the integral of
xe^2 + ye^2 + the^2 over [0, T) by rectangles. The paper's Table 1 has one "circular line"
column; which of the two circle scenarios it used is ambiguous, so its values are shown next to
both. The feed-forward column depends on eps (and dt), so the table prints the eps used.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from penps_sim import names
from penps_sim.cli.options import add_kinematic_options, kinematic_params
from penps_sim.control import kinematic as kc
from penps_sim.experiments.base import Command, Experiment, code_block
from penps_sim.loops.track import KinematicRun, run_kinematic
from penps_sim.outputs import Outputs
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


def plot_figures(
    runs: dict[str, dict[str, KinematicRun]], outdir: str | Path, out: Outputs | None = None
) -> list[str]:
    """Figs. 4 and 5 equivalents, one PNG per scenario in ``outdir``.

    Row 1: one panel per controller (reference dashed, robot solid); for ``sine`` row 2 zooms
    on where the robots join the reference, as the paper's Fig. 5 does; last: the error norms.
    """
    from penps_sim.plotting import plots

    Outputs.subfolder(outdir)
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
            panels.append(
                plots.XYPanel(
                    title, ref.x, ref.y, r.x[:k], r.y[:k], equal=not flat,
                    colour=names.colour(kind),
                )
            )  # fmt: skip
        if flat:
            zoom = _zoom_for(row)
            for kind, r in row.items():
                k = r.n_valid
                ref = r.reference
                panels.append(
                    plots.XYPanel(
                        f"zoom: {kind}", ref.x, ref.y, r.x[:k], r.y[:k], window=zoom,
                        colour=names.colour(kind),
                    )
                )  # fmt: skip
        norms = {
            kind: (r.t[: r.n_valid], np.sqrt(r.xe**2 + r.ye**2 + r.the**2)[: r.n_valid] + 1e-12)
            for kind, r in row.items()
        }
        panels.append(plots.SeriesPanel("|(xe, ye, the)|", "error norm", norms, logy=True))
        path = Path(outdir) / files.get(scen, f"table1_{scen}.png")
        title = f"{scen}: reference dashed, robot solid"
        written.append(plots.save_figure(path, panels, ncols=3, title=title, out=out))
    return written


@dataclass(frozen=True)
class Table1Config:
    """The sample time, the integrator and overrides of the laws' parameters by name (the
    same for the three controllers; :data:`penps_sim.control.kinematic.PARAM_NAMES`)."""

    dt: float = 1e-3
    method: str = "euler"
    kinematic_params: Mapping[str, float | str] = field(default_factory=dict)


@dataclass
class Table1Result:
    config: Table1Config
    runs: dict[str, dict[str, KinematicRun]]

    def text(self) -> str:
        return format_table(self.runs)

    def markdown(self) -> str:
        return code_block(self.text())

    def to_json(self) -> dict[str, dict[str, float | None]]:
        # a diverged run's inf is not JSON: null
        return {
            s: {k: (v if math.isfinite(v) else None) for k, v in row.items()}
            for s, row in ise_table(self.runs).items()
        }

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        return plot_figures(self.runs, folder, out)


def run(config: Table1Config) -> Table1Result:
    """Table 1: every kinematic controller on every scenario (ValueError for a bad
    parameter, sample time or integrator)."""
    if not (config.dt > 0.0 and math.isfinite(config.dt)):
        raise ValueError(f"dt must be a positive number, got {config.dt!r}")
    params = {kind: kc.params_from(kind, config.kinematic_params) for kind in CONTROLLERS}
    return Table1Result(config, run_table1(config.dt, config.method, params))


EXPERIMENT = Experiment(
    "table1",
    "Table 1, Figs. 4-5: kinematic controllers (Sec. 4.1)",
    Table1Config,
    run,
    order=1,
    cli=Command(
        help="the paper's Table 1: ISE of the three kinematic controllers (and Figs. 4, 5)",
        description="Run classic, feed-forward and integrated kinematic control on circle, "
        "circle-lateral and sine, and print ISE next to the paper's Table 1.",
        options=add_kinematic_options,
        config=lambda args, config: config(
            dt=args.dt, method=args.method, kinematic_params=kinematic_params(args)
        ),
        json_help="print {scenario: {controller: ISE}}",
        plot_help="write Fig. 4/5 PNGs into DIR (created if missing; its parent must exist)",
    ),
)
