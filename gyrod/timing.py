"""Sample timing: the rate of a time column, whether its times are the sensor's or the host's,
and the one gap rule every path applies.

Two kinds of time column reach gyrod (:class:`TimingKind`):

* **device** timestamps (a sensor's or flight controller's clock, a sample index / rate, a
  sampler board's sequence): nearly every interval is a whole number of sample periods.  The
  period is the median interval, and a time step over 1.5 periods is a gap with
  ``rint(step / period) - 1`` samples missing (:func:`interval_gaps`; the compiled steady state,
  :mod:`gyrod.hotpath.active_kernel`, refuses any block with such a step, so both paths agree).
* **arrival** timestamps (a logger that stamps each sample when the host reads it): the samples
  come in bursts (1-2 ms apart) between pauses (13-300 ms), so the median interval is the
  burst spacing, not the period, and almost every pause looks like a gap.  Such input is
  timed *by count*: the samples are taken as consecutive on a nominal clock, and only a count
  that falls persistently behind that clock is a gap (:func:`arrival_gaps`).

Classification (:func:`estimate_timing`): the input is device-timed when intervals that lie
within ``NEAR_MULTIPLE`` periods of a whole number of median intervals cover at least
``DEVICE_FRACTION`` of its time span (bursts 1.5 ms apart are most of the intervals of a
host-stamped log but a small part of its time) and fewer than half of its steps over 1.5
periods are made up by the next interval (a 760 ms step then a 240 ms one at 2 Hz: a late
sample, not a lost one), or when it has fewer than ``MIN_CLASSIFY_INTERVALS`` intervals;
otherwise it is arrival-timed (host arrival times, or a telemetry stream's send times).

For arrival timing the period is the slope of the arrival times' lower envelope: the line
``t_k >= a + P k`` below every sample that is closest to them on average (the edge of the
lower convex hull of (k, t_k) over the middle sample index, the solution of that linear
programme).  A sample can arrive late but never before it was measured, so the lower
envelope is the sensor's own clock as seen by the host (plus the smallest delay); a mean
rate (n - 1) / span is off by the first and last samples' delays (0.3 % over the 64 s still
MPU6050 log).

The count clock (:class:`ClockState`, :func:`arrival_gaps`), per sample at arrival time a:

1. the clock's slot advances one period: ``slot += P``; a sample that arrives before its slot
   pulls the clock back to it (``slot = a``: the clock follows the lower envelope);
2. the sample's lag is ``a - slot`` (>= 0); the clock keeps the smallest lag of the current
   window (the *floor*);
3. a window closes at the first sample at least ``hold_us`` after the window's first sample,
   or at once after an interval longer than ``hold_us`` (a pause no input of this timing has
   shown; the floor is then that sample's lag): a floor over half a period is *behind*.  The
   second window in a row that is behind is a gap: ``rint(floor / P)`` samples are missing
   before the sample that closes it, and the clock advances by that many periods.  A window
   behind once is left as it is (one window whose host delays all happened to be long is
   not a loss); a floor of up to half a period moves the clock up by the floor (a period
   estimate a little short, or a host delay that grew: neither is a lost sample).

``hold_us`` is ``HOLD_INTERVALS`` times the longest interval of the window the timing was
estimated on, at least ``HOLD_MIN_US``: every window then holds a sample that arrived with
the smallest delay, unless samples were really lost.  A gap is thus reported two to three
windows after it happened, at the sample that closes the confirming window; a loss is told from a late
burst only once the count stays behind, and a loss of less than half a period's worth of
lag cannot be told from arrival jitter at all.

Units: times in integer microseconds (``t_us``), periods in microseconds, rates in Hz.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

#: an interval within this many periods of a whole number of median intervals is device-like
NEAR_MULTIPLE = 0.25
#: the share of the time span in device-like intervals that makes an input device-timed
DEVICE_FRACTION = 0.9
#: fewer intervals than this are taken as device-timed (too few to tell)
MIN_CLASSIFY_INTERVALS = 16
#: shortest window of the count clock's gap rule, us
HOLD_MIN_US = 2_000_000
#: the window is this many times the longest interval seen when the timing was estimated
HOLD_INTERVALS = 4


class TimingKind(enum.Enum):
    """Where a time column's times come from (see the module docstring)."""

    DEVICE = "device"  # the sensor's clock: intervals are whole periods
    ARRIVAL = "arrival"  # the host's arrival time: bursty, timed by count


