"""The inner controllers of sim/control/inner.py: contract, tracking, the PIDMC law's pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from penps_sim.control.inner import (
    INNER,
    NNSMC,
    PIDMC,
    HebbPID,
    IncrementalPID,
    PIDMCEnps,
    PositionalPID,
)
from penps_sim.robot.plants import run_delayed, step_disturbance


def _step_response(ctl, n: int = 1000, dist: bool = False) -> tuple[np.ndarray, np.ndarray]:
    ref = np.ones(n)
    d = step_disturbance(n) if dist else np.zeros(n)
    y, u, e = np.zeros(n), np.zeros(n), np.zeros(n)
    k = ctl.kernel
    assert run_delayed(k.sample, k.buf, k.ibuf, ref, d, y, u, e, np.ones(3)) == 0
    return y, u


#: Every registered controller with settings for the delayed plant (gain ~4.4, 6 ms delay).
TRACKERS = {
    "pidmc": lambda: PIDMCEnps(),
    "pidmc-hand": lambda: PIDMC(),
    "pid": lambda: IncrementalPID(),
    "hebb": lambda: HebbPID(),
    "positional": lambda: PositionalPID(Kp=0.02, Ki=5.0, Kd=0.0),
    "nnsmc": lambda: NNSMC(b_hat=500.0, k_s=20.0, lam=20.0, eta=0.5, phi=0.05, gamma=1.0),
}


def test_registry_covers_every_controller() -> None:
    assert set(INNER) == set(TRACKERS)


@pytest.mark.parametrize("name", sorted(TRACKERS))
def test_each_controller_tracks_a_step(name: str) -> None:
    y, _ = _step_response(TRACKERS[name](), n=1500)
    assert abs(y[-1] - 1.0) < 0.01
    assert np.all(np.isfinite(y))


@pytest.mark.parametrize("name", sorted(INNER))
def test_kernel_contract(name: str) -> None:
    ctl = INNER[name]()
    k = ctl.kernel
    fn, buf, ibuf = k.sample, k.buf, k.ibuf
    assert buf.dtype == np.float64 and ibuf.dtype == np.uint64
    out = np.zeros(1)
    steps = fn(buf, ibuf, np.array([0.3, 0.3, 0.3]), out)
    assert steps >= 1
    assert buf[ctl.out_slot] == out[0]  # the stored last output is where out_slot says
    ctl.reset()
    assert ctl.sample(0.3, 0.3, 0.3) == out[0]  # reset gives the same first sample


def test_unknown_parameter_is_named() -> None:
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) Kx .*known: K, zeta1"):
        PIDMC(Kx=1.0)
    with pytest.raises(ValueError, match="unknown parameter"):
        PIDMCEnps(Kx=1.0)


def test_pidmc_without_learning_is_the_normal_pid() -> None:
    frozen = PIDMC(zeta1=0.0, zeta2=0.0, zeta3=0.0, zones=0.0)
    normal = IncrementalPID()
    rng = np.random.default_rng(0)
    for _ in range(2000):
        e, de, dde = rng.normal(size=3)
        a, b = frozen.sample(e, de, dde), normal.sample(e, de, dde)
        assert math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-15)
    assert frozen.weights == (0.34, 0.32, 0.33)


def test_pidmc_first_sample_by_hand() -> None:
    """k = 0: no learning yet (x(-1) = 0), u = K (w1 de + w2 e + w3 dde) / sum|w|."""
    c = PIDMC(zones=0.0)
    u = c.sample(0.5, 0.5, 0.5)
    assert u == pytest.approx(0.02 * 0.5 * (0.34 + 0.32 + 0.33) / (0.34 + 0.32 + 0.33))
    # k = 1: the learning (27) in causal order, with sgn(u(0)) = 1 and S_um(0) = 0.495 ...
    s_um = 0.34 * 0.5 + 0.32 * 0.5 + 0.33 * 0.5
    e1, de1, dde1 = 0.4, -0.1, -0.6
    ac = -1.0 * s_um + 2.0 * e1 * 1.0
    w = [0.34 + 12 * 0.02 * 0.5 * ac, 0.32 + 3 * 0.02 * 0.5 * ac, 0.33 + 6 * 0.02 * 0.5 * ac]
    du = 0.02 * (w[0] * de1 + w[1] * e1 + w[2] * dde1) / sum(abs(x) for x in w)
    assert c.sample(e1, de1, dde1) == pytest.approx(u + du, rel=1e-12)
    assert c.weights == pytest.approx(tuple(w), rel=1e-12)


def test_zones_freeze_the_dropped_branch() -> None:
    """PD zone (|e| > M1 emax) drops and freezes I; PI zone (|e| < M2 emax) drops D."""
    c = PIDMC()
    c.sample(0.5, 0.5, 0.5)  # PID zone: gives x(k-1) and S_um for learning
    w_before = c.weights
    c.sample(1.9, 1.4, 0.9)  # N = 0.95 > M1: PD
    w_pd = c.weights
    assert w_pd[1] == w_before[1] and w_pd[0] != w_before[0] and w_pd[2] != w_before[2]
    c.sample(0.1, -1.8, -3.2)  # N = 0.05 < M2: PI
    w_pi = c.weights
    assert w_pi[2] == w_pd[2] and w_pi[0] != w_pd[0] and w_pi[1] != w_pd[1]


def test_zones_change_the_step_response() -> None:
    _, u_on = _step_response(PIDMC(), dist=True)
    _, u_off = _step_response(PIDMC(zones=0.0), dist=True)
    assert np.max(np.abs(u_on - u_off)) > 1e-4


def test_pd_zone_drops_the_integral_term() -> None:
    """In the PD zone the increment has no I part: with de = dde = 0 nothing moves."""
    c = PIDMC(zeta1=0.0, zeta2=0.0, zeta3=0.0)
    assert c.sample(1.9, 0.0, 0.0) == 0.0  # N > M1: only P (de) and D (dde) count
    c2 = PIDMC(zeta1=0.0, zeta2=0.0, zeta3=0.0, zones=0.0)
    assert c2.sample(1.9, 0.0, 0.0) > 0.0


@pytest.mark.parametrize("mode,expect_sign", [(0.0, -1.0), (1.0, -1.0), (2.0, 1.0)])
def test_sgn_approximations(mode: float, expect_sign: float) -> None:
    """The learning's P part uses S(u(k-1)): sgn, tanh or 1 (a negative u(k-1) flips it)."""
    c = PIDMC(sgn_mode=mode, sgn_gain=50.0, zones=0.0, Q=0.0, zeta2=0.0, zeta3=0.0)
    c.sample(-1.0, -1.0, 0.0)  # u(0) < 0
    w1 = c.weights[0]
    c.sample(1.0, 2.0, 2.0)  # ac = P e S: the P weight moves by zeta1 K xl(=-1) ac
    dw = c.weights[0] - w1
    assert math.copysign(1.0, -dw) == expect_sign


