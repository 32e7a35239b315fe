"""Table 1, its figures, and the ``penps sim`` command line (table1, track, bench-kinematic)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from penps_sim.cli import main as cli
from penps_sim.experiments import table1


@pytest.fixture(scope="module")
def runs():
    return table1.run_table1()


def test_ordering_claims_of_notes(runs) -> None:
    ise = table1.ise_table(runs)
    # docs/paper.md: classic > feed-forward > integrated on circle and sine, not on circle-lateral.
    assert table1.ordering_holds(ise["circle"])
    assert table1.ordering_holds(ise["sine"])
    assert not table1.ordering_holds(ise["circle-lateral"])
    # What our implementation gives on circle-lateral: the feed-forward law alone is the worst.
    lat = ise["circle-lateral"]
    assert lat["feedforward"] > lat["classic"] > lat["integrated"]
    # Sine starts 10 m behind the reference: the classic law's xe decays about like exp(-k1 t),
    # which alone gives 10^2 / (2 k1) = 12.5.
    assert 12.5 < ise["sine"]["classic"] < 14.0


# Table 1 measured on this code (ISE, Euler, dt = 1 ms)
TABLE1_MEASURED = {
    "circle": {"classic": 0.7471, "feedforward": 0.4318, "integrated": 0.3429},
    "circle-lateral": {"classic": 1.1170, "feedforward": 1.1810, "integrated": 1.0700},
    "sine": {"classic": 12.914, "feedforward": 4.6819, "integrated": 4.3339},
}


def _idle_ise(ref) -> float:  # noqa: ANN001
    """The ISE of a robot that does not move from its start (v = w = 0)."""
    from penps_sim.robot.kinematics import posture_error

    total = 0.0
    for k in range(ref.n):
        xe, ye, the = posture_error(*ref.initial_pose, *ref.pose(k))
        total += xe * xe + ye * ye + the * the
    return total * ref.dt


def test_table1_within_its_measured_band_and_far_from_doing_nothing(runs) -> None:
    ise = table1.ise_table(runs)
    for scenario, row in TABLE1_MEASURED.items():
        idle = _idle_ise(next(iter(runs[scenario].values())).reference)
        for kind, value in row.items():
            # Deterministic runs: 1.2x either way is for another platform's rounding. It
            # separates the laws where they differ by more (all but classic vs integrated
            # on circle-lateral, 4%, whose order the ordering test above pins).
            assert value / 1.2 <= ise[scenario][kind] <= 1.2 * value, (scenario, kind)
            assert ise[scenario][kind] < idle / 4.0, (scenario, kind, idle)


def test_feedforward_column_depends_on_eps() -> None:
    p = {k: None for k in table1.CONTROLLERS}
    from penps_sim.control import kinematic as kc

    p["feedforward"] = kc.default_params("feedforward", eps=0.05)
    p["integrated"] = kc.default_params("integrated", eps=0.05)
    a = table1.ise_table(table1.run_table1(scenarios=("circle",)))["circle"]
    b = table1.ise_table(table1.run_table1(params=p, scenarios=("circle",)))["circle"]
    assert a["classic"] == b["classic"]
    assert a["feedforward"] != b["feedforward"]


def test_table1_json_shape(capsys) -> None:
    assert cli.main(["table1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert list(data) == ["circle", "circle-lateral", "sine"]
    for row in data.values():
        assert list(row) == ["classic", "feedforward", "integrated"]
        assert all(isinstance(v, float) and v > 0 for v in row.values())


def test_table1_text_names_eps_and_paper(capsys) -> None:
    assert cli.main(["table1", "--eps", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "eps = 0.2" in out and "12.734" in out and "ISE (paper)" in out
    assert "circle yes, circle-lateral no, sine yes" in out


def _png_ok(path: Path, kinds: tuple[str, ...] = table1.CONTROLLERS) -> None:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    import matplotlib.image as mpimg

    img = mpimg.imread(path)
    flat = img.reshape(-1, img.shape[-1])[:, :3]
    # Non-empty: the reference (black) and each controller's robot in its own colour
    # (penps_sim.names: the same colour in every figure) all have line pixels.
    from matplotlib.colors import to_rgb

    from penps_sim import names

    dark = (flat < 0.15).all(axis=1)
    assert dark.sum() > 50
    for kind in kinds:
        rgb = np.array(to_rgb(names.colour(kind)))
        near = (np.abs(flat - rgb) < 0.06).all(axis=1)
        assert near.sum() > 50, kind


def test_table1_plots(tmp_path: Path, runs) -> None:
    written = table1.plot_figures(runs, str(tmp_path / "figs"))
    names = sorted(Path(p).name for p in written)
    assert names == ["fig4_circle.png", "fig4_circle_lateral.png", "fig5_sine.png"]
    for p in written:
        _png_ok(Path(p))


def test_track_prints_metrics_and_plots(tmp_path: Path, capsys) -> None:
    png = tmp_path / "run.png"
    rc = cli.main(
        ["track", "--trajectory", "figure-eight", "--kinematic", "classic", "--plot", str(png)]
    )
    assert rc == 0
    out = capsys.readouterr().out
    for name in ("ISE", "ITSE", "IAE", "ITAE"):
        assert f"{name:5s} integral" in out
    assert "sum over samples" in out
    _png_ok(png, ("classic",))


def test_track_json_and_csv(tmp_path: Path, capsys) -> None:
    csv = tmp_path / "arc.csv"
    t = np.linspace(0, 4, 41)
    rows = "\n".join(f"{a},{np.sin(a)},{1 - np.cos(a)},{a}" for a in t.tolist())
    csv.write_text("t,x,y,theta\n" + rows + "\n")
    argv = ["track", "--trajectory", str(csv), "--kinematic", "integrated", "--json"]
    argv += ["--start", "0,-0.2,0"]
    assert cli.main(argv) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["trajectory"] == "arc" and not data["diverged"]
    assert data["metrics"]["ise_integral"] == pytest.approx(1e-3 * data["metrics"]["ise_sum"])
    assert abs(data["final_error"]["ye"]) < 1e-2


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["nonsense"], "invalid choice"),
        ([], "a command is required"),
        (["track"], "--trajectory"),
        (["track", "--trajectory", "spiral"], "unknown trajectory 'spiral'"),
        (["track", "--trajectory", "circle", "--kinematic", "pid"], "invalid choice"),
        (["track", "--trajectory", "circle", "--param", "k9=1"], "unknown controller parameter"),
        (["track", "--trajectory", "circle", "--param", "k1=x"], "not a number"),
        (["track", "--trajectory", "circle", "--dt", "-1"], "positive"),
        (["table1", "--singular", "bogus"], "invalid choice"),
    ],
)
def test_usage_errors_exit_2_with_one_line(argv, needle, capsys) -> None:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and "Traceback" not in "".join(err)
    assert err[-1].startswith("penps sim")


def test_bad_csv_exits_2_naming_the_line(tmp_path: Path, capsys) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,theta\n0,0,0,0\n1,1,zero,0\n")
    assert cli.main(["track", "--trajectory", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert f"{bad}:3: y: 'zero' is not a number" in err and "\n" not in err


def test_bench_kinematic_runs(capsys) -> None:
    assert cli.main(["bench-kinematic", "--T", "2", "--T-python", "0.05", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"classic", "feedforward", "integrated"}
    assert all(r["ratio"] > 1 for r in data.values())


def test_python_dash_m_sim(tmp_path: Path) -> None:
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "sim", "track", "--trajectory", "circle", "--kinematic", "oops"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1
