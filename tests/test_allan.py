"""Allan deviation and the IEEE 952 fit, against independent references: the published
allantools figures for the ADIS16405 recording (shared data README), a direct numpy
overlapping ADEV written here, and synthetic noise with known coefficients."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gyrod.analysis.allan import (
    B_FACTOR,
    TERM_SYMBOLS,
    AllanDeviation,
    NoiseFit,
    allan_deviation,
    avar_basis,
    fit_noise_terms,
)
from gyrod.replay.csvlog import load_csv_log
from gyrod.samples import DEG_PER_RAD

ADIS = "adis16405/imu1_gyro_first60min_100hz.csv"


def direct_oadev(y: np.ndarray, rate_hz: float, m: int) -> float:
    """Overlapping ADEV from the definition on cluster averages (no allantools):
    AVAR = 1/2 < (ybar_{k+m} - ybar_k)^2 > over every start k, ybar = mean of m samples."""
    c = np.concatenate([[0.0], np.cumsum(y - y.mean())])
    ybar = (c[m:] - c[:-m]) / m
    d = ybar[m:] - ybar[:-m]
    return math.sqrt(0.5 * float(np.mean(d * d)))


@pytest.fixture(scope="module")
def adis_x(shared_data: Path) -> np.ndarray:
    path = shared_data / ADIS
    if not path.is_file():
        pytest.skip(f"recorded data file {path} is absent")
    log = load_csv_log(path)
    assert log.rate_hz == pytest.approx(100.0)
    return log.samples.rate_rad_s[:, 0] * DEG_PER_RAD


def test_adis_x_matches_published_allantools_figures(adis_x: np.ndarray) -> None:
    ad = allan_deviation(adis_x, 100.0, taus=[0.01, 1.0, 10.0])
    np.testing.assert_allclose(ad.tau_s, [0.01, 1.0, 10.0])
    np.testing.assert_allclose(ad.adev_dps, [0.319, 0.0409, 0.0134], rtol=0.03)
    assert ad.adev_dps[1] == pytest.approx(0.0409, rel=0.02)


def test_adis_x_matches_direct_numpy_oadev(adis_x: np.ndarray) -> None:
    ad = allan_deviation(adis_x, 100.0)
    assert ad.tau_s[0] == pytest.approx(0.01)
    assert np.all(np.diff(np.log2(ad.tau_s)) == pytest.approx(1.0))  # octave spacing
    for tau, adev in zip(ad.tau_s, ad.adev_dps, strict=True):
        m = int(round(tau * 100.0))
        assert adev == pytest.approx(direct_oadev(adis_x, 100.0, m), rel=1e-9)


def test_adis_x_angle_random_walk(adis_x: np.ndarray) -> None:
    fit = fit_noise_terms(allan_deviation(adis_x, 100.0))
    # README: N about 0.041 deg/s/sqrt(Hz) = 2.45 deg/sqrt(h), read off the -1/2 line
    assert fit.slopes.n_deg_rt_h == pytest.approx(2.45, rel=0.03)
    assert fit.slopes.n_slope == pytest.approx(-0.5, abs=0.05)
    # the weighted fit also uses tau < 0.1 s, where this part's curve is flatter than
    # -1/2 (its output is filtered), so its N sits a little lower
    n = fit.term("N")
    assert n.constrained
    assert n.conventional == pytest.approx(2.45, rel=0.10)
    assert n.conventional == pytest.approx(n.value * 60.0)
    # B from the minimum: ADEV min ~0.0072 deg/s near 100 s (README)
    assert fit.slopes.b_dps * B_FACTOR == pytest.approx(0.0072, rel=0.05)
    # a rate ramp cannot be measured in one hour of this record
    assert not fit.term("R").constrained
    assert fit.tau_max_s <= 3600.0 / 9


def test_direct_oadev_against_white_noise_theory() -> None:
    """The reference implementation itself: white noise sigma at fs has ADEV
    sigma / sqrt(m) at tau = m / fs."""
    rng = np.random.default_rng(11)
    y = rng.normal(0.0, 1.0, 200_000)
    for m in (1, 4, 32):
        assert direct_oadev(y, 1.0, m) == pytest.approx(1.0 / math.sqrt(m), rel=0.03)


def synthetic(n_dps_rt_hz: float, k_dps_rt_s: float, rate_hz: float, n: int,
              seed: int) -> np.ndarray:
    """White rate noise (ADEV N / sqrt(tau)) plus a rate random walk (K sqrt(tau / 3))."""
    rng = np.random.default_rng(seed)
    white = rng.normal(0.0, n_dps_rt_hz * math.sqrt(rate_hz), n)
    walk = np.cumsum(rng.normal(0.0, k_dps_rt_s / math.sqrt(rate_hz), n))
    return 0.3 + white + walk


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_fit_recovers_white_plus_random_walk(seed: int) -> None:
    # 40,000 s at 10 Hz; the N/K crossover sqrt(3) N / K = 43 s lies well inside
    n_true, k_true, fs = 0.05, 2e-3, 10.0
    y = synthetic(n_true, k_true, fs, 400_000, seed)
    fit = fit_noise_terms(allan_deviation(y, fs))
    n, k, b = fit.term("N"), fit.term("K"), fit.term("B")
    assert n.constrained and k.constrained
    assert n.value == pytest.approx(n_true, rel=0.03)
    # K rests on few independent clusters: ~10 % scatter over seeds (measured, 20 seeds)
    assert k.value == pytest.approx(k_true, rel=0.25)
    assert fit.slopes.n_dps_rt_hz == pytest.approx(n_true, rel=0.05)
    assert fit.slopes.k_dps_rt_s == pytest.approx(k_true, rel=0.35)
    # no flicker was put in: B stays well below the curve's minimum and is not claimed
    assert b.value * B_FACTOR < 0.6 * float(np.min(fit.model_adev(fit_range(fit))))
    assert not b.constrained
    # B from the slope reading (ADEV min / 0.664) over-reads it: N and K add at the minimum
    assert fit.slopes.b_dps > b.value
    assert not fit.term("Q").constrained
    assert not fit.term("R").constrained


def fit_range(fit: NoiseFit) -> np.ndarray:
    return np.geomspace(fit.tau_min_s, fit.tau_max_s, 50)


def test_fit_recovers_exact_model_curve() -> None:
    """On a noise-free model curve the NNLS fit returns the coefficients themselves."""
    q, nn, b, k, r = 2e-4, 0.05, 0.01, 1e-3, 1e-6
    tau = 0.01 * 2.0 ** np.arange(20, dtype=np.float64)
    avar = avar_basis(tau) @ np.array([q * q, nn * nn, b * b, k * k, r * r])
    ad = AllanDeviation(tau, np.sqrt(avar), np.sqrt(avar) * 0.01,
                        np.full(tau.size, 10**7), np.full(tau.size, 10**6), 100.0, 10**8)
    fit = fit_noise_terms(ad)
    got = [fit.term(s).value for s in TERM_SYMBOLS]
    np.testing.assert_allclose(got, [q, nn, b, k, r], rtol=1e-6)
    assert fit.rms_rel_residual < 1e-9
    # conventional units
    assert fit.term("B").conventional == pytest.approx(36.0)  # 0.01 deg/s = 36 deg/h
    assert fit.term("K").conventional == pytest.approx(1e-3 * 3600**1.5)
    assert fit.term("R").conventional == pytest.approx(1e-6 * 3600**2)
    assert fit.term("Q").conventional == pytest.approx(2e-4 * math.pi / 180 * 1e6)
    assert fit.term("Q").arcsec == pytest.approx(2e-4 * 3600)


def test_bad_records_are_value_errors() -> None:
    with pytest.raises(ValueError, match="NaN"):
        allan_deviation(np.array([1.0, np.nan, 2.0, 3.0]), 10.0)
    with pytest.raises(ValueError, match="at least 3"):
        allan_deviation(np.array([1.0, 2.0]), 10.0)
    with pytest.raises(ValueError, match="positive"):
        allan_deviation(np.ones(100), 0.0)
