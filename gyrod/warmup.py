"""The guarded warm-up: which samples are still enough to become the drift model.

Pure sensor-time logic (no I/O, no wall clock), fixed-size state.  The pipeline feeds
every warm-up sample (and, while the model in force is provisional, every filtered one)
to :meth:`WarmupGuard.scan`; the guard answers at the exact sample where a verified still
stretch is ready, whatever the block boundaries.

Segments.  The input is cut into consecutive **segments** of at least ``SEGMENT_S`` (1 s)
of sensor time and at least ``SEGMENT_MIN_SAMPLES`` (8) samples: a segment closes at the
first sample that satisfies both (that sample opens the next segment), so a 1 Hz log gets
8-sample segments and a 100 Hz one 1-second segments.  A closed segment is
**still-consistent** with the current still stretch when, on every axis with at least two
usable samples,

(a) its standard deviation s is at most the sensor profile's plausibility bound
    (:meth:`SensorProfile.noise_bound_rad_s`) and at most ``STD_RATIO_MAX`` (2) x the
    stretch's typical segment standard deviation s_typ (the median of its last
    ``TYPICAL_KEEP`` segments), the ratio widened by two standard errors of a sample
    standard deviation, 1 + 2 / sqrt(2 (n - 1)) (x 1.53 for 8 samples, x 1.14 for 100), and
(b) its mean departs from the stretch's running mean by at most ``MEAN_K`` (6) standard
    errors, 6 s_typ sqrt(1/n + 1/N) (n samples in the segment, N in the stretch), plus
    the profile's bias-instability allowance (:func:`means_consistent`, the same test
    :func:`gyrod.pipeline.is_still` applies to refit windows), and
(c) from the stretch's ``COLOUR_MIN_SEGMENTS``-th (12th) segment on, the **colour test**: over
    the stretch's last ``COLOUR_SEGMENTS`` (16) segments, this one included, the colour index
    (:func:`colour_index`: max / min of AVAR(tau) tau over tau = 0.05, 0.1, 0.2 s, 1 for white
    noise) is at most ``COLOUR_MAX`` (2.5).  A still gyro is white noise there; hover wobble,
    handling and vibration are not.  A stretch the colour test fails is discarded whole, never
    offered (it was not still); not applied below ``COLOUR_MIN_RATE_HZ`` (20 Hz).  Threshold,
    false rejections and detection: docs/stillness.md.

That is ArduPilot's gyro-calibration idea (sub-window means consistent with the window's
own noise) with a plausibility bound from the datasheet.  The **drift test** applies rule (b)
to the mean of the stretch's last ``DRIFT_SEGMENTS`` (8) segments against the stretch's mean
before them: a slow turn no single segment's mean shows (a yaw on ADIS16405 noise, starting
30 s into the warm-up, with the generic profile: 0.2 deg/s always seen, 0.15 in two thirds of
warm-ups, 0.1 never, against 0.28 for one 1 s segment: ``python -m gyrod.lab.guard_check``);
it needs 15 segments in the stretch, so it does not run in
a warm-up shorter than that, and the motion it finds is dated from the start of those 8
segments, which leave the stretch.  A segment whose standard
deviation is below s_typ / ``STD_RATIO_MAX_QUIET`` (3) says the stretch so far was not still
(vibration): the stretch restarts from that segment.  An inconsistent segment is
**motion**: when the stretch collected so far covers ``warmup_min_s`` (and holds
``min_samples`` usable samples per axis) it is offered for identification, else it is
discarded and a new stretch starts after the moving segment.

A stretch is **complete** at the first sample at which it covers ``warmup_s`` of sensor
time and holds at least ``min_samples`` usable samples on every axis: a ~1 Hz log
completes after ~64 samples, not never.

Axes: "every axis" means every axis the input measures (``axes``, as the pipeline has it); the
statistics are kept for those axes only, and an absent axis (NaN throughout) takes no part.

The accelerometer, where the caller has one aligned with the gyro samples (``scan``'s
``accel_m_s2``): a segment whose accelerometer shakes or steps (:func:`accel_moving`) is
motion.  The pipeline does not pass it yet (``SampleBlock`` carries no accelerometer, see
docs/stillness.md).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from gyrod.samples import ALL_AXES, RAD_PER_DEG, check_axes

SEGMENT_S = 1.0
SEGMENT_MIN_SAMPLES = 8
STD_RATIO_MAX = 2.0
STD_RATIO_MAX_QUIET = 3.0
MEAN_K = 6.0
TYPICAL_KEEP = 64
#: segments of the drift test: the mean of the last DRIFT_SEGMENTS against the stretch's before them
DRIFT_SEGMENTS = 8
#: the plausibility bound is this many times the profile's full-band noise
NOISE_BOUND_K = 3.0
#: the bias allowance is this many times the profile's bias instability
BIAS_ALLOWANCE_K = 5.0
#: the colour test (:func:`colour_index`): the shortest averaging time, s; its scales are
#: COLOUR_TAU_S x 2^j, j = 0 .. COLOUR_SCALES - 1 (0.05, 0.1, 0.2 s)
COLOUR_TAU_S = 0.05
COLOUR_SCALES = 3
#: ... over the stretch's last COLOUR_SEGMENTS segments, once it holds COLOUR_MIN_SEGMENTS
COLOUR_SEGMENTS = 16
COLOUR_MIN_SEGMENTS = 12
#: a colour index above this is motion (set on the still ADIS16405 run 1 only: its largest
#: index over the 625 disjoint 16 s windows of its 10,000 s is 2.15; see docs/stillness.md)
COLOUR_MAX = 2.5
#: the colour test needs this sample rate at least (below it the scales exceed a segment and
#: motion aliases into white noise: 2 Hz telemetry rests on the other tests)
COLOUR_MIN_RATE_HZ = 20.0
#: the accelerometer test (where the input carries one, aligned with the gyro samples): a
#: segment whose accelerometer standard deviation exceeds ACCEL_STD_MAX_M_S2 on an axis, or
#: whose mean moved by more than ACCEL_STEP_MAX_M_S2 from the previous segment's, is motion.
#: Still ADIS16405 run 1 (its first hour): 1 s standard deviation at most 0.14 m/s^2, mean
#: step at most 0.036 m/s^2; a handled or flying vehicle shakes its accelerometer by metres
#: per second squared.  0.2 m/s^2 is the accelerometer change ArduPilot's gyro calibration
#: tolerates while it averages.
ACCEL_STD_MAX_M_S2 = 0.5
ACCEL_STEP_MAX_M_S2 = 0.2
#: samples of one segment kept for the colour test (a segment at a higher rate is tested on
#: its first SEGMENT_BUFFER samples)
SEGMENT_BUFFER = 4096


@dataclass(frozen=True, slots=True)
class SensorProfile:
    """Datasheet figures of a gyro, for the warm-up's plausibility bound.

    ``noise_density_dps_rt_hz``  rate noise density, deg/s/sqrt(Hz);
    ``bandwidth_hz``             the sensor's own output bandwidth, Hz;
    ``bias_stability_dps``       in-run bias stability (Allan minimum), deg/s.
    """

    name: str
    noise_density_dps_rt_hz: float
    bandwidth_hz: float
    bias_stability_dps: float

    def noise_bound_rad_s(self, rate_hz: float) -> float:
        """The largest standard deviation a still segment may plausibly have, rad/s:
        ``NOISE_BOUND_K`` x noise density x sqrt(B), B = max(rate / 2, bandwidth): a stream
        sampled below twice the sensor's bandwidth (telemetry) carries its full-band noise
        (aliased), one sampled faster carries up to rate / 2."""
        b = max(rate_hz / 2.0, self.bandwidth_hz)
        return NOISE_BOUND_K * self.noise_density_dps_rt_hz * math.sqrt(b) * RAD_PER_DEG

    @property
    def bias_allowance_rad_s(self) -> float:
        """What bias instability may move a segment mean by within a warm-up, rad/s."""
        return BIAS_ALLOWANCE_K * self.bias_stability_dps * RAD_PER_DEG


#: ``--sensor`` profiles.  Sources:
#: ADXRS300: Analog Devices ADXRS300 datasheet (Rev. B): rate noise density 0.1 deg/s/sqrt(Hz),
#: bandwidth 40 Hz (set by the external capacitors; the datasheet's typical value).  The
#: datasheet gives no in-run bias stability; 0.02 deg/s is an assumption for that generation of
#: MEMS rate gyros (it only widens the mean test by 0.1 deg/s).
#: ADIS16405: Analog Devices ADIS16400/ADIS16405 datasheet (Rev. B): rate noise density
#: 0.05 deg/s/sqrt(Hz), in-run bias stability 0.007 deg/s, bandwidth 330 Hz.
#: generic: permissive figures (6x the ADXRS300's noise, a wide bandwidth): any MEMS gyro fits;
#: the warm-up then rests on the consistency tests alone.
SENSOR_PROFILES: dict[str, SensorProfile] = {
    "adxrs300": SensorProfile("adxrs300", 0.1, 40.0, 0.02),
    "adis16405": SensorProfile("adis16405", 0.05, 330.0, 0.007),
    "generic": SensorProfile("generic", 0.6, 250.0, 0.01),
}
DEFAULT_SENSOR = "generic"


def sensor_profile(name: str) -> SensorProfile:
    """The profile of ``name``; ValueError listing the known ones."""
    try:
        return SENSOR_PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown sensor {name!r}; known: {', '.join(SENSOR_PROFILES)}") from None


def means_consistent(means: npt.ArrayLike, center: float, noise_std: float, n_per_mean: float,
                     allowance_rad_s: float, n_center: float = math.inf) -> npt.NDArray[np.bool_]:
    """True where a sub-window mean (rad/s) of ``n_per_mean`` samples lies within
    ``MEAN_K`` standard errors of ``center`` plus ``allowance_rad_s`` (bias instability).
    The standard error is ``noise_std`` sqrt(1 / n_per_mean + 1 / n_center) (``n_center``:
    samples behind ``center``; inf when the center is exact)."""
    se = noise_std * math.sqrt(1.0 / n_per_mean + (0.0 if math.isinf(n_center) else 1.0 / n_center))
    return np.abs(np.asarray(means, np.float64) - center) <= MEAN_K * se + allowance_rad_s


def colour_block(rate_hz: float) -> int:
    """Samples per block of the colour test's shortest scale: round(COLOUR_TAU_S x rate), at
    least 1."""
    return max(1, int(round(COLOUR_TAU_S * rate_hz)))


def colour_sums(x: npt.NDArray[np.float64], m: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Allan sums of a window ``x`` ((n, k), one column per axis, NaN = unusable) at the colour
    test's scales: for scale j, the means of consecutive blocks of m 2^j samples, and over
    consecutive pairs of them with both means finite, the sum of (difference)^2 / 2 and the
    number of pairs.  Returns (sums, counts), both (COLOUR_SCALES, k).  A block holding a NaN
    has a NaN mean, so a gap breaks the pairs instead of joining unrelated samples."""
    x = np.asarray(x, np.float64)
    k = x.shape[1]
    sums = np.zeros((COLOUR_SCALES, k))
    counts = np.zeros((COLOUR_SCALES, k))
    for j in range(COLOUR_SCALES):
        b = m << j
        nb = x.shape[0] // b
        if nb < 2:
            break
        means = x[: nb * b].reshape(nb, b, k).mean(axis=1)
        d = np.diff(means, axis=0)
        ok = np.isfinite(d)
        sums[j] = 0.5 * np.where(ok, d * d, 0.0).sum(axis=0)
        counts[j] = ok.sum(axis=0)
    return sums, counts


