"""The value parsers of ``penps sim``: ``NAME=VALUE``, poses, positive numbers.

Each is an argparse ``type`` (a bad value is a one-line usage error naming the option) and
the one place that spells its rule; the commands never parse values themselves.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Iterable


def positive(text: str) -> float:
    """A finite number > 0."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (x > 0.0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return x


def count(text: str, least: int = 1, why: str = "") -> int:
    """A whole number >= ``least`` (``why`` explains the bound in the error)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < least:
        raise argparse.ArgumentTypeError(
            f"{why}, got {n}" if why else f"expected a whole number >= {least}, got {text!r}"
        )
    return n


def non_negative(text: str) -> float:
    """A finite number >= 0."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (x >= 0.0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return x


def pose(text: str) -> tuple[float, float, float]:
    """``X,Y,THETA``: three finite numbers."""
    try:
        parts = [float(p) for p in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) != 3 or not all(math.isfinite(p) for p in parts):
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA (three numbers), got {text!r}")
    return (parts[0], parts[1], parts[2])


def assignment(text: str) -> tuple[str, str]:
    """``NAME=VALUE``: ``(name, value)``, both stripped (the value as written)."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), value.strip()


def number_assignment(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` with a numeric value: ``(name, value)``."""
    name, value = assignment(text)
    try:
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{value!r} is not a number (in {text!r})") from None


def assignments(
    items: Iterable[tuple[str, float | str]] | None, text_names: Iterable[str] = ()
) -> dict[str, float | str]:
    """Parsed ``NAME=VALUE`` pairs as a dict (a later one wins); values are numbers, except
    for the names in ``text_names``, which keep their text (ValueError if another is not)."""
    keep = set(text_names)
    out: dict[str, float | str] = {}
    for name, value in items or ():
        if name in keep or not isinstance(value, str):
            out[name] = value
            continue
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"{name}: {value!r} is not a number") from None
    return out
