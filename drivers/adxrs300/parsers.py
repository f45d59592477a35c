"""ADXRS300 frame parsers: bytes to :data:`~gyrod.drivers.adxrs300.protocol.FRAME_DTYPE`
rows and :class:`DecoderCounters`, without state between calls.

Two parsers share one contract (see :func:`parse_binary`): binary and ascii.  Both are the
compiled framing of :func:`~gyrod.drivers.adxrs300.serial_kernel.parse_frames`, the one the
stream decoder runs.  Bad bytes never raise; they are counted and skipped, and the undecided
tail is left for the caller.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300.protocol import FRAME_DTYPE
from gyrod.drivers.adxrs300.serial_kernel import N_COUNTERS, SerialFormat, parse_frames, required_capacity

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
    return _parse(buf, SerialFormat.BINARY, in_sync)


def parse_ascii(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """Find every valid ascii record in ``buf``; same contract as :func:`parse_binary`.

    A record ``$GYR,<seq>,<t_us>,<x>,<y>,<z>,<temp>*HH\\r\\n`` (seq 1-5 digits, t_us 1-10,
    x, y, z 0-5, temp 1-5, HH two hex digits of either case) starts at ``$`` and ends at
    ``\\r\\n``.  Bytes outside records are junk.  A ``$`` followed by another ``$`` before
    ``\\n`` (a torn record), or by a ``\\n`` line that is not a valid record, is ``malformed``;
    a valid record with a wrong checksum is a ``checksum_error``; a ``$`` with neither within
    :data:`~gyrod.drivers.adxrs300.protocol.MAX_ASCII_LINE` bytes is an ``overlong_line``.
    All three resume the search one byte after that ``$``.  Numbers out of range
    (seq > 65535, t_us >= 2**32, counts > 65535) make a record malformed.  An empty x, y or z
    field is a channel that is not fitted (count 0, its ``absent`` bit set); all three empty
    is malformed.
    """
    return _parse(buf, SerialFormat.ASCII, in_sync)


def _parse(buf: Buffer, fmt: SerialFormat, in_sync: bool) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """:func:`parse_frames` over a copy of ``buf`` (the kernel takes writeable arrays)."""
    a = np.frombuffer(buf, np.uint8).copy()
    n = a.shape[0]
    rows = required_capacity(fmt, 0, n)
    offset, end = np.zeros(rows, np.int64), np.zeros(rows, np.int64)
    seq, t_us = np.zeros(rows, np.int64), np.zeros(rows, np.int64)
    counts, absent = np.zeros((rows, 4), np.uint16), np.zeros(rows, np.uint32)
    c = np.zeros(N_COUNTERS, np.int64)
    consumed = parse_frames(a, n, int(fmt), int(bool(in_sync)), offset, end, seq, t_us, counts, absent, c)
    counters = DecoderCounters(*c.tolist())
    m = counters.frames
    frames = np.zeros(m, FRAME_DTYPE)
    frames["offset"] = offset[:m]
    frames["end"] = end[:m]
    frames["seq"] = seq[:m]
    frames["t_us"] = t_us[:m]
    frames["counts"] = counts[:m, :3]
    frames["temp"] = counts[:m, 3]
    frames["absent"] = absent[:m]
    return frames, int(consumed), counters
