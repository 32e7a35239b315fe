"""Sec. 4.2 (3), Fig. 8: velocity tracking of the robot under the variations (32), PIDMC vs NNSMC.

Both channels of (18)-(19) (linear v and angular w) track 0.5 cos(2 pi t) for 10 s at 1 ms,
with the inertia step I = 0.5 + 0.35 from t = 3 s and the mass swing m = 2 + 1.25 sin(2 pi t)
for 6 < t < 9 s (penps_sim.robot.plants). One controller per channel.

PIDMC (the compiled membrane model) per channel: the plant is an integrator with gain b
(b_v = 2/(m r) = 25, b_w = 2R/(I r) = 10 at the nominal m, I); the starting gains are a PI
placed at a double pole of 20 rad/s (Kp = 40/b, Ki = 400/b) plus a small Kd = 0.002 Kp, as
w(0) = (Kp, Ki, Kd), K = Kp + Ki + Kd, inputs [ts e, de, dde/ts] (as in
``penps_sim.experiments.lugre``), the paper's zeta_i K products, zones off, and the weight
floor 0: without it the sgn(u) gradient
turns a weight negative within a few samples and the loop diverges (docs/paper.md).
NNSMC per channel: :class:`penps_sim.control.inner.NNSMC` with b_hat = the nominal b and its
defaults.

Reported: RMS |error| of v and w (over the run, and after the first second), max |error|
after the first 0.5 s (both start from rest against a reference at 0.5), and the total
variation sum |u(k) - u(k-1)| of u1 and u2 (smoothness; chattering makes it large).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from penps_sim import names
from penps_sim.control.inner import NNSMC, PIDMCEnps, failure_text
from penps_sim.experiments.base import pidmc_command, table_experiment
from penps_sim.outputs import Outputs
from penps_sim.robot.plants import ROBOT, run_robot_velocity

TS = 1e-3
T_END = 10.0
POLE = 20.0  # rad/s, the double pole of the starting PI
CHANNEL_GAIN = {
    "v": 2.0 / (ROBOT["m"] * ROBOT["r"]),
    "w": 2.0 * ROBOT["R"] / (ROBOT["I"] * ROBOT["r"]),
}


def pidmc_channel_params(b: float) -> dict[str, float]:
    """PIDMC parameters for a channel with input gain ``b`` (see the module docstring)."""
    kp = 2.0 * POLE / b
    ki = POLE * POLE / b
    kd = 0.002 * kp
    k = kp + ki + kd
    scale = 0.02 / k
    return {
        "K": k,
        "w1_0": kp,
        "w2_0": ki,
        "w3_0": kd,
        "zeta1": 12.0 * scale,
        "zeta2": 3.0 * scale,
        "zeta3": 6.0 * scale,
        "zones": 0.0,
        "w_floor": 0.0,
    }


def run_pair(cv, cw, in_scale: np.ndarray, vary: bool = True) -> dict[str, np.ndarray]:
    """Both channels with controllers ``cv`` (linear) and ``cw`` (angular)."""
    n = int(round(T_END / TS))
    t = np.arange(n) * TS
    ref = 0.5 * np.cos(2.0 * np.pi * t)
    out = np.zeros((n, 6))
    geom = np.array([ROBOT["m"], ROBOT["I"], ROBOT["R"], ROBOT["r"]])
    kv, kw = cv.kernel, cw.kernel
    failed = run_robot_velocity(
        kv.sample, kv.buf, kv.ibuf, kw.sample, kw.buf, kw.ibuf, ref, ref, TS, geom, in_scale,
        vary, out,
    )  # fmt: skip
    if failed:
        which = [c for c in (cv, cw) if getattr(getattr(c, "system", c), "failed", False)]
        why = "; ".join(failure_text(c) for c in which) or "a non-finite control value"
        raise RuntimeError(f"a controller failed at sample {failed - 1}: {why}")
    return {
        "t": t,
        "ref": ref,
        "v": out[:, 0],
        "w": out[:, 1],
        "u1": out[:, 2],
        "u2": out[:, 3],
        "m": out[:, 4],
        "I": out[:, 5],
    }


def run_robust(
    pidmc_params: dict[str, float] | None = None,
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, np.ndarray]]]:
    """PIDMC and NNSMC: ``({name: metrics}, {name: signals})``."""
    extra = pidmc_params or {}
    runs = {
        "pidmc": run_pair(
            PIDMCEnps(engine="jit", **{**pidmc_channel_params(CHANNEL_GAIN["v"]), **extra}),
            PIDMCEnps(engine="jit", **{**pidmc_channel_params(CHANNEL_GAIN["w"]), **extra}),
            np.array([TS, 1.0, 1.0 / TS]),
        ),
        "nnsmc": run_pair(
            NNSMC(b_hat=CHANNEL_GAIN["v"], ts=TS),
            NNSMC(b_hat=CHANNEL_GAIN["w"], ts=TS),
            np.ones(3),
        ),
    }
    # The same PIDMC with its learning (27) off (zeta = 0): how much of the start-up
    # overshoot the learning causes. Measured here, never a fixed number in the text.
    frozen = {"zeta1": 0.0, "zeta2": 0.0, "zeta3": 0.0}
    no_learning = run_pair(
        PIDMCEnps(engine="jit", **{**pidmc_channel_params(CHANNEL_GAIN["v"]), **extra, **frozen}),
        PIDMCEnps(engine="jit", **{**pidmc_channel_params(CHANNEL_GAIN["w"]), **extra, **frozen}),
        np.array([TS, 1.0, 1.0 / TS]),
    )
    skip = int(round(0.5 / TS))
    startup = int(round(1.0 / TS))
    table = {}
    for name, r in runs.items():
        ev = r["ref"] - r["v"]
        ew = r["ref"] - r["w"]
        table[name] = {
            "rms_error_v": float(np.sqrt(np.mean(ev * ev))),
            "rms_error_w": float(np.sqrt(np.mean(ew * ew))),
            "rms_error_v_after_1s": float(np.sqrt(np.mean(ev[2 * skip :] ** 2))),
            "rms_error_w_after_1s": float(np.sqrt(np.mean(ew[2 * skip :] ** 2))),
            "max_error_v": float(np.max(np.abs(ev[skip:]))),
            "max_error_w": float(np.max(np.abs(ew[skip:]))),
            "tv_u1": float(np.sum(np.abs(np.diff(r["u1"])))),
            "tv_u2": float(np.sum(np.abs(np.diff(r["u2"])))),
            "peak_v_first_1s": float(np.max(r["v"][:startup])),
        }
    table["pidmc"]["peak_v_first_1s_no_learning"] = float(np.max(no_learning["v"][:startup]))
    return table, runs


def _overshoot_text(row: dict[str, float]) -> str:
    """PIDMC's measured start-up peak of v, with and without its learning (reference 0.5)."""
    peak = row["peak_v_first_1s"]
    frozen = row.get("peak_v_first_1s_no_learning")
    text = f"PIDMC's v peaks at {peak:.3g} in the first second (reference peak 0.5)"
    if frozen is None:
        return text + "."
    if peak > 1.05 * frozen:
        cause = "so the overshoot comes from its learning"
    else:
        cause = "so the learning adds no overshoot"
    return f"{text};\nwith its learning off (zeta = 0) it peaks at {frozen:.3g}, {cause}."


