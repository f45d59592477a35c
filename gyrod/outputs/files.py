"""File sinks: the ``csv:PATH`` output and the ``--record`` raw-input recorder.

Both write whole blocks through pyarrow's C++ CSV writer (one Python call per block,
not per row) on a writer thread of their own (pyarrow formats without the GIL, so this
runs beside the sample path), and flush at least once a second of wall time, so a
``kill -9`` loses at most the last second.

An axis the input does not measure is written as empty cells (raw and compensated), not as
``nan``: ``nan`` in a column is a defective sample of a measured axis.  The recorded CSV thus
replays with the same axes (:mod:`gyrod.replay.csvlog` takes a column empty throughout as an
axis that is not there).
"""

from __future__ import annotations

import queue
import struct
import threading
import time
from pathlib import Path
from typing import BinaryIO

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from gyrod.errors import ConfigError
from gyrod.pipeline import OutputBlock
from gyrod.samples import ALL_AXES, SampleBlock

FLUSH_EVERY_S = 1.0
#: batches (daemon blocks) that may wait for the writer thread before ``write`` blocks
QUEUE_BATCHES = 64
_IDLE = pa.record_batch([pa.array([0])], names=["idle"])  # sentinel: a queue poll timed out

OUTPUT_COLUMNS = ("t_us", "seq", "raw_x_rad_s", "raw_y_rad_s", "raw_z_rad_s",
                  "x_rad_s", "y_rad_s", "z_rad_s", "temp_c", "flags")
RECORD_COLUMNS = ("t_us", "seq", "gx_rad_s", "gy_rad_s", "gz_rad_s", "temp_c", "flags")


class _CsvWriter:
    """A CSV file written by its own thread: ``write`` hands a record batch over a bounded
    queue (it blocks only when ``QUEUE_BATCHES`` batches are waiting), and the thread formats
    it with pyarrow, which releases the GIL, so formatting overlaps the sample path on another
    core.  The thread flushes at least every ``FLUSH_EVERY_S`` of wall time while rows wait.
    A write error on the thread is raised by the next ``write`` or by ``close``."""

    def __init__(self, path: str, columns: tuple[str, ...], types: list[pa.DataType]) -> None:
        self.path = path
        try:
            self._file: BinaryIO = open(Path(path), "wb")  # noqa: SIM115 (closed in close())
        except OSError as e:
            raise ConfigError(f"cannot open {path} for writing: {e.strerror}") from None
        self._schema = pa.schema(list(zip(columns, types, strict=True)))
        self._file.write((",".join(columns) + "\n").encode())
        opts = pacsv.WriteOptions(include_header=False, quoting_style="none")
        self._writer = pacsv.CSVWriter(self._file, self._schema, write_options=opts)
        self.rows = 0
        self._queue: queue.Queue[pa.RecordBatch | None] = queue.Queue(maxsize=QUEUE_BATCHES)
        self._error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name=f"gyrod-csv {path}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        last_flush = time.monotonic()
        dirty = False
        while True:
            try:
                batch = self._queue.get(timeout=FLUSH_EVERY_S / 4)
            except queue.Empty:
                batch = _IDLE
            if batch is None:
                return
            try:
                if batch is not _IDLE:
                    self._writer.write_batch(batch)
                    dirty = True
                now = time.monotonic()
                if dirty and now - last_flush >= FLUSH_EVERY_S:
                    self._file.flush()
                    last_flush, dirty = now, False
            except (OSError, pa.ArrowException) as e:  # disk full, file system gone: reported on the sample path
                self._error = e if isinstance(e, OSError) else OSError(f"{self.path}: {e}")
                return

    def _raise_pending(self) -> None:
        if self._error is not None:
            e, self._error = self._error, None
            raise e

    def write(self, arrays: list[np.ndarray]) -> None:
        batch = pa.record_batch(arrays, schema=self._schema)
        while True:
            self._raise_pending()
            if not self._thread.is_alive():
                raise OSError(f"{self.path}: the writer thread has stopped")
            try:
                self._queue.put(batch, timeout=0.5)
                break
            except queue.Full:  # the disk is slow: wait, but never past a dead writer
                continue
        self.rows += len(arrays[0])

    def flush_if_due(self) -> None:
        """The writer thread flushes on its own; this only surfaces its errors."""
        self._raise_pending()

    def close(self) -> None:
        """Write what is queued, flush and close (joins the thread)."""
        while self._thread.is_alive():
            try:
                self._queue.put(None, timeout=0.5)
                break
            except queue.Full:
                continue
        self._thread.join()
        try:
            self._writer.close()
        finally:
            self._file.close()
        self._raise_pending()


