"""A gyro that never lies in the field (issue 9): motion inside the warm-up, outages and
restarts in motion, low-rate logs, warm-ups that cannot complete.

Real static noise: the ADIS16405 run ``imu2_100hz.csv.gz`` of ../shared/data (bias
included), plus a synthetic truth.  Gain = least-squares slope of output on truth
(through the origin) over the stated window.  The filter's internals are tuned by another
engineer: these tests assert behaviour (gain, flags, counts), not filter numbers.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import numpy.typing as npt
import pytest
from conftest import shared_file

from gyrod.cli import main
from gyrod.pipeline import ModelSource, OutputBlock, Pipeline, PipelineSettings, PipelineState
from gyrod.replay.csvlog import load_csv_log
from gyrod.samples import SampleBlock, SampleFlag
from gyrod.warmup import Stretch, Verdict

RATE_HZ = 100.0
FIELD_ROWS = 60_000  # 10 minutes of the 100 Hz run


@pytest.fixture(scope="module")
def adis_noise_dps() -> npt.NDArray[np.float64]:
    """(FIELD_ROWS, 3) real static ADIS16405 gyro samples, deg/s, bias included."""
    import pyarrow.csv as pacsv

    path = shared_file("adis16405/imu2_100hz.csv.gz")
    tab = pacsv.read_csv(path, read_options=pacsv.ReadOptions(block_size=1 << 22))
    g = np.column_stack([tab.column(c).to_numpy() for c in ("gx_dps", "gy_dps", "gz_dps")])
    return np.ascontiguousarray(g[:FIELD_ROWS], np.float64)


def t_axis_s(n: int) -> npt.NDArray[np.float64]:
    return np.arange(n) / RATE_HZ


def block_of(t_s: npt.NDArray[np.float64], rate_dps: npt.NDArray[np.float64]) -> SampleBlock:
    return SampleBlock.build(np.rint(t_s * 1e6).astype(np.int64), np.deg2rad(rate_dps))


def feed(p: Pipeline, b: SampleBlock, size: int = 256, unmodelled: bool = False) -> OutputBlock | None:
    """The filtered output of ``b`` fed in blocks of ``size`` (None when there is none); with
    ``unmodelled`` the warm-up's unmodelled output too (tests/test_never_dark.py checks it)."""
    outs = [o if unmodelled else o.filtered() for i in range(0, len(b), size)
            if (o := p.process(b.slice(i, i + size))) is not None]
    outs = [o for o in outs if len(o)]
    return OutputBlock.concat(outs) if outs else None


