"""Table 3 of the paper: normal PID (``pid``), ref PID [5,48] (``hebb``) and PIDMC, Fig. 6.

The plant, disturbances and tests are docs/paper.md's: step r = 1 for 1000 samples with d1 (0.7 for
200 < k < 400) and d2 (0.57 at k = 700) on the measured output; sawtooth r(t) = t mod 1 for
3000 samples, no disturbance; ts = 1 ms. The error is e = r - measured output.
Metrics (penps_sim.loops.metrics): ISE and ITSE from the step test, IAE and ITAE from the
sawtooth, as the paper's magnitudes are, sums over samples with time weight t = k ts in
seconds; the integral forms (the sums times ts) are reported under ``*_integral`` keys.

Controllers: ``pid`` = the incremental PID with the fixed normalised weights w(0) = (0.34,
0.32, 0.33), K = 0.02 (PIDMC with learning and zones off); ``hebb`` = the Hebb single-neuron
PID (docs/paper.md constants); ``pidmc`` = the compiled membrane model ``models/pidmc.penps`` with
the paper's constants (zones on, emax = 2, M1 = 0.8, M2 = 0.2). ``--pidmc-param NAME=VALUE``
overrides a model parameter (e.g. ``zones=0``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from penps_sim import names
from penps_sim.control.inner import PIDMC, HebbPID, IncrementalPID, PIDMCEnps, failure_text
from penps_sim.experiments.base import Experiment, PidmcConfig, TableResult, pidmc_command
from penps_sim.loops import metrics
from penps_sim.outputs import Outputs
from penps_sim.robot.plants import run_delayed, step_disturbance

TS = 1e-3
N_STEP = 1000
N_SAW = 3000
CONTROLLERS: tuple[str, ...] = ("pid", "hebb", "pidmc")
LABELS = {name: names.label(name) for name in CONTROLLERS}
#: The paper's Table 3.
PAPER: dict[str, dict[str, float]] = {
    "pid": {"ISE": 37.78, "ITSE": 10.21, "IAE": 209.03, "ITAE": 315.57},
    "hebb": {"ISE": 29.90, "ITSE": 7.31, "IAE": 141.72, "ITAE": 247.80},
    "pidmc": {"ISE": 20.21, "ITSE": 5.10, "IAE": 95.47, "ITAE": 168.12},
}
METRICS = ("ISE", "ITSE", "IAE", "ITAE")


@dataclass
class Response:
    """One controller's run on one test: time, reference, measured output, control, error."""

    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    u: np.ndarray
    e: np.ndarray


def make_controller(name: str, pidmc_params: dict[str, float] | None = None):
    """A fresh controller object of :mod:`penps_sim.control.inner` for a Table 3 row."""
    if name == "pid":
        return IncrementalPID()
    if name == "hebb":
        return HebbPID()
    if name == "pidmc":
        return PIDMCEnps(engine="jit", **(pidmc_params or {}))
    raise ValueError(f"unknown Table 3 controller {name!r} (known: {', '.join(CONTROLLERS)})")


def run_test(ctl, test: str) -> Response:
    """Run one controller on the ``step`` or ``sawtooth`` test."""
    if test == "step":
        n = N_STEP
        r = np.ones(n)
        d = step_disturbance(n)
    elif test == "sawtooth":
        n = N_SAW
        r = np.mod(np.arange(n) * TS, 1.0)
        d = np.zeros(n)
    else:
        raise ValueError(f"unknown test {test!r} (step, sawtooth)")
    y, u, e = np.zeros(n), np.zeros(n), np.zeros(n)
    k = ctl.kernel
    failed = run_delayed(k.sample, k.buf, k.ibuf, r, d, y, u, e, np.ones(3))
    if failed:
        raise RuntimeError(
            f"the controller failed at sample {failed - 1} of the {test} test: {failure_text(ctl)}"
        )
    return Response(np.arange(n) * TS, r, y, u, e)


