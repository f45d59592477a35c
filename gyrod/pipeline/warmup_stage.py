"""The warm-up stage: everything before a model is in force.

Samples go into the ring buffer and through the warm-up guard
(:class:`gyrod.warmup.WarmupGuard`), which tests every segment for stillness; every sample is
output *unmodelled* (:meth:`WarmupStage.unmodelled`).  At the sample where the guard verifies
a still stretch (``warmup_s``, or from ``warmup_min_s`` when motion or a long gap ends it) each
present axis's method is built from it (:meth:`WarmupStage.identify`), the state becomes ACTIVE
and the rest of the block goes to the active stage.  A warm-up that cannot complete says why
once and goes on outputting unmodelled samples.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.estimators.identify import MIN_WINDOW
from gyrod.estimators.methods import DEFAULT_METHOD, make_method
from gyrod.estimators.runtime_bias import RuntimeBiasState
from gyrod.estimators.runtime_bias import update as runtime_bias_update
from gyrod.pipeline.gate import InputGate
from gyrod.pipeline.lifecycle import Refits
from gyrod.pipeline.records import (
    DROPPED,
    RUNTIME_BIAS,
    SAVED_BIAS,
    UNMODELLED,
    ModelSource,
    OutputBlock,
    PipelineSettings,
    PipelineState,
    Severity,
    joined,
    measured_where_unusable,
)
from gyrod.pipeline.shared import SharedState
from gyrod.samples import DEG_PER_RAD, SampleBlock
from gyrod.timing import Timing, estimate_timing
from gyrod.warmup import Stretch, Verdict, WarmupGuard, sensor_profile

log = logging.getLogger("gyrod.pipeline")
#: a live warm-up that has not completed after this many warmup_s says why
STALL_WARMUPS = 3.0

#: the active stage, for the rest of a block once a model is in force: (block, usable, clean)
ToActive = Callable[[SampleBlock, npt.NDArray[np.bool_], npt.NDArray[np.float64]], OutputBlock | None]


def shortest_stretch_s(settings: PipelineSettings) -> float:
    """The shortest still stretch motion may end and still be identified on, s
    (``warmup_min_s``, at most ``warmup_s``)."""
    return min(settings.warmup_min_s, settings.warmup_s)


def new_guard(settings: PipelineSettings, axes: tuple[int, ...]) -> WarmupGuard:
    """The warm-up guard of these settings (sensor, ``warmup_s``), watching ``axes``."""
    return WarmupGuard(sensor_profile(settings.sensor), settings.warmup_s, shortest_stretch_s(settings), MIN_WINDOW,
                       axes)


class WarmupStage:
    """The guard scan, the unmodelled output and the identification (see the module
    docstring); ``to_active`` filters the rest of a block once a model is in force."""

    def __init__(self, shared: SharedState, gate: InputGate, refits: Refits, to_active: ToActive) -> None:
        self.s = shared
        self.gate = gate
        self.refits = refits
        self.to_active = to_active
        #: the shortest still stretch motion may end and still be identified on, s
        self.min_s = shortest_stretch_s(shared.settings)
        #: why the warm-up cannot complete (None while it can, or once it has)
        self.reason: str | None = None
        self._said_motion = False
        self._said_identify_error = False

    def run(self, b: SampleBlock, clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        """A checked block (``clean``: its rates, NaN where unusable) in warm-up: unmodelled
        output up to the sample a model is identified at, filtered from there."""
        s = self.s
        if s.warmup_start_us is None:
            s.warmup_start_us = int(b.t_us[0])
        t = b.t_us
        n = len(b)
        stops = self.gate.long_gaps_by_step(t)  # long gaps end a still stretch: scan up to each one separately
        pos = 0
        parts: list[OutputBlock | None] = []
        for stop in stops:
            while pos < stop:
                motion0, discarded0 = s.guard.motion_events, s.guard.stretches_discarded
                ev = s.guard.scan(t[pos:stop], clean[pos:stop])
                end = stop if ev is None else pos + ev[0]
                self._warm(b, clean, pos, end)
                if end > pos:
                    parts.append(self.unmodelled(b, clean, pos, end))
                self._note_motion(motion0, discarded0)
                pos = end
                if ev is not None and self.identify(ev[1]):
                    return joined([*parts, self._active_rest(b, clean, end)])
            if stop < n:  # a long gap before sample `stop`
                s.counters.gaps += 1
                stretch = s.guard.interrupt()
                if stretch is not None and self.identify(stretch):
                    return joined([*parts, self._active_rest(b, clean, stop)])
        if (s.state is PipelineState.WARMUP and s.last_t_us is not None
                and s.last_t_us - s.warmup_start_us >= STALL_WARMUPS * s.settings.warmup_s * 1e6):
            self.cannot_complete(ended=False)
        return joined(parts)

    def _active_rest(self, b: SampleBlock, clean: npt.NDArray[np.float64], i: int) -> OutputBlock | None:
        if i >= len(b):
            return None
        return self.to_active(b.slice(i, len(b)), np.isfinite(clean[i:]), clean[i:])

    def unmodelled(self, b: SampleBlock, clean: npt.NDArray[np.float64], i0: int, i1: int) -> OutputBlock:
        """Samples i0..i1-1 of a warm-up block as output: measured minus the run-time bias
        estimate (:mod:`gyrod.estimators.runtime_bias`, which they also teach), flagged
        ``UNMODELLED`` and, as the bias removed came from this run's stillness or a saved state,
        ``RUNTIME_BIAS`` or ``SAVED_BIAS``; an unusable axis as
        :func:`~gyrod.pipeline.records.measured_where_unusable` says, ``DROPPED`` where a
        present axis is unusable."""
        s = self.s
        present = s.present
        cols = list(present)
        t = b.t_us[i0:i1]
        n = t.shape[0]
        raw = b.rate_rad_s[i0:i1]
        usable = np.isfinite(clean[i0:i1])
        rb = s.runtime_bias
        if rb is None:
            init = s.saved_bias_rad_s if s.saved_bias_rad_s is not None else np.zeros(len(cols))
            rb = RuntimeBiasState.start(init)
        learned0 = rb.learned
        est, s.runtime_bias = runtime_bias_update(s.settings.runtime_bias, rb, t, raw[:, cols], usable[:, cols])
        rate = np.full((n, 3), np.nan)
        rate[:, cols] = est.rate_rad_s
        flags = b.flags[i0:i1] | UNMODELLED
        taught = learned0 + np.cumsum(est.learning) - est.learning > 0  # the bias before the sample was learned
        flags[taught] |= RUNTIME_BIAS
        if s.saved_bias_rad_s is not None:
            flags[~taught] |= SAVED_BIAS
        all_ok = s.all_usable(usable)
        if not all_ok.all():
            flags[~all_ok] |= DROPPED
            measured_where_unusable(rate, raw, b.flags[i0:i1], usable, present)
        nan, ones, still = np.full(n, np.nan), np.ones(n), np.zeros(n, np.bool_)
        got: list[AxisOutput | None] = [None, None, None]
        for k, a in enumerate(present):
            got[a] = AxisOutput(rate[:, a], est.bias_rad_s[:, k], ones, nan, nan, still)
        s.counters.samples_out += n
        s.counters.unmodelled_out += n
        return OutputBlock(t, b.seq[i0:i1], raw, rate, b.temp_c[i0:i1], flags, (got[0], got[1], got[2]))

    def _warm(self, b: SampleBlock, clean: npt.NDArray[np.float64], i0: int, i1: int) -> None:
        """Samples i0..i1-1 of the block into the ring buffer as warm-up samples."""
        if i1 <= i0:
            return
        s = self.s
        s.ring.extend(b.t_us[i0:i1], clean[i0:i1])
        s.counters.warmup_samples += i1 - i0
        s.last_t_us = int(b.t_us[i1 - 1])

    def _note_motion(self, motion0: int, discarded0: int) -> None:
        s = self.s
        g = s.guard
        moved = g.motion_events - motion0
        if not moved:
            return
        s.counters.warmup_motion += moved
        s.counters.warmup_stretches_discarded += g.stretches_discarded - discarded0
        if not self._said_motion:
            self._said_motion = True
            t = g.first_motion_t_us if g.first_motion_t_us is not None else 0
            rel = (t - (s.warmup_start_us if s.warmup_start_us is not None else t)) / 1e6
            s.notice(Severity.NOTICE, f"motion during warm-up at {rel:.1f} s: not taken as noise; the model "
                     f"needs a still stretch of {s.settings.warmup_s:g} s, or of "
                     f"{self.min_s:g} s that motion ends", t)

    def identify(self, stretch: Stretch) -> bool:
        """Build every axis's method from the samples of a verified still stretch and put
        them in force (ACTIVE; provisional unless the stretch covered ``warmup_s``); False
        (the warm-up goes on) when some axis has too few usable samples or the method
        cannot be built from them (logged once)."""
        s = self.s
        st = s.settings
        built = self._build(stretch)
        if built is None:
            return False
        t, w, timing, windows, methods = built
        present = s.present_axes
        s.set_timing(timing, 1e6 / timing.period_us, timing.period_us)
        s.last_window = (t, w)
        s.last_stretch = stretch
        s.reference_std = np.zeros(3)  # 0 for an absent axis
        s.reference_std[list(present)] = [np.std(x) for x in windows]
        s.set_methods(methods)
        s.model_version += 1
        s.state = PipelineState.ACTIVE
        s.model_source = ModelSource.FRESH
        s.provisional = stretch.verdict is not Verdict.COMPLETE
        self.reason = None
        s.guard.reset()
        if s.provisional:
            s.counters.warmup_short += 1
            s.notice(Severity.NOTICE, f"identified on the {stretch.duration_s:.1f} s still stretch before "
                     f"{stretch.verdict.value} (of {st.warmup_s:g} s wanted): filtering; the next "
                     "verified still stretch refines the model", stretch.t1_us)
        else:
            log.info("identified on the %.1f s still stretch at %.4g Hz: filtering", stretch.duration_s, s.rate_hz)
        if not self.refits.rehearsed:
            self.refits.rehearse()
        assert s.last_t_us is not None
        s.schedule_refit(s.last_t_us)
        return True

    def _build(self, stretch: Stretch) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64], Timing,
                                                list[npt.NDArray[np.float64]], list[Any]] | None:
        """The stretch's samples in the ring buffer (t_us, rate_rad_s (n, 3)), their timing, each
        present axis's usable samples and the methods built from them; None when some axis has
        too few usable samples or a method cannot be built (a notice, once)."""
        s = self.s
        st = s.settings
        t, w = s.ring.latest()
        sel = (t >= stretch.t0_us) & (t < stretch.t1_us)
        if len(t) >= s.ring.capacity and t[0] > stretch.t0_us:
            log.warning("the still stretch of %.0f s needs more samples than the ring buffer holds (%d): the model "
                        "is identified from the last %.1f s (raise ring_capacity)", stretch.duration_s,
                        s.ring.capacity, (t[-1] - t[0]) / 1e6)
        t, w = t[sel], w[sel]
        present = s.present_axes
        if len(t) < 2 or min(int(np.isfinite(w[:, a]).sum()) for a in present) < MIN_WINDOW:
            return None
        timing = estimate_timing(t)  # device timing: the median interval, as always
        rate_hz = 1e6 / timing.period_us
        windows = [w[np.isfinite(w[:, a]), a] for a in present]
        extra = dict(st.method_settings)
        if st.method == DEFAULT_METHOD:
            # eq. 8d: no noise model above what a still sensor of this profile can show, so a
            # model whose window held wobble cannot call that wobble rest
            bound_dps = sensor_profile(st.sensor).noise_bound_rad_s(rate_hz) * DEG_PER_RAD
            extra.setdefault("still_noise_max_dps", bound_dps)
        try:
            methods = [make_method(st.method, x, rate_hz, **extra) for x in windows]
        except (ValueError, FloatingPointError) as e:  # np.linalg.LinAlgError is a ValueError
            if not self._said_identify_error:
                self._said_identify_error = True
                s.notice(Severity.WARNING, f"cannot build {st.method} at {rate_hz:.4g} Hz: {e}")
            return None
        return t, w, timing, windows, methods

    def cannot_complete(self, ended: bool) -> None:
        """Say once why the warm-up cannot complete (``ended``: the input ended)."""
        if self.reason is not None:
            return
        s = self.s
        g = s.guard
        warmup_s = s.settings.warmup_s
        need = f"{warmup_s:g} s"
        seen = 0.0 if g.first_t_us is None or g.last_t_us is None else (g.last_t_us - g.first_t_us) / 1e6
        n = s.counters.warmup_samples
        if n < MIN_WINDOW or seen < warmup_s:
            why = (f"too few samples: {n} in {seen:.1f} s of input, a still stretch of {need} with at least "
                   f"{MIN_WINDOW} samples per axis is needed")
        else:
            why = (f"never still for {need}: the longest still stretch was {g.longest_s:.1f} s with "
                   f"{g.longest_samples} samples ({g.motion_events} moving segments; a stretch that motion "
                   f"ends is used from {self.min_s:g} s with {MIN_WINDOW} samples per axis)")
        self.reason = (f"warm-up did not complete{' (input ended)' if ended else ''}: {why}; output goes on "
                       "unmodelled (measured minus the best bias known)")
        s.notice(Severity.WARNING, self.reason, g.last_t_us)

    @property
    def progress(self) -> float:
        """Fraction of the warm-up covered by the current still stretch (1.0 once ACTIVE)."""
        if self.s.state is PipelineState.ACTIVE:
            return 1.0
        return min(self.s.guard.stretch_s() / self.s.settings.warmup_s, 1.0)
