"""MAVLink in numba: the HIGHRES_IMU encoder of the output path and the RAW_IMU parser of the
input path, each one call per wake-up over preallocated arrays.

**Encoder** (:func:`encode_highres_imu_block`): a block of samples to MAVLink 2 HIGHRES_IMU
frames back to back in one byte buffer, byte-identical to pymavlink's ``pack`` as
:func:`gyrod.outputs.mavout.encode_highres_imu` drives it: ``time_usec`` = ``t_us``,
x/y/zgyro float32 (a non-finite axis sent as 0 with its ``fields_updated`` bit clear), the
temperature (bit 0x1000) where finite and valid, ``id``; every other field 0; the payload's
trailing zero bytes trimmed (MAVLink 2); sequence number, system and component id; CRC with
CRC_EXTRA 93; with a key, MAVLink 2 signing (link id, 48-bit timestamp in 10 us units since
2015-01-01, +1 per frame, ``sha256(key + frame up to the timestamp)[:6]``).  What pymavlink
refuses (``t_us`` < 0, a finite value beyond float32) stops the kernel at that sample with
the state of the frames before it, as pymavlink's exception leaves its encoder
(:class:`EncState` ``FIRST_BAD``); the host raises ``ValueError``.

:func:`encode_named_value_floats` writes k NAMED_VALUE_FLOAT frames (the daemon's
diagnostics) back to back the same way, on the same sequence number and signing timestamp;
both encoders finish their frames (header, CRC, trimming, signature) with one helper,
:func:`_finish_frame`.

**Parser** (:func:`parse_mavlink_chunks`, :func:`parse_tlog`): MAVLink 1 and 2 bytes to the
samples of one RAW_IMU source, with the counts of :class:`gyrod.drivers.mavlink_in.MavlinkCounters`,
the same as pymavlink's robust parser feeding :class:`~gyrod.drivers.mavlink_in.MessageSorter`:

* per chunk (one ``parse_buffer`` call of ``MavlinkDriver.feed``; a datagram, or what a
  stream read returned): a run of bytes that is no magic is one BAD_DATA; a frame whose
  length is known consumes all of it, as a message (its CRC checked with CRC_EXTRA, or an
  unknown id taken unchecked, as pymavlink does) or a BAD_DATA (CRC, unknown incompat
  flags); the incomplete tail stays at the front of the caller's ``work`` buffer, and the
  next bytes land right after it, so every step reads one contiguous buffer;
* with a key (``VERIFY``), :class:`gyrod.mavlink.signing.SignatureGuard` first: frame
  checks, ``unsigned``, ``replayed`` (per stream, or a new stream more than 60 s behind),
  ``bad_signature``, timestamps learned only from good signatures; only accepted frames are
  parsed.  Streams live in a fixed table (:data:`STREAM_SLOTS`); a valid stream beyond it is
  rejected and counted (``STREAMS_FULL``) where the guard's dict would grow;
* :func:`parse_tlog` replays pymavlink's reading of a ``.tlog`` exactly (``mavlink_connection``
  opens one as ``mavmmaplog``: its index pass first reads one message of every type and
  leaves the parser state behind, :func:`tlog_index_offsets`; then ``mavlogfile.recv_msg``:
  an 8-byte timestamp before every message, also after a BAD_DATA; reads of
  ``bytes_needed``; the timestamp scan after corrupt data), so the samples equal
  ``gyrod.replay.tlog``'s.  pymavlink's quirks come along: one garbage timestamp on a good
  frame followed by a BAD_DATA makes it scan, and lose, the rest of the file.

A RAW_IMU whose ``time_usec`` is 2**63 or more is dropped and counted (``TIME_OVERFLOW``);
the Python path raises ``OverflowError`` there (``np.array(..., np.int64)``): the one place
where the kernel does not copy the reference, because the reference crashes.

Constants of the wire format (ids 27, 105 and 251, their CRC_EXTRA, payload layouts) are checked
against pymavlink's definitions when a host object of :mod:`gyrod.hotpath.mavlink_host` is
built (``dialect_tables``); this module does not import pymavlink.

Size (~760 lines), kept in one module: the encoder and the parser share the frame layout,
the constants checked against pymavlink and the CRC and signing code; the host classes
live in :mod:`gyrod.hotpath.mavlink_host`.
"""

from __future__ import annotations

import enum

import numpy as np
import numpy.typing as npt

from gyrod.estimators.jit import njit
from gyrod.hotpath.crypto import SCHEDULE_WORDS, sha256_into, x25_crc
from gyrod.samples import SampleFlag

U8Array = npt.NDArray[np.uint8]
I64Array = npt.NDArray[np.int64]
F64Array = npt.NDArray[np.float64]

