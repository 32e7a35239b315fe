"""The formatter (penps.frontend.format): canonical layout, idempotent, every comment and
blank-line group kept, the AST unchanged; on every shipped model, fixture and generated
model, and on generated models with comments and whitespace placed at random."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from penps.diagnostics import CompileError
from penps.frontend import format as fmt
from penps.frontend.format import format_text, same_ast
from penps.frontend.syntax import parse
from penps.generate import tree_model

ROOT = Path(__file__).resolve().parent.parent
MODELS = sorted((ROOT / "models").glob("**/*.penps"))
FIXTURES = sorted((ROOT / "tests").glob("**/*.penps"))


def comments(text: str) -> list[str]:
    return [it.text for it in fmt._items(text) if it.kind == "COMMENT"]


def same_model(a: str, b: str) -> bool:
    return same_ast(parse(a), parse(b))


def test_there_are_models_and_fixtures() -> None:
    assert len(MODELS) >= 10 and len(FIXTURES) >= 50


@pytest.mark.parametrize("path", MODELS, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_model_is_formatted(path: Path) -> None:
    text = path.read_text("utf-8")
    assert format_text(text, str(path)) == text, f"run `penps fmt {path.relative_to(ROOT)}`"


def _fixture_texts() -> list[tuple[str, str]]:
    out = []
    for p in FIXTURES:
        text = p.read_text("utf-8-sig")
        try:
            parse(text, str(p))
        except CompileError:
            continue
        out.append((str(p.relative_to(ROOT)), text))
    return out


@pytest.mark.parametrize("name,text", _fixture_texts(), ids=lambda v: v if "/" in v else "")
def test_fixture_round_trip(name: str, text: str) -> None:
    once = format_text(text, name)
    assert same_model(once, text)
    assert comments(once) == comments(text)
    assert format_text(once, name) == once


@pytest.mark.parametrize("programs", [1, 7, 100, 1000])
def test_generated_model_is_formatted(programs: int) -> None:
    text = tree_model(programs)
    assert format_text(text) == text


MESSY = """

system   S{
param k=2,j = -3 ;


  membrane m1 all{   # hello
var x=1 ,y=2;enzyme e = 4;

      k*x+y  [e->]1|x +  -2|y;   // c
   x - -y->1|y;
  for i in 0 .. k-1 {

     var a[i]= i ; a[ i ] [e[i]->] 1|a[i];
  # before the brace
  }
  use "b.penps" as q[ 1 ] { K=max( 1,2 ); }
   x*(2^-1)
 + ( y )
       -> 1|x;


   }
host{input x ; run until x>1 max 3;}
}
# tail"""

CANONICAL = """system S {
    param k = 2, j = -3;

    membrane m1 all {   # hello
        var x = 1, y = 2; enzyme e = 4;

        k*x+y  [e ->] 1|x + -2|y;   // c
        x - -y -> 1|y;
        for i in 0..k-1 {
            var a[i] = i; a[i] [e[i] ->] 1|a[i];
            # before the brace
        }
        use "b.penps" as q[1] { K = max(1, 2); }
        x*(2^-1)
            + (y)
            -> 1|x;
    }
    host { input x; run until x > 1 max 3; }
}
# tail
"""


def test_same_ast_ignores_spans_only() -> None:
    a = parse("system S { membrane m { var x = 1; x -> 1|x; } }")
    b = parse("system S {\n  membrane m {\n    var x = 1;\n    x -> 1|x;\n  }\n}\n")
    assert a != b and same_ast(a, b)
    for other in ("var x = 2; x -> 1|x;", "var x = 1; x -> 2|x;", "var y = 1; y -> 1|y;"):
        assert not same_ast(a, parse(f"system S {{ membrane m {{ {other} }} }}"))
    assert not same_ast(a, parse("system S { membrane m random { var x = 1; x -> 1|x; } }"))


def test_canonical_layout() -> None:
    assert format_text(MESSY) == CANONICAL
    assert format_text(CANONICAL) == CANONICAL


def test_windows_line_ends_tabs_and_byte_order_mark() -> None:
    text = "\ufeffsystem S {\r\n\tmembrane m {\r\n\t\tvar x = 1;\t# t\r\n\t}\r\n}\r\n"
    assert format_text(text) == "system S {\n    membrane m {\n        var x = 1;  # t\n    }\n}\n"


def test_number_before_a_range_keeps_its_space() -> None:
    text = "system S { membrane m { for i in 1. ..2 { var a[i]; } } }\n"
    out = format_text(text)
    assert "1. ..2" in out and same_model(out, text)


def test_syntax_error_is_refused_with_its_diagnostics() -> None:
    with pytest.raises(CompileError) as e:
        format_text("system S { membrane m { var x = ; } }\n", "bad.penps")
    assert e.value.diagnostics and e.value.diagnostics[0].span.file == "bad.penps"


# ------------------------------------------------------------ random comments and spaces


