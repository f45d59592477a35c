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
import errno as _errno
import select as _select

import numpy as np
import numpy.typing as npt

from gyrod.estimators import jit
from gyrod.estimators.jit import njit
from gyrod.hotpath.active_kernel import ActiveInt, ms_rate_active
from gyrod.hotpath.mavlink_kernel import EncState, encode_highres_imu_block
from gyrod.hotpath.serial_kernel import SerialState, decode_serial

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


class ServeCode(enum.IntEnum):
    """Why :func:`serial_rows_serve` returned between wake-ups (its other returns are the
    :class:`RowsCode` of the wake-up it stopped in, whose rows the decoder holds)."""

    DEADLINE = 10  #: the deadline came (the daemon's slow duties are due)
    INTERRUPTED = 11  #: ``poll`` was interrupted by a signal (Python runs its handler)
    READ_FAILED = 12  #: ``read`` failed (``io[ERRNO]``) or found the port closed (errno 0)
    SEND_FAILED = 13  #: a datagram of the last wake-up was not sent (``io[ERRNO]``; ``io[DROPPED]`` messages)
    REFIT_DUE = 14  #: the last wake-up's last sample reached the next refit's time


class ServeInt(enum.IntEnum):
    """Layout of ``io`` (int64): what :func:`serial_rows_serve` did before it returned."""

    ERRNO = 0  #: errno of the failed call (READ_FAILED, SEND_FAILED, a failed ``poll``)
    WAKEUPS = 1  #: wake-ups finished in the call: read, filtered, encoded, sent (or dropped)
    ROWS = 2  #: their rows
    BYTES = 3  #: bytes of the datagrams sent
    DATAGRAMS = 4  #: datagrams sent
    DROPPED = 5  #: messages of the datagrams ``send`` refused in the last wake-up (SEND_FAILED)
    LAST_ROWS = 6  #: rows of the last finished wake-up
    LAST_SEQ = 7  #: its last row's sequence number
    LAST_T_US = 8  #: its last row's time (us)
    READ_BYTES = 9  #: bytes read by the wake-up the call stopped in (a RowsCode return)
    READS = 10  #: wake-ups that read bytes (the finished ones, those without a whole record, the last)


N_SERVE_INTS = len(ServeInt)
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
_DEADLINE = int(ServeCode.DEADLINE)
_INTERRUPTED = int(ServeCode.INTERRUPTED)
_READ_FAILED = int(ServeCode.READ_FAILED)
_SEND_FAILED = int(ServeCode.SEND_FAILED)
_REFIT_DUE = int(ServeCode.REFIT_DUE)
_ERRNO = int(ServeInt.ERRNO)
_WAKEUPS = int(ServeInt.WAKEUPS)
_IO_ROWS = int(ServeInt.ROWS)
_IO_BYTES = int(ServeInt.BYTES)
_DATAGRAMS = int(ServeInt.DATAGRAMS)
_DROPPED = int(ServeInt.DROPPED)
_LAST_ROWS = int(ServeInt.LAST_ROWS)
_LAST_SEQ = int(ServeInt.LAST_SEQ)
_LAST_T_US = int(ServeInt.LAST_T_US)
_READ_BYTES = int(ServeInt.READ_BYTES)
_READS = int(ServeInt.READS)
_PENDING = int(SerialState.PENDING)
_EINTR = _errno.EINTR
_EAGAIN = _errno.EAGAIN
_POLLIN = _select.POLLIN
_CLOCK_MONOTONIC = 1  # Linux's clockid (time.monotonic_ns reads the same clock)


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


