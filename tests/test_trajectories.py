"""Reference trajectories: consistency of v, w, vdot with the poses; polyline; CSV files."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from penps_sim.world import trajectories as tr


def _check_consistent(ref: tr.Reference, tol: float, skip: np.ndarray | None = None) -> None:
    """v, w, vdot agree with central differences of x, y, theta (errors O(dt^2))."""
    dt = ref.dt
    sl = slice(1, -1)
    dx = (ref.x[2:] - ref.x[:-2]) / (2 * dt)
    dy = (ref.y[2:] - ref.y[:-2]) / (2 * dt)
    dth = (ref.theta[2:] - ref.theta[:-2]) / (2 * dt)
    dv = (ref.v[2:] - ref.v[:-2]) / (2 * dt)
    err = np.stack(
        [
            dx - ref.v[sl] * np.cos(ref.theta[sl]),
            dy - ref.v[sl] * np.sin(ref.theta[sl]),
            dth - ref.w[sl],
            dv - ref.vdot[sl],
        ]
    )
    if skip is not None:
        err = err[:, ~skip[sl]]
    assert np.max(np.abs(err)) < tol


@pytest.mark.parametrize("name", ["circle", "circle-lateral", "sine", "figure-eight", "line"])
def test_named_references_are_consistent(name: str) -> None:
    ref = tr.by_name(name, dt=1e-3)
    assert ref.name == name and ref.t[0] == 0.0 and ref.dt == 1e-3
    assert np.all(np.diff(ref.t) > 0) and np.all(ref.v > 0)
    _check_consistent(ref, 1e-5)
    assert ref.initial_pose == (0.0, 0.0, 0.0)  # docs/paper.md: the robot starts at the origin


def test_paper_scenarios_as_notes_define_them() -> None:
    c = tr.circle()
    assert c.duration == pytest.approx(10.0) and c.n == 10001
    assert (c.x[0], c.y[0], c.theta[0]) == pytest.approx((1.0, 0.0, math.pi / 2))
    lat = tr.circle_lateral()
    assert (lat.x[0], lat.y[0], lat.theta[0]) == pytest.approx((0.0, -1.0, 0.0))
    s = tr.sine()
    assert s.duration == pytest.approx(20.0)
    k = 1234
    assert s.y[k] == pytest.approx(math.sin(s.x[k] - 10.0))
    assert s.v[k] == pytest.approx(math.sqrt(1 + math.cos(s.x[k] - 10.0) ** 2))
    assert (s.x[0], s.y[0], s.theta[0]) == pytest.approx((10.0, 0.0, math.pi / 4))


def test_unknown_name_and_bad_durations() -> None:
    with pytest.raises(ValueError, match="unknown trajectory 'spiral'"):
        tr.by_name("spiral")
    with pytest.raises(ValueError, match="positive"):
        tr.circle(T=-1.0)
    with pytest.raises(ValueError, match="dt"):
        tr.circle(dt=0.0)


def test_polyline_rounds_corners_and_follows_profile() -> None:
    pts = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (4.0, 2.0)]
    ref = tr.polyline(pts, speed=0.5, corner_radius=0.4, dt=1e-3)
    # Ends at the waypoints; starts on the path facing the first segment.
    assert (ref.x[0], ref.y[0]) == pytest.approx((0.0, 0.0))
    assert (ref.x[-1], ref.y[-1]) == pytest.approx((4.0, 2.0), abs=1e-3)
    assert ref.initial_pose == pytest.approx((0.0, 0.0, 0.0))
    # Each quarter-turn corner shortens the path by r (2 - pi/2).
    length = 6.0 - 2 * 0.4 * (2 - math.pi / 2)
    assert ref.duration == pytest.approx(length / 0.5, abs=1e-3)
    step = np.hypot(np.diff(ref.x), np.diff(ref.y))
    assert np.max(step) <= 0.5 * 1e-3 * (1 + 1e-9)  # continuous path at constant speed
    assert np.max(np.abs(ref.w)) == pytest.approx(0.5 / 0.4)  # arcs of radius 0.4
    assert ref.theta[-1] == pytest.approx(0.0, abs=1e-9)  # left then right turn
    # Curvature jumps where arcs meet lines: skip those samples in the derivative check.
    jumps = np.zeros(ref.n, dtype=bool)
    idx = np.flatnonzero(np.diff(ref.w) != 0)
    for i in idx:
        jumps[max(0, i - 1) : i + 3] = True
    _check_consistent(ref, 1e-6, skip=jumps)


def test_polyline_trapezoidal_and_short_segments() -> None:
    pts = [(0.0, 0.0), (1.0, 0.0), (1.0, 0.3), (3.0, 0.3)]
    ref = tr.polyline(pts, speed=1.0, corner_radius=1.0, dt=1e-3, profile="trapezoidal", hold=0.5)
    assert ref.v[0] == 0.0 and ref.v[-1] == 0.0 and np.max(ref.v) <= 1.0 + 1e-12
    assert np.max(np.abs(ref.vdot)) == pytest.approx(0.5)
    # The 0.3 m segment limits both corners' tangents to 0.15 m (radius 0.15 at 90 degrees).
    assert np.max(np.abs(ref.w / np.where(ref.v > 1e-9, ref.v, np.inf))) == pytest.approx(
        1 / 0.15, rel=1e-6
    )
    with pytest.raises(ValueError, match="reverses direction at waypoint 1"):
        tr.polyline([(0, 0), (1, 0), (0, 0)])
    with pytest.raises(ValueError, match="two distinct"):
        tr.polyline([(1, 1), (1, 1)])


def _write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "poses.csv"
    p.write_text(text)
    return str(p)


def test_csv_uneven_circle_reproduces_velocities(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    t = np.sort(np.concatenate([[0.0, 6.0], rng.uniform(0, 6, 120)]))
    lines = ["t,x,y,theta"] + [
        f"{ti!r},{math.cos(ti)!r},{math.sin(ti)!r},{math.atan2(math.cos(ti), -math.sin(ti))!r}"
        for ti in t.tolist()
    ]
    ref = tr.from_csv(_write(tmp_path, "\n".join(lines)), dt=1e-3)
    assert ref.duration == pytest.approx(6.0, abs=1e-3)
    inner = slice(500, -500)  # natural end conditions disturb the ends only
    assert np.max(np.abs(ref.v[inner] - 1.0)) < 1e-3
    assert np.max(np.abs(ref.w[inner] - 1.0)) < 1e-3
    assert np.max(np.abs(ref.vdot[inner])) < 0.05
    assert ref.initial_pose == pytest.approx((1.0, 0.0, math.pi / 2))


def test_csv_backwards_motion_gives_negative_speed(tmp_path: Path) -> None:
    text = "# reversing\nt,x,y,theta\n0,0,0,0\n1,-1,0,0\n2,-2,0,0\n"
    ref = tr.from_csv(_write(tmp_path, text), dt=1e-2)
    assert np.allclose(ref.v, -1.0) and np.allclose(ref.w, 0.0)


@pytest.mark.parametrize(
    "text, line, message",
    [
        ("", None, "empty file"),
        ("0,0,0,0\n1,1,0,0\n", 1, "missing header"),
        ("time,x,y,theta\n0,0,0,0\n", 1, "bad header"),
        ("t,x,y,theta\n0,0,0,0\n1,1,0\n", 3, "expected 4 fields"),
        ("t,x,y,theta\n0,0,0,0\n\n1,abc,0,0\n", 4, "x: 'abc' is not a number"),
        ("t,x,y,theta\n0,0,0,0\n1,1,nan,0\n", 3, "not a finite number"),
        ("t,x,y,theta\n0,0,0,0\n1,1,0,0\n1,2,0,0\n", 4, "does not increase"),
        ("t,x,y,theta\n0,0,0,0\n", 2, "at least 2 timed poses"),
    ],
)
def test_csv_errors_name_the_line(tmp_path: Path, text: str, line, message: str) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(tr.TrajectoryError) as info:
        tr.from_csv(path)
    where = f"{path}:{line}: " if line is not None else f"{path}: "
    assert str(info.value).startswith(where), str(info.value)
    assert message in str(info.value)
    assert info.value.line == line


def test_csv_missing_file(tmp_path: Path) -> None:
    with pytest.raises(tr.TrajectoryError, match="cannot read"):
        tr.from_csv(tmp_path / "nope.csv")


def test_columns_in_any_order(tmp_path: Path) -> None:
    ref = tr.from_csv(_write(tmp_path, "theta,t,y,x\n0,0,0,0\n0,1,0,2\n"), dt=0.1)
    assert ref.x[-1] == pytest.approx(2.0) and np.allclose(ref.v, 2.0)
