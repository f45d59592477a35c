"""The sample pipeline: validation, warm-up, per-axis filtering, gaps and re-identification.

Pure sensor-time logic: no I/O, no wall clock.  The daemon feeds it whatever blocks
arrived and hands the :class:`OutputBlock` to its sinks.

Life cycle (sensor time):

* **WARMUP**: the first ``warmup_s`` seconds are taken as still.  Samples go into the
  ring buffer only; nothing is output.  When the warm-up span is covered and every axis
  has at least ``MIN_WINDOW`` usable samples, each axis's method is built from the
  window (:func:`gyrod.estimators.methods.make_method`) and the state becomes ACTIVE.
* **ACTIVE**: every sample is filtered and output.  Every ``refit_s`` seconds the newest
  ``refit_window`` samples of the ring buffer are tested for stillness
  (:func:`is_still`); a still window is identified on a worker thread and the new model
  is swapped in at the start of a later block (``swap``: the filter state X, P carries
  over, so the output does not jump).

Input checks, each counted under its own name (:class:`PipelineCounters`), none reaching
the filter state or the identification: NaN / inf and saturated axes (predicted across),
time that does not advance (``OUT_OF_ORDER``, dropped), repeated sequence numbers
(``DUPLICATE``, from the decoder, dropped).  A time step over 1.5 nominal periods is a
gap: the method is told how many samples are missing (``skip``) instead of being fed
made-up ones; a gap longer than ``long_gap_s`` restarts the warm-up.  A source whose
time restarted (``reset_after`` consecutive samples behind the last good time) is
re-anchored and warmed up again.
"""

from __future__ import annotations

import enum
import logging
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.estimators.identify import MIN_WINDOW
from gyrod.estimators.methods import DEFAULT_METHOD, make_method
from gyrod.ring import RingBuffer
from gyrod.samples import REJECT_MASK, SATURATED_ANY, SampleBlock, SampleFlag

log = logging.getLogger("gyrod.pipeline")
_INT64_MIN = int(np.iinfo(np.int64).min)
_OUT_OF_ORDER = np.uint32(SampleFlag.OUT_OF_ORDER)
_DUPLICATE = np.uint32(SampleFlag.DUPLICATE)
_NOT_FINITE = np.uint32(SampleFlag.NOT_FINITE)
_SATURATED = np.uint32(SATURATED_ANY)
_REJECT = np.uint32(REJECT_MASK)
_COUNTED = np.uint32(_OUT_OF_ORDER | _DUPLICATE | _NOT_FINITE | _SATURATED)
_GAP_BEFORE = np.uint32(SampleFlag.GAP_BEFORE)
_DROPPED = np.uint32(SampleFlag.DROPPED)

#: GIL hand-off interval while a refit runs on the worker thread: bounds the stall the
#: refit can impose on sample processing (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0002


class PipelineState(enum.Enum):
    WARMUP = "warmup"
    ACTIVE = "active"


@dataclass(frozen=True, slots=True)
class PipelineSettings:
    """``method``: a name from :func:`gyrod.estimators.methods.method_names`; ``method_settings``
    go to its settings dataclass.  Times in seconds of sensor time."""

    method: str = DEFAULT_METHOD
    method_settings: dict[str, Any] = field(default_factory=dict)
    warmup_s: float = 60.0
    refit_s: float = 600.0
    refit_window: int = 65_536
    ring_capacity: int = 65_536
    long_gap_s: float = 5.0
    reset_after: int = 50
    refit_in_thread: bool = True


@dataclass(slots=True)
class PipelineCounters:
    """Every input defect the pipeline sees, by name (samples unless said otherwise)."""

    samples_in: int = 0
    samples_out: int = 0
    warmup_samples: int = 0
    not_finite: int = 0
    saturated: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    gaps: int = 0  # events
    samples_missing: int = 0
    time_resets: int = 0  # events
    rewarmups: int = 0  # events
    refits: int = 0  # events
    refits_skipped_motion: int = 0  # events
    refits_skipped_busy: int = 0  # events: the previous refit was still running (replay at max speed)
    refits_failed: int = 0  # events: identification raised; the model in force was kept

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, slots=True)
class _Refit:
    """A finished re-identification: the methods it was made for, their new models, and the
    window (t_us, rate_rad_s) it came from."""

    methods: list[Any]
    models: list[Any]
    window: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]