def table_metrics(step: Response, saw: Response) -> dict[str, float]:
    """The row of Table 3 (sums) plus the integral forms (``*_integral``)."""
    out = {
        "ISE": metrics.ise_sum(step.e, TS),
        "ITSE": metrics.itse_sum(step.e, TS),
        "IAE": metrics.iae_sum(saw.e, TS),
        "ITAE": metrics.itae_sum(saw.e, TS),
    }
    for key in METRICS:
        out[f"{key}_integral"] = TS * out[key]
    return out


def run_table3(
    pidmc_params: dict[str, float] | None = None,
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, Response]]]:
    """Every controller on both tests: ``({controller: metrics}, {controller: {test: run}})``."""
    table: dict[str, dict[str, float]] = {}
    runs: dict[str, dict[str, Response]] = {}
    for name in CONTROLLERS:
        step = run_test(make_controller(name, pidmc_params), "step")
        saw = run_test(make_controller(name, pidmc_params), "sawtooth")
        runs[name] = {"step": step, "sawtooth": saw}
        table[name] = table_metrics(step, saw)
    return table, runs


def handwritten_agrees(pidmc_params: dict[str, float] | None, runs: dict) -> bool:
    """Whether the hand-written PIDMC gives the membrane model's u(k) on both tests (1e-12)."""
    for test in ("step", "sawtooth"):
        hand = run_test(PIDMC(**(pidmc_params or {})), test)
        if not np.allclose(hand.u, runs["pidmc"][test].u, rtol=1e-12, atol=0.0):
            return False
    return True


def pidmc_variant(params: dict[str, float]) -> dict[str, float]:
    """Table 3's metrics of the membrane PIDMC with other parameters (e.g. zones off)."""
    step = run_test(PIDMCEnps(engine="jit", **params), "step")
    saw = run_test(PIDMCEnps(engine="jit", **params), "sawtooth")
    return table_metrics(step, saw)


def controller_params(pidmc_params: dict[str, float] | None = None) -> dict[str, dict[str, float]]:
    """The parameter values each Table 3 controller actually runs with (``--pidmc-param``
    overrides included), read back from the controllers themselves."""
    system = PIDMCEnps(engine="jit", **(pidmc_params or {})).system
    return {
        "pid": dict(IncrementalPID().params),
        "hebb": dict(HebbPID().params),
        "pidmc": {
            n: float(v) for n, v in zip(system.param_names, system.param_values, strict=True)
        },
    }


def _differences(params: dict[str, dict[str, float]] | None) -> list[str]:
    """The 'differences from the paper' paragraph with the parameter values in use."""
    if params is None:
        params = controller_params()
    pm, ref = params["pidmc"], params["hebb"]
    if pm["K"] == ref["K"]:
        k_text = f"K = {pm['K']:g}"
    else:
        k_text = f"K = {pm['K']:g} (PIDMC) and {ref['K']:g} (ref PID)"
    zones = "on" if pm["zones"] else "off"
    return [
        "Differences from the paper: the plant is not given there; ours is the classic delayed",
        "plant of docs/paper.md, so absolute values differ. PIDMC and the ref PID both normalise",
        f"their weights (29) with {k_text}, which bounds both loop gains by K, so on the step they",
        "end up close (the paper's ISE 20.21 may be out of reach). The zone thresholds",
        f"(emax, M1, M2) are not in the paper (ours: {pm['emax']:g}, {pm['M1']:g}, "
        f"{pm['M2']:g}; zones {zones}).",
    ]


