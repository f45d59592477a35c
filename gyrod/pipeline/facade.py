"""The pipeline's facade (:class:`Pipeline`): the stages built on one shared state, and the
interface the daemon, the fusion, the sinks and the tests use."""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.pipeline.active import ActiveStage
from gyrod.pipeline.gate import InputGate
from gyrod.pipeline.lifecycle import Refits
from gyrod.pipeline.records import (
    BiasSource,
    ModelSource,
    Notice,
    OutputBlock,
    OutputMode,
    PipelineCounters,
    PipelineSettings,
    PipelineState,
)
from gyrod.pipeline.saved_state import SavedStates
from gyrod.pipeline.shared import SharedState
from gyrod.pipeline.steady import SteadyState
from gyrod.pipeline.warmup_stage import WarmupStage, new_guard
from gyrod.ring import RingBuffer
from gyrod.samples import ALL_AXES, SampleBlock, axes_name, check_axes
from gyrod.timing import Timing
from gyrod.warmup import Stretch, WarmupGuard


class Pipeline:
    """Feed :meth:`process` consecutive :class:`SampleBlock` s; see the package docstring.

    ``saved``: a state from :meth:`export_state` (this run's or an earlier one's) to start
    from; one that does not match is logged and ignored (fresh warm-up)."""

    def __init__(self, settings: PipelineSettings, saved: dict[str, Any] | None = None) -> None:
        self.settings = settings
        axes = None if settings.axes is None else check_axes(settings.axes)
        s = self._s = SharedState(settings, RingBuffer(settings.ring_capacity), new_guard(settings, axes or ALL_AXES),
                                  axes)
        self._refits = Refits(s)
        self._saved = SavedStates(s, self._refits)
        self._gate = InputGate(s, self._refits)
        self._warmup = WarmupStage(s, self._gate, self._refits, to_active=self._filter)
        self._active = ActiveStage(s, self._gate, self._refits, self._saved, to_warmup=self._warm_up)
        self._steady = SteadyState(s, self._gate, self._refits)
        self._saved_pending: dict[str, Any] | None = None
        if saved is not None and axes is None:
            self._saved_pending = saved  # loaded by set_axes
        elif saved is not None:
            self._saved.load(saved)

    def _filter(self, b: SampleBlock, usable: npt.NDArray[np.bool_],
                clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        """The rest of a warm-up block once a model is in force: to the active stage."""
        return self._active.run(b, usable, clean)

    def _warm_up(self, b: SampleBlock, clean: npt.NDArray[np.float64]) -> OutputBlock | None:
        """A block the active stage hands back (the model was dropped): to the warm-up stage."""
        return self._warmup.run(b, clean)

    def set_axes(self, axes: tuple[int, ...]) -> None:
        """The axes the input measures, once, before the first block (settings with
        ``axes=None``): the warm-up watches those, the methods are built for those, and a
        saved state given to the constructor is loaded now.  ValueError for invalid axes or
        when they differ from the axes already set."""
        axes = check_axes(axes)
        if self._s.axes is not None:
            if axes != self._s.axes:
                raise ValueError(f"the pipeline filters axes {axes_name(self._s.axes)}; "
                                 f"cannot change to {axes_name(axes)}")
            return
        self._s.set_axes(axes, new_guard(self.settings, axes))
        saved, self._saved_pending = self._saved_pending, None
        if saved is not None:
            self._saved.load(saved)

    # -- the samples --------------------------------------------------------------------------
    def process(self, block: SampleBlock) -> OutputBlock | None:
        """Validate, buffer and filter one block; returns the output samples (unmodelled in
        warm-up, filtered once a model is in force; None for an empty block or when every
        sample was rejected)."""
        if len(block) == 0:
            return None
        if self._s.axes is None:
            raise ValueError("Pipeline.set_axes must be called before the first block")
        if self._steady.ready():
            out = self._steady.block(block)
            if out is not None:
                return out
        admitted = self._gate.admit(block)
        if admitted is None:
            return None
        b, usable, clean = admitted
        if self._s.state is PipelineState.WARMUP:
            return self._warmup.run(b, clean)
        return self._active.run(b, usable, clean)

    @property
    def steady_state(self) -> SteadyState:
        """The compiled steady state's entry points (:class:`gyrod.pipeline.steady.SteadyState`:
        its ``fast`` is the compiled state in use, or None), for the compiled path."""
        return self._steady

    # -- life cycle -------------------------------------------------------------------------
    def finish(self) -> str | None:
        """End of input (a replay): a warm-up that did not complete says why, once.
        Returns the reason (None when ACTIVE)."""
        if self._s.state is PipelineState.WARMUP:
            self._warmup.cannot_complete(ended=True)
        return self._warmup.reason

    def export_state(self) -> dict[str, Any] | None:
        """The model, bias and filter state in force as JSON-able data (None while no
        model is in force).  Start a later pipeline from it with ``Pipeline(settings,
        saved=state)``.  ``model_version``, ``t_us`` and ``model_source`` are diagnostics
        for a reader of the file: loading does not use them."""
        return self._saved.export()

    def wait_refit(self) -> None:
        """Block until the running refit, and a verified window waiting for it, have landed
        (tests and end of replay)."""
        self._refits.wait()

    def close(self) -> None:
        """Stop the refit worker (see :meth:`gyrod.pipeline.lifecycle.Refits.close`)."""
        self._refits.close()

    def pop_notices(self) -> list[Notice]:
        """The notices since the last call, oldest first."""
        return self._s.notices.pop()

    # -- what the pipeline is doing (read by the daemon, the sinks, the tests) ------------------
    @property
    def notices(self) -> deque[Notice]:
        """The notices not yet popped, oldest first (at most ``MAX_NOTICES``)."""
        return self._s.notices.kept

    @property
    def counters(self) -> PipelineCounters:
        """Every input defect and output sample, by name (:class:`PipelineCounters`)."""
        return self._s.counters

    @property
    def state(self) -> PipelineState:
        """WARMUP until a model is in force, then ACTIVE (WARMUP again when a saved state's rate did not match)."""
        return self._s.state

    @property
    def mode(self) -> OutputMode:
        """What the output is now."""
        return self._s.mode

    @property
    def bias_source(self) -> BiasSource:
        """Where the bias the unmodelled output removes comes from (meaningful in warm-up)."""
        return self._s.bias_source

    @property
    def model_source(self) -> ModelSource:
        """Where the model in force came from."""
        return self._s.model_source

    @property
    def provisional(self) -> bool:
        """The model in force is provisional (saved, or a short stretch): the guard keeps watching."""
        return self._s.provisional

    @property
    def model_version(self) -> int:
        """Incremented whenever a (re)identification puts models in force."""
        return self._s.model_version

    @property
    def methods(self) -> list[Any]:
        """The methods in force, one per present axis (empty before a model)."""
        return self._s.methods

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The axes the input measures (None until :meth:`set_axes`)."""
        return self._s.axes

    @property
    def ring(self) -> RingBuffer:
        """The newest samples (t_us, rate_rad_s, NaN = unusable): the identification and refit windows."""
        return self._s.ring

    @property
    def guard(self) -> WarmupGuard:
        """The warm-up guard watching the present axes for still stretches."""
        return self._s.guard

    @property
    def rate_hz(self) -> float:
        """The input's nominal sample rate, Hz (0.0 before a model)."""
        return self._s.rate_hz

    @property
    def period_us(self) -> int:
        """The input's nominal sample period, us (0 before a model)."""
        return self._s.period_us

    @property
    def timing(self) -> Timing | None:
        """The input's timing, from the identification window or the saved state (None before)."""
        return self._s.timing

    @property
    def reference_std(self) -> npt.NDArray[np.float64]:
        """Per axis (3), rad/s: the noise of the window the model was identified on (0 absent)."""
        return self._s.reference_std

    @property
    def last_t_us(self) -> int | None:
        """The last good sample's sensor time, us (None before the first and after a clock restart)."""
        return self._s.last_t_us

    @property
    def warmup_start_us(self) -> int | None:
        """The sensor time the current warm-up started at, us (None outside one)."""
        return self._s.warmup_start_us

    @property
    def next_refit_us(self) -> int:
        """The sensor time at or after which the next periodic refit falls due."""
        return self._s.next_refit_us

    @property
    def last_window(self) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]] | None:
        """(t_us, rate_rad_s (n, 3), NaN = unusable) of the window the models in force came from."""
        return self._s.last_window

    @property
    def last_stretch(self) -> Stretch | None:
        """The still stretch the last warm-up identification used (None before one / from a saved state)."""
        return self._s.last_stretch

    @property
    def warmup_reason(self) -> str | None:
        """Why the warm-up cannot complete (None while it can, or once it has)."""
        return self._warmup.reason

    @property
    def warmup_min_s(self) -> float:
        """The shortest still stretch motion may end and still be identified on, s."""
        return self._warmup.min_s

    @property
    def warmup_progress(self) -> float:
        """Fraction of the warm-up covered by the current still stretch (1.0 once ACTIVE)."""
        return self._warmup.progress

    @property
    def runtime_bias(self) -> Any:
        """The run-time bias estimate of the unmodelled output
        (:class:`gyrod.estimators.runtime_bias.RuntimeBiasState`, None before the first warm-up sample)."""
        return self._s.runtime_bias

    @property
    def saved_bias_rad_s(self) -> npt.NDArray[np.float64] | None:
        """A saved state's bias per present axis where that state is not usable as a model."""
        return self._s.saved_bias_rad_s
