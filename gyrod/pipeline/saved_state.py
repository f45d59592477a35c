"""The saved state: the model, bias and filter state in force as JSON-able data
(:meth:`SavedStates.export`), and a later run started from it (:meth:`SavedStates.load`).

A matching state (method, sensor, axes; the rate is checked on the first samples, within
``RATE_TOLERANCE``: by the intervals for device-timed input, by the count over
``RATE_CHECK_ARRIVAL_S`` for host-stamped input) makes the pipeline ACTIVE from its first
sample, the methods restarted (model and bias kept, dynamic state forgotten), the model
provisional until a verified still stretch replaces it.  A state that does not match is
rejected with one notice, nothing raised whatever its content: the pipeline warms up fresh,
with the state's bias, where it has one, as the unmodelled output's starting estimate.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.methods import method_from_state
from gyrod.pipeline.lifecycle import Refits
from gyrod.pipeline.records import ModelSource, PipelineState, Severity
from gyrod.pipeline.shared import SharedState
from gyrod.samples import axes_name
from gyrod.timing import HOLD_MIN_US, Timing, TimingKind, within_rate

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
#: what a saved state that does not load raises while it is read
_MALFORMED = (KeyError, TypeError, ValueError, AttributeError, IndexError, OverflowError)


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


class _Rejected(Exception):
    """A saved state that does not match this run; the message says why."""


class SavedStates:
    """The saved state: export, load or reject, the rate check on the first samples, and the
    bias of a state that is not usable as a model (where the unmodelled output's run-time
    estimate starts)."""

    def __init__(self, shared: SharedState, refits: Refits) -> None:
        self.s = shared
        self.refits = refits
        #: the first intervals of the input while a saved rate is checked (by count for
        #: arrival timing: first time, samples counted, last time counted, us)
        self._rate_probe: list[int] = []

    def export(self) -> dict[str, Any] | None:
        """The model, bias and filter state in force as JSON-able data (None while no model is
        in force).  ``model_version``, ``t_us`` and ``model_source`` are diagnostics for a
        reader of the file: :meth:`load` does not use them."""
        s = self.s
        if s.state is not PipelineState.ACTIVE or not s.methods:
            return None
        filters = s.filters()
        return {
            "format": STATE_FORMAT, "version": STATE_VERSION,
            "method": s.settings.method, "sensor": s.settings.sensor,
            "gyro_axes": axes_name(s.present_axes),
            "rate_hz": s.rate_hz, "period_us": s.period_us,
            "timing": None if s.timing is None else _timing_dict(s.timing),
            "model_version": s.model_version, "t_us": s.last_t_us,
            "model_source": s.model_source.value,
            "reference_std_rad_s": [float(x) for x in s.reference_std],
            "axes": [m.get_state() for m in filters],
        }

    def _reject(self, why: str) -> None:
        """Count a rejected state and say why (the pipeline warms up fresh)."""
        self.s.counters.saved_state_rejected += 1
        self.s.notice(Severity.WARNING, f"saved state ignored: {why}; warming up fresh")

    def load(self, saved: dict[str, Any]) -> None:
        """Put a saved state in force, or reject it (one notice, fresh warm-up): whatever its
        content, nothing is raised."""
        s = self.s
        st = s.settings
        try:
            rate_hz, period_us, timing, ref, methods = self._read(saved)
        except _Rejected as e:
            self._reject(str(e))
            return
        s.set_methods(methods)
        s.set_timing(timing, rate_hz, period_us)
        s.reference_std = ref
        s.restart_filters()
        self.refits.rehearse()  # a restart from a saved state refits minutes later like any run
        s.state = PipelineState.ACTIVE
        s.model_source = ModelSource.SAVED
        s.provisional = True
        s.model_version += 1
        s.counters.saved_state_loaded = 1
        self._rate_probe = []
        s.rate_checked = False
        check = (f"the count over the first {RATE_CHECK_ARRIVAL_S:g} s shows that rate (host timestamps)"
                 if timing.kind is TimingKind.ARRIVAL else
                 f"the first {RATE_CHECK_INTERVALS} intervals show that rate")
        s.notice(Severity.INFO, f"loaded a saved state ({st.method}, {st.sensor}, {rate_hz:.3g} Hz): filtering "
                 f"from the first sample once {check}; the next verified still stretch replaces the model")

    def _read(self, saved: Any) -> tuple[float, int, Timing, npt.NDArray[np.float64], list[Any]]:
        """A saved state's rate (Hz), sample period (us), timing, noise levels (3, rad/s) and
        methods, when it matches this run; _Rejected (why) otherwise."""
        s = self.s
        st = s.settings
        if not isinstance(saved, dict):
            raise _Rejected("not a JSON object")
        try:
            if saved.get("format") != STATE_FORMAT or saved.get("version") != STATE_VERSION:
                raise _Rejected(f"not a {STATE_FORMAT} version {STATE_VERSION} state")
            if saved.get("method") != st.method:
                raise _Rejected(f"it is for method {saved.get('method')!r}, this run uses {st.method!r}")
            present = s.present_axes
            saved_axes = saved.get("gyro_axes", "xyz")  # states written before the axes key: three axes
            if saved_axes != axes_name(present):
                raise _Rejected(f"it is for gyro axes {saved_axes}, this input measures {axes_name(present)}")
            if saved.get("sensor") != st.sensor:
                self._saved_bias_from(saved.get("axes"))
                raise _Rejected(f"it is for sensor {saved.get('sensor')!r}, this run uses {st.sensor!r}")
            rate_hz = float(saved["rate_hz"])
            period_us = int(saved["period_us"])
            timing = _timing_from(saved.get("timing"), rate_hz, period_us)
            ref = np.array(saved["reference_std_rad_s"], np.float64)
            axes = saved["axes"]
            if not (bool(np.isfinite(rate_hz)) and 0 < period_us <= MAX_SAVED_PERIOD_US
                    and abs(rate_hz * period_us / 1e6 - 1.0) <= RATE_TOLERANCE):
                raise _Rejected("its rate and sample period are malformed")
            if not (ref.shape == (3,) and bool(np.isfinite(ref).all()) and bool((ref >= 0).all())):
                raise _Rejected("its noise levels are malformed")
            if not (isinstance(axes, list) and len(axes) == len(present) and all(isinstance(x, dict) for x in axes)):
                raise _Rejected(f"its axes are not {len(present)} objects")
            methods = [method_from_state(st.method, axes[k]) for k in range(len(present))]
        except _MALFORMED as e:
            raise _Rejected(f"it does not load ({type(e).__name__}: {e})") from None
        return rate_hz, period_us, timing, ref, methods

    def _saved_bias_from(self, axes: Any) -> None:
        """:meth:`_keep_saved_bias` of a saved state's axis states (this run's method), when
        they load; nothing otherwise."""
        s = self.s
        if not (isinstance(axes, list) and len(axes) == len(s.present_axes) and all(isinstance(x, dict) for x in axes)):
            return
        try:
            methods = [method_from_state(s.settings.method, x) for x in axes]
        except _MALFORMED:
            return
        self._keep_saved_bias(methods)

    def _keep_saved_bias(self, methods: list[Any]) -> None:
        """A saved state's methods (one per present axis) that are not used as a model: their
        biases, where every one has a finite one, start the run-time estimate."""
        biases = [getattr(m, "bias_rad_s", None) for m in methods]
        if biases and all(b is not None and bool(np.isfinite(b)) for b in biases):
            self.s.saved_bias_rad_s = np.array(biases, np.float64)

    def check_rate(self, t_us: npt.NDArray[np.int64]) -> bool:
        """Collect the first intervals; False (and a fresh warm-up) when they say the rate
        differs from the saved state's by more than ``RATE_TOLERANCE``.  A state from
        arrival-timed input is checked by count instead (:meth:`_check_count`)."""
        s = self.s
        if s.timing is not None and s.timing.kind is TimingKind.ARRIVAL:
            return self._check_count(t_us)
        probe = self._rate_probe
        prev = s.last_t_us
        for t in t_us[: RATE_CHECK_INTERVALS + 1].tolist():
            if prev is not None and t > prev:
                probe.append(t - prev)
            prev = t
        if len(probe) < RATE_CHECK_INTERVALS:
            return True
        measured_hz = 1e6 / float(np.median(probe[:RATE_CHECK_INTERVALS]))
        self._rate_probe = []
        s.rate_checked = True
        if abs(measured_hz / s.rate_hz - 1.0) <= RATE_TOLERANCE:
            return True
        return self._rate_wrong(f"the input runs at {measured_hz:.4g} Hz")

    def _check_count(self, t_us: npt.NDArray[np.int64]) -> bool:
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
        self.s.rate_checked = True
        if within_rate(measured_hz, self.s.rate_hz, RATE_TOLERANCE + ARRIVAL_LATENESS_S / span_s):
            return True
        return self._rate_wrong(f"the input runs at {measured_hz:.4g} Hz (counted over {span_s:.1f} s)")

    def _rate_wrong(self, measured: str) -> bool:
        self.s.counters.saved_state_loaded = 0  # loaded, then rejected: the run did not start from it
        self._reject(f"it is for {self.s.rate_hz:.4g} Hz, {measured}")
        self._restart_warmup()
        return False

    def _restart_warmup(self) -> None:
        """The saved state's model is dropped (its rate did not match): a fresh warm-up, the
        state's bias kept as the best known for the unmodelled output."""
        s = self.s
        if s.model_source is ModelSource.SAVED and s.runtime_bias is None:
            self._keep_saved_bias(s.methods)
        s.state = PipelineState.WARMUP
        s.set_methods([])
        s.model_source = ModelSource.NONE
        self.refits.drop()  # a refit of the old filters must not land in the new ones
        s.provisional = False
        s.ring.clear()
        s.guard.reset()
        s.warmup_start_us = None
        s.counters.rewarmups += 1
