"""The compiled path's kernels: one fused step per wake-up (decode, filter, encode) and one
loop of wake-ups (poll, read, step, send), for serial or MAVLink (RAW_IMU over UDP) in and
one MAVLink output.

:func:`_rows_step` calls the input's decoder (``decode_serial`` or ``parse_mavlink_chunks``,
through the component's ``decode``), the pipeline's steady state (``ms_rate_active``) and the
HIGHRES_IMU encoder (``encode_highres_imu_block``) one after the other from compiled code, on
the arrays their hosts own (:mod:`gyrod.compiled_path.rows_host`), so the output is the one the
separate calls give (bit for bit: ``tests/test_rows_step.py``, ``tests/test_rows_mavlink.py``).
:func:`_serve` runs the wake-ups until a deadline with the GIL released.  Both are written
once over a decoder component (a tuple and its ``read`` / ``decode`` functions, below); the
exported calls take the components' tuples for one input kind each.

Whatever the steady state would not take stops the call where the separate calls would have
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

from gyrod.drivers.adxrs300.serial_kernel import SerialState, decode_serial
from gyrod.estimators import jit
from gyrod.estimators.jit import njit
from gyrod.hotpath.active_kernel import ActiveInt, ms_rate_active
from gyrod.hotpath.mavlink_kernel import EncState, ParseState, encode_highres_imu_block, parse_mavlink_chunks

F64Array = npt.NDArray[np.float64]
I64Array = npt.NDArray[np.int64]
U8Array = npt.NDArray[np.uint8]
U16Array = npt.NDArray[np.uint16]
U32Array = npt.NDArray[np.uint32]
BoolArray = npt.NDArray[np.bool_]
I16Array = npt.NDArray[np.int16]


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
    PEER = 15  #: a datagram came from a sender other than the one before (``io[NEW_PEER]``; its wake-up finished)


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
    NEW_PEER = 11  #: 1: a datagram's sender differs from the one before (``peer``'s known address)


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
_PEER = int(ServeCode.PEER)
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
_NEW_PEER = int(ServeInt.NEW_PEER)
_PENDING = int(SerialState.PENDING)
_EINTR = _errno.EINTR
_EAGAIN = _errno.EAGAIN
_POLLIN = _select.POLLIN
_CLOCK_MONOTONIC = 1  # Linux's clockid (time.monotonic_ns reads the same clock)


# -- the decoder components: one tuple per input kind, read and decoded by its two functions --
#
# A decoder component is a tuple whose first seven items are, for every input kind:
# ``work`` (uint8, the held tail then the bytes read), its int64 ``state`` (the held tail's
# length at the kind's index), and the row arrays ``t_us`` (int64), ``seq`` (int64), ``rate``
# (float64 (rows, 3), rad/s), ``temp`` (float64, deg C), ``flags`` (uint32); the kind's own
# arrays follow.  Its ``read`` function takes one wake-up's bytes from the descriptor into
# ``work`` after the held tail, its ``decode`` function decodes them into the rows.  The fused
# step (:func:`_rows_step`) and the loop (:func:`_serve`) are written once over them and call
# :func:`component_read` / :func:`component_decode`, which numba resolves by the tuple's type
# when it compiles them (an overload: no function object is passed, so the kernels cache).
_D_WORK = 0
_D_STATE = 1
_D_T_US = 2
_D_SEQ = 3
_D_RATE = 4
_D_TEMP = 5
_D_FLAGS = 6
# the steady state's arguments (MsRateFastPath.rows_args) and the encoder's (HighresImuEncoder.kernel_args)
_F_INTS = 1
_F_RATE = 20
_F_FLAGS = 21
_E_STATE = 5
_E_OUT = 6
_E_ENDS = 7
#: what a component's ``read`` returns besides a byte count (>= 0)
_RETRY = -1  #: nothing read, try again (EINTR, EAGAIN; an ICMP refusal on a datagram socket)
_FAILED = -2  #: the read failed (``io[ERRNO]``; 0: readable with no data, the device gone)
_HELD_DGRAM = int(ParseState.HELD)
_ECONNREFUSED = _errno.ECONNREFUSED
#: ``peer`` (int64 words): the last datagram's ``struct sockaddr`` (0..15), its length (16),
#: the peer seen before it (17..32) and that one's length (33)
PEER_WORDS = 34
_PEER_LEN = 16
#: the word where the peer seen before (the known sender) starts
PEER_KNOWN = 17
_KNOWN = PEER_KNOWN
_KNOWN_LEN = 33
_SOCKADDR_BYTES = 128


def _decode_serial(dec: tuple, n_new: int) -> int:
    """The serial component's decode: ``decode_serial`` over its arrays."""
    return decode_serial(dec[0], n_new, dec[7], dec[1], dec[8], dec[9], dec[2], dec[3], dec[10], dec[4], dec[5],
                         dec[6], dec[11])


