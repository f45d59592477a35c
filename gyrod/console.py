"""Terminal output: results on stdout, progress and status on stderr.

Progress bars appear only when stderr is a TTY and the caller is not in ``--json``
mode, so pipes and CI logs stay clean.
"""

from __future__ import annotations

import logging
import sys
import time
from types import TracebackType
from typing import TextIO


def out(text: str = "", stream: TextIO | None = None) -> None:
    """Write one line of a command's result to stdout."""
    (stream or sys.stdout).write(text + "\n")


def err(text: str) -> None:
    """Write one line of a message to stderr."""
    sys.stderr.write(text + "\n")
    sys.stderr.flush()


class Progress:
    """A one-line progress bar on stderr: ``with Progress("identify", total) as p: p.update(k)``.

    Silent when ``enabled`` is False or stderr is not a TTY.  Redraws at most 10 times a
    second, so calling ``update`` per item is cheap.
    """

    def __init__(self, label: str, total: float, enabled: bool = True) -> None:
        self.label = label
        self.total = max(float(total), 1e-12)
        self.enabled = enabled and sys.stderr.isatty()
        self._t0 = time.monotonic()
        self._last = 0.0

    def __enter__(self) -> Progress:
        return self

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.1 and done < self.total:
            return
        self._last = now
        frac = min(done / self.total, 1.0)
        bar = "#" * int(30 * frac)
        elapsed = now - self._t0
        sys.stderr.write(f"\r{self.label:<14} [{bar:<30}] {100 * frac:5.1f}% {elapsed:6.1f} s")
        sys.stderr.flush()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self.enabled:
            self.update(self.total)
            sys.stderr.write("\n")
            sys.stderr.flush()


class StatusLine(logging.Filter):
    """A live status line rewritten in place (``\\r``) on ``stream``.  Anything logged while it
    shows first ends it (on a terminal the line is cleared and redrawn at the next tick; on a
    file it is ended with a newline), so no message is printed onto its end.  As a
    :class:`logging.Filter` it is attached to the root logger's handlers while in use."""

    def __init__(self, stream: TextIO) -> None:
        super().__init__()
        self.stream = stream
        self.shown = False
        self._tty = bool(getattr(stream, "isatty", lambda: False)())

    def show(self, text: str) -> None:
        """Draw ``text`` (one line, no newline) over the previous status line."""
        self.stream.write("\r" + text + ("\x1b[K" if self._tty else ""))
        self.stream.flush()
        self.shown = True

    def end(self) -> None:
        """Leave the status line's row, if it shows: cleared on a terminal, a newline elsewhere."""
        if self.shown:
            self.stream.write("\r\x1b[K" if self._tty else "\n")
            self.stream.flush()
            self.shown = False

    def finish(self) -> None:
        """Keep the last status line on screen and move below it (at exit)."""
        if self.shown:
            self.stream.write("\n")
            self.stream.flush()
            self.shown = False

    def filter(self, record: logging.LogRecord) -> bool:
        del record
        self.end()
        return True

    def attach(self) -> None:
        for h in logging.getLogger().handlers:
            h.addFilter(self)

    def detach(self) -> None:
        for h in logging.getLogger().handlers:
            h.removeFilter(self)
