"""Plants of the inner-loop experiments (Sec. 4.2) and their jitted closed loops.

- The delayed discrete plant of the classic single-neuron PID example (docs/paper.md):
  ``y(k) = 0.368 y(k-1) + 0.26 y(k-2) + u(k-6) + 0.632 u(k-7)``, sample time 1 ms, with the
  output disturbances d1 (0.7 for 200 < k < 400) and d2 (0.57 at k = 700) added to the
  measured output.
- The servo ``I theta_dd = u - F`` with LuGre friction (docs/paper.md's standard form):
  ``z_dot = v - s0 |v| z / g(v)``, ``g(v) = Fc + (Fs - Fc) exp(-(v/Vs)^2)``,
  ``F = s0 z + s1 z_dot + beta v``; the stiff state z is integrated with RK4 sub-steps.
- The robot's velocity dynamics (18)-(19) per channel, ``v_dot = 2 u1 / (m r)``,
  ``w_dot = 2 R u2 / (I r)`` (tau_r = u1 + u2, tau_l = u1 - u2), with the variations (32):
  I = 0.5 + 0.35 from t = 3 s, m = 2 + 1.25 sin(2 pi t) while 6 < t < 9 s (the printed
  "2 +- 1.25" read as a 1 Hz swing between 0.75 and 3.25 kg).

Each ``run_*`` function takes an inner controller's kernel fields (``sample, buf, ibuf``, see
:mod:`penps_sim.control.inner`) and runs one ``@njit`` loop, so one compiled loop runs any
controller, the compiled membrane model included; :func:`penps_sim.control.kernels.specialise`
compiles the loop with the controller's ``sample`` as a direct call, cached on disk for every later
process. They return 0, or the sample index + 1 at which the controller failed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from penps_sim.control.kernels import specialise

#: Coefficients of the delayed plant: y(k) = A1 y(k-1) + A2 y(k-2) + B6 u(k-6) + B7 u(k-7).
DELAYED = {"a1": 0.368, "a2": 0.26, "b6": 1.0, "b7": 0.632}
#: Table 2 and the LuGre constants of Sec. 4.2 (docs/paper.md).
LUGRE = {
    "inertia": 1.0,
    "sigma0": 230.0,
    "sigma1": 2.0,
    "beta": 0.025,
    "vs": 0.03,
    "fc": 0.24,
    "fs": 0.37,
}
ROBOT = {"m": 2.0, "I": 0.5, "R": 0.1, "r": 0.04}


def step_disturbance(n: int) -> np.ndarray:
    """d1 + d2 of the step test: 0.7 for 200 < k < 400, 0.57 at k = 700 (n samples)."""
    d = np.zeros(n)
    k = np.arange(n)
    d[(k > 200) & (k < 400)] += 0.7
    if n > 700:
        d[700] += 0.57
    return d


@njit(cache=True, inline="always")
def _scaled_inputs(inp: np.ndarray, e: float, de: float, dde: float, scale: np.ndarray) -> None:
    """The controller's inputs [e, de, dde], each times its ``scale`` entry."""
    inp[0] = e * scale[0]
    inp[1] = de * scale[1]
    inp[2] = dde * scale[2]


def run_delayed(
    sample: Any,
    buf: np.ndarray,
    ibuf: np.ndarray,
    ref: np.ndarray,
    dist: np.ndarray,
    y_out: np.ndarray,
    u_out: np.ndarray,
    e_out: np.ndarray,
    in_scale: np.ndarray,
) -> int:
    """The delayed plant in closed loop with one controller over ``len(ref)`` samples.

    Sample k: y(k) from the past; the measured output y(k) + dist(k); e(k) = ref(k) - measured;
    the controller gets [e, de, dde] (each times ``in_scale``) and gives u(k). ``y_out`` holds
    the measured output, ``e_out`` the error.
    """
    loop = specialise(_delayed_loop, {"sample": sample})
    return int(loop(buf, ibuf, ref, dist, y_out, u_out, e_out, in_scale))


