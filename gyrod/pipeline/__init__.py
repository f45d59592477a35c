"""The sample pipeline: validation, guarded warm-up, per-axis filtering, gaps, saved state
and re-identification.

Pure sensor-time logic: no I/O, no wall clock.  The daemon feeds it whatever blocks
arrived and hands the :class:`OutputBlock` to its sinks.

Life cycle (sensor time):

* **WARMUP**: samples go into the ring buffer and through the warm-up guard
  (:class:`gyrod.warmup.WarmupGuard`), and every one is output *unmodelled*: the measurement
  minus the best bias known (:mod:`gyrod.estimators.runtime_bias`: Fusion's run-time estimate,
  started at a saved state's bias where one exists that is not usable as a model, else at 0),
  flagged ``UNMODELLED`` (plus ``RUNTIME_BIAS`` once this run's stillness has taught the
  estimate, ``SAVED_BIAS`` while it is still the saved state's).  The guard tests every segment
  (>= 1 s and >= 8 samples) for stillness; motion is never identified as noise.  The
  warm-up completes at the first sample at which a verified still stretch covers
  ``warmup_s`` with at least ``MIN_WINDOW`` usable samples per axis, or, when motion (or a
  long gap) ends a stretch of at least ``warmup_min_s``, at the sample where that is seen:
  each axis's method is built from the stretch (:func:`gyrod.estimators.methods.make_method`)
  at that exact sample, whatever the block boundaries, and the state becomes ACTIVE (the
  output changes there by the change of the bias removed, and the method's own smoothing).
  A warm-up that cannot complete (the replay ended, or a live input has not completed after
  ``STALL_WARMUPS`` x ``warmup_s``) says why once (:attr:`Pipeline.warmup_reason`, a log
  line, a :class:`Notice`) and goes on outputting unmodelled samples.
* **ACTIVE**: every sample is filtered and output.  Every ``refit_s`` seconds (counted from
  the identification, or from the first sample after a saved-state load or a clock
  restart) the newest ``refit_window`` samples of the ring buffer are tested for stillness
  (:func:`is_still`); a still window is identified on a worker thread and the new model
  is swapped in at the start of a later block (``swap``: the filter state carries over,
  so the output does not jump).  While the model in force is **provisional** (from a
  saved state, or from a stretch shorter than ``warmup_s``) the guard keeps watching, and
  the first complete still stretch it verifies replaces the model (a refit from it; while
  the worker is busy its window waits, the sample path never does).

Saved state (:meth:`Pipeline.export_state`, ``Pipeline(settings, saved=state)``): a
matching state (method, sensor; the rate is checked on the first samples, within
``RATE_TOLERANCE``) makes the pipeline ACTIVE from its first sample, the methods restarted
(model and bias kept, dynamic state forgotten).  A state that does not match is logged
once and ignored: the pipeline warms up fresh.

Input checks, each counted under its own name (:class:`PipelineCounters`), none reaching
the filter state or the identification: NaN / inf and saturated axes (output as measured:
NaN, or the railed reading),
time that does not advance (``OUT_OF_ORDER``, dropped), repeated sequence numbers
(``DUPLICATE``, from the decoder, dropped).  A time step over 1.5 nominal periods is a
gap: the method is told how many samples are missing (``skip``) instead of being fed
made-up ones.  A gap longer than ``long_gap_s`` keeps the model in force: every method is
restarted (``AxisMethod.restart``) and the sample after the gap is output, flagged
``GAP_BEFORE``.  A source whose time restarted (``reset_after`` consecutive samples behind
the last good time) is re-anchored the same way (in warm-up: the warm-up starts over).

Axes: the pipeline filters the axes the input measures (``PipelineSettings.axes``, or
:meth:`Pipeline.set_axes` once before the first block when the source learns them from its
data, e.g. a sampler board's fitted channels).  A method, an identification window, a stillness
test and the warm-up statistics exist for each present axis only; the sample records keep three
columns (an absent axis NaN throughout, its :class:`OutputBlock` diagnostics ``None``), and an
absent axis is never counted as a defect.  A saved state records its axes and loads only
into a pipeline with the same ones.

Flags added to output samples: ``STILL_X/Y/Z`` where a method with a rest decision judged
the axis still, ``SAVED_MODEL`` while the model from a saved state is not yet re-verified,
``VIBRATION`` where some axis tracks a vibration line; before a model, ``UNMODELLED``,
``RUNTIME_BIAS``, ``SAVED_BIAS`` (above).  :attr:`Pipeline.mode` is the output's mode now
(:class:`OutputMode`); the counters count the samples output in each.

Stages, each a module of this package sharing one state
(:class:`~gyrod.pipeline.shared.SharedState`: ring, guard, methods, axes, ``last_t_us``,
timing, model source, counters, notices) and handing a block to each other at sample-exact
split points; :class:`Pipeline` (:mod:`~gyrod.pipeline.facade`) builds them and is a thin
facade over them:

* :mod:`~gyrod.pipeline.gate`: the input checks and counts, out-of-order runs and time
  resets, the gap rule and the long-gap rule;
* :mod:`~gyrod.pipeline.warmup_stage`: the guard scan, the unmodelled output, the
  identification;
* :mod:`~gyrod.pipeline.active`: filtering, long gaps, the output flags;
* :mod:`~gyrod.pipeline.steady`: the same, compiled, in the steady state (a block, rows, and
  the compiled path's entry points, reached through :attr:`Pipeline.steady_state`);
* :mod:`~gyrod.pipeline.lifecycle`: the refit worker, the verified refit and rebias;
* :mod:`~gyrod.pipeline.saved_state`: the saved state (export, load, rate check);
* :mod:`~gyrod.pipeline.notices`: the operator's notices;
* :mod:`~gyrod.pipeline.records`: the settings, counters, :class:`OutputBlock`,
  :class:`Notice` and the enums.
"""

from gyrod.pipeline.facade import Pipeline
from gyrod.pipeline.lifecycle import is_still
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

__all__ = ["BiasSource", "ModelSource", "Notice", "OutputBlock", "OutputMode", "Pipeline", "PipelineCounters",
           "PipelineSettings", "PipelineState", "Severity", "is_still"]
