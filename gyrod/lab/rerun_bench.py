"""``gyrod bench --rerun``: the CPU per sample of the rerun sink against the same pipeline
without rerun, in the same run (:func:`bench_rerun`).  A desk tool: it drives the sink's
internals (its buffer, Allan and band refreshes) directly to cost each part on its own.
"""

from __future__ import annotations

import logging
import math
import socket
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from gyrod.outputs.rerun_sink import ALLAN_MAX_SAMPLES, ALLAN_PERIOD_S, RerunSink


@dataclass
class _BenchHost:
    """The part of a Daemon a RerunSink reads (for ``bench_rerun``)."""

    pipeline: Any
    reconnects: int = 0
    input_down: bool = False
    mav_sinks: tuple[()] = ()


def bench_rerun(rate_hz: float = 1000.0, seconds: float = 60.0, block: int = 10) -> dict[str, float]:
    """CPU per sample (process time, rerun's own threads included) of the rerun sink at
    ``rate_hz`` with 3 axes, against the same pipeline without rerun in the same run.

    The pipeline is fed blocks of ``block`` samples (what a 1 kHz sensor gives at a 100 Hz
    wake-up rate), into a ``save`` recording in a temporary directory.  The Allan refresh runs
    on wall-clock time, which a benchmark compresses, so its cost is measured on its own and
    amortised over ``ALLAN_PERIOD_S`` of samples at ``rate_hz``; the band reconstruction is
    amortised over one identification per ``refit_s`` (600 s).
    """
    from gyrod.lab.simulate import simulate_adxrs300  # noqa: PLC0415
    from gyrod.pipeline import Pipeline, PipelineSettings  # noqa: PLC0415

    warm_s = 10.0
    data = simulate_adxrs300(duration_s=warm_s + seconds, rate_hz=rate_hz, seed=7)
    n = len(data)
    cut = int(warm_s * rate_hz)
    blocks = [data.slice(i, min(i + block, n)) for i in range(cut, n, block)]

    def fresh() -> Pipeline:
        p = Pipeline(PipelineSettings(method="ms-fakf", warmup_s=warm_s - 0.5, refit_s=1e9,
                                      refit_in_thread=False))
        p.process(data.slice(0, cut))
        return p

    def run(sink: RerunSink | None) -> float:
        p = fresh()
        host = _BenchHost(p)
        if sink is not None:
            sink._model_version = p.model_version  # bands are costed separately below
        t0 = time.process_time()
        for b in blocks:
            o = p.process(b)
            if sink is not None and o is not None:
                sink.write(o, host)
        if sink is not None:
            sink._flush()
            sink.rec.flush()
        dt = time.process_time() - t0
        p.close()
        return dt / (n - cut)

    res: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        run(None)  # compile / warm caches
        base, with_rr = [], []
        sinks = []
        for i in range(3):
            base.append(run(None))
            sink = RerunSink.from_spec(f"save={tmp}/bench{i}.rrd")
            sink._next_allan = math.inf  # Allan costed on its own below
            with_rr.append(run(sink))
            sinks.append(sink)
        # Allan refresh, one run, synchronous
        s = sinks[-1]
        p = fresh()
        for b in blocks[: int(ALLAN_MAX_SAMPLES / block)]:
            o = p.process(b)
            if o is not None:
                s._comp_ring.extend(o.t_us, o.rate_rad_s)
        allan, bands = [], []
        for _ in range(4):  # the first of each warms imports and caches
            t0 = time.process_time()
            _, raw = p.ring.latest(ALLAN_MAX_SAMPLES)
            _, comp = s._comp_ring.latest(ALLAN_MAX_SAMPLES)
            s._log_allan(raw, comp, p.rate_hz, s._last_t_us)
            s.rec.flush()
            allan.append(time.process_time() - t0)
            t_w, w = p.ring.latest()
            t0 = time.process_time()
            s._log_bands(t_w, w)
            s.rec.flush()
            bands.append(time.process_time() - t0)
        allan_s, bands_s = float(np.median(allan[1:])), float(np.median(bands[1:]))
        for sk in sinks:
            sk.close()
        p.close()
        dead = _dead_port_cost(blocks, fresh, n - cut)
    res["base_us_per_sample"] = min(base) * 1e6
    res["with_rerun_us_per_sample"] = min(with_rr) * 1e6
    res["stream_us_per_sample"] = (min(with_rr) - min(base)) * 1e6
    res["allan_refresh_ms"] = allan_s * 1e3
    res["allan_us_per_sample"] = allan_s / (ALLAN_PERIOD_S * rate_hz) * 1e6
    res["bands_ms"] = bands_s * 1e3
    res["bands_us_per_sample"] = bands_s / (600.0 * rate_hz) * 1e6
    res["rerun_us_per_sample"] = res["stream_us_per_sample"] + res["allan_us_per_sample"] + res["bands_us_per_sample"]
    res["dead_viewer_us_per_sample"] = dead
    res["target_us_per_sample"] = 10.0
    return res


def _dead_port_cost(blocks: list[Any], fresh: Callable[[], Any], n: int) -> float:
    """Extra CPU per sample of ``connect`` to a port where nothing listens."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = fresh()
    host = _BenchHost(p)
    t0 = time.process_time()
    for b in blocks:
        p.process(b)
    base = time.process_time() - t0
    p.close()
    logging.getLogger("gyrod.rerun").disabled = True
    try:
        sink = RerunSink.from_spec(f"connect=127.0.0.1:{port}")
        p = fresh()
        host = _BenchHost(p)
        t0 = time.process_time()
        for b in blocks:
            o = p.process(b)
            if o is not None:
                sink.write(o, host)
        dead = time.process_time() - t0
        sink.close()
        p.close()
    finally:
        logging.getLogger("gyrod.rerun").disabled = False
    return (dead - base) / n * 1e6
