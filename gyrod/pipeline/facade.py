"""The pipeline's facade and stages (see the package docstring)."""

from __future__ import annotations

import logging
import sys
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.estimators.identify import MIN_WINDOW
from gyrod.estimators.methods import DEFAULT_METHOD, make_method, method_from_state
from gyrod.estimators.runtime_bias import RuntimeBiasState
from gyrod.estimators.runtime_bias import update as runtime_bias_update
from gyrod.pipeline.records import COUNTED as _COUNTED
from gyrod.pipeline.records import DROPPED as _DROPPED
from gyrod.pipeline.records import DUPLICATE as _DUPLICATE
from gyrod.pipeline.records import GAP_BEFORE as _GAP_BEFORE
from gyrod.pipeline.records import NOT_FINITE as _NOT_FINITE
from gyrod.pipeline.records import OUT_OF_ORDER as _OUT_OF_ORDER
from gyrod.pipeline.records import REJECT as _REJECT
from gyrod.pipeline.records import RUNTIME_BIAS as _RUNTIME_BIAS
from gyrod.pipeline.records import SATURATED as _SATURATED
from gyrod.pipeline.records import SATURATED_AXIS as _SATURATED_AXIS
from gyrod.pipeline.records import SAVED_BIAS as _SAVED_BIAS
from gyrod.pipeline.records import SAVED_MODEL as _SAVED_MODEL
from gyrod.pipeline.records import STILL as _STILL
from gyrod.pipeline.records import UNMODELLED as _UNMODELLED
from gyrod.pipeline.records import VIBRATION as _VIBRATION
from gyrod.pipeline.records import (
    BiasSource,
    ModelSource,
    Notice,
    OutputBlock,
    OutputMode,
    PipelineCounters,
    PipelineSettings,
    PipelineState,
    Severity,
)
from gyrod.ring import RingBuffer
from gyrod.samples import (
    ALL_AXES,
    AXES,
    DEG_PER_RAD,
    RAD_PER_DEG,
    SampleBlock,
    axes_name,
    check_axes,
)
from gyrod.timing import (
    HOLD_MIN_US,
    ClockState,
    Timing,
    TimingKind,
    arrival_gaps,
    estimate_timing,
    interval_gaps,
    within_rate,
)
from gyrod.warmup import (
    COLOUR_MAX,
    Stretch,
    Verdict,
    WarmupGuard,
    means_consistent,
    sensor_profile,
    window_colour_index,
)

log = logging.getLogger("gyrod.pipeline")
_INT64_MIN = int(np.iinfo(np.int64).min)
#: the saved-state format this pipeline writes and reads
STATE_FORMAT = "gyrod-state"
STATE_VERSION = 1
#: a saved state's rate must match the input's within this fraction
RATE_TOLERANCE = 0.02
#: longest sample period a saved state may claim (1 h): guards the integer arithmetic on it
MAX_SAVED_PERIOD_US = 3_600_000_000
#: intervals of the input the rate check of a saved state looks at
RATE_CHECK_INTERVALS = 8
#: a state from arrival-timed input (host timestamps) is checked by count over this span, s
RATE_CHECK_ARRIVAL_S = 10.0
#: how late a host-stamped sample may arrive, s: the count check's tolerance grows by this / span
ARRIVAL_LATENESS_S = 0.5
#: a live warm-up that has not completed after this many warmup_s says why
STALL_WARMUPS = 3.0
#: notices kept for the daemon to send (STATUSTEXT) and log (rerun's health/events); older ones are dropped
MAX_NOTICES = 32

#: GIL hand-off interval while a refit runs on the worker thread: bounds the stall the
#: refit can impose on sample processing (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0002
#: a verified still stretch's bias this far (deg/s) from the model's in force is a NOTICE
#: (the rest rate of ``ms-rate``: below it the filter's own bias tracking follows)
BIAS_MOVED_DPS = 0.05
#: ... and a warning from this far (deg/s): the output before it was off by that much
BIAS_MOVED_WARN_DPS = 0.2

@dataclass(frozen=True, slots=True)
class _Refit:
    """A finished re-identification: the methods it was made for, their new models, and the
    window (t_us, rate_rad_s) it came from."""

    methods: list[Any]
    models: list[Any]
    window: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]
    verified: bool = False  # from a guard-verified stretch: replaces a provisional model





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


def _timing_dict(t: Timing) -> dict[str, Any]:
    """A :class:`~gyrod.timing.Timing` as the saved state's ``timing`` object."""
    return {"kind": t.kind.value, "rate_hz": t.rate_hz, "period_us": t.period_us, "span_s": t.span_s,
            "samples": t.samples, "jitter_p99_us": t.jitter_p99_us, "hold_us": t.hold_us}


def _timing_from(saved: Any, rate_hz: float, period_us: int) -> Timing:
    """The timing of a saved state (its ``timing`` object; a state without one is from
    device-timed input).  ValueError / TypeError / KeyError when it is malformed."""
    if saved is None:
        return Timing(rate_hz, period_us, TimingKind.DEVICE, 0.0, 0, 0.0, HOLD_MIN_US)
    if not isinstance(saved, dict):
        raise TypeError("its timing is not an object")
    t = Timing(float(saved["rate_hz"]), int(saved["period_us"]), TimingKind(saved["kind"]), float(saved["span_s"]),
               int(saved["samples"]), float(saved["jitter_p99_us"]), int(saved["hold_us"]))
    if t.period_us != period_us or not 0 < t.hold_us <= MAX_SAVED_PERIOD_US:
        raise ValueError("its timing does not match its sample period")
    return t


