"""The full tracking loop of Fig. 2, compiled with numba end to end, at a 1 ms sample rate.

:func:`run_loop` is its entry point, everything by name (the public API, ``docs/api.md``)::

    from penps_sim import run_loop, circle

    run = run_loop(circle(10.0), inner="pidmc", disturbance="32")
    run.ok, run.metrics["ISE"], run.col("v")

It builds the inner controllers (:mod:`penps_sim.control.registry`) and the parameter arrays
and hands them to a plant of :data:`BACKENDS`: the equations (:func:`simulate`) or MuJoCo.
Nothing keeps state between calls: two calls with the same arguments give the same run.

Per sample ``k`` (time ``t = k dt``):

1. measure the robot's velocities ``(v, w)`` (plus seeded sensor noise,
   :mod:`penps_sim.robot.dynamics`);
2. posture error (3) against reference sample ``k``; the kinematic controller (5), (9) or (10)
   gives the commanded ``(v_c, w_c)``, saturated to ``+-v_max``, ``+-w_max``;
3. two inner controllers, one per velocity, each a kernel ``sample(buf, ibuf, inputs, outputs)``
   (any entry of :data:`penps_sim.control.inner.INNER`, or the compiled membrane model's
   jitted sample, as :class:`penps_sim.control.registry.InnerKernel`), get the normalised
   velocity error and its differences and return ``u1`` (for v) and ``u2`` (for w);
4. the outputs are clamped, scaled to torques ``tau_r = u1 + u2``, ``tau_l = u1 - u2``;
5. the dynamics (18)-(19) with the wheel rim acceleration limit advance ``(v, w)``, and the
   kinematic model (2) advances the pose (both explicit Euler over ``dt``).

Inner-loop shaping (the paper gives none; docs/paper.md, "The robot"), per channel ``c`` in
``{v, w}``, in the float array built by :func:`loop_params`:

- ``e_scale_c``: error normalisation. The controllers see ``e / e_scale``; the incremental
  controllers' gain ``K = 0.02`` was designed for unit-free errors of order 1.
- ``tau_c``: a time scale for the differences. The inputs are
  ``x = [e, (tau/dt) de, (tau/dt) dde] / e_scale``: both differences are multiplied by
  ``tau/dt``. With raw per-sample differences at 1 kHz the integral branch (input e) outweighs
  the proportional one (input de) a thousandfold and the loop rings; with ``tau`` the integral
  time of a single-neuron PID is ``tau * w_P / w_I`` and its derivative time
  ``tau * w_D / w_P * dt / tau``... i.e. ``Kd = Kp * dt * w_D / w_P``, small enough that the
  sampled derivative action stays stable (a (tau/dt)^2 scaling of dde made it chatter).
  Controllers that read ``inputs[1] / ts`` as a derivative (positional PID, NNSMC) get
  ``tau = dt``, i.e. raw differences.
- ``gain_c``: acceleration (m/s^2 for v, rad/s^2 for w) per unit of controller output; the
  nominal inverse of E turns it into torques, so the shaping does not depend on the robot;
- ``acc_max_c``: clamp on the commanded acceleration ``gain_c * u`` (m/s^2, rad/s^2), i.e. on
  the controller output at ``acc_max_c / gain_c``. For controllers that keep their last output
  in ``buf`` (incremental ones), the clamped value is written back into that slot each sample,
  which is the anti-windup: the stored u never runs past what the robot can do.
- ``v_max``, ``w_max``: saturation of the kinematic commands;
- ``dv_max``, ``dw_max``: rate limits on the kinematic commands (m/s^2, rad/s^2). The law (10)
  jumps at the start and wherever the robot is off the path; the inner loop then sees a ramp
  it can follow instead of a step it cannot. Without them the incremental controllers'
  first-sample kicks saturate, the clamp keeps the wrong half of the kick, and PIDMC's PD zone
  (no I branch, constant error, zero increments) holds that wrong output: it stalls.
  Defaults 8 m/s^2 and 20 rad/s^2 keep the worst-case rim acceleration 8 + 20 R = 10 m/s^2.
- ``substeps``: Euler steps of the dynamics per sample (the sample rate stays 1 kHz).

Defaults per inner controller are in :data:`DEFAULT_SHAPING` with the reasoning beside them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from penps_sim.control import kinematic as kc
from penps_sim.control.kernels import specialise
from penps_sim.control.registry import InnerKernel, adapt, inner_names, make_inner
from penps_sim.robot import dynamics as dyn
from penps_sim.robot.kinematics import posture_error, unicycle_step
from penps_sim.world.trajectories import Reference, resolve

#: Names of the loop parameter slots, in order (the constants below index them).
LOOP_NAMES: tuple[str, ...] = (
    "e_scale_v", "e_scale_w", "tau_v", "tau_w", "gain_v", "gain_w", "acc_max_v", "acc_max_w",
    "v_max", "w_max", "dv_max", "dw_max", "substeps",
)  # fmt: skip
(E_SCALE_V, E_SCALE_W, TAU_V, TAU_W, GAIN_V, GAIN_W, ACC_MAX_V, ACC_MAX_W,
 V_MAX, W_MAX, DV_MAX, DW_MAX, SUBSTEPS) = range(len(LOOP_NAMES))  # fmt: skip

#: Columns of the recorded run, in order (the constants below index them).
COLUMNS: tuple[str, ...] = (
    "x", "y", "theta", "v", "w", "v_c", "w_c", "xe", "ye", "the", "u1", "u2", "tau_r",
    "tau_l", "a_r", "a_l", "limit_scale", "inner_steps",
)  # fmt: skip
(C_X, C_Y, C_TH, C_V, C_W, C_VC, C_WC, C_XE, C_YE, C_THE, C_U1, C_U2, C_TAUR,
 C_TAUL, C_AR, C_AL, C_SCALE, C_STEPS) = range(len(COLUMNS))  # fmt: skip
N_COLS = len(COLUMNS)

# Status codes of :func:`simulate`.
OK = 0
INNER_V_FAILED = 1
INNER_W_FAILED = 2
NON_FINITE = 3
INNER_FAILED = 4  # one kernel for both channels (a swarm's composed system)
STATUS_TEXT = {
    OK: "ok",
    INNER_V_FAILED: "the v inner controller reported a runtime error",
    INNER_W_FAILED: "the w inner controller reported a runtime error",
    NON_FINITE: "a non-finite value appeared",
    INNER_FAILED: "an inner controller reported a runtime error",
}


@njit(cache=True, inline="always")
def _clamp(x: float, lim: float) -> float:
    if x > lim:
        return lim
    if x < -lim:
        return -lim
    return x


# Slots of the controller's own memory ``mem`` (error history, per-sample scratch).
M_EV1, M_EV2, M_EW1, M_EW2, M_VC, M_WC = range(6)
# Slots of the per-sample results ``io`` written by :func:`controller_sample`.
(
    IO_VC,
    IO_WC,
    IO_XE,
    IO_YE,
    IO_THE,
    IO_U1,
    IO_U2,
    IO_TAUR,
    IO_TAUL,
    IO_TSCALE,
    IO_STEPS,
) = range(11)
N_MEM = 6
N_IO = 11


@njit(cache=True, inline="always")
def controller_inputs(
    kind: int,
    xr: float,
    yr: float,
    thr: float,
    vr: float,
    wr: float,
    vrdot: float,
    kparams: np.ndarray,
    dt: float,
    pose: np.ndarray,
    vm: float,
    wm: float,
    loop: np.ndarray,
    mem: np.ndarray,
    inp_v: np.ndarray,
    inp_w: np.ndarray,
    io: np.ndarray,
) -> None:
    """The controller's sample up to the inner controllers: posture error (3), kinematic law,
    saturation and rate limits, and the two inner controllers' inputs (``inp_v``, ``inp_w``,
    3 values each); the commands and errors go to ``io`` (slots ``IO_VC`` to ``IO_THE``)."""
    xe, ye, the = posture_error(pose[0], pose[1], pose[2], xr, yr, thr)
    vc, wc = kc.control(kind, xe, ye, the, vr, wr, vrdot, kparams)
    vc = _clamp(vc, loop[V_MAX])
    wc = _clamp(wc, loop[W_MAX])
    # Rate limits: the commands start from the measured velocities at rest (mem zeroed).
    vc = mem[M_VC] + _clamp(vc - mem[M_VC], loop[DV_MAX] * dt)
    wc = mem[M_WC] + _clamp(wc - mem[M_WC], loop[DW_MAX] * dt)
    mem[M_VC] = vc
    mem[M_WC] = wc
    ev = vc - vm
    ew = wc - wm
    # e(-1) = e(-2) = 0 (mem starts zeroed): an incremental controller gets its proportional
    # action on the initial error through de(0) = e(0). A "bumpless" start (e(-1) = e(0)) would
    # hide that error from the P branch for good, and in PIDMC's PD zone (no I branch) the
    # controller would then stall with u = 0.
    sv = loop[TAU_V] / dt
    sw = loop[TAU_W] / dt
    inv_ev = 1.0 / loop[E_SCALE_V]
    inv_ew = 1.0 / loop[E_SCALE_W]
    dev = ev - mem[M_EV1]
    dew = ew - mem[M_EW1]
    inp_v[0] = ev * inv_ev
    inp_v[1] = dev * sv * inv_ev
    inp_v[2] = (dev - (mem[M_EV1] - mem[M_EV2])) * sv * inv_ev
    inp_w[0] = ew * inv_ew
    inp_w[1] = dew * sw * inv_ew
    inp_w[2] = (dew - (mem[M_EW1] - mem[M_EW2])) * sw * inv_ew
    mem[M_EV2] = mem[M_EV1]
    mem[M_EV1] = ev
    mem[M_EW2] = mem[M_EW1]
    mem[M_EW1] = ew
    io[IO_VC] = vc
    io[IO_WC] = wc
    io[IO_XE] = xe
    io[IO_YE] = ye
    io[IO_THE] = the


@njit(cache=True, inline="always")
def controller_torques(
    out_v: float,
    out_w: float,
    robot: np.ndarray,
    loop: np.ndarray,
    buf_v: np.ndarray,
    slots_v: np.ndarray,
    buf_w: np.ndarray,
    slots_w: np.ndarray,
    io: np.ndarray,
) -> None:
    """The controller's sample after the inner controllers: their outputs ``out_v``,
    ``out_w`` clamped (and written back into their slots ``slots_v``/``slots_w`` of
    ``buf_v``/``buf_w``: the anti-windup), turned into limited wheel torques in ``io``."""
    uv = _clamp(out_v, loop[ACC_MAX_V] / loop[GAIN_V])
    uw = _clamp(out_w, loop[ACC_MAX_W] / loop[GAIN_W])
    for j in range(slots_v.shape[0]):
        buf_v[slots_v[j]] = uv
    for j in range(slots_w.shape[0]):
        buf_w[slots_w[j]] = uw
    # gain_* are accelerations per unit output; the nominal E^-1 turns them into torques:
    # tau_r + tau_l = m r v_dot, tau_r - tau_l = I r w_dot / R.
    r = robot[dyn.WHEEL]
    u1 = 0.5 * robot[dyn.M] * r * loop[GAIN_V] * uv
    u2 = 0.5 * robot[dyn.INERTIA] * r / robot[dyn.RADIUS] * loop[GAIN_W] * uw
    tr, tl = dyn.torques(u1, u2, robot[dyn.TAU_MAX])
    tr, tl, tscale = dyn.limit_torques(robot, tr, tl)
    io[IO_U1] = u1
    io[IO_U2] = u2
    io[IO_TAUR] = tr
    io[IO_TAUL] = tl
    io[IO_TSCALE] = tscale


# Inlined: a call would pay reference counting on its 13 arrays. Cached: the sample functions
# come in as first-class functions (penps_sim.control.kernels), whose type is the same in every
# process.
@njit(cache=True, inline="always")
def controller_sample(
    kind: int,
    xr: float,
    yr: float,
    thr: float,
    vr: float,
    wr: float,
    vrdot: float,
    kparams: np.ndarray,
    dt: float,
    pose: np.ndarray,
    vm: float,
    wm: float,
    robot: np.ndarray,
    loop: np.ndarray,
    mem: np.ndarray,
    inp_v: np.ndarray,
    inp_w: np.ndarray,
    o_v: np.ndarray,
    o_w: np.ndarray,
    sample_v: Any,
    buf_v: np.ndarray,
    ibuf_v: np.ndarray,
    slots_v: np.ndarray,
    sample_w: Any,
    buf_w: np.ndarray,
    ibuf_w: np.ndarray,
    slots_w: np.ndarray,
    io: np.ndarray,
) -> int:
    """One 1 ms sample of the whole controller: kinematic law, two inner controllers, torques.

    Shared by both backends, so the equations and MuJoCo runs use the very same controller
    (and the swarm, :mod:`penps_sim.loops.swarm`, its two halves around its inner controllers).
    ``pose`` and ``(vm, wm)`` are what the robot's sensors report. Results go to ``io``
    (slots ``IO_*``); returns :data:`OK` or a failure code.
    """
    controller_inputs(
        kind, xr, yr, thr, vr, wr, vrdot, kparams, dt, pose, vm, wm, loop, mem, inp_v, inp_w, io
    )
    steps_v = sample_v(buf_v, ibuf_v, inp_v, o_v)
    if steps_v < 0:
        return INNER_V_FAILED
    steps_w = sample_w(buf_w, ibuf_w, inp_w, o_w)
    if steps_w < 0:
        return INNER_W_FAILED
    controller_torques(o_v[0], o_w[0], robot, loop, buf_v, slots_v, buf_w, slots_w, io)
    io[IO_STEPS] = steps_v + steps_w
    return OK


@njit(cache=True, inline="always")
def plant_sample(
    k: int,
    dt: float,
    substeps: int,
    pose: np.ndarray,
    vel: np.ndarray,
    robot: np.ndarray,
    dist: np.ndarray,
    io: np.ndarray,
    out: np.ndarray,
    row: int,
) -> bool:
    """Sample ``k`` of the robot (equations backend) under the torques in ``io``: the dynamics
    (18)-(19) over ``substeps`` Euler steps, row ``row`` of ``out`` recorded (the state at
    the sample's start and ``io``), then the pose (2). False when a value is not finite."""
    t = k * dt
    h = dt / substeps
    v_old = vel[0]
    w_old = vel[1]
    scale = io[IO_TSCALE]
    for j in range(substeps):
        s = dyn.velocity_step(vel, robot, dist, t + j * h, io[IO_TAUR], io[IO_TAUL], h)
        if s < scale:
            scale = s
    big_r = robot[dyn.RADIUS]
    out[row, C_X] = pose[0]
    out[row, C_Y] = pose[1]
    out[row, C_TH] = pose[2]
    out[row, C_V] = v_old
    out[row, C_W] = w_old
    out[row, C_VC] = io[IO_VC]
    out[row, C_WC] = io[IO_WC]
    out[row, C_XE] = io[IO_XE]
    out[row, C_YE] = io[IO_YE]
    out[row, C_THE] = io[IO_THE]
    out[row, C_U1] = io[IO_U1]
    out[row, C_U2] = io[IO_U2]
    out[row, C_TAUR] = io[IO_TAUR]
    out[row, C_TAUL] = io[IO_TAUL]
    out[row, C_AR] = ((vel[0] - v_old) + big_r * (vel[1] - w_old)) / dt
    out[row, C_AL] = ((vel[0] - v_old) - big_r * (vel[1] - w_old)) / dt
    out[row, C_SCALE] = scale
    out[row, C_STEPS] = io[IO_STEPS]
    # Pose: explicit Euler with the velocity held over the sample (as the kinematic runs).
    unicycle_step(pose, v_old, w_old, dt)
    return math.isfinite(pose[0]) and math.isfinite(vel[0]) and math.isfinite(vel[1])


# Cached and inlined: run_loop runs it through penps_sim.control.kernels.specialise, which compiles
# it with the two sample functions as direct calls into a module of the disk cache; called as it is,
# it takes first-class functions (one fixed type, so its cache serves every later process).
@njit(cache=True, inline="always")
def simulate(
    kind: int,
    xr: np.ndarray,
    yr: np.ndarray,
    thr: np.ndarray,
    vr: np.ndarray,
    wr: np.ndarray,
    vrdot: np.ndarray,
    kparams: np.ndarray,
    dt: float,
    state0: np.ndarray,
    robot: np.ndarray,
    dist: np.ndarray,
    loop: np.ndarray,
    seed: int,
    sample_v: Any,
    buf_v: np.ndarray,
    ibuf_v: np.ndarray,
    slots_v: np.ndarray,
    sample_w: Any,
    buf_w: np.ndarray,
    ibuf_w: np.ndarray,
    slots_w: np.ndarray,
    out: np.ndarray,
    record: bool,
    status: np.ndarray,
) -> int:
    """Run the closed loop (equations backend) over every reference sample.

    ``state0 = [x, y, theta, v, w]``. ``sample_v``/``sample_w`` are kernel samples as
    first-class functions (:func:`penps_sim.control.kernels.first_class`; the same function may
    serve both, with different buffers). ``slots_v``/``slots_w`` (int64
    arrays, maybe empty) index the buffer slots where a controller keeps its last output.
    Rows of ``out`` (shape (n, :data:`N_COLS`)) are written when ``record``; otherwise only
    row 0 is overwritten (for benchmarks). ``status[0]`` receives a status code and
    ``status[1]`` the failing sample. Returns the number of samples run; allocates nothing
    per sample.
    """
    n = xr.shape[0]
    dyn.seed_noise(seed)
    pose = np.empty(3)
    pose[0] = state0[0]
    pose[1] = state0[1]
    pose[2] = state0[2]
    vel = np.empty(2)
    vel[0] = state0[3]
    vel[1] = state0[4]
    inp_v = np.zeros(3)
    inp_w = np.zeros(3)
    o_v = np.zeros(1)
    o_w = np.zeros(1)
    mem = np.zeros(N_MEM)
    io = np.zeros(N_IO)
    substeps = max(1, int(loop[SUBSTEPS]))
    status[0] = OK
    status[1] = -1
    noisy = dist[dyn.NOISE_V] > 0.0 or dist[dyn.NOISE_W] > 0.0
    for k in range(n):
        if noisy:  # the generator's state lookup costs ~15 ns even when it is not drawn from
            vm, wm = dyn.measure(vel[0], vel[1], dist)
        else:
            vm = vel[0]
            wm = vel[1]
        code = controller_sample(
            kind, xr[k], yr[k], thr[k], vr[k], wr[k], vrdot[k], kparams, dt, pose, vm, wm,
            robot, loop, mem, inp_v, inp_w, o_v, o_w, sample_v, buf_v, ibuf_v, slots_v,
            sample_w, buf_w, ibuf_w, slots_w, io,
        )  # fmt: skip
        if code != OK:
            status[0] = code
            status[1] = k
            return k
        if not plant_sample(k, dt, substeps, pose, vel, robot, dist, io, out, k if record else 0):
            status[0] = NON_FINITE
            status[1] = k
            return k + 1
    return n


# --------------------------------------------------------------------------- shaping defaults

#: Per inner controller defaults of the loop shaping (see the module docstring), chosen so:
#: the plant of each channel is an integrator, v_dot = gain_v * u (w likewise), and the outer
#: kinematic loop has gains of 4-6 /s, so the inner loop should settle ~10x faster (tens of
#: ms). The incremental single-neuron controllers (pidmc, pid, hebb) add K * sum(w x) / sum|w|
#: per sample, so with the inputs of the module docstring they act like a PID with
#: Kp = gain K w_P tau / (dt e_scale), Ki = gain K w_I / (dt e_scale),
#: Kd = gain K w_D tau / e_scale. With K = 0.02, w(0) = (0.34, 0.32, 0.33), tau = 0.02 s and
#: gain / e_scale = 1000 /s^2 this is b Kp ~ 140 /s, b Ki ~ 6500 /s^2, b Kd ~ 0.13: a step of
#: the commanded velocity settles in ~75 ms, well damped, and the sampled D action stays
#: stable (b Kd < 1). e_scale = 1 keeps the normalised inputs near the paper's unit-size
#: errors, which matters for PIDMC's learning (27): its weight steps grow with x^2, and with
#: e_scale = 0.1 they blew up. Positional PID and NNSMC read inputs[1] / ts as a derivative,
#: so they get tau = dt; NNSMC's b_hat = 25 is its nominal input gain, hence gain = 25; the
#: positional PID's Kd = 7 (the LuGre servo's gains) only stays stable with b Kd < 1, hence
#: gain = 0.1 (it tracks, loosely). A grid search over circle, figure-eight and the lane map's
#: S->T path (ISE, final error) confirmed these: results hardly change for gains 3x either
#: way once the command rate limits are on.
DEFAULT_SHAPING: dict[str, dict[str, float]] = {
    "nnsmc": {"tau_v": 1e-3, "tau_w": 1e-3, "gain_v": 25.0, "gain_w": 25.0},
    "positional": {"tau_v": 1e-3, "tau_w": 1e-3, "gain_v": 0.1, "gain_w": 0.1},
}

_BASE_SHAPING = {
    "e_scale_v": 1.0,
    "e_scale_w": 1.0,
    "tau_v": 0.02,
    "tau_w": 0.02,
    "gain_v": 1000.0,
    "gain_w": 1000.0,
    "acc_max_v": 10.0,  # the rim limit a_max: more cannot be had anyway
    "acc_max_w": 50.0,  # half the rim budget (R w_dot = 5 m/s^2) for turning alone
    "v_max": 2.0,
    "w_max": 6.0,
    "dv_max": 8.0,
    "dw_max": 20.0,
    "substeps": 1.0,
}


#: The most Euler steps of the dynamics per sample (a 1 us step at 1 kHz): more changes
#: nothing a 1 kHz controller sees and only multiplies the run time.
MAX_SUBSTEPS = 1000


def loop_params(inner: str = "pidmc", **overrides: float) -> np.ndarray:
    """The loop shaping array (slots :data:`LOOP_NAMES`) for inner controller ``inner``.
    Every override must be a positive number; ``substeps`` a whole number 1 to
    :data:`MAX_SUBSTEPS` (ValueError otherwise)."""
    values = dict(_BASE_SHAPING)
    values.update(DEFAULT_SHAPING.get(inner, {}))
    for name, value in overrides.items():
        if name not in values:
            raise ValueError(f"unknown loop parameter {name!r} (known: {', '.join(LOOP_NAMES)})")
        x = float(value)
        if not (x > 0.0 and math.isfinite(x)):
            raise ValueError(f"loop parameter {name} must be a positive number, got {value!r}")
        if name == "substeps" and (x != int(x) or x > MAX_SUBSTEPS):
            raise ValueError(
                f"loop parameter substeps must be a whole number from 1 to {MAX_SUBSTEPS} "
                f"(Euler steps of the dynamics per sample), got {value!r}"
            )
        values[name] = x
    return np.array([values[n] for n in LOOP_NAMES], dtype=np.float64)


# --------------------------------------------------------------------------- runs


@dataclass(eq=False)
class LoopRun:
    """One closed-loop run: recorded columns (:data:`COLUMNS`), metrics and timing."""

    reference: Reference
    kinematic: str
    inner: str
    backend: str
    data: np.ndarray
    n_valid: int
    status: int
    wall_time: float
    initial_pose: tuple[float, float, float]
    metrics: dict[str, float] = field(default_factory=dict)

    def col(self, name: str) -> np.ndarray:
        """One recorded column by name, over the valid samples."""
        return self.data[: self.n_valid, COLUMNS.index(name)]

    @property
    def t(self) -> np.ndarray:
        """Sample times of the valid samples."""
        return self.reference.t[: self.n_valid]

    @property
    def ok(self) -> bool:
        """True when the run finished without a runtime error or a non-finite value."""
        return self.status == OK and self.n_valid == self.reference.n

    @property
    def status_text(self) -> str:
        """``"ok"``, or why the run stopped (:data:`STATUS_TEXT`)."""
        return STATUS_TEXT.get(self.status, str(self.status))

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second."""
        sim_time = self.n_valid * self.reference.dt
        return sim_time / self.wall_time if self.wall_time > 0 else math.inf

    def summary(self) -> dict[str, object]:
        """JSON-ready summary (no arrays)."""
        return {
            "trajectory": self.reference.name,
            "kinematic": self.kinematic,
            "inner": self.inner,
            "backend": self.backend,
            "dt": self.reference.dt,
            "T": float(self.reference.t[-1]),
            "initial_pose": list(self.initial_pose),
            "status": self.status_text,
            "samples": self.n_valid,
            **self.metrics,
            "real_time_factor": self.real_time_factor,
            "wall_time_s": self.wall_time,
        }


def compute_metrics(ref: Reference, data: np.ndarray, n_valid: int) -> dict[str, float]:
    """ISE, ITSE (integrals of xe^2 + ye^2 + the^2, as Tables 1 and 4), position errors, peaks."""
    if n_valid < ref.n:
        inf = math.inf
        return {
            "ISE": inf,
            "ITSE": inf,
            "final_position_error": inf,
            "max_position_error": inf,
            "mean_position_error": inf,
            "final_heading_error": inf,
            "max_wheel_acceleration": inf,
            "max_torque": inf,
        }
    with np.errstate(over="ignore", invalid="ignore"):  # errors too large to square: inf
        return _finite_run_metrics(ref, data[:n_valid], n_valid)


def _finite_run_metrics(ref: Reference, d: np.ndarray, n_valid: int) -> dict[str, float]:
    dt = ref.dt
    e2 = d[:, C_XE] ** 2 + d[:, C_YE] ** 2 + d[:, C_THE] ** 2
    t = ref.t[:n_valid]
    pos = np.hypot(d[:, C_X] - ref.x[:n_valid], d[:, C_Y] - ref.y[:n_valid])
    return {
        "ISE": float(np.sum(e2) * dt),
        "ITSE": float(np.sum(t * e2) * dt),
        "final_position_error": float(pos[-1]),
        "max_position_error": float(pos.max()),
        "mean_position_error": float(pos.mean()),
        "final_heading_error": float(abs(d[-1, C_THE])),
        "max_wheel_acceleration": float(np.abs(d[:, [C_AR, C_AL]]).max()),
        "max_torque": float(np.abs(d[:, [C_TAUR, C_TAUL]]).max()),
    }


#: The named disturbance scenarios of :func:`penps_sim.robot.dynamics.disturbance_params`.
DISTURBANCES: tuple[str, ...] = ("none", "32")

#: An inner controller for :func:`run_loop`: a name of :func:`inner_names`, or a factory
#: called once per channel that returns a controller object (with ``kernel`` and ``reset()``,
#: e.g. a :class:`penps_sim.control.inner.PIDMC` or a compiled :class:`penps.runtime.System`)
#: or a ready :class:`~penps_sim.control.registry.InnerKernel`.
Inner = str | Callable[[], Any]


@dataclass(frozen=True, eq=False)
class Prepared:
    """A run as :func:`run_loop` hands it to a plant: the reference, the names of the inner
    controller and the kinematic law, the parameter arrays (kinematic law, :func:`loop_params`,
    disturbance), the robot overrides by name, the start, the seed and the two inner
    controllers."""

    reference: Reference
    inner: str
    kinematic: str | int
    kparams: np.ndarray
    loop: np.ndarray
    robot: Mapping[str, float]
    dist: np.ndarray
    initial_pose: Sequence[float] | None
    initial_velocity: Sequence[float]
    seed: int
    inner_v: InnerKernel
    inner_w: InnerKernel
    record: bool


#: A plant the loop can drive: runs a :class:`Prepared` run and returns its :class:`LoopRun`;
#: it raises ValueError for what it cannot do.
Backend = Callable[[Prepared], LoopRun]

#: The plants :func:`run_loop` can drive, by name: ``equations`` (17)-(19), here, and
#: ``mujoco``, a MuJoCo model of the robot (:mod:`penps_sim.robot.mujoco_backend`, which adds
#: itself with :func:`backend`; importing penps_sim imports it).
BACKENDS: dict[str, Backend] = {}


def backend(name: str) -> Callable[[Backend], Backend]:
    """Register a plant under ``name`` for :func:`run_loop` (a decorator)."""

    def register(run: Backend) -> Backend:
        BACKENDS[name] = run
        return run

    return register


def _channel(inner: Inner, params: Mapping[str, float]) -> InnerKernel:
    if isinstance(inner, str):
        return make_inner(inner, **dict(params))
    if params:
        raise ValueError("inner_params need an inner controller given by name")
    obj = inner()
    if isinstance(obj, InnerKernel):
        return obj
    return adapt(getattr(obj, "NAME", type(obj).__name__), obj)


def _finite(what: str, values: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name, value in values.items():
        if isinstance(value, str):
            out[name] = value
            continue
        x = float(value)
        if math.isnan(x):
            raise ValueError(f"{what} {name} must be a number, got {value!r}")
        out[name] = x
    return out


def run_loop(
    reference: Reference | str,
    inner: Inner = "pidmc",
    kinematic: str | int = "integrated",
    *,
    backend: str = "equations",
    disturbance: str | Mapping[str, float] = "none",
    kinematic_params: Mapping[str, float | str] | None = None,
    inner_params: Mapping[str, float] | None = None,
    shaping: Mapping[str, float] | None = None,
    robot: Mapping[str, float] | None = None,
    initial_pose: Sequence[float] | None = None,
    initial_velocity: Sequence[float] = (0.0, 0.0),
    seed: int = 0,
    record: bool = True,
    inner_v: InnerKernel | None = None,
    inner_w: InnerKernel | None = None,
    dist: np.ndarray | None = None,
) -> LoopRun:
    """Run the full loop once and return its :class:`LoopRun`.

    - ``reference``: a :class:`~penps_sim.world.trajectories.Reference`, or a trajectory name
      or CSV file (:func:`penps_sim.world.trajectories.resolve`, dt = 1 ms);
    - ``inner``: the inner controller on both channels (:data:`Inner`): ``pidmc`` (the
      compiled membrane model), ``pidmc-hand`` (the hand-written law), ``pid``, ``hebb``,
      ``positional``, ``nnsmc``; ``inner_params`` override its parameters. ``inner_v`` and
      ``inner_w`` pass ready controllers for a channel instead (they are reset; ``inner`` then
      only names the run);
    - ``kinematic``: ``classic`` (5), ``feedforward`` (9) or ``integrated`` (10), with
      ``kinematic_params`` overriding the paper's gains
      (:data:`penps_sim.control.kinematic.PARAM_NAMES`);
    - ``backend``: ``equations`` or ``mujoco`` (:data:`BACKENDS`);
    - ``disturbance``: ``none``, ``32`` (the variations (32), a torque pulse, sensor noise)
      or a mapping of :data:`penps_sim.robot.dynamics.DIST_NAMES` to values; ``dist`` passes
      the disturbance array itself instead (as
      :func:`~penps_sim.robot.dynamics.disturbance_params` builds it); ``seed`` seeds the
      sensor noise;
    - ``shaping``: inner-loop shaping overrides (:data:`LOOP_NAMES`) on top of the defaults
      for ``inner`` (:func:`loop_params`);
    - ``robot``: robot parameter overrides (:data:`penps_sim.robot.dynamics.ROBOT_NAMES`,
      equations backend only; MuJoCo simulates its own model of the Table 2 robot);
    - ``initial_pose`` defaults to the reference's, the robot starts with ``initial_velocity``
      (v, w); ``record=False`` keeps only the last sample (for timing), without metrics.

    Raises ValueError for an unknown name or a bad value, ImportError for ``mujoco`` without
    the mujoco package. A run that fails (an inner controller's runtime error, a non-finite
    value) is returned with ``ok`` False and ``status_text`` saying why.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (choose from {', '.join(BACKENDS)})")
    ref = resolve(reference) if isinstance(reference, str) else reference
    if isinstance(disturbance, str) and disturbance not in DISTURBANCES:
        raise ValueError(
            f"unknown disturbance {disturbance!r} (choose from {', '.join(DISTURBANCES)})"
        )
    kparams = kc.params_from(kinematic, _finite("kinematic parameter", kinematic_params or {}))
    if dist is None:
        dist = dyn.disturbance_params(
            disturbance if isinstance(disturbance, str) else dict(disturbance)
        )
    elif not (isinstance(disturbance, str) and disturbance == "none"):
        raise ValueError("give the disturbance by name or mapping, or its array, not both")
    iparams = _finite("inner parameter", inner_params or {})
    name = inner if isinstance(inner, str) else "custom"
    loop = loop_params(name if name in inner_names() else "pidmc", **dict(shaping or {}))
    iv = _channel(inner, iparams) if inner_v is None else inner_v
    iw = _channel(inner, iparams) if inner_w is None else inner_w
    if len(initial_velocity) != 2:
        raise ValueError("initial_velocity is (v, w)")
    if initial_pose is not None and len(initial_pose) != 3:
        raise ValueError("initial_pose is (x, y, theta)")
    return BACKENDS[backend](
        Prepared(
            ref, name, kinematic, kparams, loop, dict(robot or {}),
            np.ascontiguousarray(dist, np.float64), initial_pose, initial_velocity, seed, iv,
            iw, record,
        )
    )  # fmt: skip


@backend("equations")
def _run_equations(p: Prepared) -> LoopRun:
    """The equations backend: :func:`simulate`, compiled with both sample functions built in
    (:func:`penps_sim.control.kernels.specialise`)."""
    k = kc.kind_of(p.kinematic)
    rb = dyn.robot_params(**_finite("robot parameter", p.robot))
    iv, iw = p.inner_v, p.inner_w
    iv.reset()
    iw.reset()
    r = p.reference
    pose = r.initial_pose if p.initial_pose is None else p.initial_pose
    pose3 = (float(pose[0]), float(pose[1]), float(pose[2]))
    state0 = np.array([*pose3, float(p.initial_velocity[0]), float(p.initial_velocity[1])])
    out = np.zeros((r.n if p.record else 1, N_COLS))
    status = np.zeros(2, dtype=np.int64)
    args = (
        k, r.x, r.y, r.theta, r.v, r.w, r.vdot, p.kparams, r.dt, state0, rb, p.dist, p.loop,
        int(p.seed), iv.buf, iv.ibuf, iv.slots, iw.buf, iw.ibuf, iw.slots, out, p.record, status,
    )  # fmt: skip
    compiled = specialise(simulate, {"sample_v": iv.sample, "sample_w": iw.sample})
    t0 = time.perf_counter()
    n_valid = compiled(*args)
    wall = time.perf_counter() - t0
    run = LoopRun(
        r, kc.KIND_NAMES[k], p.inner, "equations", out, int(n_valid), int(status[0]), wall, pose3
    )
    if p.record:
        run.metrics = compute_metrics(r, out, run.n_valid)
    return run


def warm_up(inner: str = "pidmc", kinematic: str | int = "integrated") -> None:
    """Compile the loop for ``inner`` (numba compiles per distinct sample function)."""
    from penps_sim.world.trajectories import circle

    run_loop(circle(0.01, 1e-3), inner, kinematic)
