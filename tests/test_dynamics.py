"""Robot velocity dynamics (18)-(19): E, the sign of (21), the rim acceleration limit, (32)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from penps_sim.robot import dynamics as dyn

ROBOT = dyn.robot_params()
NONE = dyn.disturbance_params()


def test_table2_input_matrix() -> None:
    np.testing.assert_allclose(dyn.input_matrix(ROBOT), [[12.5, 12.5], [5.0, -5.0]])


def test_sign_of_21_gives_negative_feedback_on_w() -> None:
    # u2 > 0 (the w controller asks for more w) must raise w: tau_r = u1 + u2, tau_l = u1 - u2.
    tr, tl = dyn.torques(0.0, 0.01, 5.0)
    assert (tr, tl) == (0.01, -0.01)
    vdot, wdot, scale = dyn.accelerations(ROBOT, NONE, 0.0, tr, tl)
    assert vdot == pytest.approx(0.0) and wdot == pytest.approx(5.0 * 0.02) and scale == 1.0
    vdot, wdot, _ = dyn.accelerations(ROBOT, NONE, 0.0, *dyn.torques(0.01, 0.0, 5.0))
    assert vdot == pytest.approx(12.5 * 0.02) and wdot == pytest.approx(0.0)


def test_torque_clamp() -> None:
    assert dyn.torques(1.0, 2.0, 5.0) == (3.0, -1.0)
    assert dyn.torques(4.0, 6.0, 5.0) == pytest.approx((5.0, -1.0))  # both scaled by 1/2
    assert dyn.torques(-4.0, 1.0, 5.0) == pytest.approx((-3.0, -5.0))


torque = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(torque, torque)
def test_rim_acceleration_limit_scales_both_wheels(tr: float, tl: float) -> None:
    vdot, wdot, scale = dyn.accelerations(ROBOT, NONE, 0.0, tr, tl)
    big_r = ROBOT[dyn.RADIUS]
    rims = (abs(vdot + big_r * wdot), abs(vdot - big_r * wdot))
    assert max(rims) <= ROBOT[dyn.A_MAX] * (1 + 1e-12)
    # Both wheels are scaled by the same factor: the unlimited accelerations times scale.
    free_v = (tr + tl) / (ROBOT[dyn.M] * ROBOT[dyn.WHEEL])
    free_w = big_r * (tr - tl) / (ROBOT[dyn.INERTIA] * ROBOT[dyn.WHEEL])
    assert vdot == pytest.approx(scale * free_v, abs=1e-12)
    assert wdot == pytest.approx(scale * free_w, abs=1e-12)
    if scale < 1.0:
        assert max(rims) == pytest.approx(ROBOT[dyn.A_MAX])
    # The controller-side limiter with the nominal model gives the same scale.
    _, _, s2 = dyn.limit_torques(ROBOT, tr, tl)
    assert s2 == pytest.approx(scale)


def test_parameter_variations_like_32() -> None:
    d = dyn.disturbance_params("32")
    assert dyn.mass_inertia(ROBOT, d, 2.9) == (2.0, 0.5)
    assert dyn.mass_inertia(ROBOT, d, 3.0) == (2.0, pytest.approx(0.85))
    assert dyn.mass_inertia(ROBOT, d, 7.0) == (pytest.approx(3.25), pytest.approx(0.85))
    assert dyn.mass_inertia(ROBOT, d, 9.0) == (2.0, pytest.approx(0.85))
    # Heavier robot: the same torque accelerates it less.
    a0 = dyn.accelerations(ROBOT, d, 5.0, 0.01, 0.01)[0]
    a1 = dyn.accelerations(ROBOT, d, 7.0, 0.01, 0.01)[0]
    assert a1 == pytest.approx(a0 * 2.0 / 3.25)


def test_torque_disturbance_window_and_sinusoid() -> None:
    d = dyn.disturbance_params(t_d0=1.0, t_d1=2.0, d_r=0.1, d_l=-0.2, d_amp=0.05, d_freq=1.0)
    assert dyn.disturbance_torque(d, 0.25) == pytest.approx((0.05, 0.05))
    assert dyn.disturbance_torque(d, 1.0) == pytest.approx((0.1, -0.2))
    assert dyn.disturbance_torque(d, 2.0) == pytest.approx((0.0, 0.0), abs=1e-12)


def test_sensor_noise_is_seeded() -> None:
    d = dyn.disturbance_params(noise_v=0.1, noise_w=0.2)

    def draw(seed: int) -> list[tuple[float, float]]:
        dyn.seed_noise(seed)
        return [dyn.measure(1.0, 2.0, d) for _ in range(200)]

    a, b, c = draw(3), draw(3), draw(4)
    assert a == b and a != c
    arr = np.array(a)
    assert abs(arr[:, 0].mean() - 1.0) < 0.03 and 0.07 < arr[:, 0].std() < 0.13
    assert dyn.measure(1.0, 2.0, NONE) == (1.0, 2.0)


def test_bad_parameters_are_clear_errors() -> None:
    with pytest.raises(ValueError, match="unknown robot parameter 'mass'"):
        dyn.robot_params(mass=3)
    with pytest.raises(ValueError, match="must be positive"):
        dyn.robot_params(m=0)
    with pytest.raises(ValueError, match="unknown disturbance scenario"):
        dyn.disturbance_params("33")
    with pytest.raises(ValueError, match="unknown disturbance 'noise'"):
        dyn.disturbance_params(noise=1)
