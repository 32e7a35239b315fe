"""Fuzzing the front end: any text gives a CompileError or a list of diagnostics.

Random text and random token/character mutations of the example models must never raise
anything else from ``parse`` and ``check``, and every diagnostic must point inside the
file and render.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from penps.diagnostics import CompileError, Diagnostic, render
from penps.frontend.front import check
from penps.frontend.syntax import parse

EXAMPLES = sorted((Path(__file__).parent.parent / "models" / "examples").glob("*.penps"))
#: the 2^16-membrane grid example at a small size (every mutation is expanded and checked)
#: and a used file named by its absolute path (the fuzzed text has no folder of its own)
SOURCES = [
    p.read_text()
    .replace("param N = 256;", "param N = 3;")
    .replace('"../pidmc.penps"', '"' + str(p.parent.parent / "pidmc.penps") + '"')
    for p in EXAMPLES
]
TOKEN_RX = re.compile(r"\s+|#[^\n]*|//[^\n]*|[A-Za-z_]\w*|\d+\.?\d*(?:[eE][+-]?\d+)?|->|.", re.S)
VOCAB = [
    "system", "membrane", "var", "enzyme", "param", "host", "input", "output", "restore",
    "run", "until", "max", "random", "parallel", "global", "{", "}", "(", ")", "[", "]",
    ";", ",", "|", "->", "+", "-", "*", "/", "^", "<", "<=", "==", "!=", "=", "x", "e",
    "sin", "min", "1", "0", ".5", "1e-3", "1e999", "\n", " ", "#c\n", "$", "\t", "é",
    "for", "in", "..", "%", "x[", "i", "sequential", "one-parallel",
]  # fmt: skip

#: PENPS_FUZZ_EXAMPLES=5000 for a long run; the default keeps the suite fast
SETTINGS = settings(
    max_examples=int(os.environ.get("PENPS_FUZZ_EXAMPLES", "200")),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)


def run_front_end(text: str) -> list[Diagnostic]:
    """parse + check; returns the diagnostics, whichever stage found them."""
    try:
        system = parse(text, "fuzz.penps")
    except CompileError as e:
        assert e.diagnostics, "a CompileError always carries a diagnostic"
        diags = list(e.diagnostics)
        assert any(d.is_error for d in diags)
    else:
        diags = check(system)
    n_lines = text.count("\n") + 1
    for d in diags:
        assert 1 <= d.span.line <= n_lines, d
        assert d.span.col >= 1, d
        assert d.code[0] in "EW" and len(d.code) == 5
        render(d, text)
    return diags


@SETTINGS
@given(st.text(max_size=300))
def test_random_text(text: str) -> None:
    run_front_end(text)


@SETTINGS
@given(st.lists(st.sampled_from(VOCAB), max_size=80))
def test_random_token_soup(tokens: list[str]) -> None:
    run_front_end(" ".join(tokens))


mutation = st.tuples(
    st.sampled_from(["delete", "insert", "swap", "dup"]),
    st.integers(min_value=0, max_value=10**6),
    st.integers(min_value=0, max_value=10**6),
    st.sampled_from(VOCAB),
)


@SETTINGS
@given(st.sampled_from(range(len(SOURCES))), st.lists(mutation, min_size=1, max_size=4))
def test_token_mutations_of_examples(which: int, muts: list[tuple[str, int, int, str]]) -> None:
    toks = TOKEN_RX.findall(SOURCES[which])
    for kind, a, b, word in muts:
        if not toks:
            break
        i, j = a % len(toks), b % len(toks)
        if kind == "delete":
            del toks[i]
        elif kind == "insert":
            toks.insert(i, word)
        elif kind == "swap":
            toks[i], toks[j] = toks[j], toks[i]
        else:
            toks.insert(i, toks[j])
    run_front_end("".join(toks))


@SETTINGS
@given(
    st.sampled_from(range(len(SOURCES))),
    st.lists(
        st.tuples(st.integers(min_value=0, max_value=10**6), st.sampled_from(["del", "ins"]),
                  st.characters()),
        min_size=1,
        max_size=6,
    ),
)  # fmt: skip
def test_character_mutations_of_examples(which: int, muts: list[tuple[int, str, str]]) -> None:
    text = SOURCES[which]
    for pos, kind, ch in muts:
        i = pos % (len(text) + 1)
        text = text[:i] + text[i + 1 :] if kind == "del" else text[:i] + ch + text[i:]
    run_front_end(text)


def test_unmutated_examples_are_clean() -> None:
    for src in SOURCES:
        assert run_front_end(src) == []


# ---------------------------------------------------------------- generated models

NAMES = ["x", "y", "z", "e", "f", "k", "m1", "m2"]
FUNCS = ["sin", "max", "min", "atan2", "nope"]


@st.composite
def models(draw: st.DrawFn) -> str:
    """Structurally valid models whose names, gates, targets and modes are random, so
    that every check (undeclared, duplicate, locality, gates, host) gets exercised."""
    name = st.sampled_from(NAMES)

    def expression(depth: int = 0) -> str:
        choice = draw(st.integers(0, 4 if depth < 3 else 1))
        if choice == 0:
            return draw(name)
        if choice == 1:
            return draw(st.sampled_from(["0", "1", "2.5", "-1"]))
        if choice == 2:
            op = draw(st.sampled_from(["+", "-", "*", "/", "^", "<", "=="]))
            return f"({expression(depth + 1)} {op} {expression(depth + 1)})"
        if choice == 3:
            args = draw(st.integers(0, 3))
            f = draw(st.sampled_from(FUNCS))
            return f"{f}({', '.join(expression(depth + 1) for _ in range(args))})"
        return f"-{expression(depth + 1)}"

    def membrane(depth: int) -> str:
        mode = draw(st.sampled_from(["", " random", " parallel"]))
        out = [f"membrane {draw(name)}{mode} {{"]
        for _ in range(draw(st.integers(0, 3))):
            kw = draw(st.sampled_from(["var", "enzyme"]))
            out.append(f"{kw} {draw(name)} = {expression(2)};")
        for _ in range(draw(st.integers(0, 3))):
            glob = draw(st.sampled_from(["", "global "]))
            gate = draw(st.sampled_from(["->", f"[{draw(name)} ->]"]))
            terms = " + ".join(
                f"{draw(st.sampled_from(['1', '2', '0', '-1', '.5']))}|{draw(name)}"
                for _ in range(draw(st.integers(1, 3)))
            )
            out.append(f"{glob}{expression()} {gate} {terms};")
        if depth < 2:
            for _ in range(draw(st.integers(0, 2))):
                out.append(membrane(depth + 1))
        out.append("}")
        return "\n".join(out)

    parts = ["system G {"]
    if draw(st.booleans()):
        parts.append(f"param {draw(name)} = {draw(st.sampled_from(['1', '-2', '0.5']))};")
    parts.append(membrane(0))
    if draw(st.booleans()):
        host = ["host {"]
        for kw in ("input", "output", "restore"):
            if draw(st.booleans()):
                host.append(f"{kw} {', '.join(draw(st.lists(name, min_size=1, max_size=3)))};")
        if draw(st.booleans()):
            host.append(f"run until {expression(1)} max {draw(st.sampled_from(['0', '3']))};")
        else:
            host.append(f"run {draw(st.sampled_from(['0', '1', '4']))};")
        host.append("}")
        parts.append("\n".join(host))
    parts.append("}")
    return "\n".join(parts)


@SETTINGS
@given(models())
def test_generated_models(text: str) -> None:
    run_front_end(text)
