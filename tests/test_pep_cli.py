"""`.pep` files through the whole pipeline and the command line: check, run (CSV in the
file's layout), convert both ways, and the errors a user sees."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from penps import cli, pipeline

FIXTURES = Path(__file__).parent / "fixtures" / "pep"


def run_cli(*argv: str) -> int:
    return cli.main([str(a) for a in argv])


def read_csv(path: Path) -> tuple[list[str], list[list[float]]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], [[float(v) for v in r] for r in rows[1:]]


VALID = sorted(p for p in FIXTURES.glob("*.pep") if not p.name.endswith("_invalid.pep"))


@pytest.mark.parametrize("path", VALID, ids=lambda p: p.stem)
def test_valid_fixtures_pass_the_native_checks(path: Path) -> None:
    model = pipeline.load(path)
    assert not [d for d in model.diagnostics if d.is_error]
    assert model.ir.slots and [s.name for s in model.ir.slots] == list(model.ast.layout or ())


def test_run_writes_the_csv_in_the_files_layout(tmp_path: Path) -> None:
    out = tmp_path / "features.csv"
    code = run_cli(
        "run", FIXTURES / "features.pep", "--steps", "3", "--engine", "interp", "--csv", out
    )
    assert code == 0
    header, rows = read_csv(out)
    assert header == ["step", "p", "q", "a", "b", "c", "g", "e"]
    assert [r[0] for r in rows] == [0, 1, 2, 3]
    by_name = {n: [r[i] for r in rows] for i, n in enumerate(header)}
    # values checked by hand in test_pep.py::test_hand_trace_features
    assert by_name["q"] == [-1, 33, 35.25, 36]
    assert by_name["a"] == [2, 34, 2.25, 0.75]


def test_a_name_declared_twice_has_a_membrane_qualified_column(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "shared.csv"
    args = ("--steps", "2", "--engine", "jit", "--csv", out)
    assert run_cli("run", FIXTURES / "shared_names.pep", *args) == 0
    header, rows = read_csv(out)
    # PeP's layout; the declarations PeP never uses are qualified by their membrane
    assert header == ["step", "x", "y", "m2.y", "m1.x", "z", "w", "m3.y"]
    assert rows[2] == [2, 3, 17, 4, 7, 3, 2, 3]  # hand-traced in shared_names.pep
    err = capsys.readouterr().err
    assert err.count("warning[W0401]") == 3
    assert "`x` is declared again in membrane `m1`; PeP uses the first `x`" in err


def test_jit_and_interpreter_agree_on_a_pep_model(tmp_path: Path) -> None:
    a, b = tmp_path / "jit.csv", tmp_path / "interp.csv"
    path = FIXTURES / "pavel_buiu.pep"
    assert run_cli("run", path, "--steps", "20", "--csv", a) == 0
    assert run_cli("run", path, "--steps", "20", "--engine", "interp", "--csv", b) == 0
    ha, ra = read_csv(a)
    hb, rb = read_csv(b)
    assert ha == hb
    for x, y in zip(ra, rb, strict=True):
        assert all(math.isclose(u, v, rel_tol=1e-12) for u, v in zip(x, y, strict=True))


def test_convert_pep_to_penps_and_run_it(tmp_path: Path) -> None:
    out = tmp_path / "glob.penps"
    assert run_cli("convert", FIXTURES / "global_names.pep", "-o", out) == 0
    text = out.read_text()
    assert text.count("global ") == 2
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    args = ("--steps", "4", "--engine", "interp", "--csv")
    assert run_cli("run", FIXTURES / "global_names.pep", *args, a) == 0
    assert run_cli("run", out, *args, b) == 0
    ha, ra = read_csv(a)
    hb, rb = read_csv(b)
    cols = {n: [r[i] for r in ra] for i, n in enumerate(ha)}
    assert cols == {n: [r[i] for r in rb] for i, n in enumerate(hb)}


def test_convert_penps_to_pep_and_run_it(tmp_path: Path) -> None:
    src = FIXTURES / "native_roundtrip.penps"
    out = tmp_path / "native.pep"
    assert run_cli("convert", src, "--to", "pep", "-o", out) == 0
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    args = ("--steps", "5", "--engine", "interp", "--csv")
    assert run_cli("run", src, *args, a) == 0
    assert run_cli("run", out, *args, b) == 0
    ha, ra = read_csv(a)
    hb, rb = read_csv(b)
    cols_a = {n: [r[i] for r in ra] for i, n in enumerate(ha)}
    assert cols_a == {n: [r[i] for r in rb] for i, n in enumerate(hb)}


def test_convert_reports_what_pep_cannot_express(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "ctl.penps"
    src.write_text(
        "system C {\n    param k = 2;\n    membrane m { var x = k; x -> 1|x; }\n"
        "    host { input x; output x; run 1; }\n}\n"
    )
    assert run_cli("convert", src, "--to", "pep") == 1
    err = capsys.readouterr().err
    assert f"{src}:2:11: error[E0420]: parameter `k`: .pep has no parameters" in err
    assert "error[E0420]: the host interface" in err
    assert " 2 |     param k = 2;" in err  # the source line is shown


def test_check_a_bad_pep_file(capsys: pytest.CaptureFixture[str]) -> None:
    path = FIXTURES / "E0406_invalid.pep"
    assert run_cli("check", path) == 1
    err = capsys.readouterr()
    text = err.out + err.err
    assert f"{path}:6:16: error[E0406]: `cost` starts with the function name `cos`" in text
