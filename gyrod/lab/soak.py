"""Soak benchmark: many samples at full speed through the pipeline and file sinks, watching
resident memory and throughput (``gyrod bench --soak`` calls :func:`bench_soak`).

The input is a seeded synthetic still gyro (white noise plus a constant bias, 1 kHz sensor
time) generated block by block, so the generator itself holds no growing state.  Each
block goes through :class:`gyrod.pipeline.Pipeline` and a :class:`gyrod.outputs.files.CsvSink`
(and, when ``gyrod.outputs.rerun_sink`` is importable and ``rerun=True``, a rerun ``save``
sink).  Resident memory (``/proc/self/statm``) is sampled at the end of every segment;
growth is measured from the end of segment ``baseline_segment`` (default the second:
warm-up done, buffers of the sinks and the ring buffer filled, allocator settled) to the
end of the run; the memory taken before that is reported as ``rss_settle_mb``.
Throughput is samples per second of wall time per segment.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from gyrod.outputs.files import CsvSink
from gyrod.pipeline import Pipeline, PipelineSettings
from gyrod.samples import SampleBlock

MEMORY_GROWTH_TARGET_MB = 5.0


def rss_mb() -> float:
    """Resident set size of this process in MB (Linux ``/proc/self/statm``)."""
    with open("/proc/self/statm", encoding="ascii") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 1e6


def bench_soak(samples: int = 1_000_000, *, block: int = 1000, segments: int = 10, rate_hz: float = 1000.0,
               method: str = "ms-fakf", warmup_s: float = 10.0, rerun: bool = True,
               out_dir: str | None = None, seed: int = 2024, baseline_segment: int = 1) -> dict[str, Any]:
    """Run ``samples`` samples in blocks of ``block`` and report::

        {"samples", "wall_s", "rate_per_s", "segments": [{"samples", "rate_per_s", "rss_mb"}],
         "rss_start_mb", "rss_end_mb", "rss_settle_mb", "rss_growth_mb", "memory_ok", "throughput_ratio",
         "throughput_ok", "rerun", "csv_rows", "pipeline"}

    ``rss_growth_mb``: end minus end of segment ``baseline_segment`` (0-based; target < 5 MB);
    ``throughput_ratio``: last segment's rate over the median segment rate (``throughput_ok``
    when >= 0.8: it does not fall over the run).  Files go to ``out_dir`` (a temporary
    directory, removed, when None)."""
    if samples < segments * block:
        raise ValueError("samples must cover at least one block per segment")
    tmp = tempfile.TemporaryDirectory(prefix="gyrod-soak-") if out_dir is None else None
    root = Path(tmp.name if tmp is not None else str(out_dir))
    rng = np.random.default_rng(seed)
    period_us = int(round(1e6 / rate_hz))
    bias = np.array([0.01, -0.02, 0.005])
    pipe = Pipeline(PipelineSettings(method=method, warmup_s=warmup_s, refit_in_thread=False))
    csv = CsvSink(str(root / "soak.csv"))
    diag: Any = None
    if rerun:
        try:
            from gyrod.outputs.rerun_sink import RerunSink  # noqa: PLC0415
        except ImportError:
            diag = None
        else:
            diag = RerunSink.from_spec(f"save={root / 'soak.rrd'}", None)
    host = SimpleNamespace(pipeline=pipe)  # what a diagnostics sink reads from the daemon
    per_segment = samples // segments
    seg_rows: list[dict[str, float]] = []
    start = time.perf_counter()
    seg_start, seg_done, done = start, 0, 0
    try:
        while done < samples:
            n = min(block, samples - done)
            t = (np.arange(done, done + n, dtype=np.int64)) * period_us
            rate = bias + 0.002 * rng.standard_normal((n, 3))
            out = pipe.process(SampleBlock.build(t, rate, np.full(n, 25.0), np.arange(done, done + n)))
            if out is not None and len(out):
                csv.write(out)
                if diag is not None:
                    diag.write(out, host)
            done += n
            seg_done += n
            if seg_done >= per_segment or done == samples:
                now = time.perf_counter()
                seg_rows.append({"samples": seg_done, "rate_per_s": seg_done / max(now - seg_start, 1e-9),
                                 "rss_mb": rss_mb()})
                seg_start, seg_done = now, 0
    finally:
        csv.close()
        pipe.close()
        if diag is not None:
            diag.close()
    wall = time.perf_counter() - start
    rows = csv._w.rows  # noqa: SLF001 -- the sink's own row count
    if tmp is not None:
        tmp.cleanup()
    rates = [s["rate_per_s"] for s in seg_rows[1:]] or [seg_rows[0]["rate_per_s"]]
    base = seg_rows[min(baseline_segment, len(seg_rows) - 1)]["rss_mb"]
    growth = seg_rows[-1]["rss_mb"] - base
    ratio = rates[-1] / float(np.median(rates))
    return {
        "samples": done, "wall_s": wall, "rate_per_s": done / wall, "segments": seg_rows,
        "rss_start_mb": seg_rows[0]["rss_mb"], "rss_end_mb": seg_rows[-1]["rss_mb"],
        "rss_settle_mb": base - seg_rows[0]["rss_mb"],
        "rss_growth_mb": growth, "memory_ok": growth < MEMORY_GROWTH_TARGET_MB,
        "throughput_ratio": ratio, "throughput_ok": ratio >= 0.8, "rerun": diag is not None,
        "csv_rows": rows, "pipeline": pipe.counters.as_dict(),
    }
