"""The paper's Tables 1, 3 and 4 on a log, plus what the paper never reported: each
method's DC gain and lag on a known rate overlay.

Protocol (offline, as the paper does it): the model is identified from the whole record
(it is static), every method filters the whole record, and the variance of its output
is Table 3.  Table 4 is the five IEEE 952 terms of the output's Allan deviation.

Gain and lag: the same method, identified on the unmodified record, filters the record
plus a known true rate u(t) and the record alone; since the noise is common to both runs,
the difference d = out(z + u) - out(z) is the method's response to u alone.

* ``dc_gain``: u is a 10 deg/s step at the record's midpoint; gain = mean(d) / 10 over
  the last quarter of the record (the settled response).
* ``lag_s``: u is band-limited random motion (white noise, zero-phase low-passed at
  rate/20, 10 deg/s rms); lag = the delay of the best cross-correlation of d with u,
  refined by a parabola through the peak.

``ms-skf-banded`` is the paper's way to its 0.0096: each reconstructed band filtered by
its own AR(2) Kalman filter (R = that band's variance) and the outputs summed.  It needs
the whole record's wavelet decomposition (future samples), so it is reported, not
offered as a streaming method.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal

from gyrod.analysis.allan import NoiseFit, allan_deviation, fit_noise_terms
from gyrod.estimators.filtering import FloatArray
from gyrod.estimators.identify import BAND_NAMES, MultiscaleModel, decompose, identify
from gyrod.estimators.kalman import AlphaMode
from gyrod.estimators.methods import make_method
from gyrod.estimators.paper import KalmanMethod
from gyrod.samples import DEG_PER_RAD

COMPARED = ("raw", "ar-skf", "ms-skf", "ms-fakf", "ms-skf-banded")
STEP_DPS = 10.0
MOTION_RMS_DPS = 10.0

#: the paper's figures, (deg/s)^2 and its garbled Table 4 units, for side-by-side printing
PAPER_TABLE1 = {"raw": 0.0694, "A4": 0.0056, "D4": 0.0053, "D3": 0.0101, "D2": 0.0196, "D1": 0.0368}
PAPER_TABLE3 = {"raw": 0.0694, "ar-skf": 0.0202, "ms-skf": 0.0096, "ms-fakf": 0.0027}
PAPER_TABLE4 = {"before": {"R": 0, "K": 2.75, "B": 1.42, "N": 0.035, "Q": 1.53},
                "after": {"R": 0, "K": 1.8, "B": 0.99, "N": 0.0097, "Q": 0.41}}


@dataclass(frozen=True, slots=True)
class MethodResult:
    """One method's row: output variance (deg/s)^2, DC gain, lag (s), Allan fit."""

    variance_dps2: float
    dc_gain: float
    lag_s: float
    allan: NoiseFit
    causal: bool


@dataclass(frozen=True, slots=True)
class Comparison:
    source: str
    axis: str
    rate_hz: float
    samples: int
    model: MultiscaleModel
    band_variance_dps2: dict[str, float]
    methods: dict[str, MethodResult]

    def to_dict(self) -> dict[str, Any]:
        """The ``gyrod compare --json`` object (units under ``"units"``)."""
        return {
            "log": self.source,
            "axis": self.axis,
            "rate_hz": self.rate_hz,
            "samples": self.samples,
            "bands": {**self.band_variance_dps2, "sum_error": self.model.sum_error * DEG_PER_RAD},
            "model": {
                "mean": self.model.mean * DEG_PER_RAD,
                "R": self.model.R * DEG_PER_RAD**2,
                "bands": {
                    b.name: {"a1": b.a1, "a2": b.a2, "q": b.q * DEG_PER_RAD**2,
                             "ljung_box_p": b.ljung_box_p, "stabilised": b.stabilised}
                    for b in self.model.bands
                },
            },
            "methods": {
                name: {
                    "variance": r.variance_dps2,
                    "dc_gain": r.dc_gain,
                    "lag_s": r.lag_s,
                    "causal": r.causal,
                    "allan": {t.symbol: t.conventional for t in r.allan.terms},
                    "allan_constrained": {t.symbol: t.constrained for t in r.allan.terms},
                }
                for name, r in self.methods.items()
            },
            "units": {
                "bands": "(deg/s)^2 (variance); sum_error deg/s",
                "model.mean": "deg/s",
                "model.R": "(deg/s)^2",
                "model.bands.q": "(deg/s)^2",
                "variance": "(deg/s)^2",
                "dc_gain": "output / true rate (1 = passes a rotation unchanged)",
                "lag_s": "s",
                "allan": {t.symbol: t.conventional_unit for t in next(iter(self.methods.values())).allan.terms},
            },
            "paper": {"table1": PAPER_TABLE1, "table3": PAPER_TABLE3, "table4": PAPER_TABLE4},
        }


