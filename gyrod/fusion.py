"""Fusion of several IMUs' compensated rates into one rate, with fault votes.

Pure sensor-time logic above the per-sensor :class:`gyrod.pipeline.Pipeline`: each IMU
instance has its own pipeline (warm-up, model, bias, noise level, exactly as one sensor alone);
this module takes their :class:`~gyrod.pipeline.OutputBlock` s and makes one rate per axis.
No I/O, no wall clock; the state is explicit (:class:`FusionState`), the settings a record
(:class:`FusionSettings`), diagnostics a record the sinks read (:class:`FusedBlock`).

Alignment (``docs/fusion.md``).  The instances arrive at different moments and may run at
different rates, on one clock (the autopilot's: RAW_IMU ``time_usec``, SCALED_IMU2/3
``time_boot_ms``).  The output timeline is the timeline instance's (the lowest-index instance
that has a model and is not silent): each of its samples at ``t`` is output once every other
live instance has a sample at or after ``t``; another instance's rate is linearly interpolated
between its two samples around ``t`` (when they are at most ``max_interp_s`` apart; otherwise
it has no value there), its flags, stuck count and diagnostics taken from the nearer one.

Weights (inverse variance, per axis ``a``)::

    w_i = 1 / sigma_i,a^2,    omega_a = sum_i w_i y_i,a / sum_i w_i,    sigma_f,a = (sum_i w_i)^(-1/2)   (F1)

``sigma_i,a`` is sensor i's identified noise (the standard deviation of its still window,
rad/s: the ``R`` of eq. 1 of ``docs/rate-preserving-filter.md``), set by :meth:`Fusion.set_noise`.
For N sensors of equal noise sigma_f = sigma / sqrt(N).  Where the instances' ranges differ
(``FusionSettings.range_rad_s``) a reading at or beyond its sensor's range is railed: that
sensor has no weight on that sample.

Votes (:class:`Vote`, :func:`vote_step`).  A sensor is out of the fusion while any of:

* ``NO_MODEL``: its pipeline has no model yet (warm-up);
* ``SILENT``: its newest sample is over ``silent_s`` older than the newest of any sensor;
* ``NOT_FINITE`` / ``RAILED``: its sample is NaN / saturated (flagged, or at its range);
* ``STUCK``: its raw reading has been the same on every axis for ``stuck_samples`` samples;
* ``DISAGREE``: the EWMA (time constant ``tau_s``) of its residual from the median of the
  members exceeds (per axis)::

      thr_i,a = k * sqrt(sigma_i,a^2 + sigma_f,a^2) * sqrt(alpha / (2 - alpha)) + floor + rel_tol |median_a|   (F2)

  (alpha = T / tau_s); with three or more members the sensor with the largest exceedance goes
  out, one per sample.  With two members a disagreement cannot say which is wrong: a notice
  says so and the one whose own model holds worse goes out (``AMBIGUOUS``): its score is
  ``|log(ratio)|``, ``ratio`` the EWMA (gain :data:`SCORE_GAIN` per sample) of its squared
  first differences over ``2 sigma^2``, averaged over the axes (1 for white noise of the
  identified level; towards 0 for a stuck sensor, above 1 for a noisier or jumping one).

With three or more members a sample whose residual exceeds ``gate_k`` times the residual's
noise (plus the same floor and relative tolerance) has no weight on that sample (``gated``
counter): a railed or jumping sensor costs nothing before its vote.  A sensor comes back in
once none of its conditions has held for ``rejoin_s`` and its residual EWMA is under half the
threshold.  Every vote and return is a :class:`~gyrod.pipeline.Notice` and a counter.

No jump at a vote: when the members change, the output keeps its value (the difference of
the old and new members' means goes into an offset, per axis) and the offset is removed at
``max(sigma_f, |offset| (1 - exp(-T / blend_tau_s)))`` per sample: an offset within 25
sigma_f never moves the output by more than sigma_f per sample (at 100 Hz), a larger one
(a fault that had already reached the output) decays with ``blend_tau_s``.
Per-sample exclusions (NaN, railed, gated) are no vote and carry no offset: the excluded
sample is the faulty one.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.pipeline import ModelSource, Notice, OutputBlock, Pipeline, PipelineSettings, Severity
from gyrod.samples import ALL_AXES, DEG_PER_RAD, SATURATED_ANY, SampleBlock, SampleFlag, check_axes

FloatArray = npt.NDArray[np.float64]
_NOT_FINITE = np.uint32(SampleFlag.NOT_FINITE)
_SATURATED = np.uint32(SATURATED_ANY)
_STILL_ALL = tuple(np.uint32(SampleFlag.still(a)) for a in range(3))
_KEEP_ANY = np.uint32(SampleFlag.VIBRATION | SampleFlag.SAVED_MODEL | SampleFlag.GAP_BEFORE)
#: per-sample gain of the model-fit score's EWMA (a memory of about 100 samples)
SCORE_GAIN = 0.01
#: most instances one fusion takes (a bit each in ``FusedBlock.members``)
MAX_SENSORS = 16


class Vote(enum.IntFlag):
    """Why a sensor is out of the fusion (bits; ``NONE``: it is a member)."""

    NONE = 0
    NO_MODEL = 1 << 0
    SILENT = 1 << 1
    NOT_FINITE = 1 << 2
    RAILED = 1 << 3
    STUCK = 1 << 4
    DISAGREE = 1 << 5
    AMBIGUOUS = 1 << 6  #: two members disagreed; this one's own model held worse


#: conditions read from the sample itself (re-tested every sample)
_INSTANT = Vote.NOT_FINITE | Vote.RAILED | Vote.STUCK


@dataclass(frozen=True, slots=True)
class FusionSettings:
    """``n_sensors`` instances; ``range_rad_s`` each one's full scale (None: unknown, railing
    only from the SATURATED flags); times in seconds of sensor time; ``floor_dps`` the
    residual allowance for bias estimates that differ between sensors, deg/s."""

    n_sensors: int
    range_rad_s: tuple[float | None, ...] | None = None
    silent_s: float = 0.5
    max_interp_s: float = 0.1
    stuck_samples: int = 10
    tau_s: float = 0.25
    k: float = 5.0
    gate_k: float = 8.0
    floor_dps: float = 0.3
    rel_tol: float = 0.05
    rejoin_s: float = 1.0
    blend_tau_s: float = 0.25

    def __post_init__(self) -> None:
        if not 1 <= self.n_sensors <= MAX_SENSORS:
            raise ValueError(f"fusion takes 1..{MAX_SENSORS} sensors, got {self.n_sensors}")
        if self.range_rad_s is not None and len(self.range_rad_s) != self.n_sensors:
            raise ValueError("range_rad_s needs one entry per sensor")


@dataclass(slots=True)
class FusionCounters:
    """Events (votes, returns) and samples of the fusion."""

    samples_out: int = 0
    votes_out: int = 0  # events: a member voted out (any reason)
    votes_in: int = 0  # events: a sensor back in (or in for the first time)
    out_silent: int = 0
    out_not_finite: int = 0
    out_railed: int = 0
    out_stuck: int = 0
    out_disagree: int = 0
    ambiguous: int = 0  # events: two members disagreed (cannot tell which is wrong)
    gated: int = 0  # sensor-samples without weight for an outlying value (three or more members)
    excluded: int = 0  # sensor-samples of a member without weight (NaN, railed, no value there)
    no_sensor: int = 0  # output samples with no usable sensor (NaN output)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_OUT_COUNTER = {Vote.SILENT: "out_silent", Vote.NOT_FINITE: "out_not_finite", Vote.RAILED: "out_railed",
                Vote.STUCK: "out_stuck", Vote.DISAGREE: "out_disagree"}


@dataclass(slots=True)
class SensorState:
    """One sensor's vote state (rates rad/s, times us)."""

    out: Vote = Vote.NO_MODEL
    ok_since_us: int | None = None  # first sample of the current run without any condition
    ewma_rad_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    sigma_rad_s: FloatArray = field(default_factory=lambda: np.full(3, np.nan))


