"""Metrics against closed forms on e(t) = e0 exp(-a t)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from penps_sim.loops import metrics as m


def _signal(e0: float, a: float, dt: float, n: int) -> np.ndarray:
    return e0 * np.exp(-a * dt * np.arange(n))


@settings(max_examples=60)
@given(
    st.floats(-3.0, 3.0).filter(lambda x: abs(x) > 1e-3),
    st.floats(0.2, 5.0),
    st.sampled_from([1e-3, 2e-3, 1e-2]),
)
def test_sums_match_geometric_series(e0: float, a: float, dt: float) -> None:
    # The sums over n samples are finite geometric series (and their derivatives) exactly.
    n = 3000
    e = _signal(e0, a, dt, n)
    q2, q1 = math.exp(-2 * a * dt), math.exp(-a * dt)

    def geo(q: float) -> float:  # sum_{k<n} q^k
        return (1 - q**n) / (1 - q)

    def tgeo(q: float) -> float:  # sum_{k<n} k q^k
        return q * (1 - n * q ** (n - 1) + (n - 1) * q**n) / (1 - q) ** 2

    assert m.ise_sum(e, dt) == pytest.approx(e0 * e0 * geo(q2), rel=1e-10)
    assert m.iae_sum(e, dt) == pytest.approx(abs(e0) * geo(q1), rel=1e-10)
    assert m.itse_sum(e, dt) == pytest.approx(dt * e0 * e0 * tgeo(q2), rel=1e-9)
    assert m.itae_sum(e, dt) == pytest.approx(dt * abs(e0) * tgeo(q1), rel=1e-9)


@settings(max_examples=60)
@given(st.floats(0.1, 3.0), st.floats(0.2, 5.0), st.floats(0.5, 5.0))
def test_integrals_match_continuous_closed_forms(e0: float, a: float, T: float) -> None:
    dt = 1e-4
    n = int(round(T / dt))  # samples 0..n-1 cover [0, T) by left rectangles
    e = _signal(e0, a, dt, n)
    T = n * dt

    def int_exp(b: float) -> float:  # integral_0^T exp(-b t) dt
        return (1 - math.exp(-b * T)) / b

    def int_texp(b: float) -> float:  # integral_0^T t exp(-b t) dt
        return (1 - math.exp(-b * T) * (1 + b * T)) / b**2

    # Left rectangles are off by at most dt times the integrand's total variation: e0^p for
    # the decreasing e^p, and at most 2 max(t e^p) <= 2 T e0^p for the time-weighted ones.
    assert m.ise_integral(e, dt) == pytest.approx(e0**2 * int_exp(2 * a), abs=dt * e0**2)
    assert m.iae_integral(e, dt) == pytest.approx(e0 * int_exp(a), abs=dt * e0)
    assert m.itse_integral(e, dt) == pytest.approx(e0**2 * int_texp(2 * a), abs=2 * dt * T * e0**2)
    assert m.itae_integral(e, dt) == pytest.approx(e0 * int_texp(a), abs=2 * dt * T * e0)
    assert m.ise_integral(e, dt) == pytest.approx(dt * m.ise_sum(e, dt), rel=1e-14)


def test_components_add_and_all_metrics_names() -> None:
    dt = 1e-3
    a = _signal(1.0, 1.0, dt, 500)
    b = _signal(-0.5, 3.0, dt, 500)
    both = m.all_metrics(np.column_stack([a, b]), dt)
    assert tuple(both) == m.METRIC_NAMES
    for name in m.METRIC_NAMES:
        assert both[name] == pytest.approx(m.all_metrics(a, dt)[name] + m.all_metrics(b, dt)[name])
    # The time weight starts at t0.
    assert m.itae_sum(np.ones(3), 1e-3, t0=1e-3) == pytest.approx(6e-3)


def test_bad_input() -> None:
    with pytest.raises(ValueError):
        m.ise_integral(np.ones(3), 0.0)
    with pytest.raises(ValueError):
        m.ise_sum(np.ones((2, 2, 2)))
