"""ADXRS300 frame parsers: bytes to :data:`~gyrod.drivers.adxrs300.protocol.FRAME_DTYPE`
rows and :class:`DecoderCounters`, without state between calls.

Three parsers share one contract (see :func:`parse_binary`): the binary byte scanner, its
whole-array twin (same results, faster on large buffers) and the ascii parser.  Bad bytes never
raise; they are counted and skipped, and the undecided tail is left for the caller.
"""

from __future__ import annotations

import binascii
import re
from dataclasses import asdict, dataclass, fields

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300.protocol import (
    CRC_INIT,
    FRAME_DTYPE,
    FRAME_LEN,
    MAX_ASCII_LINE,
    NOT_FITTED_SHIFT,
    PAYLOAD_LEN,
    RAW_FRAME_DTYPE,
    SAMPLE_TYPES,
    SEQ_MOD,
    SYNC,
    TIME_MOD,
    crc16_rows,
    nmea_checksum,
)

#: Buffers longer than this are parsed by :func:`parse_binary_vectorized`.
_VECTOR_MIN_BYTES = 4096
#: an empty x, y or z field is a channel that is not fitted
_ASCII_RE = re.compile(rb"\$(GYR,(\d{1,5}),(\d{1,10}),(\d{0,5}),(\d{0,5}),(\d{0,5}),(\d{1,5}))\*([0-9A-Fa-f]{2})\r\n")
#: type byte -> valid rate-sample type (a lookup table for the vectorised parser)
_TYPE_OK = np.zeros(256, bool)
_TYPE_OK[list(SAMPLE_TYPES)] = True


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
    axes_mismatch     frames whose fitted channels differ from the first frame's (the
                      board's): a channel the board has and the frame lacks is NaN, flagged
                      NOT_FINITE; a channel the board does not have is ignored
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
    axes_mismatch: int = 0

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

    Semantics are those of a byte scanner: find ``A5 5A``; a type byte that is no rate sample
    (:data:`~gyrod.drivers.adxrs300.protocol.SAMPLE_TYPES`: 0x01 with a not-fitted mask in
    bits 4-6, at least one channel fitted) or a wrong length byte is a ``bad_header`` and a
    wrong CRC a ``crc_error``, and both resume the search one byte after that sync; a good
    frame is taken whole, and syncs inside it are never looked at.  Decisions use only bytes
    already present, so parsing a stream whole or in pieces gives the same frames and counts.
    Never raises on content.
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
        if data[i + 2] not in SAMPLE_TYPES or data[i + 3] != PAYLOAD_LEN:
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
    frames = np.zeros(m, FRAME_DTYPE)  # zeros: `absent` stays 0 for three-gyro frames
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
    """Fill :data:`FRAME_DTYPE` rows (allocated zeroed) from good raw frames found at ``offsets``."""
    frames["offset"] = offsets
    frames["end"] = offsets + FRAME_LEN
    frames["seq"] = raw["seq"]
    frames["t_us"] = raw["t_us"]
    frames["counts"] = raw["counts"]
    frames["temp"] = raw["temp"]
    types = raw["type"]
    if types.tobytes().strip(b"\x01"):  # a channel not fitted (a bytes test: cheap at one frame per call)
        frames["absent"] = types >> NOT_FITTED_SHIFT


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
    head_ok[head_vis] = _TYPE_OK[a[hv + 2]] & (a[hv + 3] == PAYLOAD_LEN)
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
    frames = np.zeros(acc.size, FRAME_DTYPE)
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
    of range (seq > 65535, t_us >= 2**32, counts > 65535) make a record malformed.  An empty
    x, y or z field is a channel that is not fitted (count 0, its ``absent`` bit set); all
    three empty is malformed.
    """
    data = bytes(buf)
    counters = DecoderCounters()
    n = len(data)
    rows: list[tuple[int, int, int, int, int, int, int, int, int]] = []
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
            absent = (not x) | ((not y) << 1) | ((not z) << 2)
            cx, cy, cz, ct = int(x or 0), int(y or 0), int(z or 0), int(tc)
            if seq >= SEQ_MOD or t_us >= TIME_MOD or max(cx, cy, cz, ct) > 0xFFFF or absent == 7:
                counters.malformed += 1
            elif int(hh, 16) != nmea_checksum(body):
                counters.checksum_errors += 1
            else:
                end = m.end()
                rows.append((i, end, seq, t_us, cx, cy, cz, ct, absent))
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
    frames = np.zeros(len(rows), FRAME_DTYPE)
    if rows:
        arr = np.asarray(rows, np.int64)
        frames["offset"] = arr[:, 0]
        frames["end"] = arr[:, 1]
        frames["seq"] = arr[:, 2]
        frames["t_us"] = arr[:, 3]
        frames["counts"] = arr[:, 4:7]
        frames["temp"] = arr[:, 7]
        frames["absent"] = arr[:, 8]
    counters.frames = len(rows)
    counters.junk_bytes = consumed - good_bytes
    return frames, consumed, counters
