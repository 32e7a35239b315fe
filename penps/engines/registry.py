"""The engines by name, and which one runs a model.

An :class:`Engine` turns a model's IR into the three functions of the kernel contract
(:mod:`penps.kernel`: ``step``, ``sample``, ``init`` over ``buf``/``ibuf``), with any words
of its own placed after the contract part of ``buf`` (the array engine's tape).
:class:`penps.runtime.System` runs them on one buffer; :class:`penps.ensemble.Ensemble`
runs them on every row of its buffers, through numba's parallel drivers when the
engine's functions are compiled (:attr:`Engine.compiled`), else one row after another.

Adding an engine is one module with an :class:`Engine` in it and one line in
:data:`ENGINES`'s list (or a call of :func:`register`); ``penps run --engine``, ``Model.compile``
and ensembles then offer it. :func:`choose_engine` is auto's choice between the jit and
the array engine, with the jit's limits.
"""

from __future__ import annotations

from .. import fixed, ir
from ..diagnostics import UsageError
from ..registry import Registry
from .engine import Engine, Kernels

__all__ = [
    "AUTO_JIT_MAX_PROGRAMS", "ENGINES", "Engine", "EngineRefused", "JIT_MAX_MEMBRANE_PROGRAMS",
    "JIT_MAX_ONE_PARALLEL_PROGRAMS", "JIT_MAX_PROGRAMS", "Kernels", "choose_engine", "get",
    "jit_size", "names", "register",
]  # fmt: skip


#: The engines: name -> "module:attribute" of its :class:`Engine`, imported on first use.
ENGINES: Registry[Engine] = Registry(
    "engine",
    {
        "jit": "penps.engines.jit:ENGINE",
        "array": "penps.engines.tape:ENGINE",
        "interp": "penps.engines.interp:ENGINE",
    },
)


def register(engine: Engine) -> None:
    """Add ``engine`` (or replace the one of its name)."""
    if engine.name == "auto":
        raise ValueError("`auto` is not an engine's name: it chooses one")
    ENGINES.register(engine.name, engine)


def unregister(name: str) -> None:
    """Remove an engine added by :func:`register`."""
    ENGINES.unregister(name)


def names() -> tuple[str, ...]:
    """Every name ``engine=`` takes: ``auto`` first, then the engines."""
    return ("auto", *ENGINES.names())


def get(name: str) -> Engine:
    """The engine called ``name`` (ValueError naming the choices if there is none)."""
    if name == "auto":
        raise ValueError("`auto` is not an engine: choose_engine() says which one it picks")
    return ENGINES.get(name)


# ---------------------------------------------------------------- auto's choice

#: ``auto`` picks the straight-line jit up to this many programs, the array engine above.
#: Measured on a 2-core VM (README, "The jit at scale"): a cold jit compile costs about
#: 0.1 s of CPU per program (faster than linearly up to 200 programs, one function; then
#: linearly, in chunks: 35 s at 400 programs); the array engine compiles nothing per model
#: but costs ~5x more per program-step than the split jit (~10x the one-function jit). At
#: 100 programs a cold jit compile is ~10 s, paid back after a few million steps; above
#: it, auto prefers the array engine's start of about a second to the faster step.
AUTO_JIT_MAX_PROGRAMS = 100

#: Above this many programs (counted as auto counts them) the jit engine refuses. A large
#: model's step is compiled as chunks of functions (penps.codegen.python, "step, split"), so the
#: cold compile grows linearly, about 0.08 s of CPU per program on a 2-core VM (README,
#: "The jit at scale"): ~7 minutes and ~1.5 GB at this limit, once (then cached); beyond,
#: the array engine, which compiles nothing per model, is the one to use.
JIT_MAX_PROGRAMS = 5000
#: A random or sequential membrane is compiled whole (one draw chooses among all its
#: programs), as one function: numba's time grows faster than linearly in its size.
JIT_MAX_MEMBRANE_PROGRAMS = 400
#: A one-parallel membrane's choice is unrolled (n^2 lines for n programs).
JIT_MAX_ONE_PARALLEL_PROGRAMS = 40


class EngineRefused(UsageError):
    """An engine that cannot reasonably run this model (one line, naming the alternative)."""


def jit_size(system: ir.IRSystem) -> int:
    """What the jit's compile time grows with: programs, plus initial values that are
    computed (from parameters) rather than literal."""
    computed = sum(not isinstance(e, ir.Const) for e in system.init)
    return len(system.programs) + computed


def _jit_refusal(system: ir.IRSystem, size: int, what: str) -> str:
    """Why the jit refuses ``system`` ("" if it does not)."""
    if size > JIT_MAX_PROGRAMS:
        return f"{what} (the jit's limit is {JIT_MAX_PROGRAMS} in all)"
    for mode, limit in (
        (ir.RANDOM, JIT_MAX_MEMBRANE_PROGRAMS),
        (ir.SEQUENTIAL, JIT_MAX_MEMBRANE_PROGRAMS),
        (ir.ONE_PARALLEL, JIT_MAX_ONE_PARALLEL_PROGRAMS),
    ):
        widest = max((len(m.programs) for m in system.membranes if m.mode == mode), default=0)
        if widest > limit:
            return (
                f"{widest} programs in one {mode} membrane (the jit's limit is {limit}, a "
                f"{mode} membrane being compiled whole)"
            )
    return ""


#: The engines that run fixed point, with the widest format each runs (docs/semantics.md,
#: "Fixed point"); the others run doubles only.
FIXED_WIDTH = {"interp": fixed.MAX_WIDTH, "jit": 32, "array": 32}


def _fixed_jit_refusal(system: ir.IRSystem, number: fixed.Format) -> str:
    from ..codegen.fixed_python import refusal

    size = jit_size(system)
    return refusal(system, number) or _jit_refusal(system, size, f"{size} programs")


