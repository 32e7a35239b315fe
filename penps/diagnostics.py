"""Source spans and compiler diagnostics.

Every stage that can find a fault in a model reports it as a :class:`Diagnostic`
with a stable code and a :class:`Span`; :func:`render` prints it the way compilers do::

    model.penps:12:9: error[E0101]: undeclared name `x_9`
       12 |     x_9 + 1 -> 1|y;
          |     ^^^
       = note: declared names in membrane `m1`: x, y

Codes are grouped: E00xx syntax, E01xx names and structure, E02xx programs,
E03xx host interface, E04xx `.pep` import, E06xx families and composition, W01xx
warnings.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

ERROR = "error"
WARNING = "warning"


@dataclass(frozen=True)
class Span:
    """A region of a source file; lines and columns are 1-based, ``end_col`` exclusive."""

    file: str
    line: int
    col: int
    end_line: int
    end_col: int
    # the instance of an indexed family this place stands for (set by penps.frontend.expand), e.g.
    # "`for i in 0..N-1` at 5:9, with i = 7"; not part of the place itself
    context: str = field(default="", compare=False, repr=False)

    def __str__(self) -> str:
        return f"{self.file}:{self.line}:{self.col}"


#: A span for things that have no place in a source file (built in code, tests).
NOWHERE = Span("<generated>", 0, 0, 0, 0)


@dataclass(frozen=True)
class Diagnostic:
    severity: str  # ERROR or WARNING
    code: str  # e.g. "E0101"
    message: str
    span: Span
    notes: tuple[str, ...] = field(default=())

    @property
    def is_error(self) -> bool:
        return self.severity == ERROR


def error(code: str, message: str, span: Span, *notes: str) -> Diagnostic:
    return Diagnostic(ERROR, code, message, span, tuple(notes))


def warning(code: str, message: str, span: Span, *notes: str) -> Diagnostic:
    return Diagnostic(WARNING, code, message, span, tuple(notes))


class PenpsError(Exception):
    """The base of every error penps raises about a model or a request (not about a bug):
    its message is meant for the user as it is. :attr:`exit_code` is the command line's
    exit status for it."""

    exit_code = 1


class UsageError(PenpsError, ValueError):
    """A request that cannot be met (unknown format, unknown parameter, ...): one line."""

    exit_code = 2


class CompileError(PenpsError):
    """Raised by a stage when the model has errors; carries all of them."""

    def __init__(self, diagnostics: Sequence[Diagnostic], sources: dict[str, str] | None = None):
        self.diagnostics = tuple(diagnostics)
        self.sources = dict(sources or {})
        super().__init__(render_all(self.diagnostics, self.sources))


#: The most characters of a source line a diagnostic quotes: a longer line (a generated
#: model can have lines of megabytes) is cut to this many around the place, with ``...``
#: where it was cut.
MAX_QUOTED = 160
ELLIPSIS = "..."

_split: list[tuple[str, list[str]]] = []  # the last source split into lines (one at a time)


def _lines(source: str) -> list[str]:
    """``source.splitlines()``, kept for the next diagnostic of the same source (a model
    with thousands of warnings would otherwise split its whole text for each)."""
    if not _split or _split[0][0] is not source:
        _split[:] = [(source, source.splitlines())]
    return _split[0][1]


def _window(text: str, start: int, width: int) -> tuple[str, int, int]:
    """``text`` cut to :data:`MAX_QUOTED` characters around ``[start, start + width)``, and
    the place's start and width in what is shown."""
    if len(text) <= MAX_QUOTED:
        return text, start, width
    width = max(1, min(width, MAX_QUOTED // 2))
    lo = max(0, min(start - (MAX_QUOTED - width) // 2, len(text) - MAX_QUOTED))
    hi = lo + MAX_QUOTED
    left = ELLIPSIS if lo > 0 else ""
    right = ELLIPSIS if hi < len(text) else ""
    width = max(1, min(width, hi - start))
    return left + text[lo:hi] + right, start - lo + len(left), width


def render(d: Diagnostic, source: str | None) -> str:
    """Format one diagnostic with the source line and a caret under the place (a long line
    cut to :data:`MAX_QUOTED` characters around it)."""
    out = [f"{d.span}: {d.severity}[{d.code}]: {d.message}"]
    lines = _lines(source) if source is not None else []
    if 1 <= d.span.line <= len(lines):
        raw = lines[d.span.line - 1]
        text = raw.expandtabs(4)
        # columns count characters of the raw line; tabs widen on screen, so measure the
        # expanded prefix to put the caret under the place
        start = len(raw[: d.span.col - 1].expandtabs(4))
        if d.span.end_line == d.span.line and d.span.end_col > d.span.col:
            width = len(raw[: d.span.end_col - 1].expandtabs(4)) - start
        else:
            width = 1
        width = max(1, min(width, len(text) - start + 1))
        text, start, width = _window(text, start, width)
        gutter = str(d.span.line)
        out.append(f" {gutter} | {text}")
        out.append(f" {' ' * len(gutter)} | {' ' * start}{'^' * width}")
    for note in d.notes:
        out.append(f"   = note: {note}")
    return "\n".join(out)


def render_all(diagnostics: Iterable[Diagnostic], sources: dict[str, str]) -> str:
    return "\n".join(render(d, sources.get(d.span.file)) for d in diagnostics)


def sort_key(d: Diagnostic) -> tuple[str, int, int, str]:
    return (d.span.file, d.span.line, d.span.col, d.code)
