"""What an engine is: a model's IR in, the kernel contract's functions out.

Each engine's module holds one :class:`Engine`; :mod:`penps.engines.registry` names them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .. import ir

if TYPE_CHECKING:
    import numpy as np

__all__ = ["Engine", "Kernels"]


@dataclass(frozen=True)
class Kernels:
    """An engine's functions of the kernel contract for one model; ``module``: the
    generated module they come from, if any (the jit's)."""

    step: Any
    sample: Any
    init: Any
    module: Any = None


@dataclass(frozen=True)
class Engine:
    """An engine: ``kernels(system, ieee, progress, interpreter)`` builds the functions
    (``progress``: a line on stderr during a long cold compile; ``interpreter``: the
    system's reference interpreter, which an engine may run or wrap); ``words(system,
    ieee)`` gives the words it keeps after the contract part of ``buf`` (None: none).
    ``compiled``: its functions are numba's (an ensemble runs them in parallel), else
    Python's (they raise instead of returning error codes)."""

    name: str
    kernels: Callable[[ir.IRSystem, bool, bool, Any], Kernels]
    words: Callable[[ir.IRSystem, bool], np.ndarray | None] = lambda system, ieee: None
    compiled: bool = True
