"""An independent, readable Python decoder of the ADXRS300 wire format: the reference the
compiled decoder (``gyrod.drivers.adxrs300.serial_kernel``, behind ``StreamDecoder``,
``parse_binary`` and ``parse_ascii``) is checked against, byte for byte and bit for bit, on
the golden files, the real recordings and seeded fuzz.

Written differently from the kernel on purpose: ``bytes.find`` and ``binascii.crc_hqx`` for
the binary frames, a regular expression for the ascii records, numpy for the unit
conversions, and the sequence / time unwrapping as Python integers.  Test code only.
"""

from __future__ import annotations

import binascii
import re
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300 import (
    CRC_INIT,
    DEFAULT_ADC_MODEL,
    DEFAULT_TEMP_MODEL,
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
    AdcModel,
    Buffer,
    DecoderCounters,
    TempModel,
    WireFormat,
    fitted_axes,
    nmea_checksum,
)
from gyrod.samples import RAD_PER_DEG, SampleBlock, SampleFlag

#: an empty x, y or z field is a channel that is not fitted
_ASCII_RE = re.compile(rb"\$(GYR,(\d{1,5}),(\d{1,10}),(\d{0,5}),(\d{0,5}),(\d{0,5}),(\d{1,5}))\*([0-9A-Fa-f]{2})\r\n")


def parse_binary_scan(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """``parse_binary`` as a byte scanner (``bytes.find`` + ``binascii.crc_hqx`` per
    candidate, one ``numpy.frombuffer`` for the good frames)."""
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


def parse_ascii_regex(buf: Buffer, *, in_sync: bool = True) -> tuple[npt.NDArray[np.void], int, DecoderCounters]:
    """Find every valid ascii record in ``buf``; same contract as ``parse_binary``.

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
_NOT_FINITE = np.uint32(SampleFlag.NOT_FINITE)
_CHANNEL_BITS = np.array([1, 2, 4], np.uint8)  # not-fitted mask bit of x, y, z
_SAT_BITS = np.array([int(SampleFlag.saturated(axis)) for axis in range(3)], np.uint32)
_INT64_MIN = np.iinfo(np.int64).min


class ReferenceDecoder:
    """Bytes in, :class:`SampleBlock` out: the contract of ``StreamDecoder`` (its docstring),
    done frame by frame in Python.  Extra keyword arguments (``capacity_bytes``) are ignored."""

    def __init__(
        self,
        wire_format: WireFormat = WireFormat.BINARY,
        adc_models: AdcModel | Sequence[AdcModel] = DEFAULT_ADC_MODEL,
        temp_model: TempModel = DEFAULT_TEMP_MODEL,
        **_: object,
    ) -> None:
        self.wire_format = WireFormat(wire_format)
        self.adc_models = _axis_models(adc_models)
        self.temp_model = temp_model
        self._parse = parse_binary_scan if self.wire_format is WireFormat.BINARY else parse_ascii_regex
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
        self._board_absent: int | None = None  # not-fitted mask of the first frame (the board's)
        self._axes: tuple[int, ...] | None = None

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The board's fitted channels (indices 0..2), from the first frame; None before it."""
        return self._axes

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
        seq, t_us, flags = self._order(frames["seq"].tolist(), frames["t_us"].tolist())
        counts = frames["counts"]
        rate = counts * self._scale + self._offset
        sat = (counts <= self._lo) | (counts >= self._hi) | (np.abs(rate) > self._max_rad_s)
        absent = frames["absent"]
        if self._board_absent is None:
            self._board_absent = int(absent[0])
            self._axes = fitted_axes(self._board_absent)
        # a board with fewer gyros, or a frame unlike the board (a bytes test: cheap per frame)
        if self._board_absent or absent.tobytes().strip(b"\0"):
            self._unfitted(absent, rate, sat, flags)
        sat_bits = (sat * _SAT_BITS).sum(axis=1, dtype=np.uint32)
        flags |= sat_bits
        self._counters.saturated += int(np.count_nonzero(sat_bits))
        temp_c = frames["temp"] * self._temp_scale + self._temp_offset
        # ADC rates and temperatures are always finite: the block is built directly
        # (SampleBlock.build would scan for NaN); every sample carries a measured temperature
        flags |= _TEMP_VALID
        return SampleBlock(np.asarray(t_us, np.int64), rate, temp_c, np.asarray(seq, np.int64), flags)

    def _unfitted(self, absent: npt.NDArray[np.uint8], rate: npt.NDArray[np.float64], sat: npt.NDArray[np.bool_],
                  flags: npt.NDArray[np.uint32]) -> None:
        """In place: NaN (and no saturation) where a channel is not fitted or the board has no
        such channel; ``NOT_FINITE`` and ``axes_mismatch`` for frames unlike the board."""
        board = self._board_absent or 0
        off = ((absent | board)[:, None] & _CHANNEL_BITS) != 0  # not in this frame, or not on the board
        rate[off] = np.nan
        sat[off] = False
        unlike = absent != board
        if unlike.any():
            self._counters.axes_mismatch += int(np.count_nonzero(unlike))
            lost = ((absent & ~np.uint8(board))[:, None] & _CHANNEL_BITS) != 0  # a board channel missing
            flags[lost.any(axis=1)] |= _NOT_FINITE

    def _order(self, raw_seq: list[int], raw_t: list[int]) -> tuple[list[int], list[int], npt.NDArray[np.uint32]]:
        """Unwrap and flag sample by sample."""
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
