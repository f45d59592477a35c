"""Fusion of several IMUs (gyrod.fusion): the weights, the votes, the blend at a vote, and the
figures the fusion is held to (simulated and real ADIS16405 noise)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import shared_file

from gyrod.estimators.filtering import AxisOutput
from gyrod.fusion import (
    Aligned,
    FusedBlock,
    Fusion,
    FusionCounters,
    FusionSettings,
    FusionState,
    SensorState,
    Vote,
    inverse_variance,
    vote_step,
)
from gyrod.lab import fusion_eval as fe
from gyrod.pipeline import Notice, OutputBlock
from gyrod.samples import RAD_PER_DEG

SIG = 0.38 * RAD_PER_DEG


def out_block(t_us: np.ndarray, y: np.ndarray, raw: np.ndarray | None = None,
              flags: np.ndarray | None = None) -> OutputBlock:
    """An OutputBlock as a pipeline gives one (bias 0), rates rad/s."""
    n = t_us.shape[0]
    raw = y if raw is None else raw
    axes = tuple(AxisOutput(y[:, a], np.zeros(n), np.ones(n), np.full(n, np.nan), np.full(n, np.nan),
                            np.ones(n, bool)) for a in range(3))
    return OutputBlock(t_us.astype(np.int64), np.arange(n, dtype=np.int64), raw, y, np.full(n, np.nan),
                       np.zeros(n, np.uint32) if flags is None else flags.astype(np.uint32),
                       (axes[0], axes[1], axes[2]))


def run_fusion(ys: list[np.ndarray], sig: list[float], settings: FusionSettings | None = None,
               block: int = 50, raws: list[np.ndarray] | None = None,
               keep: list[np.ndarray] | None = None) -> tuple[FusedBlock, Fusion]:
    """Push each sensor's rates (n, 3) at 100 Hz in blocks, pull everything."""
    n_s, n = len(ys), ys[0].shape[0]
    f = Fusion(settings or FusionSettings(n_s))
    for i in range(n_s):
        f.set_noise(i, np.full(3, sig[i]))
    t = np.arange(n, dtype=np.int64) * 10_000
    got = []
    for k in range(0, n, block):
        sl = slice(k, k + block)
        for i in range(n_s):
            m = np.ones(t[sl].shape[0], bool) if keep is None else keep[i][sl]
            raw = None if raws is None else raws[i][sl][m]
            f.push(i, out_block(t[sl][m], ys[i][sl][m], raw))
        fb = f.pull()
        if fb is not None:
            got.append(fb)
    fb = f.pull(final=True)
    if fb is not None:
        got.append(fb)
    cat = FusedBlock(*(np.concatenate([getattr(g, name) for g in got]) for name in FusedBlock.__slots__))
    return cat, f


def test_inverse_variance_matches_the_formula() -> None:
    rng = np.random.default_rng(0)
    y = rng.normal(size=(4, 3))
    sig = rng.uniform(0.1, 2.0, size=(4, 3))
    use = np.ones((4, 3), bool)
    use[1, 2] = False
    fused, sf, w = inverse_variance(y, sig, use)
    for a in range(3):
        idx = [i for i in range(4) if use[i, a]]
        wi = 1.0 / sig[idx, a] ** 2
        assert fused[a] == pytest.approx(float(np.sum(wi * y[idx, a]) / np.sum(wi)), rel=1e-12)
        assert sf[a] == pytest.approx(float(1.0 / np.sqrt(np.sum(wi))), rel=1e-12)
        assert w[:, a].sum() == pytest.approx(1.0)
    assert w[1, 2] == 0.0
    assert np.isnan(inverse_variance(y, sig, np.zeros((4, 3), bool))[0]).all()


def test_three_simulated_sensors_cut_noise_by_sqrt3() -> None:
    """The target: three sensors of independent noise through their own pipelines
    (method none: bias removal only, so the output noise is the sensor's); the fused noise
    density within 10 % of 1/sqrt(3) of one sensor's."""
    noise = fe.simulate(3, 180.0, seed=3)
    r = fe.run_array(noise, np.zeros((18_000, 3)), 100.0, method="none")
    f = fe.noise_figures(r)
    ratio = f["ratio_std_mean"]
    assert np.all(np.abs(ratio * math.sqrt(3) - 1.0) < 0.10), ratio
    assert np.all(np.abs(ratio * math.sqrt(3) - 1.0) < 0.03), ratio  # measured 0.578-0.583 here
    assert r.counters["votes_out"] == 0


def test_three_real_adis16405_runs_cut_noise_by_sqrt3() -> None:
    """The same on real noise: the shared ADIS16405 runs 1, 2, 3 as three sensors."""
    for rel in fe.RUNS:
        shared_file(rel)
    noise, fs = fe.load_real(180.0)
    r = fe.run_array(noise, np.zeros((18_000, 3)), fs, method="none")
    f = fe.noise_figures(r)
    assert np.all(np.abs(f["ratio_std_mean"] * math.sqrt(3) - 1.0) < 0.10), f["ratio_std_mean"]
    assert r.counters["votes_out"] == 0


