"""``penps lsp`` end to end: the server run as its own process, driven over stdio by pygls's
language client, on the shipped models (open, change, hover, definition, references,
rename, completion, formatting, symbols), on broken and half-typed files, across `use`
files, families and .pep files. Diagnostics are compared with those of ``penps check``."""

from __future__ import annotations

import asyncio
import random
import re
import sys
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("pygls")

from lsprotocol import types as T  # noqa: E402
from pygls.lsp.client import LanguageClient  # noqa: E402

from penps.pipeline import front  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
PIDMC = ROOT / "models" / "pidmc.penps"
SWARM = ROOT / "models" / "examples" / "swarm.penps"
GRID = ROOT / "models" / "examples" / "grid_diffusion.penps"
PEP = ROOT / "tests" / "fixtures" / "pep" / "pavel_buiu.pep"
TIMEOUT = 60.0


class Client:
    """A language client talking to a ``penps lsp`` process."""

    def __init__(self) -> None:
        self.lc = LanguageClient("penps-tests", "1")
        self.published: dict[str, list[T.PublishDiagnosticsParams]] = {}
        self.changed = asyncio.Event()
        self.versions: dict[str, int] = {}

        @self.lc.feature(T.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)
        def on_diagnostics(params: T.PublishDiagnosticsParams) -> None:
            self.published.setdefault(params.uri, []).append(params)
            self.changed.set()

    async def start(self, *command: str) -> None:
        await self.lc.start_io(*(command or (sys.executable, "-m", "penps.lsp")))
        await self.lc.initialize_async(T.InitializeParams(capabilities=T.ClientCapabilities()))
        self.lc.initialized(T.InitializedParams())

    async def stop(self) -> None:
        await self.lc.shutdown_async(None)
        self.lc.exit(None)
        await self.lc.stop()

    async def diagnostics(self, uri: str, version: int) -> list[T.Diagnostic]:
        """The diagnostics published for ``version`` of the document."""

        async def wait() -> list[T.Diagnostic]:
            while True:
                for p in self.published.get(uri, []):
                    if p.version == version:
                        return list(p.diagnostics)
                self.changed.clear()
                await self.changed.wait()

        return await asyncio.wait_for(wait(), TIMEOUT)

    async def open(self, path: Path, text: str | None = None) -> tuple[str, str]:
        text = path.read_text("utf-8") if text is None else text
        uri = path.resolve().as_uri()
        self.versions[uri] = 1
        lang = "pep" if path.suffix == ".pep" else "penps"
        self.lc.text_document_did_open(
            T.DidOpenTextDocumentParams(
                text_document=T.TextDocumentItem(uri=uri, language_id=lang, version=1, text=text)
            )
        )
        return uri, text

    def change(self, uri: str, text: str) -> int:
        version = self.versions[uri] = self.versions[uri] + 1
        self.lc.text_document_did_change(
            T.DidChangeTextDocumentParams(
                text_document=T.VersionedTextDocumentIdentifier(uri=uri, version=version),
                content_changes=[T.TextDocumentContentChangeWholeDocument(text=text)],
            )
        )
        return version

    def where(self, uri: str, pos: T.Position) -> dict[str, Any]:
        return {"text_document": T.TextDocumentIdentifier(uri=uri), "position": pos}

    async def hover(self, uri: str, pos: T.Position) -> str | None:
        h = await self.lc.text_document_hover_async(T.HoverParams(**self.where(uri, pos)))
        if h is None:
            return None
        assert isinstance(h.contents, T.MarkupContent)
        return h.contents.value

    async def definition(self, uri: str, pos: T.Position) -> list[T.Location]:
        r = await self.lc.text_document_definition_async(T.DefinitionParams(**self.where(uri, pos)))
        assert r is None or isinstance(r, list)
        return [x for x in r or [] if isinstance(x, T.Location)]

    async def references(self, uri: str, pos: T.Position) -> list[T.Location]:
        ctx = T.ReferenceContext(include_declaration=True)
        r = await self.lc.text_document_references_async(
            T.ReferenceParams(context=ctx, **self.where(uri, pos))
        )
        return list(r or [])

    async def rename(self, uri: str, pos: T.Position, new: str) -> T.WorkspaceEdit | None:
        return await self.lc.text_document_rename_async(
            T.RenameParams(new_name=new, **self.where(uri, pos))
        )

    async def completion(self, uri: str, pos: T.Position) -> set[str]:
        r = await self.lc.text_document_completion_async(T.CompletionParams(**self.where(uri, pos)))
        items = r.items if isinstance(r, T.CompletionList) else (r or [])
        return {i.label for i in items}

    async def symbols(self, uri: str) -> list[T.DocumentSymbol]:
        r = await self.lc.text_document_document_symbol_async(
            T.DocumentSymbolParams(text_document=T.TextDocumentIdentifier(uri=uri))
        )
        return [s for s in r or [] if isinstance(s, T.DocumentSymbol)]

    async def formatting(self, uri: str) -> list[T.TextEdit] | None:
        r = await self.lc.text_document_formatting_async(
            T.DocumentFormattingParams(
                text_document=T.TextDocumentIdentifier(uri=uri),
                options=T.FormattingOptions(tab_size=4, insert_spaces=True),
            )
        )
        return None if r is None else list(r)