def _rate_columns(rate_rad_s: np.ndarray, axes: tuple[int, ...]) -> list[np.ndarray | pa.Array]:
    """The three rate columns of a block, an axis not in ``axes`` as nulls (empty cells)."""
    if axes == ALL_AXES:
        return list(rate_rad_s.T)
    n = rate_rad_s.shape[0]
    return [rate_rad_s[:, a] if a in axes else pa.nulls(n, pa.float64()) for a in ALL_AXES]


class CsvSink:
    """``csv:PATH``: one row per filtered sample (``OUTPUT_COLUMNS``; rates rad/s; the
    columns of an axis the input does not measure empty)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.spec = f"csv:{path}"
        f64, i64 = pa.float64(), pa.int64()
        self._w = _CsvWriter(path, OUTPUT_COLUMNS, [i64, i64, f64, f64, f64, f64, f64, f64, f64, pa.uint32()])

    def write(self, out: OutputBlock) -> None:
        axes = out.present
        self._w.write([out.t_us, out.seq, *_rate_columns(out.raw_rad_s, axes), *_rate_columns(out.rate_rad_s, axes),
                       out.temp_c, out.flags])

    def flush_if_due(self) -> None:
        self._w.flush_if_due()

    def close(self) -> None:
        self._w.close()


class Recorder:
    """``--record PATH``: every raw input sample as received (``RECORD_COLUMNS``), before
    any check drops it; a log ``gyrod --replay`` reads back.  ``axes``: the axes the input
    measures (the daemon sets it when the source knows them); the others are written empty."""

    def __init__(self, path: str) -> None:
        f64, i64 = pa.float64(), pa.int64()
        self._w = _CsvWriter(path, RECORD_COLUMNS, [i64, i64, f64, f64, f64, f64, pa.uint32()])
        self.axes: tuple[int, ...] = ALL_AXES

    @property
    def rows(self) -> int:
        return self._w.rows

    def write(self, block: SampleBlock) -> None:
        if len(block):
            self._w.write([block.t_us, block.seq, *_rate_columns(block.rate_rad_s, self.axes), block.temp_c,
                           block.flags])

    def flush_if_due(self) -> None:
        self._w.flush_if_due()

    def close(self) -> None:
        self._w.close()


class TlogRecorder:
    """``--record PATH`` for MAVLink input: every good message received, as a MAVLink
    telemetry log (each message prefixed by its arrival time, big-endian uint64 microseconds
    since the epoch, as MAVProxy and QGroundControl write them; ``gyrod --replay`` reads it).
    Flushed at least once a second."""

    def __init__(self, path: str) -> None:
        self.path = path
        try:
            self._file: BinaryIO = open(Path(path), "wb")  # noqa: SIM115 (closed in close())
        except OSError as e:
            raise ConfigError(f"cannot open {path} for writing: {e.strerror}") from None
        self.messages = 0
        self._last_flush = time.monotonic()

    def add(self, msgbuf: bytes) -> None:
        self._file.write(struct.pack(">Q", time.time_ns() // 1000) + bytes(msgbuf))
        self.messages += 1

    def write(self, block: SampleBlock) -> None:
        """Samples are recorded as the messages that carried them (see :meth:`add`)."""
        del block
        self.flush_if_due()

    def flush_if_due(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_EVERY_S:
            self._file.flush()
            self._last_flush = now

    def close(self) -> None:
        self._file.close()