@dataclass(slots=True)
class FusionState:
    """The whole vote and blend state (see :func:`vote_step`)."""

    sensors: list[SensorState]
    offset_rad_s: FloatArray = field(default_factory=lambda: np.zeros(3))
    members: int = 0  # bit i: sensor i is a member
    last_t_us: int | None = None


@dataclass(frozen=True, slots=True)
class Aligned:
    """Every sensor's sample at each output time (m samples, N sensors): ``rate_rad_s`` /
    ``raw_rad_s`` (m, N, 3) NaN where the sensor has no value there, ``bias_rad_s`` (m, N, 3),
    ``flags`` (m, N), ``stuck`` (m, N) how many samples its raw reading has not changed,
    ``score`` (m, N) the model-fit ratio (see the module docstring), ``temp_c`` (m, N),
    ``live`` (m, N) the sensor has a model and is not silent."""

    t_us: npt.NDArray[np.int64]
    rate_rad_s: FloatArray
    raw_rad_s: FloatArray
    bias_rad_s: FloatArray
    flags: npt.NDArray[np.uint32]
    stuck: npt.NDArray[np.int64]
    score: FloatArray
    temp_c: FloatArray
    silent: npt.NDArray[np.bool_]
    model: npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class FusedBlock:
    """The fused output (m samples) and its per-sensor diagnostics (N sensors).

    ``rate_rad_s`` / ``raw_rad_s`` (m, 3) the fused compensated and input rates (F1);
    ``sigma_rad_s`` (m, 3) sigma_f; ``sensor_rate_rad_s`` (m, N, 3) each sensor's aligned
    compensated rate; ``weights`` (m, N, 3) its weight (0 where it had none, summing to 1);
    ``votes`` (m, N) its :class:`Vote` bits; ``members`` (m,) bit i set where sensor i is a
    member; ``flags`` (m,) :class:`SampleFlag` (STILL on an axis where every weighted sensor
    said still; VIBRATION, SAVED_MODEL, GAP_BEFORE where any did); ``bias_rad_s`` (m, 3) the
    weighted bias."""

    t_us: npt.NDArray[np.int64]
    rate_rad_s: FloatArray
    raw_rad_s: FloatArray
    sigma_rad_s: FloatArray
    bias_rad_s: FloatArray
    temp_c: FloatArray
    flags: npt.NDArray[np.uint32]
    sensor_rate_rad_s: FloatArray
    weights: FloatArray
    votes: npt.NDArray[np.uint32]
    members: npt.NDArray[np.uint32]

    def __len__(self) -> int:
        return int(self.t_us.shape[0])


