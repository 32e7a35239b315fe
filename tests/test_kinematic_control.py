"""The kinematic controllers: Lyapunov decrease (5), convergence, the sliding dynamics (12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from penps_sim.control import kinematic as kc
from penps_sim.loops.track import run_kinematic
from penps_sim.world import trajectories as tr


def constant_twist(vr: float, wr: float, T: float, dt: float) -> tr.Reference:
    """The exact reference for constant (vR, omegaR) from the origin heading 0."""
    t = np.arange(int(round(T / dt)) + 1) * dt
    th = wr * t
    if abs(wr) > 1e-9:
        x = vr / wr * np.sin(th)
        y = vr / wr * (1.0 - np.cos(th))
    else:
        x, y = vr * t, np.zeros_like(t)
    n = t.shape[0]
    return tr.Reference(t, x, y, th, np.full(n, vr), np.full(n, wr), np.zeros(n), dt, "twist")


def pose_with_error(ref: tr.Reference, xe: float, ye: float, the: float) -> tuple[float, ...]:
    """The robot pose whose posture error (3) against the reference's first pose is given."""
    xr, yr, thr = ref.pose(0)
    th = thr - the
    c, s = math.cos(th), math.sin(th)
    return (xr - (c * xe - s * ye), yr - (s * xe + c * ye), th)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    xe0=st.floats(-1.5, 1.5),
    ye0=st.floats(-1.5, 1.5),
    the0=st.floats(-3.0, 3.0),
    k1=st.floats(0.5, 10.0),
    k2=st.floats(0.5, 10.0),
    k3=st.floats(0.5, 10.0),
    vr=st.floats(0.2, 2.0),
    wr=st.floats(-2.0, 2.0),
)
def test_classic_lyapunov_never_increases(xe0, ye0, the0, k1, k2, k3, vr, wr) -> None:
    dt = 1e-4
    ref = constant_twist(vr, wr, 2.0, dt)
    params = kc.default_params("classic", k1=k1, k2=k2, k3=k3)
    run = run_kinematic(ref, "classic", params, initial_pose=pose_with_error(ref, xe0, ye0, the0))
    xe, ye, the, v, w = run.xe, run.ye, run.the, run.v, run.w
    V = 0.5 * (xe**2 + ye**2) + (1.0 - np.cos(the)) / k2
    dV = np.diff(V)
    # In continuous time dV/dt = -k1 xe^2 - (k3 vR / k2) sin^2(the) <= 0. The simulation holds
    # (v, w) over each step (and integrates by Euler), so one step changes V by
    # dt * dV/dt(t_k) + R_k with |R_k| <= dt^2/2 * max |V''| over the step, V'' taken with the
    # command held. With (4): V'' = xe'^2 + ye'^2 + xe xe'' + ye ye'' + cos(the) the'^2 / k2,
    # xe'' = ye' w - vR sin(the) the', ye'' = -xe' w + vR cos(the) the', the'' = 0, which we
    # bound at t_k by absolute values; a factor 2 covers its change within the step (< 1% at
    # dt = 1e-4). Euler also cuts the held command's arc by a chord, off by at most
    # dt^2/2 |v w| in position, which moves V by at most that times |(xe, ye)| (again x2).
    # 1e-13 covers rounding in V.
    xd = ye * w - v + vr * np.cos(the)
    yd = -xe * w + vr * np.sin(the)
    td = wr - w
    bound = (
        xd**2
        + yd**2
        + np.abs(xe) * (np.abs(yd * w) + vr * np.abs(td))
        + np.abs(ye) * (np.abs(xd * w) + vr * np.abs(td))
        + td**2 / k2
    )
    chord = np.abs(v * w) * np.hypot(xe, ye)
    tol = dt * dt * (bound + chord)[:-1] + 1e-13
    assert np.all(dV <= tol), f"V rose by {np.max(dV - tol):.3g} beyond the bound"
    if V[0] > 1e-6:
        assert V[-1] < V[0]


SMALL_ERRORS = [(0.1, -0.1, 0.1), (-0.15, 0.05, -0.2)]
TRAJECTORIES = ["circle", "circle-lateral", "sine", "figure-eight", "line"]


