"""The ADXRS300-like simulator: determinism, the documented chain, and that the
analysis recovers the simulator's own angle random walk."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from gyrod.analysis.allan import allan_deviation, fit_noise_terms
from gyrod.lab.simulate import Adxrs300Params, simulate_adxrs300
from gyrod.replay.csvlog import load_csv_log, write_csv_log
from gyrod.samples import DEG_PER_RAD, SampleFlag


def test_deterministic_per_seed() -> None:
    a = simulate_adxrs300(60.0, 10.0, seed=5)
    b = simulate_adxrs300(60.0, 10.0, seed=5)
    c = simulate_adxrs300(60.0, 10.0, seed=6)
    np.testing.assert_array_equal(a.rate_rad_s, b.rate_rad_s)
    np.testing.assert_array_equal(a.temp_c, b.temp_c)
    assert not np.array_equal(a.rate_rad_s, c.rate_rad_s)
    assert len(a) == 600
    np.testing.assert_array_equal(np.diff(a.t_us), 100_000)


def test_adc_quantisation_lsb() -> None:
    p = Adxrs300Params()
    assert p.lsb_dps == pytest.approx(5.0 / 4096 / 0.005)  # 0.244 deg/s
    block = simulate_adxrs300(60.0, 10.0, seed=1, params=p)
    counts = block.rate_rad_s * DEG_PER_RAD / p.lsb_dps
    np.testing.assert_allclose(counts, np.rint(counts), atol=1e-9)
    raw = simulate_adxrs300(60.0, 10.0, seed=1, params=Adxrs300Params(adc_bits=None))
    counts_raw = raw.rate_rad_s * DEG_PER_RAD / p.lsb_dps
    assert np.abs(counts_raw - np.rint(counts_raw)).max() > 0.1


def test_single_axis_leaves_x_y_empty() -> None:
    block = simulate_adxrs300(10.0, 10.0, seed=1, axes="z")
    assert np.isnan(block.rate_rad_s[:, :2]).all()
    assert np.isfinite(block.rate_rad_s[:, 2]).all()
    assert not (block.flags & np.uint32(SampleFlag.NOT_FINITE)).any()  # absent is no defect


@pytest.mark.parametrize("axes", ["x", "z", "xz", "yz"])
def test_an_axis_subset_is_those_columns_of_the_three_axis_log(axes: str) -> None:
    full = simulate_adxrs300(30.0, 10.0, seed=3)
    part = simulate_adxrs300(30.0, 10.0, seed=3, axes=axes)
    for a, name in enumerate("xyz"):
        if name in axes:
            np.testing.assert_array_equal(part.rate_rad_s[:, a], full.rate_rad_s[:, a])
        else:
            assert np.isnan(part.rate_rad_s[:, a]).all()
    np.testing.assert_array_equal(part.temp_c, full.temp_c)


def test_bad_arguments() -> None:
    with pytest.raises(ValueError):
        simulate_adxrs300(0.0, 10.0, seed=1)
    with pytest.raises(ValueError, match="not an axis"):
        simulate_adxrs300(10.0, 10.0, seed=1, axes="xw")
    with pytest.raises(ValueError, match="no axes"):
        simulate_adxrs300(10.0, 10.0, seed=1, axes="")
    with pytest.raises(ValueError):
        simulate_adxrs300(10.0, 10.0, seed=1, axes=(0, 3))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_analysis_recovers_simulated_arw(seed: int, tmp_path: Path) -> None:
    p = Adxrs300Params()
    block = simulate_adxrs300(2400.0, 10.0, seed=seed, params=p)
    path = tmp_path / "sim.csv"
    write_csv_log(path, block)
    log = load_csv_log(path)
    assert log.rate_hz == pytest.approx(10.0)
    n_expected = p.effective_arw_dps_rt_hz(10.0)
    assert n_expected == pytest.approx(math.hypot(0.1, p.lsb_dps / math.sqrt(120.0)))
    for axis in range(3):
        y = log.samples.rate_rad_s[:, axis] * DEG_PER_RAD
        fit = fit_noise_terms(allan_deviation(y, log.rate_hz))
        n = fit.term("N")
        assert n.constrained
        assert n.value == pytest.approx(n_expected, rel=0.10)
        assert n.value == pytest.approx(p.arw_dps_rt_hz, rel=0.10)
        assert fit.slopes.n_dps_rt_hz == pytest.approx(n_expected, rel=0.10)
    # the turn-on bias shows in the mean (GM, walk and warm-up drift are small beside it)
    mean = np.mean(log.samples.rate_rad_s, axis=0) * DEG_PER_RAD
    np.testing.assert_allclose(mean, p.bias_dps, atol=0.1)