def ewma(r: FloatArray, alpha: float, e0: FloatArray) -> FloatArray:
    """The EWMA ``e_k = (1 - alpha) e_(k-1) + alpha r_k`` along axis 0 of ``r`` from ``e0``
    (the value before ``r[0]``), vectorised: in chunks short enough that ``(1 - alpha)^k``
    stays above e^-20, ``e_k = d^(k+1) (e + alpha sum_(j<=k) r_j / d^(j+1))``, d = 1 - alpha
    (numpy only: the daemon's install has no scipy)."""
    out = np.empty_like(r)
    d = 1.0 - alpha
    if d <= 0.0:
        out[:] = r
        return out
    step = max(1, int(20.0 / -math.log(d))) if d < 1.0 else r.shape[0]
    e = np.asarray(e0, np.float64)
    shape = (-1,) + (1,) * (r.ndim - 1)
    for c0 in range(0, r.shape[0], step):
        rc = r[c0:c0 + step]
        pw = (d ** np.arange(1, rc.shape[0] + 1, dtype=np.float64)).reshape(shape)
        ec = pw * (e + alpha * np.cumsum(rc / pw, axis=0))
        out[c0:c0 + rc.shape[0]] = ec
        e = ec[-1]
    return out


def inverse_variance(y: FloatArray, sigma: FloatArray, use: npt.NDArray[np.bool_]) -> tuple[FloatArray, FloatArray,
                                                                                           FloatArray]:
    """(F1) per axis: y, sigma, use (N, 3) -> (fused (3,), sigma_f (3,), weights (N, 3)
    summing to 1 over the used sensors); NaN fused where no sensor is used."""
    w = np.where(use, 1.0 / np.square(sigma), 0.0)
    tot = w.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        wn = w / tot
        fused = np.where(tot > 0, np.sum(np.where(use, y, 0.0) * wn, axis=0), np.nan)
        sig = np.where(tot > 0, 1.0 / np.sqrt(tot), np.nan)
    return fused, sig, np.nan_to_num(wn)


def _median(v: FloatArray) -> float:
    """The median of the finite values of ``v`` (NaN for none)."""
    f = v[np.isfinite(v)]
    return float(np.median(f)) if f.size else math.nan


def _fault_of(settings: FusionSettings, i: int, raw: FloatArray, y: FloatArray, flags: int, stuck: int,
              present: tuple[int, ...]) -> Vote:
    """The instant conditions of sensor i's sample."""
    v = Vote.NONE
    cols = list(present)
    if flags & int(_NOT_FINITE) or not np.isfinite(y[cols]).all():
        v |= Vote.NOT_FINITE
    rng = None if settings.range_rad_s is None else settings.range_rad_s[i]
    if flags & int(_SATURATED) or (rng is not None and bool(np.any(np.abs(raw[cols]) >= rng))):
        v |= Vote.RAILED
    if stuck >= settings.stuck_samples:
        v |= Vote.RAILED if v & Vote.RAILED else Vote.STUCK
    return v


class _Out:
    """The output columns of one :func:`vote_step` call, filled sample by sample or by span."""

    def __init__(self, m: int, n: int) -> None:
        self.rate = np.full((m, 3), np.nan)
        self.raw = np.full((m, 3), np.nan)
        self.sig = np.full((m, 3), np.nan)
        self.bias = np.full((m, 3), np.nan)
        self.temp = np.full(m, np.nan)
        self.flags = np.zeros(m, np.uint32)
        self.weights = np.zeros((m, n, 3))
        self.votes = np.zeros((m, n), np.uint32)
        self.members = np.zeros(m, np.uint32)


def _alpha(settings: FusionSettings, t_us: npt.NDArray[np.int64], state: FusionState) -> float:
    """The EWMA gain per sample, T / tau_s, T the block's median interval (the previous
    block's last sample included)."""
    t = t_us if state.last_t_us is None else np.concatenate([[state.last_t_us], t_us])
    if t.size < 2:
        return 1.0
    d = np.diff(t)
    d = d[d > 0]
    return min(float(np.median(d)) * 1e-6 / settings.tau_s, 1.0) if d.size else 1.0


def vote_step(settings: FusionSettings, state: FusionState, al: Aligned, present: tuple[int, ...],
              notices: list[Notice], counters: FusionCounters, fast: bool = True) -> FusedBlock:
    """Votes, weights (F1, F2) and blend for every sample of ``al``; updates ``state``,
    appends to ``notices`` and ``counters``.  ``present``: the axes the sensors measure.

    Spans where every sensor is a member, clean, ungated and within its threshold, with no
    offset left, go through one vectorised step (``fast``; the same arithmetic as the
    per-sample path, which the tests compare it with); every other sample through
    :func:`_sample_step`."""
    m, n = al.t_us.shape[0], settings.n_sensors
    out = _Out(m, n)
    alpha = _alpha(settings, al.t_us, state)
    sig = np.array([s.sigma_rad_s for s in state.sensors])  # (N, 3)
    k = 0
    while k < m:
        if fast and _steady(state, n):
            end = _fast_span(settings, state, al, present, sig, alpha, k, out)
            if end > k:
                k = end
                continue
        _sample_step(settings, state, al, present, sig, alpha, k, out, notices, counters)
        k += 1
    counters.samples_out += m
    absent = [a for a in ALL_AXES if a not in present]
    out.rate[:, absent] = np.nan
    return FusedBlock(al.t_us, out.rate, out.raw, out.sig, out.bias, out.temp, out.flags, al.rate_rad_s.copy(),
                      out.weights, out.votes, out.members)


def _steady(state: FusionState, n: int) -> bool:
    return (state.members == (1 << n) - 1 and not state.offset_rad_s.any()
            and all(s.out is Vote.NONE for s in state.sensors))


def _thresholds(settings: FusionSettings, sig: FloatArray, sig_f: FloatArray, med: FloatArray,
                alpha: float) -> tuple[FloatArray, FloatArray]:
    """(F2) the EWMA threshold and the per-sample gate, (..., N, 3) from sig (N, 3), sig_f
    and med (..., 3)."""
    tol = settings.floor_dps / DEG_PER_RAD + settings.rel_tol * np.abs(np.nan_to_num(med))
    sr = np.sqrt(np.square(sig) + np.square(sig_f)[..., None, :])
    ewf = math.sqrt(alpha / (2.0 - alpha))
    return settings.k * sr * ewf + tol[..., None, :], settings.gate_k * sr + tol[..., None, :]


