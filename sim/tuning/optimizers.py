"""The search: CMA-ES (pycma, ``cma``) and SciPy's differential evolution, one generation at
a time, over the unit cube of a :mod:`penps_sim.tuning.evaluation` parameter space.

Both drivers hand a whole generation to an objective ``objective(generation, X) ->
[value, ...]`` (real parameter values in, one number per row out) and never look at how it was
computed, so the executor and its worker count cannot change the search. Their random numbers
come from the seed alone: pycma draws from NumPy's global generator, which the driver swaps in
and out around every call (so nothing else in the process can disturb it, nor it anything
else); SciPy's solver gets its own ``Generator`` seeded with the seed.

Resuming: a search is deterministic given the seed and the values it is told, so
:class:`Replay` continues an interrupted search by running it again from the start and
answering the generations already in the history from the history instead of from new runs.
It checks that each replayed generation asks for exactly the stored points; if not, the stored
state does not belong to this search and it says so.

Budget: a search stops after the last whole generation that fits in ``budget`` evaluations
(one evaluation = one parameter set over all training runs). CMA-ES's population is pycma's
default ``4 + 3 ln N`` unless given; differential evolution's is ``popsize * N`` (at least 5)
with ``popsize`` chosen so that at least 5 generations fit, at most SciPy's 15.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field

import numpy as np

from penps_sim.tuning.evaluation import TuneParam

METHODS: tuple[str, ...] = ("cma", "de")
#: Initial CMA-ES step size, as a fraction of each parameter's range.
SIGMA0 = 0.25

Objective = Callable[[int, list[list[float]]], list[float]]


class SearchError(ValueError):
    """A search that cannot run as asked (budget too small, stored state not matching)."""


@dataclass
class Generation:
    """One generation: the points asked (real values) and their values."""

    index: int
    points: list[list[float]]
    values: list[float]


@dataclass
class SearchResult:
    generations: list[Generation] = field(default_factory=list)
    stopped: str = "budget"

    @property
    def evaluations(self) -> int:
        return sum(len(g.points) for g in self.generations)

    def best(self) -> tuple[list[float], float, int]:
        """``(point, value, generation)`` of the lowest value (the first one on a tie)."""
        best: tuple[list[float], float, int] | None = None
        for g in self.generations:
            for x, v in zip(g.points, g.values, strict=True):
                if best is None or v < best[1]:
                    best = (x, v, g.index)
        if best is None:
            raise SearchError("no generation was evaluated")
        return best


class _NumpyStream:
    """NumPy's global generator as a private stream: :meth:`use` swaps it in for a block."""

    def __init__(self) -> None:
        self.state: object = None

    @contextlib.contextmanager
    def use(self) -> Iterator[None]:
        saved = np.random.get_state()
        if self.state is not None:
            np.random.set_state(self.state)  # type: ignore[arg-type]
        try:
            yield
        finally:
            self.state = np.random.get_state()
            np.random.set_state(saved)


def cma_popsize(n_params: int) -> int:
    """pycma's default population for ``n_params`` parameters."""
    return 4 + int(3 * math.log(n_params))


