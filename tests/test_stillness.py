"""The stillness rules: the colour test (checked against allantools), the warm-up guard and
``is_still`` on real still recordings and on hover wobble, and ms-rate's rest decision from a
window that held motion (eq. 8d-8e)."""

from __future__ import annotations

import allantools
import numpy as np
import pytest
from conftest import shared_file

from gyrod.estimators.ratekf import make_rate_filter
from gyrod.lab.field_eval import hover_truth
from gyrod.pipeline import is_still
from gyrod.replay import load_noise_dps
from gyrod.samples import RAD_PER_DEG
from gyrod.warmup import (
    COLOUR_MAX,
    COLOUR_SCALES,
    WarmupGuard,
    colour_block,
    colour_index,
    colour_sums,
    sensor_profile,
    window_colour_index,
)

FS = 100.0
WIN = int(16 * FS)


@pytest.fixture(scope="module")
def runs() -> dict[str, np.ndarray]:
    """The first 1200 s of the ADIS16405 runs 1-3, deg/s."""
    out = {}
    for r in ("imu1", "imu2", "imu3"):
        z, fs, _ = load_noise_dps(shared_file(f"adis16405/{r}_100hz.csv.gz"))
        assert fs == FS
        out[r] = z[: int(1200 * FS)]
    return out


def _windows(z_dps: np.ndarray) -> np.ndarray:
    return np.array([window_colour_index(z_dps[i : i + WIN] * RAD_PER_DEG, FS)
                     for i in range(0, z_dps.shape[0] - WIN + 1, WIN)])


def test_colour_sums_are_allantools_non_overlapping_allan_variance() -> None:
    rng = np.random.default_rng(3)
    x = rng.normal(0.0, 1.0, (5000, 2)) + np.cumsum(rng.normal(0.0, 0.01, (5000, 2)), axis=0)
    m = colour_block(FS)
    sums, counts = colour_sums(x, m)
    for j in range(COLOUR_SCALES):
        tau = (m << j) / FS
        for a in range(2):
            _, dev, _, _ = allantools.adev(x[:, a], rate=FS, data_type="freq", taus=[tau])
            assert sums[j, a] / counts[j, a] == pytest.approx(float(dev[0]) ** 2, rel=1e-9)


def test_white_noise_has_index_near_one_and_a_gap_breaks_pairs() -> None:
    rng = np.random.default_rng(4)
    x = rng.normal(0.0, 1.0, (200_000, 1))
    assert float(window_colour_index(x, FS)[0]) == pytest.approx(1.0, abs=0.05)
    y = x[:1000].copy()
    y[500] = np.nan
    _, c_gap = colour_sums(y, 5)
    _, c_full = colour_sums(x[:1000], 5)
    assert c_gap[0, 0] == c_full[0, 0] - 2  # the block holding the NaN drops its two pairs
    assert np.isnan(colour_index(np.zeros((COLOUR_SCALES, 1)), np.ones((COLOUR_SCALES, 1)))[0])
    assert np.isnan(window_colour_index(x[:100], 10.0)[0])  # below 20 Hz: not applied


@pytest.mark.parametrize("run", ["imu1", "imu2", "imu3"])
def test_still_recordings_pass_the_colour_test(runs: dict[str, np.ndarray], run: str) -> None:
    # run 1 set COLOUR_MAX; runs 2 and 3 were not looked at for it
    idx = _windows(runs[run])
    assert np.isfinite(idx).all()
    assert idx.max() <= COLOUR_MAX
    assert 0.9 <= float(np.median(idx)) <= 1.5


@pytest.mark.parametrize("rms_dps", [1.0, 3.0])
def test_hover_wobble_fails_the_colour_test(runs: dict[str, np.ndarray], rms_dps: float) -> None:
    z = runs["imu2"]
    idx = _windows(z + hover_truth(z.shape[0], FS, 1, rms_dps))
    assert (idx > COLOUR_MAX).mean() >= 0.9


@pytest.mark.parametrize("profile", ["generic", "adis16405", "adxrs300"])
def test_guard_offers_no_stretch_of_hover_from_power_on(runs: dict[str, np.ndarray], profile: str) -> None:
    n = int(180 * FS)
    t_us = np.rint(np.arange(n) * 1e6 / FS).astype(np.int64)
    z = (runs["imu3"][:n] + hover_truth(n, FS, 2, 1.5)) * RAD_PER_DEG
    g = WarmupGuard(sensor_profile(profile), 60.0, 15.0, 64)
    assert g.scan(t_us, z) is None
    assert g.colour_events > 0
    # the same guard on the still run completes (control: the rule is not "never")
    g = WarmupGuard(sensor_profile(profile), 60.0, 15.0, 64)
    got = g.scan(t_us, runs["imu3"][:n] * RAD_PER_DEG)
    assert got is not None and g.colour_events == 0


def test_is_still_rejects_a_hover_window_and_keeps_a_still_one(runs: dict[str, np.ndarray]) -> None:
    z = runs["imu2"][: int(300 * FS)]
    w = hover_truth(z.shape[0], FS, 3, 1.0)
    for a in range(3):
        still = z[:, a] * RAD_PER_DEG
        ref = float(np.std(still))
        assert is_still(still, FS, ref)
        # wobble small enough that the standard deviation test alone lets it through
        small = (z[:, a] + 0.3 * w[:, a]) * RAD_PER_DEG
        assert np.std(small) <= 1.5 * ref
        assert not is_still(small, FS, ref)


def _gain(out: np.ndarray, truth: np.ndarray) -> float:
    tc = truth - truth.mean()
    return float(np.dot(tc, out - out.mean()) / np.dot(tc, tc))


