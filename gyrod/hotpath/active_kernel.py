"""The pipeline's steady state for ``ms-rate`` as one compiled call per block.

:meth:`gyrod.pipeline.Pipeline.process` spends most of a one-sample wake-up in Python glue
around the filter kernel: the input checks (order, flags, finiteness, gaps), one
``RateFilter.process`` per axis (its line-search bookkeeping, the output arrays), the ring
buffer and the output flags.  :func:`ms_rate_active` does all of that for a block that needs
none of the pipeline's decisions, in one call (two or more when a line search falls due
inside the block: the search itself, an FFT every few seconds, stays Python); a block that
does need one (a sample out of order, flagged, not finite or saturated, a gap) is refused
before anything is touched (return 0) and goes through the Python path unchanged.
Because the refused cases are exactly the ones the Python path would branch on, and the
accepted case runs the same filter kernel (:func:`gyrod.estimators.ratekf._run_block`) on the
same state arrays, the output is bit-identical: ``tests/test_active_kernel.py`` compares the
two paths on the real recordings, with faults, vibration lines and refits.

What the call does, for samples 0..n-1 of the block and the present axes:

1. checks ``t_us`` strictly increasing from ``ints[LAST_T]``, no time step over 1.5 nominal
   periods (the device-timing gap rule, :func:`gyrod.timing.interval_gaps`; input timed by
   count, :class:`gyrod.timing.TimingKind` ``ARRIVAL``, never reaches this call: the
   pipeline keeps it on the Python path), no flag in ``bad_mask`` (out of order, duplicate, not
   finite, saturated) and every present axis finite;
2. filters each axis (``_run_block`` over the block, as ``RateFilter.process``), writes the
   vibration line frequency (``vib0``: what ``LineSearch.lines_hz`` gives at the block start),
   and appends z - b to the line search's ring buffer (``LineSearch.push``);
3. appends the samples to the ring buffer (``RingBuffer.extend``, non-finite as NaN);
4. writes the output rates (NaN on absent axes) and flags (``ActiveStage.output_flags``:
   ``STILL_<axis>`` where the axis is at rest, ``VIBRATION`` where a line is tracked,
   ``SAVED_MODEL`` while the model in force came from the state file).

Units: ``t_us`` sensor time in integer microseconds, rates rad/s, line frequencies Hz.
"""

from __future__ import annotations

import enum
import math

import numpy as np
import numpy.typing as npt

from gyrod.estimators.jit import njit
from gyrod.estimators.ratekf import _run_block
from gyrod.estimators.ring_kernel import line_push, ring_extend
from gyrod.samples import SampleFlag

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]
U32Array = npt.NDArray[np.uint32]
BoolArray = npt.NDArray[np.bool_]


class ActiveInt(enum.IntEnum):
    """Layout of ``ints`` (int64): the pipeline's integers the call reads and advances."""

    LAST_T = 0  #: time (us) of the last sample processed (advanced to the block's last)
    PERIOD = 1  #: nominal sample period (us)
    SAVED = 2  #: 1 while the model in force came from the state file (SAVED_MODEL on every output)
    RING_POS = 3  #: the ring buffer's write position (advanced)
    RING_COUNT = 4  #: samples the ring buffer holds (advanced)
    DUE = 5  #: set by the call: bit k when the K-th present axis's line search is due now


N_ACTIVE_INTS = len(ActiveInt)
assert ActiveInt.RING_COUNT == ActiveInt.RING_POS + 1  # ring_extend's (position, count) pair


class LineInt(enum.IntEnum):
    """Columns of ``lines`` (int64, one row per present axis): its line search."""

    HAS = 0  #: 1 when the axis's filter has a line search
    COUNT = 1  #: samples pushed so far (``LineSearch.count``, advanced)
    HOP = 2  #: samples between searches (``LineSearch.hop``)
    N_FFT = 3  #: the search's FFT length, the buffer's length (``LineSearch.n_fft``)
    POS = 4  #: the buffer's write position, a ring (``LineSearch.pos``, advanced)


N_LINE_INTS = len(LineInt)
#: rows of ``ax_out`` per axis: rate, bias, alpha, innovation, innovation variance, the line
#: estimate (the filter kernel's scratch output), vibration frequency (Hz)
AX_ROWS = 7

_LAST_T = int(ActiveInt.LAST_T)
_PERIOD = int(ActiveInt.PERIOD)
_SAVED = int(ActiveInt.SAVED)
_RING_POS = int(ActiveInt.RING_POS)
_DUE = int(ActiveInt.DUE)
_HAS = int(LineInt.HAS)
_COUNT = int(LineInt.COUNT)
_HOP = int(LineInt.HOP)
_N_FFT = int(LineInt.N_FFT)
_POS = int(LineInt.POS)
_STILL_X = int(SampleFlag.STILL_X)
_VIBRATION = int(SampleFlag.VIBRATION)
_SAVED_MODEL = int(SampleFlag.SAVED_MODEL)