@njit(cache=True, inline="always")  # specialised per controller (penps_sim.control.kernels)
def _delayed_loop(sample, buf, ibuf, ref, dist, y_out, u_out, e_out, in_scale):
    a1, a2, b6, b7 = 0.368, 0.26, 1.0, 0.632
    n = ref.shape[0]
    uh = np.zeros(8)  # uh[j] = u(k - j)
    y1 = 0.0
    y2 = 0.0
    e1 = 0.0
    de1 = 0.0
    inp = np.zeros(3)
    out = np.zeros(1)
    for k in range(n):
        y = a1 * y1 + a2 * y2 + b6 * uh[6] + b7 * uh[7]
        ym = y + dist[k]
        e = ref[k] - ym
        de = e - e1
        dde = de - de1
        _scaled_inputs(inp, e, de, dde, in_scale)
        if sample(buf, ibuf, inp, out) < 0:
            return k + 1
        for j in range(7, 0, -1):
            uh[j] = uh[j - 1]
        uh[1] = out[0]  # u(k) is u(k-1) at the next sample
        uh[0] = 0.0
        y_out[k] = ym
        u_out[k] = out[0]
        e_out[k] = e
        y2 = y1
        y1 = y
        e1 = e
        de1 = de
    return 0


@njit(cache=True, inline="always")
def _lugre_deriv(v: float, z: float, u: float, p: np.ndarray) -> tuple[float, float, float, float]:
    inertia, s0, s1, beta, vs, fc, fs = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    g = fc + (fs - fc) * math.exp(-(v / vs) * (v / vs))
    zd = v - s0 * abs(v) * z / g
    f = s0 * z + s1 * zd + beta * v
    return v, (u - f) / inertia, zd, f


@njit(cache=True)
def lugre_step(state: np.ndarray, u: float, dt: float, substeps: int, p: np.ndarray) -> float:
    """Advance (theta, v, z) by ``dt`` under constant torque ``u`` (RK4 sub-steps); returns F."""
    h = dt / substeps
    th, v, z = state[0], state[1], state[2]
    f = 0.0
    for _ in range(substeps):
        k1t, k1v, k1z, f = _lugre_deriv(v, z, u, p)
        k2t, k2v, k2z, _ = _lugre_deriv(v + 0.5 * h * k1v, z + 0.5 * h * k1z, u, p)
        k3t, k3v, k3z, _ = _lugre_deriv(v + 0.5 * h * k2v, z + 0.5 * h * k2z, u, p)
        k4t, k4v, k4z, _ = _lugre_deriv(v + h * k3v, z + h * k3z, u, p)
        th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
        v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
        z += h / 6.0 * (k1z + 2.0 * k2z + 2.0 * k3z + k4z)
    state[0] = th
    state[1] = v
    state[2] = z
    return f


def lugre_params(**overrides: float) -> np.ndarray:
    """The LuGre servo constants as the array :func:`lugre_step` takes."""
    vals = {**LUGRE, **overrides}
    return np.array([vals[k] for k in LUGRE], dtype=np.float64)


def run_lugre(
    sample: Any,
    buf: np.ndarray,
    ibuf: np.ndarray,
    ref: np.ndarray,
    ts: float,
    substeps: int,
    p: np.ndarray,
    in_scale: np.ndarray,
    th_out: np.ndarray,
    v_out: np.ndarray,
    u_out: np.ndarray,
) -> int:
    """The LuGre servo tracking ``ref`` (angle), one controller sample per ``ts``."""
    loop = specialise(_lugre_loop, {"sample": sample})
    args = (ref, float(ts), int(substeps), p, in_scale, th_out, v_out, u_out)
    return int(loop(buf, ibuf, *args))


