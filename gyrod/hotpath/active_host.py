"""The host side of :mod:`gyrod.hotpath.active_kernel`: its arrays, and the state it shares
with the Python objects (the filters' state vectors and line searches, the ring buffer).

:class:`MsRateFastPath` is owned by :class:`gyrod.pipeline.Pipeline`, which calls
:meth:`MsRateFastPath.run` for each block in its steady state and does its own bookkeeping
(counters, refit schedule) when the call took the block.  The filter states are the
filters' own arrays, passed by reference: the kernel advances them in place, so the
Python path and the compiled one can take turns block by block: between its calls this
object keeps one thing of theirs, each line search's sample count and ring position, and
:meth:`MsRateFastPath.sync_out` hands it back before the Python path runs (the ring buffer's
position is handed back after every call: others read the ring, e.g. rerun's Allan plot).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.estimators.filtering import AxisOutput
from gyrod.hotpath.active_kernel import (
    AX_ROWS,
    N_ACTIVE_INTS,
    N_LINE_INTS,
    ActiveInt,
    LineInt,
    ms_rate_active,
)
from gyrod.ring import RingBuffer
from gyrod.samples import SampleBlock

#: the rows of ``ax_out`` the diagnostics read: bias, alpha, vibration line (Hz)
_DIAG_ROWS = [1, 2, 6]


class MsRateFastPath:
    """One block of the steady state in one compiled call, for ``ms-rate`` on the present
    ``axes`` (ascending indices 0..2).  ``bad_mask``: the input flags that send a block to the
    Python path (out of order, duplicate, not finite, saturated)."""

    def __init__(self, axes: tuple[int, ...], bad_mask: int) -> None:
        self.axes = np.array(axes, np.int64)
        self.bad_mask = int(bad_mask)
        self.ints = np.zeros(N_ACTIVE_INTS, np.int64)
        self.lines = np.zeros((len(axes), N_LINE_INTS), np.int64)
        self.vib0 = np.zeros(len(axes))
        self._none = np.zeros(1)
        self.z = np.empty(0)
        self.u = np.empty(0, np.bool_)
        self.ax_out = np.empty((len(axes), AX_ROWS, 0))  # run_rows' outputs, grown on demand
        self.ax_mov = np.empty((len(axes), 0), np.bool_)
        self.out_rate_rad_s = np.empty((0, 3))
        self.out_flags = np.empty(0, np.uint32)
        self.rows = 0  #: rows of the last run_rows
        self._bound: _Binding | None = None  # the filters' arrays while this object keeps their state
        self._rows_args: tuple[Any, ...] | None = None  # (binding, ring.t_us, rows_args' tuple)
        self.blocks = 0  #: blocks the kernel took
        self.refused = 0  #: blocks it sent to the Python path

    def run(self, block: SampleBlock, filters: list[Any], ring: RingBuffer, last_t_us: int, period_us: int,
            saved: bool) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.uint32], list[AxisOutput]] | None:
        """Filter ``block`` with ``filters`` (one :class:`gyrod.estimators.ratekf.RateFilter`
        per present axis) and append it to ``ring``; returns (rates (n, 3) rad/s, NaN on
        absent axes; output flags; the present axes' outputs), or None when the block needs
        the Python path (then nothing was changed).  The outputs are new arrays."""
        n = len(block)
        na = len(filters)
        ax_out = np.empty((na, AX_ROWS, n))
        ax_mov = np.empty((na, n), np.bool_)
        out_rate = np.empty((n, 3))
        out_flags = np.empty(n, np.uint32)
        t_us = np.ascontiguousarray(block.t_us, np.int64)
        rate = np.ascontiguousarray(block.rate_rad_s, np.float64)
        flags = np.ascontiguousarray(block.flags, np.uint32)
        if not self._call(t_us, rate, flags, filters, ring, last_t_us, period_us, saved, ax_out, ax_mov, out_rate,
                          out_flags):
            return None
        outs = [AxisOutput(ax_out[k, 0], ax_out[k, 1], ax_out[k, 2], ax_out[k, 3], ax_out[k, 4], ax_mov[k],
                           ax_out[k, 6]) for k in range(na)]
        return out_rate, out_flags, outs

    def run_rows(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                 flags: npt.NDArray[np.uint32], filters: list[Any], ring: RingBuffer, last_t_us: int,
                 period_us: int, saved: bool) -> bool:
        """:meth:`run` over rows (C-contiguous, length n) into this object's own output arrays
        (:attr:`out_rate_rad_s`, :attr:`out_flags`, :attr:`ax_out`, :attr:`ax_mov`, rows
        0..n-1, valid until the next call): no allocation.  False: the Python path."""
        n = t_us.shape[0]
        if self.ax_out.shape[2] < n:
            na = len(filters)
            cap = max(2 * n, 64)
            self.ax_out = np.empty((na, AX_ROWS, cap))
            self.ax_mov = np.empty((na, cap), np.bool_)
            self.out_rate_rad_s = np.empty((cap, 3))
            self.out_flags = np.empty(cap, np.uint32)
            self._rows_args = None
        ok = self._call(t_us, rate_rad_s, flags, filters, ring, last_t_us, period_us, saved, self.ax_out,
                        self.ax_mov, self.out_rate_rad_s, self.out_flags)
        if ok:
            self.rows = n
        return ok

    def last_diagnostics(self) -> tuple[int, dict[int, tuple[float, float, float]]]:
        """The last row of the last call as the daemon's diagnostics report it: its output
        flags and, per present axis (input axis index), (bias rad/s, alpha, vibration line Hz)."""
        i = self.rows - 1
        vals = self.ax_out[:, _DIAG_ROWS, i].tolist()
        return int(self.out_flags[i]), {int(a): (v[0], v[1], v[2]) for a, v in zip(self.axes, vals, strict=True)}

    def sync_out(self) -> None:
        """Hand the state this object keeps between calls back to the Python objects (each
        line search's sample count and ring position) and forget the binding: call
        before anything else reads or changes the filters or the ring (the pipeline's Python
        path, a refit landing, a restart, a state export).  The next call binds again."""
        b = self._bound
        if b is None:
            return
        self._bound = None
        for k, ls in enumerate(b.searches):
            if ls is not None:
                ls.count = int(self.lines[k, LineInt.COUNT])
                ls.pos = int(self.lines[k, LineInt.POS])

    def _bind(self, filters: list[Any], period_us: int, saved: bool) -> _Binding:
        ints, lines, vib0 = self.ints, self.lines, self.vib0
        ints[ActiveInt.PERIOD] = period_us
        ints[ActiveInt.SAVED] = int(saved)
        none = self._none
        st = [none, none, none]
        par = [none, none, none]
        buf = [none, none, none]
        searches = []
        for k, f in enumerate(filters):
            s, p, ls = f.kernel_arrays()
            st[k] = s
            par[k] = p
            searches.append(ls)
            if ls is None:
                lines[k, LineInt.HAS] = 0
                vib0[k] = 0.0
            else:
                lines[k] = (1, ls.count, ls.hop, ls.n_fft, ls.pos)
                hz = ls.lines_hz(s)
                vib0[k] = hz[0] if hz else 0.0
                buf[k] = ls.buf
        self._bound = _Binding(filters, tuple(st), tuple(par), tuple(buf), tuple(searches))
        return self._bound

    def _call(self, t_us: npt.NDArray[np.int64], rate_in: npt.NDArray[np.float64], flags_in: npt.NDArray[np.uint32],
              filters: list[Any], ring: RingBuffer, last_t_us: int, period_us: int, saved: bool,
              ax_out: npt.NDArray[np.float64], ax_mov: npt.NDArray[np.bool_], out_rate: npt.NDArray[np.float64],
              out_flags: npt.NDArray[np.uint32]) -> bool:
        n = t_us.shape[0]
        if self.z.shape[0] < n:
            self.z = np.empty(2 * n)
            self.u = np.empty(2 * n, np.bool_)
            self._rows_args = None
        b = self._prologue(filters, ring, last_t_us, period_us, saved)
        if not self._filter_from(0, b, t_us, rate_in, flags_in, ring, ax_out, ax_mov, out_rate, out_flags):
            self.refused += 1
            return False
        self._block_done(ring)
        return True

    def _prologue(self, filters: list[Any], ring: RingBuffer, last_t_us: int, period_us: int,
                  saved: bool) -> _Binding:
        """Bind the filters' arrays (again when they changed) and load the pipeline's last
        time and the ring's position: before a block's first call of the kernel."""
        b = self._bound
        if b is None or b.filters is not filters:
            self.sync_out()
            b = self._bind(filters, period_us, saved)
        ints = self.ints
        ints[ActiveInt.LAST_T] = last_t_us
        ints[ActiveInt.RING_POS], ints[ActiveInt.RING_COUNT] = ring.position()
        return b

    def _filter_from(self, start: int, b: _Binding, t_us: npt.NDArray[np.int64], rate_in: npt.NDArray[np.float64],
                     flags_in: npt.NDArray[np.uint32], ring: RingBuffer, ax_out: npt.NDArray[np.float64],
                     ax_mov: npt.NDArray[np.bool_], out_rate: npt.NDArray[np.float64],
                     out_flags: npt.NDArray[np.uint32]) -> bool:
        """The kernel over rows ``start`` on, with the line searches that fall due between its
        calls; False when it refused the block (only from ``start`` = 0; nothing changed)."""
        n = t_us.shape[0]
        args = self._state_args(b, ring, ax_out, ax_mov, out_rate, out_flags)
        while start < n:
            got = ms_rate_active(t_us, rate_in, flags_in, start, *args)
            if got <= 0:
                if got < 0:  # pragma: no cover - every array is sized by the callers
                    raise RuntimeError("ms_rate_active: an array is too small")
                return False
            start += got
            self._searches_due(b)
        return True

    def _block_done(self, ring: RingBuffer, blocks: int = 1) -> None:
        """A block (or ``blocks`` in a row) filtered to its end: counted, the ring's position
        handed back."""
        self.blocks += blocks
        ints = self.ints
        ring.set_position(int(ints[ActiveInt.RING_POS]), int(ints[ActiveInt.RING_COUNT]))

    def _searches_due(self, b: _Binding) -> None:
        """The line searches the last call made due (an FFT, a few times a minute): Python,
        as ``RateFilter.process`` runs them between its chunks."""
        ints, lines, vib0 = self.ints, self.lines, self.vib0
        due = int(ints[ActiveInt.DUE])
        if not due:
            return
        for k, ls in enumerate(b.searches):
            if ls is not None and due >> k & 1:
                ls.count = int(lines[k, LineInt.COUNT])
                ls.pos = int(lines[k, LineInt.POS])
                ls.update(b.st[k])
                hz = ls.lines_hz(b.st[k])
                vib0[k] = hz[0] if hz else 0.0

    # -- the steady-state component of the compiled path (gyrod.compiled_path.rows_kernel) --
    def rows_args(self, filters: list[Any], ring: RingBuffer, last_t_us: int, period_us: int, saved: bool,
                  capacity: int) -> tuple[Any, ...]:
        """The arguments of :func:`ms_rate_active` from ``bad_mask`` on (the same objects from
        call to call while the binding holds), for rows of up to ``capacity``, with the
        pipeline's last time and the ring's position loaded: the steady state's component, one
        tuple of the compiled path's fused step (:mod:`gyrod.compiled_path.rows_kernel`).  Its
        outputs land in :attr:`out_rate_rad_s` / :attr:`out_flags`; then :meth:`rows_done`,
        or :meth:`finish_rows` when it stopped at a due line search."""
        if self.ax_out.shape[2] < capacity:
            na = len(filters)
            self.ax_out = np.empty((na, AX_ROWS, capacity))
            self.ax_mov = np.empty((na, capacity), np.bool_)
            self.out_rate_rad_s = np.empty((capacity, 3))
            self.out_flags = np.empty(capacity, np.uint32)
            self._rows_args = None
        if self.z.shape[0] < capacity:
            self.z = np.empty(capacity)
            self.u = np.empty(capacity, np.bool_)
            self._rows_args = None
        b = self._prologue(filters, ring, last_t_us, period_us, saved)
        args = self._rows_args
        if args is None or args[0] is not b or args[1] is not ring.t_us:
            args = self._rows_args = (b, ring.t_us, self._state_args(b, ring, self.ax_out, self.ax_mov,
                                                                     self.out_rate_rad_s, self.out_flags))
        return args[2]

    def _state_args(self, b: _Binding, ring: RingBuffer, ax_out: npt.NDArray[np.float64],
                    ax_mov: npt.NDArray[np.bool_], out_rate: npt.NDArray[np.float64],
                    out_flags: npt.NDArray[np.uint32]) -> tuple[Any, ...]:
        """:func:`ms_rate_active`'s arguments from ``bad_mask`` on: this component's state
        (the one place that lists it, for the block path's call and the compiled path's tuple
        alike; an array added to the kernel is added here) and the outputs it writes."""
        st, par, buf = b.st, b.par, b.buf
        return (self.bad_mask, self.ints, self.axes, st[0], st[1], st[2], par[0], par[1], par[2], buf[0], buf[1],
                buf[2], self.lines, self.vib0, ring.t_us, ring.rate_rad_s, self.z, self.u, ax_out, ax_mov,
                out_rate, out_flags)

    def rows_done(self, n: int, ring: RingBuffer, calls: int = 1) -> None:
        """After the fused call filtered all n rows (``calls`` fused calls in a row, the last
        of n rows): the ring's position handed back."""
        self.rows = n
        self._block_done(ring, calls)

    def rows_refused(self) -> None:
        """The fused call's steady state refused the rows (counted as :meth:`run` counts)."""
        self.refused += 1

    def finish_rows(self, t_us: npt.NDArray[np.int64], rate_rad_s: npt.NDArray[np.float64],
                    flags: npt.NDArray[np.uint32], start: int, ring: RingBuffer) -> None:
        """After the fused call stopped at a due line search with rows 0..start-1 filtered:
        run the search, filter the rest, as :meth:`run_rows` goes on (the rows are the
        decoder's, the outputs this object's)."""
        b = self._bound
        assert b is not None
        self._searches_due(b)
        if not self._filter_from(start, b, t_us, rate_rad_s, flags, ring, self.ax_out, self.ax_mov,
                                 self.out_rate_rad_s, self.out_flags):  # pragma: no cover - never from start > 0
            raise RuntimeError("ms_rate_active: refused rows after a line search")
        self.rows_done(t_us.shape[0], ring)


@dataclass(frozen=True, slots=True)
class _Binding:
    """What :meth:`MsRateFastPath._call` reuses while no one else touches the filters."""

    filters: list[Any]
    st: tuple[npt.NDArray[np.float64], ...]
    par: tuple[npt.NDArray[np.float64], ...]
    buf: tuple[npt.NDArray[np.float64], ...]
    searches: tuple[Any, ...]


def prepare() -> None:
    """Compile (or load) the kernel for the types :class:`MsRateFastPath` passes, with and
    without line searches (for the ahead-of-time build)."""
    from gyrod.estimators.ratekf import make_rate_filter  # noqa: PLC0415
    from gyrod.samples import SampleFlag  # noqa: PLC0415

    rng = np.random.default_rng(0)
    window = rng.normal(0.0, 1e-3, 2048)
    ring = RingBuffer(64)
    for axes in ((0, 1, 2), (0,)):
        filters = [make_rate_filter(window, 100.0) for _ in axes]
        fast = MsRateFastPath(axes, int(SampleFlag.NOT_FINITE))
        rate = np.full((2, 3), np.nan)
        rate[:, list(axes)] = 1e-3
        block = SampleBlock(np.array([10_000, 20_000], np.int64), rate, np.full(2, 25.0), np.arange(2, dtype=np.int64),
                            np.zeros(2, np.uint32))
        fast.run(block, filters, ring, 0, 10_000, False)