def _instant_faults(settings: FusionSettings, al: Aligned, lo: int, hi: int,
                    present: tuple[int, ...]) -> npt.NDArray[np.bool_]:
    """(hi - lo, N) True where a sensor's sample has no value or an instant condition."""
    cols = list(present)
    y = al.rate_rad_s[lo:hi][:, :, cols]
    raw = al.raw_rad_s[lo:hi][:, :, cols]
    bad = ~np.isfinite(y).all(axis=2) | ((al.flags[lo:hi] & (_NOT_FINITE | _SATURATED)) != 0)
    bad |= al.stuck[lo:hi] >= settings.stuck_samples
    if settings.range_rad_s is not None:
        rng = np.array([np.inf if r is None else r for r in settings.range_rad_s])
        bad |= (np.abs(np.nan_to_num(raw)) >= rng[None, :, None]).any(axis=2)
    return np.asarray(bad | ~al.model[lo:hi] | al.silent[lo:hi])


def _fast_span(settings: FusionSettings, state: FusionState, al: Aligned, present: tuple[int, ...],
               sig: FloatArray, alpha: float, k0: int, out: _Out) -> int:
    """Output samples k0.. while every sensor stays a clean, ungated member within its
    threshold; returns the first sample that is not (the per-sample path takes it)."""
    m, n = al.t_us.shape[0], settings.n_sensors
    cols = list(present)
    bad = _instant_faults(settings, al, k0, m, present).any(axis=1)
    stop = k0 + (int(np.argmax(bad)) if bad.any() else m - k0)
    if stop <= k0 or not np.isfinite(sig[:, cols]).all():
        return k0
    y = al.rate_rad_s[k0:stop]
    med = np.median(y, axis=1)  # (s, 3)
    r = np.nan_to_num(y - med[:, None, :])
    sig_f = 1.0 / np.sqrt(np.sum(1.0 / np.square(sig), axis=0))
    thr, gate = _thresholds(settings, sig, np.broadcast_to(sig_f, med.shape), med, alpha)
    e0 = np.array([s.ewma_rad_s for s in state.sensors])  # (N, 3)
    ew = ewma(r, alpha, e0)
    over = (np.abs(ew) > thr)[:, :, cols].any(axis=(1, 2))
    if n >= 3:
        over |= (np.abs(r) > gate)[:, :, cols].any(axis=(1, 2))
    s = int(np.argmax(over)) if over.any() else stop - k0
    if s == 0:
        return k0
    end = k0 + s
    for i in range(n):
        state.sensors[i].ewma_rad_s = ew[s - 1, i].copy()
    w = 1.0 / np.square(sig)
    wn = w / w.sum(axis=0)
    sl = slice(k0, end)
    out.rate[sl] = np.einsum("kna,na->ka", y[:s], wn)
    out.raw[sl] = np.einsum("kna,na->ka", np.nan_to_num(al.raw_rad_s[sl]), wn)
    out.bias[sl] = np.einsum("kna,na->ka", np.nan_to_num(al.bias_rad_s[sl]), wn)
    out.sig[sl] = sig_f
    tc = al.temp_c[sl]
    fin = np.isfinite(tc)
    with np.errstate(invalid="ignore"):
        out.temp[sl] = np.where(fin.any(axis=1), np.nansum(tc, axis=1) / np.maximum(fin.sum(axis=1), 1), np.nan)
    fl = al.flags[sl]
    f = np.bitwise_or.reduce(fl & _KEEP_ANY, axis=1)
    for a in range(3):
        f |= np.where(np.all((fl & _STILL_ALL[a]) != 0, axis=1), _STILL_ALL[a], np.uint32(0))
    out.flags[sl] = f
    out.weights[sl] = wn
    out.members[sl] = state.members
    state.last_t_us = int(al.t_us[end - 1])
    for i in range(n):
        st = state.sensors[i]
        if st.ok_since_us is None:
            st.ok_since_us = int(al.t_us[k0])
    return end


