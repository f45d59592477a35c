"""The paper's filter against independent references: filterpy's KalmanFilter, a
straight numpy fuzzy controller, pywt's own additive reconstruction, and real data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import pywt
from conftest import shared_file
from filterpy.kalman import KalmanFilter
from scipy.linalg import block_diag, solve_discrete_lyapunov

from gyrod.estimators.identify import (
    BAND_NAMES,
    MultiscaleModel,
    companion,
    decompose,
    identify,
    stationary_p,
)
from gyrod.estimators.kalman import AlphaMode, fuzzy_alpha
from gyrod.estimators.methods import make_method
from gyrod.estimators.paper import KalmanMethod
from gyrod.replay.csvlog import load_csv_log

ADIS_60MIN = "adis16405/imu1_gyro_first60min_100hz.csv"


@pytest.fixture(scope="module")
def adis_x() -> np.ndarray:
    log = load_csv_log(shared_file(ADIS_60MIN))
    return log.samples.rate_rad_s[:, 0].copy()


def synthetic(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    white = rng.normal(0, 0.005, n)
    walk = np.cumsum(rng.normal(0, 2e-5, n))
    return 0.007 + white + walk


def test_bands_sum_to_window_and_match_pywt_mra() -> None:
    x = synthetic(5000, 1)
    parts = decompose(x)
    assert set(parts) == {"A4", "D4", "D3", "D2", "D1"}
    assert np.max(np.abs(sum(parts.values()) - x)) <= 1e-9
    # pywt.mra (DWT) is the library's own additive per-scale reconstruction
    mra = pywt.mra(x, "bior1.5", level=4, transform="dwt", mode="symmetric")
    for got, ref in zip([parts["A4"], parts["D4"], parts["D3"], parts["D2"], parts["D1"]], mra, strict=True):
        np.testing.assert_allclose(got, ref, atol=1e-12)


def test_identify_reports_mean_and_recovers_an_ar2() -> None:
    rng = np.random.default_rng(7)
    n = 40_000
    e = rng.normal(0, 1.0, n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = 1.2 * y[k - 1] - 0.5 * y[k - 2] + e[k]
    model = identify(y + 3.0, 100.0)
    assert model.mean == pytest.approx(np.mean(y) + 3.0, abs=1e-12)
    assert model.sum_error <= 1e-9
    assert [b.name for b in model.bands] == list(BAND_NAMES)
    single = make_method("ar-skf", y, 100.0).model.bands[0]
    assert single.a1 == pytest.approx(1.2, abs=0.02)
    assert single.a2 == pytest.approx(-0.5, abs=0.02)
    assert single.q == pytest.approx(1.0, rel=0.03)
    assert single.ljung_box_p > 0.001  # its residual is white


def test_model_round_trips_through_json() -> None:
    model = identify(synthetic(4096, 2), 10.0)
    again = MultiscaleModel.from_json(json.dumps(json.loads(model.to_json())))
    assert again == model


def test_stationary_p_solves_lyapunov() -> None:
    model = identify(synthetic(4096, 3), 10.0)
    phi = block_diag(*[companion(b) for b in model.bands])
    gqg = np.zeros_like(phi)
    for i, b in enumerate(model.bands):
        gqg[2 * i, 2 * i] = b.q
    ref = solve_discrete_lyapunov(phi, gqg)
    np.testing.assert_allclose(stationary_p(model), ref, rtol=1e-9, atol=1e-20)


def ref_membership(v: float, u: tuple[float, float, float]) -> np.ndarray:
    """Triangles with shoulders, by np.interp (independent of gyrod.estimators.kalman)."""
    return np.array([
        np.interp(v, [u[0], u[1]], [1.0, 0.0]),
        np.interp(v, u, [0.0, 1.0, 0.0]),
        np.interp(v, [u[1], u[2]], [0.0, 1.0]),
    ])


def ref_alpha(m: float, d: float) -> float:
    table = {("N", "Z"): 0.8, ("N", "PS"): 0.98, ("N", "PB"): 1.0,
             ("Z", "Z"): 1.0, ("Z", "PS"): 1.02, ("Z", "PB"): 1.2,
             ("P", "Z"): 1.02, ("P", "PS"): 1.02, ("P", "PB"): 1.2}
    mu_m = dict(zip(["Z", "PS", "PB"], ref_membership(m, (0, 0.5, 2)), strict=True))
    mu_d = dict(zip(["N", "Z", "P"], ref_membership(d, (-3, 0, 3)), strict=True))
    w = {k: min(mu_d[k[0]], mu_m[k[1]]) for k in table}
    return sum(w[k] * table[k] for k in table) / sum(w.values())


def test_fuzzy_controller_matches_table_2() -> None:
    rng = np.random.default_rng(11)
    for m, d in zip(rng.uniform(0, 3, 400), rng.uniform(-5, 5, 400), strict=True):
        assert fuzzy_alpha(m, d) == pytest.approx(ref_alpha(m, d), abs=1e-12)
    # rule corners
    assert fuzzy_alpha(0.0, -3.0) == pytest.approx(0.8)
    assert fuzzy_alpha(2.0, 0.0) == pytest.approx(1.2)
    assert fuzzy_alpha(0.0, 0.0) == pytest.approx(1.0)


def filterpy_run(method: KalmanMethod, z: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    """filterpy's KalmanFilter with the same Phi, Q, H, R x alpha; returns H x per sample."""
    bands = method.model.bands
    nb = len(bands)
    kf = KalmanFilter(dim_x=2 * nb, dim_z=1)
    kf.F = block_diag(*[companion(b) for b in bands])
    kf.Q = np.zeros((2 * nb, 2 * nb))
    for i, b in enumerate(bands):
        kf.Q[2 * i, 2 * i] = b.q
    kf.H = np.tile([1.0, 0.0], nb).reshape(1, -1)
    kf.x = np.zeros((2 * nb, 1))
    kf.P = stationary_p(method.model)
    out = np.empty(z.shape[0])
    r0 = method.model.R
    for k, zk in enumerate(z - method.model.mean):
        kf.predict()
        kf.update(zk, R=alpha[k] * r0)
        out[k] = float((kf.H @ kf.x)[0, 0])
    return out


