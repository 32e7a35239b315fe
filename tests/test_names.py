"""One set of names and one colour per controller, everywhere (penps_sim.names)."""

from __future__ import annotations

import numpy as np

from penps_sim import names
from penps_sim.control.inner import INNER, PIDMC, PIDMCEnps


def test_every_controller_name_is_a_registry_name() -> None:
    from penps_sim.experiments import loop, lugre, table3, table4

    assert set(INNER) <= set(names.NAMES)
    used = {
        *table3.CONTROLLERS,
        *table4.DEFAULT_INNERS,
        *loop.INNERS,
        *(name for name, _ in lugre.ROWS),
    }
    assert used <= set(INNER), used - set(INNER)
    assert PIDMCEnps.NAME == "pidmc" and PIDMC.NAME == "pidmc-hand"
    assert INNER["pidmc"] is PIDMCEnps and INNER["pidmc-hand"] is PIDMC


def test_one_colour_per_controller_in_every_panel() -> None:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt
    from matplotlib.colors import to_hex

    from penps_sim.experiments.table3 import LABELS
    from penps_sim.plotting import plots

    t = np.arange(3.0)
    fig, (a1, a2) = plt.subplots(1, 2)
    try:
        lines = {label: (t, t) for label in LABELS.values()}
        plots._draw_series(a1, plots.SeriesPanel("output", "y", {"ref r": (t, t), **lines}))
        plots._draw_series(a2, plots.SeriesPanel("control u", "u", lines))
        colours = [{ln.get_label(): to_hex(ln.get_color()) for ln in a.lines} for a in (a1, a2)]
    finally:
        plt.close(fig)
    for label in LABELS.values():
        want = to_hex(str(names.colour(label)))
        assert colours[0][label] == colours[1][label] == want, label
    assert len(set(colours[1].values())) == len(LABELS)  # three controllers, three colours
    assert colours[0]["ref r"] == to_hex(names.REFERENCE_COLOUR)


def test_colour_of_a_legend_entry_is_its_controllers() -> None:
    assert names.colour("PIDMC u1") == names.colour("pidmc") == names.colour("PIDMC")
    assert names.colour("NNSMC ev") == names.colour("nnsmc")
    assert names.colour("PIDMC (hand-written)") == names.colour("pidmc-hand")
    assert names.colour("xe") is None
    assert names.label("hebb") == "Ref PID [5,48]" and names.label("unknown") == "unknown"