MAGIC_V1 = 0xFE
MAGIC_V2 = 0xFD
RAW_IMU_ID = 27
RAW_IMU_CRC_EXTRA = 144
RAW_IMU_FORMAT = "<QhhhhhhhhhBh"
HIGHRES_IMU_ID = 105
HIGHRES_IMU_CRC_EXTRA = 93
HIGHRES_IMU_FORMAT = "<QfffffffffffffHB"
HIGHRES_PAYLOAD = 63
SIGNATURE_BLOCK = 13
#: the longest HIGHRES_IMU frame: header 10 + payload 63 + CRC 2 + signature 13
MAX_HIGHRES_FRAME = 10 + HIGHRES_PAYLOAD + 2 + SIGNATURE_BLOCK
NAMED_VALUE_FLOAT_ID = 251
NAMED_VALUE_FLOAT_CRC_EXTRA = 170
NAMED_VALUE_FLOAT_FORMAT = "<If10s"
NAMED_VALUE_FLOAT_PAYLOAD = 18
NAMED_VALUE_FLOAT_NAME_LEN = 10
#: the longest NAMED_VALUE_FLOAT frame: header 10 + payload 18 + CRC 2 + signature 13
MAX_NAMED_VALUE_FLOAT_FRAME = 10 + NAMED_VALUE_FLOAT_PAYLOAD + 2 + SIGNATURE_BLOCK
#: the longest MAVLink frame
MAX_FRAME = 10 + 255 + 2 + SIGNATURE_BLOCK
#: the held tail (pymavlink's buffer, the guard's pending bytes) is shorter than one frame:
#: ``work`` and the tlog reader's ``carry`` are at least this long
CARRY_BYTES = 512
#: SHA-256 scratch: key 32 + the longest frame to its timestamp, padded
SCRATCH_BYTES = 384
#: streams (link id, system, component) the signature check remembers
STREAM_SLOTS = 256
#: the shortest frame that can be a RAW_IMU (MAVLink 1, empty payload: pymavlink pads it)
MIN_RAW_IMU_FRAME = 8
#: a new stream's timestamp may be this far behind the guard's (60 s in 10 us units)
NEW_STREAM_WINDOW = 6_000_000
_TLOG_SCAN_S = 3 * 24 * 60 * 60  # pymavlink's mavlogfile: a timestamp this far off is no timestamp


class EncState(enum.IntEnum):
    """Indices into the encoder's int64 ``state``."""

    SEQ = 0  #: sequence number of the next frame (0..255)
    SIGN_TS = 1  #: signing timestamp of the next signed frame (10 us units since 2015)
    FIRST_BAD = 2  #: index of the sample pymavlink would refuse, -1 when none


class ParseMode(enum.IntFlag):
    """Options of :func:`parse_mavlink_chunks`."""

    NONE = 0
    DATAGRAM = 1  #: each chunk is a whole datagram: the guard drops an incomplete tail
    VERIFY = 2  #: check signatures first (SignatureGuard)
    ALLOW_UNSIGNED = 4  #: with VERIFY: pass unsigned frames on (counted)


class ParseState(enum.IntEnum):
    """Indices into the parser's int64 ``state``."""

    HELD = 0  #: bytes held at the front of ``work`` (pymavlink's buffer, or the guard's pending)
    EXPECTED = 1  #: pymavlink's ``expected_length``
    CARRY_LEN = 2  #: tlog: bytes in pymavlink's buffer (``carry``)
    GUARD_TS = 3  #: the guard's timestamp (10 us units since 2015)
    N_STREAMS = 4  #: used rows of the stream table
    HAVE_NEWEST = 5  #: 1 once a sample time is known
    NEWEST_T_US = 6  #: the newest sample time (us): not after it is OUT_OF_ORDER
    FILE_POS = 7  #: tlog: bytes of the file read
    LAST_BAD = 8  #: tlog: the last message was a BAD_DATA
    HAVE_LAST_TS = 9  #: tlog: a good message has been read (``times[LAST_GOOD]`` valid)
    DONE = 10  #: tlog: the reader returned None (end of file)


class TlogTime(enum.IntEnum):
    """Indices into :func:`parse_tlog`'s float64 ``times`` (seconds, as pymavlink keeps them)."""

    CURRENT = 0  #: the timestamp read before the current message
    LAST_GOOD = 1  #: the timestamp of the last message that was no BAD_DATA


class MavCounter(enum.IntEnum):
    """Indices into the parser's int64 counters (MavlinkCounters' names where they exist)."""

    MESSAGES = 0  #: well-formed messages (known or unknown id)
    IMU_SAMPLES = 1  #: samples of the selected source delivered
    BAD_DATA = 2  #: BAD_DATA results (junk runs, CRC errors, unknown incompat flags)
    OTHER_MESSAGES = 3
    WRONG_SOURCE = 4
    OUT_OF_ORDER = 5
    BYTES_RECEIVED = 6
    UNSIGNED = 7
    BAD_SIGNATURE = 8
    REPLAYED = 9
    ACCEPTED = 10  #: frames whose signature checked out
    GUARD_JUNK_BYTES = 11
    TIME_OVERFLOW = 12  #: RAW_IMU dropped: time_usec >= 2**63 (the Python path raises)
    STREAMS_FULL = 13  #: signed frames rejected: the stream table is full


