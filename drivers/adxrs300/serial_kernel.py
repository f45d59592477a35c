"""The ADXRS300 serial decoder as one numba call per read: bytes in, samples out.

This module holds the one implementation of the wire format's rules (``docs/serial-protocol.md``);
:class:`~gyrod.drivers.adxrs300.StreamDecoder` and :func:`~gyrod.drivers.adxrs300.parse_binary`
/ :func:`~gyrod.drivers.adxrs300.parse_ascii` are its Python faces.  :func:`decode_serial`
decodes any split of any byte stream, binary or ascii:

* framing (:func:`parse_frames`): the binary byte scanner (sync ``A5 5A``, type and length,
  CRC-16/CCITT-FALSE; a bad header or CRC resumes one byte after that sync; a lone trailing
  ``A5`` is held) or the ascii record grammar ``$GYR,<seq>,<t_us>,<x>,<y>,<z>,<temp>*HH\\r\\n``
  matched by hand (malformed, checksum, overlong and held-back records alike);
* the undecided tail (never more than one record, :data:`CARRY_BYTES`) stays at the front
  of the caller's ``work`` buffer, and the next read lands right after it, so the kernel
  parses one contiguous buffer;
* unwrapping of the 16-bit sequence and 32-bit time into int64 (:func:`unwrap_nearest`),
  ``GAP_BEFORE`` / ``DUPLICATE`` / ``OUT_OF_ORDER``, ``SATURATED_<axis>``, ``TEMP_VALID``,
  counts to rad/s and deg C;
* the not-fitted channel mask of boards with one or two gyros (``docs/serial-protocol.md``,
  "Boards with fewer gyros"): binary type bytes ``0x01 | mask << 4`` (mask 0..6), ascii empty
  count fields; the first frame sets the board's channels, a channel not fitted is NaN and
  never flagged, a later frame unlike the board counts ``axes_mismatch`` (and is
  ``NOT_FINITE`` when it lacks a board channel).

State lives in arrays the caller owns (:class:`SerialState` indexes ``state``; the counters
array is indexed by :class:`SerialCounter`, the fields of
:class:`~gyrod.drivers.adxrs300.DecoderCounters` in their order).  Outputs are written into
preallocated arrays; :func:`required_capacity` says how many rows a call may need.  Nothing
is allocated in the kernel.  Units: ``t_us`` sensor microseconds (unwrapped), ``rate_rad_s``
rad/s, ``temp_c`` deg C, counts raw ADC codes.

The tests check it against an independent, readable Python decoder (``tests/adxrs300_reference.py``)
on the golden files, the real recordings and seeded fuzz.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300.adc import DEFAULT_ADC_MODEL, DEFAULT_TEMP_MODEL, AdcModel, TempModel
from gyrod.drivers.adxrs300.protocol import (
    CRC16_TABLE,
    FRAME_LEN,
    MAX_ASCII_LINE,
    NOT_FITTED_SHIFT,
    SEQ_MOD,
    TIME_MOD,
)
from gyrod.estimators.jit import njit
from gyrod.samples import RAD_PER_DEG, SampleFlag

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]


class SerialFormat(enum.IntEnum):
    """The wire format argument of :func:`decode_serial`."""

    BINARY = 0
    ASCII = 1


class SerialState(enum.IntEnum):
    """Indices into the int64 ``state`` array of :func:`decode_serial`."""

    PENDING = 0  #: bytes held at the front of ``work`` (the start of an incomplete record)
    IN_SYNC = 1  #: 1 when the byte before the held bytes ended a good frame
    HAVE_LAST = 2  #: 1 once a sample has been decoded (unwrapping has a reference)
    LAST_SEQ = 3  #: unwrapped sequence number of the previous sample
    MAX_SEQ = 4  #: highest unwrapped sequence number so far
    LAST_T = 5  #: unwrapped time (us) of the previous sample
    MAX_T = 6  #: latest time (us) of an accepted (not duplicate) sample
    BOARD_ABSENT = 7  #: the board's not-fitted channel mask (bit 0 x, 1 y, 2 z), from its first frame; -1 before


N_STATE = len(SerialState)


class SerialCounter(enum.IntEnum):
    """Indices into the int64 counters array: :class:`DecoderCounters`' fields in order."""

    FRAMES = 0
    CRC_ERRORS = 1
    CHECKSUM_ERRORS = 2
    BAD_HEADER = 3
    MALFORMED = 4
    OVERLONG_LINES = 5
    JUNK_BYTES = 6
    RESYNCS = 7
    SEQ_GAPS = 8
    SAMPLES_MISSING = 9
    DUPLICATES = 10
    OUT_OF_ORDER = 11
    SATURATED = 12
    TRUNCATED_AT_EOF = 13
    AXES_MISMATCH = 14