@pytest.mark.parametrize("name", TRAJECTORIES)
@pytest.mark.parametrize("kind", list(kc.KINDS))
@pytest.mark.parametrize("err", SMALL_ERRORS)
def test_all_controllers_converge_from_small_errors(name: str, kind: str, err) -> None:
    ref = tr.by_name(name, T=8.0)
    run = run_kinematic(ref, kind, initial_pose=pose_with_error(ref, *err))
    assert not run.diverged
    norm = np.sqrt(run.xe**2 + run.ye**2 + run.the**2)
    last_second = norm[-1000:]
    # From an error of ~0.17-0.25 every law brings the error down to the O(dt) offset that the
    # sampled Euler loop keeps on a curved path (below 1e-3 at dt = 1 ms).
    assert np.max(last_second) < 2e-3, f"{kind} on {name}: {np.max(last_second):.3g}"
    assert np.max(last_second) < 0.02 * norm[0]


def _s_rates(name: str, dt: float) -> tuple[float, float, int, int]:
    """Max |ds/dt (numerical) - rhs of (12)| for s1 and s2 where law (9) is not regularised."""
    ref = tr.by_name(name, dt=dt, T=3.0)
    p = kc.default_params("feedforward", singular="clamp")  # exact (9) wherever |ye| >= eps
    run = run_kinematic(ref, "feedforward", p)
    eta, kap, mu, eps, floor = 0.01, 5.0, 0.6, p[kc.EPS], p[kc.FLOOR]
    xe, ye, the, vr = run.xe, run.ye, run.the, ref.v
    s1 = xe * ye
    s2 = the + np.arctan(vr * ye)

    def rhs(s: np.ndarray) -> np.ndarray:  # (12)
        return -eta * 2.0 / mu * np.tanh(0.5 * mu * s) - kap * s

    d1 = np.diff(s1) / dt - rhs(s1[:-1])
    d2 = np.diff(s2) / dt - rhs(s2[:-1])
    den = 1.0 + vr / (1.0 + (vr * ye) ** 2) * xe
    # Not regularised over the whole step: |ye| >= eps for s1 (s1's equation holds whatever
    # wf is), the denominator not floored for s2, and no wrap of the in between.
    ok1 = (np.abs(ye[:-1]) >= eps) & (np.abs(ye[1:]) >= eps)
    ok2 = (np.abs(den[:-1]) >= floor) & (np.abs(den[1:]) >= floor)
    ok2 &= np.abs(np.diff(the)) < math.pi
    return float(np.max(np.abs(d1[ok1]))), float(np.max(np.abs(d2[ok2]))), ok1.sum(), ok2.sum()


@pytest.mark.parametrize("name", ["circle", "circle-lateral", "sine"])
def test_feedforward_law_makes_s_follow_12(name: str) -> None:
    # The law sets ds/dt = rhs(s) exactly at each sample; holding (v, w) for a step makes the
    # forward difference differ by O(dt). So the mismatch must be small and shrink like dt.
    a1, a2, n1, n2 = _s_rates(name, 1e-3)
    b1, b2, m1, m2 = _s_rates(name, 1e-4)
    assert n1 > 100 and n2 > 1000 and m1 > 1000 and m2 > 10000
    assert b1 < 0.05 and b2 < 0.05
    # First order: ten times smaller dt, about ten times smaller mismatch.
    assert b1 < a1 / 7.0 and b2 < a2 / 7.0


def test_analytic_limits_are_finite_and_continuous_at_ye_zero() -> None:
    p = kc.default_params("feedforward")
    at0 = kc.feedforward(0.8, 0.0, 0.3, 1.0, 0.5, 0.1, p)
    near = kc.feedforward(0.8, 1e-9, 0.3, 1.0, 0.5, 0.1, p)
    assert all(math.isfinite(c) for c in at0)
    assert at0 == pytest.approx(near, abs=1e-6)
    # The limits equal the regularised terms far from the singularity.
    q = kc.default_params("feedforward", limits=0.0, eps=1e-9)
    far = kc.feedforward(0.8, 0.7, 0.3, 1.0, 0.5, 0.1, p)
    far_q = kc.feedforward(0.8, 0.7, 0.3, 1.0, 0.5, 0.1, q)
    assert far[1] == far_q[1]
    # Only the singular term differs: by the damping factor ye^2/(ye^2 + eps^2).
    assert far[0] == pytest.approx(far_q[0], rel=0.05)