def _decode_raw_imu(dec: tuple, n_new: int) -> int:
    """The RAW_IMU component's decode: ``parse_mavlink_chunks`` over its arrays, the new
    bytes one chunk (one datagram)."""
    ends = dec[7]
    ends[0] = n_new
    return parse_mavlink_chunks(dec[0], n_new, ends, dec[8], dec[1], dec[9], dec[10], dec[11], dec[12], dec[13],
                                dec[14], dec[15], dec[16], dec[2], dec[4], dec[5], dec[6], dec[17])


def component_read(fd: int, dec: tuple, max_read: int, io: I64Array, peer: I64Array) -> int:
    """The component's read (compiled code only: :func:`_read_port` for serial's tuple,
    :func:`_recv_datagram` for RAW_IMU's)."""
    raise NotImplementedError("compiled code only")


def component_decode(dec: tuple, n_new: int) -> int:
    """The component's decode (compiled code only: :func:`_decode_serial` for serial's tuple,
    :func:`_decode_raw_imu` for RAW_IMU's)."""
    raise NotImplementedError("compiled code only")


#: items of each component's tuple, which tells them apart
SERIAL_ITEMS = 12
RAW_IMU_ITEMS = 18


@njit(cache=True)
def _rows_step(dec: tuple, n_new: int, step: I64Array, fast: tuple, enc: tuple) -> int:
    """Decode the ``n_new`` bytes read after the component's held tail (``dec``),
    filter the rows (``ms_rate_active`` with ``fast``: its arguments from ``bad_mask``; its
    inputs are the decoded rows) and encode them as HIGHRES_IMU (``encode_highres_imu_block``
    with ``enc``, from ``temp_mask``; the filtered rates, the decoded temperatures, the
    output flags).  Returns a :class:`RowsCode`; ``step`` int64[:class:`StepInt`] says how
    far it went."""
    step[_ROWS] = 0
    step[_FILTERED] = 0
    step[_BYTES] = 0
    n = component_decode(dec, n_new)
    if n < 0:
        return _TOO_SMALL
    if n == 0:
        return _NONE
    step[_ROWS] = n
    t_us = dec[_D_T_US][:n]
    got = ms_rate_active(t_us, dec[_D_RATE][:n], dec[_D_FLAGS][:n], 0, *fast)
    if got < 0:
        return _TOO_SMALL
    if got == 0:
        return _REFUSED
    step[_FILTERED] = got
    if got < n or fast[_F_INTS][_DUE] != 0:  # a search due inside the rows, or at their last one
        return _DUE_CODE
    nbytes = encode_highres_imu_block(t_us, fast[_F_RATE][:n], dec[_D_TEMP][:n], fast[_F_FLAGS][:n], *enc)
    if nbytes < 0:
        return _TOO_SMALL
    step[_BYTES] = nbytes
    return _UNENCODABLE if enc[_E_STATE][_FIRST_BAD] >= 0 else _SENT


def _read_port(fd: int, dec: tuple, max_read: int, io: I64Array, peer: I64Array) -> int:
    """The serial component's read: ``read`` of the port after the held tail."""
    work = dec[_D_WORK]
    pending = dec[_D_STATE][_PENDING]
    nb = c_read(fd, work.ctypes.data + pending, min(work.shape[0] - pending, max_read))
    if nb < 0:
        err = c_errno_location()[0]
        if err == _EINTR or err == _EAGAIN:
            return _RETRY
        io[_ERRNO] = err
        return _FAILED
    if nb == 0:  # readable with no data: the device is gone (pyserial's reading of it)
        return _FAILED
    return nb