N_COUNTERS = len(SerialCounter)
#: the longest record held back (an ascii line): ``work`` is at least this long
CARRY_BYTES = MAX_ASCII_LINE
#: shortest ascii record, ``$GYR,0,0,0,,,0*HH\r\n`` (a one-gyro board: two count fields empty)
MIN_ASCII_RECORD = 19

# ---------------------------------------------------------------- constants frozen into the kernels
_FMT_BINARY = int(SerialFormat.BINARY)
_P = int(SerialState.PENDING)
_SYNC_I = int(SerialState.IN_SYNC)
_HAVE = int(SerialState.HAVE_LAST)
_LSEQ = int(SerialState.LAST_SEQ)
_MSEQ = int(SerialState.MAX_SEQ)
_LT = int(SerialState.LAST_T)
_MT = int(SerialState.MAX_T)
_BOARD = int(SerialState.BOARD_ABSENT)
_C_FRAMES = int(SerialCounter.FRAMES)
_C_CRC = int(SerialCounter.CRC_ERRORS)
_C_CHK = int(SerialCounter.CHECKSUM_ERRORS)
_C_HDR = int(SerialCounter.BAD_HEADER)
_C_MAL = int(SerialCounter.MALFORMED)
_C_OVER = int(SerialCounter.OVERLONG_LINES)
_C_JUNK = int(SerialCounter.JUNK_BYTES)
_C_RESYNC = int(SerialCounter.RESYNCS)
_C_GAPS = int(SerialCounter.SEQ_GAPS)
_C_MISSING = int(SerialCounter.SAMPLES_MISSING)
_C_DUP = int(SerialCounter.DUPLICATES)
_C_OOO = int(SerialCounter.OUT_OF_ORDER)
_C_SAT = int(SerialCounter.SATURATED)
_C_TRUNC = int(SerialCounter.TRUNCATED_AT_EOF)
_C_AXES = int(SerialCounter.AXES_MISMATCH)
_GAP = int(SampleFlag.GAP_BEFORE)
_DUPF = int(SampleFlag.DUPLICATE)
_OOOF = int(SampleFlag.OUT_OF_ORDER)
_TEMP_VALID = int(SampleFlag.TEMP_VALID)
_NOT_FINITE = int(SampleFlag.NOT_FINITE)
_NOT_FITTED_SHIFT = NOT_FITTED_SHIFT
_MIN_ASCII = MIN_ASCII_RECORD
_FRAME_LEN = FRAME_LEN
_MAX_LINE = MAX_ASCII_LINE
_SEQ_MOD = SEQ_MOD
_TIME_MOD = TIME_MOD


_CRC_TABLE = CRC16_TABLE.astype(np.int64)  # the protocol's table as int64; numba freezes it into the code
_CRC_TABLE.flags.writeable = False


# ---------------------------------------------------------------- kernels