def format_table(
    table: dict[str, dict[str, float]],
    agrees: bool | None = None,
    zones_off: dict[str, float] | None = None,
    params: dict[str, dict[str, float]] | None = None,
) -> str:
    """Ours beside the paper's, with the differences explained; ``params`` are the values
    the controllers ran with (:func:`controller_params`, the defaults when not given)."""
    lines = [
        "Table 3 (sums over samples, t = k ts in s; ISE/ITSE: step, IAE/ITAE: sawtooth)",
        f"{'controller':<16}" + "".join(f"{m:>18}" for m in METRICS),
        f"{'':<16}" + "".join(f"{'ours / paper':>18}" for _ in METRICS),
    ]
    for name in CONTROLLERS:
        row = table[name]
        cells = "".join(f"{row[m]:>9.2f} / {PAPER[name][m]:<6.2f}" for m in METRICS)
        lines.append(f"{LABELS[name]:<16}{cells}")
    if zones_off is not None:
        cells = "".join(f"{zones_off[m]:>9.2f}{'':9}" for m in METRICS)
        lines.append(f"{'PIDMC zones off':<16}{cells}(effect of the zones (30))")
    lines.append("integral forms (the sums times ts = 1 ms):")
    for name in CONTROLLERS:
        row = table[name]
        cells = "".join(f"{row[m + '_integral']:>18.5g}" for m in METRICS)
        lines.append(f"{LABELS[name]:<16}{cells}")
    if agrees is not None:
        lines.append(
            "PIDMC ran through the compiled membrane model; the hand-written numba PIDMC gives "
            + ("the same u(k) (1e-12)." if agrees else "DIFFERENT u(k): please report this.")
        )
    order_ours = sorted(CONTROLLERS, key=lambda n: table[n]["ISE"])
    lines += [
        *_differences(params),
        f"ISE ordering here: {' < '.join(LABELS[n] for n in order_ours)}"
        " (paper: PIDMC < Ref PID < Normal PID).",
    ]
    return "\n".join(lines)


def plot_figures(
    runs: dict[str, dict[str, Response]], outdir: str | Path, out: Outputs | None = None
) -> list[str]:
    """Fig. 6 (a) step (with a zoom at the k = 700 disturbance) and (b) sawtooth."""
    from penps_sim.plotting import plots

    written = []
    for test, fname, title in (
        ("step", "fig6a_step.png", "Fig. 6(a): step tracking with disturbances d1, d2"),
        ("sawtooth", "fig6b_sawtooth.png", "Fig. 6(b): sawtooth tracking"),
    ):
        first = runs[CONTROLLERS[0]][test]
        lines = {"ref r": (first.t, first.r)}
        lines.update({LABELS[n]: (runs[n][test].t, runs[n][test].y) for n in CONTROLLERS})
        panels: list[plots.SeriesPanel] = [plots.SeriesPanel(title, "output y", lines)]
        if test == "step":
            sl = slice(650, 850)
            zoom = {"ref r": (first.t[sl], first.r[sl])}
            zoom.update(
                {LABELS[n]: (runs[n][test].t[sl], runs[n][test].y[sl]) for n in CONTROLLERS}
            )
            panels.append(plots.SeriesPanel("zoom: k = 650..850 (d2 at k = 700)", "y", zoom))
        controls = {LABELS[n]: (runs[n][test].t, runs[n][test].u) for n in CONTROLLERS}
        panels.append(plots.SeriesPanel("control u", "u", controls))
        written.append(plots.save_figure(Path(outdir) / fname, panels, out=out))
    return written


def run(config: PidmcConfig) -> TableResult:
    """Table 3: every controller on both tests, whether the hand-written PIDMC agrees, and
    (unless zones are off already) PIDMC with the zones (30) off."""
    params = dict(config.pidmc_params)
    table, runs = run_table3(params)
    off = None if params.get("zones") == 0.0 else pidmc_variant({**params, "zones": 0.0})
    agrees = handwritten_agrees(params, runs)
    used = controller_params(params)
    return TableResult(
        table,
        runs,
        lambda: format_table(table, agrees, off, used),
        lambda folder, out: plot_figures(runs, folder, out),
    )


EXPERIMENT = Experiment(
    "table3",
    "Table 3, Fig. 6: PID controllers on the delayed plant (Sec. 4.2)",
    PidmcConfig,
    run,
    order=2,
    cli=pidmc_command(
        help="the paper's Table 3: normal PID, ref PID and PIDMC on the delayed plant (Fig. 6)",
        description="Step (with disturbances) and sawtooth tracking on the delayed plant of "
        "docs/paper.md; PIDMC runs through the compiled membrane model models/pidmc.penps.",
        param_help="override a parameter of the membrane model (repeatable), e.g. zones=0",
        json_help="print {controller: {ISE, ITSE, ...}}",
        plot_help="write Fig. 6 PNGs into DIR",
    ),
)