def _fixed_array_refusal(system: ir.IRSystem, number: fixed.Format) -> str:
    from .tape import refusal

    return refusal(system, number)


def _choose_fixed(system: ir.IRSystem, engine: str, number: fixed.Format) -> tuple[str, str]:
    if engine == "jit":
        why = _fixed_jit_refusal(system, number)
        if why:
            raise EngineRefused(
                f"{system.name}: the jit does not compile --number {number.name}: {why}; "
                "use --engine interp (or auto)"
            )
    if engine == "array" and number.width <= FIXED_WIDTH["array"]:
        why = _fixed_array_refusal(system, number)
        if why:
            raise EngineRefused(
                f"{system.name}: the array engine does not run --number {number.name}: {why}; "
                "use --engine interp (or auto)"
            )
    if engine != "auto":
        widest = FIXED_WIDTH.get(engine)
        if widest is None:
            raise EngineRefused(
                f"--engine {engine} does not run fixed point (--number {number.name}); "
                f"use --engine {' or '.join(sorted(FIXED_WIDTH))}"
            )
        if number.width > widest:
            raise EngineRefused(
                f"--engine {engine} runs fixed point up to W = {widest} (--number "
                f"{number.name}); use --engine interp"
            )
        return engine, "as asked"
    # the array engine where auto picks it for doubles (a large model, or one membrane the
    # jit would compile whole), if it runs the format; else the jit; else the interpreter
    in_float, reason = choose_engine(system)
    if in_float == "array" and not _fixed_array_refusal(system, number):
        as_float = reason.removeprefix("auto: ")
        return "array", f"auto: {number.name}, W <= {FIXED_WIDTH['array']}; {as_float}"
    why = _fixed_jit_refusal(system, number)
    if not why and jit_size(system) > AUTO_JIT_MAX_PROGRAMS:
        why = f"more than {AUTO_JIT_MAX_PROGRAMS} programs"
    if not why:
        return "jit", f"auto: {number.name}, W <= {FIXED_WIDTH['jit']}: int64 numba code"
    return "interp", f"auto: {number.name}, not the jit ({why}): the reference interpreter"


#: What the reference interpreter costs per program-step, in microseconds: 3.8 on the
#: tree models (penps.generate.tree_model) of 1000 programs on a 2-core VM (README, "Speed").
INTERP_US_PER_PROGRAM_STEP = 4.0
#: What compiling the array engine's kernels costs, in seconds of CPU, once per installation
#: (README, "The first run on a fresh install": 12-15 s on a 2-core VM).
ARRAY_COMPILE_S = 12.0
#: The start of auto's reason when it runs the interpreter for that compile.
COLD_ARRAY = "the array engine's kernels are not compiled yet"


def _cold_array(system: ir.IRSystem, steps: int | None) -> str:
    """Why auto runs ``steps`` steps of ``system`` with the reference interpreter instead
    of the array engine ("" if it does not): the kernels are not in the cache, and the
    interpreter's estimated time for the run is below their compile's."""
    if steps is None or steps < 0:
        return ""
    from .tape import cached

    if cached(system.host is not None):
        return ""
    estimate = len(system.programs) * steps * INTERP_US_PER_PROGRAM_STEP * 1e-6
    if estimate >= ARRAY_COMPILE_S:
        return ""
    return (
        f"{COLD_ARRAY} (about {ARRAY_COMPILE_S:.0f} s of CPU, once per installation): "
        f"the reference interpreter, about {estimate:.1f} s for {steps} steps"
    )


def choose_engine(
    system: ir.IRSystem,
    engine: str = "auto",
    number: fixed.Format | None = None,
    steps: int | None = None,
) -> tuple[str, str]:
    """The engine that runs ``system`` (in ``number``, None: doubles) and why: ``engine``
    itself, or auto's choice.

    ``steps``: how many steps the run will take, if known. Where auto picks the array
    engine for doubles, its kernels are not in the cache yet and the reference interpreter
    would finish those steps before they are compiled (:data:`INTERP_US_PER_PROGRAM_STEP`,
    :data:`ARRAY_COMPILE_S`), auto picks the interpreter (the same values, bit for bit) and
    says so (the reason starts with :data:`COLD_ARRAY` after ``auto: ``).

    Raises :class:`EngineRefused` for ``"jit"`` on a model too large for it, and for an
    engine that does not run the fixed-point format asked for."""
    if engine not in names():
        raise ValueError(f"unknown engine {engine!r} (choose from {', '.join(names())})")
    if number is not None:
        return _choose_fixed(system, engine, number)
    size = jit_size(system)
    what = f"{len(system.programs)} programs"
    if size != len(system.programs):
        what += f" and {size - len(system.programs)} computed initial values"
    if engine == "jit":
        reason = _jit_refusal(system, size, what)
        if reason:
            raise EngineRefused(
                f"{system.name}: not compiling {reason}: straight-line numba code for it would "
                "take too long to compile; use --engine array (or auto), which compiles "
                "nothing per model"
            )
    if engine != "auto":
        return engine, "as asked"
    refusal = _jit_refusal(system, size, what)
    if refusal:  # a small model whose one membrane the jit would compile whole
        choice = "array", f"auto: {refusal}; no per-model compile"
    elif size <= AUTO_JIT_MAX_PROGRAMS:
        return "jit", f"auto: {what} <= {AUTO_JIT_MAX_PROGRAMS}, straight-line numba code"
    else:
        choice = "array", f"auto: {what} > {AUTO_JIT_MAX_PROGRAMS}, no per-model compile"
    cold = _cold_array(system, steps)
    if cold:
        return "interp", f"auto: {cold} ({choice[1].removeprefix('auto: ')})"
    return choice
