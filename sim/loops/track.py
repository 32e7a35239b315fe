"""Kinematic-only tracking runs and the ``track`` subcommand.

:func:`run_kinematic` simulates the kinematic model (2) under one of the kinematic controllers
against a :class:`~penps_sim.world.trajectories.Reference`; the loop is one numba-compiled function
(:func:`simulate_kinematic`), so a run of 10^4 steps takes well under a millisecond.

At each sample k the posture error (3) against reference sample k is computed, the controller
gives (v, w), and the pose advances by dt with (v, w) held. The metrics cover samples
0 .. n-2, i.e. the interval [0, T) by left rectangles.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from penps_sim.control import kinematic as kc
from penps_sim.control.kinematic import control_trig
from penps_sim.loops.metrics import METRIC_NAMES, all_metrics
from penps_sim.robot.kinematics import EULER, METHODS, unicycle_step, wrap_angle
from penps_sim.world.trajectories import Reference

# Columns of the recorded run.
COL_X, COL_Y, COL_TH, COL_V, COL_W, COL_XE, COL_YE, COL_THE = range(8)
N_COLS = 8


@njit(cache=True, error_model="numpy")
def simulate_kinematic(
    kind: int,
    xr: np.ndarray,
    yr: np.ndarray,
    thr: np.ndarray,
    cos_r: np.ndarray,
    sin_r: np.ndarray,
    vr: np.ndarray,
    wr: np.ndarray,
    vrdot: np.ndarray,
    params: np.ndarray,
    dt: float,
    method: int,
    pose0: np.ndarray,
    out: np.ndarray,
) -> int:
    """Run the closed kinematic loop over all reference samples, recording into ``out``.

    ``cos_r``, ``sin_r`` are cos and sin of ``thr``. ``out`` has shape (n, 8): x, y, theta,
    v, w, xe, ye, the per sample. Returns the number of samples recorded with finite commands
    (n unless the controller produced inf/nan, in which case the run stops there and the
    remaining rows' commands and errors are nan).
    """
    n = xr.shape[0]
    state = pose0.copy()
    for k in range(n):
        # The posture error (3), the controller's sin/cos of the and Euler's step all use the
        # heading's sine and cosine: compute them once (sin and cos dominate the step's cost).
        c = math.cos(state[2])
        s = math.sin(state[2])
        dx = xr[k] - state[0]
        dy = yr[k] - state[1]
        xe = c * dx + s * dy
        ye = -s * dx + c * dy
        the = wrap_angle(thr[k] - state[2])
        sin_e = sin_r[k] * c - cos_r[k] * s  # sin(thr - th)
        cos_e = cos_r[k] * c + sin_r[k] * s
        v, w = control_trig(kind, xe, ye, the, sin_e, cos_e, vr[k], wr[k], vrdot[k], params)
        out[k, 0] = state[0]
        out[k, 1] = state[1]
        out[k, 2] = state[2]
        out[k, 3] = v
        out[k, 4] = w
        out[k, 5] = xe
        out[k, 6] = ye
        out[k, 7] = the
        if not (math.isfinite(v) and math.isfinite(w)):
            for j in range(k, n):
                for c in range(3, 8):
                    out[j, c] = math.nan
            return k
        if k + 1 < n:
            if method == EULER:
                state[0] += dt * v * c
                state[1] += dt * v * s
                state[2] += dt * w
            else:
                unicycle_step(state, v, w, dt, method)
    return n


@dataclass(frozen=True, eq=False)
class KinematicRun:
    """One kinematic tracking run: the recorded arrays and its metrics.

    ``metrics`` holds every name of :data:`penps_sim.loops.metrics.METRIC_NAMES` for the posture
    error
    (xe, ye, the) over [0, T); they are ``inf`` when the run ``diverged`` (non-finite command).
    """

    reference: Reference
    kind: str
    params: np.ndarray
    method: str
    initial_pose: tuple[float, float, float]
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray
    xe: np.ndarray
    ye: np.ndarray
    the: np.ndarray
    n_valid: int
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def diverged(self) -> bool:
        """True when the controller produced a non-finite command before the end."""
        return self.n_valid < self.t.shape[0]

    @property
    def ise(self) -> float:
        """The paper's ISE: the integral of xe^2 + ye^2 + the^2 over [0, T)."""
        return self.metrics["ise_integral"]

    def summary(self) -> dict[str, object]:
        """A JSON-ready summary (no arrays). ``status`` is ``ok`` or ``diverged``; the metrics
        of a diverged run are infinite and its final error None when no sample is valid."""
        last = self.n_valid - 1
        return {
            "trajectory": self.reference.name,
            "kinematic": self.kind,
            "method": self.method,
            "dt": self.reference.dt,
            "T": self.reference.duration,
            "initial_pose": list(self.initial_pose),
            "params": kc.params_dict(self.params),
            "status": "diverged" if self.diverged else "ok",
            "diverged": self.diverged,
            "samples": self.n_valid,
            "metrics": dict(self.metrics),
            "final_error": {
                "xe": float(self.xe[last]) if last >= 0 else None,
                "ye": float(self.ye[last]) if last >= 0 else None,
                "the": float(self.the[last]) if last >= 0 else None,
            },
        }


def run_kinematic(
    reference: Reference,
    kind: int | str,
    params: np.ndarray | None = None,
    method: str = "euler",
    initial_pose: Sequence[float] | None = None,
) -> KinematicRun:
    """Simulate the kinematic model under controller ``kind`` tracking ``reference``.

    ``params`` defaults to :func:`penps_sim.control.kinematic.default_params`; ``method`` is
    ``"euler"`` (the paper's) or ``"rk4"``; ``initial_pose`` defaults to the reference's.
    """
    k = kc.kind_of(kind)
    if params is None:
        params = kc.default_params(k)
    params = np.ascontiguousarray(params, dtype=np.float64)
    if params.shape != (len(kc.PARAM_NAMES),):
        raise ValueError(f"params must have {len(kc.PARAM_NAMES)} slots ({kc.PARAM_NAMES})")
    if method not in METHODS:
        raise ValueError(
            f"unknown integration method {method!r} (choose from {', '.join(METHODS)})"
        )
    pose0 = reference.initial_pose if initial_pose is None else initial_pose
    pose = tuple(float(c) for c in pose0)
    r = reference
    out = np.empty((r.n, N_COLS))
    n_valid = simulate_kinematic(
        k,
        r.x,
        r.y,
        r.theta,
        np.cos(r.theta),
        np.sin(r.theta),
        r.v,
        r.w,
        r.vdot,
        params,
        r.dt,
        METHODS[method],
        np.array(pose),
        out,
    )
    if n_valid == r.n:
        span = max(r.n - 1, 1)
        err = out[:span, COL_XE : COL_THE + 1]
        metrics = all_metrics(err, r.dt)
    else:
        metrics = {name: math.inf for name in METRIC_NAMES}

    def col(c: int) -> np.ndarray:
        return np.ascontiguousarray(out[:, c])

    return KinematicRun(
        reference=r,
        kind=kc.KIND_NAMES[k],
        params=params,
        method=method,
        initial_pose=(pose[0], pose[1], pose[2]),
        t=r.t,
        x=col(COL_X),
        y=col(COL_Y),
        theta=col(COL_TH),
        v=col(COL_V),
        w=col(COL_W),
        xe=col(COL_XE),
        ye=col(COL_YE),
        the=col(COL_THE),
        n_valid=n_valid,
        metrics=metrics,
    )
