"""Map and planner errors name the file (and line:col); obstacle-free maps plan; the shipped
maps' S1->T1 is a real detour as their descriptions say."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from penps_sim.cli import main as cli
from penps_sim.world.maps import load_map, parse_map, shipped_maps
from penps_sim.world.planner import PlanError, plan


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = cli.main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


# ------------------------------------------------------------------ 5. map errors


def test_start_in_the_margin_names_file_place_and_margin(tmp_path: Path) -> None:
    f = tmp_path / "near.map"
    f.write_text("cell 1\n.......\n.S..#T.\n.......\n")
    with pytest.raises(PlanError) as info:
        plan(load_map(f), ("S", "T"))
    msg = str(info.value)
    assert msg.startswith(f"{f}:3:6: T cell") and "clearance margin (0.75 m)" in msg


def test_no_path_names_the_file(tmp_path: Path) -> None:
    f = tmp_path / "wall.map"
    f.write_text("cell 1\n.....#.....\n.S...#...T.\n.....#.....\n")
    with pytest.raises(PlanError, match=rf"^{f}: S->T: no path"):
        plan(load_map(f), ("S", "T"))


@pytest.mark.parametrize("text", ["cell 1\nS....T\n", "cell 0.5\n.......\n.S...T.\n.......\n"])
def test_map_without_obstacles_plans(text: str) -> None:
    gm = parse_map(text, "open.map")
    assert not gm.occupied.any()
    pp = plan(gm, ("S", "T"), dt=0.01)
    ref = pp.reference
    assert (ref.x[-1], ref.y[-1]) == pytest.approx(gm.to_world(*gm.marks["T"]), abs=1e-6)
    # The robot's body stays on the map.
    assert gm.edge_clearance(ref.x, ref.y).min() >= 0.35 * gm.cell - 1e-9


def test_map_without_obstacles_on_the_command_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    f = tmp_path / "row.map"
    f.write_text("cell 1\nS....T\n")
    code, out, err = run(capsys, "track", "--trajectory", str(f), "--inner", "pid")
    assert code == 0, err
    assert "row:S->T" in out


# ------------------------------------------------------------------ 6. shipped maps


def test_a_shipped_map_has_a_longer_sub_optimal_s1_t1() -> None:
    longer = []
    for path in shipped_maps():
        gm = load_map(path)
        st = plan(gm, ("S", "T"), dt=0.01)
        s1 = plan(gm, ("S1", "T1"), dt=0.01)
        (i0, j0), (i1, j1) = gm.marks["S1"], gm.marks["T1"]
        straight = float(np.hypot(i1 - i0, j1 - j0))
        assert s1.cost_cells > 1.5 * straight, path.stem  # a real detour on every map
        if s1.cost_cells > st.cost_cells:
            longer.append(path.stem)
    assert "lane" in longer


def test_shipped_map_descriptions_match_the_lengths() -> None:
    for path in shipped_maps():
        gm = load_map(path)
        head = " ".join(
            ln[1:].strip() for ln in path.read_text().splitlines() if ln.startswith(";")
        )
        for pair in gm.pairs():
            length = plan(gm, pair, dt=0.01).cost_cells
            assert f"{length:.1f} cells" in head, (path.stem, pair, length)
