"""Error metrics, named by the form they take.

The paper mixes two forms, so every name here says which one it is:

- ``*_integral``: the integral over time by the rectangle rule, ``dt * sum(f(t_k, e_k))`` with
  ``t_k = t0 + k dt`` (left rectangles: sample k stands for the interval [t_k, t_k + dt)).
- ``*_sum``: the plain sum over samples, ``sum(f(t_k, e_k))``, time weight ``t_k`` in seconds.
  (So ``*_integral == dt * *_sum``.)

ISE weighs e^2, ITSE t e^2, IAE |e|, ITAE t |e|. ``e`` is one signal (shape (n,)) or several
(shape (n, m)); for several, a metric is the sum of the per-component metrics, as the paper's
ISE of the posture error is the integral of xe^2 + ye^2 + the^2.
"""

from __future__ import annotations

import math

import numpy as np

#: The metric names, in the order reports print them.
METRIC_NAMES: tuple[str, ...] = (
    "ise_integral",
    "itse_integral",
    "iae_integral",
    "itae_integral",
    "ise_sum",
    "itse_sum",
    "iae_sum",
    "itae_sum",
)


def _prepare(e: np.ndarray | list[float], dt: float) -> np.ndarray:
    a = np.asarray(e, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError("an error signal must have shape (n,) or (n, m)")
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    return a


def _times(n: int, dt: float, t0: float) -> np.ndarray:
    return t0 + np.arange(n, dtype=np.float64) * dt


def ise_sum(e: np.ndarray | list[float], dt: float = 1.0) -> float:
    """Sum over samples of e^2 (``dt`` only validated: it does not enter a sum without time)."""
    a = _prepare(e, dt)
    return float(np.sum(a * a))


def iae_sum(e: np.ndarray | list[float], dt: float = 1.0) -> float:
    """Sum over samples of |e|."""
    a = _prepare(e, dt)
    return float(np.sum(np.abs(a)))


def itse_sum(e: np.ndarray | list[float], dt: float, t0: float = 0.0) -> float:
    """Sum over samples of t_k e_k^2, with t_k = t0 + k dt in seconds."""
    a = _prepare(e, dt)
    t = _times(a.shape[0], dt, t0)
    return float(np.sum(t[:, None] * a * a))


def itae_sum(e: np.ndarray | list[float], dt: float, t0: float = 0.0) -> float:
    """Sum over samples of t_k |e_k|, with t_k = t0 + k dt in seconds."""
    a = _prepare(e, dt)
    t = _times(a.shape[0], dt, t0)
    return float(np.sum(t[:, None] * np.abs(a)))


def ise_integral(e: np.ndarray | list[float], dt: float) -> float:
    """Integral of e^2 dt by the (left) rectangle rule: dt * sum e_k^2."""
    return dt * ise_sum(e, dt)


def iae_integral(e: np.ndarray | list[float], dt: float) -> float:
    """Integral of |e| dt by the (left) rectangle rule: dt * sum |e_k|."""
    return dt * iae_sum(e, dt)


def itse_integral(e: np.ndarray | list[float], dt: float, t0: float = 0.0) -> float:
    """Integral of t e^2 dt by the (left) rectangle rule: dt * sum t_k e_k^2."""
    return dt * itse_sum(e, dt, t0)


def itae_integral(e: np.ndarray | list[float], dt: float, t0: float = 0.0) -> float:
    """Integral of t |e| dt by the (left) rectangle rule: dt * sum t_k |e_k|."""
    return dt * itae_sum(e, dt, t0)


def all_metrics(e: np.ndarray | list[float], dt: float, t0: float = 0.0) -> dict[str, float]:
    """All eight metrics of :data:`METRIC_NAMES` for one signal (or several summed)."""
    s = {
        "ise_sum": ise_sum(e, dt),
        "itse_sum": itse_sum(e, dt, t0),
        "iae_sum": iae_sum(e, dt),
        "itae_sum": itae_sum(e, dt, t0),
    }
    out = {name.replace("_sum", "_integral"): dt * value for name, value in s.items()}
    out.update(s)
    return {name: out[name] for name in METRIC_NAMES}
