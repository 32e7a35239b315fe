"""The ``penps`` command line (through ``main(argv)``; one test runs the console script)."""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import shutil
import subprocess
import sys

import pytest

from penps.cli import main

FIX = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fixtures", "backend")
PB = os.path.join(FIX, "pavel_buiu.penps")
CTL = os.path.join(FIX, "controller.penps")
DIV = os.path.join(FIX, "divzero.penps")
DICE = os.path.join(FIX, "random.penps")
BROKEN = os.path.join(FIX, "broken.penps")


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_check_clean_and_broken(capsys) -> None:
    code, out, _ = run(capsys, "check", PB)
    assert code == 0
    code, out, _ = run(capsys, "check", PB, BROKEN)
    assert code == 1
    assert f"{BROKEN}:4:" in out and "error[" in out and "^" in out


def test_check_missing_file_is_exit_2_one_line(capsys) -> None:
    code, out, err = run(capsys, "check", os.path.join(FIX, "nope.penps"))
    assert code == 2
    assert len(err.strip().splitlines()) == 1 and "nope.penps" in err
    assert "Traceback" not in err


def test_unknown_extension_and_bad_format(capsys, tmp_path) -> None:
    p = tmp_path / "model.txt"
    p.write_text("system S { membrane m { var x; } }")
    code, _, err = run(capsys, "check", str(p))
    assert code == 2 and "--format" in err
    code, _, err = run(capsys, "check", "--format", "xml", str(p))
    assert code == 2 and len(err.strip().splitlines()) == 1


def test_run_csv_does_not_overwrite_a_file_without_force(capsys, tmp_path) -> None:
    target = tmp_path / "mine.csv"
    target.write_text("precious\n")
    code, _, err = run(capsys, "run", PB, "--steps", "2", "--csv", str(target))
    assert code == 2 and "--force" in err and len(err.strip().splitlines()) == 1
    assert target.read_text() == "precious\n"
    code, _, _ = run(capsys, "run", PB, "--steps", "2", "--csv", str(target), "--force")
    assert code == 0 and target.read_text().startswith("step,x_1_1,")


def test_output_to_a_device_needs_no_force(capsys) -> None:
    assert run(capsys, "run", PB, "--steps", "1", "--csv", os.devnull)[0] == 0
    assert run(capsys, "graph", PB, "-o", os.devnull)[0] == 0


def test_run_table_and_csv(capsys, tmp_path) -> None:
    code, out, _ = run(capsys, "run", PB, "--steps", "2")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["step", "x_1_1", "x_2_1"]
    assert len(lines) == 4
    target = tmp_path / "trace.csv"
    code, _, _ = run(capsys, "run", PB, "--steps", "2", "--csv", str(target))
    assert code == 0
    rows = list(csv.reader(target.open()))
    assert rows[0][:4] == ["step", "x_1_1", "x_2_1", "x_3_1"]
    assert [r[0] for r in rows[1:]] == ["0", "1", "2"]
    assert float(rows[2][2]) == 9.0 and float(rows[3][1]) == pytest.approx(28 / 9, rel=1e-12)


def test_run_engines_agree_and_set_parameter(capsys) -> None:
    outs = []
    for engine in ("interp", "jit"):
        code, out, _ = run(capsys, "run", PB, "--steps", "3", "--csv", "-", "--engine", engine,
                           "--set", "k=3")  # fmt: skip
        assert code == 0
        outs.append(out)
    assert outs[0] == outs[1]
    _, default, _ = run(capsys, "run", PB, "--steps", "3", "--csv", "-")
    assert default != outs[0]


def test_run_seed(capsys) -> None:
    _, a, _ = run(capsys, "run", DICE, "--steps", "20", "--csv", "-", "--seed", "1")
    _, b, _ = run(capsys, "run", DICE, "--steps", "20", "--csv", "-", "--seed", "1")
    _, c, _ = run(capsys, "run", DICE, "--steps", "20", "--csv", "-", "--seed", "2")
    assert a == b and a != c


