"""An ADXRS300-like static gyro log, deterministic per seed.

Signal chain per axis (one ADXRS300 per simulated axis; the part is a single-axis yaw
gyro, so a board may carry one, two or three: ``axes="z"`` simulates z alone)::

    rate_dps = bias + gauss_markov(t) + random_walk(t) + temp_coeff * (T(t) - T0) + white
    volts    = null_v + sensitivity_v_per_dps * rate_dps
    counts   = clip(round(volts / lsb_v), 0, 2^bits - 1)      (ADC with 5 V reference)
    logged   = (counts * lsb_v - null_v) / sensitivity_v_per_dps

Where each figure comes from (:class:`Adxrs300Params` defaults):

* ADXRS300 datasheet: sensitivity 5 mV/(deg/s), null (zero-rate output) 2.50 V, rate
  noise density 0.1 deg/s/sqrt(Hz).  The density is used as the IEEE 952 angle random
  walk coefficient N (ADEV at tau = 1 s), the convention Analog Devices uses when it
  equates ARW [deg/sqrt(h)] = 60 x density, so N = 6 deg/sqrt(h).  If the density is
  read as a one-sided PSD amplitude, N is 0.1 / sqrt(2) = 0.0707 deg/s/sqrt(Hz): set
  ``arw_dps_rt_hz`` accordingly.  White noise per sample is N sqrt(rate_hz), i.e. the
  output band-limited to the Nyquist band (as if averaged over each sample period);
  the part's own 40 Hz-class bandwidth and any aliasing are not modelled.
* ADC: 12 bits on a 5 V reference (a typical microcontroller sampler; a parameter):
  LSB = 5 / 4096 V = 1.22 mV = 0.244 deg/s.  Rounding to that LSB adds white rate
  noise of LSB / sqrt(12) = 0.0705 deg/s per sample, i.e. LSB / sqrt(12 rate_hz) to N:
  at 10 Hz that is 0.0223 deg/s/sqrt(Hz) against N = 0.1, +2.5 % in quadrature.  So at
  10 Hz the quantisation does *not* dominate the noise (per-sample white noise is
  0.316 deg/s, above one LSB, and dithers it); it would below about 0.5 Hz, or with
  heavy averaging before the ADC.  :meth:`Adxrs300Params.effective_arw_dps_rt_hz` is N
  with it included.  It shows in the ADEV as part of N (slope -1/2), not as IEEE 952 Q
  (slope -1, which is quantisation of the integrated angle).
* Not datasheet figures, assumptions of the order seen for ADXRS-class parts, chosen
  so the log has visible drift (change them for a specific part):
  turn-on bias per axis ``bias_dps`` (fixed, so logs are comparable across seeds);
  bias instability as a first-order Gauss-Markov process, stationary sigma
  ``gm_sigma_dps`` = 0.02 deg/s with correlation time ``gm_tau_s`` = 100 s (its ADEV
  bump peaks near 0.62 sigma at tau ~ 1.9 T, i.e. B ~ 0.019 deg/s = 67 deg/h);
  rate random walk K = ``rrw_dps_rt_s`` = 3e-4 deg/s/sqrt(s) (65 deg/h^1.5);
  temperature warming from 25 to 30 deg C with a 600 s time constant (0.02 deg C
  noise), bias temperature coefficient 0.01 deg/s per deg C.

Defaults of the command: 10 Hz for 2400 s, matching the paper's recordings (10 Hz, 40 min).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.signal import lfilter

from gyrod.samples import ALL_AXES, RAD_PER_DEG, SampleBlock, check_axes, parse_axes

DEFAULT_RATE_HZ = 10.0
DEFAULT_DURATION_S = 2400.0


@dataclass(frozen=True, slots=True)
class Adxrs300Params:
    """Sensor, ADC and environment parameters (see the module docstring for sources)."""

    sensitivity_v_per_dps: float = 0.005
    null_v: float = 2.5
    arw_dps_rt_hz: float = 0.1
    bias_dps: tuple[float, float, float] = (0.35, -0.25, 0.15)
    gm_sigma_dps: float = 0.02
    gm_tau_s: float = 100.0
    rrw_dps_rt_s: float = 3e-4
    temp_start_c: float = 25.0
    temp_rise_c: float = 5.0
    temp_tau_s: float = 600.0
    temp_noise_c: float = 0.02
    temp_coeff_dps_per_c: float = 0.01
    adc_bits: int | None = 12
    adc_vref_v: float = 5.0

    @property
    def lsb_dps(self) -> float:
        """One ADC count in deg/s (NaN without an ADC)."""
        if self.adc_bits is None:
            return math.nan
        return self.adc_vref_v / 2**self.adc_bits / self.sensitivity_v_per_dps

    def effective_arw_dps_rt_hz(self, rate_hz: float) -> float:
        """N including the ADC rounding noise, LSB / sqrt(12 rate_hz), in quadrature."""
        q = 0.0 if self.adc_bits is None else self.lsb_dps**2 / (12.0 * rate_hz)
        return math.sqrt(self.arw_dps_rt_hz**2 + q)


def simulate_adxrs300(
    duration_s: float = DEFAULT_DURATION_S,
    rate_hz: float = DEFAULT_RATE_HZ,
    seed: int = 0,
    params: Adxrs300Params | None = None,
    axes: str | tuple[int, ...] = "xyz",
) -> SampleBlock:
    """A static ADXRS300-like log: ``round(duration_s * rate_hz)`` samples at ``rate_hz``.

    ``axes`` the axes with a sensor (``"xyz"``, ``"z"``, ``"xz"``, or indices): one
    independent sensor each; the others are NaN (no sensor).  The sensors of a subset are
    those of the three-axis log of the same seed (every axis is drawn, in x, y, z order, and
    the absent ones are left out), so ``axes="x"`` is the x column of ``axes="xyz"``.  The same
    arguments give the same block (numpy ``default_rng(seed)``).  Time starts at 0 us;
    ``temp_c`` is the warm-up model.  Raises ValueError for a non-positive duration or rate,
    fewer than 2 samples, or invalid ``axes``.
    """
    p = params or Adxrs300Params()
    if not (duration_s > 0 and rate_hz > 0 and math.isfinite(duration_s * rate_hz)):
        raise ValueError("duration_s and rate_hz must be positive")
    present = parse_axes(axes) if isinstance(axes, str) else check_axes(tuple(axes))
    n = int(round(duration_s * rate_hz))
    if n < 2:
        raise ValueError(f"{duration_s} s at {rate_hz} Hz is fewer than 2 samples")
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    t_us = np.rint(np.arange(n) * (1e6 / rate_hz)).astype(np.int64)
    t_s = t_us / 1e6
    temp = p.temp_start_c + p.temp_rise_c * (1.0 - np.exp(-t_s / p.temp_tau_s))
    temp = temp + rng.normal(0.0, p.temp_noise_c, n)
    phi = math.exp(-dt / p.gm_tau_s)
    gm_drive = p.gm_sigma_dps * math.sqrt(1.0 - phi * phi)
    rate = np.full((n, 3), np.nan)
    for axis in ALL_AXES:
        white = rng.normal(0.0, p.arw_dps_rt_hz * math.sqrt(rate_hz), n)
        walk = np.cumsum(rng.normal(0.0, p.rrw_dps_rt_s * math.sqrt(dt), n))
        drive = gm_drive * rng.normal(0.0, 1.0, n)
        drive[0] *= p.gm_sigma_dps / gm_drive  # start in the stationary distribution
        # first-order Gauss-Markov: b_k = phi b_{k-1} + w_k
        gm = np.asarray(lfilter([1.0], [1.0, -phi], drive), dtype=np.float64)
        true_dps = (
            p.bias_dps[axis] + gm + walk + white
            + p.temp_coeff_dps_per_c * (temp - p.temp_start_c)
        )
        if axis in present:
            rate[:, axis] = _adc(true_dps, p)
    return SampleBlock.build(t_us, rate * RAD_PER_DEG, temp, axes=present)


def _adc(rate_dps: npt.NDArray[np.float64], p: Adxrs300Params) -> npt.NDArray[np.float64]:
    """The rate as the sampler reads it back through the ADC, deg/s."""
    if p.adc_bits is None:
        return rate_dps
    lsb_v = p.adc_vref_v / 2**p.adc_bits
    volts = p.null_v + p.sensitivity_v_per_dps * rate_dps
    counts = np.clip(np.rint(volts / lsb_v), 0, 2**p.adc_bits - 1)
    return (counts * lsb_v - p.null_v) / p.sensitivity_v_per_dps
