"""The pipeline's stages: the long-gap rule at its boundary, the same in warm-up (time steps)
and once a model is in force (samples missing times the period)."""

from __future__ import annotations

import numpy as np

from gyrod.pipeline import Pipeline, PipelineSettings, PipelineState
from gyrod.pipeline.gate import long_gaps
from gyrod.samples import SampleBlock

PERIOD_US = 10_000  # 100 Hz


def still(n: int, seed: int, t0_us: int = 0) -> SampleBlock:
    rng = np.random.default_rng(seed)
    t = t0_us + PERIOD_US * np.arange(n, dtype=np.int64)
    return SampleBlock.build(t, 0.007 + rng.normal(0, 0.006, (n, 3)), seq=np.arange(n))


def settings() -> PipelineSettings:
    return PipelineSettings(method="ms-fakf", warmup_s=10.0, refit_s=1e9, ring_capacity=4096, long_gap_s=5.0,
                            refit_in_thread=False)


def test_long_gaps_is_strictly_longer_than_long_gap_s() -> None:
    got = long_gaps(np.array([0, 4_999_999, 5_000_000, 5_000_001, 9_000_000], np.int64), 5.0)
    np.testing.assert_array_equal(got, [3, 4])


def test_a_warmup_gap_of_exactly_long_gap_s_is_not_long_and_one_us_more_is() -> None:
    for step_us, long in ((5_000_000, False), (5_000_001, True)):
        p = Pipeline(settings())
        a = still(300, 1)
        b = still(300, 2, t0_us=int(a.t_us[-1]) + step_us)
        p.process(a)
        p.process(b)
        assert p.state is PipelineState.WARMUP
        assert p.counters.gaps == int(long), step_us


def test_an_active_gap_restarts_the_filters_only_when_the_missing_samples_span_more_than_long_gap_s() -> None:
    # a step of 5 s + 1 period misses 500 samples (5 s): bridged; + 2 periods misses 501: the filters restart
    for extra_periods, restarts in ((1, 0), (2, 1)):
        p = Pipeline(settings())
        a = still(1500, 3)
        for i in range(0, 1500, 100):
            p.process(a.slice(i, i + 100))
        assert p.state is PipelineState.ACTIVE
        b = still(200, 4, t0_us=int(a.t_us[-1]) + 5_000_000 + extra_periods * PERIOD_US)
        out = p.process(b)
        assert out is not None and len(out) == 200
        c = p.counters
        assert (c.gaps, c.samples_missing, c.restarts_after_gap) == (1, 499 + extra_periods, restarts)
