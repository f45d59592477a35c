"""One compiled call per wake-up for serial in, MAVLink out: decode, filter, encode.

The daemon's rows path (``Daemon._run_rows``) used to make three compiled calls per read,
each behind its own Python glue: the serial decoder, the pipeline's steady state and the
HIGHRES_IMU encoder (about forty microseconds of Python per wake-up on a 2.6 GHz Xeon,
more than the kernels themselves).  :func:`serial_rows_step` is those three kernels called
one after the other from compiled code, on the arrays their hosts own
(:class:`gyrod.hotpath.serial_kernel.CompiledStreamDecoder`,
:class:`gyrod.hotpath.active_host.MsRateFastPath`,
:class:`gyrod.hotpath.mavlink_host.HighresImuEncoder`), so the output is the one the three
calls give (bit for bit: ``tests/test_rows_step.py``).  Python keeps the edges: ``select`` and
``readv`` into the decoder's work buffer before the call, ``send`` of the frames after it,
and the bookkeeping of the three hosts (:mod:`gyrod.hotpath.rows_host`).

Whatever the steady state would not take stops the call where the three-call path would have
left Python: the rows it decoded are handed back (``REFUSED``, the block path takes them), a
line search falling due (inside the rows or at their last) hands back the rows filtered so far
(``DUE``: Python runs the FFT and finishes the rows as before), a sample MAVLink cannot carry
hands back the frames before it (``UNENCODABLE``).  Units as the kernels': ``t_us`` integer microseconds, rates rad/s.
"""

from __future__ import annotations

import enum

import numpy as np
import numpy.typing as npt

from gyrod.estimators.jit import njit
from gyrod.hotpath.active_kernel import ActiveInt, ms_rate_active
from gyrod.hotpath.mavlink_kernel import EncState, encode_highres_imu_block
from gyrod.hotpath.serial_kernel import decode_serial

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]
U8Array = npt.NDArray[np.uint8]
U16Array = npt.NDArray[np.uint16]
U32Array = npt.NDArray[np.uint32]
BoolArray = npt.NDArray[np.bool_]


class RowsCode(enum.IntEnum):
    """What :func:`serial_rows_step` did (its return value)."""

    NONE = 0  #: no complete record in the bytes: nothing decoded
    SENT = 1  #: ``step[ROWS]`` rows decoded, filtered and encoded (``step[BYTES]`` bytes of frames)
    REFUSED = 2  #: rows decoded, the steady state refused them (nothing else changed): the block path
    DUE = 3  #: rows decoded, ``step[FILTERED]`` of them filtered (maybe all), then a line search fell due
    UNENCODABLE = 4  #: rows filtered; the encoder stopped at ``encoder state[FIRST_BAD]``
    TOO_SMALL = -1  #: an array is too small (a host sizing bug)


class StepInt(enum.IntEnum):
    """Layout of ``step`` (int64): what the call reports besides its code."""

    ROWS = 0  #: rows decoded
    FILTERED = 1  #: rows the steady state filtered
    BYTES = 2  #: bytes of HIGHRES_IMU frames in the encoder's ``out``


N_STEP_INTS = len(StepInt)
_ROWS = int(StepInt.ROWS)
_FILTERED = int(StepInt.FILTERED)
_BYTES = int(StepInt.BYTES)
_FIRST_BAD = int(EncState.FIRST_BAD)
_DUE = int(ActiveInt.DUE)
_NONE = int(RowsCode.NONE)
_SENT = int(RowsCode.SENT)
_REFUSED = int(RowsCode.REFUSED)
_DUE_CODE = int(RowsCode.DUE)
_UNENCODABLE = int(RowsCode.UNENCODABLE)
_TOO_SMALL = int(RowsCode.TOO_SMALL)


@njit(cache=True)
def serial_rows_step(n_new: int, step: I64Array,
                     work: U8Array, fmt: int, dstate: I64Array, lo_hi: I64Array, model: F64Array,
                     d_t_us: I64Array, d_seq: I64Array, d_counts: U16Array, d_rate_rad_s: F64Array,
                     d_temp_c: F64Array, d_flags: U32Array, d_counters: I64Array,
                     bad_mask: int, ints: I64Array, axes: I64Array, st0: F64Array, st1: F64Array, st2: F64Array,
                     par0: F64Array, par1: F64Array, par2: F64Array, buf0: F64Array, buf1: F64Array,
                     buf2: F64Array, lines: I64Array, vib0: F64Array, ring_t_us: I64Array,
                     ring_rate_rad_s: F64Array, z: F64Array, u: BoolArray, ax_out: F64Array, ax_mov: BoolArray,
                     f_rate_rad_s: F64Array, f_flags: U32Array,
                     temp_mask: int, ids: I64Array, key: U8Array, sign: int, link_id: int, estate: I64Array,
                     e_out: U8Array, e_ends: I64Array, scratch: U8Array, w: I64Array) -> int:
    """Decode the ``n_new`` bytes read after the decoder's held tail (``decode_serial``'s
    arguments, ``work`` ... ``d_counters``), filter the rows (``ms_rate_active``'s, from
    ``bad_mask`` to ``f_flags``; its inputs are the decoded rows) and encode them as
    HIGHRES_IMU (``encode_highres_imu_block``'s, from ``temp_mask``; the filtered rates,
    the decoded temperatures, the output flags).  Returns a :class:`RowsCode`; ``step``
    int64[:class:`StepInt`] says how far it went."""
    step[_ROWS] = 0
    step[_FILTERED] = 0
    step[_BYTES] = 0
    n = decode_serial(work, n_new, fmt, dstate, lo_hi, model, d_t_us, d_seq, d_counts, d_rate_rad_s, d_temp_c,
                      d_flags, d_counters)
    if n < 0:
        return _TOO_SMALL
    if n == 0:
        return _NONE
    step[_ROWS] = n
    t_us = d_t_us[:n]
    rate = d_rate_rad_s[:n]
    got = ms_rate_active(t_us, rate, d_flags[:n], 0, bad_mask, ints, axes, st0, st1, st2, par0, par1, par2, buf0,
                         buf1, buf2, lines, vib0, ring_t_us, ring_rate_rad_s, z, u, ax_out, ax_mov, f_rate_rad_s,
                         f_flags)
    if got < 0:
        return _TOO_SMALL
    if got == 0:
        return _REFUSED
    step[_FILTERED] = got
    if got < n or ints[_DUE] != 0:  # a search due inside the rows, or at their last one
        return _DUE_CODE
    nbytes = encode_highres_imu_block(t_us, f_rate_rad_s[:n], d_temp_c[:n], f_flags[:n], temp_mask, ids, key, sign,
                                      link_id, estate, e_out, e_ends, scratch, w)
    if nbytes < 0:
        return _TOO_SMALL
    step[_BYTES] = nbytes
    return _UNENCODABLE if estate[_FIRST_BAD] >= 0 else _SENT
