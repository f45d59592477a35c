"""Field scenarios that need the whole pipeline: a warm-up that is not still, a short still
start, an outage and a process restart in the middle of motion.

Each trial is real static noise of every axis the noise log has (one, two or three; an
absent axis is a NaN column, the pipeline is told the present ones) plus the same synthetic
truth on each axis,
fed to :class:`gyrod.pipeline.Pipeline` in blocks (``BLOCK`` samples) with sensor time in
integer microseconds, exactly as the daemon feeds it; ``restart`` exports the pipeline's state
and starts a new one from it (what ``--state-file`` does across a process restart).  Methods
with no warm-up of their own (raw, Fusion's bias correction) run on the same samples directly.

Scenarios (truth in deg/s, t in s from the first sample; total ``DURATION_S``):

``warmup-motion``  a 10 deg/s turn at 20-40 s (inside the default 60 s warm-up), then a
                   5 deg/s turn at 300-330 s; the event window is that turn.
``short-still``    still for 25 s only, then vehicle-like bouts (as ``vehicle`` in
                   :mod:`gyrod.lab.evaluate`); the event window is everything after 25 s.
``outage``         a bout of 2 deg/s + a 3 deg/s, 0.5 Hz sine at 200-300 s; samples of
                   240-250 s never arrive (cable, USB reset); the event window is 250-255 s.
``restart``        the same bout; the process stops at 240 s and restarts at 250 s from its
                   saved state; the event window is 250-255 s.
``airborne``       always airborne: coloured hover motion from the first sample, no rests:
                   per axis band-limited noise of 0.5-5 Hz (2nd-order Butterworth band-pass)
                   of 1-5 deg/s RMS (drawn per axis, seeded), its level wandering by +-50 %
                   over tens of seconds; a different truth on each axis; the event window
                   is the whole record.
``host-timestamps`` the outage's bout without the outage, the samples stamped on arrival by
                   a host that reads in bursts (the true rate 100 Hz; bursts of samples
                   1.3-2 ms apart, pauses of 10-250 ms between reads, seeded, as the MPU6050
                   logs in ../shared/data); the event window is the bout (200-300 s).
``telemetry-2hz``  the record decimated to 2 Hz (every rate_hz / 2-th sample, as RAW_IMU
                   telemetry sends instantaneous samples: noise and motion alias); truth a
                   5 deg/s turn at 200-230 s and a 3 deg/s, 0.1 Hz sine at 300-360 s; the
                   event window is 200-360 s.

Metrics per axis: ``rms`` (deg/s, over samples that have an output from the end of the still
start on), ``missing`` (fraction of arrived samples there without output: warm-up, re-warm-up),
``gain`` (least-squares slope of output on truth in the event window; a missing output counts
as 0 there, so a daemon that says nothing gets gain 0, not a pass), ``gain_output`` (the same
slope over the event-window samples that have an output only), ``still`` (fraction of the
scored samples the method flagged STILL on that axis: its output is exactly 0 there; 0 for
methods without a rest decision).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from gyrod.errors import InputError
from gyrod.estimators.filtering import FloatArray
from gyrod.samples import ALL_AXES, AXES, DEG_PER_RAD, RAD_PER_DEG, SampleBlock, SampleFlag

PIPELINE_SCENARIOS = ("warmup-motion", "short-still", "outage", "restart")
#: scenarios of moving vehicles and real input streams (also in ``gyrod evaluate --field``)
STREAM_SCENARIOS = ("airborne", "host-timestamps", "telemetry-2hz")
TELEMETRY_HZ = 2.0
DURATION_S = 420.0
BLOCK = 100
PIPELINE_METHODS = ("none", "ms-fakf", "ms-rate")  # through the pipeline, warm-up included


@dataclass(frozen=True)
class FieldTrial:
    """Truth (n,) deg/s (the same on every axis) or (n, 3) (one per axis), the samples that
    never arrive, the restart point, the event window and where scoring starts (samples);
    ``t_us``: the sensor times the pipeline sees (None: regular at the trial's rate);
    ``step``: the trial takes every step-th sample of the noise record (its rate is the
    record's / step)."""

    scenario: str
    truth_dps: FloatArray
    lost: slice | None
    restart_at: int | None
    event: slice
    scored_from: int
    t_us: npt.NDArray[np.int64] | None = None
    step: int = 1

    def axis_truth(self, a: int) -> FloatArray:
        """The truth of axis ``a`` (deg/s)."""
        return self.truth_dps if self.truth_dps.ndim == 1 else self.truth_dps[:, a]


def hover_truth(n: int, rate_hz: float, seed: int, rms_dps: float | None = None) -> FloatArray:
    """(n, 3) deg/s of coloured hover motion (the ``airborne`` scenario): per axis 0.5-5 Hz
    band-limited noise of an RMS drawn from 1-5 deg/s (``rms_dps``: that RMS on every axis),
    its level modulated by +-50 % with a random envelope below 0.05 Hz."""
    from scipy import signal

    rng = np.random.default_rng(3000 + seed)
    hi = min(5.0, 0.45 * rate_hz)
    sos = signal.butter(2, [0.5, hi], btype="band", fs=rate_hz, output="sos")
    slow = signal.butter(2, 0.05, fs=rate_hz, output="sos")
    pad = int(20 * rate_hz)
    out = np.empty((n, 3))
    for a in range(3):
        x = signal.sosfilt(sos, rng.standard_normal(n + pad))[pad:]
        env = signal.sosfilt(slow, rng.standard_normal(n + 4 * pad))[4 * pad :]
        env = 1.0 + 0.5 * np.tanh(env / max(float(np.std(env)), 1e-12))
        x = x * env
        level = rng.uniform(1.0, 5.0)
        out[:, a] = x * (level if rms_dps is None else rms_dps) / float(np.sqrt(np.mean(x**2)))
    return out


def host_times_us(n: int, rate_hz: float, seed: int) -> npt.NDArray[np.int64]:
    """Arrival stamps (us, strictly increasing) of ``n`` samples produced at ``rate_hz`` and
    read by a host in bursts: a read every 10-250 ms (mostly short: exponential, mean 30 ms),
    each read stamping every sample produced since the last, 1.3-2 ms apart."""
    rng = np.random.default_rng(4000 + seed)
    made_us = np.arange(n) * (1e6 / rate_hz)
    out = np.empty(n, np.int64)
    i = 0
    read_us = 0.0
    last = -1
    while i < n:
        read_us += min(250e3, 10e3 + rng.exponential(20e3))
        j = int(np.searchsorted(made_us, read_us, side="right"))
        j = max(j, i + 1)
        k = j - i
        stamps = read_us + np.cumsum(rng.uniform(1300.0, 2000.0, k)) - 1300.0
        st = np.maximum(np.rint(stamps).astype(np.int64), last + 1 + np.arange(k))
        out[i:j] = st
        last = int(st[-1])
        read_us = max(read_us, float(last))
        i = j
    return out


def make_field_trial(scenario: str, rate_hz: float, seed: int = 0) -> FieldTrial:
    """The truth and events of ``scenario`` (see the module docstring)."""
    from gyrod.lab.evaluate import STILL_S, make_truth

    fs = rate_hz
    n = int(round(DURATION_S * fs))
    t = np.arange(n) / fs
    truth = np.zeros(n)

    def idx(s: float) -> int:
        return int(round(s * fs))

    if scenario == "warmup-motion":
        truth[(t >= 20) & (t < 40)] = 10.0
        truth[(t >= 300) & (t < 330)] = 5.0
        return FieldTrial(scenario, truth, None, None, slice(idx(300), idx(330)), idx(60))
    if scenario == "short-still":
        v = make_truth("vehicle", 2 * n, fs, seed)
        first = int(np.flatnonzero(v)[0])
        k = idx(25)
        truth[k:] = v[first : first + n - k]
        return FieldTrial(scenario, truth, None, None, slice(k, n), k)
    if scenario in ("outage", "restart"):
        bout = (t >= 200) & (t < 300)
        truth[bout] = 2.0 + 3.0 * np.sin(2 * np.pi * 0.5 * (t[bout] - 200))
        lost = slice(idx(240), idx(250))
        return FieldTrial(scenario, truth, lost, idx(240) if scenario == "restart" else None,
                          slice(idx(250), idx(255)), idx(STILL_S))
    if scenario == "airborne":
        return FieldTrial(scenario, hover_truth(n, fs, seed), None, None, slice(0, n), 0)
    if scenario == "host-timestamps":
        bout = (t >= 200) & (t < 300)
        truth[bout] = 2.0 + 3.0 * np.sin(2 * np.pi * 0.5 * (t[bout] - 200))
        return FieldTrial(scenario, truth, None, None, slice(idx(200), idx(300)), idx(STILL_S),
                          t_us=host_times_us(n, fs, seed))
    if scenario == "telemetry-2hz":
        step = max(1, int(round(fs / TELEMETRY_HZ)))
        fs2 = fs / step
        m = int(round(DURATION_S * fs2))
        t2 = np.arange(m) / fs2
        tr2 = np.zeros(m)
        tr2[(t2 >= 200) & (t2 < 230)] = 5.0
        sine = (t2 >= 300) & (t2 < 360)
        tr2[sine] = 3.0 * np.sin(2 * np.pi * 0.1 * (t2[sine] - 300))
        k0, k1 = int(round(200 * fs2)), int(round(360 * fs2))
        return FieldTrial(scenario, tr2, None, None, slice(k0, k1), int(round(STILL_S * fs2)), step=step)
    raise ValueError(f"unknown scenario {scenario!r} (want one of {', '.join(PIPELINE_SCENARIOS + STREAM_SCENARIOS)})")


def _blocks(z_rad_s: FloatArray, rate_hz: float, start: int, stop: int,
            axes: tuple[int, ...] = ALL_AXES, times_us: npt.NDArray[np.int64] | None = None,
            block: int = BLOCK) -> list[tuple[int, SampleBlock]]:
    out = []
    for i in range(start, stop, block):
        j = min(i + block, stop)
        t_us = np.rint(np.arange(i, j) * (1e6 / rate_hz)).astype(np.int64) if times_us is None else times_us[i:j]
        out.append((i, SampleBlock.build(t_us, z_rad_s[i:j], axes=axes)))
    return out


def present_axes(z_dps: FloatArray) -> tuple[int, ...]:
    """The axes of an (n, 3) record that hold data (an absent axis is NaN throughout)."""
    return tuple(a for a in ALL_AXES if np.isfinite(z_dps[:, a]).any())


def run_pipeline(method: str, z_dps: FloatArray, rate_hz: float, trial: FieldTrial) -> FloatArray:
    """Output (n, 3) deg/s of ``method`` through the pipeline; NaN where nothing was output
    (and throughout for an axis ``z_dps`` does not have)."""
    return run_pipeline_flags(method, z_dps, rate_hz, trial)[0]


def run_pipeline_flags(method: str, z_dps: FloatArray, rate_hz: float, trial: FieldTrial
                       ) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
    """:func:`run_pipeline` and the STILL flags (n, 3) of the output samples."""
    from gyrod.pipeline import Pipeline, PipelineSettings

    n = z_dps.shape[0]
    z = z_dps * RAD_PER_DEG
    axes = present_axes(z_dps)
    settings = PipelineSettings(method=method, refit_in_thread=False, axes=axes)
    out = np.full((n, 3), np.nan)
    still = np.zeros((n, 3), np.bool_)
    t_index: dict[int, int] = {}  # sensor time (us) -> sample index, to place outputs
    segments = [(0, n)] if trial.lost is None else [(0, trial.lost.start), (trial.lost.stop, n)]
    pipe = Pipeline(settings)
    try:
        for s0, s1 in segments:
            if trial.restart_at is not None and s0 == trial.lost.stop:  # type: ignore[union-attr]
                state = pipe.export_state()
                pipe.close()
                pipe = Pipeline(settings, saved=state)
            # a host that reads in bursts hands over a burst at a time (blocks of 1-8 samples)
            block = 4 if trial.t_us is not None else BLOCK
            for i, blk in _blocks(z, rate_hz, s0, s1, axes, trial.t_us, block):
                t_index.update(zip(blk.t_us.tolist(), range(i, i + len(blk)), strict=True))
                o = pipe.process(blk)
                if o is not None and len(o):
                    rows = np.array([t_index[t] for t in o.t_us.tolist()])
                    out[rows] = o.rate_rad_s * DEG_PER_RAD
                    for a in range(3):
                        still[rows, a] = (o.flags & np.uint32(SampleFlag.still(a))) != 0
    finally:
        pipe.close()
    return out, still


def run_direct(factory: Callable[..., Any], z_dps: FloatArray, rate_hz: float, trial: FieldTrial) -> FloatArray:
    """Output (n, 3) deg/s of a method with no warm-up of its own, on the samples that arrive
    (NaN throughout for an axis ``z_dps`` does not have); the factory gets the first
    ``STILL_S`` of arrived samples as its still window (bias removal takes their mean; raw and
    Fusion use none)."""
    from gyrod.lab.evaluate import STILL_S

    n = z_dps.shape[0]
    out = np.full((n, 3), np.nan)
    keep = np.ones(n, bool)
    if trial.lost is not None:
        keep[trial.lost] = False
    n_still = max(1, int(round(STILL_S * rate_hz)))
    for a in present_axes(z_dps):
        z = z_dps[keep, a] * RAD_PER_DEG
        m = factory(z[:n_still], rate_hz)
        out[keep, a] = m.process(z, np.ones(z.size, np.bool_)).rate_rad_s * DEG_PER_RAD
    return out


def score_field(out_dps: FloatArray, trial: FieldTrial, still: npt.NDArray[np.bool_] | None = None,
                axes: list[int] | None = None) -> list[dict[str, float]]:
    """Per-axis metrics (see the module docstring); ``still``: the STILL flags (n, k) of
    ``out_dps``'s k columns (None: no rest decision); ``axes``: the axis of each column (its
    truth; default 0..k-1)."""
    n = trial.truth_dps.shape[0]
    arrived = np.ones(n, bool)
    if trial.lost is not None:
        arrived[trial.lost] = False
    scored = arrived.copy()
    scored[: trial.scored_from] = False
    res = []
    cols = list(range(out_dps.shape[1])) if axes is None else axes
    for a, ax in enumerate(cols):
        o = out_dps[:, a]
        truth = trial.axis_truth(ax)
        has = np.isfinite(o)
        e = (o - truth)[scored & has]
        tr = truth[trial.event]
        he = has[trial.event]
        oe = np.where(he, o[trial.event], 0.0)
        st = 0.0 if still is None or not scored.any() else float(still[scored, a].mean())
        res.append({"rms": float(np.sqrt(np.mean(e**2))) if e.size else math.nan,
                    "missing": float(1.0 - has[scored].mean()) if scored.any() else math.nan,
                    "gain": _slope(oe, tr), "gain_output": _slope(oe[he], tr[he]) if he.any() else math.nan,
                    "still": st})
    return res


def _slope(out: FloatArray, truth: FloatArray) -> float:
    """Least-squares slope of ``out`` on ``truth`` (both de-meaned); for a constant truth the
    ratio of the means (NaN for a zero truth)."""
    tc = truth - truth.mean()
    den = float(np.dot(tc, tc))
    if den > 1e-12:
        return float(np.dot(tc, out - out.mean()) / den)
    return float(np.mean(out) / np.mean(truth)) if np.any(truth != 0) else math.nan


def evaluate_field(noise_dps: FloatArray, rate_hz: float, scenarios: list[str],
                   progress: Callable[[int], None] | None = None) -> dict[str, dict[str, list[dict[str, Any]]]]:
    """{scenario: {method: per-axis metrics}} for the pipeline methods, raw and (where
    installed) Fusion, on the first ``DURATION_S`` of ``noise_dps`` (n, 3; an axis the log does
    not have NaN throughout): the metrics of each present axis, in x, y, z order, each with
    its ``axis`` name."""
    from gyrod.estimators import baselines as bl
    from gyrod.lab.evaluate import FusionBias, fusion_available

    n = int(round(DURATION_S * rate_hz))
    if noise_dps.shape[0] < n or noise_dps.shape[1] != len(AXES):
        raise InputError("noise", f"field scenarios need {n} samples of 3 axes ({DURATION_S:g} s), "
                         f"have {noise_dps.shape[0]}")
    present = present_axes(noise_dps[:n])
    if not present:
        raise InputError("noise", "no axis of the noise record holds data")
    direct: dict[str, Callable[..., Any]] = {"raw": lambda w, fs: bl.make_bias_removal(np.zeros(1), fs),
                                             "bias": bl.make_bias_removal}
    if fusion_available():
        direct["fusion"] = lambda w, fs: FusionBias(fs)
    results: dict[str, dict[str, list[dict[str, Any]]]] = {}
    cols = list(present)

    def scored(out_dps: FloatArray, trial: FieldTrial, still: npt.NDArray[np.bool_] | None
               ) -> list[dict[str, Any]]:
        st = None if still is None else still[:, cols]
        got = score_field(out_dps[:, cols], trial, st, cols)
        return [{"axis": AXES[a], **m} for a, m in zip(present, got, strict=True)]

    done = 0
    for sc in scenarios:
        trial = make_field_trial(sc, rate_hz)
        fs = rate_hz / trial.step
        m = trial.truth_dps.shape[0]
        truth = trial.truth_dps if trial.truth_dps.ndim == 2 else trial.truth_dps[:, None]
        z = noise_dps[: m * trial.step : trial.step] + truth
        results[sc] = {}
        for name, fac in direct.items():
            results[sc][name] = scored(run_direct(fac, z, fs, trial), trial, None)
        for name in PIPELINE_METHODS:
            out, still = run_pipeline_flags(name, z, fs, trial)
            results[sc][name] = scored(out, trial, still)
            done += 1
            if progress is not None:
                progress(done)
    return results


def format_field(results: dict[str, dict[str, list[dict[str, Any]]]]) -> list[str]:
    """Text table: per scenario and method, RMS (pooled over axes), missing %, STILL %, gain
    per axis (a missing output counting 0) and the gain over the samples with output."""
    first = next((axes for by_m in results.values() for axes in by_m.values()), [])
    names = "/".join(str(a.get("axis", "?")) for a in first) or "x/y/z"
    lines = [f"pipeline scenarios: RMS error deg/s (samples with output) | no output % | STILL % | gain {names} "
             "in the event window (no output = 0) | the same over samples with output"]
    for sc, by_m in results.items():
        lines.append(f"{sc}")
        for m, axes in by_m.items():
            rms = math.sqrt(float(np.mean([a["rms"] ** 2 for a in axes])))
            miss = 100.0 * float(np.mean([a["missing"] for a in axes]))
            still = 100.0 * float(np.mean([a.get("still", 0.0) for a in axes]))
            gains = " ".join(f"{a['gain']:6.3f}" for a in axes)
            gout = " ".join(f"{a.get('gain_output', math.nan):6.3f}" for a in axes)
            lines.append(f"  {m:<8} {rms:7.3f}  {miss:5.1f} %  {still:5.1f} %  {gains}  | {gout}")
    return lines
