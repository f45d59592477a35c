"""The sample record every driver, reader, filter and sink agrees on.

A :class:`SampleBlock` is a column store of consecutive gyro samples, as a driver
delivers them per wake-up (one frame or a thousand).  Columns, all of length n:

``t_us``        int64, sensor time in integer microseconds, monotonic after unwrapping.
``rate_rad_s``  float64 (n, 3), angular rate x, y, z in rad/s (NaN where the axis is unusable).
``temp_c``      float64, sensor temperature in deg C, NaN where the source has none.
``seq``         int64, the source's sequence number (unwrapped), -1 where the source has none.
``flags``       uint32, :class:`SampleFlag` bits.

Blocks are immutable by convention: code that changes a column builds a new block.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

AXES = ("x", "y", "z")
DEG_PER_RAD = 180.0 / np.pi
RAD_PER_DEG = np.pi / 180.0


class SampleFlag(enum.IntFlag):
    """Per-sample condition bits.  A sample with any ``DROP_MASK`` bit for an axis
    never reaches that axis's filter state or identification window."""

    NONE = 0
    SATURATED_X = 1 << 0
    SATURATED_Y = 1 << 1
    SATURATED_Z = 1 << 2
    NOT_FINITE = 1 << 3  # NaN or inf in at least one axis
    GAP_BEFORE = 1 << 4  # samples are missing between the previous sample and this one
    OUT_OF_ORDER = 1 << 5  # time went backwards or repeated: sample dropped
    DUPLICATE = 1 << 6  # sequence number repeated: sample dropped
    TEMP_VALID = 1 << 7  # temp_c holds a measured temperature
    DROPPED = 1 << 9  # the sample did not enter the filter (see the other bits for why)
    # what the output is (set by the pipeline on filtered samples only):
    STILL_X = 1 << 10  # the method judged axis x still: its output there is 0 (or the vibration line)
    STILL_Y = 1 << 11
    STILL_Z = 1 << 12
    SAVED_MODEL = 1 << 13  # the model in force came from a saved state, not yet re-verified in this run
    VIBRATION = 1 << 14  # a vibration line is tracked on some axis (``AxisOutput.vib_hz`` > 0)

    @staticmethod
    def saturated(axis: int) -> SampleFlag:
        """The saturation bit of axis 0, 1 or 2."""
        return SampleFlag(1 << axis)

    @staticmethod
    def still(axis: int) -> SampleFlag:
        """The zero-rate decision bit of axis 0, 1 or 2."""
        return SampleFlag(1 << (10 + axis))


SATURATED_ANY = SampleFlag.SATURATED_X | SampleFlag.SATURATED_Y | SampleFlag.SATURATED_Z
#: Bits that make a whole sample unusable (per-axis saturation is handled per axis).
REJECT_MASK = SampleFlag.OUT_OF_ORDER | SampleFlag.DUPLICATE


@dataclass(frozen=True, slots=True)
class SampleBlock:
    """Consecutive gyro samples, column-wise.  See the module docstring for units."""

    t_us: npt.NDArray[np.int64]
    rate_rad_s: npt.NDArray[np.float64]
    temp_c: npt.NDArray[np.float64]
    seq: npt.NDArray[np.int64]
    flags: npt.NDArray[np.uint32]

    def __post_init__(self) -> None:
        n = self.t_us.shape[0]
        if self.rate_rad_s.shape != (n, 3):
            raise ValueError(f"rate_rad_s must have shape ({n}, 3), got {self.rate_rad_s.shape}")
        for name in ("temp_c", "seq", "flags"):
            if getattr(self, name).shape != (n,):
                raise ValueError(f"{name} must have length {n}")

    def __len__(self) -> int:
        return int(self.t_us.shape[0])

    @staticmethod
    def empty() -> SampleBlock:
        return SampleBlock.build(np.zeros(0, np.int64), np.zeros((0, 3)))

    @staticmethod
    def build(
        t_us: npt.ArrayLike,
        rate_rad_s: npt.ArrayLike,
        temp_c: npt.ArrayLike | None = None,
        seq: npt.ArrayLike | None = None,
        flags: npt.ArrayLike | None = None,
    ) -> SampleBlock:
        """Make a block from array-likes, filling absent columns (NaN temperature,
        seq -1, flags 0) and setting ``NOT_FINITE`` / ``TEMP_VALID`` from the data."""
        t = np.ascontiguousarray(t_us, dtype=np.int64)
        r = np.ascontiguousarray(rate_rad_s, dtype=np.float64).reshape(-1, 3)
        n = t.shape[0]
        tc = np.full(n, np.nan) if temp_c is None else np.ascontiguousarray(temp_c, np.float64)
        sq = np.full(n, -1, np.int64) if seq is None else np.ascontiguousarray(seq, np.int64)
        fl = np.zeros(n, np.uint32) if flags is None else np.array(flags, dtype=np.uint32)
        bad = ~np.isfinite(r).all(axis=1)
        fl[bad] |= np.uint32(SampleFlag.NOT_FINITE)
        fl[np.isfinite(tc)] |= np.uint32(SampleFlag.TEMP_VALID)
        return SampleBlock(t, r, tc, sq, fl)

    def slice(self, start: int, stop: int) -> SampleBlock:
        return SampleBlock(
            self.t_us[start:stop],
            self.rate_rad_s[start:stop],
            self.temp_c[start:stop],
            self.seq[start:stop],
            self.flags[start:stop],
        )

    @staticmethod
    def concat(blocks: list[SampleBlock]) -> SampleBlock:
        if not blocks:
            return SampleBlock.empty()
        return SampleBlock(
            np.concatenate([b.t_us for b in blocks]),
            np.concatenate([b.rate_rad_s for b in blocks]),
            np.concatenate([b.temp_c for b in blocks]),
            np.concatenate([b.seq for b in blocks]),
            np.concatenate([b.flags for b in blocks]),
        )

    def usable(self, axis: int) -> npt.NDArray[np.bool_]:
        """True where axis ``axis`` of a sample may enter the filter: finite,
        not saturated on that axis, not rejected as out of order or duplicate."""
        bad = np.uint32(SampleFlag.saturated(axis) | REJECT_MASK)
        return np.isfinite(self.rate_rad_s[:, axis]) & ((self.flags & bad) == 0)


def median_rate_hz(t_us: npt.NDArray[np.int64]) -> float:
    """Sample rate in Hz from the median interval of a time column (us)."""
    if t_us.shape[0] < 2:
        raise ValueError("need at least two samples to measure a sample rate")
    dt = np.diff(t_us)
    dt = dt[dt > 0]
    if dt.size == 0:
        raise ValueError("time column never advances")
    return 1e6 / float(np.median(dt))