@dataclass(frozen=True, slots=True)
class OutputBlock:
    """Filtered samples (ACTIVE only), column-wise, length n.

    ``raw_rad_s`` / ``rate_rad_s`` (n, 3): input and compensated rates; ``flags`` the
    input flags plus ``DROPPED`` where any axis did not enter its filter; ``axes`` the
    per-axis method diagnostics (:class:`~gyrod.estimators.filtering.AxisOutput`)."""

    t_us: npt.NDArray[np.int64]
    seq: npt.NDArray[np.int64]
    raw_rad_s: npt.NDArray[np.float64]
    rate_rad_s: npt.NDArray[np.float64]
    temp_c: npt.NDArray[np.float64]
    flags: npt.NDArray[np.uint32]
    axes: tuple[AxisOutput, AxisOutput, AxisOutput]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    @staticmethod
    def concat(parts: list[OutputBlock]) -> OutputBlock:
        if len(parts) == 1:
            return parts[0]
        def cat(name: str) -> Any:
            return np.concatenate([getattr(p, name) for p in parts])

        axes = [AxisOutput.concat([p.axes[a] for p in parts]) for a in range(3)]
        return OutputBlock(cat("t_us"), cat("seq"), cat("raw_rad_s"), cat("rate_rad_s"), cat("temp_c"), cat("flags"),
                           (axes[0], axes[1], axes[2]))