@njit(cache=True)
def ms_rate_active(t_us: I64Array, rate_rad_s: F64Array, flags_in: U32Array, start: int, bad_mask: int, ints: I64Array,
                   axes: I64Array, st0: F64Array, st1: F64Array, st2: F64Array, par0: F64Array, par1: F64Array,
                   par2: F64Array, buf0: F64Array, buf1: F64Array, buf2: F64Array, lines: I64Array,
                   vib0: F64Array, ring_t_us: I64Array, ring_rate_rad_s: F64Array, z: F64Array, u: BoolArray,
                   ax_out: F64Array, ax_mov: BoolArray, out_rate_rad_s: F64Array, out_flags: U32Array) -> int:
    """One block of the ACTIVE pipeline with ``ms-rate`` on every present axis (see the module
    docstring), from sample ``start`` on.  ``axes`` int64[k]: the present axes (0..2),
    ascending; ``stK`` / ``parK`` / ``bufK``: the state, parameters and line-search buffer of
    the K-th present axis (any array for K >= k; ``bufK`` any array where that axis has no
    line search); ``lines`` int64[k, :class:`LineInt`]; ``vib0`` float64[k]; ``z`` / ``u``
    scratch of n; ``ax_out`` float64[k, :data:`AX_ROWS`, n] and ``ax_mov`` bool[k, n] are the
    axes' outputs; ``out_rate_rad_s`` float64[n, 3], ``out_flags`` uint32[n] (rows ``start``
    on are written).

    With ``start`` = 0 the whole block is checked first.  The call stops after the sample that
    makes a line search due (``LineSearch.until_next`` reaches 0 on some axis): the caller runs
    that search (``LineSearch.update``, Python; ``ints[DUE]`` says which axes) and calls again
    from where it stopped, as ``RateFilter.process`` does between its chunks.  The ring buffer is written by the call
    that ends the block, for the whole block.

    Returns m >= 1, the samples processed from ``start``; 0 when the block needs the Python
    path (only with ``start`` = 0; then nothing was changed); -1 when an array is too small.
    """
    n = t_us.shape[0]
    na = axes.shape[0]
    if (n == 0 or na == 0 or na > 3 or not 0 <= start < n or rate_rad_s.shape[0] < n or flags_in.shape[0] < n
            or z.shape[0] < n or u.shape[0] < n or ax_out.shape[0] < na or ax_out.shape[2] < n
            or ax_mov.shape[0] < na or ax_mov.shape[1] < n or out_rate_rad_s.shape[0] < n
            or out_flags.shape[0] < n or lines.shape[0] < na or vib0.shape[0] < na or ring_t_us.shape[0] == 0):
        return -1
    # ---- 1. everything the Python path would branch on: refuse before touching anything
    if start == 0:
        prev = ints[_LAST_T]
        limit2 = 3 * ints[_PERIOD]
        for i in range(n):
            t = t_us[i]
            if t <= prev or 2 * (t - prev) > limit2 or (flags_in[i] & bad_mask) != 0:
                return 0
            for k in range(na):
                if not math.isfinite(rate_rad_s[i, axes[k]]):
                    return 0
            prev = t
    m = n - start
    for k in range(na):
        if lines[k, _HAS] != 0:
            hop = lines[k, _HOP]
            m = min(m, hop - lines[k, _COUNT] % hop)
    end = start + m
    # ---- 2. filter each axis, feed its line search
    for k in range(na):
        a = axes[k]
        st = st0 if k == 0 else (st1 if k == 1 else st2)
        par = par0 if k == 0 else (par1 if k == 1 else par2)
        for i in range(m):
            z[i] = rate_rad_s[start + i, a]
            u[i] = True
        _run_block(z[:m], u[:m], st, par, ax_out[k, 0, start:end], ax_out[k, 1, start:end], ax_out[k, 2, start:end],
                   ax_out[k, 3, start:end], ax_out[k, 4, start:end], ax_mov[k, start:end], ax_out[k, 5, start:end])
        hz = vib0[k]
        for i in range(start, end):
            ax_out[k, 6, i] = hz
        if lines[k, _HAS] != 0:
            buf = buf0 if k == 0 else (buf1 if k == 1 else buf2)
            for i in range(m):  # z is spent: it becomes the bias-compensated measurement
                z[i] -= ax_out[k, 1, start + i]
            lines[k, _POS] = line_push(buf, z, m, lines[k, _POS])  # LineSearch.push (m <= hop < nfft)
            lines[k, _COUNT] += m
    due = 0
    for k in range(na):
        if lines[k, _HAS] != 0 and lines[k, _COUNT] % lines[k, _HOP] == 0 and lines[k, _COUNT] >= lines[k, _N_FFT]:
            due |= 1 << k  # LineSearch.push would say: search now
    ints[_DUE] = due
    # ---- 3. outputs
    saved = _SAVED_MODEL if ints[_SAVED] != 0 else 0
    for i in range(start, end):
        for a in range(3):
            out_rate_rad_s[i, a] = np.nan
        extra = saved
        for k in range(na):
            a = axes[k]
            out_rate_rad_s[i, a] = ax_out[k, 0, i]
            if not ax_mov[k, i]:
                extra |= _STILL_X << a
            if ax_out[k, 6, i] > 0.0:
                extra |= _VIBRATION
        out_flags[i] = flags_in[i] | np.uint32(extra)
    ints[_LAST_T] = t_us[end - 1]
    if end < n:
        return m
    # ---- 4. the block is done: the ring buffer (RingBuffer.extend of the whole block)
    ring_extend(ring_t_us, ring_rate_rad_s, t_us, rate_rad_s, n, ints, _RING_POS)
    return m
