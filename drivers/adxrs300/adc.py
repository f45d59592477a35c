"""ADC and temperature models of the ADXRS300 sampler board: counts to rad/s (with the
saturation rule) and counts to deg C, with their inverses for the encoder side.

Pure, immutable dataclasses; invalid parameters raise ValueError at construction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gyrod.samples import RAD_PER_DEG

# ----------------------------------------------------------------------------- ADC models


@dataclass(frozen=True, slots=True)
class AdcModel:
    """Counts-to-rate model of one axis (ADXRS300 RATEOUT through the sampler's ADC).

    ``volts = counts * vref_v / 2**bits``; ``rate_dps = (volts - null_v) / sensitivity_v_per_dps``.
    A sample is saturated on this axis when ``counts <= rail_margin_counts`` or
    ``counts >= 2**bits - 1 - rail_margin_counts`` or ``|rate_dps| > range_dps``.
    """

    bits: int = 12
    vref_v: float = 5.0
    null_v: float = 2.5
    sensitivity_v_per_dps: float = 0.005
    rail_margin_counts: int = 0
    range_dps: float = 300.0

    def __post_init__(self) -> None:
        if not 1 <= self.bits <= 16:
            raise ValueError(f"AdcModel.bits must be 1..16, got {self.bits}")
        if self.vref_v <= 0 or self.sensitivity_v_per_dps == 0 or self.range_dps <= 0:
            raise ValueError("AdcModel: vref_v and range_dps must be > 0, sensitivity non-zero")
        if self.rail_margin_counts < 0:
            raise ValueError("AdcModel.rail_margin_counts must be >= 0")

    @property
    def full_count(self) -> int:
        """The top ADC code, ``2**bits - 1``."""
        return (1 << self.bits) - 1

    @property
    def volts_per_count(self) -> float:
        return self.vref_v / (1 << self.bits)

    @property
    def rad_s_per_count(self) -> float:
        """Slope of :meth:`counts_to_rate` (rad/s per count)."""
        return self.volts_per_count / self.sensitivity_v_per_dps * RAD_PER_DEG

    @property
    def rad_s_at_zero_count(self) -> float:
        """Offset of :meth:`counts_to_rate` (rad/s at count 0)."""
        return -self.null_v / self.sensitivity_v_per_dps * RAD_PER_DEG

    def counts_to_rate(self, counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Angular rate in rad/s of ADC counts (no clipping, no rounding)."""
        c = np.asarray(counts, dtype=np.float64)
        volts = c * self.volts_per_count
        return np.asarray((volts - self.null_v) / self.sensitivity_v_per_dps * RAD_PER_DEG)

    def rate_to_counts(self, rate_rad_s: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """ADC counts a perfect sampler reports for ``rate_rad_s``: rounded to the nearest
        code and clipped to ``0 .. 2**bits - 1`` (the rails)."""
        r = np.asarray(rate_rad_s, dtype=np.float64)
        volts = self.null_v + r / RAD_PER_DEG * self.sensitivity_v_per_dps
        c = np.rint(volts / self.volts_per_count)
        return np.asarray(np.clip(c, 0, self.full_count).astype(np.int64))

    def saturated(self, counts: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        """True where counts are at a rail (within the margin) or beyond +-range_dps."""
        c = np.asarray(counts, dtype=np.int64)
        m = self.rail_margin_counts
        rate_dps = np.abs(self.counts_to_rate(c)) / RAD_PER_DEG
        return np.asarray((c <= m) | (c >= self.full_count - m) | (rate_dps > self.range_dps))


@dataclass(frozen=True, slots=True)
class TempModel:
    """Counts-to-temperature model of the ADXRS300 TEMP pin (datasheet: 2.50 V at 25 C,
    8.4 mV/K).  ``temp_c = 25 + (counts * vref_v / 2**bits - v_at_25c) / v_per_k``."""

    bits: int = 12
    vref_v: float = 5.0
    v_at_25c: float = 2.50
    v_per_k: float = 0.0084

    def __post_init__(self) -> None:
        if not 1 <= self.bits <= 16 or self.vref_v <= 0 or self.v_per_k == 0:
            raise ValueError("TempModel: bits 1..16, vref_v > 0, v_per_k non-zero")

    def counts_to_temp_c(self, counts: npt.ArrayLike) -> npt.NDArray[np.float64]:
        c = np.asarray(counts, dtype=np.float64)
        return np.asarray(25.0 + (c * self.vref_v / (1 << self.bits) - self.v_at_25c) / self.v_per_k)

    def temp_c_to_counts(self, temp_c: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Counts for ``temp_c``, rounded and clipped to the ADC range."""
        t = np.asarray(temp_c, dtype=np.float64)
        volts = self.v_at_25c + (t - 25.0) * self.v_per_k
        c = np.rint(volts / (self.vref_v / (1 << self.bits)))
        return np.asarray(np.clip(c, 0, (1 << self.bits) - 1).astype(np.int64))


#: The datasheet defaults (12-bit ADC, 5 V reference), immutable.
DEFAULT_ADC_MODEL = AdcModel()
DEFAULT_TEMP_MODEL = TempModel()
