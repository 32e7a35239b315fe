"""Shared by test_pep.py and test_printer.py: run an AST through the reference interpreter."""

from __future__ import annotations

import math

from penps import ast
from penps.engines import interp
from penps.frontend import lower


def trace(system: ast.System, source: str, steps: int, seed: int = 12345) -> dict[str, list[float]]:
    """Every slot's value at steps 0..``steps``, by name (layouts may differ between formats)."""
    irs = lower.lower(system, source)
    it = interp.Interpreter(irs)
    params = [p.default for p in irs.params]
    x = it.initial_values(params)
    rows = [list(x)]
    rng = seed
    for k in range(steps):
        x, rng, _ = it.step_values(x, params, rng, k + 1)
        rows.append(list(x))
    return {s.name: [row[s.index] for row in rows] for s in irs.slots}


def same_trace(a: dict[str, list[float]], b: dict[str, list[float]], rel: float = 0.0) -> bool:
    """Equal names and, step by step, equal values (to ``rel`` if given; NaN equals NaN)."""
    if set(a) != set(b):
        return False
    for name in a:
        for u, v in zip(a[name], b[name], strict=True):
            if math.isnan(u) and math.isnan(v):
                continue
            if u != v and not (rel and math.isclose(u, v, rel_tol=rel)):
                return False
    return True