def _banded(model: MultiscaleModel) -> Callable[[FloatArray], FloatArray]:
    """Offline per-band filtering and sum (``ms-skf-banded``): each band of the record's
    own decomposition through a one-band KF with R = that band's variance."""

    def run(z: FloatArray) -> FloatArray:
        parts = decompose(z - model.mean)
        total = np.zeros(z.shape[0])
        ok = np.ones(z.shape[0], np.bool_)
        for band in model.bands:
            single = MultiscaleModel(model.rate_hz, model.samples, 0.0, band.variance,
                                     band.variance, (band,))
            total += KalmanMethod(band.name, single, AlphaMode.FIXED, 2).process(parts[band.name], ok).rate_rad_s
        return total

    return run


def _runner(name: str, z: FloatArray, rate_hz: float, model: MultiscaleModel,
            alpha_mode: AlphaMode) -> Callable[[FloatArray], FloatArray]:
    """A function record -> output (rad/s) for method ``name`` identified on ``z``."""
    if name == "raw":
        return lambda x: x - model.mean
    if name == "ms-skf-banded":
        return _banded(model)

    def run(x: FloatArray) -> FloatArray:
        m = make_method(name, z, rate_hz, **({"alpha_mode": alpha_mode} if name == "ms-fakf" else {}))
        return np.asarray(m.process(x, np.ones(x.shape[0], np.bool_)).rate_rad_s)

    return run


def motion_overlay(n: int, rate_hz: float, seed: int = 20090201) -> FloatArray:
    """Band-limited random true rate, rad/s: white noise zero-phase low-passed at
    rate/20, scaled to ``MOTION_RMS_DPS`` rms.  Seeded."""
    rng = np.random.default_rng(seed)
    b, a = signal.butter(4, 0.1)  # cut-off at 0.1 x Nyquist = rate/20
    u = signal.filtfilt(b, a, rng.normal(size=n))
    return u * (MOTION_RMS_DPS / DEG_PER_RAD / np.std(u))


def best_lag_s(response: FloatArray, truth: FloatArray, rate_hz: float, max_lag: int) -> float:
    """Delay of ``response`` behind ``truth`` (s) at the best cross-correlation,
    parabolic sub-sample refinement."""
    lags = np.arange(-max_lag, max_lag + 1)
    n = truth.shape[0]
    c = np.array([
        float(np.dot(response[max(lag, 0): n + min(lag, 0)], truth[max(-lag, 0): n - max(lag, 0)]))
        for lag in lags
    ])
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.shape[0] - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den != 0 else 0.0
    return float((lags[i] + frac) / rate_hz)


def compare(z_rad_s: FloatArray, rate_hz: float, *, source: str = "", axis: str = "x",
            alpha_mode: AlphaMode = AlphaMode.NOMINAL,
            progress: Callable[[float], None] | None = None) -> Comparison:
    """Run every compared method on one axis of a static record (rad/s); ``alpha_mode``
    is the reading of the fuzzy weight used by ``ms-fakf``."""
    z = np.ascontiguousarray(z_rad_s, np.float64)
    n = z.shape[0]
    model = identify(z, rate_hz)
    parts = decompose(z - model.mean)
    band_var = {"raw": float(np.var(z) * DEG_PER_RAD**2)}
    band_var.update({name: float(np.var(parts[name]) * DEG_PER_RAD**2) for name in reversed(BAND_NAMES)})
    step = np.where(np.arange(n) >= n // 2, STEP_DPS / DEG_PER_RAD, 0.0)
    motion = motion_overlay(n, rate_hz)
    settled = slice(n - n // 4, n)
    results: dict[str, MethodResult] = {}
    for i, name in enumerate(COMPARED):
        run = _runner(name, z, rate_hz, model, alpha_mode)
        base = run(z)
        gain = float(np.mean((run(z + step) - base)[settled]) / (STEP_DPS / DEG_PER_RAD))
        lag = best_lag_s(run(z + motion) - base, motion, rate_hz, max_lag=int(5 * rate_hz))
        out_dps = base * DEG_PER_RAD
        fit = fit_noise_terms(allan_deviation(out_dps, rate_hz))
        results[name] = MethodResult(float(np.var(out_dps)), gain, lag, fit, name != "ms-skf-banded")
        if progress is not None:
            progress(i + 1)
    return Comparison(source, axis, rate_hz, n, model, band_var, results)