def format_table(table: dict[str, dict[str, float]]) -> str:
    """Both controllers' errors and smoothness, with the paper's qualitative claims."""
    cols = (
        "rms_error_v",
        "rms_error_w",
        "rms_error_v_after_1s",
        "rms_error_w_after_1s",
        "max_error_v",
        "max_error_w",
        "tv_u1",
        "tv_u2",
    )
    head = ("RMS ev", "RMS ew", "ev >1s", "ew >1s", "max|ev|", "max|ew|", "TV u1", "TV u2")
    lines = [
        "Velocity tracking 0.5 cos(2 pi t), 10 s, variations (32) (max after 0.5 s; TV = "
        "total variation of u)",
        f"{'controller':<18}" + "".join(f"{h:>10}" for h in head),
    ]
    for name, label in (
        ("pidmc", f"{names.label('pidmc')} (membrane)"),
        ("nnsmc", names.label("nnsmc")),
    ):
        lines.append(f"{label:<18}" + "".join(f"{table[name][c]:>10.4f}" for c in cols))
    smoother = "PIDMC" if table["pidmc"]["tv_u1"] < table["nnsmc"]["tv_u1"] else "NNSMC"
    key = "rms_error_v_after_1s"
    closer = "NNSMC" if table["nnsmc"][key] < table["pidmc"][key] else "PIDMC"
    lines += [
        "Paper (Fig. 8, no numbers): PIDMC has a slightly larger tracking error than NNSMC",
        "and a smoother control (no chattering).",
        f"Here: smaller RMS error on v after 1 s: {closer}; smoother u1: {smoother}.",
        _overshoot_text(table["pidmc"]),
        "The NNSMC design (penps_sim.control.inner.NNSMC) is ours; ref [21]'s gains are not",
        "given; neither controller is tuned to the paper.",
    ]
    return "\n".join(lines)