@njit(cache=True)
def _parse_binary(buf: U8Array, n: int, in_sync: bool, out_offset: I64Array, out_end: I64Array,
                  out_seq: I64Array, out_t: I64Array, out_counts: npt.NDArray[np.uint16],
                  out_absent: npt.NDArray[np.uint32], counters: I64Array) -> tuple[int, int, int]:
    """The binary byte scanner over ``buf[:n]`` (the contract of
    :func:`~gyrod.drivers.adxrs300.parse_binary`): frames into the output rows (raw wire seq
    and time, the counts as sent, ``out_absent`` the not-fitted mask of the type byte's high
    nibble; ``out_offset`` / ``out_end`` the frame's first byte and the byte after it, for the
    rows they are long enough for), parse counters added.  A type byte is a rate sample when
    its low nibble is 0x01 and its mask 0..6 (0x71, nothing fitted, is a bad header).  Returns
    (frames, consumed, end of the last frame)."""
    last_end = 0 if in_sync else -1
    pos = 0
    stop = -1
    m = 0
    while True:
        i = pos
        found = False
        while i + 1 < n:
            if buf[i] == 0xA5 and buf[i + 1] == 0x5A:
                found = True
                break
            i += 1
        if not found:
            break
        if i + 4 > n:
            stop = i
            break
        typ = buf[i + 2]
        if (typ & 0x0F) != 0x01 or (typ >> _NOT_FITTED_SHIFT) > 6 or buf[i + 3] != 14:
            counters[_C_HDR] += 1
            pos = i + 1
            continue
        if i + _FRAME_LEN > n:
            stop = i
            break
        crc = 0xFFFF
        for k in range(i + 2, i + 18):
            crc = ((crc << 8) & 0xFFFF) ^ _CRC_TABLE[((crc >> 8) ^ buf[k]) & 0xFF]
        if crc != buf[i + 18] | (buf[i + 19] << 8):
            counters[_C_CRC] += 1
            pos = i + 1
            continue
        if i != last_end:
            counters[_C_RESYNC] += 1
        out_seq[m] = buf[i + 4] | (buf[i + 5] << 8)
        out_t[m] = (buf[i + 6] | (buf[i + 7] << 8)
                    | (buf[i + 8] << 16) | (buf[i + 9] << 24))
        for a in range(4):
            out_counts[m, a] = buf[i + 10 + 2 * a] | (buf[i + 11 + 2 * a] << 8)
        out_absent[m] = typ >> _NOT_FITTED_SHIFT
        if m < out_offset.shape[0]:
            out_offset[m] = i
            out_end[m] = i + _FRAME_LEN
        m += 1
        pos = last_end = i + _FRAME_LEN
    if stop >= 0:
        consumed = stop
    elif n > 0 and buf[n - 1] == 0xA5 and n - 1 >= last_end:
        consumed = n - 1
    else:
        consumed = n
    counters[_C_FRAMES] += m
    counters[_C_JUNK] += consumed - _FRAME_LEN * m
    return m, consumed, last_end


@njit(cache=True)
def _find(buf: U8Array, byte: int, start: int, end: int) -> int:
    """First index in [start, end) holding ``byte``, or -1 (``bytes.find``)."""
    for i in range(start, end):
        if buf[i] == byte:
            return i
    return -1


@njit(cache=True)
def _digits(buf: U8Array, p: int, n: int, min_digits: int, max_digits: int, sep: int,
            x: int) -> tuple[int, int, int]:
    """One ``\\d{min_digits,max_digits}`` followed by ``sep`` at ``p``: returns (index after
    the separator or -1, the value (0 for no digits), the XOR so far including the digits)."""
    v = 0
    d = 0
    while d < max_digits and p < n:
        c = buf[p]
        if c < 48 or c > 57:
            break
        v = v * 10 + (c - 48)
        x ^= c
        d += 1
        p += 1
    if d < min_digits or p >= n or buf[p] != sep:
        return -1, v, x
    return p + 1, v, x


@njit(cache=True)
def _match_ascii(buf: U8Array, i: int, n: int
                 ) -> tuple[int, int, int, int, int, int, int, int, int, int]:
    """The ascii record grammar, a regular expression matched by hand, anchored at ``i`` (a ``$``):
    ``$GYR,<1-5 digits>,<1-10>,<0-5>,<0-5>,<0-5>,<1-5>*<2 hex>\\r\\n``.  Returns (end, seq,
    t_us, x, y, z, temp, received checksum, XOR of the body, not-fitted mask), end the index
    after the ``\\n``, or -1 when the bytes do not match (the other values are then
    meaningless).  An empty x, y or z field counts 0 and sets its bit (1 x, 2 y, 4 z) in the
    mask; all three empty still matches (the caller calls it malformed)."""
    p = i + 1
    if (p + 4 > n or buf[p] != 71 or buf[p + 1] != 89
            or buf[p + 2] != 82 or buf[p + 3] != 44):  # "GYR,"
        return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    x = 71 ^ 89 ^ 82 ^ 44
    p, seq, x = _digits(buf, p + 4, n, 1, 5, 44, x)
    if p < 0:
        return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    x ^= 44
    p, t_us, x = _digits(buf, p, n, 1, 10, 44, x)
    if p < 0:
        return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    absent = 0
    cx = cy = cz = 0
    for a in range(3):  # the x, y, z count fields
        x ^= 44
        q = p
        p, c, x = _digits(buf, p, n, 0, 5, 44, x)
        if p < 0:
            return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
        if p == q + 1:  # only the separator: the channel is not fitted
            absent |= 1 << a
        if a == 0:
            cx = c
        elif a == 1:
            cy = c
        else:
            cz = c
    x ^= 44
    p, ct, x = _digits(buf, p, n, 1, 5, 42, x)  # the last number ends at "*"
    if p < 0 or p + 4 > n:
        return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    hh = 0
    for k in range(2):
        c = buf[p + k]
        if 48 <= c <= 57:
            hh = hh * 16 + (c - 48)
        elif 65 <= c <= 70:
            hh = hh * 16 + (c - 55)
        elif 97 <= c <= 102:
            hh = hh * 16 + (c - 87)
        else:
            return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    if buf[p + 2] != 13 or buf[p + 3] != 10:
        return -1, 0, 0, 0, 0, 0, 0, 0, 0, 0
    return p + 4, seq, t_us, cx, cy, cz, ct, hh, x, absent


