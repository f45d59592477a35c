"""The compiled steady state of the pipeline (gyrod.hotpath.active_kernel) against the Python
path, bit for bit, on the real ADIS16405 recording with motion, a vibration line, knocks and
every input defect the pipeline branches on (NaN, saturation, duplicates, samples out of
order, short and long gaps), in random block sizes, with refits and a saved state."""

from __future__ import annotations

from dataclasses import asdict, replace
from typing import Any

import numpy as np
import pytest
from conftest import shared_file

from gyrod.pipeline import OutputBlock, Pipeline, PipelineSettings
from gyrod.replay import load_log
from gyrod.samples import SampleBlock, SampleFlag

RAD = np.pi / 180.0
RATE_HZ = 100.0


def _recording(seconds: float) -> tuple[np.ndarray, np.ndarray]:
    log = load_log(shared_file("adis16405/imu1_gyro_first60min_100hz.csv"))
    s = log.samples
    n = int(seconds * RATE_HZ)
    return s.t_us[:n].copy(), s.rate_rad_s[:n].copy()


def _scenario(seconds: float, axes: tuple[int, ...], seed: int) -> SampleBlock:
    """The recording (its real noise and bias) plus motion, a line and knocks, then defects."""
    rng = np.random.default_rng(seed)
    t_us, rate = _recording(seconds)
    n = t_us.shape[0]
    t_s = (t_us - t_us[0]) / 1e6
    truth = np.zeros((n, 3))
    turn = (t_s >= 150) & (t_s < 160)
    truth[turn] += 5.0 * RAD
    sine = (t_s >= 250) & (t_s < 280)
    truth[sine] += 3.0 * RAD * np.sin(2 * np.pi * 2.0 * t_s[sine])[:, None]
    line = (t_s >= 320) & (t_s < 420)  # 8 Hz, 1 deg/s: found and tracked by the line search
    truth[line] += 1.0 * RAD * np.sin(2 * np.pi * 8.0 * t_s[line])[:, None]
    for k0 in (470.0, 530.0):  # knocks: 5 samples of a 15 deg/s half-sine
        i = int(k0 * RATE_HZ)
        truth[i : i + 5] += 15.0 * RAD * np.sin(np.pi * np.arange(1, 6) / 6)[:, None]
    rate = rate + truth
    absent = [a for a in range(3) if a not in axes]
    rate[:, absent] = np.nan
    flags = np.full(n, int(SampleFlag.TEMP_VALID), np.uint32)
    for i in rng.choice(np.arange(100, n), 30, replace=False):  # NaN on one present axis
        rate[i, axes[int(rng.integers(len(axes)))]] = np.nan
        flags[i] |= np.uint32(SampleFlag.NOT_FINITE)
    for i in rng.choice(np.arange(100, n), 20, replace=False):
        flags[i] |= np.uint32(SampleFlag.SATURATED_X << axes[0])
    keep = np.ones(n, bool)
    for i in rng.choice(np.arange(100, n - 10), 15, replace=False):  # short gaps: 1-3 samples lost
        keep[i : i + int(rng.integers(1, 4))] = False
    keep[int(600 * RATE_HZ) : int(607 * RATE_HZ)] = False  # a 7 s outage: the filters restart
    idx = np.flatnonzero(keep)
    t_us, rate, flags = t_us[idx], rate[idx], flags[idx]
    # repeated samples (the same time again: out of order) and a duplicate flagged by the driver
    rep = np.sort(rng.choice(np.arange(200, idx.size), 12, replace=False))
    order = np.insert(np.arange(idx.size), rep + 1, rep)
    t_us, rate, flags = t_us[order], rate[order], flags[order].copy()
    flags[rep + np.arange(rep.size) + 1] |= np.uint32(SampleFlag.DUPLICATE)
    m = t_us.shape[0]
    return SampleBlock(t_us, rate, np.full(m, 25.0), np.arange(m, dtype=np.int64), flags)