def plot_figures(
    runs: dict[str, dict[str, np.ndarray]], outdir: str | Path, out: Outputs | None = None
) -> list[str]:
    """Fig. 8: (a) tracking errors, (b) velocities, (c) control outputs, plus m and I."""
    from penps_sim.plotting import plots

    p, n = runs["pidmc"], runs["nnsmc"]
    t = p["t"]
    panels = [
        plots.SeriesPanel(
            "(a) tracking error",
            "error",
            {
                "PIDMC ev": (t, p["ref"] - p["v"]),
                "NNSMC ev": (t, n["ref"] - n["v"]),
                "PIDMC ew": (t, p["ref"] - p["w"]),
                "NNSMC ew": (t, n["ref"] - n["w"]),
            },
        ),
        plots.SeriesPanel(
            "(b) velocity tracking",
            "v [m/s], w [rad/s]",
            {"ref": (t, p["ref"]), "PIDMC v": (t, p["v"]), "NNSMC v": (t, n["v"])},
        ),
        plots.SeriesPanel(
            "(c) control outputs",
            "u",
            {
                "PIDMC u1": (t, p["u1"]),
                "NNSMC u1": (t, n["u1"]),
                "PIDMC u2": (t, p["u2"]),
                "NNSMC u2": (t, n["u2"]),
            },
        ),
        plots.SeriesPanel(
            "parameter variations (32)", "m [kg], I [kg m^2]", {"m": (t, p["m"]), "I": (t, p["I"])}
        ),
    ]
    path = Path(outdir) / "fig8_robust.png"
    return [plots.save_figure(path, panels, ncols=2, title="Fig. 8: PIDMC vs NNSMC", out=out)]


#: Fig. 8: PIDMC and NNSMC on both velocity channels under the variations (32).
EXPERIMENT = table_experiment(
    "robust", "Fig. 8: PIDMC vs NNSMC under (32) (Sec. 4.2 (3))", run_robust, format_table,
    plot_figures, order=4,
    cli=pidmc_command(
        help="Fig. 8: velocity tracking under the mass/inertia variations (32), PIDMC vs NNSMC",
        description="Track 0.5 cos(2 pi t) with both velocity channels of the robot under the "
        "variations (32), with PIDMC (the compiled membrane model) and NNSMC.",
        param_help="override a parameter of the membrane model on both channels (repeatable)",
        json_help="print {controller: {metric: value}}",
        plot_help="write the Fig. 8 PNG into DIR",
    ),
)  # fmt: skip