@pytest.mark.parametrize("name", ["ms-fakf", "ar-skf"])
def test_matches_filterpy_on_real_data(adis_x: np.ndarray, name: str) -> None:
    n = 100_000
    method = make_method(name, adis_x[:6000], 100.0)
    z = adis_x[:n]
    got = method.process(z, np.ones(n, np.bool_))
    if name == "ms-fakf":
        assert np.ptp(got.alpha) > 1e-3  # the fuzzy weight really moved
    ref = filterpy_run(method, z, got.alpha)
    assert np.max(np.abs(got.rate_rad_s - ref)) <= 1e-9


def test_block_split_and_state_restore_are_exact() -> None:
    z = synthetic(20_000, 5)
    ok = np.ones(z.shape[0], np.bool_)
    ok[[100, 5000, 5001]] = False
    whole = make_method("ms-fakf", z[:4096], 10.0).process(z, ok)
    m = make_method("ms-fakf", z[:4096], 10.0)
    parts = [m.process(z[a:b], ok[a:b]) for a, b in [(0, 1), (1, 777), (777, 9000)]]
    saved = json.loads(json.dumps(m.get_state()))
    fresh = make_method("ms-fakf", synthetic(4096, 99), 10.0)
    fresh.set_state(saved)
    parts.append(fresh.process(z[9000:], ok[9000:]))
    joined = np.concatenate([p.rate_rad_s for p in parts])
    np.testing.assert_array_equal(joined, whole.rate_rad_s)
    assert np.isnan(whole.innovation_rad_s[[100, 5000, 5001]]).all()


def test_cumulative_alpha_ratchets_to_the_clamp_on_static_data(adis_x: np.ndarray) -> None:
    """The paper's rule table is positive feedback when R accumulates (paper.md)."""
    m = make_method("ms-fakf", adis_x[:6000], 100.0, alpha_mode=AlphaMode.CUMULATIVE)
    out = m.process(adis_x[:100_000], np.ones(100_000, np.bool_))
    assert m.r_current == pytest.approx(m.model.R * 1e3)
    assert m.clamp_hits > 0
    assert np.var(out.rate_rad_s[-10_000:]) < 1e-3 * np.var(adis_x)


def test_unusable_samples_never_enter_the_state() -> None:
    z = synthetic(3000, 8)
    ok = np.ones(z.shape[0], np.bool_)
    ok[1000:1010] = False
    poisoned = z.copy()
    poisoned[1000:1010] = np.array([np.nan, np.inf, -np.inf, 1e9, -1e9, 0, 5, 6, 7, 8])
    a = make_method("ms-fakf", z[:1024], 10.0).process(z, ok)
    b = make_method("ms-fakf", z[:1024], 10.0).process(poisoned, ok)
    np.testing.assert_array_equal(a.rate_rad_s, b.rate_rad_s)
    assert np.isfinite(b.rate_rad_s).all()


def test_stabilise_decides_like_numpy_roots_and_pulls_roots_inside() -> None:
    from gyrod.estimators.identify import MAX_ROOT, stabilise

    rng = np.random.default_rng(12)
    for a1, a2 in zip(rng.uniform(-2.5, 2.5, 5000), rng.uniform(-1.5, 1.5, 5000), strict=True):
        largest = np.abs(np.roots([1.0, -a1, -a2])).max()
        b1, b2, changed = stabilise(a1, a2)
        if abs(largest - MAX_ROOT) > 1e-9:
            assert changed is bool(largest >= MAX_ROOT)
        assert np.abs(np.roots([1.0, -b1, -b2])).max() <= MAX_ROOT + 1e-9
