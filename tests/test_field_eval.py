"""The field evaluation (``gyrod evaluate --field``): the Fusion baseline and the scenarios
that run through the whole pipeline, on real ADIS16405 noise (run 3, not the tuning run)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file

from gyrod.lab import evaluate as ev
from gyrod.lab import field_eval as fe

FS = 100.0


@pytest.fixture(scope="module")
def noise_dps() -> np.ndarray:
    import pyarrow.csv as pacsv

    t = pacsv.read_csv(shared_file("adis16405/imu3_100hz.csv.gz"))
    a = np.column_stack([t[c].to_numpy() for c in ("gx_dps", "gy_dps", "gz_dps")])
    return np.ascontiguousarray(a[: int(fe.DURATION_S * FS)])


def test_fusion_baseline_removes_the_bias_without_a_warm_up(noise_dps: np.ndarray) -> None:
    pytest.importorskip("imufusion", reason="imufusion (test extra) is not installed")
    z = noise_dps[:, 0] * np.pi / 180
    m = ev.FusionBias(FS)
    out = m.process(z, np.ones(z.size, bool)).rate_rad_s * 180 / np.pi
    # Fusion's offset converges with a 0.02 Hz corner once still for 3 s: after 120 s it has
    # the bias to a few hundredths; the output keeps the full noise (it does not denoise)
    late = out[12000:]
    assert abs(late.mean()) < 0.03 <= abs(noise_dps[:, 0].mean())
    assert np.std(late) == pytest.approx(np.std(noise_dps[12000:, 0]), rel=0.05)


def test_field_trials_as_specified() -> None:
    tr = fe.make_field_trial("warmup-motion", FS)
    t = np.arange(tr.truth_dps.size) / FS
    assert np.all(tr.truth_dps[(t >= 20) & (t < 40)] == 10.0) and np.all(tr.truth_dps[tr.event] == 5.0)
    out = fe.make_field_trial("outage", FS)
    assert out.lost == slice(24000, 25000) and out.restart_at is None
    assert fe.make_field_trial("restart", FS).restart_at == 24000
    short = fe.make_field_trial("short-still", FS)
    assert np.all(short.truth_dps[:2500] == 0.0) and short.truth_dps[2500] != 0.0


def test_a_silent_method_scores_gain_zero_not_a_pass() -> None:
    tr = fe.make_field_trial("outage", FS)
    silent = np.full((tr.truth_dps.size, 3), np.nan)
    for axis in fe.score_field(silent, tr):
        assert axis["gain"] == 0.0 and axis["missing"] == 1.0


@pytest.mark.parametrize("scenario", ["warmup-motion", "outage", "restart"])
def test_ms_rate_keeps_a_true_rate_through_the_pipeline(noise_dps: np.ndarray, scenario: str) -> None:
    """Motion inside the warm-up, an outage and a restart (saved state) in the middle of
    motion: gain 1 +- 0.05 in the event window on every axis, better than bias removal."""
    tr = fe.make_field_trial(scenario, FS)
    z = noise_dps + tr.truth_dps[:, None]
    ms = fe.score_field(fe.run_pipeline("ms-rate", z, FS, tr), tr)
    bias = fe.score_field(fe.run_pipeline("none", z, FS, tr), tr)
    for a, b in zip(ms, bias, strict=True):
        assert a["gain"] == pytest.approx(1.0, abs=0.05)
        assert a["rms"] < b["rms"]
        assert a["missing"] < 0.01
