"""ADXRS300 sampler-board serial protocol: reference encoder, parsers, stream decoder.

The sampler board (an MCU digitising the ADXRS300 RATEOUT and TEMP pins with an ADC)
sends one record per sample in one of two wire formats (see ``docs/serial-protocol.md``):

``binary`` (default), 20 bytes, little-endian::

    0  A5 5A   sync
    2  u8      type = 0x01
    3  u8      payload length = 14
    4  u16     sequence number (wraps at 65536)
    6  u32     sampler time in us (wraps at 2**32 us, ~71.6 min)
    10 u16 x3  ADC counts of the x, y, z rate outputs
    16 u16     ADC counts of the TEMP pin
    18 u16     CRC-16/CCITT-FALSE over bytes 2..17

``ascii``: ``$GYR,<seq>,<t_us>,<x>,<y>,<z>,<temp>*HH\\r\\n``, HH the hex XOR of the
characters between ``$`` and ``*``.

Everything here is pure (no I/O).  One error policy: bad bytes never raise; they are
counted in :class:`DecoderCounters` and skipped.  Every byte fed to a decoder ends up
either in a good frame or in ``junk_bytes`` (after :meth:`StreamDecoder.finish`).
"""

from __future__ import annotations

import binascii
import enum
import re
import struct
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import numpy as np
import numpy.typing as npt

from gyrod.samples import RAD_PER_DEG, SampleBlock, SampleFlag

# ----------------------------------------------------------------------------- wire constants

SYNC = b"\xa5\x5a"
FRAME_TYPE_SAMPLE = 0x01
PAYLOAD_LEN = 14
FRAME_LEN = 20  # sync 2 + type 1 + length 1 + payload 14 + crc 2
CRC_INIT = 0xFFFF
SEQ_MOD = 1 << 16
TIME_MOD = 1 << 32
#: Longest ascii record accepted, ``$`` to ``\n`` inclusive (the NMEA limit).  A ``$`` with
#: no terminator within this many bytes is an overlong line.
MAX_ASCII_LINE = 82
DEFAULT_BAUD = 921600
#: Buffers longer than this are parsed by :func:`parse_binary_vectorized`.
_VECTOR_MIN_BYTES = 4096

#: Raw binary frame layout (packed, little-endian), 20 bytes.
RAW_FRAME_DTYPE = np.dtype(
    [
        ("sync", "<u2"),
        ("type", "u1"),
        ("length", "u1"),
        ("seq", "<u2"),
        ("t_us", "<u4"),
        ("counts", "<u2", (3,)),
        ("temp", "<u2"),
        ("crc", "<u2"),
    ]
)
assert RAW_FRAME_DTYPE.itemsize == FRAME_LEN

#: What the parsers return: one row per good frame, raw (wrapped) wire values, plus the
#: offsets of the frame's first byte and of the byte after it in the parsed buffer.
FRAME_DTYPE = np.dtype(
    [
        ("offset", "<i8"),
        ("end", "<i8"),
        ("seq", "<u2"),
        ("t_us", "<u4"),
        ("counts", "<u2", (3,)),
        ("temp", "<u2"),
    ]
)

_HEADER = struct.Struct("<BBHIHHHH")  # type, length, seq, t_us, x, y, z, temp (bytes 2..17)
_ASCII_RE = re.compile(rb"\$(GYR,(\d{1,5}),(\d{1,10}),(\d{1,5}),(\d{1,5}),(\d{1,5}),(\d{1,5}))\*([0-9A-Fa-f]{2})\r\n")


def _crc_table() -> npt.NDArray[np.uint16]:
    table = np.zeros(256, np.uint16)
    for i in range(256):
        crc = i << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
        table[i] = crc & 0xFFFF
    return table


_CRC_TABLE = _crc_table()