def _sample_step(settings: FusionSettings, state: FusionState, al: Aligned, present: tuple[int, ...],
                 sig: FloatArray, alpha: float, k: int, out: _Out, notices: list[Notice],
                 counters: FusionCounters) -> None:
    """Sample k: the reference path of the rule (module docstring)."""
    n = settings.n_sensors
    cols = list(present)
    t = int(al.t_us[k])
    dt_s = 0.0 if state.last_t_us is None else max((t - state.last_t_us) * 1e-6, 0.0)
    state.last_t_us = t
    y, raw = al.rate_rad_s[k], al.raw_rad_s[k]
    has = np.isfinite(y[:, cols]).all(axis=1)
    faults = [Vote.NONE] * n
    for i in range(n):
        if not al.model[k, i] or not np.isfinite(sig[i, cols]).all():
            faults[i] = Vote.NO_MODEL
        elif al.silent[k, i]:
            faults[i] = Vote.SILENT
        elif has[i] or int(al.flags[k, i]) & int(_NOT_FINITE):
            faults[i] = _fault_of(settings, i, raw[i], y[i], int(al.flags[k, i]), int(al.stuck[k, i]), present)
    clean = [faults[i] is Vote.NONE and bool(has[i]) for i in range(n)]
    mem = [bool(state.members >> i & 1) and clean[i] for i in range(n)]
    ref = [i for i in range(n) if mem[i]] or [i for i in range(n) if clean[i]]
    med = np.array([_median(y[ref, a]) if ref else math.nan for a in range(3)])
    use_mem = np.array([[mem[i]] * 3 for i in range(n)]) & np.isfinite(sig)
    _, sig_f, _ = inverse_variance(y, sig, use_mem)
    if not np.isfinite(sig_f[cols]).all():
        sig_f = np.where(np.isfinite(sig_f), sig_f, np.nanmin(sig, axis=0) if np.isfinite(sig).any() else 0.0)
    thr, gate = _thresholds(settings, sig, np.nan_to_num(sig_f), med, alpha)
    exceed = np.zeros(n)
    gated = [False] * n
    for i in range(n):
        st = state.sensors[i]
        if not clean[i]:
            continue
        r = np.nan_to_num(y[i] - med)
        st.ewma_rad_s = (1.0 - alpha) * st.ewma_rad_s + alpha * r
        exceed[i] = float(np.max((np.abs(st.ewma_rad_s) / thr[i])[cols]))
        if len(ref) >= 3 and mem[i] and bool(np.any((np.abs(r) > gate[i])[cols])):
            gated[i] = True
    # -- vote changes
    new_members = state.members
    for i in range(n):
        st = state.sensors[i]
        f = faults[i]
        if f is not Vote.NONE or not has[i]:
            st.ok_since_us = None
        elif st.ok_since_us is None:
            st.ok_since_us = t
        if f & (_INSTANT | Vote.SILENT) and not (st.out & f):
            _say_out(st, i, f, t, notices, counters, was_member=bool(new_members >> i & 1))
            new_members &= ~(1 << i)
            st.out |= f
        elif f is Vote.NO_MODEL:
            st.out |= Vote.NO_MODEL
            new_members &= ~(1 << i)
    pair = [i for i in range(n) if new_members >> i & 1 and clean[i]]
    cand = [i for i in pair if exceed[i] > 1.0]
    if cand and len(pair) >= 3:
        worst = max(cand, key=lambda j: exceed[j])
        _say_out(state.sensors[worst], worst, Vote.DISAGREE, t, notices, counters, was_member=True)
        state.sensors[worst].out |= Vote.DISAGREE
        new_members &= ~(1 << worst)
    elif cand and len(pair) == 2:
        scores = [abs(math.log(max(float(al.score[k, j]), 1e-12))) if np.isfinite(al.score[k, j]) else 0.0
                  for j in pair]
        bad = int(np.argmax(scores))
        worse, keep = pair[bad], pair[1 - bad]
        counters.ambiguous += 1
        notices.append(Notice(Severity.WARNING, f"fusion: IMU {pair[0]} and IMU {pair[1]} disagree and two "
                              f"sensors cannot tell which is wrong; keeping IMU {keep}, whose own noise "
                              f"model holds better (score {scores[1 - bad]:.2f} against {scores[bad]:.2f})", t))
        _say_out(state.sensors[worse], worse, Vote.DISAGREE | Vote.AMBIGUOUS, t, notices, counters,
                 was_member=True)
        state.sensors[worse].out |= Vote.DISAGREE | Vote.AMBIGUOUS
        new_members &= ~(1 << worse)
    for i in range(n):
        st = state.sensors[i]
        if new_members >> i & 1 or not clean[i]:
            continue
        waited = st.ok_since_us is not None and t - st.ok_since_us >= settings.rejoin_s * 1e6
        first = st.out == Vote.NO_MODEL
        if first or (waited and exceed[i] < 0.5) or not new_members:
            text = f"fusion: IMU {i} in" if first else \
                f"fusion: IMU {i} back in (agrees again; was out: {_reasons(st.out)})"
            notices.append(Notice(Severity.INFO if first else Severity.NOTICE, text, t))
            counters.votes_in += 1
            st.out = Vote.NONE
            st.ewma_rad_s = np.zeros(3)
            new_members |= 1 << i
    # -- weights and blend
    ok = np.array([[clean[i] and not gated[i]] * 3 for i in range(n)]) & np.isfinite(sig)
    use_old = ok & np.array([[bool(state.members >> i & 1)] * 3 for i in range(n)])
    use = ok & np.array([[bool(new_members >> i & 1)] * 3 for i in range(n)])
    fused, sf, wn = inverse_variance(y, sig, use)
    if new_members != state.members and state.members and use_old.any():
        old, _, _ = inverse_variance(y, sig, use_old)
        state.offset_rad_s = state.offset_rad_s + np.where(np.isfinite(old) & np.isfinite(fused), old - fused, 0.0)
    state.members = new_members
    counters.gated += sum(gated)
    counters.excluded += sum(1 for i in range(n) if new_members >> i & 1 and not clean[i])
    if not use.any():
        counters.no_sensor += 1
        state.offset_rad_s = np.zeros(3)
    o = state.offset_rad_s
    out.rate[k] = fused + o
    step = np.maximum(np.nan_to_num(sf), np.abs(o) * (1.0 - math.exp(-dt_s / settings.blend_tau_s)))
    state.offset_rad_s = np.sign(o) * np.maximum(np.abs(o) - step, 0.0)
    out.sig[k] = sf
    if use.any():
        out.raw[k] = np.sum(np.where(use, np.nan_to_num(raw), 0.0) * wn, axis=0)
        out.bias[k] = np.sum(np.where(use, np.nan_to_num(al.bias_rad_s[k]), 0.0) * wn, axis=0)
        w1 = use[:, cols[0]]
        tc = al.temp_c[k][w1]
        out.temp[k] = float(np.mean(tc[np.isfinite(tc)])) if np.isfinite(tc).any() else math.nan
        fl = al.flags[k][w1]
        fb = np.uint32(np.bitwise_or.reduce(fl & _KEEP_ANY))
        for a in range(3):
            if np.all(fl & _STILL_ALL[a]):
                fb |= _STILL_ALL[a]
        out.flags[k] = fb
    out.weights[k] = wn
    out.votes[k] = [int(s.out) for s in state.sensors]
    out.members[k] = new_members


