"""allan_variance_ros's method (ori-drs/allan_variance_ros, BSD-3-Clause), re-implemented for a
side-by-side check of ``gyrod analyze --kalibr``; written from its published algorithm, not
its code, and used only by the tests and the comparison in docs/logs.md.

The method, as that tool computes it:

* Allan deviation of non-overlapping bins (its default overlap is 0) at tau = 0.1, 0.2, ...
  999.9 s; a bin is ``int(tau * rate)`` samples, bins start every bin length while the start
  is before ``n - bin``; AVAR = sum of squared differences of consecutive bin means / (2 (k-1));
* white noise (Kalibr ``*_noise_density``): a line of slope -1/2 fitted in log-log to the
  points with tau < 10 s, read at tau = 1 s;
* random walk (``*_random_walk``): a line of slope +1/2 fitted to every point, read at tau = 3 s;
* bias instability: the smallest ADEV (no 0.664 factor);
* the yaml takes the largest of the three axes (gyro: deg/s converted to rad/s).

Its line fits bound the slope to [m, m + 0.001]; the fixed-slope least-squares fit here
(intercept = mean of log ADEV - m log tau) differs from that by less than the slack.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

PERIODS_S = np.arange(1, 10000) * 0.1


def adev_nonoverlapping(x: npt.NDArray[np.float64], rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(tau s, ADEV) of one axis, every period with at least two bins."""
    n = x.shape[0]
    c = np.concatenate([[0.0], np.cumsum(x)])
    taus, adev = [], []
    for tau in PERIODS_S:
        m = int(tau * rate_hz)
        if m < 1:
            continue
        starts = np.arange(0, n - m, m)
        if starts.size < 2:
            continue
        means = (c[starts + m] - c[starts]) / m
        taus.append(tau)
        adev.append(np.sqrt(np.sum(np.diff(means) ** 2) / (2 * (means.size - 1))))
    return np.array(taus), np.array(adev)


def _line_at(tau: np.ndarray, adev: np.ndarray, slope: float, at_s: float) -> float:
    b = float(np.mean(np.log(adev) - slope * np.log(tau)))
    return float(np.exp(b + slope * np.log(at_s)))


@dataclass(frozen=True)
class AvrAxis:
    white: float  #: N, unit/sqrt(Hz) (ADEV unit x sqrt(s))
    random_walk: float  #: K, unit/s/sqrt(Hz)
    bias_instability: float  #: min ADEV, ADEV unit


def avr_axis(x: npt.NDArray[np.float64], rate_hz: float) -> AvrAxis:
    """The three figures of one axis, in the unit of ``x`` (deg/s for a gyro as the tool uses)."""
    tau, adev = adev_nonoverlapping(x, rate_hz)
    short = tau < 10.0
    return AvrAxis(_line_at(tau[short], adev[short], -0.5, 1.0), _line_at(tau, adev, 0.5, 3.0), float(adev.min()))