N_PARSE_STATE = len(ParseState)
N_MAV_COUNTERS = len(MavCounter)

_SEQ = int(EncState.SEQ)
_STS = int(EncState.SIGN_TS)
_BAD = int(EncState.FIRST_BAD)
_DATAGRAM = int(ParseMode.DATAGRAM)
_VERIFY = int(ParseMode.VERIFY)
_ALLOW = int(ParseMode.ALLOW_UNSIGNED)
_HELD = int(ParseState.HELD)
_CL = int(ParseState.CARRY_LEN)
_EL = int(ParseState.EXPECTED)
_GTS = int(ParseState.GUARD_TS)
_NS = int(ParseState.N_STREAMS)
_HN = int(ParseState.HAVE_NEWEST)
_NT = int(ParseState.NEWEST_T_US)
_FP = int(ParseState.FILE_POS)
_LB = int(ParseState.LAST_BAD)
_HTS = int(ParseState.HAVE_LAST_TS)
_DONE = int(ParseState.DONE)
_TC = int(TlogTime.CURRENT)
_TL = int(TlogTime.LAST_GOOD)
_C_MSG = int(MavCounter.MESSAGES)
_C_IMU = int(MavCounter.IMU_SAMPLES)
_C_BAD = int(MavCounter.BAD_DATA)
_C_OTHER = int(MavCounter.OTHER_MESSAGES)
_C_WRONG = int(MavCounter.WRONG_SOURCE)
_C_OOO = int(MavCounter.OUT_OF_ORDER)
_C_BYTES = int(MavCounter.BYTES_RECEIVED)
_C_UNS = int(MavCounter.UNSIGNED)
_C_BADSIG = int(MavCounter.BAD_SIGNATURE)
_C_REPLAY = int(MavCounter.REPLAYED)
_C_ACC = int(MavCounter.ACCEPTED)
_C_GJUNK = int(MavCounter.GUARD_JUNK_BYTES)
_C_TOVF = int(MavCounter.TIME_OVERFLOW)
_C_FULL = int(MavCounter.STREAMS_FULL)
_F_OOO = int(SampleFlag.OUT_OF_ORDER)
_F_TEMP = int(SampleFlag.TEMP_VALID)
#: HIGHRES_IMU ``fields_updated`` bits (HIGHRES_IMU_UPDATED_*; checked against pymavlink by the host)
UPDATED_XGYRO, UPDATED_YGYRO, UPDATED_ZGYRO, UPDATED_TEMPERATURE = 0x08, 0x10, 0x20, 0x1000


# ================================================================ encoder


@njit(cache=True)
def _put_f32(out: U8Array, at: int, x: float) -> bool:
    """``x`` as float32 (round to nearest, as struct.pack 'f'), little-endian; False when
    a finite ``x`` overflows float32 (pymavlink raises OverflowError there)."""
    y = np.float32(x)
    if np.isinf(y) and not np.isinf(x):
        return False
    bits = y.view(np.uint32)
    for k in range(4):
        out[at + k] = (bits >> np.uint32(8 * k)) & np.uint32(0xFF)
    return True


@njit(cache=True)
def _finish_frame(f: U8Array, max_payload: int, msg_id: int, crc_extra: int, seq: int, sysid: int, compid: int,
                  key: U8Array, sign: int, link_id: int, ts: int, scratch: U8Array, w: I64Array) -> int:
    """Make the frame at ``f[0:]`` whose payload (``max_payload`` bytes) is at ``f[10:]`` a
    MAVLink 2 frame as pymavlink's ``pack`` does: the payload's trailing zero bytes trimmed
    (at least one byte kept), the header (sequence ``seq``, ids, the 24-bit ``msg_id``;
    incompat flag 1 when ``sign`` != 0), the CRC with ``crc_extra``, and with ``sign`` the
    signature block (``link_id``, the 48-bit timestamp ``ts``, ``sha256(key + frame up to the
    timestamp)[:6]``).  Returns the frame's length; the caller advances the sequence number
    and, when signed, the timestamp (+1)."""
    plen = max_payload
    while plen > 1 and f[10 + plen - 1] == 0:
        plen -= 1
    f[0] = MAGIC_V2
    f[1] = plen
    f[2] = 1 if sign != 0 else 0
    f[3] = 0
    f[4] = seq
    f[5] = sysid
    f[6] = compid
    f[7] = msg_id & 0xFF
    f[8] = (msg_id >> 8) & 0xFF
    f[9] = (msg_id >> 16) & 0xFF
    end = 10 + plen
    crc = x25_crc(f, 1, end, crc_extra)
    f[end] = crc & 0xFF
    f[end + 1] = crc >> 8
    end += 2
    if sign != 0:
        f[end] = link_id
        for k in range(6):
            f[end + 1 + k] = (ts >> (8 * k)) & 0xFF
        end += 7
        for k in range(32):
            scratch[k] = key[k]
        for k in range(end):
            scratch[32 + k] = f[k]
        sha256_into(scratch, 32 + end, w, f, end, 6)
        end += 6
    return end