def _reasons(v: Vote) -> str:
    return ", ".join(x.name.lower() for x in Vote if x and v & x and x.name) or "none"


def _say_out(st: SensorState, i: int, why: Vote, t_us: int, notices: list[Notice], counters: FusionCounters,
             was_member: bool) -> None:
    """Count and announce sensor i voted out for ``why`` (a member, or newly faulty)."""
    for bit, name in _OUT_COUNTER.items():
        if why & bit and not st.out & bit:
            setattr(counters, name, getattr(counters, name) + 1)
    if was_member:
        counters.votes_out += 1
    notices.append(Notice(Severity.WARNING, f"fusion: IMU {i} voted out ({_reasons(why)})", t_us))


class _Buffer:
    """One sensor's recent output samples (for alignment), rates rad/s, times us."""

    def __init__(self) -> None:
        self.t = np.zeros(0, np.int64)
        self.y = np.zeros((0, 3))
        self.raw = np.zeros((0, 3))
        self.bias = np.zeros((0, 3))
        self.flags = np.zeros(0, np.uint32)
        self.stuck = np.zeros(0, np.int64)
        self.score = np.zeros(0)
        self.temp = np.zeros(0)
        self.last_raw: FloatArray | None = None
        self.run = 0
        self.ratio = math.nan
        self.seen = False  # has had output

    @property
    def newest_us(self) -> int | None:
        return int(self.t[-1]) if self.t.size else None

    def trim(self, keep_from_us: int) -> None:
        """Drop samples older than the last one before ``keep_from_us``."""
        i = max(int(np.searchsorted(self.t, keep_from_us, side="left")) - 1, 0)
        if i > 0:
            for name in ("t", "y", "raw", "bias", "flags", "stuck", "score", "temp"):
                setattr(self, name, getattr(self, name)[i:])


class Fusion:
    """Feed each sensor's output blocks (:meth:`push`), take fused blocks (:meth:`pull`).

    ``present``: the axes the sensors measure (the same for all)."""

    def __init__(self, settings: FusionSettings, present: tuple[int, ...] = ALL_AXES) -> None:
        self.settings = settings
        self.present = present
        self.state = FusionState([SensorState() for _ in range(settings.n_sensors)])
        self.counters = FusionCounters()
        self.notices: list[Notice] = []
        self._buf = [_Buffer() for _ in range(settings.n_sensors)]
        self._model = [False] * settings.n_sensors
        self._last_emit_us: int | None = None

    def set_noise(self, i: int, sigma_rad_s: npt.ArrayLike) -> None:
        """Sensor i's identified noise per axis (rad/s, (3,); NaN on an absent axis) and that
        its pipeline has a model: it may join from its next sample on."""
        s = np.asarray(sigma_rad_s, np.float64).reshape(3)
        self.state.sensors[i].sigma_rad_s = np.where(s > 0, s, np.nan)
        self._model[i] = bool(np.isfinite(s[list(self.present)]).all())

    def push(self, i: int, out: OutputBlock) -> None:
        """Sensor i's next output block (its pipeline's, in time order)."""
        if not len(out):
            return
        b = self._buf[i]
        b.seen = True
        n = len(out)
        cols = list(self.present)
        stuck = np.zeros(n, np.int64)
        score = np.zeros(n)
        sig = self.state.sensors[i].sigma_rad_s
        raw = out.raw_rad_s
        for j in range(n):
            r = raw[j]
            if b.last_raw is not None and np.array_equal(r[cols], b.last_raw[cols]):
                b.run += 1
            else:
                if b.last_raw is not None and np.isfinite(sig[cols]).all():
                    d = r[cols] - b.last_raw[cols]
                    ratio = float(np.mean(np.square(d) / (2.0 * np.square(sig[cols])))) if np.isfinite(d).all() \
                        else math.nan
                    if math.isfinite(ratio):
                        b.ratio = ratio if not math.isfinite(b.ratio) else b.ratio + SCORE_GAIN * (ratio - b.ratio)
                b.run = 0
            if b.run > 0 and math.isfinite(b.ratio):
                b.ratio *= 1.0 - SCORE_GAIN
            b.last_raw = r.copy()
            stuck[j] = b.run
            score[j] = b.ratio
        bias = np.full((n, 3), np.nan)
        for a in range(3):
            ax = out.axes[a]
            if ax is not None:
                bias[:, a] = ax.bias_rad_s
        b.t = np.concatenate([b.t, out.t_us])
        b.y = np.concatenate([b.y, out.rate_rad_s])
        b.raw = np.concatenate([b.raw, raw])
        b.bias = np.concatenate([b.bias, bias])
        b.flags = np.concatenate([b.flags, out.flags])
        b.stuck = np.concatenate([b.stuck, stuck])
        b.score = np.concatenate([b.score, score])
        b.temp = np.concatenate([b.temp, out.temp_c])

    def _timeline(self, silent: list[bool]) -> int | None:
        for i, b in enumerate(self._buf):
            if self._model[i] and b.seen and not silent[i] and b.t.size:
                return i
        return None

    def pull(self, final: bool = False) -> FusedBlock | None:
        """The fused samples that can be output now (None when none can); ``final``: the
        input ended, output what every sensor has."""
        s = self.settings
        newest = [b.newest_us for b in self._buf]
        known = [t for t in newest if t is not None]
        if not known:
            return None
        top = max(known)
        silent = [self._model[i] and (ti := newest[i]) is not None and ti < top - s.silent_s * 1e6
                  for i in range(len(self._buf))]
        p = self._timeline(silent)
        if p is None:
            return None
        tp = self._buf[p].t
        lo = 0 if self._last_emit_us is None else int(np.searchsorted(tp, self._last_emit_us, side="right"))
        wait = [newest[i] for i in range(len(self._buf))
                if self._model[i] and newest[i] is not None and not silent[i]]
        hi_t = top if final else min(t for t in wait if t is not None)
        hi = int(np.searchsorted(tp, hi_t, side="right"))
        if hi <= lo:
            return None
        t = tp[lo:hi]
        al = self._align(t, silent)
        self._last_emit_us = int(t[-1])
        fused = vote_step(s, self.state, al, self.present, self.notices, self.counters)
        keep = int(t[-1] - s.max_interp_s * 1e6)
        for b in self._buf:
            b.trim(keep)
        return fused

    def _align(self, t: npt.NDArray[np.int64], silent: list[bool]) -> Aligned:
        m, n = t.shape[0], len(self._buf)
        y = np.full((m, n, 3), np.nan)
        raw = np.full((m, n, 3), np.nan)
        bias = np.full((m, n, 3), np.nan)
        flags = np.zeros((m, n), np.uint32)
        stuck = np.zeros((m, n), np.int64)
        score = np.full((m, n), np.nan)
        temp = np.full((m, n), np.nan)
        max_us = self.settings.max_interp_s * 1e6
        for i, b in enumerate(self._buf):
            if not b.t.size:
                continue
            j = np.searchsorted(b.t, t, side="left")
            jr = np.minimum(j, b.t.size - 1)
            exact = (j < b.t.size) & (b.t[jr] == t)
            jl = np.maximum(j - 1, 0)
            inside = (j > 0) & (j < b.t.size) & ~exact
            span = np.where(inside, b.t[jr] - b.t[jl], 0)
            ok = exact | (inside & (span <= max_us))
            with np.errstate(invalid="ignore", divide="ignore"):
                f = np.where(inside & (span > 0), (t - b.t[jl]) / np.maximum(span, 1), 0.0)
            near = np.where(exact, jr, np.where(f < 0.5, jl, jr))
            lo = np.where(exact, jr, jl)
            for src, dst in ((b.y, y), (b.raw, raw)):  # linear interpolation between lo and jr
                v = src[lo] + f[:, None] * (src[jr] - src[lo])
                dst[:, i] = np.where(ok[:, None], v, np.nan)
            bias[:, i] = np.where(ok[:, None], b.bias[near], np.nan)
            flags[:, i] = np.where(ok, b.flags[near], 0)
            # a value that is there but not finite is a defect (not a missing sample)
            nf = ok & ~np.isfinite(y[:, i][:, list(self.present)]).all(axis=1)
            flags[nf, i] |= _NOT_FINITE
            stuck[:, i] = np.where(ok, b.stuck[near], 0)
            score[:, i] = np.where(ok, b.score[near], np.nan)
            temp[:, i] = np.where(ok, b.temp[near], np.nan)
        sil = np.tile(np.array(silent, bool), (m, 1))
        model = np.tile(np.array(self._model, bool), (m, 1))
        return Aligned(t, y, raw, bias, flags, stuck, score, temp, sil, model)

    def pop_notices(self) -> list[Notice]:
        out, self.notices = self.notices, []
        return out


