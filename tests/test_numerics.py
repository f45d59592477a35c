"""gyrod.estimators.numerics against scipy (the reference it replaces on the vehicle), and
``ms-rate`` built on it against ``ms-rate`` built on scipy, on the real ADIS16405 noise.

The scipy path is the numerics module with scipy's functions put in its place (``_band_matrices``
reads them from the module at each call), which is exactly the arithmetic of the code before
it used numerics (``scipy.signal.butter``, ``scipy.linalg.solve_continuous_lyapunov``,
``scipy.linalg.expm``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import shared_file
from scipy import linalg, signal, special

from gyrod.estimators import numerics as nm
from gyrod.estimators import ratekf


def _use_scipy(mp: pytest.MonkeyPatch) -> None:
    """From here on (until ``mp`` is undone) ratekf's band model is built with scipy's routines."""
    mp.setattr(nm, "expm", linalg.expm)
    mp.setattr(nm, "solve_continuous_lyapunov", linalg.solve_continuous_lyapunov)
    mp.setattr(nm, "butter_analog_den", lambda m, wc: signal.butter(m, wc, analog=True)[1])


def _rel(x: np.ndarray, ref: np.ndarray) -> float:
    return float(np.linalg.norm(x - ref) / np.linalg.norm(ref))


# ---- chi-square survival function -----------------------------------------------------------


def test_chi2_sf_matches_scipy_chdtrc() -> None:
    worst = 0.0
    for dof in range(1, 61):
        for x in [*np.geomspace(1e-8, 3000.0, 300), float(dof), dof + 0.5]:
            ref = float(special.chdtrc(dof, x))
            if ref < 1e-290:  # below that scipy's own value is a denormal or 0
                continue
            worst = max(worst, abs(nm.chi2_sf(dof, float(x)) - ref) / ref)
    assert worst < 1e-12


def test_chi2_sf_edges() -> None:
    assert nm.chi2_sf(3, 0.0) == 1.0 and nm.chi2_sf(3, -1.0) == 1.0
    assert nm.chi2_sf(4, math.inf) == 0.0
    assert math.isnan(nm.chi2_sf(2, math.nan))
    assert nm.chi2_sf(2, 2.0) == pytest.approx(math.exp(-1.0), rel=1e-15)  # Q(1, 1) = e^-1
    for bad in (0, -2, 2.5):
        with pytest.raises(ValueError, match="degrees of freedom"):
            nm.chi2_sf(bad, 1.0)  # type: ignore[arg-type]


# ---- analog Butterworth ---------------------------------------------------------------------


@pytest.mark.parametrize("order", range(1, 11))
def test_butter_analog_den_matches_scipy(order: int) -> None:
    for wc in (1e-3, 1.0, 2 * math.pi * 2.5, 2 * math.pi * 30.0, 1e4):
        ref = signal.butter(order, wc, analog=True)[1]
        ref = ref / ref[0]
        got = nm.butter_analog_den(order, wc)
        assert got.shape == ref.shape
        assert np.max(np.abs(got - ref) / np.abs(ref)) < 1e-13


def test_butter_analog_den_poles_are_on_the_butterworth_circle() -> None:
    # independent of scipy: the roots lie on |s| = wc in the left half plane
    wc = 2 * math.pi * 2.5
    roots = np.roots(nm.butter_analog_den(6, wc))
    assert np.allclose(np.abs(roots), wc, rtol=1e-12)
    assert np.all(roots.real < 0)
    with pytest.raises(ValueError):
        nm.butter_analog_den(0, 1.0)


# ---- continuous Lyapunov --------------------------------------------------------------------


def test_continuous_lyapunov_matches_scipy_and_solves_the_equation() -> None:
    rng = np.random.default_rng(3)
    for n in (1, 2, 5, 8):
        for _ in range(5):
            a = rng.normal(size=(n, n)) - 3.0 * np.eye(n)  # stable
            g = rng.normal(size=(n, 2))
            q = -g @ g.T
            x = nm.solve_continuous_lyapunov(a, q)
            ref = linalg.solve_continuous_lyapunov(a, q)
            assert _rel(x, ref) < 1e-12
            assert np.linalg.norm(a @ x + x @ a.T - q) <= 1e-12 * np.linalg.norm(q)


def test_continuous_lyapunov_on_the_band_model() -> None:
    # the scaled 6th-order Butterworth companion ratekf solves on
    m, wc = 6, 2 * math.pi * 2.5
    a = nm.butter_analog_den(m, wc)
    ac = np.diag(np.ones(m - 1), 1)
    ac[-1, :] = -a[::-1][:m]
    dv = wc ** -np.arange(m, dtype=np.float64)
    a_s = ac * dv[:, None] / dv[None, :]
    b_s = np.zeros((m, 1))
    b_s[-1, 0] = a[-1] * dv[-1]
    q = -b_s @ b_s.T
    assert _rel(nm.solve_continuous_lyapunov(a_s, q), linalg.solve_continuous_lyapunov(a_s, q)) < 1e-12


# ---- matrix exponential ---------------------------------------------------------------------


def test_expm_matches_scipy_on_random_matrices() -> None:
    rng = np.random.default_rng(5)
    for n in (1, 2, 5, 8, 16):
        for scale in (1e-3, 0.1, 1.0, 10.0):
            a = rng.normal(size=(n, n)) * scale
            assert _rel(nm.expm(a), linalg.expm(a)) < 1e-12, (n, scale)


def test_expm_independent_checks() -> None:
    rng = np.random.default_rng(6)
    a = rng.normal(size=(6, 6))
    e = nm.expm(a)
    assert np.allclose(e @ nm.expm(-a), np.eye(6), atol=1e-12)  # e^A e^-A = I
    assert np.allclose(nm.expm(np.diag([1.0, -2.0, 0.5])), np.diag(np.exp([1.0, -2.0, 0.5])), rtol=1e-14)
    assert np.allclose(nm.expm(np.array([[0.0, 1.0], [0.0, 0.0]])), [[1.0, 1.0], [0.0, 1.0]], rtol=0, atol=1e-15)
    assert np.allclose(nm.expm(np.zeros((3, 3))), np.eye(3), rtol=0, atol=1e-15)
    with pytest.raises(ValueError):
        nm.expm(np.array([[np.nan]]))


def _van_loan(m: int, band_hz: float, fs: float, lo: int = 2) -> np.ndarray:
    """The Van Loan matrix ratekf exponentiates (unscaled companion: entries 1 .. wc^m)."""
    wc = 2 * math.pi * band_hz
    a = signal.butter(m, wc, analog=True)[1]
    a = a / a[0]
    k = m + lo
    ac = np.zeros((k, k))
    for i in range(lo - 1):
        ac[i, i + 1] = 1.0
    for i in range(lo, k - 1):
        ac[i, i + 1] = 1.0
    ac[k - 1, lo:] = -a[::-1][:m]
    bc = np.zeros((k, 1))
    bc[k - 1, 0] = a[-1]
    mm = np.zeros((2 * k, 2 * k))
    mm[:k, :k] = -ac
    mm[:k, k:] = bc @ bc.T
    mm[k:, k:] = ac.T
    return mm / fs


@pytest.mark.parametrize("fs", [25.0, 100.0, 250.0, 1000.0, 4000.0])
def test_expm_on_the_band_models_van_loan_matrix(fs: float) -> None:
    # against scipy, and against scipy on the balanced matrix (a second, better-conditioned
    # reference path: e^A = D e^(D^-1 A D) D^-1)
    for m, band_hz in ((6, 2.5), (4, 2.5), (2, 0.5)):
        a = _van_loan(m, band_hz, fs)
        got = nm.expm(a)
        assert _rel(got, linalg.expm(a)) < 1e-12, (m, band_hz)
        _, (d, _) = linalg.matrix_balance(a, permute=False, separate=True)
        ref_bal = linalg.expm(a / d[:, None] * d[None, :]) * d[:, None] / d[None, :]
        assert _rel(got, ref_bal) < 1e-13, (m, band_hz)


# ---- ratekf's band model and ms-rate's output -------------------------------------------------


def _band(fs: float) -> tuple[np.ndarray, ...]:
    s = ratekf.RateFilterSettings()
    return ratekf._band_matrices(s.band_order, s.band_hz, s.level_hz, 1.0 / fs, s.level_order)


@pytest.mark.parametrize("fs", [25.0, 100.0, 250.0, 1000.0, 4000.0])
def test_band_matrices_numpy_against_scipy(fs: float, monkeypatch: pytest.MonkeyPatch) -> None:
    got = _band(fs)
    with monkeypatch.context() as mp:
        _use_scipy(mp)
        ref = _band(fs)
    for g, r in zip(got, ref, strict=True):
        if np.linalg.norm(r) == 0:
            assert np.array_equal(g, r)
        else:
            assert _rel(g, r) < 1e-12


def test_ms_rate_output_numpy_against_scipy_on_real_adis_noise(monkeypatch: pytest.MonkeyPatch) -> None:
    """Real ADIS16405 noise (imu1, 100 Hz, 3 axes) plus steps, a 0.2 Hz and a 2 Hz sine: the
    rest / motion decisions and the bias are bit-identical, the rate and the innovation agree
    to 1e-12 of their peak, alpha (10^lambda, up to 1e16) to 1e-10 relative."""
    path = shared_file("adis16405/imu1_gyro_first60min_100hz.csv")
    d = np.loadtxt(path, delimiter=",", skiprows=1, max_rows=66000)
    t = np.arange(d.shape[0]) / 100.0
    truth = np.radians(np.where((t > 100) & (t < 250), 20.0, 0.0) + 5.0 * np.sin(2 * np.pi * 0.2 * t) * (t > 400)
                       + 3.0 * np.sin(2 * np.pi * 2.0 * t) * (t > 520))
    for axis in range(3):
        z = np.radians(d[:, 1 + axis]) + truth
        ok = np.ones(z.size - 6000, np.bool_)
        got = ratekf.make_rate_filter(z[:6000], 100.0).process(z[6000:], ok)
        with monkeypatch.context() as mp:
            _use_scipy(mp)
            ref = ratekf.make_rate_filter(z[:6000], 100.0).process(z[6000:], ok)
        assert np.array_equal(got.moving, ref.moving)
        assert ref.moving.any() and not ref.moving.all()  # the trial has both rest and motion
        assert np.array_equal(got.bias_rad_s, ref.bias_rad_s)
        for name in ("rate_rad_s", "innovation_rad_s"):
            g, r = getattr(got, name), getattr(ref, name)
            assert np.nanmax(np.abs(g - r)) <= 1e-12 * np.nanmax(np.abs(r)), (axis, name)
        np.testing.assert_allclose(got.alpha, ref.alpha, rtol=1e-10)
