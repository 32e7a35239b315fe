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

__all__ = ["Engine", "Kernels", "Options"]


@dataclass(frozen=True)
class Options:
    """How a model is to run, from the facade (:meth:`penps.pipeline.Model.compile`) to the
    engines: ``engine`` (a name, or ``auto``), the generator's ``seed`` (an ensemble: a seed
    S, instance i getting S + i, or one seed per instance), ``ieee`` semantics, a
    ``progress`` line on stderr during a long cold compile, and ``instances`` (None: one
    system; N: an ensemble)."""

    engine: str = "auto"
    seed: Any = 0
    ieee: bool = False
    progress: bool = False
    instances: int | None = None
    #: ``"float"`` (IEEE doubles) or ``"fixed:W.F"`` (penps.fixed)
    number: str = "float"
    #: how many steps the run will take, if known (auto's choice on a cold cache:
    #: :func:`penps.engines.registry.choose_engine`)
    steps: int | None = None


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
    """An engine: ``kernels(system, options, interpreter)`` builds the functions (with
    ``options.ieee`` semantics; ``options.progress``: a line on stderr during a long cold
    compile; ``interpreter``: the system's reference interpreter, which an engine may run
    or wrap); ``words(system, options)`` gives the words it keeps after the contract part
    of ``buf`` (None: none).
    ``compiled``: its functions are numba's (an ensemble runs them in parallel), else
    Python's (they raise instead of returning error codes)."""

    name: str
    kernels: Callable[[ir.IRSystem, Options, Any], Kernels]
    words: Callable[[ir.IRSystem, Options], np.ndarray | None] = lambda system, options: None
    compiled: bool = True
