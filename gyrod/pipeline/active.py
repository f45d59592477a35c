"""The active stage: every sample filtered once a model is in force.

A gap (:meth:`gyrod.pipeline.gate.InputGate.missing`) is told to each method (``skip``: how
many samples are missing) instead of being fed made-up ones, the sample after it flagged
``GAP_BEFORE``; a long gap (:func:`gyrod.pipeline.gate.long_gaps`) keeps the model in force
and restarts the filters.  While the model is provisional the warm-up guard keeps watching and
a verified still stretch refits it there, at that sample.  The output carries ``STILL_X/Y/Z``,
``SAVED_MODEL`` and ``VIBRATION`` (:meth:`ActiveStage.output_flags`).

The steady state (``ms-rate`` on every present axis, the model verified, device timing) runs
compiled instead, with the same output, counters and state: :mod:`gyrod.pipeline.steady`.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.pipeline.gate import InputGate, long_gaps
from gyrod.pipeline.lifecycle import Refits
from gyrod.pipeline.records import (
    DROPPED,
    GAP_BEFORE,
    SAVED_MODEL,
    STILL,
    VIBRATION,
    ModelSource,
    OutputBlock,
    joined,
    measured_where_unusable,
)
from gyrod.pipeline.saved_state import SavedStates
from gyrod.pipeline.shared import SharedState
from gyrod.samples import SampleBlock

log = logging.getLogger("gyrod.pipeline")

#: the warm-up stage, for a block once the model was dropped (a saved state's rate did not match)
ToWarmup = Callable[[SampleBlock, npt.NDArray[np.float64]], OutputBlock | None]
AxesOut = tuple[AxisOutput | None, AxisOutput | None, AxisOutput | None]


class ActiveStage:
    """Filtering with the model in force (see the module docstring); ``to_warmup`` takes a
    block once a saved state's rate check dropped the model."""

    def __init__(self, shared: SharedState, gate: InputGate, refits: Refits, saved: SavedStates,
                 to_warmup: ToWarmup) -> None:
        self.s = shared
        self.gate = gate
        self.refits = refits
        self.saved = saved
        self.to_warmup = to_warmup

    def run(self, b: SampleBlock, usable: npt.NDArray[np.bool_], clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        """A checked block (``usable`` per axis (n, 3), ``clean`` its rates NaN where unusable)
        filtered, on the Python path."""
        s = self.s
        if not s.rate_checked and not self.saved.check_rate(b.t_us):
            return self.to_warmup(b, clean)
        if s.last_t_us is None:  # first sample from a saved state, or after a clock restart
            s.last_t_us = int(b.t_us[0]) - s.period_us
            # the refit schedule starts here too (a saved state has none; an old clock's is void)
            s.schedule_refit(int(b.t_us[0]))
        if s.provisional:
            ev = s.guard.scan(b.t_us, clean, allow_short=False)
            if ev is not None:  # a verified still stretch is complete at sample j: refit from it there
                j = ev[0]
                s.provisional = False  # one verification; from then on the periodic refits
                head = self.run(b.slice(0, j), usable[:j], clean[:j]) if j else None
                self.refits.verified(ev[1])
                tail = self.run(b.slice(j, len(b)), usable[j:], clean[j:]) if j < len(b) else None
                return joined([head, tail])
        self.refits.poll()
        missing = self.gate.missing(b.t_us)
        if missing is not None:
            long_gap = long_gaps(missing * s.period_us, s.settings.long_gap_s)
            if long_gap.size:
                return self._long_gap(b, usable, clean, missing, int(long_gap[0]))
        return self._filter(b, usable, clean, missing)

    def _filter(self, b: SampleBlock, usable: npt.NDArray[np.bool_], clean: npt.NDArray[np.float64],
                missing: npt.NDArray[np.int64] | None) -> OutputBlock:
        """The block through every present axis's method, a method told of each gap before
        the samples after it (``missing``, none long); then the ring buffer, the counters, the
        refit schedule, the output."""
        s = self.s
        flags = b.flags
        present = s.present
        all_ok = bool(usable.all()) if s.full else bool(s.all_usable(usable).all())
        if not all_ok:
            flags = flags.copy()
            flags[~s.all_usable(usable)] |= DROPPED
        filters = s.filters()
        per_axis: list[list[AxisOutput]]
        if missing is None:
            per_axis = [[m.process(b.rate_rad_s[:, a], usable[:, a])] for a, m in zip(present, filters, strict=True)]
        else:
            per_axis = [[] for _ in present]
            if flags is b.flags:
                flags = flags.copy()
            gap_at = np.flatnonzero(missing)
            flags[gap_at] |= GAP_BEFORE
            s.counters.gaps += int(gap_at.size)
            s.counters.samples_missing += int(missing.sum())
            bounds = [0, *gap_at.tolist(), len(b)]
            for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True):
                if s1 <= s0:
                    continue
                for k, (a, m) in enumerate(zip(present, filters, strict=True)):
                    if missing[s0]:
                        m.skip(int(missing[s0]))
                    per_axis[k].append(m.process(b.rate_rad_s[s0:s1, a], usable[s0:s1, a]))
        axes = tuple(p[0] if len(p) == 1 else AxisOutput.concat(p) for p in per_axis)  # present axes only
        s.ring.extend(b.t_us, clean)
        s.last_t_us = int(b.t_us[-1])
        self.gate.took()
        s.counters.samples_out += len(b)
        if s.model_source is ModelSource.SAVED:
            s.counters.saved_model_out += len(b)
        if s.last_t_us >= s.next_refit_us:
            self.refits.start()
        rate, by_axis = self._by_axis(len(b), axes)
        if not all_ok:
            measured_where_unusable(rate, b.rate_rad_s, b.flags, usable, present)
        flags = self.output_flags(flags, b.flags, axes, None if all_ok else usable)
        return OutputBlock(b.t_us, b.seq, b.rate_rad_s, rate, b.temp_c, flags, by_axis)

    def _by_axis(self, n: int, axes: tuple[AxisOutput, ...]) -> tuple[npt.NDArray[np.float64], AxesOut]:
        """The present axes' outputs as the output's rates (n, 3) and diagnostics x, y, z:
        NaN and no diagnostics for an absent axis."""
        if self.s.full:
            rate = np.empty((n, 3))
            for a, ax in enumerate(axes):
                rate[:, a] = ax.rate_rad_s
            return rate, (axes[0], axes[1], axes[2])
        rate = np.full((n, 3), np.nan)
        got: list[AxisOutput | None] = [None, None, None]
        for a, ax in zip(self.s.present, axes, strict=True):
            rate[:, a] = ax.rate_rad_s
            got[a] = ax
        return rate, (got[0], got[1], got[2])

    def output_flags(self, flags: npt.NDArray[np.uint32], input_flags: npt.NDArray[np.uint32],
                     axes: tuple[AxisOutput, ...], usable: npt.NDArray[np.bool_] | None = None
                     ) -> npt.NDArray[np.uint32]:
        """Add what the output is: STILL_X/Y/Z, SAVED_MODEL, VIBRATION (``axes``: the present
        axes' outputs, in the order of the present axes; nothing to do, and nothing allocated,
        for methods with neither a rest decision nor line tracking)."""
        s = self.s
        saved = s.model_source is ModelSource.SAVED
        if not (s.rest_axes or s.vib_axes or saved):
            return flags
        extra = np.full(flags.shape[0], SAVED_MODEL if saved else np.uint32(0), np.uint32)
        for k, a in s.rest_axes:
            still = ~axes[k].moving if usable is None else ~axes[k].moving & usable[:, a]  # not filtered: no decision
            extra |= np.where(still, STILL[a], np.uint32(0))
        for k in s.vib_axes:
            vib = axes[k].vib_hz_array > 0
            if vib.any():
                extra[vib] |= VIBRATION
        if not extra.any():
            return flags
        return (flags if flags is not input_flags else flags.copy()) | extra

    def _long_gap(self, b: SampleBlock, usable: npt.NDArray[np.bool_], clean: npt.NDArray[np.float64],
                  missing: npt.NDArray[np.int64], i: int) -> OutputBlock | None:
        """A gap longer than ``long_gap_s`` before sample i: filter what precedes it, then
        restart the filters (the model stays in force) and filter from sample i on, that
        sample flagged GAP_BEFORE."""
        s = self.s
        head = self.run(b.slice(0, i), usable[:i], clean[:i]) if i else None
        s.counters.gaps += 1
        s.counters.samples_missing += int(missing[i])
        s.counters.restarts_after_gap += 1
        s.restart_filters()
        s.guard.reset()
        gap_s = (int(b.t_us[i]) - (s.last_t_us if s.last_t_us is not None else int(b.t_us[i]))) / 1e6
        log.info("a %.1f s gap in the input: the model stays in force, the filters restart", gap_s)
        s.last_t_us = int(b.t_us[i]) - s.period_us
        s.clock = None  # the count clock re-anchors on sample i
        fl = b.flags[i:].copy()
        fl[0] |= GAP_BEFORE
        rest = SampleBlock(b.t_us[i:], b.rate_rad_s[i:], b.temp_c[i:], b.seq[i:], fl)
        return joined([head, self.run(rest, usable[i:], clean[i:])])
