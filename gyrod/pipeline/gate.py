"""The input gate: what every block passes before a stage sees it.

* Checks, each counted under its own name (:class:`~gyrod.pipeline.records.PipelineCounters`):
  NaN / inf and saturated axes (kept, the axis unusable: output as measured), time that does
  not advance past every earlier sample (``OUT_OF_ORDER``, dropped), repeated sequence
  numbers (``DUPLICATE``, from the decoder, dropped).
* Time resets: ``reset_after`` consecutive samples behind the last good time say the
  source's clock restarted; the pipeline re-anchors on the next sample (in warm-up the
  warm-up starts over; a model in force stays, its filters restart).
* The gap rule (:meth:`InputGate.missing`): samples missing before each sample, from the
  time steps for device-timed input (:func:`gyrod.timing.interval_gaps`: a step over 1.5
  nominal periods), from the count clock for arrival-timed input
  (:func:`gyrod.timing.arrival_gaps`); and the long-gap rule (:func:`long_gaps`): a gap
  spanning more than ``long_gap_s`` restarts the filters (or, in warm-up, ends a still
  stretch) instead of being bridged.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from gyrod.pipeline.lifecycle import Refits
from gyrod.pipeline.records import (
    COUNTED,
    DUPLICATE,
    NOT_FINITE,
    OUT_OF_ORDER,
    REJECT,
    SATURATED,
    PipelineState,
    Severity,
)
from gyrod.pipeline.shared import SharedState
from gyrod.samples import SampleBlock
from gyrod.timing import ClockState, TimingKind, arrival_gaps, interval_gaps

_INT64_MIN = int(np.iinfo(np.int64).min)


def long_gaps(span_us: npt.NDArray[np.int64], long_gap_s: float) -> npt.NDArray[np.intp]:
    """The long-gap rule: indices of the samples whose gap before them spans more than
    ``long_gap_s`` seconds (``span_us`` per sample, us).  Before a model the span is the time
    step (:meth:`InputGate.long_gaps_by_step`: no sample period is known yet); with one, the
    samples missing times the period (the active stage), which the count clock gives for
    arrival-timed input, where a time step says little."""
    return np.flatnonzero(span_us > long_gap_s * 1e6)


class InputGate:
    """The checks, counts, time-reset detection and gap rule of :mod:`gyrod.pipeline.gate`;
    its own state the run of out-of-order samples and the count clock after the block
    :meth:`missing` looked at."""

    def __init__(self, shared: SharedState, refits: Refits) -> None:
        self.s = shared
        self.refits = refits
        self._ooo_run = 0  # consecutive samples behind the last good time
        self._clock_next: ClockState | None = None  # the count clock after the block missing() looked at

    def admit(self, block: SampleBlock) -> tuple[SampleBlock, npt.NDArray[np.bool_], npt.NDArray[np.float64]] | None:
        """A non-empty block checked and counted: (the samples kept, per axis usable (n, 3),
        the rates with NaN where unusable); None when none is kept or the source's clock
        restarted (then the pipeline has re-anchored)."""
        n = len(block)
        flags = self._reject(block)
        self._count(flags)
        rejected = (flags & REJECT) != 0
        if rejected.any():
            ooo = (flags & OUT_OF_ORDER) != 0
            self._ooo_run = self._ooo_run + n if ooo.all() else int(n - 1 - np.flatnonzero(~ooo)[-1])
            if self._ooo_run >= self.s.settings.reset_after:
                self._time_reset()
                return None
            keep = ~rejected
            if not keep.any():
                return None
            b = SampleBlock(block.t_us[keep], block.rate_rad_s[keep], block.temp_c[keep], block.seq[keep],
                            flags[keep])
        else:
            self._ooo_run = 0
            b = block
        usable = np.isfinite(b.rate_rad_s)
        if (b.flags & SATURATED).any():
            usable = np.column_stack([b.usable(a) for a in range(3)])
        return b, usable, np.where(usable, b.rate_rad_s, np.nan)

    def took_clean(self, n: int) -> None:
        """n samples passed without a check to make (the compiled steady state took them):
        counted in; the out-of-order run ends."""
        self.s.counters.samples_in += n
        self._ooo_run = 0

    def _reject(self, block: SampleBlock) -> npt.NDArray[np.uint32]:
        """Flags with OUT_OF_ORDER set where time does not advance past every earlier sample."""
        t = block.t_us
        start = _INT64_MIN if self.s.last_t_us is None else self.s.last_t_us
        if t[0] > start and (t.shape[0] == 1 or bool((t[1:] > t[:-1]).all())):
            return block.flags  # the common case: strictly increasing
        flags = block.flags.copy()
        run_max = np.maximum.accumulate(np.concatenate([[start], t]))[:-1]
        flags[t <= run_max] |= OUT_OF_ORDER
        return flags

    def _count(self, flags: npt.NDArray[np.uint32]) -> None:
        c = self.s.counters
        c.samples_in += flags.shape[0]
        if not (flags & COUNTED).any():
            return
        c.not_finite += int(np.count_nonzero(flags & NOT_FINITE))
        c.saturated += int(np.count_nonzero(flags & SATURATED))
        c.out_of_order += int(np.count_nonzero(flags & OUT_OF_ORDER))
        c.duplicates += int(np.count_nonzero(flags & DUPLICATE))

    def _time_reset(self) -> None:
        """The source's clock restarted: re-anchor on the next sample.  The model stays in
        force (the filters restart); in warm-up the warm-up starts over."""
        s = self.s
        s.counters.time_resets += 1
        self._ooo_run = 0
        s.last_t_us = None
        s.clock = None
        s.ring.clear()
        s.guard.reset()
        if s.runtime_bias is not None:
            s.runtime_bias = s.runtime_bias.restarted()
        if s.state is PipelineState.WARMUP:
            s.warmup_start_us = None
            return
        self.refits.drop()  # their windows are on the old clock
        s.restart_filters()
        s.notice(Severity.NOTICE, "the input's clock restarted: re-anchored, model kept, filters restarted")

    # -- the gap rules ------------------------------------------------------------------------
    def missing(self, t_us: npt.NDArray[np.int64]) -> npt.NDArray[np.int64] | None:
        """Samples missing before each sample (0 = none) of a block after the last good
        sample; None when nothing is missing (the common case).  Device timing: from the time
        steps (:func:`gyrod.timing.interval_gaps`); arrival timing: from the count clock
        (:func:`gyrod.timing.arrival_gaps`), whose state after the block is kept until
        :meth:`took` says the block was taken."""
        s = self.s
        assert s.last_t_us is not None
        if s.timing is None or s.timing.kind is TimingKind.DEVICE:
            return interval_gaps(t_us, s.last_t_us, s.period_us)
        clock = s.clock if s.clock is not None else ClockState.anchor(s.last_t_us)
        missing, self._clock_next = arrival_gaps(t_us, clock, s.period_us, s.timing.hold_us)
        return missing

    def took(self) -> None:
        """The block :meth:`missing` looked at was taken: the count clock moves past it."""
        self.s.clock = self._clock_next

    def long_gaps_by_step(self, t_us: npt.NDArray[np.int64]) -> list[int]:
        """Before a model (no sample period known yet): the samples of a block that a long
        gap precedes, from the time steps (the first from the last good sample), then
        ``len(t_us)``: where a still stretch must end."""
        n = t_us.shape[0]
        if n <= 1 and self.s.last_t_us is None:
            return [n]
        prev = t_us[0] if self.s.last_t_us is None else self.s.last_t_us
        return [*long_gaps(np.diff(t_us, prepend=prev), self.s.settings.long_gap_s).tolist(), n]
