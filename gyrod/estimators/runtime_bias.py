"""A run-time gyro bias estimate for the output before a model exists.

The rule is Fusion's (x-io Technologies' ``FusionBias``, ``imufusion.Bias``): each sample is
corrected by the offset known before it; while every axis of the corrected rate stays within
``stationary_threshold_dps`` for ``stationary_period_s``, the offset follows the measurement
through a first-order low-pass of cutoff ``cutoff_hz`` (Fusion's 0.02 Hz: a time constant of
8 s); any axis above the threshold restarts the period.  With a uniform sample rate f this is
Fusion's recursion exactly, coefficient 2 pi f_c / f and a timeout of period x f samples; here
the coefficient and the period come from the sample times (``t_us``), so a telemetry stream of
uneven timing is handled the same way.

Differences from Fusion, all on the safe side:

* a sample with any axis unusable (NaN, saturated: ``usable`` False) or after a time step
  longer than the stationary period restarts the period and teaches nothing (Fusion has no
  notion of either; a NaN there would poison its offset);
* the offset *applied* to the output is held within ``max_offset_dps`` of the initial offset
  (zero, or a saved state's bias): the estimate itself follows Fusion's rule unbounded, what
  is removed from the output is bounded;
* ``initial_rad_s`` may start the estimate at a known bias (a saved state's).

What it cannot tell: a turn slower than the threshold that lasts longer than the stationary
period is learned like a bias (at the low-pass's rate), as gyro data alone cannot tell a
constant slow turn from a bias; a turn faster than the threshold never teaches it anything.

Explicit state (:class:`RuntimeBiasState`), settings (:class:`RuntimeBiasSettings`) and one
pure function (:func:`update`), vectorised over a block with numpy: the stillness decisions
are made assuming the block start's offset, the offset path follows in closed form, and the
decisions are checked against that path; the first sample whose decision differs (rare: the
offset moves by at most 2 pi f_c dt x threshold per sample) commits the block up to it and
the rest is done again (up to ``_SMALL`` samples, a wake-up of a fast serial input, a plain
loop of the same recursion).  Block boundaries change the result by rounding only.  Units:
rad/s at the boundary, deg/s in the settings (as Fusion's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from gyrod.samples import RAD_PER_DEG

#: the longest stretch of samples the closed-form offset path is computed over at once: keeps
#: the product of (1 - coefficient) far from underflow (exp(-600) is ~1e-261)
_MAX_DECAY = 600.0


@dataclass(frozen=True, slots=True)
class RuntimeBiasSettings:
    """Fusion's defaults (``FusionBias``: 3 deg/s, 3 s, 0.02 Hz); ``max_offset_dps`` bounds
    what the estimate removes from the output, relative to its initial value."""

    stationary_threshold_dps: float = 3.0
    stationary_period_s: float = 3.0
    cutoff_hz: float = 0.02
    max_offset_dps: float = 3.0

    def __post_init__(self) -> None:
        for name in ("stationary_threshold_dps", "stationary_period_s", "cutoff_hz", "max_offset_dps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"runtime bias {name} must be a positive number, got {v!r}")


@dataclass(frozen=True, slots=True)
class RuntimeBiasState:
    """``offset_rad_s`` (k,) the estimate per axis (Fusion's offset, unbounded);
    ``initial_rad_s`` (k,) where it started (what ``max_offset_dps`` is counted from);
    ``still_since_us`` the time of the first sample of the current still run (None: no run);
    ``last_t_us`` the last sample's time (None before the first, or after a clock restart);
    ``learned`` the samples that have taught the estimate so far."""

    offset_rad_s: npt.NDArray[np.float64]
    initial_rad_s: npt.NDArray[np.float64]
    still_since_us: int | None = None
    last_t_us: int | None = None
    learned: int = 0

    @staticmethod
    def start(initial_rad_s: npt.ArrayLike) -> RuntimeBiasState:
        """A state that has learned nothing, its estimate at ``initial_rad_s`` (k,); ValueError
        when that is not finite."""
        init = np.array(initial_rad_s, np.float64).reshape(-1)
        if not np.isfinite(init).all():
            raise ValueError("the initial runtime bias must be finite")
        return RuntimeBiasState(init.copy(), init.copy())

    def applied_rad_s(self, settings: RuntimeBiasSettings) -> npt.NDArray[np.float64]:
        """The offset the output removes now (k,): the estimate held within
        ``settings.max_offset_dps`` of the initial one."""
        bound = settings.max_offset_dps * RAD_PER_DEG
        return np.clip(self.offset_rad_s, self.initial_rad_s - bound, self.initial_rad_s + bound)

    def restarted(self) -> RuntimeBiasState:
        """The same estimate with the still run and the clock forgotten (a clock restart)."""
        return replace(self, still_since_us=None, last_t_us=None)


@dataclass(frozen=True, slots=True)
class RuntimeBiasOutput:
    """Per sample of a block: ``rate_rad_s`` (n, k) measured minus ``bias_rad_s`` (n, k), the
    bounded offset applied to it (NaN where the axis was not usable); ``learning`` (n,) True
    where the sample taught the estimate."""

    rate_rad_s: npt.NDArray[np.float64]
    bias_rad_s: npt.NDArray[np.float64]
    learning: npt.NDArray[np.bool_]


def _run_starts(still: npt.NDArray[np.bool_], brk: npt.NDArray[np.bool_], t_us: npt.NDArray[np.int64],
                since_us: int | None) -> npt.NDArray[np.int64]:
    """Per sample: the time its still run began (-1 where the sample is not still).  A run
    begins at a still sample after one that was not still, or with ``brk`` (a time step
    longer than the period, the first sample ever); ``since_us`` carries a run from before."""
    n = still.shape[0]
    prev_still = np.empty(n, np.bool_)
    prev_still[0] = since_us is not None
    prev_still[1:] = still[:-1]
    starts = np.where(still & (brk | ~prev_still), t_us, -1)
    if since_us is not None and still[0] and not brk[0]:
        starts[0] = since_us
    idx = np.where(starts >= 0, np.arange(n), -1)
    np.maximum.accumulate(idx, out=idx)
    run = starts[np.maximum(idx, 0)]
    return np.where(still & (idx >= 0), run, -1)


def _offset_path(o0: npt.NDArray[np.float64], z: npt.NDArray[np.float64],
                 a: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """o[k] for k = 0..n (o[0] = o0, (n + 1, k)): o[k+1] = o[k] + a[k] (z[k] - o[k]), in
    closed form o[k] = P[k] (o0 + sum_{j<k} a[j] z[j] / P[j+1]), P[k] = prod_{j<k} (1 - a[j]),
    over stretches short enough for P not to underflow."""
    n = z.shape[0]
    out = np.empty((n + 1, o0.shape[0]))
    out[0] = o0
    pos = 0
    while pos < n:
        decay = np.cumsum(-np.log1p(-np.minimum(a[pos:], 0.5)))
        end = pos + max(int(np.searchsorted(decay, _MAX_DECAY)), 1)
        p = np.exp(-decay[: end - pos])[:, None]  # P[j+1] / P[pos], j = pos..end-1
        acc = np.cumsum(a[pos:end, None] * z[pos:end] / p, axis=0)
        out[pos + 1 : end + 1] = p * (out[pos] + acc)
        pos = end
    return out


#: guessed offset paths tried per stretch before the agreeing prefix is committed
_PASSES = 3
#: up to this many samples a plain Python loop beats numpy's per-call overhead (one wake-up of a
#: 1 kHz serial input); the same recursion, so the same numbers up to rounding
_SMALL = 16
#: a vectorised stretch that commits fewer samples than this hands the next 4 x ``_SMALL`` to the
#: plain loop: decisions that keep flipping cost a bounded amount, not a pass per sample
_MIN_STEP = _SMALL


def _loop(settings: RuntimeBiasSettings, o: list[float], since: int | None, last: int | None,
          t_us: npt.NDArray[np.int64], z_rad_s: npt.NDArray[np.float64], usable: npt.NDArray[np.bool_]
          ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], list[float], int | None, int | None]:
    """The recursion sample by sample: (the offset before each sample (n, k), where it learned,
    and the offset, still-run start and last time after them)."""
    n, k = z_rad_s.shape
    thr = settings.stationary_threshold_dps * RAD_PER_DEG
    period_us = int(round(settings.stationary_period_s * 1e6))
    gain = 2.0 * math.pi * settings.cutoff_hz * 1e-6
    before = np.empty((n, k))
    learning = np.zeros(n, np.bool_)
    zs, us, ts = z_rad_s.tolist(), usable.tolist(), t_us.tolist()
    for i in range(n):
        ti, zi = ts[i], zs[i]
        before[i] = o
        brk = last is None or ti - last > period_us
        dt = 0 if last is None else ti - last
        last = ti
        if not (all(us[i]) and all(abs(zi[a] - o[a]) <= thr for a in range(k))):
            since = None
            continue
        if brk or since is None:
            since = ti
        if ti - since >= period_us:
            c = min(gain * dt, 0.5)
            o = [o[a] + c * (zi[a] - o[a]) for a in range(k)]
            learning[i] = True
    return before, learning, o, since, last


def _update_small(settings: RuntimeBiasSettings, state: RuntimeBiasState, t_us: npt.NDArray[np.int64],
                  z_rad_s: npt.NDArray[np.float64], usable: npt.NDArray[np.bool_]
                  ) -> tuple[RuntimeBiasOutput, RuntimeBiasState]:
    """:func:`update` sample by sample (a few samples)."""
    before, learning, o, since, last = _loop(settings, state.offset_rad_s.tolist(), state.still_since_us,
                                             state.last_t_us, t_us, z_rad_s, usable)
    bound = settings.max_offset_dps * RAD_PER_DEG
    bias = np.clip(before, state.initial_rad_s - bound, state.initial_rad_s + bound)
    rate = np.where(usable, z_rad_s - bias, np.nan)
    new_state = RuntimeBiasState(np.array(o, np.float64), state.initial_rad_s, since, last,
                                 state.learned + int(np.count_nonzero(learning)))
    return RuntimeBiasOutput(rate, bias, learning), new_state


def update(settings: RuntimeBiasSettings, state: RuntimeBiasState, t_us: npt.NDArray[np.int64],
           z_rad_s: npt.NDArray[np.float64], usable: npt.NDArray[np.bool_]
           ) -> tuple[RuntimeBiasOutput, RuntimeBiasState]:
    """Run samples ``t_us`` (n,, strictly increasing us), ``z_rad_s`` (n, k) with ``usable``
    (n, k) through the estimator: each sample is corrected by the offset known before it
    (bounded: :meth:`RuntimeBiasState.applied_rad_s`), then the offset moves by
    2 pi ``cutoff_hz`` dt (z - offset) where the sample is still (every axis of z - offset
    within the threshold) and its still run has lasted ``stationary_period_s``.  Returns the
    output and the new state (``state`` is not changed)."""
    n = t_us.shape[0]
    k = state.offset_rad_s.shape[0]
    if z_rad_s.shape != (n, k) or usable.shape != (n, k):
        raise ValueError(f"runtime bias: want ({n}, {k}) rates and usable flags, got {z_rad_s.shape}, {usable.shape}")
    if 0 < n <= _SMALL:
        return _update_small(settings, state, t_us, z_rad_s, usable)
    thr = settings.stationary_threshold_dps * RAD_PER_DEG
    period_us = int(round(settings.stationary_period_s * 1e6))
    z = np.where(usable, z_rad_s, 0.0)
    ok = np.asarray(usable.all(axis=1), np.bool_)
    dt_us = np.empty(n, np.int64)
    brk = np.empty(n, np.bool_)
    if n:
        dt_us[0] = 0 if state.last_t_us is None else t_us[0] - state.last_t_us
        dt_us[1:] = t_us[1:] - t_us[:-1]
        brk[:] = dt_us > period_us
        brk[0] |= state.last_t_us is None
    coef = np.minimum(2.0 * math.pi * settings.cutoff_hz * dt_us * 1e-6, 0.5)
    offsets = np.empty((n + 1, k))
    learning = np.zeros(n, np.bool_)
    o = state.offset_rad_s.copy()
    since = state.still_since_us
    offsets[0] = o
    pos = 0
    while pos < n:
        zs, ts = z[pos:], t_us[pos:]
        base: npt.NDArray[np.float64] = np.broadcast_to(o, zs.shape)
        for _ in range(_PASSES):  # decide along a guessed path, compute the path, check the decisions
            still = ok[pos:] & np.asarray((np.abs(zs - base) <= thr).all(axis=1), np.bool_)
            starts = _run_starts(still, brk[pos:], ts, since)
            learn = (starts >= 0) & (ts - starts >= period_us)
            path = _offset_path(o, zs, np.where(learn, coef[pos:], 0.0))
            base = path[:-1]
            bad = np.flatnonzero((ok[pos:] & (np.abs(zs - base) <= thr).all(axis=1)) != still)
            if not bad.size:
                break
        # the decisions before the first contradicted one made the path up to it: commit those
        # (at least one: the first sample is decided with the true offset)
        m = int(bad[0]) if bad.size else zs.shape[0]
        if m < _MIN_STEP and zs.shape[0] > _SMALL:  # decisions that keep flipping: the next few one by one
            j = min(pos + 4 * _SMALL, n)
            last = int(t_us[pos - 1]) if pos else state.last_t_us
            before, learned, o_list, since, _ = _loop(settings, o.tolist(), since, last, t_us[pos:j], z[pos:j],
                                                      usable[pos:j])
            offsets[pos + 1 : j] = before[1:]
            o = np.array(o_list, np.float64)
            offsets[j] = o
            learning[pos:j] = learned
            pos = j
            continue
        offsets[pos + 1 : pos + m + 1] = path[1 : m + 1]
        learning[pos : pos + m] = learn[:m]
        since = int(starts[m - 1]) if starts[m - 1] >= 0 else None
        o = path[m].copy()
        pos += m
    bound = settings.max_offset_dps * RAD_PER_DEG
    applied = np.clip(offsets[:-1], state.initial_rad_s - bound, state.initial_rad_s + bound)
    rate = np.where(usable, z_rad_s - applied, np.nan)
    new_state = RuntimeBiasState(o, state.initial_rad_s, since, int(t_us[-1]) if n else state.last_t_us,
                                 state.learned + int(np.count_nonzero(learning)))
    return RuntimeBiasOutput(rate, applied, learning), new_state
