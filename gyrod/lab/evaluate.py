"""Scoring harness: every method on real static gyro noise plus a synthetic true rate.

A *trial* is real recorded static noise (bias included) of one axis plus a synthetic truth.
Every trial starts with ``STILL_S`` seconds of still data that each method may use for its
start-up (bias, identification); the rest is scored.  Everything is seeded and deterministic.

Scenarios (:func:`make_truth`), truth in deg/s:

``static``     zero rate;
``steps``      +5, -20, +50, -5, +20, -50 deg/s for 30 s each, every step after a 60 s rest;
``rot0.5``     constant 0.5 deg/s from the start of the scored part; ``rot0.1`` likewise 0.1;
``sin0.2``     10 deg/s sine at 0.2 Hz; ``sin2`` at 2 Hz;
``vehicle``    band-limited (0-3 Hz) random rate of ~15 deg/s RMS in bouts of 10-60 s,
               separated by 30-120 s rests, each bout faded in and out over 0.5 s.

Field scenarios (:data:`FIELD_SCENARIOS`, ``gyrod evaluate --field``): ``knock`` (a 15 deg/s
half-sine of 5 samples every 60 s), ``vibF`` (a 1 deg/s line at F Hz from the scored part on;
vibration is real rotation, so the truth holds it), ``vib-power-on`` (a 1 deg/s 12 Hz line
from the first sample, in the warm-up too), ``vib-broadband`` (0.7 deg/s RMS, 10-40 Hz).

Metrics (:func:`score`), all in deg/s unless named otherwise, over the scored part:
RMS error, max error, mean error over the last 10 minutes, gain (least-squares slope of
output on truth where the truth moves), delay (ms, lag of the best cross-correlation of
output and truth, parabolic sub-sample interpolation; NaN for a constant truth), overlapping
Allan deviation of the error at 1, 10, 100 s, and the output variance (the paper's figure of
merit, (deg/s)^2).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

from gyrod.analysis.allan import overlapping_adev
from gyrod.errors import InputError
from gyrod.estimators.filtering import AxisMethod, AxisOutput, BoolArray, FloatArray
from gyrod.samples import AXES, DEG_PER_RAD, RAD_PER_DEG

STILL_S = 60.0
SCORED_S = 840.0
DEFAULT_NOISE = "adis16405/imu1_gyro_first60min_100hz.csv"
SCENARIOS = ("static", "steps", "rot0.5", "rot0.1", "sin0.2", "sin2", "vehicle")
#: outside the lab protocol (``gyrod evaluate --field``): knocks, vibration lines, vibration from
#: power-on, broadband vibration
FIELD_SCENARIOS = ("knock", "vib5", "vib8", "vib13", "vib20", "vib45", "vib-power-on", "vib-broadband")
MOVE_EPS_DPS = 1e-9
ADEV_TAUS_S = (1.0, 10.0, 100.0)

Factory = Callable[..., AxisMethod]


def shared_data_dir() -> Path:
    """``$GYROD_SHARED_DATA`` or ``../shared/data`` beside the repository checkout."""
    env = os.environ.get("GYROD_SHARED_DATA")
    if env:
        return Path(env)
    checkout = Path(__file__).resolve().parents[2]  # gyrod/lab/evaluate.py -> the checkout
    return checkout.parent / "shared" / "data"


def default_noise_path() -> Path:
    """The default noise log; :class:`InputError` naming where it was looked for if absent."""
    p = shared_data_dir() / DEFAULT_NOISE
    if not p.is_file():
        raise InputError(str(p), "default noise recording not found: pass --noise LOG or set "
                         "GYROD_SHARED_DATA to the folder holding adis16405/")
    return p


# ---------------------------------------------------------------------------- scenarios


def make_truth(scenario: str, n: int, rate_hz: float, seed: int = 0) -> FloatArray:
    """True rate (deg/s) of ``scenario`` for ``n`` samples; the first ``STILL_S`` are zero."""
    fs = rate_hz
    t = np.arange(n) / fs
    n0 = int(round(STILL_S * fs))
    truth = np.zeros(n)
    ts = t[n0:] - t[n0] if n > n0 else np.zeros(0)
    if scenario == "static":
        pass
    elif scenario == "steps":
        k = n0
        for amp in (5.0, -20.0, 50.0, -5.0, 20.0, -50.0):
            k += int(round(60.0 * fs))
            truth[k : min(n, k + int(round(30.0 * fs)))] = amp
            k += int(round(30.0 * fs))
    elif scenario.startswith("rot"):
        truth[n0:] = float(scenario[3:])
    elif scenario.startswith("sin"):
        f = float(scenario[3:])
        truth[n0:] = 10.0 * np.sin(2.0 * np.pi * f * ts)
    elif scenario == "vehicle":
        rng = np.random.default_rng(1000 + seed)
        sos = signal.butter(6, 3.0, fs=fs, output="sos")
        k = n0 + int(round(rng.uniform(30.0, 120.0) * fs))
        ramp = int(round(0.5 * fs))
        while k < n:
            m = int(round(rng.uniform(10.0, 60.0) * fs))
            pad = int(4 * fs)
            x = signal.sosfiltfilt(sos, rng.standard_normal(m + 2 * pad))[pad : pad + m]
            x *= 15.0 / np.sqrt(np.mean(x**2))
            win = np.ones(m)
            fade = 0.5 - 0.5 * np.cos(np.pi * np.arange(ramp) / ramp)
            win[:ramp] = fade
            win[-ramp:] = fade[::-1]
            seg = x * win
            truth[k : min(n, k + m)] = seg[: max(0, min(n, k + m) - k)]
            k += m + int(round(rng.uniform(30.0, 120.0) * fs))
    elif scenario == "knock":  # 5 samples of a 15 deg/s half-sine every 60 s on a still sensor
        knock = 15.0 * np.sin(np.pi * (np.arange(5) + 0.5) / 5)
        for k in range(n0 + int(10 * fs), n - 5, int(60 * fs)):
            truth[k : k + 5] = knock
    elif scenario.startswith("vib") and scenario[3:].replace(".", "").isdigit():
        truth[n0:] = np.sin(2.0 * np.pi * float(scenario[3:]) * ts)  # a 1 deg/s line from STILL_S
    elif scenario == "vib-power-on":  # engine on from power-on: a 1 deg/s 12 Hz line, warm-up included
        truth[:] = np.sin(2.0 * np.pi * 12.0 * t + 0.3)
    elif scenario == "vib-broadband":  # 0.7 deg/s RMS of 10-40 Hz band-limited vibration from STILL_S
        rng = np.random.default_rng(2000 + seed)
        hi = min(40.0, 0.45 * fs)
        sos = signal.butter(4, [min(10.0, 0.5 * hi), hi], btype="band", fs=fs, output="sos")
        x = signal.sosfilt(sos, rng.standard_normal(n))
        truth[n0:] = (x * 0.7 / np.std(x))[n0:]
    else:
        raise ValueError(f"unknown scenario {scenario!r} (want one of {', '.join(SCENARIOS + FIELD_SCENARIOS)})")
    return truth


# ---------------------------------------------------------------------------- metrics


def _lag_limit(a: FloatArray, max_lag: int) -> int:
    """``max_lag``, or less than half the truth's period where the truth (de-meaned) repeats
    within it: a line's cross-correlation peaks once per period, and the search must not
    pick the next period's peak (a 5 Hz line output in phase would read 200 ms late)."""
    n = a.size
    r = np.array([float(np.dot(a[: n - lag], a[lag:])) for lag in range(max_lag + 1)])  # autocorrelation
    below = np.flatnonzero(r[1:] <= 0.5 * r[0])  # off the zero-lag peak
    if not below.size:
        return max_lag
    repeat = np.flatnonzero(r[below[0] + 2 :] > 0.8 * r[0])  # a later peak: a periodic truth
    return max(1, (int(repeat[0]) + int(below[0]) + 2) // 2) if repeat.size else max_lag


def _delay_ms(out: FloatArray, truth: FloatArray, rate_hz: float, max_lag: int = 25) -> float:
    """Lag (ms) maximising the cross-correlation of ``out`` with ``truth``; positive = late.
    The search is within +-``max_lag`` samples, or +- half a period for a periodic truth."""
    a = truth - truth.mean()
    b = out - out.mean()
    if not np.any(np.abs(a) > 1e-12):
        return math.nan
    n = a.size
    max_lag = _lag_limit(a, max_lag)
    lags = np.arange(-max_lag, max_lag + 1)
    c = np.array([np.dot(a[: n - lag], b[lag:]) if lag >= 0 else np.dot(a[-lag:], b[: n + lag])
                  for lag in lags])
    i = int(np.argmax(c))
    if i == 0 or i == lags.size - 1:
        return float(lags[i]) * 1e3 / rate_hz
    y0, y1, y2 = c[i - 1], c[i], c[i + 1]
    den = y0 - 2 * y1 + y2
    off = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return float(lags[i] + off) * 1e3 / rate_hz


def score(out_dps: FloatArray, truth_dps: FloatArray, rate_hz: float) -> dict[str, float]:
    """Metrics of one output against truth, both the scored part only, in deg/s."""
    e = out_dps - truth_dps
    fin = np.isfinite(e)
    e0 = np.where(fin, e, 0.0)
    last = int(round(600.0 * rate_hz))
    moving = np.abs(truth_dps) > MOVE_EPS_DPS
    res: dict[str, float] = {
        "rms": float(np.sqrt(np.mean(e0**2))),
        "max": float(np.max(np.abs(e0))),
        "mean_last10": float(np.mean(e0[-last:])),
        "out_var": float(np.var(np.where(fin, out_dps, 0.0))),
    }
    if moving.sum() > 10:
        tm = truth_dps[moving]
        om = np.where(fin, out_dps, 0.0)[moving]
        tc = tm - tm.mean()
        den = float(np.dot(tc, tc))
        res["gain"] = float(np.dot(tc, om - om.mean()) / den) if den > 1e-12 else float(
            np.mean(om) / np.mean(tm))
    else:
        res["gain"] = math.nan
    res["delay_ms"] = _delay_ms(np.where(fin, out_dps, 0.0), truth_dps, rate_hz)
    taus = np.array(ADEV_TAUS_S)
    taus_ok = taus[taus * rate_hz * 3 < e0.size]
    ad = {float(t): math.nan for t in taus}
    if taus_ok.size:
        t2, dev, _ = overlapping_adev(e0, rate_hz, taus_ok)
        for tt, d in zip(t2, dev, strict=False):
            ad[float(round(tt / (1.0 / rate_hz)) / rate_hz)] = float(d)
    for t in taus:
        res[f"adev_{t:g}s"] = ad.get(float(t), math.nan)
    return res


# ---------------------------------------------------------------------------- methods


class FusionBias:
    """xioTechnologies Fusion's run-time gyroscope bias correction (``imufusion.Bias``, test
    extra) on one axis, as a baseline: no warm-up at all; it averages the offset whenever the
    rate stays within its threshold (3 deg/s) for its period (3 s).  The still window is not
    used (Fusion needs none)."""

    name = "fusion"
    has_rest_decision = False

    def __init__(self, rate_hz: float) -> None:
        import imufusion

        settings = imufusion.BiasSettings()
        settings.sample_rate = float(rate_hz)
        self._bias = imufusion.Bias()
        self._bias.set_settings(settings)
        self._g = np.zeros(3)

    def process(self, z_rad_s: FloatArray, usable: BoolArray) -> AxisOutput:
        n = z_rad_s.shape[0]
        rate = np.full(n, np.nan)
        bias = np.empty(n)
        g = self._g
        upd = self._bias.update
        for k, (zk, ok) in enumerate(zip((z_rad_s * DEG_PER_RAD).tolist(), usable.tolist(), strict=True)):
            if ok and math.isfinite(zk):
                g[0] = zk
                rate[k] = float(upd(g)[0]) * RAD_PER_DEG
            bias[k] = float(self._bias.get_offset()[0]) * RAD_PER_DEG
        return AxisOutput(rate, bias, np.ones(n), np.full(n, np.nan), np.full(n, np.nan), np.zeros(n, np.bool_))

    # the rest of the AxisMethod contract: Fusion has no model to identify and no time model
    def skip(self, n_missing: int) -> None:
        del n_missing

    def restart(self) -> None:
        return None

    def fit(self, still_window_rad_s: FloatArray) -> None:
        del still_window_rad_s

    def swap(self, model: Any) -> None:
        del model

    def refit(self, still_window_rad_s: FloatArray) -> None:
        del still_window_rad_s

    def rebias(self, bias_rad_s: float) -> float:
        """Fusion finds the offset itself (no still window): nothing to take; returns 0."""
        del bias_rad_s
        return 0.0

    def get_state(self) -> dict[str, Any]:
        return {"name": self.name, "offset_dps": float(self._bias.get_offset()[0])}

    def set_state(self, state: dict[str, Any]) -> None:
        self._bias.set_offset(np.array([float(state["offset_dps"]), 0.0, 0.0]))


def fusion_available() -> bool:
    """imufusion (the Fusion baseline) is installed (it is in the test extra)."""
    import importlib.util

    return importlib.util.find_spec("imufusion") is not None


def baseline_methods() -> dict[str, Factory]:
    """The reference methods, by name (``fusion`` where imufusion is installed)."""
    from gyrod.estimators import baselines as bl

    def raw(w: FloatArray, fs: float) -> AxisMethod:
        m = bl.make_bias_removal(np.zeros(1), fs)  # raw: no bias removed
        m.name = "raw"
        return m

    meths: dict[str, Factory] = {"raw": raw, "bias": bl.make_bias_removal}
    for fc in (1.0, 5.0, 20.0):
        meths[f"pt1-{fc:g}"] = lambda w, fs, fc=fc: bl.make_pt1(w, fs, corner_hz=fc)
    for fc in (5.0, 20.0):
        meths[f"bw2-{fc:g}"] = lambda w, fs, fc=fc: bl.make_butterworth(w, fs, corner_hz=fc)
    if fusion_available():
        meths["fusion"] = lambda w, fs: FusionBias(fs)
    return meths


def all_methods(include_paper: bool = True) -> tuple[dict[str, Factory], list[str]]:
    """Baselines, the paper's methods (when ``gyrod.estimators.methods`` is present) and ``ms-rate``.
    Returns the factories and notes on what could not be loaded."""
    from gyrod.estimators.ratekf import make_rate_filter

    meths = baseline_methods()
    notes: list[str] = []
    if include_paper:
        try:
            from gyrod.estimators.methods import make_method
        except ImportError as e:
            notes.append(f"paper's methods unavailable ({e})")
        else:
            for name in ("ar-skf", "ms-skf", "ms-fakf"):
                meths[name] = lambda w, fs, name=name: make_method(name, w, fs)
    meths["ms-rate"] = make_rate_filter
    return meths, notes


# ---------------------------------------------------------------------------- runner


@dataclass
class Trial:
    """One scenario on one noise segment: input and truth in deg/s."""

    scenario: str
    axis: str
    rate_hz: float
    z_dps: FloatArray
    truth_dps: FloatArray
    n_still: int


@dataclass
class Result:
    trial: Trial
    method: str
    out_dps: FloatArray
    moving: np.ndarray
    metrics: dict[str, float] = field(default_factory=dict)


def load_noise(path: str | Path | None) -> tuple[FloatArray, float, str]:
    """(n, 3) noise in deg/s, its sample rate and source name: any log type gyrod reads
    (CSV, tlog, ULog, DataFlash .BIN), recognised from its content."""
    from gyrod.replay import load_noise_dps

    return load_noise_dps(default_noise_path() if path is None else Path(path))


def split_noise(noise_dps: FloatArray, part: str) -> FloatArray:
    """``tune``: the first half of the record; ``heldout``: the second half; ``all``."""
    h = noise_dps.shape[0] // 2
    if part == "tune":
        return noise_dps[:h]
    if part == "heldout":
        return noise_dps[h:]
    if part == "all":
        return noise_dps
    raise ValueError(f"part must be tune, heldout or all, not {part!r}")


def make_trials(noise_dps: FloatArray, rate_hz: float, axes: list[str], scenarios: list[str],
                scored_s: float = SCORED_S, seed: int = 0) -> list[Trial]:
    """Trials of ``STILL_S + scored_s`` seconds from the start of ``noise_dps`` (n, 3)."""
    n_still = int(round(STILL_S * rate_hz))
    n = n_still + int(round(scored_s * rate_hz))
    if noise_dps.shape[0] < n:
        raise InputError("noise", f"needs {n} samples for {STILL_S + scored_s:g} s trials, "
                         f"has {noise_dps.shape[0]}")
    trials = []
    for ax in axes:
        z0 = noise_dps[:n, AXES.index(ax)]
        for sc in scenarios:
            truth = make_truth(sc, n, rate_hz, seed)
            trials.append(Trial(sc, ax, rate_hz, z0 + truth, truth, n_still))
    return trials


def run_method(factory: Factory, trial: Trial, block: int = 0) -> tuple[FloatArray, np.ndarray]:
    """Build from the still window, run the whole trial (blocks of ``block`` samples, 0 = one
    block), return the output (deg/s) and the moving flags."""
    z = trial.z_dps * RAD_PER_DEG
    m = factory(z[: trial.n_still], trial.rate_hz)
    usable = np.isfinite(z)
    if block <= 0:
        o = m.process(z, usable)
        return o.rate_rad_s * DEG_PER_RAD, o.moving
    outs = []
    movs = []
    for i in range(0, z.size, block):
        o = m.process(z[i : i + block], usable[i : i + block])
        outs.append(o.rate_rad_s)
        movs.append(o.moving)
    return np.concatenate(outs) * DEG_PER_RAD, np.concatenate(movs)


def evaluate(trials: list[Trial], methods: dict[str, Factory],
             progress: Callable[[int], None] | None = None) -> list[Result]:
    """Run every method on every trial and score the scored part."""
    results = []
    done = 0
    for tr in trials:
        for name, fac in methods.items():
            out, mov = run_method(fac, tr)
            s = slice(tr.n_still, None)
            met = score(out[s], tr.truth_dps[s], tr.rate_hz)
            results.append(Result(tr, name, out, mov, met))
            done += 1
            if progress is not None:
                progress(done)
    return results


def summarize(results: list[Result]) -> dict[str, Any]:
    """Metrics averaged over axes: {method: {scenario: {metric: value}}} (RMS combined as RMS)."""
    acc: dict[str, dict[str, list[dict[str, float]]]] = {}
    for r in results:
        acc.setdefault(r.method, {}).setdefault(r.trial.scenario, []).append(r.metrics)
    summary: dict[str, Any] = {}
    for meth, by_sc in acc.items():
        summary[meth] = {}
        for sc, mets in by_sc.items():
            keys = mets[0].keys()
            agg = {}
            for k in keys:
                vals = np.array([m[k] for m in mets])
                if k == "rms":
                    agg[k] = float(np.sqrt(np.mean(vals**2)))
                elif k == "max":
                    agg[k] = float(np.max(vals))
                else:
                    agg[k] = float(np.mean(vals)) if np.all(np.isfinite(vals)) else math.nan
            summary[meth][sc] = agg
    return summary


def slow_turn_floor(noise_dps: FloatArray, rate_hz: float, axes: list[str],
                    rates_dps: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2),
                    settle_s: float = 60.0, factory: Factory | None = None) -> dict[str, Any]:
    """For constant turns of each rate: ms-rate's gain (mean output / truth) from ``settle_s``
    after onset to the end, and the time the turn was first flagged as motion (s)."""
    from gyrod.estimators.ratekf import make_rate_filter

    fac = factory or make_rate_filter
    n_still = int(round(STILL_S * rate_hz))
    n = n_still + int(round(300.0 * rate_hz))
    out: dict[str, Any] = {}
    for rate in rates_dps:
        gains = []
        det = []
        for ax in axes:
            truth = np.zeros(n)
            truth[n_still:] = rate
            tr = Trial(f"rot{rate:g}", ax, rate_hz, noise_dps[:n, AXES.index(ax)] + truth, truth,
                       n_still)
            o, mov = run_method(fac, tr)
            k = n_still + int(round(settle_s * rate_hz))
            gains.append(float(np.mean(o[k:]) / rate))
            idx = np.flatnonzero(mov[n_still:])
            det.append(float(idx[0] / rate_hz) if idx.size else math.nan)
        out[f"{rate:g}"] = {"gain_after_settle": gains, "first_motion_s": det}
    return out


