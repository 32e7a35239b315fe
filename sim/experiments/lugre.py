"""Sec. 4.2 (2), Fig. 7: the servo with LuGre friction, conventional PID (25, 4, 7) vs PIDMC.

Plant: I theta_dd = u - F with the LuGre friction of docs/paper.md (penps_sim.robot.plants),
reference
theta_d = 0.05 sin(2 pi t), T = 3 s, ts = 1 ms, 10 RK4 sub-steps per sample.

The conventional PID is positional: u = 25 e + 4 integral(e) + 7 de/dt. PIDMC (the compiled
membrane model) starts from the same gains, as the paper says ("initial weights the same as
the conventional PID"): w(0) = (25, 4, 7), K = 25 + 4 + 7 = 36, and the host scales its
inputs to x = [ts e, de, dde/ts] so that K w_bar(0) . x is exactly the PID's increment. The
learning rates keep the paper's zeta_i K products (zeta_i' = zeta_i 0.02 / K), so the
adaptation speed per unit of gain is that of Sec. 4.2; zones are off (the paper gives no
thresholds for the servo). ``--pidmc-param`` overrides any of these.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from penps_sim import names
from penps_sim.control.inner import PIDMCEnps, PositionalPID, failure_text
from penps_sim.experiments.base import pidmc_command, table_experiment
from penps_sim.outputs import Outputs
from penps_sim.robot.plants import lugre_params, run_lugre

TS = 1e-3
T_END = 3.0
SUBSTEPS = 10
PID_GAINS = {"Kp": 25.0, "Ki": 4.0, "Kd": 7.0}
#: The rows of the table and the panels of Fig. 7: (controller, label).
ROWS = (
    ("positional", f"{names.label('positional')} (25, 4, 7)"),
    ("pidmc", f"{names.label('pidmc')} (membrane)"),
)


def pidmc_servo_params() -> dict[str, float]:
    """PIDMC's parameters for the servo (see the module docstring)."""
    k = sum(PID_GAINS.values())
    scale = 0.02 / k
    return {
        "K": k,
        "w1_0": PID_GAINS["Kp"],
        "w2_0": PID_GAINS["Ki"],
        "w3_0": PID_GAINS["Kd"],
        "zeta1": 12.0 * scale,
        "zeta2": 3.0 * scale,
        "zeta3": 6.0 * scale,
        "zones": 0.0,
    }


def run_servo(ctl, in_scale: np.ndarray) -> dict[str, np.ndarray]:
    """One controller on the servo: t, reference angle/speed, angle, speed, u, error."""
    n = int(round(T_END / TS))
    t = np.arange(n) * TS
    ref = 0.05 * np.sin(2.0 * np.pi * t)
    th, v, u = np.zeros(n), np.zeros(n), np.zeros(n)
    k = ctl.kernel
    failed = run_lugre(
        k.sample, k.buf, k.ibuf, ref, TS, SUBSTEPS, lugre_params(), in_scale, th, v, u
    )
    if failed:
        raise RuntimeError(f"the controller failed at sample {failed - 1}: {failure_text(ctl)}")
    ref_v = 0.05 * 2.0 * np.pi * np.cos(2.0 * np.pi * t)
    return {"t": t, "ref": ref, "ref_v": ref_v, "theta": th, "v": v, "u": u, "e": ref - th}


def run_lugre_test(
    pidmc_params: dict[str, float] | None = None,
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, np.ndarray]]]:
    """Both controllers: ``({name: {max_error, rms_error, ...}}, {name: signals})``."""
    params = {**pidmc_servo_params(), **(pidmc_params or {})}
    runs = {
        "positional": run_servo(PositionalPID(**PID_GAINS, ts=TS), np.ones(3)),
        "pidmc": run_servo(PIDMCEnps(engine="jit", **params), np.array([TS, 1.0, 1.0 / TS])),
    }
    table = {}
    for name, r in runs.items():
        e = r["e"]
        ev = r["ref_v"] - r["v"]
        table[name] = {
            "max_error": float(np.max(np.abs(e))),
            "rms_error": float(np.sqrt(np.mean(e * e))),
            "max_speed_error": float(np.max(np.abs(ev))),
            "rms_speed_error": float(np.sqrt(np.mean(ev * ev))),
        }
    return table, runs


def format_table(table: dict[str, dict[str, float]]) -> str:
    """The errors of both controllers, with what the paper shows."""
    lines = [
        "LuGre servo, theta_d = 0.05 sin(2 pi t), 3 s (angle error in rad, speed error in rad/s)",
        f"{'controller':<26}{'max |e|':>10}{'RMS e':>10}{'max |ev|':>10}{'RMS ev':>10}",
    ]
    for name, label in ROWS:
        r = table[name]
        lines.append(
            f"{label:<26}{r['max_error']:>10.4f}{r['rms_error']:>10.4f}"
            f"{r['max_speed_error']:>10.4f}{r['rms_speed_error']:>10.4f}"
        )
    ratio = table["pidmc"]["rms_error"] / table["positional"]["rms_error"]
    lines += [
        "Paper (Fig. 7, no numbers): PID shows dead zone and flat tops, PIDMC tracks closely.",
        f"Here PIDMC's RMS angle error is {ratio:.2f}x the PID's. With the default settings it",
        "stays close to the PID it starts from: the normalisation (29) keeps its total gain at K",
        "whatever the weights learn, and friction needs more gain, not another split of the",
        "same gain; with the learning off (zeta = 0) it equals the PID to rounding.",
    ]
    return "\n".join(lines)


def plot_figures(
    runs: dict[str, dict[str, np.ndarray]], outdir: str | Path, out: Outputs | None = None
) -> list[str]:
    """Fig. 7 (a) PID and (b) PIDMC: position and speed tracking."""
    from penps_sim.plotting import plots

    panels = []
    for (name, label), tag in zip(ROWS, ("(a)", "(b)"), strict=True):
        r = runs[name]
        label = f"{tag} {label}"
        panels.append(
            plots.SeriesPanel(
                f"{label}: position",
                "theta [rad]",
                {"ref theta_d": (r["t"], r["ref"]), names.label(name): (r["t"], r["theta"])},
            )
        )
        panels.append(
            plots.SeriesPanel(
                f"{label}: speed",
                "speed [rad/s]",
                {"ref speed": (r["t"], r["ref_v"]), names.label(name): (r["t"], r["v"])},
            )
        )
    path = Path(outdir) / "fig7_lugre.png"
    title = "Fig. 7: servo with LuGre friction"
    return [plots.save_figure(path, panels, ncols=2, title=title, out=out)]


#: Fig. 7: the positional PID and PIDMC on the LuGre servo.
EXPERIMENT = table_experiment(
    "lugre", "Fig. 7: servo with LuGre friction (Sec. 4.2 (2))", run_lugre_test, format_table,
    plot_figures, order=3,
    cli=pidmc_command(
        help="Fig. 7: servo with LuGre friction, conventional PID (25, 4, 7) vs PIDMC",
        description="Track 0.05 sin(2 pi t) on I theta_dd = u - F(LuGre) for 3 s with the "
        "positional PID (25, 4, 7) and with PIDMC (the compiled membrane model).",
        param_help="override a parameter of the membrane model (repeatable)",
        json_help="print {controller: {max_error, ...}}",
        plot_help="write the Fig. 7 PNG into DIR",
    ),
)  # fmt: skip
