"""Log replay: CSV, MAVLink tlog and PX4 ULog files as SampleBlocks, and pacing.

``open_log(path, **opts)`` picks the reader by extension; ``paced(...)`` (in
:mod:`gyrod.replay.pacing`) turns any block iterator into a real-time stream.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

from gyrod.errors import InputError
from gyrod.samples import SampleBlock

from .pacing import paced, split_by_span

DEFAULT_BLOCK_SIZE = 256


def open_log(path: str | Path, **opts: Any) -> Iterator[SampleBlock]:
    """Samples of a recorded log as blocks.

    * ``.csv`` / ``.csv.gz``: :func:`gyrod.replay.csvlog.load_csv_log` (``strict=False``:
      non-finite rows kept and flagged), sliced into ``block_size`` blocks;
    * ``.tlog``: :class:`gyrod.replay.tlog.TlogReader` (options ``source`` an
      :class:`~gyrod.drivers.mavlink_in.ImuSource`, ``block_size``);
    * ``.ulg``: :func:`gyrod.replay.ulog.read_ulog` (options ``instance``, ``block_size``).

    Raises :class:`InputError` for an unknown extension or an unreadable file, and
    :class:`TypeError` for an option the reader does not take.
    """
    p = Path(path)
    name = p.name.lower()
    block_size = int(opts.pop("block_size", DEFAULT_BLOCK_SIZE))
    if name.endswith((".csv", ".csv.gz")):
        from .csvlog import load_csv_log

        if opts:
            raise TypeError(f"CSV logs take no options {sorted(opts)}")
        block = load_csv_log(p, strict=False).samples
        return (block.slice(i, i + block_size) for i in range(0, len(block), block_size))
    if name.endswith(".tlog"):
        from .tlog import TlogReader

        return iter(TlogReader(p, block_size=block_size, **opts))
    if name.endswith(".ulg"):
        from .ulog import read_ulog

        return read_ulog(p, block_size=block_size, **opts)
    raise InputError(str(path), "unknown log type (want .csv, .csv.gz, .tlog or .ulg)")


__all__ = ["DEFAULT_BLOCK_SIZE", "open_log", "paced", "split_by_span"]