def test_weight_floor() -> None:
    c = PIDMC(w_floor=0.05, zones=0.0)
    rng = np.random.default_rng(2)
    for _ in range(500):
        c.sample(*rng.normal(size=3))
        assert min(c.weights) >= 0.05


def test_hebb_update_by_hand() -> None:
    h = HebbPID()
    u0 = h.sample(0.2, 0.2, 0.2)
    assert u0 == pytest.approx(0.02 * 0.2)
    # w_i += eta_i e(k) u(k-1) x_i(k-1): P uses de, I uses e, D uses dde
    e, de, dde = 0.1, -0.1, -0.3
    w = [0.1 + 0.40 * e * u0 * 0.2, 0.1 + 0.35 * e * u0 * 0.2, 0.1 + 0.40 * e * u0 * 0.2]
    du = 0.02 * (w[0] * de + w[1] * e + w[2] * dde) / sum(abs(x) for x in w)
    u1 = h.sample(e, de, dde)
    assert u1 == pytest.approx(u0 + du, rel=1e-12)
    # the state kept for the next sample: the learnt weights and x(k-1) = (e, de, dde)
    st = h.state
    assert [st["w1"], st["w2"], st["w3"]] == pytest.approx(w, rel=1e-15)
    assert (st["u"], st["xl1"], st["xl2"], st["xl3"]) == (u1, e, de, dde)
    # a third sample learns from them: w_P with de(k-1) = -0.1, w_I with e(k-1) = 0.1, ...
    e2 = 0.05
    w2 = [w[0] + 0.40 * e2 * u1 * de, w[1] + 0.35 * e2 * u1 * e, w[2] + 0.40 * e2 * u1 * dde]
    du2 = 0.02 * (w2[0] * 0.0 + w2[1] * e2 + w2[2] * 0.0) / sum(abs(x) for x in w2)
    assert h.sample(e2, 0.0, 0.0) == pytest.approx(u1 + du2, rel=1e-12)