def test_denominator_floor_keeps_sign() -> None:
    # 1 + phi_y xe with vR = 1, ye = 0: 1 + xe. xe = -1.05 gives -0.05, floored to -0.1.
    p = kc.default_params("feedforward")
    xe, ye, the, vr, wr = -1.05, 0.0, 0.2, 1.0, 0.4
    _, wf = kc.feedforward(xe, ye, the, vr, wr, 0.0, p)
    num = wr + vr * math.sin(the) + kc.sig(the, 0.6) * 0.01 + 5.0 * the
    assert wf == pytest.approx(num / -0.1)
    p0 = kc.default_params("feedforward", floor=0.0)
    assert kc.feedforward(xe, ye, the, vr, wr, 0.0, p0)[1] == pytest.approx(num / -0.05)


def test_integrated_is_feedforward_plus_feedback_14() -> None:
    p = kc.default_params("integrated")
    e = (0.3, -0.4, 0.5, 1.2, 0.7, 0.2)
    vf, wf = kc.control(kc.FEEDFORWARD, *e, p)
    v, w = kc.control(kc.INTEGRATED, *e, p)
    xe, ye, the, vr = e[0], e[1], e[2], e[3]
    assert v == pytest.approx(vf + 4.0 * xe)
    assert w == pytest.approx(wf + 6.0 * vr * ye * math.sin(the) / the + 4.0 * the)


def test_params_by_name_and_errors() -> None:
    p = kc.default_params("classic", k1=2.0, singular="raw")
    assert kc.params_dict(p)["k1"] == 2.0 and p[kc.SINGULAR] == kc.SINGULAR_RAW
    assert kc.params_dict(kc.default_params())["eps"] == 0.1
    with pytest.raises(ValueError, match="unknown controller parameter"):
        kc.default_params("classic", k9=1.0)
    with pytest.raises(ValueError, match="unknown kinematic controller"):
        kc.default_params("fancy")
    with pytest.raises(ValueError, match="positive"):
        kc.default_params("feedforward", mu1=0.0)


def test_raw_singularity_is_reported_not_hidden() -> None:
    # As printed, (9) divides by ye = 0 at the circle's start: the run stops as diverged.
    ref = tr.circle(T=1.0)
    run = run_kinematic(ref, "feedforward", kc.default_params("feedforward", singular="raw"))
    assert run.diverged and run.n_valid == 0 and math.isinf(run.ise)


def _reach(s: float) -> float:
    """The right-hand side of (12) with the paper's constants: -(eta sig(s) + kappa s)."""
    return -(0.01 * kc.sig(s, 0.6) + 5.0 * s)


@settings(max_examples=200, deadline=None)
@given(
    xe=st.floats(-3.0, 3.0),
    ye=st.floats(-3.0, 3.0).filter(lambda y: abs(y) >= 0.1),
    the=st.floats(-3.1, 3.1),
    vr=st.floats(0.1, 3.0),
    wr=st.floats(-3.0, 3.0),
    vrdot=st.floats(-2.0, 2.0),
)
def test_feedforward_solves_8_exactly_where_not_regularised(xe, ye, the, vr, wr, vrdot) -> None:
    # Put (vf, wf) into the error dynamics (4) and differentiate (11) along them: the result
    # must be (12) exactly (to rounding) wherever |ye| >= eps and 1 + phi_y xe is not floored.
    from penps_sim.robot.kinematics import error_rates

    p = kc.default_params("feedforward", singular="clamp")
    q = 1.0 + (vr * ye) ** 2
    phi_y, phi_v = vr / q, ye / q
    assume(abs(1.0 + phi_y * xe) >= 0.1)
    vf, wf = kc.feedforward(xe, ye, the, vr, wr, vrdot, p)
    dxe, dye, dthe = error_rates(xe, ye, the, vf, wf, vr, wr)
    s1, s2 = kc.sliding_surface(xe, ye, the, vr)
    ds1 = dxe * ye + xe * dye
    ds2 = dthe + phi_v * vrdot + phi_y * dye
    scale = 1.0 + abs(vf) + abs(wf) + abs(xe * wf)  # rounding grows with the terms' size
    assert ds1 == pytest.approx(_reach(s1), abs=1e-12 * scale * (1 + abs(xe) + abs(ye)) ** 2)
    assert ds2 == pytest.approx(_reach(s2), abs=1e-12 * scale * (1 + abs(xe)) * 10)