def is_still(window_rad_s: npt.NDArray[np.float64], rate_hz: float, reference_std: float) -> bool:
    """Stillness test for a re-identification window (one axis, NaN = unusable).

    Still when at least 90 % of the samples are usable, the window's standard deviation
    is at most 1.5 x the warm-up's (``reference_std``), and no 1-second segment mean
    departs from the window mean by more than 6 standard errors of a segment mean plus
    0.05 deg/s (what bias instability moves in a few minutes).
    """
    ok = np.isfinite(window_rad_s)
    if ok.mean() < 0.9:
        return False
    w = window_rad_s[ok]
    if np.std(w) > 1.5 * reference_std:
        return False
    seg = max(int(rate_hz), 1)
    n = (w.shape[0] // seg) * seg
    if n < 2 * seg:
        return True
    means = w[:n].reshape(-1, seg).mean(axis=1)
    limit = 6.0 * reference_std / np.sqrt(seg) + np.deg2rad(0.05)
    return bool(np.max(np.abs(means - w.mean())) <= limit)


class Pipeline:
    """Feed :meth:`process` consecutive :class:`SampleBlock` s; see the module docstring."""

    def __init__(self, settings: PipelineSettings) -> None:
        self.settings = settings
        self.counters = PipelineCounters()
        self.ring = RingBuffer(settings.ring_capacity)
        self.state = PipelineState.WARMUP
        self.methods: list[Any] = []
        self.rate_hz = 0.0
        self.period_us = 0
        self.reference_std = np.zeros(3)
        self.last_t_us: int | None = None
        self.warmup_start_us: int | None = None
        self.next_refit_us = 0
        self.model_version = 0  # incremented whenever a (re)identification puts models in force
        #: (t_us, rate_rad_s (n, 3), NaN = unusable) of the window the models in force came from
        self.last_window: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None = None
        self._ooo_run = 0
        self._executor: ThreadPoolExecutor | None = None
        self._pending: Future[_Refit] | None = None
        self._saved_switch_interval = sys.getswitchinterval()

    # -- life cycle -------------------------------------------------------------------
    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
            sys.setswitchinterval(self._saved_switch_interval)

    @property
    def warmup_progress(self) -> float:
        """Fraction of the warm-up covered (1.0 once ACTIVE)."""
        if self.state is PipelineState.ACTIVE:
            return 1.0
        if self.warmup_start_us is None or self.last_t_us is None:
            return 0.0
        return min((self.last_t_us - self.warmup_start_us) / (self.settings.warmup_s * 1e6), 1.0)

    def _restart_warmup(self) -> None:
        self.state = PipelineState.WARMUP
        self.methods = []
        self._pending = None  # a refit of the old filters must not land in the new ones
        self.ring.clear()
        self.warmup_start_us = None
        self.counters.rewarmups += 1

    # -- input checks -------------------------------------------------------------------
    def _reject(self, block: SampleBlock) -> npt.NDArray[np.uint32]:
        """Flags with OUT_OF_ORDER set where time does not advance past every earlier sample."""
        t = block.t_us
        start = _INT64_MIN if self.last_t_us is None else self.last_t_us
        if t[0] > start and (t.shape[0] == 1 or bool((t[1:] > t[:-1]).all())):
            return block.flags  # the common case: strictly increasing
        flags = block.flags.copy()
        run_max = np.maximum.accumulate(np.concatenate([[start], t]))[:-1]
        flags[t <= run_max] |= _OUT_OF_ORDER
        return flags

    def _count_input(self, flags: npt.NDArray[np.uint32]) -> None:
        c = self.counters
        c.samples_in += flags.shape[0]
        if not (flags & _COUNTED).any():
            return
        c.not_finite += int(np.count_nonzero(flags & _NOT_FINITE))
        c.saturated += int(np.count_nonzero(flags & _SATURATED))
        c.out_of_order += int(np.count_nonzero(flags & _OUT_OF_ORDER))
        c.duplicates += int(np.count_nonzero(flags & _DUPLICATE))

    # -- main entry ---------------------------------------------------------------------
    def process(self, block: SampleBlock) -> OutputBlock | None:
        """Validate, buffer and filter one block; returns the filtered samples (None in
        warm-up or for an empty block)."""
        n = len(block)
        if n == 0:
            return None
        flags = self._reject(block)
        self._count_input(flags)
        rejected = (flags & _REJECT) != 0
        if rejected.any():
            ooo = (flags & _OUT_OF_ORDER) != 0
            self._ooo_run = self._ooo_run + n if ooo.all() else int(n - 1 - np.flatnonzero(~ooo)[-1])
            if self._ooo_run >= self.settings.reset_after:
                # the source's clock restarted: re-anchor on the newest sample, warm up again
                self.counters.time_resets += 1
                self._ooo_run = 0
                self.last_t_us = None
                self._restart_warmup()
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
        if (b.flags & _SATURATED).any():
            usable = np.column_stack([b.usable(a) for a in range(3)])
        clean = np.where(usable, b.rate_rad_s, np.nan)
        if self.state is PipelineState.WARMUP:
            return self._warmup(b, clean)
        return self._active(b, usable, clean)

    def _warmup(self, b: SampleBlock, clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        if self.warmup_start_us is None:
            self.warmup_start_us = int(b.t_us[0])
        end_us = self.warmup_start_us + int(self.settings.warmup_s * 1e6)
        cut = int(np.searchsorted(b.t_us, end_us, side="left"))
        self.ring.extend(b.t_us[:cut], clean[:cut])
        self.counters.warmup_samples += cut
        if cut:
            self.last_t_us = int(b.t_us[cut - 1])
        if cut == len(b) or not self._identify():
            if cut < len(b):  # not enough usable samples yet: keep warming up
                self.ring.extend(b.t_us[cut:], clean[cut:])
                self.counters.warmup_samples += len(b) - cut
                self.last_t_us = int(b.t_us[-1])
            return None
        rest = b.slice(cut, len(b))
        return self._active(rest, np.isfinite(clean[cut:]), clean[cut:])

    def _identify(self) -> bool:
        """Build every axis's method from the warm-up window; False when some axis has
        too few usable samples yet."""
        t, w = self.ring.latest()
        if len(t) < 2 or min(int(np.isfinite(w[:, a]).sum()) for a in range(3)) < MIN_WINDOW:
            return False
        dt = np.diff(t)
        self.period_us = int(np.median(dt[dt > 0]))
        self.rate_hz = 1e6 / self.period_us
        if len(t) >= self.ring.capacity:
            log.warning("warm-up of %.0f s at %.0f Hz needs %d samples but the ring buffer holds %d: the model "
                        "is identified from the last %.1f s (raise ring_capacity)", self.settings.warmup_s,
                        self.rate_hz, int(self.settings.warmup_s * self.rate_hz), self.ring.capacity,
                        (t[-1] - t[0]) / 1e6)
        self.last_window = (t, w)
        windows = [w[np.isfinite(w[:, a]), a] for a in range(3)]
        self.reference_std = np.array([np.std(x) for x in windows])
        self.methods = [make_method(self.settings.method, x, self.rate_hz, **self.settings.method_settings)
                        for x in windows]
        self.model_version += 1
        self.state = PipelineState.ACTIVE
        if self.counters.rewarmups == 0:
            self._rehearse_refit()
        assert self.last_t_us is not None
        self.next_refit_us = self.last_t_us + int(self.settings.refit_s * 1e6)
        return True

    def _gaps(self, t_us: npt.NDArray[np.int64]) -> npt.NDArray[np.int64] | None:
        """Samples missing before each sample (0 = none), from the time steps; None when
        nothing is missing (the common case)."""
        assert self.last_t_us is not None
        n = t_us.shape[0]
        if n <= 8:  # a few samples (one wake-up at 1 kHz): plain Python beats numpy here
            prev, limit2 = self.last_t_us, 3 * self.period_us
            for t in t_us.tolist():
                if 2 * (t - prev) > limit2:
                    break
                prev = t
            else:
                return None
        dt = np.empty(n, np.int64)
        dt[0] = t_us[0] - self.last_t_us
        dt[1:] = t_us[1:] - t_us[:-1]
        late = np.flatnonzero(dt * 2 > 3 * self.period_us)
        if not late.size:
            return None
        missing = np.zeros(dt.shape[0], np.int64)
        missing[late] = np.rint(dt[late] / self.period_us).astype(np.int64) - 1
        return missing

    def _active(self, b: SampleBlock, usable: npt.NDArray[np.bool_],
                clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        self._poll_refit()
        missing = self._gaps(b.t_us)
        flags = b.flags
        all_ok = bool(usable.all())
        if not all_ok:
            flags = flags.copy()
            flags[~usable.all(axis=1)] |= _DROPPED
        per_axis: list[list[AxisOutput]] = [[], [], []]
        if missing is None:
            for a, m in enumerate(self.methods):
                per_axis[a].append(m.process(b.rate_rad_s[:, a], usable[:, a]))
        else:
            long_gap = np.flatnonzero(missing * self.period_us > self.settings.long_gap_s * 1e6)
            if long_gap.size:
                return self._long_gap(b, usable, clean, missing, int(long_gap[0]))
            if flags is b.flags:
                flags = flags.copy()
            gap_at = np.flatnonzero(missing)
            flags[gap_at] |= _GAP_BEFORE
            self.counters.gaps += int(gap_at.size)
            self.counters.samples_missing += int(missing.sum())
            bounds = [0, *gap_at.tolist(), len(b)]
            for s0, s1 in zip(bounds[:-1], bounds[1:], strict=True):
                if s1 <= s0:
                    continue
                for a, m in enumerate(self.methods):
                    if missing[s0]:
                        m.skip(int(missing[s0]))
                    per_axis[a].append(m.process(b.rate_rad_s[s0:s1, a], usable[s0:s1, a]))
        axes = tuple(p[0] if len(p) == 1 else AxisOutput.concat(p) for p in per_axis)
        self.ring.extend(b.t_us, clean)
        self.last_t_us = int(b.t_us[-1])
        self.counters.samples_out += len(b)
        if self.last_t_us >= self.next_refit_us:
            self._start_refit()
        rate = np.empty((len(b), 3))
        for a, ax in enumerate(axes):
            rate[:, a] = ax.rate_rad_s
        return OutputBlock(b.t_us, b.seq, b.rate_rad_s, rate, b.temp_c, flags, (axes[0], axes[1], axes[2]))

    def _long_gap(self, b: SampleBlock, usable: npt.NDArray[np.bool_], clean: npt.NDArray[np.float64],
                  missing: npt.NDArray[np.int64], i: int) -> OutputBlock | None:
        """A gap longer than ``long_gap_s`` before sample i: filter what precedes it, then
        warm up again from sample i."""
        head = self._active(b.slice(0, i), usable[:i], clean[:i]) if i else None
        self.counters.gaps += 1
        self.counters.samples_missing += int(missing[i])
        self._restart_warmup()
        self.last_t_us = int(b.t_us[i]) - 1
        tail = self._warmup(b.slice(i, len(b)), clean[i:])
        parts = [o for o in (head, tail) if o is not None]
        return OutputBlock.concat(parts) if parts else None

    # -- re-identification ----------------------------------------------------------------
    def _start_refit(self) -> None:
        assert self.last_t_us is not None
        self.next_refit_us = self.last_t_us + int(self.settings.refit_s * 1e6)
        if self._pending is not None:
            self.counters.refits_skipped_busy += 1
            return
        t, w = self.ring.latest(self.settings.refit_window)
        if not all(is_still(w[:, a], self.rate_hz, float(self.reference_std[a])) for a in range(3)):
            self.counters.refits_skipped_motion += 1
            return
        windows = [np.ascontiguousarray(w[np.isfinite(w[:, a]), a]) for a in range(3)]
        methods = list(self.methods)

        def fit() -> _Refit:
            return _Refit(methods, [m.fit(x) for m, x in zip(methods, windows, strict=True)], (t, w))

        if not self.settings.refit_in_thread:
            self._land(fit)
            return
        self._pending = self._worker().submit(fit)

    def _worker(self) -> ThreadPoolExecutor:
        if self._executor is None:
            # process-wide: bounds the GIL hand-off while a refit runs; restored by close()
            self._saved_switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="gyrod-refit")
        return self._executor

    def _rehearse_refit(self) -> None:
        """Run one full-size identification now (on the worker thread, if refits run there),
        on synthetic data, and discard it: the thread, its allocator arena and the
        temporaries of a ``refit_window``-sample fit exist from the start, so the first real
        refit, minutes later, neither grows resident memory nor pays for creating the thread."""
        methods = list(self.methods)
        n = self.settings.refit_window
        sigma = float(np.max(self.reference_std)) or 1e-3

        def rehearse() -> None:
            window = np.random.default_rng(0).normal(0.0, sigma, n)
            for m in methods:
                m.fit(window)

        if self.settings.refit_in_thread:
            self._worker().submit(rehearse)
        else:
            rehearse()

    def _poll_refit(self) -> None:
        if self._pending is not None and self._pending.done():
            self._land(self._pending.result)

    def _land(self, result: Callable[[], _Refit]) -> None:
        """Swap in a finished refit, if it was made for the filters now in force.  A refit
        that raised is counted (``refits_failed``) and logged; the current model stays."""
        self._pending = None
        try:
            refit = result()
        except (ValueError, FloatingPointError, np.linalg.LinAlgError) as e:
            self.counters.refits_failed += 1
            log.warning("re-identification failed (%s); the current model stays in force", e)
            return
        if refit.methods != self.methods:  # the filters were rebuilt meanwhile (re-warm-up)
            return
        for m, model in zip(self.methods, refit.models, strict=True):
            m.swap(model)
        self.last_window = refit.window
        self.counters.refits += 1
        self.model_version += 1

    def wait_refit(self) -> None:
        """Block until a pending refit has landed (tests and end of replay)."""
        if self._pending is not None:
            self._land(self._pending.result)
