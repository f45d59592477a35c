"""ADXRS300 stream decoder: bytes in any split to :class:`~gyrod.samples.SampleBlock` out,
with sequence and time unwrapping, gap / duplicate / out-of-order / saturation flags and the
running :class:`~gyrod.drivers.adxrs300.parsers.DecoderCounters`.

The rules are those of the compiled decoder (:func:`~gyrod.drivers.adxrs300.serial_kernel.decode_serial`,
one call per feed); this module is its host.  Pure (no I/O); never raises on content.  Every
byte fed ends up either in a good frame or in ``junk_bytes`` (after :meth:`StreamDecoder.finish`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from gyrod.drivers.adxrs300.adc import DEFAULT_ADC_MODEL, DEFAULT_TEMP_MODEL, AdcModel, TempModel
from gyrod.drivers.adxrs300.parsers import DecoderCounters, parse_ascii, parse_binary
from gyrod.drivers.adxrs300.protocol import WireFormat, encode_ascii, encode_binary, fitted_axes
from gyrod.drivers.adxrs300.serial_kernel import (
    CARRY_BYTES,
    N_COUNTERS,
    SerialFormat,
    SerialState,
    decode_serial,
    finish_serial,
    model_arrays,
    new_state,
    required_capacity,
    unwrap_nearest,
)
from gyrod.samples import SampleBlock

_PENDING_SLOT = int(SerialState.PENDING)


class StreamDecoder:
    """Bytes in, :class:`SampleBlock` out, for either wire format, over :func:`decode_serial`.

    Holds the undecided tail between calls (at most one record), unwraps the 16-bit sequence
    and 32-bit time into int64 (each step taken as the signed difference closest to zero, so a
    jump of more than 32767 samples or 35.8 min is misread), and flags:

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

    ``capacity_bytes``: the largest read expected; the work and output arrays are sized for
    it once and grown (an allocation at the edge) only when a larger read comes.
    :meth:`feed` copies the rows into a new :class:`SampleBlock` (blocks are immutable by
    convention); a compiled caller reads the rows in place (:meth:`free_space`,
    :meth:`decode_in_place`, :meth:`kernel_args`).
    """

    def __init__(self, wire_format: WireFormat = WireFormat.BINARY,
                 adc_models: AdcModel | Sequence[AdcModel] = DEFAULT_ADC_MODEL,
                 temp_model: TempModel = DEFAULT_TEMP_MODEL, *, capacity_bytes: int = 65536) -> None:
        self.wire_format = WireFormat(wire_format)
        self.fmt = SerialFormat.BINARY if self.wire_format is WireFormat.BINARY else SerialFormat.ASCII
        self.lo_hi, self.model = model_arrays(adc_models, temp_model)
        self.state = new_state()
        self.counts = np.zeros(N_COUNTERS, np.int64)
        self.work = np.zeros(CARRY_BYTES + max(1, capacity_bytes), np.uint8)
        self._alloc(required_capacity(self.fmt, CARRY_BYTES, max(1, capacity_bytes)) + 1)

    def _alloc(self, rows: int) -> None:
        self.out_t_us = np.zeros(rows, np.int64)
        self.out_seq = np.zeros(rows, np.int64)
        self.out_counts = np.zeros((rows, 4), np.uint16)
        self.out_rate_rad_s = np.zeros((rows, 3), np.float64)
        self.out_temp_c = np.zeros(rows, np.float64)
        self.out_flags = np.zeros(rows, np.uint32)

    @property
    def counters(self) -> DecoderCounters:
        """A copy of the running counts."""
        return DecoderCounters(*(int(v) for v in self.counts))

    @property
    def axes(self) -> tuple[int, ...] | None:
        """The board's fitted channels (indices 0..2), from the first frame; None before it."""
        board = int(self.state[SerialState.BOARD_ABSENT])
        return None if board < 0 else fitted_axes(board)

    @property
    def pending_bytes(self) -> int:
        """Bytes held back as the start of an incomplete record."""
        return int(self.state[SerialState.PENDING])

    def feed(self, data: bytes | bytearray | memoryview) -> SampleBlock:
        """Decode ``data`` (any split of the stream) and return the samples it completes."""
        held = self.pending_bytes
        if held + len(data) > self.work.shape[0]:
            work = np.zeros(2 * (held + len(data)), np.uint8)
            work[:held] = self.work[:held]
            self.work = work
        if len(data):
            self.work[held : held + len(data)] = np.frombuffer(data, np.uint8)
        need = required_capacity(self.fmt, held, len(data))
        if need > self.out_t_us.shape[0]:
            self._alloc(2 * need)
        return self.rows_block(self.decode_in_place(len(data)))

    def free_space(self) -> memoryview:
        """Where the next read goes: ``work`` after the held tail (read straight into it,
        then :meth:`decode_in_place` with the byte count); at least ``capacity_bytes`` long."""
        return self.work.data[int(self.state[_PENDING_SLOT]) :]

    def decode_in_place(self, n_new: int) -> int:
        """Decode ``n_new`` bytes already written at :meth:`free_space` into the row arrays
        (``out_t_us``, ``out_seq``, ``out_rate_rad_s``, ``out_temp_c``, ``out_flags``,
        rows 0..n-1, valid until the next decode); returns n.  :meth:`rows_block` copies
        them into a block."""
        if required_capacity(self.fmt, self.pending_bytes, n_new) > self.out_t_us.shape[0]:
            raise RuntimeError("decode_in_place: more bytes than the decoder was sized for")  # pragma: no cover
        n = decode_serial(self.work, n_new, int(self.fmt), self.state, self.lo_hi, self.model, self.out_t_us,
                          self.out_seq, self.out_counts, self.out_rate_rad_s, self.out_temp_c, self.out_flags,
                          self.counts)
        if n < 0:  # pragma: no cover - the capacity was ensured above
            raise RuntimeError("decode_serial: output capacity too small")
        return int(n)

    def kernel_args(self) -> tuple[Any, ...]:
        """:func:`decode_serial`'s arguments after ``n_new``, as :meth:`decode_in_place` passes
        them (for a compiled caller, :mod:`gyrod.compiled_path.rows_kernel`; the arrays are replaced
        when :meth:`feed` grows them)."""
        return (self.work, int(self.fmt), self.state, self.lo_hi, self.model, self.out_t_us, self.out_seq,
                self.out_counts, self.out_rate_rad_s, self.out_temp_c, self.out_flags, self.counts)

    def rows_block(self, n: int) -> SampleBlock:
        """Rows 0..n-1 of the last decode as a new :class:`SampleBlock` (copies)."""
        if n == 0:
            return SampleBlock.empty()
        return SampleBlock(self.out_t_us[:n].copy(), self.out_rate_rad_s[:n].copy(), self.out_temp_c[:n].copy(),
                           self.out_seq[:n].copy(), self.out_flags[:n].copy())

    def finish(self) -> DecoderCounters:
        """End of stream: a held partial record is counted (``truncated_at_eof``, and its
        bytes as junk) and dropped.  Returns a copy of the counters.  The decoder stays usable."""
        finish_serial(self.state, self.counts)
        return self.counters


def prepare() -> None:
    """Compile (or load) the decoder kernels for the types :class:`StreamDecoder`,
    :func:`~gyrod.drivers.adxrs300.parse_binary` / :func:`~gyrod.drivers.adxrs300.parse_ascii`
    and a caller of :func:`unwrap_nearest` pass (both wire formats), for the ahead-of-time
    build and the daemon's warm-up."""
    for fmt, enc, parse in ((WireFormat.BINARY, encode_binary, parse_binary),
                            (WireFormat.ASCII, encode_ascii, parse_ascii)):
        data = b"".join(enc(k, 1000 * k, (2048, 2048, 2048), 2048) for k in range(8))
        dec = StreamDecoder(fmt, capacity_bytes=256)
        dec.feed(data[:-3])
        dec.finish()
        parse(data)
    unwrap_nearest(1, 2, 4)
