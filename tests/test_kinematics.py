"""The kinematic model (2), the posture error (3) and the angle wrap."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from penps_sim.robot.kinematics import (
    EULER,
    RK4,
    error_rates,
    posture_error,
    unicycle_step,
    wrap_angle,
)

angles = st.floats(-1e4, 1e4, allow_nan=False)


@settings(deadline=None)  # the first call may load the compiled function
@given(angles)
def test_wrap_angle_lands_in_half_open_interval(a: float) -> None:
    r = wrap_angle(a)
    assert -math.pi < r <= math.pi
    # It differs from a by a whole number of turns.
    turns = (a - r) / (2.0 * math.pi)
    assert abs(turns - round(turns)) < 1e-9 * max(1.0, abs(a))


def test_wrap_angle_ends() -> None:
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(3.0 * math.pi) == math.pi
    assert wrap_angle(0.25) == 0.25


coords = st.floats(-10.0, 10.0, allow_nan=False)


@settings(deadline=None)
@given(coords, coords, angles, coords, coords, angles)
def test_posture_error_is_the_reference_in_the_robot_frame(x, y, th, xr, yr, thr) -> None:
    xe, ye, the = posture_error(x, y, th, xr, yr, thr)
    # Rotating (xe, ye) back by th and adding the robot's position gives the reference position.
    assert math.isclose(x + xe * math.cos(th) - ye * math.sin(th), xr, abs_tol=1e-9)
    assert math.isclose(y + xe * math.sin(th) + ye * math.cos(th), yr, abs_tol=1e-9)
    assert -math.pi < the <= math.pi
    assert abs(math.sin(the) - math.sin(thr - th)) < 1e-9
    assert abs(math.cos(the) - math.cos(thr - th)) < 1e-9


def test_posture_error_axes() -> None:
    # Reference 1 m ahead of a robot facing +y: xe = 1 (along the heading), ye = 0.
    xe, ye, the = posture_error(0.0, 0.0, math.pi / 2, 0.0, 1.0, math.pi / 2)
    assert math.isclose(xe, 1.0) and abs(ye) < 1e-15 and the == 0.0
    # Reference to the robot's left: ye > 0.
    xe, ye, _ = posture_error(0.0, 0.0, 0.0, 0.0, 2.0, 0.0)
    assert abs(xe) < 1e-15 and math.isclose(ye, 2.0)


@settings(max_examples=50, deadline=None)
@given(st.floats(-2, 2), st.floats(-3, 3), angles)
def test_rk4_matches_the_exact_arc(v: float, w: float, th0: float) -> None:
    dt = 0.01
    state = np.array([0.3, -0.2, th0])
    unicycle_step(state, v, w, dt, RK4)
    # The exact arc, written without cancellation for small w: the chord has length
    # v dt sinc(w dt / 2) along the mid-step heading.
    h = 0.5 * w * dt
    chord = v * dt * (math.sin(h) / h if h != 0.0 else 1.0)
    xe = 0.3 + chord * math.cos(th0 + h)
    ye = -0.2 + chord * math.sin(th0 + h)
    # RK4's local error is O(dt^5 |v| |w|^4) = 1e-10 * 2 * 81 at most.
    assert abs(state[0] - xe) < 2e-8 and abs(state[1] - ye) < 2e-8
    assert math.isclose(state[2], th0 + w * dt, rel_tol=0, abs_tol=1e-12)


def test_euler_is_first_order() -> None:
    state = np.array([0.0, 0.0, 0.5])
    unicycle_step(state, 2.0, 1.0, 0.1, EULER)
    assert np.allclose(state, [0.2 * math.cos(0.5), 0.2 * math.sin(0.5), 0.6])


def test_error_rates_match_finite_differences() -> None:
    # (4) against a numerical derivative of (3) along a short exact motion.
    dt = 1e-6
    v, w, vr, wr = 0.7, -0.4, 1.1, 0.3
    robot = np.array([0.1, 0.2, 0.3])
    ref = np.array([1.0, -0.5, 1.2])
    e0 = posture_error(*robot, *ref)
    unicycle_step(robot, v, w, dt, RK4)
    unicycle_step(ref, vr, wr, dt, RK4)
    e1 = posture_error(*robot, *ref)
    rates = error_rates(*e0, v, w, vr, wr)
    for a, b, r in zip(e0, e1, rates, strict=True):
        assert abs((b - a) / dt - r) < 1e-5