def session(scenario: Callable[[Client], Awaitable[None]], *command: str) -> None:
    async def run() -> None:
        c = Client()
        await c.start(*command)
        try:
            await scenario(c)
        finally:
            await c.stop()

    asyncio.run(run())


def pos(text: str, needle: str, nth: int = 0, offset: int = 0) -> T.Position:
    """The position of the nth occurrence of ``needle`` (plus ``offset`` characters)."""
    at = -1
    for _ in range(nth + 1):
        at = text.index(needle, at + 1)
    at += offset
    line = text.count("\n", 0, at)
    return T.Position(line=line, character=at - (text.rfind("\n", 0, at) + 1))


def expected(text: str, path: Path, fmt: str = "penps") -> list[tuple[Any, ...]]:
    """What ``penps check`` reports, as (code, message, range, severity)."""
    out = []
    for d in front(text, str(path), fmt).diagnostics:
        if Path(d.span.file).resolve() != path.resolve():
            continue
        rng = ((d.span.line - 1, d.span.col - 1), (d.span.end_line - 1, d.span.end_col - 1))
        out.append((d.code, d.message, rng, "error" if d.is_error else "warning"))
    return out


def got(diags: list[T.Diagnostic]) -> list[tuple[Any, ...]]:
    out = []
    for d in diags:
        rng = (
            (d.range.start.line, d.range.start.character),
            (d.range.end.line, d.range.end.character),
        )
        sev = "error" if d.severity == T.DiagnosticSeverity.Error else "warning"
        out.append((d.code, d.message.split("\n")[0], rng, sev))
    return out


def code_count(text: str, pattern: str) -> int:
    """How often ``pattern`` occurs in the code of ``text`` (comments left out)."""
    return sum(len(re.findall(pattern, line.split("#")[0])) for line in text.splitlines())


def loc(text: str, x: T.Location) -> str:
    """The text a location covers (one line)."""
    line = text.splitlines()[x.range.start.line]
    return line[x.range.start.character : x.range.end.character]


# ---------------------------------------------------------------- pidmc