def de_popsize(n_params: int, budget: int) -> tuple[int, int]:
    """``(popsize multiplier, total population)`` of differential evolution for a budget."""
    m = max(1, min(15, budget // (6 * n_params)))
    return m, max(5, m * n_params)


def generation_size(method: str, n_params: int, budget: int, popsize: int | None) -> int:
    """Points per generation of ``method``; SearchError when not one generation fits."""
    if method == "cma":
        size = popsize or cma_popsize(n_params)
        what = "CMA-ES"
    elif method == "de":
        if popsize:
            size = max(5, -(-popsize // n_params) * n_params)
        else:
            size = de_popsize(n_params, budget)[1]
        what = "differential-evolution"
    else:
        raise SearchError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")
    if budget < size:
        raise SearchError(f"--budget {budget} is less than one {what} generation ({size})")
    return size


def _to_real(space: Sequence[TuneParam], u: Sequence[float]) -> list[float]:
    return [p.from_unit(float(c)) for p, c in zip(space, u, strict=True)]


def run_cma(
    space: Sequence[TuneParam],
    objective: Objective,
    budget: int,
    seed: int,
    popsize: int | None = None,
) -> SearchResult:
    """CMA-ES from the defaults (clipped into the ranges), step :data:`SIGMA0` of each range."""
    import cma

    lam = generation_size("cma", len(space), budget, popsize)
    x0 = [p.to_unit(p.default) for p in space]
    stream = _NumpyStream()
    opts = {
        "seed": int(seed) % (2**32 - 1) + 1,  # pycma takes 0 for "from the clock"
        "bounds": [0.0, 1.0],
        "popsize": lam,
        "verbose": -9,
        "verb_log": 0,
        "verb_disp": 0,
        "CMA_stds": None,
    }
    with stream.use():
        if len(space) == 1:  # pycma wants two dimensions at least: a dummy one, ignored
            es = cma.CMAEvolutionStrategy([*x0, 0.5], SIGMA0, opts)
        else:
            es = cma.CMAEvolutionStrategy(x0, SIGMA0, opts)
    result = SearchResult()
    gen = 0
    while result.evaluations + lam <= budget:
        with stream.use():
            asked = es.ask()
        units = [list(map(float, u[: len(space)])) for u in asked]
        points = [_to_real(space, u) for u in units]
        values = [float(v) for v in objective(gen, points)]
        result.generations.append(Generation(gen, points, values))
        with stream.use():
            es.tell(asked, values)
            stop = es.stop()
        gen += 1
        if stop:
            result.stopped = "cma: " + ", ".join(sorted(stop))
            break
    return result


def run_de(
    space: Sequence[TuneParam],
    objective: Objective,
    budget: int,
    seed: int,
    popsize: int | None = None,
) -> SearchResult:
    """SciPy's differential evolution (best1bin, deferred updating, no polishing), with the
    defaults as one member of the initial Latin-hypercube population."""
    from scipy.optimize import differential_evolution

    n = len(space)
    if popsize is None:
        m, total = de_popsize(n, budget)
    else:
        m = -(-popsize // n)
    total = generation_size("de", n, budget, popsize)
    maxiter = budget // total - 1
    result = SearchResult()
    state = {"gen": 0}

    def mapper(func: object, population: object) -> list[float]:
        units = [list(map(float, u)) for u in population]  # type: ignore[attr-defined]
        points = [_to_real(space, u) for u in units]
        gen = state["gen"]
        values = [float(v) for v in objective(gen, points)]
        result.generations.append(Generation(gen, points, values))
        state["gen"] = gen + 1
        return values

    x0 = [p.to_unit(p.default) for p in space]
    out = differential_evolution(
        _never_called, [(0.0, 1.0)] * n, popsize=m, maxiter=maxiter, x0=x0,
        rng=np.random.default_rng(seed), updating="deferred", workers=mapper, polish=False,
        tol=0.0, atol=0.0,
    )  # fmt: skip
    if out.nit < maxiter:
        result.stopped = "de: population converged"
    return result


def _never_called(x: object) -> float:
    raise AssertionError("the generation mapper scores every point")


def search(
    method: str,
    space: Sequence[TuneParam],
    objective: Objective,
    budget: int,
    seed: int,
    popsize: int | None = None,
) -> SearchResult:
    """Run ``method`` (:data:`METHODS`)."""
    if method == "cma":
        return run_cma(space, objective, budget, seed, popsize)
    if method == "de":
        return run_de(space, objective, budget, seed, popsize)
    raise SearchError(f"unknown method {method!r} (choose from {', '.join(METHODS)})")


class Replay:
    """An objective that answers stored generations from ``history`` and runs the rest.

    ``history`` maps a generation index to its points and values; ``compute(gen, X)`` scores
    new points; ``after(gen, X, values, replayed)`` is called after every generation (state
    files, progress)."""

    def __init__(
        self,
        history: dict[int, tuple[list[list[float]], list[float]]],
        compute: Objective,
        after: Callable[[int, list[list[float]], list[float], bool], None],
    ):
        self.history = history
        self.compute = compute
        self.after = after

    def __call__(self, gen: int, points: list[list[float]]) -> list[float]:
        stored = self.history.get(gen)
        if stored is not None:
            if stored[0] != points:
                raise SearchError(
                    f"generation {gen} of the stored search asked for other points than this "
                    "one: the folder belongs to a different search (or another version of penps)"
                )
            self.after(gen, points, stored[1], True)
            return list(stored[1])
        values = self.compute(gen, points)
        self.after(gen, points, values, False)
        return values