@njit(cache=True)
def serial_rows_serve(fd: int, sock_fd: int, deadline_ns: int, next_refit_us: int, max_frames: int,
                      max_read: int, io: I64Array, pollfd: U8Array, timespec: I64Array, step: I64Array,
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
    """Wake-ups of :func:`serial_rows_step` until ``deadline_ns`` (CLOCK_MONOTONIC, as
    ``time.monotonic_ns``), each with its I/O: ``poll`` the port ``fd`` (``pollfd``: its
    ``struct pollfd``, filled by the caller), ``read`` up to ``max_read`` bytes into the
    decoder's work buffer after its held tail, the call, and ``send`` of the frames on the
    connected datagram socket ``sock_fd``, ``max_frames`` to a datagram.  The
    GIL is released for the whole loop.  Returns a :class:`ServeCode` (between wake-ups) or
    the :class:`RowsCode` of a wake-up that needs Python (``step`` and the decoder hold it
    as after :func:`serial_rows_step`; its read is ``io[READ_BYTES]`` bytes); ``io``
    int64[:class:`ServeInt`] sums the wake-ups it finished.  ``timespec``: int64[2] scratch."""
    for k in range(io.shape[0]):
        io[k] = 0
    ts_addr = timespec.ctypes.data
    pfd_addr = pollfd.ctypes.data
    work_addr = work.ctypes.data
    out_addr = e_out.ctypes.data
    gil = save_thread()  # no Python object is touched from here to restore_thread
    code = _DEADLINE
    while True:
        c_clock_gettime(_CLOCK_MONOTONIC, ts_addr)
        now_ns = timespec[0] * 1_000_000_000 + timespec[1]
        if now_ns >= deadline_ns:
            code = _DEADLINE
            break
        wait_ms = (deadline_ns - now_ns + 999_999) // 1_000_000
        ready = c_poll(pfd_addr, 1, wait_ms)
        if ready < 0:
            err = c_errno_location()[0]
            if err == _EINTR:
                code = _INTERRUPTED
                break
            io[_ERRNO] = err
            code = _READ_FAILED
            break
        if ready == 0:
            continue
        pending = dstate[_PENDING]
        nb = c_read(fd, work_addr + pending, min(work.shape[0] - pending, max_read))
        if nb < 0:
            err = c_errno_location()[0]
            if err == _EINTR or err == _EAGAIN:
                continue
            io[_ERRNO] = err
            code = _READ_FAILED
            break
        if nb == 0:  # readable with no data: the device is gone (pyserial's reading of it)
            code = _READ_FAILED
            break
        io[_READS] += 1
        code = serial_rows_step(nb, step, work, fmt, dstate, lo_hi, model, d_t_us, d_seq, d_counts,
                                d_rate_rad_s, d_temp_c, d_flags, d_counters, bad_mask, ints, axes, st0, st1, st2,
                                par0, par1, par2, buf0, buf1, buf2, lines, vib0, ring_t_us, ring_rate_rad_s, z, u,
                                ax_out, ax_mov, f_rate_rad_s, f_flags, temp_mask, ids, key, sign, link_id, estate,
                                e_out, e_ends, scratch, w)
        if code == _NONE:
            continue
        n = step[_ROWS]
        if code != _SENT:
            io[_READ_BYTES] = nb
            break
        dropped = 0
        start = 0
        for a in range(0, n, max_frames):  # max_frames frames to a datagram, as MavlinkSink._send_frames
            b = min(a + max_frames, n)
            end = e_ends[b - 1]
            sent = c_send(sock_fd, out_addr + start, end - start, 0)
            while sent < 0 and c_errno_location()[0] == _EINTR:
                sent = c_send(sock_fd, out_addr + start, end - start, 0)
            if sent < 0:
                io[_ERRNO] = c_errno_location()[0]
                dropped += b - a
            else:
                io[_IO_BYTES] += end - start
                io[_DATAGRAMS] += 1
            start = end
        io[_WAKEUPS] += 1
        io[_IO_ROWS] += n
        io[_LAST_ROWS] = n
        io[_LAST_SEQ] = d_seq[n - 1]
        io[_LAST_T_US] = d_t_us[n - 1]
        if dropped:
            io[_DROPPED] = dropped
            code = _SEND_FAILED
            break
        if d_t_us[n - 1] >= next_refit_us:
            code = _REFIT_DUE
            break
    restore_thread(gil)
    return code


if not jit.is_compiled_library_kernel(serial_rows_serve):  # numba compiles it here: the calls it makes
    from gyrod.hotpath.libc import (  # noqa: E402
        c_clock_gettime,
        c_errno_location,
        c_poll,
        c_read,
        c_send,
        restore_thread,
        save_thread,
    )
