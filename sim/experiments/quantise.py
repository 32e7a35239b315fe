"""``penps sim quantise``: how many bits the membrane PIDMC needs in the full robot loop.

The full loop of Fig. 2 (:func:`penps_sim.loops.closed_loop.run_loop`: integrated kinematic
law (10), the Table 2 robot, dt = 1 ms, the loop's default shaping) with the compiled membrane
model ``models/pidmc.penps`` on both channels, compiled in exact fixed point
(``number="fixed:W.F"``, docs/semantics.md "Fixed point"; the jit, so W <= 32) at each format,
on the circle (10 s), the figure-eight (its default 4 pi s) and the lane map's S -> T path
(63 s). Each run is compared with the same loop with the float membrane model (the loop's
``pidmc``) and with the hand-written law in doubles (``pidmc-hand``).

The model's overrides in fixed point: ``w_floor`` is the loop's 0.05 (as in float); ``big``
(the enzyme level, 1e300 in the model, which fits no format) is 1000 where ``8 big`` fits the
format (the largest value the model computes from it, in ``Pr_open``), else the largest power
of two with ``8 big`` in range (:func:`big_for`); each row says which. Its float runs keep the
model's 1e300: the enzymes only gate, so in doubles any level far beyond the data gives the
same run bit for bit (checked in the tests).

A run that stops on a runtime error of the model (an overflow, a division by zero, an input
that does not fit) is a row with that status, ``overflow at step k (v channel)``, where k is
the loop's sample (1 ms, counted from 0), never an exception; a format whose constants,
parameters or initial values do not fit is a row per trajectory with status ``error: ...``.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from penps import fixed
from penps.diagnostics import PenpsError
from penps.kernel import IB_ERROR_KIND, KIND_TEXT
from penps.progress import Progress
from penps_sim.cli import parse
from penps_sim.experiments.base import Command, Experiment, code_block
from penps_sim.loops import closed_loop as cl
from penps_sim.outputs import Outputs

#: The report's formats: W = 32 with F from 8 to 24 (every bit from 10 to 12, where the loop
#: crosses 1 % of float, then every 4), and W = 16 with F = 4, 8, 10, 11, 12 (12 is refused:
#: the model's constant 8 does not fit). Each new format costs one compilation of the model
#: (30 to 90 s on a loaded 2-core machine, then cached on disk), a run of the three paths
#: about 0.3 s.
DEFAULT_FORMATS: tuple[str, ...] = (
    "fixed:32.8", "fixed:32.10", "fixed:32.11", "fixed:32.12", "fixed:32.16", "fixed:32.20",
    "fixed:32.24", "fixed:16.4", "fixed:16.8", "fixed:16.10", "fixed:16.11", "fixed:16.12",
)  # fmt: skip
#: The formats of ``penps sim all``'s section: where the loop crosses 1 % of float (F = 11,
#: 12 at W = 32 and 16), one that loses the path (32.8) and one near exact (32.16). Each is
#: a cold compile of its own on a fresh install, so the report keeps to these five; the
#: command ``penps sim quantise`` runs :data:`DEFAULT_FORMATS`. The smallest format within
#: 1 % per path is the same from both sets.
REPORT_FORMATS: tuple[str, ...] = (
    "fixed:32.8", "fixed:32.11", "fixed:32.12", "fixed:32.16", "fixed:16.11",
)  # fmt: skip
TRAJECTORIES: tuple[str, ...] = ("circle", "figure-eight", "lane")
#: A format is "within tolerance" when its run is ok and |ISE - float ISE| <= TOLERANCE *
#: float ISE.
TOLERANCE = 0.01
#: The enzyme level where it fits (the fixed-point value the model was written for).
BIG = 1000.0
#: The weight floor of the loop (penps_sim.control.registry.DEFAULT_INNER_PARAMS).
W_FLOOR = 0.05


def big_for(fmt: fixed.Format) -> float:
    """``big`` for ``fmt``: :data:`BIG` if ``8 big`` fits, else the largest power of two
    whose eightfold fits (``Pr_open`` computes ``-8 Go`` with ``Go = -big``)."""
    top = fmt.value(fmt.hi)
    if 8.0 * BIG <= top:
        return BIG
    return 2.0 ** math.floor(math.log2(top / 8.0))


def parse_format(text: str) -> str:
    """An argparse type: ``fixed:W.F`` with ``W <= 32`` (what the jit runs)."""
    try:
        fmt = fixed.parse_number(text)
    except fixed.NumberError as exc:
        raise argparse.ArgumentTypeError(str(exc).replace("--number ", "")) from None
    if fmt is None:
        raise argparse.ArgumentTypeError("expected fixed:W.F (the float run is always made)")
    if fmt.width > 32:
        raise argparse.ArgumentTypeError(f"{text}: the jit runs W <= 32 only")
    return fmt.name


@dataclass(frozen=True)
class QuantiseConfig:
    """The formats (``fixed:W.F``, W <= 32), the trajectories (names of
    :func:`penps_sim.tuning.evaluation.reference_for`: a trajectory or a map) and inner-loop
    shaping overrides (:data:`penps_sim.loops.closed_loop.LOOP_NAMES`) for every run, the
    baselines included."""

    formats: tuple[str, ...] = REPORT_FORMATS
    trajectories: tuple[str, ...] = TRAJECTORIES
    shaping: tuple[tuple[str, float], ...] = ()


def _membrane(number: str, big: float) -> cl.InnerKernel:
    from penps_sim.control.inner import PIDMCEnps
    from penps_sim.control.registry import adapt

    return adapt("pidmc", PIDMCEnps.in_format(number, big=big, w_floor=W_FLOOR))


def _status(run: cl.LoopRun, iv: cl.InnerKernel, iw: cl.InnerKernel) -> tuple[str, str]:
    """``(status, detail)`` of a run: ``ok``, or what stopped it and where."""
    if run.ok:
        return "ok", ""
    for channel, ik in (("v", iv), ("w", iw)):
        system = ik.owner.system
        if system.failed:
            kind = KIND_TEXT.get(int(system.ibuf[IB_ERROR_KIND]), "runtime error")
            detail = " ".join((system.error_message() or "").split())
            return f"{kind} at step {run.n_valid} ({channel} channel)", detail
    return f"{run.status_text} at step {run.n_valid}", ""


def _relative(ratio: float) -> str:
    """ISE / float ISE as a change in percent, or as a factor from 10 times up."""
    return f"x{ratio:.3g}" if ratio >= 10.0 else f"{100 * (ratio - 1):+.2f}%"


@dataclass
class QuantiseResult:
    config: QuantiseConfig
    rows: list[dict[str, Any]]
    reference: dict[str, dict[str, float]] = field(default_factory=dict)

    def within(self, row: dict[str, Any]) -> bool:
        ise = row["ISE"]
        return (
            row["status"] == "ok"
            and ise is not None
            and abs(ise - row["float_ISE"]) <= TOLERANCE * row["float_ISE"]
        )

    def smallest(self) -> dict[str, str | None]:
        """Per trajectory, the smallest format (fewest W, then fewest F) within
        :data:`TOLERANCE` of float, or None."""
        out: dict[str, str | None] = {}
        for traj in self.config.trajectories:
            ok = [r for r in self.rows if r["trajectory"] == traj and self.within(r)]
            best = min(ok, key=lambda r: (r["W"], r["F"]), default=None)
            out[traj] = None if best is None else best["format"]
        return out

    def table(self) -> list[str]:
        lines = [
            f"{'format':<12}{'big':>6}{'trajectory':>14}{'ISE':>11}{'float ISE':>11}"
            f"{'hand ISE':>11}{'vs float':>12}  status"
        ]
        for r in self.rows:
            ise = "-" if r["ISE"] is None else f"{r['ISE']:.5g}"
            rel = "-" if r["ISE"] is None else _relative(r["ISE"] / r["float_ISE"])
            lines.append(
                f"{r['format']:<12}{r['big']:>6g}{r['trajectory']:>14}{ise:>11}"
                f"{r['float_ISE']:>11.5g}{r['hand_ISE']:>11.5g}{rel:>12}  {r['status']}"
            )
        return lines

    def summary(self) -> list[str]:
        lines = [f"Smallest format within {100 * TOLERANCE:g} % of the float ISE:"]
        for traj, fmt in self.smallest().items():
            lines.append(f"  {traj}: {fmt or 'none of those tried'}")
        return lines

    def text(self) -> str:
        return "\n".join([*self.table(), "", *self.summary()])

    def markdown(self) -> str:
        note = (
            "The full loop (integrated law (10), Table 2 robot, dt = 1 ms) with the membrane "
            'PIDMC compiled in fixed point (`number="fixed:W.F"`, the jit), against the float '
            "membrane model and the hand-written law in doubles. `big` is the enzyme level "
            "used (1000 where 8 big fits the format, else the largest power of two that "
            "does); `w_floor` is the loop's 0.05. A runtime error of the model is a status, "
            "at the loop's sample (1 ms) where it stopped."
        )
        return "\n".join([note, "", code_block(self.text())])

    def to_json(self) -> dict[str, Any]:
        return {
            "tolerance": TOLERANCE,
            "rows": self.rows,
            "smallest_within_tolerance": self.smallest(),
        }

    def figures(self, folder: Path, out: Outputs) -> list[str]:
        """One column per trajectory. Top: ISE against F, a line per W (runs that stopped
        marked x at the panel's top), the float model and the hand-written law as horizontal
        lines. Bottom: |ISE / float ISE - 1| in percent (log; an exact match at 1e-4 %),
        with the 1 % tolerance."""
        from penps_sim.plotting import plots

        trajs = [
            t for t in self.config.trajectories if any(r["trajectory"] == t for r in self.rows)
        ]
        if not trajs:
            return []
        plt = plots._pyplot()
        fig, axes = plt.subplots(2, len(trajs), figsize=(4.4 * len(trajs), 7.0), squeeze=False)
        for col, traj in enumerate(trajs):
            ax, rel_ax = axes[0][col], axes[1][col]
            rows = [r for r in self.rows if r["trajectory"] == traj]
            flt = rows[0]["float_ISE"]
            done = [r["ISE"] for r in rows if r["ISE"] is not None]
            top = max([*done, flt]) * 3.0
            for w in sorted({r["W"] for r in rows}, reverse=True):
                mine = sorted((r["F"], r["ISE"]) for r in rows if r["W"] == w)
                ok = [(f, i) for f, i in mine if i is not None]
                line = ax.plot([f for f, _ in ok], [i for _, i in ok], "o-", label=f"W = {w}")
                colour = line[0].get_color()
                rel = [max(100.0 * abs(i / flt - 1.0), 1e-4) for _, i in ok]
                rel_ax.plot([f for f, _ in ok], rel, "o-", color=colour, label=f"W = {w}")
                bad = [f for f, i in mine if i is None]
                if bad:
                    ax.plot(bad, [top] * len(bad), "x", color=colour, markersize=9,
                            label=f"W = {w}: stopped")  # fmt: skip
            ax.axhline(flt, color="k", linestyle="--", label="float PIDMC")
            ax.axhline(rows[0]["hand_ISE"], color="grey", linestyle=":", label="hand-written")
            rel_ax.axhline(100.0 * TOLERANCE, color="k", linestyle="--", label="1 %")
            ax.set_title(traj)
            ax.set_ylabel("ISE")
            rel_ax.set_ylabel("|ISE / float ISE - 1| [%]")
            for a in (ax, rel_ax):
                a.set_yscale("log")
                a.set_xlabel("F (fraction bits)")
                a.grid(True, alpha=0.3)
                a.legend(fontsize=7)
        fig.suptitle("Membrane PIDMC in fixed:W.F: ISE against F")
        fig.tight_layout()
        return [plots.save_png(fig, folder / "quantise_ise.png", out)]


def run(config: QuantiseConfig) -> QuantiseResult:
    """Every format on every trajectory (see the module docstring)."""
    from penps_sim.tuning.evaluation import reference_for

    shaping = dict(config.shaping)
    try:
        cl.loop_params("pidmc", **shaping)
    except ValueError as exc:
        raise ValueError(f"--loop-param: {exc}") from None
    refs = {name: reference_for(name)[:2] for name in config.trajectories}
    base: dict[str, dict[str, float]] = {}
    for name, (ref, start) in refs.items():
        base[name] = {
            inner: cl.run_loop(ref, inner=inner, initial_pose=start, shaping=shaping).metrics["ISE"]
            for inner in ("pidmc", "pidmc-hand")
        }
    rows: list[dict[str, Any]] = []
    # a cold format compiles the model (30 to 100 s): a line on stderr as formats finish
    progress = Progress(len(config.formats), "formats")
    try:
        for done, text in enumerate(config.formats):
            progress.update(done)
            fmt = fixed.parse_number(text)
            if fmt is None:
                raise ValueError(f"{text}: expected fixed:W.F")
            big = big_for(fmt)
            common = {"format": fmt.name, "W": fmt.width, "F": fmt.frac, "big": big}
            try:
                iv, iw = _membrane(fmt.name, big), _membrane(fmt.name, big)
            except (PenpsError, ValueError) as exc:
                why = " ".join(str(exc).split())
                for name in refs:
                    rows.append({
                        **common, "trajectory": name, "ISE": None,
                        "float_ISE": base[name]["pidmc"], "hand_ISE": base[name]["pidmc-hand"],
                        "status": f"error: {why}", "detail": why,
                    })  # fmt: skip
                continue
            for name, (ref, start) in refs.items():
                r = cl.run_loop(
                    ref, inner="pidmc", inner_v=iv, inner_w=iw, initial_pose=start, shaping=shaping
                )
                status, detail = _status(r, iv, iw)
                ise = r.metrics["ISE"] if r.ok and math.isfinite(r.metrics["ISE"]) else None
                rows.append({
                    **common, "trajectory": name, "ISE": ise, "float_ISE": base[name]["pidmc"],
                    "hand_ISE": base[name]["pidmc-hand"], "status": status, "detail": detail,
                })  # fmt: skip
    finally:
        progress.close()
    return QuantiseResult(config, rows, base)


def _options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--format", type=parse_format, action="append", default=None, metavar="fixed:W.F",
        help="a fixed-point format, W <= 32 (repeatable; default: "
        + ", ".join(DEFAULT_FORMATS) + ")",
    )  # fmt: skip
    p.add_argument(
        "--trajectory", action="append", default=None, metavar="NAME",
        help="a trajectory or map (repeatable; default: " + ", ".join(TRAJECTORIES) + ")",
    )  # fmt: skip
    p.add_argument(
        "--loop-param", type=parse.number_assignment, action="append", default=[],
        metavar="NAME=VALUE",
        help=f"override an inner-loop shaping parameter for every run ({', '.join(cl.LOOP_NAMES)})",
    )  # fmt: skip


def _config(args: argparse.Namespace, config: type) -> QuantiseConfig:
    formats: Sequence[str] = args.format or DEFAULT_FORMATS
    trajs: Sequence[str] = args.trajectory or TRAJECTORIES
    return QuantiseConfig(tuple(formats), tuple(trajs), tuple(args.loop_param))


EXPERIMENT = Experiment(
    "quantise",
    "How many bits PIDMC needs: the full loop with the membrane model in fixed point",
    QuantiseConfig,
    run,
    order=10,
    # the report runs REPORT_FORMATS; the subcommand alone runs DEFAULT_FORMATS
    command="penps sim quantise " + " ".join(f"--format {f}" for f in REPORT_FORMATS),
    cli=Command(
        help="the full loop with the membrane PIDMC in fixed point at several formats",
        description="Run the full robot loop with the membrane PIDMC compiled in fixed point "
        "(fixed:W.F) at each format on each trajectory; print ISE against the float model "
        "and the hand-written law, a status per run, and the smallest format within 1 % of "
        "float per trajectory.",
        options=_options,
        config=_config,
        json_help="print {rows: [{format, trajectory, ISE, float_ISE, hand_ISE, status, ...}]}",
        plot_help="write the plot of ISE against F (PNG) into DIR",
    ),
)
