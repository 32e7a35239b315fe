"""``penps sim swarm``: N robots in one loop, their inner loops the composed PIDMC swarm.

Every robot of the swarm must equal that robot alone with one PIDMC, bit for bit; the
robots must track (far below doing nothing) and differ from each other (their own
references, start poses and learning rates); the command prints, writes JSON and its plot.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from penps_sim.cli.main import main
from penps_sim.experiments import swarm as sw
from penps_sim.experiments.base import registry
from penps_sim.loops.swarm import run_swarm
from penps_sim.world.trajectories import circle

#: The run of the tests: 4 robots (auto gives the array engine: 8 PIDMC copies, 232 programs)
#: on a 3 s figure-eight, their runs alone too.
CONFIG = sw.SwarmConfig(T=3.0)


@pytest.fixture(scope="module")
def result() -> sw.SwarmResult:
    return sw.run(CONFIG)


def test_each_robot_equals_itself_alone_bit_for_bit(result: sw.SwarmResult) -> None:
    assert result.swarm.engine == "array" and result.swarm.programs == 4 * 2 * 29
    assert result.swarm.ok and result.alone is not None
    for r in range(CONFIG.robots):
        assert result.equal(r), f"robot {r}: max difference {result.max_difference(r)}"
        assert result.runs[r].data[:, -1].min() == 8  # 4 steps per channel, every sample
    # the comparison can tell robots apart: each one's run differs from every other's
    for r in range(CONFIG.robots):
        for q in range(r):
            assert not np.array_equal(result.runs[r].data, result.runs[q].data)


def test_the_robots_track_far_better_than_doing_nothing(result: sw.SwarmResult) -> None:
    # Measured (this machine, bit-reproducible): ISE 0.0474, 0.0765, 0.0718, 0.1381 against
    # 9.9, 14.4, 14.3, 11.3 for robots that stay at their start. The bounds allow 1.2x either
    # way: the runs are deterministic, so the margin is only for another libm's last bits and
    # a retuned loop shaping; a dead inner loop (the robot never moves) gets the baseline,
    # a wrong wiring of instances (robot r driven by ctl[r+1]) another robot's numbers.
    measured = (0.0474, 0.0765, 0.0718, 0.1381)
    for r, run in enumerate(result.runs):
        ise = run.metrics["ISE"]
        assert measured[r] / 1.2 < ise < measured[r] * 1.2, (r, ise)
        assert ise < 0.02 * result.baseline[r]
        # the start is 0.3 m off; after 3 s every robot is within 8 mm (measured 3.4-7.9 mm)
        assert run.metrics["max_position_error"] >= 0.3 - 1e-12
        assert run.metrics["final_position_error"] < 0.0095


def test_the_formation_and_start_poses() -> None:
    refs, starts = sw.formation(sw.SwarmConfig(robots=5, spacing=4.0, start_offset=0.5))
    cols = 3  # ceil(sqrt(5))
    base = refs[0]
    for r, (ref, start) in enumerate(zip(refs, starts, strict=True)):
        np.testing.assert_array_equal(ref.x, base.x + 4.0 * (r % cols))
        np.testing.assert_array_equal(ref.y, base.y + 4.0 * (r // cols))
        np.testing.assert_array_equal(ref.v, base.v)  # a translation keeps the velocities
        dist = math.hypot(start[0] - ref.x[0], start[1] - ref.y[0])
        assert dist == pytest.approx(0.5)
        assert start[2] - ref.theta[0] == pytest.approx(0.5 * math.sin(2 * math.pi * r / 5))


def test_the_do_nothing_baseline_by_hand() -> None:
    # robot still at the origin facing +x; reference on the unit circle: xe = cos t... the
    # position error is 1 throughout, the heading error t + pi/2 (wrapped)
    ref = circle(0.5, 1e-3)
    pos = (0.0, 0.0, 0.0)
    the = ref.theta
    want = float(np.sum(1.0 + the**2) * ref.dt)
    assert sw.still_ise(ref, pos) == pytest.approx(want, rel=1e-12)


def test_the_command_prints_json_and_plots(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code = main(["swarm", "--robots", "3", "--T", "0.5", "--no-check", "--engine", "array",
                 "--json", "--plot", str(tmp_path / "out")])  # fmt: skip
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and doc["engine"] == "array" and doc["programs"] == 3 * 2 * 29
    assert [r["zeta1"] for r in doc["robots"]] == [12.0, 14.0, 16.0]
    assert all(r["equal_alone"] is None and r["status"] == "ok" for r in doc["robots"])
    png = Path(doc["figures"][0])
    assert png.name == "swarm_paths.png" and png.stat().st_size > 20_000


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["swarm", "--robots", "0"], "--robots"),
        (["swarm", "--engine", "interp"], "--engine"),
        (["swarm", "--trajectory", "nowhere"], "unknown trajectory 'nowhere'"),
        (["swarm", "--robots", "65"], "robots must be 1..64"),
    ],
)
def test_bad_requests_are_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], words: str
) -> None:
    assert main(argv) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert words in err[-1] and "Traceback" not in "\n".join(err)


def test_run_swarm_refuses_mismatched_requests() -> None:
    with pytest.raises(ValueError, match="start poses"):
        run_swarm([circle(1.0)], [])
    with pytest.raises(ValueError, match="same dt and length"):
        run_swarm([circle(1.0), circle(2.0)], [(0, 0, 0), (0, 0, 0)])
    with pytest.raises(ValueError, match="unknown engine"):
        run_swarm([circle(1.0)], [(0, 0, 0)], engine="interp")


def test_the_swarm_is_in_the_registry_and_the_report() -> None:
    exp = registry()["swarm"]
    assert exp.config is sw.SwarmConfig and exp.command == "penps sim swarm"
    assert [c.robots for c in exp.configs_for_report()] == [4]


@pytest.mark.slow
def test_one_robot_on_the_jit_engine_equals_itself_alone() -> None:
    # auto gives the jit to 1 robot (2 copies: 58 programs, size 68 <= 100), not to 2
    res = sw.run(sw.SwarmConfig(robots=1, T=2.0))
    assert res.swarm.engine == "jit"
    assert res.equal(0)
