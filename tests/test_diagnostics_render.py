"""The diagnostics renderer on long source lines: the quoted line is cut around the place,
with a visible elision, and the caret stays under the place."""

from __future__ import annotations

import pytest

from penps.cli import main
from penps.diagnostics import ELLIPSIS, MAX_QUOTED, Span, render, warning


def _shown(source: str, line: int, col: int, end_col: int) -> tuple[str, str]:
    d = warning("W0101", "unused variable", Span("f.penps", line, col, line, end_col))
    _, quoted, caret = render(d, source).splitlines()[:3]
    prefix = f" {line} | "
    assert quoted.startswith(prefix)
    return quoted[len(prefix) :], caret[len(prefix) :]


@pytest.mark.parametrize("col", [1, 40, 17_000, 34_990])
def test_a_long_line_is_cut_around_the_place(col: int) -> None:
    names = " ".join(f"v{i:05d}" for i in range(5000))  # a 35 kB line
    source = "system S {\n" + names + "\n}\n"
    name = f"v{(col - 1) // 7:05d}"
    col = names.index(name) + 1
    text, caret = _shown(source, 2, col, col + len(name))
    assert len(text) <= MAX_QUOTED + 2 * len(ELLIPSIS)
    at = caret.index("^")
    assert caret[at:] == "^" * len(name)
    assert text[at : at + len(name)] == name  # the caret under the name itself
    assert text.startswith(ELLIPSIS) == (col > MAX_QUOTED // 2)
    assert text.endswith(ELLIPSIS) == (col < len(names) - MAX_QUOTED)


def test_a_short_line_is_quoted_whole() -> None:
    text, caret = _shown("system S {\n    var\tx = 1;\n}\n", 2, 9, 10)
    assert text == "    var x = 1;" and caret == " " * 8 + "^"


def test_many_warnings_on_long_lines_stay_small(tmp_path, capsys) -> None:
    n = 600
    decls = ", ".join(f"x{i} = {i} + {i}" for i in range(n))  # one long line, n unused
    path = tmp_path / "wide.penps"
    path.write_text(f"system W {{\n    membrane m {{ var {decls}, y = 0; 1 -> 1|y; }}\n}}\n")
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    assert out.count("W0101") == n
    assert len(out) < n * 600  # each warning quotes at most MAX_QUOTED characters