@njit(cache=True)
def encode_highres_imu_block(t_us: I64Array, rate_rad_s: F64Array, temp_c: F64Array, flags: npt.NDArray[np.uint32],
                             temp_mask: int, ids: I64Array, key: U8Array, sign: int, link_id: int,
                             state: I64Array, out: U8Array, frame_ends: I64Array, scratch: U8Array,
                             w: I64Array) -> int:
    """HIGHRES_IMU frames for samples 0..n-1 (n = ``t_us.shape[0]``) into ``out``.

    ``t_us`` sensor time (us), ``rate_rad_s`` (n, 3) rad/s, ``temp_c`` deg C (NaN: none),
    ``flags``: with ``temp_mask`` != 0 the temperature is sent only where ``flags &
    temp_mask``; ``ids`` int64[3]: system, component, imu id; ``key`` the 32-byte secret,
    used when ``sign`` != 0, with ``link_id``; ``state`` int64[:class:`EncState`] (sequence and
    signing timestamp advance per frame); ``frame_ends`` int64[n]: end offset of each frame.
    ``scratch`` uint8[:data:`SCRATCH_BYTES`], ``w`` int64[64]: SHA-256 work space.

    Returns the bytes written, or -1 (nothing done) when ``out`` is shorter than
    n * :data:`MAX_HIGHRES_FRAME` or another array is too short.  A sample pymavlink would
    refuse stops the block there: ``state[FIRST_BAD]`` = its index, frames before it written.
    """
    n = t_us.shape[0]
    if (out.shape[0] < n * MAX_HIGHRES_FRAME or frame_ends.shape[0] < n or rate_rad_s.shape[0] < n
            or temp_c.shape[0] < n or flags.shape[0] < n or scratch.shape[0] < SCRATCH_BYTES
            or w.shape[0] < SCHEDULE_WORDS or (sign != 0 and key.shape[0] != 32)):
        return -1
    state[_BAD] = -1
    pos = 0
    seq = state[_SEQ]
    ts = state[_STS]
    sysid = ids[0]
    compid = ids[1]
    imu_id = ids[2]
    for i in range(n):
        t = t_us[i]
        if t < 0:
            state[_BAD] = i
            break
        f = out[pos:]
        # payload at f[10:73]: time_usec, 3 x acc, 3 x gyro, 3 x mag, 3 x pressure, temperature,
        # fields_updated, id
        for k in range(8):
            f[10 + k] = (t >> (8 * k)) & 0xFF
        for k in range(18, 70):
            f[k] = 0
        fu = 0
        ok = True
        for a in range(3):
            r = rate_rad_s[i, a]
            if np.isfinite(r):
                fu |= UPDATED_XGYRO << a
                ok = ok and _put_f32(f, 30 + 4 * a, r)
        tc = temp_c[i]
        if np.isfinite(tc) and (temp_mask == 0 or (flags[i] & temp_mask) != 0):
            fu |= UPDATED_TEMPERATURE
            ok = ok and _put_f32(f, 66, tc)
        if not ok:
            state[_BAD] = i
            break
        f[70] = fu & 0xFF
        f[71] = fu >> 8
        f[72] = imu_id
        end = _finish_frame(f, HIGHRES_PAYLOAD, HIGHRES_IMU_ID, HIGHRES_IMU_CRC_EXTRA, seq, sysid, compid, key,
                            sign, link_id, ts, scratch, w)
        if sign != 0:
            ts += 1
        pos += end
        frame_ends[i] = pos
        seq = (seq + 1) % 256
    state[_SEQ] = seq
    state[_STS] = ts
    return pos


