"""Reference trajectories for the tracking experiments.

A :class:`Reference` is a trajectory sampled every ``dt`` seconds from ``t = 0``: the reference
pose ``(x, y, theta)`` with ``theta`` continuous (not wrapped), the reference velocities
``v`` (= vR) and ``w`` (= omegaR) and the reference acceleration ``vdot`` (= vR'), which the
feed-forward law (9) needs. It also carries the robot's default initial pose for its scenario.

The paper's scenarios follow docs/paper.md (``circle``, ``circle-lateral``, ``sine``; robot at
(0, 0, 0)). There are also a figure-eight, a straight line, a polyline through waypoints with
rounded corners (for grid paths) and timed poses read from a CSV file.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from penps.outputs import human_bytes

Pose = tuple[float, float, float]

#: The robot's start in the paper's scenarios (docs/paper.md).
ORIGIN: Pose = (0.0, 0.0, 0.0)


class TrajectoryError(ValueError):
    """A malformed trajectory file; the message starts with ``file:line:``."""

    def __init__(self, path: str, line: int | None, message: str):
        self.path = path
        self.line = line
        self.detail = message
        where = f"{path}:{line}" if line is not None else path
        super().__init__(f"{where}: {message}")


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference trajectory sampled every ``dt`` seconds (all arrays float64, same length).

    ``t`` starts at 0. ``theta`` is continuous (unwrapped). ``v``, ``w`` are the reference's
    linear and angular velocities (vR, omegaR) and ``vdot`` is dvR/dt. ``initial_pose`` is the
    robot's default start ``(x, y, theta)`` for this scenario.
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray
    vdot: np.ndarray
    dt: float
    name: str
    initial_pose: Pose = ORIGIN

    def __post_init__(self) -> None:
        n = None
        for f in ("t", "x", "y", "theta", "v", "w", "vdot"):
            a = np.ascontiguousarray(getattr(self, f), dtype=np.float64)
            if a.ndim != 1:
                raise ValueError(f"Reference.{f} must be one-dimensional")
            if n is None:
                n = a.shape[0]
            elif a.shape[0] != n:
                raise ValueError(f"Reference.{f} has {a.shape[0]} samples, expected {n}")
            a.setflags(write=False)  # shared by many runs: nobody may change it
            object.__setattr__(self, f, a)
        if not n:
            raise ValueError("a Reference needs at least one sample")
        if not (self.dt > 0.0 and math.isfinite(self.dt)):
            raise ValueError(f"Reference.dt must be positive, got {self.dt!r}")
        object.__setattr__(self, "initial_pose", _pose3(self.initial_pose))

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Time of the last sample, in seconds."""
        return float(self.t[-1])

    def pose(self, k: int) -> Pose:
        """The reference pose at sample ``k``."""
        return (float(self.x[k]), float(self.y[k]), float(self.theta[k]))

    def with_initial_pose(self, pose: Sequence[float]) -> Reference:
        """The same reference with another default robot start."""
        return dataclasses.replace(self, initial_pose=_pose3(pose))


# --------------------------------------------------------------------------- helpers


def _pose3(pose: Sequence[float]) -> Pose:
    """A pose as a tuple of three floats (ValueError otherwise)."""
    if len(pose) != 3:
        raise ValueError(f"a pose is (x, y, theta), got {tuple(pose)!r}")
    return (float(pose[0]), float(pose[1]), float(pose[2]))


#: Memory one sample of a run takes: the reference's seven arrays, the recorded run (18
#: columns for the full loop) and the temporaries of a CSV's splines and of the metrics
#: (measured: 170 B a sample for a named trajectory, 220 B for a CSV one).
BYTES_PER_SAMPLE = 240


def available_memory() -> int | None:
    """Bytes of memory a new allocation can have now (Linux: MemAvailable), or None."""
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return int(os.sysconf("SC_AVPHYS_PAGES")) * int(os.sysconf("SC_PAGE_SIZE"))
    except (OSError, ValueError, AttributeError):
        return None


def sample_count(span: float, dt: float, what: str = "the trajectory") -> int:
    """The number of samples 0, dt, ... of ``span`` seconds; ValueError, before anything is
    allocated, when a run that long would not fit into the memory available now."""
    samples = math.floor(span / dt + 1e-9) + 1
    need = samples * BYTES_PER_SAMPLE
    free = available_memory()
    if free is not None and need > free:
        raise ValueError(
            f"{what} spans {span:g} s at dt = {dt:g} s, {samples:.3g} samples: a run needs "
            f"about {human_bytes(need)} of memory, and {human_bytes(free)} is available "
            "(shorten it, or lengthen dt)"
        )
    return int(samples)


