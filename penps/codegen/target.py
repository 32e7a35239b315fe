"""What an ``--emit`` target is: a model in, text (or a folder of files) out.

Each target's module holds one :class:`Target`; :mod:`penps.codegen.registry` names them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

__all__ = ["EmitOptions", "Target"]


@dataclass(frozen=True)
class EmitOptions:
    """What ``penps compile`` passes a target: the model's file, IEEE semantics,
    whether the C back end specialises its host sample, and the number format
    (``--number``, for a fixed-point target)."""

    file: str
    ieee: bool = False
    specialised: bool = True
    number: str = "float"


@dataclass(frozen=True)
class Target:
    """An ``--emit`` target: ``emit(model, options)`` gives what it makes of a
    :class:`penps.pipeline.Model`: the text (printed, or written to ``-o FILE``), or, for a
    target with ``write``, files that ``write(files, folder, force)`` puts into the folder
    ``-o DIR``, returning their paths; ``files`` names them (in messages)."""

    name: str
    emit: Callable[[Any, EmitOptions], Any]
    write: Callable[[Any, str, bool], list[str]] | None = None
    files: tuple[str, ...] = ()