@njit(cache=True)
def encode_named_value_floats(names: U8Array, values: F64Array, time_boot_ms: int, ids: I64Array, key: U8Array,
                              sign: int, link_id: int, state: I64Array, out: U8Array, scratch: U8Array,
                              w: I64Array) -> int:
    """NAMED_VALUE_FLOAT frames for values 0..k-1 (k = ``values.shape[0]``) back to back into
    ``out``, byte-identical to pymavlink's ``named_value_float_encode(time_boot_ms, name,
    value).pack`` one after another: ``time_boot_ms`` (uint32: taken modulo 2**32),
    ``value`` float32 (a value that is not finite is sent as NaN, 0x7FC00000, as
    ``struct.pack`` packs ``math.nan``), ``name`` = ``names[i]`` (uint8[k, 10], ASCII padded
    with zero bytes); system and component id ``ids[0]``, ``ids[1]``.  Sequence number and
    signing as :func:`encode_highres_imu_block` (the same ``state``, ``key``, ``sign``,
    ``link_id``, ``scratch``, ``w``), so both kernels number one stream.

    Returns the bytes written, or -1 (nothing done) when ``out`` is shorter than
    k * :data:`MAX_NAMED_VALUE_FLOAT_FRAME`, ``names`` is not (>= k, 10) or a work array is
    too short.  A finite value beyond float32 (pymavlink raises OverflowError) stops the
    frames there: ``state[FIRST_BAD]`` = its index, the frames before it written.
    """
    k = values.shape[0]
    if (out.shape[0] < k * MAX_NAMED_VALUE_FLOAT_FRAME or names.shape[0] < k
            or names.shape[1] != NAMED_VALUE_FLOAT_NAME_LEN or scratch.shape[0] < SCRATCH_BYTES
            or w.shape[0] < SCHEDULE_WORDS or (sign != 0 and key.shape[0] != 32)):
        return -1
    state[_BAD] = -1
    pos = 0
    seq = state[_SEQ]
    ts = state[_STS]
    sysid = ids[0]
    compid = ids[1]
    ms = time_boot_ms & 0xFFFFFFFF
    for i in range(k):
        f = out[pos:]
        # payload at f[10:28]: time_boot_ms, value, name
        for b in range(4):
            f[10 + b] = (ms >> (8 * b)) & 0xFF
        v = values[i]
        if np.isfinite(v):
            if not _put_f32(f, 14, v):
                state[_BAD] = i
                break
        else:
            f[14] = 0x00
            f[15] = 0x00
            f[16] = 0xC0
            f[17] = 0x7F
        for b in range(NAMED_VALUE_FLOAT_NAME_LEN):
            f[18 + b] = names[i, b]
        end = _finish_frame(f, NAMED_VALUE_FLOAT_PAYLOAD, NAMED_VALUE_FLOAT_ID, NAMED_VALUE_FLOAT_CRC_EXTRA, seq,
                            sysid, compid, key, sign, link_id, ts, scratch, w)
        if sign != 0:
            ts += 1
        pos += end
        seq = (seq + 1) % 256
    state[_SEQ] = seq
    state[_STS] = ts
    return pos


# ================================================================ parser


@njit(cache=True)
def _decode_frame(buf: U8Array, p: int, el: int, crc_tab: npt.NDArray[np.int16],
                  src: I64Array, scale: float, state: I64Array, out_t_us: I64Array, out_rate: F64Array,
                  out_temp: F64Array, out_flags: npt.NDArray[np.uint32], counters: I64Array, row: int
                  ) -> tuple[bool, int]:
    """pymavlink's ``decode`` of the ``el``-byte frame at ``p`` and MessageSorter.add of the
    result.  Returns (a message, not BAD_DATA; the new output row count)."""
    v2 = buf[p] == MAGIC_V2
    inc = buf[p + 2] if v2 else 0
    if v2 and (inc & ~1) != 0:
        counters[_C_BAD] += 1
        return False, row
    sig = SIGNATURE_BLOCK if (inc & 1) != 0 else 0
    hl = 10 if v2 else 6
    if v2:
        msgid = (buf[p + 7] | (buf[p + 8] << 8)
                 | (buf[p + 9] << 16))
    else:
        msgid = buf[p + 5]
    if msgid >= crc_tab.shape[0] or crc_tab[msgid] < 0:  # MAVLink_unknown: no CRC check
        counters[_C_MSG] += 1
        counters[_C_OTHER] += 1
        return True, row
    crc_at = p + el - 2 - sig
    crc = buf[crc_at] | (buf[crc_at + 1] << 8)
    if x25_crc(buf, p + 1, crc_at, crc_tab[msgid]) != crc:
        counters[_C_BAD] += 1
        return False, row
    counters[_C_MSG] += 1
    if msgid != RAW_IMU_ID:
        counters[_C_OTHER] += 1
        return True, row
    sysid = buf[p + 5] if v2 else buf[p + 3]
    compid = buf[p + 6] if v2 else buf[p + 4]
    if (src[0] >= 0 and sysid != src[0]) or (src[1] >= 0 and compid != src[1]):
        counters[_C_WRONG] += 1
        return True, row
    pay = p + hl
    plen = crc_at - pay
    imu_id = buf[pay + 26] if plen > 26 else 0
    if imu_id != src[2]:
        counters[_C_WRONG] += 1
        return True, row
    t = np.int64(0)  # the 8 bytes little-endian, wrapping into the sign bit (>= 2**63: negative)
    for k in range(8):
        if k < plen:
            t |= np.int64(buf[pay + k]) << np.int64(8 * k)
    if t < 0:
        counters[_C_TOVF] += 1
        return True, row
    for a in range(3):
        k = 14 + 2 * a
        lo = buf[pay + k] if k < plen else 0
        hi = buf[pay + k + 1] if k + 1 < plen else 0
        g = lo | (hi << 8)
        if g >= 32768:
            g -= 65536
        out_rate[row, a] = g * scale
    lo = buf[pay + 27] if plen > 27 else 0
    hi = buf[pay + 28] if plen > 28 else 0
    raw_t = lo | (hi << 8)
    if raw_t >= 32768:
        raw_t -= 65536
    fl = 0
    if raw_t != 0:
        out_temp[row] = raw_t * 1e-2
        fl = _F_TEMP
    else:
        out_temp[row] = np.nan
    if state[_HN] != 0 and t <= state[_NT]:
        fl |= _F_OOO
        counters[_C_OOO] += 1
    else:
        state[_HN] = 1
        state[_NT] = t
    out_t_us[row] = t
    out_flags[row] = fl
    counters[_C_IMU] += 1
    return True, row + 1


