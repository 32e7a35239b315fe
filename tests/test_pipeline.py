"""penps.load / load_text / Model.compile, and that ``import penps`` stays cheap."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

import penps
from penps.diagnostics import CompileError
from penps.pipeline import UsageError, format_of, load, load_text

FIX = os.path.join(os.path.dirname(os.path.abspath(__file__)), "fixtures", "backend")
PB = os.path.join(FIX, "pavel_buiu.penps")


def test_load_gives_model_with_ast_ir_diagnostics() -> None:
    model = penps.load(PB)
    assert model.ast.name == "PavelBuiu" and model.ir.name == "PavelBuiu"
    assert model.filename == PB
    assert all(not d.is_error for d in model.diagnostics)
    sysm = model.compile(engine="interp")
    assert sysm["x_1_1"] == 2.0


def test_params_override_at_load() -> None:
    model = load(PB, params={"k": 3})
    s = model.compile(engine="interp")
    assert s.params["k"] == 3.0
    s.step()
    # x_1_2 is consumed by m2, then gets (k*2 + 3)/3 + 2(3 + 12)/3 + (3 + 2)/3
    assert s["x_1_2"] == pytest.approx((3 * 2 + 3) / 3 + 2 * (3 + 12) / 3 + (3 + 2) / 3)
    with pytest.raises(UsageError, match="`nope` is not a parameter"):
        load(PB, params={"nope": 1})
    with pytest.raises(UsageError, match="is a variable"):
        load(PB, params={"x_1_1": 1})


def test_format_from_extension_or_explicit(tmp_path) -> None:
    assert format_of("a.penps") == "penps" and format_of("a.PEP") == "pep"
    assert format_of("a.txt", "pep") == "pep"
    with pytest.raises(UsageError):
        format_of("a.txt")
    with pytest.raises(UsageError):
        format_of("a.penps", "xml")
    p = tmp_path / "model.txt"
    p.write_text(open(PB).read())
    assert load(p, format="penps").ir.name == "PavelBuiu"


def test_load_text_reports_all_errors() -> None:
    text = "system S {\n  membrane m {\n    var x = 1;\n    x + y -> 1|x;\n    z -> 1|x;\n  }\n}\n"
    with pytest.raises(CompileError) as info:
        load_text(text, "bad.penps")
    errors = [d for d in info.value.diagnostics if d.is_error]
    assert len(errors) >= 2
    assert "bad.penps:4:" in str(info.value) and "bad.penps:5:" in str(info.value)


def test_missing_file_is_oserror() -> None:
    with pytest.raises(OSError):
        load(os.path.join(FIX, "missing.penps"))


def test_import_penps_is_cheap() -> None:
    code = "import penps, sys; print('numba' in sys.modules, 'lark' in sys.modules)"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.stdout.split() == ["False", "False"]


class _Counted:
    """A number that counts its conversions to float."""

    def __init__(self, value: float):
        self.value, self.calls = value, 0

    def __float__(self) -> float:
        self.calls += 1
        return self.value


def test_a_parameter_value_is_converted_once_from_load_to_the_running_system() -> None:
    src = "system S { param K = 1; membrane m { var x = K; x -> 1|x; } }"
    k = _Counted(2.5)
    system = load_text(src, params={"K": k}).compile(engine="interp")  # type: ignore[dict-item]
    assert system.params["K"] == 2.5 and system["x"] == 2.5
    assert k.calls == 1
