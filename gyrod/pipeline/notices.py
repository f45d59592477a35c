"""The operator's notices: one-line messages, each logged once (logger ``gyrod.pipeline``) and
kept for the daemon to send (STATUSTEXT) and log (rerun's health/events) until it pops them."""

from __future__ import annotations

import logging
from collections import deque

from gyrod.pipeline.records import Notice, Severity

log = logging.getLogger("gyrod.pipeline")
#: notices kept for the daemon to send and log; older ones are dropped
MAX_NOTICES = 32


class Notices:
    """The notices not yet popped, oldest first, at most ``MAX_NOTICES`` (the oldest dropped)."""

    __slots__ = ("kept",)

    def __init__(self) -> None:
        self.kept: deque[Notice] = deque(maxlen=MAX_NOTICES)

    def say(self, severity: Severity, text: str, t_us: int) -> None:
        """Log ``text`` (a warning for ``Severity.WARNING``, info otherwise) and keep it,
        ``t_us`` the sensor time it refers to."""
        level = logging.WARNING if severity is Severity.WARNING else logging.INFO
        log.log(level, "%s", text)
        self.kept.append(Notice(severity, text, int(t_us)))

    def pop(self) -> list[Notice]:
        """The notices since the last call, oldest first."""
        out = list(self.kept)
        self.kept.clear()
        return out