@dataclass(frozen=True, slots=True)
class Timing:
    """What a time column says about its samples' timing.

    ``rate_hz``        the sample rate: 1e6 / median interval (device), or the lower
                       envelope's slope (arrival).
    ``period_us``      the nominal sample period, us (``int`` of the median interval for
                       device timing, as gyrod has always used; rounded for arrival).
    ``kind``           :class:`TimingKind`.
    ``span_s``         last time - first time, s.
    ``samples``        samples the estimate saw.
    ``jitter_p99_us``  99th percentile of the timing's jitter, us: an interval's distance from
                       a whole number of periods (device), a sample's lag above the lower
                       envelope (arrival).
    ``hold_us``        the count clock's window (:func:`arrival_gaps`), us.
    """

    rate_hz: float
    period_us: int
    kind: TimingKind
    span_s: float
    samples: int
    jitter_p99_us: float
    hold_us: int

    def describe(self) -> str:
        """One line for a summary, e.g. ``99.99 Hz from counts over 63.6 s; arrival jitter
        p99 67.8 ms: host/telemetry timestamps, timed by count``."""
        if self.kind is TimingKind.ARRIVAL:
            return (f"{self.rate_hz:.4g} Hz from counts over {self.span_s:.1f} s; arrival jitter p99 "
                    f"{self.jitter_p99_us / 1e3:.3g} ms: host/telemetry timestamps, timed by count")
        return (f"{self.rate_hz:.4g} Hz from the median interval over {self.span_s:.1f} s; interval jitter p99 "
                f"{self.jitter_p99_us / 1e3:.3g} ms: device timestamps")


def _lower_envelope_period_us(t_us: npt.NDArray[np.int64]) -> tuple[float, float]:
    """(slope P in us per sample, intercept a in us relative to t_us[0]) of the lower
    envelope ``t_k >= t_0 + a + P k`` that is closest to the samples on average: the lower
    convex hull's edge over the middle sample index (module docstring)."""
    y = (t_us - t_us[0]).tolist()
    n = len(y)
    hull: list[int] = []
    for i in range(n):
        yi = y[i]
        while len(hull) >= 2:
            i0, i1 = hull[-2], hull[-1]
            if (y[i1] - y[i0]) * (i - i0) >= (yi - y[i0]) * (i1 - i0):  # i1 not below the chord i0-i
                hull.pop()
            else:
                break
        hull.append(i)
    mid2 = n - 1  # twice the middle index (n - 1) / 2, in integers
    for i0, i1 in zip(hull[:-1], hull[1:], strict=True):
        if 2 * i0 <= mid2 <= 2 * i1:
            p = (y[i1] - y[i0]) / (i1 - i0)
            return p, y[i0] - p * i0
    p = (y[-1] - y[0]) / (n - 1)  # not reached for n >= 2
    return p, 0.0


def _made_up_steps(dt: npt.NDArray[np.int64], period: float) -> bool:
    """True when at least half the steps over 1.5 periods are made up by the next interval
    (the two together span two periods: a late sample, not a lost one): the times are when
    the samples were sent or stamped, not when they were measured (telemetry's ~2 Hz
    RAW_IMU: 760 ms then 240 ms)."""
    late = dt * 2 > 3 * period
    n_late = int(np.count_nonzero(late))
    if not n_late:
        return False
    made_up = late[:-1] & (np.rint((dt[:-1] + dt[1:]) / period) == 2)
    return 2 * int(np.count_nonzero(made_up)) >= n_late


def estimate_timing(t_us: npt.NDArray[np.int64]) -> Timing:
    """The timing of a time column (us, increasing; intervals that do not advance are left
    out).  ValueError with fewer than two samples or a time that never advances."""
    t = np.asarray(t_us, np.int64)
    if t.shape[0] < 2:
        raise ValueError("need at least two samples to measure a sample rate")
    dt_all = np.diff(t)
    dt = dt_all[dt_all > 0]
    if dt.size == 0:
        raise ValueError("time column never advances")
    med = float(np.median(dt))
    ratio = dt / med
    off = np.abs(ratio - np.rint(ratio))
    span_s = float(t[-1] - t[0]) / 1e6
    hold_us = max(HOLD_MIN_US, HOLD_INTERVALS * int(dt.max()))
    near_share = float(dt[off <= NEAR_MULTIPLE].sum()) / float(dt.sum())  # of the time, not of the intervals
    device = dt.size < MIN_CLASSIFY_INTERVALS or (near_share >= DEVICE_FRACTION and not _made_up_steps(dt, med))
    if device:
        return Timing(1e6 / med, int(med), TimingKind.DEVICE, span_s, int(t.shape[0]),
                      float(np.percentile(off * med, 99)), hold_us)
    inc = t[np.concatenate([[True], dt_all > 0])]  # the first sample of each time
    p_us, a_us = _lower_envelope_period_us(inc)
    if not p_us > 0:  # a degenerate envelope (cannot happen with increasing times): the mean rate
        p_us, a_us = (float(inc[-1] - inc[0]) / (inc.shape[0] - 1)), 0.0
    lag = (inc - inc[0]) - (a_us + p_us * np.arange(inc.shape[0]))
    return Timing(1e6 / p_us, int(round(p_us)), TimingKind.ARRIVAL, span_s, int(t.shape[0]),
                  float(np.percentile(lag, 99)), hold_us)


