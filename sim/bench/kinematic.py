"""``bench-kinematic``: simulated seconds per wall second of the kinematic loop.

For each controller the compiled loop (:func:`penps_sim.loops.track.simulate_kinematic`) runs a long
horizon; the very same loop as plain Python (the functions' original Python code, with every
compiled callee swapped for its Python original too) runs a shorter one and is scaled. Both
report simulated seconds per wall-clock second (best of a few repeats, so that other load on
the machine disturbs the figures less) and their ratio, and whether the ratio meets the
target :data:`TARGET_RATIO`.
"""

from __future__ import annotations

import time
import types
from collections.abc import Callable
from typing import Any

import numpy as np
from numba.core.registry import CPUDispatcher

from penps_sim.control import kinematic as kc
from penps_sim.loops.track import N_COLS, simulate_kinematic
from penps_sim.robot.kinematics import METHODS
from penps_sim.world.trajectories import Reference, figure_eight

#: The speed-up of the compiled loop over plain Python that the project aims for.
TARGET_RATIO = 100.0
#: Sample time of the benchmark (s).
DT = 1e-3


def pure_python(
    func: Any, _seen: dict[int, Callable[..., Any]] | None = None
) -> Callable[..., Any]:
    """The plain-Python version of a numba-compiled function and of everything it calls.

    Rebuilds the original function with a copy of its globals in which every compiled global
    is replaced (recursively) by its own plain-Python version.
    """
    seen = {} if _seen is None else _seen
    if id(func) in seen:
        return seen[id(func)]
    py = func.py_func if isinstance(func, CPUDispatcher) else func
    env = dict(py.__globals__)
    clone = types.FunctionType(py.__code__, env, py.__name__, py.__defaults__, py.__closure__)
    seen[id(func)] = clone
    for name in py.__code__.co_names:
        value = env.get(name)
        if isinstance(value, CPUDispatcher):
            env[name] = pure_python(value, seen)
    return clone


def _run(loop: Callable[..., int], ref: Reference, kind: int, n: int) -> float:
    """Wall time of one run of ``loop`` over the first ``n`` samples of ``ref``."""
    params = kc.default_params(kind)
    out = np.empty((n, N_COLS))
    pose = np.array(ref.initial_pose)
    th = ref.theta[:n]
    args = (ref.x[:n], ref.y[:n], th, np.cos(th), np.sin(th), ref.v[:n], ref.w[:n], ref.vdot[:n])
    t0 = time.perf_counter()
    loop(kind, *args, params, ref.dt, METHODS["euler"], pose, out)
    return time.perf_counter() - t0


def bench(
    T_compiled: float = 200.0, T_python: float = 5.0, dt: float = 1e-3, repeats: int = 3
) -> dict[str, dict[str, float]]:
    """``{controller: {compiled, python (simulated s per wall s), ratio}}`` on a figure-eight."""
    ref = figure_eight(T=T_compiled, dt=dt)
    n_c = ref.n
    n_p = min(n_c, int(round(T_python / dt)) + 1)
    slow = pure_python(simulate_kinematic)
    results: dict[str, dict[str, float]] = {}
    for name, kind in kc.KINDS.items():
        _run(simulate_kinematic, ref, kind, 10)  # compile (or load from the cache) first
        wall_c = min(_run(simulate_kinematic, ref, kind, n_c) for _ in range(repeats))
        wall_p = min(_run(slow, ref, kind, n_p) for _ in range(repeats))
        rate_c = (n_c - 1) * dt / wall_c
        rate_p = (n_p - 1) * dt / wall_p
        results[name] = {
            "compiled_sim_s_per_s": rate_c,
            "python_sim_s_per_s": rate_p,
            "ratio": rate_c / rate_p,
            "steps_compiled": float(n_c - 1),
            "steps_python": float(n_p - 1),
        }
    return results


def format_bench(res: dict[str, dict[str, float]]) -> str:
    """The figures of :func:`bench` as a table, with whether the target is met."""
    worst = min(r["ratio"] for r in res.values())
    lines = [
        "kinematic loop, figure-eight, Euler, dt = 1 ms (simulated seconds per wall second)",
        f"{'controller':<12}{'compiled':>14}{'plain Python':>14}{'ratio':>10}",
    ]
    for name, r in res.items():
        lines.append(
            f"{name:<12}{r['compiled_sim_s_per_s']:>14.4g}{r['python_sim_s_per_s']:>14.4g}"
            f"{r['ratio']:>9.0f}x"
        )
    verdict = "met" if worst >= TARGET_RATIO else "NOT met"
    lines.append(
        f"target compiled / plain Python >= {TARGET_RATIO:g}x: {verdict} (lowest {worst:.0f}x)"
    )
    return "\n".join(lines)


def to_json(res: dict[str, dict[str, float]]) -> dict[str, dict[str, object]]:
    """Per controller its figures, the target and whether it is met."""
    return {
        name: {**r, "target_ratio": TARGET_RATIO, "meets_target": r["ratio"] >= TARGET_RATIO}
        for name, r in res.items()
    }