def _blocks(block: SampleBlock, seed: int) -> list[SampleBlock]:
    rng = np.random.default_rng(seed)
    cuts = np.cumsum(rng.choice([1, 1, 1, 2, 3, 4, 7, 16, 40], size=len(block)))
    cuts = cuts[cuts < len(block)]
    bounds = [0, *cuts.tolist(), len(block)]
    return [block.slice(a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]


def _run(blocks: list[SampleBlock], settings: PipelineSettings, saved: dict[str, Any] | None = None
         ) -> tuple[Pipeline, list[OutputBlock]]:
    p = Pipeline(settings, saved)
    outs = [o for o in (p.process(b) for b in blocks) if o is not None]
    p.wait_refit()
    return p, outs


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def _assert_same(ref: tuple[Pipeline, list[OutputBlock]], got: tuple[Pipeline, list[OutputBlock]]) -> None:
    (pr, outs_r), (pg, outs_g) = ref, got
    r, g = OutputBlock.concat(outs_r), OutputBlock.concat(outs_g)
    assert len(r) == len(g) > 0
    for name in ("t_us", "seq", "raw_rad_s", "rate_rad_s", "temp_c", "flags"):
        assert _same_bits(getattr(r, name), getattr(g, name)), name
    for a in range(3):
        ar, ag = r.axes[a], g.axes[a]
        assert (ar is None) == (ag is None)
        if ar is None or ag is None:
            continue
        for f in ("rate_rad_s", "bias_rad_s", "alpha", "innovation_rad_s", "innovation_var", "moving"):
            assert _same_bits(getattr(ar, f), getattr(ag, f)), (a, f)
        assert _same_bits(ar.vib_hz_array.astype(np.float64), ag.vib_hz_array.astype(np.float64)), (a, "vib_hz")
    assert asdict(pr.counters) == asdict(pg.counters)
    assert pr.model_version == pg.model_version
    tr, wr = pr.ring.latest()
    tg, wg = pg.ring.latest()
    assert _same_bits(tr, tg) and _same_bits(wr, wg)
    assert pr.export_state() == pg.export_state()  # every filter's state, line searches included


@pytest.mark.parametrize("axes", [(0, 1, 2), (0,), (1, 2)])
def test_compiled_steady_state_equals_the_python_path(axes: tuple[int, ...]) -> None:
    block = _scenario(720.0, axes, seed=sum(axes) + 3)
    blocks = _blocks(block, seed=len(axes))
    base = PipelineSettings(warmup_s=60.0, refit_s=30.0, refit_window=2048, refit_in_thread=False, axes=axes)
    ref = _run(blocks, replace(base, compiled_steady_state=False))
    got = _run(blocks, base)
    fast = got[0].steady_state.fast
    assert fast is not None and ref[0].steady_state.fast is None
    # the kernel took the steady state, the Python path the rest (defects, gaps, searches, warm-up)
    assert fast.blocks > 0.8 * len(blocks) and fast.refused > 40
    assert got[0].counters.refits >= 4 and got[0].counters.gaps > 10
    flags = OutputBlock.concat(got[1]).flags
    assert (flags & SampleFlag.VIBRATION).any()  # the line was tracked
    _assert_same(ref, got)


def test_compiled_steady_state_from_a_saved_state_equals_the_python_path() -> None:
    block = _scenario(720.0, (0, 1, 2), seed=11)
    blocks = _blocks(block, seed=5)
    base = PipelineSettings(warmup_s=60.0, refit_s=30.0, refit_window=2048, refit_in_thread=False)
    first = _run(blocks[: len(blocks) // 2], base)[0]
    saved = first.export_state()
    rest = blocks[len(blocks) // 2 :]
    ref = _run(rest, replace(base, compiled_steady_state=False), saved)
    got = _run(rest, base, saved)
    # the saved model is re-verified on the first still stretch after the 8 Hz line (320-420 s)
    # and the knocks (470, 530 s), which are not white noise: from 591 s on, the compiled path
    assert got[0].steady_state.fast is not None and got[0].steady_state.fast.blocks > 0.25 * len(rest)
    assert (OutputBlock.concat(got[1]).flags & SampleFlag.SAVED_MODEL).any()
    _assert_same(ref, got)


def test_other_methods_keep_the_python_path() -> None:
    p = Pipeline(PipelineSettings(method="ms-fakf", warmup_s=20.0))
    block = _scenario(720.0, (0, 1, 2), seed=2).slice(0, 3000)
    for b in _blocks(block, seed=1):
        p.process(b)
    assert p.methods and p.steady_state.fast is None


def test_the_line_search_ring_holds_the_last_window_in_order() -> None:
    """LineSearch keeps its FFT window as a ring (no shift per sample); the window it searches
    is the last n_fft samples pushed, oldest first, exactly."""
    from gyrod.estimators.ratekf import LineSearch, RateFilterSettings

    rng = np.random.default_rng(4)
    ls = LineSearch(100.0, RateFilterSettings(), 1e-6)
    ref = np.zeros(ls.n_fft)
    for m in rng.choice([1, 2, 3, 17, 511, 512, 1023, 1024, 1500], size=400):
        v = rng.normal(size=int(m))
        ls.push(v)
        ref = np.concatenate([ref, v])[-ls.n_fft :]
        assert ls.window().tobytes() == ref.tobytes()
    restored = LineSearch(100.0, RateFilterSettings(), 1e-6)
    restored.set_state(ls.get_state())
    assert restored.window().tobytes() == ref.tobytes() and restored.pos == 0


def test_the_sample_ring_holds_the_last_samples_in_order() -> None:
    """RingBuffer keeps the last ``capacity`` samples, oldest first, in any block sizes (a block
    longer than the ring too); a rate that is not finite is held as NaN."""
    from gyrod.ring import RingBuffer

    rng = np.random.default_rng(8)
    ring = RingBuffer(64)
    ref_t = np.zeros(0, np.int64)
    ref_r = np.zeros((0, 3))
    t0 = 0
    for m in rng.choice([0, 1, 2, 5, 63, 64, 65, 200], size=300):
        t = np.arange(t0, t0 + int(m), dtype=np.int64)
        t0 += int(m)
        r = rng.normal(size=(int(m), 3))
        r[rng.random(r.shape) < 0.05] = np.inf
        ring.extend(t, r)
        ref_t = np.concatenate([ref_t, t])[-64:]
        ref_r = np.concatenate([ref_r, np.where(np.isfinite(r), r, np.nan)])[-64:]
        got_t, got_r = ring.latest()
        assert len(ring) == ref_t.shape[0]
        assert got_t.tobytes() == ref_t.tobytes() and got_r.tobytes() == ref_r.tobytes()
    tail_t, _ = ring.latest(5)
    assert tail_t.tolist() == ref_t[-5:].tolist()


@pytest.mark.parametrize("axes", [(0, 1, 2), (1, 2)])
def test_the_rows_last_diagnostics_are_the_last_outputs_of_the_python_path(axes: tuple[int, ...]) -> None:
    """What the daemon's diagnostics read straight from the compiled rows (``last_diagnostics``:
    flags, bias, alpha, vibration line per axis) equals the Python path's last output, in the
    line's stretch (a tracked line, vib_hz > 0) and after it."""
    block = _scenario(720.0, axes, seed=7)
    settings = PipelineSettings(warmup_s=60.0, refit_s=1e6, refit_in_thread=False, axes=axes)
    for end_s in (400.0, 440.0):
        n = int(np.searchsorted(block.t_us, block.t_us[0] + int(end_s * 1e6)))
        head, rows = block.slice(0, n - 8), block.slice(n - 8, n)
        clean = np.where(np.isfinite(rows.rate_rad_s), rows.rate_rad_s, 0.0)  # the rows path needs no defect
        rows = SampleBlock(rows.t_us, clean, rows.temp_c, rows.seq, rows.flags & np.uint32(SampleFlag.TEMP_VALID))
        ref = _run([*_blocks(head, 1), rows], replace(settings, compiled_steady_state=False))[1][-1]
        p, _ = _run(_blocks(head, 1), settings)
        assert p.steady_state.process_rows(rows.t_us.copy(), rows.rate_rad_s.copy(), rows.flags.copy())
        flags, got = p.steady_state.fast.last_diagnostics()
        assert flags == int(ref.flags[-1])
        assert sorted(got) == list(axes)
        for a in axes:
            ax = ref.axes[a]
            assert ax is not None
            assert got[a] == (float(ax.bias_rad_s[-1]), float(ax.alpha[-1]), float(ax.vib_hz_array[-1]))
        if end_s == 400.0:
            assert all(got[a][2] > 0 for a in axes)  # the 8 Hz line is tracked there