def _times(T: float, dt: float) -> np.ndarray:
    """Sample times 0, dt, ..., up to T (inclusive when T is a multiple of dt)."""
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    if not (T > 0.0 and math.isfinite(T)):
        raise ValueError(f"the duration T must be a positive number, got {T!r}")
    if dt > T:
        raise ValueError(f"dt ({dt}) is longer than the duration T ({T})")
    n = sample_count(T, dt)
    return np.arange(n, dtype=np.float64) * dt


def _from_derivatives(
    name: str,
    t: np.ndarray,
    dt: float,
    x: np.ndarray,
    y: np.ndarray,
    dx: np.ndarray,
    dy: np.ndarray,
    ddx: np.ndarray,
    ddy: np.ndarray,
    initial_pose: Sequence[float],
) -> Reference:
    """A forward-moving reference from a path's position and its first two time derivatives."""
    v = np.hypot(dx, dy)
    if np.any(v <= 0.0):
        raise ValueError(f"{name}: the reference stops (zero speed), its heading is undefined")
    theta = np.unwrap(np.arctan2(dy, dx))
    w = (dx * ddy - dy * ddx) / (v * v)
    vdot = (dx * ddx + dy * ddy) / v
    return Reference(t, x, y, theta, v, w, vdot, dt, name, _pose3(initial_pose))


# --------------------------------------------------------------------------- paper scenarios


def circle(
    T: float = 10.0,
    dt: float = 1e-3,
    radius: float = 1.0,
    speed: float = 1.0,
    initial_pose: Sequence[float] = ORIGIN,
) -> Reference:
    """``circle`` (docs/paper.md): xr = cos t, yr = sin t, thetar = t + pi/2 (vR = 1, omegaR = 1).

    ``radius`` and ``speed`` generalise it (counter-clockwise, centred on the origin).
    """
    t, om = _circle_times("circle", T, dt, radius, speed)
    x, y, theta = radius * np.cos(om * t), radius * np.sin(om * t), om * t + 0.5 * math.pi
    return _circular("circle", t, dt, x, y, theta, speed, om, initial_pose)


def _circle_times(
    name: str, T: float, dt: float, radius: float, speed: float
) -> tuple[np.ndarray, float]:
    """The sample times and the angular rate of a circle run (radius and speed checked)."""
    if not (radius > 0.0 and speed > 0.0):
        raise ValueError(f"{name}: radius and speed must be positive")
    return _times(T, dt), speed / radius


def _circular(
    name: str,
    t: np.ndarray,
    dt: float,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    speed: float,
    om: float,
    initial_pose: Sequence[float],
) -> Reference:
    """A reference at constant speed and turn rate (so vdot = 0)."""
    n = t.shape[0]
    return Reference(
        t,
        x,
        y,
        theta,
        np.full(n, speed),
        np.full(n, om),
        np.zeros(n),
        dt,
        name,
        _pose3(initial_pose),
    )


def circle_lateral(
    T: float = 10.0,
    dt: float = 1e-3,
    radius: float = 1.0,
    speed: float = 1.0,
    initial_pose: Sequence[float] = ORIGIN,
) -> Reference:
    """``circle-lateral`` (docs/paper.md): xr = sin t, yr = -cos t, thetar = t.

    The reference starts at (0, -1) heading along +x, so the robot at the origin starts beside it.
    """
    t, om = _circle_times("circle-lateral", T, dt, radius, speed)
    x, y, theta = radius * np.sin(om * t), -radius * np.cos(om * t), om * t
    return _circular("circle-lateral", t, dt, x, y, theta, speed, om, initial_pose)


def sine(
    T: float = 20.0,
    dt: float = 1e-3,
    amplitude: float = 1.0,
    x_start: float = 10.0,
    speed_x: float = 1.0,
    initial_pose: Sequence[float] = ORIGIN,
) -> Reference:
    """``sine`` (docs/paper.md): yr = sin(xr - 10) with xr' = 1 from xr = 10; robot at the origin.

    vR = sqrt(1 + cos^2(xr - 10)); thetar = atan2(yr', xr'); omegaR is its derivative.
    """
    if not speed_x > 0.0:
        raise ValueError("sine: speed_x must be positive")
    t = _times(T, dt)
    ph = speed_x * t
    n = t.shape[0]
    return _from_derivatives(
        "sine",
        t,
        dt,
        x_start + ph,
        amplitude * np.sin(ph),
        np.full(n, speed_x),
        amplitude * speed_x * np.cos(ph),
        np.zeros(n),
        -amplitude * speed_x * speed_x * np.sin(ph),
        initial_pose,
    )


