"""Map files: parsing, coordinates, clearance and clear errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from penps_sim.world.maps import MapError, load_map, parse_map, shipped_maps

FIX = Path(__file__).parent / "fixtures" / "maps"


def test_parse_small_map_coordinates() -> None:
    m = parse_map("; c\ncell 0.5\n#..t\n.S.T\n.s..\n", "x.map")
    assert (m.width, m.height) == (4, 3)
    assert m.cell == 0.5
    # Rows are stored bottom-up: the '#' in the top row is at j = 2.
    assert m.occupied[2, 0] and m.occupied.sum() == 1
    assert m.marks == {"S": (1, 1), "T": (3, 1), "S1": (1, 0), "T1": (3, 2)}
    assert m.to_world(1, 1) == (0.0, 0.0)  # origin at S
    assert m.to_world(3, 2) == (1.0, 0.5)
    assert m.to_cell(1.0, 0.5) == (3, 2)
    assert m.pairs() == [("S", "T"), ("S1", "T1")]


def test_clearance_to_obstacles_and_edge() -> None:
    m = parse_map("cell 1\n#....\n..S.T\n", "c.map")
    # Obstacle square at cell (0, 1): world centre (-2, 1), spans x in [-2.5, -1.5].
    assert m.clearance(np.array([-1.0]), np.array([1.0]))[0] == pytest.approx(0.5)
    # Right edge of the map at x = 2.5; the point (2, 0) is 0.5 from it and from the bottom.
    assert m.clearance(np.array([2.0]), np.array([0.0]))[0] == pytest.approx(0.5)
    assert m.clearance(np.array([9.0]), np.array([0.0]))[0] == 0.0  # outside the map


@pytest.mark.parametrize(
    ("name", "where", "words"),
    [
        ("bad_char.map", "bad_char.map:4:3:", "unknown cell character 'x'"),
        ("ragged.map", "ragged.map:4:5:", "row has 4 cells, expected 5"),
        ("bad_cell.map", "bad_cell.map:1:6:", "cell size must be positive"),
        ("no_target.map", "no_target.map:2:1:", "no T mark"),
        ("two_starts.map", "two_starts.map:3:3:", "second S mark (first at 2:2)"),
        ("s1_without_t1.map", "s1_without_t1.map:3:3:", "S1 ('s'/'t') given without T1"),
        ("bad_header.map", "bad_header.map:1:1:", "expected the header `cell SIZE`"),
        ("empty.map", "empty.map:2:1:", "empty map"),
    ],
)
def test_bad_map_files_name_the_place(name: str, where: str, words: str) -> None:
    with pytest.raises(MapError) as info:
        load_map(FIX / name)
    msg = str(info.value)
    assert msg.startswith(str(FIX / name).replace(name, "") + where), msg
    assert words in msg
    assert "\n" not in msg


def test_missing_file() -> None:
    with pytest.raises(MapError, match="no such map file"):
        load_map(FIX / "nope.map")


def test_shipped_maps_load_with_two_pairs() -> None:
    maps = shipped_maps()
    assert len(maps) >= 2
    for p in maps:
        m = load_map(p)
        assert m.pairs() == [("S", "T"), ("S1", "T1")]
        assert m.occupied.any()
