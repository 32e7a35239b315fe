"""Velocity dynamics (17)-(19) of the differential-drive robot, with its limits and disturbances.

The inner loop's plant is ``v_dot = E tau`` with ``v = [v, w]`` (linear, angular velocity) and
``tau = [tau_r, tau_l]`` (right, left wheel torques)::

    E = [[1/(m r),  1/(m r)],
         [R/(I r), -R/(I r)]]        # Table 2: m = 2, I = 0.5, R = 0.1, r = 0.04 -> [[12.5, 12.5],
                                     #                                              [5, -5]]

The inner controllers' outputs map to torques as ``tau_r = u1 + u2``, ``tau_l = u1 - u2``
(docs/paper.md: the printed (21) swaps them, which feeds w back positively). On top of the ideal
model this module adds what a real robot has:

- a torque limit per wheel (motor saturation), ``tau_max``, scaling both wheels together;
- the no-skid limit on each wheel's rim acceleration, ``|v_dot +- R w_dot| <= a_max`` (10 m/s^2,
  Sec. 2.1): when one wheel would exceed it, both wheels' accelerations are scaled by the same
  factor, so the commanded ratio of v_dot to w_dot (the direction of the push) is kept;
- parameter variations like (32): the inertia steps up by ``dI`` at ``t_I`` and the mass changes
  by ``dm`` while ``t_m0 < t < t_m1``;
- a torque disturbance ``(d_r, d_l)`` on the wheels while ``t_d0 <= t < t_d1``, plus an optional
  sinusoid ``d_amp sin(2 pi d_freq t)`` on both wheels;
- seeded Gaussian noise on the *measured* velocities (the controller sees it, the robot does not).

The helpers are inlined into the jitted loops (``inline="always"``): as separate calls, every
array argument costs reference-count updates, which made one dynamics step ~130 ns instead
of a few. Everything is in two float64 arrays so that jitted loops can take them: the
robot's physical parameters (:func:`robot_params`, slots ``M .. TAU_MAX``) and the
disturbance scenario (:func:`disturbance_params`, slots ``T_I .. NOISE_W``).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Robot parameter slots.
M, INERTIA, RADIUS, WHEEL, A_MAX, TAU_MAX = range(6)
ROBOT_NAMES: tuple[str, ...] = ("m", "I", "R", "r", "a_max", "tau_max")
#: Table 2 of the paper, the no-skid limit of Sec. 2.1 and a generous motor torque limit.
TABLE2 = {"m": 2.0, "I": 0.5, "R": 0.1, "r": 0.04, "a_max": 10.0, "tau_max": 5.0}

# Disturbance scenario slots.
T_I, D_I, T_M0, T_M1, D_M, T_D0, T_D1, D_R, D_L, D_AMP, D_FREQ, NOISE_V, NOISE_W = range(13)
DIST_NAMES: tuple[str, ...] = (
    "t_I",
    "dI",
    "t_m0",
    "t_m1",
    "dm",
    "t_d0",
    "t_d1",
    "d_r",
    "d_l",
    "d_amp",
    "d_freq",
    "noise_v",
    "noise_w",
)
_NO_DIST = {
    "t_I": math.inf,
    "dI": 0.0,
    "t_m0": math.inf,
    "t_m1": math.inf,
    "dm": 0.0,
    "t_d0": math.inf,
    "t_d1": math.inf,
    "d_r": 0.0,
    "d_l": 0.0,
    "d_amp": 0.0,
    "d_freq": 0.0,
    "noise_v": 0.0,
    "noise_w": 0.0,
}
#: The robustness scenario of (32) on the robot, plus a torque pulse and sensor noise:
#: I = 0.5 + 0.35 from t = 3 s, m = 2 + 1.25 for 6 < t < 9 s (the printed "+-" is read as a
#: load added), 0.05 N m against the right wheel for 10 <= t < 12 s, noise 0.005 m/s, 0.01 rad/s.
SCENARIO_32 = {
    "t_I": 3.0,
    "dI": 0.35,
    "t_m0": 6.0,
    "t_m1": 9.0,
    "dm": 1.25,
    "t_d0": 10.0,
    "t_d1": 12.0,
    "d_r": -0.05,
    "d_l": 0.0,
    "noise_v": 0.005,
    "noise_w": 0.01,
}


def robot_params(**overrides: float) -> np.ndarray:
    """The robot parameter array (slots :data:`ROBOT_NAMES`), Table 2 defaults."""
    values = dict(TABLE2)
    for name, value in overrides.items():
        if name not in values:
            raise ValueError(f"unknown robot parameter {name!r} (known: {', '.join(ROBOT_NAMES)})")
        x = float(value)
        if not (x > 0.0):
            raise ValueError(f"robot parameter {name} must be positive, got {value!r}")
        values[name] = x
    return np.array([values[n] for n in ROBOT_NAMES], dtype=np.float64)


def disturbance_params(scenario: str | dict[str, float] = "none", **overrides: float) -> np.ndarray:
    """The disturbance array (slots :data:`DIST_NAMES`): ``"none"``, ``"32"`` or a dict."""
    if isinstance(scenario, str):
        if scenario == "none":
            base: dict[str, float] = {}
        elif scenario == "32":
            base = dict(SCENARIO_32)
        else:
            raise ValueError(f"unknown disturbance scenario {scenario!r} (none, 32)")
    else:
        base = dict(scenario)
    base.update(overrides)
    values = dict(_NO_DIST)
    for name, value in base.items():
        if name not in values:
            raise ValueError(f"unknown disturbance {name!r} (known: {', '.join(DIST_NAMES)})")
        values[name] = float(value)
    if values["noise_v"] < 0 or values["noise_w"] < 0:
        raise ValueError("sensor noise levels must be >= 0")
    return np.array([values[n] for n in DIST_NAMES], dtype=np.float64)


def input_matrix(robot: np.ndarray) -> np.ndarray:
    """The matrix E of (19) for the nominal parameters."""
    m, inertia, big_r, r = robot[M], robot[INERTIA], robot[RADIUS], robot[WHEEL]
    a = 1.0 / (m * r)
    b = big_r / (inertia * r)
    return np.array([[a, a], [b, -b]])


@njit(cache=True, inline="always")
def torques(u1: float, u2: float, tau_max: float) -> tuple[float, float]:
    """Wheel torques ``(tau_r, tau_l)`` from the inner outputs, limited to +-tau_max.

    When one wheel would exceed the limit both are scaled by the same factor, so a large turning
    demand cannot cancel the common (forward) torque, as clamping each wheel alone would.
    """
    tr = u1 + u2
    tl = u1 - u2
    peak = max(abs(tr), abs(tl))
    if peak > tau_max:
        s = tau_max / peak
        tr *= s
        tl *= s
    return tr, tl


@njit(cache=True, inline="always")
def limit_torques(robot: np.ndarray, tau_r: float, tau_l: float) -> tuple[float, float, float]:
    """Scale both torques so the nominal model's rim accelerations stay within ``a_max``.

    This is the controller-side traction limit (it knows only the nominal m and I); returns
    ``(tau_r, tau_l, scale)``. The physics-side limit in :func:`accelerations` still applies.
    """
    r = robot[WHEEL]
    big_r = robot[RADIUS]
    vdot = (tau_r + tau_l) / (robot[M] * r)
    wdot = big_r * (tau_r - tau_l) / (robot[INERTIA] * r)
    peak = max(abs(vdot + big_r * wdot), abs(vdot - big_r * wdot))
    if peak > robot[A_MAX]:
        s = robot[A_MAX] / peak
        return tau_r * s, tau_l * s, s
    return tau_r, tau_l, 1.0


@njit(cache=True, inline="always")
def mass_inertia(robot: np.ndarray, dist: np.ndarray, t: float) -> tuple[float, float]:
    """The (possibly varied) mass and inertia at time ``t``."""
    m = robot[M]
    inertia = robot[INERTIA]
    if t >= dist[T_I]:
        inertia += dist[D_I]
    if dist[T_M0] < t < dist[T_M1]:
        m += dist[D_M]
    return m, inertia


@njit(cache=True, inline="always")
def disturbance_torque(dist: np.ndarray, t: float) -> tuple[float, float]:
    """The disturbance torques ``(d_r, d_l)`` added to the wheels at time ``t``."""
    dr = 0.0
    dl = 0.0
    if dist[T_D0] <= t < dist[T_D1]:
        dr += dist[D_R]
        dl += dist[D_L]
    if dist[D_AMP] != 0.0:
        s = dist[D_AMP] * math.sin(2.0 * math.pi * dist[D_FREQ] * t)
        dr += s
        dl += s
    return dr, dl


@njit(cache=True, inline="always")
def accelerations(
    robot: np.ndarray, dist: np.ndarray, t: float, tau_r: float, tau_l: float
) -> tuple[float, float, float]:
    """``(v_dot, w_dot, scale)`` from wheel torques: (18)-(19) with the rim acceleration limit.

    ``scale`` (<= 1) is the factor the no-skid limit applied to both wheels (1 when inactive).
    """
    m, inertia = mass_inertia(robot, dist, t)
    dr, dl = disturbance_torque(dist, t)
    tr = tau_r + dr
    tl = tau_l + dl
    r = robot[WHEEL]
    big_r = robot[RADIUS]
    vdot = (tr + tl) / (m * r)
    wdot = big_r * (tr - tl) / (inertia * r)
    # Rim accelerations of the right and left wheels; scale both so the larger meets a_max.
    peak = max(abs(vdot + big_r * wdot), abs(vdot - big_r * wdot))
    scale = 1.0
    a_max = robot[A_MAX]
    if peak > a_max:
        scale = a_max / peak
        vdot *= scale
        wdot *= scale
    return vdot, wdot, scale


@njit(cache=True, inline="always")
def velocity_step(
    vel: np.ndarray,
    robot: np.ndarray,
    dist: np.ndarray,
    t: float,
    tau_r: float,
    tau_l: float,
    dt: float,
) -> float:
    """Advance ``vel = [v, w]`` in place by one Euler step of ``dt``; returns the limit scale."""
    vdot, wdot, scale = accelerations(robot, dist, t, tau_r, tau_l)
    vel[0] += vdot * dt
    vel[1] += wdot * dt
    return scale


@njit(cache=True, inline="always")
def measure(v: float, w: float, dist: np.ndarray) -> tuple[float, float]:
    """Measured velocities: the true ones plus Gaussian noise (numba's seeded generator)."""
    if dist[NOISE_V] > 0.0:
        v += dist[NOISE_V] * np.random.standard_normal()
    if dist[NOISE_W] > 0.0:
        w += dist[NOISE_W] * np.random.standard_normal()
    return v, w


@njit(cache=True)
def seed_noise(seed: int) -> None:
    """Seed the generator :func:`measure` draws from (numba keeps its own, per thread)."""
    np.random.seed(seed)