@pytest.mark.parametrize(
    "argv",
    [
        ["run", PB],
        ["run", PB, "--steps", "-1"],
        ["run", PB, "--steps", "x"],
        ["run", PB, "--steps", "2", "--set", "k"],
        ["run", PB, "--steps", "2", "--set", "k=abc"],
        ["run", PB, "--steps", "2", "--set", "nope=1"],
        ["run", PB, "--steps", "2", "--set", "x_1_1=1"],
        ["run", PB, "--steps", "2", "--engine", "gpu"],
        ["frobnicate"],
        [],
    ],
)
def test_usage_errors_exit_2_without_traceback(capsys, argv: list[str]) -> None:
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert "Traceback" not in err


def test_runtime_error_reports_and_keeps_rows(capsys) -> None:
    code, out, err = run(capsys, "run", DIV, "--steps", "5", "--csv", "-")
    assert code == 1
    assert len(out.splitlines()) == 1 + 3  # header, steps 0..2
    assert f"{DIV}:5:9: runtime error: division by zero" in err and "at step 3" in err
    code, out, err = run(capsys, "run", DIV, "--steps", "5", "--csv", "-", "--ieee")
    assert code == 0 and "inf" in out


def test_compile_emit_and_output_file(capsys, tmp_path) -> None:
    code, out, _ = run(capsys, "compile", PB, "--emit", "python")
    assert code == 0 and "def step(buf, ibuf, n):" in out and f"# source: {PB}" in out
    code, out, _ = run(capsys, "compile", PB, "--emit", "ir")
    assert code == 0 and "m1 program 1" in out
    code, out, _ = run(capsys, "compile", PB, "--emit", "ast")
    assert code == 0 and "Membrane(name='m1'" in out
    target = tmp_path / "pb.py"
    assert run(capsys, "compile", PB, "--emit", "python", "-o", str(target))[0] == 0
    first = target.read_text()
    code, _, err = run(capsys, "compile", PB, "--emit", "python", "-o", str(target))
    assert code == 2 and "--force" in err
    assert run(capsys, "compile", PB, "--emit", "python", "-o", str(target), "--force")[0] == 0
    assert target.read_text() == first


def test_compile_builds_the_cache(capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("PENPS_CACHE", str(tmp_path))
    # a module imported by an earlier test (from the other cache folder) is not reused
    for name in [n for n in sys.modules if n.startswith("penps_kernel_")]:
        monkeypatch.delitem(sys.modules, name)
    code, out, _ = run(capsys, "compile", CTL)
    assert code == 0 and str(tmp_path) in out
    assert any(p.name.startswith("penps_kernel_") for p in tmp_path.iterdir())


def test_compile_errors_render_diagnostics(capsys) -> None:
    code, _, err = run(capsys, "compile", BROKEN, "--emit", "ir")
    assert code == 1 and f"{BROKEN}:4:" in err and "Traceback" not in err


def test_bench_json(capsys) -> None:
    code, out, _ = run(capsys, "bench", PB, "--json")
    assert code == 0
    data = json.loads(out)
    assert data["model"] == PB
    assert data["interp_ns_per_step"] > data["jit_ns_per_step"] > 0
    assert data["speedup"] == pytest.approx(data["interp_ns_per_step"] / data["jit_ns_per_step"])
    assert "jit_ns_per_sample" not in data  # no host interface


def test_bench_host_model_reports_sample_cost(capsys) -> None:
    code, out, _ = run(capsys, "bench", CTL)
    assert code == 0 and "ns/sample" in out and "speedup" in out


def test_graph(capsys) -> None:
    code, out, _ = run(capsys, "graph", PB)
    assert code == 0 and "digraph" in out


def test_convert_to_pep_and_back(capsys, tmp_path) -> None:
    code, pep_text, err = run(capsys, "convert", DICE, "--to", "pep")
    assert code == 0, err
    target = tmp_path / "dice.pep"
    target.write_text(pep_text)
    code, out, _ = run(capsys, "run", str(target), "--steps", "30", "--csv", "-", "--seed", "4")
    assert code == 0
    _, ref, _ = run(capsys, "run", DICE, "--steps", "30", "--csv", "-", "--seed", "4")
    assert out == ref
    code, back, _ = run(capsys, "convert", str(target))  # default: to the other format
    assert code == 0 and "system" in back


def test_convert_reports_what_pep_cannot_express(capsys) -> None:
    code, _, err = run(capsys, "convert", PB, "--to", "pep")
    assert code == 1 and "error[" in err and "Traceback" not in err


def test_sim_is_a_plugin_found_through_its_entry_point() -> None:
    from penps.cli import BUILTIN_COMMANDS, build_parser, plugins

    found = plugins()
    assert found["sim"].value == "penps_sim.cli.main:main"
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(BUILTIN_COMMANDS) | set(found)


def test_plugin_command_is_forwarded(capsys, monkeypatch) -> None:
    import types
    from importlib import metadata

    import penps.cli

    seen: list[list[str]] = []
    fake = types.ModuleType("fake_penps_plugin")
    fake.main = lambda argv: seen.append(list(argv)) or 3  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "fake_penps_plugin", fake)
    ep = metadata.EntryPoint("sim", "fake_penps_plugin:main", penps.cli.PLUGIN_GROUP)
    monkeypatch.setattr(penps.cli, "plugins", lambda: {"sim": ep})
    assert main(["sim", "track", "--fast", "-x"]) == 3
    assert seen == [["track", "--fast", "-x"]]


