"""The membrane model is the controller: models/pidmc.penps (compiled and interpreted) and the
hand-written PIDMC of sim/control/inner.py give the same u(k), to 1e-12 relative, on long error
sequences, with the expert zones on and off and for many parameter sets.

The error sequences are realistic ones: the hand-written PIDMC drives the delayed plant of
docs/paper.md through a random piecewise-constant reference with noise and output disturbances
(so the errors visit the PD, PID and PI zones), and the recorded errors are then replayed
into all three implementations.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from numba import njit

from penps_sim.control.inner import PIDMC, PIDMC_DEFAULTS, PIDMCEnps
from penps_sim.robot.plants import run_delayed

REL = 1e-12
N_JIT = 1500  # samples replayed through the compiled model and the hand-written law
N_INTERP = 150  # of which the interpreter replays the first ones (it is ~1 ms per sample)


@njit(cache=False)  # takes a jitted function: numba cannot cache that across processes
def _replay(
    sample, buf, ibuf, inputs: np.ndarray, out: np.ndarray, peak: np.ndarray, start: int
) -> int:
    """Feed the rows of ``inputs``; ``out[k]`` = u(k); ``peak[0]`` = max |buf[start:]| seen."""
    o = np.zeros(1)
    for k in range(inputs.shape[0]):
        if sample(buf, ibuf, inputs[k], o) < 0:
            return k + 1
        out[k] = o[0]
        for i in range(start, buf.shape[0]):
            a = abs(buf[i])
            if a > peak[0]:
                peak[0] = a
    return 0


def _error_sequence(
    params: dict[str, float], seed: int, amp: float, noise: float, require=assume
) -> np.ndarray:
    """[e, de, dde] per sample from the hand-written PIDMC in closed loop on the plant."""
    rng = np.random.default_rng(seed)
    n = N_JIT
    levels = rng.uniform(-amp, amp, size=n // 150 + 1)
    ref = np.repeat(levels, 150)[:n] + noise * rng.standard_normal(n)
    dist = np.where(rng.random(n) < 0.01, rng.normal(0.0, amp, n), 0.0)
    ctl = PIDMC(**params)
    y, u, e = np.zeros(n), np.zeros(n), np.zeros(n)
    k = ctl.kernel
    failed = run_delayed(k.sample, k.buf, k.ibuf, ref, dist, y, u, e, np.ones(3))
    require(failed == 0)
    de = np.diff(e, prepend=0.0)
    dde = np.diff(de, prepend=0.0)
    seq = np.ascontiguousarray(np.stack([e, de, dde], axis=1))
    # the membrane's gates assume |data| far below `big` (1e300): keep to sane magnitudes
    require(bool(np.all(np.isfinite(u)) and np.max(np.abs(u)) < 1e100))
    return seq


def _assert_close(a: np.ndarray, b: np.ndarray, what: str) -> None:
    scale = np.maximum(np.abs(b), 1e-300)
    rel = np.abs(a - b) / scale
    bad = np.nonzero(rel > REL)[0]
    assert bad.size == 0, (
        f"{what}: first mismatch at k={bad[0]}: {a[bad[0]]!r} vs {b[bad[0]]!r} "
        f"(max rel {rel.max():.3g})"
    )


def _check(params: dict[str, float], seq: np.ndarray, require=assume) -> None:
    hand = PIDMC(**params)
    jit = PIDMCEnps(engine="jit", **params)
    u_hand = np.zeros(len(seq))
    u_jit = np.zeros(len(seq))
    peak = np.zeros(1)
    k = hand.kernel
    fn, buf, ibuf = k.sample, k.buf, k.ibuf
    assert _replay(fn, buf, ibuf, seq, u_hand, peak, len(hand.PARAMS)) == 0
    # Some parameter sets let the raw weights diverge (the normalised output stays bounded);
    # the membrane's enzyme gates assume every value stays far below `big` = 1e300.
    require(peak[0] < 1e200)
    k = jit.kernel
    fn, buf, ibuf = k.sample, k.buf, k.ibuf
    assert _replay(fn, buf, ibuf, seq, u_jit, np.zeros(1), buf.shape[0]) == 0
    assert jit.system.halted and jit.system.last_steps == 4
    _assert_close(u_jit, u_hand, "compiled model vs hand-written")
    assert np.allclose(jit.weights, hand.weights, rtol=REL, atol=0.0)

    interp = PIDMCEnps(engine="interp", **params)
    u_int = np.array([interp.sample(*row) for row in seq[:N_INTERP]])
    _assert_close(u_int, u_hand[:N_INTERP], "interpreter vs hand-written")
    assert np.array_equal(u_int, u_jit[:N_INTERP]), "interpreter and compiled code differ"


#: Named parameter sets (params, seed, reference amplitude): the paper's, zones off, each sgn
#: approximation, a weight floor, narrow zones, fast learning. (Without a floor some sequences
#: drive the raw weights towards 1e300; these are bounded ones.)
PARAM_SETS: dict[str, tuple[dict[str, float], int, float]] = {
    "paper": ({}, 1, 2.5),
    "zones-off": ({"zones": 0.0}, 1, 1.0),
    "tanh": ({"sgn_mode": 1.0, "sgn_gain": 4.0}, 1, 2.5),
    "sgn-one-floor": ({"sgn_mode": 2.0, "w_floor": 0.01}, 7, 2.5),
    "narrow-zones": ({"M1": 0.5, "M2": 0.4, "emax": 1.0}, 1, 2.5),
    "fast-floor": (
        {"K": 0.03, "zeta1": 16.0, "zeta2": 5.0, "zeta3": 8.0, "P": 2.5, "Q": 0.5, "w_floor": 0.0},
        7,
        2.5,
    ),
}


def _require(condition: bool) -> None:
    assert condition, "a named parameter set must keep the loop bounded"


@pytest.mark.parametrize("name", sorted(PARAM_SETS))
def test_named_parameter_sets(name: str) -> None:
    params, seed, amp = PARAM_SETS[name]
    seq = _error_sequence(params, seed=seed, amp=amp, noise=0.05, require=_require)
    _check(params, seq, require=_require)


def test_zones_are_exercised() -> None:
    """The replayed sequences really visit all three zones (else the test would be weak)."""
    seq = _error_sequence({}, seed=1, amp=2.5, noise=0.05, require=_require)
    n = np.minimum(np.abs(seq[:, 0]) / PIDMC_DEFAULTS["emax"], 1.0)
    assert np.sum(n > PIDMC_DEFAULTS["M1"]) > 20
    assert np.sum(n < PIDMC_DEFAULTS["M2"]) > 20
    assert np.sum((n >= PIDMC_DEFAULTS["M2"]) & (n <= PIDMC_DEFAULTS["M1"])) > 20


def test_zones_change_the_result() -> None:
    seq = _error_sequence({}, seed=1, amp=2.5, noise=0.05, require=_require)
    on, off = PIDMCEnps(), PIDMCEnps(zones=0.0)
    u_on = np.array([on.sample(*row) for row in seq[:400]])
    u_off = np.array([off.sample(*row) for row in seq[:400]])
    assert np.max(np.abs(u_on - u_off)) > 1e-3


def _gain(lo: float, hi: float) -> st.SearchStrategy[float]:
    # No subnormals: the two implementations group the learning products differently, and
    # with a rate like P = 2e-313 each rounding is relative to the subnormal spacing, not to
    # the value, so they drift apart by ~1e-10 relative (found by this test); 0 is still drawn.
    return st.floats(lo, hi, allow_subnormal=False)


_params = st.fixed_dictionaries(
    {
        "K": _gain(0.005, 0.05),
        "zeta1": _gain(0.0, 20.0),
        "zeta2": _gain(0.0, 20.0),
        "zeta3": _gain(0.0, 20.0),
        "P": _gain(0.0, 3.0),
        "Q": _gain(0.0, 3.0),
        "w1_0": _gain(0.05, 1.0),
        "w2_0": _gain(0.05, 1.0),
        "w3_0": _gain(0.05, 1.0),
        "M1": _gain(0.5, 0.95),
        "M2": _gain(0.05, 0.45),
        "emax": _gain(0.5, 3.0),
        "zones": st.sampled_from([0.0, 1.0]),
        "sgn_mode": st.sampled_from([0.0, 1.0, 2.0]),
        "sgn_gain": _gain(0.5, 5.0),
        "w_floor": st.sampled_from([-1e300, 0.0, 0.01]),
    }
)


@settings(
    max_examples=20,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)
@given(
    params=_params,
    seed=st.integers(0, 2**31 - 1),
    amp=st.floats(0.1, 3.0),
    noise=st.sampled_from([0.0, 0.01, 0.2]),
)
def test_random_parameters_and_sequences(
    params: dict[str, float], seed: int, amp: float, noise: float
) -> None:
    assume(all(math.isfinite(v) for v in params.values()))
    _check(params, _error_sequence(params, seed, amp, noise))


def test_parameters_change_without_recompiling() -> None:
    """Model parameters are runtime values: one compiled module serves every parameter set."""
    seq = _error_sequence({}, seed=1, amp=2.5, noise=0.05, require=_require)[:500]
    model = PIDMCEnps()
    module = model.system.module
    params: dict[str, float] = {}
    for change in ({"zones": 0.0}, {"sgn_mode": 1.0, "sgn_gain": 4.0, "K": 0.03}):
        for name, value in change.items():
            model.system.params[name] = value
        params.update(change)
        model.reset()
        hand = PIDMC(**params)
        u = np.array([model.sample(*row) for row in seq])
        v = np.array([hand.sample(*row) for row in seq])
        _assert_close(u, v, f"after setting {params}")
        assert model.system.module is module


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    params=_params,
    seed=st.integers(0, 2**31 - 1),
    amp=st.floats(0.01, 2.0),
    kind=st.sampled_from(["noise", "walk", "steps"]),
)
def test_random_open_loop_sequences(
    params: dict[str, float], seed: int, amp: float, kind: str
) -> None:
    """Errors that no loop produced: white noise, a random walk, random steps."""
    rng = np.random.default_rng(seed)
    n = N_JIT
    if kind == "noise":
        e = amp * rng.standard_normal(n)
    elif kind == "walk":
        e = amp * np.cumsum(rng.standard_normal(n)) / np.sqrt(n)
    else:
        e = np.repeat(rng.uniform(-amp, amp, n // 50 + 1), 50)[:n]
    de = np.diff(e, prepend=0.0)
    seq = np.ascontiguousarray(np.stack([e, de, np.diff(de, prepend=0.0)], axis=1))
    _check(params, seq)