@njit(cache=True)
def _parse_ascii(buf: U8Array, n: int, in_sync: bool, out_offset: I64Array, out_end: I64Array,
                 out_seq: I64Array, out_t: I64Array, out_counts: npt.NDArray[np.uint16],
                 out_absent: npt.NDArray[np.uint32], counters: I64Array) -> tuple[int, int, int]:
    """The ascii parser over ``buf[:n]`` (the contract of
    :func:`~gyrod.drivers.adxrs300.parse_ascii`); outputs as :func:`_parse_binary`
    (``out_absent`` the mask of the empty count fields; a record with all three empty is
    malformed)."""
    pos = 0
    good = 0
    last_end = 0 if in_sync else -1
    consumed = n
    m = 0
    while True:
        i = _find(buf, 36, pos, n)  # "$"
        if i < 0:
            break
        end, seq, t_us, cx, cy, cz, ct, hh, x, absent = _match_ascii(buf, i, n)
        if end >= 0:
            if seq >= _SEQ_MOD or t_us >= _TIME_MOD or max(cx, cy, cz, ct) > 0xFFFF or absent == 7:
                counters[_C_MAL] += 1
            elif hh != x:
                counters[_C_CHK] += 1
            else:
                out_seq[m] = seq
                out_t[m] = t_us
                out_counts[m, 0] = cx
                out_counts[m, 1] = cy
                out_counts[m, 2] = cz
                out_counts[m, 3] = ct
                out_absent[m] = absent
                if m < out_offset.shape[0]:
                    out_offset[m] = i
                    out_end[m] = end
                m += 1
                if i != last_end:
                    counters[_C_RESYNC] += 1
                last_end = end
                good += end - i
                pos = end
                continue
            pos = i + 1
            continue
        limit = min(n, i + _MAX_LINE)
        nl = _find(buf, 10, i + 1, limit)
        nxt = _find(buf, 36, i + 1, nl if nl >= 0 else limit)
        if nxt >= 0 or nl >= 0:
            counters[_C_MAL] += 1
        elif n - i >= _MAX_LINE:
            counters[_C_OVER] += 1
        else:
            consumed = i  # an incomplete record: wait for more bytes
            break
        pos = i + 1
    counters[_C_FRAMES] += m
    counters[_C_JUNK] += consumed - good
    return m, consumed, last_end


@njit(cache=True)
def parse_frames(buf: U8Array, n: int, fmt: int, in_sync: int, out_offset: I64Array, out_end: I64Array,
                 out_seq: I64Array, out_t_us: I64Array, out_counts: npt.NDArray[np.uint16],
                 out_absent: npt.NDArray[np.uint32], counters: I64Array) -> int:
    """Find every valid record of format ``fmt`` (:class:`SerialFormat`) in ``buf[:n]``, without
    state between calls; ``in_sync`` 1 when the byte before ``buf`` ended a good frame.  Rows
    0..m-1 of the outputs (at least :func:`required_capacity` rows each) get the records: offsets
    of the first byte and of the byte after, raw wire seq and time, counts x, y, z, TEMP, the
    not-fitted mask; ``counters`` int64[:class:`SerialCounter`] is added to (m frames).
    Returns how many leading bytes are settled (good records and junk); the rest is an
    incomplete record that needs more bytes."""
    if fmt == _FMT_BINARY:
        consumed = _parse_binary(buf, n, in_sync != 0, out_offset, out_end, out_seq, out_t_us, out_counts,
                                 out_absent, counters)[1]
    else:
        consumed = _parse_ascii(buf, n, in_sync != 0, out_offset, out_end, out_seq, out_t_us, out_counts,
                                out_absent, counters)[1]
    return consumed