# --------------------------------------------------------------------------- other shapes


def figure_eight(
    T: float | None = None,
    dt: float = 1e-3,
    size: float = 2.0,
    period: float = 4.0 * math.pi,
    initial_pose: Sequence[float] = ORIGIN,
) -> Reference:
    """A figure-eight (lemniscate of Gerono): x = a sin(W t), y = (a/2) sin(2 W t), W = 2 pi/period.

    It starts at the origin heading 45 degrees; ``T`` defaults to one period.
    """
    if not (size > 0.0 and period > 0.0):
        raise ValueError("figure-eight: size and period must be positive")
    t = _times(period if T is None else T, dt)
    om = 2.0 * math.pi / period
    a = size
    s1, c1 = np.sin(om * t), np.cos(om * t)
    s2, c2 = np.sin(2.0 * om * t), np.cos(2.0 * om * t)
    return _from_derivatives(
        "figure-eight",
        t,
        dt,
        a * s1,
        0.5 * a * s2,
        a * om * c1,
        a * om * c2,
        -a * om * om * s1,
        -2.0 * a * om * om * s2,
        initial_pose,
    )


def line(
    T: float = 10.0,
    dt: float = 1e-3,
    speed: float = 1.0,
    heading: float = 0.25 * math.pi,
    start: Sequence[float] = (0.0, 0.0),
    initial_pose: Sequence[float] = ORIGIN,
) -> Reference:
    """A straight line from ``start`` at constant ``speed`` along ``heading`` (radians).

    With the defaults the robot at (0, 0, 0) starts on the line 45 degrees off its heading.
    """
    if not speed > 0.0:
        raise ValueError("line: speed must be positive")
    t = _times(T, dt)
    n = t.shape[0]
    return Reference(
        t,
        start[0] + speed * math.cos(heading) * t,
        start[1] + speed * math.sin(heading) * t,
        np.full(n, float(heading)),
        np.full(n, speed),
        np.zeros(n),
        np.zeros(n),
        dt,
        "line",
        _pose3(initial_pose),
    )


# --------------------------------------------------------------------------- polyline


@dataclass(frozen=True)
class _Piece:
    """One piece of a polyline path: a straight line or a circular arc, by arc length."""

    s0: float  # arc length at its start
    length: float
    p0: tuple[float, float]  # start point
    h0: float  # heading at its start (continuous)
    curvature: float  # 0 for a line, +-1/r for an arc (sign: left turn positive)


def _polyline_pieces(pts: np.ndarray, corner_radius: float) -> tuple[list[_Piece], float]:
    m = pts.shape[0]
    seg = np.diff(pts, axis=0)
    lengths = np.hypot(seg[:, 0], seg[:, 1])
    units = seg / lengths[:, None]
    # Turn angle and tangent length at every interior waypoint.
    turn = np.zeros(m)
    tangent = np.zeros(m)
    for j in range(1, m - 1):
        a, b = units[j - 1], units[j]
        ang = math.atan2(a[0] * b[1] - a[1] * b[0], a[0] * b[0] + a[1] * b[1])
        if abs(ang) > math.pi - 1e-9:
            raise ValueError(
                f"polyline: the path reverses direction at waypoint {j}; "
                "a rounded corner cannot join it"
            )
        turn[j] = ang
    for j in range(1, m - 1):
        if turn[j] == 0.0 or corner_radius <= 0.0:
            continue
        half = math.tan(0.5 * abs(turn[j]))
        # A segment shared by two corners gives each at most half of its length.
        left = lengths[j - 1] if j - 1 == 0 else 0.5 * lengths[j - 1]
        right = lengths[j] if j == m - 2 else 0.5 * lengths[j]
        tangent[j] = min(corner_radius * half, left, right)
    pieces: list[_Piece] = []
    s = 0.0
    h = math.atan2(units[0][1], units[0][0])
    for i in range(m - 1):
        u = units[i]
        start = pts[i] + u * tangent[i]
        ln = lengths[i] - tangent[i] - tangent[i + 1]
        if ln > 1e-12:
            pieces.append(_Piece(s, ln, (float(start[0]), float(start[1])), h, 0.0))
            s += ln
        j = i + 1
        if j <= m - 2 and tangent[j] > 0.0:
            r = tangent[j] / math.tan(0.5 * abs(turn[j]))
            p0 = pts[j] - u * tangent[j]
            arc = r * abs(turn[j])
            pieces.append(
                _Piece(s, arc, (float(p0[0]), float(p0[1])), h, math.copysign(1.0 / r, turn[j]))
            )
            s += arc
        h += turn[j] if j <= m - 2 else 0.0
    return pieces, s