def _law_by_hand(
    kind: str, xe: float, ye: float, the: float, vr: float, wr: float, vrdot: float
) -> tuple[float, float]:
    """The three laws written out from docs/paper.md with the default constants and options
    (k = 4, 6, 4; eta = 0.01, kappa = 5, mu = 0.6; the 1/ye term damped by ye/(ye^2 + 0.1^2),
    eta1 sig(s1)/ye and kappa1 s1/ye by their limits, |1 + phi_y xe| floored at 0.1)."""
    if kind == "classic":  # (5)
        return vr * math.cos(the) + 4.0 * xe, wr + vr * (6.0 * ye + 4.0 * math.sin(the))
    q = 1.0 + (vr * ye) ** 2
    phi_y, phi_v = vr / q, ye / q
    s1, s2 = xe * ye, the + math.atan(vr * ye)
    den = 1.0 + phi_y * xe
    if abs(den) < 0.1:
        den = math.copysign(0.1, den)
    sig2 = 2.0 / 0.6 * math.tanh(0.3 * s2)
    wf = (wr + phi_v * vrdot + phi_y * vr * math.sin(the) + 0.01 * sig2 + 5.0 * s2) / den
    z = 0.3 * s1  # eta1 sig(s1)/ye = eta1 xe tanh(z)/z
    tanhc = math.tanh(z) / z if z != 0.0 else 1.0
    damped = xe * (vr * math.sin(the) - xe * wf) * ye / (ye * ye + 0.01)
    vf = ye * wf + vr * math.cos(the) + damped + 0.01 * xe * tanhc + 5.0 * xe
    if kind == "feedforward":  # (9)
        return vf, wf
    sinc = math.sin(the) / the if the != 0.0 else 1.0  # (10) = (9) + (14)
    return vf + 4.0 * xe, wf + 6.0 * vr * ye * sinc + 4.0 * the


@pytest.mark.parametrize("kind", list(kc.KINDS))
@pytest.mark.parametrize("method", ["euler", "rk4"])
def test_compiled_loop_equals_the_public_functions_step_by_step(kind: str, method: str) -> None:
    # The loop shares sin/cos between (3), the law and Euler's step for speed; it must give
    # what posture_error, control and unicycle_step give one step at a time.
    # The reference law is the test's own transcription of (5), (9), (10) (_law_by_hand), not
    # penps_sim.control.kinematic, so the loop is not compared with itself.
    from penps_sim.robot.kinematics import METHODS, posture_error, unicycle_step

    ref = tr.figure_eight(T=2.0)
    run = run_kinematic(ref, kind, method=method)
    state = np.array(ref.initial_pose)
    for k in range(ref.n):
        e = posture_error(*state, *ref.pose(k))
        v, w = _law_by_hand(kind, *e, ref.v[k], ref.w[k], ref.vdot[k])
        assert (run.xe[k], run.ye[k], run.the[k]) == pytest.approx(e, abs=1e-9)
        assert (run.v[k], run.w[k]) == pytest.approx((v, w), rel=1e-9, abs=1e-9)
        unicycle_step(state, v, w, ref.dt, METHODS[method])


def test_rk4_removes_the_euler_offset_on_a_circle() -> None:
    # Holding (vR, omegaR) the Euler step cuts the circle's chord, which leaves an O(dt)
    # steady error; RK4 integrates the arc (almost) exactly, so the error goes to ~0.
    ref = tr.circle()
    euler = run_kinematic(ref, "classic", method="euler")
    rk4 = run_kinematic(ref, "classic", method="rk4")
    e_euler = math.hypot(euler.xe[-1], euler.ye[-1])
    e_rk4 = math.hypot(rk4.xe[-1], rk4.ye[-1])
    assert 1e-4 < e_euler < 1e-3 and e_rk4 < 1e-7