class Pipeline:
    """Feed :meth:`process` consecutive :class:`SampleBlock` s; see the module docstring.

    ``saved``: a state from :meth:`export_state` (this run's or an earlier one's) to start
    from; one that does not match is logged and ignored (fresh warm-up)."""

    def __init__(self, settings: PipelineSettings, saved: dict[str, Any] | None = None) -> None:
        self.settings = settings
        #: the axes the input measures (None until :meth:`set_axes`)
        self.axes: tuple[int, ...] | None = None if settings.axes is None else check_axes(settings.axes)
        self._present = self.axes or ALL_AXES  # the per-block paths read these two
        self._full = self._present == ALL_AXES
        self.counters = PipelineCounters()
        self.ring = RingBuffer(settings.ring_capacity)
        self.state = PipelineState.WARMUP
        self.methods: list[Any] = []
        self._fast: Any = None  # MsRateFastPath while ms-rate runs every axis (see _set_methods)
        #: axes whose method has a rest decision / may track a vibration line (cached with the methods)
        self._rest_axes: tuple[tuple[int, int], ...] = ()
        self._vib_axes: tuple[int, ...] = ()
        self.rate_hz = 0.0
        self.period_us = 0
        #: the input's timing, from the identification window or the saved state (None before)
        self.timing: Timing | None = None
        self._clock: ClockState | None = None  # the count clock (arrival timing), None = anchor anew
        self._clock_next: ClockState | None = None  # the clock after the block _gaps looked at
        self.reference_std = np.zeros(3)
        self.last_t_us: int | None = None
        self.warmup_start_us: int | None = None
        self.next_refit_us = 0
        self.model_version = 0  # incremented whenever a (re)identification puts models in force
        #: (t_us, rate_rad_s (n, 3), NaN = unusable) of the window the models in force came from
        self.last_window: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None = None
        #: the still stretch the last warm-up identification used (None before one / from a saved state)
        self.last_stretch: Stretch | None = None
        self.model_source = ModelSource.NONE
        #: the model in force is provisional (saved, or a short stretch): the guard keeps watching
        self.provisional = False
        #: why the warm-up cannot complete (None while it can, or once it has)
        self.warmup_reason: str | None = None
        self.notices: deque[Notice] = deque(maxlen=MAX_NOTICES)
        #: the shortest still stretch motion may end and still be identified on, s
        self.warmup_min_s = min(settings.warmup_min_s, settings.warmup_s)
        self.guard = WarmupGuard(sensor_profile(settings.sensor), settings.warmup_s, self.warmup_min_s, MIN_WINDOW,
                                 self.axes or ALL_AXES)
        self._rate_probe: list[int] = []  # first intervals of the input, while a saved rate is checked
        self._rate_checked = True  # False from loading a saved state until the input's rate is checked
        self._said_motion = False
        self._said_identify_error = False
        self._rehearsed = False  # the refit rehearsal ran (once per pipeline)
        self._ooo_run = 0
        self._executor: ThreadPoolExecutor | None = None
        self._pending: Future[_Refit] | None = None
        self._pending_verified = False  # the running refit is from a verified stretch
        #: a verified stretch's window waiting for the busy worker (submitted by _poll_refit)
        self._waiting: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None = None
        self._saved_switch_interval = sys.getswitchinterval()
        #: the run-time bias estimate of the unmodelled output (created with the first warm-up sample)
        self.runtime_bias: RuntimeBiasState | None = None
        #: a saved state's bias per present axis, where that state is not usable as a model (rejected
        #: for its sensor or its rate): where the run-time estimate starts
        self.saved_bias_rad_s: npt.NDArray[np.float64] | None = None
        self._saved_pending: dict[str, Any] | None = None
        if saved is not None and self.axes is None:
            self._saved_pending = saved  # loaded by set_axes
        elif saved is not None:
            self._load(saved)

    def set_axes(self, axes: tuple[int, ...]) -> None:
        """The axes the input measures, once, before the first block (settings with
        ``axes=None``): the warm-up watches those, the methods are built for those, and a
        saved state given to the constructor is loaded now.  ValueError for invalid axes or
        when they differ from the axes already set."""
        axes = check_axes(axes)
        if self.axes is not None:
            if axes != self.axes:
                raise ValueError(f"the pipeline filters axes {axes_name(self.axes)}; "
                                 f"cannot change to {axes_name(axes)}")
            return
        self.axes = self._present = axes
        self._full = axes == ALL_AXES
        s = self.settings
        self.guard = WarmupGuard(sensor_profile(s.sensor), s.warmup_s, min(s.warmup_min_s, s.warmup_s), MIN_WINDOW,
                                 axes)
        saved, self._saved_pending = self._saved_pending, None
        if saved is not None:
            self._load(saved)

    @property
    def _axes(self) -> tuple[int, ...]:
        """The present axes (:attr:`axes`, which must be set by now)."""
        if self.axes is None:
            raise ValueError("Pipeline.set_axes must be called before the first block")
        return self.axes

    def _all_usable(self, usable: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Per sample: every present axis usable."""
        cols = usable if self._full else usable[:, list(self._present)]
        return np.asarray(cols.all(axis=1))

    # -- life cycle -------------------------------------------------------------------
    def close(self) -> None:
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
            sys.setswitchinterval(self._saved_switch_interval)

    @property
    def warmup_progress(self) -> float:
        """Fraction of the warm-up covered by the current still stretch (1.0 once ACTIVE)."""
        if self.state is PipelineState.ACTIVE:
            return 1.0
        return min(self.guard.stretch_s() / self.settings.warmup_s, 1.0)

    def _notice(self, severity: Severity, text: str, t_us: int | None = None) -> None:
        """Log ``text`` once and keep it for the daemon (STATUSTEXT, rerun)."""
        level = logging.WARNING if severity is Severity.WARNING else logging.INFO
        log.log(level, "%s", text)
        if t_us is None:
            t_us = self.last_t_us if self.last_t_us is not None else 0
        self.notices.append(Notice(severity, text, int(t_us)))

    def pop_notices(self) -> list[Notice]:
        """The notices since the last call, oldest first."""
        out = list(self.notices)
        self.notices.clear()
        return out

    @property
    def mode(self) -> OutputMode:
        """What the output is now."""
        if self.state is PipelineState.WARMUP:
            return OutputMode.UNMODELLED
        return OutputMode.SAVED_MODEL if self.model_source is ModelSource.SAVED else OutputMode.FILTERED

    @property
    def bias_source(self) -> BiasSource:
        """Where the bias the unmodelled output removes comes from (meaningful in warm-up)."""
        rb = self.runtime_bias
        if rb is not None and rb.learned:
            return BiasSource.RUNTIME
        return BiasSource.SAVED if self.saved_bias_rad_s is not None else BiasSource.NONE

    def _restart_warmup(self) -> None:
        if self.model_source is ModelSource.SAVED and self.runtime_bias is None:
            self._keep_saved_bias(self.methods)  # the state's rate did not match: its bias is still the best known
        self.state = PipelineState.WARMUP
        self._set_methods([])
        self.model_source = ModelSource.NONE
        self._drop_refits()  # a refit of the old filters must not land in the new ones
        self.provisional = False
        self.ring.clear()
        self.guard.reset()
        self.warmup_start_us = None
        self.counters.rewarmups += 1

    def _set_methods(self, methods: list[Any]) -> None:
        """Put ``methods`` in force and note what their outputs can flag (read per block);
        with ``ms-rate`` on every axis, the steady state runs compiled (:meth:`_fast_block`)
        unless ``settings.compiled_steady_state`` is off."""
        self._fast_sync()
        self.methods = methods
        present = self.axes or ALL_AXES
        self._fast = None
        if self.settings.compiled_steady_state and methods and all(
                getattr(m, "name", None) == "ms-rate" for m in methods):
            from gyrod.hotpath.active_host import MsRateFastPath  # noqa: PLC0415 (ms-rate's kernels are loaded)

            self._fast = MsRateFastPath(tuple(present), int(_COUNTED | _REJECT))
        #: (position in methods, axis) of methods with a rest decision; positions of those that may track lines
        self._rest_axes = tuple((k, a) for k, (a, m) in enumerate(zip(present, methods, strict=False))
                                if getattr(m, "has_rest_decision", False))
        self._vib_axes = tuple(k for k, m in enumerate(methods) if getattr(m, "tracks_vibration", True))

    def _fast_sync(self) -> None:
        """Before the filters are read or changed outside the compiled steady state."""
        if self._fast is not None:
            self._fast.sync_out()

    def _restart_filters(self) -> None:
        """Keep the model, forget the dynamic state (a long gap, a clock restart, a load)."""
        self._fast_sync()
        for m in self.methods:
            m.restart()

    def finish(self) -> str | None:
        """End of input (a replay): a warm-up that did not complete says why, once.
        Returns the reason (None when ACTIVE)."""
        if self.state is PipelineState.WARMUP:
            self._cannot_complete(ended=True)
        return self.warmup_reason

    def _cannot_complete(self, ended: bool) -> None:
        if self.warmup_reason is not None:
            return
        g = self.guard
        need = f"{self.settings.warmup_s:g} s"
        seen = 0.0 if g.first_t_us is None or g.last_t_us is None else (g.last_t_us - g.first_t_us) / 1e6
        n = self.counters.warmup_samples
        if n < MIN_WINDOW or seen < self.settings.warmup_s:
            why = (f"too few samples: {n} in {seen:.1f} s of input, a still stretch of {need} with at least "
                   f"{MIN_WINDOW} samples per axis is needed")
        else:
            short = min(self.settings.warmup_min_s, self.settings.warmup_s)
            why = (f"never still for {need}: the longest still stretch was {g.longest_s:.1f} s with "
                   f"{g.longest_samples} samples ({g.motion_events} moving segments; a stretch that motion "
                   f"ends is used from {short:g} s with {MIN_WINDOW} samples per axis)")
        self.warmup_reason = (f"warm-up did not complete{' (input ended)' if ended else ''}: {why}; output goes on "
                              "unmodelled (measured minus the best bias known)")
        self._notice(Severity.WARNING, self.warmup_reason, g.last_t_us)

    # -- saved state ----------------------------------------------------------------------
    def export_state(self) -> dict[str, Any] | None:
        """The model, bias and filter state in force as JSON-able data (None while no
        model is in force).  Start a later pipeline from it with ``Pipeline(settings,
        saved=state)``.  ``model_version``, ``t_us`` and ``model_source`` are diagnostics
        for a reader of the file: :meth:`_load` does not use them."""
        if self.state is not PipelineState.ACTIVE or not self.methods:
            return None
        self._fast_sync()
        return {
            "format": STATE_FORMAT, "version": STATE_VERSION,
            "method": self.settings.method, "sensor": self.settings.sensor,
            "gyro_axes": axes_name(self._axes),
            "rate_hz": self.rate_hz, "period_us": self.period_us,
            "timing": None if self.timing is None else _timing_dict(self.timing),
            "model_version": self.model_version, "t_us": self.last_t_us,
            "model_source": self.model_source.value,
            "reference_std_rad_s": [float(x) for x in self.reference_std],
            "axes": [m.get_state() for m in self.methods],
        }

    def _reject_saved(self, why: str) -> None:
        self.counters.saved_state_rejected += 1
        self._notice(Severity.WARNING, f"saved state ignored: {why}; warming up fresh")

    def _load(self, saved: dict[str, Any]) -> None:
        """Put a saved state in force, or reject it (one notice, fresh warm-up): whatever its
        content, nothing is raised."""
        s = self.settings
        if not isinstance(saved, dict):
            return self._reject_saved("not a JSON object")
        try:
            if saved.get("format") != STATE_FORMAT or saved.get("version") != STATE_VERSION:
                return self._reject_saved(f"not a {STATE_FORMAT} version {STATE_VERSION} state")
            if saved.get("method") != s.method:
                return self._reject_saved(f"it is for method {saved.get('method')!r}, this run uses {s.method!r}")
            present = self._axes
            saved_axes = saved.get("gyro_axes", "xyz")  # states written before the axes key: three axes
            if saved_axes != axes_name(present):
                return self._reject_saved(f"it is for gyro axes {saved_axes}, this input measures "
                                          f"{axes_name(present)}")
            if saved.get("sensor") != s.sensor:
                self._saved_bias_from(saved.get("axes"))
                return self._reject_saved(f"it is for sensor {saved.get('sensor')!r}, this run uses {s.sensor!r}")
            rate_hz = float(saved["rate_hz"])
            period_us = int(saved["period_us"])
            timing = _timing_from(saved.get("timing"), rate_hz, period_us)
            ref = np.array(saved["reference_std_rad_s"], np.float64)
            axes = saved["axes"]
            if not (bool(np.isfinite(rate_hz)) and 0 < period_us <= MAX_SAVED_PERIOD_US
                    and abs(rate_hz * period_us / 1e6 - 1.0) <= RATE_TOLERANCE):
                return self._reject_saved("its rate and sample period are malformed")
            if not (ref.shape == (3,) and bool(np.isfinite(ref).all()) and bool((ref >= 0).all())):
                return self._reject_saved("its noise levels are malformed")
            if not (isinstance(axes, list) and len(axes) == len(present) and all(isinstance(x, dict) for x in axes)):
                return self._reject_saved(f"its axes are not {len(present)} objects")
            methods = [method_from_state(s.method, axes[k]) for k in range(len(present))]
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError) as e:
            return self._reject_saved(f"it does not load ({type(e).__name__}: {e})")
        self._set_methods(methods)
        self.rate_hz, self.period_us, self.reference_std = rate_hz, period_us, ref
        self.timing, self._clock = timing, None
        self._restart_filters()
        self._rehearse_refit()  # a restart from a saved state refits minutes later like any run
        self.state = PipelineState.ACTIVE
        self.model_source = ModelSource.SAVED
        self.provisional = True
        self.model_version += 1
        self.counters.saved_state_loaded = 1
        self._rate_probe = []
        self._rate_checked = False
        check = (f"the count over the first {RATE_CHECK_ARRIVAL_S:g} s shows that rate (host timestamps)"
                 if timing.kind is TimingKind.ARRIVAL else
                 f"the first {RATE_CHECK_INTERVALS} intervals show that rate")
        self._notice(Severity.INFO, f"loaded a saved state ({s.method}, {s.sensor}, {rate_hz:.3g} Hz): filtering "
                     f"from the first sample once {check}; the next verified still stretch replaces the model")
        return None

    def _saved_bias_from(self, axes: Any) -> None:
        """:meth:`_keep_saved_bias` of a saved state's axis states (this run's method), when
        they load; nothing otherwise."""
        if not (isinstance(axes, list) and len(axes) == len(self._axes) and all(isinstance(x, dict) for x in axes)):
            return
        try:
            methods = [method_from_state(self.settings.method, x) for x in axes]
        except (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError):
            return
        self._keep_saved_bias(methods)

    def _keep_saved_bias(self, methods: list[Any]) -> None:
        """A saved state's methods (one per present axis) that are not used as a model: their
        biases, where every one has a finite one, start the run-time estimate."""
        biases = [getattr(m, "bias_rad_s", None) for m in methods]
        if biases and all(b is not None and bool(np.isfinite(b)) for b in biases):
            self.saved_bias_rad_s = np.array(biases, np.float64)

    def _check_saved_rate(self, t_us: npt.NDArray[np.int64]) -> bool:
        """Collect the first intervals; False (and a fresh warm-up) when they say the rate
        differs from the saved state's by more than ``RATE_TOLERANCE``.  A state from
        arrival-timed input is checked by count instead (:meth:`_check_saved_count`)."""
        if self.timing is not None and self.timing.kind is TimingKind.ARRIVAL:
            return self._check_saved_count(t_us)
        probe = self._rate_probe
        prev = self.last_t_us
        for t in t_us[: RATE_CHECK_INTERVALS + 1].tolist():
            if prev is not None and t > prev:
                probe.append(t - prev)
            prev = t
        if len(probe) < RATE_CHECK_INTERVALS:
            return True
        measured_hz = 1e6 / float(np.median(probe[:RATE_CHECK_INTERVALS]))
        self._rate_probe = []
        self._rate_checked = True
        if abs(measured_hz / self.rate_hz - 1.0) <= RATE_TOLERANCE:
            return True
        return self._saved_rate_wrong(f"the input runs at {measured_hz:.4g} Hz")

    def _saved_rate_wrong(self, measured: str) -> bool:
        self.counters.saved_state_loaded = 0  # loaded, then rejected: the run did not start from it
        self._reject_saved(f"it is for {self.rate_hz:.4g} Hz, {measured}")
        self._restart_warmup()
        return False

    def _check_saved_count(self, t_us: npt.NDArray[np.int64]) -> bool:
        """The rate check of a state from host-stamped input: samples counted over the first
        ``RATE_CHECK_ARRIVAL_S`` seconds, (n - 1) / span, within ``RATE_TOLERANCE`` plus
        ``ARRIVAL_LATENESS_S`` / span (the first and last samples may each arrive that late);
        intervals say nothing about the rate of such input.  Until the span is covered the
        saved rate is used."""
        probe = self._rate_probe  # [first time, samples counted, last time counted], us
        if not probe:
            probe.extend((int(t_us[0]), 0, int(t_us[0]) - 1))
        new = t_us[t_us > probe[2]]  # a block split and looked at again is not counted twice
        if new.size:
            probe[1] += int(new.size)
            probe[2] = int(new[-1])
        span_s = (probe[2] - probe[0]) / 1e6
        if span_s < RATE_CHECK_ARRIVAL_S or probe[1] < 2:
            return True
        measured_hz = (probe[1] - 1) / span_s
        self._rate_probe = []
        self._rate_checked = True
        if within_rate(measured_hz, self.rate_hz, RATE_TOLERANCE + ARRIVAL_LATENESS_S / span_s):
            return True
        return self._saved_rate_wrong(f"the input runs at {measured_hz:.4g} Hz (counted over {span_s:.1f} s)")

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
        """Validate, buffer and filter one block; returns the output samples (unmodelled in
        warm-up, filtered once a model is in force; None for an empty block or when every
        sample was rejected)."""
        n = len(block)
        if n == 0:
            return None
        if self.axes is None:
            raise ValueError("Pipeline.set_axes must be called before the first block")
        if self._fast_ready():
            out = self._fast_block(block)
            if out is not None:
                return out
        self._fast_sync()  # the Python path from here: the filters' own state first
        flags = self._reject(block)
        self._count_input(flags)
        rejected = (flags & _REJECT) != 0
        if rejected.any():
            ooo = (flags & _OUT_OF_ORDER) != 0
            self._ooo_run = self._ooo_run + n if ooo.all() else int(n - 1 - np.flatnonzero(~ooo)[-1])
            if self._ooo_run >= self.settings.reset_after:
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
        if (b.flags & _SATURATED).any():
            usable = np.column_stack([b.usable(a) for a in range(3)])
        clean = np.where(usable, b.rate_rad_s, np.nan)
        if self.state is PipelineState.WARMUP:
            return self._warmup(b, clean)
        return self._active(b, usable, clean)

    @property
    def fast_path(self) -> Any:
        """The compiled steady state in use (:class:`gyrod.hotpath.active_host.MsRateFastPath`;
        its ``out_rate_rad_s`` / ``out_flags`` hold what :meth:`process_rows` filtered), or None."""
        return self._fast

    def _fast_ready(self) -> bool:
        """True when the steady state may run compiled (:meth:`_fast_block`, :meth:`process_rows`)."""
        return (self._fast is not None and self.state is PipelineState.ACTIVE and not self.provisional
                and self._rate_checked and self.last_t_us is not None
                and (self.timing is None or self.timing.kind is TimingKind.DEVICE))  # the kernel's gap rule

    def _fast_block(self, block: SampleBlock) -> OutputBlock | None:
        """The steady state in one compiled call (:mod:`gyrod.hotpath.active_kernel`): the
        same output, counters and state as :meth:`_active` for a block that needs none of its
        decisions; None (nothing changed) for any other block, which then takes the Python
        path."""
        assert self._fast is not None and self.last_t_us is not None
        if not self._fast_poll():
            return None
        res = self._fast.run(block, self.methods, self.ring, self.last_t_us, self.period_us,
                             self.model_source is ModelSource.SAVED)
        if res is None:
            return None
        rate, flags, outs = res
        self._fast_done(len(block), int(block.t_us[-1]))
        got: list[AxisOutput | None] = [None, None, None]
        for a, ax in zip(self._axes, outs, strict=True):
            got[a] = ax
        return OutputBlock(block.t_us, block.seq, block.rate_rad_s, rate, block.temp_c, flags,
                           (got[0], got[1], got[2]))

    def process_rows(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                     flags: npt.NDArray[np.uint32]) -> bool:
        """:meth:`process` for rows (C-contiguous arrays of one length, as a decoder leaves
        them) in the steady state, without building blocks: True when they were filtered
        (the output is ``self._fast.out_rate_rad_s`` / ``out_flags`` rows 0..n-1, valid until
        the next call; :meth:`last_output` describes its last row); False when they need
        :meth:`process` (nothing was changed: hand them over as a block)."""
        if not self._fast_ready() or t_us.shape[0] == 0:
            return False
        assert self._fast is not None and self.last_t_us is not None
        if not self._fast_poll():
            return False
        if not self._fast.run_rows(t_us, rate_rad_s, flags, self.methods, self.ring, self.last_t_us,
                                   self.period_us, self.model_source is ModelSource.SAVED):
            return False
        self._fast_done(t_us.shape[0], int(t_us[-1]))
        return True

    # -- the fused call (gyrod.hotpath.rows_kernel): decode, filter, encode at once ----------
    def rows_steady_state(self, capacity: int) -> tuple[Any, ...] | None:
        """The steady state's part of :func:`gyrod.hotpath.rows_kernel.serial_rows_step`'s
        arguments, for up to ``capacity`` rows (:meth:`MsRateFastPath.rows_args`), or None
        when rows must go through :meth:`process` (as :meth:`process_rows` says False).
        After the call, exactly one of :meth:`rows_filtered`, :meth:`rows_finish` (a line
        search fell due) or :meth:`rows_refused`."""
        if not self._fast_ready():
            return None
        assert self._fast is not None and self.last_t_us is not None
        if not self._fast_poll():
            return None
        return self._fast.rows_args(self.methods, self.ring, self.last_t_us, self.period_us,
                                    self.model_source is ModelSource.SAVED, capacity)

    def rows_filtered(self, n: int, last_t_us: int) -> None:
        """The fused call filtered all n rows (the last at ``last_t_us``): the bookkeeping
        :meth:`process_rows` does after its call."""
        self.rows_served(n, 1, n, last_t_us)

    def rows_served(self, n: int, wakeups: int, last_rows: int, last_t_us: int) -> None:
        """The compiled loop (:func:`gyrod.hotpath.rows_kernel.serial_rows_serve`) filtered
        n rows over ``wakeups`` fused calls, the last of ``last_rows`` rows ending at
        ``last_t_us``: :meth:`rows_filtered`'s bookkeeping for all of them at once (no refit
        fell due before the last, the loop stops there)."""
        assert self._fast is not None
        self._fast.rows_done(last_rows, self.ring, wakeups)
        self._fast_done(n, last_t_us)

    def rows_finish(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                    flags: npt.NDArray[np.uint32], start: int) -> None:
        """The fused call filtered rows 0..start-1 of these, then a line search fell due: run
        it and filter the rest (:meth:`MsRateFastPath.finish_rows`), then the bookkeeping."""
        assert self._fast is not None
        self._fast.finish_rows(t_us, rate_rad_s, flags, start, self.ring)
        self._fast_done(t_us.shape[0], int(t_us[-1]))

    def rows_refused(self) -> None:
        """The fused call's steady state refused the rows (nothing changed): they go to
        :meth:`process`."""
        assert self._fast is not None
        self._fast.rows_refused()

    def _fast_poll(self) -> bool:
        """Land a finished refit where :meth:`_active` does, before the samples; False when
        that left the model provisional (a verified refit failed: the guard watches again,
        in the Python path)."""
        self._poll_refit()
        return not self.provisional

    def _fast_done(self, n: int, last_t_us: int) -> None:
        """The bookkeeping of :meth:`_active` after the compiled call took n samples."""
        c = self.counters
        c.samples_in += n
        c.samples_out += n
        if self.model_source is ModelSource.SAVED:  # a verified refit not landed yet
            c.saved_model_out += n
        self._ooo_run = 0
        self.last_t_us = last_t_us
        if last_t_us >= self.next_refit_us:
            self._start_refit()

    def _time_reset(self) -> None:
        """The source's clock restarted: re-anchor on the next sample.  The model stays in
        force (the filters restart); in warm-up the warm-up starts over."""
        self.counters.time_resets += 1
        self._ooo_run = 0
        self.last_t_us = None
        self._clock = None
        self.ring.clear()
        self.guard.reset()
        if self.runtime_bias is not None:
            self.runtime_bias = self.runtime_bias.restarted()
        if self.state is PipelineState.WARMUP:
            self.warmup_start_us = None
            return
        self._drop_refits()  # their windows are on the old clock
        self._restart_filters()
        self._notice(Severity.NOTICE, "the input's clock restarted: re-anchored, model kept, filters restarted")

    def _warmup(self, b: SampleBlock, clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        if self.warmup_start_us is None:
            self.warmup_start_us = int(b.t_us[0])
        t = b.t_us
        n = len(b)
        # long gaps end a still stretch: scan up to each one separately
        stops = [n]
        if n > 1 or self.last_t_us is not None:
            prev = t[0] if self.last_t_us is None else self.last_t_us
            dt = np.diff(t, prepend=prev)
            stops = [*np.flatnonzero(dt > self.settings.long_gap_s * 1e6).tolist(), n]
        pos = 0
        parts: list[OutputBlock] = []
        for stop in stops:
            while pos < stop:
                motion0, discarded0 = self.guard.motion_events, self.guard.stretches_discarded
                ev = self.guard.scan(t[pos:stop], clean[pos:stop])
                end = stop if ev is None else pos + ev[0]
                self._warm(b, clean, pos, end)
                if end > pos:
                    parts.append(self._unmodelled(b, clean, pos, end))
                self._note_motion(motion0, discarded0)
                pos = end
                if ev is not None and self._identify(ev[1]):
                    return self._joined(parts, self._active_rest(b, clean, end))
            if stop < n:  # a long gap before sample `stop`
                self.counters.gaps += 1
                stretch = self.guard.interrupt()
                if stretch is not None and self._identify(stretch):
                    return self._joined(parts, self._active_rest(b, clean, stop))
        if (self.state is PipelineState.WARMUP and self.last_t_us is not None
                and self.last_t_us - self.warmup_start_us >= STALL_WARMUPS * self.settings.warmup_s * 1e6):
            self._cannot_complete(ended=False)
        return self._joined(parts, None)

    @staticmethod
    def _joined(parts: list[OutputBlock], rest: OutputBlock | None) -> OutputBlock | None:
        """The unmodelled ``parts`` and the filtered ``rest`` of a block as one output block."""
        if rest is not None:
            parts = [*parts, rest]
        return OutputBlock.concat(parts) if parts else None

    def _unmodelled(self, b: SampleBlock, clean: npt.NDArray[np.float64], i0: int, i1: int) -> OutputBlock:
        """Samples i0..i1-1 of a warm-up block as output: measured minus the run-time bias
        estimate (:mod:`gyrod.estimators.runtime_bias`, which they also teach), flagged
        ``UNMODELLED`` and, as the bias removed came from this run's stillness or a saved state,
        ``RUNTIME_BIAS`` or ``SAVED_BIAS``; an unusable axis as :meth:`_measured_where_unusable`
        says, ``DROPPED`` where a present axis is unusable."""
        present = self._present
        cols = list(present)
        t = b.t_us[i0:i1]
        n = t.shape[0]
        raw = b.rate_rad_s[i0:i1]
        usable = np.isfinite(clean[i0:i1])
        rb = self.runtime_bias
        if rb is None:
            init = self.saved_bias_rad_s if self.saved_bias_rad_s is not None else np.zeros(len(cols))
            rb = RuntimeBiasState.start(init)
        learned0 = rb.learned
        est, self.runtime_bias = runtime_bias_update(self.settings.runtime_bias, rb, t, raw[:, cols], usable[:, cols])
        rate = np.full((n, 3), np.nan)
        rate[:, cols] = est.rate_rad_s
        flags = b.flags[i0:i1] | _UNMODELLED
        taught = learned0 + np.cumsum(est.learning) - est.learning > 0  # the bias before the sample was learned
        flags[taught] |= _RUNTIME_BIAS
        if self.saved_bias_rad_s is not None:
            flags[~taught] |= _SAVED_BIAS
        all_ok = self._all_usable(usable)
        if not all_ok.all():
            flags[~all_ok] |= _DROPPED
            self._measured_where_unusable(rate, raw, b.flags[i0:i1], usable)
        nan, ones, still = np.full(n, np.nan), np.ones(n), np.zeros(n, np.bool_)
        got: list[AxisOutput | None] = [None, None, None]
        for k, a in enumerate(present):
            got[a] = AxisOutput(rate[:, a], est.bias_rad_s[:, k], ones, nan, nan, still)
        self.counters.samples_out += n
        self.counters.unmodelled_out += n
        return OutputBlock(t, b.seq[i0:i1], raw, rate, b.temp_c[i0:i1], flags, (got[0], got[1], got[2]))

    def _measured_where_unusable(self, rate: npt.NDArray[np.float64], raw: npt.NDArray[np.float64],
                                 flags: npt.NDArray[np.uint32], usable: npt.NDArray[np.bool_]) -> None:
        """Where an axis's sample did not enter the filter (or the run-time estimate) the output
        is what was measured, not a prediction (a band model's runs off over a stretch of them:
        -1466 deg/s in a 2 s saturation), which HIGHRES_IMU would send as measured: a saturated
        axis carries the sensor's railed reading (the rate is at least that), a value that is not
        finite NaN (HIGHRES_IMU clears the axis's bit); DROPPED and the defect bits say which.
        Changes ``rate`` (n, 3) in place."""
        for a in self._present:
            bad = ~usable[:, a]
            railed = bad & ((flags & _SATURATED_AXIS[a]) != 0) & np.isfinite(raw[:, a])
            rate[bad, a] = np.nan
            rate[railed, a] = raw[railed, a]

    def _warm(self, b: SampleBlock, clean: npt.NDArray[np.float64], i0: int, i1: int) -> None:
        """Samples i0..i1-1 of the block into the ring buffer as warm-up samples."""
        if i1 <= i0:
            return
        self.ring.extend(b.t_us[i0:i1], clean[i0:i1])
        self.counters.warmup_samples += i1 - i0
        self.last_t_us = int(b.t_us[i1 - 1])

    def _active_rest(self, b: SampleBlock, clean: npt.NDArray[np.float64], i: int) -> OutputBlock | None:
        if i >= len(b):
            return None
        rest = b.slice(i, len(b))
        return self._active(rest, np.isfinite(clean[i:]), clean[i:])

    def _note_motion(self, motion0: int, discarded0: int) -> None:
        g = self.guard
        moved = g.motion_events - motion0
        if not moved:
            return
        self.counters.warmup_motion += moved
        self.counters.warmup_stretches_discarded += g.stretches_discarded - discarded0
        if not self._said_motion:
            self._said_motion = True
            t = g.first_motion_t_us if g.first_motion_t_us is not None else 0
            rel = (t - (self.warmup_start_us if self.warmup_start_us is not None else t)) / 1e6
            self._notice(Severity.NOTICE, f"motion during warm-up at {rel:.1f} s: not taken as noise; the model "
                         f"needs a still stretch of {self.settings.warmup_s:g} s, or of "
                         f"{self.warmup_min_s:g} s that motion ends", t)

    def _identify(self, stretch: Stretch) -> bool:
        """Build every axis's method from the samples of a verified still stretch; False
        (the warm-up goes on) when some axis has too few usable samples or the method
        cannot be built from them (logged once)."""
        t, w = self.ring.latest()
        sel = (t >= stretch.t0_us) & (t < stretch.t1_us)
        if len(t) >= self.ring.capacity and t[0] > stretch.t0_us:
            log.warning("the still stretch of %.0f s needs more samples than the ring buffer holds (%d): the model "
                        "is identified from the last %.1f s (raise ring_capacity)", stretch.duration_s,
                        self.ring.capacity, (t[-1] - t[0]) / 1e6)
        t, w = t[sel], w[sel]
        present = self._axes
        if len(t) < 2 or min(int(np.isfinite(w[:, a]).sum()) for a in present) < MIN_WINDOW:
            return False
        timing = estimate_timing(t)  # device timing: the median interval, as always
        period_us = timing.period_us
        rate_hz = 1e6 / period_us
        windows = [w[np.isfinite(w[:, a]), a] for a in present]
        extra = dict(self.settings.method_settings)
        if self.settings.method == DEFAULT_METHOD:
            # eq. 8d: no noise model above what a still sensor of this profile can show, so a
            # model whose window held wobble cannot call that wobble rest
            bound_dps = sensor_profile(self.settings.sensor).noise_bound_rad_s(rate_hz) * DEG_PER_RAD
            extra.setdefault("still_noise_max_dps", bound_dps)
        try:
            methods = [make_method(self.settings.method, x, rate_hz, **extra) for x in windows]
        except (ValueError, FloatingPointError) as e:  # np.linalg.LinAlgError is a ValueError
            if not self._said_identify_error:
                self._said_identify_error = True
                self._notice(Severity.WARNING, f"cannot build {self.settings.method} at {rate_hz:.4g} Hz: {e}")
            return False
        self.period_us, self.rate_hz = period_us, rate_hz
        self.timing, self._clock = timing, None
        self.last_window = (t, w)
        self.last_stretch = stretch
        self.reference_std = np.zeros(3)  # 0 for an absent axis
        self.reference_std[list(present)] = [np.std(x) for x in windows]
        self._set_methods(methods)
        self.model_version += 1
        self.state = PipelineState.ACTIVE
        self.model_source = ModelSource.FRESH
        self.provisional = stretch.verdict is not Verdict.COMPLETE
        self.warmup_reason = None
        self.guard.reset()
        if self.provisional:
            self.counters.warmup_short += 1
            self._notice(Severity.NOTICE, f"identified on the {stretch.duration_s:.1f} s still stretch before "
                         f"{stretch.verdict.value} (of {self.settings.warmup_s:g} s wanted): filtering; the next "
                         "verified still stretch refines the model", stretch.t1_us)
        else:
            log.info("identified on the %.1f s still stretch at %.4g Hz: filtering", stretch.duration_s, rate_hz)
        if not self._rehearsed:
            self._rehearse_refit()
        assert self.last_t_us is not None
        self.next_refit_us = self.last_t_us + int(self.settings.refit_s * 1e6)
        return True

    def _gaps(self, t_us: npt.NDArray[np.int64]) -> npt.NDArray[np.int64] | None:
        """Samples missing before each sample (0 = none); None when nothing is missing (the
        common case).  Device timing: from the time steps (:func:`gyrod.timing.interval_gaps`);
        arrival timing: from the count clock (:func:`gyrod.timing.arrival_gaps`), whose state
        after the block is kept in ``_clock_next`` until :meth:`_active` has taken the block."""
        assert self.last_t_us is not None
        if self.timing is None or self.timing.kind is TimingKind.DEVICE:
            return interval_gaps(t_us, self.last_t_us, self.period_us)
        clock = self._clock if self._clock is not None else ClockState.anchor(self.last_t_us)
        missing, self._clock_next = arrival_gaps(t_us, clock, self.period_us, self.timing.hold_us)
        return missing

    def _active(self, b: SampleBlock, usable: npt.NDArray[np.bool_],
                clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        if not self._rate_checked and not self._check_saved_rate(b.t_us):
            return self._warmup(b, clean)
        if self.last_t_us is None:  # first sample from a saved state, or after a clock restart
            self.last_t_us = int(b.t_us[0]) - self.period_us
            # the refit schedule starts here too (a saved state has none; an old clock's is void)
            self.next_refit_us = int(b.t_us[0]) + int(self.settings.refit_s * 1e6)
        if self.provisional:
            ev = self.guard.scan(b.t_us, clean, allow_short=False)
            if ev is not None:  # a verified still stretch is complete at sample j: refit from it there
                j = ev[0]
                self.provisional = False  # one verification; from then on the periodic refits
                head = self._active(b.slice(0, j), usable[:j], clean[:j]) if j else None
                self._verified_refit(ev[1])
                tail = self._active(b.slice(j, len(b)), usable[j:], clean[j:]) if j < len(b) else None
                parts = [o for o in (head, tail) if o is not None]
                return OutputBlock.concat(parts) if parts else None
        self._poll_refit()
        missing = self._gaps(b.t_us)
        flags = b.flags
        present = self._present
        all_ok = bool(usable.all()) if self._full else bool(self._all_usable(usable).all())
        if not all_ok:
            flags = flags.copy()
            flags[~self._all_usable(usable)] |= _DROPPED
        per_axis: list[list[AxisOutput]]
        if missing is None:
            per_axis = [[m.process(b.rate_rad_s[:, a], usable[:, a])]
                        for a, m in zip(present, self.methods, strict=True)]
        else:
            per_axis = [[] for _ in present]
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
                for k, (a, m) in enumerate(zip(present, self.methods, strict=True)):
                    if missing[s0]:
                        m.skip(int(missing[s0]))
                    per_axis[k].append(m.process(b.rate_rad_s[s0:s1, a], usable[s0:s1, a]))
        axes = tuple(p[0] if len(p) == 1 else AxisOutput.concat(p) for p in per_axis)  # present axes only
        self.ring.extend(b.t_us, clean)
        self.last_t_us = int(b.t_us[-1])
        self._clock = self._clock_next
        self.counters.samples_out += len(b)
        if self.model_source is ModelSource.SAVED:
            self.counters.saved_model_out += len(b)
        if self.last_t_us >= self.next_refit_us:
            self._start_refit()
        if self._full:
            rate = np.empty((len(b), 3))
            for a, ax in enumerate(axes):
                rate[:, a] = ax.rate_rad_s
            by_axis: tuple[AxisOutput | None, AxisOutput | None, AxisOutput | None] = (axes[0], axes[1], axes[2])
        else:  # NaN and no diagnostics for an absent axis
            rate = np.full((len(b), 3), np.nan)
            got: list[AxisOutput | None] = [None, None, None]
            for a, ax in zip(present, axes, strict=True):
                rate[:, a] = ax.rate_rad_s
                got[a] = ax
            by_axis = (got[0], got[1], got[2])
        if not all_ok:
            self._measured_where_unusable(rate, b.rate_rad_s, b.flags, usable)
        flags = self._output_flags(flags, b.flags, axes, None if all_ok else usable)
        return OutputBlock(b.t_us, b.seq, b.rate_rad_s, rate, b.temp_c, flags, by_axis)

    def _output_flags(self, flags: npt.NDArray[np.uint32], input_flags: npt.NDArray[np.uint32],
                      axes: tuple[AxisOutput, ...], usable: npt.NDArray[np.bool_] | None = None
                      ) -> npt.NDArray[np.uint32]:
        """Add what the output is: STILL_X/Y/Z, SAVED_MODEL, VIBRATION (``axes``: the present
        axes' outputs, in the order of :attr:`axes`; nothing to do, and nothing allocated, for
        methods with neither a rest decision nor line tracking)."""
        saved = self.model_source is ModelSource.SAVED
        if not (self._rest_axes or self._vib_axes or saved):
            return flags
        extra = np.full(flags.shape[0], _SAVED_MODEL if saved else np.uint32(0), np.uint32)
        for k, a in self._rest_axes:
            still = ~axes[k].moving if usable is None else ~axes[k].moving & usable[:, a]  # not filtered: no decision
            extra |= np.where(still, _STILL[a], np.uint32(0))
        for k in self._vib_axes:
            vib = axes[k].vib_hz_array > 0
            if vib.any():
                extra[vib] |= _VIBRATION
        if not extra.any():
            return flags
        return (flags if flags is not input_flags else flags.copy()) | extra

    def _long_gap(self, b: SampleBlock, usable: npt.NDArray[np.bool_], clean: npt.NDArray[np.float64],
                  missing: npt.NDArray[np.int64], i: int) -> OutputBlock | None:
        """A gap longer than ``long_gap_s`` before sample i: filter what precedes it, then
        restart the filters (the model stays in force) and filter from sample i on, that
        sample flagged GAP_BEFORE."""
        head = self._active(b.slice(0, i), usable[:i], clean[:i]) if i else None
        self.counters.gaps += 1
        self.counters.samples_missing += int(missing[i])
        self.counters.restarts_after_gap += 1
        self._restart_filters()
        self.guard.reset()
        gap_s = (int(b.t_us[i]) - (self.last_t_us if self.last_t_us is not None else int(b.t_us[i]))) / 1e6
        log.info("a %.1f s gap in the input: the model stays in force, the filters restart", gap_s)
        self.last_t_us = int(b.t_us[i]) - self.period_us
        self._clock = None  # the count clock re-anchors on sample i
        fl = b.flags[i:].copy()
        fl[0] |= _GAP_BEFORE
        rest = SampleBlock(b.t_us[i:], b.rate_rad_s[i:], b.temp_c[i:], b.seq[i:], fl)
        tail = self._active(rest, usable[i:], clean[i:])
        parts = [o for o in (head, tail) if o is not None]
        return OutputBlock.concat(parts) if parts else None

    def _verified_refit(self, stretch: Stretch) -> None:
        """Replace the provisional model by one identified on a guard-verified still
        stretch (on the worker thread when refits run there; at once otherwise)."""
        t, w = self.ring.latest()
        sel = (t >= stretch.t0_us) & (t < stretch.t1_us)
        if min(int(np.isfinite(w[sel, a]).sum()) for a in self._axes) < MIN_WINDOW:
            return
        self._submit_refit(t[sel], w[sel], verified=True)

    # -- re-identification ----------------------------------------------------------------
    def _start_refit(self) -> None:
        assert self.last_t_us is not None
        self.next_refit_us = self.last_t_us + int(self.settings.refit_s * 1e6)
        if self._pending is not None or self._waiting is not None:
            self.counters.refits_skipped_busy += 1
            return
        t, w = self.ring.latest(self.settings.refit_window)
        if min(int(np.isfinite(w[:, a]).sum()) for a in self._axes) < MIN_WINDOW:
            return  # too few samples in the ring (refit_s shorter than MIN_WINDOW samples): wait
        if not all(is_still(w[:, a], self.rate_hz, float(self.reference_std[a])) for a in self._axes):
            self.counters.refits_skipped_motion += 1
            return
        self._doubt_bias(t, w)
        self._submit_refit(t, w)

    def _doubt_bias(self, t: npt.NDArray[np.int64], w: npt.NDArray[np.float64]) -> None:
        """A refit window that looks still (noise around a constant) but whose mean is off the
        bias in force: the output there is that constant rate.  It is either a constant turn
        or a bias that moved (temperature) faster than the method follows it (ms-rate tracks
        it at rest only; a drift over ``rest_rate_dps`` puts it in motion, where the bias is
        frozen).  Gyro data alone cannot tell them apart, so the refit changes nothing about
        it; a warning says so, with the axis and the rate (``bias_doubts``)."""
        shifts = []
        for a, m in zip(self._axes, self.methods, strict=True):
            b = getattr(m, "bias_rad_s", None)
            if b is not None:
                shifts.append((a, (float(np.nanmean(w[:, a])) - float(b)) * DEG_PER_RAD))
        off = [(a, d) for a, d in shifts if abs(d) > BIAS_MOVED_DPS]
        if not off:
            return
        self.counters.bias_doubts += 1
        span = (int(t[-1]) - int(t[0])) / 1e6
        said = ", ".join(f"{AXES[a]} {d:+.3f}" for a, d in off)
        self._notice(Severity.WARNING, f"the last {span:.0f} s look still but are output as a constant rate "
                     f"({said} deg/s): a constant turn, or a bias that moved; gyro data alone cannot tell "
                     "them apart, so that output may be off by as much", int(t[-1]))

    def _submit_refit(self, t: npt.NDArray[np.int64], w: npt.NDArray[np.float64], verified: bool = False) -> None:
        if self._pending is not None:
            if verified:  # not lost to a busy worker, and never waited for on the sample path
                self._waiting = (t, w)
            else:
                self.counters.refits_skipped_busy += 1
            return
        windows = [np.ascontiguousarray(w[np.isfinite(w[:, a]), a]) for a in self._axes]
        methods = list(self.methods)

        def fit() -> _Refit:
            return _Refit(methods, [m.fit(x) for m, x in zip(methods, windows, strict=True)], (t, w), verified)

        if not self.settings.refit_in_thread:
            self._land(fit, verified)
            return
        self._pending = self._worker().submit(fit)
        self._pending_verified = verified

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
        refit, minutes later, neither grows resident memory nor pays for creating the thread.
        Once per pipeline (after a warm-up or a saved-state load, whichever comes first)."""
        self._rehearsed = True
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
        """Land a finished refit; then hand a waiting verified window to the free worker."""
        if self._pending is not None and self._pending.done():
            self._land_pending()
        if self._waiting is not None and self._pending is None:
            t, w = self._waiting
            self._waiting = None
            self._submit_refit(t, w, verified=True)

    def _land_pending(self) -> None:
        assert self._pending is not None
        future, verified = self._pending, self._pending_verified
        self._pending, self._pending_verified = None, False
        self._land(future.result, verified)

    def _drop_refits(self) -> None:
        """Forget the running refit and a waiting verified window (their filters or their
        clock are gone).  A verification lost that way is made again: the model in force
        stays provisional and the guard keeps watching."""
        if self._pending_verified or self._waiting is not None:
            self.provisional = True
        self._pending, self._pending_verified, self._waiting = None, False, None

    def _land(self, result: Callable[[], _Refit], verified: bool) -> None:
        """Swap in a finished refit, if it was made for the filters now in force.  A refit
        that raised is counted (``refits_failed``) and logged; the current model stays (and,
        for a verified stretch's, stays provisional: the guard verifies again)."""
        try:
            refit = result()
        except (ValueError, FloatingPointError) as e:  # np.linalg.LinAlgError is a ValueError
            self.counters.refits_failed += 1
            log.warning("re-identification failed (%s); the current model stays in force", e)
            if verified:
                self.provisional = True
            return
        if refit.methods != self.methods:  # the filters were rebuilt meanwhile (re-warm-up)
            return
        self._fast_sync()
        for m, model in zip(self.methods, refit.models, strict=True):
            m.swap(model)
        self.last_window = refit.window
        self.counters.refits += 1
        self.model_version += 1
        if refit.verified:
            t, w = refit.window
            was = self.model_source
            if was is ModelSource.SAVED:
                # a saved state's bias is another power-on's: it may have moved since, and would
                # be output as a turn for good; the verified stretch's mean is the bias now.  A
                # provisional model's bias was measured still in this run: it stays (the stretch
                # may hold a slow constant turn, which the guard cannot tell from still)
                self._rebias_from(t, w)
            self.model_source = ModelSource.FRESH
            self.counters.models_verified += 1
            span = (int(t[-1]) - int(t[0])) / 1e6 if len(t) else 0.0
            self._notice(Severity.INFO, f"model {'from the saved state ' if was is ModelSource.SAVED else ''}"
                         f"replaced by one identified on a verified {span:.1f} s still stretch",
                         int(t[-1]) if len(t) else None)

    def _rebias_from(self, t: npt.NDArray[np.int64], w: npt.NDArray[np.float64]) -> None:
        """Every method takes the verified still stretch's mean as its bias; a notice when it
        moved by more than ``BIAS_MOVED_DPS``, a warning from ``BIAS_MOVED_WARN_DPS``."""
        moved = [m.rebias(float(np.nanmean(w[:, a]))) for a, m in zip(self._axes, self.methods, strict=True)]
        shift_dps = max(abs(c) for c in moved) * DEG_PER_RAD
        if shift_dps > BIAS_MOVED_DPS:
            shifts = " / ".join(f"{c * DEG_PER_RAD:+.3f}" for c in moved)
            self._notice(Severity.WARNING if shift_dps > BIAS_MOVED_WARN_DPS else Severity.NOTICE,
                         f"bias moved by {shifts} deg/s ({axes_name(self._axes)}) since the saved state: "
                         "taken from the verified still stretch", int(t[-1]) if len(t) else None)

    def wait_refit(self) -> None:
        """Block until the running refit, and a verified window waiting for it, have landed
        (tests and end of replay)."""
        while self._pending is not None:
            self._land_pending()
            self._poll_refit()