def test_unequal_noise_is_weighted_by_inverse_variance() -> None:
    rng = np.random.default_rng(7)
    sig = [0.2 * RAD_PER_DEG, 0.4 * RAD_PER_DEG, 0.8 * RAD_PER_DEG]
    ys = [rng.normal(0.0, s, (20_000, 3)) for s in sig]
    fb, f = run_fusion(ys, sig)
    expect = 1.0 / math.sqrt(sum(1.0 / s**2 for s in sig))
    assert np.std(fb.rate_rad_s[1000:], axis=0) == pytest.approx(np.full(3, expect), rel=0.03)
    w = fb.weights[-1, :, 0]
    np.testing.assert_allclose(w, np.array([16.0, 4.0, 1.0]) / 21.0, rtol=1e-12)
    np.testing.assert_allclose(fb.sigma_rad_s[-1], expect, rtol=1e-12)


@pytest.mark.parametrize("kind", ["stuck", "railed", "railed-unknown-range"])
def test_stuck_or_railed_sensor_mid_run(kind: str) -> None:
    """The fault target (ms-rate, a 0.2 Hz 10 deg/s sine on every axis, simulated
    ADIS16405-level sensors): the fused error (0.5 s rolling RMS) never exceeds twice the single
    healthy sensor's error during the fault, and the output is back at the other sensors'
    fused level within 2 s; the sensor is voted out and back in after the fault."""
    seconds = fe.STILL_S + 90.0
    n = int(seconds * 100)
    noise = fe.simulate(3, seconds, seed=11)
    truth = np.stack([fe.make_truth("sin0.2", n, 100.0, seed=a) for a in range(3)], axis=1)
    fault = fe.Fault(kind, t0_s=fe.STILL_S + 20.0, dur_s=20.0)
    rng_known = None if kind == "railed-unknown-range" else (fe.RANGE_DPS * RAD_PER_DEG,) * 3
    run = fe.run_array(noise, truth, 100.0, fault=fault, fusion=FusionSettings(3, range_rad_s=rng_known))
    rest = fe.run_array(noise[1:], truth, 100.0, fusion=FusionSettings(2))
    g = fe.fault_figures(run, rest, fault, healthy=1)
    assert g["peak_ratio"] <= 2.0, g
    assert g["return_s"] <= 2.0, g
    assert g["vote_s"] <= 0.5, g
    c = run.counters
    assert c["out_stuck"] + c["out_railed"] >= 1 and c["votes_out"] >= 1
    assert c["votes_in"] >= 4  # three joins, then IMU 0 back after the fault
    assert any("IMU 0 voted out" in x.text for x in run.notices)
    assert any("IMU 0 back in" in x.text for x in run.notices)
    a = int((fault.t0_s + fault.dur_s + 3.0) * 100)
    assert int(run.votes[a, 0]) == 0  # a member again


def test_output_does_not_jump_at_a_vote() -> None:
    """Sensor 0 drifts away slowly until it is voted out for disagreeing: at the vote the
    output keeps its value and then moves by at most sigma_f per sample; 2 s later the drift
    has left the output entirely."""
    n = 1000
    sig = 0.003
    ramp = np.zeros((n, 3))
    ramp[100:, 0] = np.arange(n - 100) * 4e-4  # rad/s per sample
    ys = [ramp, np.zeros((n, 3)), np.zeros((n, 3))]
    raws = [y + np.random.default_rng(i).normal(0, 1e-3, (n, 3)) for i, y in enumerate(ys)]  # not stuck
    fb, f = run_fusion(ys, [sig] * 3, FusionSettings(3, floor_dps=0.0), raws=raws)
    assert f.counters.out_disagree == 1 and f.counters.votes_out == 1
    k = int(np.argmax(fb.votes[:, 0] & int(Vote.DISAGREE)))
    assert 100 < k < n - 300
    jump_without_blend = abs(float(ramp[k, 0]) / 3.0)
    assert jump_without_blend > 1.2 * sig / math.sqrt(3)  # the blend has something to do
    d = np.abs(np.diff(fb.rate_rad_s[:, 0]))
    sig_f = fb.sigma_rad_s[:, 0]
    assert np.all(d[k - 1 :] <= sig_f[k:] * (1 + 1e-9) + 1e-15)
    assert np.all(fb.rate_rad_s[k + 200 :, 0] == 0.0)


