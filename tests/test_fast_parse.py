"""The front end's one-pass parse of a valid file equals the error-recovering parse.

:func:`penps.frontend.syntax.parse` takes the fast path for a file it can read in one pass and
falls back to :func:`penps.frontend.syntax.recovering_parse` (Lark, token by token) otherwise. The
two must give the same AST, spans and comments included, on every valid file, and the
fast path must accept nothing the grammar rejects.
"""

from __future__ import annotations

import random
import re
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_fuzz_frontend import SETTINGS, TOKEN_RX, VOCAB, models

from penps.diagnostics import CompileError
from penps.frontend import syntax
from penps.frontend.check import check
from penps.generate import tree_model

#: the recovering parse of each generated model is the slow part; PENPS_FUZZ_EXAMPLES scales it
FEW = settings(SETTINGS, max_examples=max(10, SETTINGS.max_examples // 4))

ROOT = Path(__file__).parent.parent
FILES = sorted(
    [
        *ROOT.glob("models/**/*.penps"),
        *ROOT.glob("tests/fixtures/**/*.penps"),
        *ROOT.glob("docs/*.penps"),
    ]
)


def same_as_recovering(text: str) -> bool:
    """Assert that both parsers agree on ``text``; True if it parsed. A file valid but for
    expressions nested too deeply (E0006) is refused by both, with the same diagnostics."""
    try:
        fast = syntax._fast_parse(text, "f.penps")
    except CompileError as e:
        with pytest.raises(CompileError) as slow_error:
            syntax.recovering_parse(text, "f.penps")
        assert e.diagnostics == slow_error.value.diagnostics
        return False
    try:
        slow = syntax.recovering_parse(text, "f.penps")
    except CompileError:
        assert fast is None, "the fast path accepted a file the grammar rejects"
        return False
    assert fast is not None, "the fast path gave up on a valid file"
    assert fast == slow
    assert fast.comments == slow.comments
    return True


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_shipped_files(path: Path) -> None:
    same_as_recovering(path.read_text(encoding="utf-8"))


def test_generated_tree() -> None:
    assert same_as_recovering(tree_model(300, per_membrane=25))


def test_spans_of_parenthesised_expressions() -> None:
    # the node around a parenthesised expression starts at its `(`; the inner one does not
    text = "system S { membrane m { var a = (1), b = -(2) ^ (3);\n  ((a + b)) * (a) -> 1|a;\n}}"
    assert same_as_recovering(text)
    text = "system S { membrane m { var a;  max((a), -(a)) < (a) -> (1)|a; } }"
    with pytest.raises(CompileError):  # `(1)` is not a coefficient
        syntax.parse(text)
    assert same_as_recovering(text.replace("(1)|a", "1|a"))


@pytest.mark.parametrize(
    "text",
    [
        "system S { membrane m { var a; a < a < a -> 1|a; } }",  # chained comparison
        "system S { membrane m { var a = 1e999; } }",  # E0005
        "system S { membrane m { } membrane n { } }",  # E0105
        "system S { membrane m { var a; } host { run 1.5; } }",  # E0303
        "system S { membrane m { var a; } host { run 1; run 2; } }",  # E0304
        "system S { membrane m { var a; } host { } host { } }",  # E0304
        "system S { membrane m { var a = max; } }",
        "system S { membrane m { var a; } } x",
        "system S { membrane m { var a; a -> 1|a } }",
        "system S { membrane m { var a $ ; } }",
        "system S {" + " membrane m {" * 120 + "}" * 121,  # E0007
    ],
)
def test_what_only_the_recovering_parser_reports(text: str) -> None:
    assert syntax._fast_parse(text, "f.penps") is None
    with pytest.raises(CompileError) as e:
        syntax.parse(text, "f.penps")
    assert e.value.diagnostics


def test_too_deep_is_reported_by_the_fast_path_as_the_recovering_parse_does() -> None:
    text = "system S { membrane m { var a = " + "+".join(["1"] * 200) + "; } }"  # E0006
    with pytest.raises(CompileError) as fast:
        syntax._fast_parse(text, "f.penps")
    assert [d.code for d in fast.value.diagnostics] == ["E0006"]
    assert not same_as_recovering(text)  # the same diagnostics from both


def test_comments_lines_and_columns_with_crlf() -> None:
    text = "# top\r\nsystem S { // a\r\n  membrane m { var a; # b\r\n\r\n  a -> 1|a; } }\r\n#end"
    assert same_as_recovering(text)
    assert [c.span.line for c in syntax.parse(text).comments] == [1, 2, 3, 6]


@FEW
@given(models())
def test_generated_models(text: str) -> None:
    same_as_recovering(text)


@FEW
@given(models(), st.integers(0, 2**32 - 1))
def test_generated_models_respaced(text: str, seed: int) -> None:
    # the same tokens with other whitespace and comments between them
    rng = random.Random(seed)
    gaps = [" ", "\n", "\t", "  # c\n", " // d\n", "\r\n", "\f"]
    toks = [t for t in TOKEN_RX.findall(text) if not re.fullmatch(r"\s+", t)]
    same_as_recovering("".join(t + rng.choice(gaps) for t in toks))


@SETTINGS
@given(st.lists(st.sampled_from(VOCAB), max_size=80))
def test_token_soup(tokens: list[str]) -> None:
    same_as_recovering(" ".join(tokens))


def test_diagnostics_unchanged_for_generated_models() -> None:
    # the checks see the same tree whichever parser built it
    text = tree_model(200)
    assert check(syntax.parse(text)) == check(syntax.recovering_parse(text))