@njit(cache=True, inline="always")  # specialised per controller (penps_sim.control.kernels)
def _lugre_loop(sample, buf, ibuf, ref, ts, substeps, p, in_scale, th_out, v_out, u_out):
    state = np.zeros(3)
    inp = np.zeros(3)
    out = np.zeros(1)
    e1 = 0.0
    de1 = 0.0
    for k in range(ref.shape[0]):
        e = ref[k] - state[0]
        de = e - e1
        dde = de - de1
        _scaled_inputs(inp, e, de, dde, in_scale)
        if sample(buf, ibuf, inp, out) < 0:
            return k + 1
        th_out[k] = state[0]
        v_out[k] = state[1]
        u_out[k] = out[0]
        lugre_step(state, out[0], ts, substeps, p)
        e1 = e
        de1 = de
    return 0


@njit(cache=True)
def robot_mass_inertia(t: float, m0: float, i0: float) -> tuple[float, float]:
    """Mass and inertia at time t under the variations (32)."""
    inertia = i0 + 0.35 if t >= 3.0 else i0
    m = m0 + 1.25 * math.sin(2.0 * math.pi * t) if 6.0 < t < 9.0 else m0
    return m, inertia


def run_robot_velocity(
    sample_v: Any,
    buf_v: np.ndarray,
    ibuf_v: np.ndarray,
    sample_w: Any,
    buf_w: np.ndarray,
    ibuf_w: np.ndarray,
    ref_v: np.ndarray,
    ref_w: np.ndarray,
    ts: float,
    geom: np.ndarray,
    in_scale: np.ndarray,
    vary: bool,
    out: np.ndarray,
) -> int:
    """Both velocity channels of (18)-(19) tracking (ref_v, ref_w) with two inner controllers.

    ``geom = [m, I, R, r]``; ``vary`` applies (32). ``out[k] = [v, w, u1, u2, m, I]``. The
    dynamics are integrated exactly over a sample (the torque is held, the acceleration is
    constant within it).
    """
    loop = specialise(_robot_velocity_loop, {"sample_v": sample_v, "sample_w": sample_w})
    args = (ref_v, ref_w, float(ts), geom, in_scale, bool(vary), out)
    return int(loop(buf_v, ibuf_v, buf_w, ibuf_w, *args))


@njit(cache=True, inline="always")  # specialised per controller (penps_sim.control.kernels)
def _robot_velocity_loop(
    sample_v, buf_v, ibuf_v, sample_w, buf_w, ibuf_w, ref_v, ref_w, ts, geom, in_scale, vary, out
):
    m0, i0, big_r, r = geom[0], geom[1], geom[2], geom[3]
    v = 0.0
    w = 0.0
    ev1 = 0.0
    dev1 = 0.0
    ew1 = 0.0
    dew1 = 0.0
    inp = np.zeros(3)
    o = np.zeros(1)
    for k in range(ref_v.shape[0]):
        t = k * ts
        if vary:
            m, inertia = robot_mass_inertia(t, m0, i0)
        else:
            m, inertia = m0, i0
        ev = ref_v[k] - v
        dev = ev - ev1
        _scaled_inputs(inp, ev, dev, dev - dev1, in_scale)
        if sample_v(buf_v, ibuf_v, inp, o) < 0:
            return k + 1
        u1 = o[0]
        ew = ref_w[k] - w
        dew = ew - ew1
        _scaled_inputs(inp, ew, dew, dew - dew1, in_scale)
        if sample_w(buf_w, ibuf_w, inp, o) < 0:
            return k + 1
        u2 = o[0]
        out[k, 0] = v
        out[k, 1] = w
        out[k, 2] = u1
        out[k, 3] = u2
        out[k, 4] = m
        out[k, 5] = inertia
        tau_r = u1 + u2
        tau_l = u1 - u2
        v += ts * (tau_r + tau_l) / (m * r)
        w += ts * big_r * (tau_r - tau_l) / (inertia * r)
        ev1 = ev
        dev1 = dev
        ew1 = ew
        dew1 = dew
    return 0
