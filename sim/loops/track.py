"""Kinematic-only tracking runs and the ``track`` subcommand.

:func:`run_kinematic` simulates the kinematic model (2) under one of the kinematic controllers
against a :class:`~penps_sim.world.trajectories.Reference`; the loop is one numba-compiled function
(:func:`simulate_kinematic`), so a run of 10^4 steps takes well under a millisecond.

At each sample k the posture error (3) against reference sample k is computed, the controller
gives (v, w), and the pose advances by dt with (v, w) held. The metrics cover samples
0 .. n-2, i.e. the interval [0, T) by left rectangles.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from penps_sim.control import kinematic as kc
from penps_sim.control.kinematic import control_trig
from penps_sim.loops.metrics import METRIC_NAMES, all_metrics
from penps_sim.robot.kinematics import EULER, METHODS, unicycle_step, wrap_angle
from penps_sim.world.trajectories import Reference, TrajectoryError, resolve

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
        """A JSON-ready summary (no arrays)."""
        last = self.n_valid - 1
        return {
            "trajectory": self.reference.name,
            "kinematic": self.kind,
            "method": self.method,
            "dt": self.reference.dt,
            "T": self.reference.duration,
            "initial_pose": list(self.initial_pose),
            "params": kc.params_dict(self.params),
            "diverged": self.diverged,
            "metrics": dict(self.metrics),
            "final_error": {
                "xe": float(self.xe[last]),
                "ye": float(self.ye[last]),
                "the": float(self.the[last]),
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


# --------------------------------------------------------------------------- CLI


def _pose(text: str) -> tuple[float, float, float]:
    try:
        parts = [float(p) for p in text.split(",")]
    except ValueError:
        parts = []
    if len(parts) != 3 or not all(math.isfinite(p) for p in parts):
        raise argparse.ArgumentTypeError(f"expected X,Y,THETA (three numbers), got {text!r}")
    return (parts[0], parts[1], parts[2])


def assignment(text: str) -> tuple[str, str]:
    """argparse type of a ``NAME=VALUE`` option: ``(name, value)``, both stripped."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}")
    return name.strip(), value.strip()


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (x > 0.0 and math.isfinite(x)):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return x


def add_kinematic_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by the kinematic experiments: dt, integrator, controller parameters."""
    p.add_argument("--dt", type=_positive, default=1e-3, help="sample time in s (default 0.001)")
    p.add_argument(
        "--method", choices=sorted(METHODS), default="euler", help="integrator (default euler)"
    )
    p.add_argument(
        "--eps", type=float, default=None, help="regularisation eps of law (9) (default 0.1)"
    )
    p.add_argument(
        "--singular",
        choices=sorted(kc.SINGULAR_MODES),
        default=None,
        help="treatment of the 1/ye term of law (9) (default damped)",
    )
    p.add_argument(
        "--param",
        type=assignment,
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help=f"override a controller parameter ({', '.join(kc.PARAM_NAMES)})",
    )


def params_from_args(kind: int | str, args: argparse.Namespace) -> np.ndarray:
    """The parameter array for ``kind`` from the shared options (ValueError if invalid)."""
    p = kc.default_params(kind)
    for name, value in args.param:
        if name == "singular":
            kc.set_param(p, name, value)
            continue
        try:
            num = float(value)
        except ValueError:
            raise ValueError(f"--param {name}: {value!r} is not a number") from None
        kc.set_param(p, name, num)
    if args.eps is not None:
        kc.set_param(p, "eps", args.eps)
    if args.singular is not None:
        kc.set_param(p, "singular", args.singular)
    return p


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``track`` subcommand."""
    p = subparsers.add_parser(
        "track",
        help="track one trajectory with one kinematic controller and print its metrics",
        description="Run one kinematic tracking case and print ISE/ITSE/IAE/ITAE "
        "(integrals and sums over samples).",
    )
    p.add_argument(
        "--trajectory",
        required=True,
        metavar="NAME|FILE.csv",
        help="circle, circle-lateral, sine, figure-eight, line, or a CSV of t,x,y,theta",
    )
    p.add_argument(
        "--kinematic", choices=list(kc.KINDS), default="integrated", help="kinematic controller"
    )
    p.add_argument("--T", type=_positive, default=None, help="duration in s (named trajectories)")
    p.add_argument("--start", type=_pose, default=None, metavar="X,Y,THETA", help="robot start")
    add_kinematic_arguments(p)
    p.add_argument(
        "--plot", metavar="FILE.png", default=None,
        help="write a PNG of the run (its folder must exist; an existing file needs --force)",
    )  # fmt: skip
    p.add_argument("--force", action="store_true", help="replace existing output files")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=handle)


def format_run(run: KinematicRun) -> str:
    """A human-readable report of one run."""
    r = run.reference
    lines = [
        f"trajectory {r.name}, kinematic {run.kind}, {run.method} dt = {r.dt:g} s, "
        f"T = {r.duration:g} s, start = ({', '.join(f'{c:g}' for c in run.initial_pose)})",
    ]
    if run.kind != "classic":
        p = run.params
        mode = {v: k for k, v in kc.SINGULAR_MODES.items()}[int(p[kc.SINGULAR])]
        lines.append(f"law (9): eps = {p[kc.EPS]:g}, singular = {mode}, floor = {p[kc.FLOOR]:g}")
    if run.diverged:
        lines.append(f"DIVERGED: non-finite command at t = {run.t[run.n_valid]:g} s")
    else:
        lines.append("posture error e = (xe, ye, the):")
        m = run.metrics
        for base in ("ise", "itse", "iae", "itae"):
            lines.append(
                f"  {base.upper():5s} integral = {m[base + '_integral']:.6g}"
                f"   sum over samples = {m[base + '_sum']:.6g}"
            )
        last = run.n_valid - 1
        lines.append(
            f"final error: xe = {run.xe[last]:.3g}, ye = {run.ye[last]:.3g}, "
            f"the = {run.the[last]:.3g}"
        )
    return "\n".join(lines)


def plot_run(run: KinematicRun, path: str) -> str:
    """Write a PNG with the path (reference dashed, robot solid) and the errors over time."""
    from penps_sim.plotting import plots

    r = run.reference
    k = run.n_valid
    return plots.save_figure(
        path,
        [
            plots.XYPanel(f"{r.name}: {run.kind}", r.x, r.y, run.x[:k], run.y[:k]),
            plots.SeriesPanel(
                "posture error",
                "error",
                {
                    "xe": (run.t[:k], run.xe[:k]),
                    "ye": (run.t[:k], run.ye[:k]),
                    "the": (run.t[:k], run.the[:k]),
                },
            ),
        ],
        ncols=2,
    )


def handle(args: argparse.Namespace) -> int:
    """Run the ``track`` subcommand: exit code 0, or 1 when the run diverged."""
    from penps_sim import outputs
    from penps_sim.cli.main import CliError

    try:
        if args.plot:
            outputs.single_file(args.plot, "--plot", (".png",), args.force)
        reference = resolve(args.trajectory, dt=args.dt, T=args.T)
        params = params_from_args(args.kinematic, args)
    except (TrajectoryError, ValueError) as exc:
        raise CliError(str(exc)) from None
    run = run_kinematic(reference, args.kinematic, params, args.method, args.start)
    if args.plot:
        with outputs.allow_overwrite(args.force):
            plot_run(run, args.plot)
    if args.json:
        print(json.dumps(run.summary(), indent=2))
    else:
        print(format_run(run))
        if args.plot:
            print(f"wrote {args.plot}")
    return 1 if run.diverged else 0