def format_table(summary: dict[str, Any], scenarios: list[str]) -> list[str]:
    """Text table: rows methods, columns scenarios, each cell 'rms gain delay'."""
    lines = []
    head = f"{'method':<9}" + "".join(f"{sc:>22}" for sc in scenarios)
    lines.append("RMS error deg/s | gain | delay ms, per scenario")
    lines.append(head)
    for meth, by_sc in summary.items():
        cells = []
        for sc in scenarios:
            m = by_sc.get(sc)
            if m is None:
                cells.append(f"{'-':>22}")
                continue
            g = "   -  " if not math.isfinite(m["gain"]) else f"{m['gain']:6.3f}"
            d = "   -  " if not math.isfinite(m["delay_ms"]) else f"{m['delay_ms']:6.1f}"
            cells.append(f"{m['rms']:8.3f} {g} {d}")
        lines.append(f"{meth:<9}" + "".join(cells))
    if "static" in scenarios:
        lines.append("")
        lines.append("static: output variance (deg/s)^2 (the paper's figure) and error ADEV 1/10/100 s")
        for meth, by_sc in summary.items():
            m = by_sc.get("static")
            if m:
                lines.append(f"{meth:<9} {m['out_var']:10.3g}   {m['adev_1s']:9.3g} "
                             f"{m['adev_10s']:9.3g} {m['adev_100s']:9.3g}")
    return lines