def test_pidmc_hover_definition_references_symbols_completion_formatting() -> None:
    async def scenario(c: Client) -> None:
        uri, text = await c.open(PIDMC)
        assert await c.diagnostics(uri, 1) == []

        # hover on a variable: declaration, membrane, initial value, readers and writers
        h = await c.hover(uri, pos(text, "Sum_i = 0"))
        assert h is not None
        assert "var Sum_i = 0" in h and "membrane `ComputeControlValue`" in h
        assert "read by (2)" in h and "written by (3)" in h
        assert "-2*K*Sum_i/Sum_all [E_s ->] 1|Ucur + 1|Uinc" in h
        h = await c.hover(uri, pos(text, "E_D = 6*big"))
        assert h is not None and "enzyme E_D = 6*big" in h and "6*big = 6e+300" in h
        # on a parameter and on a function: its signature and domain
        h = await c.hover(uri, pos(text, "K = 0.02"))
        assert h is not None and "param K = 0.02" in h and "parameter" in h
        h = await c.hover(uri, pos(text, "abs(Ne)"))
        assert h is not None and "abs(x1)" in h and "1 argument" in h
        assert await c.hover(uri, pos(text, "system PIDMC", offset=6)) is None  # a blank

        # definition: a target and a read, to the declaration
        (d,) = await c.definition(uri, pos(text, "1|Ucur", offset=2))
        assert d.uri == uri and loc(text, d) == "Ucur"
        assert d.range.start == pos(text, "Ucur = 0")
        (d,) = await c.definition(uri, pos(text, "P*Ek*sgn", offset=2))
        assert d.range.start == pos(text, "Ek = 0")

        # references: every place that names it, the declaration included
        refs = await c.references(uri, pos(text, "Sum_all = 0"))
        assert len(refs) == code_count(text, r"\bSum_all\b") == 7
        assert {loc(text, r) for r in refs} == {"Sum_all"}

        # symbols: the membrane tree
        (system,) = await c.symbols(uri)
        assert system.name == "PIDMC"
        tree = []
        node = next(s for s in system.children or [] if s.name == "OutputControlValue")
        while node is not None:
            tree.append(node.name)
            node = next((s for s in node.children or [] if s.kind == T.SymbolKind.Module), None)
        assert tree == [
            "OutputControlValue",
            "ComputeControlValue",
            "ComputeQuadraticofOutputError",
            "ComputeQuadraticofControlIncrement",
        ]
        assert {"K", "big", "host"} <= {s.name for s in system.children or []}
        ccv = next(s for s in (system.children or []) if s.name == "OutputControlValue")
        assert ccv.detail == "skin, 2 vars, 3 enzymes"

        # completion follows locality: a production reads its own membrane and parameters
        here = pos(text, "-Q*Sum -> 1|ac", offset=1)
        names = await c.completion(uri, here)
        assert {"Sum", "Q", "K", "min", "abs"} <= names and not {"ac", "Ucur", "x_1"} & names
        # a target may be its own membrane's, its parent's or a child's
        names = await c.completion(uri, pos(text, "-Q*Sum -> 1|ac", offset=12))
        assert {"Sum", "ac", "x_1", "E_11"} <= names and not {"Ucur", "Ne", "K"} & names
        # a gate is an enzyme of its own membrane
        names = await c.completion(uri, pos(text, "[E_sg ->] 1|sgn", offset=1))
        assert {"E_sg", "E_11"} <= names and not {"sg", "E_c", "E_D"} & names

        # a host line names any membrane's variables and enzymes
        names = await c.completion(uri, pos(text, "run until E_T", offset=10))
        assert {"E_T", "Ucur", "sg", "Sum"} <= names and "K" not in names
        # formatting: pidmc is formatted already; a change that needs it, one edit
        assert await c.formatting(uri) == []
        c.change(uri, text.replace("param K = 0.02;", "param K=0.02 ;"))
        (edit,) = await c.formatting(uri) or []
        assert edit.new_text == text and edit.range.start == T.Position(line=0, character=0)

    session(scenario, sys.executable, "-m", "penps.cli", "lsp", "--stdio")  # `penps lsp`


# ---------------------------------------------------------------- diagnostics


BROKEN = """system S {
    param k = 2;
    membrane outer {
        var a = 1, b = 0;
        a [a ->] 1|b;
        membrane inner {
            var c = k;
            a + c -> 1|c + 1|zz;
        }
    }
}
"""


def test_diagnostics_are_penps_check_and_follow_the_edits(tmp_path: Path) -> None:
    path = tmp_path / "m.penps"
    path.write_text(BROKEN)

    async def scenario(c: Client) -> None:
        uri, text = await c.open(path)
        diags = await c.diagnostics(uri, 1)
        want = expected(text, path)
        assert {w[0] for w in want} >= {"E0201", "E0101", "E0203"}
        assert got(diags) == want
        # notes are part of the message, as penps check prints them
        assert any("\nnote: " in d.message for d in diags)

        # valid, then broken (a syntax error), then valid again
        valid = PIDMC.read_text("utf-8")
        v = c.change(uri, valid)
        assert await c.diagnostics(uri, v) == []
        bad = valid.replace("var Ucur = 0, Uinc = 0;", "var Ucur = , Uinc = 0")
        v = c.change(uri, bad)
        diags = await c.diagnostics(uri, v)
        assert got(diags) == expected(bad, path) and diags
        # the last analysis that parsed still answers
        h = await c.hover(uri, pos(bad, "E_D [E_H ->]"))
        assert h is not None and "enzyme E_D" in h
        v = c.change(uri, valid.replace("K = 0.02;", "K = 0.02; param unused = 1;"))
        diags = await c.diagnostics(uri, v)
        assert [(d.code, d.severity) for d in diags] == [("W0103", T.DiagnosticSeverity.Warning)]

    session(scenario)