def _recv_datagram(fd: int, dec: tuple, max_read: int, io: I64Array, peer: I64Array) -> int:
    """The RAW_IMU component's read: ``recvfrom`` of one datagram after the held tail, its
    sender's address into ``peer`` (:data:`PEER_WORDS`); a sender other than the one before
    sets ``io[NEW_PEER]`` (the host greets it: heartbeat, rate request)."""
    work = dec[_D_WORK]
    held = dec[_D_STATE][_HELD_DGRAM]
    for k in range(_PEER_LEN):
        peer[k] = 0
    peer[_PEER_LEN] = _SOCKADDR_BYTES  # socklen_t (uint32) in the word's low bytes: little-endian hosts
    nb = c_recvfrom(fd, work.ctypes.data + held, min(work.shape[0] - held, max_read), 0, peer.ctypes.data,
                    peer.ctypes.data + 8 * _PEER_LEN)
    if nb < 0:
        err = c_errno_location()[0]
        if err == _EINTR or err == _EAGAIN or err == _ECONNREFUSED:  # ICMP after one of our sends
            return _RETRY
        io[_ERRNO] = err
        return _FAILED
    n_len = peer[_PEER_LEN] & 0xFFFFFFFF
    same = n_len == peer[_KNOWN_LEN]
    for k in range((min(n_len, _SOCKADDR_BYTES) + 7) // 8):
        if peer[k] != peer[_KNOWN + k]:
            same = False
    if not same:
        for k in range(_PEER_LEN):
            peer[_KNOWN + k] = peer[k]
        peer[_KNOWN_LEN] = n_len
        io[_NEW_PEER] = 1
    return nb


@njit(cache=True)
def _serve(dec: tuple, fd: int, sock_fd: int, deadline_ns: int, next_refit_us: int,
           max_frames: int, max_read: int, io: I64Array, pollfd: U8Array, timespec: I64Array, peer: I64Array,
           step: I64Array, fast: tuple, enc: tuple) -> int:
    """Wake-ups of :func:`_rows_step` until ``deadline_ns`` (CLOCK_MONOTONIC, as
    ``time.monotonic_ns``), each with its I/O: ``poll`` the input ``fd`` (``pollfd``: its
    ``struct pollfd``, filled by the caller), the component's ``read`` (at most ``max_read``
    bytes into its work buffer after the held tail), the step, and ``send`` of the frames on
    the connected datagram socket ``sock_fd``, ``max_frames`` to a datagram.  The GIL is
    released for the whole loop.  Returns a :class:`ServeCode` (between wake-ups) or the
    :class:`RowsCode` of a wake-up that needs Python (``step`` and the component hold it as
    after the step; its read is ``io[READ_BYTES]`` bytes); ``io`` int64[:class:`ServeInt`]
    sums the wake-ups it finished.  ``timespec``: int64[2] scratch; ``peer``: the datagram
    component's sender (:data:`PEER_WORDS`)."""
    for k in range(io.shape[0]):
        io[k] = 0
    ts_addr = timespec.ctypes.data
    pfd_addr = pollfd.ctypes.data
    e_out = enc[_E_OUT]
    e_ends = enc[_E_ENDS]
    out_addr = e_out.ctypes.data
    d_t_us = dec[_D_T_US]
    d_seq = dec[_D_SEQ]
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
        nb = component_read(fd, dec, max_read, io, peer)
        if nb == _RETRY:
            continue
        if nb == _FAILED:
            code = _READ_FAILED
            break
        io[_READS] += 1
        code = _rows_step(dec, nb, step, fast, enc)
        if code == _NONE:
            if io[_NEW_PEER] != 0:
                code = _PEER
                break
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
        if io[_NEW_PEER] != 0:
            code = _PEER
            break
    restore_thread(gil)
    return code


# -- the exported calls: one step and one loop per input kind (the build exports one signature each) --
#: what the ahead-of-time build exports (the shared step and loop are compiled into them)
AOT_EXPORTS = ("serial_rows_step", "serial_rows_serve", "raw_imu_rows_step", "raw_imu_rows_serve")


@njit(cache=True)
def serial_rows_step(n_new: int, step: I64Array, dec: tuple, fast: tuple, enc: tuple) -> int:
    """:func:`_rows_step` for serial in: ``dec`` the serial component's tuple (``work``,
    ``state``, ``t_us``, ``seq``, ``rate``, ``temp``, ``flags``, then ``fmt``, ``lo_hi``,
    ``model``, ``counts``, ``counters``: ``decode_serial``'s arrays), ``fast``
    ``ms_rate_active``'s arguments from ``bad_mask``, ``enc`` ``encode_highres_imu_block``'s
    from ``temp_mask``."""
    return _rows_step(dec, n_new, step, fast, enc)


@njit(cache=True)
def serial_rows_serve(fd: int, sock_fd: int, deadline_ns: int, next_refit_us: int, max_frames: int,
                      max_read: int, io: I64Array, pollfd: U8Array, timespec: I64Array, peer: I64Array,
                      step: I64Array, dec: tuple, fast: tuple, enc: tuple) -> int:
    """:func:`_serve` for serial in (the port ``fd``, ``read``; ``peer`` unused), the
    components as :func:`serial_rows_step`'s."""
    return _serve(dec, fd, sock_fd, deadline_ns, next_refit_us, max_frames, max_read, io, pollfd, timespec, peer,
                  step, fast, enc)


@njit(cache=True)
def raw_imu_rows_step(n_new: int, step: I64Array, dec: tuple, fast: tuple, enc: tuple) -> int:
    """:func:`_rows_step` for MAVLink in, one datagram of ``n_new`` bytes: ``dec`` the RAW_IMU
    component's tuple (``work``, ``state``, ``t_us``, ``seq`` (rows of -1), ``rate``, ``temp``,
    ``flags``, then ``chunk_ends`` int64[1], ``mode``, ``crc_tab``, ``src``, ``scale``, ``key``,
    ``streams``, ``scratch``, ``w``, ``digest``, ``counters``:
    :meth:`gyrod.hotpath.mavlink_host.RawImuParser.rows_args`), ``fast`` and ``enc`` as
    :func:`serial_rows_step`'s."""
    return _rows_step(dec, n_new, step, fast, enc)


@njit(cache=True)
def raw_imu_rows_serve(fd: int, sock_fd: int, deadline_ns: int, next_refit_us: int, max_frames: int,
                       max_read: int, io: I64Array, pollfd: U8Array, timespec: I64Array, peer: I64Array,
                       step: I64Array, dec: tuple, fast: tuple, enc: tuple) -> int:
    """:func:`_serve` for MAVLink in: the bound datagram socket ``fd`` (``recvfrom``, one
    datagram a read, its sender in ``peer``), the components as :func:`raw_imu_rows_step`'s."""
    return _serve(dec, fd, sock_fd, deadline_ns, next_refit_us, max_frames, max_read, io, pollfd, timespec, peer,
                  step, fast, enc)


if not jit.is_compiled_library_kernel(serial_rows_serve):  # numba compiles it here: the calls it makes
    from numba.extending import overload  # noqa: E402

    from gyrod.compiled_path.libc import (  # noqa: E402
        c_clock_gettime,
        c_errno_location,
        c_poll,
        c_read,
        c_recvfrom,
        c_send,
        restore_thread,
        save_thread,
    )

    def _component(dec: object, serial: object, raw_imu: object) -> object:
        n = len(getattr(dec, "types", ()))
        return serial if n == SERIAL_ITEMS else raw_imu if n == RAW_IMU_ITEMS else None

    @overload(component_read)
    def _ov_read(fd: int, dec: tuple, max_read: int, io: I64Array, peer: I64Array) -> object:
        # (the parameters as the implementations', which numba compares)
        return _component(dec, _read_port, _recv_datagram)

    @overload(component_decode)
    def _ov_decode(dec: tuple, n_new: int) -> object:
        return _component(dec, _decode_serial, _decode_raw_imu)