@njit(cache=True)
def unwrap_nearest(ref: int, raw: int, modulus: int) -> int:
    """The integer congruent to ``raw`` modulo ``modulus`` (even) nearest to ``ref``: the
    unwrapping of a wrapped counter, each step taken as the signed difference closest to zero
    (a step of exactly ``modulus / 2`` is taken backwards)."""
    half = modulus // 2
    return ref + (raw - ref + half) % modulus - half


@njit(cache=True)
def decode_serial(work: U8Array, n_new: int, fmt: int, state: I64Array, lo_hi: I64Array,
                  model: npt.NDArray[np.float64], out_t_us: I64Array, out_seq: I64Array,
                  out_counts: npt.NDArray[np.uint16], out_rate_rad_s: npt.NDArray[np.float64],
                  out_temp_c: npt.NDArray[np.float64], out_flags: npt.NDArray[np.uint32],
                  counters: I64Array) -> int:
    """Decode the ``n_new`` bytes that arrived (any split of the stream) after the held tail.

    ``work`` uint8: the held tail at ``work[:state[PENDING]]``, the new bytes right after it
    (read them there directly, ``readinto(work[pending:])``, or copy them); at least
    :data:`CARRY_BYTES` long.  On return the new held tail is at ``work[:state[PENDING]]``.
    ``fmt`` a :class:`SerialFormat`; ``state`` int64[:class:`SerialState`]; ``lo_hi``
    int64[6], the rail limits per axis (low x, y, z, then high: a count <= low or >= high is
    saturated); ``model`` float64[11]: rad/s per count x, y, z, rad/s at count 0 x, y, z, the
    range in rad/s x, y, z, deg C per TEMP count and deg C at count 0 (:func:`model_arrays`).
    Outputs (rows 0..n-1): ``out_t_us`` and ``out_seq`` int64 (unwrapped), ``out_counts``
    uint16 (rows, 4: x, y, z, TEMP), ``out_rate_rad_s`` float64 (rows, 3), ``out_temp_c``,
    ``out_flags`` uint32 (:class:`SampleFlag`; the parsers leave each frame's not-fitted
    mask there first, so no other scratch is needed).  ``counters``
    int64[:class:`SerialCounter`] is added to.

    Fitted channels: the first frame ever decoded sets
    ``state[BOARD_ABSENT]`` (the board's not-fitted mask).  A channel that the frame or the
    board lacks is NaN (``np.nan``), never saturated; a frame whose mask differs from the
    board's counts ``axes_mismatch``, and is flagged ``NOT_FINITE`` when it lacks a channel
    the board has.  The counts of such a channel are left in ``out_counts`` as received.

    Returns n, the samples written; -1 (nothing done) when the output rows are fewer than
    :func:`required_capacity`, or ``work`` is shorter than the held tail + ``n_new`` or
    than :data:`CARRY_BYTES`.
    """
    clen = state[_P]
    n_total = clen + n_new
    binary = fmt == _FMT_BINARY
    need = n_total // (_FRAME_LEN if binary else _MIN_ASCII)
    cap = min(out_t_us.shape[0], out_seq.shape[0], out_counts.shape[0], out_rate_rad_s.shape[0],
              out_temp_c.shape[0], out_flags.shape[0])
    if cap < need or n_new < 0 or work.shape[0] < max(n_total, _MAX_LINE):
        return -1
    buf = work
    in_sync = state[_SYNC_I] != 0
    if binary:
        # the row offsets are not wanted here: zero-length views of an output (no allocation)
        m, consumed, last_end = _parse_binary(buf, n_total, in_sync, out_seq[:0], out_seq[:0], out_seq, out_t_us,
                                              out_counts, out_flags, counters)
        max_pending = _FRAME_LEN
    else:
        m, consumed, last_end = _parse_ascii(buf, n_total, in_sync, out_seq[:0], out_seq[:0], out_seq, out_t_us,
                                             out_counts, out_flags, counters)
        max_pending = _MAX_LINE
    if m > 0:
        in_sync = last_end == consumed
    elif consumed > 0:
        in_sync = False
    start = consumed
    rest = n_total - consumed
    if rest > max_pending:  # defensive: the parsers never leave more
        counters[_C_JUNK] += rest - max_pending
        start = n_total - max_pending
        rest = max_pending
        in_sync = False
    for k in range(rest):  # forward copy: the source index is never below the target
        work[k] = buf[start + k]
    state[_P] = rest
    state[_SYNC_I] = 1 if in_sync else 0
    if m == 0:
        return 0
    # unwrap and flag, sample by sample
    if state[_HAVE] == 0:
        state[_HAVE] = 1
        state[_LSEQ] = out_seq[0]
        state[_LT] = out_t_us[0]
        state[_MSEQ] = out_seq[0] - 1
        state[_MT] = out_t_us[0] - 1
    if state[_BOARD] < 0:
        state[_BOARD] = out_flags[0]  # the first frame says which gyros the board carries
    board = state[_BOARD]
    last_seq = state[_LSEQ]
    last_t = state[_LT]
    max_seq = state[_MSEQ]
    max_t = state[_MT]
    for j in range(m):
        u = unwrap_nearest(last_seq, out_seq[j], _SEQ_MOD)
        ut = unwrap_nearest(last_t, out_t_us[j], _TIME_MOD)
        f = 0
        step = u - max_seq
        if step <= 0:
            f = _DUPF
            counters[_C_DUP] += 1
        else:
            if step > 1:
                f = _GAP
                counters[_C_GAPS] += 1
                counters[_C_MISSING] += step - 1
            max_seq = u
            if ut <= max_t:
                f |= _OOOF
                counters[_C_OOO] += 1
            else:
                max_t = ut
        absent = np.int64(out_flags[j])
        if absent != board:  # a frame unlike the board: lost board channels are NOT_FINITE
            counters[_C_AXES] += 1
            if absent & ~board & 7:
                f |= _NOT_FINITE
        off = absent | board
        sat = 0
        for a in range(3):
            if (off >> a) & 1:  # not in this frame, or not on the board: no measurement
                out_rate_rad_s[j, a] = np.nan
                continue
            c = out_counts[j, a]
            r = c * model[a] + model[3 + a]
            out_rate_rad_s[j, a] = r
            if c <= lo_hi[a] or c >= lo_hi[3 + a] or abs(r) > model[6 + a]:
                sat |= 1 << a
        if sat:
            counters[_C_SAT] += 1
        out_temp_c[j] = out_counts[j, 3] * model[9] + model[10]
        out_flags[j] = f | sat | _TEMP_VALID
        out_seq[j] = u
        out_t_us[j] = ut
        last_seq = u
        last_t = ut
    state[_LSEQ] = last_seq
    state[_LT] = last_t
    state[_MSEQ] = max_seq
    state[_MT] = max_t
    return m