@njit(cache=True)
def _parse_one(buf: U8Array, p: int, n: int, crc_tab: npt.NDArray[np.int16], src: I64Array,
               scale: float, state: I64Array, out_t_us: I64Array, out_rate: F64Array, out_temp: F64Array,
               out_flags: npt.NDArray[np.uint32], counters: I64Array, row: int) -> tuple[int, int, int]:
    """One ``__parse_char_legacy`` step (robust parsing) at ``p`` of pymavlink's buffer
    ``buf[p:n]``.  Returns (0 nothing / 1 BAD_DATA / 2 a message, the new position, the new
    row count)."""
    if p >= n:
        return 0, p, row
    b = buf[p]
    hl = 10 if b == MAGIC_V2 else 6
    if b != MAGIC_V2 and b != MAGIC_V1:
        q = p + 1
        while q < n:
            c = buf[q]
            if c == MAGIC_V2 or c == MAGIC_V1:
                break
            q += 1
        counters[_C_BAD] += 1
        state[_EL] = hl + 2
        return 1, q, row
    if n - p >= 3:
        el = buf[p + 1] + hl + 2
        if b == MAGIC_V2 and (buf[p + 2] & 1) != 0:
            el += SIGNATURE_BLOCK
        state[_EL] = el
    el = state[_EL]
    if el >= hl + 2 and n - p >= el:
        state[_EL] = hl + 2
        ok, row = _decode_frame(buf, p, el, crc_tab, src, scale, state, out_t_us, out_rate,
                                out_temp, out_flags, counters, row)
        return 2 if ok else 1, p + el, row
    return 0, p, row


@njit(cache=True)
def _guard_check(buf: U8Array, i: int, end: int, body_len: int, signed: bool,
                 crc_tab: npt.NDArray[np.int16], mode: int, key: U8Array, streams: I64Array, state: I64Array,
                 scratch: U8Array, w: I64Array, digest: U8Array, counters: I64Array) -> int:
    """SignatureGuard._check of the frame [i, end): 1 accept, 0 reject (counted), -1 not a frame."""
    v2 = buf[i] == MAGIC_V2
    if v2:
        msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
        sysid = buf[i + 5]
        compid = buf[i + 6]
    else:
        msgid = buf[i + 5]
        sysid = buf[i + 3]
        compid = buf[i + 4]
    known = msgid < crc_tab.shape[0] and crc_tab[msgid] >= 0
    if known:
        crc = buf[i + body_len] | (buf[i + body_len + 1] << 8)
        if x25_crc(buf, i + 1, i + body_len, crc_tab[msgid]) != crc:
            return -1
    elif not signed:
        return -1
    if not signed:
        counters[_C_UNS] += 1
        return 1 if (mode & _ALLOW) != 0 else 0
    sig_at = end - SIGNATURE_BLOCK
    link = buf[sig_at]
    ts = 0
    for k in range(6):
        ts |= buf[sig_at + 1 + k] << (8 * k)
    skey = (link << 16) | (sysid << 8) | compid
    slot = -1
    for s in range(state[_NS]):
        if streams[s, 0] == skey:
            slot = s
            break
    if (slot >= 0 and ts <= streams[slot, 1]) or (slot < 0 and ts + NEW_STREAM_WINDOW < state[_GTS]):
        counters[_C_REPLAY] += 1
        return 0
    m = sig_at + 7 - i
    for k in range(32):
        scratch[k] = key[k]
    for k in range(m):
        scratch[32 + k] = buf[i + k]
    sha256_into(scratch, 32 + m, w, digest, 0, 6)
    diff = 0
    for k in range(6):
        diff |= digest[k] ^ buf[sig_at + 7 + k]
    if diff != 0:
        if not known:
            return -1
        counters[_C_BADSIG] += 1
        return 0
    if slot < 0:
        if state[_NS] >= streams.shape[0]:
            counters[_C_FULL] += 1
            return 0
        slot = state[_NS]
        state[_NS] += 1
        streams[slot, 0] = skey
    streams[slot, 1] = ts
    if ts > state[_GTS]:
        state[_GTS] = ts
    counters[_C_ACC] += 1
    return 1


