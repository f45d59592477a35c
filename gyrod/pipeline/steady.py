"""The compiled steady state: the pipeline's side of the compiled path.

With ``ms-rate`` on every present axis, the model verified and device timing, the active
stage's work runs compiled (:class:`gyrod.hotpath.active_host.MsRateFastPath`, the shared
state's ``fast``) with the output, counters and state the active stage
(:class:`gyrod.pipeline.active.ActiveStage`) gives: :meth:`SteadyState.fast_block` for a block,
:meth:`SteadyState.process_rows` for rows, and the ``rows_*`` entry points for the compiled
path's fused decode-filter-encode step (:mod:`gyrod.compiled_path`), which reaches them
through ``Pipeline.steady_state``.  Each refuses what needs a decision of the Python path
(nothing changed).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.pipeline.gate import InputGate
from gyrod.pipeline.lifecycle import Refits
from gyrod.pipeline.records import ModelSource, OutputBlock, PipelineState
from gyrod.pipeline.shared import SharedState
from gyrod.samples import SampleBlock
from gyrod.timing import TimingKind


class SteadyState:
    """The compiled steady state's entry points (see the module docstring)."""

    def __init__(self, shared: SharedState, gate: InputGate, refits: Refits) -> None:
        self.s = shared
        self.gate = gate
        self.refits = refits

    @property
    def fast(self) -> Any:
        """The compiled steady state in use (:class:`gyrod.hotpath.active_host.MsRateFastPath`),
        or None (the method is not ``ms-rate`` on every axis, or no model yet)."""
        return self.s.fast

    def ready(self) -> bool:
        """True when the steady state may run compiled (:meth:`block`, :meth:`process_rows`)."""
        s = self.s
        return (s.fast is not None and s.state is PipelineState.ACTIVE and not s.provisional
                and s.rate_checked and s.last_t_us is not None
                and (s.timing is None or s.timing.kind is TimingKind.DEVICE))  # the kernel's gap rule

    def block(self, block: SampleBlock) -> OutputBlock | None:
        """The steady state in one compiled call (:mod:`gyrod.hotpath.active_kernel`): the
        same output, counters and state as the active stage for a block that needs none of its
        decisions; None (nothing changed) for any other block, which then takes the Python
        path."""
        s = self.s
        assert s.fast is not None and s.last_t_us is not None
        if not self._fast_poll():
            return None
        res = s.fast.run(block, s.methods, s.ring, s.last_t_us, s.period_us, s.model_source is ModelSource.SAVED)
        if res is None:
            return None
        rate, flags, outs = res
        self._fast_done(len(block), int(block.t_us[-1]))
        got: list[AxisOutput | None] = [None, None, None]
        for a, ax in zip(s.present_axes, outs, strict=True):
            got[a] = ax
        return OutputBlock(block.t_us, block.seq, block.rate_rad_s, rate, block.temp_c, flags,
                           (got[0], got[1], got[2]))

    def process_rows(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                     flags: npt.NDArray[np.uint32]) -> bool:
        """:meth:`gyrod.pipeline.Pipeline.process` for rows (C-contiguous arrays of one length,
        as a decoder leaves them), without building blocks: True when they were filtered (the
        output is :attr:`fast`'s ``out_rate_rad_s`` / ``out_flags`` rows 0..n-1, valid until the
        next call; ``fast.last_diagnostics()`` describes its last row); False when they need
        ``Pipeline.process`` (nothing was changed: hand them over as a block)."""
        s = self.s
        if not self.ready() or t_us.shape[0] == 0:
            return False
        assert s.fast is not None and s.last_t_us is not None
        if not self._fast_poll():
            return False
        if not s.fast.run_rows(t_us, rate_rad_s, flags, s.methods, s.ring, s.last_t_us, s.period_us,
                               s.model_source is ModelSource.SAVED):
            return False
        self._fast_done(t_us.shape[0], int(t_us[-1]))
        return True

    def rows_args(self, capacity: int) -> tuple[Any, ...] | None:
        """The steady state's component of the compiled path's fused step, for up to
        ``capacity`` rows (:meth:`MsRateFastPath.rows_args`), or None when rows must go through
        ``Pipeline.process`` (as :meth:`process_rows` says False).  After the call, exactly
        one of :meth:`rows_filtered` (:meth:`rows_served` for several calls),
        :meth:`rows_finish` (a line search fell due) or :meth:`rows_refused`."""
        s = self.s
        if not self.ready():
            return None
        assert s.fast is not None and s.last_t_us is not None
        if not self._fast_poll():
            return None
        return s.fast.rows_args(s.methods, s.ring, s.last_t_us, s.period_us, s.model_source is ModelSource.SAVED,
                                capacity)

    def rows_filtered(self, n: int, last_t_us: int) -> None:
        """The fused call filtered all n rows (the last at ``last_t_us``): the bookkeeping
        :meth:`process_rows` does after its call."""
        self.rows_served(n, 1, n, last_t_us)

    def rows_served(self, n: int, wakeups: int, last_rows: int, last_t_us: int) -> None:
        """The compiled loop filtered n rows over ``wakeups`` fused calls, the last of
        ``last_rows`` rows ending at ``last_t_us``: the bookkeeping for all of them at once (no
        refit fell due before the last, the loop stops there)."""
        assert self.s.fast is not None
        self.s.fast.rows_done(last_rows, self.s.ring, wakeups)
        self._fast_done(n, last_t_us)

    def rows_finish(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                    flags: npt.NDArray[np.uint32], start: int) -> None:
        """The fused call filtered rows 0..start-1 of these, then a line search fell due: run
        it and filter the rest (:meth:`MsRateFastPath.finish_rows`), then the bookkeeping."""
        assert self.s.fast is not None
        self.s.fast.finish_rows(t_us, rate_rad_s, flags, start, self.s.ring)
        self._fast_done(t_us.shape[0], int(t_us[-1]))

    def rows_refused(self) -> None:
        """The fused call's steady state refused the rows (nothing changed): they go to
        ``Pipeline.process``."""
        assert self.s.fast is not None
        self.s.fast.rows_refused()

    def _fast_poll(self) -> bool:
        """Land a finished refit where the active stage does, before the samples; False when
        that left the model provisional (a verified refit failed: the guard watches again,
        in the Python path)."""
        self.refits.poll()
        return not self.s.provisional

    def _fast_done(self, n: int, last_t_us: int) -> None:
        """The bookkeeping of the active stage after the compiled call took n samples."""
        s = self.s
        self.gate.took_clean(n)
        c = s.counters
        c.samples_out += n
        if s.model_source is ModelSource.SAVED:  # a verified refit not landed yet
            c.saved_model_out += n
        s.last_t_us = last_t_us
        if last_t_us >= s.next_refit_us:
            self.refits.start()
