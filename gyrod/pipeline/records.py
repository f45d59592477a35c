"""The pipeline's records: its settings, its counters, its output block, its notices and
the enums that say what the output is (what the sinks, the daemon and the stages read).

Also the flag bits the stages set and test, as the ``uint32`` the sample arrays hold."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.estimators.methods import DEFAULT_METHOD
from gyrod.estimators.runtime_bias import RuntimeBiasSettings
from gyrod.samples import ALL_AXES, REJECT_MASK, SATURATED_ANY, SampleFlag
from gyrod.warmup import DEFAULT_SENSOR

#: the flag bits, as the uint32 the arrays hold
OUT_OF_ORDER = np.uint32(SampleFlag.OUT_OF_ORDER)
DUPLICATE = np.uint32(SampleFlag.DUPLICATE)
NOT_FINITE = np.uint32(SampleFlag.NOT_FINITE)
SATURATED = np.uint32(SATURATED_ANY)
REJECT = np.uint32(REJECT_MASK)
#: the defects the input checks count (:class:`PipelineCounters`)
COUNTED = np.uint32(OUT_OF_ORDER | DUPLICATE | NOT_FINITE | SATURATED)
GAP_BEFORE = np.uint32(SampleFlag.GAP_BEFORE)
DROPPED = np.uint32(SampleFlag.DROPPED)
STILL = tuple(np.uint32(SampleFlag.still(a)) for a in range(3))
SATURATED_AXIS = tuple(np.uint32(SampleFlag.saturated(a)) for a in range(3))
SAVED_MODEL = np.uint32(SampleFlag.SAVED_MODEL)
VIBRATION = np.uint32(SampleFlag.VIBRATION)
UNMODELLED = np.uint32(SampleFlag.UNMODELLED)
RUNTIME_BIAS = np.uint32(SampleFlag.RUNTIME_BIAS)
SAVED_BIAS = np.uint32(SampleFlag.SAVED_BIAS)


class PipelineState(enum.Enum):
    WARMUP = "warmup"
    ACTIVE = "active"


class ModelSource(enum.Enum):
    """Where the model in force came from."""

    NONE = "none"  #: no model yet (warm-up)
    FRESH = "fresh"  #: identified on a still stretch of this run
    SAVED = "saved"  #: loaded from a saved state, not yet re-verified in this run


class OutputMode(enum.Enum):
    """What the output is now (the status line, the summary's share of samples per mode,
    NAMED_VALUE_FLOAT ``out_mode``: the value in brackets)."""

    UNMODELLED = "unmodelled"  #: (2) no model yet: measured minus the best bias known (flag UNMODELLED)
    SAVED_MODEL = "saved_model"  #: (1) filtered with a saved state's model, not yet re-verified (SAVED_MODEL)
    FILTERED = "filtered"  #: (0) filtered with a model identified in this run


class BiasSource(enum.Enum):
    """Where the bias the unmodelled output removes comes from."""

    NONE = "none"  #: nothing known yet: the output is the measurement
    SAVED = "saved_state"  #: a saved state's bias (the state is not usable as a model here)
    RUNTIME = "runtime"  #: learned from this run's stillness (flag RUNTIME_BIAS)


class Severity(enum.IntEnum):
    """Notice severities, MAVLink's MAV_SEVERITY values."""

    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True, slots=True)
class Notice:
    """A one-line message for the operator (sent as STATUSTEXT, logged in rerun's
    health/events by :meth:`gyrod.outputs.rerun_sink.RerunSink.log_notices`); ``t_us`` the
    sensor time it refers to."""

    severity: Severity
    text: str
    t_us: int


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
    #: the steady state of ms-rate in one compiled call per block (same output; off: the
    #: Python path for every block, the reference the tests compare with)
    compiled_steady_state: bool = True
    sensor: str = DEFAULT_SENSOR
    warmup_min_s: float = 15.0  # at most warmup_s (clamped)
    #: the axes the input measures (ascending indices, (0,) = x only); None: the source tells
    #: them later, through :meth:`Pipeline.set_axes` before the first block
    axes: tuple[int, ...] | None = ALL_AXES
    #: the run-time bias estimate behind the output before a model exists
    runtime_bias: RuntimeBiasSettings = field(default_factory=RuntimeBiasSettings)


