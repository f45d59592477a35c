"""PX4 ULog files (``.ulg``) via pyulog: gyro samples with the log's real timestamps.

Topic: ``sensor_gyro`` (instance ``instance``; rad/s, deg C, ``timestamp_sample`` when the
log has it, else ``timestamp``) is preferred; without it ``sensor_combined`` (``gyro_rad``,
``timestamp``; no temperature).  Time is PX4's boot time in us.  Samples after an interval
longer than ``gap_factor`` times the median interval get ``GAP_BEFORE``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError
from gyrod.samples import SampleBlock, SampleFlag


def load_ulog_gyro(path: str | Path, instance: int = 0, gap_factor: float = 2.0) -> SampleBlock:
    """All gyro samples of a ULog as one block (see the module docstring)."""
    try:
        from pyulog import ULog
    except ImportError as e:  # pragma: no cover - pyulog is a dependency
        raise InputError(str(path), f"pyulog is not installed: {e}") from None
    p = Path(path)
    if not p.is_file():
        raise InputError(str(path), "no such file")
    try:
        ulog = ULog(str(p), ["sensor_gyro", "sensor_combined"])
    except (OSError, ValueError, IndexError, KeyError, TypeError) as e:  # pyulog's parse errors
        raise InputError(str(path), f"not a readable ULog: {e}") from None
    by_name = {(d.name, d.multi_id): d for d in ulog.data_list}
    temp: npt.NDArray[np.float64] | None = None
    if ("sensor_gyro", instance) in by_name:
        d = by_name[("sensor_gyro", instance)].data
        t = d["timestamp_sample"] if "timestamp_sample" in d else d["timestamp"]
        rate = np.column_stack([d["x"], d["y"], d["z"]])
        if "temperature" in d:
            temp = np.asarray(d["temperature"], np.float64)
    elif ("sensor_combined", instance) in by_name:
        d = by_name[("sensor_combined", instance)].data
        t = d["timestamp"]
        rate = np.column_stack([d["gyro_rad[0]"], d["gyro_rad[1]"], d["gyro_rad[2]"]])
    else:
        raise InputError(str(path), f"no sensor_gyro or sensor_combined instance {instance}")
    t_us = np.asarray(t, np.int64)
    flags = np.zeros(t_us.shape[0], np.uint32)
    if t_us.shape[0] >= 2:
        dt = np.diff(t_us)
        pos = dt[dt > 0]
        if pos.size:
            gap = np.flatnonzero(dt > gap_factor * float(np.median(pos))) + 1
            flags[gap] |= np.uint32(SampleFlag.GAP_BEFORE)
    return SampleBlock.build(t_us, rate.astype(np.float64), temp, flags=flags)


def read_ulog(path: str | Path, instance: int = 0, block_size: int = 256) -> Iterator[SampleBlock]:
    """The gyro samples of a ULog in blocks of ``block_size``."""
    block = load_ulog_gyro(path, instance)
    for i in range(0, len(block), max(1, block_size)):
        yield block.slice(i, i + block_size)
