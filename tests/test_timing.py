"""Sample timing on real recordings: host arrival timestamps (the MPU6050 logs) are timed by
count, device timestamps (ADIS16405, PX4 ULog) keep the median interval and the 1.5-period
step rule, and a bursty stream with samples truly missing still reports them."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import shared_file

from gyrod.pipeline import ModelSource, OutputBlock, Pipeline, PipelineSettings, PipelineState
from gyrod.replay.logs import load_log
from gyrod.samples import SampleBlock, SampleFlag
from gyrod.timing import ClockState, TimingKind, arrival_gaps, estimate_timing, interval_gaps

STILL = "mpu6050/set1_unmoved-x-pointing-forward.csv.gz"
TURNS = ("mpu6050/set1_rotate-360ccw-around-x-pointing-forward.csv.gz",
         "mpu6050/set1_rotate-360ccw-around-y-pointing-left.csv.gz",
         "mpu6050/set1_rotate-360ccw-around-z-pointing-up.csv.gz")
PX4 = "px4_ulog/sample.ulg"


def run(p: Pipeline, block: SampleBlock, chunk: int = 64) -> list[OutputBlock]:
    return [o for i in range(0, len(block), chunk) if (o := p.process(block.slice(i, i + chunk))) is not None]


def settings(**kw: object) -> PipelineSettings:
    base: dict[str, object] = {"method": "ms-rate", "warmup_s": 30.0, "refit_s": 1e9, "ring_capacity": 8192}
    base.update(kw)
    return PipelineSettings(**base)  # type: ignore[arg-type]


def still_state() -> dict:
    """The state a run over the still MPU6050 log leaves (as a state file holds it)."""
    p = Pipeline(settings(), )
    p.set_axes((0, 1, 2))
    run(p, load_log(shared_file(STILL)).samples)
    state = p.export_state()
    p.close()
    assert state is not None
    return json.loads(json.dumps(state))


def count_deficit(t_us: np.ndarray, period_us: float, last_s: int | None = None) -> float:
    """How many samples the count falls behind over a log (up to second ``last_s``; default
    the last), judged independently of the gap rule: the rise of the arrival times' lower
    envelope (the smallest lag in each second) from the first second, in periods."""
    lag = (t_us - t_us[0]) - np.arange(t_us.shape[0]) * period_us
    sec = (t_us - t_us[0]) // 1_000_000
    end = int(sec.max()) if last_s is None else last_s
    return float(lag[sec == end].min() - lag[sec == 0].min()) / period_us


def test_still_log_rate_from_counts_not_the_burst_spacing() -> None:
    log = load_log(shared_file(STILL))
    t = log.samples.t_us
    timing = log.timing
    assert timing is not None and timing.kind is TimingKind.ARRIVAL
    mean_rate = (t.shape[0] - 1) / ((t[-1] - t[0]) / 1e6)  # the plain count over the span
    median_rate = 1e6 / float(np.median(np.diff(t)))  # what the rate used to be: the burst spacing
    assert 99.0 <= log.rate_hz <= 100.5
    assert abs(log.rate_hz / mean_rate - 1) < 0.01  # the count over 64 s agrees within its end lags
    assert median_rate > 4 * log.rate_hz  # the median interval is no period here
    assert 20_000 < timing.jitter_p99_us < 200_000  # bursts and pauses of tens of ms
    assert "timed by count" in timing.describe()


@pytest.mark.parametrize("rel", [STILL, *TURNS])
def test_host_stamped_logs_have_no_phantom_gaps(rel: str) -> None:
    period_us = estimate_timing(load_log(shared_file(STILL)).samples.t_us).period_us  # the sensor, still
    t = load_log(shared_file(rel)).samples.t_us
    old = interval_gaps(t[1:], int(t[0]), int(np.median(np.diff(t))))  # the step rule on the burst spacing
    assert old is not None and np.count_nonzero(old) > 300
    hold_us = 2_000_000
    missing, _ = arrival_gaps(t[1:], ClockState.anchor(int(t[0])), period_us, hold_us)
    total = 0 if missing is None else int(missing.sum())
    if rel == STILL:
        assert missing is None
    else:  # the count falls behind while the sensor turns by hand: what the envelope says, no more
        settled = count_deficit(t, period_us, int((t[-1] - t[0]) / 1e6 - 3 * hold_us / 1e6))
        assert settled - 3 <= total <= count_deficit(t, period_us) + 3, (total, settled)


def test_still_state_accepted_on_the_next_log_and_gaps_are_the_count_deficit() -> None:
    state = still_state()
    assert state["timing"]["kind"] == "arrival" and 99.0 <= state["rate_hz"] <= 100.5
    for rel in TURNS:
        block = load_log(shared_file(rel)).samples
        p = Pipeline(settings(), saved=state)
        p.set_axes((0, 1, 2))
        outs = run(p, block)
        p.close()
        c = p.counters
        assert c.saved_state_loaded == 1 and c.saved_state_rejected == 0, rel
        assert p.state is PipelineState.ACTIVE and p.model_source is ModelSource.SAVED
        assert c.samples_out == len(block)  # every sample filtered, from the first
        flagged = sum(int(np.count_nonzero(o.flags & np.uint32(SampleFlag.GAP_BEFORE))) for o in outs)
        assert flagged == c.gaps
        # what the envelope says, no more; at least what it says up to three windows (a gap's
        # confirmation delay) before the end
        deficit = count_deficit(block.t_us, state["period_us"])
        settled = count_deficit(block.t_us, state["period_us"],
                                int((block.t_us[-1] - block.t_us[0]) / 1e6 - 3 * state["timing"]["hold_us"] / 1e6))
        assert c.gaps < 20 and settled - 3 <= c.samples_missing <= deficit + 3, (rel, c.samples_missing, settled)


def test_compiled_and_python_paths_agree_on_host_stamped_input() -> None:
    state = still_state()
    block = load_log(shared_file(TURNS[2])).samples
    outs = []
    for compiled in (True, False):
        p = Pipeline(settings(compiled_steady_state=compiled), saved=state)
        p.set_axes((0, 1, 2))
        outs.append((OutputBlock.concat(run(p, block)), p.counters.as_dict()))
        p.close()
    (a, ca), (b, cb) = outs
    assert ca == cb
    np.testing.assert_array_equal(a.rate_rad_s, b.rate_rad_s)
    np.testing.assert_array_equal(a.flags, b.flags)


def test_a_state_is_still_rejected_for_a_truly_different_rate() -> None:
    state = still_state()
    block = load_log(shared_file(STILL)).samples
    fast = SampleBlock.build(block.t_us // 2, block.rate_rad_s)  # the same bursts at twice the rate
    p = Pipeline(settings(), saved=state)
    p.set_axes((0, 1, 2))
    run(p, fast)
    p.close()
    assert p.counters.saved_state_rejected == 1 and p.counters.saved_state_loaded == 0


def test_analyze_still_log_gives_64_s_at_100_hz() -> None:
    r = subprocess.run([sys.executable, "-m", "gyrod", "analyze", str(shared_file(STILL)), "--json"],
                       capture_output=True, text=True, timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert 99.0 <= doc["rate_hz"] <= 100.5
    assert any("timed by count" in n for n in doc["notes"])
    r = subprocess.run([sys.executable, "-m", "gyrod", "analyze", str(shared_file(STILL))],
                       capture_output=True, text=True, timeout=300, check=False)
    line = next(x for x in r.stdout.splitlines() if x.startswith("axis x:"))
    duration_s = float(line.split("(")[1].split(" s)")[0])
    assert 63.0 <= duration_s <= 64.5, line


def test_device_timestamps_keep_the_median_and_the_step_rule() -> None:
    adis = load_log(shared_file("adis16405/imu1_gyro_first60min_100hz.csv"))
    assert adis.timing is not None and adis.timing.kind is TimingKind.DEVICE and adis.rate_hz == 100.0
    px4 = load_log(shared_file(PX4))
    t = px4.samples.t_us
    assert px4.timing is not None and px4.timing.kind is TimingKind.DEVICE
    assert px4.rate_hz == 1e6 / float(np.median(np.diff(t)))


def test_px4_dropout_is_still_a_gap_with_its_missing_count() -> None:
    block = load_log(shared_file(PX4)).samples
    t = block.t_us
    first = Pipeline(settings(warmup_s=20.0))
    first.set_axes((0, 1, 2))
    run(first, block.slice(int(np.searchsorted(t, t[0] + 30_000_000)), len(block)))  # the still tail
    state = first.export_state()
    first.close()
    assert state is not None and state["timing"]["kind"] == "device" and state["period_us"] == 4000
    p = Pipeline(settings(warmup_s=20.0), saved=json.loads(json.dumps(state)))
    p.set_axes((0, 1, 2))
    outs = run(p, block)
    p.close()
    # the reference: every step over 1.5 periods, rint(step / period) - 1 samples missing
    dt = np.diff(t)
    late = dt * 2 > 3 * 4000
    assert int(dt.max()) > 60_000  # the 65 ms dropout
    assert p.counters.gaps == int(late.sum())
    assert p.counters.samples_missing == int((np.rint(dt[late] / 4000) - 1).sum())
    gap_t = np.concatenate([o.t_us[(o.flags & np.uint32(SampleFlag.GAP_BEFORE)) != 0] for o in outs])
    np.testing.assert_array_equal(gap_t, t[1:][late])


def bursty(n: int, period_us: int, lost: dict[int, int], seed: int) -> np.ndarray:
    """Arrival times (us) of a sensor at ``period_us`` read by a host that wakes after pauses
    of 13-250 ms and reads what is buffered 1.5 ms apart; ``lost``: sample index -> how many
    samples from there never arrive."""
    rng = np.random.default_rng(seed)
    keep = np.ones(n, np.bool_)
    for i, m in lost.items():
        keep[i:i + m] = False
    measured = np.arange(n, dtype=np.int64) * period_us
    arrive = np.empty(n, np.int64)
    wake, i = 0, 0
    while i < n:
        wake += int(rng.uniform(13_000, 250_000) if rng.random() < 0.3 else rng.uniform(13_000, 40_000))
        j = i
        while j < n and measured[j] <= wake:
            arrive[j] = wake + 1_500 * (j - i)
            j += 1
        if j > i:
            wake = int(arrive[j - 1])
        i = j
    return arrive[keep]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_truly_missing_samples_among_bursts_are_reported(seed: int) -> None:
    period_us = 10_000
    lost = {4000: 1, 5000: 3, 6000: 8, 7000: 20, 8500: 2}
    t = bursty(10_000, period_us, lost, seed)
    rng = np.random.default_rng(seed + 10)
    block = SampleBlock.build(t, 0.01 + rng.normal(0, 0.002, (t.shape[0], 3)))
    timing = estimate_timing(t[:3000])
    assert timing.kind is TimingKind.ARRIVAL and abs(timing.rate_hz - 100.0) < 0.1
    p = Pipeline(settings())
    p.set_axes((0, 1, 2))
    outs = run(p, block)
    p.close()
    assert p.state is PipelineState.ACTIVE
    # a loss of one sample is half a period's worth of lag above arrival jitter of +-5 ms here:
    # the count is right within one sample; every loss of 3 or more is found with its count
    gap_at = [o.flags & np.uint32(SampleFlag.GAP_BEFORE) != 0 for o in outs]
    gap_t = np.concatenate([o.t_us[g] for o, g in zip(outs, gap_at, strict=True)])
    assert abs(p.counters.samples_missing - sum(lost.values())) <= 1
    assert len(lost) - 1 <= p.counters.gaps <= len(lost) + 1 and gap_t.size == p.counters.gaps
    # each reported gap follows a loss by at most three of the count clock's windows
    loss_t = np.array([i * period_us for i in lost])
    after = gap_t[:, None] - loss_t[None, :]
    assert ((after > 0) & (after < 3 * timing.hold_us + 500_000)).any(axis=1).all(), (gap_t, loss_t)
    for i in (5000, 6000, 7000):  # 3, 8 and 20 samples lost: a gap of that count soon after
        near = (gap_t > i * period_us) & (gap_t < i * period_us + 3 * timing.hold_us + 500_000)
        assert near.any(), (i, gap_t)
    # the same stream without losses: none
    p = Pipeline(settings())
    p.set_axes((0, 1, 2))
    clean = bursty(10_000, period_us, {}, seed)
    run(p, SampleBlock.build(clean, 0.01 + rng.normal(0, 0.002, (clean.shape[0], 3))))
    p.close()
    assert p.counters.gaps == 0 and p.counters.samples_missing == 0


def test_2_hz_telemetry_late_messages_are_not_gaps() -> None:
    log = load_log(shared_file("ardusub/small.tlog"))
    t = log.samples.t_us
    assert log.timing is not None and log.timing.kind is TimingKind.ARRIVAL
    assert abs(log.rate_hz - 2.0) < 0.01
    dt = np.diff(t)
    assert (dt * 2 > 3 * 500_000).sum() >= 1  # a 760 ms step, then a 240 ms one: late, not lost
    missing, _ = arrival_gaps(t[1:], ClockState.anchor(int(t[0])), log.timing.period_us, log.timing.hold_us)
    assert missing is None


def test_a_state_from_before_the_timing_key_loads_as_device_timed() -> None:
    state = still_state()
    state.pop("timing")
    state["period_us"], state["rate_hz"] = 10_000, 100.0
    block = SampleBlock.build(np.arange(3000, dtype=np.int64) * 10_000, np.full((3000, 3), 0.01))
    p = Pipeline(settings(), saved=state)
    p.set_axes((0, 1, 2))
    run(p, block)
    p.close()
    assert p.timing is not None and p.timing.kind is TimingKind.DEVICE
    assert p.counters.saved_state_loaded == 1 and p.counters.gaps == 0