@dataclass(slots=True)
class PipelineCounters:
    """Every input defect the pipeline sees, by name (samples unless said otherwise)."""

    samples_in: int = 0
    samples_out: int = 0
    unmodelled_out: int = 0  # of samples_out: output before a model existed (OutputMode.UNMODELLED)
    saved_model_out: int = 0  # of samples_out: filtered with a saved state's model (OutputMode.SAVED_MODEL)
    warmup_samples: int = 0
    not_finite: int = 0
    saturated: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    gaps: int = 0  # events
    samples_missing: int = 0
    time_resets: int = 0  # events
    rewarmups: int = 0  # events: the warm-up started over (a saved state whose rate did not match)
    warmup_motion: int = 0  # events: segments judged moving during warm-up
    warmup_stretches_discarded: int = 0  # events: still stretches shorter than warmup_min_s ended by motion
    warmup_short: int = 0  # events: identified on a stretch ended by motion / a gap (provisional model)
    restarts_after_gap: int = 0  # events: long gaps bridged by restarting the filters (model kept)
    saved_state_loaded: int = 0  # 1 when the run started from a saved state
    saved_state_rejected: int = 0  # events: a saved state that did not match was ignored
    models_verified: int = 0  # events: a provisional model replaced from a verified still stretch
    bias_doubts: int = 0  # events: a still-looking refit window output as a constant rate (see _doubt_bias)
    refits: int = 0  # events
    refits_skipped_motion: int = 0  # events
    refits_skipped_busy: int = 0  # events: the previous refit was still running (replay at max speed)
    refits_failed: int = 0  # events: identification raised; the model in force was kept

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}



@dataclass(frozen=True, slots=True)
class OutputBlock:
    """Output samples, column-wise, length n: filtered (ACTIVE) or unmodelled (WARMUP,
    flagged ``UNMODELLED``).

    ``raw_rad_s`` / ``rate_rad_s`` (n, 3): input and compensated rates (NaN throughout for an
    axis the input does not measure); ``flags`` the input flags plus ``DROPPED`` where any
    present axis did not enter its filter (or, unmodelled, the run-time bias estimate); ``axes``
    the per-axis method diagnostics (:class:`~gyrod.estimators.filtering.AxisOutput`; unmodelled:
    the bias removed, alpha 1, no innovation, no rest decision), x, y, z, ``None`` for an absent
    axis."""

    t_us: npt.NDArray[np.int64]
    seq: npt.NDArray[np.int64]
    raw_rad_s: npt.NDArray[np.float64]
    rate_rad_s: npt.NDArray[np.float64]
    temp_c: npt.NDArray[np.float64]
    flags: npt.NDArray[np.uint32]
    axes: tuple[AxisOutput | None, AxisOutput | None, AxisOutput | None]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    @property
    def present(self) -> tuple[int, ...]:
        """The axes this block carries (indices 0..2 whose ``axes`` entry is not None)."""
        return tuple(a for a in ALL_AXES if self.axes[a] is not None)

    def take(self, index: npt.NDArray[Any]) -> OutputBlock:
        """The samples at ``index`` (a boolean mask or integer indices), diagnostics too."""
        axes = tuple(None if ax is None else AxisOutput(*(getattr(ax, f)[index] for f in AxisOutput.__slots__))
                     for ax in self.axes)
        return OutputBlock(self.t_us[index], self.seq[index], self.raw_rad_s[index], self.rate_rad_s[index],
                           self.temp_c[index], self.flags[index], (axes[0], axes[1], axes[2]))

    def filtered(self) -> OutputBlock:
        """The samples a model filtered (those not flagged ``UNMODELLED``)."""
        return self.take((self.flags & UNMODELLED) == 0)

    @staticmethod
    def concat(parts: list[OutputBlock]) -> OutputBlock:
        if len(parts) == 1:
            return parts[0]
        def cat(name: str) -> Any:
            return np.concatenate([getattr(p, name) for p in parts])

        axes: list[AxisOutput | None] = []
        for a in range(3):
            got = [x for p in parts if (x := p.axes[a]) is not None]
            axes.append(AxisOutput.concat(got) if got else None)
        return OutputBlock(cat("t_us"), cat("seq"), cat("raw_rad_s"), cat("rate_rad_s"), cat("temp_c"), cat("flags"),
                           (axes[0], axes[1], axes[2]))



def joined(parts: list[OutputBlock | None]) -> OutputBlock | None:
    """The parts of a block's output that exist, in order, as one output block (None when
    none does)."""
    got = [p for p in parts if p is not None]
    return OutputBlock.concat(got) if got else None


def measured_where_unusable(rate: npt.NDArray[np.float64], raw: npt.NDArray[np.float64],
                            flags: npt.NDArray[np.uint32], usable: npt.NDArray[np.bool_],
                            present: tuple[int, ...]) -> None:
    """Where a present axis's sample did not enter the filter (or the run-time estimate) the
    output is what was measured, not a prediction (a band model's runs off over a stretch of
    them: -1466 deg/s in a 2 s saturation), which HIGHRES_IMU would send as measured: a
    saturated axis carries the sensor's railed reading (the rate is at least that), a value
    that is not finite NaN (HIGHRES_IMU clears the axis's bit); DROPPED and the defect bits
    say which.  Changes ``rate`` (n, 3) in place."""
    for a in present:
        bad = ~usable[:, a]
        railed = bad & ((flags & SATURATED_AXIS[a]) != 0) & np.isfinite(raw[:, a])
        rate[bad, a] = np.nan
        rate[railed, a] = raw[railed, a]
