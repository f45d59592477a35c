"""Smoke test of the soak benchmark (the numbers themselves are measured in the benchmark)."""

from __future__ import annotations

from gyrod.lab.soak import bench_soak


def test_bench_soak_small_run_reports_segments_and_keeps_every_output_row() -> None:
    r = bench_soak(40_000, block=500, segments=4, warmup_s=2.0, rerun=False)
    assert r["samples"] == 40_000 and len(r["segments"]) == 4
    assert sum(s["samples"] for s in r["segments"]) == 40_000
    p = r["pipeline"]
    # every sample goes out, the warm-up's unmodelled
    assert p["samples_in"] == p["samples_out"] == 40_000 and p["unmodelled_out"] == p["warmup_samples"] > 0
    assert r["csv_rows"] == p["samples_out"] > 0
    assert r["rss_end_mb"] > 0 and r["rate_per_s"] > 0
