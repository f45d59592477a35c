"""The model's life cycle after identification: periodic re-identification on a worker thread
(:class:`Refits`).

Every ``refit_s`` seconds the newest ``refit_window`` samples of the ring buffer are tested for
stillness (:func:`is_still`); a still window is identified on a worker thread and the new
models are swapped in at the start of a later block (``swap``: the filter state carries over,
so the output does not jump).  A provisional model is replaced from the first complete still
stretch the warm-up guard verifies (a verified refit; while the worker is busy its window
waits, the sample path never does); a saved state's model so replaced also takes the
stretch's mean as its bias (``rebias``).  A refit made for filters no longer in force (a
re-warm-up, a clock restart) never lands.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.identify import MIN_WINDOW
from gyrod.pipeline.records import ModelSource, Severity
from gyrod.pipeline.shared import SharedState
from gyrod.samples import AXES, DEG_PER_RAD, RAD_PER_DEG, axes_name
from gyrod.warmup import COLOUR_MAX, Stretch, means_consistent, window_colour_index

log = logging.getLogger("gyrod.pipeline")

#: GIL hand-off interval while a refit runs on the worker thread: bounds the stall the
#: refit can impose on sample processing (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0002
#: a verified still stretch's bias this far (deg/s) from the model's in force is a NOTICE
#: (the rest rate of ``ms-rate``: below it the filter's own bias tracking follows)
BIAS_MOVED_DPS = 0.05
#: ... and a warning from this far (deg/s): the output before it was off by that much
BIAS_MOVED_WARN_DPS = 0.2
#: what bias instability moves a segment mean by within a refit window (a few minutes)
REFIT_BIAS_ALLOWANCE_RAD_S = 0.05 * RAD_PER_DEG


def is_still(window_rad_s: npt.NDArray[np.float64], rate_hz: float, reference_std: float) -> bool:
    """Stillness test for a re-identification window (one axis, NaN = unusable).

    Still when at least 90 % of the samples are usable, the window's standard deviation
    is at most 1.5 x the warm-up's (``reference_std``), and no 1-second segment mean
    departs from the window mean by more than 6 standard errors of a segment mean plus
    0.05 deg/s (what bias instability moves in a few minutes): the warm-up guard's mean
    test, :func:`gyrod.warmup.means_consistent`; and the window is white noise between 0.05
    and 0.2 s (the guard's colour test, :func:`gyrod.warmup.window_colour_index` at most
    ``COLOUR_MAX``; not applied below 20 Hz).
    """
    ok = np.isfinite(window_rad_s)
    if ok.mean() < 0.9:
        return False
    colour = window_colour_index(window_rad_s, rate_hz)[0]
    if np.isfinite(colour) and colour > COLOUR_MAX:  # not white noise over 0.05-0.2 s: motion
        return False
    w = window_rad_s[ok]
    if np.std(w) > 1.5 * reference_std:
        return False
    seg = max(int(rate_hz), 1)
    n = (w.shape[0] // seg) * seg
    if n < 2 * seg:
        return True
    means = w[:n].reshape(-1, seg).mean(axis=1)
    return bool(means_consistent(means, float(w.mean()), reference_std, seg, REFIT_BIAS_ALLOWANCE_RAD_S).all())


@dataclass(frozen=True, slots=True)
class _Refit:
    """A finished re-identification: the methods it was made for, their new models, and the
    window (t_us, rate_rad_s) it came from."""

    methods: list[Any]
    models: list[Any]
    window: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]
    verified: bool = False  # from a guard-verified stretch: replaces a provisional model


class Refits:
    """Re-identification: the schedule, the worker thread, landing a finished refit in the
    filters it was made for, the verified refit of a provisional model, the rehearsal."""

    def __init__(self, shared: SharedState) -> None:
        self.s = shared
        self.rehearsed = False  # the refit rehearsal ran (once per pipeline)
        self._executor: ThreadPoolExecutor | None = None
        self.pending: Future[_Refit] | None = None
        self._pending_verified = False  # the running refit is from a verified stretch
        #: a verified stretch's window waiting for the busy worker (submitted by :meth:`poll`)
        self._waiting: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None = None
        self._saved_switch_interval = sys.getswitchinterval()

    def close(self) -> None:
        """Stop the worker thread (a running refit is waited for, a queued one cancelled) and
        restore the interpreter's GIL hand-off interval."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
            sys.setswitchinterval(self._saved_switch_interval)

    def start(self) -> None:
        """A refit fell due (the last good sample is at or past ``next_refit_us``): schedule
        the next, and identify the newest ``refit_window`` samples when every present axis is
        still there (:func:`is_still`) and the worker is free."""
        s = self.s
        assert s.last_t_us is not None
        s.schedule_refit(s.last_t_us)
        if self.pending is not None or self._waiting is not None:
            s.counters.refits_skipped_busy += 1
            return
        t, w = s.ring.latest(s.settings.refit_window)
        present = s.present_axes
        if min(int(np.isfinite(w[:, a]).sum()) for a in present) < MIN_WINDOW:
            return  # too few samples in the ring (refit_s shorter than MIN_WINDOW samples): wait
        if not all(is_still(w[:, a], s.rate_hz, float(s.reference_std[a])) for a in present):
            s.counters.refits_skipped_motion += 1
            return
        self._doubt_bias(t, w)
        self._submit(t, w)

    def _doubt_bias(self, t: npt.NDArray[np.int64], w: npt.NDArray[np.float64]) -> None:
        """A refit window that looks still (noise around a constant) but whose mean is off the
        bias in force: the output there is that constant rate.  It is either a constant turn
        or a bias that moved (temperature) faster than the method follows it (ms-rate tracks
        it at rest only; a drift over ``rest_rate_dps`` puts it in motion, where the bias is
        frozen).  Gyro data alone cannot tell them apart, so the refit changes nothing about
        it; a warning says so, with the axis and the rate (``bias_doubts``)."""
        s = self.s
        shifts = []
        for a, m in zip(s.present_axes, s.methods, strict=True):
            b = getattr(m, "bias_rad_s", None)
            if b is not None:
                shifts.append((a, (float(np.nanmean(w[:, a])) - float(b)) * DEG_PER_RAD))
        off = [(a, d) for a, d in shifts if abs(d) > BIAS_MOVED_DPS]
        if not off:
            return
        s.counters.bias_doubts += 1
        span = (int(t[-1]) - int(t[0])) / 1e6
        said = ", ".join(f"{AXES[a]} {d:+.3f}" for a, d in off)
        s.notice(Severity.WARNING, f"the last {span:.0f} s look still but are output as a constant rate "
                 f"({said} deg/s): a constant turn, or a bias that moved; gyro data alone cannot tell "
                 "them apart, so that output may be off by as much", int(t[-1]))

    def verified(self, stretch: Stretch) -> None:
        """Replace the provisional model by one identified on a guard-verified still
        stretch (on the worker thread when refits run there; at once otherwise)."""
        s = self.s
        t, w = s.ring.latest()
        sel = (t >= stretch.t0_us) & (t < stretch.t1_us)
        if min(int(np.isfinite(w[sel, a]).sum()) for a in s.present_axes) < MIN_WINDOW:
            return
        self._submit(t[sel], w[sel], verified=True)

    def _submit(self, t: npt.NDArray[np.int64], w: npt.NDArray[np.float64], verified: bool = False) -> None:
        if self.pending is not None:
            if verified:  # not lost to a busy worker, and never waited for on the sample path
                self._waiting = (t, w)
            else:
                self.s.counters.refits_skipped_busy += 1
            return
        windows = [np.ascontiguousarray(w[np.isfinite(w[:, a]), a]) for a in self.s.present_axes]
        methods = list(self.s.methods)

        def fit() -> _Refit:
            return _Refit(methods, [m.fit(x) for m, x in zip(methods, windows, strict=True)], (t, w), verified)

        if not self.s.settings.refit_in_thread:
            self._land(fit, verified)
            return
        self.pending = self._worker().submit(fit)
        self._pending_verified = verified

    def _worker(self) -> ThreadPoolExecutor:
        if self._executor is None:
            # process-wide: bounds the GIL hand-off while a refit runs; restored by close()
            self._saved_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gyrod-refit")
        return self._executor

    def rehearse(self) -> None:
        """Run one full-size identification now (on the worker thread, if refits run there),
        on synthetic data, and discard it: the thread, its allocator arena and the
        temporaries of a ``refit_window``-sample fit exist from the start, so the first real
        refit, minutes later, neither grows resident memory nor pays for creating the thread.
        Once per pipeline (after a warm-up or a saved-state load, whichever comes first)."""
        self.rehearsed = True
        methods = list(self.s.methods)
        n = self.s.settings.refit_window
        sigma = float(np.max(self.s.reference_std)) or 1e-3

        def rehearse() -> None:
            window = np.random.default_rng(0).normal(0.0, sigma, n)
            for m in methods:
                m.fit(window)

        if self.s.settings.refit_in_thread:
            self._worker().submit(rehearse)
        else:
            rehearse()

    def poll(self) -> None:
        """Land a finished refit; then hand a waiting verified window to the free worker."""
        if self.pending is not None and self.pending.done():
            self._land_pending()
        if self._waiting is not None and self.pending is None:
            t, w = self._waiting
            self._waiting = None
            self._submit(t, w, verified=True)

    def wait(self) -> None:
        """Block until the running refit, and a verified window waiting for it, have landed."""
        while self.pending is not None:
            self._land_pending()
            self.poll()

    def _land_pending(self) -> None:
        assert self.pending is not None
        future, verified = self.pending, self._pending_verified
        self.pending, self._pending_verified = None, False
        self._land(future.result, verified)

    def drop(self) -> None:
        """Forget the running refit and a waiting verified window (their filters or their
        clock are gone).  A verification lost that way is made again: the model in force
        stays provisional and the guard keeps watching."""
        if self._pending_verified or self._waiting is not None:
            self.s.provisional = True
        self.pending, self._pending_verified, self._waiting = None, False, None

    def _land(self, result: Callable[[], _Refit], verified: bool) -> None:
        """Swap in a finished refit, if it was made for the filters now in force.  A refit
        that raised is counted (``refits_failed``) and logged; the current model stays (and,
        for a verified stretch's, stays provisional: the guard verifies again)."""
        s = self.s
        try:
            refit = result()
        except (ValueError, FloatingPointError) as e:  # np.linalg.LinAlgError is a ValueError
            s.counters.refits_failed += 1
            log.warning("re-identification failed (%s); the current model stays in force", e)
            if verified:
                s.provisional = True
            return
        if refit.methods != s.methods:  # the filters were rebuilt meanwhile (re-warm-up)
            return
        for m, model in zip(s.filters(), refit.models, strict=True):
            m.swap(model)
        s.last_window = refit.window
        s.counters.refits += 1
        s.model_version += 1
        if refit.verified:
            t, w = refit.window
            was = s.model_source
            if was is ModelSource.SAVED:
                # a saved state's bias is another power-on's: it may have moved since, and would
                # be output as a turn for good; the verified stretch's mean is the bias now.  A
                # provisional model's bias was measured still in this run: it stays (the stretch
                # may hold a slow constant turn, which the guard cannot tell from still)
                self._rebias_from(t, w)
            s.model_source = ModelSource.FRESH
            s.counters.models_verified += 1
            span = (int(t[-1]) - int(t[0])) / 1e6 if len(t) else 0.0
            s.notice(Severity.INFO, f"model {'from the saved state ' if was is ModelSource.SAVED else ''}"
                     f"replaced by one identified on a verified {span:.1f} s still stretch",
                     int(t[-1]) if len(t) else None)

    def _rebias_from(self, t: npt.NDArray[np.int64], w: npt.NDArray[np.float64]) -> None:
        """Every method takes the verified still stretch's mean as its bias; a notice when it
        moved by more than ``BIAS_MOVED_DPS``, a warning from ``BIAS_MOVED_WARN_DPS``."""
        s = self.s
        present = s.present_axes
        moved = [m.rebias(float(np.nanmean(w[:, a]))) for a, m in zip(present, s.filters(), strict=True)]
        shift_dps = max(abs(c) for c in moved) * DEG_PER_RAD
        if shift_dps > BIAS_MOVED_DPS:
            shifts = " / ".join(f"{c * DEG_PER_RAD:+.3f}" for c in moved)
            s.notice(Severity.WARNING if shift_dps > BIAS_MOVED_WARN_DPS else Severity.NOTICE,
                     f"bias moved by {shifts} deg/s ({axes_name(present)}) since the saved state: "
                     "taken from the verified still stretch", int(t[-1]) if len(t) else None)
