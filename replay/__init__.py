"""Log reading and replay: CSV, MAVLink tlog, PX4 ULog, ArduPilot DataFlash and ROS bags as SampleBlocks.

The log type is recognised from the content (:func:`sniff`), not the name.
:mod:`gyrod.replay.logs` is the layer every command reads logs through (:func:`load_log`,
:func:`open_blocks`, :func:`load_noise_dps`, :class:`LogSelect`); ``open_log(path, **opts)``
is the replay entry the daemon uses; ``paced(...)`` (in :mod:`gyrod.replay.pacing`) turns
any block iterator into a real-time stream.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from .binstream import TruncationPolicy
from .logs import (
    DEFAULT_BLOCK_SIZE,
    MESSAGES,
    AccelSeries,
    GyroLog,
    LogBlocks,
    LogSelect,
    RawUnits,
    load_log,
    load_noise_dps,
    open_blocks,
)
from .pacing import paced, split_by_span
from .rosbag import BagTime
from .sniff import LogKind, sniff


def open_log(path: str | Path, **opts: Any) -> LogBlocks:
    """Samples of a recorded log as blocks (see :func:`gyrod.replay.logs.open_blocks`); the
    type is recognised from the content: CSV (plain or gzip), tlog, ULog, DataFlash ``.BIN``,
    ROS bags (ROS 1 ``.bag``, ROS 2 directory, ``.db3``, ``.mcap``).

    Options: ``block_size``; ``select`` a :class:`LogSelect`; or, as before, ``instance``
    (ULog, DataFlash, tlog) and ``source`` (tlog: an :class:`~gyrod.drivers.mavlink_in.ImuSource`,
    used as given).  The result iterates the blocks and says their gyro axes (``.axes``).
    Raises :class:`~gyrod.errors.InputError` at once for a missing file, one that is no log, is
    cut short, holds no gyro data or lacks an axis ``select`` names, and :class:`TypeError` for
    an option the log type does not take.
    """
    block_size = int(opts.pop("block_size", DEFAULT_BLOCK_SIZE))
    select: LogSelect = opts.pop("select", None) or LogSelect()
    source = opts.pop("source", None)
    if "instance" in opts:
        select = dataclasses.replace(select, instance=int(opts.pop("instance")))
    if opts:
        raise TypeError(f"open_log takes no options {sorted(opts)}")
    if source is not None:
        kind = sniff(path)
        if kind is not LogKind.TLOG:
            raise TypeError(f"the source option is for tlogs, not {kind.value} logs")
        from .tlog import TlogReader  # noqa: PLC0415

        return LogBlocks(iter(TlogReader(path, source, block_size=block_size)), source.axes)
    return open_blocks(path, select, block_size)


__all__ = [
    "BagTime", "DEFAULT_BLOCK_SIZE", "MESSAGES",
    "AccelSeries", "GyroLog", "LogBlocks", "LogKind", "LogSelect", "RawUnits",
    "TruncationPolicy", "load_log", "load_noise_dps", "open_blocks", "open_log", "paced", "sniff",
    "split_by_span",
]
