"""Grid path planning: A* with a clearance margin, and smoothing into a drivable reference.

The pipeline for one start/target pair of a :class:`~penps_sim.world.maps.GridMap`:

1. :func:`inflate` blocks every cell whose centre lies closer than ``margin`` metres to an
   obstacle square (the robot's body plus a safety distance) or closer than ``edge_margin`` to
   the map's outer edge. :func:`plan` uses the robot's radius as ``edge_margin``: the body
   stays on the map, and since every cell centre is half a cell from the edge, the edge alone
   never blocks a cell (a map without obstacles always plans).
2. :func:`astar` finds a shortest 8-connected path over the free cells. A diagonal move is
   allowed only when both orthogonal neighbours it passes are free too (no corner cutting).
   Costs are 1 per orthogonal and sqrt(2) per diagonal move (in cells); the octile heuristic is
   admissible and consistent, so the path is optimal.
3. :func:`shortcut` removes the staircase of an 8-connected path by line-of-sight: it keeps a
   waypoint only when the straight segment that would skip it passes closer than ``margin`` to
   an obstacle.
4. :func:`plan` joins the waypoints by straight lines and circular arcs with
   :func:`penps_sim.world.trajectories.polyline` (rounded corners, a speed profile). It shrinks the
   corner radius where a rounded corner would cut into the clearance the robot needs.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np

from penps_sim.world.maps import GridMap
from penps_sim.world.trajectories import Reference

SQRT2 = math.sqrt(2.0)

#: The eight moves (di, dj) and their costs in cells.
MOVES: tuple[tuple[int, int, float], ...] = (
    (1, 0, 1.0),
    (-1, 0, 1.0),
    (0, 1, 1.0),
    (0, -1, 1.0),
    (1, 1, SQRT2),
    (1, -1, SQRT2),
    (-1, 1, SQRT2),
    (-1, -1, SQRT2),
)


class PlanError(ValueError):
    """No path exists, or a start/target is not usable; the message says which and where."""


def inflate(gmap: GridMap, margin: float, edge_margin: float | None = None) -> np.ndarray:
    """Blocked cells, ``[j, i]`` like ``gmap.occupied``: obstacles plus cells within ``margin``.

    A free cell is blocked when its centre is closer than ``margin`` metres to an obstacle
    square or to the outer edge of the map (a tiny tolerance keeps a centre at exactly
    ``margin`` usable, so a two-cell lane stays open with ``margin = cell / 2``).
    """
    if margin < 0.0:
        raise PlanError(f"clearance margin must be >= 0, got {margin}")
    jj, ii = np.mgrid[0 : gmap.height, 0 : gmap.width]
    i0, j0 = gmap.origin
    x, y = (ii - i0) * gmap.cell, (jj - j0) * gmap.cell
    edge_margin = margin if edge_margin is None else edge_margin
    near_obstacle = gmap.clearance(x, y, edge=False) < margin - 1e-9
    near_edge = gmap.edge_clearance(x, y) < edge_margin - 1e-9
    return gmap.occupied | near_obstacle | near_edge


def _passable(blocked: np.ndarray, i: int, j: int) -> bool:
    h, w = blocked.shape
    return 0 <= i < w and 0 <= j < h and not bool(blocked[j, i])


def move_allowed(blocked: np.ndarray, i: int, j: int, di: int, dj: int) -> bool:
    """True if the move from ``(i, j)`` by ``(di, dj)`` is legal (target free, no corner cut)."""
    if not _passable(blocked, i + di, j + dj):
        return False
    if di != 0 and dj != 0:
        return _passable(blocked, i + di, j) and _passable(blocked, i, j + dj)
    return True


def octile(a: tuple[int, int], b: tuple[int, int]) -> float:
    """The octile distance: exact cost between two cells on an empty 8-connected grid."""
    dx = abs(a[0] - b[0])
    dy = abs(a[1] - b[1])
    return max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)


def astar(
    blocked: np.ndarray, start: tuple[int, int], goal: tuple[int, int]
) -> list[tuple[int, int]]:
    """A shortest path of cells from ``start`` to ``goal`` (both included); raises PlanError.

    Ties are broken deterministically (lower f, then higher g, then insertion order), so the
    same map always gives the same path.
    """
    for name, c in (("start", start), ("goal", goal)):
        if not _passable(blocked, c[0], c[1]):
            raise PlanError(f"{name} cell {c} is an obstacle or within the clearance margin")
    g = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    counter = 0
    heap: list[tuple[float, float, int, tuple[int, int]]] = [(octile(start, goal), 0.0, 0, start)]
    closed: set[tuple[int, int]] = set()
    while heap:
        _, neg_g, _, cur = heapq.heappop(heap)
        if cur in closed:
            continue
        if cur == goal:
            path = [cur]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return path[::-1]
        closed.add(cur)
        gc = -neg_g
        for di, dj, cost in MOVES:
            if not move_allowed(blocked, cur[0], cur[1], di, dj):
                continue
            nxt = (cur[0] + di, cur[1] + dj)
            if nxt in closed:
                continue
            ng = gc + cost
            if ng < g.get(nxt, math.inf) - 1e-12:
                g[nxt] = ng
                parent[nxt] = cur
                counter += 1
                heapq.heappush(heap, (ng + octile(nxt, goal), -ng, counter, nxt))
    raise PlanError(f"no path from {start} to {goal} with the given clearance margin")


def path_cost(path: list[tuple[int, int]]) -> float:
    """Length of a cell path in cells (1 per orthogonal, sqrt(2) per diagonal step)."""
    total = 0.0
    for a, b in zip(path, path[1:], strict=False):
        total += SQRT2 if (a[0] != b[0] and a[1] != b[1]) else 1.0
    return total


def segment_clearance(gmap: GridMap, p: np.ndarray, q: np.ndarray) -> float:
    """Smallest clearance along the segment p-q, sampled every cell/20."""
    n = max(2, int(math.ceil(float(np.hypot(*(q - p))) / (gmap.cell / 20.0))) + 1)
    s = np.linspace(0.0, 1.0, n)
    pts = p[None, :] + s[:, None] * (q - p)[None, :]
    return float(gmap.clearance(pts[:, 0], pts[:, 1]).min())


def _segment_ok(
    gmap: GridMap, p: np.ndarray, q: np.ndarray, margin: float, edge_margin: float
) -> bool:
    """True if the segment p-q keeps ``margin`` from obstacles and ``edge_margin`` from the
    edge (sampled every cell/20)."""
    n = max(2, int(math.ceil(float(np.hypot(*(q - p))) / (gmap.cell / 20.0))) + 1)
    s = np.linspace(0.0, 1.0, n)
    pts = p[None, :] + s[:, None] * (q - p)[None, :]
    x, y = pts[:, 0], pts[:, 1]
    if float(gmap.edge_clearance(x, y).min()) < edge_margin - 1e-9:
        return False
    return float(gmap.clearance(x, y, edge=False).min()) >= margin - 1e-9


def shortcut(
    gmap: GridMap, cells: list[tuple[int, int]], margin: float, edge_margin: float | None = None
) -> np.ndarray:
    """Waypoints (metres, shape (n, 2)) from a cell path by greedy line-of-sight.

    From each kept waypoint it jumps to the farthest later path cell that is visible with at
    least ``margin`` clearance from obstacles (``edge_margin``, default ``margin``, from the
    edge) along the whole segment; the result never has less clearance than the grid path's
    own segments allow.
    """
    pts = np.array([gmap.to_world(i, j) for i, j in cells], dtype=np.float64)
    if len(pts) <= 2:
        return pts
    edge_margin = margin if edge_margin is None else edge_margin
    out = [pts[0]]
    k = 0
    while k < len(pts) - 1:
        nxt = k + 1
        for m in range(len(pts) - 1, k + 1, -1):
            if _segment_ok(gmap, pts[k], pts[m], margin, edge_margin):
                nxt = m
                break
        out.append(pts[nxt])
        k = nxt
    return np.array(out)


@dataclass(frozen=True)
class PlannedPath:
    """A planned path: the A* cells, the waypoints and the drivable reference.

    ``start_pose`` is the robot's initial pose: one cell beside the path's first point
    (perpendicular to the first segment, on a free side), heading along the first segment,
    like the paper's robot at grid (1, 0) for a path starting at grid (0, 0).
    """

    cells: list[tuple[int, int]]
    waypoints: np.ndarray
    reference: Reference
    start_pose: tuple[float, float, float]
    cost_cells: float
    margin: float
    corner_radius: float
    min_clearance: float
    pair: tuple[str, str]


def _start_pose(gmap: GridMap, waypoints: np.ndarray) -> tuple[float, float, float]:
    d = waypoints[1] - waypoints[0]
    heading = math.atan2(d[1], d[0])
    i0, j0 = gmap.to_cell(waypoints[0][0], waypoints[0][1])
    # Candidate offsets one cell away, preferring the one most perpendicular to the path.
    best: tuple[float, tuple[int, int]] | None = None
    for di, dj, _ in MOVES:
        # The robot may start in the margin (it is only off the path), never in an obstacle.
        if not gmap.is_free(i0 + di, j0 + dj):
            continue
        cosang = abs(di * d[0] + dj * d[1]) / (math.hypot(di, dj) * math.hypot(d[0], d[1]))
        key = (cosang + 0.01 * (abs(di) + abs(dj)), (di, dj))
        if best is None or key < best:
            best = key
    if best is None:
        return (float(waypoints[0][0]), float(waypoints[0][1]), heading)
    di, dj = best[1]
    x, y = gmap.to_world(i0 + di, j0 + dj)
    return (x, y, heading)


def plan(
    gmap: GridMap,
    pair: tuple[str, str] = ("S", "T"),
    *,
    margin: float | None = None,
    speed: float = 0.5,
    corner_radius: float | None = None,
    robot_radius: float | None = None,
    dt: float = 1e-3,
    profile: str = "trapezoidal",
    accel: float = 0.5,
    hold: float = 1.0,
) -> PlannedPath:
    """Plan ``pair`` (mark names, e.g. ``("S", "T")``) on ``gmap`` into a drivable reference.

    Defaults scale with the cell size: ``robot_radius = 0.35 * cell`` (the paper's e-puck of
    diameter 0.7 on a grid of step 1); ``margin = 0.75 * cell`` (robot radius plus as much
    again for tracking error; it blocks the 8 neighbours of every obstacle cell, so a lane
    three cells wide leaves its middle cell open); ``corner_radius = cell``. The speed profile
    is trapezoidal by default (from rest, ``accel`` m/s^2 up to ``speed``, braking to rest at
    the target, then holding the target pose for ``hold`` seconds) so the reference never asks
    for a step in speed. The corner radius is halved (down to cell/16) while the rounded
    reference passes closer than ``robot_radius`` to an obstacle.
    """
    from penps_sim.world.trajectories import polyline

    cell = gmap.cell
    margin = 0.75 * cell if margin is None else margin
    corner_radius = cell if corner_radius is None else corner_radius
    robot_radius = 0.35 * cell if robot_radius is None else robot_radius
    for name in pair:
        if name not in gmap.marks:
            have = ", ".join(sorted(gmap.marks))
            raise PlanError(f"{gmap.where()}: the map has no mark {name} (it has {have})")
    # The body must stay on the map; the safety distance applies to obstacles only.
    edge_margin = min(margin, robot_radius)
    blocked = inflate(gmap, margin, edge_margin)
    for name in pair:
        i, j = gmap.marks[name]
        if blocked[j, i]:
            raise PlanError(
                f"{gmap.where(name)}: {name} cell ({i}, {j}) lies within the clearance margin "
                f"({margin:g} m) of an obstacle: move it further from the '#' cells"
            )
    try:
        cells = astar(blocked, gmap.marks[pair[0]], gmap.marks[pair[1]])
    except PlanError as exc:
        raise PlanError(
            f"{gmap.where()}: {pair[0]}->{pair[1]}: {exc} ({margin:g} m from obstacles)"
        ) from None
    if len(cells) < 2:
        raise PlanError(f"{gmap.where(pair[1])}: {pair[0]} and {pair[1]} are the same cell")
    wps = shortcut(gmap, cells, margin, edge_margin)
    radius = corner_radius
    while True:
        ref = polyline(
            wps,
            speed=speed,
            corner_radius=radius,
            dt=dt,
            profile=profile,
            accel=accel,
            hold=hold,
            name=f"{gmap.name}:{pair[0]}->{pair[1]}",
        )
        # Every 10th sample is ample (spacing speed * 10 dt, millimetres) and 10x cheaper.
        clear = float(gmap.clearance(ref.x[::10], ref.y[::10]).min())
        if clear >= robot_radius - 1e-9 or radius <= cell / 16.0:
            break
        radius *= 0.5
    return PlannedPath(
        cells=cells,
        waypoints=wps,
        reference=ref,
        start_pose=_start_pose(gmap, wps),
        cost_cells=path_cost(cells),
        margin=margin,
        corner_radius=radius,
        min_clearance=clear,
        pair=pair,
    )
