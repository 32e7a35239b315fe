"""A* planner: optimality against brute force, clearance margin, no corner cutting, smoothing."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from penps_sim.world.maps import GridMap, load_map, parse_map, shipped_maps
from penps_sim.world.planner import PlanError, astar, inflate, path_cost, plan


def _brute_force_costs(free: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Shortest 8-connected costs by exhaustive relaxation (Bellman-Ford), written separately
    from the planner: a diagonal step needs both orthogonal cells it passes to be free."""
    h, w = free.shape
    cost = np.full((h, w), math.inf)
    cost[start[1], start[0]] = 0.0
    for _ in range(h * w):
        changed = False
        for j in range(h):
            for i in range(w):
                if not free[j, i] or cost[j, i] == math.inf:
                    continue
                for di in (-1, 0, 1):
                    for dj in (-1, 0, 1):
                        if di == dj == 0:
                            continue
                        a, b = i + di, j + dj
                        if not (0 <= a < w and 0 <= b < h) or not free[b, a]:
                            continue
                        if di and dj and not (free[j, a] and free[b, i]):
                            continue
                        c = cost[j, i] + (math.sqrt(2.0) if di and dj else 1.0)
                        if c < cost[b, a] - 1e-12:
                            cost[b, a] = c
                            changed = True
        if not changed:
            break
    return cost


def _clearance_brute(gm: GridMap, i: int, j: int) -> float:
    """Distance from a cell centre to the nearest obstacle square or the outer edge."""
    best = min(i + 0.5, gm.width - i - 0.5, j + 0.5, gm.height - j - 0.5) * gm.cell
    for b in range(gm.height):
        for a in range(gm.width):
            if gm.occupied[b, a]:
                dx = max(abs(a - i) - 0.5, 0.0)
                dy = max(abs(b - j) - 0.5, 0.0)
                best = min(best, math.hypot(dx, dy) * gm.cell)
    return best


@st.composite
def tiny_maps(draw: st.DrawFn) -> tuple[GridMap, float]:
    w = draw(st.integers(3, 7))
    h = draw(st.integers(3, 7))
    occ = np.array(draw(st.lists(st.booleans(), min_size=w * h, max_size=w * h))).reshape(h, w)
    occ &= np.array(draw(st.lists(st.booleans(), min_size=w * h, max_size=w * h))).reshape(h, w)
    cells = [(i, j) for j in range(h) for i in range(w)]
    s = draw(st.sampled_from(cells))
    t = draw(st.sampled_from(cells))
    occ[s[1], s[0]] = False
    occ[t[1], t[0]] = False
    margin = draw(st.sampled_from([0.0, 0.5, 0.6, 0.75]))
    return GridMap(occupied=occ, cell=1.0, marks={"S": s, "T": t}), margin


@settings(max_examples=150, deadline=None)
@given(tiny_maps())
def test_astar_is_optimal_and_legal(case: tuple[GridMap, float]) -> None:
    gm, margin = case
    blocked = inflate(gm, margin)
    s, t = gm.marks["S"], gm.marks["T"]
    free = ~blocked
    if not (free[s[1], s[0]] and free[t[1], t[0]]):
        with pytest.raises(PlanError):
            astar(blocked, s, t)
        return
    best = _brute_force_costs(free, s)[t[1], t[0]]
    if best == math.inf:
        with pytest.raises(PlanError, match="no path"):
            astar(blocked, s, t)
        return
    path = astar(blocked, s, t)
    assert path[0] == s and path[-1] == t
    assert path_cost(path) == pytest.approx(best, abs=1e-9)
    for (i, j), (a, b) in zip(path, path[1:], strict=False):
        assert max(abs(a - i), abs(b - j)) == 1
        if a != i and b != j:  # diagonal: no corner cutting through blocked cells
            assert free[j, a] and free[b, i]
    for i, j in path:
        assert not gm.occupied[j, i]
        assert _clearance_brute(gm, i, j) >= margin - 1e-9


def test_margin_closes_a_narrow_gap() -> None:
    rows = [
        ".........",
        ".........",
        ".........",
        "....#....",
        ".S.....T.",
        "....#....",
        ".........",
        ".........",
        ".........",
    ]
    text = "cell 1\n" + "\n".join(rows) + "\n"
    gm = parse_map(text, "gap.map")
    # Without a margin the path goes straight through the one-cell gap between the pillars.
    straight = astar(inflate(gm, 0.0), gm.marks["S"], gm.marks["T"])
    assert path_cost(straight) == pytest.approx(6.0)
    # With 0.75 the gap and the cells beside the pillars are blocked: a detour.
    detour = astar(inflate(gm, 0.75), gm.marks["S"], gm.marks["T"])
    assert path_cost(detour) > 6.0
    assert all(_clearance_brute(gm, i, j) >= 0.75 for i, j in detour)


def test_no_path_is_a_clear_error() -> None:
    gm = parse_map("cell 1\nS.#..\n..#.T\n..#..\n", "wall.map")
    with pytest.raises(PlanError, match=r"no path from \(0, 2\) to \(4, 1\)"):
        astar(inflate(gm, 0.0), gm.marks["S"], gm.marks["T"])


@pytest.mark.parametrize("path", shipped_maps(), ids=lambda p: p.stem)
def test_plan_shipped_maps(path) -> None:
    gm = load_map(path)
    for pair in gm.pairs():
        pp = plan(gm, pair, dt=0.01)
        ref = pp.reference
        # The rounded reference keeps the robot's body off the obstacles.
        assert gm.clearance(ref.x, ref.y).min() >= 0.35 * gm.cell - 1e-9
        # It starts at the first cell and ends at the target cell, at rest.
        assert (ref.x[0], ref.y[0]) == pytest.approx(gm.to_world(*gm.marks[pair[0]]))
        assert (ref.x[-1], ref.y[-1]) == pytest.approx(gm.to_world(*gm.marks[pair[1]]), abs=1e-6)
        assert ref.v[0] == pytest.approx(0.0, abs=1e-9) and ref.v[-1] == pytest.approx(0.0)
        # The robot starts one cell off the path's start, in a free cell.
        x0, y0, _ = pp.start_pose
        assert math.hypot(x0 - ref.x[0], y0 - ref.y[0]) == pytest.approx(gm.cell, rel=0.5)
        assert gm.is_free(*gm.to_cell(x0, y0))
        # Smoothing only shortens the path.
        assert ref.t[-1] > 0 and pp.waypoints.shape[0] <= len(pp.cells)
