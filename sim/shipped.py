"""Files shipped with penps: the ``models/`` folder, installed as the package ``penps_models``.

An installed penps (also a non-editable one) finds them through ``importlib.resources``; a
source checkout that is not installed falls back to ``models/`` beside the ``sim`` folder.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

PACKAGE = "penps_models"


def models_dir() -> Path:
    """The folder holding ``pidmc.penps``, ``examples/`` and ``maps/``."""
    try:
        root = resources.files(PACKAGE)
    except ModuleNotFoundError:
        root = None
    # A package on the file system gives a real folder; anything else (a zip) falls back.
    if root is not None and Path(str(root)).is_dir():
        return Path(str(root))
    return Path(__file__).resolve().parent.parent / "models"


def shipped_path(*parts: str) -> Path:
    """The path of a shipped file, e.g. ``shipped_path("maps", "lane.map")``."""
    return models_dir().joinpath(*parts)