def fused_output_block(fb: FusedBlock, present: tuple[int, ...], seq0: int = 0) -> OutputBlock:
    """The fused rate as an :class:`OutputBlock` for the single-sensor sinks (MAVLink,
    CSV, rerun): per axis a diagnostics record whose bias is the weighted bias, innovation
    variance sigma_f^2, ``moving`` where the axis is not judged still by all."""
    from gyrod.estimators.filtering import AxisOutput  # noqa: PLC0415

    m = len(fb)
    axes: list[AxisOutput | None] = []
    for a in range(3):
        if a not in present:
            axes.append(None)
            continue
        still = (fb.flags & _STILL_ALL[a]) != 0
        axes.append(AxisOutput(fb.rate_rad_s[:, a], fb.bias_rad_s[:, a], np.ones(m), np.full(m, np.nan),
                               np.square(fb.sigma_rad_s[:, a]), ~still))
    return OutputBlock(fb.t_us, np.arange(seq0, seq0 + m, dtype=np.int64), fb.raw_rad_s, fb.rate_rad_s, fb.temp_c,
                       fb.flags, (axes[0], axes[1], axes[2]))


_INT64_MIN_US = int(np.iinfo(np.int64).min)


def unmodelled_block(out: OutputBlock, i: int, n: int, keep: npt.NDArray[np.bool_]) -> FusedBlock:
    """Sensor i's output (the samples where ``keep``) as the fused block of ``n`` sensors
    while no sensor has a model: its rate (measured minus its best bias, flagged UNMODELLED by
    its pipeline), sigma unknown (NaN), sensor i the only member, weight 1 on every axis."""
    m = int(np.count_nonzero(keep))
    rate = out.rate_rad_s[keep]
    bias = np.full((m, 3), np.nan)
    for a in range(3):
        ax = out.axes[a]
        if ax is not None:
            bias[:, a] = np.asarray(ax.bias_rad_s)[keep]
    sensor_rate = np.full((m, n, 3), np.nan)
    sensor_rate[:, i] = rate
    weights = np.zeros((m, n, 3))
    weights[:, i] = np.where(np.isfinite(rate), 1.0, 0.0)
    votes = np.full((m, n), np.uint32(Vote.NO_MODEL), np.uint32)
    return FusedBlock(out.t_us[keep], rate, out.raw_rad_s[keep], np.full((m, 3), np.nan), bias,
                      out.temp_c[keep], out.flags[keep], sensor_rate, weights, votes,
                      np.full(m, np.uint32(1 << i), np.uint32))


