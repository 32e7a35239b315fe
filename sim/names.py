"""One set of names for the controllers: the command line, the registries, tables, figures, JSON.

Every controller has one short name (what ``--inner`` takes, the key of every table row and
JSON object), one label (what tables and figure legends print) and one colour (the same in
every panel of every figure). Experiments and plots look them up here instead of spelling
their own.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Name:
    name: str  # the short name: command line, registry, JSON keys
    label: str  # tables and legends
    colour: str  # matplotlib colour, the same in every figure
    what: str  # one line for help texts and docs


_ALL = (
    # inner controllers
    Name(
        "pidmc", "PIDMC", "tab:blue", "PIDMC run by the compiled membrane model models/pidmc.penps"
    ),
    Name(
        "pidmc-hand",
        "PIDMC (hand-written)",
        "tab:cyan",
        "the PIDMC law hand-written in numba (bit-identical to the membrane model)",
    ),
    Name(
        "pid",
        "Normal PID",
        "tab:orange",
        "incremental PID, fixed normalised weights (PIDMC without learning and zones)",
    ),
    Name("hebb", "Ref PID [5,48]", "tab:green", "the Hebb-learning single-neuron PID"),
    Name("positional", "Conventional PID", "tab:purple", "the positional PID"),
    Name("nnsmc", "NNSMC", "tab:red", "the neural-network sliding-mode controller"),
    # kinematic laws
    Name("classic", "classic (5)", "tab:orange", "the Kanayama-type law (5)"),
    Name("feedforward", "feed-forward (9)", "tab:green", "the sliding-mode law (9)"),
    Name("integrated", "integrated (10)", "tab:blue", "the integrated law (10)"),
)

NAMES: dict[str, Name] = {n.name: n for n in _ALL}
_BY_LABEL: dict[str, Name] = {n.label: n for n in _ALL}

#: The colour of a reference signal (drawn dashed).
REFERENCE_COLOUR = "black"


def label(name: str) -> str:
    """The printed label of a controller name (the name itself if it has none)."""
    n = NAMES.get(name)
    return n.label if n is not None else name


def colour(name_or_label: str) -> str | None:
    """The colour of a controller, by name or label, or of a legend entry that starts with
    one and a space (``"PIDMC u1"``); None for anything else."""
    n = NAMES.get(name_or_label) or _BY_LABEL.get(name_or_label)
    if n is None:
        heads = [k for k in (*NAMES, *_BY_LABEL) if name_or_label.startswith(k + " ")]
        if heads:
            key = max(heads, key=len)
            n = NAMES.get(key) or _BY_LABEL[key]
    return n.colour if n is not None else None