@njit(cache=True)
def parse_mavlink_chunks(work: U8Array, n_new: int, chunk_ends: I64Array, mode: int, state: I64Array,
                         crc_tab: npt.NDArray[np.int16], src: I64Array, scale: float, key: U8Array,
                         streams: I64Array, scratch: U8Array, w: I64Array, digest: U8Array, out_t_us: I64Array,
                         out_rate: F64Array, out_temp: F64Array, out_flags: npt.NDArray[np.uint32],
                         counters: I64Array) -> int:
    """Parse ``n_new`` new bytes in chunks (``chunk_ends``: cumulative ends, relative to the
    first new byte), in order, each as one ``MavlinkDriver.feed`` (``mode``: :class:`ParseMode`),
    into RAW_IMU samples.

    ``work`` uint8: the held tail at ``work[:state[HELD]]`` (pymavlink's buffer, or the
    guard's pending bytes with VERIFY), the new bytes right after it (received there
    directly, or copied); at least :data:`CARRY_BYTES` long; on return the new held tail is
    at its front.  ``state`` int64[:class:`ParseState`]; ``crc_tab`` int16: CRC_EXTRA by
    message id, -1 for ids the dialect does not know (:func:`dialect_tables`); ``src``
    int64[3]: system id, component id (-1 = any), instance; ``scale`` gyro field to rad/s
    (1e-3 for mrad/s); ``key`` the 32-byte secret (VERIFY); ``streams`` int64[slots, 2]
    (:data:`STREAM_SLOTS`); ``scratch`` uint8[:data:`SCRATCH_BYTES`], ``w`` int64[64],
    ``digest`` uint8[32]: work space.  Outputs: ``out_t_us`` (us), ``out_rate`` (rows, 3)
    rad/s, ``out_temp`` deg C (NaN: none), ``out_flags`` uint32; ``counters``
    int64[:class:`MavCounter`] is added to.

    Returns the samples written, or -1 (nothing done) when fewer output rows than
    (held + new bytes) // :data:`MIN_RAW_IMU_FRAME` + 1, ``work`` too short, or a work array
    too short.
    """
    held = state[_HELD]
    total = held + n_new
    cap = min(out_t_us.shape[0], out_rate.shape[0], out_temp.shape[0], out_flags.shape[0])
    if (cap < total // MIN_RAW_IMU_FRAME + 1 or n_new < 0 or work.shape[0] < max(total, CARRY_BYTES)
            or scratch.shape[0] < SCRATCH_BYTES or w.shape[0] < SCHEDULE_WORDS or digest.shape[0] < 32
            or (chunk_ends.shape[0] == 0 and n_new != 0)
            or (chunk_ends.shape[0] > 0 and chunk_ends[chunk_ends.shape[0] - 1] != n_new)
            or ((mode & _VERIFY) != 0 and key.shape[0] != 32)):
        return -1
    buf = work
    row = 0
    p = 0  # start of what pymavlink (or the guard) holds: the held tail runs on into each chunk
    start = held
    for c in range(chunk_ends.shape[0]):
        n = held + chunk_ends[c]  # this chunk ends here; buf[p:n] is held bytes + chunk
        counters[_C_BYTES] += n - start
        start = n
        if (mode & _VERIFY) == 0:
            while True:  # parse_buffer: parse steps until one gives nothing
                kind, p, row = _parse_one(buf, p, n, crc_tab, src, scale, state, out_t_us, out_rate, out_temp,
                                          out_flags, counters, row)
                if kind == 0:
                    break
            continue
        # SignatureGuard.filter over buf[p:n]; accepted frames go to pymavlink whole
        i = p
        while i < n:
            b0 = buf[i]
            if b0 != MAGIC_V1 and b0 != MAGIC_V2:
                j = i + 1
                while j < n and buf[j] != MAGIC_V1 and buf[j] != MAGIC_V2:
                    j += 1
                counters[_C_GJUNK] += j - i
                i = j
                continue
            if n - i < 3:
                break
            plen = buf[i + 1]
            if b0 == MAGIC_V2:
                signed = (buf[i + 2] & 1) != 0
                body_end = i + 10 + plen
                end = body_end + 2 + (SIGNATURE_BLOCK if signed else 0)
            else:
                signed = False
                body_end = i + 6 + plen
                end = body_end + 2
            if end > n:
                break
            v = _guard_check(buf, i, end, body_end - i, signed, crc_tab, mode, key, streams, state, scratch, w,
                             digest, counters)
            if v < 0:
                counters[_C_GJUNK] += 1
                i += 1
                continue
            if v == 1:
                _, row = _decode_frame(buf, i, end - i, crc_tab, src, scale, state, out_t_us, out_rate, out_temp,
                                       out_flags, counters, row)
            i = end
        if i < n and (mode & _DATAGRAM) != 0:
            counters[_C_GJUNK] += n - i
            i = n
        p = i
    rest = total - p
    for k in range(rest):  # forward copy to the front: the source index is never below the target
        buf[k] = buf[p + k]
    state[_HELD] = rest
    return row


