"""``penps sim all``: every experiment of the paper, one Markdown report written from results.

:func:`run_all` iterates the registry of experiments (:data:`EXPERIMENTS`, the paper's
order): each runs its report configurations (:meth:`Experiment.configs_for_report`), and the
report gets, per experiment, the command that reproduces it with its wall time, every
result's own Markdown (:meth:`Result.markdown`) and the figures each result draws
(:meth:`Result.figures`) into ``DIR/<name>``. Nothing is parsed back from printed text. An
experiment whose module cannot be imported is listed as skipped, one that fails as failed,
each with the reason.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

from penps_sim.experiments.base import EXPERIMENTS, Experiment, load
from penps_sim.outputs import REPORT_MARKER, OutputError, Outputs

INTRO = (
    "Reproduction of *Design and implementation of membrane controllers for trajectory "
    "tracking of nonholonomic wheeled mobile robots* (ICAE 23(1), 2016) with penps. "
    "Each section is one experiment: the `penps sim` command that reproduces it, its tables "
    "and its figures. Where our numbers differ from the paper's, the tables say so."
)


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__


def section(exp: Experiment, sub: Path, outdir: Path, out: Outputs) -> list[str]:
    """One experiment's section (after its heading): command, results, figures."""
    t0 = time.perf_counter()
    results = [exp.run(config) for config in exp.configs_for_report()]
    wall = time.perf_counter() - t0
    out.subfolder(sub)
    figures = [f for r in results for f in r.figures(sub, out)]
    command = exp.command + (f" --plot {sub}" if figures else "")
    lines = [f"Command: `{command}` ({wall:.1f} s)", ""]
    for r in results:
        lines += [r.markdown(), ""]
    for f in figures:
        lines += [f"![{Path(f).stem}]({Path(f).relative_to(outdir).as_posix()})", ""]
    return lines


def run_all(
    outdir: str | Path,
    only: Sequence[str] | None = None,
    out: Outputs | None = None,
    progress: Callable[[str], object] | None = None,
) -> str:
    """Run every experiment, write ``outdir/report.md`` with tables and figures; returns it.

    ``outdir`` is created if missing. An existing ``report.md`` (or figure) that penps did not
    write is refused with :class:`penps_sim.outputs.OutputError` before anything runs, unless
    ``out.force``. ``progress`` is given one line as each experiment starts (the whole run
    takes a minute or more).
    """
    out = out or Outputs()
    folder = out.subfolder(outdir)
    report = out.claim_report(folder / "report.md")
    sections = [REPORT_MARKER, "# penps: the paper's experiments", "", INTRO, ""]
    chosen = [(n, m) for n, m in EXPERIMENTS if not only or n in only]
    started = time.perf_counter()
    for i, (name, module) in enumerate(chosen, 1):
        if progress is not None:
            progress(f"[{i}/{len(chosen)}] {name} ({time.perf_counter() - started:.0f} s so far)")
        try:
            exp = load(module)
        except ImportError as exc:
            sections += [f"## {name}", "", f"*Skipped: module `{module}` is not present "
                         f"({_one_line(exc)}).*", ""]  # fmt: skip
            continue
        sections += [f"## {name}: {exp.title}", ""]
        try:
            sections += section(exp, folder / name, folder, out)
        except OutputError:  # a file penps may not replace: stop, as the command would
            raise
        except (ValueError, RuntimeError, ArithmeticError) as exc:
            sections += [f"*Failed:* `{_one_line(exc)}`", ""]
    out.claim_report(report)  # again: the file may have appeared during the run
    return out.write_text(report, "\n".join(sections))
