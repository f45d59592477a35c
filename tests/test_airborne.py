"""Field scenarios of moving vehicles and real input streams, through the whole pipeline on
the real ADIS16405 run 2 (not used for tuning): always airborne (hover wobble from power-on),
host arrival timestamps, 2 Hz telemetry."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file

from gyrod.lab import field_eval as fe
from gyrod.replay import load_noise_dps

FS = 100.0


@pytest.fixture(scope="module")
def noise() -> np.ndarray:
    z, fs, _ = load_noise_dps(shared_file("adis16405/imu2_100hz.csv.gz"))
    assert fs == FS
    return np.ascontiguousarray(z[: int(fe.DURATION_S * FS)])


def test_trials_are_what_the_docstring_says() -> None:
    air = fe.make_field_trial("airborne", FS)
    assert air.truth_dps.shape == (int(fe.DURATION_S * FS), 3)
    rms = np.sqrt(np.mean(air.truth_dps**2, axis=0))
    assert ((rms >= 1.0) & (rms <= 5.0)).all()
    assert (np.abs(air.truth_dps) > 0).all(axis=1).mean() > 0.99  # no rests
    host = fe.make_field_trial("host-timestamps", FS)
    assert host.t_us is not None
    dt = np.diff(host.t_us)
    assert (dt > 0).all()
    assert np.median(dt) < 2500 and dt.max() >= 10_000  # bursts of ~1.5 ms, pauses
    assert abs(host.t_us[-1] / 1e6 - fe.DURATION_S) < 1.0  # over the true 100 Hz
    tel = fe.make_field_trial("telemetry-2hz", FS)
    assert tel.step == 50 and tel.truth_dps.size == int(fe.DURATION_S * 2)


def test_airborne_never_still_and_gain_one(noise: np.ndarray) -> None:
    trial = fe.make_field_trial("airborne", FS)
    z = noise + trial.truth_dps
    out, still = fe.run_pipeline_flags("ms-rate", z, FS, trial)
    assert not still.any()
    scores = fe.score_field(out, trial, still)
    for a in scores:
        assert a["still"] == 0.0
        # no model is identified on motion: either nothing is output yet (the pipeline's
        # warm-up) or what is output keeps gain 1
        if a["missing"] < 1.0:
            assert a["gain_output"] == pytest.approx(1.0, abs=0.02)
        else:
            assert np.isnan(a["gain_output"])


@pytest.mark.parametrize("scenario", ["host-timestamps", "telemetry-2hz"])
def test_stream_scenarios_keep_gain_and_beat_bias_removal(noise: np.ndarray, scenario: str) -> None:
    trial = fe.make_field_trial(scenario, FS)
    z = noise[:: trial.step][: trial.truth_dps.size] + trial.truth_dps[:, None]
    fs = FS / trial.step
    ms = fe.score_field(fe.run_pipeline("ms-rate", z, fs, trial), trial)
    bias = fe.score_field(fe.run_pipeline("none", z, fs, trial), trial)
    for m, b in zip(ms, bias, strict=True):
        assert m["gain"] == pytest.approx(1.0, abs=0.03)
        assert m["rms"] < b["rms"]