def colour_index(sums: npt.NDArray[np.float64], counts: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """How far a window is from white noise between COLOUR_TAU_S and 4 x COLOUR_TAU_S, per axis.

    From :func:`colour_sums`: the Allan variance at scale j is AVAR_j = sums_j / counts_j, and
    white noise has AVAR_j tau_j the same at every scale (AVAR = N^2 / tau).  The index is
    max_j (AVAR_j 2^j) / min_j (AVAR_j 2^j): about 1 for a still gyro (white rate noise;
    bias instability does not show below a second), large where motion adds power that rises
    (hover wobble, a slow turn starting: red) or falls (vibration, a 2-5 Hz wobble: blue)
    across 0.05-0.2 s.  NaN for an axis where some scale has fewer than 2 pairs."""
    scale = (1 << np.arange(sums.shape[0]))[:, None].astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        v = np.where(counts >= 2, sums / np.maximum(counts, 1.0), np.nan) * scale
        idx = np.max(v, axis=0) / np.min(v, axis=0)
    return np.where(np.isfinite(idx), idx, np.nan)


def window_colour_index(window_rad_s: npt.NDArray[np.float64], rate_hz: float) -> npt.NDArray[np.float64]:
    """:func:`colour_index` of a whole window ((n,) or (n, k), NaN = unusable) sampled at
    ``rate_hz``; NaN per axis where the rate is below COLOUR_MIN_RATE_HZ or the window too
    short."""
    x = np.asarray(window_rad_s, np.float64)
    x2 = x[:, None] if x.ndim == 1 else x
    if rate_hz < COLOUR_MIN_RATE_HZ:
        return np.full(x2.shape[1], np.nan)
    return colour_index(*colour_sums(x2, colour_block(rate_hz)))


def accel_moving(std_m_s2: npt.NDArray[np.float64], mean_m_s2: npt.NDArray[np.float64],
                 prev_mean_m_s2: npt.NDArray[np.float64] | None) -> bool:
    """The accelerometer test of one segment: its per-axis standard deviation (m/s^2) above
    ``ACCEL_STD_MAX_M_S2`` on some axis, or its mean (m/s^2) more than ``ACCEL_STEP_MAX_M_S2``
    from the previous segment's (None: no previous).  NaN entries (no accelerometer sample on
    that axis) take no part."""
    with np.errstate(invalid="ignore"):
        if bool((np.asarray(std_m_s2) > ACCEL_STD_MAX_M_S2).any()):
            return True
        if prev_mean_m_s2 is None:
            return False
        return bool((np.abs(np.asarray(mean_m_s2) - prev_mean_m_s2) > ACCEL_STEP_MAX_M_S2).any())


class Verdict(enum.Enum):
    """Why :meth:`WarmupGuard.scan` stopped."""

    COMPLETE = "complete"  #: the stretch covers warmup_s with enough samples
    MOTION = "motion"  #: motion ended a stretch that covers warmup_min_s (usable, but short)
    GAP = "gap"  #: a long gap in the input ended a stretch that covers warmup_min_s


@dataclass(frozen=True, slots=True)
class Stretch:
    """A verified still stretch: samples with ``t0_us <= t < t1_us`` (``t1_us`` is the
    time of the sample at which it was offered); ``verdict`` why it was offered."""

    t0_us: int
    t1_us: int
    n_usable: tuple[int, int, int]  #: usable samples per axis x, y, z (0 for an absent axis)
    verdict: Verdict

    @property
    def duration_s(self) -> float:
        return (self.t1_us - self.t0_us) / 1e6


class WarmupGuard:
    """Segments, the current still stretch, and what became of earlier ones (see the module
    docstring).  All state is scalars and fixed-size arrays (one entry per axis in ``axes``,
    the axes the input measures, ascending indices 0..2)."""

    def __init__(self, profile: SensorProfile, warmup_s: float, warmup_min_s: float, min_samples: int,
                 axes: tuple[int, ...] = ALL_AXES) -> None:
        if not 0 < warmup_min_s <= warmup_s:
            raise ValueError(f"warmup_min_s must be in (0, warmup_s = {warmup_s:g}] s, got {warmup_min_s:g}")
        self.axes = check_axes(axes)
        self._cols = None if self.axes == ALL_AXES else list(self.axes)  # columns of `clean` to keep
        k = len(self.axes)
        self.profile = profile
        self.warmup_us = int(round(warmup_s * 1e6))
        self.warmup_min_us = int(round(warmup_min_s * 1e6))
        self.min_samples = int(min_samples)
        self.segment_us = int(SEGMENT_S * 1e6)
        # the open segment: start time, samples, per-axis usable count, sum, sum of squares
        self._seg_t0: int | None = None
        self._seg_n = 0
        self._seg_cnt = np.zeros(k)
        self._seg_sum = np.zeros(k)
        self._seg_sq = np.zeros(k)
        self._seg_buf = np.full((SEGMENT_BUFFER, k), np.nan)  # the open segment's samples (colour test)
        self._seg_len = 0
        # the current stretch
        self._st_t0: int | None = None
        self._st_cnt = np.zeros(k)
        self._st_sum = np.zeros(k)
        self._stds = np.full((TYPICAL_KEEP, k), np.nan)
        self._n_segs = 0
        # the stretch's last DRIFT_SEGMENTS - 1 segments (a ring): start time, usable count, sum
        self._win_t0 = np.zeros(DRIFT_SEGMENTS - 1, np.int64)
        self._win_cnt = np.zeros((DRIFT_SEGMENTS - 1, k))
        self._win_sum = np.zeros((DRIFT_SEGMENTS - 1, k))
        # the stretch's last COLOUR_SEGMENTS - 1 segments' Allan sums (a ring; colour test)
        self._col_sum = np.zeros((COLOUR_SEGMENTS - 1, COLOUR_SCALES, k))
        self._col_cnt = np.zeros((COLOUR_SEGMENTS - 1, COLOUR_SCALES, k))
        self._colour_failed = False  # the colour test called the current stretch moving
        # the open segment's accelerometer (count, sum, sum of squares per axis) and the last
        # closed segment's mean (NaN: none)
        self._acc_cnt = np.zeros(3)
        self._acc_sum = np.zeros(3)
        self._acc_sq = np.zeros(3)
        self._acc_prev = np.full(3, np.nan)
        # history (for the "cannot complete" message and the diagnostics)
        self.motion_events = 0  #: segments judged moving (each ended or discarded a stretch)
        self.stretches_discarded = 0  #: stretches shorter than warmup_min_s ended by motion
        self.colour_events = 0  #: motion events from the colour test (a stretch that was not white noise)
        self.accel_events = 0  #: motion events from the accelerometer test
        self.longest_s = 0.0  #: longest verified still stretch so far, s
        self.longest_samples = 0  #: samples of that stretch (the fewest of its axes)
        self._longest_prev = (0.0, 0)  # the same over the stretches before the current one
        self.first_t_us: int | None = None
        self.last_t_us: int | None = None
        self.last_motion_t_us: int | None = None
        self.first_motion_t_us: int | None = None

    # -- state ------------------------------------------------------------------------------
    def stretch_s(self) -> float:
        """Length of the current verified stretch, s (up to the open segment's start)."""
        if self._st_t0 is None or self._seg_t0 is None:
            return 0.0
        return max(self._seg_t0 - self._st_t0, 0) / 1e6

    def reset(self) -> None:
        """Forget the open segment and the current stretch (a gap, a clock restart, a new
        warm-up); the history counters stay."""
        self._seg_t0 = None
        self._seg_n = 0
        self._seg_cnt[:] = self._seg_sum[:] = self._seg_sq[:] = 0.0
        self._seg_len = 0
        self._acc_cnt[:] = self._acc_sum[:] = self._acc_sq[:] = 0.0
        self._acc_prev[:] = np.nan
        self._drop_stretch()

    def _drop_stretch(self) -> None:
        self._longest_prev = (self.longest_s, self.longest_samples)
        self._st_t0 = None
        self._st_cnt[:] = self._st_sum[:] = 0.0
        self._stds[:] = np.nan
        self._n_segs = 0
        self._win_cnt[:] = self._win_sum[:] = 0.0
        self._col_sum[:] = self._col_cnt[:] = 0.0
        self._colour_failed = False

    # -- segments ---------------------------------------------------------------------------
    def _add(self, clean: npt.NDArray[np.float64], accel: npt.NDArray[np.float64] | None = None) -> None:
        if accel is not None:
            ok_a = np.isfinite(accel)
            xa = np.where(ok_a, accel, 0.0)
            self._acc_cnt += ok_a.sum(axis=0)
            self._acc_sum += xa.sum(axis=0)
            self._acc_sq += (xa * xa).sum(axis=0)
        if self._cols is not None:
            clean = clean[:, self._cols]
        ok = np.isfinite(clean)
        x = np.where(ok, clean, 0.0)
        self._seg_n += clean.shape[0]
        self._seg_cnt += ok.sum(axis=0)
        self._seg_sum += x.sum(axis=0)
        self._seg_sq += (x * x).sum(axis=0)
        take = min(clean.shape[0], SEGMENT_BUFFER - self._seg_len)
        if take > 0:
            self._seg_buf[self._seg_len : self._seg_len + take] = clean[:take]
            self._seg_len += take

    def _typical(self) -> npt.NDArray[np.float64]:
        k = min(self._n_segs, TYPICAL_KEEP)
        return np.asarray(np.nanmedian(self._stds[:k], axis=0)) if k else np.full(len(self.axes), np.nan)

    def _close_segment(self, t_close_us: int) -> bool:
        """Judge the open segment against the stretch; True when it was moving.  The rate
        for the plausibility bound is the segment's own (samples / duration), so the
        verdict does not depend on how the input was split into blocks."""
        seg_t0 = self._seg_t0
        assert seg_t0 is not None
        rate_hz = self._seg_n / max((t_close_us - seg_t0) / 1e6, 1e-6)
        cnt, s, sq = self._seg_cnt.copy(), self._seg_sum.copy(), self._seg_sq.copy()
        self._seg_t0, self._seg_n = t_close_us, 0
        self._seg_cnt[:] = self._seg_sum[:] = self._seg_sq[:] = 0.0
        k = len(self.axes)
        if rate_hz >= COLOUR_MIN_RATE_HZ:
            c_sum, c_cnt = colour_sums(self._seg_buf[: self._seg_len], colour_block(rate_hz))
        else:
            c_sum, c_cnt = np.zeros((COLOUR_SCALES, k)), np.zeros((COLOUR_SCALES, k))
        self._seg_len = 0
        a_has = self._acc_cnt >= 2
        a_mean = np.where(a_has, self._acc_sum / np.maximum(self._acc_cnt, 1), np.nan)
        a_var = np.where(a_has, (self._acc_sq - self._acc_cnt * a_mean * a_mean) / np.maximum(self._acc_cnt - 1, 1),
                         np.nan)
        a_prev = self._acc_prev.copy()
        self._acc_prev = a_mean
        self._acc_cnt[:] = self._acc_sum[:] = self._acc_sq[:] = 0.0
        shaken = bool(a_has.any()) and accel_moving(np.sqrt(np.maximum(a_var, 0.0)), a_mean,
                                                    a_prev if np.isfinite(a_prev).any() else None)
        has = cnt >= 2
        mean = np.where(has, s / np.maximum(cnt, 1), np.nan)
        var = np.where(has, (sq - cnt * mean * mean) / np.maximum(cnt - 1, 1), np.nan)
        std = np.sqrt(np.maximum(var, 0.0))
        bound = self.profile.noise_bound_rad_s(rate_hz)
        moving = bool((has & (std > bound)).any())
        if shaken and not moving:
            moving = True
            self.accel_events += 1
        quiet = False
        if not moving and self._st_t0 is not None and self._n_segs:
            typ = self._typical()
            center = self._st_sum / np.maximum(self._st_cnt, 1)
            for a in range(len(self.axes)):
                if not has[a] or not np.isfinite(typ[a]) or self._st_cnt[a] < 2:
                    continue
                # the ratio limits widen by two standard errors of a sample standard
                # deviation of n samples (sigma / sqrt(2 (n - 1))): 8-sample segments scatter
                spread = 2.0 / math.sqrt(2.0 * (cnt[a] - 1.0))
                if std[a] > STD_RATIO_MAX * (1.0 + spread) * typ[a]:
                    moving = True
                elif std[a] * STD_RATIO_MAX_QUIET < typ[a] * max(1.0 - spread, 0.0):
                    quiet = True
                elif not means_consistent(mean[a], float(center[a]), float(typ[a]), float(cnt[a]),
                                          self.profile.bias_allowance_rad_s, float(self._st_cnt[a])):
                    moving = True
        drift_t0 = None
        if not moving and not quiet and self._st_t0 is not None:
            drift_t0 = self._drift(has, cnt, s)
            moving = drift_t0 is not None
        if not moving and not quiet and self._st_t0 is not None and self._n_segs + 1 >= COLOUR_MIN_SEGMENTS:
            idx = colour_index(self._col_sum.sum(axis=0) + c_sum, self._col_cnt.sum(axis=0) + c_cnt)
            if bool((has & (idx > COLOUR_MAX)).any()):  # NaN (not enough pairs) compares False
                moving = True
                self._colour_failed = True
                self.colour_events += 1
        if moving:
            self.motion_events += 1
            if drift_t0 is not None:  # the motion began with the drift window: take it out of the stretch
                seg_t0 = drift_t0
                self._st_cnt -= self._win_cnt.sum(axis=0)
                self._st_sum -= self._win_sum.sum(axis=0)
                assert self._st_t0 is not None
                kept_s = max(drift_t0 - self._st_t0, 0) / 1e6
                if self.longest_s > self._longest_prev[0]:  # it was the longest: without the window now
                    self.longest_s, self.longest_samples = max((kept_s, int(self._st_cnt.min())), self._longest_prev)
            self.last_motion_t_us = seg_t0
            if self.first_motion_t_us is None:
                self.first_motion_t_us = seg_t0
            return True
        if quiet or self._st_t0 is None:  # a (new) stretch starts with this segment
            self._drop_stretch()
            self._st_t0 = seg_t0
        self._st_cnt += cnt
        self._st_sum += np.where(has, s, 0.0)
        self._stds[self._n_segs % TYPICAL_KEEP] = np.where(has, std, np.nan)
        w = self._n_segs % (DRIFT_SEGMENTS - 1)
        self._win_t0[w] = seg_t0
        self._win_cnt[w] = cnt
        self._win_sum[w] = np.where(has, s, 0.0)
        c = self._n_segs % (COLOUR_SEGMENTS - 1)
        self._col_sum[c] = c_sum
        self._col_cnt[c] = c_cnt
        self._n_segs += 1
        length_s = (t_close_us - self._st_t0) / 1e6
        if length_s >= self._longest_prev[0]:
            self.longest_s = length_s
            self.longest_samples = int(self._st_cnt.min())
        return False

    def _drift(self, has: npt.NDArray[np.bool_], cnt: npt.NDArray[np.float64],
               s: npt.NDArray[np.float64]) -> int | None:
        """The drift test: the mean of the stretch's last ``DRIFT_SEGMENTS`` segments (this
        one included) against the stretch's mean before them, by the same rule as one
        segment's (:func:`means_consistent`).  It sees a slow turn that no single segment's
        mean shows (what it sees: the module docstring).  Returns the start time of the
        window when it moved, else None; needs as many segments before the window as in it."""
        if self._n_segs < 2 * DRIFT_SEGMENTS - 1:
            return None
        typ = self._typical()
        w_cnt = self._win_cnt.sum(axis=0) + np.where(has, cnt, 0.0)
        w_sum = self._win_sum.sum(axis=0) + np.where(has, s, 0.0)
        b_cnt = self._st_cnt - self._win_cnt.sum(axis=0)
        b_sum = self._st_sum - self._win_sum.sum(axis=0)
        for a in range(len(self.axes)):
            if not has[a] or not np.isfinite(typ[a]) or w_cnt[a] < 2 or b_cnt[a] < 2:
                continue
            if not means_consistent(w_sum[a] / w_cnt[a], float(b_sum[a] / b_cnt[a]), float(typ[a]),
                                    float(w_cnt[a]), self.profile.bias_allowance_rad_s, float(b_cnt[a])):
                return int(self._win_t0[self._n_segs % (DRIFT_SEGMENTS - 1)])  # the oldest in the ring
        return None

    def _stretch(self, t1_us: int, verdict: Verdict) -> Stretch:
        assert self._st_t0 is not None
        n = [0, 0, 0]
        for a, c in zip(self.axes, self._st_cnt.tolist(), strict=True):
            n[a] = int(c)
        return Stretch(self._st_t0, t1_us, (n[0], n[1], n[2]), verdict)

    def _enough(self) -> bool:
        return bool((self._st_cnt >= self.min_samples).all())

    def interrupt(self) -> Stretch | None:
        """A long gap in the input (warm-up): the open segment is dropped; the verified
        stretch is returned when it covers ``warmup_min_s`` with enough samples, else
        discarded.  The guard starts over at the next sample."""
        result = None
        if self._st_t0 is not None and self._seg_t0 is not None:
            if self._seg_t0 - self._st_t0 >= self.warmup_min_us and self._enough():
                result = self._stretch(self._seg_t0, Verdict.GAP)
            else:
                self.stretches_discarded += 1
        self.reset()
        return result

    # -- main entry -------------------------------------------------------------------------
    def scan(self, t_us: npt.NDArray[np.int64], clean: npt.NDArray[np.float64],
             allow_short: bool = True, accel_m_s2: npt.NDArray[np.float64] | None = None
             ) -> tuple[int, Stretch] | None:
        """Feed consecutive samples (``clean``: (n, 3) rad/s, NaN = unusable; only the columns
        of ``axes`` are read) until a stretch
        is ready.  Returns ``(j, stretch)``: the stretch is ready at sample j of this call
        (samples 0..j-1 consumed; sample j, the first after the stretch, is not), or None
        when every sample was consumed.  ``allow_short``: offer a stretch of
        ``warmup_min_s`` that motion ends (warm-up); False while a model is in force (only
        complete stretches matter then).  ``accel_m_s2``: the accelerometer (n, 3) m/s^2 at
        the same samples (NaN = none), where the input carries one; each segment then also
        passes :func:`accel_moving` (a flying or handled vehicle shakes its accelerometer).
        After a returned stretch the guard starts a new one at sample j."""
        n = t_us.shape[0]
        if n == 0:
            return None
        if self.first_t_us is None:
            self.first_t_us = int(t_us[0])
        pos = 0
        if self._seg_t0 is None:
            self._seg_t0 = int(t_us[0])
        while pos < n:
            j = int(np.searchsorted(t_us, self._seg_t0 + self.segment_us, side="left"))
            j = max(j, pos + SEGMENT_MIN_SAMPLES - self._seg_n, pos)
            if j >= n:
                self._add(clean[pos:], None if accel_m_s2 is None else accel_m_s2[pos:])
                break
            self._add(clean[pos:j], None if accel_m_s2 is None else accel_m_s2[pos:j])
            t_j = int(t_us[j])
            st_t0 = self._st_t0
            if self._close_segment(t_j):
                if st_t0 is not None:
                    seg_start = self.last_motion_t_us if self.last_motion_t_us is not None else t_j
                    long_enough = seg_start - st_t0 >= self.warmup_min_us
                    if allow_short and long_enough and self._enough() and not self._colour_failed:
                        result = self._stretch(seg_start, Verdict.MOTION)
                        self._drop_stretch()
                        self.last_t_us = int(t_us[j - 1])
                        return j, result
                    self.stretches_discarded += 1
                self._drop_stretch()
            elif self._st_t0 is not None and t_j - self._st_t0 >= self.warmup_us and self._enough():
                result = self._stretch(t_j, Verdict.COMPLETE)
                self._drop_stretch()
                self.last_t_us = int(t_us[j - 1])
                return j, result
            pos = j
        self.last_t_us = int(t_us[-1])
        return None