def test_half_typed_and_random_edits_never_stop_the_server(tmp_path: Path) -> None:
    path = tmp_path / "h.penps"
    valid = PIDMC.read_text("utf-8")
    rng = random.Random(26)

    async def scenario(c: Client) -> None:
        uri, _ = await c.open(path, "system S { membrane m { var x = 1; x + ")
        assert await c.diagnostics(uri, 1)
        assert await c.symbols(uri) == []
        assert await c.hover(uri, T.Position(line=0, character=30)) is None
        assert await c.formatting(uri) is None
        assert "var" in await c.completion(uri, T.Position(line=0, character=38))
        for _ in range(12):  # cut, pasted and mangled texts
            cut = rng.randrange(len(valid))
            text = rng.choice(
                [
                    valid[:cut],
                    valid[:cut] + valid[cut + rng.randrange(1, 40) :],
                    valid[:cut]
                    + rng.choice(["{", "}", "[", "->", "|", '"', "`", "\x00"])
                    + valid[cut:],
                ]
            )
            v = c.change(uri, text)
            p = T.Position(line=rng.randrange(60, 120), character=rng.randrange(0, 40))
            await c.hover(uri, p)
            await c.completion(uri, p)
            await c.definition(uri, p)
            await c.symbols(uri)
            await c.formatting(uri)
            got_diags = await c.diagnostics(uri, v)
            assert got(got_diags) == expected(text, path)
        v = c.change(uri, valid)
        assert await c.diagnostics(uri, v) == []
        assert await c.hover(uri, pos(valid, "Ucur = 0")) is not None

    session(scenario)


# ---------------------------------------------------------------- rename


def test_rename_across_a_family_and_refusals(tmp_path: Path) -> None:
    grid = tmp_path / "grid.penps"  # the shipped grid at N = 4 (its checks are quick)
    grid.write_text(GRID.read_text("utf-8").replace("param N = 256;", "param N = 4;  "))

    async def scenario(c: Client) -> None:
        uri, text = await c.open(grid)
        assert await c.diagnostics(uri, 1) == []
        edit = await c.rename(uri, pos(text, "a[i, j];"), "amount")
        assert edit is not None and edit.changes is not None
        edits = edit.changes[uri]
        assert len(edits) == code_count(text, r"\ba\[") == 4  # declaration, read, 2 targets
        lines = text.splitlines()
        for e in edits:
            r = e.range
            assert lines[r.start.line][r.start.character : r.end.character] == "a"
            assert e.new_text == "amount"
        # an instance's name leads to the family's declaration
        (d,) = await c.definition(uri, pos(text, "inbox[(i + N - 1) % N, j]", offset=1))
        assert d.range.start == pos(text, "inbox[i, j] = (i == 0)")
        h = await c.hover(uri, pos(text, "inbox[(i + N - 1) % N, j]", offset=1))
        assert h is not None and "var inbox[i, j] = (i == 0) * (j == 0)" in h
        assert "in `for i in 0..N-1, for j in 0..N-1`" in h and "written by (1)" in h
        # a loop variable: only its family
        edit = await c.rename(uri, pos(text, "for j", offset=4), "col")
        assert edit is not None and edit.changes is not None
        body = text[text.index("for j") :]
        assert len(edit.changes[uri]) == code_count(body, r"\bj\b") == 13
        for new, why in [
            ("var", "keyword"),
            ("2x", "not a name"),
            ("inbox", "already declared"),
            ("N", "already declared"),
            ("i", "loop variable"),
            ("sin", "function"),
        ]:
            with pytest.raises(Exception, match=why):
                await c.rename(uri, pos(text, "a[i, j];"), new)
        with pytest.raises(Exception, match="already a membrane"):
            await c.rename(uri, pos(text, "membrane skin", offset=9), "cell")

    session(scenario)


# ---------------------------------------------------------------- use files


def test_use_files_definition_references_rename_hover() -> None:
    async def scenario(c: Client) -> None:
        suri, stext = await c.open(SWARM)
        assert await c.diagnostics(suri, 1) == []
        puri, ptext = await c.open(PIDMC)
        await c.diagnostics(puri, 1)
        # an override names the used file's parameter
        (d,) = await c.definition(suri, pos(stext, "zeta1 = 12"))
        assert d.uri == puri and d.range.start == pos(ptext, "zeta1 = 12")
        h = await c.hover(suri, pos(stext, "zeta1 = 12"))
        assert h is not None and "param zeta1 = 12" in h and "pidmc.penps" in h
        # the path and the instance go to the used system
        (d,) = await c.definition(suri, pos(stext, '"../pidmc', nth=1, offset=3))
        assert d.uri == puri and d.range.start == pos(ptext, "system PIDMC")
        (d,) = await c.definition(suri, pos(stext, "as ctl[i] {", offset=3))
        assert d.uri == puri
        h = await c.hover(suri, pos(stext, '"../pidmc', nth=1, offset=3))
        assert h is not None and "system `PIDMC`" in h and "zeta1 = 12" in h
        # references and rename of the parameter reach the override in the using file
        refs = await c.references(puri, pos(ptext, "zeta1 = 12"))
        assert {(r.uri, r.range.start.line) for r in refs} >= {
            (suri, pos(stext, "zeta1 = 12").line),
            (puri, pos(ptext, "zeta1 = 12").line),
        }
        edit = await c.rename(puri, pos(ptext, "zeta1 = 12"), "zeta_p")
        assert edit is not None and edit.changes is not None
        assert len(edit.changes[suri]) == 1 and len(edit.changes[puri]) == ptext.count("zeta1")

    session(scenario)


