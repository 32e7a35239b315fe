"""``penps lsp``: a Language Server Protocol server for ``.penps`` and ``.pep`` files.

Built on pygls, over stdio. Every document is analysed by the project's own front end
(:func:`penps.frontend.front.front`, the path of ``penps check``), so its diagnostics are those of
``penps check``: the same codes, messages (with their notes) and places. The checks run on
a worker thread when a document is opened and a short pause after each change; a request
is answered from the document's :class:`~penps.lsp.index.Index`, rebuilt (a parse) when the
text has changed since; a file that stops parsing keeps the index of its last good text.

Every handler is guarded: an unexpected error is logged to the client and the request
answered with nothing, so a broken file never stops the server.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import os
import re
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, TypeVar
from urllib.parse import unquote, urlparse

from lsprotocol import types as T
from pygls.exceptions import JsonRpcInvalidRequest
from pygls.lsp.server import LanguageServer

from ..diagnostics import ERROR, CompileError, Diagnostic, Span
from ..frontend.front import front
from ..frontend.source import parse, read_source
from ..frontend.syntax import KEYWORDS
from ..version import __version__
from . import features
from .index import Index, resolve_use

log = logging.getLogger(__name__)

#: Seconds of quiet after a change before the document is analysed again.
DEBOUNCE = 0.25

_NAME_RX = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

F = TypeVar("F", bound=Callable[..., Any])


@dataclass
class Doc:
    """One open document and what the last analyses made of it."""

    uri: str
    path: str
    format: str  # "penps" or "pep"
    version: int = -1  # of the text last indexed
    index: Index | None = None  # of the last version that parsed
    diagnosed: int = -2  # the version the last diagnostics are of
    diagnostics: list[Diagnostic] = field(default_factory=list)


def uri_to_path(uri: str) -> str:
    p = urlparse(uri)
    if p.scheme != "file":
        return uri
    return os.path.normpath(unquote(p.path))


def format_of_uri(uri: str) -> str:
    return "pep" if uri.lower().endswith(".pep") else "penps"


def diagnose(text: str, path: str, format: str) -> list[Diagnostic]:
    """The diagnostics of ``penps check`` for a text (never raises)."""
    try:
        return front(text, path, format).diagnostics
    except Exception as e:  # the front end never raises for a bad model: a bug
        log.exception("analysis failed")
        here = Span(path, 1, 1, 1, 2)
        return [
            Diagnostic(ERROR, "internal", f"penps lsp: internal error while checking: {e}", here)
        ]


class PenpsServer(LanguageServer):
    """The server: an index per open document, kept up to date on demand (a parse), and
    the diagnostics computed after each change by one worker thread (parse, expand,
    check: a large family takes seconds, and requests are answered meanwhile)."""

    def __init__(self) -> None:
        super().__init__("penps", __version__)
        self.docs: dict[str, Doc] = {}
        self.lock = threading.RLock()
        self.timers: dict[str, asyncio.TimerHandle] = {}
        self.used: dict[str, tuple[float, Index | None]] = {}  # a used file by path
        self.worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="penps-check")

    def doc(self, uri: str) -> Doc:
        d = self.docs.get(uri)
        if d is None:
            d = self.docs[uri] = Doc(uri, uri_to_path(uri), format_of_uri(uri))
        return d

    def text(self, uri: str) -> str:
        return self.workspace.get_text_document(uri).source

    def doc_version(self, uri: str) -> int:
        v = self.workspace.get_text_document(uri).version
        return v if v is not None else 0

    def analyse(self, uri: str) -> Doc:
        """The document, its index brought up to date with its text (a file that does not
        parse keeps the index of its last version that did)."""
        with self.lock:
            d = self.doc(uri)
            version = self.doc_version(uri)
            if d.version == version:
                return d
            text = self.text(uri)
            d.version = version
            try:
                d.index = Index(parse(text, d.path, d.format), text)
            except CompileError:
                pass
            except Exception:
                log.exception("index failed")
            return d

    def check_now(self, uri: str) -> None:
        """Diagnose the document's current text on the worker, then publish."""
        d = self.doc(uri)
        text, version = self.text(uri), self.doc_version(uri)
        loop = asyncio.get_running_loop()

        def work() -> None:
            diags = diagnose(text, d.path, d.format)
            loop.call_soon_threadsafe(self._publish, uri, version, text, diags)

        self.worker.submit(work)

    def _publish(self, uri: str, version: int, text: str, diags: list[Diagnostic]) -> None:
        d = self.docs.get(uri)
        if d is None or version < d.diagnosed:
            return
        d.diagnosed, d.diagnostics = version, diags
        self.analyse(uri)
        lines = text.splitlines()
        out = [features.lsp_diagnostic(x, d, lines) for x in diags]
        self.text_document_publish_diagnostics(
            T.PublishDiagnosticsParams(uri=uri, diagnostics=out, version=version)
        )

    def schedule(self, uri: str) -> None:
        old = self.timers.pop(uri, None)
        if old is not None:
            old.cancel()
        loop = asyncio.get_running_loop()
        self.timers[uri] = loop.call_later(DEBOUNCE, self._check_later, uri)

    def _check_later(self, uri: str) -> None:
        self.timers.pop(uri, None)
        if uri in self.docs:
            guarded(self.check_now)(uri)

    def used_index(self, path: str) -> Index | None:
        """The index of a file named by a `use`: the open document, else the file on disk."""
        for d in self.docs.values():
            if os.path.normpath(d.path) == os.path.normpath(path):
                return self.analyse(d.uri).index
        try:
            mtime = os.path.getmtime(path)
        except OSError:
            return None
        cached = self.used.get(path)
        if cached is not None and cached[0] == mtime:
            return cached[1]
        index: Index | None = None
        try:
            text = read_source(path)  # not a device or FIFO: the server must not block
            index = Index(parse(text, path, format_of_uri(path)), text)
        except (OSError, UnicodeDecodeError, CompileError):
            index = None
        self.used[path] = (mtime, index)
        return index

    def users_of(self, path: str) -> list[tuple[Doc, Index]]:
        """The open documents whose `use` names ``path``."""
        out = []
        for d in list(self.docs.values()):
            idx = self.analyse(d.uri).index
            if idx is not None and any(resolve_use(u) == path for u in idx.uses):
                out.append((d, idx))
        return out