def gain(out: OutputBlock, truth_of: npt.NDArray[np.float64], t0_s: float, t1_s: float, axis: int) -> float:
    """Slope of output on truth (deg/s) over samples with t0 <= t < t1; ``truth_of`` is
    indexed by sample number (t_us / 10 ms)."""
    sel = (out.t_us >= t0_s * 1e6) & (out.t_us < t1_s * 1e6)
    assert sel.sum() > 0.8 * (t1_s - t0_s) * RATE_HZ, "the window is not covered by output"
    y = np.rad2deg(out.rate_rad_s[sel, axis])
    tr = truth_of[(out.t_us[sel] // 10_000).astype(np.int64)]
    return float(y @ tr / (tr @ tr))


def bout_truth(t_s: npt.NDArray[np.float64], t0_s: float, t1_s: float) -> npt.NDArray[np.float64]:
    """2 deg/s plus a 3 deg/s, 0.5 Hz sine between t0 and t1, 0 elsewhere."""
    truth = np.zeros_like(t_s)
    m = (t_s >= t0_s) & (t_s < t1_s)
    truth[m] = 2.0 + 3.0 * np.sin(2 * np.pi * 0.5 * (t_s[m] - t0_s))
    return truth


# -- 1. motion inside the warm-up ------------------------------------------------------------------
def test_motion_inside_the_warmup_is_not_identified_as_noise(adis_noise_dps: npt.NDArray[np.float64]) -> None:
    n = 36_000
    t = t_axis_s(n)
    truth = np.zeros(n)
    truth[(t >= 20) & (t < 40)] = 10.0  # a turn inside the 60 s warm-up
    truth[(t >= 300) & (t < 330)] = 5.0  # the turn that must come through
    rate = adis_noise_dps[:n].copy()
    rate[:, 0] += truth
    p = Pipeline(PipelineSettings())
    everything = feed(p, block_of(t, rate), size=4096, unmodelled=True)
    assert everything is not None
    out = everything.filtered()
    # the turn at 300 s comes through at gain 1 (before issue 9: 0.00, the warm-up took the first turn as noise)
    g = gain(out, truth, 295.0, 335.0, 0)
    assert abs(g - 1.0) <= 0.05, g
    assert p.counters.warmup_motion >= 1
    assert p.last_stretch is not None and p.last_stretch.t1_us <= 20_000_000
    # and the filtered output starts at the identification: no sample before 20 s is filtered; they
    # go out unmodelled, from the first one
    assert int(out.t_us[0]) >= 20_000_000
    assert int(everything.t_us[0]) == 0 and len(everything) == n


def test_a_slow_nudge_inside_the_warmup_does_not_zero_the_later_slow_turns(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    """0.15 deg/s for 20 s inside the warm-up (a 3 degree nudge): below what one 1 s
    segment's mean shows (0.28 deg/s here).  The guard's drift test (the last 8 segments'
    mean against the stretch's before them) sees it, and the model is identified on the 30 s
    before it; and where slow motion does get into a still window, the long scales'
    thresholds do not take it for noise (their colour correction is held within 2x of the
    robust, Allan-type estimate).  A later 0.3 deg/s turn is kept.  Before: the nudge was
    identified as noise, sigma_4..6 grew 2-4x and the turn came out at gain 0.13-0.76."""
    from gyrod.estimators.ratekf import _scale_sigmas

    n = 240 * int(RATE_HZ)
    t = t_axis_s(n)
    nudge = np.where((t >= 30.0) & (t < 50.0), 0.15, 0.0)
    turn = np.where((t >= 150.0) & (t < 210.0), 0.3, 0.0)
    p = Pipeline(PipelineSettings(refit_in_thread=False))
    out = feed(p, block_of(t, adis_noise_dps[:n] + (nudge + turn)[:, None]))
    assert out is not None and p.counters.warmup_motion == 1  # the drift test saw it
    assert p.guard.first_motion_t_us is not None and 30.0 <= p.guard.first_motion_t_us / 1e6 <= 40.0
    for axis in range(3):
        g = gain(out, turn, 155.0, 210.0, axis)
        assert g >= 0.85, (axis, g)
    settings = p.methods[0].settings
    clean = np.deg2rad(adis_noise_dps[:6000, 0])
    _, sig_clean = _scale_sigmas(clean, RATE_HZ, settings)
    _, sig_nudged = _scale_sigmas(clean + np.deg2rad(nudge[:6000]), RATE_HZ, settings)
    assert np.all(sig_nudged[4:] <= 1.6 * sig_clean[4:]), sig_nudged / sig_clean


@pytest.mark.parametrize("profile", ["generic", "adis16405"])
def test_the_guard_drift_test_sees_a_slow_turn_and_never_still_noise(
        adis_noise_dps: npt.NDArray[np.float64], profile: str) -> None:
    """The warm-up guard on real still ADIS16405 noise: 10 minutes, ten complete stretches,
    not one segment called moving (the drift test included).  With 0.15 deg/s from 100 s on
    (no single 1 s mean shows it) motion is seen, and the stretch offered ends no later than
    8 s after the turn began."""
    from gyrod.warmup import WarmupGuard, sensor_profile

    def scan_all(rate_dps: npt.NDArray[np.float64]) -> tuple[WarmupGuard, list[Stretch]]:
        g = WarmupGuard(sensor_profile(profile), 60.0, 15.0, 64)
        t_us = np.arange(rate_dps.shape[0], dtype=np.int64) * 10_000
        z = np.deg2rad(rate_dps)
        got, pos = [], 0
        while (r := g.scan(t_us[pos:], z[pos:])) is not None:
            got.append(r[1])
            pos += r[0]
        return g, got

    g, stretches = scan_all(adis_noise_dps)
    assert g.motion_events == 0 and len(stretches) == 9
    turn = np.where(t_axis_s(FIELD_ROWS) >= 100.0, 0.15, 0.0)
    g, stretches = scan_all(adis_noise_dps + turn[:, None])
    # the motion is dated from the start of the window that showed it (up to 8 s early)
    assert g.first_motion_t_us is not None and 92.0 <= g.first_motion_t_us / 1e6 <= 112.0
    assert g.last_t_us is not None and g.motion_events >= 1
    # a warm-up longer than the data: the stretch that the turn ends is the longest, without
    # the 8 segments the drift test took out of it
    long_g = WarmupGuard(sensor_profile(profile), 500.0, 15.0, 64)
    assert long_g.scan(np.arange(FIELD_ROWS, dtype=np.int64) * 10_000,
                       np.deg2rad(adis_noise_dps + turn[:, None]))[1].verdict is Verdict.MOTION
    assert long_g.longest_s == pytest.approx(long_g.last_motion_t_us / 1e6 if long_g.last_motion_t_us else -1)
    ended = [st for st in stretches if st.verdict is Verdict.MOTION]
    assert stretches[0].verdict is Verdict.COMPLETE and stretches[0].t1_us == 60_000_000
    assert len(ended) == 1 and ended[0].t0_us == 60_000_000 and 90.0 <= ended[0].t1_us / 1e6 <= 108.0


def test_a_still_stretch_too_short_before_motion_is_discarded(adis_noise_dps: npt.NDArray[np.float64]) -> None:
    n = 12_000
    t = t_axis_s(n)
    rate = adis_noise_dps[:n].copy()
    rate[(t >= 5) & (t < 15), 1] += 10.0  # motion after 5 s: shorter than warmup_min_s = 15 s
    p = Pipeline(PipelineSettings(warmup_s=60.0, warmup_min_s=15.0))
    out = feed(p, block_of(t, rate), size=1000)
    assert p.counters.warmup_stretches_discarded >= 1
    assert p.state is PipelineState.ACTIVE and out is not None
    assert p.last_stretch is not None and p.last_stretch.t0_us >= 15_000_000  # after the motion


# -- 2. an outage in motion ------------------------------------------------------------------------
def test_an_outage_in_motion_keeps_the_model_and_tracks_right_after(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    n = 24_000
    t = t_axis_s(n)
    truth = bout_truth(t, 100.0, 200.0)
    rate = adis_noise_dps[:n] + truth[:, None]
    keep = ~((t >= 140.0) & (t < 150.0))  # a 10 s outage in the middle of the bout
    p = Pipeline(PipelineSettings())
    out = feed(p, block_of(t[keep], rate[keep]))
    assert out is not None
    first = int(np.flatnonzero(out.t_us >= 150_000_000)[0])
    assert int(out.t_us[first]) == 150_000_000  # the sample after the gap is output: no re-warm-up
    for axis in range(3):
        g = gain(out, truth, 150.0, 155.0, axis)
        assert abs(g - 1.0) <= 0.05, (axis, g)
    assert out.flags[first] & SampleFlag.GAP_BEFORE
    c = p.counters
    assert c.restarts_after_gap == 1 and c.rewarmups == 0 and p.state is PipelineState.ACTIVE


# -- 3. a restart in motion ------------------------------------------------------------------------
def test_a_restart_in_motion_from_a_saved_state_tracks_from_its_first_sample(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    n = 28_000
    t = t_axis_s(n)
    truth = bout_truth(t, 100.0, 200.0)
    rate = adis_noise_dps[:n] + truth[:, None]
    before, after = t < 140.0, t >= 140.0
    first = Pipeline(PipelineSettings())
    feed(first, block_of(t[before], rate[before]))
    saved = first.export_state()
    assert saved is not None
    saved = json.loads(json.dumps(saved))  # what a state file holds
    second = Pipeline(PipelineSettings(refit_in_thread=False), saved=saved)
    assert second.state is PipelineState.ACTIVE and second.model_source is ModelSource.SAVED
    out = feed(second, block_of(t[after], rate[after]))
    assert out is not None
    assert int(out.t_us[0]) == 140_000_000  # output from the first sample
    assert second.counters.warmup_samples == 0 and second.counters.saved_state_loaded == 1
    assert out.flags[0] & SampleFlag.SAVED_MODEL
    for axis in range(3):
        g = gain(out, truth, 140.0, 145.0, axis)
        assert abs(g - 1.0) <= 0.05, (axis, g)
    # the still stretch after the bout is verified by the guard and replaces the saved model
    second.wait_refit()
    second.close()
    assert second.counters.models_verified == 1 and second.model_source is ModelSource.FRESH
    assert not out.flags[-1] & SampleFlag.SAVED_MODEL


@pytest.mark.parametrize("method", ["ms-rate", "none"])
def test_a_saved_state_whose_bias_moved_is_re_anchored_by_the_verified_still_stretch(
        adis_noise_dps: npt.NDArray[np.float64], caplog: pytest.LogCaptureFixture, method: str) -> None:
    """A power cycle between two runs moves the turn-on bias by +0.3 deg/s; the second run,
    started from the first's saved state, is still.  Until a still stretch is verified the
    offset is output (a saved model, flagged); once it is, its mean is the bias: the output is
    the still truth again and a notice says by how much the bias moved.  Before, the saved
    bias was kept: +0.3 deg/s of phantom yaw for good, unflagged once "verified"."""
    n_first, n_second = 10_000, 30_000
    t = t_axis_s(n_first + n_second)
    first = Pipeline(PipelineSettings(method=method))
    feed(first, block_of(t[:n_first], adis_noise_dps[:n_first]))
    saved = json.loads(json.dumps(first.export_state()))
    shifted = adis_noise_dps[n_first : n_first + n_second] + 0.3
    second = Pipeline(PipelineSettings(method=method, refit_in_thread=False), saved=saved)
    with caplog.at_level(logging.INFO, logger="gyrod.pipeline"):
        out = feed(second, block_of(t[n_first:] + 100.0, shifted))
    assert out is not None and second.counters.models_verified == 1
    verified_at = 100.0 + t[n_first] + 60.0
    late = out.t_us >= (verified_at + 5.0) * 1e6
    mean_late = np.rad2deg(out.rate_rad_s[late].mean(axis=0))
    assert np.all(np.abs(mean_late) < 0.03), mean_late
    assert not (out.flags[late] & np.uint32(SampleFlag.SAVED_MODEL)).any()
    said = [r.getMessage() for r in caplog.records if "bias moved by" in r.getMessage()]
    assert len(said) == 1 and "+0.3" in said[0], said


def test_a_slow_turn_verified_as_still_does_not_move_a_fresh_models_bias(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    """A 0.15 deg/s yaw from 30 s to 120 s: the guard's drift test sees its start, the model
    is identified on the still stretch before it (provisional), and the guard then verifies
    60 s of the constant turn as still (it cannot tell a constant rate from a bias).  That
    verification replaces the noise model but not this run's bias: afterwards, at rest, the
    output is the still truth.  (Re-anchoring the bias there, as a saved state's is, put it
    0.13-0.17 deg/s off for good.)"""
    n = 300 * int(RATE_HZ)
    t = t_axis_s(n)
    rate = adis_noise_dps[:n].copy()
    rate[:, 2] += np.where((t >= 30.0) & (t < 120.0), 0.15, 0.0)
    p = Pipeline(PipelineSettings(refit_in_thread=False))
    out = feed(p, block_of(t, rate))
    assert out is not None and p.counters.warmup_motion >= 1 and p.counters.models_verified == 1
    rest = out.t_us >= 200_000_000
    assert abs(float(np.rad2deg(out.rate_rad_s[rest, 2]).mean())) < 0.02


def test_a_daemon_restart_in_motion_with_a_state_file(adis_noise_dps: npt.NDArray[np.float64], tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    from gyrod.replay.csvlog import write_csv_log

    n = 16_000
    t = t_axis_s(n)
    truth = bout_truth(t, 100.0, 200.0)
    rate = adis_noise_dps[:n] + truth[:, None]
    cut = int(140 * RATE_HZ)
    logs = []
    for name, sl in (("a", slice(0, cut)), ("b", slice(cut, n))):
        path = tmp_path / f"{name}.csv"
        write_csv_log(path, block_of(t[sl], rate[sl]))
        logs.append(path)
    state = tmp_path / "state" / "gyrod.json"
    state.parent.mkdir()
    summaries = []
    for i, log in enumerate(logs):
        out_csv = tmp_path / f"out{i}.csv"
        code = main(["--replay", str(log), "--speed", "max", "--summary-json", "--status", "off",
                     "--state-file", str(state), "--out", f"csv:{out_csv}"])
        captured = capsys.readouterr()
        assert code == 0, captured.err
        summaries.append(json.loads(captured.out.strip().splitlines()[-1]))
        assert state.is_file()
    assert summaries[0]["warmup"]["source"] == "fresh"
    assert summaries[1]["warmup"]["source"] == "saved" and summaries[1]["pipeline"]["warmup_samples"] == 0
    got = np.genfromtxt(tmp_path / "out1.csv", delimiter=",", names=True)
    assert int(got["t_us"][0]) == 140_000_000
    assert int(got["flags"][0]) & SampleFlag.SAVED_MODEL
    sel = got["t_us"] < 145e6
    tr = truth[(got["t_us"][sel] // 10_000).astype(np.int64)]
    for axis in "xyz":
        y = np.rad2deg(got[f"{axis}_rad_s"][sel])
        g = float(y @ tr / (tr @ tr))
        assert abs(g - 1.0) <= 0.05, (axis, g)


# -- 4. the PX4 log moves first ---------------------------------------------------------------------
def test_px4_ulog_identification_excludes_the_motion_at_its_start() -> None:
    from gyrod.replay import open_log

    path = shared_file("px4_ulog/sample.ulg")
    blocks = list(open_log(str(path), block_size=4096))
    whole = SampleBlock.concat(blocks)
    t0 = int(whole.t_us[0])
    # an independent look at the data: the last 1 s window whose std is 10x the median window's
    secs = ((whole.t_us - t0) // 1_000_000).astype(np.int64)
    stds = np.array([whole.rate_rad_s[secs == k].std(axis=0).max() for k in range(int(secs.max()))])
    moving = np.flatnonzero(stds > 10 * np.median(stds))
    assert moving.size and moving.max() < 15  # the log's known shape: motion in its first seconds
    motion_end_us = t0 + (int(moving.max()) + 1) * 1_000_000
    for warmup_s in (60.0, 20.0):  # the default, and the shorter warm-up a user may give
        p = Pipeline(PipelineSettings(warmup_s=warmup_s))
        for b in blocks:
            p.process(b)
        assert p.state is PipelineState.ACTIVE, p.finish()
        assert p.last_window is not None
        assert int(p.last_window[0].min()) >= motion_end_us, (warmup_s, (p.last_window[0].min() - t0) / 1e6)
        assert p.last_stretch is not None and p.counters.warmup_motion >= 1


# -- 5. a ~1 Hz log with irregular intervals --------------------------------------------------------
def irregular_low_rate(adis_noise_dps: npt.NDArray[np.float64], duration_s: float,
                       seed: int) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Times (s) 0.5-3.8 s apart over ``duration_s`` and the real noise sampled at them
    (a telemetry stream's snapshots of the 100 Hz sensor), deg/s."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.5, 3.8, int(duration_s)))
    t = t[t < duration_s]
    idx = np.rint(t * RATE_HZ).astype(np.int64) % adis_noise_dps.shape[0]
    return t, adis_noise_dps[idx].copy()


@pytest.mark.parametrize("block", [1, 4096])
def test_a_low_rate_irregular_log_gives_output_from_the_end_of_its_warmup(
        adis_noise_dps: npt.NDArray[np.float64], block: int) -> None:
    t, rate = irregular_low_rate(adis_noise_dps, 1200.0, seed=3)
    truth = np.where((t >= 600) & (t < 700), 20.0, 0.0)
    rate[:, 2] += truth
    p = Pipeline(PipelineSettings())
    out = feed(p, block_of(t, rate), size=block)
    assert out is not None, p.finish()
    c = p.counters
    assert c.samples_out == len(t) and c.unmodelled_out == c.warmup_samples  # the warm-up's go out unmodelled
    # the warm-up ends at the first sample where the still stretch covers 60 s AND holds 64
    # samples (within one 8-sample segment), not at the end of the block
    ready = int(max(np.flatnonzero(t - t[0] >= 60.0)[0], 64))
    assert ready <= c.warmup_samples <= ready + 8
    assert out.t_us[0] == np.rint(t[c.warmup_samples] * 1e6)
    sel = (out.t_us >= 610e6) & (out.t_us < 700e6)
    assert abs(np.rad2deg(out.rate_rad_s[sel, 2]).mean() / 20.0 - 1.0) <= 0.05


def test_a_low_rate_log_too_short_to_warm_up_says_so_in_one_line(
        adis_noise_dps: npt.NDArray[np.float64], caplog: pytest.LogCaptureFixture) -> None:
    t, rate = irregular_low_rate(adis_noise_dps, 100.0, seed=4)  # ~45 samples: fewer than 64
    p = Pipeline(PipelineSettings())
    with caplog.at_level(logging.INFO, logger="gyrod.pipeline"):
        assert feed(p, block_of(t, rate), size=4096) is None  # nothing filtered ...
        reason = p.finish()
        p.finish()  # said once only
    assert reason is not None and "too few samples" in reason and f"{len(t)} in" in reason
    lines = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert [r.getMessage() for r in lines] == [reason]
    assert p.state is PipelineState.WARMUP and p.counters.warmup_samples == len(t)
    assert p.counters.unmodelled_out == len(t)  # ... and every sample out unmodelled


# -- 6. identification at the exact sample -------------------------------------------------------------
def test_warmup_identifies_at_the_same_sample_whatever_the_block_size(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    n = 9_000
    t = t_axis_s(n)
    rate = adis_noise_dps[:n].copy()
    rate[(t >= 17.3) & (t < 25), 0] += 8.0  # motion ends a 17.3 s stretch, then a full warm-up
    b = block_of(t, rate)
    outs = []
    for size in (1, 7, 4096):
        # refits at once (not on a thread), so the provisional model's verified refit also
        # lands at its exact sample
        p = Pipeline(PipelineSettings(warmup_s=30.0, refit_s=1e9, refit_in_thread=False))
        out = feed(p, b, size=size)
        assert out is not None and p.counters.models_verified == 1
        outs.append((p.counters.warmup_samples, out))
    (w0, o0), *rest = outs
    assert w0 == 1800  # 17 complete 1 s segments, then the moving segment [17 s, 18 s)
    for w, o in rest:
        assert w == w0
        np.testing.assert_array_equal(o.t_us, o0.t_us)
        np.testing.assert_array_equal(o.rate_rad_s, o0.rate_rad_s)
        np.testing.assert_array_equal(o.flags, o0.flags)


# -- 7. never still ------------------------------------------------------------------------------------
def test_a_never_still_replay_says_why_once_and_in_the_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                caplog: pytest.LogCaptureFixture) -> None:
    from gyrod.replay.csvlog import write_csv_log

    rng = np.random.default_rng(7)
    n = 30_000
    t = t_axis_s(n)
    rate = rng.normal(0.0, 0.3, (n, 3))
    # a vehicle that never stops: a new slow turn rate every 2 s
    rate += np.repeat(rng.uniform(-20, 20, (n // 200, 3)), 200, axis=0)
    path = tmp_path / "moving.csv"
    write_csv_log(path, block_of(t, rate))
    with caplog.at_level(logging.INFO):
        code = main(["--replay", str(path), "--speed", "max", "--summary-json", "--status", "off",
                     "--out", f"csv:{tmp_path / 'o.csv'}"])
    captured = capsys.readouterr()
    assert code == 0
    s = json.loads(captured.out.strip().splitlines()[-1])
    w = s["warmup"]
    assert w["state"] == "warmup" and w["source"] == "none"
    assert w["reason"] is not None and "never still" in w["reason"] and "longest still stretch" in w["reason"]
    # nothing filtered, every sample out unmodelled
    assert s["pipeline"]["samples_out"] == s["pipeline"]["unmodelled_out"] == s["pipeline"]["warmup_samples"] == n
    said = [r.getMessage() for r in caplog.records if "did not complete" in r.getMessage()]
    assert said == [w["reason"]]


def test_a_log_whose_still_stretches_are_long_but_too_sparse_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                                                      ) -> None:
    """2 Hz telemetry (like ArduSub's RAW_IMU tlog) still for 20 s between turns: each stretch is
    longer than warmup_min_s but holds 40 samples, fewer than identification needs.  The reason
    given names the samples, not only the seconds."""
    from gyrod.replay.csvlog import write_csv_log

    rng = np.random.default_rng(11)
    fs, period = 2.0, 48  # 20 s still, 4 s turning
    n = 600
    t = np.arange(n) / fs
    rate = rng.normal(0.0, 0.01, (n, 3))
    turning = (np.arange(n) % period) >= 40
    rate[turning] += 20.0
    path = tmp_path / "sparse.csv"
    write_csv_log(path, block_of(t, rate))
    code = main(["--replay", str(path), "--speed", "max", "--summary-json", "--status", "off",
                 "--out", f"csv:{tmp_path / 'o.csv'}"])
    captured = capsys.readouterr()
    assert code == 0
    w = json.loads(captured.out.strip().splitlines()[-1])["warmup"]
    assert w["longest_still_s"] >= 15.0 and 0 < w["longest_still_samples"] < 64, w
    assert f"with {w['longest_still_samples']} samples" in w["reason"], w["reason"]
    assert "used from 15 s with 64 samples per axis" in w["reason"], w["reason"]


def test_a_live_warmup_that_cannot_complete_says_so_after_three_warmups(caplog: pytest.LogCaptureFixture) -> None:
    rng = np.random.default_rng(8)
    n = 20_000
    t = t_axis_s(n)
    rate = rng.normal(0.0, 0.3, (n, 3)) + np.repeat(rng.uniform(-20, 20, (n // 200, 3)), 200, axis=0)
    p = Pipeline(PipelineSettings(warmup_s=60.0))
    b = block_of(t, rate)
    with caplog.at_level(logging.WARNING, logger="gyrod.pipeline"):
        feed(p, b.slice(0, 17_900))
        assert p.warmup_reason is None  # 179 s < 3 x 60 s
        feed(p, b.slice(17_900, n))
    assert p.warmup_reason is not None and "never still" in p.warmup_reason
    assert sum("warm-up did not complete" in r.getMessage() for r in caplog.records) == 1
    notices = p.pop_notices()
    assert [x.text for x in notices if "did not complete" in x.text] == [p.warmup_reason]


# -- 9 (pipeline half). mismatching saved states are ignored ----------------------------------------
def _saved_state(adis_noise_dps: npt.NDArray[np.float64], **kw: object) -> dict:
    n = 3000
    p = Pipeline(PipelineSettings(warmup_s=20.0, **kw))  # type: ignore[arg-type]
    feed(p, block_of(t_axis_s(n), adis_noise_dps[:n]))
    state = p.export_state()
    assert state is not None
    return state


@pytest.mark.parametrize("what", ["method", "sensor", "format"])
def test_a_saved_state_that_does_not_match_is_ignored_with_one_line(
        adis_noise_dps: npt.NDArray[np.float64], caplog: pytest.LogCaptureFixture, what: str) -> None:
    state = _saved_state(adis_noise_dps)
    settings = PipelineSettings(warmup_s=20.0)
    if what == "method":
        settings = PipelineSettings(warmup_s=20.0, method="ms-fakf")
    elif what == "sensor":
        settings = PipelineSettings(warmup_s=20.0, sensor="adis16405")
    else:
        state["version"] = 99
    with caplog.at_level(logging.WARNING, logger="gyrod.pipeline"):
        p = Pipeline(settings, saved=state)
    assert p.state is PipelineState.WARMUP and p.counters.saved_state_rejected == 1
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 1 and msgs[0].startswith("saved state ignored") and "warming up fresh" in msgs[0]


def test_a_saved_state_at_another_rate_is_ignored_once_the_input_shows_its_rate(
        adis_noise_dps: npt.NDArray[np.float64], caplog: pytest.LogCaptureFixture) -> None:
    state = _saved_state(adis_noise_dps)
    n = 3000
    t = np.arange(n) / 50.0  # the same sensor at 50 Hz
    p = Pipeline(PipelineSettings(warmup_s=20.0), saved=state)
    with caplog.at_level(logging.WARNING, logger="gyrod.pipeline"):
        out = feed(p, block_of(t, adis_noise_dps[:n]))
    assert p.counters.saved_state_rejected == 1 and p.counters.rewarmups == 1
    assert p.counters.saved_state_loaded == 0  # loaded, then rejected: not "started from" it
    assert any("the input runs at 50 Hz" in r.getMessage() for r in caplog.records)
    loaded = [n.text for n in p.pop_notices() if n.text.startswith("loaded a saved state")]
    assert len(loaded) == 1 and "once the first 8 intervals show that rate" in loaded[0]
    assert p.state is PipelineState.ACTIVE and p.model_source is ModelSource.FRESH  # warmed up fresh
    assert out is not None and abs(p.rate_hz - 50.0) < 0.01


def test_a_saved_state_with_broken_axes_is_ignored(adis_noise_dps: npt.NDArray[np.float64]) -> None:
    state = _saved_state(adis_noise_dps)
    state["axes"][1]["state"] = [1.0, 2.0]
    p = Pipeline(PipelineSettings(warmup_s=20.0), saved=state)
    assert p.state is PipelineState.WARMUP and p.counters.saved_state_rejected == 1


def test_csv_round_trip_of_the_flags(tmp_path: Path, adis_noise_dps: npt.NDArray[np.float64],
                                     capsys: pytest.CaptureFixture[str]) -> None:
    """STILL_X/Y/Z in the CSV agree with the output being exactly 0 on that axis."""
    from gyrod.replay.csvlog import write_csv_log

    n = 9000
    t = t_axis_s(n)
    rate = adis_noise_dps[:n].copy()
    rate[(t >= 50) & (t < 60), 2] += 5.0
    log_path = tmp_path / "l.csv"
    write_csv_log(log_path, block_of(t, rate))
    out_csv = tmp_path / "o.csv"
    code = main(["--replay", str(log_path), "--speed", "max", "--status", "off", "--warmup-s", "20",
                 "--out", f"csv:{out_csv}"])
    capsys.readouterr()
    assert code == 0
    everything = np.genfromtxt(out_csv, delimiter=",", names=True)
    unmodelled = (everything["flags"].astype(np.int64) & int(SampleFlag.UNMODELLED)) != 0
    assert len(everything) == n and unmodelled[:2000].all()  # the 20 s warm-up goes out unmodelled
    got = everything[~unmodelled]
    flags = got["flags"].astype(np.int64)
    for a, axis in enumerate("xyz"):
        still = (flags & int(SampleFlag.still(a))) != 0
        assert still.any() and (~still).any() if axis == "z" else still.any()
        assert (got[f"{axis}_rad_s"][still] == 0.0).all()  # ms-rate without a vibration line
    t_us = got["t_us"]
    still_z = (flags & int(SampleFlag.STILL_Z)) != 0
    assert still_z[t_us < 50e6].all()  # still before the turn
    assert not still_z[(t_us >= 50.5e6) & (t_us < 60e6)].any()  # moving in it
    assert not (flags & int(SampleFlag.SAVED_MODEL)).any()
    assert load_csv_log(log_path).samples.t_us.shape[0] == n


def test_a_refit_window_holding_a_slow_turn_does_not_zero_the_later_slow_turns(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    """A constant 0.2 deg/s turn for 180 s fills most of a refit window: every 1 s mean is
    shifted alike, so the refit's stillness test passes it and the window is identified.
    Its level steps cannot lift the long scales' thresholds beyond 2x the robust estimate
    (eq. 7b), so a later 0.3 deg/s turn is kept; before, the refit took the turn for noise,
    those thresholds grew 2-5x, and the later turn came out at gain 0.12-0.44."""
    n = 520 * int(RATE_HZ)
    t = t_axis_s(n)
    slow = np.where((t >= 100.0) & (t < 280.0), 0.2, 0.0)
    test = np.where((t >= 450.0) & (t < 510.0), 0.3, 0.0)
    p = Pipeline(PipelineSettings(refit_in_thread=False, refit_s=240.0, refit_window=16_384))
    out = feed(p, block_of(t, adis_noise_dps[:n] + (slow + test)[:, None]))
    assert out is not None
    assert p.counters.refits == 1  # the window with the turn was identified
    for axis in range(3):
        g = gain(out, test, 460.0, 510.0, axis)
        assert g >= 0.85, (axis, g)


def test_the_first_refit_runs_on_still_data_with_the_default_window(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    """At 100 Hz the default refit window (65,536 samples) is longer than the data since the
    warm-up ended, so it holds warm-up samples: still data must be refitted anyway (a motion
    check on the filter's rest count, tried in this session, skipped it)."""
    n = FIELD_ROWS
    t = t_axis_s(n)
    p = Pipeline(PipelineSettings(refit_in_thread=False, refit_s=300.0))
    feed(p, block_of(t, adis_noise_dps[:n]))
    assert p.counters.refits == 1 and p.counters.refits_skipped_motion == 0


def test_a_bias_that_ramps_away_at_rest_is_said_not_silently_output(
        adis_noise_dps: npt.NDArray[np.float64], caplog: pytest.LogCaptureFixture) -> None:
    """The z bias ramps by 0.4 deg/s over 2 minutes on a still sensor (temperature), faster
    than ms-rate follows it at rest, so the filter goes into motion, freezes the bias and
    outputs the offset as a turn.  Gyro data cannot tell that from a constant turn; what the
    daemon must not do is stay silent: the next refit window looks still around the offset,
    and a warning names the axis and the rate (``bias_doubts``).  The same data without the
    ramp gives no such warning."""
    n = FIELD_ROWS
    t = t_axis_s(n)
    ramp = np.clip((t - 100.0) / 120.0, 0.0, 1.0) * 0.4
    settings = PipelineSettings(refit_in_thread=False, refit_s=200.0, refit_window=16_384)
    still = Pipeline(settings)
    feed(still, block_of(t, adis_noise_dps[:n]))
    assert still.counters.refits >= 1 and still.counters.bias_doubts == 0
    rate = adis_noise_dps[:n].copy()
    rate[:, 2] += ramp
    p = Pipeline(settings)
    with caplog.at_level(logging.INFO, logger="gyrod.pipeline"):
        out = feed(p, block_of(t, rate))
    assert out is not None and p.counters.bias_doubts >= 1
    late = out.t_us >= 300_000_000
    assert np.rad2deg(out.rate_rad_s[late, 2]).mean() > 0.2  # the limitation itself: the offset is output
    said = [r.getMessage() for r in caplog.records if "look still but are output as a constant rate" in r.getMessage()]
    assert len(said) >= 1, said
    for m in said:  # z alone is named, at the ramp's 0.4 deg/s less what rest tracking took
        named = m[m.index("(") + 1 : m.index(" deg/s)")]
        assert named.startswith("z +0.3") or named.startswith("z +0.4"), m
        assert "," not in named, m


# -- samples that did not enter the filter ---------------------------------------------------------


def test_saturated_and_not_finite_samples_give_no_output_not_a_prediction(
        adis_noise_dps: npt.NDArray[np.float64]) -> None:
    """A 400 deg/s half-sine over 2 s, clipped at the ADXRS300's +-300 deg/s and flagged as its
    decoder flags it, then 0.2 s of NaN inside a 30 deg/s sine: where an axis's sample was kept
    out of the filter its output is NaN (no measurement, no output, no STILL decision), never
    the band model's open-loop prediction (before: -1466 to +494 deg/s during the saturation,
    sent on MAVLink as measured); elsewhere the output stays within the truth's range."""
    n = 160 * int(RATE_HZ)
    t = t_axis_s(n)
    truth = np.zeros(n)
    sat_win = (t >= 100.0) & (t < 102.0)
    truth[sat_win] = 400.0 * np.sin(np.pi * (t[sat_win] - 100.0) / 2.0)
    sine_win = (t >= 120.0) & (t < 150.0)
    truth[sine_win] = 30.0 * np.sin(2 * np.pi * 0.5 * (t[sine_win] - 120.0))
    z = adis_noise_dps[:n] + truth[:, None]
    saturated = np.abs(z) > 300.0
    z = np.clip(z, -300.0, 300.0)
    nan_win = (t >= 130.1) & (t < 130.3)
    z[nan_win, 1] = np.nan
    flags = np.zeros(n, np.uint32)
    for a in range(3):
        flags[saturated[:, a]] |= np.uint32(SampleFlag.SATURATED_X << a)
    flags[nan_win] |= np.uint32(SampleFlag.NOT_FINITE)
    b = SampleBlock.build(np.rint(t * 1e6).astype(np.int64), np.deg2rad(z), flags=flags)
    p = Pipeline(PipelineSettings(refit_in_thread=False))
    out = feed(p, b, 100)
    assert out is not None and p.state is PipelineState.ACTIVE
    assert saturated.any(axis=0).all() and p.counters.saturated > 0 and p.counters.not_finite > 0
    row = (out.t_us // 10_000).astype(np.int64)
    rate_dps = np.rad2deg(out.rate_rad_s)
    railed, lost = saturated[row], np.zeros_like(saturated[row])
    lost[:, 1] = nan_win[row]
    np.testing.assert_array_equal(rate_dps[railed], z[row][railed])  # the railed reading: at least that
    assert np.isnan(rate_dps[lost]).all()  # no measurement, no output
    assert np.isfinite(rate_dps[~lost]).all()
    for a in range(3):
        still = (out.flags & np.uint32(SampleFlag.STILL_X << a)) != 0
        assert not still[railed[:, a] | lost[:, a]].any()  # not filtered: no zero-rate decision
    assert np.all(out.flags[(railed | lost).any(axis=1)] & np.uint32(SampleFlag.DROPPED))
    assert np.nanmax(np.abs(rate_dps)) <= 300.0 + 5.0  # nothing made up beyond what was measured
    err = np.abs(rate_dps - truth[row][:, None])
    assert np.nanmax(err[~railed]) < 40.0  # and back on the truth once the rails are left
