"""ADXRS300 stream decoder: bytes in any split to :class:`~gyrod.samples.SampleBlock` out,
with sequence and time unwrapping, gap / duplicate / out-of-order / saturation flags and the
running :class:`~gyrod.drivers.adxrs300.parsers.DecoderCounters`.

Pure (no I/O); never raises on content.  Every byte fed ends up either in a good frame or in
``junk_bytes`` (after :meth:`StreamDecoder.finish`).
"""

from __future__ import annotations

import enum
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from gyrod.drivers.adxrs300.adc import DEFAULT_ADC_MODEL, DEFAULT_TEMP_MODEL, AdcModel, TempModel
from gyrod.drivers.adxrs300.parsers import DecoderCounters, parse_ascii, parse_binary
from gyrod.drivers.adxrs300.protocol import FRAME_LEN, MAX_ASCII_LINE, SEQ_MOD, TIME_MOD, fitted_axes
from gyrod.samples import RAD_PER_DEG, SampleBlock, SampleFlag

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
_NOT_FINITE = np.uint32(SampleFlag.NOT_FINITE)
_CHANNEL_BITS = np.array([1, 2, 4], np.uint8)  # not-fitted mask bit of x, y, z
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

    Fitted channels: the first frame says which gyros the board carries (:attr:`axes`); a
    channel that is not fitted is NaN in every sample and never flagged (no defect).  A later
    frame that says otherwise is counted (``axes_mismatch``): a channel of the board it lacks
    is NaN and flagged ``NOT_FINITE``, a channel the board does not have is ignored (NaN).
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
        seq: list[int] | npt.NDArray[np.int64]
        t_us: list[int] | npt.NDArray[np.int64]
        if n <= _SMALL_BLOCK:
            seq, t_us, flags = self._order_small(frames["seq"].tolist(), frames["t_us"].tolist())
        else:
            seq, t_us, flags = self._order_vector(frames["seq"].astype(np.int64), frames["t_us"].astype(np.int64))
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
