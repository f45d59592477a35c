"""The sample record every driver, reader, filter and sink agrees on.

A :class:`SampleBlock` is a column store of consecutive gyro samples, as a driver
delivers them per wake-up (one frame or a thousand).  Columns, all of length n:

``t_us``        int64, sensor time in integer microseconds, monotonic after unwrapping.
``rate_rad_s``  float64 (n, 3), angular rate x, y, z in rad/s (NaN where the axis is unusable,
                and throughout in the column of an axis the source does not measure).
``temp_c``      float64, sensor temperature in deg C, NaN where the source has none.
``seq``         int64, the source's sequence number (unwrapped), -1 where the source has none.
``flags``       uint32, :class:`SampleFlag` bits.

Blocks are immutable by convention: code that changes a column builds a new block.

Axes present.  A source measures a non-empty subset of x, y, z (the ADXRS300 is a single-axis
part: a board may carry one, two or three).  The block keeps three columns whatever the subset;
which axes are present is *not* read from the data but carried by the source (a log's columns, a
sampler board's fitted channels, the ``axes`` setting) and given to the pipeline once, as an
ascending tuple of axis indices (``(0,)`` = x only, ``(0, 2)`` = x and z; :data:`ALL_AXES`).
An absent axis is NaN throughout and is never a defect: ``NOT_FINITE`` means NaN or inf on a
*present* axis.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

AXES = ("x", "y", "z")
#: the axes of a three-axis source, as indices (see "Axes present" above)
ALL_AXES: tuple[int, ...] = (0, 1, 2)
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
    # what the output is before a model exists (set by the pipeline on warm-up samples only):
    UNMODELLED = 1 << 15  # no model in force: the output is the measurement minus the best bias known
    RUNTIME_BIAS = 1 << 16  # ... that bias is this run's run-time estimate (learned while still)
    SAVED_BIAS = 1 << 17  # ... that bias is a saved state's (one not usable as a model here)

    @staticmethod
    def saturated(axis: int) -> SampleFlag:
        """The saturation bit of axis 0, 1 or 2."""
        return SampleFlag(1 << axis)

    @staticmethod
    def still(axis: int) -> SampleFlag:
        """The zero-rate decision bit of axis 0, 1 or 2."""
        return SampleFlag(1 << (10 + axis))


def parse_axes(text: str) -> tuple[int, ...]:
    """Axis indices of an axes string: ``"x"`` -> (0,), ``"zx"`` -> (0, 2), ``"xyz"`` -> (0, 1, 2).
    ValueError (naming what is wrong) for an empty string, a letter other than x, y, z, or a
    repeated axis."""
    t = text.strip().lower()
    if not t:
        raise ValueError("no axes given (want one to three of x, y, z, e.g. x or xz)")
    bad = sorted({c for c in t if c not in AXES})
    if bad:
        raise ValueError(f"axes {text!r}: {', '.join(repr(c) for c in bad)} is not an axis (want x, y, z)")
    if len(set(t)) != len(t):
        raise ValueError(f"axes {text!r} names an axis twice")
    return tuple(sorted(AXES.index(c) for c in t))


def axes_name(axes: tuple[int, ...]) -> str:
    """The axes string of axis indices: (0, 2) -> ``"xz"``."""
    return "".join(AXES[a] for a in axes)


def check_axes(axes: tuple[int, ...]) -> tuple[int, ...]:
    """``axes`` as an ascending tuple of distinct indices 0..2 (ValueError otherwise)."""
    out = tuple(sorted({int(a) for a in axes}))
    if not out or out[0] < 0 or out[-1] > 2 or len(out) != len(tuple(axes)):
        raise ValueError(f"axes must be distinct indices 0..2 (x, y, z), at least one, got {axes!r}")
    return out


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
        axes: tuple[int, ...] = ALL_AXES,
    ) -> SampleBlock:
        """Make a block from array-likes, filling absent columns (NaN temperature,
        seq -1, flags 0) and setting ``NOT_FINITE`` / ``TEMP_VALID`` from the data.
        ``axes``: the axes the source measures; the other rate columns are set to NaN and
        ``NOT_FINITE`` looks at the present ones only."""
        t = np.ascontiguousarray(t_us, dtype=np.int64)
        r = np.ascontiguousarray(rate_rad_s, dtype=np.float64).reshape(-1, 3)
        n = t.shape[0]
        tc = np.full(n, np.nan) if temp_c is None else np.ascontiguousarray(temp_c, np.float64)
        sq = np.full(n, -1, np.int64) if seq is None else np.ascontiguousarray(seq, np.int64)
        fl = np.zeros(n, np.uint32) if flags is None else np.array(flags, dtype=np.uint32)
        if axes == ALL_AXES:
            bad = ~np.isfinite(r).all(axis=1)
        else:
            cols = list(check_axes(axes))
            absent = [a for a in ALL_AXES if a not in cols]
            if not np.isnan(r[:, absent]).all():
                r = r.copy()
                r[:, absent] = np.nan
            bad = ~np.isfinite(r[:, cols]).all(axis=1)
        fl[bad] |= np.uint32(SampleFlag.NOT_FINITE)
        fl[np.isfinite(tc)] |= np.uint32(SampleFlag.TEMP_VALID)
        return SampleBlock(t, r, tc, sq, fl)

    def with_axes(self, axes: tuple[int, ...]) -> SampleBlock:
        """This block as a source measuring only ``axes``: the other rate columns NaN,
        ``NOT_FINITE`` recomputed over ``axes`` (the block itself when nothing changes)."""
        axes = check_axes(axes)
        if axes == ALL_AXES:
            return self
        cols = list(axes)
        absent = [a for a in ALL_AXES if a not in cols]
        r = self.rate_rad_s
        if not np.isnan(r[:, absent]).all():
            r = r.copy()
            r[:, absent] = np.nan
        nf = np.uint32(SampleFlag.NOT_FINITE)
        bad = ~np.isfinite(r[:, cols]).all(axis=1)
        flags = (self.flags & ~nf) | np.where(bad, nf, np.uint32(0))
        return SampleBlock(self.t_us, r, self.temp_c, self.seq, flags.astype(np.uint32))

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

