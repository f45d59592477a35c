"""File sinks: the ``csv:PATH`` output and the ``--record`` raw-input recorder.

Both write whole blocks through pyarrow's C++ CSV writer (one Python call per block,
not per row) and flush at least once a second of wall time, so a ``kill -9`` loses at
most the last second.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import BinaryIO

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from gyrod.errors import ConfigError
from gyrod.pipeline import OutputBlock
from gyrod.samples import SampleBlock

FLUSH_EVERY_S = 1.0

OUTPUT_COLUMNS = ("t_us", "seq", "raw_x_rad_s", "raw_y_rad_s", "raw_z_rad_s",
                  "x_rad_s", "y_rad_s", "z_rad_s", "temp_c", "flags")
RECORD_COLUMNS = ("t_us", "seq", "gx_rad_s", "gy_rad_s", "gz_rad_s", "temp_c", "flags")


class _CsvWriter:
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
        self._last_flush = time.monotonic()
        self._dirty = False
        self.rows = 0

    def write(self, arrays: list[np.ndarray]) -> None:
        self._writer.write_batch(pa.record_batch(arrays, schema=self._schema))
        self.rows += len(arrays[0])
        self._dirty = True
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush to the OS if rows are waiting and a second has passed since the last flush
        (the daemon also calls this from its timers, so rows never wait longer when input stops)."""
        now = time.monotonic()
        if self._dirty and now - self._last_flush >= FLUSH_EVERY_S:
            self._file.flush()
            self._last_flush = now
            self._dirty = False

    def close(self) -> None:
        self._writer.close()
        self._file.close()


class CsvSink:
    """``csv:PATH``: one row per filtered sample (``OUTPUT_COLUMNS``; rates rad/s)."""

    def __init__(self, path: str) -> None:
        self.path = path
        f64, i64 = pa.float64(), pa.int64()
        self._w = _CsvWriter(path, OUTPUT_COLUMNS, [i64, i64, f64, f64, f64, f64, f64, f64, f64, pa.uint32()])

    def write(self, out: OutputBlock) -> None:
        self._w.write([out.t_us, out.seq, *out.raw_rad_s.T, *out.rate_rad_s.T, out.temp_c, out.flags])

    def flush_if_due(self) -> None:
        self._w.flush_if_due()

    def close(self) -> None:
        self._w.close()


class Recorder:
    """``--record PATH``: every raw input sample as received (``RECORD_COLUMNS``), before
    any check drops it; a log ``gyrod --replay`` reads back."""

    def __init__(self, path: str) -> None:
        f64, i64 = pa.float64(), pa.int64()
        self._w = _CsvWriter(path, RECORD_COLUMNS, [i64, i64, f64, f64, f64, f64, pa.uint32()])

    @property
    def rows(self) -> int:
        return self._w.rows

    def write(self, block: SampleBlock) -> None:
        if len(block):
            self._w.write([block.t_us, block.seq, *block.rate_rad_s.T, block.temp_c, block.flags])

    def flush_if_due(self) -> None:
        self._w.flush_if_due()

    def close(self) -> None:
        self._w.close()
