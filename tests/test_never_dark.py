"""Never dark: before a model exists every sample goes out, as the measurement minus the best
bias known, marked as such; the run-time bias estimate is Fusion's (checked against
``imufusion.Bias``), never learns from motion and applies a bounded amount; at identification
the output changes by the bias change; the daemon says which mode the output is in (CSV flags,
NAMED_VALUE_FLOAT ``out_mode``, the summary's share per mode) and sends HIGHRES_IMU in every mode."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

from gyrod.cli import main
from gyrod.estimators.runtime_bias import RuntimeBiasSettings, RuntimeBiasState, update
from gyrod.pipeline import ModelSource, OutputBlock, OutputMode, Pipeline, PipelineSettings, PipelineState
from gyrod.replay import open_log
from gyrod.replay.csvlog import write_csv_log
from gyrod.samples import SampleBlock, SampleFlag

UNMODELLED = int(SampleFlag.UNMODELLED)
RUNTIME_BIAS = int(SampleFlag.RUNTIME_BIAS)
SAVED_BIAS = int(SampleFlag.SAVED_BIAS)
BIAS_DPS = np.array([0.5, -1.0, 2.0])


def fusion_reference(z_dps: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """imufusion.Bias sample by sample: (offset before each sample, corrected output), deg/s."""
    imufusion = pytest.importorskip("imufusion")
    b = imufusion.Bias()
    s = imufusion.BiasSettings()
    s.sample_rate = rate_hz
    b.set_settings(s)
    off = np.empty_like(z_dps)
    out = np.empty_like(z_dps)
    for i in range(z_dps.shape[0]):
        off[i] = b.get_offset()
        out[i] = b.update(z_dps[i])
    return off, out


def run_estimator(z_dps: np.ndarray, t_us: np.ndarray, chunk: int,
                  settings: RuntimeBiasSettings | None = None,
                  usable: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, RuntimeBiasState]:
    """The estimator over blocks of ``chunk`` samples: (bias applied, output) in deg/s, final state."""
    s = settings or RuntimeBiasSettings(max_offset_dps=100.0)
    st = RuntimeBiasState.start(np.zeros(z_dps.shape[1]))
    ok = np.ones(z_dps.shape, bool) if usable is None else usable
    biases, rates = [], []
    for a in range(0, len(t_us), chunk):
        o, st = update(s, st, t_us[a:a + chunk], np.deg2rad(z_dps[a:a + chunk]), ok[a:a + chunk])
        biases.append(o.bias_rad_s)
        rates.append(o.rate_rad_s)
    return np.rad2deg(np.concatenate(biases)), np.rad2deg(np.concatenate(rates)), st


def moving_then_still(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    z = BIAS_DPS + rng.normal(0.0, 0.3, (n, 3))
    z[5000:5600, 2] += 20.0  # turns well above the 3 deg/s threshold
    z[12000:12100, 0] -= 10.0
    return z


@pytest.mark.parametrize("chunk", [1, 7, 333, 4096])
def test_runtime_bias_is_fusions_rule(chunk: int) -> None:
    n = 20_000 if chunk > 1 else 8_000
    z = moving_then_still(n, 1)
    t = np.arange(n, dtype=np.int64) * 10_000
    off, out = fusion_reference(z, 100.0)
    bias, rate, st = run_estimator(z, t, chunk)
    # Fusion computes in float32: agreement to its precision, over turns and stillness alike
    np.testing.assert_allclose(bias, off, rtol=0, atol=2e-5)
    np.testing.assert_allclose(rate, out, rtol=0, atol=2e-5)
    assert st.learned > 0
    assert np.abs(off[-1] - BIAS_DPS).max() < 0.05  # both converged on the bias


def test_runtime_bias_gives_the_same_numbers_whatever_the_block_size() -> None:
    n = 12_000
    z = moving_then_still(n, 2)
    t = np.arange(n, dtype=np.int64) * 10_000
    ref_bias, ref_rate, ref_st = run_estimator(z, t, 4096)
    for chunk in (1, 5, 16, 17, 250):  # the plain loop (<= 16) and the vectorised path
        bias, rate, st = run_estimator(z, t, chunk)
        np.testing.assert_allclose(bias, ref_bias, rtol=0, atol=1e-12)
        np.testing.assert_allclose(rate, ref_rate, rtol=0, atol=1e-12)
        assert st.learned == ref_st.learned and st.still_since_us == ref_st.still_since_us


def test_runtime_bias_plain_loop_fallback_is_the_same_recursion(monkeypatch: pytest.MonkeyPatch) -> None:
    """The fallback that takes over where decisions keep flipping, forced on every stretch."""
    import gyrod.estimators.runtime_bias as rb

    n = 8_000
    z = moving_then_still(n, 3)
    t = np.arange(n, dtype=np.int64) * 10_000
    off, out = fusion_reference(z, 100.0)
    monkeypatch.setattr(rb, "_MIN_STEP", 10**9)
    bias, rate, st = run_estimator(z, t, 1000)
    np.testing.assert_allclose(bias, off, rtol=0, atol=2e-5)
    np.testing.assert_allclose(rate, out, rtol=0, atol=2e-5)
    assert st.learned > 0


def test_runtime_bias_matches_fusion_on_recorded_adis16405() -> None:
    path = shared_file("adis16405/imu1_gyro_first60min_100hz.csv")
    blocks = open_log(str(path), block_size=4096)
    t = np.concatenate([b.t_us for _, b in zip(range(3), blocks, strict=False)])
    blocks = open_log(str(path), block_size=4096)
    z = np.rad2deg(np.concatenate([b.rate_rad_s for _, b in zip(range(3), blocks, strict=False)]))
    off, _ = fusion_reference(z, 100.0)
    bias, _, _ = run_estimator(z, t, 1000)
    np.testing.assert_allclose(bias, off, rtol=0, atol=2e-5)
    # the sensor is still: Fusion's rule has learned most of the recorded bias (+0.40, -0.42, -0.29) in 123 s
    assert np.abs(bias[-1] - np.array([0.40, -0.42, -0.29])).max() < 0.1


def test_runtime_bias_never_learns_a_turn_above_the_threshold_and_applies_a_bounded_amount() -> None:
    rng = np.random.default_rng(7)
    n = 30_000
    t = np.arange(n, dtype=np.int64) * 10_000
    z = BIAS_DPS + rng.normal(0.0, 0.3, (n, 3))
    z[:, 1] += 5.0 * np.sin(2 * np.pi * 0.2 * np.arange(n) / 100.0)  # y rocks at 5 deg/s all the time
    bias, rate, st = run_estimator(z, t, 500)
    assert st.learned == 0 and (bias == 0.0).all()  # never still: nothing learned, the output is measured
    np.testing.assert_allclose(rate, z, rtol=0, atol=1e-12)
    # a slow constant turn (1 deg/s, below the threshold) is learned like a bias (gyro data alone
    # cannot tell them apart), but what is removed is bounded
    still = BIAS_DPS + rng.normal(0.0, 0.3, (n, 3))
    still[:, 0] += 1.0  # x: 1.5 deg/s in all
    bounded = RuntimeBiasSettings(max_offset_dps=0.5)
    bias2, _, st2 = run_estimator(still, t, 500, bounded)
    assert np.abs(bias2).max() <= 0.5 + 1e-12
    assert st2.offset_rad_s[0] > np.deg2rad(1.4)  # the estimate followed, the output removed at most 0.5


def test_runtime_bias_does_not_learn_across_unusable_samples_or_gaps() -> None:
    rng = np.random.default_rng(8)
    n = 4000
    t = np.arange(n, dtype=np.int64) * 10_000
    z = BIAS_DPS + rng.normal(0.0, 0.3, (n, 3))
    usable = np.ones((n, 3), bool)
    usable[::200, 1] = False  # an unusable sample every 2 s: never 3 s still
    bias, rate, st = run_estimator(z, t, 333, usable=usable)
    assert st.learned == 0 and np.isnan(rate[::200, 1]).all() and np.isfinite(bias).all()
    t_gap = np.arange(n, dtype=np.int64) * 4_000_000  # every step a 4 s gap: longer than the period
    _, _, st3 = run_estimator(z, t_gap, 333)
    assert st3.learned == 0


def static_log(n: int, rate_hz: float, seed: int, bias_dps: np.ndarray = BIAS_DPS) -> SampleBlock:
    rng = np.random.default_rng(seed)
    t = np.rint(np.arange(n) * 1e6 / rate_hz).astype(np.int64)
    return SampleBlock.build(t, np.deg2rad(bias_dps + rng.normal(0.0, 0.3, (n, 3))), seq=np.arange(n))


def feed(p: Pipeline, block: SampleBlock, chunk: int) -> OutputBlock:
    outs = [o for i in range(0, len(block), chunk) if (o := p.process(block.slice(i, i + chunk))) is not None]
    return OutputBlock.concat(outs)


def test_every_sample_out_from_the_first_marked_until_the_model_and_no_jump_beyond_the_bias_change() -> None:
    """Method ``none`` outputs z - b exactly: the first filtered sample differs from the
    unmodelled output it follows by the bias change alone."""
    block = static_log(4000, 100.0, 3)
    p = Pipeline(PipelineSettings(method="none", warmup_s=20.0, refit_s=1e9, ring_capacity=8192))
    out = feed(p, block, 257)
    assert p.state is PipelineState.ACTIVE
    np.testing.assert_array_equal(out.t_us, block.t_us)  # every sample, from the first
    unmod = (out.flags & UNMODELLED) != 0
    k = int(np.count_nonzero(unmod))
    assert k == 2000 and unmod[:k].all() and not unmod[k:].any()  # marked until the model (20 s at 100 Hz)
    assert p.counters.unmodelled_out == k and p.counters.samples_out == 4000
    # before 3 s of stillness nothing is known: the output is the measurement
    np.testing.assert_array_equal(out.rate_rad_s[:300], block.rate_rad_s[:300])
    assert not (out.flags[:301] & RUNTIME_BIAS).any() and (out.flags[400:k] & RUNTIME_BIAS).all()
    b_last = np.array([out.axes[a].bias_rad_s[k - 1] for a in range(3)])
    b_first = np.array([out.axes[a].bias_rad_s[k] for a in range(3)])
    step = out.rate_rad_s[k] - (block.rate_rad_s[k] - b_last)  # the output's change beyond the measurement's
    np.testing.assert_allclose(step, -(b_first - b_last), rtol=0, atol=1e-15)
    # 17 s of learning from 0 at Fusion's 0.02 Hz: what is left of the bias is exp(-2 pi 0.02 17) of it
    left = np.abs(BIAS_DPS) * np.exp(-2 * np.pi * 0.02 * 17.0)
    assert (np.abs(np.rad2deg(b_first - b_last)) <= left + 0.05).all()


def test_a_warmup_that_cannot_complete_keeps_outputting_and_says_why_once() -> None:
    rng = np.random.default_rng(4)
    n = 40_000  # 400 s at 100 Hz, moving throughout
    t_s = np.arange(n) / 100.0
    z = BIAS_DPS + rng.normal(0.0, 0.3, (n, 3))
    z[:, 0] += 20.0 * np.sin(2 * np.pi * 0.1 * t_s)
    z[:, 2] += 8.0 * np.sin(2 * np.pi * 0.37 * t_s)
    block = SampleBlock.build(np.rint(t_s * 1e6).astype(np.int64), np.deg2rad(z))
    p = Pipeline(PipelineSettings(warmup_s=60.0, refit_s=1e9))
    out = feed(p, block, 1000)
    notices = [x.text for x in p.pop_notices() if x.text.startswith("warm-up did not complete")]
    assert p.state is PipelineState.WARMUP and len(notices) == 1 and "output goes on unmodelled" in notices[0]
    assert len(out) == n and ((out.flags & UNMODELLED) != 0).all()
    assert p.runtime_bias is not None and p.runtime_bias.learned == 0  # never still: nothing learned
    np.testing.assert_array_equal(out.rate_rad_s, block.rate_rad_s)  # the measurement, marked as such
    assert p.mode is OutputMode.UNMODELLED


def test_a_saved_state_not_usable_as_a_model_gives_the_bias_removed() -> None:
    first = Pipeline(PipelineSettings(warmup_s=20.0, refit_s=1e9, sensor="generic"))
    feed(first, static_log(3000, 100.0, 5), 500)
    state = first.export_state()
    assert state is not None
    # another sensor profile: the model is not used, its bias is
    p = Pipeline(PipelineSettings(warmup_s=20.0, refit_s=1e9, sensor="adis16405"), saved=state)
    assert p.counters.saved_state_rejected == 1 and p.saved_bias_rad_s is not None
    saved_bias = np.array([m.bias_rad_s for m in first.methods])
    np.testing.assert_allclose(p.saved_bias_rad_s, saved_bias, rtol=0, atol=1e-15)
    block = static_log(1000, 100.0, 6)
    out = feed(p, block, 100)
    assert ((out.flags & UNMODELLED) != 0).all()
    head = slice(0, 300)  # before 3 s of stillness: the saved bias, flagged SAVED_BIAS
    assert ((out.flags[head] & SAVED_BIAS) != 0).all() and not (out.flags[head] & RUNTIME_BIAS).any()
    np.testing.assert_allclose(out.rate_rad_s[head], block.rate_rad_s[head] - saved_bias, rtol=0, atol=1e-15)
    assert ((out.flags[400:] & RUNTIME_BIAS) != 0).all() and not (out.flags[400:] & SAVED_BIAS).any()
    # a saved state at another rate: rejected after its rate check, its bias kept for the warm-up
    q = Pipeline(PipelineSettings(warmup_s=20.0, refit_s=1e9, sensor="generic"), saved=state)
    out_q = feed(q, static_log(1000, 50.0, 7), 100)
    assert q.counters.saved_state_rejected == 1 and q.model_source is ModelSource.NONE
    np.testing.assert_allclose(q.saved_bias_rad_s, saved_bias, rtol=0, atol=1e-15)
    late = (out_q.flags & UNMODELLED) != 0
    assert late.sum() > 900 and ((out_q.flags[late][:100] & SAVED_BIAS) != 0).all()


def test_identification_on_recorded_adis16405_jumps_by_the_bias_change() -> None:
    """The default method on the recorded sensor: 60 s unmodelled, then filtered; the first
    second goes out; the mean output changes at identification by the bias change within the
    noise of the means."""
    path = shared_file("adis16405/imu1_gyro_first60min_100hz.csv")
    blocks = [b for _, b in zip(range(3), open_log(str(path), block_size=4096), strict=False)]
    block = SampleBlock.concat(blocks)
    p = Pipeline(PipelineSettings(warmup_s=60.0, refit_s=1e9, sensor="adis16405"))
    out = feed(p, block, 256)
    np.testing.assert_array_equal(out.t_us, block.t_us)
    first_s = out.t_us < out.t_us[0] + 1_000_000
    assert first_s.sum() == 100 and np.isfinite(out.rate_rad_s[first_s]).all()
    unmod = (out.flags & UNMODELLED) != 0
    k = int(np.count_nonzero(unmod))
    assert 6000 <= k <= 6100 and unmod[:k].all() and not unmod[k:].any()
    d_bias = np.array([out.axes[a].bias_rad_s[k] - out.axes[a].bias_rad_s[k - 1] for a in range(3)])
    w = 1000  # 10 s either side
    before = out.rate_rad_s[k - w:k].mean(axis=0)
    after = out.rate_rad_s[k:k + w].mean(axis=0)
    noise = np.std(block.rate_rad_s[:k], axis=0) / np.sqrt(w)
    assert (np.abs(after - before) <= np.abs(d_bias) + 4 * np.sqrt(2) * noise).all()
    assert np.abs(np.rad2deg(d_bias)).max() < 0.05  # the run-time estimate was near the model's bias


def test_daemon_replay_of_low_rate_telemetry_outputs_every_sample(capsys: pytest.CaptureFixture[str],
                                                                   tmp_path: Path) -> None:
    for name, want, last_mode in (("ardusub/corrupt_2023-04-18.tlog", 600, "unmodelled (bias: runtime)"),
                                  ("ardusub/small.tlog", 500, "filtered")):
        path = shared_file(name)
        out_csv = tmp_path / "o.csv"
        code = main(["--replay", str(path), "--speed", "max", "--summary-json", "--status", "on",
                     "--out", f"csv:{out_csv}"])
        captured = capsys.readouterr()
        assert code == 0, captured.err
        s = json.loads(captured.out.strip().splitlines()[-1])
        status = [x for x in captured.err.split("\r") if x.startswith("gyrod ")]
        assert status and f" {last_mode} " in status[-1], status[-1:]
        p = s["pipeline"]
        rows = np.genfromtxt(out_csv, delimiter=",", names=True)
        assert len(rows) >= want
        assert len(rows) == p["samples_out"] == p["samples_in"] - p["out_of_order"] - p["duplicates"]
        flags = rows["flags"].astype(np.int64)
        assert flags[0] & UNMODELLED  # from the first sample, marked
        m = s["modes"]
        assert m["samples"]["unmodelled"] == int(np.count_nonzero(flags & UNMODELLED))
        assert sum(m["samples"].values()) == len(rows)
        assert abs(sum(m["share"].values()) - 1.0) < 1e-12
        assert m["now"] == last_mode.split()[0]


def test_highres_imu_and_out_mode_go_out_before_a_model(tmp_path: Path) -> None:
    from e2e_util import Receiver, finish, free_udp_port, gyrod

    n = 1500  # 15 s at 100 Hz: shorter than the warm-up, so nothing is ever modelled
    log = tmp_path / "short.csv"
    write_csv_log(log, static_log(n, 100.0, 9))
    port = free_udp_port()
    rx = Receiver(port)
    rx.start()
    daemon = gyrod("--replay", str(log), "--speed", "5", "--warmup-s", "60", "--out", f"udpout:127.0.0.1:{port}",
                   "--summary-json", "--status", "off")
    try:
        daemon.wait(timeout=60)
        assert rx.wait_for(lambda g: len(g.highres) >= n, 10)
    finally:
        out, err = finish(daemon)
        rx.stop()
    assert daemon.returncode == 0, err
    got = rx.got
    assert len(got.highres) == n
    assert set(got.heartbeats) == {1}  # MAV_STATE_BOOT throughout: no model
    assert set(got.named_all["out_mode"]) == {2.0}  # unmodelled
    s = json.loads(out.strip().splitlines()[-1])
    assert s["modes"]["share"]["unmodelled"] == 1.0 and s["modes"]["now"] == "unmodelled"