# ---------------------------------------------------------------- .pep


def test_pep_diagnostics_hover_symbols(tmp_path: Path) -> None:
    async def scenario(c: Client) -> None:
        uri, text = await c.open(PEP)
        assert got(await c.diagnostics(uri, 1)) == expected(text, PEP, "pep")
        h = await c.hover(uri, pos(text, "x_2_1 + 3*x_3_1"))
        assert h is not None and "x_2_1" in h and "membrane `m1`" in h
        (system,) = await c.symbols(uri)
        skin = next(s for s in system.children or [] if s.kind == T.SymbolKind.Module)
        assert skin.name == "m1"
        assert {s.name for s in skin.children or [] if s.kind == T.SymbolKind.Module} == {
            "m2",
            "m3",
        }
        assert await c.formatting(uri) is None  # penps fmt formats .penps files only
        (d,) = await c.definition(uri, pos(text, "x_2_1 + 3*x_3_1"))
        assert d.range.start == pos(text, "x_2_1, x_3_1}")
        assert await c.completion(uri, pos(text, "x_2_1 + 3*x_3_1")) == set()
        with pytest.raises(Exception, match="rename works on .penps files"):
            await c.rename(uri, pos(text, "x_2_1 + 3*x_3_1"), "y")
        bad = tmp_path / "bad.pep"
        btext = text.replace("E = {e_1_1, e_2_1};", "E = {e_1_1, e_2_1")
        buri, _ = await c.open(bad, btext)
        diags = await c.diagnostics(buri, 1)
        assert diags and got(diags) == expected(btext, bad, "pep")

    session(scenario)


def test_without_the_extra_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from penps.cli import main

    monkeypatch.setitem(sys.modules, "pygls", None)  # as if not installed
    assert main(["lsp"]) == 2
    assert capsys.readouterr().err == (
        "penps: error: penps lsp needs the lsp extra: pip install 'penps[lsp]'\n"
    )


def test_a_checker_bug_is_a_diagnostic_not_a_crash(monkeypatch: pytest.MonkeyPatch) -> None:
    from penps.lsp import server

    def broken(*args: Any) -> Any:
        raise RuntimeError("boom")

    monkeypatch.setattr(server, "front", broken)
    (d,) = server.diagnose("system S {}", "s.penps", "penps")
    assert (d.code, d.is_error) == ("internal", True) and "boom" in d.message


def test_an_error_in_a_used_file_shows_on_its_use(tmp_path: Path) -> None:
    (tmp_path / "bad.penps").write_text("system B { membrane m { var x; y -> 1|x; } }\n")
    main = tmp_path / "main.penps"
    text = 'system A {\n    membrane top {\n        use "bad.penps" as b;\n    }\n}\n'
    main.write_text(text)

    async def scenario(c: Client) -> None:
        uri, _ = await c.open(main)
        (d,) = await c.diagnostics(uri, 1)
        (want,) = front(text, str(main)).diagnostics
        assert d.code == want.code == "E0101"
        first = d.message.split("\n")[0]
        assert first == f"{want.span.file}:{want.span.line}:{want.span.col}: {want.message}"
        assert d.range.start == pos(text, '"bad.penps"')

    session(scenario)


def test_a_used_fifo_or_device_does_not_block_the_server(tmp_path: Path) -> None:
    import os

    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs here")
    os.mkfifo(tmp_path / "pipe.penps")  # no writer: opening it to read would wait forever
    main = tmp_path / "main.penps"
    text = (
        'system A {\n    membrane top {\n        use "pipe.penps" as p;\n'
        '        use "/dev/zero" as z;\n    }\n}\n'
    )
    main.write_text(text)

    async def scenario(c: Client) -> None:
        uri, _ = await c.open(main)
        diags = await c.diagnostics(uri, 1)
        assert {d.code for d in diags} == {"E0608"}
        for needle in ('"pipe.penps"', '"/dev/zero"'):
            at = pos(text, needle, offset=3)
            await asyncio.wait_for(c.hover(uri, at), 30)
            await asyncio.wait_for(c.definition(uri, at), 30)

    session(scenario)
