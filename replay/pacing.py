"""Replay pacing: hand recorded blocks to the daemon at the recorded pace (or faster).

Pure apart from the injected ``clock`` and ``sleep`` (wall clock only lives here): tests
drive it with a simulated clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator

import numpy as np

from gyrod.samples import SampleBlock

#: longest stretch of sensor time one paced block may span
MAX_PACED_SPAN_US = 10_000


def split_by_span(block: SampleBlock, max_span_us: int = MAX_PACED_SPAN_US) -> Iterator[SampleBlock]:
    """Cut ``block`` into consecutive pieces whose first-to-last sample time span is at
    most ``max_span_us`` (a piece always holds at least one sample)."""
    n = len(block)
    start = 0
    t = block.t_us
    while start < n:
        stop = int(np.searchsorted(t[start:], t[start] + max_span_us, side="right")) + start
        stop = max(stop, start + 1)  # times not sorted: still progress
        yield block.slice(start, stop)
        start = stop


def paced(
    blocks: Iterable[SampleBlock] | Callable[[], Iterable[SampleBlock]],
    speed: float | None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    loop: bool = False,
    max_span_us: int = MAX_PACED_SPAN_US,
) -> Iterator[SampleBlock]:
    """Yield ``blocks`` at the recorded pace times ``speed`` (``None``: as fast as the
    consumer takes them, blocks unchanged).

    Paced, a block is split so that none spans more than ``max_span_us`` of sensor time, and
    each piece is yielded once ``clock()`` has reached the wall time of its *last* sample
    (``start + (t_last - t_first_of_log) / speed``), as a live driver would deliver it.

    ``loop``: play the log again and again; ``blocks`` must then be a callable returning a
    fresh iterable per pass (or a re-iterable such as a list).  Time continues monotonically:
    each pass is offset so its first sample comes one median interval after the previous
    pass's last sample.
    """
    if speed is not None and not speed > 0:
        raise ValueError("speed must be positive or None")

    def one_pass() -> Iterable[SampleBlock]:
        return blocks() if callable(blocks) else blocks

    offset_us = 0
    t0_log: int | None = None
    wall0 = 0.0
    while True:
        first_t: int | None = None
        last_t: int | None = None
        step_us = 0
        emitted = False
        for block in one_pass():
            if len(block) == 0:
                continue
            if offset_us:
                block = SampleBlock(block.t_us + offset_us, block.rate_rad_s, block.temp_c,
                                    block.seq, block.flags)
            if first_t is None:
                first_t = int(block.t_us[0])
            if step_us == 0 and len(block) >= 2:
                d = np.diff(block.t_us)
                d = d[d > 0]
                step_us = int(np.median(d)) if d.size else 0
            last_t = int(block.t_us.max()) if last_t is None else max(last_t, int(block.t_us.max()))
            if speed is None:
                emitted = True
                yield block
                continue
            for piece in split_by_span(block, max_span_us):
                t_last = int(piece.t_us[-1])
                if t0_log is None:
                    t0_log, wall0 = int(piece.t_us[0]), clock()
                due = wall0 + (t_last - t0_log) / 1e6 / speed
                now = clock()
                if due > now:
                    sleep(due - now)
                emitted = True
                yield piece
        if not loop or not emitted or first_t is None or last_t is None:
            return
        offset_us += last_t - first_t + max(step_us, 1)
