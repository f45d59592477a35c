"""ms-rate outside the lab protocol, on real ADIS16405 noise (run 2, not the tuning run):
knocks, vibration lines from 5 Hz to near Nyquist, vibration from power-on, broadband
vibration, and the sensor's own noise hump (the z axis has one at 20-22 Hz) that must not be
taken for a line.  Each trial: 60 s still (the identification window), then the scored part.
"Bias removal" is the reference the issue sets: z - mean(still window)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_file

from gyrod.estimators.ratekf import make_rate_filter

FS = 100.0
D2R = np.pi / 180.0
N0 = 6000  # 60 s still
N = N0 + 30000  # + 300 s scored


@pytest.fixture(scope="module")
def noise_dps() -> np.ndarray:
    import pyarrow.csv as pacsv

    t = pacsv.read_csv(shared_file("adis16405/imu2_100hz.csv.gz"))
    a = np.column_stack([t[c].to_numpy() for c in ("gx_dps", "gy_dps", "gz_dps")])
    return np.ascontiguousarray(a[100_000 : 100_000 + N])  # a stretch away from the start


def _run(z_dps: np.ndarray, **settings: float) -> tuple[np.ndarray, object]:
    z = z_dps * D2R
    m = make_rate_filter(z[:N0], FS, **settings)
    out = m.process(z, np.ones(z.size, bool))
    return out.rate_rad_s / D2R, m


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x**2)))


def _bias_removal_rms(z_dps: np.ndarray, truth: np.ndarray, s: slice) -> float:
    return _rms(z_dps[s] - z_dps[:N0].mean() - truth[s])


def _line(f_hz: float, amp_dps: float = 1.0, start: int = N0, phase: float = 0.3) -> np.ndarray:
    t = np.arange(N) / FS
    x = amp_dps * np.sin(2 * np.pi * f_hz * t + phase)
    x[:start] = 0.0
    return x


def test_knock_recovers_within_3_s(noise_dps: np.ndarray) -> None:
    """5 samples of a 15 deg/s half-sine every 60 s on a still sensor: every knock's bout is
    over within 3 s, and from then on the output is back to the still truth: <= 0.01 deg/s
    RMS on every axis.  On this stretch one z knock lands on a bias excursion (the long scales
    at ~3 sigma before it); before the quiet test clipped samples beyond k_on sigma_0 (eq. 8b')
    the knock's area held scale 4 out of quiet for 4.6 s (z: 0.024 deg/s); now 1.4 s, 0.000."""
    truth = np.zeros(N)
    starts = range(N0 + 1000, N - 6000, 6000)
    for k in starts:
        truth[k : k + 5] = 15 * np.sin(np.pi * (np.arange(5) + 0.5) / 5)
    after = np.zeros(N, bool)
    for k in starts:
        after[k + 300 : k + 6000] = True
    per_axis = []
    for axis in range(3):
        z = (noise_dps[:, axis] + truth) * D2R
        m = make_rate_filter(z[:N0], FS)
        o = m.process(z, np.ones(z.size, bool))
        assert not any(o.moving[k + 300] for k in starts), axis
        per_axis.append(_rms(o.rate_rad_s[after] / D2R - truth[after]))
    assert max(per_axis) <= 0.01


@pytest.mark.parametrize("f_hz", [5.0, 13.0, 45.0])
@pytest.mark.parametrize("axis", [0, 2])
def test_vibration_line_neither_amplified_nor_erased(noise_dps: np.ndarray, f_hz: float, axis: int) -> None:
    """A 1 deg/s line from 60 s (it is real rotation: the truth holds it): better than bias
    removal by at least half, and the line is found within 30 s at its frequency."""
    truth = _line(f_hz)
    z = noise_dps[:, axis] + truth
    out, m = _run(z)
    s = slice(N0, None)
    assert _rms(out[s] - truth[s]) <= 0.5 * _bias_removal_rms(z, truth, s)
    assert any(abs(h - f_hz) < 0.05 for h in m.lines_hz)  # type: ignore[attr-defined]


@pytest.mark.parametrize("axis", [0, 2])
def test_vibration_from_power_on_is_kept(noise_dps: np.ndarray, axis: int) -> None:
    """Engine on from power-on: a 1 deg/s 12 Hz line already in the identification window is
    neither taken for noise (R inflated) nor erased; it is tracked from the first sample."""
    truth = _line(12.0, start=0)
    z = noise_dps[:, axis] + truth
    out, m = _run(z)
    s = slice(N0, None)
    assert _rms(out[s] - truth[s]) <= 0.3 * _bias_removal_rms(z, truth, s)
    fresh = make_rate_filter(z[:N0] * D2R, FS)
    assert [round(h, 1) for h in fresh.lines_hz] == [12.0]


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_broadband_vibration_not_worse_than_bias_removal(noise_dps: np.ndarray, axis: int) -> None:
    """0.7 deg/s RMS of 10-40 Hz band-limited vibration from 60 s: nothing to model, so the
    output must not be worse than bias removal (the filter passes the measurement through)."""
    from scipy import signal

    rng = np.random.default_rng(7)
    sos = signal.butter(4, [10, 40], btype="band", fs=FS, output="sos")
    truth = signal.sosfilt(sos, rng.standard_normal(N))
    truth *= 0.7 / np.std(truth)
    truth[:N0] = 0.0
    z = noise_dps[:, axis] + truth
    out, _ = _run(z)
    s = slice(N0, None)
    assert _rms(out[s] - truth[s]) <= 1.01 * _bias_removal_rms(z, truth, s)


def test_sensor_noise_hump_is_not_a_line(noise_dps: np.ndarray) -> None:
    """The ADIS16405 z axis's own noise has a 20-22 Hz hump: still data stay exactly 0, with
    no line tracked at any time."""
    z = noise_dps[:, 2] * D2R
    m = make_rate_filter(z[:N0], FS)
    seen = []
    for i in range(N0, N, 500):
        o = m.process(z[i : i + 500], np.ones(500, bool))
        seen += m.lines_hz
        assert np.all(o.rate_rad_s == 0.0)
    assert seen == []


def test_line_search_block_split_and_state_round_trip(noise_dps: np.ndarray) -> None:
    """With a line tracked, any split into blocks and a JSON state round trip in the middle
    give bit-identical output."""
    z = (noise_dps[:, 0] + _line(8.0)) * D2R
    u = np.ones(N, bool)
    whole = make_rate_filter(z[:N0], FS).process(z, u).rate_rad_s
    m = make_rate_filter(z[:N0], FS)
    cuts = [0, 1, 511, 512, 513, 9000, 20000]
    parts = [m.process(z[a:b], u[a:b]).rate_rad_s for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
    assert m.lines_hz
    m2 = make_rate_filter(z[:N0], FS)
    m2.set_state(json.loads(json.dumps(m.get_state())))
    parts.append(m2.process(z[20000:], u[20000:]).rate_rad_s)
    assert np.array_equal(np.concatenate(parts), whole)


def test_restart_keeps_model_bias_and_lines(noise_dps: np.ndarray) -> None:
    z = (noise_dps[:, 0] + _line(8.0) + np.where(np.arange(N) > 20000, 5.0, 0.0)) * D2R
    m = make_rate_filter(z[:N0], FS)
    o = m.process(z[:25000], np.ones(25000, bool))
    assert o.moving[-1] and m.lines_hz
    before = m.get_state()
    m.restart()
    after = m.get_state()
    assert after["par"] == before["par"]
    assert o.bias_rad_s[-1] == m.process(z[25000:25001], np.ones(1, bool)).bias_rad_s[0]
    assert m.lines_hz == pytest.approx([8.0], abs=0.05)
    # motion is picked up again at once: gain 1 within 0.5 s of the restart
    o2 = m.process(z[25001:26000], np.ones(999, bool))
    assert np.mean(o2.rate_rad_s[50:]) / D2R == pytest.approx(5.0, abs=0.25)


def test_every_corner_validated_against_the_rate(noise_dps: np.ndarray) -> None:
    z = noise_dps[:N0, 0] * D2R
    make_rate_filter(z, FS, band_hz=28.0)  # was 'math domain error'
    make_rate_filter(z, FS, band_hz=39.0)
    with pytest.raises(ValueError, match="Nyquist"):
        make_rate_filter(z, FS, level_hz=60.0)
    with pytest.raises(ValueError, match="Nyquist"):
        make_rate_filter(z, FS, vib_bw_hz=80.0)


def test_from_state_continues_bit_exactly_without_identifying(noise_dps: np.ndarray) -> None:
    z = (noise_dps[:, 0] + _line(8.0)) * D2R
    u = np.ones(N, bool)
    m = make_rate_filter(z[:N0], FS)
    m.process(z[:20000], u[:20000])
    from gyrod.estimators.ratekf import RateFilter

    restored = RateFilter.from_state(json.loads(json.dumps(m.get_state())))
    assert np.array_equal(restored.process(z[20000:], u[20000:]).rate_rad_s, m.process(z[20000:], u[20000:]).rate_rad_s)
    with pytest.raises(ValueError):
        RateFilter.from_state({"name": "ms-fakf"})


@pytest.fixture(scope="module")
def run1_dps() -> np.ndarray:
    """A stretch of ADIS16405 run 1's held-out half (the tuning used the first 30 min)."""
    import pyarrow.csv as pacsv

    t = pacsv.read_csv(shared_file("adis16405/imu1_gyro_first60min_100hz.csv"))
    a = np.column_stack([t[c].to_numpy() for c in ("gx_dps", "gy_dps", "gz_dps")])
    return np.ascontiguousarray(a[200_000 : 200_000 + N])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_broadband_pass_through_survives_gate_restarts(run1_dps: np.ndarray, axis: int) -> None:
    """Broadband 10-40 Hz vibration (0.7 deg/s RMS) on run 1: the rate gate restarts the
    filter inside the bout now and then (a large innovation); pass-through (eq. 11b) must
    survive those restarts, so from 1 s after the onset the output is z - b at every sample
    and the error is not above bias removal's.  Before the fix each restart gave 0.1 s of
    filter output (x: 70 restarts in 600 s, +7 (deg/s)^2 samples of squared error)."""
    from scipy import signal

    rng = np.random.default_rng(11)
    sos = signal.butter(4, [10, 40], btype="band", fs=FS, output="sos")
    truth = signal.sosfilt(sos, rng.standard_normal(N))
    truth *= 0.7 / np.std(truth)
    truth[:N0] = 0.0
    z = run1_dps[:, axis] + truth
    zr = z * D2R
    m = make_rate_filter(zr[:N0], FS)
    o = m.process(zr, np.ones(N, bool))
    s = slice(N0 + int(FS), None)  # from 1 s after the onset: detection is done
    gate_k = m.settings.gate_k
    restarts = o.moving[s] & (o.innovation_rad_s[s] ** 2 > gate_k**2 * o.innovation_var[s])
    assert restarts.sum() >= 3  # the scenario exercises the restart path
    assert np.all(o.moving[s])
    out_dps = o.rate_rad_s / D2R
    zb_dps = (zr - o.bias_rad_s) / D2R
    # pass-through at every sample, restarts included (bit-exact: the output is z - b itself)
    assert np.array_equal(out_dps[s], zb_dps[s])
    # the same as bias removal but for ms-rate's tracked b against the window mean (measured:
    # 1e-5 deg/s on x; without the fix +3e-4 / +2e-4 / +7e-5 on x / y / z)
    assert _rms(out_dps[s] - truth[s]) <= 1.0001 * _bias_removal_rms(z, truth, s)
