"""A progress line on stderr for long runs.

Nothing is shown for a run that ends within :data:`DELAY` seconds. After that, on a terminal
one line is redrawn in place about once a second (and erased at the end); elsewhere (a
log file, CI) a plain line is printed every :data:`EVERY_PLAIN` seconds. The line gives the
count done, the total, the percentage, the rate and the estimated time left.
"""

from __future__ import annotations

import sys
import time
from typing import IO

#: Seconds before the first line; between redraws on a terminal; between plain lines.
DELAY = 2.0
EVERY_TTY = 1.0
EVERY_PLAIN = 10.0


def _duration(seconds: float) -> str:
    s = int(seconds)
    if s >= 86400:
        return f"{s // 86400}d{s % 86400 // 3600:02d}h"
    if s >= 3600:
        return f"{s // 3600}h{s % 3600 // 60:02d}m"
    if s >= 60:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s}s"


def isatty(stream: IO[str]) -> bool:
    """Whether ``stream`` is a terminal (False for a closed or replaced stream)."""
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Progress:
    """``p = Progress(total, "steps"); p.update(done) ...; p.close()``."""

    def __init__(
        self,
        total: int,
        unit: str,
        stream: IO[str] | None = None,
    ):
        self.total = total
        self.unit = unit
        self.stream = stream if stream is not None else sys.stderr
        self.tty = isatty(self.stream)
        self.every = EVERY_TTY if self.tty else EVERY_PLAIN
        self.start = time.monotonic()
        self.next = self.start + DELAY
        self.shown = False

    def line(self, done: int, now: float) -> str:
        elapsed = max(now - self.start, 1e-9)
        rate = done / elapsed
        pct = 100.0 * done / self.total if self.total else 100.0
        left = (self.total - done) / rate if rate > 0 else float("inf")
        eta = _duration(left) if left != float("inf") else "?"
        return (
            f"penps: {done}/{self.total} {self.unit} ({pct:.1f}%), "
            f"{rate:,.0f} {self.unit}/s, about {eta} left"
        )

    def update(self, done: int) -> None:
        now = time.monotonic()
        if now < self.next:
            return
        self.next = now + self.every
        text = self.line(done, now)
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown and self.tty:
            self.stream.write("\r\x1b[K")
            self.stream.flush()
