"""The shape of the package: one error base, the import graph, the size of functions."""

from __future__ import annotations

import pytest

from penps.cli.common import _Fail
from penps.diagnostics import CompileError, PenpsError, UsageError
from penps.engines.interp import PenpsRuntimeError
from penps.engines.jit import CompileFailed
from penps.functions import DomainError
from penps.runtime import EngineRefused


@pytest.mark.parametrize(
    ("error", "also", "code"),
    [
        (UsageError, ValueError, 2),
        (EngineRefused, ValueError, 2),
        (_Fail, Exception, 2),
        (CompileError, Exception, 1),
        (PenpsRuntimeError, ArithmeticError, 1),
        (DomainError, ArithmeticError, 1),
        (CompileFailed, RuntimeError, 1),
    ],
)
def test_every_error_is_a_penps_error_and_keeps_its_other_base(
    error: type[Exception], also: type[Exception], code: int
) -> None:
    assert issubclass(error, PenpsError) and issubclass(error, also)
    assert error.exit_code == code  # type: ignore[attr-defined]


def test_the_cli_gives_a_penps_error_one_line_and_its_exit_code(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from penps import cli
    from penps.cli import check

    def fails(_args: object) -> int:
        raise CompileFailed("numba could not compile it")

    monkeypatch.setattr(check, "cmd_check", fails)
    assert cli.main(["check", "x.penps"]) == 1
    assert capsys.readouterr().err == "penps: error: numba could not compile it\n"