def test_feedforward_vrdot_term_pinned_on_the_figure_eight() -> None:
    # The figure-eight's speed changes (|dvR/dt| up to 0.65 m/s^2), so the phi_v vR' term of
    # (9) shapes the heading error once the start-up transient is over. Measured rms of it
    # after the first quarter: 6.914e-4 rad; with vR' taken as 0 it is 5.80e-4, with its
    # sign flipped 4.90e-4. The run is deterministic: a 5% band is wide for rounding
    # differences and excludes both wrong laws.
    import dataclasses

    ref = tr.figure_eight(T=20.0)

    def late_rms(r: tr.Reference) -> float:
        run = run_kinematic(r, "feedforward")
        tail = run.the[len(run.the) // 4 :]
        return float(np.sqrt(np.mean(tail * tail)))

    assert late_rms(ref) == pytest.approx(6.914e-4, rel=0.05)
    assert late_rms(dataclasses.replace(ref, vdot=0.0 * ref.vdot)) < 0.9 * 6.914e-4
    assert late_rms(dataclasses.replace(ref, vdot=-ref.vdot)) < 0.8 * 6.914e-4


def test_law_helpers_at_their_edges() -> None:
    # the series branches, checked against the closed forms where both are exact to rounding
    for z in (1e-5, -3e-5, 9e-5):
        assert kc._tanhc(z) == pytest.approx(math.tanh(z) / z, rel=1e-15, abs=0.0)
    # the sliding-mode clamp of 1/ye (not the default): |ye| floored at eps, sign kept
    clamp = kc.SINGULAR_CLAMP
    assert kc._over_ye(1.0, 0.05, 0.1, clamp) == pytest.approx(10.0)
    assert kc._over_ye(1.0, -0.05, 0.1, clamp) == pytest.approx(-10.0)
    assert kc._over_ye(1.0, 0.0, 0.1, clamp) == pytest.approx(10.0)
    assert kc._over_ye(1.0, 0.5, 0.1, clamp) == pytest.approx(2.0)
    # the damped 1/ye (the default) with eps = 0 (`--eps 0`) at ye = 0 exactly: 0 (the
    # term's value as ye -> 0 along the damping), not 0/0 and not any other number
    damped = kc.SINGULAR_DAMPED
    assert kc._over_ye(3.0, 0.0, 0.0, damped) == 0.0
    assert kc._over_ye(3.0, 0.5, 0.0, damped) == pytest.approx(6.0)  # eps = 0: plain 1/ye
    # V of (5): (xe^2 + ye^2)/2 + (1 - cos(the))/k2 = 2.5 + 1/6 at (1, 2, pi/2), k2 = 6, and
    # 2.5 + 0.5/6 at the = pi/3 (where cos(the) = 1/2 tells 1 - cos from 1 + cos)
    assert kc.lyapunov_classic(1.0, 2.0, math.pi / 2, 6.0) == pytest.approx(2.5 + 1.0 / 6.0)
    assert kc.lyapunov_classic(1.0, 2.0, math.pi / 3, 6.0) == pytest.approx(2.5 + 0.5 / 6.0)
    assert kc.lyapunov_classic(0.0, 0.0, 0.0, 6.0) == 0.0  # zero at zero error


def test_integrated_law_near_zero_heading_error() -> None:
    # sin(the)/the by its series for |the| <= 1e-6: the same as the closed form there
    p = kc.default_params("integrated")
    for the in (1e-7, -5e-7):
        v, w = kc.control(kc.INTEGRATED, 0.1, 0.2, the, 1.0, 0.5, 0.3, p)
        assert (v, w) == pytest.approx(_law_by_hand("integrated", 0.1, 0.2, the, 1.0, 0.5, 0.3))


def test_feedforward_without_the_limits() -> None:
    # limits = 0: eta1 sig(s1) + kappa1 s1 go through the damped 1/ye with the singular term
    p = kc.default_params("feedforward", limits=False)
    xe, ye, the, vr, wr, vrdot = 0.3, 0.2, 0.1, 1.0, 0.5, 0.4
    vf, wf = kc.feedforward(xe, ye, the, vr, wr, vrdot, p)
    _, wf_hand = _law_by_hand("feedforward", xe, ye, the, vr, wr, vrdot)
    s1 = xe * ye
    num = xe * (vr * math.sin(the) - xe * wf_hand) + 0.01 * 2 / 0.6 * math.tanh(0.3 * s1) + 5 * s1
    vf_hand = ye * wf_hand + vr * math.cos(the) + num * ye / (ye * ye + 0.01)
    assert (vf, wf) == pytest.approx((vf_hand, wf_hand), rel=1e-12)