def crc16_ccitt_false(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no xorout)."""
    return binascii.crc_hqx(data, CRC_INIT)


def crc16_rows(rows: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint16]:
    """CRC-16/CCITT-FALSE of every row of a 2-D uint8 array, vectorised over rows
    (table-driven, one numpy step per column).  Same result as :func:`crc16_ccitt_false`."""
    crc = np.full(rows.shape[0], CRC_INIT, np.uint16)
    for col in range(rows.shape[1]):
        idx = ((crc >> 8) ^ rows[:, col]).astype(np.uint8)
        crc = ((crc << 8) ^ _CRC_TABLE[idx]).astype(np.uint16, copy=False)
    return crc


def nmea_checksum(body: bytes) -> int:
    """XOR of the bytes of ``body`` (the characters between ``$`` and ``*``)."""
    x = 0
    for b in body:
        x ^= b
    return x


# ----------------------------------------------------------------------------- ADC models


@dataclass(frozen=True, slots=True)
class AdcModel:
    """Counts-to-rate model of one axis (ADXRS300 RATEOUT through the sampler's ADC).

    ``volts = counts * vref_v / 2**bits``; ``rate_dps = (volts - null_v) / sensitivity_v_per_dps``.
    A sample is saturated on this axis when ``counts <= rail_margin_counts`` or
    ``counts >= 2**bits - 1 - rail_margin_counts`` or ``|rate_dps| > range_dps``.
    """

    bits: int = 12
    vref_v: float = 5.0
    null_v: float = 2.5
    sensitivity_v_per_dps: float = 0.005
    rail_margin_counts: int = 0
    range_dps: float = 300.0

    def __post_init__(self) -> None:
        if not 1 <= self.bits <= 16:
            raise ValueError(f"AdcModel.bits must be 1..16, got {self.bits}")
        if self.vref_v <= 0 or self.sensitivity_v_per_dps == 0 or self.range_dps <= 0:
            raise ValueError("AdcModel: vref_v and range_dps must be > 0, sensitivity non-zero")
        if self.rail_margin_counts < 0:
            raise ValueError("AdcModel.rail_margin_counts must be >= 0")

    @property
    def full_count(self) -> int:
        """The top ADC code, ``2**bits - 1``."""
        return (1 << self.bits) - 1

    @property
    def volts_per_count(self) -> float:
        return self.vref_v / (1 << self.bits)

    @property
    def rad_s_per_count(self) -> float:
        """Slope of :meth:`counts_to_rate` (rad/s per count)."""
        return self.volts_per_count / self.sensitivity_v_per_dps * RAD_PER_DEG

    @property
    def rad_s_at_zero_count(self) -> float:
        """Offset of :meth:`counts_to_rate` (rad/s at count 0)."""
        return -self.null_v / self.sensitivity_v_per_dps * RAD_PER_DEG

    def counts_to_rate(self, counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Angular rate in rad/s of ADC counts (no clipping, no rounding)."""
        c = np.asarray(counts, dtype=np.float64)
        volts = c * self.volts_per_count
        return np.asarray((volts - self.null_v) / self.sensitivity_v_per_dps * RAD_PER_DEG)

    def rate_to_counts(self, rate_rad_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """ADC counts a perfect sampler reports for ``rate_rad_s``: rounded to the nearest
        code and clipped to ``0 .. 2**bits - 1`` (the rails)."""
        r = np.asarray(rate_rad_s, dtype=np.float64)
        volts = self.null_v + r / RAD_PER_DEG * self.sensitivity_v_per_dps
        c = np.rint(volts / self.volts_per_count)
        return np.asarray(np.clip(c, 0, self.full_count).astype(np.int64))

    def saturated(self, counts: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """True where counts are at a rail (within the margin) or beyond +-range_dps."""
        c = np.asarray(counts, dtype=np.int64)
        m = self.rail_margin_counts
        rate_dps = np.abs(self.counts_to_rate(c)) / RAD_PER_DEG
        return np.asarray((c <= m) | (c >= self.full_count - m) | (rate_dps > self.range_dps))


@dataclass(frozen=True, slots=True)
class TempModel:
    """Counts-to-temperature model of the ADXRS300 TEMP pin (datasheet: 2.50 V at 25 C,
    8.4 mV/K).  ``temp_c = 25 + (counts * vref_v / 2**bits - v_at_25c) / v_per_k``."""

    bits: int = 12
    vref_v: float = 5.0
    v_at_25c: float = 2.50
    v_per_k: float = 0.0084

    def __post_init__(self) -> None:
        if not 1 <= self.bits <= 16 or self.vref_v <= 0 or self.v_per_k == 0:
            raise ValueError("TempModel: bits 1..16, vref_v > 0, v_per_k non-zero")

    def counts_to_temp_c(self, counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
        c = np.asarray(counts, dtype=np.float64)
        return np.asarray(25.0 + (c * self.vref_v / (1 << self.bits) - self.v_at_25c) / self.v_per_k)

    def temp_c_to_counts(self, temp_c: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Counts for ``temp_c``, rounded and clipped to the ADC range."""
        t = np.asarray(temp_c, dtype=np.float64)
        volts = self.v_at_25c + (t - 25.0) * self.v_per_k
        c = np.rint(volts / (self.vref_v / (1 << self.bits)))
        return np.asarray(np.clip(c, 0, (1 << self.bits) - 1).astype(np.int64))


#: The datasheet defaults (12-bit ADC, 5 V reference), immutable.
DEFAULT_ADC_MODEL = AdcModel()
DEFAULT_TEMP_MODEL = TempModel()


# ----------------------------------------------------------------------------- encoder


def _check_u16(name: str, v: int) -> int:
    v = int(v)
    if not 0 <= v <= 0xFFFF:
        raise ValueError(f"{name} must fit in 16 bits, got {v}")
    return v


def encode_binary(seq: int, t_us: int, counts_xyz: Sequence[int], temp_count: int) -> bytes:
    """One 20-byte binary frame.  ``seq`` and ``t_us`` are wrapped (mod 2**16, 2**32)
    here; counts must be 0..65535 (ValueError otherwise).  CRC by ``binascii.crc_hqx``."""
    x, y, z = (_check_u16("counts", c) for c in counts_xyz)
    body = _HEADER.pack(
        FRAME_TYPE_SAMPLE,
        PAYLOAD_LEN,
        int(seq) % SEQ_MOD,
        int(t_us) % TIME_MOD,
        x,
        y,
        z,
        _check_u16("temp_count", temp_count),
    )
    return SYNC + body + struct.pack("<H", crc16_ccitt_false(body))


def encode_ascii(seq: int, t_us: int, counts_xyz: Sequence[int], temp_count: int) -> bytes:
    """One ascii record ``$GYR,seq,t_us,x,y,z,temp*HH\\r\\n`` (seq, t_us wrapped as binary)."""
    x, y, z = (_check_u16("counts", c) for c in counts_xyz)
    t = _check_u16("temp_count", temp_count)
    body = f"GYR,{int(seq) % SEQ_MOD},{int(t_us) % TIME_MOD},{x},{y},{z},{t}".encode("ascii")
    return b"$" + body + b"*%02X\r\n" % nmea_checksum(body)


def encode_binary_many(
    seq: npt.ArrayLike, t_us: npt.ArrayLike, counts_xyz: npt.ArrayLike, temp_count: npt.ArrayLike
) -> bytes:
    """Many binary frames at once (vectorised; byte-identical to repeated
    :func:`encode_binary`).  ``counts_xyz`` has shape (n, 3)."""
    s = np.asarray(seq, np.int64)
    n = s.shape[0]
    c = np.asarray(counts_xyz, np.int64).reshape(n, 3)
    tc = np.asarray(temp_count, np.int64).reshape(n)
    if (c < 0).any() or (c > 0xFFFF).any() or (tc < 0).any() or (tc > 0xFFFF).any():
        raise ValueError("counts must fit in 16 bits")
    raw = np.zeros(n, RAW_FRAME_DTYPE)
    raw["sync"] = 0x5AA5
    raw["type"] = FRAME_TYPE_SAMPLE
    raw["length"] = PAYLOAD_LEN
    raw["seq"] = s % SEQ_MOD
    raw["t_us"] = np.asarray(t_us, np.int64) % TIME_MOD
    raw["counts"] = c
    raw["temp"] = tc
    rows = raw.view(np.uint8).reshape(n, FRAME_LEN)
    raw["crc"] = crc16_rows(rows[:, 2:18])
    return raw.tobytes()


# ----------------------------------------------------------------------------- counters


@dataclass(slots=True)
class DecoderCounters:
    """Defect and event counts of a parser or decoder (all plain ints).

    frames            good frames / records decoded
    crc_errors        binary: sync + good header, CRC wrong
    checksum_errors   ascii: well-formed record, checksum wrong
    bad_header        binary: sync found, type or length byte wrong
    malformed         ascii: ``$`` ... ``\\n`` (or ... next ``$``) that is not a valid record
    overlong_lines    ascii: ``$`` with no terminator within MAX_ASCII_LINE bytes
    junk_bytes        bytes not part of any good frame (skipped; after finish() including
                      the torn tail)
    resyncs           good frames found after skipping one or more bytes
    seq_gaps          times the sequence jumped forward by more than one
    samples_missing   sequence numbers skipped in total
    duplicates        samples whose sequence did not advance (flag DUPLICATE)
    out_of_order      samples whose sequence advanced but time did not (flag OUT_OF_ORDER)
    saturated         samples with at least one SATURATED_<axis> flag
    truncated_at_eof  a partial frame left over when finish() was called (0 or 1 per finish)
    """

    frames: int = 0
    crc_errors: int = 0
    checksum_errors: int = 0
    bad_header: int = 0
    malformed: int = 0
    overlong_lines: int = 0
    junk_bytes: int = 0
    resyncs: int = 0
    seq_gaps: int = 0
    samples_missing: int = 0
    duplicates: int = 0
    out_of_order: int = 0
    saturated: int = 0
    truncated_at_eof: int = 0

    def add(self, other: DecoderCounters) -> None:
        """Add every count of ``other`` into this one."""
        for f in fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))

    def copy(self) -> DecoderCounters:
        return DecoderCounters(**asdict(self))

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


# ----------------------------------------------------------------------------- parsers

Buffer = bytes | bytearray | memoryview


def parse_binary(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """Find every valid binary frame in ``buf``.

    Returns ``(frames, consumed, counters)``: ``frames`` a :data:`FRAME_DTYPE` array
    (wire values, offsets into ``buf``), ``consumed`` how many leading bytes are settled
    (good frames and junk), ``counters`` this buffer's counts.  ``buf[consumed:]`` is an
    incomplete frame (or a lone trailing ``A5``) that needs more bytes: the caller keeps it
    and parses it again with what follows.  ``in_sync`` says whether the byte just before
    ``buf`` ended a good frame (False: junk preceded, so the first frame is a resync).

    Semantics are those of a byte scanner: find ``A5 5A``; a wrong type/length byte is a
    ``bad_header`` and a wrong CRC a ``crc_error``, and both resume the search one byte after
    that sync; a good frame is taken whole, and syncs inside it are never looked at.
    Decisions use only bytes already present, so parsing a stream whole or in pieces gives
    the same frames and counts.  Never raises on content.
    """
    if len(buf) > _VECTOR_MIN_BYTES:
        return parse_binary_vectorized(buf, in_sync=in_sync)
    return parse_binary_scan(buf, in_sync=in_sync)


def parse_binary_scan(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """:func:`parse_binary` as a byte scanner (``bytes.find`` + ``binascii.crc_hqx`` per
    candidate, one ``numpy.frombuffer`` for the good frames).  Faster on small buffers."""
    data = bytes(buf)
    n = len(data)
    find = data.find
    crc_hqx = binascii.crc_hqx
    offsets: list[int] = []
    bad_header = crc_errors = resyncs = 0
    last_end = 0 if in_sync else -1
    pos = 0
    stop = -1
    while True:
        i = find(SYNC, pos)
        if i < 0:
            break
        if i + 4 > n:
            stop = i
            break
        if data[i + 2] != FRAME_TYPE_SAMPLE or data[i + 3] != PAYLOAD_LEN:
            bad_header += 1
            pos = i + 1
            continue
        if i + FRAME_LEN > n:
            stop = i
            break
        if crc_hqx(data[i + 2 : i + 18], CRC_INIT) != data[i + 18] | (data[i + 19] << 8):
            crc_errors += 1
            pos = i + 1
            continue
        if i != last_end:
            resyncs += 1
        offsets.append(i)
        pos = last_end = i + FRAME_LEN
    if stop >= 0:
        consumed = stop
    elif n and data[n - 1] == 0xA5 and n - 1 >= last_end:
        consumed = n - 1
    else:
        consumed = n
    m = len(offsets)
    counters = DecoderCounters(
        frames=m,
        crc_errors=crc_errors,
        bad_header=bad_header,
        junk_bytes=consumed - FRAME_LEN * m,
        resyncs=resyncs,
    )
    frames = np.empty(m, FRAME_DTYPE)
    if m:
        first = offsets[0]
        if offsets[-1] - first == FRAME_LEN * (m - 1):  # contiguous: a zero-copy view
            raw = np.frombuffer(data, RAW_FRAME_DTYPE, count=m, offset=first)
            off = np.arange(first, first + FRAME_LEN * m, FRAME_LEN, dtype=np.int64)
        else:
            off = np.asarray(offsets, np.int64)
            a = np.frombuffer(data, np.uint8)
            raw = a[off[:, None] + np.arange(FRAME_LEN)].view(RAW_FRAME_DTYPE).reshape(-1)
        _fill_frames(frames, off, raw)
    return frames, consumed, counters


def _fill_frames(frames: npt.NDArray[np.void], offsets: npt.NDArray[np.int64], raw: npt.NDArray[np.void]) -> None:
    """Fill :data:`FRAME_DTYPE` rows from good raw frames found at ``offsets``."""
    frames["offset"] = offsets
    frames["end"] = offsets + FRAME_LEN
    frames["seq"] = raw["seq"]
    frames["t_us"] = raw["t_us"]
    frames["counts"] = raw["counts"]
    frames["temp"] = raw["temp"]


def parse_binary_vectorized(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """:func:`parse_binary` by whole-array numpy steps (candidate syncs, header checks and a
    table CRC over all candidates at once).  Same results; faster on large buffers."""
    counters = DecoderCounters()
    a = np.frombuffer(buf, np.uint8)
    n = a.shape[0]
    if n < 2:
        consumed = 0 if (n == 1 and a[0] == 0xA5) else n
        counters.junk_bytes = consumed
        return np.zeros(0, FRAME_DTYPE), consumed, counters
    cand = np.flatnonzero((a[:-1] == 0xA5) & (a[1:] == 0x5A))
    head_vis = cand + 4 <= n
    complete = cand + FRAME_LEN <= n
    head_ok = np.zeros(cand.shape[0], bool)
    hv = cand[head_vis]
    head_ok[head_vis] = (a[hv + 2] == FRAME_TYPE_SAMPLE) & (a[hv + 3] == PAYLOAD_LEN)
    check = np.flatnonzero(head_ok & complete)
    valid = np.zeros(cand.shape[0], bool)
    if check.size:
        starts = cand[check]
        rows = a[starts[:, None] + np.arange(FRAME_LEN)]
        crc = rows[:, 18].astype(np.uint16) | (rows[:, 19].astype(np.uint16) << 8)
        valid[check] = crc16_rows(rows[:, 2:18]) == crc
    vpos = cand[valid]
    # Greedy: a valid frame is accepted unless it starts inside an accepted one.
    if vpos.size > 1 and (np.diff(vpos) < FRAME_LEN).any():
        keep: list[int] = []
        end = -1
        for p in vpos.tolist():
            if p >= end:
                keep.append(p)
                end = p + FRAME_LEN
        acc = np.asarray(keep, np.int64)
    else:
        acc = vpos.astype(np.int64)
    # Candidates strictly inside an accepted frame are never examined.
    if acc.size:
        k = np.searchsorted(acc, cand, side="right") - 1
        prev = acc[np.maximum(k, 0)]
        covered = (k >= 0) & (cand > prev) & (cand < prev + FRAME_LEN)
    else:
        covered = np.zeros(cand.shape[0], bool)
    examined = ~covered
    undetermined = examined & ~complete & (~head_vis | head_ok)
    und = np.flatnonzero(undetermined)
    last_end = int(acc[-1]) + FRAME_LEN if acc.size else 0
    if und.size:
        stop = int(cand[und[0]])
        consumed = stop
        before = cand < stop
    else:
        consumed = n - 1 if (a[n - 1] == 0xA5 and n - 1 >= last_end) else n
        before = np.ones(cand.shape[0], bool)
    ex = examined & before
    counters.bad_header = int(np.count_nonzero(ex & head_vis & ~head_ok))
    counters.crc_errors = int(np.count_nonzero(ex & head_ok & complete & ~valid))
    counters.frames = int(acc.size)
    counters.junk_bytes = consumed - FRAME_LEN * int(acc.size)
    if acc.size:
        prev_end = np.empty(acc.size, np.int64)
        prev_end[0] = 0 if in_sync else -1
        prev_end[1:] = acc[:-1] + FRAME_LEN
        counters.resyncs = int(np.count_nonzero(acc != prev_end))
    frames = np.empty(acc.size, FRAME_DTYPE)
    if acc.size:
        raw = a[acc[:, None] + np.arange(FRAME_LEN)].view(RAW_FRAME_DTYPE).reshape(-1)
        _fill_frames(frames, acc, raw)
    return frames, consumed, counters


def parse_ascii(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """Find every valid ascii record in ``buf``; same contract as :func:`parse_binary`.

    A record starts at ``$`` and ends at ``\\r\\n``.  Bytes outside records are junk.  A
    ``$`` followed by another ``$`` before ``\\n`` (a torn record), or by a ``\\n`` line that
    is not a valid record, is ``malformed``; a valid record with a wrong checksum is a
    ``checksum_error``; a ``$`` with neither within :data:`MAX_ASCII_LINE` bytes is an
    ``overlong_line``.  All three resume the search one byte after that ``$``.  Numbers out
    of range (seq > 65535, t_us >= 2**32, counts > 65535) make a record malformed.
    """
    data = bytes(buf)
    counters = DecoderCounters()
    n = len(data)
    rows: list[tuple[int, int, int, int, int, int, int, int]] = []
    pos = 0
    good_bytes = 0
    last_end = 0 if in_sync else -1
    match = _ASCII_RE.match
    find = data.find
    consumed = n
    while True:
        i = find(b"$", pos)
        if i < 0:
            break
        m = match(data, i)
        if m is not None:
            body, s, t, x, y, z, tc, hh = m.groups()
            seq, t_us = int(s), int(t)
            cx, cy, cz, ct = int(x), int(y), int(z), int(tc)
            if seq >= SEQ_MOD or t_us >= TIME_MOD or max(cx, cy, cz, ct) > 0xFFFF:
                counters.malformed += 1
            elif int(hh, 16) != nmea_checksum(body):
                counters.checksum_errors += 1
            else:
                end = m.end()
                rows.append((i, end, seq, t_us, cx, cy, cz, ct))
                if i != last_end:
                    counters.resyncs += 1
                last_end = end
                good_bytes += end - i
                pos = end
                continue
            pos = i + 1
            continue
        limit = min(n, i + MAX_ASCII_LINE)
        nl = find(b"\n", i + 1, limit)
        nxt = find(b"$", i + 1, nl if nl >= 0 else limit)
        if nxt >= 0 or nl >= 0:
            counters.malformed += 1
        elif n - i >= MAX_ASCII_LINE:
            counters.overlong_lines += 1
        else:
            consumed = i  # an incomplete record: wait for more bytes
            break
        pos = i + 1
    frames = np.empty(len(rows), FRAME_DTYPE)
    if rows:
        arr = np.asarray(rows, np.int64)
        frames["offset"] = arr[:, 0]
        frames["end"] = arr[:, 1]
        frames["seq"] = arr[:, 2]
        frames["t_us"] = arr[:, 3]
        frames["counts"] = arr[:, 4:7]
        frames["temp"] = arr[:, 7]
    counters.frames = len(rows)
    counters.junk_bytes = consumed - good_bytes
    return frames, consumed, counters


# ----------------------------------------------------------------------------- stream decoder


class WireFormat(enum.Enum):
    """The sampler board's output format."""

    BINARY = "binary"
    ASCII = "ascii"


def _axis_models(adc_models: AdcModel | Sequence[AdcModel]) -> tuple[AdcModel, AdcModel, AdcModel]:
    if isinstance(adc_models, AdcModel):
        return (adc_models, adc_models, adc_models)
    models = tuple(adc_models)
    if len(models) != 3 or not all(isinstance(m, AdcModel) for m in models):
        raise ValueError("adc_models must be one AdcModel or three (x, y, z)")
    return (models[0], models[1], models[2])


_GAP = int(SampleFlag.GAP_BEFORE)
_DUP = int(SampleFlag.DUPLICATE)
_OOO = int(SampleFlag.OUT_OF_ORDER)
_TEMP_VALID = np.uint32(SampleFlag.TEMP_VALID)
_SAT_BITS = np.array([int(SampleFlag.saturated(axis)) for axis in range(3)], np.uint32)
_INT64_MIN = np.iinfo(np.int64).min
#: Blocks of at most this many frames are unwrapped and flagged in plain Python.
_SMALL_BLOCK = 48


class StreamDecoder:
    """Bytes in, :class:`SampleBlock` out, for either wire format.

    Holds the undecided tail between calls (at most one frame's worth), unwraps the 16-bit
    sequence and 32-bit time into int64 (each step taken as the signed difference closest
    to zero, so a jump of more than 32767 samples or 35.8 min is misread), and flags:

    * ``GAP_BEFORE`` on the sample after missing sequence numbers (``seq_gaps`` +1,
      ``samples_missing`` + the number skipped);
    * ``DUPLICATE`` when the sequence does not advance past the highest seen;
    * ``OUT_OF_ORDER`` when the sequence advances but the time does not advance past the
      latest time of an accepted sample;
    * ``SATURATED_<axis>`` per :meth:`AdcModel.saturated` (the rate is still converted).

    Rates are rad/s, temperatures deg C (``TEMP_VALID`` set).  Never raises on content.
    """

    def __init__(
        self,
        wire_format: WireFormat = WireFormat.BINARY,
        adc_models: AdcModel | Sequence[AdcModel] = DEFAULT_ADC_MODEL,
        temp_model: TempModel = DEFAULT_TEMP_MODEL,
    ) -> None:
        self.wire_format = WireFormat(wire_format)
        self.adc_models = _axis_models(adc_models)
        self.temp_model = temp_model
        self._parse = parse_binary if self.wire_format is WireFormat.BINARY else parse_ascii
        self._max_pending = FRAME_LEN if self.wire_format is WireFormat.BINARY else MAX_ASCII_LINE
        self._scale = np.array([m.rad_s_per_count for m in self.adc_models])
        self._offset = np.array([m.rad_s_at_zero_count for m in self.adc_models])
        self._lo = np.array([m.rail_margin_counts for m in self.adc_models])
        self._hi = np.array([m.full_count - m.rail_margin_counts for m in self.adc_models])
        self._max_rad_s = np.array([m.range_dps * RAD_PER_DEG for m in self.adc_models])
        tm = temp_model
        self._temp_scale = tm.vref_v / (1 << tm.bits) / tm.v_per_k
        self._temp_offset = 25.0 - tm.v_at_25c / tm.v_per_k
        self._counters = DecoderCounters()
        self._pending = b""
        self._in_sync = True
        self._last_seq: int | None = None  # unwrapped seq of the previous frame
        self._max_seq = 0  # highest unwrapped seq so far
        self._last_t: int | None = None  # unwrapped time of the previous frame
        self._max_t = 0  # latest time of an accepted (not rejected) sample

    @property
    def counters(self) -> DecoderCounters:
        """A copy of the running counts."""
        return self._counters.copy()

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the start of an incomplete frame."""
        return len(self._pending)

    def feed(self, data: bytes | bytearray | memoryview) -> SampleBlock:
        """Decode ``data`` (any split of the stream) and return the samples it completes."""
        buf = self._pending + bytes(data) if self._pending else data
        frames, consumed, c = self._parse(buf, in_sync=self._in_sync)
        if frames.shape[0]:
            self._in_sync = int(frames["end"][-1]) == consumed
        elif consumed:
            self._in_sync = False
        self._pending = bytes(buf[consumed:])
        if len(self._pending) > self._max_pending:  # defensive: the parsers never leave more
            c.junk_bytes += len(self._pending) - self._max_pending
            self._pending = self._pending[-self._max_pending :]
            self._in_sync = False
        t = self._counters
        t.frames += c.frames
        t.crc_errors += c.crc_errors
        t.checksum_errors += c.checksum_errors
        t.bad_header += c.bad_header
        t.malformed += c.malformed
        t.overlong_lines += c.overlong_lines
        t.junk_bytes += c.junk_bytes
        t.resyncs += c.resyncs
        return self._samples(frames)

    def finish(self) -> DecoderCounters:
        """End of stream: a held partial frame is counted (``truncated_at_eof``, and its bytes
        as junk) and dropped.  Returns a copy of the counters.  The decoder stays usable."""
        if self._pending:
            self._counters.truncated_at_eof += 1
            self._counters.junk_bytes += len(self._pending)
            self._pending = b""
            self._in_sync = False
        return self.counters

    def _samples(self, frames: npt.NDArray[np.void]) -> SampleBlock:
        n = frames.shape[0]
        if n == 0:
            return SampleBlock.empty()
        seq: list[int] | npt.NDArray[np.int64]
        t_us: list[int] | npt.NDArray[np.int64]
        if n <= _SMALL_BLOCK:
            seq, t_us, flags = self._order_small(frames["seq"].tolist(), frames["t_us"].tolist())
        else:
            seq, t_us, flags = self._order_vector(frames["seq"].astype(np.int64), frames["t_us"].astype(np.int64))
        counts = frames["counts"]
        rate = counts * self._scale + self._offset
        sat = (counts <= self._lo) | (counts >= self._hi) | (np.abs(rate) > self._max_rad_s)
        sat_bits = (sat * _SAT_BITS).sum(axis=1, dtype=np.uint32)
        flags |= sat_bits
        self._counters.saturated += int(np.count_nonzero(sat_bits))
        temp_c = frames["temp"] * self._temp_scale + self._temp_offset
        # ADC rates and temperatures are always finite: the block is built directly
        # (SampleBlock.build would scan for NaN); every sample carries a measured temperature
        flags |= _TEMP_VALID
        return SampleBlock(np.asarray(t_us, np.int64), rate, temp_c, np.asarray(seq, np.int64), flags)

    def _order_small(self, raw_seq: list[int], raw_t: list[int]) -> tuple[list[int], list[int], npt.NDArray[np.uint32]]:
        """Unwrap and flag sample by sample (cheaper than numpy for a few frames)."""
        c = self._counters
        last_seq, last_t = self._last_seq, self._last_t
        max_seq, max_t = self._max_seq, self._max_t
        if last_seq is None or last_t is None:
            last_seq, last_t = raw_seq[0], raw_t[0]
            max_seq, max_t = last_seq - 1, last_t - 1
        half_s, half_t = SEQ_MOD // 2, TIME_MOD // 2
        seq: list[int] = []
        t_us: list[int] = []
        flags: list[int] = []
        for s, t in zip(raw_seq, raw_t, strict=True):
            u = last_seq + (s - last_seq + half_s) % SEQ_MOD - half_s
            ut = last_t + (t - last_t + half_t) % TIME_MOD - half_t
            f = 0
            step = u - max_seq
            if step <= 0:
                f = _DUP
                c.duplicates += 1
            else:
                if step > 1:
                    f = _GAP
                    c.seq_gaps += 1
                    c.samples_missing += step - 1
                max_seq = u
                if ut <= max_t:
                    f |= _OOO
                    c.out_of_order += 1
                else:
                    max_t = ut
            seq.append(u)
            t_us.append(ut)
            flags.append(f)
            last_seq, last_t = u, ut
        self._last_seq, self._last_t = last_seq, last_t
        self._max_seq, self._max_t = max_seq, max_t
        return seq, t_us, np.array(flags, np.uint32)

    def _order_vector(
        self, raw_seq: npt.NDArray[np.int64], raw_t: npt.NDArray[np.int64]
    ) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.uint32]]:
        """:meth:`_order_small` in whole-array steps (same results)."""
        c = self._counters
        n = raw_seq.shape[0]
        first = self._last_seq is None or self._last_t is None
        prev_seq = int(raw_seq[0]) if self._last_seq is None else self._last_seq
        prev_t = int(raw_t[0]) if self._last_t is None else self._last_t
        prev = np.empty(n, np.int64)
        prev[0] = prev_seq % SEQ_MOD
        prev[1:] = raw_seq[:-1]
        ds = (raw_seq - prev + SEQ_MOD // 2) % SEQ_MOD - SEQ_MOD // 2
        seq = prev_seq + np.cumsum(ds)
        prev[0] = prev_t % TIME_MOD
        prev[1:] = raw_t[:-1]
        dt = (raw_t - prev + TIME_MOD // 2) % TIME_MOD - TIME_MOD // 2
        t_us = prev_t + np.cumsum(dt)
        flags = np.zeros(n, np.uint32)
        # Sequence against the highest seen so far.
        run = np.empty(n + 1, np.int64)
        run[0] = seq[0] - 1 if first else self._max_seq
        run[1:] = seq
        np.maximum.accumulate(run, out=run)
        step = seq - run[:-1]
        dup = step <= 0
        gap = step > 1
        flags[dup] = _DUP
        flags[gap] = _GAP
        c.duplicates += int(np.count_nonzero(dup))
        c.seq_gaps += int(np.count_nonzero(gap))
        c.samples_missing += int((step[gap] - 1).sum())
        # Time against the latest time of a sample that was not a duplicate (an
        # out-of-order sample is at or below that maximum, so it never raises it).
        run_t = np.empty(n + 1, np.int64)
        run_t[0] = t_us[0] - 1 if first else self._max_t
        run_t[1:] = np.where(dup, _INT64_MIN, t_us)
        np.maximum.accumulate(run_t, out=run_t)
        ooo = ~dup & (t_us <= run_t[:-1])
        flags[ooo] |= _OOO
        c.out_of_order += int(np.count_nonzero(ooo))
        self._last_seq, self._last_t = int(seq[-1]), int(t_us[-1])
        self._max_seq, self._max_t = int(run[-1]), int(run_t[-1])
        return seq, t_us, flags