@njit(cache=True)
def finish_serial(state: I64Array, counters: I64Array) -> None:
    """End of stream: a held partial record is counted
    (``truncated_at_eof``, its bytes as junk) and dropped; the decoder stays usable."""
    if state[_P] > 0:
        counters[_C_TRUNC] += 1
        counters[_C_JUNK] += state[_P]
        state[_P] = 0
        state[_SYNC_I] = 0


# ---------------------------------------------------------------- host side


def required_capacity(fmt: SerialFormat, pending: int, n_bytes: int) -> int:
    """Output rows :func:`decode_serial` needs for ``n_bytes`` after ``pending`` held ones."""
    return (pending + n_bytes) // (FRAME_LEN if fmt is SerialFormat.BINARY else MIN_ASCII_RECORD)


def new_state() -> I64Array:
    """A fresh ``state`` array: nothing held, in sync, no sample seen, the board's
    channels not known."""
    st = np.zeros(N_STATE, np.int64)
    st[SerialState.IN_SYNC] = 1
    st[SerialState.BOARD_ABSENT] = -1
    return st


def model_arrays(adc_models: AdcModel | Sequence[AdcModel] = DEFAULT_ADC_MODEL,
                 temp_model: TempModel = DEFAULT_TEMP_MODEL) -> tuple[I64Array, npt.NDArray[np.float64]]:
    """The ``lo_hi`` and ``model`` arguments of :func:`decode_serial` for these models
    (ValueError for anything but one AdcModel or three)."""
    models = (adc_models,) * 3 if isinstance(adc_models, AdcModel) else tuple(adc_models)
    if len(models) != 3 or not all(isinstance(m, AdcModel) for m in models):
        raise ValueError("adc_models must be one AdcModel or three (x, y, z)")
    lo_hi = np.array([m.rail_margin_counts for m in models] + [m.full_count - m.rail_margin_counts for m in models],
                     np.int64)
    tm = temp_model
    model = np.array(
        [m.rad_s_per_count for m in models] + [m.rad_s_at_zero_count for m in models]
        + [m.range_dps * RAD_PER_DEG for m in models]
        + [tm.vref_v / (1 << tm.bits) / tm.v_per_k, 25.0 - tm.v_at_25c / tm.v_per_k],
        np.float64,
    )
    return lo_hi, model
