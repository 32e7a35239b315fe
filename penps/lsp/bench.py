"""``penps lsp --bench FILE``: how long the server takes to answer requests on FILE.

It starts ``penps lsp`` as its own process, talks to it over stdio with pygls's client as
an editor would, opens FILE and waits for its diagnostics (the first parse and the
checks), then sends each request N times at names drawn from the file (seeded) and prints,
per request, the median and the slowest wall time from send to answer, in milliseconds.
"""

from __future__ import annotations

import asyncio
import random
import re
import statistics
import sys
import time
from pathlib import Path
from typing import Any

from lsprotocol import types as T
from pygls.lsp.client import LanguageClient

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def _positions(text: str, n: int, seed: int = 0) -> list[T.Position]:
    """``n`` positions on names in the code of ``text`` (not in comments)."""
    found = []
    for i, line in enumerate(text.splitlines()):
        code = re.split(r"#|//", line, maxsplit=1)[0]
        for m in _NAME.finditer(code):
            found.append(T.Position(line=i, character=m.start() + len(m.group()) // 2))
    rng = random.Random(seed)
    return [rng.choice(found) for _ in range(n)] if found else []


async def _run(path: Path, n: int) -> dict[str, list[float]]:
    client = LanguageClient("penps-bench", "1")
    published = asyncio.Event()

    @client.feature(T.TEXT_DOCUMENT_PUBLISH_DIAGNOSTICS)
    def _on_diagnostics(params: T.PublishDiagnosticsParams) -> None:
        published.set()

    await client.start_io(sys.executable, "-m", "penps.lsp")
    try:
        await client.initialize_async(T.InitializeParams(capabilities=T.ClientCapabilities()))
        client.initialized(T.InitializedParams())
        text = path.read_text("utf-8-sig")
        uri = path.resolve().as_uri()
        lang = "pep" if path.suffix.lower() == ".pep" else "penps"
        t0 = time.perf_counter()
        client.text_document_did_open(
            T.DidOpenTextDocumentParams(
                text_document=T.TextDocumentItem(uri=uri, language_id=lang, version=1, text=text)
            )
        )
        await published.wait()
        first = (time.perf_counter() - t0) * 1000
        doc = T.TextDocumentIdentifier(uri=uri)
        ctx = T.ReferenceContext(include_declaration=True)
        requests: dict[str, Any] = {
            "hover": lambda p: client.text_document_hover_async(
                T.HoverParams(text_document=doc, position=p)
            ),
            "definition": lambda p: client.text_document_definition_async(
                T.DefinitionParams(text_document=doc, position=p)
            ),
            "references": lambda p: client.text_document_references_async(
                T.ReferenceParams(text_document=doc, position=p, context=ctx)
            ),
            "completion": lambda p: client.text_document_completion_async(
                T.CompletionParams(text_document=doc, position=p)
            ),
            "documentSymbol": lambda p: client.text_document_document_symbol_async(
                T.DocumentSymbolParams(text_document=doc)
            ),
        }
        times: dict[str, list[float]] = {"open (first parse and checks)": [first]}
        positions = _positions(text, n)
        for name, send in requests.items():
            times[name] = []
            for p in positions:
                t = time.perf_counter()
                await send(p)
                times[name].append((time.perf_counter() - t) * 1000)
        return times
    finally:
        await client.shutdown_async(None)
        client.exit(None)
        await client.stop()


def bench(file: str, n: int = 50) -> int:
    path = Path(file)
    if not path.is_file():
        print(f"penps: error: {file}: no such file", file=sys.stderr)
        return 2
    times = asyncio.run(_run(path, max(1, n)))
    lines = sum(1 for _ in path.open(encoding="utf-8-sig"))
    print(f"{file}: {lines} lines; {n} requests of each kind, wall time from send to answer")
    for name, ts in times.items():
        if len(ts) == 1:
            print(f"  {name:<32} {ts[0]:9.1f} ms")
        else:
            med, worst = statistics.median(ts), max(ts)
            print(f"  {name:<32} median {med:7.1f} ms   max {worst:7.1f} ms")
    return 0