@st.composite
def decorated(draw: st.DrawFn) -> str:
    """A generated model with comments and extra whitespace in random gaps between tokens."""
    programs = draw(st.integers(1, 60))
    text = tree_model(programs, per_membrane=draw(st.integers(1, 9)))
    if draw(st.booleans()):  # families, parameters and a host as well
        text = (ROOT / "models" / "examples" / "grid_diffusion.penps").read_text("utf-8")
    gaps = sorted({it.end for it in fmt._items(text) if it.kind != "COMMENT"})
    chosen = draw(st.lists(st.sampled_from(gaps), max_size=12, unique=True))
    pieces = [" # c", "  // d", "\n# own line\n", "\n\n\n", "\t", "   ", "\n   "]
    out, last = [], 0
    for k, pos in enumerate(sorted(chosen)):
        piece = draw(st.sampled_from(pieces))
        if "#" in piece or "//" in piece:
            piece = piece.rstrip("\n") + f"{k}\n"
        out.append(text[last:pos] + piece)
        last = pos
    out.append(text[last:])
    return "".join(out)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(decorated())
def test_random_comments_kept_meaning_kept_idempotent(text: str) -> None:
    once = format_text(text)
    assert same_model(once, text)
    assert comments(once) == comments(text)
    assert format_text(once) == once
    assert "\n\n\n" not in once and not once.startswith("\n")


# ------------------------------------------------------------ penps fmt


def fmt_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    from penps.cli import main

    code = main(["fmt", *argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_check_diff_write(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    messy, clean = tmp_path / "messy.penps", tmp_path / "clean.penps"
    messy.write_text(MESSY)
    clean.write_text(CANONICAL)
    # --check: lists what would change, changes nothing, exit 1
    code, out, err = fmt_cli(capsys, "--check", str(messy), str(clean))
    assert (code, out) == (1, f"{messy}\n") and "1 file would be reformatted" in err
    assert messy.read_text() == MESSY
    assert fmt_cli(capsys, "--check", str(clean))[:2] == (0, "")
    # --diff: a unified diff, nothing written
    code, out, _ = fmt_cli(capsys, "--diff", str(messy))
    assert code == 0 and out.startswith(f"--- {messy} (before)\n+++ {messy} (formatted)\n")
    assert "+    param k = 2, j = -3;\n" in out and messy.read_text() == MESSY
    # no option: the file is rewritten, atomically (no temporary file left), once
    code, _, err = fmt_cli(capsys, str(messy), str(clean))
    assert code == 0 and err == f"formatted {messy}\n"
    assert messy.read_text() == CANONICAL and sorted(p.name for p in tmp_path.iterdir()) == [
        "clean.penps",
        "messy.penps",
    ]
    assert fmt_cli(capsys, str(messy)) == (0, "", "")


def test_cli_refuses_bad_files_and_leaves_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.penps"
    bad.write_text("system S {\n  membrane m { var x = ; }\n}\n")
    code, out, err = fmt_cli(capsys, str(bad))
    assert code == 1 and out == ""
    assert f"{bad}:2:24: error[E0001]" in err and f"{bad}: 1 error; not formatted" in err
    assert bad.read_text() == "system S {\n  membrane m { var x = ; }\n}\n"
    # errors of the later checks do not stop it (formatting does not depend on them)
    unchecked = tmp_path / "unchecked.penps"
    unchecked.write_text("system S { membrane m { var x; y -> 1|x; } }\n")
    assert fmt_cli(capsys, str(unchecked))[0] == 0
    assert unchecked.read_text() == "system S { membrane m { var x; y -> 1|x; } }\n"
    # another format, a missing file, not UTF-8: one line each, exit 2
    pep = ROOT / "tests" / "fixtures" / "pep" / "pavel_buiu.pep"
    code, _, err = fmt_cli(capsys, str(pep))
    assert (
        code == 2
        and err == f"penps: error: {pep}: penps fmt formats .penps files (this is PeP's format)\n"
    )
    code, _, err = fmt_cli(capsys, str(tmp_path / "none.penps"))
    assert code == 2 and err.count("\n") == 1 and "none.penps: No such file" in err
    binary = tmp_path / "bin.penps"
    binary.write_bytes(b"\xff\xfe\x00")
    code, _, err = fmt_cli(capsys, str(binary))
    assert code == 2 and err == f"penps: error: {binary}: not a UTF-8 text file\n"


def test_cli_stdin_to_stdout(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO(MESSY))
    assert fmt_cli(capsys, "-") == (0, CANONICAL, "")


def test_a_layout_bug_is_caught_not_written(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The formatter checks its own output: a layout that changed the model or lost a
    comment is refused, and the file stays as it was."""
    text = "system S { # hello\n membrane m { var x; x -> 1|x; } }\n"
    layout = fmt._layout
    monkeypatch.setattr(fmt, "_layout", lambda items: layout(items).replace("1|x", "2|x"))
    with pytest.raises(fmt.FormatError, match="would change the model"):
        format_text(text)
    monkeypatch.setattr(
        fmt, "_layout", lambda items: layout([i for i in items if i.kind != "COMMENT"])
    )
    with pytest.raises(fmt.FormatError, match="would lose a comment"):
        format_text(text)
    path = tmp_path / "m.penps"
    path.write_text(text)
    code, _, err = fmt_cli(capsys, str(path))
    assert code == 2 and err == f"penps: error: {path}: formatting would lose a comment\n"
    assert path.read_text() == text