def rate_hz(t_us: npt.NDArray[np.int64]) -> float:
    """The sample rate of a time column, Hz (:func:`estimate_timing`)."""
    return estimate_timing(t_us).rate_hz


def interval_gaps(t_us: npt.NDArray[np.int64], last_t_us: int, period_us: int) -> npt.NDArray[np.int64] | None:
    """The device-timing gap rule: samples missing before each sample (0 = none), from the
    time steps (the first from ``last_t_us``): a step over 1.5 periods misses
    ``rint(step / period) - 1`` samples.  None when nothing is missing (the common case)."""
    n = t_us.shape[0]
    if n <= 8:  # a few samples (one wake-up at 1 kHz): plain Python beats numpy here
        prev, limit2 = last_t_us, 3 * period_us
        for t in t_us.tolist():
            if 2 * (t - prev) > limit2:
                break
            prev = t
        else:
            return None
    dt = np.empty(n, np.int64)
    dt[0] = t_us[0] - last_t_us
    dt[1:] = t_us[1:] - t_us[:-1]
    late = np.flatnonzero(dt * 2 > 3 * period_us)
    if not late.size:
        return None
    missing = np.zeros(dt.shape[0], np.int64)
    missing[late] = np.rint(dt[late] / period_us).astype(np.int64) - 1
    return missing


@dataclass(frozen=True, slots=True)
class ClockState:
    """The count clock between blocks (:func:`arrival_gaps`): times in us.

    ``slot_us``          the clock's slot of the last sample counted.
    ``last_us``          the arrival time of the last sample.
    ``window_start_us``  the arrival time of the current window's first sample.
    ``floor_us``         the smallest lag (arrival - slot) in the current window.
    ``behind``           the last window closed over half a period behind (not yet confirmed).
    """

    slot_us: float
    last_us: int
    window_start_us: int
    floor_us: float
    behind: bool = False

    @staticmethod
    def anchor(t_us: int) -> ClockState:
        """A clock whose slot is the sample at ``t_us`` (a first sample, a re-anchor)."""
        return ClockState(float(t_us), int(t_us), int(t_us), 0.0)


def arrival_gaps(t_us: npt.NDArray[np.int64], clock: ClockState, period_us: float,
                 hold_us: int) -> tuple[npt.NDArray[np.int64] | None, ClockState]:
    """The arrival-timing gap rule (the count clock of the module docstring) over samples
    after ``clock``'s: (samples missing before each sample, None when none; the clock after
    the last sample).  Pure: ``clock`` is not changed."""
    p = float(period_us)
    half = 0.5 * p
    slot, last, ws, floor, behind = clock.slot_us, clock.last_us, clock.window_start_us, clock.floor_us, clock.behind
    gaps: list[tuple[int, int]] = []
    for i, a in enumerate(t_us.tolist()):
        slot += p
        if a < slot:
            slot = float(a)
        lag = a - slot
        if a - last > hold_us or a - ws >= hold_us:
            f = lag if a - last > hold_us else min(floor, lag)
            if f > half and behind:  # the second window in a row behind: samples were lost
                m = int(np.rint(f / p))
                gaps.append((i, m))
                slot += m * p
                behind = False
            elif f > half:  # behind: confirmed, or not, by the next window
                behind = True
            else:
                behind = False
                if f > 0.0:
                    slot += f
            ws = a
            floor = a - slot
        elif lag < floor:
            floor = lag
        last = a
    out = ClockState(slot, last, ws, floor, behind)
    if not gaps:
        return None, out
    missing = np.zeros(t_us.shape[0], np.int64)
    for i, m in gaps:
        missing[i] = m
    return missing, out


def within_rate(measured_hz: float, saved_hz: float, tolerance: float) -> bool:
    """True when ``measured_hz`` is within ``tolerance`` (a fraction) of ``saved_hz``."""
    return math.isfinite(measured_hz) and abs(measured_hz / saved_hz - 1.0) <= tolerance