def guarded(fn: F) -> F:
    """Run a handler; an unexpected error is logged and answered with None."""

    @functools.wraps(fn)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except JsonRpcInvalidRequest:
            raise
        except Exception:
            log.exception("penps lsp: %s failed", fn.__name__)
            return None

    return run  # type: ignore[return-value]


server = PenpsServer()


@server.feature(T.TEXT_DOCUMENT_DID_OPEN)
@guarded
def did_open(ls: PenpsServer, params: T.DidOpenTextDocumentParams) -> None:
    ls.doc(params.text_document.uri)
    ls.check_now(params.text_document.uri)


@server.feature(T.TEXT_DOCUMENT_DID_CHANGE)
@guarded
def did_change(ls: PenpsServer, params: T.DidChangeTextDocumentParams) -> None:
    ls.schedule(params.text_document.uri)


@server.feature(T.TEXT_DOCUMENT_DID_SAVE)
@guarded
def did_save(ls: PenpsServer, params: T.DidSaveTextDocumentParams) -> None:
    ls.used.clear()
    ls.check_now(params.text_document.uri)


@server.feature(T.TEXT_DOCUMENT_DID_CLOSE)
@guarded
def did_close(ls: PenpsServer, params: T.DidCloseTextDocumentParams) -> None:
    uri = params.text_document.uri
    ls.docs.pop(uri, None)
    timer = ls.timers.pop(uri, None)
    if timer is not None:
        timer.cancel()
    ls.text_document_publish_diagnostics(T.PublishDiagnosticsParams(uri=uri, diagnostics=[]))


@server.feature(T.TEXT_DOCUMENT_HOVER)
@guarded
def hover(ls: PenpsServer, params: T.HoverParams) -> T.Hover | None:
    d = ls.analyse(params.text_document.uri)
    return features.hover(ls, d, ls.text(d.uri), params.position)


@server.feature(T.TEXT_DOCUMENT_DEFINITION)
@guarded
def definition(ls: PenpsServer, params: T.DefinitionParams) -> list[T.Location] | None:
    d = ls.analyse(params.text_document.uri)
    return features.definition(ls, d, ls.text(d.uri), params.position)


@server.feature(T.TEXT_DOCUMENT_REFERENCES)
@guarded
def references(ls: PenpsServer, params: T.ReferenceParams) -> list[T.Location] | None:
    d = ls.analyse(params.text_document.uri)
    include = params.context.include_declaration if params.context else True
    return features.references(ls, d, ls.text(d.uri), params.position, include)


@server.feature(T.TEXT_DOCUMENT_PREPARE_RENAME)
@guarded
def prepare_rename(ls: PenpsServer, params: T.PrepareRenameParams) -> T.Range | None:
    d = ls.analyse(params.text_document.uri)
    return features.prepare_rename(d, ls.text(d.uri), params.position)


@server.feature(T.TEXT_DOCUMENT_RENAME)
@guarded
def rename(ls: PenpsServer, params: T.RenameParams) -> T.WorkspaceEdit | None:
    d = ls.analyse(params.text_document.uri)
    new = params.new_name
    if not _NAME_RX.match(new):
        raise JsonRpcInvalidRequest(f"`{new}` is not a name ([A-Za-z_][A-Za-z0-9_]*)")
    if new in KEYWORDS:
        raise JsonRpcInvalidRequest(f"`{new}` is a keyword of the language")
    return features.rename(ls, d, ls.text(d.uri), params.position, new)


@server.feature(
    T.TEXT_DOCUMENT_COMPLETION, T.CompletionOptions(trigger_characters=["|", "[", "(", " "])
)
@guarded
def completion(ls: PenpsServer, params: T.CompletionParams) -> T.CompletionList | None:
    uri = params.text_document.uri
    d = ls.analyse(uri)
    return features.completion(d, ls.text(uri), params.position)


@server.feature(T.TEXT_DOCUMENT_DOCUMENT_SYMBOL)
@guarded
def document_symbol(ls: PenpsServer, params: T.DocumentSymbolParams) -> list[T.DocumentSymbol]:
    d = ls.analyse(params.text_document.uri)
    if d.index is None:
        return []
    if d.index.outline is None:
        d.index.outline = features.document_symbols(d.index)
    return d.index.outline


@server.feature(T.TEXT_DOCUMENT_FORMATTING)
async def formatting(
    ls: PenpsServer, params: T.DocumentFormattingParams
) -> list[T.TextEdit] | None:
    """On a thread (a large file takes seconds), so that other requests are answered."""
    uri = params.text_document.uri
    d = ls.doc(uri)
    text = ls.text(uri)
    loop = asyncio.get_running_loop()
    return await loop.run_in_executor(None, guarded(features.formatting), d, text)


def main() -> int:
    """Serve over stdio until the client says exit."""
    logging.basicConfig(level=logging.WARNING)
    server.start_io()
    return 0


__all__ = ["server", "main", "PenpsServer", "uri_to_path"]