def test_ms_rate_from_a_window_that_held_motion_never_rests(runs: dict[str, np.ndarray]) -> None:
    z = runs["imu1"]
    n0, n = int(60 * FS), int(300 * FS)
    truth = hover_truth(n0 + n, FS, 5, 2.0)
    for a in range(3):
        window = (z[:n0, a] + truth[:n0, a]) * RAD_PER_DEG
        m = make_rate_filter(window, FS)
        o = m.process((z[n0 : n0 + n, a] + truth[n0:, a]) * RAD_PER_DEG, np.ones(n, np.bool_))
        assert o.moving.all()  # no STILL decision at all
        out = o.rate_rad_s / RAD_PER_DEG
        assert _gain(out, truth[n0:, a]) == pytest.approx(1.0, abs=0.005)
        # pass-through (eq. 8e): the measurement less the window's mean, never further from the
        # truth than bias removal
        raw = z[n0 : n0 + n, a] + truth[n0:, a] - float(np.mean(z[:n0, a] + truth[:n0, a]))
        assert np.sqrt(np.mean((out - truth[n0:, a]) ** 2)) <= np.sqrt(np.mean((raw - truth[n0:, a]) ** 2)) + 1e-3
        # the same filter from a still window rests on still data (control)
        s = make_rate_filter(z[:n0, a] * RAD_PER_DEG, FS)
        assert not s.process(z[n0 : n0 + n, a] * RAD_PER_DEG, np.ones(n, np.bool_)).moving.all()


def test_ms_rate_noise_is_capped_by_the_still_bound(runs: dict[str, np.ndarray]) -> None:
    z = runs["imu1"][: int(60 * FS), 0] * RAD_PER_DEG
    free = make_rate_filter(z, FS)
    capped = make_rate_filter(z, FS, still_noise_max_dps=0.1)
    assert free.r_current == pytest.approx(float(np.var(z)), rel=1e-6)
    assert capped.r_current == pytest.approx((0.1 * RAD_PER_DEG) ** 2)


def _mpu6050(name: str) -> tuple[np.ndarray, np.ndarray]:
    import gzip

    with gzip.open(shared_file(f"mpu6050/set1_{name}.csv.gz"), "rt") as f:
        d = np.genfromtxt(f, delimiter=",", names=True)
    t_us = np.rint((d["t_s"] - d["t_s"][0]) * 1e6).astype(np.int64)
    return t_us, np.c_[d["gx_rad_s"], d["gy_rad_s"], d["gz_rad_s"]]


def test_a_real_host_stamped_still_log_passes_and_handling_fails() -> None:
    # MPU6050 logged with host arrival stamps (bursts): the guard's segment rate is samples
    # over sensor time, ~100 Hz, the true rate
    t_us, z = _mpu6050("unmoved-x-pointing-forward")
    g = WarmupGuard(sensor_profile("generic"), 60.0, 15.0, 64)
    assert g.scan(t_us, z) is not None
    assert g.motion_events == 0 and g.colour_events == 0
    fs = t_us.size / (t_us[-1] / 1e6)
    assert (window_colour_index(z, fs) <= COLOUR_MAX).all()
    for name in ("rotate-360ccw-around-x-pointing-forward", "rotate-360ccw-around-z-pointing-up"):
        t_us, z = _mpu6050(name)
        assert (window_colour_index(z, t_us.size / (t_us[-1] / 1e6)) > COLOUR_MAX).all()  # turns by hand


def _adis_with_accel(run: str, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    import gzip
    import itertools

    with gzip.open(shared_file(f"adis16405/{run}_100hz.csv.gz"), "rt") as f:
        d = np.genfromtxt(itertools.islice(f, 0, int(seconds * FS) + 1), delimiter=",", names=True)
    gyro = np.c_[d["gx_dps"], d["gy_dps"], d["gz_dps"]] * RAD_PER_DEG
    accel = np.c_[d["ax_g"], d["ay_g"], d["az_g"]] * 9.80665
    return gyro, accel


def test_accelerometer_test_passes_a_still_vehicle_and_sees_a_shaken_one() -> None:
    from gyrod.warmup import ACCEL_STD_MAX_M_S2, accel_moving

    assert not accel_moving(np.array([0.1, 0.1, np.nan]), np.array([0.0, 0.0, 9.8]), None)
    assert accel_moving(np.array([ACCEL_STD_MAX_M_S2 * 1.01, 0.0, 0.0]), np.zeros(3), None)
    assert accel_moving(np.zeros(3), np.array([0.0, 0.0, 9.8]), np.array([0.0, 0.3, 9.8]))
    gyro, accel = _adis_with_accel("imu2", 180.0)  # run 1 set the figures; run 2 scores them
    n = gyro.shape[0]
    t_us = np.rint(np.arange(n) * 1e6 / FS).astype(np.int64)
    g = WarmupGuard(sensor_profile("generic"), 60.0, 15.0, 64)
    assert g.scan(t_us, gyro, accel_m_s2=accel) is not None
    assert g.motion_events == 0 and g.accel_events == 0
    # the same still gyro on a vehicle whose accelerometer shakes (1 m/s^2 RMS of 20-45 Hz)
    rng = np.random.default_rng(8)
    from scipy import signal

    sos = signal.butter(4, [20.0, 45.0], btype="band", fs=FS, output="sos")
    shake = signal.sosfilt(sos, rng.standard_normal((n, 3)), axis=0)
    shake *= 1.0 / shake.std(axis=0)
    g = WarmupGuard(sensor_profile("generic"), 60.0, 15.0, 64)
    assert g.scan(t_us, gyro, accel_m_s2=accel + shake) is None
    assert g.accel_events > 0