def test_broken_plugin_is_one_line(capsys, monkeypatch) -> None:
    from importlib import metadata

    import penps.cli

    ep = metadata.EntryPoint("sim", "no_such_penps_plugin:main", penps.cli.PLUGIN_GROUP)
    monkeypatch.setattr(penps.cli, "plugins", lambda: {"sim": ep})
    assert main(["sim", "track"]) == 2
    err = capsys.readouterr().err
    assert "`sim` is not available" in err and "Traceback" not in err


def test_the_compiler_does_not_import_the_simulator() -> None:
    code = (
        "import sys, penps.cli, penps.pipeline, penps.runtime; penps.cli.build_parser(); "
        "print(sorted(m for m in sys.modules if m.startswith('penps_sim')))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_console_script_runs() -> None:
    exe = shutil.which("penps")
    if exe is None:
        pytest.skip("penps console script not installed")
    r = subprocess.run([exe, "run", PB, "--steps", "1", "--csv", "-"], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert list(csv.reader(io.StringIO(r.stdout)))[1][:2] == ["0", "2.0"]


def test_output_piped_into_head_stops_quietly() -> None:
    # `penps run ... | head -1`: the reader goes away after one line; no error, no traceback.
    p = subprocess.Popen(
        [sys.executable, "-m", "penps.cli", "run", PB, "--steps", "200000", "--engine", "jit",
         "--csv", "-"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert p.stdout is not None and p.stderr is not None
    assert p.stdout.readline().startswith(b"step,x_1_1,")
    p.stdout.close()
    err = p.stderr.read().decode()
    assert p.wait(timeout=120) == 0, err
    assert err == ""


def test_check_prints_a_summary_for_a_clean_file(capsys):
    from pathlib import Path

    from penps.cli import main

    path = Path(__file__).resolve().parent.parent / "models" / "examples" / "exchange.penps"
    assert main(["check", str(path)]) == 0
    assert capsys.readouterr().out.strip().endswith("exchange.penps: 0 errors, 0 warnings")


def test_bench_refuses_a_model_without_programs(tmp_path, capsys):
    from penps.cli import main

    path = tmp_path / "empty.penps"
    path.write_text("system E { membrane m { var a = 1; } }\n")
    assert main(["bench", str(path)]) == 2
    assert "no programs" in capsys.readouterr().err