def test_nnsmc_first_samples_by_hand() -> None:
    # The defaults (ts 1 ms, lam 10, b_hat 25, k_s 20, eta 2, phi 0.02, gamma 50, width 0.7,
    # e_ref 0.1, de_ref 2), the network's weights zero at first, on a 5 x 5 grid of centres
    # -2, -1, 0, 1, 2 in both coordinates, stored after the 11 parameters, u and the integral.
    c = NNSMC()
    ts, lam, b_hat, k_s, eta, phi, gamma, width = 1e-3, 10.0, 25.0, 20.0, 2.0, 0.02, 50.0, 0.7
    centres = np.array([-2.0, -1.0, 0.0, 1.0, 2.0])
    weights = np.zeros((5, 5))
    integral = 0.0
    for e, de in ((0.05, 0.001), (0.04, -0.0005), (-0.02, -0.002)):  # e/e_ref, de/ts/de_ref < 2
        integral += e * ts
        s = e + lam * integral
        z1, z2 = e / 0.1, de / ts / 2.0
        d = (z1 - centres[:, None]) ** 2 + (z2 - centres[None, :]) ** 2
        h = np.exp(-d / (2.0 * width * width))
        f_hat = float(np.sum(weights * h))
        weights = weights + gamma * s * h * ts
        u = (f_hat + lam * e + eta * max(-1.0, min(1.0, s / phi)) + k_s * s) / b_hat
        assert c.sample(e, de, 0.0) == pytest.approx(u, rel=1e-12)
        assert c.buf.shape == (11 + 2 + 25,)
        np.testing.assert_allclose(c.buf[13:], weights.ravel(), rtol=1e-12, atol=0.0)
        assert c.state == pytest.approx({"u": u, "integral": integral}, rel=1e-12)


def test_positional_pid_by_hand_and_clamp() -> None:
    p = PositionalPID(Kp=2.0, Ki=3.0, Kd=0.5, ts=0.01)
    assert p.sample(1.0, 1.0, 1.0) == pytest.approx(2.0 + 3.0 * 0.01 + 0.5 * 100.0)
    q = PositionalPID(u_max=1.0)
    assert q.sample(10.0, 0.0, 0.0) == 1.0
    assert q.sample(-10.0, 0.0, 0.0) == -1.0


def _nnsmc_peak_error(gamma: float) -> float:
    """x_dot = b u + f(t) with b 40% above b_hat and a drift f; peak |e| after 2 s."""
    c = NNSMC(b_hat=25.0, gamma=gamma)
    ts, x, e1 = 1e-3, 0.0, 0.0
    peak = 0.0
    for k in range(5000):
        t = k * ts
        e = 0.5 * math.sin(2 * math.pi * t) - x
        u = c.sample(e, e - e1, 0.0)
        x += ts * (35.0 * u + 2.0 * math.cos(3 * t))
        e1 = e
        if k >= 2000:
            peak = max(peak, abs(e))
    return peak


def test_nnsmc_tracks_a_first_order_plant_with_unknown_drift() -> None:
    learned = _nnsmc_peak_error(50.0)
    assert learned < 0.05
    assert learned < _nnsmc_peak_error(0.0)  # the RBF network's estimate helps


def test_nonfinite_output_is_reported() -> None:
    c = IncrementalPID(w1_0=0.0, w2_0=0.0, w3_0=0.0)  # 0/0
    with pytest.raises(FloatingPointError, match="non-finite"):
        c.sample(1.0, 1.0, 1.0)
