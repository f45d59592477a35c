"""The state the pipeline's stages share (:class:`SharedState`): one explicit record, so
that no stage reaches into another's.

What it holds: the settings, the axes, the ring buffer, the warm-up guard, the counters and
notices, the life-cycle state, the methods in force (with the compiled steady state that may
hold part of their state), the input's timing and count clock, the last good sample time,
the refit schedule, and where the model and the unmodelled output's bias came from.  The
stages (:mod:`~gyrod.pipeline.gate`, :mod:`~gyrod.pipeline.warmup_stage`,
:mod:`~gyrod.pipeline.active`, :mod:`~gyrod.pipeline.lifecycle`,
:mod:`~gyrod.pipeline.saved_state`) each keep only their own bookkeeping besides.

The filters: between blocks of the compiled steady state
(:class:`gyrod.hotpath.active_host.MsRateFastPath`) part of their state lives in the
compiled path's arrays.  :meth:`SharedState.filters` hands it back first, so a stage that
runs, restarts, swaps, rebiases or exports a filter gets it through that accessor;
:attr:`SharedState.methods` is the list as it stands (its identity, the models' parameters and
biases, which the compiled path keeps in the filters' own arrays), for the compiled call
itself and for readers that change nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.runtime_bias import RuntimeBiasState
from gyrod.pipeline.notices import Notices
from gyrod.pipeline.records import (
    COUNTED,
    REJECT,
    BiasSource,
    ModelSource,
    OutputMode,
    PipelineCounters,
    PipelineSettings,
    PipelineState,
    Severity,
)
from gyrod.ring import RingBuffer
from gyrod.samples import ALL_AXES
from gyrod.timing import ClockState, Timing
from gyrod.warmup import Stretch, WarmupGuard

if TYPE_CHECKING:
    from gyrod.hotpath.active_host import MsRateFastPath


@dataclass(eq=False, slots=True)
class SharedState:
    """The pipeline's shared state (sensor time in us, rates in rad/s); see the module
    docstring.  ``axes`` None until the source tells them (``present`` is then all three)."""

    settings: PipelineSettings
    ring: RingBuffer
    guard: WarmupGuard
    #: the axes the input measures (None until :meth:`gyrod.pipeline.Pipeline.set_axes`)
    axes: tuple[int, ...] | None = None
    #: the axes the per-block paths filter (``axes``, or all three before they are known)
    present: tuple[int, ...] = field(init=False)
    full: bool = field(init=False)  #: present is all three axes
    counters: PipelineCounters = field(default_factory=PipelineCounters)
    notices: Notices = field(default_factory=Notices)
    state: PipelineState = PipelineState.WARMUP
    #: MsRateFastPath while ms-rate runs every present axis compiled (see :meth:`set_methods`)
    fast: MsRateFastPath | None = None
    #: (position in methods, axis) of methods with a rest decision; positions of those that may track lines
    rest_axes: tuple[tuple[int, int], ...] = ()
    vib_axes: tuple[int, ...] = ()
    rate_hz: float = 0.0
    period_us: int = 0
    #: the input's timing, from the identification window or the saved state (None before)
    timing: Timing | None = None
    clock: ClockState | None = None  #: the count clock (arrival timing), None = anchor anew
    reference_std: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    #: the last good sample's time (None before the first, and after a clock restart)
    last_t_us: int | None = None
    warmup_start_us: int | None = None
    next_refit_us: int = 0
    model_version: int = 0  #: incremented whenever a (re)identification puts models in force
    #: (t_us, rate_rad_s (n, 3), NaN = unusable) of the window the models in force came from
    last_window: tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None = None
    #: the still stretch the last warm-up identification used (None before one / from a saved state)
    last_stretch: Stretch | None = None
    model_source: ModelSource = ModelSource.NONE
    #: the model in force is provisional (saved, or a short stretch): the guard keeps watching
    provisional: bool = False
    #: False from loading a saved state until the input's rate is checked
    rate_checked: bool = True
    #: the run-time bias estimate of the unmodelled output (created with the first warm-up sample)
    runtime_bias: RuntimeBiasState | None = None
    #: a saved state's bias per present axis, where that state is not usable as a model
    #: (rejected for its sensor or its rate): where the run-time estimate starts
    saved_bias_rad_s: npt.NDArray[np.float64] | None = None
    _methods: list[Any] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.present = self.axes or ALL_AXES
        self.full = self.present == ALL_AXES

    def set_axes(self, axes: tuple[int, ...], guard: WarmupGuard) -> None:
        """The axes the input measures (checked by the caller) and the guard that watches them."""
        self.axes = self.present = axes
        self.full = axes == ALL_AXES
        self.guard = guard

    @property
    def present_axes(self) -> tuple[int, ...]:
        """The axes the input measures, which must be set by now (ValueError otherwise)."""
        if self.axes is None:
            raise ValueError("Pipeline.set_axes must be called before the first block")
        return self.axes

    def all_usable(self, usable: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Per sample (``usable`` (n, 3)): every present axis usable."""
        cols = usable if self.full else usable[:, list(self.present)]
        return np.asarray(cols.all(axis=1))

    # -- the filters ------------------------------------------------------------------------
    @property
    def methods(self) -> list[Any]:
        """The methods in force, one per present axis, as they stand (see the module docstring:
        not for running, restarting or changing them)."""
        return self._methods

    def filters(self) -> list[Any]:
        """The methods in force, their whole state in the Python objects (the compiled steady
        state hands back what it keeps between its calls): for the Python path, a restart,
        a refit landing, a rebias, an export."""
        if self.fast is not None:
            self.fast.sync_out()
        return self._methods

    def set_methods(self, methods: list[Any]) -> None:
        """Put ``methods`` in force and note what their outputs can flag (read per block);
        with ``ms-rate`` on every present axis the steady state runs compiled
        (:class:`gyrod.hotpath.active_host.MsRateFastPath`) unless
        ``settings.compiled_steady_state`` is off."""
        self.filters()
        self._methods = methods
        present = self.present
        self.fast = None
        if self.settings.compiled_steady_state and methods and all(
                getattr(m, "name", None) == "ms-rate" for m in methods):
            from gyrod.hotpath.active_host import MsRateFastPath  # noqa: PLC0415 (ms-rate's kernels are loaded)

            self.fast = MsRateFastPath(tuple(present), int(COUNTED | REJECT))
        self.rest_axes = tuple((k, a) for k, (a, m) in enumerate(zip(present, methods, strict=False))
                               if getattr(m, "has_rest_decision", False))
        self.vib_axes = tuple(k for k, m in enumerate(methods) if getattr(m, "tracks_vibration", True))

    def restart_filters(self) -> None:
        """Keep the model, forget the dynamic state (a long gap, a clock restart, a load)."""
        for m in self.filters():
            m.restart()

    def schedule_refit(self, from_us: int) -> None:
        """The next periodic refit falls due ``refit_s`` after ``from_us`` (sensor time, us)."""
        self.next_refit_us = from_us + int(self.settings.refit_s * 1e6)

    def set_timing(self, timing: Timing, rate_hz: float, period_us: int) -> None:
        """The input's timing and nominal rate from now on; the count clock anchors anew."""
        self.rate_hz, self.period_us = rate_hz, period_us
        self.timing, self.clock = timing, None

    # -- what the output is -----------------------------------------------------------------
    def notice(self, severity: Severity, text: str, t_us: int | None = None) -> None:
        """Log ``text`` once and keep it for the daemon; ``t_us`` the sensor time it refers to
        (default: the last good sample's, 0 before one)."""
        if t_us is None:
            t_us = self.last_t_us if self.last_t_us is not None else 0
        self.notices.say(severity, text, t_us)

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
