"""penps: a language and compiler for Enzymatic Numerical P systems.

``penps.load(path, params=...)`` gives a :class:`penps.pipeline.Model`; its ``compile()``
gives a running :class:`penps.runtime.System`. The submodules are imported on first use
so that ``import penps`` stays cheap (no numba, no lark).
"""

from __future__ import annotations

from typing import Any

from .version import __version__

__all__ = ["__version__", "load", "load_text"]


def __getattr__(name: str) -> Any:
    if name in ("load", "load_text"):
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(f"module 'penps' has no attribute {name!r}")