def pipeline_noise_rad_s(pipeline: Any) -> FloatArray | None:
    """The identified noise per axis (rad/s, (3,), NaN on an absent axis) of a pipeline that
    has a model, None before: the standard deviation of its still window (``reference_std``)."""
    if getattr(pipeline, "model_source", ModelSource.NONE) is ModelSource.NONE:
        return None
    ref = getattr(pipeline, "reference_std", None)
    if ref is None:
        return None
    s = np.asarray(ref, np.float64).reshape(3).copy()
    if pipeline.axes is not None:
        s[[a for a in ALL_AXES if a not in pipeline.axes]] = np.nan
    cols = list(pipeline.axes or ALL_AXES)
    return s if np.isfinite(s[cols]).all() and (s[cols] > 0).all() else None


class MultiImu:
    """One :class:`~gyrod.pipeline.Pipeline` per IMU instance (each exactly as a single sensor
    alone) and the :class:`Fusion` of their outputs.

    :meth:`process` takes one block per instance (empty where nothing arrived) and returns the
    fused samples that can be output now, or None; :attr:`last_outputs` holds each pipeline's
    output of that call (None where it had none)."""

    def __init__(self, settings: PipelineSettings, fusion: FusionSettings,
                 saved: list[dict[str, Any] | None] | None = None) -> None:
        n = fusion.n_sensors
        saved = saved or [None] * n
        self.pipelines = [Pipeline(settings, saved=saved[i]) for i in range(n)]
        present = settings.axes if settings.axes is not None else ALL_AXES
        self.fusion = Fusion(fusion, check_axes(present))
        self._versions = [-1] * n
        self.last_outputs: list[OutputBlock | None] = [None] * n
        self._seq = 0
        #: the last sample output before any sensor had a model (None: none, or fused since)
        self._unmodelled_t_us: int | None = None

    @property
    def has_model(self) -> bool:
        """True once some instance's pipeline has a model (the output is fused, not unmodelled)."""
        return max(self._versions) >= 0

    def set_axes(self, axes: tuple[int, ...]) -> None:
        """The axes every instance measures (before the first block)."""
        for p in self.pipelines:
            p.set_axes(axes)
        self.fusion.present = check_axes(axes)

    def process(self, blocks: list[SampleBlock]) -> FusedBlock | None:
        """Each instance's block through its pipeline, then the fusion."""
        for i, (p, b) in enumerate(zip(self.pipelines, blocks, strict=True)):
            out = p.process(b) if len(b) else None
            self.last_outputs[i] = out
            if p.model_version != self._versions[i]:
                noise = pipeline_noise_rad_s(p)
                if noise is not None:
                    self.fusion.set_noise(i, noise)
                    self._versions[i] = p.model_version
            if out is not None and len(out) and self._versions[i] >= 0:
                self.fusion.push(i, out)
        fused = self.fusion.pull()
        if max(self._versions) < 0:  # no sensor has a model yet: never dark
            return self._unmodelled()
        return self._after_unmodelled(fused)

    def _unmodelled(self) -> FusedBlock | None:
        """Before any sensor has a model: the primary instance's output (the lowest-index one
        that gave output in this call), flagged UNMODELLED by its pipeline, as the fused rate,
        that instance alone a member (weight 1).  Output in time order only: a sample at or
        before the last one out is dropped (another instance taking over after a silence)."""
        for i, out in enumerate(self.last_outputs):
            if out is not None and len(out):
                keep = out.t_us > (self._unmodelled_t_us if self._unmodelled_t_us is not None else _INT64_MIN_US)
                if not keep.any():
                    return None
                fb = unmodelled_block(out, i, len(self.pipelines), keep)
                self._unmodelled_t_us = int(fb.t_us[-1])
                return fb
        return None

    def _after_unmodelled(self, fused: FusedBlock | None) -> FusedBlock | None:
        """The fusion's first samples once a model exists, after those already output
        unmodelled (the fusion's timeline starts at the model's first sample, which may be
        before the last unmodelled one by up to a block)."""
        if fused is None or self._unmodelled_t_us is None:
            return fused
        keep = fused.t_us > self._unmodelled_t_us
        if keep.all():
            self._unmodelled_t_us = None
            return fused
        if not keep.any():
            return None
        self._unmodelled_t_us = None
        return FusedBlock(*(getattr(fused, f.name)[keep] for f in fields(FusedBlock)))

    def finish(self) -> FusedBlock | None:
        """End of input: every pipeline's refit waited for and finished; the rest of the fusion."""
        for p in self.pipelines:
            p.wait_refit()
            p.finish()
        return self.fusion.pull(final=True)

    def output_block(self, fb: FusedBlock) -> OutputBlock:
        """``fb`` as an :class:`OutputBlock` for the single-sensor sinks (its own sequence)."""
        out = fused_output_block(fb, self.fusion.present, self._seq)
        self._seq += len(fb)
        return out

    def pop_notices(self) -> list[Notice]:
        """Every pipeline's notices (prefixed with its IMU) and the fusion's."""
        got: list[Notice] = []
        for i, p in enumerate(self.pipelines):
            got += [Notice(x.severity, f"IMU {i}: {x.text}", x.t_us) for x in p.pop_notices()]
        return got + self.fusion.pop_notices()

    def close(self) -> None:
        for p in self.pipelines:
            p.close()
