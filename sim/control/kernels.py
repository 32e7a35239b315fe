"""The simulator's side of the compiled-kernel contract: one kernel shape, cacheable host loops.

Every inner controller (:mod:`penps_sim.control.inner`) and every compiled penps System hands out
one kernel type, :class:`penps.kernel.Kernel` (``sample``, ``buf``, ``ibuf``; a compiled System adds
``step`` and ``init``), so either can be passed wherever the other is.

Host loops (``@njit`` functions that call a controller's ``sample`` every sample) take the
sample function as an argument. Passed as a numba dispatcher, its type names that very
dispatcher object, which differs in every process, so ``cache=True`` would add a cache entry
per run and recompile the loop (seconds) each time. Two remedies, both cached on disk:

- :func:`specialise` (what the simulator uses): a generated module in penps's cache imports
  the loop and the sample functions by name and compiles the loop with direct calls to them,
  as fast as the uncached loop was;
- :func:`first_class`: the dispatcher as a first-class function of the contract's fixed type
  (:func:`penps.kernel.first_class`, the wrapper the ensemble's drivers use too), for loops
  that must serve any controller with one compiled body (a sample function that cannot be
  imported by name). The call then goes through a function pointer: ~10% slower for the
  compiled PIDMC model.

With ``NUMBA_DISABLE_JIT=1`` every ``@njit`` function is the plain Python function, and so is
a compiled System's ``sample`` (penps's jit module runs as Python then): both functions here
hand the loop and its samples back as they are, and the same loops run in Python, slower,
with the same numbers.
"""

from __future__ import annotations

import hashlib
import inspect
import sys
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numba
from numba.core.dispatcher import Dispatcher

from penps import kernel


def jit_disabled() -> bool:
    """True under ``NUMBA_DISABLE_JIT=1``: ``@njit`` gives back the Python function."""
    return bool(getattr(numba.config, "DISABLE_JIT", 0))


def host_sample(sample: Any) -> Any:
    """``sample`` itself, checked to be a sample function a jitted host loop can call: a
    numba-jitted function or a :class:`penps.kernel.FirstClass` of one (with the jit disabled,
    any Python function: the loops are Python too).

    Raises TypeError for anything else (e.g. the interpreter engine's Python ``sample``,
    which a jitted loop cannot call).
    """
    if isinstance(sample, (Dispatcher, kernel.FirstClass)):
        return sample
    if jit_disabled() and callable(sample):
        return sample
    raise TypeError(
        f"a host loop needs a numba-jitted sample function, got {type(sample).__name__} "
        "(a penps System must use engine 'jit' or 'array')"
    )


def first_class(sample: Any) -> Any:
    """``sample`` (see :func:`host_sample`) as a first-class function for a cached host loop:
    :func:`penps.kernel.first_class`, one wrapper per function; with the jit disabled a Python
    ``sample`` as it is."""
    return kernel.first_class(host_sample(sample), "sample")


# --------------------------------------------------------------------------- specialised loops

_LOOPS: dict[tuple[int, tuple[tuple[str, int], ...]], Callable[..., Any]] = {}


def _import_name(dispatcher: Any) -> tuple[str, str, str] | None:
    """``(module, name, hash of the module's file)`` under which ``dispatcher`` can be imported
    again, else None (no file to hash, a nested function, a name bound to something else)."""
    if not isinstance(dispatcher, Dispatcher):
        return None
    py = dispatcher.py_func
    module = sys.modules.get(py.__module__)
    if (
        module is None
        or "<" in py.__qualname__
        or getattr(module, py.__name__, None) is not dispatcher
    ):
        return None
    try:
        # the generated text names the file's content, so an edited module (or another
        # script run as __main__) gets a loop of its own, never another one's cached code
        digest = hashlib.sha256(Path(str(module.__file__)).read_bytes()).hexdigest()[:16]
    except (AttributeError, TypeError, OSError):
        return None
    return py.__module__, py.__name__, digest


def _sources_hash() -> str:
    """A hash of the simulator's sources: a specialised loop is regenerated when they change
    (numba's cache only watches the file of the function it caches, not what it inlines)."""
    h = hashlib.sha256()
    package = Path(__file__).resolve().parents[1]
    for path in sorted(package.rglob("*.py")):
        h.update(path.relative_to(package).as_posix().encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def specialise(body: Dispatcher, samples: Mapping[str, Any]) -> Callable[..., Any]:
    """``body`` (an ``@njit(cache=True, inline="always")`` host loop) with the sample functions
    of ``samples`` (parameter name -> jitted sample function, :func:`host_sample`) built in.

    Returns a callable taking ``body``'s other parameters, in order (the sample parameters
    are left out). Where every sample function can be imported by name, it is the jitted
    function of a generated module in penps's disk cache (:mod:`penps.engines.jit`) that inlines
    ``body`` and calls the samples as globals, so numba may inline them too (a direct call is
    ~10% faster than a first-class one for the compiled PIDMC model); a later process loads it
    from the cache, and a call passes only arrays and numbers. Otherwise it is ``body`` given
    the samples as first-class functions (also cacheable). With the jit disabled ``body`` is
    a Python function, and so is the result.
    """
    py = body.py_func if isinstance(body, Dispatcher) else body
    params = list(inspect.signature(py).parameters)
    unknown = [name for name in samples if name not in params]
    if unknown:
        raise TypeError(f"{py.__qualname__} has no parameter(s) {', '.join(unknown)}")
    if not isinstance(body, Dispatcher):  # NUMBA_DISABLE_JIT=1: nothing to compile
        return _with_first_class(body, params, {n: first_class(s) for n, s in samples.items()})
    key = (id(body), tuple((name, id(s)) for name, s in samples.items()))
    loop = _LOOPS.get(key)
    if loop is None:
        loop = _generate(body, params, samples)
        if loop is None:
            loop = _with_first_class(body, params, {n: first_class(s) for n, s in samples.items()})
        _LOOPS[key] = loop
    return loop


def _with_first_class(
    body: Callable[..., Any], params: list[str], fixed: Mapping[str, Any]
) -> Callable[..., Any]:
    """``body`` with the ``fixed`` parameters filled in (the fallback of :func:`specialise`)."""
    slots = [(i, fixed[p]) for i, p in enumerate(params) if p in fixed]

    def call(*args: Any) -> Any:
        full = list(args)
        for i, f in slots:
            full.insert(i, f)
        return body(*full)

    return call


def _generate(
    body: Dispatcher, params: list[str], samples: Mapping[str, Any]
) -> Callable[..., Any] | None:
    where = _import_name(body)
    names = {p: _import_name(s) for p, s in samples.items()}
    if where is None or any(n is None for n in names.values()):
        return None
    from penps.engines import jit

    lines = [
        f"# A host loop specialised by penps_sim.control.kernels.specialise "
        f"(sources {_sources_hash()}).",
        "import numba",
        f"from {where[0]} import {where[1]} as _body  # {where[2]}",
    ]
    bound = {}
    for i, (p, n) in enumerate(names.items()):
        assert n is not None
        lines.append(f"from {n[0]} import {n[1]} as _sample{i}  # {n[2]}")
        bound[p] = f"_sample{i}"
    call = ", ".join(bound.get(p, p) for p in params)
    lines += [
        "",
        "",
        "@numba.njit(cache=True)",
        f"def loop({', '.join(p for p in params if p not in bound)}):",
        f"    return _body({call})",
        "",
    ]
    return jit.load_module("\n".join(lines)).loop