def _polyline_eval(
    pieces: list[_Piece], s: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Position, heading and curvature at arc lengths ``s`` (clamped to the path)."""
    starts = np.array([p.s0 for p in pieces])
    idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, len(pieces) - 1)
    x = np.empty_like(s)
    y = np.empty_like(s)
    h = np.empty_like(s)
    k = np.empty_like(s)
    for i, p in enumerate(pieces):
        sel = idx == i
        if not np.any(sel):
            continue
        sig = np.clip(s[sel] - p.s0, 0.0, p.length)
        if p.curvature == 0.0:
            x[sel] = p.p0[0] + sig * math.cos(p.h0)
            y[sel] = p.p0[1] + sig * math.sin(p.h0)
            h[sel] = p.h0
        else:
            r = 1.0 / abs(p.curvature)
            sg = math.copysign(1.0, p.curvature)
            cx = p.p0[0] - sg * r * math.sin(p.h0)
            cy = p.p0[1] + sg * r * math.cos(p.h0)
            hh = p.h0 + p.curvature * sig
            x[sel] = cx + sg * r * np.sin(hh)
            y[sel] = cy - sg * r * np.cos(hh)
            h[sel] = hh
        k[sel] = p.curvature
    return x, y, h, k


def polyline(
    waypoints: Sequence[Sequence[float]] | np.ndarray,
    speed: float = 0.5,
    corner_radius: float = 0.25,
    dt: float = 1e-3,
    profile: str = "constant",
    accel: float = 0.5,
    hold: float = 0.0,
    initial_pose: Sequence[float] | None = None,
    name: str = "polyline",
) -> Reference:
    """Straight segments through ``waypoints`` joined by circular arcs of ``corner_radius``.

    A corner's radius shrinks where the adjacent segments are too short for it. ``profile`` is
    ``"constant"`` (``speed`` from start to end) or ``"trapezoidal"`` (from rest, accelerating
    at ``accel`` to ``speed`` and braking to rest at the end). After the end the reference holds
    the final pose for ``hold`` seconds. The robot starts by default at the first waypoint,
    facing the first segment.
    """
    pts = np.asarray(waypoints, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError("polyline: waypoints must be a sequence of (x, y) pairs")
    if not np.all(np.isfinite(pts)):
        raise ValueError("polyline: waypoints must be finite numbers")
    keep = np.ones(pts.shape[0], dtype=bool)
    keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-12  # drop repeated points
    pts = pts[keep]
    if pts.shape[0] < 2:
        raise ValueError("polyline: needs at least two distinct waypoints")
    if not (speed > 0.0 and math.isfinite(speed)):
        raise ValueError("polyline: speed must be positive")
    if corner_radius < 0.0:
        raise ValueError("polyline: corner_radius must be >= 0")
    if hold < 0.0:
        raise ValueError("polyline: hold must be >= 0")
    pieces, total = _polyline_pieces(pts, corner_radius)

    if profile == "constant":
        t_ramp, v_top, t_move = 0.0, speed, total / speed
    elif profile == "trapezoidal":
        if not accel > 0.0:
            raise ValueError("polyline: accel must be positive")
        if total >= speed * speed / accel:
            t_ramp, v_top = speed / accel, speed
            t_move = 2.0 * t_ramp + (total - speed * t_ramp) / speed
        else:  # too short to reach the cruise speed: a triangular profile
            v_top = math.sqrt(accel * total)
            t_ramp = v_top / accel
            t_move = 2.0 * t_ramp
    else:
        raise ValueError(f"polyline: unknown speed profile {profile!r} (constant, trapezoidal)")

    t_end = t_move + hold
    # Samples up to t_end (the last within dt of the end: a sample past the end of a constant
    # profile would show a stopped reference).
    n = sample_count(t_end, dt, f"{name} (at {speed:g} m/s)")
    t = np.arange(n, dtype=np.float64) * dt
    tm = np.minimum(t, t_move)
    if t_ramp > 0.0:
        a = v_top / t_ramp
        up = tm < t_ramp
        down = tm > t_move - t_ramp
        s = np.where(up, 0.5 * a * tm * tm, v_top * (tm - 0.5 * t_ramp))
        td = t_move - tm
        s = np.where(down, total - 0.5 * a * td * td, s)
        sd = np.where(up, a * tm, np.where(down, a * td, v_top))
        sdd = np.where(up, a, np.where(down, -a, 0.0))
    else:
        s = v_top * tm
        sd = np.full(n, v_top)
        sdd = np.zeros(n)
    moving = t <= t_move
    sd = np.where(moving, sd, 0.0)
    sdd = np.where(moving, sdd, 0.0)
    s = np.clip(s, 0.0, total)
    x, y, h, k = _polyline_eval(pieces, s)
    if initial_pose is None:
        initial_pose = (float(pts[0, 0]), float(pts[0, 1]), pieces[0].h0)
    return Reference(t, x, y, h, sd, k * sd, sdd, dt, name, _pose3(initial_pose))


# --------------------------------------------------------------------------- CSV


def _spline_second_derivatives(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Second derivatives at the knots of the natural cubic spline through (t, y)."""
    n = t.shape[0]
    m = np.zeros(n)
    if n < 3:
        return m
    h = np.diff(t)
    # Tridiagonal system for the interior second derivatives (Thomas algorithm).
    sub = h[:-1].copy()
    diag = 2.0 * (h[:-1] + h[1:])
    sup = h[1:].copy()
    rhs = 6.0 * (np.diff(y[1:]) / h[1:] - np.diff(y[:-1]) / h[:-1])
    k = n - 2
    for i in range(1, k):
        f = sub[i] / diag[i - 1]
        diag[i] -= f * sup[i - 1]
        rhs[i] -= f * rhs[i - 1]
    sol = np.empty(k)
    sol[-1] = rhs[-1] / diag[-1]
    for i in range(k - 2, -1, -1):
        sol[i] = (rhs[i] - sup[i] * sol[i + 1]) / diag[i]
    m[1:-1] = sol
    return m


def _spline_eval(
    t: np.ndarray, y: np.ndarray, m: np.ndarray, tq: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Value, first and second derivative of the cubic spline (knots t, y, moments m) at tq."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, t.shape[0] - 2)
    h = t[i + 1] - t[i]
    a = (t[i + 1] - tq) / h
    b = (tq - t[i]) / h
    mi, mj = m[i], m[i + 1]
    val = a * y[i] + b * y[i + 1] + ((a**3 - a) * mi + (b**3 - b) * mj) * h * h / 6.0
    d1 = (y[i + 1] - y[i]) / h + ((1.0 - 3.0 * a * a) * mi + (3.0 * b * b - 1.0) * mj) * h / 6.0
    d2 = a * mi + b * mj
    return val, d1, d2


_CSV_COLUMNS = ("t", "x", "y", "theta")


def _read_csv(path: str) -> tuple[np.ndarray, int]:
    """Rows of (t, x, y, theta) from a CSV file, checked, with the last data line's number."""
    try:
        with open(path, encoding="utf-8") as fh:
            lines = fh.read().splitlines()
    except OSError as exc:
        raise TrajectoryError(path, None, f"cannot read the file: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise TrajectoryError(path, None, "not a text (UTF-8) file") from None
    order: list[int] | None = None
    rows: list[list[float]] = []
    last_line = 0
    prev_t: float | None = None
    for no, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        fields = [f.strip() for f in text.split(",")]
        if order is None:
            names = [f.lower() for f in fields]
            if sorted(names) != sorted(_CSV_COLUMNS):
                try:
                    [float(f) for f in fields]
                    hint = "missing header line"
                except ValueError:
                    hint = f"bad header {text!r}"
                raise TrajectoryError(path, no, f"{hint}; expected the columns t,x,y,theta")
            order = [names.index(c) for c in _CSV_COLUMNS]
            continue
        if len(fields) != 4:
            raise TrajectoryError(path, no, f"expected 4 fields (t,x,y,theta), found {len(fields)}")
        vals: list[float] = []
        for col, f in zip(names, fields, strict=True):
            try:
                val = float(f)
            except ValueError:
                raise TrajectoryError(path, no, f"{col}: {f!r} is not a number") from None
            if not math.isfinite(val):
                raise TrajectoryError(path, no, f"{col}: {f!r} is not a finite number")
            vals.append(val)
        row = [vals[j] for j in order]
        if prev_t is not None and not row[0] > prev_t:
            raise TrajectoryError(
                path, no, f"t = {row[0]:g} does not increase (previous row has t = {prev_t:g})"
            )
        prev_t = row[0]
        rows.append(row)
        last_line = no
    if order is None:
        raise TrajectoryError(
            path, 1 if lines else None, "empty file; expected a header t,x,y,theta"
        )
    if len(rows) < 2:
        raise TrajectoryError(
            path, last_line or None, f"needs at least 2 timed poses, found {len(rows)}"
        )
    return np.array(rows, dtype=np.float64), last_line


def from_csv(
    path: str | os.PathLike[str],
    dt: float = 1e-3,
    initial_pose: Sequence[float] | None = None,
    name: str | None = None,
) -> Reference:
    """Timed poses from a CSV file (header ``t,x,y,theta``; rows evenly or unevenly spaced).

    x(t), y(t) and the unwrapped theta(t) are interpolated by natural cubic splines and
    resampled every ``dt`` from the first row's time (which becomes t = 0). The reference
    velocities follow from the splines: vR = x' cos(theta) + y' sin(theta) (negative when the
    poses move backwards), omegaR = theta', and vR' by differentiating vR. Blank lines and lines
    starting with ``#`` are skipped. A malformed file raises :class:`TrajectoryError` whose
    message starts with ``file:line:``. The robot starts by default at the first pose.
    """
    p = os.fspath(path)
    data, last_line = _read_csv(p)
    tk, xk, yk = data[:, 0], data[:, 1], data[:, 2]
    thk = np.unwrap(data[:, 3])
    span = float(tk[-1] - tk[0])
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ValueError(f"dt must be a positive number, got {dt!r}")
    if dt > span:
        raise TrajectoryError(
            p, last_line, f"the poses span {span:g} s, shorter than one step dt = {dt:g} s"
        )
    try:
        n = sample_count(span, dt, "the CSV trajectory")
    except ValueError as exc:
        raise TrajectoryError(p, last_line, str(exc)) from None
    t = np.arange(n, dtype=np.float64) * dt
    tq = tk[0] + t
    x, dx, ddx = _spline_eval(tk, xk, _spline_second_derivatives(tk, xk), tq)
    y, dy, ddy = _spline_eval(tk, yk, _spline_second_derivatives(tk, yk), tq)
    th, dth, _ = _spline_eval(tk, thk, _spline_second_derivatives(tk, thk), tq)
    c, s = np.cos(th), np.sin(th)
    v = dx * c + dy * s
    vdot = ddx * c + ddy * s + dth * (-dx * s + dy * c)
    if initial_pose is None:
        initial_pose = (float(xk[0]), float(yk[0]), float(data[0, 3]))
    stem = name or os.path.splitext(os.path.basename(p))[0]
    return Reference(t, x, y, th, v, dth, vdot, dt, stem, _pose3(initial_pose))


# --------------------------------------------------------------------------- by name

#: Trajectory constructors by their CLI names.
BUILDERS: dict[str, Callable[..., Reference]] = {
    "circle": circle,
    "circle-lateral": circle_lateral,
    "sine": sine,
    "figure-eight": figure_eight,
    "line": line,
}


def by_name(name: str, **kw: Any) -> Reference:
    """Build a named trajectory (``circle``, ``circle-lateral``, ``sine``, ``figure-eight``,
    ``line``) with keyword overrides such as ``T`` and ``dt``."""
    try:
        build = BUILDERS[name]
    except KeyError:
        raise ValueError(
            f"unknown trajectory {name!r} (choose from {', '.join(BUILDERS)} or a .csv file)"
        ) from None
    return build(**kw)


def resolve(spec: str, dt: float = 1e-3, T: float | None = None) -> Reference:
    """A trajectory from a CLI argument: a name from :data:`BUILDERS` or a path to a CSV file.

    ``T`` overrides a named trajectory's duration (a CSV file has its own).
    """
    if spec in BUILDERS:
        return by_name(spec, dt=dt) if T is None else by_name(spec, dt=dt, T=T)
    if spec.lower().endswith(".csv") or os.path.sep in spec:
        if T is not None:
            raise ValueError(f"{spec}: a CSV trajectory has its own duration; drop T (--T)")
        return from_csv(spec, dt=dt)
    return by_name(spec)  # raises the "unknown trajectory" error
