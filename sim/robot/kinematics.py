"""Kinematic model (2) of the differential-drive robot and the posture error (3).

The robot's pose is ``state = [x, y, theta]`` (a float64 array of length 3, updated in place)
driven by the linear and angular velocities ``(v, w)``:
``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = w``.

Every function here is compiled with numba so that a simulator's own ``@njit`` loop can call
it with no allocation per step; they also work from plain Python.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: Integration methods for :func:`unicycle_step` (integers so jitted loops can take them).
EULER = 0
RK4 = 1
#: CLI / API names of the integration methods.
METHODS = {"euler": EULER, "rk4": RK4}

_TWO_PI = 2.0 * math.pi


@njit(cache=True, error_model="numpy")
def wrap_angle(a: float) -> float:
    """Wrap an angle to the half-open interval (-pi, pi]."""
    if -math.pi < a <= math.pi:
        return a  # the common case, returned exactly
    r = a - _TWO_PI * math.ceil((a - math.pi) / _TWO_PI)
    if r > math.pi:  # guards against rounding at the interval's ends
        r -= _TWO_PI
    elif r <= -math.pi:
        r += _TWO_PI
    return r


@njit(cache=True, error_model="numpy")
def posture_error(
    x: float, y: float, th: float, xr: float, yr: float, thr: float
) -> tuple[float, float, float]:
    """Posture error (3) in the robot's frame: ``(xe, ye, the)``, ``the`` wrapped to (-pi, pi].

    ``xe`` is the error along the robot's heading, ``ye`` across it.
    """
    dx = xr - x
    dy = yr - y
    c = math.cos(th)
    s = math.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(thr - th)


@njit(cache=True, error_model="numpy")
def unicycle_step(state: np.ndarray, v: float, w: float, dt: float, method: int = EULER) -> None:
    """Advance ``state = [x, y, theta]`` in place by one step of ``dt`` with ``(v, w)`` held.

    ``method`` is :data:`EULER` (the paper's choice, docs/paper.md) or :data:`RK4`. The inputs are
    held constant over the step (zero-order hold), as a sampled controller applies them.
    """
    x = state[0]
    y = state[1]
    th = state[2]
    if method == RK4:
        # With v, w constant only theta's evolution couples the equations.
        h2 = 0.5 * dt
        c1 = math.cos(th)
        s1 = math.sin(th)
        c2 = math.cos(th + h2 * w)
        s2 = math.sin(th + h2 * w)
        c4 = math.cos(th + dt * w)
        s4 = math.sin(th + dt * w)
        # Stages 2 and 3 see the same theta (theta's rate does not depend on the state).
        state[0] = x + dt * v * (c1 + 4.0 * c2 + c4) / 6.0
        state[1] = y + dt * v * (s1 + 4.0 * s2 + s4) / 6.0
        state[2] = th + dt * w
    else:
        state[0] = x + dt * v * math.cos(th)
        state[1] = y + dt * v * math.sin(th)
        state[2] = th + dt * w


@njit(cache=True, error_model="numpy")
def error_rates(
    xe: float, ye: float, the: float, v: float, w: float, vr: float, wr: float
) -> tuple[float, float, float]:
    """Right-hand side of the error dynamics (4): ``(xe', ye', the')``."""
    return ye * w - v + vr * math.cos(the), -xe * w + vr * math.sin(the), wr - w