@njit(cache=True)
def parse_tlog(file: U8Array, state: I64Array, times: F64Array, carry: U8Array, crc_tab: npt.NDArray[np.int16],
               src: I64Array, scale: float, out_t_us: I64Array, out_rate: F64Array, out_temp: F64Array,
               out_flags: npt.NDArray[np.uint32], counters: I64Array, max_messages: int) -> int:
    """pymavlink's ``mavlogfile.recv_msg`` over the whole ``.tlog`` ``file`` until it returns
    None (``state[DONE]`` = 1), the output rows are full or ``max_messages`` (> 0) messages
    were read; call again to resume.

    Per message: read 8 bytes (big-endian us since 1970) as its timestamp (all that is left,
    when fewer); after a BAD_DATA, a timestamp more than 3 days from the last good message's
    is scanned for byte by byte; then read ``bytes_needed`` at a time into pymavlink's buffer
    (``carry``) until a parse step gives a message or BAD_DATA, or nothing is left to read.
    ``times`` float64[:class:`TlogTime`].  Other arguments as :func:`parse_mavlink_chunks`.
    Returns the samples written (-1: no row of output).
    """
    cap = min(out_t_us.shape[0], out_rate.shape[0], out_temp.shape[0], out_flags.shape[0])
    if cap < 1 or carry.shape[0] < CARRY_BYTES:
        return -1
    size = file.shape[0]
    row = 0
    n_msg = 0
    while row < cap and state[_DONE] == 0 and (max_messages <= 0 or n_msg < max_messages):
        n_msg += 1
        # pre_message
        pos = state[_FP]
        if pos + 8 <= size:
            hi = 0
            lo = 0
            for k in range(4):
                hi = (hi << 8) | file[pos + k]
                lo = (lo << 8) | file[pos + 4 + k]
            pos += 8
            t = (hi * 4294967296.0 + lo) * 1.0e-6
            if state[_HTS] != 0 and state[_LB] != 0 and abs(t - times[_TL]) > _TLOG_SCAN_S:
                while True:  # mavlogfile.scan_timestamp
                    t = (hi * 4294967296.0 + lo) * 1.0e-6
                    if abs(t - times[_TL]) <= _TLOG_SCAN_S or pos >= size:
                        break
                    hi = ((hi << 8) | (lo >> 24)) & 0xFFFFFFFF
                    lo = ((lo << 8) | file[pos]) & 0xFFFFFFFF
                    pos += 1
            times[_TC] = t
        else:
            pos = size
        # read and parse until a message
        got = 0
        while True:
            clen = state[_CL]
            need = state[_EL] - clen
            if need <= 0:
                need = 1
            k = min(need, size - pos)
            for j in range(k):
                carry[clen + j] = file[pos + j]
            pos += k
            clen += k
            kind, p, row = _parse_one(carry, 0, clen, crc_tab, src, scale, state, out_t_us, out_rate,
                                      out_temp, out_flags, counters, row)
            if p > 0:
                for j in range(clen - p):
                    carry[j] = carry[p + j]
            state[_CL] = clen - p
            if kind != 0:
                got = kind
                break
            if k == 0:
                break
        state[_FP] = pos
        if got == 0:
            state[_DONE] = 1
            break
        state[_LB] = 1 if got == 1 else 0
        if got == 2:
            state[_HTS] = 1
            times[_TL] = times[_TC]
    return row


@njit(cache=True)
def tlog_index_offsets(file: U8Array, crc_tab: npt.NDArray[np.int16], out: I64Array) -> int:
    """The file offsets at which pymavlink's ``mavmmaplog.init_arrays`` (the index pass
    ``mavlink_connection`` makes over a ``.tlog``) calls ``recv_msg``: the first record of
    each message id the dialect knows, walking the records by their declared lengths.
    Those calls leave pymavlink's parser state (buffer, expected length, last timestamp and
    message) as the real read starts from; :func:`read_tlog_raw_imu` replays them.  Writes
    the offsets into ``out`` (int64, at least ``crc_tab.shape[0]`` rows) and returns their count."""
    size = file.shape[0]
    seen = np.zeros(crc_tab.shape[0], np.bool_)
    m = 0
    ofs = 0
    while ofs + 8 + 6 < size:
        marker = file[ofs + 8]
        mlen = file[ofs + 9] + 8
        if marker == MAGIC_V1:
            mtype = np.int64(file[ofs + 13])
            mlen += 8
        elif marker == MAGIC_V2:
            if ofs + 8 + 10 > size:
                break
            mtype = np.int64(file[ofs + 15]) | (np.int64(file[ofs + 16]) << 8) | (np.int64(file[ofs + 17]) << 16)
            mlen += 12
            if (file[ofs + 10] & 1) != 0:
                mlen += SIGNATURE_BLOCK
        else:
            ofs += 1
            continue
        if mtype < crc_tab.shape[0] and crc_tab[mtype] >= 0 and not seen[mtype]:
            seen[mtype] = True
            out[m] = ofs
            m += 1
        ofs += mlen
    return m