def test_two_sensors_disagreeing_keep_the_one_whose_model_holds() -> None:
    """With two sensors a disagreement cannot say which is wrong: a notice says so, and the
    one whose noise no longer matches its identified level goes out."""
    rng = np.random.default_rng(5)
    n = 3000
    good = rng.normal(0, SIG, (n, 3))
    bad = rng.normal(0, SIG, (n, 3))
    bad[1000:] = rng.normal(0, 4 * SIG, (n - 1000, 3)) + 3.0 * RAD_PER_DEG
    fb, f = run_fusion([bad, good], [SIG, SIG])
    assert f.counters.ambiguous >= 1
    texts = [x.text for x in f.notices]
    assert any("cannot tell which" in t and "keeping IMU 1" in t for t in texts), texts
    assert int(fb.votes[-1, 0]) & int(Vote.AMBIGUOUS)
    assert int(fb.votes[-1, 1]) == 0


def test_silent_sensor_is_voted_out_and_back_without_stopping_the_output() -> None:
    rng = np.random.default_rng(9)
    n = 2000
    ys = [rng.normal(0, SIG, (n, 3)) for _ in range(3)]
    keep = [np.ones(n, bool) for _ in range(3)]
    keep[0][500:800] = False  # instance 0 (the timeline) silent for 3 s
    fb, f = run_fusion(ys, [SIG] * 3, keep=keep)
    assert f.counters.out_silent == 1
    t = fb.t_us
    assert np.all(np.diff(t) > 0)
    assert np.max(np.diff(t)) <= 10_000 * 51  # at most the silence test's 0.5 s without output
    assert int(fb.votes[-1, 0]) == 0
    assert any("IMU 0 back in" in x.text for x in f.notices)


def test_nan_samples_have_no_weight_and_count() -> None:
    rng = np.random.default_rng(4)
    n = 1500
    ys = [rng.normal(0, SIG, (n, 3)) for _ in range(3)]
    ys[2][600:610] = np.nan
    fb, f = run_fusion(ys, [SIG] * 3)
    assert np.isfinite(fb.rate_rad_s).all()
    assert f.counters.out_not_finite == 1
    assert np.all(fb.weights[600 - 1 : 610 - 1, 2] == 0.0) or np.all(fb.weights[600:610, 2] == 0.0)
    assert int(fb.votes[-1, 2]) == 0


def _aligned(n: int, ys: np.ndarray, stuck: np.ndarray | None = None) -> Aligned:
    m, ns = n, ys.shape[1]
    return Aligned(np.arange(m, dtype=np.int64) * 10_000, ys, ys.copy(), np.zeros_like(ys),
                   np.zeros((m, ns), np.uint32), np.zeros((m, ns), np.int64) if stuck is None else stuck,
                   np.ones((m, ns)), np.full((m, ns), np.nan), np.zeros((m, ns), bool), np.ones((m, ns), bool))


@pytest.mark.parametrize("fault", [False, True])
def test_vectorised_span_equals_the_per_sample_rule(fault: bool) -> None:
    rng = np.random.default_rng(12)
    n, ns = 3000, 3
    ys = rng.normal(0, SIG, (n, ns, 3))
    stuck = np.zeros((n, ns), np.int64)
    if fault:
        ys[1200:, 0, 1] += 2.0 * RAD_PER_DEG  # a drift step: a vote, then the per-sample path
        stuck[2000:2100, 2] = np.arange(100)  # and a stuck stretch of another
    res = []
    for fast in (True, False):
        st = FusionState([SensorState(out=Vote.NONE, sigma_rad_s=np.full(3, SIG)) for _ in range(ns)],
                         members=(1 << ns) - 1)
        notes: list[Notice] = []
        c = FusionCounters()
        fb = vote_step(FusionSettings(ns), st, _aligned(n, ys, stuck), (0, 1, 2), notes, c, fast=fast)
        res.append((fb, [x.text for x in notes], c.as_dict()))
    (a, na, ca), (b, nb, cb) = res
    np.testing.assert_allclose(a.rate_rad_s, b.rate_rad_s, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(a.votes, b.votes)
    assert na == nb and ca == cb
    if fault:
        assert ca["out_disagree"] >= 1 and ca["out_stuck"] == 1


def test_vectorised_ewma_equals_scipy_lfilter() -> None:
    """The disagreement EWMA (numpy, chunked) against scipy's lfilter of the same recursion."""
    from scipy.signal import lfilter

    from gyrod.fusion import ewma

    rng = np.random.default_rng(7)
    for alpha in (1e-4, 0.04, 0.5, 0.999):
        r = rng.normal(size=(5000, 3, 3))
        e0 = rng.normal(size=(3, 3))
        ref = lfilter([alpha], [1.0, alpha - 1.0], r, axis=0, zi=((1.0 - alpha) * e0)[None])[0]
        np.testing.assert_allclose(ewma(r, alpha, e0), ref, rtol=0, atol=1e-12)
