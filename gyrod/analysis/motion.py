"""Where a log given to ``gyrod analyze`` moves, and its longest still stretch.

An Allan deviation and the IEEE 952 terms describe a gyro at rest: a rotation in the record
puts its rate into every cluster that spans it and the fit reports it as bias instability
or rate random walk (the PX4 sample's ten seconds of motion read as B = 4225 deg/h).  So the
record is cut into windows of ``WINDOW_S`` and a window *moves* when, on any axis,

* its standard deviation exceeds ``STD_FACTOR`` times the noise floor (the ``FLOOR_QUANTILE``
  quantile of the window standard deviations: the quiet windows), or
* its mean departs from the median window mean by more than ``MEAN_FACTOR`` noise floors
  (a steady turn; the window mean's own noise is the floor / sqrt(window samples), so this
  is far outside noise and bias drift of a still MEMS gyro over an hour: ADIS16405 record,
  0.16 deg/s at most against 5 x 0.35).

Moving windows are widened by one window each side (the motion's start and settling).
Times are seconds from the first sample; rates deg/s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

WINDOW_S = 0.5
MIN_WINDOW_SAMPLES = 8
FLOOR_QUANTILE = 0.2
STD_FACTOR = 3.0
MEAN_FACTOR = 5.0


@dataclass(frozen=True, slots=True)
class MotionReport:
    """``moving_s``: the (start, end) spans that move; ``still``: the longest still stretch
    as a sample slice (start, stop); ``duration_s``: the whole record's length."""

    moving_s: tuple[tuple[float, float], ...]
    still: tuple[int, int]
    rate_hz: float
    duration_s: float

    @property
    def moves(self) -> bool:
        return bool(self.moving_s)

    @property
    def still_s(self) -> tuple[float, float]:
        return self.still[0] / self.rate_hz, self.still[1] / self.rate_hz

    def describe(self) -> str:
        """'moves at 2.0-7.5 s, 30.0-31.0 s' (empty when still)."""
        return "moves at " + ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in self.moving_s) if self.moving_s else ""


def find_motion(rate_dps: npt.ArrayLike, rate_hz: float, window_s: float = WINDOW_S) -> MotionReport:
    """The spans of ``rate_dps`` ((n,) or (n, axes), deg/s at ``rate_hz``) that move and the
    longest still stretch (module docstring).  A record shorter than two windows is still."""
    r = np.asarray(rate_dps, np.float64)
    if r.ndim == 1:
        r = r[:, None]
    n = r.shape[0]
    w = max(int(round(window_s * rate_hz)), MIN_WINDOW_SAMPLES)
    nw = n // w
    if nw < 2:
        return MotionReport((), (0, n), rate_hz, n / rate_hz)
    seg = r[: nw * w].reshape(nw, w, r.shape[1])
    mean = seg.mean(axis=1)
    std = seg.std(axis=1)
    floor = np.maximum(np.quantile(std, FLOOR_QUANTILE, axis=0), np.finfo(np.float64).tiny)
    dev = np.abs(mean - np.median(mean, axis=0))
    moving = ((std > STD_FACTOR * floor) | (dev > MEAN_FACTOR * floor)).any(axis=1)
    widened = moving.copy()
    widened[1:] |= moving[:-1]
    widened[:-1] |= moving[1:]
    spans: list[tuple[float, float]] = []
    best, run_start = (0, 0), None
    for i in range(nw + 1):
        still = i < nw and not widened[i]
        if still and run_start is None:
            run_start = i
        if not still and run_start is not None:
            if i - run_start > best[1] - best[0]:
                best = (run_start, i)
            run_start = None
        if i < nw and widened[i] and (i == 0 or not widened[i - 1]):
            spans.append((i * w / rate_hz, 0.0))
        if i < nw and widened[i] and (i == nw - 1 or not widened[i + 1]):
            end = n if i == nw - 1 else (i + 1) * w
            spans[-1] = (spans[-1][0], end / rate_hz)
    stop = n if best[1] == nw else best[1] * w  # the tail after the last whole window goes with it
    return MotionReport(tuple(spans), (best[0] * w, stop if best[1] > best[0] else 0), rate_hz, n / rate_hz)
